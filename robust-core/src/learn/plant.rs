//! Plants: the system a policy is evaluated on and learned from, distinct from the model.
//!
//! In: a [`Model`] and its [`Discretization`] (the model itself is a plant, [`ModelPlant`]), or
//! a [`SimulatedPlant`]: the model with other parameter values, unmodelled effects added to
//! its continuous dynamics ([`Unmodelled`], e.g. Coulomb friction), an actuator that lags or
//! delays the commanded controls ([`Actuator`]), integrated in substeps. Out: one step
//! `x_{k+1} = plant(x_k, u_k)` at a time through the [`Plant`] trait, and on top of it the
//! perturbed closed-loop rollouts and the seeded Monte Carlo of [`crate::sim`] run on the plant
//! ([`rollout`], [`monte_carlo`], [`compare`]): the same noise draws, policies, saturation and
//! statistics, so every policy sees the same draws.

use crate::derivatives::Discretization;
use crate::model::{Model, ModelInfo};
use crate::sim::{
    Comparison, ErrorStatistics, MonteCarlo, MonteCarloSettings, NoiseDraw, Policy, Rollout,
    SimError, check_trajectory,
};
use nalgebra::SVector;
use rayon::prelude::*;
use std::collections::VecDeque;
use std::sync::Arc;

/// A system stepped one control period at a time, possibly with a hidden state of its own.
///
/// The states and controls are the model's (same names, order and units); what happens inside
/// a step is the plant's business. A plant with memory (a lagging or delayed actuator) keeps it
/// in [`Plant::Memory`], created afresh for every rollout by [`Plant::start`].
pub trait Plant<const NX: usize, const NU: usize>: Send + Sync {
    /// The hidden state of one rollout (`()` for a memoryless plant).
    type Memory: Send;

    /// Names, units and bounds of the states and controls (those of the model).
    fn info(&self) -> &'static ModelInfo;

    /// A fresh hidden state for a rollout that starts at `x0`.
    fn start(&self, x0: &[f64; NX]) -> Self::Memory;

    /// The state one control period after `x` under the commanded control `u`.
    fn step(&self, memory: &mut Self::Memory, x: &[f64; NX], u: &[f64; NU]) -> [f64; NX];
}

/// The model itself as a plant: `x_{k+1} = F(x_k, u_k)` with the model's discretisation.
#[derive(Debug, Clone)]
pub struct ModelPlant<M> {
    /// The model.
    pub model: M,
    /// Its discretisation (the scenario's).
    pub disc: Discretization,
}

impl<M: Model<NX, NU>, const NX: usize, const NU: usize> Plant<NX, NU> for ModelPlant<M> {
    type Memory = ();

    fn info(&self) -> &'static ModelInfo {
        self.model.model_info()
    }

    fn start(&self, _x0: &[f64; NX]) {}

    fn step(&self, _memory: &mut (), x: &[f64; NX], u: &[f64; NU]) -> [f64; NX] {
        self.disc.step(&self.model, x, u)
    }
}

/// An effect the model leaves out, added to the plant's continuous dynamics `xdot`.
///
/// Written over slices so that one effect type serves a model whatever its sizes; `x` has the
/// model's states, `u` the controls the actuator applies, `xdot` the model's `f(x, u)` to add to.
pub trait Unmodelled: Send + Sync + std::fmt::Debug {
    /// A short description, e.g. `"Coulomb friction 0.02 N m on omega"`.
    fn describe(&self) -> String;

    /// Add the effect's contribution to `xdot` at `(x, u)`.
    fn add(&self, x: &[f64], u: &[f64], xdot: &mut [f64]);
}

/// How the plant's actuator turns the commanded controls into applied ones.
///
/// First the command is delayed by `delay` control periods (before the first command has gone
/// through, the actuator holds the first command), then it passes a first-order lag
/// `u_a' = (u_delayed - u_a) / lag` (integrated exactly over each substep), starting at rest at
/// the first command. The default applies the command at once.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Actuator {
    /// Time constant of the first-order lag in seconds (0: none).
    pub lag: f64,
    /// Transport delay in whole control periods (0: none).
    pub delay: usize,
}

