//! Command-line arguments of the `robust` command.

use clap::{Args, Parser, Subcommand, ValueEnum};
use std::path::PathBuf;

/// Robust trajectory optimisation with a local feedback policy.
#[derive(Debug, Parser)]
#[command(name = "robust", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// List the registered robots with their states, controls and parameters.
    Models,
    /// Solve a model's default scenario (or a scenario file) and print the solver's log.
    Solve(SolveArgs),
    /// Solve, then run a seeded Monte Carlo of the closed loop against open loop and TVLQR.
    Simulate(SimulateArgs),
    /// Benchmark the pendulum at long horizons (each run in a child process).
    Bench(BenchArgs),
    /// Learn the model's error on a plant: solve, run the policy on the plant, fit Gaussian
    /// processes to the residuals, solve again; a table per episode.
    Learn(crate::learn::LearnArgs),
    /// Solve at every point of a grid of scenario values (alpha, S, seeds, initial states,
    /// parameters, ...) in parallel; a table and optionally a JSON report.
    Sweep(SweepArgs),
}

/// `robust sweep`.
#[derive(Debug, Args)]
pub struct SweepArgs {
    /// The grid file: the model, the base scenario, solver settings, an optional simulation
    /// and the axes (see docs/sweeps.md).
    #[arg(value_name = "GRID.toml")]
    pub grid: PathBuf,
    /// Write the JSON report here.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
    /// Threads solving points at once (0: one per core).
    #[arg(long, default_value_t = 0, value_name = "N")]
    pub threads: usize,
}

/// How the robust term enters the problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RobustArg {
    /// `alpha * sum_k d_max,k` in the objective (the paper's relaxed problem).
    Objective,
    /// Hard constraints `d_max,k <= eps_k`.
    Constraint,
    /// Epigraph slacks `s_k >= d_max,k` with `alpha * sum_k s_k` in the objective.
    Epigraph,
    /// The deviation ellipsoid propagated along the trajectory, `alpha * sum_k tr(P E_k)`.
    Propagated,
    /// No robust term: plain trajectory optimisation (W stays at its initial value).
    Off,
}

/// The Hessian of the robust term.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum HessianArg {
    /// Gauss-Newton of the spectral norm: `2 J_r^T J_r` plus the eigenvector-sensitivity term
    /// (positive semidefinite, second derivatives only; the library's default).
    GaussNewton,
    /// `2 J_r^T J_r` alone, the top eigenvector held fixed (for comparison; it can stall).
    ResidualGaussNewton,
    /// The exact Hessian (third derivatives of the dynamics).
    Exact,
}

/// The KKT factorisation (the solver's `linear_solver`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LinearSolverArg {
    /// The trajectory program's stage-structured `L D L^T` below 20,000 KKT rows where it
    /// applies; else the band `L D L^T` for KKT matrices of 2000 rows or more that have a band,
    /// faer's otherwise.
    Auto,
    /// faer's general sparse `L D L^T`.
    Faer,
    /// The band `L D L^T` with the dense rows of the gain last (falls back to faer when the
    /// pattern has no band).
    Banded,
    /// The stage-structured `L D L^T` of the trajectory program (falls back to `banded` for
    /// the forms it does not cover yet, with the reason in the log).
    Structured,
}

impl LinearSolverArg {
    /// The solver setting.
    pub fn setting(self) -> robust_core::linsolve::LinearSolver {
        match self {
            LinearSolverArg::Auto => robust_core::linsolve::LinearSolver::Auto,
            LinearSolverArg::Faer => robust_core::linsolve::LinearSolver::Faer,
            LinearSolverArg::Banded => robust_core::linsolve::LinearSolver::Banded,
            LinearSolverArg::Structured => robust_core::linsolve::LinearSolver::Structured,
        }
    }

    /// The command-line spelling.
    pub fn name(self) -> &'static str {
        match self {
            LinearSolverArg::Auto => "auto",
            LinearSolverArg::Faer => "faer",
            LinearSolverArg::Banded => "banded",
            LinearSolverArg::Structured => "structured",
        }
    }
}

