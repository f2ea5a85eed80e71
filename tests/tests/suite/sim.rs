//! Closed-loop Monte Carlo and TVLQR against answers known in closed form.

use nalgebra::{Matrix2, SMatrix, Vector2};
use robust_core::derivatives::{Discretization, Integrator};
use robust_core::lqr::{LqrError, LqrWeights, TuneError, WeightGrid, riccati, tune, tvlqr};
use robust_core::model::{Model, ModelError, ModelInfo, ParamInfo, Scalar, VarInfo};
use robust_core::sim::{
    MonteCarloSettings, NoiseDraw, NoiseModel, Policy, Saturation, SimError, monte_carlo, rollout,
    summarize,
};

const FREE: f64 = f64::INFINITY;

/// A damped pendulum `ml^2 theta'' = u - b theta' - m g l sin(theta)`, with |u| <= 1.7.
#[derive(Debug, Clone)]
struct Pendulum;

static PENDULUM_INFO: ModelInfo = ModelInfo {
    name: "TestPendulum",
    doc: "Damped pendulum.",
    states: &[
        VarInfo {
            name: "theta",
            unit: "rad",
            lower: -FREE,
            upper: FREE,
        },
        VarInfo {
            name: "omega",
            unit: "rad/s",
            lower: -FREE,
            upper: FREE,
        },
    ],
    controls: &[VarInfo {
        name: "torque",
        unit: "N m",
        lower: -1.7,
        upper: 1.7,
    }],
    params: &[],
};

impl Model<2, 1> for Pendulum {
    fn info() -> &'static ModelInfo {
        &PENDULUM_INFO
    }
    fn params(&self) -> Vec<f64> {
        Vec::new()
    }
    fn set_param(&mut self, name: &str, _value: f64) -> Result<(), ModelError> {
        Err(robust_core::model::unknown_parameter(Self::info(), name))
    }
    fn dynamics<D: Scalar>(&self, x: &[D; 2], u: &[D; 1]) -> [D; 2] {
        [x[1], u[0] - x[1] * 0.1 - x[0].sin() * 9.81]
    }
}

/// `xdot = Ac x + Bc u`: with explicit Euler `A = I + dt Ac`, `B = dt Bc` exactly.
#[derive(Debug, Clone)]
struct Linear;

const AC: [[f64; 2]; 2] = [[0.0, 1.0], [2.0, -0.5]];
const BC: [f64; 2] = [0.0, 1.0];

static LINEAR_INFO: ModelInfo = ModelInfo {
    name: "Linear",
    doc: "An unstable linear system.",
    states: &[
        VarInfo {
            name: "p",
            unit: "m",
            lower: -FREE,
            upper: FREE,
        },
        VarInfo {
            name: "v",
            unit: "m/s",
            lower: -FREE,
            upper: FREE,
        },
    ],
    controls: &[VarInfo {
        name: "f",
        unit: "N",
        lower: -1.0,
        upper: 1.0,
    }],
    params: &[ParamInfo {
        name: "unused",
        default: 0.0,
        unit: "",
        doc: "Not used.",
    }],
};

impl Model<2, 1> for Linear {
    fn info() -> &'static ModelInfo {
        &LINEAR_INFO
    }
    fn params(&self) -> Vec<f64> {
        vec![0.0]
    }
    fn set_param(&mut self, name: &str, _value: f64) -> Result<(), ModelError> {
        Err(robust_core::model::unknown_parameter(Self::info(), name))
    }
    fn dynamics<D: Scalar>(&self, x: &[D; 2], u: &[D; 1]) -> [D; 2] {
        [
            x[0] * AC[0][0] + x[1] * AC[0][1] + u[0] * BC[0],
            x[0] * AC[1][0] + x[1] * AC[1][1] + u[0] * BC[1],
        ]
    }
}

/// `xdot = 0`: the state only moves by the noise.
#[derive(Debug, Clone)]
struct Still;

static STILL_INFO: ModelInfo = ModelInfo {
    name: "Still",
    doc: "Nothing moves.",
    states: &[
        VarInfo {
            name: "a",
            unit: "",
            lower: -FREE,
            upper: FREE,
        },
        VarInfo {
            name: "b",
            unit: "",
            lower: -FREE,
            upper: FREE,
        },
    ],
    controls: &[VarInfo {
        name: "u",
        unit: "",
        lower: -FREE,
        upper: FREE,
    }],
    params: &[],
};

