//! The learning API: the Gaussian process against the closed-form posterior, the learned
//! mean's derivatives against differences, plants, bad data, and the loop on a short horizon.

use nalgebra::{DMatrix, DVector, SMatrix, SVector};
use robust_core::derivatives::{
    Discretization, Integrator, jacobians, second_derivatives, third_derivatives,
};
use robust_core::ipm::{Settings, Silent};
use robust_core::learn::{
    self, Gp, GpError, GpSettings, Kernel, LearnError, LearnObserver, LearnSettings,
    MeanDerivatives, ModelPlant, ResidualModel, SimulatedPlant, Transitions, TrustRegion,
};
use robust_core::lqr::LqrWeights;
use robust_core::robust::{self, StageWeights};
use robust_core::sim::{self, MonteCarloSettings, NoiseModel, Policy};
use robust_core::{Model, ipm::Observer};
use robust_models::Pendulum;

/// Points on a curve in 2-D with a smooth output.
fn small_data() -> (Vec<Vec<f64>>, Vec<f64>) {
    let z: Vec<Vec<f64>> = (0..8)
        .map(|i| {
            let t = i as f64 * 0.4;
            vec![t.sin(), 0.5 * t]
        })
        .collect();
    let y = z.iter().map(|p| (2.0 * p[0]).cos() + p[1]).collect();
    (z, y)
}

#[test]
fn the_posterior_matches_the_closed_form_on_a_small_data_set() {
    let (z, y) = small_data();
    let kernel = Kernel {
        length_scales: vec![0.7, 1.3],
        signal_variance: 1.5,
        noise_variance: 0.01,
    };
    let gp = Gp::with_kernel(&z, &y, kernel.clone(), 100).unwrap();
    // The closed form on the centred and scaled outputs: mean k^T (K + sn^2 I)^-1 y,
    // variance k(z, z) - k^T (K + sn^2 I)^-1 k, scaled back.
    let n = y.len();
    let offset = y.iter().sum::<f64>() / n as f64;
    let scale = (y.iter().map(|v| (v - offset).powi(2)).sum::<f64>() / n as f64).sqrt();
    let k = |a: &[f64], b: &[f64]| {
        let s: f64 = (0..2)
            .map(|i| ((a[i] - b[i]) / kernel.length_scales[i]).powi(2))
            .sum();
        kernel.signal_variance * (-0.5 * s).exp()
    };
    let big = DMatrix::from_fn(n, n, |i, j| {
        k(&z[i], &z[j]) + if i == j { kernel.noise_variance } else { 0.0 }
    });
    let inv = big.try_inverse().unwrap();
    let yn = DVector::from_iterator(n, y.iter().map(|v| (v - offset) / scale));
    for query in [[0.3, 0.2], [-0.5, 1.1], [0.9, 0.0]] {
        let ks = DVector::from_iterator(n, z.iter().map(|p| k(&query, p)));
        let mean = offset + scale * (ks.transpose() * &inv * &yn)[0];
        let var = scale * scale * (kernel.signal_variance - (ks.transpose() * &inv * &ks)[0]);
        let got_mean = gp.mean(&query);
        let got_var = gp.variance(&query);
        // The predictor factors sn^2 K + K^2 (the DTC form), whose condition number is about
        // the square of K's: it agrees with the direct form to 1e-7, not to rounding.
        assert!(
            (got_mean - mean).abs() < 1e-7 * (1.0 + mean.abs()),
            "{got_mean} vs {mean}"
        );
        assert!(
            (got_var - var).abs() < 1e-7 * (1.0 + var.abs()),
            "{got_var} vs {var}"
        );
    }
}

#[test]
fn the_fit_raises_the_marginal_likelihood_and_predicts_held_out_points() {
    let z: Vec<Vec<f64>> = (0..60)
        .map(|i| vec![(i as f64 * 0.37).sin() * 2.0, (i as f64 * 0.11).cos()])
        .collect();
    let f = |p: &[f64]| p[0].sin() + 0.3 * p[1];
    let y: Vec<f64> = z.iter().map(|p| f(p)).collect();
    let gp = Gp::fit(&z, &y, &GpSettings::default()).unwrap();
    let start = Gp::fit(
        &z,
        &y,
        &GpSettings {
            iterations: 0,
            ..GpSettings::default()
        },
    )
    .unwrap();
    assert!(gp.log_likelihood() > start.log_likelihood());
    for q in [[0.5, 0.2], [-1.2, 0.8], [1.5, -0.5]] {
        assert!((gp.mean(&q) - f(&q)).abs() < 0.02, "{q:?}: {}", gp.mean(&q));
    }
}

