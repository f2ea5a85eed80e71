//! The closed-loop evaluation of a solved trajectory, shared by the command line, the Python
//! package and [`crate::sweep`]: the TVLQR baseline along the trajectory and the seeded Monte
//! Carlo of the optimised policy against open loop and TVLQR on the same noise draws; and a
//! tuned TVLQR ([`tuned_tvlqr`]), so that "beats TVLQR" can mean beating a tuned one.
//!
//! In: a model, its scenario, the solution and the Monte Carlo settings. Out: an
//! [`Evaluation`], or an [`EvaluateError`] naming the step that refused its input.

use crate::Model;
use crate::derivatives::{Discretization, DiscretizationError};
use crate::lqr::{self, LqrError, LqrWeights, TuneError, TunedTvlqr, Tvlqr, WeightGrid};
use crate::sim::{
    self, Comparison, ModelPlant, MonteCarlo, MonteCarloSettings, Plant, Saturation, SimError,
};
use crate::transcription::{Scenario, TrajectorySolution};
use thiserror::Error;

/// Everything the evaluation produced.
#[derive(Debug, Clone)]
pub struct Evaluation<const NX: usize, const NU: usize> {
    /// The TVLQR baseline along the solved trajectory.
    pub tvlqr: Tvlqr<NX, NU>,
    /// The three policies on the same noise draws.
    pub comparison: Comparison<NX, NU>,
}

