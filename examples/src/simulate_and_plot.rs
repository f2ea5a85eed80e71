//! A built-in robot solved, then simulated: the optimised gain against open loop and TVLQR.
//!
//! In: an output folder and [`Options`] (horizon, samples, seed, saturation). Out: in the folder,
//! the solve report `solve.json`, the simulation report `simulation.json` and the three figures
//! (`state_space`, `controls`, `errors`, SVG and PNG); returned, an [`Outcome`] with the mean
//! final tracking error of each policy.

use crate::{ExampleError, create_dir};
use robust_core::Model;
use robust_core::derivatives::Discretization;
use robust_core::ipm::{Settings, Silent};
use robust_core::lqr::{self, LqrWeights};
use robust_core::plot::{self, FigureData};
use robust_core::report::{SimulationReport, SolveReport, status_name};
use robust_core::sim::{self, MonteCarloSettings, Saturation};
use robust_core::transcription;
use robust_models::Pendulum;
use std::path::{Path, PathBuf};

/// What to run.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// Number of stages; the duration stays the paper's 4 s, so fewer stages mean longer steps.
    pub horizon: usize,
    /// Monte Carlo samples.
    pub samples: usize,
    /// Seed of the noise draws.
    pub seed: u64,
    /// Whether the applied controls are clipped to the torque limit.
    pub saturate: bool,
}

impl Default for Options {
    /// The paper's pendulum: 120 stages, 300 samples, seed 0, no saturation.
    fn default() -> Self {
        Self {
            horizon: 120,
            samples: 300,
            seed: 0,
            saturate: false,
        }
    }
}

/// The result of a run.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    /// The solver's status in snake case, e.g. `"optimal"`.
    pub status: String,
    /// The objective at the solution.
    pub objective: f64,
    /// The gain `W` (one row of two entries for the pendulum).
    pub gain: [f64; 2],
    /// Mean final `|x_hat_N - x_N|` with `W`, open loop and TVLQR, in that order.
    pub final_error: [f64; 3],
    /// The files written.
    pub files: Vec<PathBuf>,
}

/// Solves the paper's pendulum, runs the Monte Carlo of the three policies on the same noise
/// draws, and writes the reports and figures into `dir` (created if missing).
pub fn run(dir: &Path, options: &Options) -> Result<Outcome, ExampleError> {
    create_dir(dir)?;
    let model = Pendulum::default();
    let mut scenario = robust_models::scenarios::default_scenario("pendulum")
        .ok_or_else(|| ExampleError::Mismatch("no default pendulum scenario".into()))?;
    let duration = scenario.dt * scenario.horizon as f64;
    scenario.horizon = options.horizon;
    scenario.dt = duration / options.horizon.max(1) as f64;

    let solution =
        transcription::solve_trajectory(&model, &scenario, &Settings::default(), &mut Silent)?;
    let status = status_name(solution.status);

    // TVLQR along the solved trajectory, weighted by the scenario's stage costs.
    let resolved = scenario.resolve::<2, 1>(Pendulum::info())?;
    let disc = Discretization::new(scenario.integrator, scenario.dt)?;
    let weights = LqrWeights {
        q: resolved.q,
        r: resolved.r,
        q_n: resolved.q,
    };
    let tvlqr = lqr::tvlqr(
        &model,
        &disc,
        &solution.states,
        &solution.controls,
        &weights,
    )?;

    let settings = MonteCarloSettings {
        samples: options.samples,
        seed: options.seed,
        noise: scenario.noise.clone(),
        saturation: if options.saturate {
            Saturation::Bounds {
                lower: resolved.u_lower.to_vec(),
                upper: resolved.u_upper.to_vec(),
            }
        } else {
            Saturation::None
        },
        keep_samples: 12,
        ..MonteCarloSettings::default()
    };
    let comparison = sim::compare(
        &model,
        &disc,
        &solution.states,
        &solution.controls,
        &solution.gain,
        &tvlqr.gains,
        &settings,
        &|| {},
    )?;

    let mut files = vec![dir.join("solve.json"), dir.join("simulation.json")];
    SolveReport::new("pendulum", &model, &scenario, &solution).write_json(&files[0])?;
    let simulation_report = SimulationReport::new(
        "pendulum",
        &model,
        &scenario,
        &solution,
        &settings,
        &tvlqr.gains,
        &comparison,
    );
    simulation_report.write_json(&files[1])?;

    let data = FigureData::new(
        Pendulum::info(),
        scenario.dt,
        &solution.states,
        &solution.controls,
        &solution.gain,
        &tvlqr.gains,
        &comparison,
        settings.samples,
    )
    .with_control_bounds(&resolved.u_lower, &resolved.u_upper);
    files.extend(plot::write_all(&data, dir)?);

    let final_mean =
        |m: &sim::MonteCarlo<2, 1>| m.statistics.norm.mean.last().copied().unwrap_or(f64::NAN);
    Ok(Outcome {
        status,
        objective: solution.objective,
        gain: [solution.gain[(0, 0)], solution.gain[(0, 1)]],
        final_error: [
            final_mean(&comparison.closed_loop),
            final_mean(&comparison.open_loop),
            final_mean(&comparison.tvlqr),
        ],
        files,
    })
}
