//! Where a run starts: IPOPT's initial point and multipliers.
//!
//! In: the prepared problem with its initial variables, the settings (and a warm start in
//! them). Out: the main run's [`Start`] (variables pushed into their bounds by `bound_push` /
//! `bound_frac`, bound multipliers from `bound_mult_init_val` or the warm start) with the
//! [`Unscale`] factors of its measures; the least-squares constraint multipliers of the first
//! iterate ([`Solver::least_squares_lambda`]); and the reset of the multipliers when the
//! restoration phase returns ([`Solver::after_restoration`]).

use super::direction::Regularisation;
use super::iterate::{Point, Solver, Unscale};
use super::problem::{EvalFail, Inner, Prepared};
use super::run::{Shared, Start};
use super::settings::Settings;
use crate::linalg::vector::norm_inf;
use crate::nlp::NlpProblem;

/// Pushes `w` into `[lo, hi]` by IPOPT's `bound_push` / `bound_frac` rule.
fn push_into_bounds(w: &mut [f64], lo: &[f64], hi: &[f64], push: &[(f64, f64)]) {
    for i in 0..w.len() {
        let (k1, k2) = push[i];
        let (l, u) = (lo[i], hi[i]);
        match (l.is_finite(), u.is_finite()) {
            (true, true) => {
                let pl = (k1 * l.abs().max(1.0)).min(k2 * (u - l));
                let pu = (k1 * u.abs().max(1.0)).min(k2 * (u - l));
                w[i] = w[i].max(l + pl).min(u - pu);
                if !(w[i] > l && w[i] < u) {
                    w[i] = 0.5 * (l + u);
                }
            }
            (true, false) => w[i] = w[i].max(l + k1 * l.abs().max(1.0)),
            (false, true) => w[i] = w[i].min(u - k1 * u.abs().max(1.0)),
            (false, false) => {}
        }
    }
}

/// The main run's start from the initial variables `w` of `prep`, with the factors that
/// report its measures unscaled.
pub(super) fn main_start<P: NlpProblem + ?Sized>(
    prep: &Prepared<'_, P>,
    st: &Settings,
    mut w: Vec<f64>,
) -> (Start, Unscale) {
    let nx = prep.nx();
    let nw = prep.n();
    let m = prep.m;
    let (lo, hi) = (prep.lower(), prep.upper());
    let warm = st.warm_start.as_ref();
    let push: Vec<(f64, f64)> = (0..nw)
        .map(|i| match (warm, i < nx) {
            (Some(_), _) => (st.warm_start_bound_push, st.warm_start_bound_frac),
            (None, true) => (st.bound_push, st.bound_frac),
            (None, false) => (st.slack_bound_push, st.slack_bound_frac),
        })
        .collect();
    push_into_bounds(&mut w, lo, hi, &push);
    let (lam, zl, zu) = match warm {
        Some(ws) => warm_multipliers(prep, st, ws),
        None => {
            let z = |b: &[f64]| -> Vec<f64> {
                b.iter()
                    .map(|v| {
                        if v.is_finite() {
                            st.bound_mult_init_val
                        } else {
                            0.0
                        }
                    })
                    .collect()
            };
            (vec![0.0; m], z(lo), z(hi))
        }
    };
    let mut var_scale = vec![1.0; nw];
    for (k, &r) in prep.ineq.iter().enumerate() {
        var_scale[nx + k] = prep.con_scale[r];
    }
    let unscale = Unscale {
        obj: prep.obj_scale,
        con: prep.con_scale.clone(),
        var: var_scale,
    };
    let start = Start {
        point: Point { w, lam, zl, zu },
        mu: st.mu_init,
        ls_lambda: warm.is_none(),
        restoration: false,
        kkt: None,
    };
    (start, unscale)
}

/// The multipliers `(lambda, z_L, z_U)` of a warm start in the internal problem's scaling,
/// the bound multipliers at least `warm_start_mult_bound_push`.
fn warm_multipliers<P: NlpProblem + ?Sized>(
    prep: &Prepared<'_, P>,
    st: &Settings,
    ws: &super::settings::WarmStart,
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let (nx, nw, m) = (prep.nx(), prep.n(), prep.m);
    let (lo, hi) = (prep.lower(), prep.upper());
    let sf = prep.obj_scale;
    let floor = st.warm_start_mult_bound_push;
    let mut lam = vec![0.0; m];
    let mut zl = vec![0.0; nw];
    let mut zu = vec![0.0; nw];
    for (k, &i) in prep.free.iter().enumerate() {
        zl[k] = if lo[k].is_finite() {
            (ws.z_lower[i] * sf).max(floor)
        } else {
            0.0
        };
        zu[k] = if hi[k].is_finite() {
            (ws.z_upper[i] * sf).max(floor)
        } else {
            0.0
        };
    }
    for i in 0..m {
        lam[i] = ws.lambda[i] * sf / prep.con_scale[i];
    }
    for (k, &r) in prep.ineq.iter().enumerate() {
        let j = nx + k;
        // Stationarity in the slack: -lambda - z_L + z_U = 0.
        zl[j] = if lo[j].is_finite() {
            (-lam[r]).max(floor)
        } else {
            0.0
        };
        zu[j] = if hi[j].is_finite() {
            lam[r].max(floor)
        } else {
            0.0
        };
    }
    (lam, zl, zu)
}

impl Solver<'_, '_> {
    /// Least-squares multipliers: `[I J^T; J 0] [v; lambda] = [-(grad f - z_L + z_U); 0]`.
    pub(super) fn least_squares_lambda(&mut self, sh: &mut Shared<'_>) {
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
            let reg = Regularisation {
                hess_zero: true,
                retry: false,
                dw: 0.0,
                dc,
            };
            let inertia = match self.assemble_factor(sh, &ones, reg) {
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
                self.multipliers_changed();
            }
            return;
        }
    }

    /// Resets the iterate after restoration: bound multipliers by a Newton step on the
    /// complementarity (reset to 1 if large), `lambda` by least squares.
    pub(super) fn after_restoration(
        &mut self,
        sh: &mut Shared<'_>,
        w_new: Vec<f64>,
    ) -> Result<(), EvalFail> {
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
        self.multipliers_changed();
        self.least_squares_lambda(sh);
        if let Some(l) = self.lbfgs.as_mut() {
            l.reset();
        }
        self.safeguard_z();
        Ok(())
    }
}
