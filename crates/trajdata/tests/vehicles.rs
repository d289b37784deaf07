//! The merge-zone simulator, the UTE readers and the paper's vehicle chunks.

use std::path::PathBuf;

use trajdata::simulator::{MergeConfig, simulate, to_ute_csv};
use trajdata::ute::{UteColumns, read_ute};
use trajdata::window::{WindowConfig, windows};

fn short() -> MergeConfig {
    MergeConfig {
        duration: 120.0,
        ..MergeConfig::default()
    }
}

fn temp(name: &str, text: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("trajdata-vehicles-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn same_seed_same_traffic_other_seed_other_traffic() {
    let a = to_ute_csv(&simulate(&short()));
    assert_eq!(a, to_ute_csv(&simulate(&short())));
    assert_ne!(
        a,
        to_ute_csv(&simulate(&MergeConfig { seed: 1, ..short() }))
    );
}

#[test]
fn ramp_vehicles_merge_and_nobody_overlaps() {
    let rows = simulate(&short());
    let vehicles: std::collections::BTreeSet<i64> = rows.iter().map(|r| r.vehicle).collect();
    assert!(vehicles.len() > 50, "only {} vehicles", vehicles.len());
    // Some vehicle that started on the ramp (lane 0) later drives in lane 1.
    let ramp: std::collections::BTreeSet<i64> = rows
        .iter()
        .filter(|r| r.lane == 0)
        .map(|r| r.vehicle)
        .collect();
    let merged = rows
        .iter()
        .filter(|r| r.lane == 1 && ramp.contains(&r.vehicle))
        .map(|r| r.vehicle)
        .collect::<std::collections::BTreeSet<_>>();
    assert!(
        merged.len() >= 5,
        "{} of {} ramp vehicles merged",
        merged.len(),
        ramp.len()
    );
    // Main-lane vehicles change lanes too (interaction with merging traffic).
    let changers = rows
        .iter()
        .filter(|r| {
            !ramp.contains(&r.vehicle)
                && r.lane != rows.iter().find(|q| q.vehicle == r.vehicle).unwrap().lane
        })
        .count();
    assert!(changers > 0);
    // No two vehicles of a lane overlap at any time (front at x, rear at x − length).
    let mut by_time: std::collections::BTreeMap<(i64, usize), Vec<(f64, f64)>> = Default::default();
    for r in &rows {
        by_time
            .entry(((r.time * 10.0).round() as i64, r.lane))
            .or_default()
            .push((r.x, r.length));
    }
    for ((t, lane), mut cars) in by_time {
        cars.sort_by(|a, b| a.0.total_cmp(&b.0));
        for w in cars.windows(2) {
            assert!(
                w[1].0 - w[1].1 >= w[0].0 - 1e-6,
                "overlap in lane {lane} at t={t}: {w:?}"
            );
        }
    }
}

#[test]
fn simulator_output_round_trips_through_the_ute_reader() {
    let rows = simulate(&short());
    let path = temp("sim.csv", &to_ute_csv(&rows));
    let rec = read_ute(&path, &UteColumns::default(), 0.1).unwrap();
    assert_eq!(rec.rows.len(), rows.len());
    let mut want: Vec<_> = rows
        .iter()
        .map(|r| ((r.time * 10.0).round() as i64, r.vehicle, r.x, r.y))
        .collect();
    want.sort_by_key(|w| (w.0, w.1));
    for (got, w) in rec.rows.iter().zip(&want) {
        assert_eq!((got.frame, got.agent), (w.0, w.1));
        assert!((got.x - w.2).abs() < 1e-3 && (got.y - w.3).abs() < 1e-3);
    }
}

#[test]
fn paper_chunks_keep_entering_and_leaving_vehicles_as_context() {
    let path = temp(
        "chunks.csv",
        &to_ute_csv(&simulate(&MergeConfig {
            duration: 200.0,
            ..MergeConfig::default()
        })),
    );
    let step = 0.5;
    let rec = read_ute(&path, &UteColumns::default(), step).unwrap();
    let config = WindowConfig::vehicle_chunks(5.0, 5.0, step);
    assert_eq!((config.obs, config.pred, config.stride), (10, 10, 20));
    let w = windows(std::slice::from_ref(&rec), &config).unwrap();
    assert!(w.len() >= 15, "{} chunks", w.len());
    // Non-overlapping 10 s chunks.
    for pair in w.windows(2) {
        assert!(pair[1].start_frame() >= pair[0].start_frame() + 20);
    }
    let context = w
        .iter()
        .flat_map(|w| &w.agents)
        .filter(|a| !a.target)
        .count();
    assert!(context > 0, "no vehicle enters or leaves inside a chunk");
}

#[test]
fn ute_reader_names_missing_columns_and_bad_rows() {
    let p = temp(
        "missing.csv",
        "VehicleID,Time(s),x-axis position(m)\n1,0.0,1.0\n",
    );
    let e = read_ute(&p, &UteColumns::default(), 0.1)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("missing.csv:1: missing header column `y-axis position(m)`"),
        "{e}"
    );
    let p = temp(
        "back.csv",
        "VehicleID,Time(s),x-axis position(m),y-axis position(m)\n1,0.2,1,0\n1,0.1,2,0\n",
    );
    let e = read_ute(&p, &UteColumns::default(), 0.1)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("back.csv:3: vehicle 1: time 0.1 s does not come after 0.2 s"),
        "{e}"
    );
    // A renamed lateral column is a setting.
    let p = temp(
        "lat.csv",
        "VehicleID,Time(s),x-axis position(m),lateral\n1,0.0,0,0\n1,1.0,10,1\n",
    );
    let cols = UteColumns {
        y: "lateral".into(),
        ..UteColumns::default()
    };
    let r = read_ute(&p, &cols, 0.5).unwrap();
    assert_eq!(r.rows.len(), 3);
    assert!((r.rows[1].x - 5.0).abs() < 1e-12 && (r.rows[1].y - 0.5).abs() < 1e-12);
}
