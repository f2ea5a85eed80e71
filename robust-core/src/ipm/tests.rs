//! Small NLPs with known solutions, bad input, the log.

use super::*;
use crate::nlp::EvalError;

/// `(x, obj_factor, lambda, dense Hessian)`.
type HessFn = fn(&[f64], f64, &[f64], &mut [f64]);

/// A problem from closures over dense data; Hessian entries all of the lower triangle.
struct Dense {
    n: usize,
    m: usize,
    xl: Vec<f64>,
    xu: Vec<f64>,
    cl: Vec<f64>,
    cu: Vec<f64>,
    x0: Vec<f64>,
    f: fn(&[f64]) -> f64,
    grad: fn(&[f64], &mut [f64]),
    c: fn(&[f64], &mut [f64]),
    /// Dense Jacobian, row-major.
    jac: fn(&[f64], &mut [f64]),
    /// Dense Hessian of obj_factor f + sum lambda c, row-major.
    hess: Option<HessFn>,
}

impl NlpProblem for Dense {
    fn num_variables(&self) -> usize {
        self.n
    }
    fn num_constraints(&self) -> usize {
        self.m
    }
    fn variable_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        lower.copy_from_slice(&self.xl);
        upper.copy_from_slice(&self.xu);
    }
    fn constraint_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        lower.copy_from_slice(&self.cl);
        upper.copy_from_slice(&self.cu);
    }
    fn initial_point(&self, x: &mut [f64]) {
        x.copy_from_slice(&self.x0);
    }
    fn jacobian_structure(&self) -> Vec<(usize, usize)> {
        (0..self.m)
            .flat_map(|i| (0..self.n).map(move |j| (i, j)))
            .collect()
    }
    fn hessian_structure(&self) -> Vec<(usize, usize)> {
        if self.hess.is_none() {
            return Vec::new();
        }
        (0..self.n)
            .flat_map(|i| (0..=i).map(move |j| (i, j)))
            .collect()
    }
    fn objective(&mut self, x: &[f64]) -> Result<f64, EvalError> {
        Ok((self.f)(x))
    }
    fn gradient(&mut self, x: &[f64], grad: &mut [f64]) -> Result<(), EvalError> {
        (self.grad)(x, grad);
        Ok(())
    }
    fn constraints(&mut self, x: &[f64], c: &mut [f64]) -> Result<(), EvalError> {
        (self.c)(x, c);
        Ok(())
    }
    fn jacobian_values(&mut self, x: &[f64], values: &mut [f64]) -> Result<(), EvalError> {
        (self.jac)(x, values);
        Ok(())
    }
    fn hessian_values(
        &mut self,
        x: &[f64],
        obj_factor: f64,
        lambda: &[f64],
        values: &mut [f64],
    ) -> Result<(), EvalError> {
        let n = self.n;
        let mut h = vec![0.0; n * n];
        if let Some(hf) = self.hess {
            hf(x, obj_factor, lambda, &mut h);
        }
        let mut k = 0;
        for i in 0..n {
            for j in 0..=i {
                values[k] = h[i * n + j];
                k += 1;
            }
        }
        Ok(())
    }
    fn has_exact_hessian(&self) -> bool {
        self.hess.is_some()
    }
}

const INF: f64 = f64::INFINITY;

