//! No allocation on the linear-algebra path of an iteration: KKT assembly, factorisation and
//! solves with iterative refinement reuse the buffers allocated at analysis.
//!
//! In: the robust pendulum's KKT pattern (the band, faer and the stage-structured backend). Out: the number of heap allocations
//! made during repeated assemble / factor / solve cycles, counted by dhat's global allocator,
//! must be zero.

use robust_core::Model;
use robust_core::ipm::kkt::{KktValues, Refinement};
use robust_core::linalg::LinearSolver;
use robust_core::nlp::NlpProblem;
use robust_tests::kkt::kkt_system;

// dhat's allocator counts every heap block of every thread, so this binary runs without the
// test harness (`harness = false`): libtest's main thread allocates while a test runs (its
// timeout queue, its channel's waker), and on a busy machine that lands inside a count.
#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

fn allocations() -> u64 {
    dhat::HeapStats::get().total_blocks
}

fn main() {
    assembly_factorisation_and_solves_do_not_allocate();
    println!("assembly_factorisation_and_solves_do_not_allocate ... ok");
}

fn assembly_factorisation_and_solves_do_not_allocate() {
    let _profiler = dhat::Profiler::builder().testing().build();
    let mut sc = robust_models::scenarios::default_scenario("pendulum").expect("registered");
    sc.horizon = 300;
    let res = sc
        .resolve::<2, 1>(robust_models::Pendulum::info())
        .expect("valid scenario");
    let mut nlp =
        robust_core::transcription::TrajectoryProblem::new(robust_models::Pendulum::default(), res);
    let (n, m) = (nlp.num_variables(), nlp.num_constraints());
    let mut x = vec![0.0; n];
    nlp.initial_point(&mut x);
    let lam = vec![0.5; m];
    let jac = nlp.jacobian_structure();
    let mut jv = vec![0.0; jac.len()];
    nlp.jacobian_values(&x, &mut jv).expect("jacobian");
    let hess = nlp.hessian_structure();
    let mut hv = vec![0.0; hess.len()];
    nlp.hessian_values(&x, 1.0, &lam, &mut hv).expect("hessian");
    let diag: Vec<f64> = (0..n).map(|i| 1.0 + (i % 5) as f64).collect();
    let refine = Refinement {
        min_steps: 1,
        max_steps: 10,
        residual_ratio_max: 1e-30,
    };
    for solver in [
        LinearSolver::Banded,
        LinearSolver::Faer,
        LinearSolver::Structured,
    ] {
        let mut k = kkt_system(&nlp, &hess, &jac, solver).expect("analysis");
        assert_eq!(k.linear_solver(), solver);
        let mut rhs = vec![0.0; k.dim()];
        let before = allocations();
        for round in 0..5 {
            let values = KktValues {
                hessian: &hv,
                diagonal: &diag,
                jacobian: &jv,
                delta_w: 1.0 + round as f64,
                delta_c: 1e-8,
                low_rank: None,
            };
            // Odd rounds as an inertia correction's next attempt: the diagonal alone.
            if round % 2 == 0 {
                k.assemble(&values).expect("assembly");
            } else {
                k.assemble_diagonal(&values).expect("assembly");
            }
            let inertia = k.factor().expect("factor");
            assert_eq!(inertia.zero, 0);
            rhs.iter_mut()
                .enumerate()
                .for_each(|(i, v)| *v = (0.1 * i as f64).cos());
            let report = k.solve(&mut rhs, refine).expect("solve");
            // The unreachable target makes every solve do all ten refinement steps.
            assert_eq!(report.refinement_steps, 10);
        }
        assert_eq!(allocations() - before, 0, "{solver:?} allocated");
    }
}
