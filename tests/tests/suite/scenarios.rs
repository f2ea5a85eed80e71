//! Every registered model's default scenario solves to optimal; invalid scenarios are refused
//! with an error naming what is wrong; scenarios read from TOML with unknown fields rejected.

use robust_core::ipm::{Settings, Silent, Status};
use robust_core::transcription::{
    Eps, RobustForm, Scenario, ScenarioError, TrajectoryError, TrajectoryGuess, Weight,
    solve_trajectory,
};
use robust_core::{Model, ModelVisitor};
use robust_models::scenarios::default_scenario;
use robust_models::{CartPole, DoubleIntegrator, Pendulum};

struct Solve(Scenario);

impl ModelVisitor for Solve {
    type Output = (Status, f64, usize, Vec<f64>, bool);

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Self::Output {
        let sol = solve_trajectory(&model, &self.0, &Settings::default(), &mut Silent)
            .expect("a valid default scenario");
        let n = self.0.horizon;
        let goal_reached = sol.states[n]
            .iter()
            .zip(&self.0.goal)
            .all(|(x, g)| (x - g).abs() < 1e-6);
        (
            sol.status,
            sol.objective,
            sol.iterations,
            sol.d_max,
            goal_reached,
        )
    }
}

#[test]
fn every_default_scenario_solves_to_optimal() {
    for entry in robust_models::all() {
        let scenario = default_scenario(entry.name).expect("a default scenario");
        let horizon = scenario.horizon;
        let (status, objective, iterations, d_max, goal_reached) =
            robust_models::visit(entry.name, Solve(scenario)).expect("registered");
        assert_eq!(status, Status::Optimal, "{}", entry.name);
        assert!(objective.is_finite(), "{}", entry.name);
        assert!(
            iterations > 0 && iterations < 500,
            "{}: {iterations}",
            entry.name
        );
        assert_eq!(d_max.len(), horizon, "{}", entry.name);
        assert!(d_max.iter().all(|d| d.is_finite() && *d >= 0.0));
        assert!(goal_reached, "{}: terminal constraint not met", entry.name);
    }
}

fn pendulum() -> Scenario {
    default_scenario("pendulum").expect("pendulum")
}

fn err(sc: &Scenario) -> ScenarioError {
    match sc.validate(2, 1) {
        Err(e) => e,
        Ok(()) => match sc.resolve::<2, 1>(Pendulum::info()) {
            Err(e) => e,
            Ok(_) => panic!("scenario accepted: {sc:?}"),
        },
    }
}

