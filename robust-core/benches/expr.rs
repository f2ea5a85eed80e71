//! Cost of a robot defined by expressions against the same robot written with `model!`, in
//! nanoseconds per evaluation.
//!
//! In: the pendulum and the cart-pole of `robust-models`, and the same dynamics as
//! `robust_core::expr` expressions, with explicit Euler. Out: a table on stdout of ns per call
//! of the plain `f64` step, of `jacobians` (F, A, B) and of `second_derivatives` (F, A, B and
//! every second derivative) for both, and their ratio.
//!
//! Run with `cargo bench -p robust-core --bench expr` (bench profile: fat LTO), or
//! `cargo bench --profile ci -p robust-core --bench expr` for the test profile's figures.

use robust_core::derivatives::{Discretization, Integrator, jacobians, second_derivatives};
use robust_core::expr::{ExprModel, ModelSpec, Parameter, RuntimeModel, Variable};
use robust_core::{Model, ModelInfo};
use robust_models::{CartPole, Pendulum};
use std::hint::black_box;
use std::time::{Duration, Instant};

const POINTS: usize = 64;
const REPEATS: usize = 21;
const MIN_TIME: Duration = Duration::from_millis(5);

/// Best ns per call of `f` over the points, of [`REPEATS`] repetitions (one sweep when run as
/// a test, without `--bench`).
fn time<P, R>(points: &[P], smoke: bool, mut f: impl FnMut(&P) -> R) -> f64 {
    let mut sweeps = 1usize;
    if !smoke {
        loop {
            let t = Instant::now();
            for _ in 0..sweeps {
                points.iter().for_each(|p| drop(black_box(f(black_box(p)))));
            }
            if t.elapsed() >= MIN_TIME {
                break;
            }
            sweeps *= 2;
        }
    }
    let repeats = if smoke { 1 } else { REPEATS };
    (0..repeats)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..sweeps {
                points.iter().for_each(|p| drop(black_box(f(black_box(p)))));
            }
            t.elapsed().as_nanos() as f64 / (sweeps * points.len()) as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// The spec of a `model!` robot with the given dynamics expressions.
fn spec_of(info: &ModelInfo, dynamics: &[String]) -> ModelSpec {
    ModelSpec {
        name: info.name.to_string(),
        states: info.states.iter().map(|v| Variable::free(v.name)).collect(),
        controls: info
            .controls
            .iter()
            .map(|v| Variable::free(v.name))
            .collect(),
        params: info
            .params
            .iter()
            .map(|p| Parameter {
                name: p.name.to_string(),
                value: p.default,
            })
            .collect(),
        dynamics: dynamics.to_vec(),
    }
}

fn row<A, B, const NX: usize, const NU: usize>(name: &str, expr: &A, reference: &B, smoke: bool)
where
    A: Model<NX, NU>,
    B: Model<NX, NU>,
{
    let disc = Discretization::new(Integrator::Euler, 0.02).expect("dt");
    let points: Vec<([f64; NX], [f64; NU])> = (0..POINTS)
        .map(|p| {
            let s = |i: usize| ((p * 7 + i * 13) % 29) as f64 / 10.0 - 1.4;
            (std::array::from_fn(s), std::array::from_fn(|j| s(j + NX)))
        })
        .collect();
    let cases: [(&str, f64, f64); 3] = [
        (
            "f64 step",
            time(&points, smoke, |(x, u)| disc.step(expr, x, u)),
            time(&points, smoke, |(x, u)| disc.step(reference, x, u)),
        ),
        (
            "jacobians",
            time(&points, smoke, |(x, u)| jacobians(expr, &disc, x, u)),
            time(&points, smoke, |(x, u)| jacobians(reference, &disc, x, u)),
        ),
        (
            "second derivatives",
            time(&points, smoke, |(x, u)| {
                second_derivatives(expr, &disc, x, u)
            }),
            time(&points, smoke, |(x, u)| {
                second_derivatives(reference, &disc, x, u)
            }),
        ),
    ];
    for (what, e, m) in cases {
        println!("{name:<12} {what:<20} {e:>10.1} {m:>10.1} {:>8.2}", e / m);
    }
}

fn main() {
    let smoke = !std::env::args().any(|a| a == "--bench");
    println!(
        "{:<12} {:<20} {:>10} {:>10} {:>8}",
        "model", "ns per call", "expr", "model!", "ratio"
    );
    let pendulum = spec_of(
        <Pendulum as Model<2, 1>>::info(),
        &[
            "omega".into(),
            "(torque - b*omega - m*g*l*sin(theta)) / (m*l^2)".into(),
        ],
    );
    let expr = ExprModel::<2, 1>::new(RuntimeModel::new(&pendulum).expect("valid")).expect("2, 1");
    row("pendulum", &expr, &Pendulum::default(), smoke);
    let total = "(m_cart + m_pole)";
    let push = format!("((force + m_pole*l*thetadot^2*sin(theta)) / {total})");
    let thetaddot =
        format!("((g*sin(theta) - cos(theta)*{push}) / (l*(4/3 - m_pole*cos(theta)^2/{total})))");
    let xddot = format!("{push} - m_pole*l*{thetaddot}*cos(theta)/{total}");
    let cart_pole = spec_of(
        <CartPole as Model<4, 1>>::info(),
        &["xdot".into(), "thetadot".into(), xddot, thetaddot],
    );
    let expr = ExprModel::<4, 1>::new(RuntimeModel::new(&cart_pole).expect("valid")).expect("4, 1");
    row("cart-pole", &expr, &CartPole::default(), smoke);
}