/// The integration rule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum IntegratorArg {
    /// Explicit Euler (the paper's).
    Euler,
    /// Classical fourth-order Runge-Kutta.
    Rk4,
}

/// Options shared by `solve` and `simulate`: the problem and the solver.
#[derive(Debug, Args)]
pub struct ProblemArgs {
    /// Registered model name (see `robust models`).
    #[arg(required_unless_present = "model_file", conflicts_with = "model_file")]
    pub model: Option<String>,
    /// Read the robot from a TOML model file (states, controls, parameters and dynamics as
    /// expressions; see docs/expressions.md) instead of a registered name.
    #[arg(long, value_name = "FILE.toml")]
    pub model_file: Option<PathBuf>,
    /// Read the full scenario from a TOML file instead of the model's default.
    #[arg(long, value_name = "FILE.toml")]
    pub scenario: Option<PathBuf>,
    /// Number of stages N.
    #[arg(long, value_name = "N")]
    pub horizon: Option<usize>,
    /// Time step in seconds.
    #[arg(long, value_name = "SECONDS")]
    pub dt: Option<f64>,
    /// Weight of the robust term.
    #[arg(long, value_name = "A")]
    pub alpha: Option<f64>,
    /// Integration rule.
    #[arg(long, value_enum)]
    pub integrator: Option<IntegratorArg>,
    /// Hessian of the robust term.
    #[arg(long, value_enum)]
    pub hessian: Option<HessianArg>,
    /// How the robust term enters the problem.
    #[arg(long, value_enum)]
    pub robust: Option<RobustArg>,
    /// Input margin: keep `KAPPA * sqrt((W E_k W^T)_aa)` between the controls and their bounds.
    #[arg(long, value_name = "KAPPA")]
    pub margin: Option<f64>,
    /// Replace `d_max = lambda_max` by the smoothed maximum `MU ln sum_j exp(lambda_j / MU)`
    /// (smooth where eigenvalues cross; at most `MU ln nx` above `d_max`).
    #[arg(long, value_name = "MU")]
    pub smoothing: Option<f64>,
    /// The feedback policy class: constant (the paper's W), time-varying (one gain per stage),
    /// mlp:H (a tanh network of H units fed the nominal state and the deviation), scheduled
    /// (a gain affine in the nominal state) or scheduled:trig (in its sines and cosines).
    #[arg(long, value_name = "CLASS")]
    pub policy: Option<String>,
    /// Add the sampled worst case of the nonlinear closed loop to the objective: `alpha` times
    /// the smoothed maximum over 2M fixed directions on each robust stage's ellipsoid boundary.
    #[arg(long, value_name = "M")]
    pub worst_case_samples: Option<usize>,
    /// Add `RHO / 2 |theta - theta_start|^2` to the objective: a weight on the policy class's
    /// shared parameters around its start, the nested constant gain (a class other than the
    /// constant gain; off by default).
    #[arg(long, value_name = "RHO")]
    pub policy_weight: Option<f64>,
    /// Set a model parameter, e.g. `--param m=1.2` (repeatable).
    #[arg(long = "param", value_name = "NAME=VALUE")]
    pub params: Vec<String>,
    /// Maximum number of interior-point iterations.
    #[arg(long, value_name = "N")]
    pub max_iter: Option<usize>,
    /// Convergence tolerance of the solver.
    #[arg(long, value_name = "TOL")]
    pub tol: Option<f64>,
    /// KKT factorisation of the solver (default: auto).
    #[arg(long, value_enum)]
    pub linear_solver: Option<LinearSolverArg>,
    /// Set a solver option by its IPOPT name, e.g. `--option mu_init=1e-3` (repeatable; after
    /// the other solver flags, so it wins).
    #[arg(long = "option", value_name = "NAME=VALUE")]
    pub options: Vec<String>,
    /// Write the JSON report here.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
    /// Write figures (SVG and PNG) into this directory.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Do not print the iteration log.
    #[arg(long, short)]
    pub quiet: bool,
}

