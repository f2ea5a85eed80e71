//! The integration tests in one binary: one link and one instance of each solver per model
//! for the whole suite, instead of one per file. Each module is one area (its own `//!` says
//! what it covers); run one with `cargo test --profile ci -p robust-tests --test suite AREA::`.

mod bad_input;
mod figures;
mod fuzz;
mod hs;
mod kkt_backends;
mod kkt_structured;
mod learning;
mod long_horizons;
mod pendulum;
mod policies;
mod propagated;
mod properties;
mod real_solves;
mod robust_term;
mod scenarios;
mod servo;
mod sim;
mod smoothed_solves;
mod solver_behaviour;
mod watchdog;
