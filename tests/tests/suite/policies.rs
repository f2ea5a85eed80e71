//! Policy classes: the linearisation and its derivatives against central differences, the
//! contract `pi(0) = 0`, bad parameters, and solves and simulations with every class.

use nalgebra::{DMatrix, SMatrix};
use robust_core::Model;
use robust_core::derivatives::Discretization;
use robust_core::ipm::{Settings, Silent, Status};
use robust_core::nlp::NlpProblem;
use robust_core::policy::{
    Builtin, ConstantGain, Mlp, ParametricPolicy, PolicyClass, PolicyError, PolicyProblem,
    ScheduleFeatures, Scheduled, TimeVaryingGain, check_origin, gain, gain_hessian,
    gain_hessian_by_duals, gain_jacobian, gain_jacobian_by_duals,
};
use robust_core::sim::{MonteCarloSettings, NoiseModel, Policy as SimPolicy, monte_carlo};
use robust_core::transcription::{
    ConstantOptimum, HessianMode, NoConstraints, NoCost, RobustForm, Scenario, ScenarioError,
    TrajectoryError, TrajectoryProblem, Weight, solve_policy_with, solve_trajectory,
};
use robust_models::Pendulum;
use robust_models::scenarios::default_scenario;
use robust_tests::hs::check_derivatives;

/// Deterministic "random" numbers in [-1, 1].
fn numbers(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect()
}

fn classes() -> Vec<Builtin> {
    vec![
        Builtin::Constant,
        Builtin::TimeVarying,
        Builtin::Mlp(Mlp::new(3).expect("mlp")),
        Builtin::Scheduled(Scheduled {
            features: ScheduleFeatures::Affine,
        }),
        Builtin::Scheduled(Scheduled {
            features: ScheduleFeatures::Trig,
        }),
    ]
}

/// `y = (x, theta_k, theta)` split back into its parts.
fn split(y: &[f64], ntk: usize) -> ([f64; 2], Vec<f64>, Vec<f64>) {
    ([y[0], y[1]], y[2..2 + ntk].to_vec(), y[2 + ntk..].to_vec())
}

fn point(class: &Builtin, seed: u64) -> Vec<f64> {
    let ny =
        2 + PolicyClass::<2, 1>::stage_params(class) + PolicyClass::<2, 1>::shared_params(class);
    numbers(ny, seed)
}

#[test]
fn gain_jacobian_matches_central_differences() {
    for class in classes() {
        let ntk = PolicyClass::<2, 1>::stage_params(&class);
        let y = point(&class, 3);
        let (x, tk, th) = split(&y, ntk);
        let (k, jac) = gain_jacobian::<_, 2, 1>(&class, &th, &tk, &x);
        assert!((k - gain::<_, 2, 1>(&class, &th, &tk, &x)).amax() < 1e-14);
        for j in 0..y.len() {
            let h = 1e-6;
            let (mut yp, mut ym) = (y.clone(), y.clone());
            yp[j] += h;
            ym[j] -= h;
            let (xp, tkp, thp) = split(&yp, ntk);
            let (xm, tkm, thm) = split(&ym, ntk);
            let fd = (gain::<_, 2, 1>(&class, &thp, &tkp, &xp)
                - gain::<_, 2, 1>(&class, &thm, &tkm, &xm))
                / (2.0 * h);
            for q in 0..2 {
                let err = (jac[(q, j)] - fd[q]).abs();
                assert!(
                    err < 1e-8 * (1.0 + fd[q].abs()),
                    "{}: dK_{q}/dy_{j} = {} vs {}",
                    PolicyClass::<2, 1>::name(&class),
                    jac[(q, j)],
                    fd[q]
                );
            }
        }
    }
}

#[test]
fn gain_hessian_matches_central_differences_of_the_jacobian() {
    for class in classes() {
        let ntk = PolicyClass::<2, 1>::stage_params(&class);
        let y = point(&class, 7);
        let (x, tk, th) = split(&y, ntk);
        let c = SMatrix::<f64, 1, 2>::new(0.7, -1.3);
        let hess = gain_hessian::<_, 2, 1>(&class, &th, &tk, &x, &c);
        let contracted = |y: &[f64]| -> DMatrix<f64> {
            let (x, tk, th) = split(y, ntk);
            let (_, j) = gain_jacobian::<_, 2, 1>(&class, &th, &tk, &x);
            // sum_q c_q dK_q/dy as a row.
            DMatrix::from_fn(1, y.len(), |_, col| c[0] * j[(0, col)] + c[1] * j[(1, col)])
        };
        for i in 0..y.len() {
            let h = 1e-6;
            let (mut yp, mut ym) = (y.clone(), y.clone());
            yp[i] += h;
            ym[i] -= h;
            let fd = (contracted(&yp) - contracted(&ym)) / (2.0 * h);
            for j in 0..y.len() {
                let err = (hess[(j, i)] - fd[(0, j)]).abs();
                assert!(
                    err < 1e-7 * (1.0 + fd[(0, j)].abs()),
                    "{}: H[{j},{i}] = {} vs {}",
                    PolicyClass::<2, 1>::name(&class),
                    hess[(j, i)],
                    fd[(0, j)]
                );
            }
        }
        assert!((&hess - hess.transpose()).amax() < 1e-12);
    }
}