fn hs071() -> Dense {
    Dense {
        n: 4,
        m: 2,
        xl: vec![1.0; 4],
        xu: vec![5.0; 4],
        cl: vec![25.0, 40.0],
        cu: vec![INF, 40.0],
        x0: vec![1.0, 5.0, 5.0, 1.0],
        f: |x| x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2],
        grad: |x, g| {
            g[0] = x[3] * (2.0 * x[0] + x[1] + x[2]);
            g[1] = x[0] * x[3];
            g[2] = x[0] * x[3] + 1.0;
            g[3] = x[0] * (x[0] + x[1] + x[2]);
        },
        c: |x, c| {
            c[0] = x[0] * x[1] * x[2] * x[3];
            c[1] = x.iter().map(|v| v * v).sum();
        },
        jac: |x, j| {
            j[0] = x[1] * x[2] * x[3];
            j[1] = x[0] * x[2] * x[3];
            j[2] = x[0] * x[1] * x[3];
            j[3] = x[0] * x[1] * x[2];
            for k in 0..4 {
                j[4 + k] = 2.0 * x[k];
            }
        },
        hess: Some(|x, s, l, h| {
            let n = 4;
            let mut set = |i: usize, j: usize, v: f64| {
                h[i * n + j] += v;
                if i != j {
                    h[j * n + i] += v;
                }
            };
            set(0, 0, s * 2.0 * x[3]);
            set(1, 0, s * x[3]);
            set(2, 0, s * x[3]);
            set(3, 0, s * (2.0 * x[0] + x[1] + x[2]));
            set(3, 1, s * x[0]);
            set(3, 2, s * x[0]);
            set(1, 0, l[0] * x[2] * x[3]);
            set(2, 0, l[0] * x[1] * x[3]);
            set(3, 0, l[0] * x[1] * x[2]);
            set(2, 1, l[0] * x[0] * x[3]);
            set(3, 1, l[0] * x[0] * x[2]);
            set(3, 2, l[0] * x[0] * x[1]);
            for i in 0..4 {
                set(i, i, 2.0 * l[1]);
            }
        }),
    }
}

fn rosenbrock() -> Dense {
    Dense {
        n: 2,
        m: 0,
        xl: vec![-INF; 2],
        xu: vec![INF; 2],
        cl: vec![],
        cu: vec![],
        x0: vec![-1.2, 1.0],
        f: |x| 100.0 * (x[1] - x[0] * x[0]).powi(2) + (1.0 - x[0]).powi(2),
        grad: |x, g| {
            g[0] = -400.0 * x[0] * (x[1] - x[0] * x[0]) - 2.0 * (1.0 - x[0]);
            g[1] = 200.0 * (x[1] - x[0] * x[0]);
        },
        c: |_, _| {},
        jac: |_, _| {},
        hess: Some(|x, s, _, h| {
            h[0] = s * (1200.0 * x[0] * x[0] - 400.0 * x[1] + 2.0);
            h[1] = s * (-400.0 * x[0]);
            h[2] = h[1];
            h[3] = s * 200.0;
        }),
    }
}

fn log_of(p: &mut Dense, s: &Settings) -> (Solution, String) {
    let mut log = LogWriter::new(Vec::new());
    let sol = solve_with(p, s, &mut log).unwrap();
    (sol, String::from_utf8(log.into_inner()).unwrap())
}

#[test]
fn hs071_is_solved() {
    let (sol, log) = log_of(&mut hs071(), &Settings::default());
    println!("{log}");
    assert_eq!(sol.status, Status::Optimal, "{log}");
    assert!((sol.objective - 17.014017145179164).abs() < 1e-6);
    // Against the original bounds, which were relaxed by 1e-8 relative.
    assert!(sol.constraint_violation < 1e-6);
    assert!(sol.iterations <= 12, "{} iterations", sol.iterations);
    // IPOPT's multipliers at the solution.
    assert!((sol.lambda[0] + 0.5522937).abs() < 1e-5, "{:?}", sol.lambda);
    assert!((sol.lambda[1] - 0.1614686).abs() < 1e-5);
    assert!((sol.z_lower[0] - 1.08787).abs() < 1e-4, "{:?}", sol.z_lower);
    assert!(log.contains("EXIT: Optimal Solution Found."));
    assert!(log.contains(log::HEADER));
}

#[test]
fn rosenbrock_is_solved() {
    let (sol, log) = log_of(&mut rosenbrock(), &Settings::default());
    assert_eq!(sol.status, Status::Optimal, "{log}");
    assert!((sol.x[0] - 1.0).abs() < 1e-6 && (sol.x[1] - 1.0).abs() < 1e-6);
}

