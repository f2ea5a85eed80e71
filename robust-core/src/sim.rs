//! Closed-loop simulation and seeded Monte Carlo evaluation of feedback policies.
//!
//! In: a [`Model`] and a [`Discretization`] (or any [`Plant`]: the `_on` functions run the
//! same rollouts on a system other than the model), a nominal trajectory (`N + 1` states, `N` controls),
//! one or more [`Policy`]s (the optimised constant gain `W`, open loop, time-varying LQR, any
//! [`crate::policy::PolicyClass`] through [`Policy::Parametric`]) and
//! [`MonteCarloSettings`] (noise model, seed, sample count, saturation). Out: the perturbed
//! rollouts `u_hat_k = u_k + K_k (x_hat_k - x_k)`, `x_hat_{k+1} = F(x_hat_k, u_hat_k) + w_k`
//! (deviations are actual minus nominal, as in the robust term) and per-step statistics of the
//! tracking error `|x_hat_k - x_k|`, per state and in the Euclidean norm.
//!
//! Every policy of one Monte Carlo run sees the *same* noise draws. Sample `i` draws its noise
//! from a ChaCha8 stream chosen by `(seed, i)`, so the result does not depend on how rayon
//! schedules the samples over threads.

use crate::derivatives::Discretization;
use crate::model::{Model, ModelInfo};
use crate::noise::NoiseError;
pub use crate::noise::NoiseModel;
use nalgebra::{SMatrix, SVector};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Errors from bad simulation input.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimError {
    /// The nominal trajectory has no controls.
    #[error("the nominal trajectory is empty: it needs at least one control and two states")]
    EmptyTrajectory,
    /// `states.len() != controls.len() + 1`.
    #[error(
        "the nominal trajectory has {states} states and {controls} controls; N controls need N + 1 states"
    )]
    LengthMismatch {
        /// Number of nominal states given.
        states: usize,
        /// Number of nominal controls given.
        controls: usize,
    },
    /// A NaN or infinite number in the input.
    #[error("{what} is not finite at index {index}")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Index of the offending row (stage) or entry.
        index: usize,
    },
    /// A Monte Carlo run with zero samples.
    #[error("the number of Monte Carlo samples must be positive")]
    NoSamples,
    /// A noise model or offset whose length is not the number of states.
    #[error("{what} has {got} entries but the model has {expected} states")]
    Dimension {
        /// Which input.
        what: &'static str,
        /// The model's number of states.
        expected: usize,
        /// The number given.
        got: usize,
    },
    /// A negative or non-finite noise half-width or variance.
    #[error("{what}: entry {index} must be finite and non-negative, got {value}")]
    InvalidNoise {
        /// Which noise model.
        what: &'static str,
        /// The state index.
        index: usize,
        /// The value given.
        value: f64,
    },
    /// A time-varying policy whose number of gains is not the horizon.
    #[error("the time-varying policy has {got} gains but the horizon is N = {expected}")]
    GainCount {
        /// The horizon `N`.
        expected: usize,
        /// The number of gains given.
        got: usize,
    },
    /// A parametric policy built for a nominal trajectory of another length.
    #[error("the parametric policy tracks {got} stages but the horizon is N = {expected}")]
    PolicyHorizon {
        /// The horizon `N`.
        expected: usize,
        /// The stages of the policy's nominal trajectory.
        got: usize,
    },
    /// A noise draw whose number of steps is not the horizon.
    #[error("the noise draw has {got} steps but the horizon is N = {expected}")]
    DrawLength {
        /// The horizon `N`.
        expected: usize,
        /// The number of process-noise vectors given.
        got: usize,
    },
    /// Saturation bounds whose length is not the number of controls.
    #[error("{what} have {got} entries but the model has {expected} controls")]
    ControlDimension {
        /// Which input.
        what: &'static str,
        /// The model's number of controls.
        expected: usize,
        /// The number given.
        got: usize,
    },
    /// A saturation interval that is empty or NaN.
    #[error("saturation bounds of control {index} are invalid: [{lower}, {upper}]")]
    InvalidBounds {
        /// The control index.
        index: usize,
        /// Lower bound given.
        lower: f64,
        /// Upper bound given.
        upper: f64,
    },
    /// No policy to simulate.
    #[error("at least one policy is needed")]
    NoPolicies,
    /// The dedicated thread pool could not be built.
    #[error("cannot build a thread pool of {threads} threads: {message}")]
    ThreadPool {
        /// Threads asked for.
        threads: usize,
        /// The reason rayon gave.
        message: String,
    },
}