impl ProblemArgs {
    /// The model's name: the registered name, or the model file's path.
    pub fn model_name(&self) -> String {
        match (&self.model, &self.model_file) {
            (Some(name), _) => name.clone(),
            (None, Some(path)) => path.display().to_string(),
            (None, None) => String::new(),
        }
    }
}

/// `robust solve`.
#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct SolveArgs {
    /// The problem and the solver.
    #[command(flatten)]
    pub problem: ProblemArgs,
    /// Write the constraint Jacobian, the Lagrangian Hessian and the primal-dual KKT matrix at
    /// the final iterate into this directory, in MatrixMarket form (`jacobian.mtx`,
    /// `hessian.mtx`, `kkt.mtx`).
    #[arg(long, value_name = "DIR")]
    pub export_kkt: Option<PathBuf>,
}

/// `robust simulate`.
#[derive(Debug, Args)]
#[command(allow_negative_numbers = true)]
pub struct SimulateArgs {
    /// The problem and the solver.
    #[command(flatten)]
    pub problem: ProblemArgs,
    /// Number of Monte Carlo samples.
    #[arg(long, default_value_t = 12)]
    pub samples: usize,
    /// Seed of the noise draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Clip the applied controls to the control bounds.
    #[arg(long)]
    pub saturate: bool,
    /// Evaluate on a plant that differs from the model: a parameter (`b2=0.02`), `coulomb=C`,
    /// `lag=SECONDS`, `delay=STEPS`, `substeps=N`, or `paper` for the ball and beam
    /// (repeatable; see `robust learn`).
    #[arg(long = "plant", value_name = "NAME=VALUE")]
    pub plant: Vec<String>,
}

/// Which robust settings `robust bench` runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum RobustChoice {
    /// With the robust term in the objective (the default scenario's form).
    On,
    /// Without the robust term.
    Off,
    /// Both, without first.
    Both,
}

/// The starting trajectory of `robust bench`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum BenchStart {
    /// All states and controls zero (the default scenario's start).
    Zeros,
    /// States on the line from the bottom to the top over the first 120 stages (the paper's
    /// swing-up time), at the top afterwards; controls zero.
    Reach,
}

impl BenchStart {
    /// The name on the command line and in the JSON rows.
    pub fn name(self) -> &'static str {
        match self {
            BenchStart::Zeros => "zeros",
            BenchStart::Reach => "reach",
        }
    }
}

/// `robust bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Horizons to run, comma-separated, in this order.
    #[arg(long, default_value = "120,1000,10000,100000", value_name = "N,N,...")]
    pub horizons: String,
    /// With the robust term, without, or both.
    #[arg(long, value_enum, default_value_t = RobustChoice::Both)]
    pub robust: RobustChoice,
    /// Hessian of the robust term (default: the scenario's, exact).
    #[arg(long, value_enum)]
    pub hessian: Option<HessianArg>,
    /// Width of the smoothed maximum of the robust term's eigenvalues (default 0: the exact
    /// `d_max`).
    #[arg(long, value_name = "MU", default_value_t = 0.0)]
    pub smoothing: f64,
    /// Maximum number of interior-point iterations.
    #[arg(long, value_name = "N")]
    pub max_iter: Option<usize>,
    /// KKT factorisation of the solver (default: auto).
    #[arg(long, value_enum)]
    pub linear_solver: Option<LinearSolverArg>,
    /// Set a solver option by its IPOPT name, e.g. `--option mu_init=1e-3` (repeatable; after
    /// the other solver flags, so it wins).
    #[arg(long = "option", value_name = "NAME=VALUE")]
    pub options: Vec<String>,
    /// The starting trajectory.
    #[arg(long, value_enum, default_value_t = BenchStart::Zeros)]
    pub start: BenchStart,
    /// Run each case this many times and report the fastest (the JSON rows keep every total).
    #[arg(long, default_value_t = 1, value_name = "R", value_parser = clap::value_parser!(u64).range(1..))]
    pub repeat: u64,
    /// Write the rows as JSON here.
    #[arg(long, value_name = "PATH")]
    pub json: Option<PathBuf>,
    /// Run the first horizon and setting in this process and print its row as JSON.
    #[arg(long, hide = true)]
    pub single: bool,
}
