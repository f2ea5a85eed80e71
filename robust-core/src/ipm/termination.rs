//! The termination tests of a run, in IPOPT's order.
//!
//! In: the optimality measures at the iterate ([`Measures`]), the iterate and the run's
//! counters. Out: nothing while the run goes on, or the [`Stop`] that ends it: converged
//! (IPOPT's scaled overall error within `tol` and the unscaled dual infeasibility,
//! constraint violation and complementarity within `dual_inf_tol`, `constr_viol_tol`,
//! `compl_inf_tol`), acceptable for `acceptable_iter` iterations in a row, diverging, or out of
//! iterations or time.

use super::iterate::{Measures, Solver};
use super::run::{End, Shared, Stop};
use super::settings::Settings;
use super::status::Status;
use crate::linalg::vector::norm_inf;

/// What the termination tests remember between iterations.
#[derive(Debug, Clone)]
pub(super) struct Termination {
    /// Consecutive iterations that were acceptable.
    acceptable_count: usize,
    /// The objective at the last test (NaN before the first).
    last_f: f64,
}

impl Termination {
    /// Nothing seen yet.
    pub fn new() -> Self {
        Self {
            acceptable_count: 0,
            last_f: f64::NAN,
        }
    }

    /// Stops the run when the iterate with these `measures` is optimal (restoration:
    /// converged), acceptable long enough, diverging, or the iterations or the time are used.
    pub fn check(
        &mut self,
        s: &Solver<'_, '_>,
        sh: &Shared<'_>,
        measures: &Measures,
    ) -> Result<(), Stop> {
        let st = s.st;
        if converged(st, measures) {
            let end = if s.restoration {
                End::RestoConverged
            } else {
                End::Status(Status::Optimal)
            };
            return Err(Stop::end(end));
        }
        if !s.restoration {
            if self.acceptable(st, measures, s.f) {
                self.acceptable_count += 1;
                if self.acceptable_count >= st.acceptable_iter {
                    return Err(Stop::new(Status::SolvedToAcceptableLevel));
                }
            } else {
                self.acceptable_count = 0;
            }
        }
        self.last_f = s.f;
        if norm_inf(&s.w) > st.diverging_iterates_tol {
            return Err(Stop::new(Status::DivergingIterates));
        }
        if sh.iter >= st.max_iter {
            return Err(Stop::new(Status::MaximumIterationsExceeded));
        }
        if sh.start.elapsed().as_secs_f64() > st.max_wall_time {
            return Err(Stop::new(Status::MaximumWallTimeExceeded));
        }
        Ok(())
    }

    /// IPOPT's acceptable level: every error within its `acceptable_*` tolerance and the
    /// objective's relative change since the last test within `acceptable_obj_change_tol`.
    fn acceptable(&self, st: &Settings, measures: &Measures, f: f64) -> bool {
        let obj_change = if self.last_f.is_finite() {
            (f - self.last_f).abs() / f.abs().max(1.0)
        } else {
            0.0
        };
        let e0 = measures.errors(0.0).overall;
        let u = measures.unscaled;
        e0 <= st.acceptable_tol
            && u.dual <= st.acceptable_dual_inf_tol
            && u.primal <= st.acceptable_constr_viol_tol
            && u.compl <= st.acceptable_compl_inf_tol
            && obj_change <= st.acceptable_obj_change_tol
    }
}

/// IPOPT's convergence test: the scaled overall error within `tol`, and the unscaled dual
/// infeasibility, constraint violation and complementarity within their tolerances.
fn converged(st: &Settings, measures: &Measures) -> bool {
    let e0 = measures.errors(0.0).overall;
    let u = measures.unscaled;
    e0 <= st.tol
        && u.dual <= st.dual_inf_tol
        && u.primal <= st.constr_viol_tol
        && u.compl <= st.compl_inf_tol
}
