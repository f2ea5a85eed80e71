//! Property tests of the solver and the factorisation on random problems with known answers.
//!
//! In: seeded random small nonlinear programs that are feasible by construction (a witness
//! point satisfies every constraint strictly or exactly) or infeasible by construction, and
//! random quasi-definite, diagonally dominant indefinite and arbitrary symmetric matrices, also
//! with NaN entries. Out: the solver never calls a feasible convex problem infeasible, never
//! calls an infeasible one optimal, every optimal point passes an independent KKT check at
//! IPOPT's tolerances, the solution does not move when the objective is scaled; the
//! factorisation reports the inertia known by construction, solves with a small residual and
//! never panics. Failing cases are kept in `tests/proptest-regressions/`.

use nalgebra::DMatrix;
use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence, RngAlgorithm, RngSeed};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robust_core::ipm::{self, Settings, Solution, Status};
use robust_core::linalg::{
    FaerLdlt, LinsolveError, Ordering, SymmetricFactorization, SymmetricPattern, Variant,
    pattern_from_entries,
};
use robust_core::nlp::{EvalError, NlpProblem};

const INF: f64 = f64::INFINITY;

/// A fixed seed and a small number of cases, failures saved beside the other regressions.
fn config(cases: u32, file: &'static str) -> Config {
    Config {
        cases,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(2020),
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(file))),
        ..Config::default()
    }
}

// ---------------------------------------------------------------- random programs

/// `min s * (1/2 (x-c)^T H (x-c) + q/4 sum (x_i-c_i)^4)` subject to linear rows
/// `lo <= a^T x <= hi`, balls `lo <= |x - d|^2 <= hi` and variable bounds. With `H` positive
/// definite and only upper bounds on the balls the program is convex.
#[derive(Debug, Clone)]
struct RandomNlp {
    n: usize,
    h: DMatrix<f64>,
    center: Vec<f64>,
    quartic: f64,
    scale: f64,
    linear: Vec<(Vec<f64>, f64, f64)>,
    balls: Vec<(Vec<f64>, f64, f64)>,
    x_lower: Vec<f64>,
    x_upper: Vec<f64>,
    start: Vec<f64>,
}

fn uniform(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng.random_range(lo..hi)
}

