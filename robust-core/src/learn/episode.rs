//! The learning loop: solve, run the policy on the plant, learn the residual, solve again.
//!
//! In: the nominal [`Model`], a [`Plant`], a [`Scenario`] with its solver [`Settings`], and
//! [`LearnSettings`] (episodes, rollouts per episode, the Gaussian process, the confidence `c`,
//! the evaluation's Monte Carlo). Out: one [`EpisodeOutcome`] per episode (its [`Episode`]
//! record, the solution, the evaluation on the plant, the `S_k` it was solved with) and the last
//! [`ResidualModel`] with all the data ([`Learned`]).
//!
//! Episode 0 solves the scenario on the nominal model with the scenario's `S`. Episode
//! `e >= 1` runs [`LearnSettings::rollouts`] noisy rollouts of episode `e - 1`'s policy on the
//! plant (noise seed `data_seed + e`), adds each rollout's transitions while it stays within
//! [`LearnSettings::tube`] to the data, fits one Gaussian process per state to the residuals,
//! and solves again on the [`ResidualModel`], starting from the previous trajectory and gain,
//! with `S_k = (c^2 Sigma_k)^-1` along the previous trajectory in the robust term's `S_stages`
//! (the propagated form takes `S_0` for `E_0` and the mean of `c^2 Sigma_k` as its `Sigma_w`),
//! inside the [`TrustRegion`] when [`LearnSettings::trust_region`] is set, and with the gain
//! kept when [`LearnSettings::keep_gain`] is. Every episode is evaluated on the plant on the
//! same seeded draws ([`LearnSettings::evaluation`]): the optimised policy, open loop, and
//! TVLQR on the episode's model. A re-solve that does not converge (neither optimal nor
//! acceptable) is not deployed unless [`LearnSettings::deploy_unconverged`]: the last deployed
//! policy stays on the plant for the next rollouts and the next re-solve's start, and the
//! episode's record says so ([`Episode::deployed`]) and carries that policy's errors.

use super::LearnError;
use super::gp::GpSettings;
use super::plant::{self, Plant};
use super::residual::{MeanDerivatives, ResidualModel, Transitions};
use super::trust::TrustRegion;
use crate::derivatives::Discretization;
use crate::ipm::{Observer, Settings, Solution};
use crate::lqr::{self, LqrWeights};
use crate::model::Model;
use crate::sim::{Comparison, MonteCarloSettings, NoiseModel, Policy, Rollout};
use crate::transcription::{
    self, NoConstraints, RobustForm, Scenario, TrajectoryGuess, TrajectorySolution, Weight,
};
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Settings of the learning loop.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnSettings {
    /// Learning episodes after episode 0. Default 3.
    pub episodes: usize,
    /// Rollouts on the plant per learning episode (at least 1). Default 20.
    pub rollouts: usize,
    /// `c` of `S_k = (c^2 Sigma_k)^-1`: the ellipsoid's radius in predictive standard
    /// deviations. Default 2.
    pub confidence: f64,
    /// Added to `c^2 Sigma_k` on the diagonal, so `S_k` stays finite where a state's residual
    /// has no variance. Default `1e-12`.
    pub variance_floor: f64,
    /// The Gaussian processes. Default: [`GpSettings::default`] with the length scales at
    /// least [`LOOP_MIN_LENGTH_SCALE`].
    pub gp: GpSettings,
    /// The evaluation of every episode on the plant (the same draws each time); its noise and
    /// saturation also drive the data rollouts.
    pub evaluation: MonteCarloSettings,
    /// Seed of the data rollouts: episode `e` uses `data_seed + e`. Default 1000.
    pub data_seed: u64,
    /// The learned mean's derivatives in the solves. Default [`MeanDerivatives::ThirdOrder`].
    pub mean_derivatives: MeanDerivatives,
    /// Take `Sigma_k` from processes that also see the previous command `u_{k-1}`
    /// ([`ResidualModel::with_history_covariance`]). Default `false`.
    pub history_covariance: bool,
    /// Weight `rho` of the [`TrustRegion`] around the previous trajectory in the re-solves
    /// (0: none). Not applied to scenarios with expression costs or path constraints.
    /// Default 0.
    pub trust_region: f64,
    /// A rollout's transitions enter the data while its deviation stays within `tube` times
    /// the scenario's deviation ellipsoid (`dx^T S dx <= tube^2`): the steps of a policy
    /// that is losing the trajectory would set the processes' scales. Default 10.
    pub tube: f64,
    /// Re-solve only the trajectory on the learned model and keep episode 0's gain (the
    /// robust form off in the re-solves; `S_k` is still learned and recorded). For the
    /// constant gain only. Default `false`.
    pub keep_gain: bool,
    /// Deploy every re-solve, converged or not. By default (`false`) a re-solve whose status
    /// is neither optimal nor acceptable is not deployed: its episode's rollouts and
    /// evaluation run the last deployed policy, and the next re-solve starts from it.
    pub deploy_unconverged: bool,
}