/// `min x0^2 + 2 x1^2` on the line `a (x0 + x1 - 1) = 0` with `a = 1`, or `a = 1000` when
/// `scaled`: above `nlp_scaling_max_gradient` (100) the row is scaled. No bounds, no slacks:
/// the internal Jacobian keeps the problem's entries, scaled in place.
fn scaled_line(scaled: bool) -> Solution {
    let mut p = Dense {
        n: 2,
        m: 1,
        xl: vec![-INF; 2],
        xu: vec![INF; 2],
        cl: vec![0.0],
        cu: vec![0.0],
        x0: vec![3.0, -1.0],
        f: |x| x[0] * x[0] + 2.0 * x[1] * x[1],
        grad: |x, g| {
            g[0] = 2.0 * x[0];
            g[1] = 4.0 * x[1];
        },
        c: |_, _| {},
        jac: |_, _| {},
        hess: Some(|_, s, _, h| {
            h[0] = 2.0 * s;
            h[3] = 4.0 * s;
        }),
    };
    // Function pointers take no captures: the two scales are two pairs of functions.
    if scaled {
        p.c = |x, c| c[0] = 1000.0 * (x[0] + x[1] - 1.0);
        p.jac = |_, j| j.fill(1000.0);
    } else {
        p.c = |x, c| c[0] = x[0] + x[1] - 1.0;
        p.jac = |_, j| j.fill(1.0);
    }
    log_of(&mut p, &Settings::default()).0
}

#[test]
fn a_scaled_equality_row_gives_the_same_solution_and_multiplier() {
    let (plain, scaled) = (scaled_line(false), scaled_line(true));
    for sol in [&plain, &scaled] {
        assert_eq!(sol.status, Status::Optimal);
        assert!((sol.x[0] - 2.0 / 3.0).abs() < 1e-8 && (sol.x[1] - 1.0 / 3.0).abs() < 1e-8);
    }
    // 2 x0 + lambda = 0 for the plain row; the scaled row's multiplier is a thousandth of it.
    assert!(
        (plain.lambda[0] + 4.0 / 3.0).abs() < 1e-8,
        "{:?}",
        plain.lambda
    );
    assert!(
        (scaled.lambda[0] * 1000.0 - plain.lambda[0]).abs() < 1e-8,
        "{:?}",
        scaled.lambda
    );
}

#[test]
fn rosenbrock_with_lbfgs() {
    let s = Settings {
        hessian_approximation: HessianApproximation::LimitedMemory,
        ..Settings::default()
    };
    let (sol, log) = log_of(&mut rosenbrock(), &s);
    assert_eq!(sol.status, Status::Optimal, "{log}");
    assert!(
        (sol.x[0] - 1.0).abs() < 1e-5 && (sol.x[1] - 1.0).abs() < 1e-5,
        "{:?}",
        sol.x
    );
    assert_eq!(sol.stats.hessian_evals, 0);
}

#[test]
fn hs071_with_lbfgs() {
    let s = Settings {
        hessian_approximation: HessianApproximation::LimitedMemory,
        ..Settings::default()
    };
    let (sol, log) = log_of(&mut hs071(), &s);
    assert_eq!(sol.status, Status::Optimal, "{log}");
    assert!((sol.objective - 17.014017145179164).abs() < 1e-6);
}

/// min x0^2 + 2 x1^2 + x2^2 - x0 x2 s.t. x0 + x1 + x2 = 3, x0 - x1 = 0: a convex QP whose
/// solution solves a linear KKT system.
fn eq_qp() -> Dense {
    Dense {
        n: 3,
        m: 2,
        xl: vec![-INF; 3],
        xu: vec![INF; 3],
        cl: vec![3.0, 0.0],
        cu: vec![3.0, 0.0],
        x0: vec![0.0; 3],
        f: |x| x[0] * x[0] + 2.0 * x[1] * x[1] + x[2] * x[2] - x[0] * x[2],
        grad: |x, g| {
            g[0] = 2.0 * x[0] - x[2];
            g[1] = 4.0 * x[1];
            g[2] = 2.0 * x[2] - x[0];
        },
        c: |x, c| {
            c[0] = x[0] + x[1] + x[2];
            c[1] = x[0] - x[1];
        },
        jac: |_, j| j.copy_from_slice(&[1.0, 1.0, 1.0, 1.0, -1.0, 0.0]),
        hess: Some(|_, s, _, h| {
            h.copy_from_slice(&[2.0 * s, 0.0, -s, 0.0, 4.0 * s, 0.0, -s, 0.0, 2.0 * s]);
        }),
    }
}