fn point(rng: &mut ChaCha8Rng, n: usize, r: f64) -> Vec<f64> {
    (0..n).map(|_| uniform(rng, -r, r)).collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn dist2(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

impl RandomNlp {
    /// The objective part: strictly convex, gradients below IPOPT's scaling threshold of 100
    /// on the region where points are drawn.
    fn objective_only(rng: &mut ChaCha8Rng, n: usize) -> Self {
        let l = DMatrix::from_fn(n, n, |_, _| uniform(rng, -0.7, 0.7));
        let h = &l * l.transpose() + DMatrix::identity(n, n) * uniform(rng, 0.5, 1.5);
        RandomNlp {
            n,
            h,
            center: point(rng, n, 2.0),
            quartic: if rng.random_bool(0.5) {
                uniform(rng, 0.0, 0.3)
            } else {
                0.0
            },
            scale: 1.0,
            linear: Vec::new(),
            balls: Vec::new(),
            x_lower: vec![-INF; n],
            x_upper: vec![INF; n],
            start: point(rng, n, 2.0),
        }
    }

    /// A convex program with a witness `w`: linear equalities hold at `w` exactly, every
    /// inequality and bound holds at `w` with a margin of at least 0.1.
    fn feasible(seed: u64) -> (Self, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = rng.random_range(1..=4usize);
        let mut p = Self::objective_only(&mut rng, n);
        let w = point(&mut rng, n, 2.0);
        for i in 0..n {
            if rng.random_bool(0.5) {
                p.x_lower[i] = w[i] - uniform(&mut rng, 0.1, 2.0);
            }
            if rng.random_bool(0.5) {
                p.x_upper[i] = w[i] + uniform(&mut rng, 0.1, 2.0);
            }
        }
        for _ in 0..rng.random_range(0..n) {
            let a = point(&mut rng, n, 1.0);
            let b = dot(&a, &w);
            p.linear.push((a, b, b));
        }
        for _ in 0..rng.random_range(0..=2) {
            let a = point(&mut rng, n, 1.0);
            let b = dot(&a, &w);
            let lo = if rng.random_bool(0.6) {
                b - uniform(&mut rng, 0.1, 1.0)
            } else {
                -INF
            };
            let hi = if lo == -INF || rng.random_bool(0.4) {
                b + uniform(&mut rng, 0.1, 1.0)
            } else {
                INF
            };
            p.linear.push((a, lo, hi));
        }
        for _ in 0..rng.random_range(0..=2) {
            let d = point(&mut rng, n, 2.0);
            let r2 = dist2(&w, &d) + uniform(&mut rng, 0.1, 1.0);
            p.balls.push((d, -INF, r2));
        }
        (p, w)
    }

    /// A program that no point satisfies, of one of four kinds.
    fn infeasible(seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = rng.random_range(1..=4usize);
        let mut p = Self::objective_only(&mut rng, n);
        let gap = uniform(&mut rng, 0.1, 1.0);
        match rng.random_range(0..4) {
            // a^T x >= b + gap and a^T x <= b.
            0 => {
                let a = point(&mut rng, n, 1.0);
                let b = uniform(&mut rng, -1.0, 1.0);
                p.linear.push((a.clone(), b + gap, INF));
                p.linear.push((a, -INF, b));
            }
            // sum x >= n + gap inside the box [-1, 1]^n.
            1 => {
                p.x_lower = vec![-1.0; n];
                p.x_upper = vec![1.0; n];
                p.linear.push((vec![1.0; n], n as f64 + gap, INF));
            }
            // Two disjoint balls.
            2 => {
                let d = point(&mut rng, n, 2.0);
                let mut e = point(&mut rng, n, 2.0);
                e[0] = d[0] + 2.5;
                let sep = dist2(&d, &e).sqrt();
                let r1 = uniform(&mut rng, 0.2, 0.8) * (sep - gap).max(0.1) / 2.0;
                let r2 = (sep - gap - r1).max(0.05) * uniform(&mut rng, 0.5, 0.99);
                p.balls.push((d, -INF, r1 * r1));
                p.balls.push((e, -INF, r2 * r2));
            }
            // A squared distance equal to a negative number.
            _ => {
                let d = point(&mut rng, n, 2.0);
                p.balls.push((d, -gap, -gap));
            }
        }
        p
    }

    fn m(&self) -> usize {
        self.linear.len() + self.balls.len()
    }

    fn constraint_bounds_of(&self, j: usize) -> (f64, f64) {
        if j < self.linear.len() {
            (self.linear[j].1, self.linear[j].2)
        } else {
            let b = &self.balls[j - self.linear.len()];
            (b.1, b.2)
        }
    }

    fn value(&self, x: &[f64]) -> f64 {
        let d: Vec<f64> = x.iter().zip(&self.center).map(|(a, b)| a - b).collect();
        let dv = nalgebra::DVector::from_column_slice(&d);
        let quad = 0.5 * (dv.transpose() * &self.h * &dv)[(0, 0)];
        let quart: f64 = d.iter().map(|v| v.powi(4)).sum::<f64>() * self.quartic / 4.0;
        self.scale * (quad + quart)
    }

    fn grad(&self, x: &[f64]) -> Vec<f64> {
        let d: Vec<f64> = x.iter().zip(&self.center).map(|(a, b)| a - b).collect();
        let dv = nalgebra::DVector::from_column_slice(&d);
        let hd = &self.h * dv;
        (0..self.n)
            .map(|i| self.scale * (hd[i] + self.quartic * d[i].powi(3)))
            .collect()
    }

    fn cons(&self, x: &[f64]) -> Vec<f64> {
        self.linear
            .iter()
            .map(|(a, _, _)| dot(a, x))
            .chain(self.balls.iter().map(|(d, _, _)| dist2(x, d)))
            .collect()
    }

    /// Dense Jacobian rows.
    fn jac(&self, x: &[f64]) -> Vec<Vec<f64>> {
        self.linear
            .iter()
            .map(|(a, _, _)| a.clone())
            .chain(
                self.balls
                    .iter()
                    .map(|(d, _, _)| x.iter().zip(d).map(|(a, b)| 2.0 * (a - b)).collect()),
            )
            .collect()
    }
}

impl NlpProblem for RandomNlp {
    fn num_variables(&self) -> usize {
        self.n
    }
    fn num_constraints(&self) -> usize {
        self.m()
    }
    fn variable_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        lower.copy_from_slice(&self.x_lower);
        upper.copy_from_slice(&self.x_upper);
    }
    fn constraint_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        for j in 0..self.m() {
            (lower[j], upper[j]) = self.constraint_bounds_of(j);
        }
    }
    fn initial_point(&self, x: &mut [f64]) {
        x.copy_from_slice(&self.start);
    }
    fn jacobian_structure(&self) -> Vec<(usize, usize)> {
        (0..self.m())
            .flat_map(|j| (0..self.n).map(move |i| (j, i)))
            .collect()
    }
    fn hessian_structure(&self) -> Vec<(usize, usize)> {
        (0..self.n)
            .flat_map(|i| (0..=i).map(move |j| (i, j)))
            .collect()
    }
    fn objective(&mut self, x: &[f64]) -> Result<f64, EvalError> {
        Ok(self.value(x))
    }
    fn gradient(&mut self, x: &[f64], grad: &mut [f64]) -> Result<(), EvalError> {
        grad.copy_from_slice(&self.grad(x));
        Ok(())
    }
    fn constraints(&mut self, x: &[f64], c: &mut [f64]) -> Result<(), EvalError> {
        c.copy_from_slice(&self.cons(x));
        Ok(())
    }
    fn jacobian_values(&mut self, x: &[f64], values: &mut [f64]) -> Result<(), EvalError> {
        for (v, e) in values.iter_mut().zip(self.jac(x).into_iter().flatten()) {
            *v = e;
        }
        Ok(())
    }
    fn hessian_values(
        &mut self,
        x: &[f64],
        obj_factor: f64,
        lambda: &[f64],
        values: &mut [f64],
    ) -> Result<(), EvalError> {
        let balls: f64 = lambda[self.linear.len()..].iter().sum();
        let mut k = 0;
        for i in 0..self.n {
            for j in 0..=i {
                let mut v = self.h[(i, j)];
                if i == j {
                    v += 3.0 * self.quartic * (x[i] - self.center[i]).powi(2);
                }
                values[k] = obj_factor * self.scale * v + if i == j { 2.0 * balls } else { 0.0 };
                k += 1;
            }
        }
        Ok(())
    }
}

