//! The interior-point iterations on an [`Inner`] problem: barrier update, Newton step with
//! inertia correction, fraction to the boundary, filter line search with second-order
//! correction, bound-multiplier safeguard, termination tests.
//!
//! In: an internal problem, a starting point with multipliers and barrier parameter, and the
//! shared bookkeeping (iteration counter, records, observer, clocks). Out: an [`Outcome`]: the
//! final iterate and how the run ended. The restoration phase ([`super::restoration`]) runs
//! this same loop on its own problem.

use std::collections::VecDeque;
use std::ops::ControlFlow;
use std::time::Instant;

use super::filter::{Filter, le_tol};
use super::lbfgs::Lbfgs;
use super::log::Observer;
use super::problem::{EvalFail, Inner};
use super::restoration;
use super::settings::{AdaptiveMuGlobalization, MuOracle, MuStrategy, Settings};
use super::solution::{IterationRecord, StepTag as Tag};
use super::status::Status;
use crate::kkt::{KktSystem, KktValues, Refinement};
use crate::linsolve::{Inertia, LinearSolver, LinsolveError, Ordering};

/// Bookkeeping shared by the main run and the restoration runs.
pub(crate) struct Shared<'o> {
    pub iter: usize,
    pub records: Vec<IterationRecord>,
    pub start: Instant,
    pub observer: &'o mut dyn Observer,
    pub la_seconds: f64,
    pub factorizations: usize,
    pub linear_solves: usize,
    /// The backend of the main KKT matrix (the restoration's is not counted).
    pub linear_solver: LinearSolver,
}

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

/// Where a run starts.
#[derive(Debug)]
pub(crate) struct Start {
    pub w: Vec<f64>,
    pub lam: Vec<f64>,
    pub zl: Vec<f64>,
    pub zu: Vec<f64>,
    pub mu: f64,
    /// Compute `lambda` by least squares at the start.
    pub ls_lambda: bool,
    pub restoration: bool,
    /// A KKT system already analysed for this problem (the restoration's: the original one
    /// with the slack pairs condensed); `None`: analysed at the start.
    pub kkt: Option<KktSystem>,
}

/// How a run ended, beyond the public statuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum End {
    Status(Status),
    /// Restoration reached a point acceptable to the original problem.
    RestoReturned,
    /// The restoration problem converged (a stationary point of the infeasibility).
    RestoConverged,
}

