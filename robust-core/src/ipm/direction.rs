//! The search direction: the Newton step of the barrier problem with IPOPT's inertia
//! correction.
//!
//! In: the [`Solver`] state with its Hessian evaluated. Out: a [`Direction`] (`dx`, `dlam`,
//! `dz_L`, `dz_U`) and the Hessian perturbation `delta_w` that gave the KKT matrix the right
//! inertia, or a [`StepFail`]. The [`Perturbation`] remembers what IPOPT's inertia correction
//! carries from one iteration to the next (the last `delta_w`, whether the Jacobian is taken as
//! degenerate). The fraction-to-the-boundary step sizes of a direction are here too.

use std::time::Instant;

use super::barrier::OracleRange;
use super::iterate::{Solver, Work, zero};
use super::kkt::{KktOptions, KktShape, KktSystem, KktValues, Refinement};
use super::problem::Inner;
use super::run::Shared;
use super::settings::Settings;
use crate::linalg::{Inertia, LinsolveError, Ordering};

/// Consecutive iterations needing `delta_c` after which the Jacobian is taken as degenerate
/// (IPOPT's `degen_iters_max`).
const DEGEN_ITERS_MAX: usize = 3;

/// Why no direction could be computed.
pub(super) enum StepFail {
    /// The matrix could not be made to have the right inertia.
    Perturbation,
    /// The linear solver failed (non-finite entries, ...).
    Linear(String),
}

impl StepFail {
    /// The reason, for the solution's message.
    pub fn message(self) -> String {
        match self {
            StepFail::Perturbation => {
                "the Hessian perturbation exceeded max_hessian_perturbation".to_string()
            }
            StepFail::Linear(e) => e,
        }
    }
}

/// Search direction (a buffer reused by every iteration).
#[derive(Default)]
pub(super) struct Direction {
    pub dx: Vec<f64>,
    pub dlam: Vec<f64>,
    pub dzl: Vec<f64>,
    pub dzu: Vec<f64>,
}

impl Direction {
    /// Buffers for `n` variables and `m` constraints.
    pub fn new(n: usize, m: usize) -> Self {
        Self {
            dx: vec![0.0; n],
            dlam: vec![0.0; m],
            dzl: vec![0.0; n],
            dzu: vec![0.0; n],
        }
    }

    /// Copies `other` into the buffers.
    pub fn copy_from(&mut self, other: &Direction) {
        self.dx.clone_from(&other.dx);
        self.dlam.clone_from(&other.dlam);
        self.dzl.clone_from(&other.dzl);
        self.dzu.clone_from(&other.dzu);
    }
}

/// The state of IPOPT's inertia correction between iterations.
#[derive(Debug, Clone)]
pub(super) struct Perturbation {
    /// The last nonzero `delta_w` (0 before the first).
    dw_last: f64,
    /// Consecutive iterations whose matrix needed `delta_c` (and no `delta_w`).
    dc_streak: usize,
    /// IPOPT's "Jacobian degenerate" state: every iteration starts with `delta_c`.
    jac_degenerate: bool,
}

impl Perturbation {
    /// No perturbation yet; with `perturb_always_cd` the Jacobian counts as degenerate.
    pub fn new(st: &Settings) -> Self {
        Self {
            dw_last: 0.0,
            dc_streak: 0,
            jac_degenerate: st.perturb_always_cd,
        }
    }

    /// `delta_c` of the first attempt: `dc_value` once the Jacobian is taken as degenerate.
    fn first_dc(&self, dc_value: f64) -> f64 {
        if self.jac_degenerate { dc_value } else { 0.0 }
    }

    /// The `delta_w` to try after an attempt with `dw` failed.
    fn next_dw(&self, st: &Settings, dw: f64) -> f64 {
        if dw == 0.0 {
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
        }
    }

    /// Remembers the successful attempt's `dw` and `dc`.
    fn succeeded(&mut self, dw: f64, dc: f64) {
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
    }
}

/// The regularisation of one factorisation.
#[derive(Debug, Clone, Copy)]
pub(super) struct Regularisation {
    /// Drop the Hessian (the least-squares multipliers' matrix).
    pub hess_zero: bool,
    /// Only the diagonal, `dw` or `dc` differ from the matrix factored last (an inertia
    /// correction's next attempt).
    pub retry: bool,
    /// `delta_w` and `delta_c`.
    pub dw: f64,
    pub dc: f64,
}

impl Solver<'_, '_> {
    fn refinement(&self) -> Refinement {
        Refinement {
            min_steps: self.st.min_refinement_steps,
            max_steps: self.st.max_refinement_steps,
            residual_ratio_max: self.st.residual_ratio_max,
        }
    }

    /// Assembles and factors the KKT matrix with diagonal `diag` and regularisation `r`.
    pub(super) fn assemble_factor(
        &mut self,
        sh: &mut Shared<'_>,
        diag: &[f64],
        r: Regularisation,
    ) -> Result<Inertia, LinsolveError> {
        let t = Instant::now();
        let zeros;
        let hess: &[f64] = if r.hess_zero {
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
            delta_w: r.dw,
            delta_c: r.dc,
            low_rank,
        };
        let res = if r.retry {
            kkt.assemble_diagonal(&values)
        } else {
            kkt.assemble(&values)
        }
        .and_then(|_| kkt.factor());
        sh.factorizations += 1;
        sh.la_seconds += t.elapsed().as_secs_f64();
        res
    }