/// A class's closed-form gain derivatives against the dual-number ones at a point.
fn closed_forms_match_duals<C: PolicyClass<NX, NU>, const NX: usize, const NU: usize>(
    class: &C,
    seed: u64,
) {
    let name = class.name();
    let ntk = class.stage_params();
    let y = numbers(NX + ntk + class.shared_params(), seed);
    let x: [f64; NX] = std::array::from_fn(|i| y[i]);
    let (tk, th) = (&y[NX..NX + ntk], &y[NX + ntk..]);
    let (k, jac) = gain_jacobian::<_, NX, NU>(class, th, tk, &x);
    let (kd, jacd) = gain_jacobian_by_duals::<_, NX, NU>(class, th, tk, &x);
    // K in closed form: gain()'s to rounding.
    let kg = gain::<_, NX, NU>(class, th, tk, &x);
    assert!(
        (k - kg).amax() < 1e-14 * (1.0 + kg.amax()),
        "{name}: {k} vs {kg}"
    );
    assert!(
        (k - kd).amax() < 1e-14 * (1.0 + kd.amax()),
        "{name}: {k} vs {kd}"
    );
    let scale = 1.0 + jacd.amax();
    assert!(
        (&jac - &jacd).amax() < 1e-13 * scale,
        "{name}: {jac} vs {jacd}"
    );
    let c = SMatrix::<f64, NU, NX>::from_fn(|a, b| 0.9 - 0.7 * a as f64 + 0.4 * b as f64);
    let hess = gain_hessian::<_, NX, NU>(class, th, tk, &x, &c);
    let hessd = gain_hessian_by_duals::<_, NX, NU>(class, th, tk, &x, &c);
    let scale = 1.0 + hessd.amax();
    assert!(
        (&hess - &hessd).amax() < 1e-13 * scale,
        "{name}: {hess} vs {hessd}"
    );
}

#[test]
fn every_builtins_closed_form_derivatives_match_its_dual_numbers() {
    let mut with_curvature = 0;
    for (i, class) in classes().into_iter().enumerate() {
        let seed = 11 + i as u64;
        closed_forms_match_duals::<_, 2, 1>(&class, seed);
        closed_forms_match_duals::<_, 4, 2>(&class, seed);
        let y = point(&class, seed);
        let (x, tk, th) = split(&y, PolicyClass::<2, 1>::stage_params(&class));
        let c = SMatrix::<f64, 1, 2>::new(0.7, -1.3);
        let hess = gain_hessian_by_duals::<_, 2, 1>(&class, &th, &tk, &x, &c);
        with_curvature += usize::from(hess.amax() > 1e-3);
    }
    // The network and both schedules have a curvature to compare.
    assert_eq!(with_curvature, 3);
    // The network with other sizes, through its own type.
    closed_forms_match_duals::<_, 2, 1>(&Mlp::new(4).expect("mlp"), 13);
    closed_forms_match_duals::<_, 4, 2>(&Mlp::new(2).expect("mlp"), 12);
}

#[test]
fn every_builtin_vanishes_at_the_origin() {
    for class in classes() {
        for seed in 0..5 {
            let ntk = PolicyClass::<2, 1>::stage_params(&class);
            let y = point(&class, 11 + seed);
            let (x, tk, th) = split(&y, ntk);
            let du: [f64; 1] = class.feedback(&th, &tk, &x, &[0.0; 2]);
            assert_eq!(du, [0.0], "{}", PolicyClass::<2, 1>::name(&class));
            check_origin::<_, 2, 1>(&class, &th, &tk, &x, 0).expect("contract");
            // ... and is not identically zero away from it.
            let du: [f64; 1] = class.feedback(&th, &tk, &x, &[0.3, -0.2]);
            assert!(du[0] != 0.0);
        }
    }
}

#[test]
fn initial_parameters_reproduce_the_starting_gain() {
    let w = SMatrix::<f64, 1, 2>::new(-2.0, -0.5);
    for class in classes() {
        let (th, tk) = class.initial_params(&w);
        // At every nominal state: the built-in classes nest the constant gain.
        for x in [[0.0, 0.0], [1.3, -0.7], [-2.9, 4.0]] {
            let k = gain::<_, 2, 1>(&class, &th, &tk, &x);
            assert!(
                (k - w).amax() < 1e-12,
                "{} at {x:?}: {k} vs {w}",
                PolicyClass::<2, 1>::name(&class)
            );
        }
    }
}

#[test]
fn names_round_trip_and_bad_names_are_typed_errors() {
    for class in classes() {
        let name = PolicyClass::<2, 1>::name(&class);
        assert_eq!(name.parse::<Builtin>().expect("parse"), class);
    }
    for bad in ["", "mlp", "mlp:0", "mlp:x", "linear", "scheduled:poly"] {
        assert!(
            matches!(bad.parse::<Builtin>(), Err(PolicyError::InvalidClass(_))),
            "{bad}"
        );
    }
}

type Pol = ParametricPolicy<2, 1>;

/// A user class that breaks the contract: `pi = theta + W dx`.
struct Offset;

impl PolicyClass<2, 1> for Offset {
    fn name(&self) -> String {
        "offset".into()
    }
    fn shared_params(&self) -> usize {
        3
    }
    fn feedback<D: robust_core::Scalar>(
        &self,
        theta: &[D],
        _theta_k: &[D],
        _nominal: &[D; 2],
        dx: &[D; 2],
    ) -> [D; 1] {
        [theta[0] + theta[1] * dx[0] + theta[2] * dx[1]]
    }
    fn initial_params(&self, w: &SMatrix<f64, 1, 2>) -> (Vec<f64>, Vec<f64>) {
        (vec![0.0, w[0], w[1]], Vec::new())
    }
}

