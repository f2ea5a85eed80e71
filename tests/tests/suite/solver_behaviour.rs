//! How the solver behaves off the happy path: infeasible and unbounded problems, dependent
//! constraints, malformed input, evaluation errors and panics, L-BFGS, warm starts, stops.
//!
//! In: small problems built here to have one known property each (and a few Hock-Schittkowski
//! problems). Out: the status (or typed error) each must end with.

use std::ops::ControlFlow;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering::Relaxed};

use robust_core::ipm::{
    self, AdaptiveMuGlobalization, DerivativeTest, HessianApproximation, IterationRecord,
    LogWriter, MuOracle, MuStrategy, Observer, Settings, Solution, SolveError, Status,
};
use robust_core::nlp::{EvalError, NlpProblem};
use robust_tests::chain::Chain;
use robust_tests::hs::{WithoutHessian, constraint_violation, find};

const INF: f64 = f64::INFINITY;

type Scalar = Box<dyn Fn(&[f64]) -> Result<f64, EvalError> + Send>;
type Vector = Box<dyn Fn(&[f64], &mut [f64]) -> Result<(), EvalError> + Send>;
type Hessian = Box<dyn Fn(&[f64], f64, &[f64], &mut [f64]) -> Result<(), EvalError> + Send>;

/// A small problem with dense derivatives: the Jacobian row-major `m x n`, the Hessian the
/// row-major lower triangle. Structures can be overridden to make them malformed.
struct Toy {
    n: usize,
    m: usize,
    xl: Vec<f64>,
    xu: Vec<f64>,
    cl: Vec<f64>,
    cu: Vec<f64>,
    x0: Vec<f64>,
    f: Scalar,
    grad: Vector,
    c: Vector,
    jac: Vector,
    hess: Hessian,
    jac_structure: Option<Vec<(usize, usize)>>,
    hess_structure: Option<Vec<(usize, usize)>>,
}

impl Toy {
    /// `min f` over `n` unbounded variables, no constraints.
    fn unconstrained(n: usize, x0: Vec<f64>, f: Scalar, grad: Vector, hess: Hessian) -> Toy {
        Toy {
            n,
            m: 0,
            xl: vec![-INF; n],
            xu: vec![INF; n],
            cl: vec![],
            cu: vec![],
            x0,
            f,
            grad,
            c: Box::new(|_, _| Ok(())),
            jac: Box::new(|_, _| Ok(())),
            hess,
            jac_structure: None,
            hess_structure: None,
        }
    }

    /// `min x1^2 + x2^2` subject to linear constraints `a_i^T x` in `[cl_i, cu_i]`.
    fn linear(rows: Vec<[f64; 2]>, cl: Vec<f64>, cu: Vec<f64>) -> Toy {
        let m = rows.len();
        let a = rows.clone();
        let b = rows;
        Toy {
            n: 2,
            m,
            xl: vec![-INF; 2],
            xu: vec![INF; 2],
            cl,
            cu,
            x0: vec![3.0, -1.0],
            f: Box::new(|x| Ok(x[0] * x[0] + x[1] * x[1])),
            grad: Box::new(|x, g| {
                g[0] = 2.0 * x[0];
                g[1] = 2.0 * x[1];
                Ok(())
            }),
            c: Box::new(move |x, c| {
                for (ci, r) in c.iter_mut().zip(&a) {
                    *ci = r[0] * x[0] + r[1] * x[1];
                }
                Ok(())
            }),
            jac: Box::new(move |_, v| {
                for (k, r) in b.iter().enumerate() {
                    v[2 * k] = r[0];
                    v[2 * k + 1] = r[1];
                }
                Ok(())
            }),
            hess: Box::new(|_, s, _, v| {
                v.copy_from_slice(&[2.0 * s, 0.0, 2.0 * s]);
                Ok(())
            }),
            jac_structure: None,
            hess_structure: None,
        }
    }
}