#[test]
fn equality_qp_matches_the_linear_solution() {
    // Stationarity with x0 = x1 = a, x2 = 3 - 2a: f(a) = a^2 + 2a^2 + (3-2a)^2 - a(3-2a),
    // f'(a) = 6a - 4(3 - 2a) - 3 + 4a = 18a - 15 = 0.
    let a = 15.0 / 18.0;
    let (sol, log) = log_of(&mut eq_qp(), &Settings::default());
    assert_eq!(sol.status, Status::Optimal, "{log}");
    assert!(
        (sol.x[0] - a).abs() < 1e-8
            && (sol.x[1] - a).abs() < 1e-8
            && (sol.x[2] - (3.0 - 2.0 * a)).abs() < 1e-8
    );
    assert!(sol.iterations <= 3, "{log}");
}

#[test]
fn bound_constrained_problem() {
    // min (x0 - 2)^2 + (x1 + 1)^2, 0 <= x <= 1: solution (1, 0), z_U0 = 2, z_L1 = 2.
    let mut p = Dense {
        n: 2,
        m: 0,
        xl: vec![0.0, 0.0],
        xu: vec![1.0, 1.0],
        cl: vec![],
        cu: vec![],
        x0: vec![0.5, 0.5],
        f: |x| (x[0] - 2.0).powi(2) + (x[1] + 1.0).powi(2),
        grad: |x, g| {
            g[0] = 2.0 * (x[0] - 2.0);
            g[1] = 2.0 * (x[1] + 1.0);
        },
        c: |_, _| {},
        jac: |_, _| {},
        hess: Some(|_, s, _, h| h.copy_from_slice(&[2.0 * s, 0.0, 0.0, 2.0 * s])),
    };
    let (sol, log) = log_of(&mut p, &Settings::default());
    assert_eq!(sol.status, Status::Optimal, "{log}");
    assert!((sol.x[0] - 1.0).abs() < 1e-7 && sol.x[1].abs() < 1e-7);
    assert!((sol.z_upper[0] - 2.0).abs() < 1e-6 && (sol.z_lower[1] - 2.0).abs() < 1e-6);
}

#[test]
fn infeasible_problem_is_detected() {
    // x0^2 + x1^2 <= 1 and x0 + x1 >= 3 cannot both hold.
    let mut p = Dense {
        n: 2,
        m: 2,
        xl: vec![-INF; 2],
        xu: vec![INF; 2],
        cl: vec![-INF, 3.0],
        cu: vec![1.0, INF],
        x0: vec![0.0, 0.0],
        f: |x| x[0] + x[1] * 0.0,
        grad: |_, g| {
            g[0] = 1.0;
            g[1] = 0.0;
        },
        c: |x, c| {
            c[0] = x[0] * x[0] + x[1] * x[1];
            c[1] = x[0] + x[1];
        },
        jac: |x, j| j.copy_from_slice(&[2.0 * x[0], 2.0 * x[1], 1.0, 1.0]),
        hess: Some(|_, _, l, h| h.copy_from_slice(&[2.0 * l[0], 0.0, 0.0, 2.0 * l[0]])),
    };
    let (sol, log) = log_of(&mut p, &Settings::default());
    assert_eq!(sol.status, Status::InfeasibleProblemDetected, "{log}");
}

#[test]
fn unbounded_problem_diverges() {
    let mut p = Dense {
        n: 1,
        m: 0,
        xl: vec![-INF],
        xu: vec![INF],
        cl: vec![],
        cu: vec![],
        x0: vec![0.0],
        f: |x| -x[0],
        grad: |_, g| g[0] = -1.0,
        c: |_, _| {},
        jac: |_, _| {},
        hess: Some(|_, _, _, h| h[0] = 0.0),
    };
    let (sol, log) = log_of(&mut p, &Settings::default());
    assert_eq!(sol.status, Status::DivergingIterates, "{log}");
}

