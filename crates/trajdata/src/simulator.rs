//! A seeded highway merge-zone simulator that writes the UTE CSV layout, so the vehicle path
//! runs end to end without the real UTE files (and is the CLI's built-in default dataset).
//!
//! Road: `main_lanes` through lanes (lanes 1..=main_lanes) and an on-ramp (lane 0) alongside
//! lane 1, open for merging between `ramp_start` and `ramp_end`, where it ends. Vehicles arrive
//! at `x = 0` by Poisson processes (per main lane, and on the ramp), follow their leader by the
//! Intelligent Driver Model (Treiber et al. 2000), and change lanes by MOBIL (Kesting et al.
//! 2007): a change must be safe for the new follower and worth it for the driver and, with a
//! politeness factor, for the old and new followers. Ramp vehicles add a merge incentive that
//! grows as the ramp end nears, and the ramp end is a standing obstacle. Lateral motion during
//! a change is a smooth 2-second move between lane centres. Vehicles leave at `road_length`.
//! Merging depends on neighbours' gaps and speeds, so interactions matter.

use std::fmt::Write as _;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Settings of a simulation.
#[derive(Clone, Debug)]
pub struct MergeConfig {
    /// Seed of arrivals, desired speeds and lane-change timing.
    pub seed: u64,
    /// Simulated seconds.
    pub duration: f64,
    /// Integration and output step in seconds.
    pub dt: f64,
    /// Through lanes.
    pub main_lanes: usize,
    /// Lane width in metres.
    pub lane_width: f64,
    /// Road length in metres.
    pub road_length: f64,
    /// Where the ramp starts allowing merges (metres).
    pub ramp_start: f64,
    /// Where the ramp ends (metres).
    pub ramp_end: f64,
    /// Arrivals per hour per through lane.
    pub main_flow: f64,
    /// Arrivals per hour on the ramp.
    pub ramp_flow: f64,
}

impl Default for MergeConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            duration: 300.0,
            dt: 0.1,
            main_lanes: 3,
            lane_width: 3.5,
            road_length: 420.0,
            ramp_start: 120.0,
            ramp_end: 260.0,
            main_flow: 1300.0,
            ramp_flow: 600.0,
        }
    }
}

/// One output row (the UTE columns).
#[derive(Clone, Debug, PartialEq)]
pub struct SimRow {
    /// Track id.
    pub vehicle: i64,
    /// Seconds.
    pub time: f64,
    /// Lane (0 = ramp).
    pub lane: usize,
    /// Longitudinal position (m).
    pub x: f64,
    /// Lateral position (m).
    pub y: f64,
    /// Speed (m/s).
    pub speed: f64,
    /// Vehicle length (m).
    pub length: f64,
}

#[derive(Clone, Debug)]
struct Vehicle {
    id: i64,
    lane: usize,
    x: f64,
    v: f64,
    v0: f64,
    length: f64,
    /// Lateral position and the lane-change progress (from lane, seconds elapsed).
    y: f64,
    change: Option<(usize, f64)>,
    next_decision: f64,
}

const T_HEADWAY: f64 = 1.4;
const A_MAX: f64 = 1.2;
const B_COMFORT: f64 = 2.0;
const S0: f64 = 2.0;
const B_SAFE: f64 = 4.0;
const POLITENESS: f64 = 0.3;
const THRESHOLD: f64 = 0.15;
const CHANGE_TIME: f64 = 2.0;

/// IDM acceleration behind a leader `gap` metres ahead moving at `v_lead` (no leader: `None`).
fn idm(v: f64, v0: f64, lead: Option<(f64, f64)>) -> f64 {
    let free = 1.0 - (v / v0).powi(4);
    match lead {
        None => A_MAX * free,
        Some((gap, v_lead)) => {
            let s_star = S0
                + (v * T_HEADWAY + v * (v - v_lead) / (2.0 * (A_MAX * B_COMFORT).sqrt())).max(0.0);
            A_MAX * (free - (s_star / gap.max(0.1)).powi(2))
        }
    }
}