impl From<NoiseError> for SimError {
    fn from(e: NoiseError) -> Self {
        match e {
            NoiseError::Dimension {
                what,
                expected,
                got,
            } => SimError::Dimension {
                what,
                expected,
                got,
            },
            NoiseError::Invalid { what, index, value } => {
                SimError::InvalidNoise { what, index, value }
            }
        }
    }
}

/// How a control deviation is computed from the state deviation `dx = x_hat - x`.
#[derive(Debug, Clone, PartialEq)]
pub enum Policy<const NX: usize, const NU: usize> {
    /// `u_hat_k = u_k`: no feedback.
    OpenLoop,
    /// `u_hat_k = u_k + W dx_k` with one time-invariant gain (the optimised `W`).
    Constant(SMatrix<f64, NU, NX>),
    /// `u_hat_k = u_k + K_k dx_k`, one gain per stage `k = 0..N-1` (e.g. time-varying LQR).
    TimeVarying(Vec<SMatrix<f64, NU, NX>>),
    /// `u_hat_k = u_k + pi(theta, theta_k, x_k, dx_k)`: any [`crate::policy::PolicyClass`] with
    /// its parameters and the nominal states it tracks (possibly nonlinear in `dx`).
    Parametric(crate::policy::ParametricPolicy<NX, NU>),
}

impl<const NX: usize, const NU: usize> Policy<NX, NU> {
    /// The feedback gain used at stage `k` (`None` for open loop or past the last stage, and
    /// for a parametric policy, whose linearisation is [`crate::policy::ParametricPolicy::gain`]).
    pub fn gain(&self, k: usize) -> Option<&SMatrix<f64, NU, NX>> {
        match self {
            Policy::OpenLoop | Policy::Parametric(_) => None,
            Policy::Constant(w) => Some(w),
            Policy::TimeVarying(gains) => gains.get(k),
        }
    }

    /// The control at stage `k` for the nominal control `u` and the state deviation `dx`.
    pub fn control(&self, k: usize, u: &[f64; NU], dx: &SVector<f64, NX>) -> [f64; NU] {
        if let Policy::Parametric(p) = self {
            let du = p.feedback(k, dx);
            return std::array::from_fn(|j| u[j] + du[j]);
        }
        match self.gain(k) {
            None => *u,
            Some(gain) => {
                let du = gain * dx;
                std::array::from_fn(|j| u[j] + du[j])
            }
        }
    }

    /// Check the policy against a horizon of `n` stages.
    pub fn validate(&self, n: usize) -> Result<(), SimError> {
        match self {
            Policy::OpenLoop => Ok(()),
            Policy::Constant(w) => check_matrix(w, "the feedback gain", 0),
            Policy::TimeVarying(gains) => {
                if gains.len() != n {
                    return Err(SimError::GainCount {
                        expected: n,
                        got: gains.len(),
                    });
                }
                gains
                    .iter()
                    .enumerate()
                    .try_for_each(|(k, g)| check_matrix(g, "the time-varying gains", k))
            }
            // Its parameters and contract were checked when it was built.
            Policy::Parametric(p) if p.horizon() != n => Err(SimError::PolicyHorizon {
                expected: n,
                got: p.horizon(),
            }),
            Policy::Parametric(_) => Ok(()),
        }
    }
}

fn check_matrix<const R: usize, const C: usize>(
    m: &SMatrix<f64, R, C>,
    what: &'static str,
    index: usize,
) -> Result<(), SimError> {
    if m.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(SimError::NonFinite { what, index })
    }
}

/// Control saturation: `u_hat` clipped to `[lower, upper]` before it is applied.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Saturation {
    /// No clipping.
    #[default]
    None,
    /// Clip to the model's control bounds ([`crate::model::ModelInfo::controls`]; infinite
    /// bounds do not clip).
    ModelBounds,
    /// Clip to these bounds, one per control (e.g. a scenario's `|u| <= 1.7`).
    Bounds {
        /// Lower bounds.
        lower: Vec<f64>,
        /// Upper bounds.
        upper: Vec<f64>,
    },
}

