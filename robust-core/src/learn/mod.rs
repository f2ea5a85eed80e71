//! Learning the model's error from a plant: plants, Gaussian processes, the learning loop.
//!
//! In: a nominal [`crate::Model`] and a [`Plant`] that differs from it (another parameter
//! value, unmodelled friction, a lagging or delayed actuator; or a real system's logged
//! [`Transitions`]). Out: the [`ResidualModel`] (the model plus the posterior mean of one
//! [`gp::Gp`] per state fitted to the residuals `x_{k+1} - F(x_k, u_k)`), the ellipsoids
//! `S_k = (c^2 Sigma_k)^-1` from its predictive covariance for the robust term's `S_stages`,
//! and the loop [`run`] that alternates solving, running the policy on the plant and refitting,
//! with one [`Episode`] record per episode.
//!
//! The pieces, each usable alone:
//!
//! * [`plant`]: the [`Plant`] trait, the model as a plant ([`ModelPlant`]), a
//!   [`SimulatedPlant`], and closed-loop rollouts and Monte Carlo on a plant;
//! * [`gp`]: the Gaussian process (ARD squared-exponential kernel, marginal-likelihood fit, a
//!   sparse predictor), its mean generic over the scalar;
//! * [`residual`]: transitions, residuals and the semi-parametric model;
//! * [`trust`]: the trust region that keeps a re-solve near the data;
//! * [`episode`]: the loop.
//!
//! Data from a real system go in as [`Transitions`]; out come the residual model (a
//! [`crate::Model`], for the solver, TVLQR and simulation) and the ellipsoids for the robust term:
//!
//! ```
//! use robust_core::derivatives::{Discretization, Integrator};
//! use robust_core::learn::{GpSettings, ResidualModel, Transitions};
//! use robust_core::Model;
//! use robust_models::Pendulum;
//!
//! let disc = Discretization::new(Integrator::Euler, 0.05)?;
//! // Logged transitions of a pendulum heavier than the model (here simulated).
//! let mut real = Pendulum::default();
//! real.set_param("m", 1.3)?;
//! let mut data = Transitions::new();
//! for i in 0..60 {
//!     let (x, u) = ([(i as f64 * 0.5).sin(), (i as f64 * 0.3).cos()], [(i as f64 * 0.7).sin()]);
//!     data.push(x, u, disc.step(&real, &x, &u));
//! }
//! let learned = ResidualModel::fit(Pendulum::default(), &disc, &data, &GpSettings::default())?;
//! let states = vec![[0.2, 0.1]; 3];
//! let controls = vec![[0.0]; 2];
//! // S_k = (c^2 Sigma_k)^-1 with c = 2, for `scenario.robust.s_stages`.
//! let s_stages = learned.s_stages(&states[..2], &controls, 2.0, 1e-12)?;
//! assert_eq!(s_stages.len(), 2);
//! // The learned model's step is close to the real one.
//! let (x, u) = ([0.2f64, 0.1], [0.0f64]);
//! let err = (disc.step(&learned, &x, &u)[1] - disc.step(&real, &x, &u)[1]).abs();
//! assert!(err < 1e-3, "{err}");
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod episode;
pub mod gp;
pub mod plant;
pub mod residual;
pub mod trust;

pub use episode::{
    Episode, EpisodeOutcome, LOOP_MIN_LENGTH_SCALE, LearnObserver, LearnSettings, Learned, Phase,
    final_error, run,
};
pub use gp::{Gp, GpError, GpSettings, Kernel};
pub use plant::{Actuator, ActuatorStates, ModelPlant, Plant, SimulatedPlant, Unmodelled};
pub use residual::{MeanDerivatives, ResidualModel, Transitions};
pub use trust::TrustRegion;

use thiserror::Error;

