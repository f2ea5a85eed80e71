//! Transitions observed on a plant, their residuals against the model, and the model with the
//! learned residual added (a semi-parametric model).
//!
//! In: [`Transitions`] `(x_k, u_k, x_{k+1})` (from simulated rollouts, [`Transitions::push_rollout`],
//! or a real system's logs, [`Transitions::push`]), the nominal [`Model`] and its
//! [`Discretization`], and [`GpSettings`]. Out: a [`ResidualModel`]: one Gaussian process per
//! state fitted to the residuals `r_k = x_{k+1} - F(x_k, u_k)` on the inputs `(x_k, u_k)`, and a
//! [`Model`] whose discrete step adds the learned mean to the rule's, `F(x, u) + mean(x, u)`
//! (its [`Model::step_term`], with any integration rule), with exact derivatives of the mean
//! for the solver: from its Taylor polynomial at each point ([`Model::step_term_taylor`]) or
//! through dual numbers. Along a trajectory it gives the predictive covariance `Sigma_k`
//! ([`ResidualModel::covariance`]) and the ellipsoids `S_k = (c^2 Sigma_k)^-1` for the robust
//! term's per-stage `S_stages` ([`ResidualModel::s_stages`]).

use super::LearnError;
use super::gp::{Gp, GpSettings};
use crate::derivatives::{Discretization, TaylorPolynomial};
use crate::model::{Model, ModelError, ModelInfo, Scalar};
use crate::sim::Rollout;
use crate::transcription::Weight;
use nalgebra::SMatrix;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

/// Observed transitions `(x_k, u_k) -> x_{k+1}`, in any order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Transitions<const NX: usize, const NU: usize> {
    /// `x_k`.
    pub states: Vec<[f64; NX]>,
    /// `u_k` as applied.
    pub controls: Vec<[f64; NU]>,
    /// `x_{k+1}`.
    pub next: Vec<[f64; NX]>,
    /// `u_{k-1}`, the command before `u_k` (`u_k` itself where there is none: a held command).
    pub previous: Vec<[f64; NU]>,
}

impl<const NX: usize, const NU: usize> Transitions<NX, NU> {
    /// No transitions.
    pub fn new() -> Self {
        Self {
            states: Vec::new(),
            controls: Vec::new(),
            next: Vec::new(),
            previous: Vec::new(),
        }
    }

    /// Add one transition after a held command (`u_{k-1} = u_k`).
    pub fn push(&mut self, x: [f64; NX], u: [f64; NU], next: [f64; NX]) {
        self.push_after(u, x, u, next);
    }

    /// Add one transition with the command `previous` that preceded `u`.
    pub fn push_after(&mut self, previous: [f64; NU], x: [f64; NX], u: [f64; NU], next: [f64; NX]) {
        self.states.push(x);
        self.controls.push(u);
        self.next.push(next);
        self.previous.push(previous);
    }

    /// Add every step of a rollout (a diverged rollout contributes the steps it completed).
    pub fn push_rollout(&mut self, rollout: &Rollout<NX, NU>) {
        for (k, u) in rollout.controls.iter().enumerate() {
            if let (Some(x), Some(next)) = (rollout.states.get(k), rollout.states.get(k + 1)) {
                let previous = rollout.controls[k.saturating_sub(1)];
                self.push_after(previous, *x, *u, *next);
            }
        }
    }

    /// The number of transitions.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// Check that the sequences have one length and finite entries.
    pub fn validate(&self) -> Result<(), LearnError> {
        let (s, c, n) = (self.states.len(), self.controls.len(), self.next.len());
        if s != c || s != n {
            return Err(LearnError::LengthMismatch {
                states: s,
                controls: c,
                next: n,
            });
        }
        if self.previous.len() != c {
            return Err(LearnError::PreviousMismatch {
                controls: c,
                previous: self.previous.len(),
            });
        }
        let bad = |rows: &[&[f64]]| rows.iter().position(|r| r.iter().any(|v| !v.is_finite()));
        let check = |what: &'static str, index: Option<usize>| match index {
            Some(index) => Err(LearnError::NonFinite { what, index }),
            None => Ok(()),
        };
        check(
            "the states x_k",
            bad(&self.states.iter().map(|r| &r[..]).collect::<Vec<_>>()),
        )?;
        check(
            "the controls u_k",
            bad(&self.controls.iter().map(|r| &r[..]).collect::<Vec<_>>()),
        )?;
        check(
            "the next states x_k+1",
            bad(&self.next.iter().map(|r| &r[..]).collect::<Vec<_>>()),
        )?;
        check(
            "the previous controls u_k-1",
            bad(&self.previous.iter().map(|r| &r[..]).collect::<Vec<_>>()),
        )
    }

    /// The residuals `x_{k+1} - F(x_k, u_k)` against `model` stepped by `disc`.
    pub fn residuals<M: Model<NX, NU>>(&self, model: &M, disc: &Discretization) -> Vec<[f64; NX]> {
        self.states
            .iter()
            .zip(&self.controls)
            .zip(&self.next)
            .map(|((x, u), next)| {
                let f = disc.step(model, x, u);
                std::array::from_fn(|i| next[i] - f[i])
            })
            .collect()
    }

    /// The GP inputs `(x_k, u_k)`, one vector each.
    fn inputs(&self) -> Vec<Vec<f64>> {
        self.states
            .iter()
            .zip(&self.controls)
            .map(|(x, u)| x.iter().chain(u).copied().collect())
            .collect()
    }

    /// The GP inputs `(x_k, u_k, u_{k-1})`.
    fn inputs_with_previous(&self) -> Vec<Vec<f64>> {
        self.inputs()
            .into_iter()
            .zip(&self.previous)
            .map(|(mut z, p)| {
                z.extend_from_slice(p);
                z
            })
            .collect()
    }
}