#[test]
fn the_fit_keeps_its_length_scales_above_the_floor() {
    // A wiggle in the first input: the fit settles below its spread (0.72 standard
    // deviations).
    let z: Vec<Vec<f64>> = (0..80)
        .map(|i| {
            vec![
                (i as f64 * 0.618_034).fract() * 2.0 - 1.0,
                (i as f64 * 0.3).cos(),
            ]
        })
        .collect();
    let y: Vec<f64> = z.iter().map(|p| (10.0 * p[0]).sin() + 0.2 * p[1]).collect();
    let sd = {
        let mean = z.iter().map(|p| p[0]).sum::<f64>() / z.len() as f64;
        (z.iter().map(|p| (p[0] - mean).powi(2)).sum::<f64>() / z.len() as f64).sqrt()
    };
    let fitted = |min_length_scale: f64| {
        let settings = GpSettings {
            min_length_scale,
            ..GpSettings::default()
        };
        Gp::fit(&z, &y, &settings).unwrap().kernel().length_scales[0] / sd
    };
    let free = fitted(0.01);
    assert!(free < 0.8, "{free}");
    let floored = fitted(1.0);
    assert!(floored >= 1.0 - 1e-12, "{floored}");
    for bad in [0.0, 1.5, f64::NAN] {
        let settings = GpSettings {
            min_length_scale: bad,
            ..GpSettings::default()
        };
        let e = Gp::fit(&z, &y, &settings).unwrap_err();
        assert!(matches!(e, GpError::Settings(_)), "{bad}: {e}");
        assert!(e.to_string().contains("min_length_scale"), "{e}");
    }
}

#[test]
fn bad_data_is_rejected_with_a_clear_error() {
    let (z, y) = small_data();
    let settings = GpSettings::default();
    assert_eq!(
        Gp::fit(&z[..3], &y[..3], &settings).unwrap_err(),
        GpError::TooFewPoints { got: 3, need: 5 }
    );
    assert_eq!(
        Gp::fit(&z, &y[..7], &settings).unwrap_err(),
        GpError::CountMismatch {
            inputs: 8,
            outputs: 7
        }
    );
    let mut nan = y.clone();
    nan[4] = f64::NAN;
    let e = Gp::fit(&z, &nan, &settings).unwrap_err();
    assert_eq!(e.to_string(), "output 4 is not finite");
    let mut short = z.clone();
    short[2] = vec![1.0];
    assert!(matches!(
        Gp::fit(&short, &y, &settings).unwrap_err(),
        GpError::Dimension { index: 2, .. }
    ));
    let mut data = Transitions::<2, 1>::new();
    for i in 0..10 {
        data.push([i as f64, 0.0], [0.0], [i as f64, 0.1]);
    }
    data.next.pop();
    let disc = Discretization::new(Integrator::Euler, 0.05).unwrap();
    assert!(matches!(
        ResidualModel::fit(Pendulum::default(), &disc, &data, &settings).unwrap_err(),
        LearnError::LengthMismatch { next: 9, .. }
    ));
    data.next.push([f64::INFINITY, 0.0]);
    let e = ResidualModel::fit(Pendulum::default(), &disc, &data, &settings).unwrap_err();
    assert_eq!(
        e.to_string(),
        "the next states x_k+1 is not finite at transition 9"
    );
}

/// Transitions of a heavier pendulum, from states and torques spread over a box.
fn heavier_pendulum_data(disc: &Discretization) -> Transitions<2, 1> {
    let mut plant = Pendulum::default();
    plant.set_param("m", 1.3).unwrap();
    let mut data = Transitions::new();
    for i in 0..150 {
        let x = [(i as f64 * 0.61).sin() * 2.0, (i as f64 * 0.23).cos() * 2.0];
        let u = [(i as f64 * 0.37).sin()];
        data.push(x, u, disc.step(&plant, &x, &u));
    }
    data
}

