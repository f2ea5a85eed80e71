//! The user's problem in the solver's internal form.
//!
//! In: an [`NlpProblem`] (general bounds, inequalities, fixed variables) and the settings.
//! Out: an [`Inner`] problem `min f(w) s.t. g(w) = 0, w_L <= w <= w_U` over `w = (x_free, s)`:
//! fixed variables removed, a slack for every inequality (`g_i = c_i(x) - s_i`), bounds relaxed,
//! gradient-based scaling applied, every callback timed, counted, checked for non-finite values
//! and shielded from panics.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::time::Instant;

use super::settings::Settings;
use super::solution::SolveStats;
use super::status::{SolveError, Status};
use crate::linalg::{LinsolveError, StageFactorization, StageRole, all_finite};
use crate::nlp::{EvalError, NlpProblem};

/// Why an evaluation failed.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum EvalFail {
    /// The problem refused the point, or returned a non-finite value; the text says where.
    Invalid(String),
    /// A callback panicked.
    Panic(String),
}

impl EvalFail {
    /// The status a run ends with when a callback fails this way.
    pub(crate) fn status(&self) -> Status {
        match self {
            EvalFail::Invalid(_) => Status::InvalidNumberDetected,
            EvalFail::Panic(_) => Status::UnrecoverableException,
        }
    }

    pub(crate) fn message(&self) -> &str {
        match self {
            EvalFail::Invalid(s) | EvalFail::Panic(s) => s,
        }
    }
}

/// A problem in the internal form the algorithm iterates on.
pub(crate) trait Inner {
    fn n(&self) -> usize;
    fn m(&self) -> usize;
    fn lower(&self) -> &[f64];
    fn upper(&self) -> &[f64];
    /// Lower triangle of the Hessian pattern.
    fn hess_structure(&self) -> &[(usize, usize)];
    fn jac_structure(&self) -> &[(usize, usize)];
    fn exact_hessian(&self) -> bool;
    fn f(&mut self, w: &[f64]) -> Result<f64, EvalFail>;
    fn grad(&mut self, w: &[f64], out: &mut [f64]) -> Result<(), EvalFail>;
    fn g(&mut self, w: &[f64], out: &mut [f64]) -> Result<(), EvalFail>;
    fn jac(&mut self, w: &[f64], out: &mut [f64]) -> Result<(), EvalFail>;
    fn hess(
        &mut self,
        w: &[f64],
        obj_factor: f64,
        lam: &[f64],
        out: &mut [f64],
    ) -> Result<(), EvalFail>;
    /// A constant diagonal of the Lagrangian's Hessian (at `obj_factor = 1`) kept outside
    /// `hess_structure` (the restoration's proximity term), added to the KKT system's diagonal.
    fn hessian_diagonal(&self) -> Option<&[f64]> {
        None
    }
    /// Restoration problems only: whether `w` may return to the original problem, and the
    /// original problem's constraint violation (max norm) there.
    fn resto_check(&mut self, w: &[f64]) -> Result<(bool, f64), EvalFail> {
        let _ = w;
        Ok((false, 0.0))
    }
    /// The problem's stage-structured KKT factorisation, its roles mapped onto this form's
    /// KKT matrix (variables, then rows), or why there is none.
    fn structured_kkt(&self) -> Result<Box<dyn StageFactorization>, LinsolveError> {
        Err(LinsolveError::NoStageStructure(
            "the restoration phase's own KKT matrix has no stage structure".into(),
        ))
    }
}

fn panic_text(p: Box<dyn std::any::Any + Send>) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        (*s).to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "unknown panic payload".to_string()
    }
}