impl NlpProblem for Toy {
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
        match &self.jac_structure {
            Some(s) => s.clone(),
            None => (0..self.m)
                .flat_map(|i| (0..self.n).map(move |j| (i, j)))
                .collect(),
        }
    }
    fn hessian_structure(&self) -> Vec<(usize, usize)> {
        match &self.hess_structure {
            Some(s) => s.clone(),
            None => (0..self.n)
                .flat_map(|i| (0..=i).map(move |j| (i, j)))
                .collect(),
        }
    }
    fn objective(&mut self, x: &[f64]) -> Result<f64, EvalError> {
        (self.f)(x)
    }
    fn gradient(&mut self, x: &[f64], grad: &mut [f64]) -> Result<(), EvalError> {
        (self.grad)(x, grad)
    }
    fn constraints(&mut self, x: &[f64], c: &mut [f64]) -> Result<(), EvalError> {
        (self.c)(x, c)
    }
    fn jacobian_values(&mut self, x: &[f64], values: &mut [f64]) -> Result<(), EvalError> {
        (self.jac)(x, values)
    }
    fn hessian_values(
        &mut self,
        x: &[f64],
        obj_factor: f64,
        lambda: &[f64],
        values: &mut [f64],
    ) -> Result<(), EvalError> {
        (self.hess)(x, obj_factor, lambda, values)
    }
}

/// The status a solve ends with, a typed error counting as the status it maps to.
fn status_of(result: &Result<Solution, SolveError>) -> Status {
    match result {
        Ok(solution) => solution.status,
        Err(e) => e.status(),
    }
}

/// Solves with a log kept, and panics with the log when the status is not `want`.
fn expect_status<P: NlpProblem + ?Sized>(
    problem: &mut P,
    settings: &Settings,
    want: Status,
) -> Result<Solution, SolveError> {
    let mut log = LogWriter::new(Vec::new());
    let result = ipm::solve_with(problem, settings, &mut log);
    let got = status_of(&result);
    assert_eq!(
        got,
        want,
        "{result:?}\n{}",
        String::from_utf8_lossy(&log.into_inner())
    );
    result
}

fn defaults() -> Settings {
    Settings::default()
}

// ---------------------------------------------------------------- infeasible and unbounded

/// `x1^2 + x2^2 <= 1` and `x1 + x2 >= 3` cannot both hold.
#[test]
fn disjoint_disc_and_half_plane_is_infeasible() {
    let mut p = Toy {
        n: 2,
        m: 2,
        xl: vec![-INF; 2],
        xu: vec![INF; 2],
        cl: vec![-INF, 3.0],
        cu: vec![1.0, INF],
        x0: vec![0.0, 0.0],
        f: Box::new(|x| Ok((x[0] - 1.0).powi(2) + x[1] * x[1])),
        grad: Box::new(|x, g| {
            g[0] = 2.0 * (x[0] - 1.0);
            g[1] = 2.0 * x[1];
            Ok(())
        }),
        c: Box::new(|x, c| {
            c[0] = x[0] * x[0] + x[1] * x[1];
            c[1] = x[0] + x[1];
            Ok(())
        }),
        jac: Box::new(|x, v| {
            v.copy_from_slice(&[2.0 * x[0], 2.0 * x[1], 1.0, 1.0]);
            Ok(())
        }),
        hess: Box::new(|_, s, l, v| {
            v.copy_from_slice(&[2.0 * s + 2.0 * l[0], 0.0, 2.0 * s + 2.0 * l[0]]);
            Ok(())
        }),
        jac_structure: None,
        hess_structure: None,
    };
    expect_status(&mut p, &defaults(), Status::InfeasibleProblemDetected).ok();
}

/// `x^2 + 1 = 0` has no real solution.
#[test]
fn equality_without_real_solution_is_infeasible() {
    let mut p = Toy {
        n: 1,
        m: 1,
        xl: vec![-INF],
        xu: vec![INF],
        cl: vec![0.0],
        cu: vec![0.0],
        x0: vec![2.0],
        f: Box::new(|x| Ok(x[0])),
        grad: Box::new(|_, g| {
            g[0] = 1.0;
            Ok(())
        }),
        c: Box::new(|x, c| {
            c[0] = x[0] * x[0] + 1.0;
            Ok(())
        }),
        jac: Box::new(|x, v| {
            v[0] = 2.0 * x[0];
            Ok(())
        }),
        hess: Box::new(|_, _, l, v| {
            v[0] = 2.0 * l[0];
            Ok(())
        }),
        jac_structure: None,
        hess_structure: None,
    };
    expect_status(&mut p, &defaults(), Status::InfeasibleProblemDetected).ok();
}

