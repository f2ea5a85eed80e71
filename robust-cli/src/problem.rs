//! From command-line options to a model, a scenario and solver settings, and the solve itself.

use crate::args::{HessianArg, IntegratorArg, ProblemArgs, RobustArg};
use crate::error::CliError;
use indicatif::{ProgressBar, ProgressStyle};
use robust_core::Model;
use robust_core::derivatives::Integrator;
use robust_core::ipm::{self, LogWriter, Observer, Settings};
use robust_core::report::matrix_rows;
use robust_core::report::status_name;
use robust_core::transcription::{self, HessianMode, RobustForm, Scenario, TrajectorySolution};
use std::io::Write;
use std::ops::ControlFlow;

/// The model's default scenario or the `--scenario` file, with the command-line overrides.
pub fn scenario(args: &ProblemArgs) -> Result<Scenario, CliError> {
    let mut scenario = match &args.scenario {
        Some(path) => crate::toml_file::read(path, "scenario")?,
        None => default_scenario(&args.model_name(), args.model_file.as_deref())?,
    };
    if let Some(n) = args.horizon {
        scenario.set_horizon(n);
    }
    if let Some(dt) = args.dt {
        scenario.dt = dt;
    }
    if let Some(alpha) = args.alpha {
        scenario.robust.alpha = alpha;
    }
    if let Some(integrator) = args.integrator {
        scenario.integrator = match integrator {
            IntegratorArg::Euler => Integrator::Euler,
            IntegratorArg::Rk4 => Integrator::Rk4,
        };
    }
    if let Some(hessian) = args.hessian {
        scenario.hessian = match hessian {
            HessianArg::GaussNewton => HessianMode::GaussNewton,
            HessianArg::ResidualGaussNewton => HessianMode::ResidualGaussNewton,
            HessianArg::Exact => HessianMode::Exact,
        };
    }
    if let Some(form) = args.robust {
        scenario.robust.form = match form {
            RobustArg::Objective => RobustForm::Objective,
            RobustArg::Constraint => RobustForm::Constraint,
            RobustArg::Epigraph => RobustForm::Epigraph,
            RobustArg::Propagated => RobustForm::Propagated,
            RobustArg::Off => RobustForm::Off,
        };
    }
    if let Some(kappa) = args.margin {
        scenario.robust.margin = kappa;
    }
    if let Some(mu) = args.smoothing {
        scenario.robust.smoothing = mu;
    }
    if let Some(class) = &args.policy {
        scenario.policy = Some(class.parse()?);
    }
    if let Some(m) = args.worst_case_samples {
        scenario.worst_case_samples = Some(m);
    }
    if let Some(rho) = args.policy_weight {
        scenario.policy_weight = Some(rho);
    }
    Ok(scenario)
}

/// The model file's `[scenario]` when there is a file, else the registered model's default.
pub fn default_scenario(
    name: &str,
    model_file: Option<&std::path::Path>,
) -> Result<Scenario, CliError> {
    let scenario = match model_file {
        Some(path) => crate::model_file::load(path)?.scenario,
        None => robust_models::scenarios::default_scenario(name),
    };
    scenario.ok_or_else(|| CliError::NoDefaultScenario(name.to_string()))
}

/// The model with the `--param NAME=VALUE` overrides applied.
pub fn configure<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    mut model: M,
    params: &[String],
) -> Result<M, CliError> {
    for assignment in params {
        let (name, value) = assignment
            .split_once('=')
            .ok_or_else(|| CliError::ParamSyntax(assignment.clone()))?;
        let value: f64 = value
            .trim()
            .parse()
            .map_err(|_| CliError::ParamSyntax(assignment.clone()))?;
        model.set_param(name.trim(), value)?;
    }
    Ok(model)
}

/// Solver settings with the command-line overrides.
pub fn settings(args: &ProblemArgs) -> Result<Settings, CliError> {
    let mut settings = Settings::default();
    if let Some(max_iter) = args.max_iter {
        settings.max_iter = max_iter;
    }
    if let Some(tol) = args.tol {
        settings.tol = tol;
    }
    if let Some(solver) = args.linear_solver {
        settings.linear_solver = solver.setting();
    }
    apply_options(&mut settings, &args.options)?;
    settings.validate()?;
    Ok(settings)
}

