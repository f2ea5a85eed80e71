//! The iterate of a run and its optimality measures.
//!
//! In: an internal problem ([`Inner`]), the settings and a starting point. Out: the [`Solver`]
//! state every strategy reads and updates (the primal-dual iterate, its function values and
//! derivatives, the barrier parameter, the filter, the KKT system), the barrier function and
//! its gradient, and the [`Measures`] of optimality at the iterate: the scaled
//! [`OptimalityError`] the tests compare with `tol`, and the [`Unscaled`] parts compared with
//! `dual_inf_tol`, `constr_viol_tol` and `compl_inf_tol`.

use super::barrier::BoundSteps;
use super::direction::{Direction, Perturbation};
use super::filter::Filter;
use super::kkt::KktSystem;
use super::lbfgs::Lbfgs;
use super::line_search::Trial;
use super::problem::{EvalFail, Inner};
use super::settings::Settings;
use crate::linalg::vector::{dot, norm_1, norm_inf};

/// Factors to report the original problem's unscaled measures.
#[derive(Debug, Clone)]
pub(crate) struct Unscale {
    /// Objective scaling factor.
    pub obj: f64,
    /// Per constraint: its scaling factor.
    pub con: Vec<f64>,
    /// Per internal variable: the factor turning a scaled dual-infeasibility entry into an
    /// unscaled one (times `1 / obj`).
    pub var: Vec<f64>,
}

/// A primal-dual point: variables, constraint multipliers and bound multipliers.
#[derive(Debug)]
pub(crate) struct Point {
    pub w: Vec<f64>,
    pub lam: Vec<f64>,
    pub zl: Vec<f64>,
    pub zu: Vec<f64>,
}

/// Variables from which the barrier function's logarithms are taken in parallel.
const PARALLEL_BARRIER_MIN: usize = 1 << 16;

/// Variables per task of the barrier function's logarithms.
const BARRIER_CHUNK: usize = 1 << 14;

/// The bounds of the internal variables, as the barrier function reads them.
struct BarrierBounds<'b> {
    lo: &'b [f64],
    hi: &'b [f64],
    has_lo: &'b [bool],
    has_hi: &'b [bool],
}

/// `f - mu sum ln(slack)` over the finite bounds plus `kd * slack` for each bound whose
/// variable has no other. With `logs` the logarithms are first taken on the pool into that
/// buffer and then summed in the serial loop's order, so the value has the same bits.
fn barrier_value(
    b: &BarrierBounds<'_>,
    w: &[f64],
    f: f64,
    mu: f64,
    kd: f64,
    logs: Option<&mut Vec<f64>>,
) -> f64 {
    let n = w.len();
    let logs = logs.map(|logs| {
        use rayon::prelude::*;
        logs.resize(2 * n, 0.0);
        logs.par_chunks_mut(2 * BARRIER_CHUNK)
            .enumerate()
            .for_each(|(c, out)| {
                for (t, pair) in out.chunks_exact_mut(2).enumerate() {
                    let i = c * BARRIER_CHUNK + t;
                    pair[0] = if b.has_lo[i] {
                        (w[i] - b.lo[i]).ln()
                    } else {
                        0.0
                    };
                    pair[1] = if b.has_hi[i] {
                        (b.hi[i] - w[i]).ln()
                    } else {
                        0.0
                    };
                }
            });
        &logs[..]
    });
    let mut phi = f;
    for i in 0..n {
        if b.has_lo[i] {
            let s = w[i] - b.lo[i];
            phi -= mu * logs.map_or_else(|| s.ln(), |l| l[2 * i]);
            if !b.has_hi[i] {
                phi += kd * s;
            }
        }
        if b.has_hi[i] {
            let s = b.hi[i] - w[i];
            phi -= mu * logs.map_or_else(|| s.ln(), |l| l[2 * i + 1]);
            if !b.has_lo[i] {
                phi += kd * s;
            }
        }
    }
    phi
}

/// Sets `v` to `len` zeros, reusing its allocation.
pub(super) fn zero(v: &mut Vec<f64>, len: usize) {
    v.clear();
    v.resize(len, 0.0);
}