#[test]
fn the_residual_model_learns_a_parameter_change_and_its_derivatives_are_exact() {
    let disc = Discretization::new(Integrator::Euler, 0.05).unwrap();
    let data = heavier_pendulum_data(&disc);
    let learned =
        ResidualModel::fit(Pendulum::default(), &disc, &data, &GpSettings::default()).unwrap();
    let mut truth = Pendulum::default();
    truth.set_param("m", 1.3).unwrap();
    let x = [0.4, -0.3];
    let u = [0.2];
    // With Euler the learned model's step is F + mean: close to the plant's step.
    let step: [f64; 2] = disc.step(&learned, &x, &u);
    let plant_step: [f64; 2] = disc.step(&truth, &x, &u);
    let nominal: [f64; 2] = disc.step(&Pendulum::default(), &x, &u);
    let err = (step[1] - plant_step[1]).abs();
    assert!(
        err < 0.05 * (nominal[1] - plant_step[1]).abs(),
        "learned {step:?}, plant {plant_step:?}, nominal {nominal:?}"
    );
    // Jacobians from dual numbers against central differences of the f64 step.
    let j = jacobians(&learned, &disc, &x, &u);
    let h = 1e-6;
    for c in 0..3 {
        let shifted = |s: f64| {
            let mut xs = x;
            let mut us = u;
            if c < 2 {
                xs[c] += s;
            } else {
                us[0] += s;
            }
            disc.step(&learned, &xs, &us)
        };
        let (up, down) = (shifted(h), shifted(-h));
        for r in 0..2 {
            let fd = (up[r] - down[r]) / (2.0 * h);
            let exact = if c < 2 { j.a[(r, c)] } else { j.b[(r, 0)] };
            assert!(
                (fd - exact).abs() < 1e-6 * (1.0 + fd.abs()),
                "({r},{c}): {fd} vs {exact}"
            );
        }
    }
    // S_k from the predictive covariance: positive, larger far from the data.
    let near = learned.covariance(&x, &u)[(1, 1)];
    let far = learned.covariance(&[30.0, 30.0], &u)[(1, 1)];
    assert!(near > 0.0 && far > 10.0 * near, "near {near}, far {far}");
    let s = learned.s_stages(&[x], &[u], 2.0, 1e-12).unwrap();
    match &s[0] {
        robust_core::transcription::Weight::Diagonal(d) => {
            assert!((d[1] - 1.0 / (4.0 * near + 1e-12)).abs() < 1e-9 * d[1]);
        }
        other => panic!("expected a diagonal S_k, got {other:?}"),
    }
}

/// A pendulum's transitions with a residual curved in theta, `0.02 sin(2 theta)` on the rate,
/// and the residual model fitted to them (exact mean).
fn curved_residual() -> (Discretization, ResidualModel<Pendulum>) {
    curved_residual_by(Integrator::Euler)
}

/// [`curved_residual`] with the pendulum stepped by `integrator`.
fn curved_residual_by(integrator: Integrator) -> (Discretization, ResidualModel<Pendulum>) {
    let disc = Discretization::new(integrator, 0.05).unwrap();
    let model = Pendulum::default();
    let mut data = Transitions::new();
    for i in 0..150 {
        let x = [(i as f64 * 0.61).sin() * 2.0, (i as f64 * 0.23).cos() * 2.0];
        let u = [(i as f64 * 0.37).sin()];
        let mut next = disc.step(&model, &x, &u);
        next[1] += 0.02 * (2.0 * x[0]).sin();
        data.push(x, u, next);
    }
    let exact = ResidualModel::fit(model, &disc, &data, &GpSettings::default()).unwrap();
    (disc, exact)
}

/// The step and the Jacobians of `a` and `b` at one point agree to rounding.
fn same_step_and_jacobians(
    disc: &Discretization,
    a: &ResidualModel<Pendulum>,
    b: &ResidualModel<Pendulum>,
    x: &[f64; 2],
    u: &[f64; 1],
) {
    let (sa, sb): ([f64; 2], [f64; 2]) = (disc.step(a, x, u), disc.step(b, x, u));
    for i in 0..2 {
        assert!(
            (sa[i] - sb[i]).abs() < 1e-12,
            "step {i}: {} vs {}",
            sa[i],
            sb[i]
        );
    }
    let (ja, jb) = (jacobians(a, disc, x, u), jacobians(b, disc, x, u));
    assert!((ja.a - jb.a).abs().max() < 1e-10, "{} vs {}", ja.a, jb.a);
    assert!((ja.b - jb.b).abs().max() < 1e-10, "{} vs {}", ja.b, jb.b);
}

#[test]
fn the_first_order_mean_keeps_the_step_and_the_jacobians_and_drops_the_curvature() {
    let (disc, exact) = curved_residual();
    let linear = exact
        .clone()
        .with_mean_derivatives(MeanDerivatives::FirstOrder);
    let (x, u) = ([0.4, -0.3], [0.2]);
    same_step_and_jacobians(&disc, &exact, &linear, &x, &u);
    // Second derivatives: the base model's alone (the pendulum's -g/l sin(theta) term) with
    // the first-order mean, the mean's curvature added with the exact one.
    let base = second_derivatives(&Pendulum::default(), &disc, &x, &u);
    let (sa, sb) = (
        second_derivatives(&exact, &disc, &x, &u),
        second_derivatives(&linear, &disc, &x, &u),
    );
    assert!((sb.fxx[1] - base.fxx[1]).abs().max() < 1e-12);
    // d2/dtheta2 of 0.02 sin(2 theta) at 0.4: -0.08 sin(0.8) = -0.057.
    let curvature = (sa.fxx[1] - base.fxx[1])[(0, 0)];
    assert!((curvature + 0.057).abs() < 0.01, "{curvature}");
}