#[test]
fn bad_input_is_rejected() {
    let mut p = hs071();
    p.xl[2] = 6.0;
    assert!(matches!(
        solve(&mut p, &Settings::default()),
        Err(SolveError::InvalidProblem(_))
    ));
    let mut p = hs071();
    p.x0[1] = f64::NAN;
    let e = solve(&mut p, &Settings::default()).unwrap_err();
    assert_eq!(e.status(), Status::InvalidProblemDefinition);
    assert!(e.to_string().contains("starting point entry 1"), "{e}");
    let mut p = hs071();
    p.cl[0] = f64::NAN;
    assert!(solve(&mut p, &Settings::default()).is_err());
    let s = Settings {
        tol: -1.0,
        ..Settings::default()
    };
    let e = solve(&mut hs071(), &s).unwrap_err();
    assert_eq!(e.status(), Status::InvalidOption);
    assert!(e.to_string().contains("tol must be positive, got -1"));
}

#[test]
fn nan_at_the_start_is_reported_with_its_place() {
    let mut p = hs071();
    p.c = |x, c| {
        c[0] = x[0] * x[1] * x[2] * x[3];
        c[1] = f64::NAN;
    };
    let sol = solve(&mut p, &Settings::default()).unwrap();
    assert_eq!(sol.status, Status::InvalidNumberDetected);
    assert!(sol.message.contains("constraint 1"), "{}", sol.message);
}

#[test]
fn panic_in_a_callback_becomes_a_status() {
    let mut p = rosenbrock();
    static CALLS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    p.f = |x| {
        if CALLS.fetch_add(1, std::sync::atomic::Ordering::SeqCst) >= 3 {
            panic!("model blew up");
        }
        100.0 * (x[1] - x[0] * x[0]).powi(2) + (1.0 - x[0]).powi(2)
    };
    let sol = solve(&mut p, &Settings::default()).unwrap();
    assert_eq!(sol.status, Status::UnrecoverableException);
    assert!(sol.message.contains("model blew up"), "{}", sol.message);
}

#[test]
fn too_many_equalities() {
    let mut p = eq_qp();
    p.xl = vec![0.0, 1.0, -INF];
    p.xu = vec![0.0, 1.0, INF];
    let sol = solve(&mut p, &Settings::default()).unwrap();
    assert_eq!(sol.status, Status::NotEnoughDegreesOfFreedom);
}

#[test]
fn fixed_variables_are_removed_and_get_multipliers() {
    // eq_qp with x1 fixed at 1: x0 = 1 from c1, x2 = 1 from c0.
    let mut p = eq_qp();
    p.xl[1] = 1.0;
    p.xu[1] = 1.0;
    p.x0 = vec![0.0, 1.0, 0.0];
    p.cl[1] = -INF;
    p.cu[1] = INF;
    let (sol, log) = log_of(&mut p, &Settings::default());
    assert_eq!(sol.status, Status::Optimal, "{log}");
    assert_eq!(sol.x[1], 1.0);
    // Stationarity of the fixed variable: grad_1 + J^T lambda - z_L + z_U = 0.
    let g1 = 4.0 * sol.x[1];
    let r = g1 + sol.lambda[0] - sol.lambda[1] - sol.z_lower[1] + sol.z_upper[1];
    assert!(r.abs() < 1e-6, "{r}");
}

#[test]
fn empty_problem_solves_trivially() {
    let mut p = Dense {
        n: 0,
        m: 0,
        xl: vec![],
        xu: vec![],
        cl: vec![],
        cu: vec![],
        x0: vec![],
        f: |_| 2.0,
        grad: |_, _| {},
        c: |_, _| {},
        jac: |_, _| {},
        hess: Some(|_, _, _, _| {}),
    };
    let sol = solve(&mut p, &Settings::default()).unwrap();
    assert_eq!(sol.status, Status::Optimal);
    assert_eq!(sol.objective, 2.0);
}

#[test]
fn warm_start_from_the_solution_is_fast() {
    let sol = solve(&mut hs071(), &Settings::default()).unwrap();
    let ws = sol.warm_start();
    let s = Settings {
        warm_start: Some(ws),
        mu_init: 1e-6,
        ..Settings::default()
    };
    let (again, log) = log_of(&mut hs071(), &s);
    assert_eq!(again.status, Status::Optimal, "{log}");
    assert!(again.iterations < sol.iterations, "{log}");
    assert!((again.objective - sol.objective).abs() < 1e-7);
}

