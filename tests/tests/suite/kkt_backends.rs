//! The band KKT factorisation against faer on the transcription's own KKT matrices, and in a
//! full solve.
//!
//! In: KKT matrices of real transcriptions (every robust form of the pendulum with a path
//! constraint, the cart-pole) at random points, with barrier diagonals and regularisations of
//! the sizes the solver uses; the paper's pendulum. Out: the band backend's inertia equals
//! faer's and a dense eigenvalue oracle's, its refined residuals are at round-off, and the
//! pendulum solved with it reaches faer's optimum.

use robust_core::ipm::kkt::{KktOptions, KktShape, KktSystem, KktValues, Refinement};
use robust_core::linalg::{AUTO_BAND_MIN_DIM, LinearSolver};
use robust_core::transcription::NoCost;
use robust_tests::kkt::{Ellipse, RealKkt, real_kkt, trajectory_pattern};

fn pendulum_problem(
    form: robust_core::transcription::RobustForm,
    horizon: usize,
) -> robust_core::transcription::TrajectoryProblem<robust_models::Pendulum, 2, 1, NoCost, Ellipse> {
    use robust_core::Model;
    let mut sc = robust_models::scenarios::default_scenario("pendulum").expect("registered");
    sc.horizon = horizon;
    sc.robust.form = form;
    sc.robust.eps = Some(robust_core::transcription::Eps::Constant(0.5));
    // Margins add the input-margin rows of the propagated form (and a coupling of u_k to W).
    if form != robust_core::transcription::RobustForm::Off {
        sc.robust.margin = 1.0;
    }
    // The ellipsoids start at Sigma_w: unit noise keeps them positive definite under the random
    // perturbation of real_kkt, where the margins' square roots are defined.
    sc.noise = robust_core::sim::NoiseModel::Gaussian {
        variance: vec![1.0, 1.0],
    };
    let res = sc
        .resolve::<2, 1>(robust_models::Pendulum::info())
        .expect("valid scenario");
    robust_core::transcription::TrajectoryProblem::with_extras(
        robust_models::Pendulum::default(),
        res,
        NoCost,
        Ellipse,
    )
}

/// Inertia (against faer, and a dense eigenvalue oracle) and refined residuals of the band
/// factorisation on KKT matrices of the transcription: every robust form, a path constraint
/// on every stage, and the cart-pole (4 states) with its default scenario.
#[test]
fn band_backend_matches_faer_on_transcription_kkt_matrices() {
    use robust_core::Model;
    use robust_core::transcription::RobustForm;
    let mut cases: Vec<(String, RealKkt)> = Vec::new();
    for form in [
        RobustForm::Objective,
        RobustForm::Constraint,
        RobustForm::Epigraph,
        RobustForm::Propagated,
        RobustForm::Off,
    ] {
        let mut nlp = pendulum_problem(form, 20);
        cases.push((format!("pendulum {form:?}"), real_kkt(&mut nlp, 1)));
    }
    let mut sc = robust_models::scenarios::default_scenario("cart-pole").expect("registered");
    sc.horizon = 12;
    let res = sc
        .resolve::<4, 1>(robust_models::CartPole::info())
        .expect("valid scenario");
    let mut nlp =
        robust_core::transcription::TrajectoryProblem::new(robust_models::CartPole::default(), res);
    cases.push(("cart-pole".into(), real_kkt(&mut nlp, 2)));
    let refine = Refinement {
        min_steps: 1,
        max_steps: 10,
        residual_ratio_max: 1e-12,
    };
    for (name, kkt) in &cases {
        for (dw, sigma) in [(0.0, 1e-2), (1.0, 1.0), (1e-4, 1e2)] {
            let diag: Vec<f64> = (0..kkt.n).map(|i| sigma * (1.0 + (i % 7) as f64)).collect();
            let values = KktValues {
                hessian: &kkt.hv,
                diagonal: &diag,
                jacobian: &kkt.jv,
                delta_w: dw,
                delta_c: 1e-8,
                low_rank: None,
            };
            let mut results = Vec::new();
            for solver in [LinearSolver::Faer, LinearSolver::Banded] {
                let mut k = kkt.system(solver).expect("analysis");
                assert_eq!(k.linear_solver(), solver, "{name}: {:?}", k.fallback());
                k.assemble(&values).expect("assembly");
                let inertia = k.factor().expect("factor");
                let mut rhs: Vec<f64> = (0..k.dim()).map(|i| (0.37 * i as f64).sin()).collect();
                let complete = inertia.positive + inertia.negative == k.dim();
                let report = (inertia.zero == 0 && complete)
                    .then(|| k.solve(&mut rhs, refine).expect("solve"));
                results.push((inertia, report, k.fill()));
            }
            let (faer, band) = (&results[0], &results[1]);
            if band.0.zero == 0 && band.0.positive + band.0.negative < kkt.n + kkt.m {
                // Stopped early: the band saw more negative pivots than the constraint rows
                // allow, a claim about the whole matrix that faer's inertia must bear out.
                assert!(
                    faer.0.negative > kkt.m,
                    "{name}, delta_w {dw}: stopped at {:?}, faer {:?}",
                    band.0,
                    faer.0
                );
                assert!(band.0.negative > 0, "{name}");
            } else {
                assert_eq!(faer.0, band.0, "{name}, delta_w {dw}: inertia");
            }
            if let Some(report) = band.1 {
                assert!(
                    report.residual_ratio <= 1e-12,
                    "{name}: residual {:e}",
                    report.residual_ratio
                );
            }
            // The oracle: eigenvalues of the dense matrix.
            let k = kkt.system(LinearSolver::Auto).expect("analysis");
            let dim = k.dim();
            let mut dense = nalgebra::DMatrix::<f64>::zeros(dim, dim);
            let mut k = k;
            k.assemble(&values).expect("assembly");
            let (pattern, stored) = k.matrix();
            for j in 0..dim {
                for p in pattern.col_ptr[j]..pattern.col_ptr[j + 1] {
                    let i = pattern.row_idx[p];
                    dense[(i, j)] = stored[p];
                    dense[(j, i)] = stored[p];
                }
            }
            let eig = dense.symmetric_eigen();
            let pos = eig.eigenvalues.iter().filter(|&&v| v > 0.0).count();
            if faer.0.zero == 0 {
                assert_eq!(
                    (faer.0.positive, faer.0.negative),
                    (pos, dim - pos),
                    "{name}"
                );
            }
        }
    }
}