#[test]
fn the_second_order_mean_keeps_the_curvature_and_drops_the_third_derivatives() {
    let (disc, exact) = curved_residual();
    let quadratic = exact
        .clone()
        .with_mean_derivatives(MeanDerivatives::SecondOrder);
    let (x, u) = ([0.4, -0.3], [0.2]);
    same_step_and_jacobians(&disc, &exact, &quadratic, &x, &u);
    let (sa, sb) = (
        second_derivatives(&exact, &disc, &x, &u),
        second_derivatives(&quadratic, &disc, &x, &u),
    );
    for i in 0..2 {
        assert!((sa.fxx[i] - sb.fxx[i]).abs().max() < 1e-10, "fxx[{i}]");
        assert!((sa.fxu[i] - sb.fxu[i]).abs().max() < 1e-10, "fxu[{i}]");
        assert!((sa.fuu[i] - sb.fuu[i]).abs().max() < 1e-10, "fuu[{i}]");
    }
    // Third derivatives: the base model's alone. d3/dtheta3 of 0.02 sin(2 theta) at 0.4 is
    // -0.16 cos(0.8) = -0.11, which the exact mean carries.
    let base = third_derivatives(&Pendulum::default(), &disc, &x, &u);
    let (ta, tb) = (
        third_derivatives(&exact, &disc, &x, &u),
        third_derivatives(&quadratic, &disc, &x, &u),
    );
    for l in 0..2 {
        assert!(
            (tb.fxxx[1][l] - base.fxxx[1][l]).abs().max() < 1e-10,
            "fxxx[1][{l}]"
        );
    }
    let third = (ta.fxxx[1][0] - base.fxxx[1][0])[(0, 0)];
    assert!((third + 0.11).abs() < 0.03, "{third}");
}

#[test]
fn the_learned_mean_is_added_to_the_rules_step() {
    for integrator in [Integrator::Euler, Integrator::Rk4] {
        let (disc, exact) = curved_residual_by(integrator);
        let (x, u) = ([0.4, -0.3], [0.2]);
        let (rule, mean) = (disc.rule(&exact, &x, &u), exact.residual_mean(&x, &u));
        let step: [f64; 2] = disc.step(&exact, &x, &u);
        assert_eq!(
            step,
            [rule[0] + mean[0], rule[1] + mean[1]],
            "{integrator:?}"
        );
        assert_eq!(rule, disc.step(&Pendulum::default(), &x, &u));
    }
}

#[test]
fn the_third_order_mean_has_the_exact_means_derivatives_up_to_the_third() {
    for integrator in [Integrator::Euler, Integrator::Rk4] {
        third_order_mean_matches_exact(integrator);
    }
}

/// The third-order mode's derivatives (from the Taylor polynomials) against the exact mode's
/// (through dual numbers) at two points, with `integrator`.
fn third_order_mean_matches_exact(integrator: Integrator) {
    let (disc, exact) = curved_residual_by(integrator);
    let cubic = exact
        .clone()
        .with_mean_derivatives(MeanDerivatives::ThirdOrder);
    for (x, u) in [([0.4, -0.3], [0.2]), ([-1.7, 1.1], [-0.6])] {
        same_step_and_jacobians(&disc, &exact, &cubic, &x, &u);
        let (ta, tb) = (
            third_derivatives(&exact, &disc, &x, &u),
            third_derivatives(&cubic, &disc, &x, &u),
        );
        let same = |a: &[f64], b: &[f64]| {
            a.iter()
                .zip(b)
                .all(|(a, b)| (a - b).abs() < 1e-10 * (1.0 + a.abs()))
        };
        let (sa, sb) = (&ta.second, &tb.second);
        for i in 0..2 {
            assert!(same(sa.fxx[i].as_slice(), sb.fxx[i].as_slice()), "fxx[{i}]");
            assert!(same(sa.fxu[i].as_slice(), sb.fxu[i].as_slice()), "fxu[{i}]");
            assert!(same(sa.fuu[i].as_slice(), sb.fuu[i].as_slice()), "fuu[{i}]");
            for l in 0..2 {
                let (a, b) = (&ta.fxxx[i][l], &tb.fxxx[i][l]);
                assert!(same(a.as_slice(), b.as_slice()), "fxxx[{i}][{l}]");
            }
            assert!(
                same(ta.fxxu[i][0].as_slice(), tb.fxxu[i][0].as_slice()),
                "fxxu[{i}]"
            );
            assert!(
                same(ta.fxuu[i][0].as_slice(), tb.fxuu[i][0].as_slice()),
                "fxuu[{i}]"
            );
            assert!(
                same(ta.fuuu[i][0].as_slice(), tb.fuuu[i][0].as_slice()),
                "fuuu[{i}]"
            );
        }
        // The mean's own third derivative is there (the base model's alone would differ).
        let base = third_derivatives(&Pendulum::default(), &disc, &x, &u);
        assert!((tb.fxxx[1][0] - base.fxxx[1][0])[(0, 0)].abs() > 1e-3);
    }
}