impl Model<2, 1> for Still {
    fn info() -> &'static ModelInfo {
        &STILL_INFO
    }
    fn params(&self) -> Vec<f64> {
        Vec::new()
    }
    fn set_param(&mut self, name: &str, _value: f64) -> Result<(), ModelError> {
        Err(robust_core::model::unknown_parameter(Self::info(), name))
    }
    fn dynamics<D: Scalar>(&self, _x: &[D; 2], u: &[D; 1]) -> [D; 2] {
        [u[0] * 0.0, u[0] * 0.0]
    }
}

const DT: f64 = 1.0 / 30.0;

fn euler() -> Discretization {
    Discretization {
        integrator: Integrator::Euler,
        dt: DT,
    }
}

/// A nominal trajectory made by simulating `controls` open loop from `x0` without noise.
fn nominal<M: Model<2, 1>>(model: &M, x0: [f64; 2], controls: &[[f64; 1]]) -> Vec<[f64; 2]> {
    let disc = euler();
    let mut states = vec![x0];
    for u in controls {
        let next = disc.step(model, states.last().unwrap(), u);
        states.push(next);
    }
    states
}

fn swing_controls(n: usize) -> Vec<[f64; 1]> {
    (0..n).map(|k| [1.5 * (0.15 * k as f64).sin()]).collect()
}

fn paper_settings(samples: usize, seed: u64) -> MonteCarloSettings {
    MonteCarloSettings {
        samples,
        seed,
        noise: NoiseModel::paper_pendulum(),
        ..MonteCarloSettings::default()
    }
}

fn pendulum_policies(n: usize) -> Vec<Policy<2, 1>> {
    let w = SMatrix::<f64, 1, 2>::new(-2.5, -1.0);
    let k: Vec<_> = (0..n)
        .map(|k| SMatrix::<f64, 1, 2>::new(-3.0 - 0.01 * k as f64, -1.5))
        .collect();
    vec![
        Policy::Constant(w),
        Policy::OpenLoop,
        Policy::TimeVarying(k),
    ]
}

#[test]
fn monte_carlo_is_reproducible_and_independent_of_threads() {
    let controls = swing_controls(120);
    let states = nominal(&Pendulum, [0.0, 0.0], &controls);
    let policies = pendulum_policies(120);
    let run = |settings: &MonteCarloSettings| {
        monte_carlo(&Pendulum, &euler(), &states, &controls, &policies, settings).unwrap()
    };
    let base = paper_settings(24, 7);
    let first = run(&base);
    let again = run(&base);
    let one_thread = run(&MonteCarloSettings {
        threads: 1,
        ..base.clone()
    });
    let four_threads = run(&MonteCarloSettings {
        threads: 4,
        ..base.clone()
    });
    assert_eq!(first, again);
    assert_eq!(first, one_thread);
    assert_eq!(first, four_threads);
    assert_eq!(first[0].samples.len(), 24);

    let other_seed = run(&MonteCarloSettings {
        seed: 8,
        ..base.clone()
    });
    assert_ne!(
        first[1].statistics.norm.mean, other_seed[1].statistics.norm.mean,
        "a different seed must give different noise"
    );

    // Sample i's noise depends only on (seed, i): 12 samples are the first 12 of 24.
    let fewer = run(&MonteCarloSettings {
        samples: 12,
        ..base.clone()
    });
    for p in 0..3 {
        assert_eq!(fewer[p].samples[..], first[p].samples[..12]);
    }
}

#[test]
fn progress_is_reported_once_per_sample() {
    use std::sync::atomic::{AtomicUsize, Ordering};
    let controls = swing_controls(20);
    let states = nominal(&Pendulum, [0.0, 0.0], &controls);
    let calls = AtomicUsize::new(0);
    robust_core::sim::monte_carlo_with_progress(
        &Pendulum,
        &euler(),
        &states,
        &controls,
        &pendulum_policies(20),
        &paper_settings(37, 1),
        &|| {
            calls.fetch_add(1, Ordering::Relaxed);
        },
    )
    .unwrap();
    assert_eq!(calls.load(Ordering::Relaxed), 37);
}

