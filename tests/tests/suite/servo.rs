//! The ball and beam whose model carries the servo's actuator (`ball-and-beam-servo`): its
//! plant against `ball-and-beam`'s (the same rig), the actuator's approximations measured on
//! the paper-like plant, and the learning loop on a short horizon.

use nalgebra::{DMatrix, DVector};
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
    assert!((ball[100][0] - 0.15).abs() > 0.01, "{:?}", ball[100]);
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
    /// For the command sequence `u` from rest at 0, per period: the reference the beam's
    /// loop sees and the approximation's own states (what its model would carry).
    fn trace(self, u: &[[f64; 1]]) -> Vec<(f64, Vec<f64>)> {
        let (tau, t) = (0.05, DT);
        let (mut r, mut d, mut p) = (0.0, 0.0, 0.0);
        let mut out = Vec::with_capacity(u.len());
        for uk in u {
            let u = uk[0];
            match self {
                Servo::None => out.push((u, vec![])),
                Servo::DelayAsLag => {
                    out.push((r, vec![r, d]));
                    (r, d) = (r + DT * (d - r) / tau, d + DT * (u - d) / t);
                }
                Servo::Pade => {
                    out.push((r, vec![r, p]));
                    // e^(-sT) ~ (1 - sT/2) / (1 + sT/2): p' = 2 (u - p) / T, delayed 2 p - u.
                    (r, p) = (r + DT * (2.0 * p - u - r) / tau, p + DT * 2.0 * (u - p) / t);
                }
                Servo::Folded => {
                    out.push((r, vec![r]));
                    r += DT * (u - r) / (tau + t);
                }
            }
        }
        out
    }
}

/// The one-step residual of the ball and beam's four states on the paper-like plant, in the
/// scenario's deviation scales, when the model's beam loop is driven by `servo`'s reference:
/// its root mean square, and what remains of it after the best affine function of the
/// model's own state and control (`x_k`, the approximation's states, `u_k`), the part a
/// residual model on that state can learn.
fn residual(servo: Servo) -> (f64, f64) {
    let rig = plants::build("ball-and-beam", BallAndBeam::default(), disc(), &paper()).unwrap();
    let model = BallAndBeam::default();
    let scale = [0.01, 0.05, 0.02, 0.2];
    let (mut features, mut residuals) = (Vec::new(), Vec::new());
    for phase in [0.1, 0.35, 0.6, 0.85] {
        let u = commands(100, phase);
        let x = open_loop(&rig, [0.0; 4], &u);
        for (k, (r, states)) in servo.trace(&u).into_iter().enumerate() {
            let predicted = disc().step(&model, &x[k], &[r]);
            residuals.push(std::array::from_fn::<f64, 4, _>(|i| {
                (x[k + 1][i] - predicted[i]) / scale[i]
            }));
            let mut z: Vec<f64> = x[k].to_vec();
            z.extend(states);
            z.extend([u[k][0], 1.0]);
            features.push(z);
        }
    }
    let (n, m) = (features.len(), features[0].len());
    let a = DMatrix::from_fn(n, m, |i, j| features[i][j]);
    let svd = a.clone().svd(true, true);
    let (mut raw, mut left) = (0.0, 0.0);
    for i in 0..4 {
        let b = DVector::from_iterator(n, residuals.iter().map(|r| r[i]));
        let fit = svd.solve(&b, 1e-12).unwrap();
        raw += b.norm_squared();
        left += (&b - &a * fit).norm_squared();
    }
    let count = (4 * n) as f64;
    ((raw / count).sqrt(), (left / count).sqrt())
}

/// Measured (docs/learning.md), raw and after the affine fit: none 0.601 and 0.131, delay as
/// a lag 0.126 and 0.0132, Pade 1.393 and 0.0311, folded 0.089 and 0.0258. Folding the delay
/// into the lag leaves the smaller raw residual, but of the command history; the delay's own
/// state leaves half as much that its model cannot learn.
#[test]
fn the_delay_as_a_lag_leaves_the_smallest_residual_a_model_of_its_state_can_learn() {
    let [none, delay_as_lag, pade, folded] =
        [Servo::None, Servo::DelayAsLag, Servo::Pade, Servo::Folded].map(residual);
    println!(
        "residual (raw, after the affine fit): none {none:.4?}, delay as a lag \
         {delay_as_lag:.4?}, Pade {pade:.4?}, folded {folded:.4?}"
    );
    // Without the delay's state the residual is the command history's, which no function of
    // the state explains; with it, most of it is.
    assert!(
        delay_as_lag.1 < 0.6 * folded.1,
        "{delay_as_lag:?} vs folded {folded:?}"
    );
    assert!(
        delay_as_lag.1 < 0.5 * pade.1,
        "{delay_as_lag:?} vs Pade {pade:?}"
    );
    assert!(folded.0 < none.0, "{folded:?} vs none {none:?}");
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
    // 0.8 s: the shortest horizon in which the ball is stopped from 15 cm (0.5 s is
    // infeasible).
    scenario.horizon = 40;
    let plant = plants::build(
        "ball-and-beam-servo",
        BallAndBeamServo::default(),
        disc(),
        &paper(),
    )
    .unwrap();
    let mut settings = LearnSettings::new(MonteCarloSettings {
        samples: 5,
        noise: scenario.noise.clone(),
        ..MonteCarloSettings::default()
    });
    settings.episodes = 1;
    settings.rollouts = 3;
    settings.gp.inducing = 20;
    settings.gp.hyper_points = 20;
    settings.mean_derivatives = learn::MeanDerivatives::SecondOrder;
    // The nominal solve takes 17 iterations; the re-solve is cut short (CI time), deployed
    // or not by its status.
    let solver = Settings {
        max_iter: 40,
        ..Settings::default()
    };
    let learned = learn::run(
        &BallAndBeamServo::default(),
        &plant,
        &scenario,
        &solver,
        &settings,
        &LqrWeights::default(),
        &mut Quiet(Silent),
    )
    .unwrap();
    assert_eq!(learned.episodes.len(), 2);
    assert!(learned.episodes[0].solution.status.is_success());
    let last = &learned.episodes[1];
    assert_eq!(last.record.data_points, learned.data.len());
    assert!(learned.data.len() > 60, "{}", learned.data.len());
    assert_eq!(last.record.deployed, last.solution.status.is_success());
    let s_stages = last.s_stages.as_ref().unwrap();
    assert_eq!(s_stages.len(), 40);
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