#[test]
fn the_exact_hessians_curvature_has_the_third_order_means_part() {
    // The curvature passes of the exact Hessian of d_max take the mean's Taylor polynomials
    // in the third-order mode and its kernel sum over dual numbers in the exact one.
    let (disc, exact) = curved_residual();
    let cubic = exact
        .clone()
        .with_mean_derivatives(MeanDerivatives::ThirdOrder);
    let weights = StageWeights::new(
        &SMatrix::from_diagonal(&SVector::from([4.0, 1.0])),
        &SMatrix::from_diagonal(&SVector::from([1.0, 2.0])),
    )
    .unwrap();
    let (x, u, w) = ([0.4, -0.3], [0.2], SMatrix::<f64, 1, 2>::new(-1.3, -0.4));
    let curvature = |model: &ResidualModel<Pendulum>| {
        let j = jacobians(model, &disc, &x, &u);
        let sp = robust::spectrum(&j.a, &j.b, &w, &weights, robust::DEFAULT_EIGENGAP_TOL);
        let (sd, c) = robust::second_derivatives_with_curvature(
            model,
            &disc,
            &x,
            &u,
            &j,
            &w,
            &weights,
            &sp.unwrap(),
        );
        (sd, c.expect("a simple top eigenvalue"))
    };
    let ((sa, ca), (sb, cb)) = (curvature(&exact), curvature(&cubic));
    let close = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(p, q)| (p - q).abs() < 1e-10);
    assert!(close(sa.first.a.as_slice(), sb.first.a.as_slice()));
    assert!(close(sa.first.b.as_slice(), sb.first.b.as_slice()));
    for i in 0..2 {
        assert!(
            close(sa.fxx[i].as_slice(), sb.fxx[i].as_slice()),
            "fxx[{i}]"
        );
        assert!(
            close(sa.fxu[i].as_slice(), sb.fxu[i].as_slice()),
            "fxu[{i}]"
        );
        assert!(
            close(sa.fuu[i].as_slice(), sb.fuu[i].as_slice()),
            "fuu[{i}]"
        );
    }
    assert!(
        close(ca.hxx.as_slice(), cb.hxx.as_slice()),
        "{} vs {}",
        ca.hxx,
        cb.hxx
    );
    assert!(
        close(ca.hxu.as_slice(), cb.hxu.as_slice()),
        "{} vs {}",
        ca.hxu,
        cb.hxu
    );
    assert!(
        close(ca.huu.as_slice(), cb.huu.as_slice()),
        "{} vs {}",
        ca.huu,
        cb.huu
    );
    // The mean's third derivatives are in it: the second-order mean's curvature differs.
    let quadratic = exact.with_mean_derivatives(MeanDerivatives::SecondOrder);
    let (_, cq) = curvature(&quadratic);
    assert!(
        (cq.hxx - ca.hxx).abs().max() > 1e-6,
        "{} vs {}",
        cq.hxx,
        ca.hxx
    );
}

/// The derivative checker's verdict on the propagated program of `model` (no iterations).
fn derivative_test_of_the_propagated_form(model: &ResidualModel<Pendulum>) -> String {
    struct Lines(Vec<String>);
    impl Observer for Lines {
        fn message(&mut self, line: &str) {
            self.0.push(line.to_string());
        }
    }
    let mut scenario =
        robust_core::transcription::Scenario::new(10, 0.05, vec![0.3, 0.0], vec![0.6, 0.0]);
    scenario.robust.form = robust_core::transcription::RobustForm::Propagated;
    scenario.robust.alpha = 0.1;
    // E_0 = S^-1 = I: ellipsoids large enough for the missing curvature to show.
    scenario.robust.s = Some(robust_core::transcription::Weight::Diagonal(vec![1.0, 1.0]));
    scenario.noise = NoiseModel::Gaussian {
        variance: vec![1e-2, 1e-2],
    };
    let solver = Settings {
        max_iter: 0,
        derivative_test: robust_core::ipm::DerivativeTest::FirstOrder,
        ..Settings::default()
    };
    let mut lines = Lines(Vec::new());
    let _ = robust_core::transcription::solve_trajectory(model, &scenario, &solver, &mut lines);
    lines
        .0
        .into_iter()
        .find(|l| l.contains("detected"))
        .expect("the derivative checker's summary")
}

