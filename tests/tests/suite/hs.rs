//! The solver against the Hock-Schittkowski oracles of `shared/hs/tier1.tsv`.
//!
//! In: each problem of [`robust_tests::hs`] from its published starting point, solved with
//! `Settings::default()`. Out: one test per problem (`hs006`, `hs071`, ...), which passes when
//! the status is optimal, `|f - f*| <= 1e-6 max(1, |f*|)` and the constraint violation is at
//! most `1e-6`. A failure prints the solver's IPOPT-style log.

use robust_core::ipm::{self, LogWriter, Settings, Status};
use robust_tests::hs::{constraint_violation, dense_jacobian, find, problems};

fn check(number: u32) {
    let case = find(number).unwrap_or_else(|| panic!("hs{number} is not in the registry"));
    let mut problem = case.problem();
    let verdict = match ipm::solve(&mut *problem, &Settings::default()) {
        Err(e) => Err(format!("the solve did not start: {e}")),
        Ok(solution) => {
            let f = problem.objective(&solution.x);
            let violation = constraint_violation(&mut *problem, &solution.x);
            match (f, violation) {
                (Ok(f), Ok(violation)) => {
                    let mut faults = Vec::new();
                    if solution.status != Status::Optimal {
                        faults.push(format!("status {:?}", solution.status));
                    }
                    if (f - case.f_star).abs() > case.objective_tolerance() {
                        faults.push(format!("f = {f:.10} but f* = {}", case.f_star));
                    }
                    if violation > 1e-6 {
                        faults.push(format!("constraint violation {violation:e}"));
                    }
                    if faults.is_empty() {
                        Ok(())
                    } else {
                        Err(format!(
                            "{} after {} iterations at x = {:?}",
                            faults.join(", "),
                            solution.iterations,
                            solution.x
                        ))
                    }
                }
                (f, v) => Err(format!("the final point does not evaluate: {f:?} {v:?}")),
            }
        }
    };
    if let Err(fault) = verdict {
        let mut log = LogWriter::new(Vec::new());
        let mut again = case.problem();
        let _ = ipm::solve_with(&mut *again, &Settings::default(), &mut log);
        let log = String::from_utf8_lossy(&log.into_inner()).into_owned();
        panic!("{}: {fault}\n{log}", case.name());
    }
}

macro_rules! hs_tests {
    ($($name:ident = $number:literal),* $(,)?) => {
        $(
            #[test]
            fn $name() {
                check($number);
            }
        )*

        /// The numbers that have a test above.
        const TESTED: &[u32] = &[$($number),*];
    };
}

hs_tests!(
    hs006 = 6,
    hs007 = 7,
    hs008 = 8,
    hs010 = 10,
    hs011 = 11,
    hs012 = 12,
    hs019 = 19,
    hs020 = 20,
    hs023 = 23,
    hs026 = 26,
    hs027 = 27,
    hs029 = 29,
    hs032 = 32,
    hs039 = 39,
    hs040 = 40,
    hs043 = 43,
    hs046 = 46,
    hs047 = 47,
    hs056 = 56,
    hs060 = 60,
    hs061 = 61,
    hs063 = 63,
    hs065 = 65,
    hs066 = 66,
    hs071 = 71,
    hs077 = 77,
    hs078 = 78,
    hs079 = 79,
    hs080 = 80,
    hs100 = 100,
);

#[test]
fn every_registered_problem_has_a_test() {
    let registered: Vec<u32> = problems().iter().map(|c| c.number).collect();
    assert_eq!(registered, TESTED);
}

/// The multipliers a solve returns close the first-order conditions of the original problem,
/// in IPOPT's sign convention `grad f + J^T lambda - z_L + z_U = 0`, with `z >= 0`, the sign of
/// each inequality multiplier fixed by the side that is active, and complementarity within the
/// solver's own termination threshold `compl_inf_tol` (the bounds are relaxed by
/// `bound_relax_factor`, so a multiplier of 1e3 may sit 1e-8 outside its bound).
#[test]
fn returned_multipliers_satisfy_the_first_order_conditions() {
    let compl_tol = Settings::default().compl_inf_tol;
    let mut faults = Vec::new();
    for case in problems() {
        let mut p = case.problem();
        let (n, m) = (case.n, case.m_eq + case.m_ineq);
        let Ok(s) = ipm::solve(&mut *p, &Settings::default()) else {
            faults.push(format!("{}: the solve did not start", case.name()));
            continue;
        };
        let mut grad = vec![0.0; n];
        p.gradient(&s.x, &mut grad).unwrap();
        let jac = dense_jacobian(&mut *p, &s.x).unwrap();
        let mut c = vec![0.0; m];
        p.constraints(&s.x, &mut c).unwrap();
        let (mut cl, mut cu) = (vec![0.0; m], vec![0.0; m]);
        p.constraint_bounds(&mut cl, &mut cu);
        let (mut xl, mut xu) = (vec![0.0; n], vec![0.0; n]);
        p.variable_bounds(&mut xl, &mut xu);

        let scale = grad.iter().fold(1.0_f64, |a, g| a.max(g.abs()));
        for k in 0..n {
            let r = grad[k] + (0..m).map(|i| jac[i][k] * s.lambda[i]).sum::<f64>() - s.z_lower[k]
                + s.z_upper[k];
            if r.abs() > 1e-6 * scale {
                faults.push(format!("{}: stationarity row {k} is {r:e}", case.name()));
            }
            for (z, gap, side) in [
                (s.z_lower[k], s.x[k] - xl[k], "lower"),
                (s.z_upper[k], xu[k] - s.x[k], "upper"),
            ] {
                if z < -1e-12 || (gap.is_finite() && (z * gap).abs() > compl_tol) {
                    faults.push(format!(
                        "{}: {side} bound multiplier {k} = {z:e}",
                        case.name()
                    ));
                }
            }
        }
        for i in 0..m {
            if cl[i] == cu[i] {
                continue;
            }
            // c >= c_L pulls lambda negative; complementarity with the distance to the bound.
            let gap = c[i] - cl[i];
            if s.lambda[i] > 1e-8 || (s.lambda[i] * gap).abs() > compl_tol {
                faults.push(format!(
                    "{}: inequality {i} has lambda {:e} at distance {gap:e}",
                    case.name(),
                    s.lambda[i]
                ));
            }
        }
    }
    assert!(faults.is_empty(), "{}", faults.join("\n"));
}