/// Applies `--option NAME=VALUE` assignments to the solver settings, in order.
pub fn apply_options(settings: &mut Settings, options: &[String]) -> Result<(), CliError> {
    for assignment in options {
        let (name, value) = assignment
            .split_once('=')
            .ok_or_else(|| CliError::OptionSyntax(assignment.clone()))?;
        settings.set_option(name.trim(), value)?;
    }
    Ok(())
}

/// Solve, printing IPOPT's log to stdout unless `--quiet`.
pub fn solve<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    scenario: &Scenario,
    settings: &Settings,
    quiet: bool,
) -> Result<TrajectorySolution<NX, NU>, CliError> {
    let mut spinner = Spinner::new();
    let mut log = LogWriter::new(std::io::stdout());
    let observer: &mut dyn Observer = if quiet { &mut spinner } else { &mut log };
    let solution = transcription::solve_trajectory(model, scenario, settings, observer);
    spinner.bar.finish_and_clear();
    Ok(solution?)
}

/// Progress of a quiet solve: a spinner with the iteration and the infeasibilities on stderr,
/// drawn only when stderr is a terminal.
struct Spinner {
    bar: ProgressBar,
}

impl Spinner {
    fn new() -> Self {
        let bar = ProgressBar::new_spinner().with_style(
            ProgressStyle::with_template("{spinner} {msg} ({elapsed})")
                .unwrap_or_else(|_| ProgressStyle::default_spinner()),
        );
        Spinner { bar }
    }
}

impl Observer for Spinner {
    fn iteration(&mut self, r: &ipm::IterationRecord) -> ControlFlow<()> {
        self.bar.set_message(format!(
            "iteration {:>4}  objective {:.6e}  inf_pr {:.1e}  inf_du {:.1e}",
            r.iter, r.objective, r.inf_pr, r.inf_du
        ));
        self.bar.tick();
        ControlFlow::Continue(())
    }
}

/// The summary printed after a solve.
pub fn print_summary<const NX: usize, const NU: usize>(
    out: &mut impl Write,
    name: &str,
    solution: &TrajectorySolution<NX, NU>,
) -> std::io::Result<()> {
    writeln!(out)?;
    writeln!(out, "model        {name}")?;
    writeln!(out, "status       {}", status_name(solution.status))?;
    match solution.start_iterations {
        0 => writeln!(out, "iterations   {}", solution.iterations)?,
        n => writeln!(
            out,
            "iterations   {} (started at the constant gain's optimum, {n} iterations)",
            solution.iterations
        )?,
    }
    writeln!(out, "objective    {:.10e}", solution.objective)?;
    if let Some(p) = &solution.policy {
        writeln!(
            out,
            "policy       {} ({} shared, {} per-stage parameters)",
            p.name(),
            p.theta().len(),
            p.theta_stages().first().map_or(0, Vec::len)
        )?;
    }
    for (i, row) in matrix_rows(&solution.gain).iter().enumerate() {
        let label = match (i, &solution.policy) {
            (0, None) => "gain W",
            (0, Some(_)) => "gain K_0",
            _ => "",
        };
        let entries: Vec<String> = row.iter().map(|v| format!("{v:.6}")).collect();
        writeln!(out, "{label:<12} [{}]", entries.join(", "))?;
    }
    let (worst, k) =
        solution
            .d_max
            .iter()
            .enumerate()
            .fold(
                (f64::NEG_INFINITY, 0),
                |acc, (k, &d)| if d > acc.0 { (d, k) } else { acc },
            );
    if !solution.d_max.is_empty() {
        writeln!(out, "max d_max    {worst:.6} (stage {k})")?;
    }
    let repeated = solution.cluster.iter().filter(|&&c| c > 1).count();
    if repeated > 0 {
        writeln!(
            out,
            "repeated top eigenvalue at {repeated} stages (averaged over the cluster)"
        )?;
    }
    writeln!(out, "solve time   {:.3} s", solution.solve_seconds)?;
    Ok(())
}
