//! Long holds solved with the smoothed maximum of the robust term.
//!
//! In: the planar quadrotor's (200 stages), the acrobot's and the ball and beam's (2,000 each)
//! default scenarios over longer horizons, the task's own start held as `--horizon` does. With
//! the exact maximum these solves fail or stall (restoration failed; no end within 120 s),
//! the quadrotor's where the two largest eigenvalues of `H_k` cross at many stages at once.
//! Out: with `robust.smoothing = 0.01` each ends optimal in under 100 iterations at the goal,
//! with a finite, non-negative `d_max` (the exact maximum) at every stage.

use robust_core::ipm::{Settings, Silent, Status};
use robust_core::transcription::{TrajectorySolution, solve_trajectory};
use robust_core::{Model, ModelVisitor};

struct Case {
    name: &'static str,
    horizon: usize,
}

impl ModelVisitor for &Case {
    type Output = ();

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) {
        let mut sc = robust_models::scenarios::default_scenario(self.name).expect("default");
        sc.set_horizon(self.horizon);
        sc.robust.smoothing = 0.01;
        let sol: TrajectorySolution<NX, NU> =
            solve_trajectory(&model, &sc, &Settings::default(), &mut Silent)
                .unwrap_or_else(|e| panic!("{}: {e}", self.name));
        let label = format!("{} over {} stages", self.name, self.horizon);
        assert_eq!(sol.status, Status::Optimal, "{label}");
        assert!(
            sol.iterations < 100,
            "{label}: {} iterations",
            sol.iterations
        );
        let last = sol.states.last().expect("states");
        for (x, g) in last.iter().zip(&sc.goal) {
            assert!((x - g).abs() < 1e-6, "{label}: final state {last:?}");
        }
        assert!(
            sol.d_max.iter().all(|d| d.is_finite() && *d >= 0.0),
            "{label}"
        );
    }
}

#[test]
fn a_smoothed_maximum_solves_the_quadrotor_hold_at_the_kink() {
    robust_models::visit(
        "planar-quadrotor",
        &Case {
            name: "planar-quadrotor",
            horizon: 200,
        },
    )
    .expect("registered");
}

#[test]
fn a_smoothed_maximum_solves_the_acrobot_over_2000_stages() {
    robust_models::visit(
        "acrobot",
        &Case {
            name: "acrobot",
            horizon: 2000,
        },
    )
    .expect("registered");
}

#[test]
fn a_smoothed_maximum_solves_the_ball_and_beam_over_2000_stages() {
    robust_models::visit(
        "ball-and-beam",
        &Case {
            name: "ball-and-beam",
            horizon: 2000,
        },
    )
    .expect("registered");
}