/// Scratch vectors reused by every iteration, so that the loop does not allocate. A buffer
/// taken out (`std::mem::take`) and not put back is simply reallocated on its next use.
#[derive(Default)]
pub(super) struct Work {
    /// KKT diagonal `Sigma` (length `n`).
    pub diag: Vec<f64>,
    /// Barrier gradient (length `n`).
    pub gp: Vec<f64>,
    /// The Lagrangian gradient (length `n`).
    pub gl: Vec<f64>,
    /// Newton right-hand side, kept across inertia corrections.
    pub rhs0: Vec<f64>,
    /// Right-hand side overwritten by the solve.
    pub rhs: Vec<f64>,
    /// The quality-function oracle's centring step (empty unless it runs).
    pub rhs_cen: Vec<f64>,
    /// The quality-function oracle's values per bound (empty unless it runs).
    pub qf: BoundSteps,
    /// Derivatives and multipliers at an accepted point, swapped with the current ones.
    grad_new: Vec<f64>,
    jac_new: Vec<f64>,
    lam_new: Vec<f64>,
    /// Iterate saved before a soft-restoration step.
    pub saved: SavedIterate,
    /// The barrier's logarithms, two per variable (filled only from
    /// [`PARALLEL_BARRIER_MIN`] variables).
    pub logs: Vec<f64>,
}

impl Work {
    /// Buffers for `n` variables, `m` constraints, `nnz_j` Jacobian entries and right-hand
    /// sides of length `k`.
    /// With `qf_bounds`, also the quality-function oracle's buffers for that many bounds.
    fn new(n: usize, m: usize, nnz_j: usize, k: usize, qf_bounds: Option<usize>) -> Self {
        Self {
            diag: vec![0.0; n],
            gp: vec![0.0; n],
            gl: vec![0.0; n],
            rhs0: vec![0.0; k],
            rhs: vec![0.0; k],
            rhs_cen: Vec::with_capacity(qf_bounds.map_or(0, |_| k)),
            qf: BoundSteps::with_capacity(qf_bounds.unwrap_or(0)),
            grad_new: vec![0.0; n],
            jac_new: vec![0.0; nnz_j],
            lam_new: vec![0.0; m],
            saved: SavedIterate::new(n, m, nnz_j),
            logs: Vec::new(),
        }
    }
}

/// A copy of the iterate, its multipliers and its first derivatives, in buffers allocated once
/// (`clone_from` into them keeps their allocations).
#[derive(Default)]
pub(super) struct SavedIterate {
    w: Vec<f64>,
    lam: Vec<f64>,
    zl: Vec<f64>,
    zu: Vec<f64>,
    f: f64,
    g: Vec<f64>,
    grad: Vec<f64>,
    jac: Vec<f64>,
}

impl SavedIterate {
    /// Buffers for `n` variables, `m` constraints and `nnz_j` Jacobian entries.
    pub fn new(n: usize, m: usize, nnz_j: usize) -> Self {
        Self {
            w: vec![0.0; n],
            lam: vec![0.0; m],
            zl: vec![0.0; n],
            zu: vec![0.0; n],
            f: 0.0,
            g: vec![0.0; m],
            grad: vec![0.0; n],
            jac: vec![0.0; nnz_j],
        }
    }
}