#[test]
fn bad_parameters_are_typed_errors() {
    let nominal = vec![[0.0, 0.0]; 4];
    // Wrong shared count.
    let e = Pol::new(ConstantGain, vec![1.0], Vec::new(), nominal.clone());
    assert!(matches!(
        e,
        Err(PolicyError::ParamCount {
            expected: 2,
            got: 1,
            ..
        })
    ));
    // NaN parameter.
    let e = Pol::new(
        ConstantGain,
        vec![1.0, f64::NAN],
        Vec::new(),
        nominal.clone(),
    );
    assert!(matches!(e, Err(PolicyError::NonFinite { index: 1, .. })));
    // Time-varying with the wrong number of stages, and with a short stage set.
    let e = Pol::new(
        TimeVaryingGain,
        Vec::new(),
        vec![vec![0.0, 0.0]; 2],
        nominal.clone(),
    );
    assert!(matches!(
        e,
        Err(PolicyError::ParamCount {
            expected: 3,
            got: 2,
            ..
        })
    ));
    let e = Pol::new(
        TimeVaryingGain,
        Vec::new(),
        vec![vec![0.0, 0.0], vec![0.0], vec![0.0, 0.0]],
        nominal.clone(),
    );
    assert!(matches!(e, Err(PolicyError::ParamCount { got: 1, .. })));
    // A feedback that does not vanish at dx = 0.
    let e = Pol::new(Offset, vec![0.5, 1.0, 1.0], Vec::new(), nominal.clone());
    assert!(matches!(
        e,
        Err(PolicyError::NonZeroAtOrigin { stage: 0, .. })
    ));
    // NaN nominal state.
    let mut bad = nominal;
    bad[2][1] = f64::NAN;
    let e = Pol::new(ConstantGain, vec![1.0, 2.0], Vec::new(), bad);
    assert!(matches!(e, Err(PolicyError::NonFinite { index: 2, .. })));
}

/// A short pendulum scenario with the given form, margin and exact Hessians.
fn small_scenario(form: RobustForm, kappa: f64) -> Scenario {
    let mut sc = Scenario::new(4, 0.05, vec![0.1, 0.0], vec![0.6, 0.2]);
    sc.terminal_constraint = true;
    sc.cost.q = Some(Weight::Diagonal(vec![1.0, 0.5]));
    sc.cost.r = Some(Weight::Diagonal(vec![0.1]));
    sc.robust.form = form;
    sc.robust.alpha = 2.0;
    sc.robust.s = Some(Weight::Diagonal(vec![1.0, 2.0]));
    sc.robust.p = Some(Weight::Full(vec![vec![1.0, 0.2], vec![0.2, 1.5]]));
    sc.robust.margin = kappa;
    sc.bounds.control_lower = Some(vec![-3.0]);
    sc.bounds.control_upper = Some(vec![3.0]);
    sc.noise = NoiseModel::Uniform {
        half_width: vec![0.1, 0.15],
    };
    sc.hessian = HessianMode::Exact;
    sc
}

/// A point near the start with every variable moved, gains away from zero.
fn moved_start<P: NlpProblem>(p: &P, seed: u64) -> Vec<f64> {
    let mut x = vec![0.0; p.num_variables()];
    p.initial_point(&mut x);
    let moves = numbers(x.len(), seed);
    for (xi, d) in x.iter_mut().zip(moves) {
        *xi += 0.3 * d;
    }
    x
}

#[test]
fn composed_program_derivatives_match_differences() {
    // (form, margin, smoothing width of d_max)
    let cases = [
        (RobustForm::Objective, 0.0, 0.0),
        (RobustForm::Constraint, 0.0, 0.0),
        (RobustForm::Propagated, 0.0, 0.0),
        (RobustForm::Propagated, 0.5, 0.0),
        (RobustForm::Objective, 0.5, 0.0),
        (RobustForm::Objective, 0.0, 0.3),
        (RobustForm::Constraint, 0.0, 0.3),
    ];
    for (form, kappa, mu) in cases {
        let mut sc = small_scenario(form, kappa);
        sc.robust.smoothing = mu;
        if form == RobustForm::Constraint {
            sc.robust.eps = Some(robust_core::transcription::Eps::Constant(50.0));
        }
        let res = sc.resolve::<2, 1>(Pendulum::info()).expect("scenario");
        for class in classes() {
            let inner = TrajectoryProblem::with_stage_gains(
                Pendulum::default(),
                res.clone(),
                NoCost,
                NoConstraints,
            );
            let mut p = PolicyProblem::new(inner, class);
            let mut x = moved_start(&p, 5);
            // Positive definite ellipsoids, as the margins' square roots need.
            for k in 1..=4 {
                if let Some(e) = p.inner().ellipsoid_index(k) {
                    for (q, v) in [0.8, 0.1, 0.6].into_iter().enumerate() {
                        x[p.outer_index(e + q).expect("E entry")] = v;
                    }
                }
            }
            let lambda = numbers(p.num_constraints(), 9);
            let errs = check_derivatives(&mut p, &x, 0.7, &lambda).expect("derivatives");
            assert!(
                errs.max() < 1e-5,
                "{form:?} kappa {kappa} mu {mu}, {}: {errs:?}",
                PolicyClass::<2, 1>::name(&class)
            );
        }
    }
}