/// Runs a callback with panics caught and the time booked.
fn guarded<T>(
    seconds: &mut f64,
    what: &str,
    call: impl FnOnce() -> Result<T, EvalError>,
) -> Result<T, EvalFail> {
    let t = Instant::now();
    let r = catch_unwind(AssertUnwindSafe(call));
    *seconds += t.elapsed().as_secs_f64();
    match r {
        Ok(Ok(v)) => Ok(v),
        Ok(Err(e)) => Err(EvalFail::Invalid(format!("{what}: {}", e.0))),
        Err(p) => Err(EvalFail::Panic(format!(
            "{what} panicked: {}",
            panic_text(p)
        ))),
    }
}

fn first_non_finite(v: &[f64]) -> Option<usize> {
    // The vectorised test first: the search is for the error's message.
    if all_finite(v) {
        return None;
    }
    v.iter().position(|x| !x.is_finite())
}

/// Whether a variable with these bounds is fixed: removed from the internal problem and
/// held at its bound.
pub(super) fn is_fixed(lower: f64, upper: f64) -> bool {
    lower == upper
}

/// The user's problem prepared for the algorithm.
pub(crate) struct Prepared<'a, P: NlpProblem + ?Sized> {
    problem: &'a mut P,
    pub n_orig: usize,
    pub m: usize,
    /// Internal variable `k < nx` is original variable `free[k]`.
    pub free: Vec<usize>,
    /// Constraint rows with a slack; slack `k` (internal variable `nx + k`) belongs to `ineq[k]`.
    pub ineq: Vec<usize>,
    pub slack_of_row: Vec<Option<usize>>,
    /// Original bounds, for the final report.
    pub x_l: Vec<f64>,
    pub x_u: Vec<f64>,
    pub c_l: Vec<f64>,
    pub c_u: Vec<f64>,
    /// Internal (relaxed, scaled) bounds.
    lo: Vec<f64>,
    hi: Vec<f64>,
    pub x0: Vec<f64>,
    x_full: Vec<f64>,
    pub obj_scale: f64,
    pub con_scale: Vec<f64>,
    jac_orig: Vec<(usize, usize)>,
    /// The internal Jacobian has the original's entries (no fixed variables, no slacks):
    /// `jac_src` and `jac_int` are then empty.
    jac_same: bool,
    /// Internal Jacobian entry -> original entry (None for the slacks' -1).
    jac_src: Vec<Option<usize>>,
    jac_int: Vec<(usize, usize)>,
    /// The internal Jacobian is the original one, entry for entry and unscaled (`jac_same`
    /// and every `con_scale` 1): the user's problem writes it (`jac_buf` is then empty).
    jac_direct: bool,
    /// Every `con_scale` is 1: the Hessian takes the solver's multipliers as they are.
    rows_unscaled: bool,
    hess_orig: Vec<(usize, usize)>,
    hess_src: Vec<usize>,
    hess_int: Vec<(usize, usize)>,
    /// The internal Hessian is the original one, entry for entry (no fixed variables):
    /// `hess_src` and `hess_int` are then empty.
    hess_direct: bool,
    exact: bool,
    jac_buf: Vec<f64>,
    hess_buf: Vec<f64>,
    c_buf: Vec<f64>,
    lam_buf: Vec<f64>,
    /// Last full gradient and Jacobian values (fixed columns included), for the fixed
    /// variables' bound multipliers.
    pub last_grad_full: Vec<f64>,
    pub stats: SolveStats,
}