impl Saturation {
    /// The bounds per control for a model `M`, or `None` when nothing is clipped.
    pub fn resolve<M: Model<NX, NU>, const NX: usize, const NU: usize>(
        &self,
    ) -> Result<Option<[(f64, f64); NU]>, SimError> {
        self.resolve_for::<NU>(M::info())
    }

    /// The bounds per control for a model described by `info` (see [`Model::model_info`]), or
    /// `None` when nothing is clipped.
    pub fn resolve_for<const NU: usize>(
        &self,
        info: &crate::model::ModelInfo,
    ) -> Result<Option<[(f64, f64); NU]>, SimError> {
        let (lower, upper): (Vec<f64>, Vec<f64>) = match self {
            Saturation::None => return Ok(None),
            Saturation::ModelBounds => info.controls.iter().map(|c| (c.lower, c.upper)).unzip(),
            Saturation::Bounds { lower, upper } => (lower.clone(), upper.clone()),
        };
        for v in [&lower, &upper] {
            if v.len() != NU {
                return Err(SimError::ControlDimension {
                    what: "the saturation bounds",
                    expected: NU,
                    got: v.len(),
                });
            }
        }
        // `clamp` needs lower <= upper and no NaN.
        let valid = |j: usize| lower[j].partial_cmp(&upper[j]).is_some_and(|o| o.is_le());
        if let Some(index) = (0..NU).find(|&j| !valid(j)) {
            return Err(SimError::InvalidBounds {
                index,
                lower: lower[index],
                upper: upper[index],
            });
        }
        Ok(Some(std::array::from_fn(|j| (lower[j], upper[j]))))
    }
}

/// Settings of a Monte Carlo run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MonteCarloSettings {
    /// Number of noisy rollouts (positive). Default 12, as in the paper.
    pub samples: usize,
    /// Seed of the noise; sample `i` uses the ChaCha8 stream `i` of this seed. Default 0.
    pub seed: u64,
    /// Process noise `w_k` added after every step. Default none.
    pub noise: NoiseModel,
    /// Random perturbation of the initial state, drawn once per sample. Default none.
    pub initial_noise: NoiseModel,
    /// Fixed offset of the initial state, `x_hat_0 = x_0 + offset (+ initial noise)`.
    /// Default none.
    pub initial_offset: Option<Vec<f64>>,
    /// Whether and where controls are clipped before they are applied. Default none.
    pub saturation: Saturation,
    /// How many rollouts (the first ones) to keep for plotting; statistics use all. Default 100.
    pub keep_samples: usize,
    /// Threads of a dedicated pool; 0 (the default) uses rayon's global pool.
    pub threads: usize,
}

impl Default for MonteCarloSettings {
    fn default() -> Self {
        Self {
            samples: 12,
            seed: 0,
            noise: NoiseModel::None,
            initial_noise: NoiseModel::None,
            initial_offset: None,
            saturation: Saturation::None,
            keep_samples: 100,
            threads: 0,
        }
    }
}

impl MonteCarloSettings {
    /// Check the settings against a model with `nx` states.
    pub fn validate(&self, nx: usize) -> Result<(), SimError> {
        if self.samples == 0 {
            return Err(SimError::NoSamples);
        }
        self.noise.validate(nx, "the process noise")?;
        self.initial_noise.validate(nx, "the initial-state noise")?;
        if let Some(offset) = &self.initial_offset {
            if offset.len() != nx {
                return Err(SimError::Dimension {
                    what: "the initial-state offset",
                    expected: nx,
                    got: offset.len(),
                });
            }
            if let Some(index) = offset.iter().position(|v| !v.is_finite()) {
                return Err(SimError::NonFinite {
                    what: "the initial-state offset",
                    index,
                });
            }
        }
        Ok(())
    }
}

/// The noise of one sample: the initial perturbation and one process-noise vector per step.
#[derive(Debug, Clone, PartialEq)]
pub struct NoiseDraw<const NX: usize> {
    /// `x_hat_0 - x_0`.
    pub initial: [f64; NX],
    /// `w_k` for `k = 0..N-1`.
    pub process: Vec<[f64; NX]>,
}

impl<const NX: usize> NoiseDraw<NX> {
    /// No perturbation at all over `n` steps.
    pub fn zero(n: usize) -> Self {
        Self {
            initial: [0.0; NX],
            process: vec![[0.0; NX]; n],
        }
    }