/// The state of a run: the problem, the iterate with its values and derivatives, the barrier
/// parameter and the filter. Every strategy is a method on it or takes it.
pub(crate) struct Solver<'a, 's> {
    pub st: &'s Settings,
    pub inner: &'a mut dyn Inner,
    pub n: usize,
    pub m: usize,
    pub lo: Vec<f64>,
    pub hi: Vec<f64>,
    pub has_lo: Vec<bool>,
    pub has_hi: Vec<bool>,
    pub kkt: Option<KktSystem>,
    pub(super) lbfgs: Option<Lbfgs>,
    pub(super) lr_v: Vec<f64>,
    pub(super) lr_k: Vec<f64>,
    // Current iterate and its values.
    pub w: Vec<f64>,
    pub lam: Vec<f64>,
    pub zl: Vec<f64>,
    pub zu: Vec<f64>,
    pub f: f64,
    pub grad: Vec<f64>,
    pub g: Vec<f64>,
    pub jac: Vec<f64>,
    pub(super) hess: Vec<f64>,
    pub mu: f64,
    /// The fraction-to-the-boundary parameter.
    pub(super) tau: f64,
    pub filter: Filter,
    pub theta_max: f64,
    pub(super) theta_min: f64,
    /// The inertia correction's memory (IPOPT's last `delta_w`, degenerate Jacobian).
    pub(super) perturbation: Perturbation,
    /// `J^T lambda` at the iterate, valid while `jtl_fresh` (cleared wherever `jac` or
    /// `lam` change): the measures, the log and the step read it several times an iteration.
    pub(super) jtl: Vec<f64>,
    jtl_fresh: bool,
    pub(super) restoration: bool,
    unscale: Option<Unscale>,
    pub(super) work: Work,
}

impl<'a, 's> Solver<'a, 's> {
    /// The state at `point` with barrier parameter `mu`, before any evaluation (the
    /// quality-function oracle's buffers allocated only where it can run).
    pub fn new(
        inner: &'a mut dyn Inner,
        st: &'s Settings,
        point: Point,
        mu: f64,
        restoration: bool,
        unscale: Option<Unscale>,
    ) -> Self {
        let n = inner.n();
        let m = inner.m();
        let lo = inner.lower().to_vec();
        let hi = inner.upper().to_vec();
        let has_lo: Vec<bool> = lo.iter().map(|v| v.is_finite()).collect();
        let has_hi: Vec<bool> = hi.iter().map(|v| v.is_finite()).collect();
        let lbfgs = if inner.exact_hessian() {
            None
        } else {
            Some(Lbfgs::new(n, st.limited_memory_max_history))
        };
        let rank = lbfgs.as_ref().map_or(0, |l| l.rank());
        let hess_len = inner.hess_structure().len();
        let jac_len = inner.jac_structure().len();
        // The quality-function oracle's buffers, allocated here only when it can run.
        let qf_bounds = super::barrier::oracle_can_run(st, restoration)
            .then(|| has_lo.iter().chain(&has_hi).filter(|&&b| b).count());
        Solver {
            st,
            inner,
            n,
            m,
            lo,
            hi,
            has_lo,
            has_hi,
            kkt: None,
            lbfgs,
            lr_v: Vec::new(),
            lr_k: Vec::new(),
            w: point.w,
            lam: point.lam,
            zl: point.zl,
            zu: point.zu,
            f: f64::NAN,
            grad: vec![0.0; n],
            g: vec![0.0; m],
            jac: vec![0.0; jac_len],
            hess: vec![0.0; hess_len],
            mu,
            tau: st.tau_min.max(1.0 - mu),
            filter: Filter::default(),
            theta_max: 0.0,
            theta_min: 0.0,
            perturbation: Perturbation::new(st),
            jtl: vec![0.0; n],
            jtl_fresh: false,
            restoration,
            unscale,
            work: Work::new(n, m, jac_len, n + m + rank, qf_bounds),
        }
    }

    /// The rank of the KKT matrix's low-rank block (the L-BFGS representation; 0 without).
    pub fn low_rank(&self) -> usize {
        self.lbfgs.as_ref().map_or(0, |l| l.rank())
    }

    /// The length of a KKT right-hand side.
    pub(super) fn rhs_len(&self) -> usize {
        self.n + self.m + self.low_rank()
    }

    /// Slack to the lower bound of variable `i` (1 without one), as in [`Self::slacks`].
    pub(super) fn slack_lo(&self, w: &[f64], i: usize) -> f64 {
        if self.has_lo[i] {
            w[i] - self.lo[i]
        } else {
            1.0
        }
    }

    /// Slack to the upper bound of variable `i` (1 without one), as in [`Self::slacks`].
    pub(super) fn slack_hi(&self, w: &[f64], i: usize) -> f64 {
        if self.has_hi[i] {
            self.hi[i] - w[i]
        } else {
            1.0
        }
    }

