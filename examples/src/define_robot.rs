//! A robot that is not among the built-in ones, defined in a few lines, and solved.
//!
//! In: a horizon `N`. Out: the [`Unicycle`] model (from [`robust_core::model!`]), its parking
//! [`scenario`] written in code, and the [`solve`]d trajectory with the feedback gain `W`.

use crate::ExampleError;
use robust_core::derivatives::Integrator;
use robust_core::ipm::{Settings, Silent};
use robust_core::sim::NoiseModel;
use robust_core::transcription::{
    self, HessianMode, RobustForm, RobustSpec, Scenario, TrajectoryGuess, TrajectorySolution,
    Weight,
};

robust_core::model! {
    /// A unicycle seen from above (a differential-drive robot), driven by its acceleration and
    /// its turn rate, with linear drag on the speed.
    ///
    /// `px' = v cos(heading)`, `py' = v sin(heading)`, `heading' = turn`, `v' = accel - c v`.
    pub struct Unicycle {
        state px "m",
        state py "m",
        state heading "rad",
        state speed "m/s",
        control accel "m/s^2" in [-2.0, 2.0],
        control turn "rad/s" in [-1.5, 1.5],
        /// Linear drag coefficient of the speed.
        param drag = 0.2 "1/s",
    }
    dynamics {
        [speed * heading.cos(), speed * heading.sin(), turn, accel - drag * speed]
    }
}

/// The duration of the manoeuvre in seconds, whatever the horizon.
pub const DURATION: f64 = 4.0;

/// Park 2 m ahead and 1 m to the left, at rest and facing the same way, in [`DURATION`]
/// seconds split into `horizon` RK4 steps, with the paper's robust term in the objective.
pub fn scenario(horizon: usize) -> Scenario {
    let dt = DURATION / horizon.max(1) as f64;
    let mut sc = Scenario::new(horizon, dt, vec![0.0; 4], vec![2.0, 1.0, 0.0, 0.0]);
    sc.integrator = Integrator::Rk4;
    sc.terminal_constraint = true;
    sc.cost.q = Some(Weight::Diagonal(vec![1.0, 1.0, 0.1, 0.1]));
    sc.cost.r = Some(Weight::Diagonal(vec![0.1, 0.1]));
    // Deviations of 5 cm, 5 cm, 0.05 rad and 0.1 m/s span the ellipsoid S.
    sc.robust = RobustSpec {
        form: RobustForm::Objective,
        alpha: 0.1,
        s: Some(Weight::Diagonal(vec![400.0, 400.0, 400.0, 100.0])),
        p: Some(Weight::Diagonal(vec![400.0, 400.0, 400.0, 100.0])),
        ..RobustSpec::default()
    };
    sc.hessian = HessianMode::GaussNewton;
    sc.initial_guess.trajectory = TrajectoryGuess::Linear;
    sc.noise = NoiseModel::Uniform {
        half_width: vec![0.005, 0.005, 0.005, 0.01],
    };
    sc
}

/// Solves [`scenario`]`(horizon)` for the default [`Unicycle`] with the default solver settings,
/// silently.
pub fn solve(horizon: usize) -> Result<TrajectorySolution<4, 2>, ExampleError> {
    let robot = Unicycle::default();
    let solution = transcription::solve_trajectory(
        &robot,
        &scenario(horizon),
        &Settings::default(),
        &mut Silent,
    )?;
    Ok(solution)
}