impl<'a, P: NlpProblem + ?Sized> Prepared<'a, P> {
    /// Checks the problem's data and builds the internal form (scaling comes later).
    pub fn new(problem: &'a mut P, settings: &Settings) -> Result<Self, SolveError> {
        let bad = |s: String| Err(SolveError::InvalidProblem(s));
        // A panic in a setup callback is a problem-definition error, not a crash.
        fn setup<T>(what: &str, call: impl FnOnce() -> T) -> Result<T, SolveError> {
            catch_unwind(AssertUnwindSafe(call)).map_err(|p| {
                SolveError::InvalidProblem(format!("{what} panicked: {}", panic_text(p)))
            })
        }
        let n = setup("num_variables", || problem.num_variables())?;
        let m = setup("num_constraints", || problem.num_constraints())?;
        let (mut x_l, mut x_u) = (vec![f64::NEG_INFINITY; n], vec![f64::INFINITY; n]);
        setup("variable_bounds", || {
            problem.variable_bounds(&mut x_l, &mut x_u)
        })?;
        let (mut c_l, mut c_u) = (vec![f64::NEG_INFINITY; m], vec![f64::INFINITY; m]);
        setup("constraint_bounds", || {
            problem.constraint_bounds(&mut c_l, &mut c_u)
        })?;
        check_bounds("variable", &x_l, &x_u).map_err(SolveError::InvalidProblem)?;
        check_bounds("constraint", &c_l, &c_u).map_err(SolveError::InvalidProblem)?;
        let mut x0 = vec![0.0; n];
        setup("initial_point", || problem.initial_point(&mut x0))?;
        if let Some(ws) = &settings.warm_start {
            if ws.x.len() != n
                || ws.lambda.len() != m
                || ws.z_lower.len() != n
                || ws.z_upper.len() != n
            {
                return bad(format!(
                    "warm start has lengths x {}, lambda {}, z_lower {}, z_upper {}; expected n = {n}, m = {m}",
                    ws.x.len(),
                    ws.lambda.len(),
                    ws.z_lower.len(),
                    ws.z_upper.len()
                ));
            }
            x0.copy_from_slice(&ws.x);
            for (name, v) in [
                ("lambda", &ws.lambda),
                ("z_lower", &ws.z_lower),
                ("z_upper", &ws.z_upper),
            ] {
                if let Some(i) = first_non_finite(v) {
                    return bad(format!("warm start {name}[{i}] is not finite"));
                }
            }
        }
        if let Some(i) = first_non_finite(&x0) {
            return bad(format!("starting point entry {i} is {}", x0[i]));
        }
        let jac_orig = setup("jacobian_structure", || problem.jacobian_structure())?;
        for (k, &(r, c)) in jac_orig.iter().enumerate() {
            if r >= m || c >= n {
                return bad(format!(
                    "Jacobian structure entry {k} = ({r}, {c}) out of range for m = {m}, n = {n}"
                ));
            }
        }
        let exact = setup("has_exact_hessian", || problem.has_exact_hessian())?
            && settings.hessian_approximation == super::settings::HessianApproximation::Exact;
        let hess_orig = if exact {
            setup("hessian_structure", || problem.hessian_structure())?
        } else {
            Vec::new()
        };
        for (k, &(r, c)) in hess_orig.iter().enumerate() {
            if r >= n || c >= n {
                return bad(format!(
                    "Hessian structure entry {k} = ({r}, {c}) out of range for n = {n}"
                ));
            }
            if r < c {
                return bad(format!(
                    "Hessian structure entry {k} = ({r}, {c}) is above the diagonal"
                ));
            }
        }

        let mut free = Vec::new();
        let mut pos = vec![None; n];
        for i in 0..n {
            if !is_fixed(x_l[i], x_u[i]) {
                pos[i] = Some(free.len());
                free.push(i);
            }
        }
        let nx = free.len();
        let mut ineq = Vec::new();
        let mut slack_of_row = vec![None; m];
        for i in 0..m {
            if c_l[i] != c_u[i] {
                slack_of_row[i] = Some(ineq.len());
                ineq.push(i);
            }
        }
        // Without fixed variables or slacks the internal structures are the original ones,
        // and no map is built.
        let hess_direct = nx == n;
        let jac_same = hess_direct && ineq.is_empty();
        let mut jac_src = Vec::new();
        let mut jac_int = Vec::new();
        if !jac_same {
            for (k, &(r, c)) in jac_orig.iter().enumerate() {
                if let Some(p) = pos[c] {
                    jac_src.push(Some(k));
                    jac_int.push((r, p));
                }
            }
            for (k, &r) in ineq.iter().enumerate() {
                jac_src.push(None);
                jac_int.push((r, nx + k));
            }
        }
        let mut hess_src = Vec::new();
        let mut hess_int = Vec::new();
        if !hess_direct {
            for (k, &(r, c)) in hess_orig.iter().enumerate() {
                if let (Some(pr), Some(pc)) = (pos[r], pos[c]) {
                    hess_src.push(k);
                    hess_int.push((pr, pc));
                }
            }
        }
        let mut x_full = x0.clone();
        for i in 0..n {
            if pos[i].is_none() {
                x_full[i] = x_l[i];
            }
        }
        Ok(Prepared {
            problem,
            n_orig: n,
            m,
            free,
            ineq,
            slack_of_row,
            x_l,
            x_u,
            c_l,
            c_u,
            lo: Vec::new(),
            hi: Vec::new(),
            x0,
            x_full,
            obj_scale: 1.0,
            con_scale: vec![1.0; m],
            jac_buf: if jac_same {
                Vec::new()
            } else {
                vec![0.0; jac_orig.len()]
            },
            hess_buf: if hess_direct {
                Vec::new()
            } else {
                vec![0.0; hess_orig.len()]
            },
            jac_orig,
            jac_same,
            jac_src,
            jac_int,
            jac_direct: jac_same,
            rows_unscaled: true,
            hess_orig,
            hess_src,
            hess_int,
            hess_direct,
            exact,
            c_buf: vec![0.0; m],
            lam_buf: vec![0.0; m],
            last_grad_full: vec![0.0; n],
            stats: SolveStats::default(),
        })
    }

