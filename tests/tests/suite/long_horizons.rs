//! Long horizons: the stage evaluations of the transcription give the same bits whatever the
//! number of threads.
//!
//! In: the benchmark pendulum (default scenario) at a horizon above the parallel threshold, at a
//! random point, in the paper's form with the exact and the Gauss-Newton Hessian, in the epigraph
//! form with input margins, and in the propagated form. Out: objective, gradient, constraints,
//! Jacobian and Hessian values evaluated on a one-thread pool (the serial order) and on a
//! four-thread pool compared bit for bit.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robust_core::Model;
use robust_core::nlp::NlpProblem;
use robust_core::transcription::{HessianMode, RobustForm, Scenario, TrajectoryProblem};
use robust_models::Pendulum;

/// Above the horizon from which the transcription evaluates stages in parallel.
const HORIZON: usize = 3000;

/// Everything the solver asks of the problem at one point.
#[derive(Debug, PartialEq)]
struct Evaluations {
    objective: u64,
    gradient: Vec<u64>,
    constraints: Vec<u64>,
    jacobian: Vec<u64>,
    hessian: Vec<u64>,
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

fn scenario(form: RobustForm, hessian: HessianMode, margin: f64) -> Scenario {
    let mut sc = robust_models::scenarios::default_scenario("pendulum").expect("registered");
    sc.horizon = HORIZON;
    sc.robust.form = form;
    sc.robust.margin = margin;
    if form == RobustForm::Epigraph && sc.robust.alpha == 0.0 {
        sc.robust.alpha = 1.0;
    }
    sc.hessian = hessian;
    sc
}

fn problem(sc: &Scenario) -> TrajectoryProblem<Pendulum, 2, 1> {
    let res = sc
        .resolve::<2, 1>(Pendulum::info())
        .expect("valid scenario");
    TrajectoryProblem::new(Pendulum::default(), res)
}

fn evaluate(sc: &Scenario, threads: usize, x: &[f64], lambda: &[f64]) -> Evaluations {
    let mut nlp = problem(sc);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    pool.install(|| {
        let n = nlp.num_variables();
        let m = nlp.num_constraints();
        let objective = nlp.objective(x).expect("objective");
        let mut gradient = vec![0.0; n];
        nlp.gradient(x, &mut gradient).expect("gradient");
        let mut constraints = vec![0.0; m];
        nlp.constraints(x, &mut constraints).expect("constraints");
        let mut jacobian = vec![0.0; nlp.jacobian_structure().len()];
        nlp.jacobian_values(x, &mut jacobian).expect("jacobian");
        let mut hessian = vec![0.0; nlp.hessian_structure().len()];
        nlp.hessian_values(x, 0.7, lambda, &mut hessian)
            .expect("hessian");
        Evaluations {
            objective: objective.to_bits(),
            gradient: bits(&gradient),
            constraints: bits(&constraints),
            jacobian: bits(&jacobian),
            hessian: bits(&hessian),
        }
    })
}

/// One thread against four at a random point (the initial point for the propagated form,
/// whose ellipsoids must stay positive definite).
fn check_threads(sc: &Scenario, seed: u64) {
    let nlp = problem(sc);
    let (n, m) = (nlp.num_variables(), nlp.num_constraints());
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut x = vec![0.0; n];
    nlp.initial_point(&mut x);
    let mut keep = vec![false; n];
    for e in (1..=HORIZON).filter_map(|k| nlp.ellipsoid_index(k)) {
        keep[e..e + 3].fill(true);
    }
    for (v, keep) in x.iter_mut().zip(keep) {
        if !keep {
            *v = rng.random_range(-1.0..1.0);
        }
    }
    let lambda: Vec<f64> = (0..m).map(|_| rng.random_range(-1.0..1.0)).collect();
    let serial = evaluate(sc, 1, &x, &lambda);
    let parallel = evaluate(sc, 4, &x, &lambda);
    let nonzero = |v: &[u64]| v.iter().filter(|&&b| f64::from_bits(b) != 0.0).count();
    // The W entries and most stage entries are non-zero: the comparison sees the robust term.
    // The pendulum's structural zeros leave about 40% of the Hessian entries non-zero; the
    // last entry is in the W-W block, which sums the stages' shares.
    assert!(nonzero(&serial.hessian) > serial.hessian.len() / 3);
    assert!(
        serial
            .hessian
            .last()
            .is_some_and(|&b| f64::from_bits(b) != 0.0)
    );
    assert!(nonzero(&serial.gradient) > serial.gradient.len() / 2);
    assert_eq!(serial, parallel);
}

#[test]
fn paper_form_exact_hessian_parallel_equals_serial_bit_for_bit() {
    check_threads(
        &scenario(RobustForm::Objective, HessianMode::Exact, 0.0),
        11,
    );
}

#[test]
fn paper_form_gauss_newton_parallel_equals_serial_bit_for_bit() {
    check_threads(
        &scenario(RobustForm::Objective, HessianMode::GaussNewton, 0.0),
        12,
    );
}

#[test]
fn epigraph_form_with_margins_parallel_equals_serial_bit_for_bit() {
    check_threads(&scenario(RobustForm::Epigraph, HessianMode::Exact, 1.0), 13);
}

#[test]
fn smoothed_maximum_parallel_equals_serial_bit_for_bit() {
    for (hessian, seed) in [(HessianMode::Exact, 15), (HessianMode::GaussNewton, 16)] {
        let mut sc = scenario(RobustForm::Objective, hessian, 0.0);
        sc.robust.smoothing = 0.05;
        check_threads(&sc, seed);
    }
}

#[test]
fn propagated_form_parallel_equals_serial_bit_for_bit() {
    check_threads(
        &scenario(RobustForm::Propagated, HessianMode::Exact, 0.0),
        14,
    );
}