/// The pendulum of the paper solved with the band factorisation reaches faer's optimum.
#[test]
fn band_backend_solves_the_pendulum_to_the_same_optimum() {
    use robust_core::ipm::{Settings, Silent, Status};
    let sc = robust_models::scenarios::default_scenario("pendulum").expect("registered");
    let model = robust_models::Pendulum::default();
    let mut objectives = Vec::new();
    for solver in [LinearSolver::Faer, LinearSolver::Banded] {
        let settings = Settings {
            linear_solver: solver,
            ..Settings::default()
        };
        let sol = robust_core::transcription::solve_trajectory(&model, &sc, &settings, &mut Silent)
            .expect("solve");
        assert_eq!(sol.ipm.status, Status::Optimal, "{solver:?}");
        objectives.push(sol.ipm.objective);
    }
    let rel = (objectives[0] - objectives[1]).abs() / objectives[0].abs();
    assert!(
        rel <= 1e-8,
        "objectives {objectives:?}, relative difference {rel:e}"
    );
}

/// A low-rank block (L-BFGS) is a border of `r` dense rows: the band path takes it.
#[test]
fn band_backend_takes_the_low_rank_block() {
    let (n, m, hess, jac) = trajectory_pattern(50);
    let mut k = KktSystem::new(
        &KktShape {
            n,
            m,
            hessian: &hess,
            jacobian: &jac,
            low_rank: 4,
        },
        &KktOptions {
            linear_solver: LinearSolver::Banded,
            ..KktOptions::default()
        },
    )
    .expect("analysis");
    assert_eq!(k.linear_solver(), LinearSolver::Banded);
    let hv = vec![0.0; hess.len()];
    let jv: Vec<f64> = (0..jac.len())
        .map(|i| 0.1 * ((i % 11) as f64 - 5.0) + 0.05)
        .collect();
    let diag = vec![3.0; n];
    let v: Vec<f64> = (0..n * 4).map(|i| 0.01 * ((i % 13) as f64 - 6.0)).collect();
    let mut km = vec![0.0; 16];
    km[0] = 2.0;
    km[5] = -1.0;
    km[10] = 1.5;
    km[15] = -0.5;
    k.assemble(&KktValues {
        hessian: &hv,
        diagonal: &diag,
        jacobian: &jv,
        delta_w: 0.0,
        delta_c: 1e-8,
        low_rank: Some((&v, &km)),
    })
    .expect("assembly");
    let inertia = k.factor().expect("factor");
    assert_eq!(inertia, k.expected_inertia());
    let mut rhs = vec![1.0; k.dim()];
    let report = k
        .solve(
            &mut rhs,
            Refinement {
                min_steps: 1,
                max_steps: 5,
                residual_ratio_max: 1e-13,
            },
        )
        .expect("solve");
    assert!(report.residual_ratio <= 1e-13, "{report:?}");
}

/// `Auto` takes the band from `AUTO_BAND_MIN_DIM` rows on, faer below, and reports no
/// fallback either way.
#[test]
fn auto_takes_the_band_for_long_trajectories_only() {
    let auto = |n: usize, m: usize, hess: &[(usize, usize)], jac: &[(usize, usize)]| {
        KktSystem::new(
            &KktShape {
                n,
                m,
                hessian: hess,
                jacobian: jac,
                low_rank: 0,
            },
            &KktOptions {
                linear_solver: LinearSolver::Auto,
                ..KktOptions::default()
            },
        )
        .expect("analysis")
    };
    let (n, m, hess, jac) = trajectory_pattern(50);
    assert!(n + m < AUTO_BAND_MIN_DIM);
    let short = auto(n, m, &hess, &jac);
    assert_eq!(short.linear_solver(), LinearSolver::Faer);
    assert_eq!(short.fallback(), None);
    let (n, m, hess, jac) = trajectory_pattern(AUTO_BAND_MIN_DIM);
    assert!(n + m >= AUTO_BAND_MIN_DIM);
    let long = auto(n, m, &hess, &jac);
    assert_eq!(long.linear_solver(), LinearSolver::Banded);
    assert_eq!(long.fallback(), None);
}