#[test]
fn validation_names_what_is_wrong() {
    assert!(pendulum().validate(2, 1).is_ok());
    assert!(pendulum().resolve::<2, 1>(Pendulum::info()).is_ok());

    let mut sc = pendulum();
    sc.horizon = 0;
    assert_eq!(err(&sc), ScenarioError::ZeroHorizon);

    for dt in [0.0, -0.1, f64::NAN, f64::INFINITY] {
        let mut sc = pendulum();
        sc.dt = dt;
        assert!(
            matches!(err(&sc), ScenarioError::InvalidStep(_)),
            "dt = {dt}"
        );
    }

    let mut sc = pendulum();
    sc.x0 = vec![0.0; 3];
    let e = err(&sc);
    assert!(
        matches!(&e, ScenarioError::Dimension { what, expected: 2, found: 3 } if what == "x0"),
        "{e}"
    );
    assert!(e.to_string().contains("x0"));

    let mut sc = pendulum();
    sc.goal[1] = f64::NAN;
    assert!(matches!(err(&sc), ScenarioError::NonFinite { what } if what == "goal"));

    let mut sc = pendulum();
    sc.cost.r = Some(Weight::Diagonal(vec![0.1, 0.2]));
    assert!(matches!(err(&sc), ScenarioError::Dimension { what, .. } if what == "cost.R"));

    let mut sc = pendulum();
    sc.cost.q = Some(Weight::Full(vec![vec![1.0, 0.0], vec![0.0, -1.0]]));
    assert!(matches!(err(&sc), ScenarioError::NotDefinite { what, .. } if what == "cost.Q"));

    let mut sc = pendulum();
    sc.robust.s = Some(Weight::Diagonal(vec![1.0, 0.0]));
    // Sizes-only validation already sees it, without a model.
    assert!(sc.validate(2, 1).is_err());
    let e = err(&sc);
    assert!(
        matches!(&e, ScenarioError::NotDefinite { what, .. } if what == "robust.S"),
        "{e}"
    );

    let mut sc = pendulum();
    sc.robust.p = Some(Weight::Full(vec![vec![1.0, 0.5], vec![0.0, 1.0]]));
    let e = err(&sc);
    assert!(
        matches!(&e, ScenarioError::NotDefinite { what, .. } if what == "robust.P"),
        "{e}"
    );

    let mut sc = pendulum();
    sc.robust.s_stages = Some(vec![Weight::Diagonal(vec![1.0, 1.0]); 119]);
    assert!(matches!(
        err(&sc),
        ScenarioError::Dimension { found: 119, .. }
    ));

    let mut sc = pendulum();
    sc.robust.alpha = -1.0;
    assert_eq!(err(&sc), ScenarioError::InvalidAlpha(-1.0));

    let mut sc = pendulum();
    sc.bounds.control_lower = Some(vec![2.0]);
    let e = err(&sc);
    assert!(
        matches!(e, ScenarioError::CrossedBounds { index: 0, .. }),
        "{e}"
    );

    let mut sc = pendulum();
    sc.bounds.state_upper = Some(vec![1.0, f64::INFINITY]);
    let e = err(&sc);
    assert!(
        matches!(&e, ScenarioError::FixedStateOutOfBounds { what, .. } if what == "goal"),
        "{e}"
    );

    let mut sc = pendulum();
    sc.robust.form = RobustForm::Constraint;
    sc.robust.eps = None;
    assert!(matches!(err(&sc), ScenarioError::InvalidEps(_)));
    sc.robust.eps = Some(Eps::Constant(0.0));
    assert!(matches!(err(&sc), ScenarioError::InvalidEps(_)));
    sc.robust.eps = Some(Eps::PerStage(vec![1.0; 10]));
    assert!(matches!(err(&sc), ScenarioError::Dimension { .. }));

    let mut sc = pendulum();
    sc.robust.stages = Some([10, 121]);
    assert!(matches!(err(&sc), ScenarioError::InvalidStages { .. }));
    sc.robust.stages = Some([5, 5]);
    assert!(matches!(err(&sc), ScenarioError::InvalidStages { .. }));

    let mut sc = pendulum();
    sc.initial_guess.trajectory = TrajectoryGuess::Given {
        states: vec![vec![0.0, 0.0]; 120],
        controls: vec![vec![0.0]; 120],
    };
    assert!(matches!(
        err(&sc),
        ScenarioError::Dimension {
            expected: 121,
            found: 120,
            ..
        }
    ));

    let mut sc = pendulum();
    sc.initial_guess.gain = Some(vec![vec![1.0, f64::NAN]]);
    assert!(matches!(err(&sc), ScenarioError::NonFinite { .. }));

    let mut sc = pendulum();
    sc.robust.eigengap_tol = 0.0;
    assert!(matches!(err(&sc), ScenarioError::InvalidGapTol(_)));

    // A scenario for the wrong model is refused before any solve.
    let e = solve_trajectory(
        &CartPole::default(),
        &pendulum(),
        &Settings::default(),
        &mut Silent,
    )
    .expect_err("a 2-state scenario for a 4-state model");
    assert!(
        matches!(
            e,
            TrajectoryError::Scenario(ScenarioError::Dimension { .. })
        ),
        "{e}"
    );
}

#[test]
fn scenario_reads_from_toml() {
    let text = r#"
        horizon = 120
        dt = 0.0333333333333333333
        integrator = "euler"
        x0 = [0.0, 0.0]
        goal = [3.141592653589793, 0.0]
        terminal_constraint = true
        hessian = "exact"

        [cost]
        Q = [1.0, 0.1]
        R = [0.1]

        [bounds]
        control_lower = [-1.7]
        control_upper = [1.7]
        state_upper = [inf, inf]

        [robust]
        form = "objective"
        alpha = 10.0
        S = [[1.0, 0.0], [0.0, 5.5]]
        P = [1.0, 1.0]

        [initial_guess]
        trajectory = "zeros"
    "#;
    let sc: Scenario = toml::from_str(text).expect("valid TOML scenario");
    assert_eq!(sc.horizon, 120);
    assert_eq!(sc.robust.form, RobustForm::Objective);
    assert!(sc.resolve::<2, 1>(Pendulum::info()).is_ok());
    // The same NLP as the built-in scenario (S written as a full matrix, P as a diagonal).
    let a = sc.resolve::<2, 1>(Pendulum::info()).expect("valid");
    let b = pendulum().resolve::<2, 1>(Pendulum::info()).expect("valid");
    assert_eq!(a.q, b.q);
    assert_eq!(a.weights, b.weights);
    assert_eq!(a.u_upper, b.u_upper);

    // Round trip through TOML.
    let back: Scenario =
        toml::from_str(&toml::to_string(&pendulum()).expect("serialise")).expect("parse back");
    assert_eq!(back, pendulum());

    let typo = text.replace("alpha = 10.0", "alpah = 10.0");
    let e = toml::from_str::<Scenario>(&typo).expect_err("unknown field");
    assert!(e.to_string().contains("alpah"), "{e}");
}