/// IPOPT's bound relaxation: each finite bound is moved out by `1e-8 max(1, |b|)`.
fn relax(settings: &Settings, b: f64) -> f64 {
    if b.is_finite() {
        settings.bound_relax_factor * b.abs().max(1.0)
    } else {
        0.0
    }
}

/// `max_i sum_j |(hess f + sum_k lambda_k hess c_k)_ij|` at `x`.
fn lagrangian_hessian_norm(p: &RandomNlp, x: &[f64], lambda: &[f64]) -> f64 {
    let mut q = p.clone();
    let mut lower = vec![0.0; p.n * (p.n + 1) / 2];
    q.hessian_values(x, 1.0, lambda, &mut lower)
        .expect("the Hessian evaluates");
    let mut rows = vec![0.0; p.n];
    for (&v, (i, j)) in lower.iter().zip(p.hessian_structure()) {
        rows[i] += v.abs();
        if i != j {
            rows[j] += v.abs();
        }
    }
    rows.into_iter().fold(0.0, f64::max)
}

/// An independent check of the first-order conditions at the returned point with IPOPT's
/// termination test: `max(dual / s_d, violation, complementarity / s_c) <= tol` on the scaled
/// problem, plus signs of the multipliers.
fn assert_kkt(p: &RandomNlp, s: &Solution, settings: &Settings) -> Result<(), TestCaseError> {
    let (n, m) = (p.n, p.m());
    prop_assert_eq!(s.x.len(), n);
    prop_assert_eq!(s.lambda.len(), m);
    prop_assert_eq!(s.z_lower.len(), n);
    prop_assert_eq!(s.z_upper.len(), n);
    let all =
        s.x.iter()
            .chain(&s.lambda)
            .chain(&s.z_lower)
            .chain(&s.z_upper);
    prop_assert!(
        all.clone().all(|v| v.is_finite()),
        "non-finite result {:?}",
        s
    );
    prop_assert!(s.objective.is_finite());
    // IPOPT's gradient-based scaling: the objective is multiplied by `sigma` when its gradient
    // at the start exceeds 100 (the constraints' never do here). The test runs on the scaled
    // problem, whose multipliers are `sigma` times the returned ones.
    let g0 = p.grad(&p.start).iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let max_g = settings.nlp_scaling_max_gradient;
    let sigma = if g0 > max_g { max_g / g0 } else { 1.0 };
    let tol = settings.tol;
    let s_max = 100.0;
    let l1: f64 = all.map(|v| v.abs()).sum::<f64>() - s.x.iter().map(|v| v.abs()).sum::<f64>();
    let s_d = (sigma * l1 / (n + m) as f64).max(s_max) / s_max / sigma;
    let z1: f64 = s.z_lower.iter().chain(&s.z_upper).map(|v| v.abs()).sum();
    let s_c = (sigma * z1 / n as f64).max(s_max) / s_max / sigma;

    // Stationarity: grad f + J^T lambda - z_L + z_U = 0.
    let g = p.grad(&s.x);
    let jac = p.jac(&s.x);
    let mut worst: f64 = 0.0;
    let mut size: f64 = 1.0;
    for i in 0..n {
        let jt: f64 = (0..m).map(|j| jac[j][i] * s.lambda[j]).sum();
        let r = g[i] + jt - s.z_lower[i] + s.z_upper[i];
        worst = worst.max(r.abs());
        size = size.max(g[i].abs()).max(jt.abs());
    }
    // The returned x is projected onto the original bounds (IPOPT's honor_original_bounds),
    // which moves it by at most the bound relaxation from the iterate that passed the test;
    // the residual moves by at most the Lagrangian Hessian's norm times that.
    let moved = (0..n)
        .map(|i| relax(settings, p.x_lower[i]).max(relax(settings, p.x_upper[i])))
        .fold(0.0f64, f64::max);
    let allowed = tol * s_d + lagrangian_hessian_norm(p, &s.x, &s.lambda) * moved + 1e-13 * size;
    prop_assert!(worst <= allowed, "dual residual {worst:e} > {allowed:e}");

    // The reported objective is f at the iterate before the projection.
    let slope: f64 = g.iter().map(|v| v.abs()).sum();
    let f = p.value(&s.x);
    prop_assert!(
        (s.objective - f).abs() <= slope * moved + 1e-12 * (1.0 + f.abs()),
        "reported objective {} but f(x) = {f}",
        s.objective
    );

    // Primal feasibility, against the relaxed bounds.
    let c = p.cons(&s.x);
    for j in 0..m {
        let (lo, hi) = p.constraint_bounds_of(j);
        let viol = (lo - c[j]).max(c[j] - hi).max(0.0);
        let row: f64 = jac[j].iter().map(|v| v.abs()).sum();
        let allowed = tol + relax(settings, lo).max(relax(settings, hi)) + row * moved;
        prop_assert!(viol <= allowed, "constraint {j}: violation {viol:e}");
        // Sign and complementarity: lambda > 0 pushes against the upper side.
        let (side, gap) = if s.lambda[j] > 0.0 {
            (hi, hi - c[j])
        } else {
            (lo, c[j] - lo)
        };
        if lo != hi {
            let slack = tol * s_d;
            prop_assert!(
                side.is_finite() || s.lambda[j].abs() <= slack,
                "constraint {j}: multiplier {} pushes against an absent bound",
                s.lambda[j]
            );
            if side.is_finite() {
                let compl = s.lambda[j].abs() * gap.max(0.0);
                let allowed = tol * s_c + s.lambda[j].abs() * (allowed + relax(settings, side));
                prop_assert!(
                    compl <= allowed,
                    "constraint {j}: complementarity {compl:e}"
                );
            }
        }
    }
    for i in 0..n {
        for (bound, z, dist) in [
            (p.x_lower[i], s.z_lower[i], s.x[i] - p.x_lower[i]),
            (p.x_upper[i], s.z_upper[i], p.x_upper[i] - s.x[i]),
        ] {
            prop_assert!(z >= 0.0, "negative bound multiplier {z}");
            if bound.is_finite() {
                prop_assert!(
                    dist >= -relax(settings, bound),
                    "bound {i} violated by {dist:e}"
                );
                let compl = z * dist.max(0.0);
                prop_assert!(
                    compl <= tol * s_c + z * relax(settings, bound),
                    "bound {i}: complementarity {compl:e}"
                );
            } else {
                prop_assert_eq!(z, 0.0, "multiplier of an absent bound");
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(config(256, "proptest-regressions/properties.txt"))]

    #[test]
    fn feasible_convex_programs_solve_to_a_kkt_point(seed in any::<u64>()) {
        let (mut p, w) = RandomNlp::feasible(seed);
        // The witness really is feasible, and no gradient triggers IPOPT's NLP scaling.
        for (j, c) in p.cons(&w).iter().enumerate() {
            let (lo, hi) = p.constraint_bounds_of(j);
            prop_assert!(lo - 1e-12 <= *c && *c <= hi + 1e-12);
        }
        prop_assert!(p.grad(&p.start).iter().all(|g| g.abs() < 100.0));
        prop_assert!(p.jac(&p.start).iter().flatten().all(|g| g.abs() < 100.0));
        let settings = Settings::default();
        let s = ipm::solve(&mut p, &settings).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_ne!(s.status, Status::InfeasibleProblemDetected);
        prop_assert_eq!(s.status, Status::Optimal, "{}", s.message);
        assert_kkt(&p, &s, &settings)?;
    }

    #[test]
    fn infeasible_programs_are_never_reported_optimal(seed in any::<u64>()) {
        let mut p = RandomNlp::infeasible(seed);
        let s = ipm::solve(&mut p, &Settings::default())
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert!(!s.status.is_success(), "status {:?} at {:?}", s.status, s.x);
        // The status comes with the last iterate, finite and of the right size.
        prop_assert_eq!(s.x.len(), p.n);
        prop_assert!(s.x.iter().all(|v| v.is_finite()), "{:?}", s.x);
    }

    #[test]
    fn scaling_the_objective_does_not_move_the_solution(
        seed in any::<u64>(),
        log_factor in -1.0f64..2.0,
    ) {
        let (mut p, _) = RandomNlp::feasible(seed);
        let settings = Settings::default();
        let a = ipm::solve(&mut p, &settings).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let factor = 10f64.powf(log_factor);
        let mut q = p.clone();
        q.scale = factor;
        let b = ipm::solve(&mut q, &settings).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(a.status, Status::Optimal);
        prop_assert_eq!(b.status, Status::Optimal);
        assert_kkt(&q, &b, &settings)?;
        // Both points meet the KKT conditions to 1e-8 in their own scaling; with the strong
        // convexity of f (modulus >= 0.5) and factors >= 0.1 that pins x far below 1e-6.
        let size = a.x.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        let moved = a.x.iter().zip(&b.x).fold(0.0f64, |m, (u, v)| m.max((u - v).abs()));
        prop_assert!(moved <= 1e-6 * size, "x moved by {moved:e} (factor {factor})");
    }
}

// ---------------------------------------------------------------- factorisation

/// A symmetric matrix as `(row, col, value)` entries of the lower triangle, and its dense form.
struct Sym {
    dim: usize,
    entries: Vec<(usize, usize, f64)>,
}

impl Sym {
    fn dense(&self) -> DMatrix<f64> {
        let mut a = DMatrix::zeros(self.dim, self.dim);
        for &(i, j, v) in &self.entries {
            a[(i, j)] += v;
            if i != j {
                a[(j, i)] += v;
            }
        }
        a
    }

    fn pattern(&self) -> (SymmetricPattern, Vec<f64>) {
        let pairs: Vec<(usize, usize)> = self.entries.iter().map(|&(i, j, _)| (i, j)).collect();
        let (pattern, slot) = pattern_from_entries(self.dim, &pairs).expect("valid entries");
        let mut values = vec![0.0; pattern.nnz()];
        for (k, &(_, _, v)) in self.entries.iter().enumerate() {
            values[slot[k]] += v;
        }
        (pattern, values)
    }

    /// `[H J^T; J -D]` with `H` and `D` positive definite: inertia `(n, m, 0)` for any `J`.
    fn quasi_definite(rng: &mut ChaCha8Rng, n: usize, m: usize) -> Self {
        // H positive definite by diagonal dominance.
        let (h, _) = Self::dominant_with(rng, n, |_| true);
        let mut entries = h.entries;
        for r in 0..m {
            for j in 0..n {
                if rng.random_bool(0.4) {
                    entries.push((n + r, j, uniform(rng, -2.0, 2.0)));
                }
            }
            entries.push((n + r, n + r, -10f64.powf(uniform(rng, -4.0, 0.0))));
        }
        Sym {
            dim: n + m,
            entries,
        }
    }

    /// Strictly diagonally dominant with diagonal signs drawn at random: by Gershgorin and
    /// continuity its inertia is the count of the diagonal's signs.
    fn dominant(rng: &mut ChaCha8Rng, dim: usize) -> (Self, usize) {
        Self::dominant_with(rng, dim, |rng| rng.random_bool(0.5))
    }

    /// Strictly diagonally dominant; `positive` draws each diagonal entry's sign.
    fn dominant_with(
        rng: &mut ChaCha8Rng,
        dim: usize,
        positive: impl Fn(&mut ChaCha8Rng) -> bool,
    ) -> (Self, usize) {
        let mut off = vec![vec![0.0; dim]; dim];
        for i in 0..dim {
            for j in 0..i {
                if rng.random_bool(0.35) {
                    let v = uniform(rng, -1.0, 1.0);
                    off[i][j] = v;
                    off[j][i] = v;
                }
            }
        }
        let mut entries = Vec::new();
        let mut count = 0;
        for i in 0..dim {
            for j in 0..i {
                if off[i][j] != 0.0 {
                    entries.push((i, j, off[i][j]));
                }
            }
            let radius: f64 = off[i].iter().map(|v| v.abs()).sum();
            let d = radius + uniform(rng, 0.1, 3.0);
            let sign = if positive(rng) { 1.0 } else { -1.0 };
            count += usize::from(sign > 0.0);
            entries.push((i, i, sign * d));
        }
        (Sym { dim, entries }, count)
    }
}

/// Factors `sym` with every variant and the given ordering; checks the inertia against
/// `expected` (positive, negative) and the residual of a solve.
fn check_factorization(
    sym: &Sym,
    ordering: &Ordering,
    expected: (usize, usize),
) -> Result<(), TestCaseError> {
    let (pattern, values) = sym.pattern();
    let a = sym.dense();
    for variant in [Variant::Auto, Variant::Simplicial, Variant::Supernodal] {
        let mut f = FaerLdlt::with_variant(variant);
        f.analyze(&pattern, ordering)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        let inertia = f
            .factor(&values)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!(
            (inertia.positive, inertia.negative, inertia.zero),
            (expected.0, expected.1, 0),
            "{:?}",
            variant
        );
        let b: Vec<f64> = (0..sym.dim).map(|i| (1.3 * i as f64).cos()).collect();
        let mut x = b.clone();
        f.solve_in_place(&mut x)
            .map_err(|e| TestCaseError::fail(e.to_string()))?;
        let xv = nalgebra::DVector::from_column_slice(&x);
        let r = &a * &xv - nalgebra::DVector::from_column_slice(&b);
        // Backward error of a stable factorisation: a modest multiple of machine epsilon.
        let scale = a.abs().row_sum().max() * xv.amax() + 1.0;
        prop_assert!(
            r.amax() <= 1e-12 * scale,
            "residual {:e} (scale {scale:e})",
            r.amax()
        );
    }
    Ok(())
}

proptest! {
    #![proptest_config(config(128, "proptest-regressions/properties.txt"))]

    #[test]
    fn quasi_definite_matrices_have_inertia_n_m(seed in any::<u64>(), natural in any::<bool>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = rng.random_range(1..30usize);
        let m = rng.random_range(0..=n);
        let sym = Sym::quasi_definite(&mut rng, n, m);
        let ordering = if natural { Ordering::Natural } else { Ordering::Amd };
        check_factorization(&sym, &ordering, (n, m))?;
    }

    #[test]
    fn diagonally_dominant_indefinite_matrices_have_the_diagonal_inertia(seed in any::<u64>()) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dim = rng.random_range(1..40usize);
        let (sym, positive) = Sym::dominant(&mut rng, dim);
        // The oracle agrees with the eigenvalues.
        let eig = sym.dense().symmetric_eigen().eigenvalues;
        prop_assert_eq!(eig.iter().filter(|&&v| v > 0.0).count(), positive);
        check_factorization(&sym, &Ordering::Amd, (positive, dim - positive))?;
    }

    #[test]
    fn arbitrary_symmetric_matrices_never_panic(seed in any::<u64>()) {
        // No structure at all: singular, badly scaled or needing pivoting. Whatever the
        // factorisation says must be consistent; a solve is refused after a zero pivot.
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dim = rng.random_range(1..20usize);
        let mut entries = Vec::new();
        for i in 0..dim {
            for j in 0..=i {
                if rng.random_bool(0.4) {
                    let v = match rng.random_range(0..4) {
                        0 => 0.0,
                        1 => uniform(&mut rng, -1e8, 1e8),
                        _ => uniform(&mut rng, -1.0, 1.0),
                    };
                    entries.push((i, j, v));
                }
            }
        }
        let sym = Sym { dim, entries };
        let (pattern, values) = sym.pattern();
        let mut f = FaerLdlt::new();
        f.analyze(&pattern, &Ordering::Amd).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let inertia = f.factor(&values).map_err(|e| TestCaseError::fail(e.to_string()))?;
        let mut rhs = vec![1.0; dim];
        if inertia.zero == 0 {
            prop_assert_eq!(inertia.positive + inertia.negative, dim);
            prop_assert!(f.solve_in_place(&mut rhs).is_ok());
        } else {
            prop_assert_eq!(f.solve_in_place(&mut rhs), Err(LinsolveError::NotFactored));
        }
    }

    #[test]
    fn non_finite_entries_are_reported_and_the_solver_recovers(
        seed in any::<u64>(),
        which in 0usize..3,
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = rng.random_range(1..15usize);
        let m = rng.random_range(0..=n);
        let sym = Sym::quasi_definite(&mut rng, n, m);
        let (pattern, values) = sym.pattern();
        let mut bad = values.clone();
        let index = rng.random_range(0..bad.len());
        bad[index] = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY][which];
        let mut f = FaerLdlt::new();
        f.analyze(&pattern, &Ordering::Amd).map_err(|e| TestCaseError::fail(e.to_string()))?;
        match f.factor(&bad) {
            Err(LinsolveError::NonFinite { index: i, col }) => {
                prop_assert_eq!(i, index);
                prop_assert!(pattern.col_ptr[col] <= i && i < pattern.col_ptr[col + 1]);
            }
            other => prop_assert!(false, "expected a non-finite error, got {:?}", other),
        }
        let mut rhs = vec![1.0; n + m];
        prop_assert_eq!(f.solve_in_place(&mut rhs), Err(LinsolveError::NotFactored));
        // The same solver factors good values afterwards.
        let inertia = f.factor(&values).map_err(|e| TestCaseError::fail(e.to_string()))?;
        prop_assert_eq!((inertia.positive, inertia.negative, inertia.zero), (n, m, 0));
        prop_assert!(f.solve_in_place(&mut rhs).is_ok());
    }

    #[test]
    fn arbitrary_patterns_are_validated_without_panic(
        framed in any::<bool>(),
        n in 0usize..6,
        inner in proptest::collection::vec(0usize..12, 0..8),
        row_idx in proptest::collection::vec(0usize..8, 0..12),
    ) {
        // Half the patterns pass the framing checks (length n + 1, first 0, last nnz), so that
        // the per-column checks are reached.
        let (n, col_ptr) = if framed {
            let mut c = vec![0];
            c.extend(&inner);
            c.push(row_idx.len());
            (inner.len() + 1, c)
        } else {
            (n, inner)
        };
        let pattern = SymmetricPattern { n, col_ptr, row_idx };
        if pattern.validate().is_ok() {
            // A valid pattern can be analysed and factored with a dominant diagonal.
            let mut f = FaerLdlt::new();
            prop_assert!(f.analyze(&pattern, &Ordering::Amd).is_ok());
            let mut values = vec![0.0; pattern.nnz()];
            let mut has_diagonal = vec![false; n];
            for j in 0..n {
                for k in pattern.col_ptr[j]..pattern.col_ptr[j + 1] {
                    if pattern.row_idx[k] == j {
                        values[k] = 100.0;
                        has_diagonal[j] = true;
                    } else {
                        values[k] = 1.0;
                    }
                }
            }
            let inertia = f.factor(&values).map_err(|e| TestCaseError::fail(e.to_string()))?;
            if has_diagonal.iter().all(|&d| d) {
                prop_assert_eq!((inertia.positive, inertia.zero), (n, 0));
            }
        }
    }

    #[test]
    fn custom_orderings_are_checked_without_panic(
        dim in 1usize..8,
        perm in proptest::collection::vec(0usize..10, 0..10),
    ) {
        let mut rng = ChaCha8Rng::seed_from_u64(dim as u64);
        let sym = Sym::quasi_definite(&mut rng, dim, 0);
        let (pattern, values) = sym.pattern();
        let mut f = FaerLdlt::new();
        let mut sorted = perm.clone();
        sorted.sort_unstable();
        let is_permutation = sorted == (0..dim).collect::<Vec<_>>();
        match f.analyze(&pattern, &Ordering::Custom(perm)) {
            Ok(()) => {
                prop_assert!(is_permutation);
                let inertia = f.factor(&values).map_err(|e| TestCaseError::fail(e.to_string()))?;
                prop_assert_eq!((inertia.positive, inertia.zero), (dim, 0));
            }
            Err(e) => {
                prop_assert!(!is_permutation);
                prop_assert!(matches!(e, LinsolveError::InvalidOrdering(_)), "{}", e);
            }
        }
    }
}
