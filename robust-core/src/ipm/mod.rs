//! The primal-dual interior-point solver with a filter line search (Wächter & Biegler 2006).
//!
//! In: any [`NlpProblem`] and [`Settings`]. Out: a [`Solution`] with a [`Status`] for every
//! finished solve, or a [`SolveError`] when the problem or the settings are invalid before the
//! first iteration. Progress goes to an [`Observer`]; [`solve`] is silent, [`LogWriter`] prints
//! IPOPT's log.
//!
//! The pieces follow IPOPT's strategies: `problem` (the user's problem in internal form:
//! slacks, fixed variables, relaxed bounds, scaling, guarded callbacks), `start` (initial
//! point and multipliers), `iterate` (the state and its optimality measures), `direction`
//! (the Newton step with inertia correction), `barrier` (the update of `mu`), `line_search`
//! with `filter` and `watchdog`, `termination`, `restoration`, and `run`, the loop that
//! strings them together; `finish` turns the final iterate back into the user's problem.
//! `lbfgs` and `deriv_check` are the quasi-Newton Hessian and the derivative test. The KKT
//! system is [`kkt`]; its factorisations are in [`crate::linalg`].

mod barrier;
mod deriv_check;
mod direction;
mod filter;
mod finish;
mod iterate;
pub mod kkt;
mod lbfgs;
mod line_search;
pub mod log;
mod problem;
mod restoration;
mod run;
mod settings;
mod solution;
mod start;
mod status;
mod termination;
mod watchdog;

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

use self::problem::{EvalFail, Inner, Prepared};
use self::run::{Shared, run};
use crate::nlp::NlpProblem;

/// Solves `problem` silently.
pub fn solve<P: NlpProblem + ?Sized>(
    problem: &mut P,
    settings: &Settings,
) -> Result<Solution, SolveError> {
    solve_with(problem, settings, &mut Silent)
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
    // thread of the pool runs a job first. Not from a thread of a pool (solves running side by
    // side, as a sweep's): there the broadcast would wait for threads that wait for the `Once`.
    static POOL_STARTED: std::sync::Once = std::sync::Once::new();
    if rayon::current_thread_index().is_none() {
        POOL_STARTED.call_once(|| {
            rayon::broadcast(|_| ());
        });
    }
    rayon::scope(|_| solve_on_pool(problem, settings, observer))
}

fn solve_on_pool<P: NlpProblem + ?Sized>(
    problem: &mut P,
    settings: &Settings,
    observer: &mut dyn Observer,
) -> Result<Solution, SolveError> {
    let started = Instant::now();
    settings.validate()?;
    let st = settings;
    let mut prep = Prepared::new(problem, settings)?;
    header(&prep, observer);
    let derivative_report = derivative_test(&mut prep, st, observer);
    let finish = |mut sol: Solution, observer: &mut dyn Observer| {
        sol.stats.total_seconds = started.elapsed().as_secs_f64();
        observer.message(&format!("\nEXIT: {}", sol.status));
        sol
    };
    let w0 = match before_start(&mut prep, st) {
        Ok(w0) => w0,
        Err(mut sol) => {
            sol.derivative_report = derivative_report;
            return Ok(finish(*sol, observer));
        }
    };
    let (start, unscale) = start::main_start(&prep, st, w0);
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
    let nlp_error = out.nlp_error;
    let (sol, f_scaled) = finish::user_solution(&prep, out, &mut shared, derivative_report);
    let observer = shared.observer;
    finish::summary(&sol, f_scaled, nlp_error, prep.obj_scale, observer);
    Ok(finish(sol, observer))
}

/// IPOPT's header: the problem's dimensions.
fn header<P: NlpProblem + ?Sized>(prep: &Prepared<'_, P>, observer: &mut dyn Observer) {
    let (n, m) = (prep.n_orig, prep.m);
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
}

/// The derivative test at the starting point, if the settings ask for one.
fn derivative_test<P: NlpProblem + ?Sized>(
    prep: &mut Prepared<'_, P>,
    st: &Settings,
    observer: &mut dyn Observer,
) -> Option<DerivativeReport> {
    if st.derivative_test == DerivativeTest::None {
        return None;
    }
    let mut derivative_report = None;
    let mut lines = Vec::new();
    let x = prep.x0.clone();
    match deriv_check::check(prep.user(), &x, st, &mut lines) {
        Ok(rep) => derivative_report = Some(rep),
        Err(e) => lines.push(format!("Derivative checker stopped: {e}")),
    }
    for l in &lines {
        observer.message(l);
    }
    derivative_report
}

/// The checks before the first iteration (degrees of freedom, scaling, the initial point):
/// the initial internal variables, or the solution a failed check ends with.
fn before_start<P: NlpProblem + ?Sized>(
    prep: &mut Prepared<'_, P>,
    st: &Settings,
) -> Result<Vec<f64>, Box<Solution>> {
    let (n, m) = (prep.n_orig, prep.m);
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
        return Err(Box::new(sol));
    }
    let failed = |prep: &Prepared<'_, P>, e: EvalFail| {
        let message = format!("at the starting point: {}", e.message());
        let mut sol = empty_solution(e.status(), n, m, message);
        sol.x = prep.x0.clone();
        sol.stats = prep.stats.clone();
        Box::new(sol)
    };
    if let Err(e) = prep.set_scaling(st) {
        return Err(failed(prep, e));
    }
    match prep.initial_w() {
        Ok(w) => Ok(w),
        Err(e) => Err(failed(prep, e)),
    }
}

#[cfg(test)]
mod tests;
