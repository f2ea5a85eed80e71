//! The propagated robust form and the input margins: the transcribed NLP's gradient, Jacobian
//! and exact Lagrangian Hessian against central differences (propagation rows, margin rows, with
//! the paper's forms and the propagated one, for models with 2, 4 and 6 states), the start
//! satisfying the propagation, and the two optima of the paper's pendulum against the reference
//! solves (IPOPT 3.14, exact Hessian).

use nalgebra::{DMatrix, SMatrix};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robust_core::Model;
use robust_core::ipm::{Settings, Silent, Status};
use robust_core::nlp::NlpProblem;
use robust_core::sim::NoiseModel;
use robust_core::transcription::{
    HessianMode, RobustForm, Scenario, TrajectoryProblem, Weight, propagated, solve_trajectory,
};
use robust_models::{CartPole, Pendulum, PlanarQuadrotor};

/// A short scenario with the given form, noise on every state and margin `kappa`.
fn small_scenario(nx: usize, nu: usize, form: RobustForm, kappa: f64) -> Scenario {
    let mut sc = Scenario::new(3, 0.05, vec![0.1; nx], vec![0.5; nx]);
    sc.terminal_constraint = true;
    sc.cost.q = Some(Weight::Diagonal(vec![1.0; nx]));
    sc.cost.r = Some(Weight::Diagonal(vec![0.1; nu]));
    sc.robust.form = form;
    sc.robust.alpha = 2.0;
    sc.robust.s = Some(Weight::Diagonal((0..nx).map(|i| 1.0 + i as f64).collect()));
    let mut p = vec![vec![0.0; nx]; nx];
    for (i, row) in p.iter_mut().enumerate() {
        row[i] = 1.0 + 0.5 * i as f64;
    }
    p[0][1] = 0.2;
    p[1][0] = 0.2;
    sc.robust.p = Some(Weight::Full(p));
    sc.robust.margin = kappa;
    sc.bounds.control_lower = Some(vec![-3.0; nu]);
    sc.bounds.control_upper = Some(vec![3.0; nu]);
    sc.noise = NoiseModel::Uniform {
        half_width: (0..nx).map(|i| 0.1 + 0.05 * i as f64).collect(),
    };
    sc.hessian = HessianMode::Exact;
    sc
}