/// Errors of the learning API: bad data or settings, and the errors of the steps it runs.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LearnError {
    /// Transitions whose three sequences differ in length.
    #[error("the transitions have {states} states, {controls} controls and {next} next states")]
    LengthMismatch {
        /// States `x_k`.
        states: usize,
        /// Controls `u_k`.
        controls: usize,
        /// Next states `x_{k+1}`.
        next: usize,
    },
    /// Transitions whose previous controls differ in number from their controls.
    #[error("the transitions have {controls} controls but {previous} previous controls")]
    PreviousMismatch {
        /// Controls `u_k`.
        controls: usize,
        /// Previous controls `u_{k-1}`.
        previous: usize,
    },
    /// A NaN or infinite number in the transitions.
    #[error("{what} is not finite at transition {index}")]
    NonFinite {
        /// Which sequence.
        what: &'static str,
        /// The transition.
        index: usize,
    },
    /// A Gaussian process could not be fitted to one state's residuals.
    #[error("the residual of state {state}: {source}")]
    Fit {
        /// The state.
        state: usize,
        /// Why.
        #[source]
        source: GpError,
    },
    /// Bad Gaussian-process data or settings.
    #[error(transparent)]
    Gp(#[from] GpError),
    /// Not one process per state.
    #[error("the residual model needs one Gaussian process per state ({expected}), got {got}")]
    ProcessCount {
        /// The model's states.
        expected: usize,
        /// The processes given.
        got: usize,
    },
    /// A process whose inputs are not `(x, u)`.
    #[error("the process of state {state} takes {got} inputs; (x, u) has {expected}")]
    ProcessInputs {
        /// The state.
        state: usize,
        /// `nx + nu`.
        expected: usize,
        /// Its input dimension.
        got: usize,
    },
    /// A confidence or variance floor that is not positive and finite.
    #[error(
        "the confidence c and the variance floor must be positive and finite, got {confidence} and {floor}"
    )]
    Scale {
        /// `c`.
        confidence: f64,
        /// The floor.
        floor: f64,
    },
    /// A trust-region weight that is negative or not finite, or a tube that is not positive.
    #[error(
        "the trust region's weight must be finite and >= 0 and the data tube positive, got {trust_region} and {tube}"
    )]
    Region {
        /// The weight `rho`.
        trust_region: f64,
        /// The tube.
        tube: f64,
    },
    /// Actuator states that are not one distinct state index of each kind per control.
    #[error(
        "actuator states {applied:?} (lag outputs) and {next_input:?} (next inputs) are not one distinct index below {states} of each per control ({controls})"
    )]
    ActuatorStates {
        /// The model's states.
        states: usize,
        /// The model's controls.
        controls: usize,
        /// The lag outputs' indices given.
        applied: Vec<usize>,
        /// The next inputs' indices given.
        next_input: Vec<usize>,
    },
    /// Keeping the gain asked of a policy class other than the constant gain.
    #[error("keeping the gain in the re-solves needs the constant gain, not a policy class")]
    KeepGainWithPolicy,
    /// The first-order mean asked of re-solves with a robust term, whose gradients need the
    /// mean's second derivatives.
    #[error(
        "the first-order mean leaves the robust term's gradients without the mean's second \
         derivatives; use the third-order (the default), second-order or exact mean, or keep the gain"
    )]
    FirstOrderMeanWithRobustTerm,
    /// Learning episodes with no rollouts to learn from.
    #[error("a learning episode needs at least one rollout")]
    NoRollouts,
    /// Bad simulation input.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// A scenario or solve that failed before it finished.
    #[error(transparent)]
    Trajectory(#[from] crate::transcription::TrajectoryError),
    /// The TVLQR baseline could not be computed.
    #[error(transparent)]
    Lqr(#[from] crate::lqr::LqrError),
    /// A bad time step or integrator.
    #[error(transparent)]
    Discretization(#[from] crate::derivatives::DiscretizationError),
}

impl From<crate::transcription::ScenarioError> for LearnError {
    fn from(e: crate::transcription::ScenarioError) -> Self {
        LearnError::Trajectory(e.into())
    }
}