/// `|omega| <= limit` as the path constraint `limit^2 - omega^2 >= 0`.
struct SpeedLimit(f64);

impl robust_core::transcription::PathConstraints<2, 1> for SpeedLimit {
    fn count(&self) -> usize {
        1
    }

    fn value<D: robust_core::Scalar>(&self, _i: usize, _k: usize, x: &[D; 2], _u: &[D; 1]) -> D {
        -(x[1] * x[1]) + self.0 * self.0
    }
}

/// A user path constraint (a speed limit on the double integrator) binds, is met at the
/// solution, and costs objective.
#[test]
fn path_constraint_is_respected() {
    use robust_core::transcription::{NoCost, solve_trajectory_with};
    let sc = default_scenario("double-integrator").expect("double integrator");
    let free = solve_trajectory(
        &DoubleIntegrator::default(),
        &sc,
        &Settings::default(),
        &mut Silent,
    )
    .expect("solve");
    let max_speed = free.states.iter().map(|x| x[1].abs()).fold(0.0, f64::max);
    let limit = 0.95 * max_speed;
    let limited = solve_trajectory_with(
        &DoubleIntegrator::default(),
        &sc,
        NoCost,
        SpeedLimit(limit),
        &Settings::default(),
        &mut Silent,
    )
    .expect("solve");
    assert_eq!(limited.status, Status::Optimal, "{}", limited.ipm.message);
    for x in &limited.states[..sc.horizon] {
        assert!(x[1].abs() <= limit + 1e-7, "omega = {} above {limit}", x[1]);
    }
    assert!(limited.objective > free.objective);
}

/// `set_horizon` keeps the task's start on its own clock: a linear guess becomes the line over
/// the task's stages and then the goal held; a given guess holds its last state and control
/// beyond its rows, and keeps its first rows on a shorter horizon; zeros do not change.
#[test]
fn set_horizon_keeps_the_start_on_the_tasks_clock() {
    let mut linear = default_scenario("cart-pole").expect("registered");
    assert_eq!(linear.initial_guess.trajectory, TrajectoryGuess::Linear);
    let own = linear.horizon;
    linear.set_horizon(10 * own);
    assert_eq!(linear.horizon, 10 * own);
    assert_eq!(linear.initial_guess.trajectory, TrajectoryGuess::Reach(own));

    let mut given = Scenario::new(3, 0.1, vec![0.0], vec![1.0]);
    let rows = |v: &[f64]| v.iter().map(|&x| vec![x]).collect::<Vec<_>>();
    given.initial_guess.trajectory = TrajectoryGuess::Given {
        states: rows(&[0.0, 0.4, 0.8, 1.0]),
        controls: rows(&[1.0, 2.0, 3.0]),
    };
    let mut longer = given.clone();
    longer.set_horizon(5);
    let expected = TrajectoryGuess::Given {
        states: rows(&[0.0, 0.4, 0.8, 1.0, 1.0, 1.0]),
        controls: rows(&[1.0, 2.0, 3.0, 3.0, 3.0]),
    };
    assert_eq!(longer.initial_guess.trajectory, expected);
    let mut shorter = given.clone();
    shorter.set_horizon(1);
    let expected = TrajectoryGuess::Given {
        states: rows(&[0.0, 0.4]),
        controls: rows(&[1.0]),
    };
    assert_eq!(shorter.initial_guess.trajectory, expected);
    // An absurd horizon allocates nothing: validation names it.
    let mut absurd = given.clone();
    absurd.set_horizon(usize::MAX);
    assert_eq!(
        absurd.initial_guess.trajectory,
        given.initial_guess.trajectory
    );
    assert!(matches!(
        absurd.validate(1, 1),
        Err(ScenarioError::HorizonTooLong(usize::MAX))
    ));

    let mut zeros = default_scenario("pendulum").expect("registered");
    assert_eq!(zeros.initial_guess.trajectory, TrajectoryGuess::Zeros);
    zeros.set_horizon(5000);
    assert_eq!(zeros.initial_guess.trajectory, TrajectoryGuess::Zeros);
}

/// The cart-pole's 3 s swing-up (60 stages) solved over 100 s: with the horizon set by
/// `set_horizon` the start is the line over the first 60 stages, then upright, and the solve
/// ends optimal at the goal. (The line stretched over all 2,000 stages, the start of setting
/// `horizon` alone, ends in "local infeasibility" after some 860 iterations.)
#[test]
fn a_swing_up_over_a_long_horizon_solves_from_the_tasks_own_start() {
    let mut sc = default_scenario("cart-pole").expect("registered");
    sc.set_horizon(2000);
    let (status, _, iterations, _, goal_reached) = Solve(sc).visit(CartPole::default());
    assert_eq!(status, Status::Optimal, "after {iterations} iterations");
    assert!(goal_reached);
}
