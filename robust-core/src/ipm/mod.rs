//! The primal-dual interior-point solver with a filter line search (Wächter & Biegler 2006).
//!
//! In: any [`NlpProblem`] and [`Settings`]. Out: a [`Solution`] with a [`Status`] for every
//! finished solve, or a [`SolveError`] when the problem or the settings are invalid before the
//! first iteration. Progress goes to an [`Observer`]; [`solve`] is silent, [`LogWriter`] prints
//! IPOPT's log.
//!
//! The pieces: `problem` (the user's problem in internal form: slacks, fixed variables,
//! relaxed bounds, scaling, guarded callbacks), `core` (the iterations), `filter`,
//! `restoration`, `lbfgs`, `deriv_check`; the KKT matrix lives in [`crate::kkt`] and the
//! factorisation in [`crate::linsolve`].

mod core;
mod deriv_check;
mod filter;
mod lbfgs;
pub mod log;
mod problem;
mod restoration;
mod settings;
mod solution;
mod status;

pub use log::{LogWriter, Observer, Silent};
pub use settings::{
    AdaptiveMuGlobalization, DerivativeTest, HessianApproximation, MuOracle, MuStrategy,
    OptionError, Settings, SettingsError, WarmStart,
};
pub use solution::{
    DerivativeMismatch, DerivativeReport, IterationRecord, Solution, SolveStats, StepTag,
};
pub use status::{SolveError, Status};

use std::time::Instant;

use self::core::{Shared, Start, Unscale, run};
use self::problem::{EvalFail, Inner, Prepared};
use crate::nlp::NlpProblem;

/// Solves `problem` silently.
pub fn solve<P: NlpProblem + ?Sized>(
    problem: &mut P,
    settings: &Settings,
) -> Result<Solution, SolveError> {
    solve_with(problem, settings, &mut Silent)
}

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

fn empty_solution(status: Status, n: usize, m: usize, message: String) -> Solution {
    Solution {
        status,
        x: vec![0.0; n],
        objective: f64::NAN,
        constraints: vec![0.0; m],
        lambda: vec![0.0; m],
        z_lower: vec![0.0; n],
        z_upper: vec![0.0; n],
        iterations: 0,
        records: Vec::new(),
        dual_infeasibility: f64::NAN,
        constraint_violation: f64::NAN,
        complementarity: f64::NAN,
        nlp_error: f64::NAN,
        stats: SolveStats::default(),
        derivative_report: None,
        message,
    }
}

fn fail_status(e: &EvalFail) -> Status {
    match e {
        EvalFail::Invalid(_) => Status::InvalidNumberDetected,
        EvalFail::Panic(_) => Status::UnrecoverableException,
    }
}

/// Solves `problem`, reporting each iteration and the log lines to `observer`.
///
/// The solve runs on a thread of rayon's pool (the calling thread waits), so that the problem's
/// parallel stage loops and the KKT solves split their work from a worker's own queue: from
/// outside the pool every split is injected through rayon's shared queue, which allocates now
/// and then and wakes a thread each time.
pub fn solve_with<P: NlpProblem + ?Sized>(
    problem: &mut P,
    settings: &Settings,
    observer: &mut dyn Observer,
) -> Result<Solution, SolveError> {
    // The pool's threads allocate their thread-local state with their first job; started
    // lazily by a solve, they would do it during its first iterations. Once per process, every
    // thread of the pool runs a job first.
    static POOL_STARTED: std::sync::Once = std::sync::Once::new();
    POOL_STARTED.call_once(|| {
        rayon::broadcast(|_| ());
    });
    rayon::scope(|_| solve_on_pool(problem, settings, observer))
}