/// The nominal model plus a learned residual: `x_{k+1} = F(x_k, u_k) + mean(x_k, u_k)`.
///
/// A [`Model`] itself (the base model's info, parameters and continuous dynamics, the mean its
/// step term), so every part of the library that takes a model (the transcription, TVLQR,
/// simulation) takes it too.
#[derive(Debug, Clone)]
pub struct ResidualModel<M> {
    base: M,
    gps: Arc<Vec<Gp>>,
    /// Names `gps` for the expansions' memo (clones share it with the processes).
    gps_id: u64,
    derivatives: MeanDerivatives,
    /// Processes on `(x, u, u_prev)` for the covariance, if fitted.
    history: Option<Arc<Vec<Gp>>>,
}

/// The next [`ResidualModel`]'s name for its processes.
static NEXT_GPS_ID: AtomicU64 = AtomicU64::new(0);

/// The Taylor polynomials of every state's mean at one point.
struct Expansions {
    /// The processes' name ([`ResidualModel`]'s `gps_id`).
    gps_id: u64,
    /// The mode they were expanded for (clones of a model share its processes, not its mode,
    /// and a polynomial must not carry more orders than its model's mode).
    mode: MeanDerivatives,
    point: Vec<f64>,
    order: usize,
    means: Arc<[TaylorPolynomial]>,
}

thread_local! {
    /// The expansions at the last point this thread asked for: the solver takes the second
    /// and third derivatives at one point in turn, and the expansion is the dear part of each.
    static LAST_EXPANSIONS: RefCell<Option<Expansions>> = const { RefCell::new(None) };
}

/// Which derivatives of the learned mean the dynamics carry to the solver.
///
/// The base model's derivatives are exact either way; the choice is only about the mean's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MeanDerivatives {
    /// Every order, through the kernel sum over dual numbers (the default).
    #[default]
    Exact,
    /// The mean's Taylor polynomial to third order at the point ([`Gp::mean_expansion`]),
    /// its coefficients added to the rule's derivatives: every derivative the solver takes (up
    /// to the third, which the exact Hessian of a robust term needs) equals the exact mode's
    /// to rounding, from one `f64` pass over the centres instead of dual numbers.
    ThirdOrder,
    /// The value, the gradient and the Hessian at the point, the mean's Taylor polynomial to
    /// second order there: exact Jacobians and second derivatives of the dynamics, so every
    /// robust form's gradient is exact; no third derivatives of the mean (the exact Hessian of
    /// a robust term leaves out the mean's part).
    SecondOrder,
    /// The value and the gradient at the point, the mean linearised there: exact Jacobians,
    /// no curvature of the mean in the second and third derivatives (a Gauss-Newton model of
    /// the residual). Only for programs without a robust term: the robust terms' gradients
    /// take the dynamics' second derivatives, which this leaves without the mean's (the
    /// learning loop refuses it with a robust form).
    FirstOrder,
}

impl MeanDerivatives {
    /// The order of the mean's Taylor polynomial at each point, `None` for the kernel sum.
    fn expansion_order(self) -> Option<usize> {
        match self {
            Self::Exact => None,
            Self::ThirdOrder => Some(3),
            Self::SecondOrder => Some(2),
            Self::FirstOrder => Some(1),
        }
    }
}

impl<M> ResidualModel<M> {
    /// The nominal model.
    pub fn base(&self) -> &M {
        &self.base
    }

    /// The Gaussian process of each state's residual.
    pub fn gps(&self) -> &[Gp] {
        &self.gps
    }

    /// The number of transitions the residual was fitted on.
    pub fn points(&self) -> usize {
        self.gps.first().map_or(0, Gp::points)
    }