#[test]
fn the_propagated_program_on_the_second_order_mean_passes_the_derivative_test() {
    // The propagation rows E_k+1 - M E_k M^T differentiate M = A + B W in x: the dynamics'
    // second derivatives, which the second-order mean carries.
    let (_, exact) = curved_residual();
    let quadratic = exact.with_mean_derivatives(MeanDerivatives::SecondOrder);
    let verdict = derivative_test_of_the_propagated_form(&quadratic);
    assert!(verdict.starts_with("No errors detected"), "{verdict}");
}

#[test]
fn the_loop_refuses_the_first_order_mean_with_a_robust_term() {
    let (scenario, plant, mut settings) = heavier_pendulum_hold(4, 1, 10);
    settings.mean_derivatives = MeanDerivatives::FirstOrder;
    let err = learn::run(
        &Pendulum::default(),
        &plant,
        &scenario,
        &Settings::default(),
        &settings,
        &LqrWeights::default(),
        &mut Quiet(Silent),
    )
    .unwrap_err();
    assert_eq!(err, LearnError::FirstOrderMeanWithRobustTerm);
}

#[test]
fn a_covariance_that_sees_the_previous_command_explains_a_delay() {
    // A pendulum whose actuator applies the previous command: x_{k+1} = F(x_k, u_{k-1}). The
    // residual on (x_k, u_k) is dt B (u_{k-1} - u_k), noise to processes that do not see
    // u_{k-1} and a smooth function to those that do.
    let disc = Discretization::new(Integrator::Euler, 0.05).unwrap();
    let model = Pendulum::default();
    let mut data = Transitions::new();
    let mut previous = [0.0];
    for i in 0..150 {
        let x = [(i as f64 * 0.61).sin(), (i as f64 * 0.23).cos()];
        let u = [(i as f64 * 2.9).sin()];
        data.push_after(previous, x, u, disc.step(&model, &x, &previous));
        previous = u;
    }
    let settings = GpSettings::default();
    let current = ResidualModel::fit(model, &disc, &data, &settings).unwrap();
    let history = current
        .clone()
        .with_history_covariance(&disc, &data, &settings)
        .unwrap();
    assert!(history.has_history_covariance() && !current.has_history_covariance());
    let (x, u, u_prev) = (data.states[70], data.controls[70], data.previous[70]);
    let blind = current.covariance(&x, &u)[(1, 1)];
    let seeing = history.covariance_after(&u_prev, &x, &u)[(1, 1)];
    assert!(
        seeing < 0.01 * blind,
        "with u_k-1 {seeing}, without {blind}"
    );
    // S_k along a sequence takes u_{k-1} from it.
    let s = history
        .s_stages(&data.states[69..71], &data.controls[69..71], 2.0, 1e-12)
        .unwrap();
    match &s[1] {
        robust_core::transcription::Weight::Diagonal(d) => {
            assert!((d[1] - 1.0 / (4.0 * seeing + 1e-12)).abs() < 1e-9 * d[1]);
        }
        other => panic!("expected a diagonal S_k, got {other:?}"),
    }
    // Previous controls of another length are refused.
    data.previous.pop();
    assert!(matches!(
        ResidualModel::fit(model, &disc, &data, &settings).unwrap_err(),
        LearnError::PreviousMismatch {
            controls: 150,
            previous: 149
        }
    ));
}

#[test]
fn the_trust_region_weighs_the_step_from_the_data_in_length_scales() {
    use robust_core::transcription::StageCost;
    let disc = Discretization::new(Integrator::Euler, 0.05).unwrap();
    let data = heavier_pendulum_data(&disc);
    let learned =
        ResidualModel::fit(Pendulum::default(), &disc, &data, &GpSettings::default()).unwrap();
    let states = vec![[0.1, 0.2], [0.3, 0.4]];
    let controls = vec![[0.5]];
    let region = TrustRegion::new(&states, &controls, learned.gps(), 2.0);
    let shortest = |i: usize| {
        learned
            .gps()
            .iter()
            .map(|g| g.kernel().length_scales[i])
            .fold(f64::INFINITY, f64::min)
    };
    let (ws, wu) = region.weights();
    assert!((ws[1] - 2.0 / shortest(1).powi(2)).abs() < 1e-12 * ws[1]);
    assert!((wu[0] - 2.0 / shortest(2).powi(2)).abs() < 1e-12 * wu[0]);
    // Zero on the previous trajectory, the weighted squares off it, nothing past its stages.
    assert_eq!(region.cost(0, &[0.1, 0.2], &[0.5]), 0.0);
    let off = region.cost(0, &[0.1, 0.5], &[0.4]);
    let expected = ws[1] * 0.09 + wu[0] * 0.01;
    assert!(
        (off - expected).abs() < 1e-12 * expected,
        "{off} vs {expected}"
    );
    assert_eq!(region.cost(1, &[9.0, 9.0], &[9.0]), 0.0);
}