/// Leader (gap, speed) and follower index of a position `x` in `lane` among `vehicles`,
/// ignoring vehicle `skip`.
fn neighbours(
    vehicles: &[Vehicle],
    lane: usize,
    x: f64,
    len: f64,
    skip: usize,
) -> (Option<(f64, f64)>, Option<usize>) {
    let mut lead: Option<(f64, f64)> = None;
    let mut follow: Option<(usize, f64)> = None;
    for (i, o) in vehicles.iter().enumerate() {
        if i == skip || o.lane != lane {
            continue;
        }
        if o.x >= x {
            let gap = o.x - x - o.length;
            if lead.is_none_or(|(g, _)| gap < g) {
                lead = Some((gap, o.v));
            }
        } else {
            let gap = x - o.x - len;
            if follow.is_none_or(|(_, g)| gap < g) {
                follow = Some((i, gap));
            }
        }
    }
    (lead, follow.map(|(i, _)| i))
}

/// The ramp's end as a standing obstacle for ramp vehicles.
fn with_ramp_end(
    config: &MergeConfig,
    lane: usize,
    x: f64,
    lead: Option<(f64, f64)>,
) -> Option<(f64, f64)> {
    if lane != 0 {
        return lead;
    }
    let wall = (config.ramp_end - x, 0.0);
    match lead {
        Some(l) if l.0 < wall.0 => Some(l),
        _ => Some(wall),
    }
}

/// Runs the simulation and returns every vehicle's state at every step.
pub fn simulate(config: &MergeConfig) -> Vec<SimRow> {
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let lanes = config.main_lanes + 1;
    let rate = |lane: usize| if lane == 0 { config.ramp_flow } else { config.main_flow } / 3600.0;
    let mut next_arrival: Vec<f64> = (0..lanes)
        .map(|l| -(1.0 - rng.random::<f64>()).ln() / rate(l))
        .collect();
    let mut vehicles: Vec<Vehicle> = Vec::new();
    let mut rows = Vec::new();
    let mut next_id = 1;
    let steps = (config.duration / config.dt).round() as usize;
    for step in 0..=steps {
        let now = step as f64 * config.dt;
        // Arrivals (delayed while the entry is blocked).
        for (lane, arrival) in next_arrival.iter_mut().enumerate() {
            if now < *arrival {
                continue;
            }
            let v0 = if lane == 0 {
                rng.random_range(20.0..26.0)
            } else {
                rng.random_range(26.0..34.0)
            };
            let v = v0 * 0.8;
            let (lead, _) = neighbours(&vehicles, lane, 0.0, 4.5, usize::MAX);
            if lead.is_none_or(|(gap, _)| gap > S0 + v * T_HEADWAY * 0.8) {
                let length = rng.random_range(4.0..5.5);
                vehicles.push(Vehicle {
                    id: next_id,
                    lane,
                    x: 0.0,
                    v,
                    v0,
                    length,
                    y: lane as f64 * config.lane_width,
                    change: None,
                    next_decision: now + rng.random_range(0.0..1.0),
                });
                next_id += 1;
                *arrival = now - (1.0 - rng.random::<f64>()).ln() / rate(lane);
            }
        }
        for v in &vehicles {
            rows.push(SimRow {
                vehicle: v.id,
                time: now,
                lane: v.lane,
                x: v.x,
                y: v.y,
                speed: v.v,
                length: v.length,
            });
        }
        // Lane changes (MOBIL), decided once a second per vehicle.
        for i in 0..vehicles.len() {
            let me = vehicles[i].clone();
            if me.change.is_some() || now < me.next_decision {
                continue;
            }
            vehicles[i].next_decision = now + 1.0;
            let (lead, follower) = neighbours(&vehicles, me.lane, me.x, me.length, i);
            let a_now = idm(me.v, me.v0, with_ramp_end(config, me.lane, me.x, lead));
            let mut best: Option<(usize, f64)> = None;
            for target in [me.lane.wrapping_sub(1), me.lane + 1] {
                let allowed = target < lanes
                    && target != 0
                    && (me.lane != 0 || (me.x >= config.ramp_start && me.x < config.ramp_end));
                if !allowed {
                    continue;
                }
                let (new_lead, new_follower) = neighbours(&vehicles, target, me.x, me.length, i);
                if new_lead.is_some_and(|(gap, _)| gap < S0) {
                    continue;
                }
                let a_new = idm(me.v, me.v0, new_lead);
                // Safety and the new follower's loss.
                let mut others = 0.0;
                if let Some(f) = new_follower {
                    let fv = &vehicles[f];
                    let gap = me.x - fv.x - me.length;
                    if gap < S0 {
                        continue;
                    }
                    let after = idm(fv.v, fv.v0, Some((gap, me.v)));
                    if after < -B_SAFE {
                        continue;
                    }
                    let (f_lead, _) = neighbours(&vehicles, target, fv.x, fv.length, f);
                    others += after - idm(fv.v, fv.v0, f_lead);
                }
                if let Some(f) = follower {
                    // The old follower closes up to my current leader.
                    let fv = &vehicles[f];
                    let before = idm(fv.v, fv.v0, Some((me.x - me.length - fv.x, me.v)));
                    let after = idm(fv.v, fv.v0, lead.map(|(gap, vl)| (me.x + gap - fv.x, vl)));
                    others += after - before;
                }
                let urgency = if me.lane == 0 {
                    2.0 * (1.0 - (config.ramp_end - me.x) / (config.ramp_end - config.ramp_start))
                        .max(0.0)
                        + 0.5
                } else {
                    0.0
                };
                let gain = a_new - a_now + POLITENESS * others + urgency;
                if gain > THRESHOLD && best.is_none_or(|(_, g)| gain > g) {
                    best = Some((target, gain));
                }
            }
            if let Some((target, _)) = best {
                vehicles[i].change = Some((me.lane, 0.0));
                vehicles[i].lane = target;
            }
        }
        // Longitudinal dynamics.
        let acc: Vec<f64> = (0..vehicles.len())
            .map(|i| {
                let me = &vehicles[i];
                let (lead, _) = neighbours(&vehicles, me.lane, me.x, me.length, i);
                idm(me.v, me.v0, with_ramp_end(config, me.lane, me.x, lead)).max(-9.0)
            })
            .collect();
        for (v, a) in vehicles.iter_mut().zip(acc) {
            let new_v = (v.v + a * config.dt).max(0.0);
            v.x += 0.5 * (v.v + new_v) * config.dt;
            v.v = new_v;
            let target_y = v.lane as f64 * config.lane_width;
            match v.change {
                Some((from, elapsed)) => {
                    let e = elapsed + config.dt;
                    let w = (e / CHANGE_TIME).min(1.0);
                    let smooth = w * w * (3.0 - 2.0 * w);
                    let from_y = from as f64 * config.lane_width;
                    v.y = from_y + (target_y - from_y) * smooth;
                    v.change = if w >= 1.0 { None } else { Some((from, e)) };
                }
                None => v.y = target_y,
            }
        }
        vehicles.retain(|v| v.x <= config.road_length && !(v.lane == 0 && v.x >= config.ramp_end));
    }
    rows
}