/// The hidden state of a [`SimulatedPlant`] rollout: the actuator's.
#[derive(Debug, Clone, PartialEq)]
pub struct ActuatorState<const NU: usize> {
    /// Commands still in transit (oldest first), at most `delay` of them.
    queue: VecDeque<[f64; NU]>,
    /// The applied control of the lag (`None` before the first command).
    applied: Option<[f64; NU]>,
}

/// The model with other parameters, unmodelled effects and an actuator, integrated in substeps.
///
/// One step: the actuator delays and lags the command, and `xdot = f(x, u_a) + sum effects`
/// is integrated with the discretisation's rule over `substeps` equal substeps of the control
/// period. With no effects, a direct actuator and one substep it is the model itself.
#[derive(Debug, Clone)]
pub struct SimulatedPlant<M> {
    /// The model, with the plant's parameter values.
    pub model: M,
    /// The control period and integration rule of each substep.
    pub disc: Discretization,
    /// Substeps per control period (at least 1).
    pub substeps: usize,
    /// The actuator.
    pub actuator: Actuator,
    /// The unmodelled effects.
    pub effects: Vec<Arc<dyn Unmodelled>>,
}

impl<M> SimulatedPlant<M> {
    /// The model as a plant (no effects, direct actuator, one substep), to change from there.
    pub fn new(model: M, disc: Discretization) -> Self {
        Self {
            model,
            disc,
            substeps: 1,
            actuator: Actuator::default(),
            effects: Vec::new(),
        }
    }

    /// Whether the plant differs from `model` stepped by `disc` in its structure (effects,
    /// actuator or substeps; parameter values are not compared).
    pub fn has_structure(&self) -> bool {
        self.substeps > 1
            || !self.effects.is_empty()
            || self.actuator.lag > 0.0
            || self.actuator.delay > 0
    }

    /// One line per difference from the model's structure, for reports.
    pub fn describe(&self) -> Vec<String> {
        let mut lines: Vec<String> = self.effects.iter().map(|e| e.describe()).collect();
        if self.actuator.lag > 0.0 {
            lines.push(format!("actuator lag {} s", self.actuator.lag));
        }
        if self.actuator.delay > 0 {
            lines.push(format!("actuator delay {} steps", self.actuator.delay));
        }
        if self.substeps > 1 {
            lines.push(format!("{} substeps per control period", self.substeps));
        }
        lines
    }

    fn xdot<const NX: usize, const NU: usize>(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NX]
    where
        M: Model<NX, NU>,
    {
        let mut f = self.model.dynamics(x, u);
        for effect in &self.effects {
            effect.add(x, u, &mut f);
        }
        f
    }

    fn integrate<const NX: usize, const NU: usize>(
        &self,
        x: &[f64; NX],
        u: &[f64; NU],
        h: f64,
    ) -> [f64; NX]
    where
        M: Model<NX, NU>,
    {
        let axpy = |a: &[f64; NX], k: &[f64; NX], s: f64| std::array::from_fn(|i| a[i] + k[i] * s);
        match self.disc.integrator {
            crate::derivatives::Integrator::Euler => axpy(x, &self.xdot(x, u), h),
            crate::derivatives::Integrator::Rk4 => {
                let k1 = self.xdot(x, u);
                let k2 = self.xdot(&axpy(x, &k1, 0.5 * h), u);
                let k3 = self.xdot(&axpy(x, &k2, 0.5 * h), u);
                let k4 = self.xdot(&axpy(x, &k3, h), u);
                std::array::from_fn(|i| x[i] + (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]) * h / 6.0)
            }
        }
    }
}

