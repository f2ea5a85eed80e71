//! Benchmark: the phases of one KKT solve on the robust pendulum's own KKT matrix, band or
//! stage-structured backend.
//!
//! In: the default pendulum scenario at the horizons given (second argument, comma-separated,
//! default `1000,10000,100000`), its KKT matrix at a perturbed start with fixed multipliers,
//! barrier diagonal `1 + (i mod 7)`, `delta_w = 1`, `delta_c = 1e-8` (the inertia is the
//! expected one, so no factorisation stops early); the number of timed rounds (first
//! argument, default 20). Out: per horizon the fastest round of each phase in milliseconds:
//! assembly, factorisation (loading the band included), one solve without refinement, one
//! residual (`KktSystem::improve` with no refinement step: the matrix-vector product and the
//! norms), and a checksum of the solution that changes with any change of its bits. The third
//! argument is the backend, `banded` (the default) or `structured`. Run it optimised:
//! `cargo run -p robust-tests --release --example kkt_phases -- 150 1000 structured`.

use robust_core::Model;
use robust_core::ipm::kkt::{KktValues, Refinement};
use robust_core::linalg::LinearSolver;
use robust_core::nlp::NlpProblem;
use robust_core::transcription::TrajectoryProblem;
use robust_models::Pendulum;
use robust_models::scenarios::default_scenario;
use robust_tests::bench::{rounds_and_horizons, time_min};
use robust_tests::kkt::kkt_system;

fn main() {
    let usage = "kkt_phases [rounds > 0] [N,N,...] [banded|structured]";
    let (rounds, horizons) = rounds_and_horizons(usage);
    let solver = match std::env::args().nth(3).as_deref() {
        None | Some("banded") => LinearSolver::Banded,
        Some("structured") => LinearSolver::Structured,
        Some(other) => {
            eprintln!("kkt_phases: unknown backend {other}; usage: {usage}");
            std::process::exit(2);
        }
    };
    println!(
        "| N | backend | assemble (ms) | factor (ms) | solve (ms) | residual (ms) | checksum |"
    );
    println!("|---:|---|---:|---:|---:|---:|---|");
    for horizon in horizons {
        let mut scenario = default_scenario("pendulum").expect("registered");
        scenario.horizon = horizon;
        let resolved = match scenario.resolve::<2, 1>(Pendulum::info()) {
            Ok(r) => r,
            Err(e) => {
                eprintln!("kkt_phases: {e}");
                std::process::exit(1);
            }
        };
        let mut nlp = TrajectoryProblem::new(Pendulum::default(), resolved);
        let (n, m) = (nlp.num_variables(), nlp.num_constraints());
        let mut x = vec![0.0; n];
        nlp.initial_point(&mut x);
        x.iter_mut()
            .enumerate()
            .for_each(|(i, v)| *v += 0.05 * (0.37 * i as f64).sin());
        let lambda: Vec<f64> = (0..m).map(|i| (0.77 * i as f64).cos()).collect();
        let jac = nlp.jacobian_structure();
        let mut jv = vec![0.0; jac.len()];
        let hess = nlp.hessian_structure();
        let mut hv = vec![0.0; hess.len()];
        let evaluated = nlp
            .jacobian_values(&x, &mut jv)
            .and_then(|_| nlp.hessian_values(&x, 1.0, &lambda, &mut hv));
        if let Err(e) = evaluated {
            eprintln!("kkt_phases: {e}");
            std::process::exit(1);
        }
        let diagonal: Vec<f64> = (0..n).map(|i| 1.0 + (i % 7) as f64).collect();
        let values = KktValues {
            hessian: &hv,
            diagonal: &diagonal,
            jacobian: &jv,
            delta_w: 1.0,
            delta_c: 1e-8,
            low_rank: None,
        };
        let mut kkt = kkt_system(&nlp, &hess, &jac, solver).expect("analysis");
        assert_eq!(kkt.linear_solver(), solver, "{:?}", kkt.fallback());
        let b: Vec<f64> = (0..kkt.dim()).map(|i| (0.37 * i as f64).sin()).collect();
        let mut sol = b.clone();
        let no_step = Refinement {
            min_steps: 0,
            max_steps: 0,
            residual_ratio_max: 0.0,
        };
        let mut best = [f64::INFINITY; 4];
        for _ in 0..rounds {
            time_min(&mut best[0], || kkt.assemble(&values).expect("assembly"));
            time_min(&mut best[1], || {
                let inertia = kkt.factor().expect("factor");
                assert_eq!(inertia, kkt.expected_inertia());
            });
            sol.copy_from_slice(&b);
            time_min(&mut best[2], || {
                kkt.solve_unrefined(&mut sol).expect("solve")
            });
            time_min(&mut best[3], || {
                kkt.improve(&b, &mut sol, no_step).expect("residual");
            });
        }
        let checksum: f64 = sol.iter().sum();
        let ms = best.map(|s| s * 1e3);
        println!(
            "| {horizon} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {checksum:.17e} |",
            robust_core::report::variant_name(&solver),
            ms[0],
            ms[1],
            ms[2],
            ms[3]
        );
    }
}
