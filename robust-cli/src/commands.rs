//! `robust solve` and `robust simulate`, run on the model chosen by name.

use crate::args::{ProblemArgs, SimulateArgs, SolveArgs};
use crate::error::CliError;
use crate::{evaluate, model_file, problem};
use robust_core::derivatives::Discretization;
use robust_core::learn::SimulatedPlant;
use robust_core::lqr::WeightGrid;
use robust_core::noise::NoiseModel;
use robust_core::report::{SimulationReport, SolveReport, status_name};
use robust_core::sparse::{NlpMatrices, Point};
use robust_core::transcription::{
    Scenario, TrajectoryError, TrajectoryProblem, TrajectorySolution,
};
use robust_core::{Model, ModelVisitor};
use std::io::Write;
use std::path::{Path, PathBuf};

/// `robust solve <MODEL>` or `robust solve --model-file FILE.toml`.
pub fn solve(args: &SolveArgs) -> Result<(), CliError> {
    visit(&args.problem, Solve(args))
}

/// `robust simulate <MODEL>` or `robust simulate --model-file FILE.toml`.
pub fn simulate(args: &SimulateArgs) -> Result<(), CliError> {
    visit(&args.problem, Simulate(args))
}

/// Runs `visitor` on the registered model or on the model file's.
pub(crate) fn visit<V: ModelVisitor<Output = Result<(), CliError>>>(
    args: &ProblemArgs,
    visitor: V,
) -> Result<(), CliError> {
    visit_model(&args.model_name(), args.model_file.as_deref(), visitor)
}

/// Runs `visitor` on the model file's robot when there is a file, else on the registered
/// model `name`.
pub(crate) fn visit_model<T, V: ModelVisitor<Output = Result<T, CliError>>>(
    name: &str,
    file: Option<&Path>,
    visitor: V,
) -> Result<T, CliError> {
    match file {
        Some(path) => {
            let model = model_file::load(path)?.model;
            robust_core::expr::visit(model, visitor).map_err(|source| CliError::ModelSpec {
                path: path.to_path_buf(),
                source: Box::new(source),
            })?
        }
        None => robust_models::visit(name, visitor)?,
    }
}

struct Solve<'a>(&'a SolveArgs);

impl ModelVisitor for Solve<'_> {
    type Output = Result<(), CliError>;

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Self::Output {
        let args = &self.0.problem;
        let export = self.0.export_kkt.as_deref();
        if let Some(dir) = export {
            export_check(dir, &problem::scenario(args)?)?;
        }
        let (model, scenario, solution) = solve_problem(model, args)?;
        if let Some(dir) = export {
            for file in export_kkt(&model, &scenario, &solution, dir)? {
                println!("matrix       {}", file.display());
            }
        }
        if let Some(path) = &args.json {
            SolveReport::new(&args.model_name(), &model, &scenario, &solution).write_json(path)?;
            println!("report       {}", path.display());
        }
        if let Some(dir) = &args.out {
            let settings = robust_core::evaluate::monte_carlo_settings(&scenario, 12, 0, false);
            let evaluation = evaluate::run(&model, &scenario, &solution, &settings)?;
            for file in evaluate::figures(
                &model,
                dir,
                &scenario,
                &solution,
                &evaluation,
                settings.samples,
            )? {
                println!("figure       {}", file.display());
            }
        }
        converged(&solution)
    }
}

struct Simulate<'a>(&'a SimulateArgs);

impl ModelVisitor for Simulate<'_> {
    type Output = Result<(), CliError>;

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Self::Output {
        let args = self.0;
        // Refuse an empty Monte Carlo before a possibly long solve.
        if args.samples == 0 {
            return Err(robust_core::sim::SimError::NoSamples.into());
        }
        // A bad plant option fails before a possibly long solve.
        let plant = plant_for(&model, args)?;
        let (model, scenario, solution) = solve_problem(model, &args.problem)?;
        let settings = robust_core::evaluate::monte_carlo_settings(
            &scenario,
            args.samples,
            args.seed,
            args.saturate,
        );
        println!("noise        {}", describe_noise(&settings.noise));
        let evaluation = match &plant {
            None => evaluate::run(&model, &scenario, &solution, &settings)?,
            Some(plant) => {
                println!("plant        {}", plant.describe().join("; "));
                evaluate::run_on_plant(plant, &model, &scenario, &solution, &settings)?
            }
        };
        let label = match &solution.policy {
            Some(p) => format!("closed loop {}", p.name()),
            None => "closed loop W".to_string(),
        };
        // The tuned baseline runs on the model: a plant's comparison has the scenario's TVLQR.
        let tuned = match plant {
            None => Some(robust_core::evaluate::tuned_tvlqr(
                &model,
                &scenario,
                &solution,
                &settings,
                &WeightGrid::default(),
            )?),
            Some(_) => None,
        };
        let c = &evaluation.comparison;
        let mut rows = vec![
            (label.as_str(), &c.closed_loop),
            ("open loop", &c.open_loop),
            ("TVLQR", &c.tvlqr),
        ];
        if let Some(t) = &tuned {
            rows.push(("TVLQR tuned", &t.monte_carlo));
        }
        evaluate::print_comparison(&model, &mut std::io::stdout().lock(), &rows)?;
        if let Some(t) = &tuned {
            println!(
                "\nTVLQR tuned: the scenario's Q x {}, R x {} (the best of Q x 1-1000, R x 0.01-1 \
                 on draws of seed {})",
                t.tuned.q_scale, t.tuned.r_scale, t.tuning_seed
            );
        }
        if let Some(path) = &args.problem.json {
            let mut report = SimulationReport::new(
                &args.problem.model_name(),
                &model,
                &scenario,
                &solution,
                &settings,
                &evaluation.tvlqr.gains,
                &evaluation.comparison,
            );
            if let Some(t) = &tuned {
                report = report.with_tuned(t);
            }
            report.write_json(path)?;
            println!("report       {}", path.display());
        }
        if let Some(dir) = &args.problem.out {
            for file in evaluate::figures(
                &model,
                dir,
                &scenario,
                &solution,
                &evaluation,
                settings.samples,
            )? {
                println!("figure       {}", file.display());
            }
        }
        converged(&solution)
    }
}