/// Gradient, Jacobian and Lagrangian Hessian against central differences at the point `x`
/// with random multipliers.
fn check_derivatives<P: NlpProblem>(nlp: &mut P, x: Vec<f64>, rng: &mut ChaCha8Rng, what: &str) {
    let n = nlp.num_variables();
    let m = nlp.num_constraints();
    let lambda: Vec<f64> = (0..m).map(|_| rng.random_range(-1.0..1.0)).collect();
    let sigma = 0.7;
    let h = 1e-6;
    let mut grad = vec![0.0; n];
    nlp.gradient(&x, &mut grad).expect("gradient");
    let jac_s = nlp.jacobian_structure();
    let mut seen = std::collections::HashSet::new();
    assert!(
        jac_s.iter().all(|e| seen.insert(*e) && e.0 < m && e.1 < n),
        "{what}: Jacobian structure has a duplicate or out-of-range entry"
    );
    let mut jac_v = vec![0.0; jac_s.len()];
    nlp.jacobian_values(&x, &mut jac_v).expect("jacobian");
    let mut jac = DMatrix::<f64>::zeros(m, n);
    for (&(r, c), v) in jac_s.iter().zip(&jac_v) {
        jac[(r, c)] += v;
    }
    let lag_grad = |nlp: &mut P, x: &[f64]| -> Vec<f64> {
        let mut g = vec![0.0; n];
        nlp.gradient(x, &mut g).expect("gradient");
        let mut v = vec![0.0; jac_s.len()];
        nlp.jacobian_values(x, &mut v).expect("jacobian");
        for gi in g.iter_mut() {
            *gi *= sigma;
        }
        for (&(r, c), val) in jac_s.iter().zip(&v) {
            g[c] += lambda[r] * val;
        }
        g
    };
    let hess_s = nlp.hessian_structure();
    let mut seen = std::collections::HashSet::new();
    assert!(
        hess_s
            .iter()
            .all(|e| e.0 >= e.1 && e.0 < n && seen.insert(*e)),
        "{what}: Hessian structure not lower, unique and in range"
    );
    let mut hess_v = vec![0.0; hess_s.len()];
    nlp.hessian_values(&x, sigma, &lambda, &mut hess_v)
        .expect("hessian");
    let mut hess = DMatrix::<f64>::zeros(n, n);
    for (&(r, c), v) in hess_s.iter().zip(&hess_v) {
        hess[(r, c)] += v;
        if r != c {
            hess[(c, r)] += v;
        }
    }
    for i in 0..n {
        let mut xp = x.clone();
        let mut xm = x.clone();
        xp[i] += h;
        xm[i] -= h;
        let fd = (nlp.objective(&xp).expect("f") - nlp.objective(&xm).expect("f")) / (2.0 * h);
        assert!(
            (grad[i] - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
            "{what}: gradient[{i}] {} vs {fd}",
            grad[i]
        );
        let mut cp = vec![0.0; m];
        let mut cm = vec![0.0; m];
        nlp.constraints(&xp, &mut cp).expect("c");
        nlp.constraints(&xm, &mut cm).expect("c");
        for r in 0..m {
            let fd = (cp[r] - cm[r]) / (2.0 * h);
            assert!(
                (jac[(r, i)] - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                "{what}: jacobian[{r},{i}] {} vs {fd}",
                jac[(r, i)]
            );
        }
        let gp = lag_grad(nlp, &xp);
        let gm = lag_grad(nlp, &xm);
        for r in 0..n {
            let fd = (gp[r] - gm[r]) / (2.0 * h);
            assert!(
                (hess[(r, i)] - fd).abs() <= 1e-5 * (1.0 + fd.abs()),
                "{what}: hessian[{r},{i}] {} vs {fd}",
                hess[(r, i)]
            );
        }
    }
}

fn check_model<M: Model<NX, NU>, const NX: usize, const NU: usize>(model: M, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for (form, kappa) in [
        (RobustForm::Propagated, 0.0),
        (RobustForm::Propagated, 0.7),
        (RobustForm::Objective, 0.7),
        (RobustForm::Epigraph, 0.7),
    ] {
        let sc = small_scenario(NX, NU, form, kappa);
        let res = sc.resolve::<NX, NU>(M::info()).expect("valid scenario");
        let mut nlp = TrajectoryProblem::new(model.clone(), res);
        let mut x: Vec<f64> = (0..nlp.num_variables())
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        // Random positive definite ellipsoids, so that the margins' spreads are real.
        for k in 1..=3 {
            if let Some(i) = nlp.ellipsoid_index(k) {
                let a = SMatrix::<f64, NX, NX>::from_fn(|_, _| rng.random_range(-1.0..1.0));
                let e = a * a.transpose() + SMatrix::identity() * 0.5;
                propagated::pack(&e, &mut x[i..i + propagated::packed_len(NX)]);
            }
        }
        check_derivatives(&mut nlp, x, &mut rng, &format!("{form:?}, kappa {kappa}"));
    }
}

#[test]
fn pendulum_derivatives_match_differences() {
    check_model(Pendulum::default(), 1);
}

#[test]
fn cart_pole_derivatives_match_differences() {
    check_model(CartPole::default(), 2);
}

#[test]
fn planar_quadrotor_derivatives_match_differences() {
    check_model(PlanarQuadrotor::default(), 3);
}

/// The propagated form's variables: `E_k` after `u_{k-1}`, `N` of them; each starts at
/// `Sigma_w` (positive definite), and the diagonal entries of every `E_k` are bounded below by
/// zero, the off-diagonal ones are free.
#[test]
fn layout_start_and_bounds() {
    let sc = small_scenario(4, 1, RobustForm::Propagated, 0.0);
    let res = sc.resolve::<4, 1>(CartPole::info()).expect("valid");
    let sigma_w = res.sigma_w;
    let nlp = TrajectoryProblem::new(CartPole::default(), res);
    // 3 stages of (4 + 1 + 10), x_N, W.
    assert_eq!(nlp.num_variables(), 3 * 15 + 4 + 4);
    assert_eq!(nlp.ellipsoid_index(1), Some(5));
    assert_eq!(nlp.state_index(1), 15);
    assert_eq!(nlp.ellipsoid_index(0), None);
    let mut x = vec![0.0; nlp.num_variables()];
    nlp.initial_point(&mut x);
    let n = nlp.num_variables();
    let (mut lower, mut upper) = (vec![0.0; n], vec![0.0; n]);
    nlp.variable_bounds(&mut lower, &mut upper);
    let pairs = propagated::packed_pairs(4);
    for k in 1..=3 {
        let e = nlp.ellipsoid(&x, k).expect("an ellipsoid variable");
        assert_eq!(e, sigma_w, "E_{k} starts at Sigma_w");
        let i = nlp.ellipsoid_index(k).expect("index");
        for (p, &(a, b)) in pairs.iter().enumerate() {
            let want = if a == b { 0.0 } else { f64::NEG_INFINITY };
            assert_eq!(lower[i + p], want, "E_{k} entry ({a}, {b})");
            assert_eq!(upper[i + p], f64::INFINITY);
        }
    }
    assert!(sigma_w.symmetric_eigen().eigenvalues.min() > 0.0);
}

/// A margin with the form off is refused, and so is a negative one.
#[test]
fn invalid_margins_are_refused() {
    let mut sc = small_scenario(2, 1, RobustForm::Off, 0.5);
    assert!(sc.resolve::<2, 1>(Pendulum::info()).is_err());
    sc.robust.form = RobustForm::Propagated;
    sc.robust.margin = -1.0;
    assert!(sc.resolve::<2, 1>(Pendulum::info()).is_err());
    sc.robust.margin = f64::NAN;
    assert!(sc.resolve::<2, 1>(Pendulum::info()).is_err());
}

fn paper_pendulum(kappa: f64) -> Scenario {
    let mut sc = robust_models::scenarios::default_scenario("pendulum").expect("pendulum");
    sc.robust.form = RobustForm::Propagated;
    sc.robust.margin = kappa;
    sc
}

/// Solves `sc` and checks the optimum, the traces, the margins, and that the solve took at
/// most `max_iterations` iterations.
fn assert_optimum(sc: &Scenario, objective: f64, w: [f64; 2], max_iterations: usize) {
    let sol = solve_trajectory(&Pendulum::default(), sc, &Settings::default(), &mut Silent)
        .expect("valid scenario");
    assert_eq!(sol.status, Status::Optimal, "{}", sol.ipm.message);
    assert!(
        sol.ipm.iterations <= max_iterations,
        "{} iterations, more than {max_iterations}",
        sol.ipm.iterations
    );
    let rel = (sol.objective - objective).abs() / objective;
    assert!(
        rel <= 1e-6,
        "objective {} vs {objective} (relative {rel:e})",
        sol.objective
    );
    for (i, wi) in w.iter().enumerate() {
        assert!(
            (sol.gain[(0, i)] - wi).abs() <= 1e-4,
            "W[{i}] {} vs {wi}",
            sol.gain[(0, i)]
        );
    }
    let traces = sol.traces.as_ref().expect("traces of the propagated form");
    assert_eq!(traces.len(), sc.horizon);
    // alpha * sum tr(P E_k) is part of the objective, and every E_k is at least Sigma_w.
    let sigma_trace = 0.2 * 0.2 / 3.0 + 0.05 * 0.05 / 3.0;
    assert!(traces.iter().all(|t| *t >= sigma_trace));
    assert!(10.0 * traces.iter().sum::<f64>() < sol.objective);
    match &sol.margins {
        Some(margins) => {
            assert!(sc.robust.margin > 0.0);
            let tight = sol
                .controls
                .iter()
                .zip(margins)
                .map(|(u, m)| u[0].abs() + m[0])
                .fold(f64::NEG_INFINITY, f64::max);
            // The tightened controls stay inside |u| <= 1.7 and reach it (the margin binds).
            assert!(
                (1.7 - 1e-4..=1.7 + 1e-7).contains(&tight),
                "max |u| + margin {tight}"
            );
        }
        None => assert_eq!(sc.robust.margin, 0.0),
    }
}

/// The paper's pendulum with the propagated term: IPOPT 3.14 (exact Hessian) reaches
/// 1451.992158 with W = [-9.50512, -11.42843]. 111 iterations (1329 before the diagonal of E_k
/// was bounded and the ellipsoids started at Sigma_w): at most 150.
#[test]
fn paper_pendulum_propagated_optimum() {
    assert_optimum(
        &paper_pendulum(0.0),
        1451.992158,
        [-9.50512, -11.42843],
        150,
    );
}

/// With the input margin kappa = 0.5: IPOPT 3.14 reaches 3883.658091 with
/// W = [-0.26011, -0.91932]. 136 iterations: at most 180.
#[test]
fn paper_pendulum_margin_optimum() {
    assert_optimum(&paper_pendulum(0.5), 3883.658091, [-0.26011, -0.91932], 180);
}

/// The Gauss-Newton Hessian of the propagation (no third derivatives of the dynamics) reaches
/// the same optimum: 126 iterations (it ended restoration_failed at objective -1e7 while the
/// diagonal of E_k was free to go negative): at most 170.
#[test]
fn paper_pendulum_propagated_gauss_newton_optimum() {
    let mut sc = paper_pendulum(0.0);
    sc.hessian = HessianMode::GaussNewton;
    assert_optimum(&sc, 1451.992158, [-9.50512, -11.42843], 170);
}