    /// The draw of sample `index` for a horizon of `n` steps: a pure function of
    /// `(settings.seed, index)`, the same one [`monte_carlo`] uses for that sample.
    pub fn draw(settings: &MonteCarloSettings, index: usize, n: usize) -> Result<Self, SimError> {
        settings.validate(NX)?;
        Ok(Self::draw_checked(settings, index, n))
    }

    /// [`NoiseDraw::draw`] for settings already validated against `NX` states.
    fn draw_checked(settings: &MonteCarloSettings, index: usize, n: usize) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(settings.seed);
        rng.set_stream(index as u64);
        let mut initial: [f64; NX] = settings.initial_noise.sample(&mut rng);
        if let Some(offset) = &settings.initial_offset {
            for (v, o) in initial.iter_mut().zip(offset) {
                *v += o;
            }
        }
        let process = (0..n).map(|_| settings.noise.sample(&mut rng)).collect();
        Self { initial, process }
    }
}

/// One simulated trajectory.
#[derive(Debug, Clone, PartialEq)]
pub struct Rollout<const NX: usize, const NU: usize> {
    /// `x_hat_0 ..`: `N + 1` states, fewer when the rollout diverged (a state became NaN or
    /// infinite; the rollout stops at the last finite state).
    pub states: Vec<[f64; NX]>,
    /// The controls applied (after saturation), one per step taken.
    pub controls: Vec<[f64; NU]>,
}

impl<const NX: usize, const NU: usize> Rollout<NX, NU> {
    /// Whether the rollout stopped before the end of the horizon.
    pub fn diverged(&self) -> bool {
        self.states.len() == self.controls.len()
    }
}

/// Check a nominal trajectory: lengths and finiteness. Returns the horizon `N`.
pub fn check_trajectory<const NX: usize, const NU: usize>(
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
) -> Result<usize, SimError> {
    if controls.is_empty() {
        return Err(SimError::EmptyTrajectory);
    }
    if states.len() != controls.len() + 1 {
        return Err(SimError::LengthMismatch {
            states: states.len(),
            controls: controls.len(),
        });
    }
    if let Some(index) = states.iter().position(|x| x.iter().any(|v| !v.is_finite())) {
        return Err(SimError::NonFinite {
            what: "the nominal states",
            index,
        });
    }
    if let Some(index) = controls
        .iter()
        .position(|u| u.iter().any(|v| !v.is_finite()))
    {
        return Err(SimError::NonFinite {
            what: "the nominal controls",
            index,
        });
    }
    Ok(controls.len())
}

/// Checks one rollout's input: the trajectory's lengths, the policy against the horizon, one
/// finite process draw per step and a finite initial draw. Returns the horizon `N`.
fn check_rollout<const NX: usize, const NU: usize>(
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    policy: &Policy<NX, NU>,
    draw: &NoiseDraw<NX>,
) -> Result<usize, SimError> {
    let n = check_trajectory(states, controls)?;
    policy.validate(n)?;
    if draw.process.len() != n {
        return Err(SimError::DrawLength {
            expected: n,
            got: draw.process.len(),
        });
    }
    let finite = |v: &[f64; NX]| v.iter().all(|x| x.is_finite());
    if let Some(index) = std::iter::once(&draw.initial)
        .chain(&draw.process)
        .position(|v| !finite(v))
    {
        return Err(SimError::NonFinite {
            what: "the noise draw (initial, then process steps)",
            index,
        });
    }
    Ok(n)
}

/// A system stepped one control period at a time, possibly with a hidden state of its own:
/// what the rollouts and the Monte Carlo run on. The model itself is one ([`ModelPlant`]);
/// [`crate::learn::SimulatedPlant`] is a model with effects it leaves out.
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

impl<M: Clone> ModelPlant<M> {
    /// The plant of the functions that take a model and its discretisation (a model is a
    /// handful of parameters, cheap to copy).
    fn of(model: &M, disc: &Discretization) -> Self {
        ModelPlant {
            model: model.clone(),
            disc: *disc,
        }
    }
}

/// Simulate one perturbed rollout of `policy` along the nominal trajectory.
///
/// `x_hat_0 = x_0 + draw.initial`; for `k = 0..N-1`: `u_hat_k = policy(k, u_k, x_hat_k - x_k)`,
/// clipped as `saturation` says, and `x_hat_{k+1} = F(x_hat_k, u_hat_k) + draw.process[k]`.
pub fn rollout<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    policy: &Policy<NX, NU>,
    draw: &NoiseDraw<NX>,
    saturation: &Saturation,
) -> Result<Rollout<NX, NU>, SimError> {
    let plant = ModelPlant::of(model, disc);
    rollout_on(&plant, states, controls, policy, draw, saturation)
}