#[test]
fn per_stage_gains_equal_to_w_reproduce_the_border_program() {
    for (form, kappa) in [(RobustForm::Objective, 0.0), (RobustForm::Propagated, 0.5)] {
        let res = small_scenario(form, kappa)
            .resolve::<2, 1>(Pendulum::info())
            .expect("scenario");
        let mut border = TrajectoryProblem::new(Pendulum::default(), res.clone());
        let mut staged =
            TrajectoryProblem::with_stage_gains(Pendulum::default(), res, NoCost, NoConstraints);
        let mut policy = PolicyProblem::new(
            TrajectoryProblem::with_stage_gains(
                Pendulum::default(),
                border.resolved().clone(),
                NoCost,
                NoConstraints,
            ),
            ConstantGain,
        );
        // The same point in the three layouts, with positive definite ellipsoids.
        let mut xb = moved_start(&border, 21);
        for k in 1..=4 {
            if let Some(e) = border.ellipsoid_index(k) {
                xb[e..e + 3].copy_from_slice(&[0.8, 0.1, 0.6]);
            }
        }
        let w = border.gain(&xb);
        let mut xs = vec![0.0; staged.num_variables()];
        let mut xp = vec![0.0; policy.num_variables()];
        for k in 0..=4 {
            let (b, s) = (border.state_index(k), staged.state_index(k));
            let len = if k < 4 { 3 } else { 2 };
            xs[s..s + len].copy_from_slice(&xb[b..b + len]);
            for e in 1..=4 {
                if let (Some(eb), Some(es)) = (border.ellipsoid_index(e), staged.ellipsoid_index(e))
                {
                    xs[es..es + 3].copy_from_slice(&xb[eb..eb + 3]);
                }
            }
            if k < 4 {
                let g = staged.stage_gain_index(k).expect("gain");
                xs[g] = w[(0, 0)];
                xs[g + 1] = w[(0, 1)];
            }
        }
        // The policy program's variables: the staged ones without the gains, then theta = W.
        let mut o = 0;
        for (i, v) in xs.iter().enumerate() {
            if (0..4).any(|k| {
                let g = staged.stage_gain_index(k).expect("gain");
                (g..g + 2).contains(&i)
            }) {
                continue;
            }
            xp[o] = *v;
            o += 1;
        }
        xp[o] = w[(0, 0)];
        xp[o + 1] = w[(0, 1)];
        assert_eq!(policy.inner_point(&xp), xs);
        let fb = border.objective(&xb).expect("objective");
        let fs = staged.objective(&xs).expect("objective");
        let fp = policy.objective(&xp).expect("objective");
        assert_eq!(fb, fs, "{form:?}");
        assert_eq!(fb, fp, "{form:?}");
        let m = border.num_constraints();
        let (mut cb, mut cs) = (vec![0.0; m], vec![0.0; m]);
        border.constraints(&xb, &mut cb).expect("constraints");
        staged.constraints(&xs, &mut cs).expect("constraints");
        assert_eq!(cb, cs, "{form:?}");
        // The gradient in W is the sum of the per-stage gradients in K_k.
        let mut gb = vec![0.0; border.num_variables()];
        let mut gp = vec![0.0; policy.num_variables()];
        border.gradient(&xb, &mut gb).expect("gradient");
        policy.gradient(&xp, &mut gp).expect("gradient");
        let w0 = border.gain_index().expect("W");
        for q in 0..2 {
            assert!((gb[w0 + q] - gp[o + q]).abs() <= 1e-12 * (1.0 + gb[w0 + q].abs()));
        }
    }
}

#[test]
fn the_constant_class_by_name_is_the_papers_program() {
    let settings = Settings {
        tol: 1e-8,
        ..Settings::default()
    };
    let scenario = default_scenario("pendulum").expect("pendulum scenario");
    let constant =
        solve_trajectory(&Pendulum::default(), &scenario, &settings, &mut Silent).expect("solve");
    assert_eq!(constant.status, Status::Optimal);
    assert!(constant.policy.is_none());
    let mut named = scenario.clone();
    named.policy = Some(Builtin::Constant);
    let again =
        solve_trajectory(&Pendulum::default(), &named, &settings, &mut Silent).expect("solve");
    assert_eq!(again.objective, constant.objective);
    assert_eq!(again.gain, constant.gain);
    assert!((constant.objective - 2468.1723158).abs() < 1e-6);
}

#[test]
fn every_class_solves_the_propagated_pendulum_and_simulates() {
    let settings = Settings::default();
    let mut scenario = default_scenario("pendulum").expect("pendulum scenario");
    scenario.robust.form = RobustForm::Propagated;
    let constant =
        solve_trajectory(&Pendulum::default(), &scenario, &settings, &mut Silent).expect("solve");
    assert_eq!(constant.status, Status::Optimal);
    let mc = MonteCarloSettings {
        samples: 20,
        noise: scenario.noise.clone(),
        ..MonteCarloSettings::default()
    };
    let disc = Discretization::new(scenario.integrator, scenario.dt).expect("dt");
    for class in [
        Builtin::TimeVarying,
        Builtin::Scheduled(Scheduled {
            features: ScheduleFeatures::Affine,
        }),
        Builtin::Scheduled(Scheduled {
            features: ScheduleFeatures::Trig,
        }),
    ] {
        let mut sc = scenario.clone();
        sc.policy = Some(class);
        let sol =
            solve_trajectory(&Pendulum::default(), &sc, &settings, &mut Silent).expect("solve");
        let name = PolicyClass::<2, 1>::name(&class);
        assert!(sol.status.is_success(), "{name}: {:?}", sol.status);
        let policy = sol.policy.clone().expect("policy");
        assert_eq!(policy.name(), name);
        assert!(sol.traces.as_ref().is_some_and(|t| t.len() == 120));
        // Time-varying gains contain the constant one: their optimum is no worse.
        if class == Builtin::TimeVarying {
            assert_eq!(policy.theta_stages().len(), 120);
            assert!(
                sol.objective <= constant.objective + 1e-6,
                "time-varying {} vs constant {}",
                sol.objective,
                constant.objective
            );
        }
        assert_eq!(policy.gain(0), Some(sol.gain));
        // The closed loop with the class against the same draws with its own linearisations
        // as time-varying gains: they agree to first order, so the errors are close.
        let runs = monte_carlo(
            &Pendulum::default(),
            &disc,
            &sol.states,
            &sol.controls,
            &[
                SimPolicy::Parametric(policy.clone()),
                SimPolicy::TimeVarying(policy.gains()),
                SimPolicy::OpenLoop,
            ],
            &mc,
        )
        .expect("monte carlo");
        let last = |i: usize| runs[i].statistics.norm.mean[120];
        assert!(last(0).is_finite() && runs[0].diverged == 0, "{name}");
        assert!(
            last(0) < 0.5 * last(2),
            "{name}: {} vs open loop {}",
            last(0),
            last(2)
        );
        // Linear classes are their linearisation exactly.
        if !matches!(class, Builtin::Mlp(_)) {
            assert!((last(0) - last(1)).abs() < 1e-9, "{name}");
        }
    }
}