#[test]
fn observer_can_stop_the_solve() {
    struct StopAt2;
    impl Observer for StopAt2 {
        fn iteration(&mut self, r: &IterationRecord) -> std::ops::ControlFlow<()> {
            if r.iter >= 2 {
                std::ops::ControlFlow::Break(())
            } else {
                std::ops::ControlFlow::Continue(())
            }
        }
    }
    let sol = solve_with(&mut hs071(), &Settings::default(), &mut StopAt2).unwrap();
    assert_eq!(sol.status, Status::UserRequestedStop);
    assert_eq!(sol.iterations, 2);
}

#[test]
fn max_iter_is_respected() {
    let s = Settings {
        max_iter: 3,
        ..Settings::default()
    };
    let sol = solve(&mut rosenbrock(), &s).unwrap();
    assert_eq!(sol.status, Status::MaximumIterationsExceeded);
    assert_eq!(sol.iterations, 3);
    assert_eq!(sol.records.len(), 4);
}

#[test]
fn derivative_test_finds_a_wrong_entry() {
    let mut p = hs071();
    p.grad = |x, g| {
        g[0] = x[3] * (2.0 * x[0] + x[1] + x[2]);
        g[1] = x[0] * x[3];
        g[2] = x[0] * x[3] + 2.0; // wrong: should be + 1
        g[3] = x[0] * (x[0] + x[1] + x[2]);
    };
    let s = Settings {
        derivative_test: DerivativeTest::SecondOrder,
        max_iter: 0,
        ..Settings::default()
    };
    let (sol, log) = log_of(&mut p, &s);
    let rep = sol.derivative_report.unwrap();
    assert_eq!(rep.mismatches.len(), 1, "{log}");
    assert_eq!(
        (rep.mismatches[0].kind.as_str(), rep.mismatches[0].col),
        ("gradient", 2)
    );
    assert!(log.contains("grad_f["));
    let s = Settings {
        derivative_test: DerivativeTest::SecondOrder,
        max_iter: 0,
        ..Settings::default()
    };
    let sol = solve(&mut hs071(), &s).unwrap();
    assert!(sol.derivative_report.unwrap().mismatches.is_empty());
}

/// Wächter & Biegler's example on which line-search interior-point methods without a
/// restoration phase fail: min x0 s.t. x0^2 - x1 - 1 = 0, x0 - x2 - 0.5 = 0, x1, x2 >= 0,
/// from (-2, 1, 1). The solution is (1, 0, 0.5).
#[test]
fn wachter_biegler_example_is_solved() {
    let mut p = Dense {
        n: 3,
        m: 2,
        xl: vec![-INF, 0.0, 0.0],
        xu: vec![INF; 3],
        cl: vec![0.0, 0.0],
        cu: vec![0.0, 0.0],
        x0: vec![-2.0, 1.0, 1.0],
        f: |x| x[0],
        grad: |_, g| g.copy_from_slice(&[1.0, 0.0, 0.0]),
        c: |x, c| {
            c[0] = x[0] * x[0] - x[1] - 1.0;
            c[1] = x[0] - x[2] - 0.5;
        },
        jac: |x, j| j.copy_from_slice(&[2.0 * x[0], -1.0, 0.0, 1.0, 0.0, -1.0]),
        hess: Some(|_, _, l, h| {
            h.iter_mut().for_each(|v| *v = 0.0);
            h[0] = 2.0 * l[0];
        }),
    };
    let (sol, log) = log_of(&mut p, &Settings::default());
    assert_eq!(sol.status, Status::Optimal, "{log}");
    assert!(
        (sol.x[0] - 1.0).abs() < 1e-7 && sol.x[1].abs() < 1e-7 && (sol.x[2] - 0.5).abs() < 1e-7,
        "{log}"
    );
    println!("{log}");
}

#[test]
fn custom_ordering_is_used_and_checked() {
    // hs071: 4 variables + 1 slack, 2 multipliers: dimension 7.
    let reversed: Vec<usize> = (0..7).rev().collect();
    let s = Settings {
        ordering: crate::linalg::Ordering::Custom(reversed),
        ..Settings::default()
    };
    let sol = solve(&mut hs071(), &s).unwrap();
    assert_eq!(sol.status, Status::Optimal);
    let s = Settings {
        ordering: crate::linalg::Ordering::Custom(vec![0, 1]),
        ..Settings::default()
    };
    let sol = solve(&mut hs071(), &s).unwrap();
    assert_eq!(sol.status, Status::InvalidOption);
    assert!(sol.message.contains("ordering"), "{}", sol.message);
}