/// What the loop does between solves, for progress displays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Running the rollouts that collect data.
    Rollouts,
    /// Fitting the Gaussian processes on this many transitions.
    Fit(usize),
    /// Solving the trajectory problem.
    Solve,
    /// Evaluating on the plant.
    Evaluate,
}

/// Observes the loop: the solver's log of every solve, the phases, the finished episodes.
pub trait LearnObserver<const NX: usize, const NU: usize> {
    /// The observer of the solves (the solver's iteration log).
    fn solver(&mut self) -> &mut dyn Observer;
    /// A phase of `episode` begins.
    fn phase(&mut self, episode: usize, phase: Phase) {
        let _ = (episode, phase);
    }
    /// An episode is finished.
    fn episode(&mut self, outcome: &EpisodeOutcome<NX, NU>) {
        let _ = outcome;
    }
}

/// One episode's record: the solve and the final tracking errors on the plant.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    /// `0` for the nominal solve, then `1..`.
    pub episode: usize,
    /// The solver's status (snake case, e.g. `optimal`).
    pub status: String,
    /// Whether this episode's solution is the policy on the plant: episode 0's always, a
    /// re-solve's when it converged (or [`LearnSettings::deploy_unconverged`]). When not, the
    /// errors below are those of the last deployed policy, which stays on the plant.
    pub deployed: bool,
    /// Solver iterations.
    pub iterations: usize,
    /// The objective at the solution.
    pub objective: f64,
    /// The gain `W` as rows.
    pub gain: Vec<Vec<f64>>,
    /// Mean final tracking error `|x_hat_N - x_N|` of the deployed policy on the plant.
    pub closed_loop_final_error: f64,
    /// The same for open loop.
    pub open_loop_final_error: f64,
    /// The same for TVLQR on the episode's model.
    pub tvlqr_final_error: f64,
    /// Mean final error `|x_hat_N,i - x_N,i|` of each state `i` for the deployed policy.
    pub closed_loop_final_state_errors: Vec<f64>,
    /// The same for open loop.
    pub open_loop_final_state_errors: Vec<f64>,
    /// The same for TVLQR.
    pub tvlqr_final_state_errors: Vec<f64>,
    /// Transitions the residual was fitted on (0 in episode 0).
    pub data_points: usize,
    /// The fitted kernel of each state's residual process, in state order (empty in episode
    /// 0): its length scales over `(x, u)` say how fast the learned mean may bend.
    #[serde(default)]
    pub kernels: Vec<super::Kernel>,
    /// Seconds of the Gaussian-process fit (0 in episode 0).
    pub fit_seconds: f64,
    /// Seconds of the solve.
    pub solve_seconds: f64,
}

/// Everything one episode produced.
#[derive(Debug, Clone)]
pub struct EpisodeOutcome<const NX: usize, const NU: usize> {
    /// The record.
    pub record: Episode,
    /// The solve (deployed or not: [`Episode::deployed`]).
    pub solution: TrajectorySolution<NX, NU>,
    /// The three policies of the deployed solution on the plant.
    pub comparison: Comparison<NX, NU>,
    /// The `S_k` the solve used (`None` in episode 0: the scenario's).
    pub s_stages: Option<Vec<Weight>>,
}

impl<const NX: usize, const NU: usize> EpisodeOutcome<NX, NU> {
    /// An episode's outcome, recorded as deployed with no data points (the loop sets both).
    fn new(
        episode: usize,
        solution: TrajectorySolution<NX, NU>,
        comparison: Comparison<NX, NU>,
        s_stages: Option<Vec<Weight>>,
        fit_seconds: f64,
    ) -> Self {
        let record = Episode {
            episode,
            status: crate::report::status_name(solution.status),
            deployed: true,
            iterations: solution.iterations,
            objective: solution.objective,
            gain: crate::report::matrix_rows(&solution.gain),
            closed_loop_final_error: comparison.closed_loop.final_error(),
            open_loop_final_error: comparison.open_loop.final_error(),
            tvlqr_final_error: comparison.tvlqr.final_error(),
            closed_loop_final_state_errors: comparison.closed_loop.final_state_errors(),
            open_loop_final_state_errors: comparison.open_loop.final_state_errors(),
            tvlqr_final_state_errors: comparison.tvlqr.final_state_errors(),
            data_points: 0,
            kernels: Vec::new(),
            fit_seconds,
            solve_seconds: solution.solve_seconds,
        };
        Self {
            record,
            solution,
            comparison,
            s_stages,
        }
    }
}