    /// The slacks to the lower and to the upper bounds at `w` (1 where a bound is missing).
    pub(super) fn slacks(&self, w: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let sl = (0..self.n).map(|i| self.slack_lo(w, i)).collect();
        let su = (0..self.n).map(|i| self.slack_hi(w, i)).collect();
        (sl, su)
    }

    /// The barrier function `phi_mu` (with IPOPT's linear damping for one-sided bounds); from
    /// [`PARALLEL_BARRIER_MIN`] variables its logarithms go through `logs`, a buffer kept by
    /// the caller ([`barrier_value`]).
    pub(super) fn barrier(&self, w: &[f64], f: f64, mu: f64, logs: &mut Vec<f64>) -> f64 {
        let bounds = BarrierBounds {
            lo: &self.lo,
            hi: &self.hi,
            has_lo: &self.has_lo,
            has_hi: &self.has_hi,
        };
        let logs = (self.n >= PARALLEL_BARRIER_MIN).then_some(logs);
        barrier_value(&bounds, w, f, mu, self.st.kappa_d * mu, logs)
    }

    /// [`Self::barrier`] at the current iterate.
    pub(super) fn barrier_at_iterate(&mut self) -> f64 {
        let mut logs = std::mem::take(&mut self.work.logs);
        let phi = self.barrier(&self.w, self.f, self.mu, &mut logs);
        self.work.logs = logs;
        phi
    }

    /// The barrier gradient into `gp`.
    pub(super) fn grad_barrier_into(&self, mu: f64, gp: &mut Vec<f64>) {
        let kd = self.st.kappa_d * mu;
        gp.clear();
        gp.extend_from_slice(&self.grad);
        for i in 0..self.n {
            if self.has_lo[i] {
                gp[i] -= mu / (self.w[i] - self.lo[i]);
                if !self.has_hi[i] {
                    gp[i] += kd;
                }
            }
            if self.has_hi[i] {
                gp[i] += mu / (self.hi[i] - self.w[i]);
                if !self.has_lo[i] {
                    gp[i] -= kd;
                }
            }
        }
    }

    /// `grad phi_mu^T d`, the barrier function's directional derivative.
    pub(super) fn barrier_slope(&mut self, d: &[f64]) -> f64 {
        let mut gp = std::mem::take(&mut self.work.gp);
        self.grad_barrier_into(self.mu, &mut gp);
        let v = dot(&gp, d);
        self.work.gp = gp;
        v
    }

    /// `J^T v`.
    pub(super) fn jt_mul(&self, jac: &[f64], v: &[f64]) -> Vec<f64> {
        let mut out = Vec::new();
        self.jt_mul_into(jac, v, &mut out);
        out
    }

    /// `J^T v` into `out`.
    fn jt_mul_into(&self, jac: &[f64], v: &[f64], out: &mut Vec<f64>) {
        zero(out, self.n);
        for (k, &(r, c)) in self.inner.jac_structure().iter().enumerate() {
            out[c] += jac[k] * v[r];
        }
    }

    /// Brings [`Self::jtl`] (`J^T lambda` at the iterate) up to date.
    pub(super) fn refresh_jtl(&mut self) {
        if !self.jtl_fresh {
            let mut jtl = std::mem::take(&mut self.jtl);
            self.jt_mul_into(&self.jac, &self.lam, &mut jtl);
            self.jtl = jtl;
            self.jtl_fresh = true;
        }
    }

    /// Marks `J^T lambda` stale (after `lambda` or the Jacobian changed).
    pub(super) fn multipliers_changed(&mut self) {
        self.jtl_fresh = false;
    }

    /// `grad f + J^T lambda - z_L + z_U` into `gl`.
    pub(super) fn grad_lag_into(&mut self, gl: &mut Vec<f64>) {
        self.refresh_jtl();
        gl.clear();
        gl.extend((0..self.n).map(|i| self.jtl[i] + (self.grad[i] - self.zl[i] + self.zu[i])));
    }

    /// Scaled optimality error `E_mu` and its parts.
    pub(super) fn errors(&mut self, mu: f64) -> OptimalityError {
        self.measures().errors(mu)
    }