/// `0 <= x <= 1` and `x1 + x2 >= 3`: infeasible through the bounds.
#[test]
fn constraint_beyond_the_box_is_infeasible() {
    let mut p = Toy::linear(vec![[1.0, 1.0]], vec![3.0], vec![INF]);
    p.xl = vec![0.0; 2];
    p.xu = vec![1.0; 2];
    p.x0 = vec![0.5, 0.5];
    expect_status(&mut p, &defaults(), Status::InfeasibleProblemDetected).ok();
}

/// `min -x1 - x2` with `x1 - x2 = 0` and nothing else: unbounded below.
#[test]
fn unbounded_problem_diverges() {
    let mut p = Toy {
        n: 2,
        m: 1,
        xl: vec![-INF; 2],
        xu: vec![INF; 2],
        cl: vec![0.0],
        cu: vec![0.0],
        x0: vec![0.0, 0.0],
        f: Box::new(|x| Ok(-x[0] - x[1])),
        grad: Box::new(|_, g| {
            g.copy_from_slice(&[-1.0, -1.0]);
            Ok(())
        }),
        c: Box::new(|x, c| {
            c[0] = x[0] - x[1];
            Ok(())
        }),
        jac: Box::new(|_, v| {
            v.copy_from_slice(&[1.0, -1.0]);
            Ok(())
        }),
        hess: Box::new(|_, _, _, v| {
            v.fill(0.0);
            Ok(())
        }),
        jac_structure: None,
        hess_structure: None,
    };
    expect_status(&mut p, &defaults(), Status::DivergingIterates).ok();
}

// ---------------------------------------------------------------- degenerate but solvable

/// The same linear equality twice: the Jacobian is rank-deficient, the problem is fine.
#[test]
fn duplicate_linear_equality_still_solves() {
    let mut p = Toy::linear(vec![[1.0, 1.0], [1.0, 1.0]], vec![1.0, 1.0], vec![1.0, 1.0]);
    let s = expect_status(&mut p, &defaults(), Status::Optimal).unwrap();
    assert!(
        (s.x[0] - 0.5).abs() <= 1e-6 && (s.x[1] - 0.5).abs() <= 1e-6,
        "{:?}",
        s.x
    );
    assert!((s.objective - 0.5).abs() <= 1e-6);
}

/// A row that is twice another: dependent, not identical.
#[test]
fn dependent_rows_still_solve() {
    let mut p = Toy::linear(vec![[1.0, 1.0], [2.0, 2.0]], vec![1.0, 2.0], vec![1.0, 2.0]);
    let s = expect_status(&mut p, &defaults(), Status::Optimal).unwrap();
    assert!(
        (s.x[0] - 0.5).abs() <= 1e-6 && (s.x[1] - 0.5).abs() <= 1e-6,
        "{:?}",
        s.x
    );
}

/// HS71's equality given twice: nonlinear dependent rows.
#[test]
fn duplicated_nonlinear_constraint_still_solves() {
    struct Doubled(robust_tests::hs::Hs071);
    impl NlpProblem for Doubled {
        fn num_variables(&self) -> usize {
            4
        }
        fn num_constraints(&self) -> usize {
            3
        }
        fn variable_bounds(&self, l: &mut [f64], u: &mut [f64]) {
            self.0.variable_bounds(l, u)
        }
        fn constraint_bounds(&self, l: &mut [f64], u: &mut [f64]) {
            self.0.constraint_bounds(&mut l[..2], &mut u[..2]);
            l[2] = l[1];
            u[2] = u[1];
        }
        fn initial_point(&self, x: &mut [f64]) {
            self.0.initial_point(x)
        }
        fn jacobian_structure(&self) -> Vec<(usize, usize)> {
            let mut s = self.0.jacobian_structure();
            let second: Vec<_> = s.iter().filter(|e| e.0 == 1).map(|e| (2, e.1)).collect();
            s.extend(second);
            s
        }
        fn hessian_structure(&self) -> Vec<(usize, usize)> {
            self.0.hessian_structure()
        }
        fn objective(&mut self, x: &[f64]) -> Result<f64, EvalError> {
            self.0.objective(x)
        }
        fn gradient(&mut self, x: &[f64], g: &mut [f64]) -> Result<(), EvalError> {
            self.0.gradient(x, g)
        }
        fn constraints(&mut self, x: &[f64], c: &mut [f64]) -> Result<(), EvalError> {
            self.0.constraints(x, &mut c[..2])?;
            c[2] = c[1];
            Ok(())
        }
        fn jacobian_values(&mut self, x: &[f64], v: &mut [f64]) -> Result<(), EvalError> {
            let k = self.0.jacobian_structure().len();
            self.0.jacobian_values(x, &mut v[..k])?;
            // HS71's second row is its last four entries.
            let (head, tail) = v.split_at_mut(k);
            tail.copy_from_slice(&head[k - 4..]);
            Ok(())
        }
        fn hessian_values(
            &mut self,
            x: &[f64],
            s: f64,
            l: &[f64],
            v: &mut [f64],
        ) -> Result<(), EvalError> {
            self.0.hessian_values(x, s, &[l[0], l[1] + l[2]], v)
        }
    }
    let mut p = Doubled(robust_tests::hs::Hs071);
    assert_eq!(p.jacobian_structure().len(), 12);
    let s = expect_status(&mut p, &defaults(), Status::Optimal).unwrap();
    let case = find(71).unwrap();
    assert!(
        (s.objective - case.f_star).abs() <= case.objective_tolerance(),
        "{}",
        s.objective
    );
}

