//! The NLP of one robust trajectory-optimisation problem.
//!
//! In: a model, a [`Resolved`] scenario, optional user stage costs ([`StageCost`]) and path
//! constraints ([`PathConstraints`]). Out: a [`TrajectoryProblem`] implementing [`NlpProblem`],
//! with the sparsity written down from the stage structure.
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

use super::scenario::{HessianMode, Resolved, RobustForm};
use crate::derivatives::{self, Jacobians, SecondDerivatives, seeding};
use crate::linsolve::all_finite;
use crate::model::{Model, Scalar};
use crate::nlp::{EvalError, NlpProblem};
use crate::robust::{self, RobustDerivatives, Spectrum, StageHessian};
use nalgebra::{Const, SMatrix, SVector, U1};
use num_dual::{Dual2SVec64, DualSVec64};
use rayon::prelude::*;

/// A user-written stage cost `l_k(x_k, u_k)`, added for `k = 0..N-1`, generic over the scalar
/// so that num-dual differentiates it.
pub trait StageCost<const NX: usize, const NU: usize>: Send + Sync {
    /// The cost at stage `k`.
    fn cost<D: Scalar>(&self, stage: usize, x: &[D; NX], u: &[D; NU]) -> D;

    /// Whether the cost is there at all (false skips its evaluation).
    fn is_active(&self) -> bool {
        true
    }
}

/// Path constraints `g_i(x_k, u_k) >= 0` for `k = 0..N-1`, generic over the scalar.
pub trait PathConstraints<const NX: usize, const NU: usize>: Send + Sync {
    /// Number of constraints per stage.
    fn count(&self) -> usize;

    /// Constraint `index` at stage `k`.
    fn value<D: Scalar>(&self, index: usize, stage: usize, x: &[D; NX], u: &[D; NU]) -> D;
}

/// No user stage cost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoCost;

impl<const NX: usize, const NU: usize> StageCost<NX, NU> for NoCost {
    fn cost<D: Scalar>(&self, _stage: usize, _x: &[D; NX], _u: &[D; NU]) -> D {
        D::zero()
    }

    fn is_active(&self) -> bool {
        false
    }
}

/// No path constraints.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoConstraints;

impl<const NX: usize, const NU: usize> PathConstraints<NX, NU> for NoConstraints {
    fn count(&self) -> usize {
        0
    }

    fn value<D: Scalar>(&self, _index: usize, _stage: usize, _x: &[D; NX], _u: &[D; NU]) -> D {
        D::zero()
    }
}

/// A scalar function of one stage, for the num-dual helpers below.
trait StageScalar<const NX: usize, const NU: usize> {
    fn eval<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> D;
}

struct CostAt<'a, C>(&'a C, usize);

impl<C: StageCost<NX, NU>, const NX: usize, const NU: usize> StageScalar<NX, NU> for CostAt<'_, C> {
    fn eval<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> D {
        self.0.cost(self.1, x, u)
    }
}

struct PathAt<'a, G>(&'a G, usize, usize);

impl<G: PathConstraints<NX, NU>, const NX: usize, const NU: usize> StageScalar<NX, NU>
    for PathAt<'_, G>
{
    fn eval<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> D {
        self.0.value(self.1, self.2, x, u)
    }
}

/// Value and gradient of a stage scalar: one pass over `x`, one over `u`.
fn scalar_gradient<S: StageScalar<NX, NU>, const NX: usize, const NU: usize>(
    f: &S,
    x: &[f64; NX],
    u: &[f64; NU],
) -> (f64, SVector<f64, NX>, SVector<f64, NU>) {
    let (xs, uc): ([DualSVec64<NX>; NX], _) = seeding::over_x(x, u, seeding::dual);
    let rx = f.eval(&xs, &uc);
    let (xc, us): ([DualSVec64<NU>; NX], _) = seeding::over_u(x, u, seeding::dual);
    let ru = f.eval(&xc, &us);
    (
        rx.re,
        rx.eps.unwrap_generic(Const::<NX>, U1),
        ru.eps.unwrap_generic(Const::<NU>, U1),
    )
}

/// Hessian blocks `(xx, xu, uu)` of a stage scalar: second-order passes over `x` and over
/// `u`, and one hyper-dual pass for the mixed block.
fn scalar_hessian<S: StageScalar<NX, NU>, const NX: usize, const NU: usize>(
    f: &S,
    x: &[f64; NX],
    u: &[f64; NU],
) -> (
    SMatrix<f64, NX, NX>,
    SMatrix<f64, NX, NU>,
    SMatrix<f64, NU, NU>,
) {
    let (xs, uc): ([Dual2SVec64<NX>; NX], _) = seeding::over_x(x, u, seeding::dual2);
    let hxx = f.eval(&xs, &uc).v2.unwrap_generic(Const::<NX>, Const::<NX>);
    let (xc, us): ([Dual2SVec64<NU>; NX], _) = seeding::over_u(x, u, seeding::dual2);
    let huu = f.eval(&xc, &us).v2.unwrap_generic(Const::<NU>, Const::<NU>);
    let (xh, uh) = seeding::over_x_then_u(x, u);
    let hxu = f
        .eval(&xh, &uh)
        .eps1eps2
        .unwrap_generic(Const::<NX>, Const::<NU>);
    (hxx, hxu, huu)
}

fn check(ok: bool, what: impl FnOnce() -> String) -> Result<(), EvalError> {
    if ok {
        Ok(())
    } else {
        Err(EvalError::new(what()))
    }
}

fn all_finite_in<'a>(v: impl IntoIterator<Item = &'a f64>) -> bool {
    v.into_iter().all(|x| x.is_finite())
}

/// Horizons from which stage evaluations run in parallel (below, threads cost more than they
/// save: a stage takes about a microsecond).
const PARALLEL_MIN_STAGES: usize = 2048;

/// Runs `eval(k, &mut slots[k])` for every stage, in parallel (rayon) on long horizons; the
/// first error wins.
fn for_each_stage<T: Send>(
    slots: &mut [T],
    eval: impl Fn(usize, &mut T) -> Result<(), EvalError> + Sync,
) -> Result<(), EvalError> {
    if slots.len() >= PARALLEL_MIN_STAGES {
        slots
            .par_iter_mut()
            .enumerate()
            .try_for_each(|(k, slot)| eval(k, slot))
    } else {
        slots
            .iter_mut()
            .enumerate()
            .try_for_each(|(k, slot)| eval(k, slot))
    }
}

/// [`for_each_stage`] over two slices of per-stage slots at once.
fn for_each_stage_pair<A: Send, B: Send>(
    a: &mut [A],
    b: &mut [B],
    eval: impl Fn(usize, &mut A, &mut B) -> Result<(), EvalError> + Sync,
) -> Result<(), EvalError> {
    if a.len() >= PARALLEL_MIN_STAGES {
        a.par_iter_mut()
            .zip(b.par_iter_mut())
            .enumerate()
            .try_for_each(|(k, (sa, sb))| eval(k, sa, sb))
    } else {
        a.iter_mut()
            .zip(b.iter_mut())
            .enumerate()
            .try_for_each(|(k, (sa, sb))| eval(k, sa, sb))
    }
}

/// Stages per task when a stage loop is split over threads.
const PARALLEL_GRAIN: usize = 256;

