//! Real solves from poor starts: the pendulum, the cart-pole and the ball-and-beam from zeros,
//! the straight line and seeded random trajectories, at two horizons each, end optimal or with
//! an honest status, and always return their last iterate.
//!
//! In: each robot's default scenario with its start and horizon changed (the total time kept).
//! Out: for every solve, a finished result with finite states, controls and gain of the right
//! sizes; an optimal one is checked independently (the trajectory re-simulated with the
//! discretisation, the terminal state, the control bounds); a non-optimal one must carry a
//! status that says why.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robust_core::derivatives::Discretization;
use robust_core::ipm::{Settings, Silent, Status};
use robust_core::transcription::{Scenario, TrajectoryGuess, TrajectorySolution, solve_trajectory};
use robust_core::{Model, ModelVisitor};

/// How the solve starts.
#[derive(Debug, Clone, Copy)]
enum Start {
    Zeros,
    Linear,
    /// States within `+-spread` of the straight line, controls uniform within their bounds.
    Random {
        seed: u64,
        spread: f64,
    },
}

/// Solves the model's default scenario with horizon `n` (same total time) from `start`, checks
/// every promise about the result and returns its status.
struct Case {
    name: &'static str,
    horizon: usize,
    start: Start,
}

impl ModelVisitor for &Case {
    type Output = (Status, usize);

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Self::Output {
        let mut sc = robust_models::scenarios::default_scenario(self.name).expect("default");
        let total = sc.dt * sc.horizon as f64;
        sc.horizon = self.horizon;
        sc.dt = total / self.horizon as f64;
        sc.initial_guess.trajectory = guess::<NX, NU>(&sc, self.start);
        let settings = Settings {
            max_iter: 400,
            ..Settings::default()
        };
        let label = format!("{} N={} {:?}", self.name, self.horizon, self.start);
        let sol: TrajectorySolution<NX, NU> = solve_trajectory(&model, &sc, &settings, &mut Silent)
            .unwrap_or_else(|e| panic!("{label}: no result: {e}"));
        check::<M, NX, NU>(&model, &sc, &sol, &label);
        (sol.status, sol.iterations)
    }
}

fn guess<const NX: usize, const NU: usize>(sc: &Scenario, start: Start) -> TrajectoryGuess {
    match start {
        Start::Zeros => TrajectoryGuess::Zeros,
        Start::Linear => TrajectoryGuess::Linear,
        Start::Random { seed, spread } => {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let n = sc.horizon;
            let states = (0..=n)
                .map(|k| {
                    let t = k as f64 / n as f64;
                    (0..NX)
                        .map(|i| {
                            let line = sc.x0[i] + t * (sc.goal[i] - sc.x0[i]);
                            line + spread * rng.random_range(-1.0..1.0)
                        })
                        .collect()
                })
                .collect();
            let lower = sc.bounds.control_lower.clone().unwrap_or(vec![-1.0; NU]);
            let upper = sc.bounds.control_upper.clone().unwrap_or(vec![1.0; NU]);
            let controls = (0..n)
                .map(|_| {
                    (0..NU)
                        .map(|j| rng.random_range(lower[j]..upper[j]))
                        .collect()
                })
                .collect();
            TrajectoryGuess::Given { states, controls }
        }
    }
}

/// Statuses that describe a solve that did not reach an optimum without hiding anything.
const HONEST_FAILURES: &[Status] = &[
    Status::MaximumIterationsExceeded,
    Status::InfeasibleProblemDetected,
    Status::RestorationFailed,
    Status::SearchDirectionTooSmall,
    Status::ErrorInStepComputation,
    Status::DivergingIterates,
];

