//! Shared helpers for the integration tests in `tests/tests/` and the benchmark examples in
//! `tests/examples/`.

pub mod bench;
pub mod chain;
pub mod hs;
pub mod kkt;