/// No variables and no constraints: nothing to do, and the solve says so.
#[test]
fn empty_problem_solves_trivially() {
    let mut p = Toy::unconstrained(
        0,
        vec![],
        Box::new(|_| Ok(3.0)),
        Box::new(|_, _| Ok(())),
        Box::new(|_, _, _, _| Ok(())),
    );
    let s = expect_status(&mut p, &defaults(), Status::Optimal).unwrap();
    assert!(s.x.is_empty());
    assert_eq!(s.objective, 3.0);
}

// ---------------------------------------------------------------- invalid input

fn quadratic() -> Toy {
    Toy::linear(vec![[1.0, 1.0]], vec![1.0], vec![1.0])
}

#[test]
fn variable_lower_bound_above_upper_is_rejected() {
    let mut p = quadratic();
    p.xl = vec![0.0, 2.0];
    p.xu = vec![1.0, 1.0];
    expect_status(&mut p, &defaults(), Status::InvalidProblemDefinition).ok();
}

#[test]
fn constraint_lower_bound_above_upper_is_rejected() {
    let mut p = quadratic();
    p.cl = vec![2.0];
    p.cu = vec![1.0];
    expect_status(&mut p, &defaults(), Status::InvalidProblemDefinition).ok();
}

#[test]
fn nan_in_a_variable_bound_is_rejected() {
    let mut p = quadratic();
    p.xl = vec![f64::NAN, 0.0];
    expect_status(&mut p, &defaults(), Status::InvalidProblemDefinition).ok();
}

#[test]
fn nan_in_a_constraint_bound_is_rejected() {
    let mut p = quadratic();
    p.cu = vec![f64::NAN];
    expect_status(&mut p, &defaults(), Status::InvalidProblemDefinition).ok();
}

/// A starting point that is not a number cannot be pushed into the bounds or evaluated.
#[test]
fn nan_in_the_starting_point_is_rejected() {
    let mut p = quadratic();
    p.x0 = vec![f64::NAN, 0.0];
    let result = ipm::solve(&mut p, &defaults());
    let status = status_of(&result);
    assert!(
        matches!(
            status,
            Status::InvalidProblemDefinition | Status::InvalidNumberDetected
        ),
        "{result:?}"
    );
}

#[test]
fn jacobian_row_out_of_range_is_rejected() {
    let mut p = quadratic();
    p.jac_structure = Some(vec![(0, 0), (1, 1)]);
    expect_status(&mut p, &defaults(), Status::InvalidProblemDefinition).ok();
}

#[test]
fn jacobian_column_out_of_range_is_rejected() {
    let mut p = quadratic();
    p.jac_structure = Some(vec![(0, 0), (0, 2)]);
    expect_status(&mut p, &defaults(), Status::InvalidProblemDefinition).ok();
}

#[test]
fn hessian_index_out_of_range_is_rejected() {
    let mut p = quadratic();
    p.hess_structure = Some(vec![(0, 0), (1, 0), (2, 2)]);
    expect_status(&mut p, &defaults(), Status::InvalidProblemDefinition).ok();
}