    /// The optimality measures at the iterate, for any `mu`: one pass over the bounds and one
    /// over the Lagrangian gradient serve every error the iteration asks for, scaled and
    /// unscaled.
    pub(super) fn measures(&mut self) -> Measures {
        let s_max: f64 = 100.0;
        let zsum = norm_1(&self.zl) + norm_1(&self.zu);
        let s_d =
            (s_max.max((norm_1(&self.lam) + zsum) / ((self.m + self.n).max(1) as f64))) / s_max;
        let s_c = (s_max.max(zsum / (self.n.max(1) as f64))) / s_max;
        let products = self
            .bound_products()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            });
        // The largest `|slack z|` is at one of the two ends as well.
        let (lo, hi) = products;
        let compl = if lo <= hi {
            lo.abs().max(hi.abs())
        } else {
            0.0
        };
        let mut gl = std::mem::take(&mut self.work.gl);
        self.grad_lag_into(&mut gl);
        let dual = norm_inf(&gl);
        let primal = norm_inf(&self.g);
        let unscaled = match &self.unscale {
            Some(u) => Unscaled {
                dual: (0..self.n).fold(0.0_f64, |a, i| a.max((gl[i] * u.var[i]).abs())) / u.obj,
                primal: self.inf_pr_unscaled(&self.g),
                compl: compl / u.obj,
            },
            None => Unscaled {
                dual,
                primal,
                compl,
            },
        };
        self.work.gl = gl;
        Measures {
            s_d,
            s_c,
            dual,
            primal,
            products,
            unscaled,
        }
    }

    /// The products `slack * z` of the finite bounds, per variable its lower bound first.
    pub(super) fn bound_products(&self) -> impl Iterator<Item = f64> + '_ {
        (0..self.n).flat_map(move |i| {
            let lo = self.has_lo[i].then(|| self.slack_lo(&self.w, i) * self.zl[i]);
            let hi = self.has_hi[i].then(|| self.slack_hi(&self.w, i) * self.zu[i]);
            lo.into_iter().chain(hi)
        })
    }

    /// Average and smallest products `slack * z` over the bounds (`None` without bounds).
    pub(super) fn complementarity(&self) -> Option<(f64, f64)> {
        let (sum, min, count) = self
            .bound_products()
            .fold((0.0, f64::INFINITY, 0usize), |(s, m, k), c| {
                (s + c, m.min(c), k + 1)
            });
        (count > 0).then(|| (sum / count as f64, min))
    }

    /// Unscaled dual infeasibility, constraint violation and complementarity (max norms).
    pub(super) fn unscaled(&mut self) -> Unscaled {
        self.measures().unscaled
    }

    fn inf_pr_unscaled(&self, g: &[f64]) -> f64 {
        match &self.unscale {
            Some(u) => (0..self.m).fold(0.0_f64, |a, i| a.max((g[i] / u.con[i]).abs())),
            None => norm_inf(g),
        }
    }

    /// The objective in the user's scale.
    pub(super) fn objective_unscaled(&self) -> f64 {
        match &self.unscale {
            Some(u) => self.f / u.obj,
            None => self.f,
        }
    }

    /// Evaluates everything at the current `w` (the starting point).
    pub(super) fn evaluate_start(&mut self) -> Result<(), EvalFail> {
        self.f = self.inner.f(&self.w)?;
        self.inner.grad(&self.w, &mut self.grad)?;
        self.inner.g(&self.w, &mut self.g)?;
        self.jtl_fresh = false;
        self.inner.jac(&self.w, &mut self.jac)?;
        Ok(())
    }

    /// The Lagrangian Hessian at the iterate, or the L-BFGS block.
    pub(super) fn eval_hessian(&mut self) -> Result<(), EvalFail> {
        if self.inner.exact_hessian() {
            let w = std::mem::take(&mut self.w);
            let r = self.inner.hess(&w, 1.0, &self.lam, &mut self.hess);
            self.w = w;
            r
        } else {
            if let Some(l) = &self.lbfgs {
                l.block(&mut self.lr_v, &mut self.lr_k);
            }
            Ok(())
        }
    }

    /// Accepts a trial point: new derivatives, multipliers, safeguard, L-BFGS pair.
    /// On success the iterate's buffers are swapped with `t`'s (which then holds the old point).
    pub(super) fn accept(
        &mut self,
        t: &mut Trial,
        dir: &Direction,
        alpha: f64,
        alpha_z: f64,
    ) -> Result<(), EvalFail> {
        let mut grad = std::mem::take(&mut self.work.grad_new);
        let mut jac = std::mem::take(&mut self.work.jac_new);
        zero(&mut grad, self.n);
        zero(&mut jac, self.jac.len());
        let r = self
            .inner
            .grad(&t.w, &mut grad)
            .and_then(|()| self.inner.jac(&t.w, &mut jac));
        if let Err(e) = r {
            (self.work.grad_new, self.work.jac_new) = (grad, jac);
            return Err(e);
        }
        let mut lam_new = std::mem::take(&mut self.work.lam_new);
        lam_new.clear();
        lam_new.extend((0..self.m).map(|i| self.lam[i] + alpha * dir.dlam[i]));
        if self.lbfgs.is_some() {
            let old = self.jt_mul(&self.jac, &lam_new);
            let new = self.jt_mul(&jac, &lam_new);
            let s: Vec<f64> = (0..self.n).map(|i| t.w[i] - self.w[i]).collect();
            let y: Vec<f64> = (0..self.n)
                .map(|i| (grad[i] + new[i]) - (self.grad[i] + old[i]))
                .collect();
            if let Some(l) = self.lbfgs.as_mut() {
                l.update(s, y);
            }
        }
        for i in 0..self.n {
            self.zl[i] += alpha_z * dir.dzl[i];
            self.zu[i] += alpha_z * dir.dzu[i];
        }
        std::mem::swap(&mut self.w, &mut t.w);
        self.f = t.f;
        std::mem::swap(&mut self.g, &mut t.g);
        self.work.grad_new = std::mem::replace(&mut self.grad, grad);
        self.work.jac_new = std::mem::replace(&mut self.jac, jac);
        self.work.lam_new = std::mem::replace(&mut self.lam, lam_new);
        self.jtl_fresh = false;
        self.safeguard_z();
        Ok(())
    }

    /// `z <- max(min(z, kappa_sigma mu / s), mu / (kappa_sigma s))`.
    pub fn safeguard_z(&mut self) {
        let k = self.st.kappa_sigma;
        for i in 0..self.n {
            if self.has_lo[i] {
                let sl = self.slack_lo(&self.w, i);
                self.zl[i] = self.zl[i].min(k * self.mu / sl).max(self.mu / (k * sl));
            }
            if self.has_hi[i] {
                let su = self.slack_hi(&self.w, i);
                self.zu[i] = self.zu[i].min(k * self.mu / su).max(self.mu / (k * su));
            }
        }
    }

    /// Copies the iterate, its multipliers and first derivatives into `into`.
    pub(super) fn save_iterate(&self, into: &mut SavedIterate) {
        into.w.clone_from(&self.w);
        into.lam.clone_from(&self.lam);
        into.zl.clone_from(&self.zl);
        into.zu.clone_from(&self.zu);
        into.f = self.f;
        into.g.clone_from(&self.g);
        into.grad.clone_from(&self.grad);
        into.jac.clone_from(&self.jac);
    }

    /// Exchanges the iterate with a saved one (restores it; `saved` then holds the other).
    pub(super) fn swap_iterate(&mut self, saved: &mut SavedIterate) {
        std::mem::swap(&mut self.w, &mut saved.w);
        std::mem::swap(&mut self.lam, &mut saved.lam);
        std::mem::swap(&mut self.zl, &mut saved.zl);
        std::mem::swap(&mut self.zu, &mut saved.zu);
        std::mem::swap(&mut self.f, &mut saved.f);
        std::mem::swap(&mut self.g, &mut saved.g);
        std::mem::swap(&mut self.grad, &mut saved.grad);
        std::mem::swap(&mut self.jac, &mut saved.jac);
        self.jtl_fresh = false;
    }
}

