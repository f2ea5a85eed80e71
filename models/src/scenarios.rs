//! Default scenarios for the registered robots.
//!
//! In: a registry name. Out: the [`Scenario`] that `robust solve <MODEL>` solves when no
//! scenario file is given: the paper's pendulum swing-up exactly, the paper's ball-and-beam
//! regulation, a cart-pole and an acrobot swing-up, a planar-quadrotor transfer between hovers
//! and a double-integrator transfer. Each solves to optimal with the default solver settings,
//! and each carries the noise its closed loop is evaluated against: the paper's for the
//! pendulum, uniform noise of a fifth of the deviation ellipsoid `S` for the others
//! ([`NoiseModel::within_ellipsoid`]).

use robust_core::derivatives::Integrator;
use robust_core::noise::NoiseModel;
use robust_core::transcription::{
    HessianMode, InitialGuess, RobustForm, RobustSpec, Scenario, TrajectoryGuess, Weight,
};
use std::f64::consts::PI;

use crate::PlanarQuadrotor;

/// The default scenario of the model registered as `model_name`, or `None` for an unknown name.
pub fn default_scenario(model_name: &str) -> Option<Scenario> {
    match model_name {
        "pendulum" => Some(pendulum()),
        "ball-and-beam" => Some(ball_and_beam()),
        "cart-pole" => Some(cart_pole()),
        "acrobot" => Some(acrobot()),
        "planar-quadrotor" => Some(planar_quadrotor()),
        "double-integrator" => Some(double_integrator()),
        "ball-and-beam-servo" => Some(ball_and_beam_servo()),
        _ => None,
    }
}

fn diag(v: &[f64]) -> Option<Weight> {
    Some(Weight::Diagonal(v.to_vec()))
}

/// Uniform noise of a fifth of the deviation ellipsoid of the diagonal `S = diag(s)`.
fn fifth_of_ellipsoid(s: &[f64]) -> NoiseModel {
    let s = robust_core::nalgebra::DMatrix::from_diagonal(
        &robust_core::nalgebra::DVector::from_column_slice(s),
    );
    NoiseModel::within_ellipsoid(&s, 5.0).expect("a positive diagonal")
}

/// The robust term in the objective at every stage.
fn robust_objective(alpha: f64, s: &[f64], p: &[f64]) -> RobustSpec {
    RobustSpec {
        form: RobustForm::Objective,
        alpha,
        s: diag(s),
        p: diag(p),
        ..RobustSpec::default()
    }
}

/// The paper's pendulum (Kolaric et al., ICRA 2020, section IV-A): N = 120, dt = 1/30, explicit
/// Euler, swing-up from `[0, 0]` to `x_N = [pi, 0]`, stage cost
/// `(x - x_g)^T diag(1, 0.1) (x - x_g) + 0.1 u^2`, no terminal cost, `|u| <= 1.7`, robust term in
/// the objective with `alpha = 10`, `S_k = diag(1, 5.5)`, `P = I`, all-zero start. The exact
/// Hessian, as in the reference solve with IPOPT (24 iterations there and here).
fn pendulum() -> Scenario {
    let mut sc = Scenario::new(120, 1.0 / 30.0, vec![0.0, 0.0], vec![PI, 0.0]);
    sc.integrator = Integrator::Euler;
    sc.terminal_constraint = true;
    sc.cost.q = diag(&[1.0, 0.1]);
    sc.cost.r = diag(&[0.1]);
    sc.bounds.control_lower = Some(vec![-1.7]);
    sc.bounds.control_upper = Some(vec![1.7]);
    sc.robust = robust_objective(10.0, &[1.0, 5.5], &[1.0, 1.0]);
    sc.hessian = HessianMode::Exact;
    sc.initial_guess = InitialGuess::default();
    // The paper's evaluation noise: w_theta ~ U(-0.2, 0.2), w_omega ~ U(-0.05, 0.05).
    sc.noise = NoiseModel::paper_pendulum();
    sc
}

/// Deviation scales of the ball and beam: 1 cm, 5 cm/s, 0.02 rad, 0.2 rad/s.
const BB_SCALE: [f64; 4] = [0.01, 0.05, 0.02, 0.2];