/// The final state of a run.
#[derive(Debug)]
pub(crate) struct Outcome {
    pub end: End,
    pub w: Vec<f64>,
    pub lam: Vec<f64>,
    pub zl: Vec<f64>,
    pub zu: Vec<f64>,
    pub f: f64,
    pub g: Vec<f64>,
    pub grad_lag: Vec<f64>,
    pub nlp_error: f64,
    pub message: String,
    /// The run's KKT system (`None` when the run ended before its analysis was kept).
    pub kkt: Option<KktSystem>,
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm_inf(a: &[f64]) -> f64 {
    a.iter().fold(0.0_f64, |m, x| m.max(x.abs()))
}

fn norm_1(a: &[f64]) -> f64 {
    a.iter().map(|x| x.abs()).sum()
}

/// A trial point with its function values (a buffer reused by every line-search trial).
#[derive(Default)]
struct Trial {
    w: Vec<f64>,
    f: f64,
    g: Vec<f64>,
    theta: f64,
    phi: f64,
}

/// Outcome of the step computation.
enum StepFail {
    /// The matrix could not be made to have the right inertia.
    Perturbation,
    /// The linear solver failed (non-finite entries, ...).
    Linear(String),
}

/// Search direction (a buffer reused by every iteration).
#[derive(Default)]
struct Direction {
    dx: Vec<f64>,
    dlam: Vec<f64>,
    dzl: Vec<f64>,
    dzu: Vec<f64>,
}

/// Scratch vectors reused by every iteration, so that the loop does not allocate. A buffer
/// taken out (`std::mem::take`) and not put back is simply reallocated on its next use.
#[derive(Default)]
struct Work {
    /// KKT diagonal `Sigma` (length `n`).
    diag: Vec<f64>,
    /// Barrier gradient (length `n`).
    gp: Vec<f64>,
    /// The Lagrangian gradient (length `n`).
    gl: Vec<f64>,
    /// Newton right-hand side, kept across inertia corrections.
    rhs0: Vec<f64>,
    /// Right-hand side overwritten by the solve.
    rhs: Vec<f64>,
    /// The quality-function oracle's centring step (empty unless it runs).
    rhs_cen: Vec<f64>,
    /// The quality-function oracle's values per bound (empty unless it runs).
    qf: BoundSteps,
    /// Derivatives and multipliers at an accepted point, swapped with the current ones.
    grad_new: Vec<f64>,
    jac_new: Vec<f64>,
    lam_new: Vec<f64>,
    /// Iterate saved before a soft-restoration step.
    saved: SavedIterate,
    /// The barrier's logarithms, two per variable (filled only from
    /// [`PARALLEL_BARRIER_MIN`] variables).
    logs: Vec<f64>,
}

/// A copy of the iterate, its multipliers and its first derivatives, in buffers allocated once
/// (`clone_from` into them keeps their allocations).
#[derive(Default)]
struct SavedIterate {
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
    fn new(n: usize, m: usize, nnz_j: usize) -> Self {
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

impl Trial {
    fn new(n: usize, m: usize) -> Self {
        Self {
            w: vec![0.0; n],
            f: 0.0,
            g: vec![0.0; m],
            theta: 0.0,
            phi: 0.0,
        }
    }
}

impl Direction {
    fn new(n: usize, m: usize) -> Self {
        Self {
            dx: vec![0.0; n],
            dlam: vec![0.0; m],
            dzl: vec![0.0; n],
            dzu: vec![0.0; n],
        }
    }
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
fn zero(v: &mut Vec<f64>, len: usize) {
    v.clear();
    v.resize(len, 0.0);
}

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
    lbfgs: Option<Lbfgs>,
    lr_v: Vec<f64>,
    lr_k: Vec<f64>,
    // Current iterate and its values.
    pub w: Vec<f64>,
    pub lam: Vec<f64>,
    pub zl: Vec<f64>,
    pub zu: Vec<f64>,
    pub f: f64,
    pub grad: Vec<f64>,
    pub g: Vec<f64>,
    pub jac: Vec<f64>,
    hess: Vec<f64>,
    pub mu: f64,
    tau: f64,
    pub filter: Filter,
    pub theta_max: f64,
    theta_min: f64,
    dw_last: f64,
    /// Consecutive iterations whose matrix needed `delta_c` (and no `delta_w`).
    dc_streak: usize,
    jac_degenerate: bool,
    /// `J^T lambda` at the iterate, valid while `jtl_fresh` (cleared wherever `jac` or
    /// `lam` change): the measures, the log and the step read it several times an iteration.
    jtl: Vec<f64>,
    jtl_fresh: bool,
    restoration: bool,
    unscale: Option<Unscale>,
    work: Work,
}

impl<'a, 's> Solver<'a, 's> {
    /// Slack to the lower bound of variable `i` (1 without one), as in [`Self::slacks`].
    fn slack_lo(&self, w: &[f64], i: usize) -> f64 {
        if self.has_lo[i] {
            w[i] - self.lo[i]
        } else {
            1.0
        }
    }

    /// Slack to the upper bound of variable `i` (1 without one), as in [`Self::slacks`].
    fn slack_hi(&self, w: &[f64], i: usize) -> f64 {
        if self.has_hi[i] {
            self.hi[i] - w[i]
        } else {
            1.0
        }
    }

    pub fn slacks(&self, w: &[f64]) -> (Vec<f64>, Vec<f64>) {
        let sl = (0..self.n)
            .map(|i| {
                if self.has_lo[i] {
                    w[i] - self.lo[i]
                } else {
                    1.0
                }
            })
            .collect();
        let su = (0..self.n)
            .map(|i| {
                if self.has_hi[i] {
                    self.hi[i] - w[i]
                } else {
                    1.0
                }
            })
            .collect();
        (sl, su)
    }

    /// The barrier function `phi_mu` (with IPOPT's linear damping for one-sided bounds); from
    /// [`PARALLEL_BARRIER_MIN`] variables its logarithms go through `logs`, a buffer kept by
    /// the caller ([`barrier_value`]).
    fn barrier(&self, w: &[f64], f: f64, mu: f64, logs: &mut Vec<f64>) -> f64 {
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
    fn barrier_at_iterate(&mut self) -> f64 {
        let mut logs = std::mem::take(&mut self.work.logs);
        let phi = self.barrier(&self.w, self.f, self.mu, &mut logs);
        self.work.logs = logs;
        phi
    }

    /// The barrier gradient into `gp`.
    fn grad_barrier_into(&self, mu: f64, gp: &mut Vec<f64>) {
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
    fn barrier_slope(&mut self, d: &[f64]) -> f64 {
        let mut gp = std::mem::take(&mut self.work.gp);
        self.grad_barrier_into(self.mu, &mut gp);
        let v = dot(&gp, d);
        self.work.gp = gp;
        v
    }

    /// `J^T v`.
    pub fn jt_mul(&self, jac: &[f64], v: &[f64]) -> Vec<f64> {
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
    fn refresh_jtl(&mut self) {
        if !self.jtl_fresh {
            let mut jtl = std::mem::take(&mut self.jtl);
            self.jt_mul_into(&self.jac, &self.lam, &mut jtl);
            self.jtl = jtl;
            self.jtl_fresh = true;
        }
    }

    /// `grad f + J^T lambda - z_L + z_U`.
    pub fn grad_lag(&mut self) -> Vec<f64> {
        let mut gl = Vec::new();
        self.grad_lag_into(&mut gl);
        gl
    }

    /// `grad f + J^T lambda - z_L + z_U` into `gl`.
    fn grad_lag_into(&mut self, gl: &mut Vec<f64>) {
        self.refresh_jtl();
        gl.clear();
        gl.extend((0..self.n).map(|i| self.jtl[i] + (self.grad[i] - self.zl[i] + self.zu[i])));
    }

    /// Scaled optimality error `E_mu` and its parts (dual, primal, complementarity).
    fn errors(&mut self, mu: f64) -> (f64, f64, f64, f64) {
        self.measures().errors(mu)
    }

    /// The optimality measures at the iterate, for any `mu`: one pass over the bounds and one
    /// over the Lagrangian gradient serve every error the iteration asks for, scaled and
    /// unscaled.
    fn measures(&mut self) -> Measures {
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
            Some(u) => (
                (0..self.n).fold(0.0_f64, |a, i| a.max((gl[i] * u.var[i]).abs())) / u.obj,
                self.inf_pr_unscaled(&self.g),
                compl / u.obj,
            ),
            None => (dual, primal, compl),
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
    fn bound_products(&self) -> impl Iterator<Item = f64> + '_ {
        (0..self.n).flat_map(move |i| {
            let lo = self.has_lo[i].then(|| self.slack_lo(&self.w, i) * self.zl[i]);
            let hi = self.has_hi[i].then(|| self.slack_hi(&self.w, i) * self.zu[i]);
            lo.into_iter().chain(hi)
        })
    }

    /// Average and smallest products `slack * z` over the bounds (`None` without bounds).
    fn complementarity(&self) -> Option<(f64, f64)> {
        let (sum, min, count) = self
            .bound_products()
            .fold((0.0, f64::INFINITY, 0usize), |(s, m, k), c| {
                (s + c, m.min(c), k + 1)
            });
        (count > 0).then(|| (sum / count as f64, min))
    }

    /// IPOPT's primal-dual quality measure of the adaptive update (squared 2-norms of the dual
    /// and primal infeasibility and of the complementarity, each over its dimension).
    fn pd_quality(&mut self) -> f64 {
        let mut gl = std::mem::take(&mut self.work.gl);
        self.grad_lag_into(&mut gl);
        let dual = dot(&gl, &gl) / self.n.max(1) as f64;
        self.work.gl = gl;
        let primal = dot(&self.g, &self.g) / self.m.max(1) as f64;
        let (compl, count) = self
            .bound_products()
            .fold((0.0, 0usize), |(s, k), c| (s + c * c, k + 1));
        dual + primal + compl / count.max(1) as f64
    }

    /// Unscaled dual infeasibility, constraint violation and complementarity (max norms).
    pub fn unscaled(&mut self) -> (f64, f64, f64) {
        self.measures().unscaled
    }

    fn inf_pr_unscaled(&self, g: &[f64]) -> f64 {
        match &self.unscale {
            Some(u) => (0..self.m).fold(0.0_f64, |a, i| a.max((g[i] / u.con[i]).abs())),
            None => norm_inf(g),
        }
    }

    fn objective_unscaled(&self) -> f64 {
        match &self.unscale {
            Some(u) => self.f / u.obj,
            None => self.f,
        }
    }

    fn refinement(&self) -> Refinement {
        Refinement {
            min_steps: self.st.min_refinement_steps,
            max_steps: self.st.max_refinement_steps,
            residual_ratio_max: self.st.residual_ratio_max,
        }
    }

    /// Assembles and factors the KKT matrix; `retry`: only the diagonal, `dw` or `dc` differ
    /// from the matrix factored last (an inertia correction's next attempt).
    #[allow(clippy::too_many_arguments)]
    fn assemble_factor(
        &mut self,
        sh: &mut Shared<'_>,
        hess_zero: bool,
        retry: bool,
        diag: &[f64],
        dw: f64,
        dc: f64,
    ) -> Result<Inertia, LinsolveError> {
        let t = Instant::now();
        let zeros;
        let hess: &[f64] = if hess_zero {
            zeros = vec![0.0; self.hess.len()];
            &zeros
        } else {
            &self.hess
        };
        let low_rank = if self.lbfgs.is_some() {
            Some((&self.lr_v[..], &self.lr_k[..]))
        } else {
            None
        };
        let kkt = self.kkt.as_mut().ok_or(LinsolveError::NotFactored)?;
        let values = KktValues {
            hessian: hess,
            diagonal: diag,
            jacobian: &self.jac,
            delta_w: dw,
            delta_c: dc,
            low_rank,
        };
        let r = if retry {
            kkt.assemble_diagonal(&values)
        } else {
            kkt.assemble(&values)
        }
        .and_then(|_| kkt.factor());
        sh.factorizations += 1;
        sh.la_seconds += t.elapsed().as_secs_f64();
        r
    }

    fn kkt_solve(&mut self, sh: &mut Shared<'_>, rhs: &mut [f64]) -> Result<f64, LinsolveError> {
        let t = Instant::now();
        let refine = self.refinement();
        let kkt = self.kkt.as_mut().ok_or(LinsolveError::NotFactored)?;
        let r = kkt.solve(rhs, refine);
        sh.linear_solves += 1 + r.as_ref().map(|x| x.refinement_steps).unwrap_or(0);
        sh.la_seconds += t.elapsed().as_secs_f64();
        r.map(|x| x.residual_ratio)
    }

    /// [`KktSystem::solve_unrefined`] with the solver's counts.
    fn kkt_solve_unrefined(
        &mut self,
        sh: &mut Shared<'_>,
        rhs: &mut [f64],
    ) -> Result<(), LinsolveError> {
        let t = Instant::now();
        let kkt = self.kkt.as_mut().ok_or(LinsolveError::NotFactored)?;
        let r = kkt.solve_unrefined(rhs);
        sh.linear_solves += 1;
        sh.la_seconds += t.elapsed().as_secs_f64();
        r
    }

    /// [`KktSystem::improve`] with the solver's counts; without `min_refinement_steps`: the
    /// residual decides.
    fn kkt_improve(
        &mut self,
        sh: &mut Shared<'_>,
        b: &[f64],
        x: &mut [f64],
    ) -> Result<f64, LinsolveError> {
        let t = Instant::now();
        let refine = Refinement {
            min_steps: 0,
            ..self.refinement()
        };
        let kkt = self.kkt.as_mut().ok_or(LinsolveError::NotFactored)?;
        let r = kkt.improve(b, x, refine);
        sh.linear_solves += r.as_ref().map_or(0, |x| x.refinement_steps);
        sh.la_seconds += t.elapsed().as_secs_f64();
        r.map(|x| x.residual_ratio)
    }

    fn rhs_len(&self) -> usize {
        self.n + self.m + self.lbfgs.as_ref().map_or(0, |l| l.rank())
    }

    /// Least-squares multipliers: `[I J^T; J 0] [v; lambda] = [-(grad f - z_L + z_U); 0]`.
    fn least_squares_lambda(&mut self, sh: &mut Shared<'_>) {
        if self.m == 0 {
            return;
        }
        let ones = vec![1.0; self.n];
        // The low-rank block is zero here (empty history): it does not change the solution.
        // With `perturb_always_cd` the first try is regularised too: the band ordering's
        // constraint-row ends would pivot on zero.
        let tries: &[f64] = if self.st.perturb_always_cd {
            &[1e-8]
        } else {
            &[0.0, 1e-8]
        };
        for &dc in tries {
            let inertia = match self.assemble_factor(sh, true, false, &ones, 0.0, dc) {
                Ok(i) => i,
                Err(_) => break,
            };
            let expected = self.kkt.as_ref().map(|k| k.expected_inertia());
            if Some(inertia) != expected {
                continue;
            }
            let mut rhs = vec![0.0; self.rhs_len()];
            for i in 0..self.n {
                rhs[i] = -(self.grad[i] - self.zl[i] + self.zu[i]);
            }
            if self.kkt_solve(sh, &mut rhs).is_ok() {
                let lam = &rhs[self.n..self.n + self.m];
                if norm_inf(lam) <= self.st.constr_mult_init_max {
                    self.lam.copy_from_slice(lam);
                } else {
                    self.lam.iter_mut().for_each(|v| *v = 0.0);
                }
                self.jtl_fresh = false;
            }
            return;
        }
    }

    /// The Newton step with IPOPT's inertia correction into `dir`. Returns `delta_w`. With an
    /// `oracle`, the quality-function oracle sets `mu` from the factorised matrix first.
    fn direction(
        &mut self,
        sh: &mut Shared<'_>,
        dir: &mut Direction,
        oracle: Option<OracleRange>,
    ) -> Result<f64, StepFail> {
        let mut wk = std::mem::take(&mut self.work);
        let r = self.direction_with(sh, dir, &mut wk, oracle);
        self.work = wk;
        r
    }

    /// The Newton system's right-hand side for barrier parameter `mu` into `wk.rhs0` (it is
    /// affine in `mu`, which the quality-function oracle uses).
    fn newton_rhs(&mut self, mu: f64, wk: &mut Work) {
        self.grad_barrier_into(mu, &mut wk.gp);
        self.refresh_jtl();
        let (gp, jtl, rhs0) = (&wk.gp, &self.jtl, &mut wk.rhs0);
        zero(rhs0, self.rhs_len());
        for i in 0..self.n {
            rhs0[i] = -(gp[i] + jtl[i]);
        }
        for i in 0..self.m {
            rhs0[self.n + i] = -self.g[i];
        }
    }

    fn direction_with(
        &mut self,
        sh: &mut Shared<'_>,
        dir: &mut Direction,
        wk: &mut Work,
        oracle: Option<OracleRange>,
    ) -> Result<f64, StepFail> {
        let diag = &mut wk.diag;
        zero(diag, self.n);
        for i in 0..self.n {
            if self.has_lo[i] {
                diag[i] += self.zl[i] / self.slack_lo(&self.w, i);
            }
            if self.has_hi[i] {
                diag[i] += self.zu[i] / self.slack_hi(&self.w, i);
            }
        }
        if let Some(l) = &self.lbfgs {
            let s = l.sigma();
            diag.iter_mut().for_each(|d| *d += s);
        }
        if let Some(h) = self.inner.hessian_diagonal() {
            diag.iter_mut().zip(h).for_each(|(d, v)| *d += v);
        }
        // The oracle's first solve is the affine-scaling step (mu = 0).
        let mu = if oracle.is_some() { 0.0 } else { self.mu };
        self.newton_rhs(mu, wk);
        let expected = self
            .kkt
            .as_ref()
            .map(|k| k.expected_inertia())
            .unwrap_or_default();
        let st = self.st;
        let mut dw = 0.0;
        // With `perturb_always_cd`, or once the Jacobian has needed delta_c in a row of
        // iterations (IPOPT's "Jacobian degenerate" state), start with it, saving a
        // factorisation per iteration.
        let dc_value =
            st.jacobian_regularization_value * self.mu.powf(st.jacobian_regularization_exponent);
        let mut dc = if self.jac_degenerate { dc_value } else { 0.0 };
        for attempt in 0.. {
            let inertia = self
                .assemble_factor(sh, false, attempt > 0, &wk.diag, dw, dc)
                .map_err(|e| StepFail::Linear(e.to_string()))?;
            let mut singular = inertia.zero > 0;
            if !singular && inertia == expected {
                wk.rhs.clone_from(&wk.rhs0);
                match self.kkt_solve(sh, &mut wk.rhs) {
                    Ok(ratio) if ratio <= st.residual_ratio_singular => break,
                    Ok(_) => singular = true,
                    Err(e) => return Err(StepFail::Linear(e.to_string())),
                }
            }
            if singular && dc == 0.0 && self.m > 0 && dc_value > 0.0 {
                dc = dc_value;
                continue;
            }
            dw = if dw == 0.0 {
                if self.dw_last == 0.0 {
                    st.first_hessian_perturbation
                } else {
                    st.min_hessian_perturbation
                        .max(st.perturb_dec_fact * self.dw_last)
                }
            } else if self.dw_last == 0.0 {
                dw * st.perturb_inc_fact_first
            } else {
                dw * st.perturb_inc_fact
            };
            if dw > st.max_hessian_perturbation {
                return Err(StepFail::Perturbation);
            }
        }
        if !self.jac_degenerate {
            self.dc_streak = if dc > 0.0 && dw == 0.0 {
                self.dc_streak + 1
            } else {
                0
            };
            self.jac_degenerate = self.dc_streak >= DEGEN_ITERS_MAX;
        }
        if dw > 0.0 {
            self.dw_last = dw;
        }
        if let Some(range) = oracle {
            self.quality_function_mu(sh, wk, range)?;
        }
        self.split_step(&wk.rhs, dir);
        Ok(dw)
    }

    /// IPOPT's quality-function oracle. `wk.rhs` holds the affine-scaling step (the Newton
    /// step for `mu = 0`) of the factorised matrix; one more solve gives the step for
    /// `mu = avg(s z)`, and the step for `mu = sigma avg(s z)` is affine in `sigma`. The
    /// `sigma` that minimises the quality function of that step (a golden-section search)
    /// sets `mu`, and `wk.rhs` becomes its step. As in IPOPT, the second solve is not refined;
    /// the combined step is, against the right-hand side of the chosen `mu`.
    fn quality_function_mu(
        &mut self,
        sh: &mut Shared<'_>,
        wk: &mut Work,
        range: OracleRange,
    ) -> Result<(), StepFail> {
        let avg = range.avg;
        self.newton_rhs(avg, wk);
        wk.rhs_cen.clone_from(&wk.rhs0);
        self.kkt_solve_unrefined(sh, &mut wk.rhs_cen)
            .map_err(|e| StepFail::Linear(e.to_string()))?;
        // The centring step: the change of the step per unit of sigma.
        for (c, a) in wk.rhs_cen.iter_mut().zip(&wk.rhs) {
            *c -= a;
        }
        let (aff, cen) = (&wk.rhs[..self.n], &wk.rhs_cen[..self.n]);
        let q = &mut wk.qf;
        q.clear();
        // The slack's step is dx at a lower bound and -dx at an upper one; the multiplier's
        // step `bound_step(sigma avg, s, z, ds)` is affine in sigma as well.
        let mut push = |s: f64, z: f64, ds_a: f64, ds_c: f64| {
            let dz_a = bound_step(0.0, s, z, ds_a);
            q.push(s, z, [ds_a, ds_c], [dz_a, avg / s - z / s * ds_c]);
        };
        for i in 0..self.n {
            if self.has_lo[i] {
                push(self.slack_lo(&self.w, i), self.zl[i], aff[i], cen[i]);
            }
            if self.has_hi[i] {
                push(self.slack_hi(&self.w, i), self.zu[i], -aff[i], -cen[i]);
            }
        }
        let mut gl = std::mem::take(&mut wk.gl);
        self.grad_lag_into(&mut gl);
        let dual = dot(&gl, &gl) / self.n.max(1) as f64;
        wk.gl = gl;
        let primal = if self.m > 0 {
            dot(&self.g, &self.g) / self.m as f64
        } else {
            0.0
        };
        let quality = |sigma: f64| q.quality(sigma, self.tau, dual, primal);
        let sigma = choose_sigma(self.st, &quality, avg, range.mu_min, range.mu_max);
        self.mu = (sigma * avg).max(range.mu_min).min(range.mu_max);
        let sigma = self.mu / avg;
        for (r, c) in wk.rhs.iter_mut().zip(&wk.rhs_cen) {
            *r += sigma * c;
        }
        let mu = self.mu;
        self.newton_rhs(mu, wk);
        let ratio = self
            .kkt_improve(sh, &wk.rhs0, &mut wk.rhs)
            .map_err(|e| StepFail::Linear(e.to_string()))?;
        if ratio > self.st.residual_ratio_singular {
            return Err(StepFail::Linear(format!(
                "the step of the quality-function oracle has a relative residual of {ratio:.1e}"
            )));
        }
        Ok(())
    }

    /// The direction from a KKT solution `sol`: `dx`, `dlam`, then the bound multipliers' steps.
    fn split_step(&self, sol: &[f64], dir: &mut Direction) {
        dir.dx.clear();
        dir.dx.extend_from_slice(&sol[..self.n]);
        dir.dlam.clear();
        dir.dlam.extend_from_slice(&sol[self.n..self.n + self.m]);
        self.bound_steps(&dir.dx, &mut dir.dzl, &mut dir.dzu);
    }

    fn bound_steps(&self, dx: &[f64], dzl: &mut Vec<f64>, dzu: &mut Vec<f64>) {
        zero(dzl, self.n);
        zero(dzu, self.n);
        for i in 0..self.n {
            if self.has_lo[i] {
                dzl[i] = bound_step(self.mu, self.slack_lo(&self.w, i), self.zl[i], dx[i]);
            }
            if self.has_hi[i] {
                dzu[i] = bound_step(self.mu, self.slack_hi(&self.w, i), self.zu[i], -dx[i]);
            }
        }
    }

    /// Largest `alpha <= 1` keeping the primal iterate a fraction `tau` inside the bounds.
    fn primal_ftb(&self, dx: &[f64]) -> f64 {
        let mut a = 1.0_f64;
        for i in 0..self.n {
            if self.has_lo[i] {
                a = ftb(a, self.tau, self.slack_lo(&self.w, i), dx[i]);
            }
            if self.has_hi[i] {
                a = ftb(a, self.tau, self.slack_hi(&self.w, i), -dx[i]);
            }
        }
        a
    }

    fn dual_ftb(&self, dzl: &[f64], dzu: &[f64]) -> f64 {
        let mut a = 1.0_f64;
        for i in 0..self.n {
            if self.has_lo[i] {
                a = ftb(a, self.tau, self.zl[i], dzl[i]);
            }
            if self.has_hi[i] {
                a = ftb(a, self.tau, self.zu[i], dzu[i]);
            }
        }
        a
    }

    /// Evaluates the trial point `w + alpha d` into `t`.
    fn trial(&mut self, t: &mut Trial, alpha: f64, d: &[f64]) -> Result<(), EvalFail> {
        t.w.clear();
        t.w.extend((0..self.n).map(|i| self.w[i] + alpha * d[i]));
        self.evaluate_trial(t)
    }

    /// Evaluates `f`, `g`, `theta` and `phi` at `t.w`.
    fn evaluate_trial(&mut self, t: &mut Trial) -> Result<(), EvalFail> {
        t.f = self.inner.f(&t.w)?;
        zero(&mut t.g, self.m);
        self.inner.g(&t.w, &mut t.g)?;
        t.theta = norm_1(&t.g);
        let mut logs = std::mem::take(&mut self.work.logs);
        t.phi = self.barrier(&t.w, t.f, self.mu, &mut logs);
        self.work.logs = logs;
        if !t.phi.is_finite() {
            return Err(EvalFail::Invalid("barrier function is not finite".into()));
        }
        Ok(())
    }

    /// The filter acceptance test. Returns `Some((switching, augment))` when accepted:
    /// whether the switching condition held (an f-type step in the log) and whether the
    /// filter must be augmented (unless both the switching condition and Armijo hold).
    fn acceptable(
        &self,
        alpha: f64,
        gd: f64,
        theta: f64,
        phi: f64,
        t: &Trial,
    ) -> Option<(bool, bool)> {
        let st = self.st;
        if t.theta > self.theta_max {
            return None;
        }
        if t.phi > phi && (t.phi - phi) > 10f64.powf(st.obj_max_inc) * phi.abs().max(1.0) {
            return None;
        }
        let switching =
            gd < 0.0 && alpha * (-gd).powf(st.s_phi) > st.delta * theta.powf(st.s_theta);
        let armijo = le_tol(t.phi - phi, st.eta_phi * alpha * gd, phi);
        let ok = if switching && theta <= self.theta_min {
            armijo
        } else {
            le_tol(t.theta, (1.0 - st.gamma_theta) * theta, theta)
                || le_tol(t.phi, phi - st.gamma_phi * theta, phi)
        };
        if !ok || !self.filter.acceptable(t.theta, t.phi) {
            return None;
        }
        Some((switching, !(switching && armijo)))
    }

    /// Logs the iterate with its infeasibilities (`inf_du`: `||grad L||_inf` of the internal
    /// problem, IPOPT's column).
    fn record(
        &mut self,
        sh: &mut Shared<'_>,
        info: &StepInfo,
        inf_pr: f64,
        inf_du: f64,
    ) -> ControlFlow<()> {
        let rec = IterationRecord {
            iter: sh.iter,
            objective: self.objective_unscaled(),
            inf_pr,
            inf_du,
            lg_mu: self.mu.log10(),
            d_norm: info.d_norm,
            lg_rg: if info.dw > 0.0 {
                Some(info.dw.log10())
            } else {
                None
            },
            alpha_du: info.alpha_du,
            alpha_pr: info.alpha_pr,
            ls: info.ls,
            tag: info.tag,
            restoration: self.restoration,
        };
        let flow = sh.observer.iteration(&rec);
        sh.records.push(rec);
        flow
    }
}

/// The optimality measures at an iterate ([`Solver::measures`]).
#[derive(Debug, Clone, Copy)]
struct Measures {
    /// IPOPT's scalings of the dual infeasibility and of the complementarity.
    s_d: f64,
    s_c: f64,
    /// `||grad L||_inf` and `||g||_inf`.
    dual: f64,
    primal: f64,
    /// The smallest and largest product `slack * z` over the finite bounds (`lo > hi`: none).
    products: (f64, f64),
    /// [`Solver::unscaled`].
    unscaled: (f64, f64, f64),
}

impl Measures {
    /// Scaled optimality error `E_mu` and its parts (dual, primal, complementarity). The
    /// largest `|slack z - mu|` is at the smallest or the largest product (rounding is
    /// monotone), so it equals the largest over all the bounds bit for bit.
    fn errors(&self, mu: f64) -> (f64, f64, f64, f64) {
        let (lo, hi) = self.products;
        let compl = if lo <= hi {
            (lo - mu).abs().max((hi - mu).abs())
        } else {
            0.0
        };
        let e = (self.dual / self.s_d)
            .max(self.primal)
            .max(compl / self.s_c);
        (e, self.dual / self.s_d, self.primal, compl / self.s_c)
    }
}

/// What the last step did, for the log.
#[derive(Debug, Clone, Default)]
struct StepInfo {
    d_norm: f64,
    dw: f64,
    alpha_du: f64,
    alpha_pr: f64,
    ls: usize,
    tag: Tag,
}

fn fail_status(e: &EvalFail) -> Status {
    match e {
        EvalFail::Invalid(_) => Status::InvalidNumberDetected,
        EvalFail::Panic(_) => Status::UnrecoverableException,
    }
}

impl<'a, 's> Solver<'a, 's> {
    pub fn outcome(&mut self, end: End, message: String) -> Outcome {
        let (e, _, _, _) = self.errors(0.0);
        Outcome {
            end,
            w: self.w.clone(),
            lam: self.lam.clone(),
            zl: self.zl.clone(),
            zu: self.zu.clone(),
            f: self.f,
            g: self.g.clone(),
            grad_lag: self.grad_lag(),
            nlp_error: e,
            message,
            kkt: self.kkt.take(),
        }
    }

    /// Evaluates everything at the current `w` (the starting point).
    fn evaluate_start(&mut self) -> Result<(), EvalFail> {
        self.f = self.inner.f(&self.w)?;
        self.inner.grad(&self.w, &mut self.grad)?;
        self.inner.g(&self.w, &mut self.g)?;
        self.jtl_fresh = false;
        self.inner.jac(&self.w, &mut self.jac)?;
        Ok(())
    }

    fn eval_hessian(&mut self) -> Result<(), EvalFail> {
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
    fn accept(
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

    /// Adds the filter entry of a point with violation `theta` and barrier function `phi`
    /// (with the margins `gamma_theta`, `gamma_phi`).
    fn augment_filter(&mut self, theta: f64, phi: f64) {
        let st = self.st;
        self.filter
            .add((1.0 - st.gamma_theta) * theta, phi - st.gamma_phi * theta);
    }

    /// Copies the iterate, its multipliers and first derivatives into `into`.
    fn save_iterate(&self, into: &mut SavedIterate) {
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
    fn swap_iterate(&mut self, saved: &mut SavedIterate) {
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

    /// Resets the iterate after restoration: bound multipliers by a Newton step on the
    /// complementarity (reset to 1 if large), `lambda` by least squares.
    fn after_restoration(&mut self, sh: &mut Shared<'_>, w_new: Vec<f64>) -> Result<(), EvalFail> {
        let (sl, su) = self.slacks(&self.w);
        let dx: Vec<f64> = (0..self.n).map(|i| w_new[i] - self.w[i]).collect();
        let mut zl = vec![0.0; self.n];
        let mut zu = vec![0.0; self.n];
        for i in 0..self.n {
            if self.has_lo[i] {
                zl[i] = self.mu / sl[i] - self.zl[i] / sl[i] * dx[i];
            }
            if self.has_hi[i] {
                zu[i] = self.mu / su[i] + self.zu[i] / su[i] * dx[i];
            }
        }
        let bad = (0..self.n)
            .any(|i| (self.has_lo[i] && zl[i] <= 0.0) || (self.has_hi[i] && zu[i] <= 0.0));
        if bad || norm_inf(&zl).max(norm_inf(&zu)) > 1e3 {
            for i in 0..self.n {
                zl[i] = if self.has_lo[i] {
                    self.st.bound_mult_init_val
                } else {
                    0.0
                };
                zu[i] = if self.has_hi[i] {
                    self.st.bound_mult_init_val
                } else {
                    0.0
                };
            }
        }
        self.w = w_new;
        self.zl = zl;
        self.zu = zu;
        self.evaluate_start()?;
        self.lam.iter_mut().for_each(|v| *v = 0.0);
        self.jtl_fresh = false;
        self.least_squares_lambda(sh);
        if let Some(l) = self.lbfgs.as_mut() {
            l.reset();
        }
        self.safeguard_z();
        Ok(())
    }
}

/// The KKT system of `inner`'s pattern: ordering and symbolic analysis, timed as linear algebra.
fn analyse_kkt(
    inner: &dyn Inner,
    st: &Settings,
    rank: usize,
    restoration: bool,
    sh: &mut Shared<'_>,
) -> Result<KktSystem, LinsolveError> {
    let (n, m) = (inner.n(), inner.m());
    let t = Instant::now();
    // A custom permutation is for the main KKT matrix; the restoration's larger one uses AMD.
    let ordering = match &st.ordering {
        Ordering::Custom(p) if restoration && p.len() != n + m + rank => Ordering::Amd,
        other => other.clone(),
    };
    let (hess, jac) = (inner.hess_structure(), inner.jac_structure());
    let kkt = KktSystem::with_solver(n, m, hess, jac, rank, &ordering, st.linear_solver);
    sh.la_seconds += t.elapsed().as_secs_f64();
    kkt
}

/// Runs the interior-point iterations from `start`.
pub(crate) fn run(
    inner: &mut dyn Inner,
    st: &Settings,
    sh: &mut Shared<'_>,
    start: Start,
    unscale: Option<Unscale>,
) -> Outcome {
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
    let kkt = match start.kkt {
        Some(k) => Ok(k),
        None => analyse_kkt(&*inner, st, rank, start.restoration, sh),
    };
    // The quality-function oracle's buffers, allocated here only when it can run.
    let qf_bounds = (st.mu_strategy == MuStrategy::Adaptive
        && st.mu_oracle == MuOracle::QualityFunction
        && !start.restoration)
        .then(|| has_lo.iter().chain(&has_hi).filter(|&&b| b).count());
    let mut s = Solver {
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
        w: start.w,
        lam: start.lam,
        zl: start.zl,
        zu: start.zu,
        f: f64::NAN,
        grad: vec![0.0; n],
        g: vec![0.0; m],
        jac: vec![0.0; jac_len],
        hess: vec![0.0; hess_len],
        mu: start.mu,
        tau: st.tau_min.max(1.0 - start.mu),
        filter: Filter::default(),
        theta_max: 0.0,
        theta_min: 0.0,
        dw_last: 0.0,
        dc_streak: 0,
        jac_degenerate: st.perturb_always_cd,
        jtl: vec![0.0; n],
        jtl_fresh: false,
        restoration: start.restoration,
        unscale,
        work: Work::new(n, m, jac_len, n + m + rank, qf_bounds),
    };
    // The loop's buffers, allocated once.
    let mut dir = Direction::new(n, m);
    let mut trial = Trial::new(n, m);
    let mut soc = Soc {
        trial: Trial::new(n, m),
        dir: Direction::new(n, m),
        gp: vec![0.0; n],
        jtl: vec![0.0; n],
        c_soc: vec![0.0; m],
        rhs: vec![0.0; n + m + rank],
    };
    let mut watchdog = Watchdog::new(st, n, m, jac_len);
    // Reserved so that logging an iteration and adding a filter entry do not allocate.
    let expected_iters = st.max_iter.min(RESERVED_ITERATIONS) + 1;
    sh.records.reserve(expected_iters);
    s.filter.reserve(expected_iters);
    if let Some(l) = &s.lbfgs {
        l.block(&mut s.lr_v, &mut s.lr_k);
    }
    if let Err(e) = s.evaluate_start() {
        return s.outcome(
            End::Status(fail_status(&e)),
            format!("at the starting point: {}", e.message()),
        );
    }
    match kkt {
        Ok(k) => {
            if let Some(why) = k.fallback() {
                let line = format!("linear_solver = banded: falling back to faer ({why})");
                sh.observer.message(&line);
            }
            if !s.restoration {
                sh.linear_solver = k.linear_solver();
                sh.observer.message(&k.describe());
            }
            s.kkt = Some(k)
        }
        Err(e) => {
            let status = match e {
                LinsolveError::InvalidOrdering(_) => Status::InvalidOption,
                _ => Status::ErrorInStepComputation,
            };
            return s.outcome(End::Status(status), format!("KKT analysis failed: {e}"));
        }
    }
    if start.ls_lambda {
        s.least_squares_lambda(sh);
    }
    let theta0 = norm_1(&s.g);
    s.theta_max = st.theta_max_fact * theta0.max(1.0);
    s.theta_min = st.theta_min_fact * theta0.max(1.0);
    let mu_floor = st
        .mu_min
        .min(0.5 * st.tol.min(st.compl_inf_tol) / (st.barrier_tol_factor + 1.0));
    let mut info = StepInfo::default();
    let mut acceptable_count = 0usize;
    let mut tiny_step = false;
    let mut last_f = f64::NAN;
    let mut first_pass = true;
    // In soft restoration: (steps taken, theta and phi where it started).
    let mut soft: Option<(usize, f64, f64)> = None;
    let mut back_from_resto = false;
    // The adaptive barrier update runs on the original problem only; restoration is monotone.
    let mut adaptive = (st.mu_strategy == MuStrategy::Adaptive && !s.restoration)
        .then(|| AdaptiveMu::new(st.adaptive_mu_kkterror_red_iters));
    loop {
        // The iterate does not change until the step: one set of measures serves the tests,
        // the log and the barrier update.
        let measures = s.measures();
        let mut inf_pr = measures.unscaled.1;
        // Restoration: back to the original problem as soon as it is acceptable there.
        if s.restoration && !first_pass {
            match s.inner.resto_check(&s.w) {
                Ok((done, orig_inf)) => {
                    inf_pr = orig_inf;
                    if done {
                        // Logged here, as the last restoration iteration; the original run
                        // does not log this point again.
                        let _ = s.record(sh, &info, inf_pr, measures.dual);
                        return s.outcome(End::RestoReturned, String::new());
                    }
                }
                Err(e) => return s.outcome(End::Status(fail_status(&e)), e.message().to_string()),
            }
        }
        let (e0, _, _, _) = measures.errors(0.0);
        let (du, pr, co) = measures.unscaled;
        // The restoration's starting point is the original iterate, already logged; the point
        // restoration returned was logged by it.
        let logged = (s.restoration && first_pass) || std::mem::take(&mut back_from_resto);
        if !logged && s.record(sh, &info, inf_pr, measures.dual).is_break() {
            return s.outcome(End::Status(Status::UserRequestedStop), String::new());
        }
        first_pass = false;
        if e0 <= st.tol
            && du <= st.dual_inf_tol
            && pr <= st.constr_viol_tol
            && co <= st.compl_inf_tol
        {
            let end = if s.restoration {
                End::RestoConverged
            } else {
                End::Status(Status::Optimal)
            };
            return s.outcome(end, String::new());
        }
        if !s.restoration {
            let obj_change = if last_f.is_finite() {
                (s.f - last_f).abs() / s.f.abs().max(1.0)
            } else {
                0.0
            };
            if e0 <= st.acceptable_tol
                && du <= st.acceptable_dual_inf_tol
                && pr <= st.acceptable_constr_viol_tol
                && co <= st.acceptable_compl_inf_tol
                && obj_change <= st.acceptable_obj_change_tol
            {
                acceptable_count += 1;
                if acceptable_count >= st.acceptable_iter {
                    return s.outcome(End::Status(Status::SolvedToAcceptableLevel), String::new());
                }
            } else {
                acceptable_count = 0;
            }
        }
        last_f = s.f;
        if norm_inf(&s.w) > st.diverging_iterates_tol {
            return s.outcome(End::Status(Status::DivergingIterates), String::new());
        }
        if sh.iter >= st.max_iter {
            return s.outcome(
                End::Status(Status::MaximumIterationsExceeded),
                String::new(),
            );
        }
        if sh.start.elapsed().as_secs_f64() > st.max_wall_time {
            return s.outcome(End::Status(Status::MaximumWallTimeExceeded), String::new());
        }

        // The adaptive update sets mu in free mode; in its monotone mode, and always under
        // the monotone strategy, mu falls by the Fiacco-McCormick rule.
        let update = match adaptive.as_mut() {
            Some(a) => a.update(&mut s, st, e0, mu_floor, &mut tiny_step),
            None => MuUpdate::Monotone,
        };
        // Monotone barrier update; several decreases may happen at once.
        if matches!(update, MuUpdate::Monotone) {
            loop {
                let (emu, _, _, _) = measures.errors(s.mu);
                if (emu <= st.barrier_tol_factor * s.mu || tiny_step) && s.mu > mu_floor {
                    let new_mu = mu_floor.max(
                        (st.mu_linear_decrease_factor * s.mu)
                            .min(s.mu.powf(st.mu_superlinear_decrease_power)),
                    );
                    s.mu = new_mu;
                    s.tau = st.tau_min.max(1.0 - s.mu);
                    s.filter.clear();
                    if tiny_step {
                        tiny_step = false;
                        break;
                    }
                } else {
                    if tiny_step && s.mu <= mu_floor {
                        return s
                            .outcome(End::Status(Status::SearchDirectionTooSmall), String::new());
                    }
                    break;
                }
            }
        }

        if let Err(e) = s.eval_hessian() {
            return s.outcome(End::Status(fail_status(&e)), e.message().to_string());
        }
        // IPOPT's watchdog forgets everything when mu changed since the last line search
        // (checked again once the quality-function oracle has set it).
        watchdog.follow_mu(s.mu);
        let oracle = match update {
            MuUpdate::Oracle(range) => Some(range),
            _ => None,
        };
        let step = s.direction(sh, &mut dir, oracle);
        watchdog.follow_mu(s.mu);
        let mut back_to_reference = false;
        let dw = match step {
            Ok(d) => d,
            // Without a step the watchdog goes back to its reference point and backtracks.
            Err(_) if watchdog.active => {
                back_to_reference = true;
                0.0
            }
            Err(fail) => {
                let msg = match fail {
                    StepFail::Perturbation => {
                        "the Hessian perturbation exceeded max_hessian_perturbation".to_string()
                    }
                    StepFail::Linear(e) => e,
                };
                if s.restoration {
                    return s.outcome(End::Status(Status::ErrorInStepComputation), msg);
                }
                match enter_restoration(&mut s, sh, &mut info) {
                    Ok(()) => {
                        watchdog.reset();
                        back_from_resto = true;
                        continue;
                    }
                    Err(out) => return *out,
                }
            }
        };
        let d_norm = norm_inf(&dir.dx);
        // A negligible step: take it whole and decrease mu.
        let mut tiny = !back_to_reference
            && (0..n).all(|i| dir.dx[i].abs() / (1.0 + s.w[i].abs()) < 10.0 * f64::EPSILON)
            && norm_inf(&s.g) < 1e-4;
        let mut tag = Tag::default();
        // The first trial step was tried already (by the watchdog, from its reference point).
        let mut skip_first = false;
        if watchdog.active && (back_to_reference || tiny) {
            watchdog.stop(&mut s, &mut dir);
            tag.push('w');
            tiny = false;
            skip_first = true;
        }
        // The values the line search needs of the current point (the watchdog's reference
        // point holds them already).
        let current = if skip_first {
            watchdog.reference
        } else {
            Reference {
                theta: norm_1(&s.g),
                phi: s.barrier_at_iterate(),
                gd: s.barrier_slope(&dir.dx),
                alpha: s.primal_ftb(&dir.dx),
                alpha_z: s.dual_ftb(&dir.dzl, &dir.dzu),
            }
        };
        if !watchdog.active
            && st.watchdog_shortened_iter_trigger > 0
            && watchdog.shortened >= st.watchdog_shortened_iter_trigger
            && !tiny
            && soft.is_none()
        {
            watchdog.start(&s, &dir, current);
        }

        let mut ls = 0usize;
        let mut accepted = false;
        if watchdog.active {
            // One full step, accepted without the test up to `watchdog_trial_iter_max` times;
            // accepted for good once it passes the test against the reference point.
            ls = 1;
            let (alpha, alpha_z) = (current.alpha, current.alpha_z);
            let evaluated = s.trial(&mut trial, alpha, &dir.dx);
            if let Err(EvalFail::Panic(msg)) = &evaluated {
                return s.outcome(End::Status(Status::UnrecoverableException), msg.clone());
            }
            let reference = &watchdog.reference;
            let passed = evaluated.is_ok().then(|| {
                s.acceptable(
                    reference.alpha,
                    reference.gd,
                    reference.theta,
                    reference.phi,
                    &trial,
                )
            });
            let (theta_ref, phi_ref) = (reference.theta, reference.phi);
            let take = match passed {
                Some(Some(_)) => true,
                Some(None) => watchdog.trials < st.watchdog_trial_iter_max,
                None => false,
            };
            if take {
                match s.accept(&mut trial, &dir, alpha, alpha_z) {
                    Ok(()) => {
                        accepted = true;
                        if let Some(Some((f_type, augment))) = passed {
                            if augment {
                                s.augment_filter(theta_ref, phi_ref);
                            }
                            tag.push_front(if f_type { 'f' } else { 'h' });
                            tag.push('W');
                            watchdog.active = false;
                        } else {
                            tag.push_front('w');
                            watchdog.trials += 1;
                        }
                    }
                    Err(EvalFail::Panic(msg)) => {
                        return s.outcome(End::Status(Status::UnrecoverableException), msg);
                    }
                    Err(_) => {}
                }
            }
            if !accepted {
                watchdog.stop(&mut s, &mut dir);
                tag.push('w');
                skip_first = true;
                ls = 0;
            }
        }
        // After the watchdog went back to its reference point, the line search is the
        // reference point's, from half its full step.
        let Reference {
            theta,
            phi,
            gd,
            alpha: alpha_max,
            alpha_z,
        } = if skip_first {
            watchdog.reference
        } else {
            current
        };
        let mut alpha = if skip_first {
            0.5 * alpha_max
        } else {
            alpha_max
        };
        if tiny && s.trial(&mut trial, alpha, &dir.dx).is_ok() {
            match s.accept(&mut trial, &dir, alpha, alpha_z) {
                Ok(()) => {
                    accepted = true;
                    tiny_step = true;
                    tag.push('h');
                    ls = 1;
                }
                Err(EvalFail::Panic(msg)) => {
                    return s.outcome(End::Status(Status::UnrecoverableException), msg);
                }
                Err(_) => {}
            }
        }
        let alpha_min = {
            let base = if gd < 0.0 {
                st.gamma_theta
                    .min(st.gamma_phi * theta / (-gd))
                    .min(if theta > s.theta_min {
                        f64::INFINITY
                    } else {
                        st.delta * theta.powf(st.s_theta) / (-gd).powf(st.s_phi)
                    })
            } else {
                st.gamma_theta
            };
            st.alpha_min_frac * base
        };
        let mut eval_error = false;
        while !accepted {
            ls += 1;
            match s.trial(&mut trial, alpha, &dir.dx) {
                Err(EvalFail::Panic(msg)) => {
                    return s.outcome(End::Status(Status::UnrecoverableException), msg);
                }
                Err(EvalFail::Invalid(_)) => eval_error = true,
                Ok(()) => {
                    if let Some((f_type, augment)) = s.acceptable(alpha, gd, theta, phi, &trial) {
                        match s.accept(&mut trial, &dir, alpha, alpha_z) {
                            Ok(()) => {
                                if augment {
                                    s.augment_filter(theta, phi);
                                }
                                tag.push_front(if f_type { 'f' } else { 'h' });
                                accepted = true;
                                break;
                            }
                            Err(EvalFail::Panic(msg)) => {
                                return s.outcome(End::Status(Status::UnrecoverableException), msg);
                            }
                            Err(_) => eval_error = true,
                        }
                    } else if ls == 1 && !skip_first && trial.theta >= theta && st.max_soc > 0 {
                        let soc = &mut soc;
                        match second_order_correction(
                            &mut s, sh, &trial, soc, alpha, gd, theta, phi,
                        ) {
                            Ok(Some((f_type, augment, alpha_soc, az))) => {
                                if augment {
                                    s.augment_filter(theta, phi);
                                }
                                tag.push(if f_type { 'f' } else { 'h' });
                                tag.push('s');
                                alpha = alpha_soc;
                                info.alpha_du = az;
                                accepted = true;
                                break;
                            }
                            Ok(None) => {}
                            Err(out) => return *out,
                        }
                    }
                }
            }
            alpha *= 0.5;
            if alpha < alpha_min {
                break;
            }
        }
        if eval_error {
            tag.push('e');
        }
        // Soft restoration (IPOPT's first resort when the line search fails): a full
        // primal-dual step is taken as long as it reduces the barrier problem's optimality error.
        if !accepted && !s.restoration {
            let reference = match soft {
                Some((_, t, p)) => (t, p),
                None => (theta, phi),
            };
            let count = soft.map_or(0, |(k, _, _)| k);
            if count < MAX_SOFT_RESTO_ITERS {
                let step = alpha_max.min(alpha_z);
                match soft_restoration_step(&mut s, &dir, &mut trial, step, reference) {
                    Ok(Some(back)) => {
                        soft = if back {
                            None
                        } else {
                            Some((count + 1, reference.0, reference.1))
                        };
                        accepted = true;
                        alpha = alpha_max.min(alpha_z);
                        tag = Tag::from_str_lossy("R");
                    }
                    Ok(None) => {}
                    Err(out) => return *out,
                }
            }
        } else if accepted {
            soft = None;
        }
        if !accepted {
            soft = None;
            if s.restoration {
                return s.outcome(
                    End::Status(Status::RestorationFailed),
                    "line search failed in the restoration phase".into(),
                );
            }
            match enter_restoration(&mut s, sh, &mut info) {
                Ok(()) => {
                    watchdog.reset();
                    back_from_resto = true;
                    continue;
                }
                Err(out) => return *out,
            }
        }
        if tag.as_str() != "R" {
            if ls == 1 {
                watchdog.shortened = 0;
            } else {
                watchdog.shortened += 1;
            }
        }
        let alpha_du = if tag.as_str() == "R" {
            alpha
        } else if tag.contains('s') {
            info.alpha_du
        } else {
            alpha_z
        };
        info = StepInfo {
            d_norm,
            dw,
            alpha_du,
            alpha_pr: alpha,
            ls,
            tag,
        };
        sh.iter += 1;
    }
}

/// IPOPT's adaptive barrier update (`Settings::mu_strategy = Adaptive`): the LOQO oracle in
/// free mode, and a globalisation that falls back to monotone decreases while free mode makes
/// no progress: a filter of objective and constraint violation, or the primal-dual error.
struct AdaptiveMu {
    /// Free mode (the oracle sets mu) or monotone mode.
    free: bool,
    /// Filter globalisation: `(theta, f)` of the accepted free-mode iterates.
    filter: Filter,
    /// KKT-error globalisation: the primal-dual error at the last accepted free-mode iterates,
    /// oldest first.
    refs: VecDeque<f64>,
    /// How many of them are kept (`adaptive_mu_kkterror_red_iters`).
    keep: usize,
    /// Upper bound on mu, fixed at the first update (NaN before).
    mu_max: f64,
}

impl AdaptiveMu {
    fn new(keep: usize) -> Self {
        let mut filter = Filter::default();
        filter.reserve(RESERVED_ITERATIONS);
        AdaptiveMu {
            free: true,
            filter,
            refs: VecDeque::with_capacity(keep + 1),
            keep,
            mu_max: f64::NAN,
        }
    }

    /// Sufficient progress at `(theta, f)` with optimality error `nlp_error` and primal-dual
    /// quality `quality`: acceptable to the filter with a margin, or (KKT error) fewer
    /// references than kept yet or the quality below the reduction factor times one of them.
    fn progress(&self, st: &Settings, theta: f64, f: f64, nlp_error: f64, quality: f64) -> bool {
        match st.adaptive_mu_globalization {
            AdaptiveMuGlobalization::ObjConstrFilter => {
                let margin = st.filter_margin_fact * st.filter_max_margin.min(nlp_error);
                self.filter.acceptable(theta + margin, f + margin)
            }
            AdaptiveMuGlobalization::KktError => {
                self.refs.len() < self.keep
                    || self
                        .refs
                        .iter()
                        .any(|&r| quality <= st.adaptive_mu_kkterror_red_fact * r)
            }
        }
    }

    fn remember(&mut self, st: &Settings, theta: f64, f: f64, quality: f64) {
        match st.adaptive_mu_globalization {
            AdaptiveMuGlobalization::ObjConstrFilter => self.filter.add(theta, f),
            AdaptiveMuGlobalization::KktError => {
                if self.refs.len() >= self.keep {
                    self.refs.pop_front();
                }
                self.refs.push_back(quality);
            }
        }
    }

    /// Sets mu and tau for this iteration, or leaves mu to the monotone rule (monotone mode
    /// without the progress to leave it) or to the quality-function oracle.
    fn update(
        &mut self,
        s: &mut Solver<'_, '_>,
        st: &Settings,
        nlp_error: f64,
        mu_floor: f64,
        tiny_step: &mut bool,
    ) -> MuUpdate {
        let Some((avg, min)) = s.complementarity().filter(|&(avg, _)| avg > 0.0) else {
            // No bounds: nothing for a barrier to do (IPOPT takes its smallest mu).
            s.mu = mu_floor;
            s.tau = st.tau_min;
            return MuUpdate::Set;
        };
        if self.mu_max.is_nan() {
            self.mu_max = st.mu_max_fact * avg;
        }
        let quality = match st.adaptive_mu_globalization {
            AdaptiveMuGlobalization::KktError => s.pd_quality(),
            AdaptiveMuGlobalization::ObjConstrFilter => 0.0,
        };
        let (theta, f) = (norm_1(&s.g), s.f);
        let progress = self.progress(st, theta, f, nlp_error, quality) && !*tiny_step;
        if self.free {
            if !progress {
                self.free = false;
                *tiny_step = false;
                s.mu = (st.adaptive_mu_monotone_init_factor * avg)
                    .min(self.mu_max)
                    .max(mu_floor);
                s.tau = st.tau_min.max(1.0 - s.mu);
                s.filter.clear();
                return MuUpdate::Set;
            }
            self.remember(st, theta, f, quality);
        } else if progress {
            self.free = true;
            self.remember(st, theta, f, quality);
        } else {
            return MuUpdate::Monotone;
        }
        s.tau = st.tau_min.max(1.0 - nlp_error);
        s.filter.clear();
        match st.mu_oracle {
            MuOracle::QualityFunction => MuUpdate::Oracle(OracleRange {
                avg,
                mu_min: mu_floor,
                mu_max: self.mu_max,
            }),
            MuOracle::Loqo => {
                // sigma from the centrality xi = min / average complementarity.
                let xi = min / avg;
                let sigma = 0.1 * (0.05 * (1.0 - xi) / xi).min(2.0).powi(3);
                s.mu = (sigma * avg).min(self.mu_max).max(mu_floor);
                MuUpdate::Set
            }
        }
    }
}

/// What the adaptive update decided about mu for this iteration.
enum MuUpdate {
    /// Left to the monotone rule.
    Monotone,
    /// Set.
    Set,
    /// Left to the quality-function oracle, which needs the factorised matrix.
    Oracle(OracleRange),
}

/// What the quality-function oracle needs from the adaptive update: the average
/// complementarity and the range `mu` must stay in.
#[derive(Debug, Clone, Copy, PartialEq)]
struct OracleRange {
    avg: f64,
    mu_min: f64,
    mu_max: f64,
}

/// Per bound of the iterate: the slack and multiplier, and their steps as `[affine, centring]`
/// (the step for centring parameter `sigma` is `affine + sigma centring`).
#[derive(Default)]
struct BoundSteps {
    slack: Vec<f64>,
    z: Vec<f64>,
    ds: Vec<[f64; 2]>,
    dz: Vec<[f64; 2]>,
}

impl BoundSteps {
    fn with_capacity(k: usize) -> Self {
        BoundSteps {
            slack: Vec::with_capacity(k),
            z: Vec::with_capacity(k),
            ds: Vec::with_capacity(k),
            dz: Vec::with_capacity(k),
        }
    }

    fn clear(&mut self) {
        self.slack.clear();
        self.z.clear();
        self.ds.clear();
        self.dz.clear();
    }

    fn push(&mut self, slack: f64, z: f64, ds: [f64; 2], dz: [f64; 2]) {
        self.slack.push(slack);
        self.z.push(z);
        self.ds.push(ds);
        self.dz.push(dz);
    }

    /// IPOPT's quality function (squared 2-norms, each over its dimension) of the step for
    /// `sigma`: the dual and primal infeasibility `dual`, `primal` shrink with the fraction of
    /// the step the boundary allows (`tau`), the complementarity is that of the new point.
    fn quality(&self, sigma: f64, tau: f64, dual: f64, primal: f64) -> f64 {
        let step = |d: &[f64; 2]| d[0] + sigma * d[1];
        let largest = |v: &[f64], d: &[[f64; 2]]| {
            v.iter()
                .zip(d)
                .fold(1.0_f64, |a, (&v, d)| ftb(a, tau, v, step(d)))
        };
        let alpha_p = largest(&self.slack, &self.ds);
        let alpha_d = largest(&self.z, &self.dz);
        let mut compl = 0.0;
        for j in 0..self.slack.len() {
            let c = (self.slack[j] + alpha_p * step(&self.ds[j]))
                * (self.z[j] + alpha_d * step(&self.dz[j]));
            compl += c * c;
        }
        (1.0 - alpha_d).powi(2) * dual
            + (1.0 - alpha_p).powi(2) * primal
            + compl / self.slack.len().max(1) as f64
    }
}

/// The step of a bound multiplier `z` from the linearised complementarity `s z = mu`, for the
/// slack `s` and its step `ds`.
fn bound_step(mu: f64, s: f64, z: f64, ds: f64) -> f64 {
    mu / s - z - z / s * ds
}

/// The fraction-to-the-boundary rule for one positive value `v` and its step `d`: `alpha`,
/// cut to keep `v + alpha d >= (1 - tau) v`.
fn ftb(alpha: f64, tau: f64, v: f64, d: f64) -> f64 {
    if d < 0.0 {
        alpha.min(-tau * v / d)
    } else {
        alpha
    }
}

/// The centring parameter of IPOPT's quality-function oracle: the slope at `sigma = 1`
/// decides whether the minimiser of `quality` is sought above 1 (up to `sigma_max`) or below
/// (down to `sigma_min`), within the range that keeps `sigma avg` in `[mu_min, mu_max]`.
fn choose_sigma(
    st: &Settings,
    quality: &dyn Fn(f64) -> f64,
    avg: f64,
    mu_min: f64,
    mu_max: f64,
) -> f64 {
    let tol = st.quality_function_section_sigma_tol;
    let q_1 = quality(1.0);
    let sigma_1minus = 1.0 - tol.max(1e-4);
    let q_1minus = quality(sigma_1minus);
    if q_1minus > q_1 {
        let up = st.sigma_max.min(mu_max / avg);
        if 1.0 >= up {
            return up;
        }
        golden_section(quality, (up, None), (1.0, Some(q_1)), st)
    } else {
        let lo = st.sigma_min.max(mu_min / avg);
        let up = lo.max(sigma_1minus).min(mu_max / avg);
        if lo >= up {
            return lo;
        }
        golden_section(quality, (up, Some(q_1minus)), (lo, None), st)
    }
}

/// IPOPT's golden-section search for the minimiser of `quality` between `up` and `lo`, each
/// with its value if known: at most `quality_function_max_section_steps` sections, until the
/// interval is shorter than `quality_function_section_sigma_tol` times its upper end. An end
/// of the original interval is taken when it is better than the inner points.
fn golden_section(
    quality: &dyn Fn(f64) -> f64,
    (up0, q_up0): (f64, Option<f64>),
    (lo0, q_lo0): (f64, Option<f64>),
    st: &Settings,
) -> f64 {
    let g = (3.0 - 5f64.sqrt()) / 2.0;
    let (mut lo, mut up) = (lo0, up0);
    let (mut q_lo, mut q_up) = (q_lo0, q_up0);
    let mut mid1 = lo + g * (up - lo);
    let mut mid2 = lo + (1.0 - g) * (up - lo);
    let mut q1 = quality(mid1);
    let mut q2 = quality(mid2);
    let mut sections = 0;
    while up - lo >= st.quality_function_section_sigma_tol * up
        && sections < st.quality_function_max_section_steps
    {
        sections += 1;
        if q1 > q2 {
            (lo, q_lo) = (mid1, Some(q1));
            (mid1, q1) = (mid2, q2);
            mid2 = lo + (1.0 - g) * (up - lo);
            q2 = quality(mid2);
        } else {
            (up, q_up) = (mid2, Some(q2));
            (mid2, q2) = (mid1, q1);
            mid1 = lo + g * (up - lo);
            q1 = quality(mid1);
        }
    }
    let (mut sigma, q) = if q1 < q2 { (mid1, q1) } else { (mid2, q2) };
    // Only an end that is still the original one can beat the inner points.
    let end = if up == up0 {
        Some((up, q_up))
    } else if lo == lo0 {
        Some((lo, q_lo))
    } else {
        None
    };
    if let Some((e, q_e)) = end
        && q_e.unwrap_or_else(|| quality(e)) < q
    {
        sigma = e;
    }
    sigma
}

/// At most this many iteration records and filter entries are reserved up front (more grow
/// the vectors as usual).
const RESERVED_ITERATIONS: usize = 10_000;

/// Consecutive iterations needing `delta_c` after which the Jacobian is taken as degenerate
/// (IPOPT's `degen_iters_max`).
const DEGEN_ITERS_MAX: usize = 3;

/// Steps of soft restoration before the full restoration phase takes over (IPOPT's
/// `max_soft_resto_iters`).
const MAX_SOFT_RESTO_ITERS: usize = 10;

/// Reduction of the primal-dual error a soft-restoration step must achieve
/// (IPOPT's `soft_resto_pderror_reduction_factor`).
const SOFT_RESTO_REDUCTION: f64 = 0.9999;

/// One soft-restoration step of size `alpha` for primal and dual variables. `Some(true)`: taken
/// and acceptable to the filter (soft restoration ends); `Some(false)`: taken; `None`: refused
/// (the error did not decrease, or the point does not evaluate), the iterate is unchanged.
fn soft_restoration_step(
    s: &mut Solver<'_, '_>,
    dir: &Direction,
    t: &mut Trial,
    alpha: f64,
    reference: (f64, f64),
) -> Result<Option<bool>, Box<Outcome>> {
    let st = s.st;
    let (before, _, _, _) = s.errors(s.mu);
    let mut saved = std::mem::take(&mut s.work.saved);
    s.save_iterate(&mut saved);
    s.work.saved = saved;
    match s.trial(t, alpha, &dir.dx) {
        Ok(()) => {}
        Err(EvalFail::Panic(msg)) => {
            return Err(Box::new(
                s.outcome(End::Status(Status::UnrecoverableException), msg),
            ));
        }
        Err(_) => return Ok(None),
    };
    let (theta_t, phi_t) = (t.theta, t.phi);
    match s.accept(t, dir, alpha, alpha) {
        Ok(()) => {}
        Err(EvalFail::Panic(msg)) => {
            return Err(Box::new(
                s.outcome(End::Status(Status::UnrecoverableException), msg),
            ));
        }
        Err(_) => return Ok(None),
    }
    let (after, _, _, _) = s.errors(s.mu);
    if after > SOFT_RESTO_REDUCTION * before {
        let mut saved = std::mem::take(&mut s.work.saved);
        s.swap_iterate(&mut saved);
        s.work.saved = saved;
        return Ok(None);
    }
    let (theta_r, phi_r) = reference;
    let decrease = le_tol(theta_t, (1.0 - st.gamma_theta) * theta_r, theta_r)
        || le_tol(phi_t, phi_r - st.gamma_phi * theta_r, phi_r);
    Ok(Some(
        decrease && theta_t <= s.theta_max && s.filter.acceptable(theta_t, phi_t),
    ))
}

/// IPOPT's watchdog (Chamberlain et al. 1982, as in IPOPT's backtracking line search): after
/// `watchdog_shortened_iter_trigger` consecutive iterations whose step the line search
/// shortened, the solver remembers the iterate and its direction, then takes up to
/// `watchdog_trial_iter_max` full steps without the acceptance test. As soon as one of them is
/// acceptable against the remembered point the watchdog ends ('W' in the log); otherwise the
/// solver goes back to that point and backtracks along its direction ('w'). It lets a long run
/// of short steps (a narrow valley, a kink) be crossed by full Newton steps.
struct Watchdog {
    /// Consecutive iterations whose accepted step was shorter than the first trial.
    shortened: usize,
    /// mu at the last line search: a change resets the watchdog.
    last_mu: f64,
    /// Whether full steps are being taken from `saved`.
    active: bool,
    /// Full steps taken without the test since the watchdog started.
    trials: usize,
    /// The point where the watchdog started, and its direction.
    saved: SavedIterate,
    dir: Direction,
    /// That point's values for the acceptance test.
    reference: Reference,
}

/// What the acceptance test needs of the point a step starts from.
#[derive(Debug, Clone, Copy, Default)]
struct Reference {
    /// Constraint violation `theta`.
    theta: f64,
    /// Barrier function `phi`.
    phi: f64,
    /// Directional derivative of `phi` along the step.
    gd: f64,
    /// The full step size (fraction to the boundary).
    alpha: f64,
    /// The step size of the bound multipliers (their fraction to the boundary).
    alpha_z: f64,
}

impl Watchdog {
    /// Buffers for `n` variables, `m` constraints and `nnz_j` Jacobian entries (none when the
    /// watchdog is switched off).
    fn new(st: &Settings, n: usize, m: usize, nnz_j: usize) -> Self {
        let on = st.watchdog_shortened_iter_trigger > 0;
        let (n, m, nnz_j) = if on { (n, m, nnz_j) } else { (0, 0, 0) };
        Self {
            shortened: 0,
            last_mu: f64::NAN,
            active: false,
            trials: 0,
            saved: SavedIterate::new(n, m, nnz_j),
            dir: Direction::new(n, m),
            reference: Reference::default(),
        }
    }

    /// Forgets the count of shortened steps and leaves the watchdog.
    fn reset(&mut self) {
        self.shortened = 0;
        self.active = false;
    }

    /// Resets when `mu` differs from the one of the last check.
    fn follow_mu(&mut self, mu: f64) {
        if self.last_mu != mu {
            self.reset();
            self.last_mu = mu;
        }
    }

    /// Remembers the current iterate, its direction `dir` and its values `reference`.
    fn start(&mut self, s: &Solver<'_, '_>, dir: &Direction, reference: Reference) {
        s.save_iterate(&mut self.saved);
        self.dir.dx.clone_from(&dir.dx);
        self.dir.dlam.clone_from(&dir.dlam);
        self.dir.dzl.clone_from(&dir.dzl);
        self.dir.dzu.clone_from(&dir.dzu);
        self.reference = reference;
        self.active = true;
        self.trials = 0;
    }

    /// Goes back to the remembered iterate and direction; the count of shortened steps starts
    /// again.
    fn stop(&mut self, s: &mut Solver<'_, '_>, dir: &mut Direction) {
        s.swap_iterate(&mut self.saved);
        std::mem::swap(dir, &mut self.dir);
        self.active = false;
        self.shortened = 0;
    }
}

/// Buffers of the second-order correction, reused by every line search.
struct Soc {
    trial: Trial,
    dir: Direction,
    gp: Vec<f64>,
    jtl: Vec<f64>,
    /// The accumulated constraint values of the corrections.
    c_soc: Vec<f64>,
    rhs: Vec<f64>,
}

/// Up to `max_soc` second-order corrections after a rejected full step. On acceptance the
/// iterate is updated; returns `(f_type, augment_filter, alpha_soc, alpha_z)`.
#[allow(clippy::type_complexity, clippy::too_many_arguments)]
fn second_order_correction(
    s: &mut Solver<'_, '_>,
    sh: &mut Shared<'_>,
    first: &Trial,
    soc: &mut Soc,
    alpha: f64,
    gd: f64,
    theta: f64,
    phi: f64,
) -> Result<Option<(bool, bool, f64, f64)>, Box<Outcome>> {
    let st = s.st;
    let Soc {
        trial: t,
        dir: d,
        gp,
        jtl,
        c_soc,
        rhs,
    } = soc;
    s.grad_barrier_into(s.mu, gp);
    s.refresh_jtl();
    jtl.clone_from(&s.jtl);
    c_soc.clear();
    c_soc.extend((0..s.m).map(|i| alpha * s.g[i] + first.g[i]));
    let mut theta_old = first.theta;
    for _ in 0..st.max_soc {
        zero(rhs, s.rhs_len());
        for i in 0..s.n {
            rhs[i] = -(gp[i] + jtl[i]);
        }
        for i in 0..s.m {
            rhs[s.n + i] = -c_soc[i];
        }
        if s.kkt_solve(sh, rhs).is_err() {
            return Ok(None);
        }
        s.split_step(rhs, d);
        let a_soc = s.primal_ftb(&d.dx);
        match s.trial(t, a_soc, &d.dx) {
            Ok(()) => {}
            Err(EvalFail::Panic(msg)) => {
                return Err(Box::new(
                    s.outcome(End::Status(Status::UnrecoverableException), msg),
                ));
            }
            Err(_) => return Ok(None),
        }
        if let Some((f_type, augment)) = s.acceptable(alpha, gd, theta, phi, t) {
            let az = s.dual_ftb(&d.dzl, &d.dzu);
            return match s.accept(t, d, a_soc, az) {
                Ok(()) => Ok(Some((f_type, augment, a_soc, az))),
                Err(EvalFail::Panic(msg)) => Err(Box::new(
                    s.outcome(End::Status(Status::UnrecoverableException), msg),
                )),
                Err(_) => Ok(None),
            };
        }
        if t.theta > st.kappa_soc * theta_old {
            return Ok(None);
        }
        theta_old = t.theta;
        for i in 0..s.m {
            c_soc[i] = a_soc * c_soc[i] + t.g[i];
        }
    }
    Ok(None)
}

/// Runs the restoration phase from the current iterate and installs its result.
fn enter_restoration(
    s: &mut Solver<'_, '_>,
    sh: &mut Shared<'_>,
    info: &mut StepInfo,
) -> Result<(), Box<Outcome>> {
    let theta = norm_1(&s.g);
    let phi = s.barrier_at_iterate();
    s.augment_filter(theta, phi);
    // The restoration factors this KKT system with its slack pairs condensed and gives it
    // back; where it cannot (L-BFGS), it analyses its own and this one is released meanwhile
    // and analysed again on the return, so that two analyses are never held at once.
    let res = restoration::restore(s, sh);
    match res.end {
        End::RestoReturned => {
            if s.kkt.is_none() {
                let rank = s.lbfgs.as_ref().map_or(0, |l| l.rank());
                match analyse_kkt(&*s.inner, s.st, rank, s.restoration, sh) {
                    Ok(k) => s.kkt = Some(k),
                    Err(e) => {
                        return Err(Box::new(s.outcome(
                            End::Status(Status::ErrorInStepComputation),
                            format!("KKT analysis after restoration failed: {e}"),
                        )));
                    }
                }
            }
            let w = res.w[..s.n].to_vec();
            if let Err(e) = s.after_restoration(sh, w) {
                return Err(Box::new(
                    s.outcome(End::Status(fail_status(&e)), e.message().to_string()),
                ));
            }
            *info = StepInfo {
                d_norm: 0.0,
                dw: 0.0,
                alpha_du: 1.0,
                alpha_pr: 1.0,
                ls: 1,
                tag: "r".into(),
            };
            Ok(())
        }
        End::RestoConverged => {
            // Report the restoration's final point.
            let mut t = Trial {
                w: res.w[..s.n].to_vec(),
                ..Trial::default()
            };
            if s.evaluate_trial(&mut t).is_ok() {
                s.w = t.w;
                s.f = t.f;
                s.g = t.g;
            }
            let (_, pr, _) = s.unscaled();
            let status = if pr > s.st.constr_viol_tol {
                Status::InfeasibleProblemDetected
            } else {
                Status::RestorationFailed
            };
            Err(Box::new(s.outcome(End::Status(status), res.message)))
        }
        End::Status(st) => {
            let st = match st {
                Status::ErrorInStepComputation | Status::RestorationFailed => {
                    Status::RestorationFailed
                }
                other => other,
            };
            Err(Box::new(s.outcome(End::Status(st), res.message)))
        }
    }
}

/// A problem-independent sanity check of the internal trait's default.
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn norms() {
        assert_eq!(norm_inf(&[1.0, -3.0]), 3.0);
        assert_eq!(norm_1(&[1.0, -3.0]), 4.0);
        assert_eq!(dot(&[1.0, 2.0], &[3.0, 4.0]), 11.0);
    }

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

    #[test]
    fn quality_function_search_finds_the_minimiser_below_and_above_one() {
        let st = Settings::default();
        // Eight sections shrink the interval to 0.618^8 = 2.1% of its length.
        let below = |s: f64| (s - 0.3) * (s - 0.3);
        let sigma = choose_sigma(&st, &below, 1.0, 1e-11, 1e3);
        assert!((sigma - 0.3).abs() < 0.03, "{sigma}");
        let above = |s: f64| (s - 5.0) * (s - 5.0);
        let sigma = choose_sigma(&st, &above, 1.0, 1e-11, 1e3);
        assert!((sigma - 5.0).abs() < 0.021 * 99.0, "{sigma}");
    }

    #[test]
    fn quality_function_search_stays_in_the_range_of_mu() {
        let st = Settings::default();
        // Falling everywhere: the upper end, sigma_max or mu_max / avg.
        let falling = |s: f64| -s;
        assert_eq!(choose_sigma(&st, &falling, 1.0, 1e-11, 1e3), 100.0);
        assert_eq!(choose_sigma(&st, &falling, 2.0, 1e-11, 6.0), 3.0);
        // Rising everywhere: the lower end, sigma_min or mu_min / avg.
        let rising = |s: f64| s;
        assert_eq!(choose_sigma(&st, &rising, 1.0, 1e-11, 1e3), 1e-6);
        assert_eq!(choose_sigma(&st, &rising, 1e-3, 1e-6, 1e3), 1e-3);
    }

    #[test]
    fn quality_function_of_a_step_cut_by_the_boundary() {
        let mut q = BoundSteps::default();
        // The slack would go from 1 to -1: the fraction to the boundary (tau = 0.99) takes
        // 0.495 of the step, leaving the slack at 0.01 and the multiplier at 1.
        q.push(1.0, 1.0, [-2.0, 0.0], [0.0, 0.0]);
        let value = q.quality(0.7, 0.99, 2.0, 3.0);
        let expected = 0.0 * 2.0 + 0.505f64.powi(2) * 3.0 + 0.01f64.powi(2);
        assert!((value - expected).abs() < 1e-15, "{value} {expected}");
        // The centring part moves with sigma: at sigma = 1 the slack's step is zero.
        q.clear();
        q.push(1.0, 1.0, [-2.0, 2.0], [0.0, 0.0]);
        assert!((q.quality(1.0, 0.99, 2.0, 3.0) - 1.0).abs() < 1e-15);
    }
}