#[test]
fn a_policy_class_without_a_robust_form_is_refused() {
    let mut sc = default_scenario("pendulum").expect("pendulum scenario");
    sc.robust.form = RobustForm::Off;
    sc.policy = Some(Builtin::Mlp(Mlp::new(2).expect("mlp")));
    let e = solve_trajectory(&Pendulum::default(), &sc, &Settings::default(), &mut Silent);
    assert!(matches!(
        e,
        Err(TrajectoryError::Scenario(ScenarioError::InvalidPolicy(_)))
    ));
    // Time-varying gains on part of the horizon only.
    let mut sc = default_scenario("pendulum").expect("pendulum scenario");
    sc.robust.stages = Some([10, 50]);
    sc.policy = Some(Builtin::TimeVarying);
    assert!(matches!(
        sc.validate(2, 1),
        Err(ScenarioError::InvalidPolicy(_))
    ));
    // A user class breaking the contract is refused before the solve.
    let sc = default_scenario("pendulum").expect("pendulum scenario");
    let e = solve_policy_with(
        &Pendulum::default(),
        &sc,
        BrokenStart,
        NoCost,
        NoConstraints,
        &Settings::default(),
        &mut Silent,
    );
    assert!(matches!(
        e,
        Err(TrajectoryError::Policy(PolicyError::NonZeroAtOrigin { .. }))
    ));
}

/// `Offset`'s feedback with a starting offset that breaks the contract.
#[derive(Clone)]
struct BrokenStart;

impl PolicyClass<2, 1> for BrokenStart {
    fn name(&self) -> String {
        "broken".into()
    }
    fn shared_params(&self) -> usize {
        3
    }
    fn feedback<D: robust_core::Scalar>(
        &self,
        theta: &[D],
        theta_k: &[D],
        nominal: &[D; 2],
        dx: &[D; 2],
    ) -> [D; 1] {
        Offset.feedback(theta, theta_k, nominal, dx)
    }
    fn initial_params(&self, w: &SMatrix<f64, 1, 2>) -> (Vec<f64>, Vec<f64>) {
        (vec![0.1, w[0], w[1]], Vec::new())
    }
}

#[test]
fn the_scenario_names_its_policy_class_in_toml() {
    let mut sc = default_scenario("pendulum").expect("pendulum scenario");
    sc.policy = Some(Builtin::Mlp(Mlp::new(4).expect("mlp")));
    let text = toml::to_string(&sc).expect("serialise");
    assert!(text.contains("policy = \"mlp:4\""), "{text}");
    let back: Scenario = toml::from_str(&text).expect("parse");
    assert_eq!(back, sc);
    // Absent: the constant gain, and nothing written.
    let plain = default_scenario("pendulum").expect("pendulum scenario");
    assert!(
        !toml::to_string(&plain)
            .expect("serialise")
            .contains("policy")
    );
    // A bad name is an error of the file, not a panic.
    let bad = text.replace("\"mlp:4\"", "\"mlp:zero\"");
    let e = toml::from_str::<Scenario>(&bad).expect_err("bad class");
    assert!(e.to_string().contains("invalid policy class"), "{e}");
}

/// The sampled worst-case term of `res` (the scenario's `S_k`, `P`, alpha) with `m` samples.
fn worst_case_term(sc: &Scenario, m: usize) -> robust_core::policy::WorstCaseTerm<2, 1> {
    let mut paper = sc.clone();
    paper.robust.form = RobustForm::Objective;
    let res = paper.resolve::<2, 1>(Pendulum::info()).expect("scenario");
    let stages = res
        .robust_stages
        .clone()
        .zip(&res.weights)
        .map(|(k, w)| (k, *w.s_inv_sqrt()))
        .collect();
    robust_core::policy::WorstCaseTerm::new(
        Pendulum::default(),
        res.disc,
        res.alpha,
        res.p,
        stages,
        m,
    )
}

#[test]
fn worst_case_term_derivatives_match_central_differences() {
    let sc = small_scenario(RobustForm::Objective, 0.0);
    let term = worst_case_term(&sc, 3);
    let class = Builtin::Mlp(Mlp::new(3).expect("mlp"));
    let nz = 3 + PolicyClass::<2, 1>::shared_params(&class);
    let z: Vec<f64> = numbers(nz, 21).iter().map(|v| v * 0.5).collect();
    let g = term.gradient(&class, 1, &z);
    let h = term.hessian(&class, 1, &z);
    let step = 1e-5;
    let moved = |a: usize, d: f64| {
        let mut y = z.clone();
        y[a] += d;
        y
    };
    let scale = 1.0 + g.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for a in 0..nz {
        let fd = (term.value(&class, 1, &moved(a, step)) - term.value(&class, 1, &moved(a, -step)))
            / (2.0 * step);
        assert!(
            (fd - g[a]).abs() < 1e-6 * scale,
            "gradient {a}: {fd} vs {}",
            g[a]
        );
        let gp = term.gradient(&class, 1, &moved(a, step));
        let gm = term.gradient(&class, 1, &moved(a, -step));
        for b in 0..=a {
            let fd = (gp[b] - gm[b]) / (2.0 * step);
            let exact = h[a * (a + 1) / 2 + b];
            assert!(
                (fd - exact).abs() < 1e-5 * scale,
                "Hessian ({a}, {b}): {fd} vs {exact}"
            );
        }
    }
    // The smooth maximum bounds the largest sample from above, within n^(1/p).
    let top = term.max_sample(&class, 1, &z);
    let smooth = term.value(&class, 1, &z);
    let n = term.direction_count() as f64;
    let bound = n.powf(1.0 / robust_core::policy::sampled::DEFAULT_POWER);
    assert!(top > 0.0 && smooth >= top && smooth <= top * bound * (1.0 + 1e-12));
}