impl<M: Model<NX, NU>, const NX: usize, const NU: usize> Plant<NX, NU> for SimulatedPlant<M> {
    type Memory = ActuatorState<NU>;

    fn info(&self) -> &'static ModelInfo {
        self.model.model_info()
    }

    fn start(&self, _x0: &[f64; NX]) -> ActuatorState<NU> {
        ActuatorState {
            queue: VecDeque::with_capacity(self.actuator.delay + 1),
            applied: None,
        }
    }

    fn step(&self, memory: &mut ActuatorState<NU>, x: &[f64; NX], u: &[f64; NU]) -> [f64; NX] {
        memory.queue.push_back(*u);
        // Before `delay` commands are in transit the oldest (the first) one is held.
        let delayed = if memory.queue.len() > self.actuator.delay {
            memory.queue.pop_front().unwrap_or(*u)
        } else {
            memory.queue.front().copied().unwrap_or(*u)
        };
        let substeps = self.substeps.max(1);
        let h = self.disc.dt / substeps as f64;
        let mut applied = memory.applied.unwrap_or(delayed);
        // The lag's exact decay over one substep (0 without a lag: the command at once).
        let keep = if self.actuator.lag > 0.0 {
            (-h / self.actuator.lag).exp()
        } else {
            0.0
        };
        let mut state = *x;
        for _ in 0..substeps {
            applied = std::array::from_fn(|j| delayed[j] + (applied[j] - delayed[j]) * keep);
            state = self.integrate(&state, &applied, h);
        }
        memory.applied = Some(applied);
        state
    }
}

/// One perturbed rollout of `policy` on `plant` along the nominal trajectory: the plant's
/// counterpart of [`crate::sim::rollout`] (same draw, policy and saturation semantics).
pub fn rollout<P: Plant<NX, NU>, const NX: usize, const NU: usize>(
    plant: &P,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    policy: &Policy<NX, NU>,
    draw: &NoiseDraw<NX>,
    saturation: &crate::sim::Saturation,
) -> Result<Rollout<NX, NU>, SimError> {
    crate::sim::check_rollout(states, controls, policy, draw)?;
    let bounds = saturation.resolve_for::<NU>(plant.info())?;
    Ok(rollout_checked(
        plant,
        states,
        controls,
        policy,
        draw,
        bounds.as_ref(),
    ))
}

fn rollout_checked<P: Plant<NX, NU>, const NX: usize, const NU: usize>(
    plant: &P,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    policy: &Policy<NX, NU>,
    draw: &NoiseDraw<NX>,
    bounds: Option<&[(f64, f64); NU]>,
) -> Rollout<NX, NU> {
    let n = controls.len();
    let mut x_hat: [f64; NX] = std::array::from_fn(|i| states[0][i] + draw.initial[i]);
    let mut out = Rollout {
        states: Vec::with_capacity(n + 1),
        controls: Vec::with_capacity(n),
    };
    if x_hat.iter().any(|v| !v.is_finite()) {
        return out;
    }
    let mut memory = plant.start(&x_hat);
    out.states.push(x_hat);
    for k in 0..n {
        let dx = SVector::<f64, NX>::from_fn(|i, _| x_hat[i] - states[k][i]);
        let mut u_hat = policy.control(k, &controls[k], &dx);
        if let Some(bounds) = bounds {
            for (u, (lo, hi)) in u_hat.iter_mut().zip(bounds) {
                *u = u.clamp(*lo, *hi);
            }
        }
        out.controls.push(u_hat);
        let next = plant.step(&mut memory, &x_hat, &u_hat);
        x_hat = std::array::from_fn(|i| next[i] + draw.process[k][i]);
        if x_hat.iter().any(|v| !v.is_finite()) {
            break;
        }
        out.states.push(x_hat);
    }
    out
}