    /// Solves with the factored matrix and iterative refinement; returns the residual ratio.
    pub(super) fn kkt_solve(
        &mut self,
        sh: &mut Shared<'_>,
        rhs: &mut [f64],
    ) -> Result<f64, LinsolveError> {
        let t = Instant::now();
        let refine = self.refinement();
        let kkt = self.kkt.as_mut().ok_or(LinsolveError::NotFactored)?;
        let r = kkt.solve(rhs, refine);
        sh.linear_solves += 1 + r.as_ref().map(|x| x.refinement_steps).unwrap_or(0);
        sh.la_seconds += t.elapsed().as_secs_f64();
        r.map(|x| x.residual_ratio)
    }

    /// [`KktSystem::solve_unrefined`] with the solver's counts.
    pub(super) fn kkt_solve_unrefined(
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
    pub(super) fn kkt_improve(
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

    /// The Newton step with IPOPT's inertia correction into `dir`. Returns `delta_w`. With an
    /// `oracle`, the quality-function oracle sets `mu` from the factorised matrix first.
    pub(super) fn direction(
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
    pub(super) fn newton_rhs(&mut self, mu: f64, wk: &mut Work) {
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

    /// The KKT diagonal `Sigma` (plus the L-BFGS `sigma` and the problem's own diagonal).
    fn sigma_into(&self, diag: &mut Vec<f64>) {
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
    }

    fn direction_with(
        &mut self,
        sh: &mut Shared<'_>,
        dir: &mut Direction,
        wk: &mut Work,
        oracle: Option<OracleRange>,
    ) -> Result<f64, StepFail> {
        self.sigma_into(&mut wk.diag);
        // The oracle's first solve is the affine-scaling step (mu = 0).
        let mu = if oracle.is_some() { 0.0 } else { self.mu };
        self.newton_rhs(mu, wk);
        let (dw, dc) = self.correct_inertia(sh, wk)?;
        self.perturbation.succeeded(dw, dc);
        if let Some(range) = oracle {
            self.quality_function_mu(sh, wk, range)?;
        }
        self.split_step(&wk.rhs, dir);
        Ok(dw)
    }

    /// Factors the KKT matrix with `delta_w`, `delta_c` raised until its inertia is right and
    /// the solve's residual small, and solves for `wk.rhs0` into `wk.rhs`. Returns `(dw, dc)`.
    fn correct_inertia(
        &mut self,
        sh: &mut Shared<'_>,
        wk: &mut Work,
    ) -> Result<(f64, f64), StepFail> {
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
        let mut dc = self.perturbation.first_dc(dc_value);
        for attempt in 0.. {
            let reg = Regularisation {
                hess_zero: false,
                retry: attempt > 0,
                dw,
                dc,
            };
            let inertia = self
                .assemble_factor(sh, &wk.diag, reg)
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
            dw = self.perturbation.next_dw(st, dw);
            if dw > st.max_hessian_perturbation {
                return Err(StepFail::Perturbation);
            }
        }
        Ok((dw, dc))
    }

    /// The direction from a KKT solution `sol`: `dx`, `dlam`, then the bound multipliers' steps.
    pub(super) fn split_step(&self, sol: &[f64], dir: &mut Direction) {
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
    pub(super) fn primal_ftb(&self, dx: &[f64]) -> f64 {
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

    /// Largest `alpha <= 1` keeping the bound multipliers a fraction `tau` above zero.
    pub(super) fn dual_ftb(&self, dzl: &[f64], dzu: &[f64]) -> f64 {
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
}

/// The step of a bound multiplier `z` from the linearised complementarity `s z = mu`, for the
/// slack `s` and its step `ds`.
pub(super) fn bound_step(mu: f64, s: f64, z: f64, ds: f64) -> f64 {
    mu / s - z - z / s * ds
}

/// The fraction-to-the-boundary rule for one positive value `v` and its step `d`: `alpha`,
/// cut to keep `v + alpha d >= (1 - tau) v`.
pub(super) fn ftb(alpha: f64, tau: f64, v: f64, d: f64) -> f64 {
    if d < 0.0 {
        alpha.min(-tau * v / d)
    } else {
        alpha
    }
}

/// The KKT system of `inner`'s pattern: ordering and symbolic analysis, timed as linear algebra.
pub(super) fn analyse_kkt(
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
    let shape = KktShape {
        n,
        m,
        hessian: inner.hess_structure(),
        jacobian: inner.jac_structure(),
        low_rank: rank,
    };
    let options = KktOptions {
        ordering,
        linear_solver: st.linear_solver,
        ..KktOptions::default()
    };
    let kkt = KktSystem::with_structure(&shape, &options, || inner.structured_kkt());
    sh.la_seconds += t.elapsed().as_secs_f64();
    kkt
}