#[test]
fn composed_program_with_the_worst_case_matches_differences() {
    for form in [RobustForm::Objective, RobustForm::Propagated] {
        let sc = small_scenario(form, 0.0);
        let res = sc.resolve::<2, 1>(Pendulum::info()).expect("scenario");
        for class in [Builtin::Constant, Builtin::Mlp(Mlp::new(2).expect("mlp"))] {
            let inner = TrajectoryProblem::with_stage_gains(
                Pendulum::default(),
                res.clone(),
                NoCost,
                NoConstraints,
            );
            let mut p = PolicyProblem::new(inner, class).with_worst_case(worst_case_term(&sc, 3));
            let mut x = moved_start(&p, 5);
            for k in 1..=4 {
                if let Some(e) = p.inner().ellipsoid_index(k) {
                    for (q, v) in [0.8, 0.1, 0.6].into_iter().enumerate() {
                        x[p.outer_index(e + q).expect("E entry")] = v;
                    }
                }
            }
            assert_eq!(p.worst_case_values(&x).len(), 4);
            let lambda = numbers(p.num_constraints(), 9);
            let errs = check_derivatives(&mut p, &x, 0.7, &lambda).expect("derivatives");
            assert!(
                errs.max() < 1e-5,
                "{form:?}, {}: {errs:?}",
                PolicyClass::<2, 1>::name(&class)
            );
        }
    }
}

#[test]
fn the_weight_on_the_parameters_adds_its_square_and_matches_differences() {
    let sc = small_scenario(RobustForm::Propagated, 0.0);
    let res = sc.resolve::<2, 1>(Pendulum::info()).expect("scenario");
    let class = Builtin::Mlp(Mlp::new(2).expect("mlp"));
    let program = || {
        let inner = TrajectoryProblem::with_stage_gains(
            Pendulum::default(),
            res.clone(),
            NoCost,
            NoConstraints,
        );
        PolicyProblem::new(inner, class)
    };
    let centre = numbers(PolicyClass::<2, 1>::shared_params(&class), 3);
    let (rho, term) = (0.3, || worst_case_term(&sc, 3));
    let weighted =
        |p: PolicyProblem<_, _, 2, 1>, rho| p.with_param_weight(rho, &centre).expect("weight");
    // Before and after the sampled term, and replaced by a second call: the same program.
    let variants = [
        weighted(program(), rho).with_worst_case(term()),
        weighted(program().with_worst_case(term()), rho),
        weighted(weighted(program(), 2.0).with_worst_case(term()), rho),
    ];
    let mut plain = program().with_worst_case(term());
    let mut x = moved_start(&plain, 5);
    for k in 1..=4 {
        if let Some(e) = plain.inner().ellipsoid_index(k) {
            for (q, v) in [0.8, 0.1, 0.6].into_iter().enumerate() {
                x[plain.outer_index(e + q).expect("E entry")] = v;
            }
        }
    }
    let f0 = plain.objective(&x).expect("objective");
    let square: f64 = plain
        .theta(&x)
        .iter()
        .zip(&centre)
        .map(|(t, c)| (t - c) * (t - c))
        .sum();
    let lambda = numbers(plain.num_constraints(), 9);
    for mut p in variants {
        assert_eq!(p.param_weight(), rho);
        let f = p.objective(&x).expect("objective");
        let added = 0.5 * rho * square;
        assert!(
            (f - f0 - added).abs() <= 1e-12 * f0.abs(),
            "{f} - {f0} vs {added}"
        );
        let errs = check_derivatives(&mut p, &x, 0.7, &lambda).expect("derivatives");
        assert!(errs.max() < 1e-5, "{errs:?}");
    }
    // A weight of zero is no term at all.
    let mut none = weighted(weighted(program(), rho), 0.0);
    assert_eq!(none.hessian_structure(), program().hessian_structure());
    let f = none.objective(&x).expect("objective");
    assert_eq!(f, program().objective(&x).expect("objective"));
    // A centre of the wrong length, a negative weight: typed errors.
    assert!(matches!(
        program().with_param_weight(rho, &centre[1..]),
        Err(PolicyError::ParamCount { .. })
    ));
    assert!(matches!(
        program().with_param_weight(-1.0, &centre),
        Err(PolicyError::InvalidWeight(v)) if v == -1.0
    ));
}

#[test]
fn a_weight_on_the_parameters_needs_a_class_and_a_finite_value() {
    let settings = Settings::default();
    for (policy, rho) in [
        (None, 0.1),
        (Some(Builtin::Mlp(Mlp::new(2).expect("mlp"))), -1.0),
    ] {
        let mut sc = small_scenario(RobustForm::Objective, 0.0);
        sc.policy = policy;
        sc.policy_weight = Some(rho);
        assert!(matches!(
            solve_trajectory(&Pendulum::default(), &sc, &settings, &mut Silent),
            Err(TrajectoryError::Scenario(ScenarioError::InvalidPolicy(_)))
        ));
    }
}