/// [`rollout`] on `plant`: its step in the place of `F`, its memory started at `x_hat_0`.
pub fn rollout_on<P: Plant<NX, NU>, const NX: usize, const NU: usize>(
    plant: &P,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    policy: &Policy<NX, NU>,
    draw: &NoiseDraw<NX>,
    saturation: &Saturation,
) -> Result<Rollout<NX, NU>, SimError> {
    check_rollout(states, controls, policy, draw)?;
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

/// Summary statistics of one set of values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Arithmetic mean.
    pub mean: f64,
    /// Sample standard deviation (divisor `n - 1`; 0 for one value).
    pub std: f64,
    /// 5 % quantile.
    pub q05: f64,
    /// 25 % quantile.
    pub q25: f64,
    /// Median.
    pub q50: f64,
    /// 75 % quantile.
    pub q75: f64,
    /// 95 % quantile.
    pub q95: f64,
}

/// Mean, sample standard deviation and quantiles of `values`.
///
/// Quantiles interpolate linearly between order statistics (the `(n - 1) p` rule, NumPy's
/// default). With no values every field is NaN.
pub fn summarize(values: &[f64]) -> Summary {
    let n = values.len();
    if n == 0 {
        return Summary {
            mean: f64::NAN,
            std: f64::NAN,
            q05: f64::NAN,
            q25: f64::NAN,
            q50: f64::NAN,
            q75: f64::NAN,
            q95: f64::NAN,
        };
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let std = if n > 1 {
        (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let quantile = |p: f64| {
        let h = (n - 1) as f64 * p;
        let lo = h.floor() as usize;
        let hi = (lo + 1).min(n - 1);
        sorted[lo] + (h - lo as f64) * (sorted[hi] - sorted[lo])
    };
    Summary {
        mean,
        std,
        q05: quantile(0.05),
        q25: quantile(0.25),
        q50: quantile(0.5),
        q75: quantile(0.75),
        q95: quantile(0.95),
    }
}

/// Statistics over time: one entry per step `k = 0..N` in every vector.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Series {
    /// Mean per step.
    pub mean: Vec<f64>,
    /// Sample standard deviation per step.
    pub std: Vec<f64>,
    /// 5 % quantile per step.
    pub q05: Vec<f64>,
    /// 25 % quantile per step.
    pub q25: Vec<f64>,
    /// Median per step.
    pub q50: Vec<f64>,
    /// 75 % quantile per step.
    pub q75: Vec<f64>,
    /// 95 % quantile per step.
    pub q95: Vec<f64>,
}

impl Series {
    fn push(&mut self, s: Summary) {
        self.mean.push(s.mean);
        self.std.push(s.std);
        self.q05.push(s.q05);
        self.q25.push(s.q25);
        self.q50.push(s.q50);
        self.q75.push(s.q75);
        self.q95.push(s.q95);
    }
}

/// Per-step statistics of the tracking error of one policy.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct ErrorStatistics {
    /// Samples still finite at each step (all of them unless some diverged).
    pub count: Vec<usize>,
    /// Of the Euclidean norm `|x_hat_k - x_k|`.
    pub norm: Series,
    /// Of `|x_hat_k,i - x_k,i|`, one series per state `i`.
    pub states: Vec<Series>,
}

impl ErrorStatistics {
    /// Statistics from the error vectors `x_hat_k - x_k` of every sample (a sample may stop
    /// early; it then counts only for the steps it reached). `steps` is `N + 1`.
    pub fn from_errors<const NX: usize>(errors: &[Vec<[f64; NX]>], steps: usize) -> Self {
        // Steps are independent: summarise them in parallel, then assemble in order.
        let per_step: Vec<(usize, Summary, Vec<Summary>)> = (0..steps)
            .into_par_iter()
            .map(|k| {
                let at_k: Vec<&[f64; NX]> = errors.iter().filter_map(|e| e.get(k)).collect();
                let norms: Vec<f64> = at_k
                    .iter()
                    .map(|e| e.iter().map(|v| v * v).sum::<f64>().sqrt())
                    .collect();
                let states = (0..NX)
                    .map(|i| {
                        let values: Vec<f64> = at_k.iter().map(|e| e[i].abs()).collect();
                        summarize(&values)
                    })
                    .collect();
                (at_k.len(), summarize(&norms), states)
            })
            .collect();
        let mut out = ErrorStatistics {
            count: Vec::with_capacity(steps),
            norm: Series::default(),
            states: vec![Series::default(); NX],
        };
        for (count, norm, states) in per_step {
            out.count.push(count);
            out.norm.push(norm);
            for (series, s) in out.states.iter_mut().zip(states) {
                series.push(s);
            }
        }
        out
    }
}

/// The outcome of a Monte Carlo run for one policy.
#[derive(Debug, Clone, PartialEq)]
pub struct MonteCarlo<const NX: usize, const NU: usize> {
    /// Per-step error statistics over all samples.
    pub statistics: ErrorStatistics,
    /// The first [`MonteCarloSettings::keep_samples`] rollouts.
    pub samples: Vec<Rollout<NX, NU>>,
    /// How many rollouts diverged (a state became NaN or infinite).
    pub diverged: usize,
}

impl<const NX: usize, const NU: usize> MonteCarlo<NX, NU> {
    /// Mean over the samples of the final error norm `|x_hat_N - x_N|` (NaN when no sample
    /// reached the end).
    pub fn final_error(&self) -> f64 {
        self.statistics
            .norm
            .mean
            .last()
            .copied()
            .unwrap_or(f64::NAN)
    }

    /// Mean over the samples of `|x_hat_N,i - x_N,i|`, per state `i`.
    pub fn final_state_errors(&self) -> Vec<f64> {
        self.statistics
            .states
            .iter()
            .map(|s| s.mean.last().copied().unwrap_or(f64::NAN))
            .collect()
    }
}

/// Run the Monte Carlo for every policy on the same noise draws.
///
/// Returns one [`MonteCarlo`] per policy, in order. Deterministic for given settings, whatever
/// the number of threads.
pub fn monte_carlo<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    policies: &[Policy<NX, NU>],
    settings: &MonteCarloSettings,
) -> Result<Vec<MonteCarlo<NX, NU>>, SimError> {
    monte_carlo_with_progress(model, disc, states, controls, policies, settings, &|| {})
}