/// Runs `eval(k, block, part)` for every stage `k` in `0..n`, where `out` begins at `start(0)`,
/// `block` is the stage's own slice of it (positions `start(k)..start(k + 1)`) and `part` its
/// `width` entries of `parts`.
///
/// On long horizons the stages are split in halves on rayon down to [`PARALLEL_GRAIN`]. Each
/// stage reads the same inputs and writes only its own slices, so the result does not depend on
/// the number of threads; sums over stages are left to the caller, in stage order. The error of
/// the first failing stage wins.
fn for_each_block<S, E>(
    n: usize,
    start: &S,
    out: &mut [f64],
    parts: &mut [f64],
    width: usize,
    eval: &E,
) -> Result<(), EvalError>
where
    S: Fn(usize) -> usize + Sync,
    E: Fn(usize, &mut [f64], &mut [f64]) -> Result<(), EvalError> + Sync,
{
    let grain = if n >= PARALLEL_MIN_STAGES {
        PARALLEL_GRAIN
    } else {
        n.max(1)
    };
    let base = start(0);
    block_range(
        0..n,
        start,
        &mut out[..start(n) - base],
        &mut parts[..n * width],
        width,
        grain,
        eval,
    )
}

/// [`for_each_block`] on the stages `stages`; `out` and `parts` begin at the first of them.
fn block_range<S, E>(
    stages: std::ops::Range<usize>,
    start: &S,
    out: &mut [f64],
    parts: &mut [f64],
    width: usize,
    grain: usize,
    eval: &E,
) -> Result<(), EvalError>
where
    S: Fn(usize) -> usize + Sync,
    E: Fn(usize, &mut [f64], &mut [f64]) -> Result<(), EvalError> + Sync,
{
    let first = stages.start;
    if stages.len() <= grain {
        let base = start(first);
        for k in stages {
            let (a, b) = (start(k) - base, start(k + 1) - base);
            let j = (k - first) * width;
            eval(k, &mut out[a..b], &mut parts[j..j + width])?;
        }
        return Ok(());
    }
    let mid = first + stages.len() / 2;
    let (out_lo, out_hi) = out.split_at_mut(start(mid) - start(first));
    let (parts_lo, parts_hi) = parts.split_at_mut((mid - first) * width);
    let (lo, hi) = rayon::join(
        || block_range(first..mid, start, out_lo, parts_lo, width, grain, eval),
        || block_range(mid..stages.end, start, out_hi, parts_hi, width, grain, eval),
    );
    lo?;
    hi
}

/// `out[p] = sum_k parts[k * out.len() + p]`, summed in stage order.
fn sum_parts(parts: &[f64], out: &mut [f64]) {
    let width = out.len();
    out.fill(0.0);
    if width == 0 {
        return;
    }
    for part in parts.chunks_exact(width) {
        for (o, v) in out.iter_mut().zip(part) {
            *o += v;
        }
    }
}

