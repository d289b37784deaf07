//! Trajectory datasets turned into batched scenes.
//!
//! This crate will hold (issue "trajdata"): readers for ETH/UCY, UTE vehicle CSVs and any
//! CSV/TSV, a seeded highway merge-zone simulator, windowing by the evaluation protocol,
//! motion-state features from backward differences, batching with masks and the constant
//! velocity and linear baselines. None of it exists yet.