/// The plant of `simulate --plant ...`: the configured model with the plant's options, on the
/// scenario's time step; `None` without `--plant`.
fn plant_for<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    args: &SimulateArgs,
) -> Result<Option<SimulatedPlant<M>>, CliError> {
    if args.plant.is_empty() {
        return Ok(None);
    }
    let model = problem::configure(model.clone(), &args.problem.params)?;
    let scenario = problem::scenario(&args.problem)?;
    let disc = Discretization::new(scenario.integrator, scenario.dt)?;
    let name = args.problem.model_name();
    Ok(Some(robust_models::plants::build(
        &name,
        model,
        disc,
        &args.plant,
    )?))
}

/// Configure the model and the scenario from the options, solve and print the summary.
fn solve_problem<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: M,
    args: &crate::args::ProblemArgs,
) -> Result<(M, Scenario, TrajectorySolution<NX, NU>), CliError> {
    let model = problem::configure(model, &args.params)?;
    let scenario = problem::scenario(args)?;
    // Before the solve, so that a bad directory fails at once and `--json DIR/x.json --out DIR`
    // finds its directory.
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).map_err(|source| CliError::CreateDir {
            path: dir.clone(),
            source,
        })?;
    }
    let settings = problem::settings(args)?;
    let solution = problem::solve(&model, &scenario, &settings, args.quiet)?;
    problem::print_summary(&mut std::io::stdout().lock(), &args.model_name(), &solution)?;
    std::io::stdout().flush()?;
    Ok((model, scenario, solution))
}

/// Refuses `--export-kkt` before the solve where it cannot be done: a program other than the
/// constant gain's, or a directory that cannot be made.
fn export_check(dir: &Path, scenario: &Scenario) -> Result<(), CliError> {
    if scenario.has_policy_class() {
        return Err(CliError::ExportUnsupported("a policy class"));
    }
    if scenario.worst_case_samples.is_some() {
        return Err(CliError::ExportUnsupported("the sampled worst case"));
    }
    std::fs::create_dir_all(dir).map_err(|source| CliError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })
}

/// The program's matrices at the solve's final iterate, written into `dir`.
fn export_kkt<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    scenario: &Scenario,
    solution: &TrajectorySolution<NX, NU>,
    dir: &Path,
) -> Result<Vec<PathBuf>, CliError> {
    let resolved = scenario
        .resolve::<NX, NU>(model.model_info())
        .map_err(TrajectoryError::from)?;
    let mut program = TrajectoryProblem::new(model.clone(), resolved);
    let ipm = &solution.ipm;
    let point = Point {
        x: &ipm.x,
        lambda: &ipm.lambda,
        z_lower: &ipm.z_lower,
        z_upper: &ipm.z_upper,
    };
    Ok(NlpMatrices::at(&mut program, point)?.write_matrix_market(dir)?)
}

/// The noise the Monte Carlo draws, in one line; without any, what that means and how to add it.
fn describe_noise(noise: &NoiseModel) -> String {
    let list = |v: &[f64]| {
        let entries: Vec<String> = v.iter().map(|x| format!("{x:.4}")).collect();
        entries.join(", ")
    };
    match noise {
        NoiseModel::None => "none: the scenario has no noise model, so every draw follows the \
                             nominal trajectory (add a [noise] table to the scenario)"
            .to_string(),
        NoiseModel::Uniform { half_width } => {
            format!("uniform, half-widths [{}]", list(half_width))
        }
        NoiseModel::Gaussian { variance } => format!("gaussian, variances [{}]", list(variance)),
    }
}

/// Success, or the non-convergence error (after everything asked for was written).
fn converged<const NX: usize, const NU: usize>(
    solution: &TrajectorySolution<NX, NU>,
) -> Result<(), CliError> {
    if solution.status.is_success() {
        Ok(())
    } else {
        Err(CliError::NotConverged(status_name(solution.status)))
    }
}
