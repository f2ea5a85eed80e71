//! The command's errors: each prints as one line.

use std::path::PathBuf;
use thiserror::Error;

/// Everything that can stop the `robust` command.
#[derive(Debug, Error)]
pub enum CliError {
    /// A model name that is not registered.
    #[error(transparent)]
    UnknownModel(#[from] robust_models::UnknownModel),
    /// A model without a default scenario (give `--scenario`).
    #[error("model `{0}` has no default scenario; give one with --scenario FILE.toml")]
    NoDefaultScenario(String),
    /// A file that could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A scenario or model file that is not valid TOML or does not hold what it should.
    #[error("invalid {what} file {}: {message}", path.display())]
    File {
        /// `scenario` or `model`.
        what: &'static str,
        /// The file.
        path: PathBuf,
        /// Where and what is wrong (one line).
        message: String,
    },
    /// A model file whose model is not valid.
    #[error("invalid model file {}: {source}", path.display())]
    ModelSpec {
        /// The file.
        path: PathBuf,
        /// What is wrong (boxed: the variant would make every result large).
        source: Box<robust_core::expr::ModelSpecError>,
    },
    /// A file that could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The matrices of `--export-kkt` could not be built or written.
    #[error("--export-kkt: {0}")]
    Export(#[from] robust_core::sparse::ExportError),
    /// `--export-kkt` with a program it does not cover.
    #[error("--export-kkt covers the constant-gain program, not {0}")]
    ExportUnsupported(&'static str),
    /// A `--horizons` list that is not comma-separated positive integers.
    #[error("--horizons expects positive integers separated by commas, got `{0}`")]
    Horizons(String),
    /// A benchmark run whose child process returned no measurements.
    #[error("benchmark run with N = {horizon} failed: {message}")]
    Bench {
        /// The horizon of the run.
        horizon: usize,
        /// The child's error output.
        message: String,
    },
    /// A `--param` that is not `NAME=VALUE` with a number.
    #[error("--param expects NAME=VALUE with a number, got `{0}`")]
    ParamSyntax(String),
    /// A parameter the model does not have, or a bad value.
    #[error(transparent)]
    Model(#[from] robust_core::ModelError),
    /// A policy class that is not known.
    #[error(transparent)]
    Policy(#[from] robust_core::policy::PolicyError),
    /// A `--option` that is not `NAME=VALUE`.
    #[error("--option expects NAME=VALUE, got `{0}`")]
    OptionSyntax(String),
    /// A solver option that does not exist or does not take the value.
    #[error(transparent)]
    SolverOption(#[from] robust_core::ipm::OptionError),
    /// Invalid solver settings.
    #[error("invalid solver setting: {0}")]
    Settings(#[from] robust_core::ipm::SettingsError),
    /// The scenario or the solver refused the problem.
    #[error(transparent)]
    Trajectory(#[from] robust_core::transcription::TrajectoryError),
    /// A time step that is not positive and finite.
    #[error(transparent)]
    Discretization(#[from] robust_core::derivatives::DiscretizationError),
    /// The Monte Carlo refused its input.
    #[error(transparent)]
    Simulation(#[from] robust_core::sim::SimError),
    /// The TVLQR baseline could not be computed.
    #[error("TVLQR baseline: {0}")]
    Lqr(#[from] robust_core::lqr::LqrError),
    /// Writing the report failed.
    #[error(transparent)]
    Report(#[from] robust_core::report::ReportError),
    /// Writing a figure failed.
    #[error(transparent)]
    Plot(#[from] robust_core::plot::PlotError),
    /// An output directory that cannot be created.
    #[error("cannot create directory {}: {source}", path.display())]
    CreateDir {
        /// The directory.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The solve finished without reaching an optimum (the report is still written).
    #[error("the solve ended with status {0}")]
    NotConverged(String),
    /// A bad `--plant` option.
    #[error(transparent)]
    Plant(#[from] robust_models::plants::PlantError),
    /// The learning loop refused its input or a step of it failed.
    #[error(transparent)]
    Learn(#[from] robust_core::learn::LearnError),
    /// A sweep that cannot run: a bad axis or point, or no thread pool.
    #[error(transparent)]
    Sweep(#[from] robust_core::sweep::SweepError),
    /// A grid file's keys that do not go together.
    #[error("invalid grid file {}: {message}", path.display())]
    Grid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// Writing to the terminal failed.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// The tuned TVLQR baseline could not be found.
    #[error("tuned TVLQR: {0}")]
    Tune(#[from] robust_core::lqr::TuneError),
}

impl From<robust_core::evaluate::EvaluateError> for CliError {
    fn from(e: robust_core::evaluate::EvaluateError) -> Self {
        use robust_core::evaluate::EvaluateError;
        match e {
            EvaluateError::Discretization(e) => CliError::Discretization(e),
            EvaluateError::Lqr(e) => CliError::Lqr(e),
            EvaluateError::Simulation(e) => CliError::Simulation(e),
            EvaluateError::Tune(e) => CliError::Tune(e),
        }
    }
}

impl CliError {
    /// The process exit code: 3 when the solve ran but did not converge, 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        match self {
            CliError::NotConverged(_) => 3,
            _ => 1,
        }
    }
}