#[test]
fn constraint_regularisation_saves_the_zero_pivot_of_a_constraint_row_first() {
    // hs071 reversed: the last multiplier row is eliminated first, on its own diagonal
    // `-delta_c`. Without `perturb_always_cd` each iteration until the "Jacobian degenerate"
    // state pays one factorisation for that zero pivot.
    let reversed = crate::linalg::Ordering::Custom((0..7).rev().collect());
    let solve_with = |always: bool| {
        let s = Settings {
            ordering: reversed.clone(),
            perturb_always_cd: always,
            ..Settings::default()
        };
        let sol = solve(&mut hs071(), &s).unwrap();
        assert_eq!(sol.status, Status::Optimal);
        sol
    };
    let (on, off) = (solve_with(true), solve_with(false));
    assert!(
        (on.objective - off.objective).abs() < 1e-7,
        "{} {}",
        on.objective,
        off.objective
    );
    assert!(
        off.stats.factorizations >= on.stats.factorizations + 3,
        "off {} on {}",
        off.stats.factorizations,
        on.stats.factorizations
    );
}

#[test]
fn wall_time_limit_is_respected() {
    let s = Settings {
        max_wall_time: 1e-12,
        ..Settings::default()
    };
    let sol = solve(&mut rosenbrock(), &s).unwrap();
    assert_eq!(sol.status, Status::MaximumWallTimeExceeded);
    assert_eq!(sol.iterations, 0);
}

#[test]
fn log_shows_header_iterations_summary_and_exit() {
    let (sol, log) = log_of(&mut hs071(), &Settings::default());
    let lines: Vec<&str> = log.lines().collect();
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("Number of nonzeros in the Jacobian:        8"))
    );
    let first = lines.iter().position(|l| *l == log::HEADER).unwrap();
    assert!(
        lines[first + 1].starts_with("   0  1.6109693e+01 1.12e+01 5.28e-01  -1.0"),
        "{log}"
    );
    let iter_lines = lines
        .iter()
        .filter(|l| l.len() > 5 && l[..4].trim().parse::<usize>().is_ok())
        .count();
    assert_eq!(iter_lines, sol.records.len());
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with("Number of Iterations....: 8"))
    );
    assert_eq!(lines.last(), Some(&"EXIT: Optimal Solution Found."));
}

/// A badly scaled problem whose solution sits on a constraint bound of 1e5: `min (x0 - 1e5)^2 +
/// (x1 - 1e5)^2` (objective gradient 2e5 at the start, scaled by 5e-4) `s.t. x0 + x1 <= 1e5`.
/// The bound is relaxed by `bound_relax_factor` (1e-8) relative, 1e-3 here; IPOPT limits the
/// relaxation to `constr_viol_tol`, so that a point the termination test accepts on the relaxed
/// bound violates the original one by at most that tolerance.
#[test]
fn an_optimal_point_violates_a_large_constraint_bound_by_at_most_constr_viol_tol() {
    let mut p = Dense {
        n: 2,
        m: 1,
        xl: vec![-INF; 2],
        xu: vec![INF; 2],
        cl: vec![-INF],
        cu: vec![1e5],
        x0: vec![0.0, 0.0],
        f: |x| (x[0] - 1e5).powi(2) + (x[1] - 1e5).powi(2),
        grad: |x, g| {
            g[0] = 2.0 * (x[0] - 1e5);
            g[1] = 2.0 * (x[1] - 1e5);
        },
        c: |x, c| c[0] = x[0] + x[1],
        jac: |_, j| j.fill(1.0),
        hess: Some(|_, s, _, h| {
            h[0] = 2.0 * s;
            h[3] = 2.0 * s;
        }),
    };
    let settings = Settings::default();
    let (sol, log) = log_of(&mut p, &settings);
    assert_eq!(sol.status, Status::Optimal, "{log}");
    assert!(
        sol.constraint_violation <= settings.constr_viol_tol,
        "violation {:e}\n{log}",
        sol.constraint_violation
    );
}