/// The seeded Monte Carlo of every policy on `plant`, on the same noise draws: the plant's
/// counterpart of [`crate::sim::monte_carlo_with_progress`] (sample `i` uses the draw
/// [`NoiseDraw::draw`] gives for `(settings.seed, i)`; `progress` is called after each sample).
pub fn monte_carlo<P: Plant<NX, NU>, const NX: usize, const NU: usize>(
    plant: &P,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    policies: &[Policy<NX, NU>],
    settings: &MonteCarloSettings,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<MonteCarlo<NX, NU>>, SimError> {
    let n = check_trajectory(states, controls)?;
    if policies.is_empty() {
        return Err(SimError::NoPolicies);
    }
    for policy in policies {
        policy.validate(n)?;
    }
    settings.validate(NX)?;
    let bounds = settings.saturation.resolve_for::<NU>(plant.info())?;
    let run = || -> Result<Vec<MonteCarlo<NX, NU>>, SimError> {
        let samples = (0..settings.samples)
            .into_par_iter()
            .map(|i| {
                let draw = NoiseDraw::<NX>::draw(settings, i, n)?;
                let rollouts: Vec<Rollout<NX, NU>> = policies
                    .iter()
                    .map(|p| rollout_checked(plant, states, controls, p, &draw, bounds.as_ref()))
                    .collect();
                progress();
                Ok(rollouts)
            })
            .collect::<Result<Vec<_>, SimError>>()?;
        Ok((0..policies.len())
            .map(|p| summarise(samples.iter().map(|s| &s[p]), states, settings))
            .collect())
    };
    if settings.threads == 0 {
        run()
    } else {
        rayon::ThreadPoolBuilder::new()
            .num_threads(settings.threads)
            .build()
            .map_err(|e| SimError::ThreadPool {
                threads: settings.threads,
                message: e.to_string(),
            })?
            .install(run)
    }
}

/// The statistics of one policy's rollouts (in sample order).
fn summarise<'a, const NX: usize, const NU: usize>(
    rollouts: impl Iterator<Item = &'a Rollout<NX, NU>>,
    states: &[[f64; NX]],
    settings: &MonteCarloSettings,
) -> MonteCarlo<NX, NU> {
    let mut errors = Vec::new();
    let mut samples = Vec::new();
    for (i, r) in rollouts.enumerate() {
        errors.push(
            r.states
                .iter()
                .zip(states)
                .map(|(xh, x)| std::array::from_fn(|j| xh[j] - x[j]))
                .collect::<Vec<[f64; NX]>>(),
        );
        if i < settings.keep_samples {
            samples.push(r.clone());
        }
    }
    MonteCarlo {
        statistics: ErrorStatistics::from_errors(&errors, states.len()),
        diverged: errors.iter().filter(|e| e.len() < states.len()).count(),
        samples,
    }
}

/// The paper's comparison on `plant`: `closed_loop` against open loop and the TVLQR gains,
/// on the same noise draws (the plant's counterpart of [`crate::sim::compare_policy`]).
pub fn compare<P: Plant<NX, NU>, const NX: usize, const NU: usize>(
    plant: &P,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    closed_loop: &Policy<NX, NU>,
    tvlqr_gains: &[nalgebra::SMatrix<f64, NU, NX>],
    settings: &MonteCarloSettings,
    progress: &(dyn Fn() + Sync),
) -> Result<Comparison<NX, NU>, SimError> {
    let policies = [
        closed_loop.clone(),
        Policy::OpenLoop,
        Policy::TimeVarying(tvlqr_gains.to_vec()),
    ];
    let mut results =
        monte_carlo(plant, states, controls, &policies, settings, progress)?.into_iter();
    match (results.next(), results.next(), results.next()) {
        (Some(closed_loop), Some(open_loop), Some(tvlqr)) => Ok(Comparison {
            closed_loop,
            open_loop,
            tvlqr,
        }),
        // monte_carlo returns one result per policy.
        _ => Err(SimError::NoPolicies),
    }
}