#[test]
fn a_sample_can_be_replayed_from_its_draw() {
    let controls = swing_controls(40);
    let states = nominal(&Pendulum, [0.0, 0.0], &controls);
    let settings = MonteCarloSettings {
        initial_noise: NoiseModel::Gaussian {
            variance: vec![0.01, 0.01],
        },
        ..paper_settings(6, 9)
    };
    let policy = Policy::Constant(SMatrix::<f64, 1, 2>::new(-2.0, -0.5));
    let mc = monte_carlo(
        &Pendulum,
        &euler(),
        &states,
        &controls,
        std::slice::from_ref(&policy),
        &settings,
    )
    .unwrap();
    let draw = NoiseDraw::<2>::draw(&settings, 4, 40).unwrap();
    assert_ne!(draw.initial, [0.0, 0.0]);
    let replay = rollout(
        &Pendulum,
        &euler(),
        &states,
        &controls,
        &policy,
        &draw,
        &Saturation::None,
    )
    .unwrap();
    assert_eq!(replay, mc[0].samples[4]);
    let bad = MonteCarloSettings {
        noise: NoiseModel::Uniform {
            half_width: vec![0.1],
        },
        ..settings
    };
    assert!(matches!(
        NoiseDraw::<2>::draw(&bad, 0, 40),
        Err(SimError::Dimension { got: 1, .. })
    ));
}

#[test]
fn policies_see_the_same_noise() {
    let controls = swing_controls(60);
    let states = nominal(&Pendulum, [0.0, 0.0], &controls);
    // A zero gain is open loop: identical rollouts only if the draws are shared.
    let policies = [Policy::Constant(SMatrix::zeros()), Policy::OpenLoop];
    let r = monte_carlo(
        &Pendulum,
        &euler(),
        &states,
        &controls,
        &policies,
        &paper_settings(10, 3),
    )
    .unwrap();
    assert_eq!(r[0].samples, r[1].samples);
    assert_eq!(r[0].statistics, r[1].statistics);
    assert!(r[1].statistics.norm.mean[60] > 0.0);
}

#[test]
fn zero_noise_gives_zero_error() {
    let controls = swing_controls(90);
    let states = nominal(&Pendulum, [0.1, -0.2], &controls);
    let settings = MonteCarloSettings {
        samples: 5,
        ..MonteCarloSettings::default()
    };
    let r = monte_carlo(
        &Pendulum,
        &euler(),
        &states,
        &controls,
        &pendulum_policies(90),
        &settings,
    )
    .unwrap();
    for m in &r {
        assert_eq!(m.diverged, 0);
        assert_eq!(m.statistics.count, vec![5; 91]);
        for series in std::iter::once(&m.statistics.norm).chain(&m.statistics.states) {
            for v in series
                .mean
                .iter()
                .chain(&series.std)
                .chain(&series.q05)
                .chain(&series.q50)
                .chain(&series.q95)
            {
                assert_eq!(*v, 0.0);
            }
        }
        for sample in &m.samples {
            assert_eq!(sample.states, states);
            assert_eq!(sample.controls, controls);
        }
    }
}

#[test]
fn summary_statistics_of_known_values() {
    let s = summarize(&[5.0, 1.0, 4.0, 2.0, 3.0]);
    assert_eq!(s.mean, 3.0);
    assert!((s.std - 2.5_f64.sqrt()).abs() < 1e-15);
    assert!((s.q05 - 1.2).abs() < 1e-15);
    assert_eq!(s.q25, 2.0);
    assert_eq!(s.q50, 3.0);
    assert_eq!(s.q75, 4.0);
    assert!((s.q95 - 4.8).abs() < 1e-15);
    let one = summarize(&[2.5]);
    assert_eq!((one.mean, one.std, one.q05, one.q95), (2.5, 0.0, 2.5, 2.5));
    assert!(summarize(&[]).mean.is_nan());
}

#[test]
fn uniform_initial_perturbation_has_the_known_distribution() {
    // With xdot = 0 and no process noise, |dx_i| = |U(-h, h)| ~ U(0, h) at every step:
    // mean h/2, std h/sqrt(12), quantile p at p h.
    let h = [0.4, 2.0];
    let n = 5;
    let controls = vec![[0.0]; n];
    let states = vec![[1.0, -1.0]; n + 1];
    let samples = 20_000;
    let settings = MonteCarloSettings {
        samples,
        seed: 11,
        initial_noise: NoiseModel::Uniform {
            half_width: h.to_vec(),
        },
        keep_samples: 0,
        ..MonteCarloSettings::default()
    };
    let r = monte_carlo(
        &Still,
        &euler(),
        &states,
        &controls,
        &[Policy::OpenLoop],
        &settings,
    )
    .unwrap();
    let stats = &r[0].statistics;
    assert!(r[0].samples.is_empty());
    for (i, hi) in h.iter().enumerate() {
        let s = &stats.states[i];
        // Standard error of the mean: h / sqrt(12 n); allow five of them.
        let tol = 5.0 * hi / (12.0 * samples as f64).sqrt();
        for k in 0..=n {
            assert!((s.mean[k] - hi / 2.0).abs() < tol, "mean {}", s.mean[k]);
            assert!(
                (s.std[k] - hi / 12f64.sqrt()).abs() < 2.0 * tol,
                "std {}",
                s.std[k]
            );
            assert!((s.q05[k] - 0.05 * hi).abs() < 2.0 * tol);
            assert!((s.q25[k] - 0.25 * hi).abs() < 2.0 * tol);
            assert!((s.q50[k] - 0.5 * hi).abs() < 2.0 * tol);
            assert!((s.q75[k] - 0.75 * hi).abs() < 2.0 * tol);
            assert!((s.q95[k] - 0.95 * hi).abs() < 2.0 * tol);
            assert!(s.q95[k] <= *hi);
        }
    }
}

