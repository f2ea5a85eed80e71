//! The ball and beam whose model carries the servo's actuator (`ball-and-beam-servo`): its
//! plant against `ball-and-beam`'s (the same rig), the actuator's approximations measured on
//! the paper-like plant, and the learning loop on a short horizon.

use robust_core::Model;
use robust_core::derivatives::{Discretization, Integrator};
use robust_core::ipm::{Observer, Settings, Silent};
use robust_core::learn::{self, LearnObserver, LearnSettings, Plant};
use robust_core::lqr::LqrWeights;
use robust_core::sim::{self, MonteCarloSettings, Policy};
use robust_models::{BallAndBeam, BallAndBeamServo, plants};

const DT: f64 = 0.02;

fn disc() -> Discretization {
    Discretization::new(Integrator::Euler, DT).unwrap()
}

fn paper() -> Vec<String> {
    vec!["paper".to_string()]
}

/// A command sequence that starts at 0 (where the servo rests) and steps every 7 periods
/// through values in `[-0.1, 0.1]` (the golden-ratio sequence, so no two steps repeat).
fn commands(n: usize, phase: f64) -> Vec<[f64; 1]> {
    (0..n)
        .map(|k| {
            if k < 3 {
                return [0.0];
            }
            let step = (k / 7) as f64;
            let t = (phase + step * 0.618_033_988_749_895).fract();
            [0.2 * t - 0.1]
        })
        .collect()
}

/// The open-loop rollout of `controls` on `plant` from `x0`, without noise.
fn open_loop<P: Plant<NX, 1>, const NX: usize>(
    plant: &P,
    x0: [f64; NX],
    controls: &[[f64; 1]],
) -> Vec<[f64; NX]> {
    let states = vec![x0; controls.len() + 1];
    let rollout = learn::plant::rollout(
        plant,
        &states,
        controls,
        &Policy::OpenLoop,
        &sim::NoiseDraw::zero(controls.len()),
        &Default::default(),
    )
    .unwrap();
    assert_eq!(rollout.states.len(), controls.len() + 1);
    rollout.states
}

#[test]
fn the_servo_plant_is_the_ball_and_beam_rig_with_its_actuator_in_the_states() {
    let controls = commands(100, 0.3);
    let rig = plants::build("ball-and-beam", BallAndBeam::default(), disc(), &paper()).unwrap();
    let servo = plants::build(
        "ball-and-beam-servo",
        BallAndBeamServo::default(),
        disc(),
        &paper(),
    )
    .unwrap();
    assert_eq!(
        (servo.actuator, servo.substeps, servo.effects.len()),
        (rig.actuator, rig.substeps, rig.effects.len())
    );
    let ball = open_loop(&rig, [0.15, 0.0, 0.0, 0.0], &controls);
    let both = open_loop(&servo, [0.15, 0.0, 0.0, 0.0, 0.0, 0.0], &controls);
    for (k, (a, b)) in ball.iter().zip(&both).enumerate() {
        // The same arithmetic on the four physical states: the same trajectory to rounding.
        for i in 0..4 {
            assert!(
                (a[i] - b[i]).abs() <= 1e-12 * (1.0 + a[i].abs()),
                "step {k}, state {i}: {} vs {}",
                a[i],
                b[i]
            );
        }
        // theta_d is the command of the period before (one period's delay) ...
        let expected_d = if k == 0 { 0.0 } else { controls[k - 1][0] };
        assert_eq!(b[5], expected_d, "step {k}");
    }
    // ... and theta_r the servo's exact lag towards it.
    let keep = (-DT / 0.05_f64).exp();
    for k in 1..both.len() - 1 {
        let (r, d) = (both[k][4], both[k][5]);
        let next = d + (r - d) * keep;
        assert!((both[k + 1][4] - next).abs() < 1e-12, "step {k}");
    }
    // The ball did move: the comparison is not of two resting balls.
    assert!((ball[100][0] - 0.15).abs() > 0.05, "{:?}", ball[100]);
}

#[test]
fn the_servo_plant_options_follow_the_model_and_refuse_a_fractional_delay() {
    let none = plants::build(
        "ball-and-beam-servo",
        BallAndBeamServo::default(),
        disc(),
        &[],
    )
    .unwrap();
    assert!(!none.has_structure(), "no option: the model itself");
    let slow = plants::build(
        "ball-and-beam-servo",
        BallAndBeamServo::default(),
        disc(),
        &["tau=0.08".to_string(), "t_delay=0.04".to_string()],
    )
    .unwrap();
    assert_eq!((slow.actuator.lag, slow.actuator.delay), (0.08, 2));
    assert!(slow.actuator_states().is_some());
    let overridden = plants::build(
        "ball-and-beam-servo",
        BallAndBeamServo::default(),
        disc(),
        &["paper".to_string(), "delay=0".to_string()],
    )
    .unwrap();
    assert_eq!(
        (overridden.actuator.lag, overridden.actuator.delay),
        (0.05, 0)
    );
    let e = plants::build(
        "ball-and-beam-servo",
        BallAndBeamServo::default(),
        disc(),
        &["t_delay=0.03".to_string()],
    )
    .unwrap_err();
    assert!(e.to_string().contains("t_delay / dt"), "{e}");
}

/// One approximation of the servo's delay and lag, stepped with explicit Euler at `DT` as the
/// solver's model steps it: the reference the beam's loop sees in each period.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Servo {
    /// No actuator (`ball-and-beam`): the command itself.
    None,
    /// The delay as a lag of one period, then the lag (`ball-and-beam-servo`).
    DelayAsLag,
    /// A first-order Pade state for the delay, then the lag.
    Pade,
    /// The delay folded into one lag of `tau + t_delay`.
    Folded,
}