/// [`monte_carlo`], calling `progress` once after each sample (from any thread).
pub fn monte_carlo_with_progress<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    policies: &[Policy<NX, NU>],
    settings: &MonteCarloSettings,
    progress: &(dyn Fn() + Sync),
) -> Result<Vec<MonteCarlo<NX, NU>>, SimError> {
    let plant = ModelPlant::of(model, disc);
    monte_carlo_on(&plant, states, controls, policies, settings, progress)
}

/// [`monte_carlo_with_progress`] on `plant`: the same draws (sample `i` uses the draw
/// [`NoiseDraw::draw`] gives for `(settings.seed, i)`), policies, saturation and statistics.
pub fn monte_carlo_on<P: Plant<NX, NU>, const NX: usize, const NU: usize>(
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
    // One entry per sample: for each policy its error vectors and, for kept samples, the rollout.
    type Sample<const NX: usize, const NU: usize> = Vec<(Vec<[f64; NX]>, Option<Rollout<NX, NU>>)>;
    let run = || -> Vec<MonteCarlo<NX, NU>> {
        let samples: Vec<Sample<NX, NU>> = (0..settings.samples)
            .into_par_iter()
            .map(|i| {
                let draw = NoiseDraw::<NX>::draw_checked(settings, i, n);
                let per_policy = policies
                    .iter()
                    .map(|policy| {
                        let r = rollout_checked(
                            plant,
                            states,
                            controls,
                            policy,
                            &draw,
                            bounds.as_ref(),
                        );
                        let errors = r
                            .states
                            .iter()
                            .zip(states)
                            .map(|(xh, x)| std::array::from_fn(|j| xh[j] - x[j]))
                            .collect();
                        (errors, (i < settings.keep_samples).then_some(r))
                    })
                    .collect();
                progress();
                per_policy
            })
            .collect();
        // Regroup sample-major results by policy.
        let mut errors: Vec<Vec<Vec<[f64; NX]>>> =
            vec![Vec::with_capacity(samples.len()); policies.len()];
        let mut kept: Vec<Vec<Rollout<NX, NU>>> = vec![Vec::new(); policies.len()];
        for sample in samples {
            for (p, (e, r)) in sample.into_iter().enumerate() {
                errors[p].push(e);
                kept[p].extend(r);
            }
        }
        errors
            .into_iter()
            .zip(kept)
            .map(|(e, samples)| MonteCarlo {
                statistics: ErrorStatistics::from_errors(&e, n + 1),
                diverged: e.iter().filter(|e| e.len() < n + 1).count(),
                samples,
            })
            .collect()
    };
    if settings.threads == 0 {
        Ok(run())
    } else {
        Ok(rayon::ThreadPoolBuilder::new()
            .num_threads(settings.threads)
            .build()
            .map_err(|e| SimError::ThreadPool {
                threads: settings.threads,
                message: e.to_string(),
            })?
            .install(run))
    }
}

