//! `robust solve` and `robust simulate`, run on the model chosen by name.

use crate::args::{SimulateArgs, SolveArgs};
use crate::error::CliError;
use crate::{evaluate, problem};
use robust_core::report::{SimulationReport, SolveReport, status_name};
use robust_core::sim::{MonteCarloSettings, Saturation};
use robust_core::transcription::{Scenario, TrajectorySolution};
use robust_core::{Model, ModelVisitor};
use std::io::Write;

/// `robust solve <MODEL>`.
pub fn solve(args: &SolveArgs) -> Result<(), CliError> {
    robust_models::visit(&args.problem.model, Solve(args))?
}

/// `robust simulate <MODEL>`.
pub fn simulate(args: &SimulateArgs) -> Result<(), CliError> {
    robust_models::visit(&args.problem.model, Simulate(args))?
}

struct Solve<'a>(&'a SolveArgs);

impl ModelVisitor for Solve<'_> {
    type Output = Result<(), CliError>;

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Self::Output {
        let args = &self.0.problem;
        let (model, scenario, solution) = solve_problem(model, args)?;
        if let Some(path) = &args.json {
            SolveReport::new(&args.model, &model, &scenario, &solution).write_json(path)?;
            println!("report       {}", path.display());
        }
        if let Some(dir) = &args.out {
            let settings = monte_carlo_settings(&scenario, 12, 0, false);
            let evaluation = evaluate::run(&model, &scenario, &solution, &settings)?;
            for file in evaluate::figures::<M, NX, NU>(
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
        let (model, scenario, solution) = solve_problem(model, &args.problem)?;
        let settings = monte_carlo_settings(&scenario, args.samples, args.seed, args.saturate);
        let evaluation = if args.plant.is_empty() {
            evaluate::run(&model, &scenario, &solution, &settings)?
        } else {
            let disc =
                robust_core::derivatives::Discretization::new(scenario.integrator, scenario.dt)?;
            let plant = robust_models::plants::build(
                &args.problem.model,
                model.clone(),
                disc,
                &args.plant,
            )?;
            println!("plant        {}", plant.describe().join("; "));
            evaluate::run_on_plant(&plant, &model, &scenario, &solution, &settings)?
        };
        let label = match &solution.policy {
            Some(p) => format!("closed loop {}", p.name()),
            None => "closed loop W".to_string(),
        };
        evaluate::print_comparison::<M, NX, NU>(
            &mut std::io::stdout().lock(),
            &evaluation.comparison,
            &label,
        )?;
        if let Some(path) = &args.problem.json {
            let report = SimulationReport::new(
                &args.problem.model,
                &model,
                &scenario,
                &solution,
                &settings,
                &evaluation.tvlqr.gains,
                &evaluation.comparison,
            );
            report.write_json(path)?;
            println!("report       {}", path.display());
        }
        if let Some(dir) = &args.problem.out {
            for file in evaluate::figures::<M, NX, NU>(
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
    problem::print_summary(&mut std::io::stdout().lock(), &args.model, &solution)?;
    std::io::stdout().flush()?;
    Ok((model, scenario, solution))
}

/// The Monte Carlo of a scenario: its noise model, and with `saturate` its control bounds.
fn monte_carlo_settings(
    scenario: &Scenario,
    samples: usize,
    seed: u64,
    saturate: bool,
) -> MonteCarloSettings {
    MonteCarloSettings {
        samples,
        seed,
        noise: scenario.noise.clone(),
        saturation: if saturate {
            let lower = scenario.bounds.control_lower.clone();
            let upper = scenario.bounds.control_upper.clone();
            match (lower, upper) {
                (Some(lower), Some(upper)) => Saturation::Bounds { lower, upper },
                _ => Saturation::ModelBounds,
            }
        } else {
            Saturation::None
        },
        ..MonteCarloSettings::default()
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