    pub fn nx(&self) -> usize {
        self.free.len()
    }

    /// Number of equality constraints.
    pub fn num_equalities(&self) -> usize {
        self.m - self.ineq.len()
    }

    /// Computes the gradient-based scaling at the starting point and the internal bounds.
    pub fn set_scaling(&mut self, settings: &Settings) -> Result<(), EvalFail> {
        let x = self.x_full.clone();
        let mut grad = vec![0.0; self.n_orig];
        self.eval_grad_full(&x, &mut grad)?;
        let gmax = grad.iter().fold(0.0_f64, |a, v| a.max(v.abs()));
        let max_g = settings.nlp_scaling_max_gradient;
        let floor = settings.nlp_scaling_min_value;
        self.obj_scale = settings.obj_scaling_factor
            * if gmax > max_g {
                (max_g / gmax).max(floor)
            } else {
                1.0
            };
        let mut jv = vec![0.0; self.jac_orig.len()];
        self.eval_jac_full(&x, &mut jv)?;
        let mut rmax = vec![0.0_f64; self.m];
        for (k, &(r, _)) in self.jac_orig.iter().enumerate() {
            rmax[r] = rmax[r].max(jv[k].abs());
        }
        for i in 0..self.m {
            self.con_scale[i] = if rmax[i] > max_g {
                (max_g / rmax[i]).max(floor)
            } else {
                1.0
            };
        }
        self.rows_unscaled = self.con_scale.iter().all(|&s| s == 1.0);
        self.jac_direct &= self.rows_unscaled;
        if !self.jac_direct {
            // Scaled: the user's values are kept apart from the internal ones.
            self.jac_buf.resize(self.jac_orig.len(), 0.0);
        }
        self.set_bounds(settings.bound_relax_factor, settings.constr_viol_tol);
        Ok(())
    }