#[test]
fn sampled_worst_case_of_a_linear_loop_approaches_d_max() {
    use robust_core::derivatives::{Integrator, jacobians};
    use robust_core::robust::{StageWeights, spectrum};
    use robust_models::DoubleIntegrator;
    let disc = Discretization::new(Integrator::Euler, 0.1).expect("disc");
    let s = SMatrix::<f64, 2, 2>::new(2.0, 0.3, 0.3, 0.5);
    let p = SMatrix::<f64, 2, 2>::new(1.0, 0.2, 0.2, 3.0);
    let weights = StageWeights::new(&s, &p).expect("weights");
    let w = SMatrix::<f64, 1, 2>::new(-1.3, -2.1);
    let (x, u) = ([0.4, -0.2], [0.3]);
    let j = jacobians(&DoubleIntegrator::default(), &disc, &x, &u);
    let d_max = spectrum(&j.a, &j.b, &w, &weights, 1e-9)
        .expect("spectrum")
        .d_max;
    let z = [x[0], x[1], u[0], w[(0, 0)], w[(0, 1)]];
    let mut last = f64::INFINITY;
    for m in [2, 8, 32, 256] {
        let term = robust_core::policy::WorstCaseTerm::new(
            DoubleIntegrator::default(),
            disc,
            1.0,
            p,
            vec![(0, *weights.s_inv_sqrt())],
            m,
        );
        let top = term.max_sample(&ConstantGain, 0, &z);
        let gap = (d_max - top) / d_max;
        assert!(gap >= -1e-12, "M = {m}: sample {top} above d_max {d_max}");
        assert!(gap <= last + 1e-15, "M = {m}: gap {gap} grew from {last}");
        last = gap;
    }
    assert!(last < 1e-4, "M = 256: relative gap {last}");
}

#[test]
fn a_pendulum_solve_with_the_sampled_worst_case_ends_optimal() {
    let settings = Settings::default();
    for form in [RobustForm::Objective, RobustForm::Propagated] {
        let mut sc = default_scenario("pendulum").expect("pendulum scenario");
        sc.robust.form = form;
        let plain = solve_trajectory(&Pendulum::default(), &sc, &settings, &mut Silent)
            .expect("solve without the term");
        sc.worst_case_samples = Some(4);
        let with = solve_trajectory(&Pendulum::default(), &sc, &settings, &mut Silent)
            .expect("solve with the term");
        assert_eq!(with.status, Status::Optimal, "{form:?}");
        assert!(
            with.policy.is_some(),
            "{form:?}: the composed program's policy"
        );
        // The term adds a positive cost: the optimum cannot be below the plain one.
        assert!(
            with.objective > plain.objective,
            "{form:?}: {} vs {}",
            with.objective,
            plain.objective
        );
    }
    let mut bad = small_scenario(RobustForm::Off, 0.0);
    bad.worst_case_samples = Some(4);
    assert!(matches!(
        solve_trajectory(&Pendulum::default(), &bad, &settings, &mut Silent),
        Err(TrajectoryError::Scenario(ScenarioError::InvalidPolicy(_)))
    ));
}

/// The pendulum's constant-gain program over per-stage gains, solved, with its optimum.
fn solved_constant_gain(
    scenario: &Scenario,
) -> (
    PolicyProblem<TrajectoryProblem<Pendulum, 2, 1>, ConstantGain, 2, 1>,
    f64,
    ConstantOptimum<2, 1>,
) {
    let res = scenario
        .resolve::<2, 1>(Pendulum::info())
        .expect("scenario");
    let inner =
        TrajectoryProblem::with_stage_gains(Pendulum::default(), res, NoCost, NoConstraints);
    let mut constant = PolicyProblem::new(inner, ConstantGain);
    if scenario.worst_case_samples.is_some() {
        constant = constant.with_worst_case(worst_case_term(scenario, 4));
    }
    let first = robust_core::ipm::solve_with(&mut constant, &Settings::default(), &mut Silent)
        .expect("constant gain");
    assert_eq!(first.status, Status::Optimal);
    let objective = constant.objective(&first.x).expect("objective");
    let optimum = ConstantOptimum::new(&constant, &first);
    (constant, objective, optimum)
}

#[test]
fn the_nested_start_has_the_constant_gains_objective() {
    let scenario = default_scenario("pendulum").expect("pendulum scenario");
    let (constant, f0, optimum) = solved_constant_gain(&scenario);
    let w = *optimum.gain();
    let mut inner = constant.into_inner();
    for class in classes().into_iter().skip(1) {
        let name = PolicyClass::<2, 1>::name(&class);
        let mut p = PolicyProblem::new(inner, class);
        let x = optimum.point(&p).expect("nested point");
        // The linearisation is W at every stage, and so is the objective.
        let v = p.inner_point(&x);
        for k in 0..120 {
            let g = p.inner().stage_gain_index(k).expect("gain");
            let kk = SMatrix::<f64, 1, 2>::new(v[g], v[g + 1]);
            assert!(
                (kk - w).amax() <= 1e-14 * w.amax(),
                "{name}, stage {k}: {kk} vs {w}"
            );
        }
        let f = p.objective(&x).expect("objective");
        assert!(
            (f - f0).abs() <= 1e-12 * f0.abs(),
            "{name}: {f} vs the constant gain's {f0}"
        );
        inner = p.into_inner();
    }
}

#[test]
fn the_nested_start_of_a_gain_schedule_keeps_the_sampled_worst_case() {
    // A schedule is linear in dx: at the nested start its closed loop is the constant gain's,
    // so the sampled term (which sees the full feedback) is the same too.
    let mut scenario = default_scenario("pendulum").expect("pendulum scenario");
    scenario.worst_case_samples = Some(4);
    let (constant, f0, optimum) = solved_constant_gain(&scenario);
    let class = Builtin::Scheduled(Scheduled {
        features: ScheduleFeatures::Affine,
    });
    let mut p = PolicyProblem::new(constant.into_inner(), class)
        .with_worst_case(worst_case_term(&scenario, 4));
    let x = optimum.point(&p).expect("nested point");
    let f = p.objective(&x).expect("objective");
    assert!((f - f0).abs() <= 1e-12 * f0.abs(), "{f} vs {f0}");
}

/// The default scenario of `name` over `horizon` stages of `dt`, with the sampled worst case.
fn short_sampled_task(name: &str, horizon: usize, dt: f64) -> Scenario {
    let mut sc = default_scenario(name).expect("default scenario");
    sc.set_horizon(horizon);
    sc.dt = dt;
    sc.worst_case_samples = Some(2);
    sc
}

