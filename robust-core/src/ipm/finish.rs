//! The end of a solve: the final iterate back in the user's problem, and IPOPT's summary.
//!
//! In: the prepared problem and the main run's [`Outcome`] with the run's counters. Out: the
//! [`Solution`] in the user's variables, constraints and multipliers (fixed variables
//! restored, the relaxed bounds honoured, the scaling undone) with its unscaled measures, and
//! the closing lines of the log.

use super::log::{Observer, sci};
use super::problem::{Inner, Prepared, is_fixed};
use super::run::{End, Outcome, Shared};
use super::solution::{DerivativeReport, Solution};
use super::status::Status;
use crate::nlp::NlpProblem;

/// The user's unscaled dual infeasibility, constraint violation and complementarity at the
/// final point `x` (with its `constraints`) of the internal outcome `out`.
fn user_measures<P: NlpProblem + ?Sized>(
    prep: &Prepared<'_, P>,
    out: &Outcome,
    x: &[f64],
    constraints: &[f64],
) -> (f64, f64, f64) {
    let (n, m, nx, nw) = (prep.n_orig, prep.m, prep.nx(), prep.n());
    let (lo, hi) = (prep.lower(), prep.upper());
    let sf = prep.obj_scale;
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
    (dual, viol.max(0.0), compl)
}

/// The solution of the user's problem from the main run's outcome `out`; `sh` holds the
/// run's counters.
pub(super) fn user_solution<P: NlpProblem + ?Sized>(
    prep: &Prepared<'_, P>,
    out: Outcome,
    sh: &mut Shared<'_>,
    derivative_report: Option<DerivativeReport>,
) -> (Solution, f64) {
    let (n, m, nx) = (prep.n_orig, prep.m, prep.nx());
    let sf = prep.obj_scale;
    // Back to the user's problem.
    let status = match out.end {
        End::Status(s) => s,
        // Only restoration runs end this way.
        End::RestoReturned | End::RestoConverged => Status::RestorationFailed,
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
            if is_fixed(prep.x_l[i], prep.x_u[i]) {
                z_lower[i] = r[i].max(0.0);
                z_upper[i] = (-r[i]).max(0.0);
            }
        }
    }
    let (dual, viol, compl) = user_measures(prep, &out, &x, &constraints);
    let mut stats = prep.stats.clone();
    stats.factorizations = sh.factorizations;
    stats.linear_solves = sh.linear_solves;
    stats.linear_solver = sh.linear_solver;
    stats.linear_algebra_seconds = sh.la_seconds;
    let objective = out.f / sf;
    let sol = Solution {
        status,
        x,
        objective,
        constraints,
        lambda,
        z_lower,
        z_upper,
        iterations: sh.iter,
        records: std::mem::take(&mut sh.records),
        dual_infeasibility: dual,
        constraint_violation: viol,
        complementarity: compl,
        nlp_error: out.nlp_error,
        stats,
        derivative_report,
        message: out.message,
    };
    (sol, out.f)
}

/// IPOPT's closing summary.
pub(super) fn summary(
    sol: &Solution,
    f_scaled: f64,
    nlp_error: f64,
    sf: f64,
    observer: &mut dyn Observer,
) {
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