/// The ball and beam brought from 15 cm off centre to rest at the centre in 2 s (the paper's
/// regulation task), the servo reference within +-0.3 rad. The ellipsoid `S` and the weight `P`
/// both use the deviation scales above, so `d_max` compares deviations in those units.
fn ball_and_beam() -> Scenario {
    let mut sc = Scenario::new(100, 0.02, vec![0.15, 0.0, 0.0, 0.0], vec![0.0; 4]);
    sc.integrator = Integrator::Euler;
    sc.terminal_constraint = true;
    sc.cost.q = diag(&[100.0, 1.0, 1.0, 0.01]);
    sc.cost.r = diag(&[1.0]);
    sc.bounds.control_lower = Some(vec![-0.3]);
    sc.bounds.control_upper = Some(vec![0.3]);
    let inv_sq: Vec<f64> = BB_SCALE.iter().map(|s| 1.0 / (s * s)).collect();
    sc.robust = robust_objective(0.1, &inv_sq, &inv_sq);
    sc.noise = fifth_of_ellipsoid(&inv_sq);
    // The dry-friction tanh makes the dynamics stiff near rest: the exact Hessian converges
    // where Gauss-Newton stalls.
    sc.hessian = HessianMode::Exact;
    sc.initial_guess.trajectory = TrajectoryGuess::Linear;
    sc
}

/// Deviation scales of the servo's states: the beam angle's, 0.02 rad, for both references.
const SERVO_SCALE: [f64; 2] = [0.02, 0.02];

/// `ball-and-beam`'s task on the model that carries the servo's actuator: the same horizon,
/// step, start, goal, costs, bounds and robust term, with the servo's two reference states
/// starting and ending at rest at 0 (the goal's rest includes the servo). They weigh in the
/// stage cost as the beam angle they drive (1 each): the lagged reference is the beam's angle
/// at rest, so a tilt held costs the same whichever of the three carries it. Their deviation
/// scale is the beam angle's, so `S`, `P` and the evaluation noise (a fifth of the ellipsoid,
/// 0.004 rad on each: a disturbance of the servo's internal reference) extend
/// `ball-and-beam`'s.
fn ball_and_beam_servo() -> Scenario {
    let mut sc = ball_and_beam();
    sc.x0.extend([0.0, 0.0]);
    sc.goal.extend([0.0, 0.0]);
    sc.cost.q = diag(&[100.0, 1.0, 1.0, 0.01, 1.0, 1.0]);
    let inv_sq: Vec<f64> = BB_SCALE
        .iter()
        .chain(&SERVO_SCALE)
        .map(|s| 1.0 / (s * s))
        .collect();
    sc.robust = robust_objective(0.1, &inv_sq, &inv_sq);
    sc.noise = fifth_of_ellipsoid(&inv_sq);
    sc
}

/// The cart-pole swung up from hanging down (`theta = pi`) to upright at the start of the track
/// in 3 s, `|force| <= 20 N`, RK4.
fn cart_pole() -> Scenario {
    let mut sc = Scenario::new(60, 0.05, vec![0.0, PI, 0.0, 0.0], vec![0.0; 4]);
    sc.integrator = Integrator::Rk4;
    sc.terminal_constraint = true;
    sc.cost.q = diag(&[1.0, 1.0, 0.1, 0.1]);
    sc.cost.r = diag(&[0.01]);
    sc.bounds.control_lower = Some(vec![-20.0]);
    sc.bounds.control_upper = Some(vec![20.0]);
    sc.robust = robust_objective(1.0, &[25.0, 25.0, 4.0, 4.0], &[1.0; 4]);
    sc.noise = fifth_of_ellipsoid(&[25.0, 25.0, 4.0, 4.0]);
    sc.initial_guess.trajectory = TrajectoryGuess::Linear;
    sc
}

/// The acrobot swung up from hanging down to balanced upright in 4 s, `|tau| <= 20 N m`, RK4.
fn acrobot() -> Scenario {
    let mut sc = Scenario::new(80, 0.05, vec![0.0; 4], vec![PI, 0.0, 0.0, 0.0]);
    sc.integrator = Integrator::Rk4;
    sc.terminal_constraint = true;
    sc.cost.q = diag(&[1.0, 1.0, 0.1, 0.1]);
    sc.cost.r = diag(&[0.01]);
    sc.bounds.control_lower = Some(vec![-20.0]);
    sc.bounds.control_upper = Some(vec![20.0]);
    sc.robust = robust_objective(1.0, &[25.0, 25.0, 4.0, 4.0], &[1.0; 4]);
    sc.noise = fifth_of_ellipsoid(&[25.0, 25.0, 4.0, 4.0]);
    sc.initial_guess.trajectory = TrajectoryGuess::Linear;
    sc
}

