//! Property tests: the ETH/UCY reader never panics on random or truncated input, and what it
//! accepts round-trips.

use std::path::Path;

use proptest::prelude::*;
use trajdata::DataError;
use trajdata::eth_ucy::parse;

fn valid_text(rows: &[(u16, u8, f32, f32)]) -> String {
    let mut rows = rows.to_vec();
    rows.sort_by_key(|r| (r.0, r.1));
    rows.dedup_by_key(|r| (r.0, r.1));
    rows.iter()
        .map(|(f, a, x, y)| format!("{}.0\t{}.0\t{x}\t{y}\n", *f as u32 * 10, a))
        .collect()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn random_text_is_parsed_or_rejected_with_a_line(text in "[0-9 .\\t\\nNaEe+-]{0,200}") {
        match parse(Path::new("r.txt"), &text) {
            Ok(rec) => prop_assert!(rec.rows.iter().all(|r| r.x.is_finite() && r.y.is_finite())),
            Err(DataError::Parse { line, .. }) => prop_assert!(line >= 1 && line <= text.lines().count().max(1)),
            Err(e) => prop_assert!(false, "unexpected error kind: {e}"),
        }
    }

    #[test]
    fn truncated_valid_files_never_panic(rows in prop::collection::vec((0..50u16, 0..6u8, -20.0..20.0f32, -20.0..20.0f32), 1..40), cut in 0.0..1.0f64) {
        let text = valid_text(&rows);
        let at = ((text.len() as f64) * cut) as usize;
        let truncated = &text[..at];
        match parse(Path::new("r.txt"), truncated) {
            Ok(rec) => prop_assert!(rec.rows.len() <= rows.len()),
            Err(DataError::Parse { line, .. }) => prop_assert_eq!(line, truncated.lines().count()),
            Err(e) => prop_assert!(false, "unexpected error kind: {e}"),
        }
    }

    #[test]
    fn valid_files_round_trip(rows in prop::collection::vec((0..50u16, 0..6u8, -20.0..20.0f32, -20.0..20.0f32), 1..40)) {
        let text = valid_text(&rows);
        let rec = parse(Path::new("r.txt"), &text).unwrap();
        prop_assert_eq!(rec.rows.len(), text.lines().count());
        for (row, line) in rec.rows.iter().zip(text.lines()) {
            let v: Vec<f64> = line.split('\t').map(|f| f.parse().unwrap()).collect();
            prop_assert_eq!((row.frame, row.agent), (v[0] as i64, v[1] as i64));
            prop_assert_eq!((row.x, row.y), (v[2], v[3]));
        }
    }
}