#[test]
fn process_noise_accumulates_with_the_known_variance() {
    // With xdot = 0 the deviation is a random walk: after k steps its variance is k sigma^2,
    // with sigma^2 = h^2 / 3 for U(-h, h) and the given variance for the Gaussian.
    let n = 40;
    let controls = vec![[0.0]; n];
    let states = vec![[0.0, 0.0]; n + 1];
    let samples = 8_000;
    let cases = [
        (
            NoiseModel::Uniform {
                half_width: vec![0.2, 0.05],
            },
            [0.04 / 3.0, 0.0025 / 3.0],
        ),
        (
            NoiseModel::Gaussian {
                variance: vec![0.5, 0.01],
            },
            [0.5, 0.01],
        ),
    ];
    for (noise, variance) in cases {
        let settings = MonteCarloSettings {
            samples,
            seed: 5,
            noise,
            keep_samples: samples,
            ..MonteCarloSettings::default()
        };
        let r = monte_carlo(
            &Still,
            &euler(),
            &states,
            &controls,
            &[Policy::OpenLoop],
            &settings,
        )
        .unwrap();
        for i in 0..2 {
            let finals: Vec<f64> = r[0].samples.iter().map(|s| s.states[n][i]).collect();
            let mean = finals.iter().sum::<f64>() / samples as f64;
            let var = finals.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (samples - 1) as f64;
            let expected = n as f64 * variance[i];
            // Relative standard error of a variance estimate is about sqrt(2 / samples) = 1.6 %.
            assert!(
                (var / expected - 1.0).abs() < 0.06,
                "variance {var} vs {expected}"
            );
            assert!(mean.abs() < 4.0 * (expected / samples as f64).sqrt());
            // The statistics report the same samples: E|dx| over the kept rollouts.
            let abs_mean = finals.iter().map(|v| v.abs()).sum::<f64>() / samples as f64;
            assert!((r[0].statistics.states[i].mean[n] - abs_mean).abs() < 1e-12);
        }
    }
}

#[test]
fn linear_closed_loop_error_is_the_matrix_power() {
    // For a linear model the deviation obeys dx_{k+1} = (A + B W) dx_k exactly.
    let n = 50;
    let controls: Vec<[f64; 1]> = (0..n).map(|k| [0.3 * (k as f64 * 0.2).cos()]).collect();
    let states = nominal(&Linear, [0.5, 0.0], &controls);
    let w = SMatrix::<f64, 1, 2>::new(-6.0, -3.0);
    let offset = [0.2, -0.1];
    let settings = MonteCarloSettings {
        samples: 1,
        initial_offset: Some(offset.to_vec()),
        ..MonteCarloSettings::default()
    };
    let r = monte_carlo(
        &Linear,
        &euler(),
        &states,
        &controls,
        &[Policy::Constant(w), Policy::OpenLoop],
        &settings,
    )
    .unwrap();
    let a = Matrix2::identity() + Matrix2::new(AC[0][0], AC[0][1], AC[1][0], AC[1][1]) * DT;
    let b = Vector2::new(BC[0], BC[1]) * DT;
    for (m, closed) in [(a + b * w, &r[0]), (a, &r[1])] {
        let mut dx = Vector2::new(offset[0], offset[1]);
        for k in 0..=n {
            let e = closed.statistics.norm.mean[k];
            assert!(
                (e - dx.norm()).abs() < 1e-12 * (1.0 + dx.norm()),
                "step {k}"
            );
            assert!((closed.statistics.states[0].mean[k] - dx[0].abs()).abs() < 1e-12);
            dx = m * dx;
        }
    }
    // The open loop of this unstable system drifts away, the closed loop converges.
    assert!(r[1].statistics.norm.mean[n] > 0.5);
    assert!(r[0].statistics.norm.mean[n] < 0.05);
}