fn solve_on_pool<P: NlpProblem + ?Sized>(
    problem: &mut P,
    settings: &Settings,
    observer: &mut dyn Observer,
) -> Result<Solution, SolveError> {
    let started = Instant::now();
    settings.validate()?;
    let mut prep = Prepared::new(problem, settings)?;
    let (n, m) = (prep.n_orig, prep.m);
    let st = settings;
    observer.message("This is the robust-core interior-point solver (the IPOPT algorithm of Wachter & Biegler 2006).");
    observer.message(&format!(
        "Number of variables...............: {n:>8} ({} fixed)",
        n - prep.nx()
    ));
    observer.message(&format!(
        "Number of constraints.............: {m:>8} ({} equality, {} inequality)",
        prep.num_equalities(),
        prep.ineq.len()
    ));
    observer.message(&format!(
        "Number of nonzeros in the Jacobian: {:>8}",
        prep.user_jacobian_structure().len()
    ));
    observer.message(&format!(
        "Number of nonzeros in the Hessian.: {:>8}{}\n",
        prep.hess_structure().len(),
        if prep.exact_hessian() {
            ""
        } else {
            " (limited-memory quasi-Newton)"
        }
    ));

    let mut derivative_report = None;
    if st.derivative_test != DerivativeTest::None {
        let mut lines = Vec::new();
        let x = prep.x0.clone();
        match deriv_check::check(prep.user(), &x, st, &mut lines) {
            Ok(rep) => derivative_report = Some(rep),
            Err(e) => lines.push(format!("Derivative checker stopped: {e}")),
        }
        for l in &lines {
            observer.message(l);
        }
    }

    let finish = |mut sol: Solution, observer: &mut dyn Observer| {
        sol.stats.total_seconds = started.elapsed().as_secs_f64();
        observer.message(&format!("\nEXIT: {}", sol.status));
        sol
    };

    if prep.num_equalities() > prep.nx() {
        let mut sol = empty_solution(
            Status::NotEnoughDegreesOfFreedom,
            n,
            m,
            format!(
                "{} equality constraints but only {} free variables",
                prep.num_equalities(),
                prep.nx()
            ),
        );
        sol.x = prep.full_x(&vec![0.0; prep.nx()]);
        sol.derivative_report = derivative_report;
        return Ok(finish(sol, observer));
    }

    if let Err(e) = prep.set_scaling(st) {
        let mut sol = empty_solution(
            fail_status(&e),
            n,
            m,
            format!("at the starting point: {}", e.message()),
        );
        sol.x = prep.x0.clone();
        sol.stats = prep.stats.clone();
        sol.derivative_report = derivative_report;
        return Ok(finish(sol, observer));
    }
    let w0 = match prep.initial_w() {
        Ok(w) => w,
        Err(e) => {
            let mut sol = empty_solution(
                fail_status(&e),
                n,
                m,
                format!("at the starting point: {}", e.message()),
            );
            sol.x = prep.x0.clone();
            sol.stats = prep.stats.clone();
            sol.derivative_report = derivative_report;
            return Ok(finish(sol, observer));
        }
    };
    let nx = prep.nx();
    let nw = prep.n();
    let mut w = w0;
    let (lo, hi) = (prep.lower().to_vec(), prep.upper().to_vec());
    let sf = prep.obj_scale;
    let mut lam = vec![0.0; m];
    let mut zl = vec![0.0; nw];
    let mut zu = vec![0.0; nw];
    let warm = st.warm_start.as_ref();
    let push: Vec<(f64, f64)> = (0..nw)
        .map(|i| match (warm, i < nx) {
            (Some(_), _) => (st.warm_start_bound_push, st.warm_start_bound_frac),
            (None, true) => (st.bound_push, st.bound_frac),
            (None, false) => (st.slack_bound_push, st.slack_bound_frac),
        })
        .collect();
    push_into_bounds(&mut w, &lo, &hi, &push);
    match warm {
        Some(ws) => {
            let floor = st.warm_start_mult_bound_push;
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
        }
        None => {
            for i in 0..nw {
                zl[i] = if lo[i].is_finite() {
                    st.bound_mult_init_val
                } else {
                    0.0
                };
                zu[i] = if hi[i].is_finite() {
                    st.bound_mult_init_val
                } else {
                    0.0
                };
            }
        }
    }
    let mut var_scale = vec![1.0; nw];
    for (k, &r) in prep.ineq.iter().enumerate() {
        var_scale[nx + k] = prep.con_scale[r];
    }
    let unscale = Unscale {
        obj: sf,
        con: prep.con_scale.clone(),
        var: var_scale,
    };
    let start = Start {
        w,
        lam,
        zl,
        zu,
        mu: st.mu_init,
        ls_lambda: warm.is_none(),
        restoration: false,
        kkt: None,
    };
    let mut shared = Shared {
        iter: 0,
        records: Vec::new(),
        start: started,
        observer,
        la_seconds: 0.0,
        factorizations: 0,
        linear_solves: 0,
        linear_solver: st.linear_solver,
    };
    let out = run(&mut prep, st, &mut shared, start, Some(unscale));
    let Shared {
        iter,
        records,
        observer,
        la_seconds,
        factorizations,
        linear_solves,
        linear_solver,
        ..
    } = shared;

    // Back to the user's problem.
    let status = match out.end {
        core::End::Status(s) => s,
        // Only restoration runs end this way.
        core::End::RestoReturned | core::End::RestoConverged => Status::RestorationFailed,
    };
    // IPOPT's honor_original_bounds: the relaxed bounds must not show in the answer.
    let mut x = prep.full_x(&out.w);
    for i in 0..n {
        x[i] = x[i].max(prep.x_l[i]).min(prep.x_u[i]);
    }
    let mut constraints = vec![0.0; m];
    let mut lambda = vec![0.0; m];
    for i in 0..m {
        let sc = prep.con_scale[i];
        constraints[i] = match prep.slack_of_row[i] {
            Some(k) => (out.g[i] + out.w[nx + k]) / sc,
            None => out.g[i] / sc + prep.c_l[i],
        };
        lambda[i] = out.lam[i] * sc / sf;
    }
    let mut z_lower = vec![0.0; n];
    let mut z_upper = vec![0.0; n];
    for (k, &i) in prep.free.iter().enumerate() {
        z_lower[i] = out.zl[k] / sf;
        z_upper[i] = out.zu[k] / sf;
    }
    // Fixed variables: the multiplier that closes their stationarity row.
    if nx < n {
        let mut r = prep.last_grad_full.clone();
        // Kept: with a variable fixed the internal Jacobian is not the user's.
        if let Some(jv) = prep.last_jacobian() {
            for (k, &(row, col)) in prep.user_jacobian_structure().iter().enumerate() {
                r[col] += jv[k] * lambda[row];
            }
        }
        for i in 0..n {
            if prep.pos[i].is_none() {
                z_lower[i] = r[i].max(0.0);
                z_upper[i] = (-r[i]).max(0.0);
            }
        }
    }
    let mut viol = 0.0_f64;
    for i in 0..n {
        viol = viol.max(prep.x_l[i] - x[i]).max(x[i] - prep.x_u[i]);
    }
    for i in 0..m {
        viol = viol
            .max(prep.c_l[i] - constraints[i])
            .max(constraints[i] - prep.c_u[i]);
    }
    let mut dual = 0.0_f64;
    let mut compl = 0.0_f64;
    for j in 0..nw {
        let scale = if j < nx {
            1.0
        } else {
            prep.con_scale[prep.ineq[j - nx]]
        };
        dual = dual.max((out.grad_lag[j] * scale).abs() / sf);
        if lo[j].is_finite() {
            compl = compl.max((out.w[j] - lo[j]) * out.zl[j] / sf);
        }
        if hi[j].is_finite() {
            compl = compl.max((hi[j] - out.w[j]) * out.zu[j] / sf);
        }
    }
    let mut stats = prep.stats.clone();
    stats.factorizations = factorizations;
    stats.linear_solves = linear_solves;
    stats.linear_solver = linear_solver;
    stats.linear_algebra_seconds = la_seconds;
    let objective = out.f / sf;
    let sol = Solution {
        status,
        x,
        objective,
        constraints,
        lambda,
        z_lower,
        z_upper,
        iterations: iter,
        records,
        dual_infeasibility: dual,
        constraint_violation: viol.max(0.0),
        complementarity: compl,
        nlp_error: out.nlp_error,
        stats,
        derivative_report,
        message: out.message,
    };
    summary(&sol, out.f, out.nlp_error, sf, observer);
    Ok(finish(sol, observer))
}