/// `(x_k, u_k)` of a primal vector (`k < N`), stages `stride` variables apart.
fn point<const NX: usize, const NU: usize>(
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

/// Where the gain of each stage is: the border `W` or each stage's own `K_k` (copyable, so
/// that parallel stage loops can read gains while the caches are written).
#[derive(Debug, Clone, Copy)]
struct GainAt<const NU: usize, const NX: usize> {
    stage: bool,
    stride: usize,
    w0: usize,
    on: bool,
    init: SMatrix<f64, NU, NX>,
}

impl<const NU: usize, const NX: usize> GainAt<NU, NX> {
    fn col(&self, k: usize) -> usize {
        if self.stage {
            k * self.stride + NX + NU
        } else {
            self.w0
        }
    }

    fn at(&self, x: &[f64], k: usize) -> SMatrix<f64, NU, NX> {
        if !self.on {
            return self.init;
        }
        let c = self.col(k);
        SMatrix::from_fn(|a, b| x[c + a * NX + b])
    }
}

/// Index arithmetic of the variables and constraints.
#[derive(Debug, Clone, PartialEq)]
struct Layout {
    n: usize,
    nx: usize,
    nu: usize,
    ng: usize,
    /// First variable of `x_N`.
    x_last: usize,
    /// First epigraph slack.
    slack0: usize,
    /// First entry of `W` (== n when `W` is left out or per stage).
    w0: usize,
    /// Entries of a gain (`nu * nx`, zero with the robust term off).
    nw: usize,
    /// Whether each stage has its own gain `K_k` (after `u_k`) instead of the border `W`.
    stage_gains: bool,
    /// Variables per stage: `(x_k, u_k)`, `K_k` (per-stage gains), then `E_{k+1}` packed
    /// (propagated form).
    stride: usize,
    /// Packed entries of each `E_k` (zero unless the form is propagated).
    ne: usize,
    /// Whether the paper's term (objective, constraint or epigraph) is on.
    paper: bool,
    /// The input-margin rows of each stage (empty without a margin).
    margin: Vec<crate::robust::propagated::MarginRow>,
    /// First constraint row of each stage `k`, and of the terminal rows at index `N`.
    row: Vec<usize>,
    m: usize,
    /// First Jacobian entry of each stage, and of the terminal rows at index `N`.
    jac: Vec<usize>,
    jac_nnz: usize,
    /// First Hessian entry of each stage; index `N` is the `x_N` block, `N + 1` the `W` block.
    hess: Vec<usize>,
    hess_nnz: usize,
}

/// The transcribed problem: a model and a scenario as an [`NlpProblem`].
pub struct TrajectoryProblem<M, const NX: usize, const NU: usize, C = NoCost, G = NoConstraints> {
    model: M,
    res: Resolved<NX, NU>,
    cost: C,
    path: G,
    lay: Layout,
    /// The point the caches hold, and what they hold.
    at: Vec<f64>,
    values_ok: bool,
    derivs_ok: bool,
    jac: Vec<Jacobians<NX, NU>>,
    spec: Vec<Spectrum<NX>>,
    second: Vec<SecondDerivatives<NX, NU>>,
    /// The curvature term of each stage's exact robust Hessian, computed with `second` (exact
    /// Hessian only; `None` elsewhere and at a repeated top eigenvalue).
    curvature: Vec<Option<robust::Curvature<NX, NU>>>,
    rob: Vec<RobustDerivatives<NX, NU>>,
    /// Per-stage partial sums into the `W` entries of the gradient and the Hessian, reduced in
    /// stage order (allocated once).
    parts: Vec<f64>,
    /// Per stage, its quadratic cost and its user cost, summed in stage order by the objective
    /// (allocated once).
    stage_costs: Vec<[f64; 2]>,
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
        let lay = Self::layout(&res, path.count(), stage_gains);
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

    fn layout(res: &Resolved<NX, NU>, ng: usize, stage_gains: bool) -> Layout {
        let (nx, nu, n_st) = (NX, NU, res.horizon);
        let ns = nx + nu;
        let rs = &res.robust_stages;
        let robust_on = res.form != RobustForm::Off;
        let robust_row = matches!(res.form, RobustForm::Constraint | RobustForm::Epigraph);
        let epigraph = res.form == RobustForm::Epigraph;
        let paper = matches!(
            res.form,
            RobustForm::Objective | RobustForm::Constraint | RobustForm::Epigraph
        );
        let ne = if res.form == RobustForm::Propagated {
            crate::robust::propagated::packed_len(nx)
        } else {
            0
        };
        let margin = if res.margin > 0.0 {
            crate::robust::propagated::margin_rows(&res.u_lower, &res.u_upper)
        } else {
            Vec::new()
        };
        let nm = margin.len();
        let nw = if robust_on { nu * nx } else { 0 };
        let stage_gains = stage_gains && nw > 0;
        // Gain entries in each stage block, and in the border.
        let (ngs, nwb) = if stage_gains { (nw, 0) } else { (0, nw) };
        let stride = ns + ngs + ne;
        let x_last = n_st * stride;
        let slack0 = x_last + nx;
        let nslack = if epigraph { rs.len() } else { 0 };
        let w0 = slack0 + nslack;
        let n = w0 + nwb;
        let mut row = Vec::with_capacity(n_st + 1);
        let mut jac = Vec::with_capacity(n_st + 1);
        let mut hess = Vec::with_capacity(n_st + 2);
        let (mut r, mut j, mut h) = (nx, nx, 0);
        for k in 0..n_st {
            row.push(r);
            jac.push(j);
            hess.push(h);
            let has_row = robust_row && rs.contains(&k);
            // E_k is a variable from k = 1 (E_0 is fixed).
            let ek = if k > 0 { ne } else { 0 };
            r += nx + ng + usize::from(has_row) + ne + nm;
            j += nx * (ns + 1) + ng * ns;
            if has_row {
                j += ns + nw + usize::from(epigraph);
            }
            j += ne * (ek + ns + 1 + nw) + nm * (1 + nx + ek);
            h += ns * (ns + 1) / 2;
            if (robust_on && rs.contains(&k)) || ne > 0 {
                h += nw * ns;
            }
            h += ek * (ns + nw);
            if nm > 0 {
                h += ek * (ek + 1) / 2;
            }
            // The stage's own K_k-K_k block.
            if stage_gains && ((robust_on && rs.contains(&k)) || ne > 0 || nm > 0) {
                h += nw * (nw + 1) / 2;
            }
        }
        row.push(r);
        jac.push(j);
        hess.push(h);
        h += nx * (nx + 1) / 2;
        hess.push(h);
        h += nwb * (nwb + 1) / 2;
        if res.terminal_constraint {
            r += nx;
            j += nx;
        }
        Layout {
            n,
            nx,
            nu,
            ng,
            x_last,
            slack0,
            w0,
            nw,
            stage_gains,
            stride,
            ne,
            paper,
            margin,
            row,
            m: r,
            jac,
            jac_nnz: j,
            hess,
            hess_nnz: h,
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
        if k == self.res.horizon {
            self.lay.x_last
        } else {
            k * self.lay.stride
        }
    }

    /// Index of the first packed entry of `E_k` (`k = 1..=N`, propagated form only).
    pub fn ellipsoid_index(&self, k: usize) -> Option<usize> {
        let ngs = if self.lay.stage_gains { self.lay.nw } else { 0 };
        (self.lay.ne > 0 && k >= 1 && k <= self.res.horizon)
            .then(|| (k - 1) * self.lay.stride + NX + NU + ngs)
    }

    /// `E_k` of a primal vector (`k = 0..=N`): `E_0 = S^-1`; `None` unless the form is
    /// propagated.
    pub fn ellipsoid(&self, x: &[f64], k: usize) -> Option<SMatrix<f64, NX, NX>> {
        if self.lay.ne == 0 || k > self.res.horizon {
            return None;
        }
        Some(match self.ellipsoid_index(k) {
            Some(i) => crate::robust::propagated::unpack(&x[i..i + self.lay.ne]),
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
                    std::array::from_fn(|a| {
                        self.res.margin * crate::robust::propagated::spread(a, &w, &e)
                    })
                })
                .collect(),
        )
    }

    /// The ellipsoid the margin at stage `k` uses: `E_k` (propagated) or `S_k^-1`.
    fn margin_ellipsoid(&self, x: &[f64], k: usize) -> SMatrix<f64, NX, NX> {
        self.ellipsoid(x, k)
            .or_else(|| self.res.s_inv.get(k).copied())
            .unwrap_or(self.res.e0)
    }

    /// Whether stage `k` has Hessian entries between `W` and `(x_k, u_k)`.
    fn has_wz(&self, k: usize) -> bool {
        self.lay.nw > 0 && (self.lay.ne > 0 || self.robust_index(k).is_some())
    }

    /// Whether stage `k` has its own `K_k`-`K_k` Hessian block (per-stage gains).
    fn has_kk(&self, k: usize) -> bool {
        self.lay.stage_gains && (self.has_wz(k) || !self.lay.margin.is_empty())
    }

    /// First column of the gain stage `k` uses: `W` in the border, or its own `K_k`.
    fn gain_col(&self, k: usize) -> usize {
        self.gains().col(k)
    }

    fn gains(&self) -> GainAt<NU, NX> {
        GainAt {
            stage: self.lay.stage_gains,
            stride: self.lay.stride,
            w0: self.lay.w0,
            on: self.lay.nw > 0,
            init: self.res.w_init,
        }
    }

    /// Index of the first entry of `K_k` (row-major) with per-stage gains (`k = 0..N-1`).
    pub fn stage_gain_index(&self, k: usize) -> Option<usize> {
        (self.lay.stage_gains && k < self.res.horizon).then(|| self.gain_col(k))
    }

    /// The gain stage `k` uses: `W`, or `K_k` with per-stage gains (the last stage's past the
    /// end; the initial gain when the robust term is off).
    pub fn gain_at(&self, x: &[f64], k: usize) -> SMatrix<f64, NU, NX> {
        self.gains()
            .at(x, k.min(self.res.horizon.saturating_sub(1)))
    }

    /// Index of the first entry of `u_k` (`k = 0..N-1`).
    pub fn control_index(&self, k: usize) -> usize {
        k * self.lay.stride + NX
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

    fn stage_point(&self, x: &[f64], k: usize) -> ([f64; NX], [f64; NU]) {
        (self.state(x, k), self.control(x, k))
    }

    fn refresh(&mut self, x: &[f64]) {
        if self.at.as_slice() != x {
            self.at.copy_from_slice(x);
            self.values_ok = false;
            self.derivs_ok = false;
        }
    }

    /// `F`, `A`, `B` at every stage and `d_max` at every robust stage.
    fn ensure_values(&mut self, x: &[f64]) -> Result<(), EvalError> {
        self.refresh(x);
        if self.values_ok {
            return Ok(());
        }
        let gains = self.gains();
        let (model, res, stride) = (&self.model, &self.res, self.lay.stride);
        for_each_stage(&mut self.jac, |k, slot| {
            let (xk, uk) = point::<NX, NU>(x, k, stride);
            let j = derivatives::jacobians(model, &res.disc, &xk, &uk);
            check(
                all_finite_in(j.f.iter().chain(j.a.iter()).chain(j.b.iter())),
                || format!("non-finite dynamics at stage {k}"),
            )?;
            *slot = j;
            Ok(())
        })?;
        let (jac, start) = (&self.jac, res.robust_stages.start);
        for_each_stage(&mut self.spec, |i, slot| {
            let j = &jac[start + i];
            let w = gains.at(x, start + i);
            *slot = robust::spectrum(&j.a, &j.b, &w, &res.weights[i], res.eigengap_tol)
                .map_err(|e| EvalError::new(format!("robust term at stage {}: {e}", start + i)))?
                .smoothed(res.smoothing);
            Ok(())
        })?;
        self.values_ok = true;
        Ok(())
    }

    /// Second derivatives of `F` at every stage and the robust derivatives.
    fn ensure_derivs(&mut self, x: &[f64]) -> Result<(), EvalError> {
        self.ensure_values(x)?;
        if self.derivs_ok {
            return Ok(());
        }
        let gains = self.gains();
        let (model, res, stride) = (&self.model, &self.res, self.lay.stride);
        let (jac, spec, start) = (&self.jac, &self.spec, res.robust_stages.start);
        // The exact Hessian's curvature comes from the second derivatives' own passes.
        let exact = self.lay.paper && res.hessian == HessianMode::Exact;
        for_each_stage_pair(&mut self.second, &mut self.curvature, |k, slot, curv| {
            let (xk, uk) = point::<NX, NU>(x, k, stride);
            let (s, c) = if exact && res.robust_stages.contains(&k) {
                let i = k - start;
                robust::second_derivatives_with_curvature(
                    model,
                    &res.disc,
                    &xk,
                    &uk,
                    &jac[k],
                    &gains.at(x, k),
                    &res.weights[i],
                    &spec[i],
                )
            } else {
                (
                    derivatives::second_derivatives(model, &res.disc, &xk, &uk),
                    None,
                )
            };
            let ok = s.fxx.iter().all(|m| all_finite_in(m.iter()))
                && s.fxu.iter().all(|m| all_finite_in(m.iter()))
                && s.fuu.iter().all(|m| all_finite_in(m.iter()));
            check(ok, || format!("non-finite second derivatives at stage {k}"))?;
            *slot = s;
            *curv = c;
            Ok(())
        })?;
        let (second, spec, start) = (&self.second, &self.spec, res.robust_stages.start);
        for_each_stage(&mut self.rob, |i, slot| {
            let w = gains.at(x, start + i);
            // The values pass's spectrum is at the same point and gain: no second eigensolve.
            *slot =
                robust::derivatives_with_spectrum(&second[start + i], &w, &res.weights[i], spec[i]);
            Ok(())
        })?;
        self.derivs_ok = true;
        Ok(())
    }

    /// Index of stage `k` among the stages with the paper's term (`None` for the propagated
    /// form).
    fn robust_index(&self, k: usize) -> Option<usize> {
        let rs = &self.res.robust_stages;
        (self.lay.paper && rs.contains(&k)).then(|| k - rs.start)
    }

    /// First propagation row of stage `k` (after the defects, path rows and paper row).
    fn propagation_row(&self, k: usize) -> usize {
        let paper_row = matches!(self.res.form, RobustForm::Constraint | RobustForm::Epigraph)
            && self.robust_index(k).is_some();
        self.lay.row[k] + NX + self.lay.ng + usize::from(paper_row)
    }

    /// First margin row of stage `k`.
    fn margin_row(&self, k: usize) -> usize {
        self.propagation_row(k) + self.lay.ne
    }

    /// Number of Jacobian entries of the propagation and margin rows of stage `k`.
    fn extra_jacobian_len(&self, k: usize) -> usize {
        let lay = &self.lay;
        let ek = if k > 0 { lay.ne } else { 0 };
        lay.ne * (ek + NX + NU + 1 + lay.nw) + lay.margin.len() * (1 + NX + ek)
    }

    /// `sum tr(P E_{k+1})` over the robust stages (propagated form).
    fn trace_sum(&self, x: &[f64]) -> f64 {
        self.res
            .robust_stages
            .clone()
            .filter_map(|k| self.ellipsoid(x, k + 1))
            .map(|e| (self.res.p * e).trace())
            .sum()
    }

    /// The propagation and margin rows of stage `k` into `rows`, the stage's rows (from
    /// `lay.row[k]`).
    fn extra_constraints(&self, x: &[f64], k: usize, rows: &mut [f64]) {
        let w = self.gain_at(x, k);
        let uk = self.control(x, k);
        let e = self.margin_ellipsoid(x, k);
        if let Some(next) = self.ellipsoid(x, k + 1) {
            let j = &self.jac[k];
            let res = next
                - crate::robust::propagated::propagate(&(j.a + j.b * w), &e, &self.res.sigma_w);
            let p0 = self.propagation_row(k) - self.lay.row[k];
            crate::robust::propagated::pack(&res, &mut rows[p0..p0 + self.lay.ne]);
        }
        let m0 = self.margin_row(k) - self.lay.row[k];
        for (i, mr) in self.lay.margin.iter().enumerate() {
            rows[m0 + i] = mr.value(self.res.margin, &uk, &w, &e);
        }
    }

    /// The Jacobian entries of the propagation and margin rows of stage `k`, in the order of
    /// the structure.
    fn extra_jacobian(&self, x: &[f64], k: usize, out: &mut [f64]) {
        let lay = &self.lay;
        let w = self.gain_at(x, k);
        let e = self.margin_ellipsoid(x, k);
        let has_e = self.ellipsoid_index(k).is_some();
        let mut p = 0;
        if lay.ne > 0 {
            let pj = crate::robust::propagated::propagation_jacobian(&self.second[k], &w, &e);
            for r in 0..lay.ne {
                if has_e {
                    for q in 0..lay.ne {
                        out[p] = pj.de[(r, q)];
                        p += 1;
                    }
                }
                for j in 0..NX + NU {
                    out[p] = pj.dz[(r, j)];
                    p += 1;
                }
                out[p] = 1.0;
                p += 1;
                for q in 0..lay.nw {
                    out[p] = pj.dw[(r, q)];
                    p += 1;
                }
            }
        }
        let uk = self.control(x, k);
        for mr in &lay.margin {
            let (du, dw, de) = mr.gradient(self.res.margin, &uk, &w, &e);
            out[p] = du;
            p += 1;
            out[p..p + NX].copy_from_slice(&dw);
            p += NX;
            if has_e {
                out[p..p + lay.ne].copy_from_slice(&de);
                p += lay.ne;
            }
        }
    }

    /// The Lagrangian Hessian blocks of the propagation and margin rows of stage `k`.
    fn extra_hessian(
        &self,
        x: &[f64],
        k: usize,
        lambda: &[f64],
    ) -> crate::robust::propagated::StageHessian {
        let mut h = crate::robust::propagated::StageHessian::zeros(NX, NU);
        let w = self.gain_at(x, k);
        let e = self.margin_ellipsoid(x, k);
        if self.lay.ne > 0 {
            let p0 = self.propagation_row(k);
            let td = (self.res.hessian == HessianMode::Exact).then(|| {
                let (xk, uk) = self.stage_point(x, k);
                derivatives::third_derivatives(&self.model, &self.res.disc, &xk, &uk)
            });
            crate::robust::propagated::add_propagation_hessian(
                &self.second[k],
                td.as_ref(),
                &w,
                &e,
                &lambda[p0..p0 + self.lay.ne],
                &mut h,
            );
        }
        let m0 = self.margin_row(k);
        for (i, mr) in self.lay.margin.iter().enumerate() {
            mr.add_hessian(self.res.margin, lambda[m0 + i], &w, &e, &mut h);
        }
        h
    }

    /// The gradient entries of `(x_k, u_k)` (and zeros for `E_{k+1}`) into `out`, and stage
    /// `k`'s share of the `W` entries into `part`.
    fn gradient_stage(&self, x: &[f64], k: usize, out: &mut [f64], part: &mut [f64]) {
        let r = &self.res;
        let (xk, uk) = self.stage_point(x, k);
        let dx = SVector::<f64, NX>::from(xk) - r.goal;
        let u = SVector::<f64, NU>::from(uk);
        let mut gx = (r.q + r.q.transpose()) * dx;
        let mut gu = (r.r + r.r.transpose()) * u;
        if self.cost.is_active() {
            let (_, cx, cu) = scalar_gradient(&CostAt(&self.cost, k), &xk, &uk);
            gx += cx;
            gu += cu;
        }
        part.fill(0.0);
        if r.form == RobustForm::Objective
            && let Some(i) = self.robust_index(k)
        {
            gx += self.rob[i].grad_x * r.alpha;
            gu += self.rob[i].grad_u * r.alpha;
            for a in 0..NU {
                for b in 0..NX {
                    part[a * NX + b] = r.alpha * self.rob[i].grad_w[(a, b)];
                }
            }
        }
        out.fill(0.0);
        out[..NX].copy_from_slice(gx.as_slice());
        out[NX..NX + NU].copy_from_slice(gu.as_slice());
        if self.lay.stage_gains {
            out[NX + NU..NX + NU + self.lay.nw].copy_from_slice(&part[..self.lay.nw]);
            part.fill(0.0);
        }
    }

    /// The Jacobian entries of stage `k`'s rows, in the order of the structure, into `out`.
    fn jacobian_stage(&self, x: &[f64], k: usize, out: &mut [f64]) {
        let ns = NX + NU;
        let lay = &self.lay;
        let j = &self.jac[k];
        let mut p = 0;
        for i in 0..NX {
            for c in 0..NX {
                out[p] = -j.a[(i, c)];
                p += 1;
            }
            for a in 0..NU {
                out[p] = -j.b[(i, a)];
                p += 1;
            }
            out[p] = 1.0;
            p += 1;
        }
        if lay.ng > 0 {
            let (xk, uk) = self.stage_point(x, k);
            for g in 0..lay.ng {
                let (_, gx, gu) = scalar_gradient(&PathAt(&self.path, g, k), &xk, &uk);
                out[p..p + NX].copy_from_slice(gx.as_slice());
                out[p + NX..p + ns].copy_from_slice(gu.as_slice());
                p += ns;
            }
        }
        let robust_rows = matches!(self.res.form, RobustForm::Constraint | RobustForm::Epigraph);
        if robust_rows && let Some(i) = self.robust_index(k) {
            let sign = if self.res.form == RobustForm::Epigraph {
                -1.0
            } else {
                1.0
            };
            let rd = &self.rob[i];
            for c in 0..NX {
                out[p] = sign * rd.grad_x[c];
                p += 1;
            }
            for a in 0..NU {
                out[p] = sign * rd.grad_u[a];
                p += 1;
            }
            for a in 0..NU {
                for b in 0..NX {
                    out[p] = sign * rd.grad_w[(a, b)];
                    p += 1;
                }
            }
            if self.res.form == RobustForm::Epigraph {
                out[p] = 1.0;
            }
        }
        let extra = self.extra_jacobian_len(k);
        if extra > 0 {
            let len = out.len();
            self.extra_jacobian(x, k, &mut out[len - extra..]);
        }
    }

    /// The Lagrangian Hessian entries of stage `k` into `out` (its `(x_k, u_k)` block, the
    /// `W`-`(x_k, u_k)` rows and the `E_k` entries, in the order of the structure) and the
    /// stage's share of the `W`-`W` block into `ww`.
    #[allow(clippy::too_many_arguments)]
    fn hessian_stage(
        &self,
        x: &[f64],
        k: usize,
        gain: &SMatrix<f64, NU, NX>,
        obj_factor: f64,
        lambda: &[f64],
        out: &mut [f64],
        ww: &mut [f64],
    ) -> Result<(), EvalError> {
        let lay = &self.lay;
        let r = &self.res;
        let ns = NX + NU;
        let nw = lay.nw;
        let tri = ns * (ns + 1) / 2;
        out.fill(0.0);
        ww.fill(0.0);
        let (xk, uk) = self.stage_point(x, k);
        let r0 = lay.row[k];
        // Defects x_{k+1} - F: the Hessian of lambda^T c is -sum_i lambda_i hess F_i.
        let lam = SVector::<f64, NX>::from_fn(|i, _| -lambda[r0 + i]);
        let (mut hxx, mut hxu, mut huu) = self.second[k].lagrangian_hessian(&lam);
        hxx += (r.q + r.q.transpose()) * obj_factor;
        huu += (r.r + r.r.transpose()) * obj_factor;
        if self.cost.is_active() {
            let (cxx, cxu, cuu) = scalar_hessian(&CostAt(&self.cost, k), &xk, &uk);
            hxx += cxx * obj_factor;
            hxu += cxu * obj_factor;
            huu += cuu * obj_factor;
        }
        for g in 0..lay.ng {
            let mu = lambda[r0 + NX + g];
            if mu != 0.0 {
                let (gxx, gxu, guu) = scalar_hessian(&PathAt(&self.path, g, k), &xk, &uk);
                hxx += gxx * mu;
                hxu += gxu * mu;
                huu += guu * mu;
            }
        }
        if let Some(i) = self.robust_index(k) {
            let coef = self.robust_coef(k, obj_factor, lambda);
            let failed = |e: robust::RobustError| {
                EvalError::new(format!("robust Hessian at stage {k}: {e}"))
            };
            let (sd, weights, rd) = (&self.second[k], &r.weights[i], &self.rob[i]);
            let blocks = (&mut hxx, &mut hxu, &mut huu);
            let cross = &mut out[tri..];
            if r.smoothing > 0.0 && r.hessian != HessianMode::ResidualGaussNewton {
                // The curvature is there in the exact mode only.
                let curvature = self.curvature[k].as_ref();
                let h =
                    robust::smoothed_hessian(sd, gain, weights, rd, curvature).map_err(failed)?;
                add_robust_hessian(&h, coef, blocks, cross, ww, nw);
            } else {
                let h = match r.hessian {
                    HessianMode::ResidualGaussNewton => {
                        robust::RobustHessian::gauss_newton(&rd.gauss_newton)
                    }
                    HessianMode::GaussNewton => {
                        robust::spectral_gauss_newton(sd, gain, weights, rd).map_err(failed)?
                    }
                    HessianMode::Exact => robust::exact_hessian_with_curvature(
                        sd,
                        gain,
                        weights,
                        rd,
                        self.curvature[k].as_ref(),
                    )
                    .map_err(failed)?,
                };
                add_robust_hessian(&h, coef, blocks, cross, ww, nw);
            }
        }
        if lay.ne > 0 || !lay.margin.is_empty() {
            let h = self.extra_hessian(x, k, lambda);
            hxx += h.zz.fixed_view::<NX, NX>(0, 0);
            hxu += h.zz.fixed_view::<NX, NU>(0, NX);
            huu += h.zz.fixed_view::<NU, NU>(NX, NX);
            let mut p = tri;
            if lay.ne > 0 {
                for q in 0..nw {
                    for j in 0..ns {
                        out[p] = h.wz[(q, j)];
                        p += 1;
                    }
                }
                if self.ellipsoid_index(k).is_some() {
                    for j in 0..ns {
                        for q in 0..lay.ne {
                            out[p] = h.ze[(j, q)];
                            p += 1;
                        }
                    }
                    for q in 0..nw {
                        for e in 0..lay.ne {
                            out[p] = h.we[(q, e)];
                            p += 1;
                        }
                    }
                    if !lay.margin.is_empty() {
                        for e in 0..lay.ne {
                            for f in 0..=e {
                                out[p] = h.ee[(e, f)];
                                p += 1;
                            }
                        }
                    }
                }
            }
            let mut p = 0;
            for q in 0..nw {
                for s in 0..=q {
                    ww[p] += h.ww[(q, s)];
                    p += 1;
                }
            }
        }
        write_stage_block(&hxx, &hxu, &huu, &mut out[..tri]);
        if self.has_kk(k) {
            let len = out.len();
            out[len - ww.len()..].copy_from_slice(ww);
            ww.fill(0.0);
        }
        check(all_finite_in(out.iter().chain(ww.iter())), || {
            format!("non-finite Hessian at stage {k}")
        })
    }

    /// Coefficient of the robust term's Hessian at stage `k` in the Lagrangian.
    fn robust_coef(&self, k: usize, obj_factor: f64, lambda: &[f64]) -> f64 {
        match self.res.form {
            RobustForm::Objective => obj_factor * self.res.alpha,
            RobustForm::Constraint => lambda[self.lay.row[k] + NX + self.lay.ng],
            RobustForm::Epigraph => -lambda[self.lay.row[k] + NX + self.lay.ng],
            RobustForm::Propagated | RobustForm::Off => 0.0,
        }
    }
}

/// Adds `coef` times a stage's robust Hessian: its `(x, u)` blocks into `blocks`, its `W`-`(x, u)`
/// rows into `cross` (row by row, `W` entries first) and the lower triangle of its `W`-`W` block
/// into `ww`.
#[inline(always)]
fn add_robust_hessian<H: StageHessian<NX, NU>, const NX: usize, const NU: usize>(
    h: &H,
    coef: f64,
    blocks: (
        &mut SMatrix<f64, NX, NX>,
        &mut SMatrix<f64, NX, NU>,
        &mut SMatrix<f64, NU, NU>,
    ),
    cross: &mut [f64],
    ww: &mut [f64],
    nw: usize,
) {
    *blocks.0 += h.xx() * coef;
    *blocks.1 += h.xu() * coef;
    *blocks.2 += h.uu() * coef;
    let mut p = 0;
    for q in 0..nw {
        for j in 0..NX {
            cross[p] = coef * h.wx(q, j);
            p += 1;
        }
        for j in 0..NU {
            cross[p] = coef * h.wu(q, j);
            p += 1;
        }
    }
    let mut p = 0;
    for q in 0..nw {
        for s in 0..=q {
            ww[p] += coef * h.ww(q, s);
            p += 1;
        }
    }
}

/// Writes the lower triangle of a symmetric `(x, u)` block, row by row, into `out`.
fn write_stage_block<const NX: usize, const NU: usize>(
    hxx: &SMatrix<f64, NX, NX>,
    hxu: &SMatrix<f64, NX, NU>,
    huu: &SMatrix<f64, NU, NU>,
    out: &mut [f64],
) {
    let ns = NX + NU;
    let mut p = 0;
    for i in 0..ns {
        for j in 0..=i {
            out[p] = match (i < NX, j < NX) {
                (true, true) => hxx[(i, j)],
                (false, true) => hxu[(j, i - NX)],
                (false, false) => huu[(i - NX, j - NX)],
                (true, false) => 0.0,
            };
            p += 1;
        }
    }
}

impl<M, const NX: usize, const NU: usize, C, G> NlpProblem for TrajectoryProblem<M, NX, NU, C, G>
where
    M: Model<NX, NU>,
    C: StageCost<NX, NU>,
    G: PathConstraints<NX, NU>,
{
    fn num_variables(&self) -> usize {
        self.lay.n
    }

    fn num_constraints(&self) -> usize {
        self.lay.m
    }

    fn variable_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        lower.fill(f64::NEG_INFINITY);
        upper.fill(f64::INFINITY);
        let r = &self.res;
        for k in 0..=r.horizon {
            let i = self.state_index(k);
            lower[i..i + NX].copy_from_slice(&r.x_lower);
            upper[i..i + NX].copy_from_slice(&r.x_upper);
            if k < r.horizon {
                let i = self.control_index(k);
                lower[i..i + NU].copy_from_slice(&r.u_lower);
                upper[i..i + NU].copy_from_slice(&r.u_upper);
            }
        }
        // Slacks bound d_max >= 0 from above, so they are non-negative too.
        lower[self.lay.slack0..self.lay.w0].fill(0.0);
        // The diagonal of every E_k is non-negative (E_k is positive semidefinite): without this
        // bound the linear trace cost is unbounded below along the linearised propagation.
        for k in 1..=r.horizon {
            if let Some(e) = self.ellipsoid_index(k) {
                for p in crate::robust::propagated::packed_diagonal(NX) {
                    lower[e + p] = 0.0;
                }
            }
        }
    }

    fn constraint_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        lower.fill(0.0);
        upper.fill(0.0);
        let lay = &self.lay;
        for k in 0..self.res.horizon {
            let r0 = lay.row[k] + NX;
            for i in 0..lay.ng {
                upper[r0 + i] = f64::INFINITY;
            }
            if let Some(i) = self.robust_index(k) {
                let r = r0 + lay.ng;
                match self.res.form {
                    RobustForm::Constraint => {
                        lower[r] = f64::NEG_INFINITY;
                        upper[r] = self.res.eps[i];
                    }
                    RobustForm::Epigraph => upper[r] = f64::INFINITY,
                    RobustForm::Objective | RobustForm::Propagated | RobustForm::Off => {}
                }
            }
            let m0 = self.margin_row(k);
            upper[m0..m0 + lay.margin.len()].fill(f64::INFINITY);
        }
    }

    fn initial_point(&self, x: &mut [f64]) {
        x.fill(0.0);
        let r = &self.res;
        for k in 0..=r.horizon {
            let i = self.state_index(k);
            x[i..i + NX].copy_from_slice(&r.x_init[k]);
            if k < r.horizon {
                let i = self.control_index(k);
                x[i..i + NU].copy_from_slice(&r.u_init[k]);
            }
        }
        let starts: Vec<usize> = match self.gain_index() {
            Some(w0) => vec![w0],
            None => (0..r.horizon)
                .filter_map(|k| self.stage_gain_index(k))
                .collect(),
        };
        for w0 in starts {
            for a in 0..NU {
                for b in 0..NX {
                    x[w0 + a * NX + b] = r.w_init[(a, b)];
                }
            }
        }
        // Every ellipsoid starts at Sigma_w, the least any E_k can be (E_k >= Sigma_w for k >= 1).
        // Propagating E_0 along the starting trajectory instead satisfies the propagation rows
        // but grows along an open-loop (W = 0) start, to traces ~100 times the optimal ones.
        for k in 1..=r.horizon {
            if let Some(i) = self.ellipsoid_index(k) {
                crate::robust::propagated::pack(&r.sigma_w, &mut x[i..i + self.lay.ne]);
            }
        }
    }

    fn jacobian_structure(&self) -> Vec<(usize, usize)> {
        let lay = &self.lay;
        let ns = NX + NU;
        let mut s = Vec::with_capacity(lay.jac_nnz);
        for i in 0..NX {
            s.push((i, i));
        }
        for k in 0..self.res.horizon {
            let r0 = lay.row[k];
            let z = self.state_index(k);
            let next = self.state_index(k + 1);
            for i in 0..NX {
                for j in 0..ns {
                    s.push((r0 + i, z + j));
                }
                s.push((r0 + i, next + i));
            }
            for g in 0..lay.ng {
                for j in 0..ns {
                    s.push((r0 + NX + g, z + j));
                }
            }
            if let Some(i) = self.robust_index(k)
                && matches!(self.res.form, RobustForm::Constraint | RobustForm::Epigraph)
            {
                let r = r0 + NX + lay.ng;
                for j in 0..ns {
                    s.push((r, z + j));
                }
                for q in 0..lay.nw {
                    s.push((r, self.gain_col(k) + q));
                }
                if self.res.form == RobustForm::Epigraph {
                    s.push((r, lay.slack0 + i));
                }
            }
            let p0 = self.propagation_row(k);
            for p in 0..lay.ne {
                if let Some(e) = self.ellipsoid_index(k) {
                    for q in 0..lay.ne {
                        s.push((p0 + p, e + q));
                    }
                }
                for j in 0..ns {
                    s.push((p0 + p, z + j));
                }
                if let Some(e) = self.ellipsoid_index(k + 1) {
                    s.push((p0 + p, e + p));
                }
                for q in 0..lay.nw {
                    s.push((p0 + p, self.gain_col(k) + q));
                }
            }
            let m0 = self.margin_row(k);
            for (i, mr) in lay.margin.iter().enumerate() {
                s.push((m0 + i, z + NX + mr.control));
                for b in 0..NX {
                    s.push((m0 + i, self.gain_col(k) + mr.control * NX + b));
                }
                if let Some(e) = self.ellipsoid_index(k) {
                    for q in 0..lay.ne {
                        s.push((m0 + i, e + q));
                    }
                }
            }
        }
        if self.res.terminal_constraint {
            let r0 = lay.row[self.res.horizon];
            for i in 0..NX {
                s.push((r0 + i, lay.x_last + i));
            }
        }
        debug_assert_eq!(s.len(), lay.jac_nnz);
        s
    }

    fn hessian_structure(&self) -> Vec<(usize, usize)> {
        let lay = &self.lay;
        let ns = NX + NU;
        let mut s = Vec::with_capacity(lay.hess_nnz);
        for k in 0..self.res.horizon {
            let z = self.state_index(k);
            for i in 0..ns {
                for j in 0..=i {
                    s.push((z + i, z + j));
                }
            }
            let g = self.gain_col(k);
            if self.has_wz(k) {
                for q in 0..lay.nw {
                    for j in 0..ns {
                        s.push((g + q, z + j));
                    }
                }
            }
            if let Some(e) = self.ellipsoid_index(k) {
                for j in 0..ns {
                    for q in 0..lay.ne {
                        s.push((z + j, e + q));
                    }
                }
                for q in 0..lay.nw {
                    for p in 0..lay.ne {
                        s.push((g + q, e + p));
                    }
                }
                if !lay.margin.is_empty() {
                    for p in 0..lay.ne {
                        for q in 0..=p {
                            s.push((e + p, e + q));
                        }
                    }
                }
            }
            if self.has_kk(k) {
                for q in 0..lay.nw {
                    for r in 0..=q {
                        s.push((g + q, g + r));
                    }
                }
            }
        }
        for i in 0..NX {
            for j in 0..=i {
                s.push((lay.x_last + i, lay.x_last + j));
            }
        }
        if !lay.stage_gains {
            for q in 0..lay.nw {
                for r in 0..=q {
                    s.push((lay.w0 + q, lay.w0 + r));
                }
            }
        }
        debug_assert_eq!(s.len(), lay.hess_nnz);
        s
    }

    fn objective(&mut self, x: &[f64]) -> Result<f64, EvalError> {
        check(all_finite(x), || "non-finite variables".into())?;
        let robust_value = self.res.form == RobustForm::Objective;
        if robust_value {
            self.ensure_values(x)?;
        }
        // The stages' costs on the pool, summed here in stage order: the bits of one loop.
        let (r, cost, stride) = (&self.res, &self.cost, self.lay.stride);
        let active = cost.is_active();
        for_each_stage(&mut self.stage_costs, |k, slot| {
            let (xk, uk) = point::<NX, NU>(x, k, stride);
            let dx = SVector::<f64, NX>::from(xk) - r.goal;
            let u = SVector::<f64, NU>::from(uk);
            slot[0] = dx.dot(&(r.q * dx)) + u.dot(&(r.r * u));
            if active {
                slot[1] = cost.cost(k, &xk, &uk);
            }
            Ok(())
        })?;
        let mut f = 0.0;
        for &[quadratic, user] in &self.stage_costs {
            f += quadratic;
            if active {
                f += user;
            }
        }
        let dx = SVector::<f64, NX>::from(self.state(x, r.horizon)) - r.goal;
        f += dx.dot(&(r.qn * dx));
        match r.form {
            RobustForm::Objective => {
                f += r.alpha * self.spec.iter().map(|s| s.value()).sum::<f64>()
            }
            RobustForm::Epigraph => {
                f += r.alpha * x[self.lay.slack0..self.lay.w0].iter().sum::<f64>()
            }
            RobustForm::Propagated => f += r.alpha * self.trace_sum(x),
            RobustForm::Constraint | RobustForm::Off => {}
        }
        check(f.is_finite(), || "non-finite objective".into())?;
        Ok(f)
    }

    fn gradient(&mut self, x: &[f64], grad: &mut [f64]) -> Result<(), EvalError> {
        check(all_finite(x), || "non-finite variables".into())?;
        if self.res.form == RobustForm::Objective {
            self.ensure_derivs(x)?;
        }
        let (n_st, stride, nw) = (self.res.horizon, self.lay.stride, self.lay.nw);
        let mut parts = std::mem::take(&mut self.parts);
        let this = &*self;
        let result = for_each_block(
            n_st,
            &|k| k * stride,
            &mut grad[..this.lay.x_last],
            &mut parts,
            nw,
            &|k, out, part| {
                this.gradient_stage(x, k, out, part);
                Ok(())
            },
        );
        sum_parts(&parts[..n_st * nw], &mut grad[self.lay.w0..]);
        self.parts = parts;
        result?;
        let r = &self.res;
        let dx = SVector::<f64, NX>::from(self.state(x, r.horizon)) - r.goal;
        let gn = (r.qn + r.qn.transpose()) * dx;
        grad[self.lay.x_last..self.lay.w0].fill(0.0);
        grad[self.lay.x_last..self.lay.x_last + NX].copy_from_slice(gn.as_slice());
        if r.form == RobustForm::Epigraph {
            grad[self.lay.slack0..self.lay.w0].fill(r.alpha);
        }
        if r.form == RobustForm::Propagated {
            let g = crate::robust::propagated::trace_gradient(&r.p);
            for k in r.robust_stages.clone() {
                if let Some(e) = self.ellipsoid_index(k + 1) {
                    for (q, gq) in g.iter().enumerate() {
                        grad[e + q] += r.alpha * gq;
                    }
                }
            }
        }
        check(all_finite(grad), || "non-finite gradient".into())
    }

    fn constraints(&mut self, x: &[f64], c: &mut [f64]) -> Result<(), EvalError> {
        check(all_finite(x), || "non-finite variables".into())?;
        self.ensure_values(x)?;
        let lay = &self.lay;
        let r = &self.res;
        let x0 = self.state(x, 0);
        for i in 0..NX {
            c[i] = x0[i] - r.x0[i];
        }
        // Each stage's rows from `lay.row[k]`, in parallel on long horizons.
        for_each_block(
            r.horizon,
            &|k| lay.row[k],
            &mut c[lay.row[0]..],
            &mut [],
            0,
            &|k, rows, _| {
                let next = self.state(x, k + 1);
                let f = &self.jac[k].f;
                for i in 0..NX {
                    rows[i] = next[i] - f[i];
                }
                if lay.ng > 0 {
                    let (xk, uk) = self.stage_point(x, k);
                    for g in 0..lay.ng {
                        rows[NX + g] = self.path.value(g, k, &xk, &uk);
                    }
                }
                if let Some(i) = self.robust_index(k) {
                    let row = NX + lay.ng;
                    match r.form {
                        RobustForm::Constraint => rows[row] = self.spec[i].value(),
                        RobustForm::Epigraph => {
                            rows[row] = x[lay.slack0 + i] - self.spec[i].value()
                        }
                        RobustForm::Objective | RobustForm::Propagated | RobustForm::Off => {}
                    }
                }
                if lay.ne > 0 || !lay.margin.is_empty() {
                    self.extra_constraints(x, k, rows);
                }
                Ok(())
            },
        )?;
        if r.terminal_constraint {
            let r0 = lay.row[r.horizon];
            let xn = self.state(x, r.horizon);
            for i in 0..NX {
                c[r0 + i] = xn[i] - r.goal[i];
            }
        }
        check(all_finite(c), || "non-finite constraints".into())
    }

    fn jacobian_values(&mut self, x: &[f64], values: &mut [f64]) -> Result<(), EvalError> {
        check(all_finite(x), || "non-finite variables".into())?;
        let robust_rows = matches!(self.res.form, RobustForm::Constraint | RobustForm::Epigraph);
        if robust_rows || self.lay.ne > 0 {
            self.ensure_derivs(x)?;
        } else {
            self.ensure_values(x)?;
        }
        let lay = &self.lay;
        let n_st = self.res.horizon;
        values[..NX].fill(1.0);
        for_each_block(
            n_st,
            &|k| lay.jac[k],
            &mut values[lay.jac[0]..],
            &mut [],
            0,
            &|k, out, _| {
                self.jacobian_stage(x, k, out);
                check(all_finite(out), || {
                    format!("non-finite Jacobian at stage {k}")
                })
            },
        )?;
        values[lay.jac[n_st]..].fill(1.0);
        Ok(())
    }

    fn hessian_values(
        &mut self,
        x: &[f64],
        obj_factor: f64,
        lambda: &[f64],
        values: &mut [f64],
    ) -> Result<(), EvalError> {
        check(all_finite(x), || "non-finite variables".into())?;
        self.ensure_derivs(x)?;
        let n_st = self.res.horizon;
        let nww = self.lay.nw * (self.lay.nw + 1) / 2;
        let ww_start = self.lay.hess[n_st + 1];
        let gains = self.gains();
        let mut parts = std::mem::take(&mut self.parts);
        let this = &*self;
        let result = for_each_block(
            n_st,
            &|k| this.lay.hess[k],
            &mut values[..this.lay.hess[n_st]],
            &mut parts,
            nww,
            &|k, out, ww| this.hessian_stage(x, k, &gains.at(x, k), obj_factor, lambda, out, ww),
        );
        // With per-stage gains the border is empty (the stage blocks hold K_k-K_k).
        sum_parts(&parts[..n_st * nww], &mut values[ww_start..]);
        self.parts = parts;
        result?;
        let r = &self.res;
        let qn = (r.qn + r.qn.transpose()) * obj_factor;
        let out = &mut values[self.lay.hess[n_st]..ww_start];
        let mut p = 0;
        for i in 0..NX {
            for j in 0..=i {
                out[p] = qn[(i, j)];
                p += 1;
            }
        }
        check(all_finite(&values[self.lay.hess[n_st]..]), || {
            "non-finite Hessian".into()
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_dual::HyperDualSVec64;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A stage scalar with the operations whose dual parts could round differently: products
    /// and quotients of variables, transcendental functions, powers, a branch.
    struct Twisty;

    impl StageScalar<3, 2> for Twisty {
        fn eval<D: Scalar>(&self, x: &[D; 3], u: &[D; 2]) -> D {
            let [a, b, c] = *x;
            let [p, w] = *u;
            let kink = if b > 0.0 { b * 0.3 } else { b * 0.1 };
            (b + p) / (a.sin() * 0.5 + 2.0) + (a * w).tanh() - c.powi(5) * 0.2
                + (b * b + 1.0).powf(0.7)
                + (a * p * w).cos() * c.atan()
                + a.exp() * w * w
                + (c * c + 1.0).sqrt() * p
                - kink
        }
    }

    /// [`scalar_gradient`] and [`scalar_hessian`] seeded with `num-dual`'s absent parts
    /// (`from_re`), the way they were written before the seeding module.
    fn absent_parts<S: StageScalar<NX, NU>, const NX: usize, const NU: usize>(
        f: &S,
        x: &[f64; NX],
        u: &[f64; NU],
    ) -> Vec<f64> {
        let xs: [DualSVec64<NX>; NX] =
            std::array::from_fn(|i| DualSVec64::from_re(x[i]).derivative(i));
        let uc: [DualSVec64<NX>; NU] = std::array::from_fn(|i| DualSVec64::from_re(u[i]));
        let rx = f.eval(&xs, &uc);
        let xc: [DualSVec64<NU>; NX] = std::array::from_fn(|i| DualSVec64::from_re(x[i]));
        let us: [DualSVec64<NU>; NU] =
            std::array::from_fn(|i| DualSVec64::from_re(u[i]).derivative(i));
        let ru = f.eval(&xc, &us);
        let xs: [Dual2SVec64<NX>; NX] =
            std::array::from_fn(|i| Dual2SVec64::from_re(x[i]).derivative(i));
        let uc: [Dual2SVec64<NX>; NU] = std::array::from_fn(|i| Dual2SVec64::from_re(u[i]));
        let hxx = f.eval(&xs, &uc).v2.unwrap_generic(Const::<NX>, Const::<NX>);
        let xc: [Dual2SVec64<NU>; NX] = std::array::from_fn(|i| Dual2SVec64::from_re(x[i]));
        let us: [Dual2SVec64<NU>; NU] =
            std::array::from_fn(|i| Dual2SVec64::from_re(u[i]).derivative(i));
        let huu = f.eval(&xc, &us).v2.unwrap_generic(Const::<NU>, Const::<NU>);
        let xh: [HyperDualSVec64<NX, NU>; NX] =
            std::array::from_fn(|i| HyperDualSVec64::from_re(x[i]).derivative1(i));
        let uh: [HyperDualSVec64<NX, NU>; NU] =
            std::array::from_fn(|i| HyperDualSVec64::from_re(u[i]).derivative2(i));
        let hxu = f
            .eval(&xh, &uh)
            .eps1eps2
            .unwrap_generic(Const::<NX>, Const::<NU>);
        let gx = rx.eps.unwrap_generic(Const::<NX>, U1);
        let gu = ru.eps.unwrap_generic(Const::<NU>, U1);
        let mut v = vec![rx.re];
        v.extend(gx.iter().chain(gu.iter()));
        v.extend(hxx.iter().chain(hxu.iter()).chain(huu.iter()));
        v
    }

    #[test]
    fn stored_zero_seeding_gives_the_bits_of_absent_parts() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let x: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.5..1.5));
            let u: [f64; 2] = std::array::from_fn(|_| rng.random_range(-1.5..1.5));
            let (v, gx, gu) = scalar_gradient(&Twisty, &x, &u);
            let (hxx, hxu, huu) = scalar_hessian(&Twisty, &x, &u);
            let mut now = vec![v];
            now.extend(gx.iter().chain(gu.iter()));
            now.extend(hxx.iter().chain(hxu.iter()).chain(huu.iter()));
            let before = absent_parts(&Twisty, &x, &u);
            let bits = |v: &[f64]| v.iter().map(|e| e.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&now), bits(&before), "at x = {x:?}, u = {u:?}");
        }
    }
    #[test]
    fn scalar_helpers_match_a_polynomial() {
        struct Poly;
        impl StageScalar<2, 1> for Poly {
            fn eval<D: Scalar>(&self, x: &[D; 2], u: &[D; 1]) -> D {
                x[0] * x[0] * u[0] + x[1].sin()
            }
        }
        let (v, gx, gu) = scalar_gradient(&Poly, &[2.0, 0.5], &[3.0]);
        assert!((v - (12.0 + 0.5f64.sin())).abs() < 1e-14);
        assert!((gx[0] - 12.0).abs() < 1e-14 && (gx[1] - 0.5f64.cos()).abs() < 1e-14);
        assert!((gu[0] - 4.0).abs() < 1e-14);
        let (hxx, hxu, huu) = scalar_hessian(&Poly, &[2.0, 0.5], &[3.0]);
        assert!((hxx[(0, 0)] - 6.0).abs() < 1e-14 && (hxx[(1, 1)] + 0.5f64.sin()).abs() < 1e-14);
        assert!((hxu[(0, 0)] - 4.0).abs() < 1e-14 && hxu[(1, 0)].abs() < 1e-14);
        assert!(huu[(0, 0)].abs() < 1e-14);
    }
}