    /// The internal bounds: the user's, each relaxed by `relax` times `max(1, |bound|)` but by
    /// at most `cap` (IPOPT 3.14 limits the relaxation by `constr_viol_tol`, so that a point on
    /// a relaxed bound still meets the tolerance against the original one), and the slacks'
    /// in the constraints' scaling.
    fn set_bounds(&mut self, relax: f64, cap: f64) {
        let width = |v: f64| (relax * v.abs().max(1.0)).min(cap);
        let relax_lo = |v: f64| if v.is_finite() { v - width(v) } else { v };
        let relax_hi = |v: f64| if v.is_finite() { v + width(v) } else { v };
        let nx = self.nx();
        let ns = self.ineq.len();
        self.lo = vec![f64::NEG_INFINITY; nx + ns];
        self.hi = vec![f64::INFINITY; nx + ns];
        for (k, &i) in self.free.iter().enumerate() {
            self.lo[k] = relax_lo(self.x_l[i]);
            self.hi[k] = relax_hi(self.x_u[i]);
        }
        for (k, &r) in self.ineq.iter().enumerate() {
            let s = self.con_scale[r];
            self.lo[nx + k] = relax_lo(self.c_l[r]) * s;
            self.hi[nx + k] = relax_hi(self.c_u[r]) * s;
        }
    }

    /// The internal starting point (before the push into the bounds): free variables and
    /// slacks equal to the scaled constraint values.
    pub fn initial_w(&mut self) -> Result<Vec<f64>, EvalFail> {
        let nx = self.nx();
        let mut w = vec![0.0; nx + self.ineq.len()];
        for (k, &i) in self.free.iter().enumerate() {
            w[k] = self.x0[i];
        }
        if !self.ineq.is_empty() {
            let x = self.x_full.clone();
            let mut c = vec![0.0; self.m];
            self.eval_c_full(&x, &mut c)?;
            for (k, &r) in self.ineq.iter().enumerate() {
                w[nx + k] = c[r] * self.con_scale[r];
            }
        }
        Ok(w)
    }

    /// The full original `x` for an internal `w`.
    pub fn full_x(&self, w: &[f64]) -> Vec<f64> {
        let mut x = self.x_full.clone();
        for (k, &i) in self.free.iter().enumerate() {
            x[i] = w[k];
        }
        x
    }

    /// Runs `eval` on the user's `x` for the internal `w`: `w`'s first `n_orig` entries
    /// when no variable is fixed, else `x_full` with `w`'s values loaded (a copy per callback
    /// saved on long horizons).
    fn with_x<T>(&mut self, w: &[f64], eval: impl FnOnce(&mut Self, &[f64]) -> T) -> T {
        if self.hess_direct {
            return eval(self, &w[..self.n_orig]);
        }
        for (k, &i) in self.free.iter().enumerate() {
            self.x_full[i] = w[k];
        }
        let x = std::mem::take(&mut self.x_full);
        let r = eval(self, &x);
        self.x_full = x;
        r
    }

    fn eval_grad_full(&mut self, x: &[f64], out: &mut [f64]) -> Result<(), EvalFail> {
        self.stats.gradient_evals += 1;
        let p = &mut *self.problem;
        guarded(&mut self.stats.function_seconds, "gradient", || {
            p.gradient(x, out)
        })?;
        if let Some(i) = first_non_finite(out) {
            return Err(EvalFail::Invalid(format!(
                "gradient entry {i} is {}",
                out[i]
            )));
        }
        Ok(())
    }

    fn eval_c_full(&mut self, x: &[f64], out: &mut [f64]) -> Result<(), EvalFail> {
        self.stats.constraint_evals += 1;
        let p = &mut *self.problem;
        guarded(&mut self.stats.function_seconds, "constraints", || {
            p.constraints(x, out)
        })?;
        if let Some(i) = first_non_finite(out) {
            return Err(EvalFail::Invalid(format!("constraint {i} is {}", out[i])));
        }
        Ok(())
    }

    fn eval_jac_full(&mut self, x: &[f64], out: &mut [f64]) -> Result<(), EvalFail> {
        self.stats.jacobian_evals += 1;
        let p = &mut *self.problem;
        guarded(&mut self.stats.function_seconds, "Jacobian", || {
            p.jacobian_values(x, out)
        })?;
        if let Some(k) = first_non_finite(out) {
            let (r, c) = self.jac_orig[k];
            return Err(EvalFail::Invalid(format!(
                "Jacobian entry {k} (constraint {r}, variable {c}) is {}",
                out[k]
            )));
        }
        Ok(())
    }
}

