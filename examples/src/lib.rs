//! Runnable examples of the robust trajectory optimisation library, as functions a test can call.
//!
//! In: a horizon, a sample count, an output folder. Out: solved trajectories, Monte Carlo
//! comparisons, figures and JSON reports. Each `[[example]]` target in this folder
//! (`define_robot.rs`, `simulate_and_plot.rs`, `propagated_figures.rs`) is a thin `main` that
//! parses its arguments and calls one module here; the tests in `tests/` call the same functions
//! with short horizons, so the examples cannot rot.
//!
//! * [`define_robot`]: a robot that is not among the built-in ones, written with
//!   [`robust_core::model!`], a scenario in code, and its solve;
//! * [`simulate_and_plot`]: the built-in pendulum solved, then the optimised gain `W` against
//!   open loop and time-varying LQR in a seeded Monte Carlo, with the figures and the JSON reports;
//! * [`propagated_figures`]: the figures of `docs/propagated.md`, drawn from the JSON reports of
//!   `robust simulate`;
//! * [`tutorial`]: `docs/tutorial.md`, whose code blocks run as doctests (as does the
//!   [`readme`]'s).

pub mod define_robot;
pub mod propagated_figures;
pub mod simulate_and_plot;

#[doc = include_str!("../../docs/tutorial.md")]
pub mod tutorial {}

/// The repository's README, whose `model!` example runs as a doctest.
#[doc = include_str!("../../README.md")]
pub mod readme {}

use std::path::PathBuf;
use thiserror::Error;

/// Why an example could not run to the end.
#[derive(Debug, Error)]
pub enum ExampleError {
    /// The scenario does not fit the model.
    #[error(transparent)]
    Scenario(#[from] robust_core::transcription::ScenarioError),
    /// The scenario was invalid or the solver refused the problem.
    #[error(transparent)]
    Trajectory(#[from] robust_core::transcription::TrajectoryError),
    /// The time step or integrator was invalid.
    #[error(transparent)]
    Discretization(#[from] robust_core::derivatives::DiscretizationError),
    /// The Monte Carlo refused its input.
    #[error(transparent)]
    Simulation(#[from] robust_core::sim::SimError),
    /// Time-varying LQR refused its input.
    #[error(transparent)]
    Lqr(#[from] robust_core::lqr::LqrError),
    /// A figure could not be drawn or written.
    #[error(transparent)]
    Plot(#[from] robust_core::plot::PlotError),
    /// A report could not be written or read.
    #[error(transparent)]
    Report(#[from] robust_core::report::ReportError),
    /// A folder could not be created.
    #[error("cannot create {path}: {source}")]
    CreateDir {
        /// The folder.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A command-line argument that is not what the example expects.
    #[error("{0}")]
    Usage(String),
    /// Reports that do not fit together (different horizons, missing series).
    #[error("{0}")]
    Mismatch(String),
}

/// Creates `dir` and its parents.
fn create_dir(dir: &std::path::Path) -> Result<(), ExampleError> {
    std::fs::create_dir_all(dir).map_err(|source| ExampleError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })
}