#[test]
fn the_model_as_a_plant_reproduces_the_model_monte_carlo_bit_for_bit() {
    let disc = Discretization::new(Integrator::Euler, 0.05).unwrap();
    let model = Pendulum::default();
    let n = 30;
    let states: Vec<[f64; 2]> = (0..=n).map(|k| [0.01 * k as f64, 0.0]).collect();
    let controls = vec![[0.1]; n];
    let settings = MonteCarloSettings {
        samples: 16,
        noise: NoiseModel::paper_pendulum(),
        ..MonteCarloSettings::default()
    };
    let policies = [
        Policy::Constant(nalgebra::SMatrix::<f64, 1, 2>::new(-2.0, -0.5)),
        Policy::OpenLoop,
    ];
    let reference =
        sim::monte_carlo(&model, &disc, &states, &controls, &policies, &settings).unwrap();
    let plant = ModelPlant { model, disc };
    let on_plant =
        learn::plant::monte_carlo(&plant, &states, &controls, &policies, &settings, &|| {})
            .unwrap();
    assert_eq!(reference, on_plant);
    // A SimulatedPlant without structure is the model too.
    let simulated = SimulatedPlant::new(Pendulum::default(), disc);
    assert!(!simulated.has_structure());
    let again =
        learn::plant::monte_carlo(&simulated, &states, &controls, &policies, &settings, &|| {})
            .unwrap();
    assert_eq!(reference, again);
}

#[test]
fn plant_options_change_the_rollout_and_bad_ones_are_refused() {
    let disc = Discretization::new(Integrator::Euler, 0.05).unwrap();
    let options = ["coulomb=0.3".to_string(), "delay=2".to_string()];
    let plant =
        robust_models::plants::build("pendulum", Pendulum::default(), disc, &options).unwrap();
    assert_eq!(plant.actuator.delay, 2);
    assert_eq!(plant.effects.len(), 1);
    let nominal = SimulatedPlant::new(Pendulum::default(), disc);
    let states = vec![[0.0, 1.0]; 11];
    let controls = vec![[0.5]; 10];
    let draw = sim::NoiseDraw::zero(10);
    let a = learn::plant::rollout(
        &plant,
        &states,
        &controls,
        &Policy::OpenLoop,
        &draw,
        &Default::default(),
    )
    .unwrap();
    let b = learn::plant::rollout(
        &nominal,
        &states,
        &controls,
        &Policy::OpenLoop,
        &draw,
        &Default::default(),
    )
    .unwrap();
    // Friction and the delay change where the swing ends.
    let gap = (0..2)
        .map(|i| (a.states[10][i] - b.states[10][i]).abs())
        .fold(0.0, f64::max);
    assert!(gap > 0.05, "{:?} vs {:?}", a.states[10], b.states[10]);
    let e = robust_models::plants::build("pendulum", Pendulum::default(), disc, &["spin=1".into()])
        .unwrap_err();
    assert!(
        e.to_string().contains("neither a parameter of pendulum"),
        "{e}"
    );
    let e =
        robust_models::plants::build("pendulum", Pendulum::default(), disc, &["delay=1.5".into()])
            .unwrap_err();
    assert!(e.to_string().contains("whole number"), "{e}");
    let mut heavy =
        robust_models::plants::build("pendulum", Pendulum::default(), disc, &["m=2".into()])
            .unwrap();
    assert_eq!(heavy.model.params()[0], 2.0);
    heavy.substeps = 1;
}

struct Quiet(Silent);

impl LearnObserver<2, 1> for Quiet {
    fn solver(&mut self) -> &mut dyn Observer {
        &mut self.0
    }
}

/// A short hold of the pendulum at a tilt on a heavier plant (the nominal model's torque is
/// too weak, the learned one's is right), and two learning episodes of `rollouts` rollouts,
/// `samples` evaluation draws and `points` inducing and marginal-likelihood points.
fn heavier_pendulum_hold(
    samples: usize,
    rollouts: usize,
    points: usize,
) -> (
    robust_core::transcription::Scenario,
    ModelPlant<Pendulum>,
    LearnSettings,
) {
    let mut scenario =
        robust_core::transcription::Scenario::new(20, 0.05, vec![0.3, 0.0], vec![0.6, 0.0]);
    scenario.terminal_constraint = true;
    scenario.robust.form = robust_core::transcription::RobustForm::Objective;
    scenario.robust.alpha = 0.1;
    let disc = Discretization::new(Integrator::Euler, 0.05).unwrap();
    let mut heavy = Pendulum::default();
    heavy.set_param("m", 1.4).unwrap();
    let plant = ModelPlant { model: heavy, disc };
    let mut settings = LearnSettings::new(MonteCarloSettings {
        samples,
        noise: NoiseModel::Uniform {
            half_width: vec![0.01, 0.02],
        },
        ..MonteCarloSettings::default()
    });
    settings.episodes = 2;
    settings.rollouts = rollouts;
    settings.gp.inducing = points;
    settings.gp.hyper_points = points;
    (scenario, plant, settings)
}