#[test]
fn saturation_clips_controls_to_the_bounds() {
    let n = 30;
    let controls = vec![[0.0]; n];
    let states = nominal(&Linear, [0.0, 0.0], &controls);
    let huge = Policy::Constant(SMatrix::<f64, 1, 2>::new(-50.0, -20.0));
    let draw = NoiseDraw {
        initial: [0.5, 0.0],
        process: vec![[0.0; 2]; n],
    };
    let clipped = rollout(
        &Linear,
        &euler(),
        &states,
        &controls,
        &huge,
        &draw,
        &Saturation::ModelBounds,
    )
    .unwrap();
    let free = rollout(
        &Linear,
        &euler(),
        &states,
        &controls,
        &huge,
        &draw,
        &Saturation::None,
    )
    .unwrap();
    assert!(clipped.controls.iter().all(|u| u[0].abs() <= 1.0));
    assert_eq!(clipped.controls[0], [-1.0]);
    assert_eq!(free.controls[0], [-25.0]);
    assert_ne!(clipped.states, free.states);

    // Through the Monte Carlo settings, with explicit bounds.
    let settings = MonteCarloSettings {
        samples: 3,
        saturation: Saturation::Bounds {
            lower: vec![-0.25],
            upper: vec![0.5],
        },
        initial_offset: Some(vec![0.5, 0.0]),
        ..MonteCarloSettings::default()
    };
    let r = monte_carlo(
        &Linear,
        &euler(),
        &states,
        &controls,
        std::slice::from_ref(&huge),
        &settings,
    )
    .unwrap();
    let applied = &r[0].samples[0].controls;
    assert_eq!(applied[0], [-0.25]);
    assert!(applied.iter().all(|u| (-0.25..=0.5).contains(&u[0])));
    let below = NoiseDraw {
        initial: [-0.5, 0.0],
        process: vec![[0.0; 2]; n],
    };
    let up = rollout(
        &Linear,
        &euler(),
        &states,
        &controls,
        &huge,
        &below,
        &settings.saturation,
    )
    .unwrap();
    assert_eq!(up.controls[0], [0.5]);

    // Empty, NaN or wrongly sized bounds are rejected.
    for (lower, upper) in [(vec![1.0], vec![0.0]), (vec![f64::NAN], vec![0.0])] {
        let bad = MonteCarloSettings {
            saturation: Saturation::Bounds { lower, upper },
            ..settings.clone()
        };
        assert!(matches!(
            monte_carlo(
                &Linear,
                &euler(),
                &states,
                &controls,
                std::slice::from_ref(&huge),
                &bad
            ),
            Err(SimError::InvalidBounds { index: 0, .. })
        ));
    }
    let bad = MonteCarloSettings {
        saturation: Saturation::Bounds {
            lower: vec![0.0; 2],
            upper: vec![1.0; 2],
        },
        ..settings.clone()
    };
    assert!(matches!(
        monte_carlo(&Linear, &euler(), &states, &controls, &[huge], &bad),
        Err(SimError::ControlDimension {
            expected: 1,
            got: 2,
            ..
        })
    ));
}

#[test]
fn divergent_rollouts_are_counted_and_stop() {
    // Open loop of the unstable linear system with a huge offset overflows to infinity.
    let n = 2000;
    let controls = vec![[0.0]; n];
    let states = vec![[0.0, 0.0]; n + 1];
    let settings = MonteCarloSettings {
        samples: 2,
        initial_offset: Some(vec![1e300, 1e300]),
        ..MonteCarloSettings::default()
    };
    let r = monte_carlo(
        &Linear,
        &euler(),
        &states,
        &controls,
        &[Policy::OpenLoop],
        &settings,
    )
    .unwrap();
    assert_eq!(r[0].diverged, 2);
    let sample = &r[0].samples[0];
    assert!(sample.diverged());
    assert!(sample.states.iter().flatten().all(|v| v.is_finite()));
    assert_eq!(*r[0].statistics.count.last().unwrap(), 0);
    assert_eq!(r[0].statistics.count[0], 2);
}