impl Servo {
    /// The reference of every period for the command sequence `u`, from rest at 0.
    fn references(self, u: &[[f64; 1]]) -> Vec<f64> {
        let (tau, t) = (0.05, DT);
        let (mut r, mut d, mut p) = (0.0, 0.0, 0.0);
        let mut out = Vec::with_capacity(u.len());
        for uk in u {
            let u = uk[0];
            match self {
                Servo::None => out.push(u),
                Servo::DelayAsLag => {
                    out.push(r);
                    (r, d) = (r + DT * (d - r) / tau, d + DT * (u - d) / t);
                }
                Servo::Pade => {
                    out.push(r);
                    // e^(-sT) ~ (1 - sT/2) / (1 + sT/2): p' = 2 (u - p) / T, delayed 2 p - u.
                    (r, p) = (r + DT * (2.0 * p - u - r) / tau, p + DT * 2.0 * (u - p) / t);
                }
                Servo::Folded => {
                    out.push(r);
                    r += DT * (u - r) / (tau + t);
                }
            }
        }
        out
    }
}

/// The root-mean-square one-step residual of the ball and beam's four states on the
/// paper-like plant, in the scenario's deviation scales, when the model's beam loop is driven
/// by `servo`'s reference.
fn residual(servo: Servo) -> f64 {
    let rig = plants::build("ball-and-beam", BallAndBeam::default(), disc(), &paper()).unwrap();
    let model = BallAndBeam::default();
    let scale = [0.01, 0.05, 0.02, 0.2];
    let (mut sum, mut count) = (0.0, 0);
    for phase in [0.1, 0.35, 0.6, 0.85] {
        let u = commands(100, phase);
        let x = open_loop(&rig, [0.0; 4], &u);
        for (k, r) in servo.references(&u).into_iter().enumerate() {
            let predicted = disc().step(&model, &x[k], &[r]);
            for i in 0..4 {
                sum += ((x[k + 1][i] - predicted[i]) / scale[i]).powi(2);
                count += 1;
            }
        }
    }
    (sum / count as f64).sqrt()
}

/// Measured (docs/learning.md): none 0.1893, delay as a lag 0.0223, Pade 0.1223, folded 0.0595.
#[test]
fn the_delay_as_a_lag_of_one_period_leaves_the_smallest_residual() {
    let [none, delay_as_lag, pade, folded] =
        [Servo::None, Servo::DelayAsLag, Servo::Pade, Servo::Folded].map(residual);
    println!(
        "residual: none {none:.4}, delay as a lag {delay_as_lag:.4}, Pade {pade:.4}, folded {folded:.4}"
    );
    assert!(
        delay_as_lag < 0.5 * folded,
        "{delay_as_lag} vs folded {folded}"
    );
    assert!(delay_as_lag < 0.5 * pade, "{delay_as_lag} vs Pade {pade}");
    assert!(
        folded < none && pade < none,
        "{folded}, {pade} vs none {none}"
    );
}

struct Quiet(Silent);

impl LearnObserver<6, 1> for Quiet {
    fn solver(&mut self) -> &mut dyn Observer {
        &mut self.0
    }
}

#[test]
fn the_loop_runs_on_the_servo_model_over_a_short_horizon() {
    let mut scenario = robust_models::scenarios::default_scenario("ball-and-beam-servo").unwrap();
    scenario.horizon = 25;
    scenario.x0[0] = 0.05;
    let plant = plants::build(
        "ball-and-beam-servo",
        BallAndBeamServo::default(),
        disc(),
        &paper(),
    )
    .unwrap();
    let mut settings = LearnSettings::new(MonteCarloSettings {
        samples: 10,
        noise: scenario.noise.clone(),
        ..MonteCarloSettings::default()
    });
    settings.episodes = 1;
    settings.rollouts = 4;
    settings.gp.inducing = 40;
    settings.gp.hyper_points = 40;
    settings.mean_derivatives = learn::MeanDerivatives::FirstOrder;
    let learned = learn::run(
        &BallAndBeamServo::default(),
        &plant,
        &scenario,
        &Settings::default(),
        &settings,
        &LqrWeights::default(),
        &mut Quiet(Silent),
    )
    .unwrap();
    assert_eq!(learned.episodes.len(), 2);
    assert!(learned.episodes[0].solution.status.is_success());
    let last = &learned.episodes[1];
    assert_eq!(last.record.data_points, learned.data.len());
    assert!(learned.data.len() > 50, "{}", learned.data.len());
    assert_eq!(last.record.deployed, last.solution.status.is_success());
    let s_stages = last.s_stages.as_ref().unwrap();
    assert_eq!(s_stages.len(), 25);
    assert!(
        last.record.closed_loop_final_state_errors.len() == 6
            && last.record.closed_loop_final_error.is_finite()
    );
    // The learned model predicts the plant's next state better than the nominal one on the
    // data (the residual's mean is fitted to them).
    let model = learned.model.as_ref().unwrap();
    let (mut nominal, mut corrected) = (0.0, 0.0);
    let data = &learned.data;
    for ((x, u), next) in data.states.iter().zip(&data.controls).zip(&data.next) {
        let a = disc().step(&BallAndBeamServo::default(), x, u);
        let b = disc().step(model, x, u);
        nominal += (0..6).map(|i| (a[i] - next[i]).powi(2)).sum::<f64>();
        corrected += (0..6).map(|i| (b[i] - next[i]).powi(2)).sum::<f64>();
    }
    assert!(corrected < 0.5 * nominal, "{corrected} vs {nominal}");
}