/// IPOPT's closing summary.
fn summary(sol: &Solution, f_scaled: f64, nlp_error: f64, sf: f64, observer: &mut dyn Observer) {
    use log::sci;
    let pair = |name: &str, scaled: f64, unscaled: f64| {
        format!(
            "{name}   {:>24}    {:>24}",
            sci(scaled, 16),
            sci(unscaled, 16)
        )
    };
    observer.message(&format!("\nNumber of Iterations....: {}\n", sol.iterations));
    observer.message("                                   (scaled)                 (unscaled)");
    observer.message(&pair("Objective...............:", f_scaled, sol.objective));
    observer.message(&pair(
        "Dual infeasibility......:",
        sol.dual_infeasibility * sf,
        sol.dual_infeasibility,
    ));
    observer.message(&pair(
        "Constraint violation....:",
        sol.constraint_violation,
        sol.constraint_violation,
    ));
    observer.message(&pair(
        "Complementarity.........:",
        sol.complementarity * sf,
        sol.complementarity,
    ));
    observer.message(&pair(
        "Overall NLP error.......:",
        nlp_error,
        nlp_error.max(sol.constraint_violation),
    ));
    let s = &sol.stats;
    observer.message("");
    let counts = [
        ("objective function evaluations", s.objective_evals),
        ("objective gradient evaluations", s.gradient_evals),
        ("constraint evaluations", s.constraint_evals),
        ("constraint Jacobian evaluations", s.jacobian_evals),
        ("Lagrangian Hessian evaluations", s.hessian_evals),
        ("KKT factorizations", s.factorizations),
    ];
    for (what, n) in counts {
        observer.message(&format!("{:<53}= {n}", format!("Number of {what}")));
    }
    for (what, t) in [
        ("function evaluations", s.function_seconds),
        ("linear algebra", s.linear_algebra_seconds),
    ] {
        observer.message(&format!("{:<53}= {t:.3}", format!("Seconds in {what}")));
    }
    if !sol.message.is_empty() {
        observer.message(&format!("Message: {}", sol.message));
    }
}

#[cfg(test)]
mod tests;
