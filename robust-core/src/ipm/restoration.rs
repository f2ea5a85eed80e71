//! The feasibility restoration phase: the same interior-point method on
//!
//! ```text
//! min  rho sum(p + n) + zeta/2 ||D_R (w - w_R)||^2   s.t.  g(w) - p + n = 0,  p, n >= 0,  w_L <= w <= w_U
//! ```
//!
//! In: the original solver's state when its line search (or step computation) failed.
//! Out: the restoration run's [`Outcome`]: returned (a point acceptable to the original filter
//! with the violation reduced by `required_infeasibility_reduction`), converged (a stationary
//! point of the infeasibility: the problem is locally infeasible) or failed.

use super::filter::Filter;
use super::iterate::{Point, Solver};
use super::problem::{EvalFail, Inner};
use super::run::{Outcome, Shared, Start, run};

/// Penalty weight `rho` on the infeasibility (IPOPT's default).
const RHO: f64 = 1000.0;

struct RestoProblem<'a> {
    orig: &'a mut dyn Inner,
    n: usize,
    m: usize,
    lo: Vec<f64>,
    hi: Vec<f64>,
    w_r: Vec<f64>,
    dr2: Vec<f64>,
    zeta: f64,
    jac_s: Vec<(usize, usize)>,
    /// The proximity term's Hessian `zeta D_R^2` on `w`, zero on `p, n` (empty without an
    /// exact Hessian): a diagonal, so the Hessian's pattern stays the original one.
    prox: Vec<f64>,
    n_jac_orig: usize,
    // The original problem's acceptance data.
    filter: Filter,
    theta_ref: f64,
    theta_max: f64,
    reduction: f64,
    mu: f64,
    kappa_d: f64,
    // Cache of the original constraints at the last evaluated point.
    g_w: Vec<f64>,
    g_val: Vec<f64>,
}

impl RestoProblem<'_> {
    fn orig_barrier(&self, w: &[f64], f: f64) -> f64 {
        let kd = self.kappa_d * self.mu;
        let mut phi = f;
        for i in 0..self.n {
            let (l, u) = (self.lo[i], self.hi[i]);
            if l.is_finite() {
                phi -= self.mu * (w[i] - l).ln();
                if !u.is_finite() {
                    phi += kd * (w[i] - l);
                }
            }
            if u.is_finite() {
                phi -= self.mu * (u - w[i]).ln();
                if !l.is_finite() {
                    phi += kd * (u - w[i]);
                }
            }
        }
        phi
    }

    fn orig_g(&mut self, w: &[f64]) -> Result<(), EvalFail> {
        if self.g_w.as_slice() != &w[..self.n] {
            let mut g = vec![0.0; self.m];
            self.orig.g(&w[..self.n], &mut g)?;
            self.g_val = g;
            self.g_w = w[..self.n].to_vec();
        }
        Ok(())
    }
}

impl Inner for RestoProblem<'_> {
    fn n(&self) -> usize {
        self.n + 2 * self.m
    }
    fn m(&self) -> usize {
        self.m
    }
    fn lower(&self) -> &[f64] {
        &self.lo
    }
    fn upper(&self) -> &[f64] {
        &self.hi
    }
    fn hess_structure(&self) -> &[(usize, usize)] {
        self.orig.hess_structure()
    }
    fn jac_structure(&self) -> &[(usize, usize)] {
        &self.jac_s
    }
    fn exact_hessian(&self) -> bool {
        self.orig.exact_hessian()
    }
    fn hessian_diagonal(&self) -> Option<&[f64]> {
        (!self.prox.is_empty()).then_some(&self.prox[..])
    }

    fn f(&mut self, w: &[f64]) -> Result<f64, EvalFail> {
        let (n, m) = (self.n, self.m);
        let pen: f64 = w[n..n + 2 * m].iter().sum();
        let prox: f64 = (0..n)
            .map(|i| self.dr2[i] * (w[i] - self.w_r[i]).powi(2))
            .sum();
        Ok(RHO * pen + 0.5 * self.zeta * prox)
    }

    fn grad(&mut self, w: &[f64], out: &mut [f64]) -> Result<(), EvalFail> {
        let n = self.n;
        for i in 0..n {
            out[i] = self.zeta * self.dr2[i] * (w[i] - self.w_r[i]);
        }
        out[n..].iter_mut().for_each(|v| *v = RHO);
        Ok(())
    }

    fn g(&mut self, w: &[f64], out: &mut [f64]) -> Result<(), EvalFail> {
        self.orig_g(w)?;
        let (n, m) = (self.n, self.m);
        for i in 0..m {
            out[i] = self.g_val[i] - w[n + i] + w[n + m + i];
        }
        Ok(())
    }

    fn jac(&mut self, w: &[f64], out: &mut [f64]) -> Result<(), EvalFail> {
        let k = self.n_jac_orig;
        self.orig.jac(&w[..self.n], &mut out[..k])?;
        for i in 0..self.m {
            out[k + 2 * i] = -1.0;
            out[k + 2 * i + 1] = 1.0;
        }
        Ok(())
    }

    fn hess(
        &mut self,
        w: &[f64],
        _obj_factor: f64,
        lam: &[f64],
        out: &mut [f64],
    ) -> Result<(), EvalFail> {
        // The objective's curvature is the proximity term's, given as `hessian_diagonal` (the
        // solver's `obj_factor` is always 1).
        self.orig.hess(&w[..self.n], 0.0, lam, out)
    }

    fn resto_check(&mut self, w: &[f64]) -> Result<(bool, f64), EvalFail> {
        self.orig_g(w)?;
        let theta: f64 = self.g_val.iter().map(|v| v.abs()).sum();
        let inf = self.g_val.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
        if theta > self.reduction * self.theta_ref || theta > self.theta_max {
            return Ok((false, inf));
        }
        let f = match self.orig.f(&w[..self.n]) {
            Ok(f) => f,
            Err(EvalFail::Panic(s)) => return Err(EvalFail::Panic(s)),
            Err(_) => return Ok((false, inf)),
        };
        let phi = self.orig_barrier(&w[..self.n], f);
        Ok((phi.is_finite() && self.filter.acceptable(theta, phi), inf))
    }
}

