//! The NLP of one robust trajectory-optimisation problem: the program, its variables and its
//! caches.
//!
//! In: a model, a [`Resolved`] scenario, optional user stage costs ([`StageCost`]) and path
//! constraints ([`PathConstraints`]). Out: a [`TrajectoryProblem`] implementing [`NlpProblem`](crate::nlp::NlpProblem)
//! (in `evaluation`), with the indices of its variables ([`Layout`], `layout`) and the sparsity
//! written down from the stage blocks (`blocks`).
//!
//! Variables, in this order: `(x_k, u_k)` for `k = 0..N-1`, `x_N`, the epigraph slacks (one per
//! robust stage, epigraph form only), then the gain `W` (nu x nx, row-major) last, so that the
//! KKT matrix is block-banded with a dense border. With the robust term off, `W` appears nowhere
//! and is left out of the program. With per-stage gains ([`TrajectoryProblem::with_stage_gains`],
//! what a policy class composes with) each stage's block holds its own gain `K_k` after
//! `(x_k, u_k)` instead, and there is no border.
//!
//! Constraints: `x_0 - x_init = 0`; then for each stage `k` the defects
//! `x_{k+1} - F(x_k, u_k) = 0`, the path constraints `g(x_k, u_k) >= 0` and the robust row
//! (`d_max,k <= eps_k`, or `s_k - d_max,k >= 0`); then `x_N - x_g = 0` when imposed.
//!
//! Evaluations are cached per point: values (`F`, `A`, `B`, `d_max`) and derivatives (second
//! derivatives of `F`, Danskin gradients) are computed once per stage into preallocated buffers
//! by per-stage functions, so no evaluation allocates.

use super::layout::{GainAt, Layout};
use super::scenario::Resolved;
use super::user_terms::{NoConstraints, NoCost, PathConstraints, StageCost};
use crate::derivatives::{Jacobians, SecondDerivatives};
use crate::model::Model;
use crate::nlp::EvalError;
use crate::robust::{self, RobustDerivatives, Spectrum};
use nalgebra::{SMatrix, SVector};

/// `(x_k, u_k)` of a primal vector (`k < N`), stages `stride` variables apart.
pub(super) fn point<const NX: usize, const NU: usize>(
    x: &[f64],
    k: usize,
    stride: usize,
) -> ([f64; NX], [f64; NU]) {
    let i = k * stride;
    (
        std::array::from_fn(|j| x[i + j]),
        std::array::from_fn(|j| x[i + NX + j]),
    )
}

/// The transcribed problem: a model and a scenario as an [`NlpProblem`](crate::nlp::NlpProblem).
pub struct TrajectoryProblem<M, const NX: usize, const NU: usize, C = NoCost, G = NoConstraints> {
    pub(super) model: M,
    pub(super) res: Resolved<NX, NU>,
    pub(super) cost: C,
    pub(super) path: G,
    pub(super) lay: Layout,
    /// The point the caches hold, and what they hold.
    pub(super) at: Vec<f64>,
    pub(super) values_ok: bool,
    pub(super) derivs_ok: bool,
    pub(super) jac: Vec<Jacobians<NX, NU>>,
    pub(super) spec: Vec<Spectrum<NX>>,
    pub(super) second: Vec<SecondDerivatives<NX, NU>>,
    /// The curvature term of each stage's exact robust Hessian, computed with `second` (exact
    /// Hessian only; `None` elsewhere and at a repeated top eigenvalue).
    pub(super) curvature: Vec<Option<robust::Curvature<NX, NU>>>,
    pub(super) rob: Vec<RobustDerivatives<NX, NU>>,
    /// Per-stage partial sums into the `W` entries of the gradient and the Hessian, reduced in
    /// stage order (allocated once).
    pub(super) parts: Vec<f64>,
    /// Per stage, its quadratic cost and its user cost, summed in stage order by the objective
    /// (allocated once).
    pub(super) stage_costs: Vec<[f64; 2]>,
}