/// The loop's result.
#[derive(Debug, Clone)]
pub struct Learned<M, const NX: usize, const NU: usize> {
    /// Every episode, from 0.
    pub episodes: Vec<EpisodeOutcome<NX, NU>>,
    /// The last residual model (`None` without learning episodes).
    pub model: Option<ResidualModel<M>>,
    /// All transitions collected on the plant.
    pub data: Transitions<NX, NU>,
}

/// The loop's floor on the processes' length scales, in standard deviations of each input
/// ([`GpSettings::min_length_scale`]; a plain fit's default is 0.01): the solver takes the
/// learned mean's Hessian, and on residuals that are mostly noise the likelihood alone picks
/// length scales a tenth of the data's spread, a mean whose re-solves fail
/// (`docs/learning.md`).
pub const LOOP_MIN_LENGTH_SCALE: f64 = 1.0;

impl LearnSettings {
    /// Defaults, with the evaluation's Monte Carlo given: the processes' length scales at
    /// least [`LOOP_MIN_LENGTH_SCALE`], the mean's derivatives [`MeanDerivatives::ThirdOrder`]
    /// (the exact ones the solver takes, without the kernel sum over dual numbers).
    pub fn new(evaluation: MonteCarloSettings) -> Self {
        Self {
            episodes: 3,
            rollouts: 20,
            confidence: 2.0,
            variance_floor: 1e-12,
            gp: GpSettings {
                min_length_scale: LOOP_MIN_LENGTH_SCALE,
                ..GpSettings::default()
            },
            evaluation,
            data_seed: 1000,
            mean_derivatives: MeanDerivatives::ThirdOrder,
            history_covariance: false,
            trust_region: 0.0,
            tube: 10.0,
            keep_gain: false,
            deploy_unconverged: false,
        }
    }