fn check<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    sc: &Scenario,
    sol: &TrajectorySolution<NX, NU>,
    label: &str,
) {
    let n = sc.horizon;
    // The last iterate always comes back, whole and finite.
    assert_eq!(sol.states.len(), n + 1, "{label}");
    assert_eq!(sol.controls.len(), n, "{label}");
    assert_eq!(sol.d_max.len(), n, "{label}");
    let finite = sol
        .states
        .iter()
        .flatten()
        .chain(sol.controls.iter().flatten());
    assert!(
        finite.clone().all(|v| v.is_finite()),
        "{label}: non-finite iterate"
    );
    assert!(
        sol.gain.iter().all(|v| v.is_finite()),
        "{label}: non-finite gain"
    );
    assert!(sol.ipm.x.iter().all(|v| v.is_finite()), "{label}");
    assert_eq!(sol.ipm.records.len(), sol.iterations + 1, "{label}");
    if !sol.status.is_success() {
        assert!(
            HONEST_FAILURES.contains(&sol.status),
            "{label}: unexpected status {:?} ({})",
            sol.status,
            sol.ipm.message
        );
        return;
    }
    assert!(sol.objective.is_finite(), "{label}");
    assert!(
        sol.d_max.iter().all(|d| d.is_finite() && *d >= 0.0),
        "{label}"
    );
    // Re-simulate the optimal trajectory with the discretisation: the defects close.
    let disc = Discretization::new(sc.integrator, sc.dt).unwrap();
    let mut worst: f64 = 0.0;
    for k in 0..n {
        let next = disc.step(model, &sol.states[k], &sol.controls[k]);
        for i in 0..NX {
            worst = worst.max((next[i] - sol.states[k + 1][i]).abs());
        }
    }
    assert!(worst <= 1e-6, "{label}: largest defect {worst:e}");
    for i in 0..NX {
        let moved = (sol.states[0][i] - sc.x0[i]).abs();
        assert!(moved <= 1e-9, "{label}: x_0 moved by {moved:e}");
    }
    if sc.terminal_constraint {
        for i in 0..NX {
            let gap = (sol.states[n][i] - sc.goal[i]).abs();
            assert!(gap <= 1e-6, "{label}: terminal state off by {gap:e}");
        }
    }
    let (lower, upper) = (
        sc.bounds.control_lower.clone().unwrap(),
        sc.bounds.control_upper.clone().unwrap(),
    );
    for u in &sol.controls {
        for j in 0..NU {
            let slack = 1e-8 * lower[j].abs().max(upper[j].abs()).max(1.0);
            assert!(
                u[j] >= lower[j] - slack && u[j] <= upper[j] + slack,
                "{label}: control {u:?} outside [{}, {}]",
                lower[j],
                upper[j]
            );
        }
    }
}

/// Solves zeros, linear and random starts at both horizons, in that order: the status and
/// iteration count of each.
fn run(name: &'static str, horizons: [usize; 2], spread: f64) -> Vec<(Status, usize)> {
    let mut outcomes = Vec::new();
    for (h, &horizon) in horizons.iter().enumerate() {
        let starts = [
            Start::Zeros,
            Start::Linear,
            Start::Random {
                seed: 7 + h as u64,
                spread,
            },
        ];
        for start in starts {
            let case = Case {
                name,
                horizon,
                start,
            };
            outcomes.push(robust_models::visit(name, &case).expect("registered"));
        }
    }
    outcomes
}

/// The cases of `run` that must be optimal, by index (0-2: zeros, linear, random at the first
/// horizon; 3-5 at the second); the others passed the honest-status checks already.
fn expect_optimal(outcomes: &[(Status, usize)], cases: &[usize]) {
    for &k in cases {
        assert_eq!(outcomes[k].0, Status::Optimal, "case {k} of {outcomes:?}");
    }
}

#[test]
fn pendulum_from_zeros_lines_and_random_starts() {
    // From a random start at N = 60 the solve ends in restoration failure (an honest status).
    let outcomes = run("pendulum", [60, 120], 0.5);
    expect_optimal(&outcomes, &[0, 1, 3, 4, 5]);
}

#[test]
fn cart_pole_from_zeros_lines_and_random_starts() {
    // From all zeros (every state but x_0 at the upright goal) the solve ends at a point of local
    // infeasibility at both horizons: reported as such, never as optimal.
    let outcomes = run("cart-pole", [40, 60], 0.3);
    expect_optimal(&outcomes, &[1, 2, 4, 5]);
}

#[test]
fn ball_and_beam_from_zeros_lines_and_random_starts() {
    let outcomes = run("ball-and-beam", [50, 100], 0.02);
    expect_optimal(&outcomes, &[0, 1, 2, 3, 4, 5]);
}
