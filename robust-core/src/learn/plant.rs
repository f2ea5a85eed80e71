//! Plants: the system a policy is evaluated on and learned from, distinct from the model.
//!
//! In: a [`Model`] and its [`Discretization`] (the model itself is a plant, [`ModelPlant`]), or
//! a [`SimulatedPlant`]: the model with other parameter values, unmodelled effects added to
//! its continuous dynamics ([`Unmodelled`], e.g. Coulomb friction), an actuator that lags or
//! delays the commanded controls ([`Actuator`]), integrated in substeps, with the actuator's
//! state exposed in the model's states when the model carries it ([`ActuatorStates`]). Out: one step
//! `x_{k+1} = plant(x_k, u_k)` at a time through the [`Plant`] trait (defined in
//! [`crate::sim`], which runs its rollouts and Monte Carlo on any plant; re-exported here with
//! them: [`rollout`], [`monte_carlo`], [`compare`]): the same noise draws, policies, saturation
//! and statistics as on the model, so every policy sees the same draws.

use super::LearnError;
use crate::derivatives::Discretization;
use crate::model::{Model, ModelInfo};
pub use crate::sim::{
    ModelPlant, Plant, compare_on as compare, monte_carlo_on as monte_carlo, rollout_on as rollout,
};
use std::collections::VecDeque;
use std::sync::Arc;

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

/// Where a model that carries its actuator keeps the actuator's state, one index per control.
///
/// `applied[j]` is the state holding the lag's output for control `j` (what the model's
/// dynamics take as the applied control), `next_input[j]` the state holding the command that
/// enters the lag in the next control period (the oldest one in transit; with no delay, the
/// last command). A [`SimulatedPlant`] with them reads its actuator from those states at the
/// start of every step (so noise on them acts on the actuator), holds them through the
/// substeps (their derivatives in the model are replaced by the actuator's exact response)
/// and writes the actuator's state back into them at the end.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct ActuatorStates {
    /// Per control, the state index of the lag's output.
    pub applied: Vec<usize>,
    /// Per control, the state index of the command entering the lag next period.
    pub next_input: Vec<usize>,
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
    /// The states that carry the actuator's state, for a model that has them (`None`: the
    /// actuator is hidden from the model); set through [`SimulatedPlant::with_actuator_states`],
    /// which checks the indices.
    actuator_states: Option<ActuatorStates>,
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
            actuator_states: None,
        }
    }

    /// The plant of a model that carries its actuator's state in `states` (see
    /// [`ActuatorStates`]). Errors unless there is one index of each kind per control, all
    /// below the number of states and all distinct.
    pub fn with_actuator_states<const NX: usize, const NU: usize>(
        mut self,
        states: ActuatorStates,
    ) -> Result<Self, LearnError>
    where
        M: Model<NX, NU>,
    {
        let mut all: Vec<usize> = states
            .applied
            .iter()
            .chain(&states.next_input)
            .copied()
            .collect();
        all.sort_unstable();
        all.dedup();
        let valid = states.applied.len() == NU
            && states.next_input.len() == NU
            && all.len() == 2 * NU
            && all.iter().all(|&i| i < NX);
        if !valid {
            return Err(LearnError::ActuatorStates {
                states: NX,
                controls: NU,
                applied: states.applied,
                next_input: states.next_input,
            });
        }
        self.actuator_states = Some(states);
        Ok(self)
    }

    /// The states that carry the actuator's state, if the model has them.
    pub fn actuator_states(&self) -> Option<&ActuatorStates> {
        self.actuator_states.as_ref()
    }

    /// Whether the plant differs from `model` stepped by `disc` in its structure (effects,
    /// actuator or substeps; parameter values are not compared).
    pub fn has_structure(&self) -> bool {
        self.substeps > 1
            || !self.effects.is_empty()
            || self.actuator.lag > 0.0
            || self.actuator.delay > 0
            || self.actuator_states.is_some()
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
        if let Some(states) = &self.actuator_states {
            lines.push(format!(
                "actuator state in states {:?} (lag output) and {:?} (next input)",
                states.applied, states.next_input
            ));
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
        // The actuator's states are held through a substep: the actuator sets them.
        if let Some(states) = &self.actuator_states {
            for &i in states.applied.iter().chain(&states.next_input) {
                f[i] = 0.0;
            }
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
        if let Some(states) = &self.actuator_states {
            memory.load(states, self.actuator.delay, x);
        }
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
            state = match &self.actuator_states {
                // The model reads the applied control from its states; its control is the
                // command.
                Some(states) => {
                    for (j, &i) in states.applied.iter().enumerate() {
                        state[i] = applied[j];
                    }
                    self.integrate(&state, u, h)
                }
                None => self.integrate(&state, &applied, h),
            };
        }
        memory.applied = Some(applied);
        if let Some(states) = &self.actuator_states {
            memory.store(states, &mut state, u);
        }
        state
    }
}

impl<const NU: usize> ActuatorState<NU> {
    /// Take the actuator's state from the states `states` of `x`: the lag's output, and the
    /// oldest command in transit (filling the queue to `delay` commands with it at the start).
    fn load<const NX: usize>(&mut self, states: &ActuatorStates, delay: usize, x: &[f64; NX]) {
        let applied: [f64; NU] = std::array::from_fn(|j| x[states.applied[j]]);
        let next: [f64; NU] = std::array::from_fn(|j| x[states.next_input[j]]);
        self.applied = Some(applied);
        if delay == 0 {
            return;
        }
        match self.queue.front_mut() {
            Some(front) => *front = next,
            None => self.queue.extend(std::iter::repeat_n(next, delay)),
        }
    }

    /// Write the actuator's state into the states `states` of `x` (`u`, the last command, is
    /// the next input without a delay).
    fn store<const NX: usize>(&self, states: &ActuatorStates, x: &mut [f64; NX], u: &[f64; NU]) {
        let next = self.queue.front().unwrap_or(u);
        for j in 0..NU {
            if let Some(a) = self.applied {
                x[states.applied[j]] = a[j];
            }
            x[states.next_input[j]] = next[j];
        }
    }
}