/// Deviation scales of the planar quadrotor: 10 cm, 5 cm, 0.02 rad, 0.2 m/s, 0.2 m/s, 0.1 rad/s.
const QUAD_SCALE: [f64; 6] = [0.1, 0.05, 0.02, 0.2, 0.2, 0.1];

/// The planar quadrotor flown from hover at the origin to hover at `(1, 1)` m in 2 s, thrusts
/// within `[0, m g]` each, starting from the straight line at hover thrust, RK4. Distinct
/// deviation scales keep the top eigenvalue of `H_k` simple: the rows of `M` for the positions
/// do not depend on `W`, and with equal scales they would tie at the optimum.
fn planar_quadrotor() -> Scenario {
    let quad = PlanarQuadrotor::default();
    let hover = quad.m * quad.g / 2.0;
    let n = 40;
    let goal = vec![1.0, 1.0, 0.0, 0.0, 0.0, 0.0];
    let mut sc = Scenario::new(n, 0.05, vec![0.0; 6], goal.clone());
    sc.integrator = Integrator::Rk4;
    sc.terminal_constraint = true;
    sc.cost.q = diag(&[1.0, 1.0, 1.0, 0.1, 0.1, 0.1]);
    sc.cost.r = diag(&[0.1, 0.1]);
    sc.bounds.control_lower = Some(vec![0.0, 0.0]);
    sc.bounds.control_upper = Some(vec![2.0 * hover, 2.0 * hover]);
    let inv_sq: Vec<f64> = QUAD_SCALE.iter().map(|s| 1.0 / (s * s)).collect();
    sc.robust = robust_objective(0.01, &inv_sq, &inv_sq);
    sc.noise = fifth_of_ellipsoid(&inv_sq);
    let states = (0..=n)
        .map(|k| {
            let t = k as f64 / n as f64;
            goal.iter().map(|g| g * t).collect()
        })
        .collect();
    sc.initial_guess.trajectory = TrajectoryGuess::Given {
        states,
        controls: vec![vec![hover, hover]; n],
    };
    sc
}

/// The double integrator moved 1 m and brought to rest in 2 s, `|force| <= 2 N`.
fn double_integrator() -> Scenario {
    let mut sc = Scenario::new(40, 0.05, vec![0.0, 0.0], vec![1.0, 0.0]);
    sc.integrator = Integrator::Euler;
    sc.terminal_constraint = true;
    sc.cost.q = diag(&[1.0, 0.1]);
    sc.cost.r = diag(&[0.1]);
    sc.bounds.control_lower = Some(vec![-2.0]);
    sc.bounds.control_upper = Some(vec![2.0]);
    sc.robust = robust_objective(1.0, &[1.0, 1.0], &[1.0, 1.0]);
    sc.noise = fifth_of_ellipsoid(&[1.0, 1.0]);
    sc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_registered_model_has_a_valid_default() {
        for entry in crate::all() {
            let sc = default_scenario(entry.name)
                .unwrap_or_else(|| panic!("no default scenario for {}", entry.name));
            sc.validate(entry.nx, entry.nu)
                .unwrap_or_else(|e| panic!("{}: {e}", entry.name));
        }
        assert!(default_scenario("no-such-robot").is_none());
    }

    /// Every default scenario is evaluated against noise inside its deviation ellipsoid: each
    /// half-width is positive and at most the ellipsoid's extent along its state.
    #[test]
    fn every_default_scenario_has_noise_inside_its_ellipsoid() {
        for entry in crate::all() {
            let sc = default_scenario(entry.name).expect("registered");
            let NoiseModel::Uniform { half_width } = &sc.noise else {
                panic!("{}: no uniform noise model", entry.name);
            };
            let Some(robust_core::transcription::Weight::Diagonal(s)) = &sc.robust.s else {
                panic!("{}: no diagonal S", entry.name);
            };
            for (i, (h, s)) in half_width.iter().zip(s).enumerate() {
                let extent = 1.0 / s.sqrt();
                assert!(
                    *h > 0.0 && *h <= extent,
                    "{} state {i}: {h} vs {extent}",
                    entry.name
                );
            }
        }
    }
}