/// The tracking error of one policy's Monte Carlo in four numbers (a table row of `robust
/// simulate` and of a sweep's points).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ErrorSummary {
    /// Mean over the samples of `|x_hat_N - x_N|`.
    pub final_mean: f64,
    /// Its standard deviation.
    pub final_std: f64,
    /// The mean `|x_hat_k - x_k|` averaged over the steps.
    pub mean: f64,
    /// Rollouts that diverged.
    pub diverged: usize,
}

impl ErrorSummary {
    /// The summary of a Monte Carlo (NaN where no sample reached a step).
    pub fn of<const NX: usize, const NU: usize>(mc: &MonteCarlo<NX, NU>) -> Self {
        let norm = &mc.statistics.norm;
        let last = norm.mean.len().saturating_sub(1);
        let finite: Vec<f64> = norm
            .mean
            .iter()
            .copied()
            .filter(|v| v.is_finite())
            .collect();
        ErrorSummary {
            final_mean: mc.final_error(),
            final_std: norm.std.get(last).copied().unwrap_or(f64::NAN),
            mean: finite.iter().sum::<f64>() / finite.len().max(1) as f64,
            diverged: mc.diverged,
        }
    }
}

/// The paper's comparison: the optimised gain against open loop and TVLQR on the same noise.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison<const NX: usize, const NU: usize> {
    /// `u_hat = u_k + W dx` with the optimised constant gain (or the policy given to
    /// [`compare_policy`]).
    pub closed_loop: MonteCarlo<NX, NU>,
    /// `u_hat = u_k`.
    pub open_loop: MonteCarlo<NX, NU>,
    /// `u_hat = u_k + K_k dx` with the time-varying LQR gains.
    pub tvlqr: MonteCarlo<NX, NU>,
}

/// Run [`monte_carlo`] for the constant gain `w`, open loop and the TVLQR gains.
pub fn compare<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    w: &SMatrix<f64, NU, NX>,
    tvlqr_gains: &[SMatrix<f64, NU, NX>],
    settings: &MonteCarloSettings,
    progress: &(dyn Fn() + Sync),
) -> Result<Comparison<NX, NU>, SimError> {
    compare_policy(
        model,
        disc,
        states,
        controls,
        &Policy::Constant(*w),
        tvlqr_gains,
        settings,
        progress,
    )
}

/// [`compare`] with any policy in the place of the constant gain (its result is
/// [`Comparison::closed_loop`]).
pub fn compare_policy<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    closed_loop: &Policy<NX, NU>,
    tvlqr_gains: &[SMatrix<f64, NU, NX>],
    settings: &MonteCarloSettings,
    progress: &(dyn Fn() + Sync),
) -> Result<Comparison<NX, NU>, SimError> {
    let plant = ModelPlant::of(model, disc);
    compare_on(
        &plant,
        states,
        controls,
        closed_loop,
        tvlqr_gains,
        settings,
        progress,
    )
}

/// [`compare_policy`] on `plant` (the TVLQR gains computed on the model, as the controller
/// would be).
pub fn compare_on<P: Plant<NX, NU>, const NX: usize, const NU: usize>(
    plant: &P,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    closed_loop: &Policy<NX, NU>,
    tvlqr_gains: &[SMatrix<f64, NU, NX>],
    settings: &MonteCarloSettings,
    progress: &(dyn Fn() + Sync),
) -> Result<Comparison<NX, NU>, SimError> {
    let policies = [
        closed_loop.clone(),
        Policy::OpenLoop,
        Policy::TimeVarying(tvlqr_gains.to_vec()),
    ];
    let mut results =
        monte_carlo_on(plant, states, controls, &policies, settings, progress)?.into_iter();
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