/// IPOPT's scaled optimality error `E_mu` and its three parts, each already divided by its
/// scaling (`s_d`, `s_c`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct OptimalityError {
    /// The largest of the three parts.
    pub overall: f64,
    /// `||grad L||_inf / s_d`.
    pub dual: f64,
    /// `||g||_inf`.
    pub primal: f64,
    /// `max |slack z - mu| / s_c`.
    pub compl: f64,
}

/// The unscaled measures of the original problem (max norms): what IPOPT compares with
/// `dual_inf_tol`, `constr_viol_tol` and `compl_inf_tol`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Unscaled {
    /// Dual infeasibility.
    pub dual: f64,
    /// Constraint violation.
    pub primal: f64,
    /// Complementarity.
    pub compl: f64,
}

/// The optimality measures at an iterate ([`Solver::measures`]).
#[derive(Debug, Clone, Copy)]
pub(super) struct Measures {
    /// IPOPT's scalings of the dual infeasibility and of the complementarity.
    s_d: f64,
    s_c: f64,
    /// `||grad L||_inf` and `||g||_inf`.
    pub dual: f64,
    primal: f64,
    /// The smallest and largest product `slack * z` over the finite bounds (`lo > hi`: none).
    products: (f64, f64),
    /// [`Solver::unscaled`].
    pub unscaled: Unscaled,
}