/// The Hessian structure is the lower triangle: an entry above the diagonal is malformed.
#[test]
fn hessian_entry_above_the_diagonal_is_rejected() {
    let mut p = quadratic();
    p.hess_structure = Some(vec![(0, 0), (0, 1), (1, 1)]);
    expect_status(&mut p, &defaults(), Status::InvalidProblemDefinition).ok();
}

/// A structure sized for another problem: a Jacobian pattern with more rows than `m`.
#[test]
fn jacobian_structure_of_the_wrong_size_is_rejected() {
    let mut p = quadratic();
    p.jac_structure = Some(vec![(0, 0), (0, 1), (1, 0), (1, 1)]);
    expect_status(&mut p, &defaults(), Status::InvalidProblemDefinition).ok();
}

#[test]
fn more_equalities_than_variables_is_not_enough_freedom() {
    let mut p = Toy::linear(
        vec![[1.0, 1.0], [1.0, -1.0], [1.0, 2.0]],
        vec![1.0, 0.0, 1.5],
        vec![1.0, 0.0, 1.5],
    );
    expect_status(&mut p, &defaults(), Status::NotEnoughDegreesOfFreedom).ok();
}

/// Fixed variables (`x_L = x_U`) are not free: one free variable and two equalities.
#[test]
fn more_equalities_than_free_variables_is_not_enough_freedom() {
    let mut p = Toy::linear(
        vec![[1.0, 1.0], [1.0, -1.0]],
        vec![1.0, 0.0],
        vec![1.0, 0.0],
    );
    p.xl = vec![0.5, -INF];
    p.xu = vec![0.5, INF];
    p.x0 = vec![0.5, 0.0];
    expect_status(&mut p, &defaults(), Status::NotEnoughDegreesOfFreedom).ok();
}

#[test]
fn invalid_setting_names_the_field() {
    let mut p = quadratic();
    let settings = Settings {
        tol: -1.0,
        ..Settings::default()
    };
    match ipm::solve(&mut p, &settings) {
        Err(SolveError::InvalidSettings(e)) => assert_eq!(e.field, "tol"),
        other => panic!("expected an invalid-settings error, got {other:?}"),
    }
}

// ---------------------------------------------------------------- evaluation errors, panics

/// `min x - 2 ln x` from `x = 10`: the full Newton step lands at `x = -30`, where `ln` is NaN.
fn log_barrier_toy(start: f64, probes: Arc<AtomicUsize>) -> Toy {
    let count = probes.clone();
    Toy::unconstrained(
        1,
        vec![start],
        Box::new(move |x| {
            if x[0] <= 0.0 {
                count.fetch_add(1, Relaxed);
            }
            Ok(x[0] - 2.0 * x[0].ln())
        }),
        Box::new(|x, g| {
            g[0] = 1.0 - 2.0 / x[0];
            Ok(())
        }),
        Box::new(|x, s, _, v| {
            v[0] = s * 2.0 / (x[0] * x[0]);
            Ok(())
        }),
    )
}

#[test]
fn nan_where_the_line_search_probes_is_backed_off() {
    let probes = Arc::new(AtomicUsize::new(0));
    let mut p = log_barrier_toy(10.0, probes.clone());
    let s = expect_status(&mut p, &defaults(), Status::Optimal).unwrap();
    assert!((s.x[0] - 2.0).abs() <= 1e-6, "{:?}", s.x);
    assert!(
        probes.load(Relaxed) > 0,
        "the line search never tried the invalid region"
    );
}

/// The same with the domain refused by an `EvalError` instead of a NaN.
#[test]
fn evaluation_error_where_the_line_search_probes_is_backed_off() {
    let probes = Arc::new(AtomicUsize::new(0));
    let count = probes.clone();
    let mut p = Toy::unconstrained(
        1,
        vec![10.0],
        Box::new(move |x| {
            if x[0] <= 0.0 {
                count.fetch_add(1, Relaxed);
                Err(EvalError::new("ln of a non-positive number"))
            } else {
                Ok(x[0] - 2.0 * x[0].ln())
            }
        }),
        Box::new(|x, g| {
            g[0] = 1.0 - 2.0 / x[0];
            Ok(())
        }),
        Box::new(|x, s, _, v| {
            v[0] = s * 2.0 / (x[0] * x[0]);
            Ok(())
        }),
    );
    let s = expect_status(&mut p, &defaults(), Status::Optimal).unwrap();
    assert!((s.x[0] - 2.0).abs() <= 1e-6, "{:?}", s.x);
    assert!(
        probes.load(Relaxed) > 0,
        "the line search never tried the invalid region"
    );
}

