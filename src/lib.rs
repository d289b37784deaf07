//! Cross-crate integration tests and benchmarks live in `tests/` and `benches/`; this library is empty on purpose: it only gives them a package to belong to.