impl Measures {
    /// Scaled optimality error `E_mu` and its parts. The largest `|slack z - mu|` is at the
    /// smallest or the largest product (rounding is monotone), so it equals the largest over
    /// all the bounds bit for bit.
    pub fn errors(&self, mu: f64) -> OptimalityError {
        let (lo, hi) = self.products;
        let compl = if lo <= hi {
            (lo - mu).abs().max((hi - mu).abs())
        } else {
            0.0
        };
        let overall = (self.dual / self.s_d)
            .max(self.primal)
            .max(compl / self.s_c);
        OptimalityError {
            overall,
            dual: self.dual / self.s_d,
            primal: self.primal,
            compl: compl / self.s_c,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The barrier function with its logarithms taken on the pool has the serial loop's bits,
    /// with bounds on either side, both, none, and a slack that is negative (NaN) or zero.
    #[test]
    fn barrier_logarithms_on_the_pool_give_the_serial_bits() {
        let n = 3 * BARRIER_CHUNK + 123;
        let v = |i: usize, k: f64| ((i as f64 * k).sin() * 1e3).fract();
        let lo: Vec<f64> = (0..n).map(|i| v(i, 0.37) - 2.0).collect();
        let hi: Vec<f64> = (0..n).map(|i| v(i, 0.71) + 2.0).collect();
        let has_lo: Vec<bool> = (0..n).map(|i| i % 3 != 0).collect();
        let has_hi: Vec<bool> = (0..n).map(|i| i % 5 < 2).collect();
        let mut w: Vec<f64> = (0..n).map(|i| v(i, 0.13)).collect();
        let b = BarrierBounds {
            lo: &lo,
            hi: &hi,
            has_lo: &has_lo,
            has_hi: &has_hi,
        };
        let mut logs = Vec::new();
        let (mu, kd) = (0.1, 1e-5);
        let serial = barrier_value(&b, &w, 2.5, mu, kd, None);
        let pooled = barrier_value(&b, &w, 2.5, mu, kd, Some(&mut logs));
        assert!(serial.is_finite());
        assert_eq!(serial.to_bits(), pooled.to_bits());
        // A slack at zero gives +inf, a negative one NaN, either way.
        for (i, at) in [(1, lo[1]), (n - 1, lo[n - 1] - 1.0)] {
            w[i] = at;
            let serial = barrier_value(&b, &w, 2.5, mu, kd, None);
            let pooled = barrier_value(&b, &w, 2.5, mu, kd, Some(&mut logs));
            assert!(!serial.is_finite());
            assert_eq!(serial.to_bits(), pooled.to_bits());
        }
    }
}