/// A gain schedule with the sampled worst case solves to `optimal` from the nested start, in at
/// most 300 iterations, at an objective no worse than the constant gain's (it contains it and
/// starts at its optimum).
fn schedule_converges<M: Model<NX, NU>, const NX: usize, const NU: usize>(model: M, sc: Scenario) {
    let settings = Settings {
        max_iter: 300,
        ..Settings::default()
    };
    let constant = solve_trajectory(&model, &sc, &settings, &mut Silent).expect("constant gain");
    assert_eq!(constant.status, Status::Optimal);
    let mut scheduled = sc.clone();
    scheduled.policy = Some(Builtin::Scheduled(Scheduled {
        features: ScheduleFeatures::Affine,
    }));
    let sol = solve_trajectory(&model, &scheduled, &settings, &mut Silent).expect("schedule");
    assert_eq!(sol.status, Status::Optimal);
    assert_eq!(sol.start_iterations, constant.iterations);
    assert!(
        sol.objective <= constant.objective * (1.0 + 1e-9),
        "{} vs the constant gain's {}",
        sol.objective,
        constant.objective
    );
}

#[test]
fn a_gain_schedule_converges_with_the_sampled_worst_case_on_three_robots() {
    schedule_converges(Pendulum::default(), short_sampled_task("pendulum", 40, 0.1));
    schedule_converges(
        robust_models::CartPole::default(),
        short_sampled_task("cart-pole", 15, 0.2),
    );
    schedule_converges(
        robust_models::BallAndBeam::default(),
        short_sampled_task("ball-and-beam", 25, 0.08),
    );
}

/// A two-unit network with the weight on its parameters solves to `optimal` from the nested
/// start in at most 300 iterations (without the weight these programs end at the iteration
/// limit, or in an invalid number for the propagated pendulum).
fn network_converges<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: M,
    mut sc: Scenario,
) {
    let settings = Settings {
        max_iter: 300,
        ..Settings::default()
    };
    sc.policy = Some(Builtin::Mlp(Mlp::new(2).expect("mlp")));
    sc.policy_weight = Some(0.1);
    let sol = solve_trajectory(&model, &sc, &settings, &mut Silent).expect("network");
    assert_eq!(sol.status, Status::Optimal, "{:?}", sc.robust.form);
    assert!(sol.start_iterations > 0, "started at the constant gain");
    let policy = sol.policy.expect("the network's policy");
    assert_eq!(policy.name(), "mlp:2");
}

#[test]
fn a_network_with_a_weight_on_its_parameters_converges() {
    network_converges(Pendulum::default(), short_sampled_task("pendulum", 40, 0.1));
    let mut propagated = short_sampled_task("pendulum", 40, 0.1);
    propagated.robust.form = RobustForm::Propagated;
    network_converges(Pendulum::default(), propagated);
    network_converges(
        robust_models::CartPole::default(),
        short_sampled_task("cart-pole", 15, 0.2),
    );
}

/// A gain schedule with the sampled worst case: under `auto` its composed program is
/// factored stage by stage (the schedule's parameters as the border), to faer's optimum.
#[test]
fn the_composed_program_takes_the_stage_backend_to_faers_optimum() {
    use robust_core::linalg::LinearSolver;
    let mut sc = default_scenario("pendulum").expect("pendulum scenario");
    sc.policy = Some(Builtin::Scheduled(Scheduled {
        features: ScheduleFeatures::Affine,
    }));
    sc.worst_case_samples = Some(4);
    let solve = |linear_solver| {
        let settings = Settings {
            linear_solver,
            ..Settings::default()
        };
        solve_trajectory(&Pendulum::default(), &sc, &settings, &mut Silent).expect("solve")
    };
    let (auto, faer) = (solve(LinearSolver::Auto), solve(LinearSolver::Faer));
    assert_eq!(auto.ipm.stats.linear_solver, LinearSolver::Structured);
    assert_eq!(faer.ipm.stats.linear_solver, LinearSolver::Faer);
    assert_eq!(
        (auto.status, faer.status),
        (Status::Optimal, Status::Optimal)
    );
    let rel = (auto.objective - faer.objective).abs() / faer.objective.abs();
    assert!(rel <= 1e-8, "{} against {}", auto.objective, faer.objective);
}

/// On the default cart-pole the exact `lambda_max` stalls a schedule and a network at the kink
/// where the top two eigenvalues meet (1000 iterations without convergence); the smoothed
/// maximum takes both to `optimal`, at or below the constant gain's smoothed objective.
#[test]
fn the_smoothed_maximum_takes_nonlinear_classes_to_optimal_on_the_cart_pole() {
    let mut sc = default_scenario("cart-pole").expect("cart-pole scenario");
    sc.robust.smoothing = 0.01;
    let settings = Settings {
        max_iter: 300,
        ..Settings::default()
    };
    let model = robust_models::CartPole::default();
    let constant = solve_trajectory(&model, &sc, &settings, &mut Silent).expect("constant gain");
    assert_eq!(constant.status, Status::Optimal);
    let schedule = Builtin::Scheduled(Scheduled {
        features: ScheduleFeatures::Affine,
    });
    for class in [schedule, Builtin::Mlp(Mlp::new(2).expect("mlp"))] {
        let mut with_class = sc.clone();
        with_class.policy = Some(class);
        let sol = solve_trajectory(&model, &with_class, &settings, &mut Silent).expect("solve");
        assert_eq!(sol.status, Status::Optimal, "{}", class.name());
        assert_eq!(sol.start_iterations, constant.iterations);
        assert!(
            sol.objective <= constant.objective * (1.0 + 1e-9),
            "{}: {} vs the constant gain's {}",
            class.name(),
            sol.objective,
            constant.objective
        );
    }
}