    fn validate<const NX: usize>(&self) -> Result<(), LearnError> {
        if self.rollouts == 0 && self.episodes > 0 {
            return Err(LearnError::NoRollouts);
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        let region_ok = self.trust_region.is_finite() && self.trust_region >= 0.0;
        if !(region_ok && positive(self.tube)) {
            return Err(LearnError::Region {
                trust_region: self.trust_region,
                tube: self.tube,
            });
        }
        if !positive(self.confidence) || !positive(self.variance_floor) {
            return Err(LearnError::Scale {
                confidence: self.confidence,
                floor: self.variance_floor,
            });
        }
        self.gp.validate()?;
        Ok(self.evaluation.validate(NX)?)
    }
}

/// Run the loop (see the module documentation); `lqr` weighs the TVLQR baseline.
pub fn run<M, P, const NX: usize, const NU: usize>(
    model: &M,
    plant: &P,
    scenario: &Scenario,
    solver: &Settings,
    settings: &LearnSettings,
    lqr: &LqrWeights<NX, NU>,
    observer: &mut dyn LearnObserver<NX, NU>,
) -> Result<Learned<M, NX, NU>, LearnError>
where
    M: Model<NX, NU>,
    P: Plant<NX, NU>,
{
    settings.validate::<NX>()?;
    scenario.validate(NX, NU)?;
    if settings.keep_gain && scenario.has_policy_class() {
        return Err(LearnError::KeepGainWithPolicy);
    }
    let robust_re_solves = !settings.keep_gain && scenario.robust.form != RobustForm::Off;
    if settings.mean_derivatives == MeanDerivatives::FirstOrder && robust_re_solves {
        return Err(LearnError::FirstOrderMeanWithRobustTerm);
    }
    let disc = Discretization::new(scenario.integrator, scenario.dt)?;
    let step = Step {
        plant,
        solver,
        settings,
        lqr,
        s: scenario
            .robust
            .s
            .as_ref()
            .map_or_else(SMatrix::identity, |w| w.matrix()),
    };
    observer.phase(0, Phase::Solve);
    let solution = step.solve(model, scenario, None, None, observer)?;
    observer.phase(0, Phase::Evaluate);
    let comparison = step.evaluate(model, scenario, &solution)?;
    // The policy on the plant: the rollouts run it and the re-solves start from it.
    let mut deployed = EpisodeOutcome::new(0, solution, comparison, None, 0.0);
    observer.episode(&deployed);
    let mut episodes = vec![deployed.clone()];
    let mut data = Transitions::new();
    let mut learned = None;
    for e in 1..=settings.episodes {
        observer.phase(e, Phase::Rollouts);
        step.collect(&deployed, e, &mut data)?;
        observer.phase(e, Phase::Fit(data.len()));
        let start = Instant::now();
        let mut residual = ResidualModel::fit(model.clone(), &disc, &data, &settings.gp)?
            .with_mean_derivatives(settings.mean_derivatives);
        if settings.history_covariance {
            residual = residual.with_history_covariance(&disc, &data, &settings.gp)?;
        }
        let fit_seconds = start.elapsed().as_secs_f64();
        let prev = &deployed.solution;
        let s_stages = residual.s_stages(
            &prev.states,
            &prev.controls,
            settings.confidence,
            settings.variance_floor,
        )?;
        let next = learned_scenario(scenario, prev, &s_stages, settings.keep_gain);
        observer.phase(e, Phase::Solve);
        let trust = (settings.trust_region > 0.0).then(|| {
            TrustRegion::new(
                &prev.states,
                &prev.controls,
                residual.gps(),
                settings.trust_region,
            )
        });
        // The previous solve's variables and multipliers start the re-solve where the two
        // programs share their layout (the constant gain, its robust form kept): restarted
        // from the trajectory and gain alone, at the default barrier and with the ellipsoids
        // at Sigma_w, the propagated form of ball-and-beam-servo does not even come back to
        // the nominal model's optimum.
        let start = (!settings.keep_gain && !scenario.has_policy_class()).then_some(&prev.ipm);
        let solution = step.solve(&residual, &next, trust, start, observer)?;
        let deploy = settings.deploy_unconverged || solution.status.is_success();
        let comparison = if deploy {
            observer.phase(e, Phase::Evaluate);
            step.evaluate(&residual, &next, &solution)?
        } else {
            // The last deployed policy stays on the plant: its evaluation is this episode's.
            deployed.comparison.clone()
        };
        let mut outcome = EpisodeOutcome::new(e, solution, comparison, Some(s_stages), fit_seconds);
        outcome.record.deployed = deploy;
        outcome.record.data_points = data.len();
        outcome.record.kernels = residual
            .gps()
            .iter()
            .map(|gp| gp.kernel().clone())
            .collect();
        observer.episode(&outcome);
        if outcome.record.deployed {
            deployed = outcome.clone();
        }
        episodes.push(outcome);
        learned = Some(residual);
    }
    Ok(Learned {
        episodes,
        model: learned,
        data,
    })
}

/// The scenario of a learning episode: started at the previous solution, with the learned
/// ellipsoids (and, for the propagated form, the learned noise covariance).
fn learned_scenario<const NX: usize, const NU: usize>(
    scenario: &Scenario,
    prev: &TrajectorySolution<NX, NU>,
    s_stages: &[Weight],
    keep_gain: bool,
) -> Scenario {
    let mut next = scenario.clone();
    next.initial_guess.trajectory = TrajectoryGuess::Given {
        states: prev.states.iter().map(|x| x.to_vec()).collect(),
        controls: prev.controls.iter().map(|u| u.to_vec()).collect(),
    };
    next.initial_guess.gain = Some(crate::report::matrix_rows(&prev.gain));
    if keep_gain {
        // Without a robust term the gain stays at its initial value, the previous one.
        next.robust.form = RobustForm::Off;
        return next;
    }
    if next.robust.form == RobustForm::Propagated {
        // Sigma_w = mean_k c^2 Sigma_k, from S_k's inverse diagonal.
        let n = s_stages.len().max(1) as f64;
        let mut variance = vec![0.0; NX];
        for s in s_stages {
            if let Weight::Diagonal(d) = s {
                for (v, di) in variance.iter_mut().zip(d) {
                    *v += 1.0 / di / n;
                }
            }
        }
        next.noise = NoiseModel::Gaussian { variance };
    }
    next.robust.s_stages = Some(s_stages.to_vec());
    next
}

/// What every episode shares.
struct Step<'a, P, const NX: usize, const NU: usize> {
    plant: &'a P,
    solver: &'a Settings,
    settings: &'a LearnSettings,
    lqr: &'a LqrWeights<NX, NU>,
    /// The scenario's `S`, the metric of the data tube.
    s: SMatrix<f64, NX, NX>,
}

