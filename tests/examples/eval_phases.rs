//! Benchmark: the callbacks of the robust pendulum's transcription, one by one.
//!
//! In: the default pendulum scenario at the horizons given (second argument, comma-separated,
//! default `1000,10000,100000`), two perturbed start points taken in turn (so that no call
//! finds its point's values cached), fixed multipliers; the number of timed rounds (first
//! argument, default 20). Out: per horizon the fastest round of each callback in
//! milliseconds, in the order the solver calls them at a new point: the objective (the values
//! pass: `A`, `B` and the spectrum per stage), the constraints, the gradient (the derivative
//! pass: second derivatives, the exact Hessian's curvature and the robust derivatives), the
//! Jacobian and the Hessian; and a checksum of the last Hessian that changes with any change
//! of its bits. A third argument `terms` adds a user stage cost and a path constraint to every
//! stage (the stage-scalar derivatives). Run it optimised:
//! `cargo run -p robust-tests --release --example eval_phases -- 20 100000 [terms]`.

use robust_core::nlp::NlpProblem;
use robust_core::transcription::{PathConstraints, StageCost, TrajectoryProblem};
use robust_core::{Model, Scalar};
use robust_models::Pendulum;
use robust_models::scenarios::default_scenario;
use robust_tests::bench::{rounds_and_horizons, time_min};

fn fail(e: impl std::fmt::Display) -> ! {
    eprintln!("eval_phases: {e}");
    std::process::exit(1);
}

/// A smooth stage cost over both states and the control.
struct Cost;

impl StageCost<2, 1> for Cost {
    fn cost<D: Scalar>(&self, _: usize, x: &[D; 2], u: &[D; 1]) -> D {
        (x[0] * u[0]).sin() + x[1] * x[1] * 0.01
    }
}

/// A path constraint `1 - omega^2 / 100 - u^2 / 4 >= 0`.
struct Ellipse;

impl PathConstraints<2, 1> for Ellipse {
    fn count(&self) -> usize {
        1
    }

    fn value<D: Scalar>(&self, _: usize, _: usize, x: &[D; 2], u: &[D; 1]) -> D {
        D::one() - x[1] * x[1] / 100.0 - u[0] * u[0] / 4.0
    }
}

fn main() {
    let usage = "eval_phases [rounds > 0] [N,N,...] [terms]";
    let (rounds, horizons) = rounds_and_horizons(usage);
    let terms = match std::env::args().nth(3).as_deref() {
        None => false,
        Some("terms") => true,
        Some(_) => fail(usage),
    };
    if terms {
        let problem =
            |resolved| TrajectoryProblem::with_extras(Pendulum::default(), resolved, Cost, Ellipse);
        run(rounds, &horizons, problem);
    } else {
        run(rounds, &horizons, |resolved| {
            TrajectoryProblem::new(Pendulum::default(), resolved)
        });
    }
}

/// The table for the problems `make` builds from the resolved scenario at each horizon.
fn run<P: NlpProblem>(
    rounds: usize,
    horizons: &[usize],
    make: impl Fn(robust_core::transcription::Resolved<2, 1>) -> P,
) {
    println!(
        "| N | objective (ms) | constraints (ms) | gradient (ms) | Jacobian (ms) | Hessian (ms) | checksum |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---|");
    for &horizon in horizons {
        let mut scenario = default_scenario("pendulum").expect("registered");
        scenario.horizon = horizon;
        let resolved = scenario
            .resolve::<2, 1>(Pendulum::info())
            .unwrap_or_else(|e| fail(e));
        let mut nlp = make(resolved);
        let (n, m) = (nlp.num_variables(), nlp.num_constraints());
        let mut x0 = vec![0.0; n];
        nlp.initial_point(&mut x0);
        let point = |phase: f64| -> Vec<f64> {
            x0.iter()
                .enumerate()
                .map(|(i, v)| v + 0.05 * (0.37 * i as f64 + phase).sin())
                .collect()
        };
        let points = [point(0.0), point(1.0)];
        let lambda: Vec<f64> = (0..m).map(|i| (0.77 * i as f64).cos()).collect();
        let (mut g, mut grad) = (vec![0.0; m], vec![0.0; n]);
        let mut jv = vec![0.0; nlp.jacobian_structure().len()];
        let mut hv = vec![0.0; nlp.hessian_structure().len()];
        let mut best = [f64::INFINITY; 5];
        for r in 0..rounds {
            let x = &points[r % 2];
            let evaluated = time_min(&mut best[0], || nlp.objective(x))
                .and_then(|_| time_min(&mut best[1], || nlp.constraints(x, &mut g)))
                .and_then(|_| time_min(&mut best[2], || nlp.gradient(x, &mut grad)))
                .and_then(|_| time_min(&mut best[3], || nlp.jacobian_values(x, &mut jv)))
                .and_then(|_| {
                    time_min(&mut best[4], || {
                        nlp.hessian_values(x, 1.0, &lambda, &mut hv)
                    })
                });
            if let Err(e) = evaluated {
                fail(e);
            }
        }
        let checksum: f64 = hv.iter().sum();
        let ms = best.map(|s| s * 1e3);
        println!(
            "| {horizon} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {checksum:.17e} |",
            ms[0], ms[1], ms[2], ms[3], ms[4]
        );
    }
}