/// Why an evaluation could not be run.
#[derive(Debug, Error)]
pub enum EvaluateError {
    /// The scenario's time step.
    #[error(transparent)]
    Discretization(#[from] DiscretizationError),
    /// The TVLQR baseline could not be computed.
    #[error("TVLQR baseline: {0}")]
    Lqr(#[from] LqrError),
    /// The Monte Carlo refused its input.
    #[error(transparent)]
    Simulation(#[from] SimError),
    /// The tuned TVLQR could not be found.
    #[error("tuned TVLQR: {0}")]
    Tune(#[from] TuneError),
}

/// TVLQR weights from the scenario's stage costs where they are definite, else identities.
pub fn lqr_weights<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    scenario: &Scenario,
) -> LqrWeights<NX, NU> {
    let fallback = LqrWeights::<NX, NU>::default();
    let Ok(resolved) = scenario.resolve::<NX, NU>(model.model_info()) else {
        return fallback;
    };
    let weights = LqrWeights {
        q: resolved.q,
        r: resolved.r,
        q_n: if resolved.qn.amax() > 0.0 {
            resolved.qn
        } else {
            resolved.q
        },
    };
    if weights.validate().is_ok() {
        weights
    } else {
        fallback
    }
}

/// The Monte Carlo of a scenario: `samples` rollouts seeded by `seed` under the scenario's
/// noise model; with `saturate`, the applied controls are clipped to the scenario's control
/// bounds (the model's where the scenario has none).
pub fn monte_carlo_settings(
    scenario: &Scenario,
    samples: usize,
    seed: u64,
    saturate: bool,
) -> MonteCarloSettings {
    let bounds = &scenario.bounds;
    let saturation = match (saturate, &bounds.control_lower, &bounds.control_upper) {
        (false, _, _) => Saturation::None,
        (true, Some(lower), Some(upper)) => Saturation::Bounds {
            lower: lower.clone(),
            upper: upper.clone(),
        },
        (true, _, _) => Saturation::ModelBounds,
    };
    MonteCarloSettings {
        samples,
        seed,
        noise: scenario.noise.clone(),
        saturation,
        ..MonteCarloSettings::default()
    }
}

/// TVLQR along the solved trajectory and the Monte Carlo of the three policies; `progress` is
/// called once per finished rollout.
pub fn run<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    scenario: &Scenario,
    solution: &TrajectorySolution<NX, NU>,
    settings: &MonteCarloSettings,
    progress: &(dyn Fn() + Sync),
) -> Result<Evaluation<NX, NU>, EvaluateError> {
    let disc = Discretization::new(scenario.integrator, scenario.dt)?;
    let plant = ModelPlant {
        model: model.clone(),
        disc,
    };
    run_on(&plant, model, scenario, solution, settings, progress)
}

/// [`run`] with the Monte Carlo on `plant` instead of the model (TVLQR still on the model, as
/// the controller would have it).
pub fn run_on<P, M, const NX: usize, const NU: usize>(
    plant: &P,
    model: &M,
    scenario: &Scenario,
    solution: &TrajectorySolution<NX, NU>,
    settings: &MonteCarloSettings,
    progress: &(dyn Fn() + Sync),
) -> Result<Evaluation<NX, NU>, EvaluateError>
where
    P: Plant<NX, NU>,
    M: Model<NX, NU>,
{
    let disc = Discretization::new(scenario.integrator, scenario.dt)?;
    let tvlqr = lqr::tvlqr(
        model,
        &disc,
        &solution.states,
        &solution.controls,
        &lqr_weights(model, scenario),
    )?;
    let comparison = sim::compare_on(
        plant,
        &solution.states,
        &solution.controls,
        &closed_loop(solution),
        &tvlqr.gains,
        settings,
        progress,
    )?;
    Ok(Evaluation { tvlqr, comparison })
}

/// The optimised policy of a solution: its constant gain, or the solved policy class.
pub fn closed_loop<const NX: usize, const NU: usize>(
    solution: &TrajectorySolution<NX, NU>,
) -> sim::Policy<NX, NU> {
    match &solution.policy {
        Some(p) => sim::Policy::Parametric(p.clone()),
        None => sim::Policy::Constant(solution.gain),
    }
}

/// The tuning draws of [`tuned_tvlqr`] use the evaluation's seed plus this, so that within a
/// run the weights are never chosen on the draws they are evaluated on.
pub const TUNING_SEED_OFFSET: u64 = 0x9E37_79B9_7F4A_7C15;

/// TVLQR with the tuned weights, and its Monte Carlo on the evaluation draws.
#[derive(Debug, Clone)]
pub struct TunedBaseline<const NX: usize, const NU: usize> {
    /// The grid point that tracked best on the tuning draws, with its gains.
    pub tuned: TunedTvlqr<NX, NU>,
    /// The seed of the tuning draws.
    pub tuning_seed: u64,
    /// Its rollouts on the evaluation draws (`settings`, the same as the comparison's).
    pub monte_carlo: MonteCarlo<NX, NU>,
}

/// TVLQR along the solved trajectory with the weights of `grid` (scalings of the scenario's,
/// [`lqr_weights`]) that give the lowest mean final error on tuning draws of their own (seed
/// `settings.seed + TUNING_SEED_OFFSET`), then its Monte Carlo on the evaluation draws of
/// `settings`.
pub fn tuned_tvlqr<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    scenario: &Scenario,
    solution: &TrajectorySolution<NX, NU>,
    settings: &MonteCarloSettings,
    grid: &WeightGrid,
) -> Result<TunedBaseline<NX, NU>, EvaluateError> {
    let disc = Discretization::new(scenario.integrator, scenario.dt)?;
    let (states, controls) = (&solution.states, &solution.controls);
    let tuning = MonteCarloSettings {
        seed: settings.seed.wrapping_add(TUNING_SEED_OFFSET),
        keep_samples: 0,
        ..settings.clone()
    };
    let base = lqr_weights(model, scenario);
    let tuned = lqr::tune(model, &disc, states, controls, &base, grid, &tuning)?;
    let policy = sim::Policy::TimeVarying(tuned.tvlqr.gains.clone());
    let monte_carlo = sim::monte_carlo(model, &disc, states, controls, &[policy], settings)?
        .pop()
        .ok_or(SimError::NoPolicies)?;
    Ok(TunedBaseline {
        tuned,
        tuning_seed: tuning.seed,
        monte_carlo,
    })
}