#[test]
fn bad_input_gives_typed_errors() {
    let controls = swing_controls(10);
    let states = nominal(&Pendulum, [0.0, 0.0], &controls);
    let disc = euler();
    let ok = paper_settings(3, 0);
    let run = |s: &[[f64; 2]], c: &[[f64; 1]], p: &[Policy<2, 1>], set: &MonteCarloSettings| {
        monte_carlo(&Pendulum, &disc, s, c, p, set)
    };
    let open = [Policy::OpenLoop];
    assert_eq!(
        run(&states[..10], &controls, &open, &ok),
        Err(SimError::LengthMismatch {
            states: 10,
            controls: 10
        })
    );
    assert_eq!(
        run(&states[..1], &[], &open, &ok),
        Err(SimError::EmptyTrajectory)
    );
    let mut nan = states.clone();
    nan[4][1] = f64::NAN;
    assert_eq!(
        run(&nan, &controls, &open, &ok),
        Err(SimError::NonFinite {
            what: "the nominal states",
            index: 4
        })
    );
    let mut inf = controls.clone();
    inf[2][0] = f64::INFINITY;
    assert!(matches!(
        run(&states, &inf, &open, &ok),
        Err(SimError::NonFinite { index: 2, .. })
    ));
    let zero = MonteCarloSettings {
        samples: 0,
        ..ok.clone()
    };
    assert_eq!(
        run(&states, &controls, &open, &zero),
        Err(SimError::NoSamples)
    );
    let wrong_dim = MonteCarloSettings {
        noise: NoiseModel::Uniform {
            half_width: vec![0.1; 3],
        },
        ..ok.clone()
    };
    assert!(matches!(
        run(&states, &controls, &open, &wrong_dim),
        Err(SimError::Dimension {
            expected: 2,
            got: 3,
            ..
        })
    ));
    let negative = MonteCarloSettings {
        noise: NoiseModel::Gaussian {
            variance: vec![0.1, -1.0],
        },
        ..ok.clone()
    };
    assert!(matches!(
        run(&states, &controls, &open, &negative),
        Err(SimError::InvalidNoise { index: 1, .. })
    ));
    let short = [Policy::TimeVarying(vec![SMatrix::zeros(); 9])];
    assert_eq!(
        run(&states, &controls, &short, &ok),
        Err(SimError::GainCount {
            expected: 10,
            got: 9
        })
    );
    let nan_gain = [Policy::Constant(SMatrix::<f64, 1, 2>::new(f64::NAN, 0.0))];
    assert!(matches!(
        run(&states, &controls, &nan_gain, &ok),
        Err(SimError::NonFinite { .. })
    ));
    assert_eq!(run(&states, &controls, &[], &ok), Err(SimError::NoPolicies));
    let draw = NoiseDraw::<2>::zero(3);
    assert_eq!(
        rollout(
            &Pendulum,
            &disc,
            &states,
            &controls,
            &open[0],
            &draw,
            &Saturation::None
        ),
        Err(SimError::DrawLength {
            expected: 10,
            got: 3
        })
    );
    let mut nan_draw = NoiseDraw::<2>::zero(10);
    nan_draw.process[3][0] = f64::NAN;
    assert!(matches!(
        rollout(
            &Pendulum,
            &disc,
            &states,
            &controls,
            &open[0],
            &nan_draw,
            &Saturation::None
        ),
        Err(SimError::NonFinite { index: 4, .. })
    ));
    // Errors explain themselves.
    let msg = SimError::NoSamples.to_string();
    assert!(msg.contains("samples"), "{msg}");
}