#[test]
fn nan_at_the_start_is_an_invalid_number() {
    let mut p = log_barrier_toy(-1.0, Arc::new(AtomicUsize::new(0)));
    let s = expect_status(&mut p, &defaults(), Status::InvalidNumberDetected).unwrap();
    assert!(
        s.message.to_lowercase().contains("objective"),
        "the message should say where: {}",
        s.message
    );
}

#[test]
fn nan_in_the_starting_jacobian_is_an_invalid_number() {
    let mut p = quadratic();
    p.jac = Box::new(|_, v| {
        v.copy_from_slice(&[1.0, f64::NAN]);
        Ok(())
    });
    let s = expect_status(&mut p, &defaults(), Status::InvalidNumberDetected).unwrap();
    assert!(
        s.message.to_lowercase().contains("jacobian"),
        "the message should say where: {}",
        s.message
    );
}

#[test]
fn panicking_callback_is_reported_as_a_status() {
    // The first step from x = 0 heads for x = 5; the objective panics past x = 2.
    let mut p = Toy::unconstrained(
        1,
        vec![0.0],
        Box::new(|x| {
            assert!(x[0] <= 2.0, "objective called outside its domain");
            Ok((x[0] - 5.0).powi(2))
        }),
        Box::new(|x, g| {
            g[0] = 2.0 * (x[0] - 5.0);
            Ok(())
        }),
        Box::new(|_, s, _, v| {
            v[0] = 2.0 * s;
            Ok(())
        }),
    );
    let result = ipm::solve(&mut p, &defaults());
    assert_eq!(
        status_of(&result),
        Status::UnrecoverableException,
        "{result:?}"
    );
}

// ---------------------------------------------------------------- modes and controls

fn assert_solves_hs(number: u32, settings: &Settings, hide_hessian: bool) -> Solution {
    let case = find(number).unwrap();
    let mut log = LogWriter::new(Vec::new());
    let mut problem = if hide_hessian {
        Box::new(WithoutHessian(case.problem()))
    } else {
        case.problem()
    };
    let result = ipm::solve_with(&mut *problem, settings, &mut log);
    let log = String::from_utf8_lossy(&log.into_inner()).into_owned();
    let s = result.unwrap_or_else(|e| panic!("{}: {e}\n{log}", case.name()));
    let violation = constraint_violation(&mut *problem, &s.x).unwrap();
    assert!(
        s.status == Status::Optimal
            && (s.objective - case.f_star).abs() <= case.objective_tolerance()
            && violation <= 1e-6,
        "{}: {:?}, f = {}, violation {violation:e}\n{log}",
        case.name(),
        s.status,
        s.objective
    );
    s
}

#[test]
fn limited_memory_solves_hs_problems() {
    let settings = Settings {
        hessian_approximation: HessianApproximation::LimitedMemory,
        ..Settings::default()
    };
    for number in [12, 43, 71, 100] {
        assert_solves_hs(number, &settings, false);
    }
}

/// The adaptive barrier update, with either oracle, reaches the optimum of HS problems with and
/// without bounds, and in free mode mu follows the complementarity instead of the monotone staircase: it rises
/// between some iterations, which the monotone rule never does.
#[test]
fn adaptive_barrier_update_solves_hs_problems() {
    for oracle in [MuOracle::QualityFunction, MuOracle::Loqo] {
        for globalization in [
            AdaptiveMuGlobalization::ObjConstrFilter,
            AdaptiveMuGlobalization::KktError,
        ] {
            let settings = Settings {
                mu_strategy: MuStrategy::Adaptive,
                mu_oracle: oracle,
                adaptive_mu_globalization: globalization,
                ..Settings::default()
            };
            for number in [6, 12, 43, 71, 100] {
                assert_solves_hs(number, &settings, false);
            }
        }
        let settings = Settings {
            mu_strategy: MuStrategy::Adaptive,
            mu_oracle: oracle,
            ..Settings::default()
        };
        let s = assert_solves_hs(71, &settings, false);
        let mus: Vec<f64> = s.records.iter().map(|r| r.lg_mu).collect();
        assert!(
            mus.windows(2).any(|w| w[1] > w[0]),
            "{oracle:?}: mu never rose: {mus:?}"
        );
    }
    let monotone = assert_solves_hs(71, &Settings::default(), false);
    assert!(
        monotone
            .records
            .windows(2)
            .all(|w| w[1].lg_mu <= w[0].lg_mu)
    );
}