    /// The same model with the mean's derivatives taken as `derivatives`.
    pub fn with_mean_derivatives(mut self, derivatives: MeanDerivatives) -> Self {
        self.derivatives = derivatives;
        self
    }

    /// Which derivatives of the mean the dynamics carry.
    pub fn mean_derivatives(&self) -> MeanDerivatives {
        self.derivatives
    }
}

impl<M> ResidualModel<M> {
    /// Fit one Gaussian process per state to the residuals of `data` against `base` stepped by
    /// `disc` (the outputs in parallel).
    pub fn fit<const NX: usize, const NU: usize>(
        base: M,
        disc: &Discretization,
        data: &Transitions<NX, NU>,
        settings: &GpSettings,
    ) -> Result<Self, LearnError>
    where
        M: Model<NX, NU>,
    {
        data.validate()?;
        settings.validate()?;
        let residuals = data.residuals(&base, disc);
        let gps = fit_each_state(&data.inputs(), &residuals, settings)?;
        Self::from_gps::<NX, NU>(base, gps)
    }

    /// The same model with its covariance from processes on `(x_k, u_k, u_{k-1})` fitted to
    /// `data`'s residuals (the mean keeps `(x_k, u_k)`): the part of a residual that the
    /// previous command explains (an actuator's delay or lag, which the controller sets itself)
    /// is then not counted as noise in `Sigma_k`.
    pub fn with_history_covariance<const NX: usize, const NU: usize>(
        mut self,
        disc: &Discretization,
        data: &Transitions<NX, NU>,
        settings: &GpSettings,
    ) -> Result<Self, LearnError>
    where
        M: Model<NX, NU>,
    {
        data.validate()?;
        settings.validate()?;
        let residuals = data.residuals(&self.base, disc);
        let gps = fit_each_state(&data.inputs_with_previous(), &residuals, settings)?;
        self.history = Some(Arc::new(gps));
        Ok(self)
    }

    /// Whether the covariance comes from processes that see the previous command.
    pub fn has_history_covariance(&self) -> bool {
        self.history.is_some()
    }

    /// The residual model of given processes (one per state, on the inputs `(x, u)`, fitted to
    /// the residuals of `base` stepped by the discretisation the model is solved with), e.g.
    /// fitted elsewhere on a real system's data.
    pub fn from_gps<const NX: usize, const NU: usize>(
        base: M,
        gps: Vec<Gp>,
    ) -> Result<Self, LearnError> {
        if gps.len() != NX {
            return Err(LearnError::ProcessCount {
                expected: NX,
                got: gps.len(),
            });
        }
        if let Some(state) = gps.iter().position(|g| g.dim() != NX + NU) {
            return Err(LearnError::ProcessInputs {
                state,
                expected: NX + NU,
                got: gps[state].dim(),
            });
        }
        Ok(Self {
            base,
            gps: Arc::new(gps),
            gps_id: NEXT_GPS_ID.fetch_add(1, Ordering::Relaxed),
            derivatives: MeanDerivatives::Exact,
            history: None,
        })
    }

    /// The Taylor polynomials of every state's mean at `at` to `order`, from this thread's
    /// memo when its last point was the same and expanded as far.
    fn expansions(&self, at: &[f64], order: usize) -> Arc<[TaylorPolynomial]> {
        LAST_EXPANSIONS.with_borrow_mut(|last| {
            let hit = |e: &Expansions| {
                e.gps_id == self.gps_id
                    && e.mode == self.derivatives
                    && e.point == at
                    && e.order >= order
            };
            if !last.as_ref().is_some_and(hit) {
                *last = None;
            }
            let expansions = last.get_or_insert_with(|| Expansions {
                gps_id: self.gps_id,
                mode: self.derivatives,
                point: at.to_vec(),
                order,
                means: self
                    .gps
                    .iter()
                    .map(|g| g.mean_expansion(at, order))
                    .collect(),
            });
            expansions.means.clone()
        })
    }

    /// The learned residual's mean at `(x, u)`: the correction to one discrete step.
    pub fn residual_mean<const NX: usize, const NU: usize>(
        &self,
        x: &[f64; NX],
        u: &[f64; NU],
    ) -> [f64; NX] {
        let z: Vec<f64> = x.iter().chain(u).copied().collect();
        std::array::from_fn(|i| self.gps[i].mean(&z))
    }

    /// The predictive covariance `Sigma` of the next state at `(x, u)`: diagonal, the latent
    /// variance of each state's residual plus its observation noise (after a held command,
    /// `u_prev = u`, when the covariance sees the previous command).
    pub fn covariance<const NX: usize, const NU: usize>(
        &self,
        x: &[f64; NX],
        u: &[f64; NU],
    ) -> SMatrix<f64, NX, NX> {
        self.covariance_after(u, x, u)
    }