impl<P: NlpProblem + ?Sized> Inner for Prepared<'_, P> {
    fn n(&self) -> usize {
        self.nx() + self.ineq.len()
    }
    fn structured_kkt(&self) -> Result<Box<dyn StageFactorization>, LinsolveError> {
        let offer = catch_unwind(AssertUnwindSafe(|| self.problem.structured_kkt()))
            .map_err(|p| LinsolveError::NoStageStructure(panic_text(p)))??;
        let refuse = |why: String| Err(LinsolveError::NoStageStructure(why));
        if offer.variables.len() != self.n_orig || offer.rows.len() != self.m {
            return refuse(format!(
                "roles for {} variables and {} rows, the problem has {} and {}",
                offer.variables.len(),
                offer.rows.len(),
                self.n_orig,
                self.m
            ));
        }
        // The internal KKT matrix: the free variables, the slacks, then the rows.
        let n = self.n();
        let to_kkt = |role: StageRole| match role {
            StageRole::Slack { row } => StageRole::Slack { row: n + row },
            other => other,
        };
        let mut roles = Vec::with_capacity(n + self.m);
        roles.extend(self.free.iter().map(|&j| to_kkt(offer.variables[j])));
        roles.extend(self.ineq.iter().map(|&r| StageRole::Slack { row: n + r }));
        roles.extend(offer.rows.iter().map(|&r| to_kkt(r)));
        let mut factorization = offer.factorization;
        factorization.set_roles(roles);
        Ok(factorization)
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
        if self.hess_direct {
            &self.hess_orig
        } else {
            &self.hess_int
        }
    }
    fn jac_structure(&self) -> &[(usize, usize)] {
        if self.jac_same {
            &self.jac_orig
        } else {
            &self.jac_int
        }
    }
    fn exact_hessian(&self) -> bool {
        self.exact
    }

    fn f(&mut self, w: &[f64]) -> Result<f64, EvalFail> {
        self.stats.objective_evals += 1;
        let v = self.with_x(w, |s, x| {
            let p = &mut *s.problem;
            guarded(&mut s.stats.function_seconds, "objective", || {
                p.objective(x)
            })
        })?;
        if !v.is_finite() {
            return Err(EvalFail::Invalid(format!("objective is {v}")));
        }
        Ok(v * self.obj_scale)
    }

    fn grad(&mut self, w: &[f64], out: &mut [f64]) -> Result<(), EvalFail> {
        let mut g = std::mem::take(&mut self.last_grad_full);
        let r = self.with_x(w, |s, x| s.eval_grad_full(x, &mut g));
        self.last_grad_full = g;
        r?;
        let nx = self.nx();
        for (k, &i) in self.free.iter().enumerate() {
            out[k] = self.last_grad_full[i] * self.obj_scale;
        }
        out[nx..].iter_mut().for_each(|v| *v = 0.0);
        Ok(())
    }

    fn g(&mut self, w: &[f64], out: &mut [f64]) -> Result<(), EvalFail> {
        let mut c = std::mem::take(&mut self.c_buf);
        let r = self.with_x(w, |s, x| s.eval_c_full(x, &mut c));
        self.c_buf = c;
        r?;
        let nx = self.nx();
        for i in 0..self.m {
            let s = self.con_scale[i];
            out[i] = match self.slack_of_row[i] {
                Some(k) => self.c_buf[i] * s - w[nx + k],
                None => (self.c_buf[i] - self.c_l[i]) * s,
            };
        }
        Ok(())
    }

    fn jac(&mut self, w: &[f64], out: &mut [f64]) -> Result<(), EvalFail> {
        // Entry for entry the internal Jacobian: the values go straight to `out`.
        let mut j = std::mem::take(&mut self.jac_buf);
        let direct = self.jac_direct;
        let r = self.with_x(w, |s, x| {
            s.eval_jac_full(x, if direct { &mut *out } else { &mut j })
        });
        self.jac_buf = j;
        r?;
        if self.jac_direct {
            return Ok(());
        }
        if self.jac_same {
            for ((o, &v), &(r, _)) in out.iter_mut().zip(&self.jac_buf).zip(&self.jac_orig) {
                *o = v * self.con_scale[r];
            }
            return Ok(());
        }
        for (k, src) in self.jac_src.iter().enumerate() {
            out[k] = match src {
                Some(s) => self.jac_buf[*s] * self.con_scale[self.jac_int[k].0],
                None => -1.0,
            };
        }
        Ok(())
    }

    fn hess(
        &mut self,
        w: &[f64],
        obj_factor: f64,
        lam: &[f64],
        out: &mut [f64],
    ) -> Result<(), EvalFail> {
        if !self.rows_unscaled {
            for i in 0..self.m {
                self.lam_buf[i] = lam[i] * self.con_scale[i];
            }
        }
        self.stats.hessian_evals += 1;
        let sigma = obj_factor * self.obj_scale;
        let direct = self.hess_direct;
        let mut buf = std::mem::take(&mut self.hess_buf);
        let r = self.with_x(w, |s, x| {
            // Entry for entry the internal Hessian: the values go straight to `out`.
            let hb: &mut [f64] = if direct { &mut *out } else { &mut buf };
            let lb = if s.rows_unscaled { lam } else { &s.lam_buf };
            let p = &mut *s.problem;
            guarded(&mut s.stats.function_seconds, "Hessian", || {
                p.hessian_values(x, sigma, lb, hb)
            })?;
            match first_non_finite(hb) {
                Some(k) => {
                    let (r, c) = s.hess_orig[k];
                    Err(EvalFail::Invalid(format!(
                        "Hessian entry {k} (row {r}, column {c}) is {}",
                        hb[k]
                    )))
                }
                None => Ok(()),
            }
        });
        self.hess_buf = buf;
        r?;
        if self.hess_direct {
            return Ok(());
        }
        for (k, &s) in self.hess_src.iter().enumerate() {
            out[k] = self.hess_buf[s];
        }
        Ok(())
    }
}