#[test]
fn the_loop_learns_a_heavier_pendulum_on_a_short_horizon() {
    let (mut scenario, plant, mut settings) = heavier_pendulum_hold(20, 8, 60);
    scenario.cost.q = Some(robust_core::transcription::Weight::Diagonal(vec![
        10.0, 0.1,
    ]));
    scenario.cost.r = Some(robust_core::transcription::Weight::Diagonal(vec![0.01]));
    // The loop from the nominal pendulum, with the solver's and TVLQR's defaults.
    let run = |scenario: &robust_core::transcription::Scenario, settings: &LearnSettings| {
        learn::run(
            &Pendulum::default(),
            &plant,
            scenario,
            &Settings::default(),
            settings,
            &LqrWeights::default(),
            &mut Quiet(Silent),
        )
    };
    let learned = run(&scenario, &settings).unwrap();
    assert_eq!(learned.episodes.len(), 3);
    let first = &learned.episodes[0].record;
    let last = &learned.episodes[2].record;
    assert_eq!(last.data_points, 2 * 8 * 20);
    assert!(
        learned
            .episodes
            .iter()
            .all(|e| e.solution.status.is_success())
    );
    assert!(
        learned.episodes[1]
            .s_stages
            .as_ref()
            .is_some_and(|s| s.len() == 20)
    );
    assert!(
        last.open_loop_final_error < 0.5 * first.open_loop_final_error,
        "open loop: episode 0 {}, episode 2 {}",
        first.open_loop_final_error,
        last.open_loop_final_error
    );
    // Keeping the gain re-solves the trajectory alone: episode 0's gain throughout.
    settings.episodes = 1;
    settings.keep_gain = true;
    let kept = run(&scenario, &settings).unwrap();
    assert_eq!(
        kept.episodes[1].solution.gain,
        kept.episodes[0].solution.gain
    );
    assert!(kept.episodes[1].solution.status.is_success());
    let mut with_policy = scenario.clone();
    with_policy.policy = Some(robust_core::policy::Builtin::TimeVarying);
    let e = run(&with_policy, &settings).unwrap_err();
    assert_eq!(e, LearnError::KeepGainWithPolicy);
    settings.keep_gain = false;
    // Zero rollouts cannot learn.
    settings.rollouts = 0;
    let e = run(&scenario, &settings).unwrap_err();
    assert_eq!(e, LearnError::NoRollouts);
    // Nor can a negative trust region or an empty tube.
    settings.rollouts = 8;
    for (trust_region, tube) in [(-1.0, 10.0), (1.0, 0.0), (f64::NAN, 10.0)] {
        settings.trust_region = trust_region;
        settings.tube = tube;
        let e = run(&scenario, &settings).unwrap_err();
        assert!(matches!(e, LearnError::Region { .. }), "{e}");
    }
}

#[test]
fn a_re_solve_that_does_not_converge_is_not_deployed() {
    let (scenario, plant, mut settings) = heavier_pendulum_hold(10, 4, 30);
    // Three iterations: no solve converges; episode 0's is deployed all the same (there is
    // nothing before it).
    let solver = Settings {
        max_iter: 3,
        ..Settings::default()
    };
    let run = |settings: &LearnSettings| {
        learn::run(
            &Pendulum::default(),
            &plant,
            &scenario,
            &solver,
            settings,
            &LqrWeights::default(),
            &mut Quiet(Silent),
        )
        .unwrap()
    };
    let kept = run(&settings);
    let records: Vec<&learn::Episode> = kept.episodes.iter().map(|e| &e.record).collect();
    assert!(
        records
            .iter()
            .all(|r| r.status == "maximum_iterations_exceeded")
    );
    assert_eq!(
        records.iter().map(|r| r.deployed).collect::<Vec<_>>(),
        [true, false, false]
    );
    // Episode 0's policy stays on the plant: the same draws give the same errors, and every
    // re-solve starts from episode 0's trajectory (so both re-solves differ only by the data).
    for r in &records[1..] {
        assert_eq!(
            r.closed_loop_final_error,
            records[0].closed_loop_final_error
        );
        assert_eq!(r.open_loop_final_error, records[0].open_loop_final_error);
    }
    assert_ne!(
        kept.episodes[1].solution.states,
        kept.episodes[0].solution.states
    );
    settings.deploy_unconverged = true;
    let deployed = run(&settings);
    let first = &deployed.episodes[1].record;
    assert!(first.deployed);
    assert_eq!(first.gain, records[1].gain, "the same re-solve, deployed");
    assert_ne!(
        first.closed_loop_final_error,
        records[0].closed_loop_final_error
    );
}