    /// The predictive covariance at `(x, u)` after the command `previous`: from the processes
    /// on `(x, u, u_prev)` when fitted ([`ResidualModel::with_history_covariance`]), else from
    /// the mean's (`previous` unused).
    pub fn covariance_after<const NX: usize, const NU: usize>(
        &self,
        previous: &[f64; NU],
        x: &[f64; NX],
        u: &[f64; NU],
    ) -> SMatrix<f64, NX, NX> {
        let mut z: Vec<f64> = x.iter().chain(u).copied().collect();
        let gps = match &self.history {
            Some(history) => {
                z.extend_from_slice(previous);
                history
            }
            None => &self.gps,
        };
        SMatrix::from_fn(|i, j| {
            if i == j {
                gps[i].variance(&z) + gps[i].noise_variance()
            } else {
                0.0
            }
        })
    }

    /// `S_k = (c^2 Sigma_k + floor I)^-1` at the stages `(x_k, u_k)`, `k = 0..N-1`, as the
    /// per-stage `S_stages` of a scenario's robust term: the ellipsoid holding a deviation of
    /// `c` predictive standard deviations. `floor > 0` keeps `S_k` finite where a residual has
    /// no variance at all (a state the model predicts exactly). With the covariance on the
    /// previous command, stage `k` sees `u_{k-1}` from `controls` (`u_0` at `k = 0`).
    pub fn s_stages<const NX: usize, const NU: usize>(
        &self,
        states: &[[f64; NX]],
        controls: &[[f64; NU]],
        confidence: f64,
        floor: f64,
    ) -> Result<Vec<Weight>, LearnError> {
        if !(confidence.is_finite() && confidence > 0.0 && floor.is_finite() && floor > 0.0) {
            return Err(LearnError::Scale { confidence, floor });
        }
        Ok(states
            .iter()
            .zip(controls)
            .enumerate()
            .map(|(k, (x, u))| {
                let sigma = self.covariance_after(&controls[k.saturating_sub(1)], x, u);
                Weight::Diagonal(
                    (0..NX)
                        .map(|i| 1.0 / (confidence * confidence * sigma[(i, i)] + floor))
                        .collect(),
                )
            })
            .collect())
    }
}

impl<M: Model<NX, NU>, const NX: usize, const NU: usize> Model<NX, NU> for ResidualModel<M> {
    fn info() -> &'static ModelInfo {
        M::info()
    }

    fn model_info(&self) -> &'static ModelInfo {
        self.base.model_info()
    }

    fn params(&self) -> Vec<f64> {
        self.base.params()
    }

    fn set_param(&mut self, name: &str, value: f64) -> Result<(), ModelError> {
        self.base.set_param(name, value)
    }

    fn dynamics<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> [D; NX] {
        self.base.dynamics(x, u)
    }

    /// The learned mean.
    fn step_term<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> Option<[D; NX]> {
        let z: Vec<D> = x.iter().chain(u).copied().collect();
        // Values alone (no derivative parts) take the kernel sum in any mode.
        let Some(order) = self.derivatives.expansion_order().filter(|_| D::NDERIV > 0) else {
            return Some(std::array::from_fn(|i| self.gps[i].mean(&z)));
        };
        // The polynomials in f64 at the real parts; dz carries the dual parts.
        let at: Vec<f64> = z.iter().map(|v| v.re()).collect();
        let dz: Vec<D> = z.iter().zip(&at).map(|(v, a)| *v - *a).collect();
        let order = order.min(D::NDERIV);
        let means = self.expansions(&at, order);
        Some(std::array::from_fn(|i| means[i].at(&dz, order)))
    }

    /// The mean's Taylor polynomials in the expansion modes (none in the exact one).
    fn step_term_taylor(
        &self,
        x: &[f64; NX],
        u: &[f64; NU],
        order: usize,
    ) -> Option<Arc<[TaylorPolynomial]>> {
        let order = order.min(self.derivatives.expansion_order()?);
        let at: Vec<f64> = x.iter().chain(u).copied().collect();
        Some(self.expansions(&at, order))
    }
}

/// One Gaussian process per state, fitted to that state's residuals on `inputs` (in parallel).
fn fit_each_state<const NX: usize>(
    inputs: &[Vec<f64>],
    residuals: &[[f64; NX]],
    settings: &GpSettings,
) -> Result<Vec<Gp>, LearnError> {
    (0..NX)
        .into_par_iter()
        .map(|i| {
            let y: Vec<f64> = residuals.iter().map(|r| r[i]).collect();
            Gp::fit(inputs, &y, settings).map_err(|source| LearnError::Fit { state: i, source })
        })
        .collect()
}