/// Runs restoration from the solver's current iterate.
pub(crate) fn restore(s: &mut Solver<'_, '_>, sh: &mut Shared<'_>) -> Outcome {
    let (n, m) = (s.n, s.m);
    let c = s.g.clone();
    let mu_r = s.mu.max(c.iter().fold(0.0_f64, |a, v| a.max(v.abs())));
    let zeta = mu_r.sqrt();
    let w_r = s.w.clone();
    let dr2: Vec<f64> = w_r
        .iter()
        .map(|v| (1.0_f64).min(1.0 / v.abs()).powi(2))
        .collect();
    // Closed-form p, n: the minimisers of the restoration barrier problem in p, n for fixed w.
    let mut p = vec![0.0; m];
    let mut nn = vec![0.0; m];
    for i in 0..m {
        let a = (mu_r - RHO * c[i]) / (2.0 * RHO);
        nn[i] = a + (a * a + mu_r * c[i] / (2.0 * RHO)).sqrt();
        p[i] = c[i] + nn[i];
    }
    let mut lo = s.lo.clone();
    let mut hi = s.hi.clone();
    lo.extend(std::iter::repeat_n(0.0, 2 * m));
    hi.extend(std::iter::repeat_n(f64::INFINITY, 2 * m));
    let mut jac_s = s.inner.jac_structure().to_vec();
    let n_jac_orig = jac_s.len();
    for i in 0..m {
        jac_s.push((i, n + i));
        jac_s.push((i, n + m + i));
    }
    let prox: Vec<f64> = if s.inner.exact_hessian() {
        let w = dr2.iter().map(|d| zeta * d);
        w.chain(std::iter::repeat_n(0.0, 2 * m)).collect()
    } else {
        Vec::new()
    };
    // The original KKT system with `p, n` condensed (not with a low-rank block): the
    // restoration's matrix in the original pattern, without a new analysis.
    let kkt = s.kkt.take().and_then(|mut k| {
        let appended = &jac_s[n_jac_orig..];
        k.condense_appended(appended, 2 * m).ok().map(|_| k)
    });
    let reused = kkt.is_some();
    let mut w0 = w_r.clone();
    w0.extend_from_slice(&p);
    w0.extend_from_slice(&nn);
    let mut zl: Vec<f64> = s.zl.iter().map(|z| z.min(RHO)).collect();
    let mut zu: Vec<f64> = s.zu.iter().map(|z| z.min(RHO)).collect();
    zl.extend(p.iter().map(|v| mu_r / v));
    zl.extend(nn.iter().map(|v| mu_r / v));
    zu.extend(std::iter::repeat_n(0.0, 2 * m));
    let theta_ref: f64 = c.iter().map(|v| v.abs()).sum();
    let st = s.st;
    let mut resto = RestoProblem {
        orig: &mut *s.inner,
        n,
        m,
        lo,
        hi,
        w_r,
        dr2,
        zeta,
        jac_s,
        prox,
        n_jac_orig,
        filter: s.filter.clone(),
        theta_ref,
        theta_max: s.theta_max,
        reduction: st.required_infeasibility_reduction,
        mu: s.mu,
        kappa_d: st.kappa_d,
        g_w: s.w.clone(),
        g_val: c,
    };
    let start = Start {
        point: Point {
            w: w0,
            lam: vec![0.0; m],
            zl,
            zu,
        },
        mu: mu_r,
        ls_lambda: false,
        restoration: true,
        kkt,
    };
    let mut out = run(&mut resto, st, sh, start, None);
    if reused && let Some(mut k) = out.kkt.take() {
        k.drop_condensed();
        s.kkt = Some(k);
    }
    out
}