#[test]
fn problem_without_hessian_falls_back_to_limited_memory() {
    for number in [12, 71] {
        assert_solves_hs(number, &Settings::default(), true);
    }
}

#[test]
fn warm_start_from_the_solution_converges_in_few_iterations() {
    let cold = assert_solves_hs(71, &Settings::default(), false);
    let settings = Settings {
        warm_start: Some(cold.warm_start()),
        mu_init: 1e-9,
        warm_start_bound_push: 1e-9,
        warm_start_bound_frac: 1e-9,
        warm_start_mult_bound_push: 1e-9,
        ..Settings::default()
    };
    let warm = assert_solves_hs(71, &settings, false);
    assert!(
        warm.iterations <= 3 && warm.iterations < cold.iterations,
        "warm start took {} iterations, cold start {}",
        warm.iterations,
        cold.iterations
    );
}

struct StopAfter(usize);

impl Observer for StopAfter {
    fn iteration(&mut self, record: &IterationRecord) -> ControlFlow<()> {
        if record.iter >= self.0 {
            ControlFlow::Break(())
        } else {
            ControlFlow::Continue(())
        }
    }
}

#[test]
fn observer_can_stop_the_solve() {
    let mut p = find(71).unwrap().problem();
    let s = ipm::solve_with(&mut *p, &defaults(), &mut StopAfter(2)).unwrap();
    assert_eq!(s.status, Status::UserRequestedStop);
    assert_eq!(s.iterations, 2);
    assert_eq!(s.x.len(), 4);
}

#[test]
fn iteration_limit_ends_the_solve() {
    let mut p = find(71).unwrap().problem();
    let settings = Settings {
        max_iter: 3,
        ..Settings::default()
    };
    let s = expect_status(&mut *p, &settings, Status::MaximumIterationsExceeded).unwrap();
    assert_eq!(s.iterations, 3);
    assert_eq!(
        s.records.len(),
        4,
        "one record per iteration, the start first"
    );
}

#[test]
fn derivative_test_accepts_exact_derivatives_and_flags_a_wrong_one() {
    let settings = Settings {
        derivative_test: DerivativeTest::SecondOrder,
        ..Settings::default()
    };
    for number in [71, 80, 100] {
        let mut p = find(number).unwrap().problem();
        let s = ipm::solve(&mut *p, &settings).unwrap();
        let report = s.derivative_report.expect("the derivative test ran");
        assert!(report.checked > 0);
        assert!(
            report.mismatches.is_empty(),
            "hs{number:03}: {:?}",
            report.mismatches
        );
    }
    // The gradient of (x - 5)^2 with a factor 3 instead of 2.
    let mut p = Toy::unconstrained(
        1,
        vec![0.0],
        Box::new(|x| Ok((x[0] - 5.0).powi(2))),
        Box::new(|x, g| {
            g[0] = 3.0 * (x[0] - 5.0);
            Ok(())
        }),
        Box::new(|_, s, _, v| {
            v[0] = 2.0 * s;
            Ok(())
        }),
    );
    let s = ipm::solve(&mut p, &settings).unwrap();
    let report = s.derivative_report.expect("the derivative test ran");
    assert!(
        report.mismatches.iter().any(|d| d.kind == "gradient"),
        "{report:?}"
    );
}

/// The paper's pendulum without the robust term over `horizon` stages, started from the states
/// on the line from `x0` to the goal over the first 120 stages (the paper's swing-up time) and
/// at the goal afterwards, controls zero.
fn plain_pendulum_reaching_start(horizon: usize) -> robust_core::transcription::Scenario {
    use robust_core::transcription::{RobustForm, TrajectoryGuess};
    let mut sc = robust_models::scenarios::default_scenario("pendulum").expect("pendulum");
    sc.horizon = horizon;
    sc.robust.form = RobustForm::Off;
    sc.initial_guess.trajectory = TrajectoryGuess::Reach(120);
    sc
}