impl<P: Plant<NX, NU>, const NX: usize, const NU: usize> Step<'_, P, NX, NU> {
    /// Solve `scenario` on `model`, inside the trust region if one is given, started at the
    /// primal-dual point `start` if one is given (a program of the same layout).
    fn solve<N: Model<NX, NU>>(
        &self,
        model: &N,
        scenario: &Scenario,
        trust: Option<TrustRegion<NX, NU>>,
        start: Option<&Solution>,
        observer: &mut dyn LearnObserver<NX, NU>,
    ) -> Result<TrajectorySolution<NX, NU>, LearnError> {
        let sampled = scenario.worst_case_samples.is_some();
        let warm =
            start.map(|s| transcription::warm_settings(self.solver, s.warm_start(), sampled));
        let solver = warm.as_ref().unwrap_or(self.solver);
        Ok(match trust {
            Some(trust) if scenario.path.is_empty() && scenario.stage_cost.is_none() => {
                transcription::solve_trajectory_with(
                    model,
                    scenario,
                    trust,
                    NoConstraints,
                    solver,
                    observer.solver(),
                )?
            }
            _ => transcription::solve_trajectory(model, scenario, solver, observer.solver())?,
        })
    }

    /// The solution's policy, open loop and TVLQR on `model` along it, on the plant.
    fn evaluate<N: Model<NX, NU>>(
        &self,
        model: &N,
        scenario: &Scenario,
        solution: &TrajectorySolution<NX, NU>,
    ) -> Result<Comparison<NX, NU>, LearnError> {
        let disc = Discretization::new(scenario.integrator, scenario.dt)?;
        let tvlqr = lqr::tvlqr(model, &disc, &solution.states, &solution.controls, self.lqr)?;
        Ok(plant::compare(
            self.plant,
            &solution.states,
            &solution.controls,
            &policy_of(solution),
            &tvlqr.gains,
            &self.settings.evaluation,
            &|| {},
        )?)
    }

    /// Episode `e`'s data: rollouts of the deployed policy on the plant, added to `data`.
    fn collect(
        &self,
        previous: &EpisodeOutcome<NX, NU>,
        e: usize,
        data: &mut Transitions<NX, NU>,
    ) -> Result<(), LearnError> {
        let settings = MonteCarloSettings {
            samples: self.settings.rollouts,
            seed: self.settings.data_seed.wrapping_add(e as u64),
            keep_samples: self.settings.rollouts,
            ..self.settings.evaluation.clone()
        };
        let s = &previous.solution;
        let runs = plant::monte_carlo(
            self.plant,
            &s.states,
            &s.controls,
            &[policy_of(s)],
            &settings,
            &|| {},
        )?;
        // A rollout that loses the trajectory ends far outside the tube the policy tracks
        // (states of 1e100 and more before a NaN); its steps there would set the processes'
        // output scales.
        for run in &runs {
            for rollout in &run.samples {
                data.push_rollout(&self.within_tube(rollout, &s.states));
            }
        }
        Ok(())
    }

    /// The rollout up to its first state outside the tube around `nominal`.
    fn within_tube(&self, rollout: &Rollout<NX, NU>, nominal: &[[f64; NX]]) -> Rollout<NX, NU> {
        let tube2 = self.settings.tube * self.settings.tube;
        let inside = rollout
            .states
            .iter()
            .zip(nominal)
            .take_while(|(x, xn)| {
                let dx = SVector::<f64, NX>::from_fn(|i, _| x[i] - xn[i]);
                (dx.transpose() * self.s * dx)[0] <= tube2
            })
            .count();
        Rollout {
            states: rollout.states[..inside].to_vec(),
            controls: rollout.controls[..inside.saturating_sub(1).min(rollout.controls.len())]
                .to_vec(),
        }
    }
}

/// The optimised policy of a solution: its policy class, or the constant gain.
fn policy_of<const NX: usize, const NU: usize>(s: &TrajectorySolution<NX, NU>) -> Policy<NX, NU> {
    match &s.policy {
        Some(p) => Policy::Parametric(p.clone()),
        None => Policy::Constant(s.gain),
    }
}

/// The mean final error norm of `mc` (NaN when no sample reached the end): [`MonteCarlo::final_error`](crate::sim::MonteCarlo::final_error).
pub fn final_error<const NX: usize, const NU: usize>(mc: &crate::sim::MonteCarlo<NX, NU>) -> f64 {
    mc.final_error()
}