impl<M: Model<NX, NU>, const NX: usize, const NU: usize>
    TrajectoryProblem<M, NX, NU, NoCost, NoConstraints>
{
    /// The problem of `model` under a resolved scenario, with no user costs or path constraints.
    pub fn new(model: M, res: Resolved<NX, NU>) -> Self {
        Self::with_extras(model, res, NoCost, NoConstraints)
    }
}

fn zero_spectrum<const NX: usize>() -> Spectrum<NX> {
    RobustDerivatives::<NX, 1>::zero().spectrum
}

impl<M, const NX: usize, const NU: usize, C, G> TrajectoryProblem<M, NX, NU, C, G>
where
    M: Model<NX, NU>,
    C: StageCost<NX, NU>,
    G: PathConstraints<NX, NU>,
{
    /// The problem with a user stage cost and path constraints.
    pub fn with_extras(model: M, res: Resolved<NX, NU>, cost: C, path: G) -> Self {
        Self::build(model, res, cost, path, false)
    }

    /// The problem with one gain `K_k` per stage `k = 0..N-1` (variables after `u_k`, started
    /// at the scenario's initial gain) in place of the one `W`: the program a policy class is
    /// composed with ([`crate::policy::PolicyProblem`]). Without a robust form there are no
    /// gains.
    pub fn with_stage_gains(model: M, res: Resolved<NX, NU>, cost: C, path: G) -> Self {
        Self::build(model, res, cost, path, true)
    }

    fn build(model: M, res: Resolved<NX, NU>, cost: C, path: G, stage_gains: bool) -> Self {
        let lay = Layout::new(&res, path.count(), stage_gains);
        let n_stages = res.horizon;
        let zero_jac = Jacobians {
            f: SVector::zeros(),
            a: SMatrix::zeros(),
            b: SMatrix::zeros(),
        };
        let zero_second = SecondDerivatives {
            first: zero_jac,
            fxx: [SMatrix::zeros(); NX],
            fxu: [SMatrix::zeros(); NX],
            fuu: [SMatrix::zeros(); NX],
        };
        let nr = res.weights.len();
        let zero_rob = RobustDerivatives::zero();
        TrajectoryProblem {
            model,
            cost,
            path,
            at: vec![f64::NAN; lay.n],
            values_ok: false,
            derivs_ok: false,
            jac: vec![zero_jac; n_stages],
            spec: vec![zero_spectrum(); nr],
            second: vec![zero_second; n_stages],
            curvature: vec![None; n_stages],
            rob: vec![zero_rob; nr],
            parts: vec![0.0; n_stages * lay.nw * (lay.nw + 1) / 2],
            stage_costs: vec![[0.0; 2]; n_stages],
            lay,
            res,
        }
    }

    /// The resolved scenario.
    pub fn resolved(&self) -> &Resolved<NX, NU> {
        &self.res
    }

    /// The model.
    pub fn model(&self) -> &M {
        &self.model
    }

    /// Index of the first entry of `x_k` (`k = 0..=N`).
    pub fn state_index(&self, k: usize) -> usize {
        self.lay.state_index(k)
    }

    /// Index of the first packed entry of `E_k` (`k = 1..=N`, propagated form only).
    pub fn ellipsoid_index(&self, k: usize) -> Option<usize> {
        self.lay.ellipsoid_index(k)
    }

    /// `E_k` of a primal vector (`k = 0..=N`): `E_0 = S^-1`; `None` unless the form is
    /// propagated.
    pub fn ellipsoid(&self, x: &[f64], k: usize) -> Option<SMatrix<f64, NX, NX>> {
        if self.lay.ne == 0 || k > self.res.horizon {
            return None;
        }
        Some(match self.ellipsoid_index(k) {
            Some(i) => super::propagated::unpack(&x[i..i + self.lay.ne]),
            None => self.res.e0,
        })
    }

    /// `tr(P E_k)` for `k = 1..N` of a primal vector; `None` unless the form is propagated.
    pub fn ellipsoid_traces(&self, x: &[f64]) -> Option<Vec<f64>> {
        (1..=self.res.horizon)
            .map(|k| self.ellipsoid(x, k).map(|e| (self.res.p * e).trace()))
            .collect()
    }

    /// The margins `kappa * sqrt((W E_k W^T)_aa + delta^2)` per stage `k = 0..N-1` and control;
    /// `None` without a margin.
    pub fn margins(&self, x: &[f64]) -> Option<Vec<[f64; NU]>> {
        if self.res.margin <= 0.0 {
            return None;
        }
        Some(
            (0..self.res.horizon)
                .map(|k| {
                    let w = self.gain_at(x, k);
                    let e = self.margin_ellipsoid(x, k);
                    std::array::from_fn(|a| self.res.margin * super::propagated::spread(a, &w, &e))
                })
                .collect(),
        )
    }

    /// The ellipsoid the margin at stage `k` uses: `E_k` (propagated) or `S_k^-1`.
    pub(super) fn margin_ellipsoid(&self, x: &[f64], k: usize) -> SMatrix<f64, NX, NX> {
        self.ellipsoid(x, k)
            .or_else(|| self.res.s_inv.get(k).copied())
            .unwrap_or(self.res.e0)
    }

    /// Where each stage's gain is.
    pub(super) fn gains(&self) -> GainAt<'_, NU, NX> {
        GainAt::new(&self.lay, self.res.w_init)
    }

    /// Index of the first entry of `K_k` (row-major) with per-stage gains (`k = 0..N-1`).
    pub fn stage_gain_index(&self, k: usize) -> Option<usize> {
        (self.lay.stage_gains && k < self.res.horizon).then(|| self.lay.gain_col(k))
    }

    /// The gain stage `k` uses: `W`, or `K_k` with per-stage gains (the last stage's past the
    /// end; the initial gain when the robust term is off).
    pub fn gain_at(&self, x: &[f64], k: usize) -> SMatrix<f64, NU, NX> {
        self.gains()
            .at(x, k.min(self.res.horizon.saturating_sub(1)))
    }

    /// Index of the first entry of `u_k` (`k = 0..N-1`).
    pub fn control_index(&self, k: usize) -> usize {
        self.lay.control_index(k)
    }

    /// Index of the first entry of `W` (row-major); `None` when the robust term is off or the
    /// gains are per stage ([`TrajectoryProblem::stage_gain_index`]).
    pub fn gain_index(&self) -> Option<usize> {
        (self.lay.nw > 0 && !self.lay.stage_gains).then_some(self.lay.w0)
    }

    /// `x_k` of a primal vector.
    pub fn state(&self, x: &[f64], k: usize) -> [f64; NX] {
        let i = self.state_index(k);
        std::array::from_fn(|j| x[i + j])
    }

    /// `u_k` of a primal vector.
    pub fn control(&self, x: &[f64], k: usize) -> [f64; NU] {
        let i = self.control_index(k);
        std::array::from_fn(|j| x[i + j])
    }

    /// `W` of a primal vector (the initial gain when the robust term is off; `K_0` with
    /// per-stage gains).
    pub fn gain(&self, x: &[f64]) -> SMatrix<f64, NU, NX> {
        self.gain_at(x, 0)
    }

    /// `d_max,k` and the relative eigengap at every robust stage of a primal vector.
    pub fn robust_spectra(&mut self, x: &[f64]) -> Result<Vec<Spectrum<NX>>, EvalError> {
        self.ensure_values(x)?;
        Ok(self.spec.clone())
    }

    /// `(x_k, u_k)` of a primal vector.
    pub(super) fn stage_point(&self, x: &[f64], k: usize) -> ([f64; NX], [f64; NU]) {
        (self.state(x, k), self.control(x, k))
    }
}
