//! Each robot's dynamics at hand-computed points, against equations written out independently.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_6, PI};

use robust_core::Model;
use robust_models::{Acrobot, BallAndBeam, BallAndBeamServo, CartPole, PlanarQuadrotor, all};

fn assert_close(got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len());
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= 1e-12 * (1.0 + w.abs()),
            "component {i}: got {g}, want {w} (all: {got:?} vs {want:?})"
        );
    }
}

#[test]
fn registry_lists_the_seven_robots() {
    let names: Vec<&str> = all().iter().map(|e| e.name).collect();
    assert_eq!(
        names,
        [
            "pendulum",
            "ball-and-beam",
            "cart-pole",
            "acrobot",
            "planar-quadrotor",
            "double-integrator",
            "ball-and-beam-servo"
        ]
    );
    let sizes: Vec<(usize, usize)> = all().iter().map(|e| (e.nx, e.nu)).collect();
    assert_eq!(
        sizes,
        [(2, 1), (4, 1), (4, 1), (4, 1), (6, 2), (2, 1), (6, 1)]
    );
}

#[test]
fn ball_and_beam_on_a_level_beam_at_rest() {
    let bb = BallAndBeam::default();
    // Level beam, ball at rest: no force on the ball; the servo pulls towards the reference.
    let f = bb.dynamics(&[0.1, 0.0, 0.0, 0.0], &[0.2]);
    assert_close(&f, &[0.0, 0.0, 0.0, 15.0 * 15.0 * 0.2]);
}

#[test]
fn ball_and_beam_rolling_on_a_tilted_beam() {
    let bb = BallAndBeam::default();
    let (x, v, th, om, r) = (0.05, 0.3, FRAC_PI_6, -0.4, 0.1);
    let f = bb.dynamics(&[x, v, th, om], &[r]);
    let m = 0.064;
    let g = 9.81;
    let i = 0.4 * m * 0.0127 * 0.0127;
    let dry = 0.005 * m * g * th.cos() * (v / 0.01_f64).tanh();
    let xdd = (m * x * om * om - 0.01 * v - dry - m * g * th.sin()) / (i / (0.0127 * 0.0127) + m);
    let thdd = 225.0 * (r - th) - 2.0 * 0.7 * 15.0 * om;
    assert_close(&f, &[v, xdd, om, thdd]);
    // The solid ball accelerates at 5/7 of a frictionless sliding block.
    let mut no_friction = bb;
    no_friction.set_param("b1", 0.0).expect("b1");
    no_friction.set_param("b2", 0.0).expect("b2");
    let f = no_friction.dynamics(&[0.0, 0.0, th, 0.0], &[th]);
    assert_close(&f, &[0.0, -5.0 / 7.0 * g * th.sin(), 0.0, 0.0]);
}

/// The servo model's ball and beam is `ball-and-beam` driven by the lagged reference, and its
/// two actuator states are first-order lags: the delay's towards the command, the servo's
/// towards the delayed command.
#[test]
fn ball_and_beam_servo_is_the_ball_and_beam_behind_two_lags() {
    let servo = BallAndBeamServo::default();
    let (x, v, th, om, r, d, cmd) = (0.05, 0.3, FRAC_PI_6, -0.4, 0.1, -0.05, 0.2);
    let f = servo.dynamics(&[x, v, th, om, r, d], &[cmd]);
    let plain = BallAndBeam::default().dynamics(&[x, v, th, om], &[r]);
    assert_close(&f[..4], &plain);
    assert_close(&f[4..], &[(d - r) / 0.05, (cmd - d) / 0.02]);
}

#[test]
fn cart_pole_upright_and_horizontal() {
    let cp = CartPole::default();
    // Upright at rest with a push: theta'' = -(u/M) / (l (4/3 - m/M)).
    let f = cp.dynamics(&[0.0, 0.0, 0.0, 0.0], &[1.1]);
    let thdd = -(1.1 / 1.1) / (0.5 * (4.0 / 3.0 - 0.1 / 1.1));
    let xdd = (1.1 - 0.1 * 0.5 * thdd) / 1.1;
    assert_close(&f, &[0.0, 0.0, xdd, thdd]);
    // Pole horizontal, at rest, no force: theta'' = g / (4/3 l) as for a free rod on a pivot.
    let f = cp.dynamics(&[0.0, FRAC_PI_2, 0.0, 0.0], &[0.0]);
    let thdd = 9.8 / (0.5 * 4.0 / 3.0);
    assert_close(
        &f,
        &[0.0, 0.0, -0.1 * 0.5 * thdd * FRAC_PI_2.cos() / 1.1, thdd],
    );
}

#[test]
fn acrobot_satisfies_the_manipulator_equation() {
    let ac = Acrobot::default();
    let (q1, q2, w1, w2, tau) = (0.7, -1.2, 0.9, -0.3, 0.8);
    let f = ac.dynamics(&[q1, q2, w1, w2], &[tau]);
    assert_close(&f[..2], &[w1, w2]);
    let (a1, a2) = (f[2], f[3]);
    // Spong's parameters, equations written out independently of the model.
    let (m1, m2, l1, lc1, lc2, i1, i2, g) = (1.0, 1.0, 1.0, 0.5, 1.0, 0.083, 0.33, 9.8);
    let c2: f64 = f64::cos(q2);
    let m11 = m1 * lc1 * lc1 + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * c2) + i1 + i2;
    let m12 = m2 * (lc2 * lc2 + l1 * lc2 * c2) + i2;
    let m22 = m2 * lc2 * lc2 + i2;
    let h = m2 * l1 * lc2 * q2.sin();
    let r1 = m11 * a1 + m12 * a2 - h * (2.0 * w1 * w2 + w2 * w2)
        + (m1 * lc1 + m2 * l1) * g * q1.sin()
        + m2 * lc2 * g * (q1 + q2).sin();
    let r2 = m12 * a1 + m22 * a2 + h * w1 * w1 + m2 * lc2 * g * (q1 + q2).sin() - tau;
    assert!(r1.abs() < 1e-12 && r2.abs() < 1e-12, "residuals {r1}, {r2}");
    // Upright and straight is an equilibrium.
    let f = ac.dynamics(&[PI, 0.0, 0.0, 0.0], &[0.0]);
    assert!(f.iter().all(|v| v.abs() < 1e-12), "{f:?}");
}

#[test]
fn planar_quadrotor_hovers_and_rolls() {
    let q = PlanarQuadrotor::default();
    let hover = 0.486 * 9.81 / 2.0;
    let f = q.dynamics(&[1.0, 2.0, 0.0, 0.3, -0.2, 0.1], &[hover, hover]);
    assert_close(&f, &[0.3, -0.2, 0.1, 0.0, 0.0, 0.0]);
    // Tilted by 30 degrees with unequal thrusts.
    let f = q.dynamics(&[0.0, 0.0, FRAC_PI_6, 0.0, 0.0, 0.0], &[3.0, 2.0]);
    assert_close(
        &f,
        &[
            0.0,
            0.0,
            0.0,
            -5.0 * 0.5 / 0.486,
            5.0 * FRAC_PI_6.cos() / 0.486 - 9.81,
            0.25 * 1.0 / 0.00383,
        ],
    );
    let info = PlanarQuadrotor::info();
    assert_eq!(info.controls[0].lower, 0.0);
    assert_eq!(info.controls[1].upper, f64::INFINITY);
    assert_eq!(info.states[0].lower, f64::NEG_INFINITY);
}