impl<P: NlpProblem + ?Sized> Prepared<'_, P> {
    /// The structure of the user's Jacobian (fixed columns included).
    pub fn user_jacobian_structure(&self) -> &[(usize, usize)] {
        &self.jac_orig
    }

    /// The user's Jacobian values at the last evaluation, in the order of
    /// [`Self::user_jacobian_structure`]; `None` when they go to the algorithm as they are
    /// (no variable fixed, no scaling) and are not kept.
    pub fn last_jacobian(&self) -> Option<&[f64]> {
        (!self.jac_direct).then_some(&self.jac_buf[..])
    }

    /// Direct access to the user's problem (derivative test).
    pub fn user(&mut self) -> &mut P {
        self.problem
    }
}

/// Bounds must be numbers, ordered, and leave a finite value (`what` names the kind of row).
fn check_bounds(what: &str, lower: &[f64], upper: &[f64]) -> Result<(), String> {
    for (i, (&lo, &hi)) in lower.iter().zip(upper).enumerate() {
        if lo.is_nan() || hi.is_nan() {
            return Err(format!("bound of {what} {i} is NaN"));
        }
        if lo > hi {
            return Err(format!(
                "{what} {i}: lower bound {lo} above upper bound {hi}"
            ));
        }
        if lo == f64::INFINITY || hi == f64::NEG_INFINITY {
            return Err(format!(
                "{what} {i}: bounds [{lo}, {hi}] leave no finite value"
            ));
        }
    }
    Ok(())
}
