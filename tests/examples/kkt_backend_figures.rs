//! Figures: both KKT backends on the robust pendulum's KKT matrix.
//!
//! In: the default pendulum scenario at 1,000, 10,000 and 100,000 stages, its KKT matrix in the
//! solver's layout (one slack per inequality) at a random point. Out: a Markdown table on
//! stdout per backend (dimension, fill, bandwidth and border, analysis, the fastest of 10
//! factorisations and of 10 refined solves, residual), the figures of docs/benchmarks.md. Run
//! it optimised: `cargo run -p robust-tests --profile ci --example kkt_backend_figures`.

use robust_core::ipm::kkt::{KktValues, Refinement};
use robust_core::linalg::LinearSolver;
use robust_tests::kkt::real_kkt;

fn main() {
    use robust_core::Model;
    use std::time::Instant;
    println!(
        "| N | backend | dim | nnz(KKT) | nnz(L) | bandwidth | border | analyse (ms) | factor (ms) | solve+refine (ms) | residual |"
    );
    println!("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for horizon in [1000, 10_000, 100_000] {
        let mut sc = robust_models::scenarios::default_scenario("pendulum").expect("registered");
        sc.horizon = horizon;
        let res = sc
            .resolve::<2, 1>(robust_models::Pendulum::info())
            .expect("valid scenario");
        let mut nlp = robust_core::transcription::TrajectoryProblem::new(
            robust_models::Pendulum::default(),
            res,
        );
        let kkt = real_kkt(&mut nlp, 3);
        let diag: Vec<f64> = (0..kkt.n).map(|i| 1.0 + (i % 7) as f64).collect();
        let values = KktValues {
            hessian: &kkt.hv,
            diagonal: &diag,
            jacobian: &kkt.jv,
            delta_w: 1.0,
            delta_c: 1e-8,
            low_rank: None,
        };
        let refine = Refinement {
            min_steps: 1,
            max_steps: 1,
            residual_ratio_max: 1e-10,
        };
        let mut inertias = Vec::new();
        for solver in [LinearSolver::Faer, LinearSolver::Banded] {
            let t = Instant::now();
            let mut k = kkt.system(solver).expect("analysis");
            let analyse = t.elapsed().as_secs_f64();
            k.assemble(&values).expect("assembly");
            // The fastest of 10 factorisations: the machine is shared, the minimum is the cost.
            let mut factor = f64::INFINITY;
            let mut inertia = k.factor().expect("factor");
            for _ in 0..10 {
                let t = Instant::now();
                inertia = k.factor().expect("factor");
                factor = factor.min(t.elapsed().as_secs_f64());
            }
            let b: Vec<f64> = (0..k.dim()).map(|i| (0.37 * i as f64).sin()).collect();
            let mut rhs = b.clone();
            let mut report = k.solve(&mut rhs, refine).expect("solve");
            let mut solve = f64::INFINITY;
            for _ in 0..10 {
                rhs.copy_from_slice(&b);
                let t = Instant::now();
                report = k.solve(&mut rhs, refine).expect("solve");
                solve = solve.min(t.elapsed().as_secs_f64());
            }
            let (nnz, lnnz) = k.fill();
            let (bandwidth, border) = k
                .band_shape()
                .map_or(("-".to_string(), "-".to_string()), |s| {
                    (s.bandwidth.to_string(), s.border.to_string())
                });
            println!(
                "| {horizon} | {solver:?} | {} | {nnz} | {lnnz} | {bandwidth} | {border} | {:.1} | {:.2} | {:.2} | {:.1e} |",
                k.dim(),
                analyse * 1e3,
                factor * 1e3,
                solve * 1e3,
                report.residual_ratio
            );
            inertias.push(inertia);
        }
        assert_eq!(inertias[0], inertias[1]);
    }
}