#[test]
fn noise_model_serialises_with_a_kind_tag() {
    let text = serde_json::to_string(&NoiseModel::paper_pendulum()).unwrap();
    assert_eq!(text, r#"{"kind":"uniform","half_width":[0.2,0.05]}"#);
    let back: NoiseModel = serde_json::from_str(r#"{"kind":"gaussian","variance":[1.0]}"#).unwrap();
    assert_eq!(
        back,
        NoiseModel::Gaussian {
            variance: vec![1.0]
        }
    );
    assert!(serde_json::from_str::<NoiseModel>(r#"{"kind":"cauchy"}"#).is_err());
}

/// The stabilising DARE solution of a scalar system, from the quadratic it satisfies.
fn scalar_dare(a: f64, b: f64, q: f64, r: f64) -> (f64, f64) {
    // p = q + a^2 p - a^2 b^2 p^2 / (r + b^2 p)  <=>  b^2 p^2 + (r - a^2 r - q b^2) p - q r = 0
    let c1 = r - a * a * r - q * b * b;
    let p = (-c1 + (c1 * c1 + 4.0 * b * b * q * r).sqrt()) / (2.0 * b * b);
    (p, -a * b * p / (r + b * b * p))
}

#[test]
fn tvlqr_converges_to_the_scalar_dare() {
    let (a, b, q, r) = (1.1, 0.5, 1.0, 0.3);
    let n = 300;
    let weights = LqrWeights::<1, 1> {
        q: m1(q),
        r: m1(r),
        q_n: m1(0.0),
    };
    let sol = riccati(&vec![m1(a); n], &vec![m1(b); n], &weights).unwrap();
    let (p, k) = scalar_dare(a, b, q, r);
    assert!((sol.cost_to_go[0][(0, 0)] - p).abs() < 1e-10 * p);
    assert!((sol.gains[0][(0, 0)] - k).abs() < 1e-10 * k.abs());
    // The closed loop of the DARE gain is stable and the last gain sees Q_N = 0.
    assert!((a + b * k).abs() < 1.0);
    assert_eq!(sol.gains[n - 1][(0, 0)], 0.0);
    assert_eq!(sol.cost_to_go.len(), n + 1);
}

#[test]
fn tvlqr_along_a_model_trajectory_solves_the_dare() {
    // Linear model, so A_k, B_k are the same at every stage and K_0 is the infinite-horizon gain.
    let n = 600;
    let controls: Vec<[f64; 1]> = (0..n).map(|k| [(k as f64 * 0.1).sin()]).collect();
    let states = nominal(&Linear, [0.0, 0.0], &controls);
    let weights = LqrWeights::<2, 1> {
        q: Matrix2::new(1.0, 0.0, 0.0, 0.1),
        r: m1(0.1),
        q_n: Matrix2::new(5.0, 0.0, 0.0, 5.0),
    };
    let sol = tvlqr(&Linear, &euler(), &states, &controls, &weights).unwrap();
    let a = Matrix2::identity() + Matrix2::new(AC[0][0], AC[0][1], AC[1][0], AC[1][1]) * DT;
    let b = Vector2::new(BC[0], BC[1]) * DT;

    // The DARE residual of P_0 and the gain it implies.
    let p = sol.cost_to_go[0];
    let s = weights.r[(0, 0)] + (b.transpose() * p * b)[(0, 0)];
    let residual =
        weights.q + a.transpose() * p * a - a.transpose() * p * b * (b.transpose() * p * a) / s - p;
    assert!(residual.amax() < 1e-9 * p.amax(), "residual {residual}");
    let k = -(b.transpose() * p * a) / s;
    assert!((sol.gains[0] - k).amax() < 1e-9 * k.amax());

    // An independent fixed-point iteration of the standard (non-Joseph) Riccati map.
    let mut x = Matrix2::identity();
    for _ in 0..20_000 {
        let s = weights.r[(0, 0)] + (b.transpose() * x * b)[(0, 0)];
        x = weights.q + a.transpose() * x * a - a.transpose() * x * b * (b.transpose() * x * a) / s;
    }
    assert!((p - x).amax() < 1e-8 * x.amax());

    // The last gain is the one-step problem with Q_N.
    let pn = weights.q_n;
    let last = -(b.transpose() * pn * a) / (weights.r[(0, 0)] + (b.transpose() * pn * b)[(0, 0)]);
    assert!((sol.gains[n - 1] - last).amax() < 1e-12);

    // The closed loop is stable: both eigenvalues of A + B K inside the unit circle.
    let m = a + b * sol.gains[0];
    let (tr, det) = (m.trace(), m.determinant());
    let disc = tr * tr - 4.0 * det;
    let radius = if disc >= 0.0 {
        ((tr.abs() + disc.sqrt()) / 2.0).abs()
    } else {
        det.sqrt()
    };
    assert!(radius < 1.0, "spectral radius {radius}");
}

#[test]
fn tvlqr_rejects_bad_weights_and_input() {
    let a = vec![Matrix2::identity(); 3];
    let b = vec![Vector2::new(0.0, 1.0); 3];
    let bad_r = LqrWeights::<2, 1> {
        r: m1(0.0),
        ..LqrWeights::default()
    };
    assert_eq!(riccati(&a, &b, &bad_r), Err(LqrError::NotDefinite("R", "")));
    let asym = LqrWeights::<2, 1> {
        q: Matrix2::new(1.0, 0.5, 0.0, 1.0),
        ..LqrWeights::default()
    };
    assert_eq!(riccati(&a, &b, &asym), Err(LqrError::NotSymmetric("Q")));
    let indefinite = LqrWeights::<2, 1> {
        q_n: Matrix2::new(1.0, 0.0, 0.0, -1.0),
        ..LqrWeights::default()
    };
    assert_eq!(
        riccati(&a, &b, &indefinite),
        Err(LqrError::NotDefinite("Q_N", "semi"))
    );
    // Semidefinite Q is allowed.
    let psd = LqrWeights::<2, 1> {
        q: Matrix2::new(1.0, 0.0, 0.0, 0.0),
        ..LqrWeights::default()
    };
    assert!(riccati(&a, &b, &psd).is_ok());
    assert_eq!(
        riccati(&a[..2], &b, &LqrWeights::default()),
        Err(LqrError::LengthMismatch { a: 2, b: 3 })
    );
    let mut nan = a.clone();
    nan[1][(0, 1)] = f64::NAN;
    assert!(matches!(
        riccati(&nan, &b, &LqrWeights::default()),
        Err(LqrError::NonFinite { stage: 1, .. })
    ));
    let controls = vec![[0.0]; 4];
    let states = vec![[0.0, 0.0]; 4];
    assert!(matches!(
        tvlqr(
            &Linear,
            &euler(),
            &states,
            &controls,
            &LqrWeights::default()
        ),
        Err(LqrError::Trajectory(SimError::LengthMismatch { .. }))
    ));
}

fn m1(v: f64) -> SMatrix<f64, 1, 1> {
    SMatrix::from_element(v)
}

/// The tuned TVLQR is the grid point with the lowest mean final error on the tuning draws: it
/// is at least as good there as the base weights (a point of the grid) and as every other
/// point, and a run is the same run again.
#[test]
fn tuned_tvlqr_is_the_best_point_of_its_grid() {
    let n = 90;
    let controls = swing_controls(n);
    let states = nominal(&Pendulum, [0.0, 0.0], &controls);
    let base = LqrWeights::<2, 1> {
        q: Matrix2::new(1.0, 0.0, 0.0, 0.1),
        r: SMatrix::<f64, 1, 1>::new(0.1),
        q_n: Matrix2::new(1.0, 0.0, 0.0, 0.1),
    };
    let grid = WeightGrid::default();
    let settings = paper_settings(24, 11);
    let tuned = tune(
        &Pendulum,
        &euler(),
        &states,
        &controls,
        &base,
        &grid,
        &settings,
    )
    .expect("tuned");
    assert!(grid.points().contains(&(tuned.q_scale, tuned.r_scale)));
    assert_eq!(tuned.weights.q, base.q * tuned.q_scale);
    assert_eq!(tuned.weights.r, base.r * tuned.r_scale);
    let again = tune(
        &Pendulum,
        &euler(),
        &states,
        &controls,
        &base,
        &grid,
        &settings,
    )
    .unwrap();
    assert_eq!(again, tuned);
    // Every grid point's own Monte Carlo on the same draws does no better.
    for (q_scale, r_scale) in grid.points() {
        let weights = LqrWeights {
            q: base.q * q_scale,
            r: base.r * r_scale,
            q_n: base.q_n * q_scale,
        };
        let gains = tvlqr(&Pendulum, &euler(), &states, &controls, &weights)
            .unwrap()
            .gains;
        let mc = monte_carlo(
            &Pendulum,
            &euler(),
            &states,
            &controls,
            &[Policy::TimeVarying(gains)],
            &settings,
        )
        .unwrap();
        let final_error = *mc[0].statistics.norm.mean.last().unwrap();
        assert!(
            tuned.final_error <= final_error,
            "({q_scale}, {r_scale}): {final_error} beats the tuned {}",
            tuned.final_error
        );
    }
    // A single-point grid is that point.
    let one = WeightGrid {
        q_scales: vec![1.0],
        r_scales: vec![1.0],
    };
    let plain = tune(
        &Pendulum,
        &euler(),
        &states,
        &controls,
        &base,
        &one,
        &settings,
    )
    .unwrap();
    assert_eq!(
        plain.tvlqr,
        tvlqr(&Pendulum, &euler(), &states, &controls, &base).unwrap()
    );
}

#[test]
fn a_bad_weight_grid_is_refused() {
    let controls = swing_controls(10);
    let states = nominal(&Pendulum, [0.0, 0.0], &controls);
    let settings = paper_settings(2, 0);
    for grid in [
        WeightGrid {
            q_scales: vec![],
            r_scales: vec![1.0],
        },
        WeightGrid {
            q_scales: vec![1.0, -1.0],
            r_scales: vec![1.0],
        },
        WeightGrid {
            q_scales: vec![1.0],
            r_scales: vec![f64::NAN],
        },
    ] {
        let err = tune(
            &Pendulum,
            &euler(),
            &states,
            &controls,
            &LqrWeights::default(),
            &grid,
            &settings,
        );
        assert_eq!(err, Err(TuneError::BadGrid), "{grid:?}");
    }
}