/// The rows as a UTE CSV (`VehicleID,Time(s),LaneID,x-axis position(m),y-axis position(m),
/// Speed(m/s),VehicleLength(meter)`), sorted by time then vehicle, 0.001 m precision.
pub fn to_ute_csv(rows: &[SimRow]) -> String {
    let mut out = String::from(
        "VehicleID,Time(s),LaneID,x-axis position(m),y-axis position(m),Speed(m/s),VehicleLength(meter)\n",
    );
    for r in rows {
        let _ = writeln!(
            out,
            "{},{:.3},{},{:.3},{:.3},{:.3},{:.2}",
            r.vehicle, r.time, r.lane, r.x, r.y, r.speed, r.length
        );
    }
    out
}

/// The simulation sampled every `step` seconds (a multiple of the integration step) as a
/// recording named `name`, frame `f` at time `f·step`.
pub fn to_recording(rows: &[SimRow], step: f64, name: &str) -> crate::track::Recording {
    let mut out: Vec<crate::track::Row> = rows
        .iter()
        .filter_map(|r| {
            let f = r.time / step;
            ((f - f.round()).abs() < 1e-6).then(|| crate::track::Row {
                frame: f.round() as i64,
                agent: r.vehicle,
                x: r.x,
                y: r.y,
            })
        })
        .collect();
    out.sort_by_key(|r| (r.frame, r.agent));
    crate::track::Recording {
        path: std::path::PathBuf::from(name),
        rows: out,
    }
}