/// The plain swing-up at 1000 stages (2 s of swing-up, then 31 s holding the top). From the
/// all-zero start it takes 1105 iterations: the swing-up first appears at the end of the horizon
/// and each Newton step moves it about one stage earlier, its controls pinned at the torque
/// limit by the fraction-to-the-boundary rule, so the count grows with N (114 at N = 120, more
/// than 3000 at N = 10,000). From a start that reaches the goal over the first 120 stages and
/// holds it, the same optimum takes 17 iterations at N = 120, 1000 and 10,000 alike. The bound
/// 30 leaves room for rounding differences between platforms and stays far below the
/// stage-by-stage regime (which needs at least one iteration per stage moved, hundreds here).
#[test]
fn plain_pendulum_at_1000_stages_converges_in_few_iterations() {
    use robust_core::transcription::solve_trajectory;
    let sc = plain_pendulum_reaching_start(1000);
    let sol = solve_trajectory(
        &robust_models::Pendulum::default(),
        &sc,
        &Settings::default(),
        &mut ipm::Silent,
    )
    .expect("valid scenario");
    assert_eq!(sol.status, Status::Optimal, "{}", sol.ipm.message);
    assert!(
        sol.ipm.iterations <= 30,
        "{} iterations, more than 30",
        sol.ipm.iterations
    );
    // The optimum the all-zero start reaches after 1105 iterations: 676.3254318.
    let rel = (sol.objective - 676.3254318).abs() / 676.3254318;
    assert!(
        rel <= 1e-8,
        "objective {} (relative {rel:e})",
        sol.objective
    );
    let last = sol.states[1000];
    assert!((last[0] - std::f64::consts::PI).abs() < 1e-6 && last[1].abs() < 1e-6);
}

/// A solve that goes through the restoration phase and returns and ends optimal: hs027 with
/// the exact Hessian and hs100 with L-BFGS, from their published starts. With the
/// exact Hessian the restoration factors the original KKT system with its slack pairs
/// condensed and hands it back; with L-BFGS it analyses its own and the original is analysed
/// again on the return. Either way the iterations after the return must factor and solve
/// with the original system.
#[test]
fn restoration_returns_and_the_solve_ends_optimal() {
    use HessianApproximation::{Exact, LimitedMemory};
    for (number, hessian) in [(27, Exact), (100, LimitedMemory)] {
        let case = find(number).expect("an HS case");
        let mut problem = case.problem();
        let settings = Settings {
            hessian_approximation: hessian,
            ..Settings::default()
        };
        let solution = ipm::solve(&mut *problem, &settings).expect("solves");
        let resto = solution.records.iter().filter(|r| r.restoration).count();
        assert!(
            resto >= 1,
            "hs{number:03} ({hessian:?}) no longer enters restoration: pick another case"
        );
        let last_resto = solution
            .records
            .iter()
            .rposition(|r| r.restoration)
            .expect("a restoration record");
        assert!(
            last_resto + 1 < solution.records.len(),
            "no iteration after the return ({hessian:?})"
        );
        assert_eq!(solution.status, Status::Optimal, "{hessian:?}");
        let f = problem.objective(&solution.x).expect("objective");
        assert!(
            (f - case.f_star).abs() <= case.objective_tolerance(),
            "{hessian:?}"
        );
        assert!(constraint_violation(&mut *problem, &solution.x).expect("violation") <= 1e-6);
    }
}

/// A 200-stage chain (a band KKT matrix) solves to optimality in few iterations.
#[test]
fn sparse_chain_is_solved() {
    let (sol, log) = {
        let mut log = LogWriter::new(Vec::new());
        let sol = ipm::solve_with(
            &mut Chain {
                stages: 200,
                controls_only: false,
            },
            &Settings::default(),
            &mut log,
        )
        .unwrap();
        (sol, String::from_utf8(log.into_inner()).unwrap())
    };
    assert_eq!(sol.status, Status::Optimal, "{log}");
    assert!(sol.constraint_violation < 1e-8);
    assert!(sol.iterations < 30, "{log}");
}
