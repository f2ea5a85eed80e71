//! Bad input to the library: every case ends in a typed error or an honest status with a
//! message that says what is wrong, never in a panic, a NaN or a false "optimal".
//!
//! In: scenarios, parameters, model names, TOML text and models whose dynamics misbehave
//! (NaN at the start, NaN or a panic only where the line search probes, a panic everywhere),
//! and trajectory problems that are infeasible by construction. Out: assertions on the error
//! variant or solver status and on the message text.

use robust_core::Model;
use robust_core::ipm::{Settings, Silent, Status};
use robust_core::model::{ModelError, ModelInfo, Scalar, VarInfo};
use robust_core::report::{ReportError, SolveReport};
use robust_core::sim::NoiseModel;
use robust_core::transcription::{
    Eps, RobustForm, Scenario, ScenarioError, TrajectoryError, TrajectoryGuess, TrajectorySolution,
    Weight, solve_trajectory,
};
use robust_models::{DoubleIntegrator, Pendulum};
use std::f64::consts::PI;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

// ---------------------------------------------------------------- helpers

/// A short pendulum swing-up with the robust term on: every part of the scenario is in play.
fn pendulum_scenario() -> Scenario {
    let mut sc = Scenario::new(20, 0.05, vec![0.0, 0.0], vec![PI, 0.0]);
    sc.cost.q = Some(Weight::Diagonal(vec![1.0, 0.1]));
    sc.cost.r = Some(Weight::Diagonal(vec![0.1]));
    sc.robust.form = RobustForm::Objective;
    sc.robust.alpha = 1.0;
    sc.robust.s = Some(Weight::Diagonal(vec![1.0, 5.5]));
    sc.robust.p = Some(Weight::Diagonal(vec![1.0, 1.0]));
    sc
}

/// The error `solve_trajectory` gives for `sc` on the pendulum; the solve must not start.
fn rejected(sc: &Scenario) -> ScenarioError {
    let result: Result<TrajectorySolution<2, 1>, _> =
        solve_trajectory(&Pendulum::default(), sc, &Settings::default(), &mut Silent);
    match result {
        Err(TrajectoryError::Scenario(e)) => {
            // The same error from resolve() and, for size and value checks, from validate().
            let again = sc.resolve::<2, 1>(Pendulum::info()).unwrap_err();
            assert_eq!(again.to_string(), e.to_string());
            e
        }
        Err(other) => panic!("expected a scenario error, got {other}"),
        Ok(sol) => panic!("expected a scenario error, got status {:?}", sol.status),
    }
}

/// Asserts that `sc` is rejected with exactly `message` (the `invalid scenario: ` prefix of
/// [`TrajectoryError`] included) and returns the error for a look at its fields.
fn rejected_with(sc: &Scenario, message: &str) -> ScenarioError {
    let e = rejected(sc);
    assert_eq!(TrajectoryError::Scenario(e.clone()).to_string(), message);
    e
}

// ---------------------------------------------------------------- dimension mismatches

#[test]
fn x0_of_the_wrong_length_is_a_dimension_error() {
    let mut sc = pendulum_scenario();
    sc.x0 = vec![0.0, 0.0, 0.0];
    let e = rejected_with(&sc, "invalid scenario: x0: expected 2 entries, got 3");
    assert!(matches!(
        e,
        ScenarioError::Dimension {
            expected: 2,
            found: 3,
            ..
        }
    ));
}

#[test]
fn goal_of_the_wrong_length_is_a_dimension_error() {
    let mut sc = pendulum_scenario();
    sc.goal = vec![PI];
    rejected_with(&sc, "invalid scenario: goal: expected 2 entries, got 1");
}

#[test]
fn cost_matrix_row_of_the_wrong_length_is_a_dimension_error() {
    let mut sc = pendulum_scenario();
    sc.cost.q = Some(Weight::Full(vec![vec![1.0, 0.0], vec![0.0]]));
    rejected_with(
        &sc,
        "invalid scenario: cost.Q (row 1): expected 2 entries, got 1",
    );
}

#[test]
fn control_bounds_of_the_wrong_length_are_a_dimension_error() {
    let mut sc = pendulum_scenario();
    sc.bounds.control_upper = Some(vec![1.0, 1.0]);
    rejected_with(
        &sc,
        "invalid scenario: bounds.control_upper: expected 1 entries, got 2",
    );
}

#[test]
fn initial_guess_with_too_few_states_is_a_dimension_error() {
    let mut sc = pendulum_scenario();
    sc.initial_guess.trajectory = TrajectoryGuess::Given {
        states: vec![vec![0.0, 0.0]; 20],
        controls: vec![vec![0.0]; 20],
    };
    rejected_with(
        &sc,
        "invalid scenario: initial_guess.states (rows): expected 21 entries, got 20",
    );
}

#[test]
fn a_reach_start_over_zero_stages_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.initial_guess.trajectory = TrajectoryGuess::Reach(0);
    rejected_with(
        &sc,
        "invalid scenario: initial_guess.trajectory.reach must be at least 1 stage",
    );
}

#[test]
fn gain_guess_of_the_wrong_shape_is_a_dimension_error() {
    let mut sc = pendulum_scenario();
    sc.initial_guess.gain = Some(vec![vec![0.0, 0.0, 0.0]]);
    rejected_with(
        &sc,
        "invalid scenario: initial_guess.gain[0]: expected 2 entries, got 3",
    );
}

#[test]
fn per_stage_s_with_the_wrong_count_is_a_dimension_error() {
    let mut sc = pendulum_scenario();
    sc.robust.s_stages = Some(vec![Weight::identity(2); 19]);
    rejected_with(
        &sc,
        "invalid scenario: robust.S_stages: expected 20 entries, got 19",
    );
}

#[test]
fn scenario_for_another_model_size_is_a_dimension_error() {
    // A pendulum scenario resolved as if the model had three states.
    let e = pendulum_scenario()
        .resolve::<3, 1>(Pendulum::info())
        .unwrap_err();
    assert_eq!(e.to_string(), "model states: expected 3 entries, got 2");
}

#[test]
fn noise_of_the_wrong_length_is_a_dimension_error() {
    let mut sc = pendulum_scenario();
    sc.noise = NoiseModel::Uniform {
        half_width: vec![0.2],
    };
    rejected_with(&sc, "invalid scenario: noise: expected 2 entries, got 1");
}

// ---------------------------------------------------------------- NaN and infinity

#[test]
fn nan_in_the_initial_state_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.x0 = vec![f64::NAN, 0.0];
    let e = rejected_with(&sc, "invalid scenario: x0 contains a NaN or infinite value");
    assert!(matches!(e, ScenarioError::NonFinite { .. }));
}

#[test]
fn infinity_in_the_goal_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.goal = vec![f64::INFINITY, 0.0];
    rejected_with(
        &sc,
        "invalid scenario: goal contains a NaN or infinite value",
    );
}

#[test]
fn nan_in_the_initial_guess_is_rejected() {
    let mut sc = pendulum_scenario();
    let mut states = vec![vec![0.0, 0.0]; 21];
    states[7][1] = f64::NAN;
    sc.initial_guess.trajectory = TrajectoryGuess::Given {
        states,
        controls: vec![vec![0.0]; 20],
    };
    rejected_with(
        &sc,
        "invalid scenario: initial_guess.states contains a NaN or infinite value",
    );
}

#[test]
fn infinite_control_in_the_initial_guess_is_rejected() {
    let mut sc = pendulum_scenario();
    let mut controls = vec![vec![0.0]; 20];
    controls[19][0] = f64::NEG_INFINITY;
    sc.initial_guess.trajectory = TrajectoryGuess::Given {
        states: vec![vec![0.0, 0.0]; 21],
        controls,
    };
    rejected_with(
        &sc,
        "invalid scenario: initial_guess.controls contains a NaN or infinite value",
    );
}

#[test]
fn nan_in_the_gain_guess_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.initial_guess.gain = Some(vec![vec![0.0, f64::NAN]]);
    rejected_with(
        &sc,
        "invalid scenario: initial_guess.gain contains a NaN or infinite value",
    );
}

#[test]
fn nan_in_a_bound_is_rejected_but_infinity_is_allowed() {
    let mut sc = pendulum_scenario();
    sc.bounds.state_lower = Some(vec![f64::NEG_INFINITY, f64::NEG_INFINITY]);
    sc.bounds.state_upper = Some(vec![f64::INFINITY, f64::INFINITY]);
    assert_eq!(sc.validate(2, 1), Ok(()));
    sc.bounds.control_lower = Some(vec![f64::NAN]);
    rejected_with(
        &sc,
        "invalid scenario: bounds.control_lower contains a NaN or infinite value",
    );
}

#[test]
fn nan_in_s_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.s = Some(Weight::Diagonal(vec![1.0, f64::NAN]));
    rejected_with(
        &sc,
        "invalid scenario: robust.S contains a NaN or infinite value",
    );
}

#[test]
fn infinity_in_p_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.p = Some(Weight::Full(vec![vec![1.0, 0.0], vec![0.0, f64::INFINITY]]));
    rejected_with(
        &sc,
        "invalid scenario: robust.P contains a NaN or infinite value",
    );
}

#[test]
fn nan_in_a_cost_weight_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.cost.r = Some(Weight::Diagonal(vec![f64::NAN]));
    rejected_with(
        &sc,
        "invalid scenario: cost.R contains a NaN or infinite value",
    );
}

#[test]
fn nan_in_the_noise_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.noise = NoiseModel::Gaussian {
        variance: vec![0.01, f64::NAN],
    };
    rejected_with(
        &sc,
        "invalid scenario: noise: entry 1 must be finite and non-negative, got NaN",
    );
}

#[test]
fn negative_noise_width_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.noise = NoiseModel::Uniform {
        half_width: vec![-0.2, 0.05],
    };
    rejected_with(
        &sc,
        "invalid scenario: noise: entry 0 must be finite and non-negative, got -0.2",
    );
}

// ---------------------------------------------------------------- definiteness

#[test]
fn indefinite_s_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.s = Some(Weight::Diagonal(vec![1.0, -1.0]));
    let e = rejected(&sc);
    let message = TrajectoryError::Scenario(e.clone()).to_string();
    assert!(
        message.starts_with("invalid scenario: robust.S is not symmetric positive definite: "),
        "{message}"
    );
    assert!(matches!(e, ScenarioError::NotDefinite { kind: "", .. }));
}

#[test]
fn singular_p_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.p = Some(Weight::Diagonal(vec![1.0, 0.0]));
    let message = TrajectoryError::Scenario(rejected(&sc)).to_string();
    assert!(
        message.starts_with("invalid scenario: robust.P is not symmetric positive definite: "),
        "{message}"
    );
}

#[test]
fn asymmetric_s_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.s = Some(Weight::Full(vec![vec![2.0, 1.0], vec![0.0, 2.0]]));
    let message = TrajectoryError::Scenario(rejected(&sc)).to_string();
    assert!(
        message.starts_with("invalid scenario: robust.S is not symmetric positive definite: "),
        "{message}"
    );
}

#[test]
fn indefinite_per_stage_s_names_the_stage() {
    let mut sc = pendulum_scenario();
    let mut stages = vec![Weight::identity(2); 20];
    stages[13] = Weight::Diagonal(vec![-1.0, 1.0]);
    sc.robust.s_stages = Some(stages);
    let message = TrajectoryError::Scenario(rejected(&sc)).to_string();
    assert!(
        message.starts_with(
            "invalid scenario: robust.S_stages[13] is not symmetric positive definite: "
        ),
        "{message}"
    );
}

#[test]
fn negative_cost_weight_is_not_semidefinite() {
    let mut sc = pendulum_scenario();
    sc.cost.q = Some(Weight::Diagonal(vec![1.0, -0.1]));
    let e = rejected(&sc);
    let message = TrajectoryError::Scenario(e.clone()).to_string();
    assert!(
        message.starts_with(
            "invalid scenario: cost.Q is not symmetric positive semidefinite: smallest eigenvalue"
        ),
        "{message}"
    );
    assert!(matches!(e, ScenarioError::NotDefinite { kind: "semi", .. }));
}

// ---------------------------------------------------------------- scalar values

#[test]
fn negative_alpha_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.alpha = -1.0;
    let e = rejected_with(
        &sc,
        "invalid scenario: alpha must be non-negative and finite, got -1",
    );
    assert_eq!(e, ScenarioError::InvalidAlpha(-1.0));
}

#[test]
fn nan_alpha_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.alpha = f64::NAN;
    rejected_with(
        &sc,
        "invalid scenario: alpha must be non-negative and finite, got NaN",
    );
}

#[test]
fn zero_time_step_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.dt = 0.0;
    let e = rejected_with(
        &sc,
        "invalid scenario: dt must be positive and finite, got 0",
    );
    assert_eq!(e, ScenarioError::InvalidStep(0.0));
}

#[test]
fn negative_time_step_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.dt = -0.05;
    rejected_with(
        &sc,
        "invalid scenario: dt must be positive and finite, got -0.05",
    );
}

#[test]
fn infinite_time_step_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.dt = f64::INFINITY;
    rejected_with(
        &sc,
        "invalid scenario: dt must be positive and finite, got inf",
    );
}

#[test]
fn zero_horizon_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.horizon = 0;
    let e = rejected_with(
        &sc,
        "invalid scenario: the horizon must be at least 1 stage",
    );
    assert_eq!(e, ScenarioError::ZeroHorizon);
}

#[test]
fn absurd_horizon_is_rejected_before_anything_is_allocated() {
    let mut sc = pendulum_scenario();
    sc.horizon = 1_000_000_000_000;
    let e = rejected_with(
        &sc,
        "invalid scenario: the horizon must be at most 1000000 stages, got 1000000000000",
    );
    assert_eq!(e, ScenarioError::HorizonTooLong(1_000_000_000_000));
}

#[test]
fn crossed_control_bounds_are_rejected() {
    let mut sc = pendulum_scenario();
    sc.bounds.control_lower = Some(vec![1.0]);
    sc.bounds.control_upper = Some(vec![-1.0]);
    let e = rejected_with(
        &sc,
        "invalid scenario: control bounds[0]: lower bound 1 is above upper bound -1",
    );
    assert!(matches!(e, ScenarioError::CrossedBounds { index: 0, .. }));
}

#[test]
fn crossed_state_bounds_are_rejected() {
    let mut sc = pendulum_scenario();
    sc.bounds.state_lower = Some(vec![f64::NEG_INFINITY, 2.0]);
    sc.bounds.state_upper = Some(vec![f64::INFINITY, 1.0]);
    rejected_with(
        &sc,
        "invalid scenario: state bounds[1]: lower bound 2 is above upper bound 1",
    );
}

#[test]
fn initial_state_outside_the_state_bounds_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.bounds.state_lower = Some(vec![0.5, f64::NEG_INFINITY]);
    sc.bounds.state_upper = Some(vec![4.0, f64::INFINITY]);
    rejected_with(
        &sc,
        "invalid scenario: x0[0] = 0 is outside the state bounds [0.5, 4]",
    );
}

#[test]
fn constraint_form_without_eps_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.form = RobustForm::Constraint;
    rejected_with(
        &sc,
        "invalid scenario: robust.eps: the constraint form needs eps",
    );
}

#[test]
fn non_positive_eps_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.form = RobustForm::Constraint;
    sc.robust.eps = Some(Eps::Constant(0.0));
    rejected_with(
        &sc,
        "invalid scenario: robust.eps: must be positive and finite, got 0",
    );
}

#[test]
fn robust_stages_beyond_the_horizon_are_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.stages = Some([5, 21]);
    rejected_with(
        &sc,
        "invalid scenario: robust.stages [5, 21) must be a non-empty range within 0..20",
    );
}

#[test]
fn eigengap_tolerance_of_one_is_rejected() {
    let mut sc = pendulum_scenario();
    sc.robust.eigengap_tol = 1.0;
    rejected_with(
        &sc,
        "invalid scenario: robust.eigengap_tol must be positive and below 1, got 1",
    );
}

#[test]
fn smoothing_widths_that_are_negative_or_not_finite_are_rejected() {
    for (mu, shown) in [(-0.1, "-0.1"), (f64::NAN, "NaN"), (f64::INFINITY, "inf")] {
        let mut sc = pendulum_scenario();
        sc.robust.smoothing = mu;
        rejected_with(
            &sc,
            &format!(
                "invalid scenario: robust.smoothing: must be non-negative and finite, got {shown}"
            ),
        );
    }
}

#[test]
fn smoothing_needs_the_papers_term() {
    let with = |edit: fn(&mut Scenario)| {
        let mut sc = pendulum_scenario();
        sc.robust.smoothing = 0.01;
        edit(&mut sc);
        sc
    };
    rejected_with(
        &with(|sc| sc.robust.form = RobustForm::Off),
        "invalid scenario: robust.smoothing: needs a robust form (it smooths d_max)",
    );
    rejected_with(
        &with(|sc| sc.robust.form = RobustForm::Propagated),
        "invalid scenario: robust.smoothing: the propagated form has no d_max to smooth",
    );
}

#[test]
fn invalid_solver_setting_stops_a_trajectory_solve() {
    let settings = Settings {
        max_wall_time: -1.0,
        ..Settings::default()
    };
    let result: Result<TrajectorySolution<2, 1>, _> = solve_trajectory(
        &Pendulum::default(),
        &pendulum_scenario(),
        &settings,
        &mut Silent,
    );
    match result {
        Err(TrajectoryError::Solve(e)) => {
            assert_eq!(e.status(), Status::InvalidOption);
            let message = e.to_string();
            assert!(
                message.starts_with("invalid settings: max_wall_time "),
                "{message}"
            );
        }
        other => panic!("expected a settings error, got {other:?}"),
    }
}

// ---------------------------------------------------------------- models and parameters

#[test]
fn unknown_model_name_lists_the_known_ones() {
    let e = robust_models::find("segway").unwrap_err();
    assert_eq!(e.name, "segway");
    assert_eq!(
        e.to_string(),
        "unknown model `segway` (known models: pendulum, ball-and-beam, cart-pole, acrobot, \
         planar-quadrotor, double-integrator, ball-and-beam-servo)"
    );
}

#[test]
fn unknown_parameter_name_lists_the_parameters() {
    let mut p = Pendulum::default();
    let e = p.set_param("mass", 2.0).unwrap_err();
    assert_eq!(
        e.to_string(),
        "model Pendulum has no parameter `mass` (its parameters: m, l, b, g)"
    );
    assert!(matches!(e, ModelError::UnknownParameter { .. }));
    assert_eq!(p.params(), Pendulum::default().params(), "nothing changed");
}

#[test]
fn nan_parameter_is_rejected_and_leaves_the_model_unchanged() {
    let mut p = Pendulum::default();
    let e = p.set_param("m", f64::NAN).unwrap_err();
    assert_eq!(e.to_string(), "parameter `m` must be finite, got NaN");
    assert_eq!(p.params(), Pendulum::default().params());
}

#[test]
fn infinite_parameter_is_rejected() {
    let mut d = DoubleIntegrator::default();
    let name = DoubleIntegrator::info().params[0].name;
    let e = d.set_param(name, f64::INFINITY).unwrap_err();
    assert_eq!(
        e.to_string(),
        format!("parameter `{name}` must be finite, got inf")
    );
}

// ---------------------------------------------------------------- scenario text

const GOOD_TOML: &str = "horizon = 20\ndt = 0.05\nx0 = [0.0, 0.0]\ngoal = [3.14, 0.0]\n";

fn parse(text: &str) -> Result<Scenario, toml::de::Error> {
    toml::from_str(text)
}

#[test]
fn well_formed_scenario_text_parses_and_validates() {
    let sc = parse(GOOD_TOML).unwrap();
    assert_eq!(sc.horizon, 20);
    assert_eq!(sc.validate(2, 1), Ok(()));
}

#[test]
fn a_reach_start_parses_from_scenario_text() {
    let text = format!("{GOOD_TOML}[initial_guess]\ntrajectory = {{ reach = 5 }}\n");
    let sc = parse(&text).unwrap();
    assert_eq!(sc.initial_guess.trajectory, TrajectoryGuess::Reach(5));
    assert_eq!(sc.validate(2, 1), Ok(()));
}

#[test]
fn malformed_scenario_text_is_a_parse_error() {
    let e = parse("horizon = 20\ndt = 0.05\nx0 = [0.0, 0.0\n").unwrap_err();
    assert!(e.message().contains("array"), "{}", e.message());
    assert!(e.span().is_some(), "the error says where");
}

#[test]
fn incomplete_scenario_text_names_the_missing_field() {
    let e = parse("horizon = 20\nx0 = [0.0, 0.0]\ngoal = [3.14, 0.0]\n").unwrap_err();
    assert!(
        e.message().contains("missing field `dt`"),
        "{}",
        e.message()
    );
}

#[test]
fn misspelt_scenario_field_is_rejected() {
    let e = parse(&format!("{GOOD_TOML}[robust]\nalpah = 1.0\n")).unwrap_err();
    assert!(
        e.message().contains("unknown field `alpah`"),
        "{}",
        e.message()
    );
}

#[test]
fn negative_horizon_in_text_is_a_type_error() {
    let e = parse("horizon = -3\ndt = 0.05\nx0 = [0.0, 0.0]\ngoal = [3.14, 0.0]\n").unwrap_err();
    assert!(e.to_string().contains("horizon"), "{e}");
}

#[test]
fn unknown_noise_kind_is_rejected() {
    let e = parse(&format!("{GOOD_TOML}[noise]\nkind = \"cauchy\"\n")).unwrap_err();
    assert!(e.message().contains("cauchy"), "{}", e.message());
}

// ---------------------------------------------------------------- reports on disk

#[test]
fn missing_report_file_is_an_io_error_naming_the_path() {
    let e = SolveReport::read_json("/nonexistent/dir/report.json").unwrap_err();
    assert!(matches!(e, ReportError::Io { .. }));
    assert!(
        e.to_string()
            .starts_with("cannot write or read the report /nonexistent/dir/report.json: "),
        "{e}"
    );
}

#[test]
fn report_file_that_is_not_json_is_a_json_error() {
    let path = std::path::PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("not_a_report.json");
    std::fs::write(&path, "{ \"model\": ").unwrap();
    let e = SolveReport::read_json(&path).unwrap_err();
    assert!(matches!(e, ReportError::Json(_)));
    assert!(e.to_string().starts_with("invalid report JSON: "), "{e}");
}

// ---------------------------------------------------------------- linear-solver input

#[test]
fn pattern_with_a_column_past_the_row_indices_is_rejected() {
    use robust_core::linalg::{LinsolveError, SymmetricPattern};
    // col_ptr rises past the two row indices, then comes back to 2.
    let pattern = SymmetricPattern {
        n: 2,
        col_ptr: vec![0, 5, 2],
        row_idx: vec![0, 1],
    };
    assert_eq!(
        pattern.validate(),
        Err(LinsolveError::InvalidPattern(
            "col_ptr[1] is past the row indices".into()
        ))
    );
}

#[test]
fn pattern_of_the_largest_dimension_is_rejected() {
    use robust_core::linalg::{LinsolveError, SymmetricPattern};
    let pattern = SymmetricPattern {
        n: usize::MAX,
        col_ptr: vec![0],
        row_idx: vec![],
    };
    assert_eq!(
        pattern.validate(),
        Err(LinsolveError::InvalidPattern(format!(
            "col_ptr must have length n + 1 (n = {}) and start at 0",
            usize::MAX
        )))
    );
}

// ---------------------------------------------------------------- misbehaving dynamics

/// How [`Faulty`] misbehaves.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Fault {
    /// NaN wherever `|theta| > limit` (the solution stays well inside).
    NanBeyond(f64),
    /// A panic wherever `|theta| > limit`.
    PanicBeyond(f64),
    /// A panic at every point.
    PanicEverywhere,
}

/// The paper's pendulum with a fault; counts the evaluations that hit it.
#[derive(Debug, Clone)]
struct Faulty {
    fault: Fault,
    hits: Arc<AtomicUsize>,
}

impl Faulty {
    fn new(fault: Fault) -> Self {
        Faulty {
            fault,
            hits: Arc::new(AtomicUsize::new(0)),
        }
    }
    fn hits(&self) -> usize {
        self.hits.load(Ordering::Relaxed)
    }
}

const FREE: f64 = f64::INFINITY;

static FAULTY_INFO: ModelInfo = ModelInfo {
    name: "FaultyPendulum",
    doc: "A pendulum whose dynamics fail in a region.",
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
        lower: -FREE,
        upper: FREE,
    }],
    params: &[],
};

impl Model<2, 1> for Faulty {
    fn info() -> &'static ModelInfo {
        &FAULTY_INFO
    }
    fn params(&self) -> Vec<f64> {
        Vec::new()
    }
    fn set_param(&mut self, name: &str, _value: f64) -> Result<(), ModelError> {
        Err(robust_core::model::unknown_parameter(Self::info(), name))
    }
    fn dynamics<D: Scalar>(&self, x: &[D; 2], u: &[D; 1]) -> [D; 2] {
        let theta = x[0].re();
        let hit = match self.fault {
            Fault::NanBeyond(limit) | Fault::PanicBeyond(limit) => theta.abs() > limit,
            Fault::PanicEverywhere => true,
        };
        if hit {
            self.hits.fetch_add(1, Ordering::Relaxed);
            if !matches!(self.fault, Fault::NanBeyond(_)) {
                panic!("dynamics called at theta = {theta}");
            }
        }
        // m = 1, l = 0.5, b = 0.1, g = 9.81: I = 0.25.
        let omega_dot = (u[0] - x[1] * 0.1 - x[0].sin() * 4.905) * 4.0;
        if hit {
            [x[1] * f64::NAN, omega_dot]
        } else {
            [x[1], omega_dot]
        }
    }
}

/// The paper's swing-up (|u| <= 1.7, terminal constraint), shortened, without the robust term.
fn swing_up(horizon: usize) -> Scenario {
    let mut sc = Scenario::new(horizon, 3.0 / horizon as f64, vec![0.0, 0.0], vec![PI, 0.0]);
    sc.terminal_constraint = true;
    sc.cost.q = Some(Weight::Diagonal(vec![1.0, 0.1]));
    sc.cost.r = Some(Weight::Diagonal(vec![0.1]));
    sc.bounds.control_lower = Some(vec![-1.7]);
    sc.bounds.control_upper = Some(vec![1.7]);
    sc
}

fn solve_faulty(model: &Faulty, sc: &Scenario) -> TrajectorySolution<2, 1> {
    solve_trajectory(model, sc, &Settings::default(), &mut Silent)
        .unwrap_or_else(|e| panic!("the solve should end with a status, got {e}"))
}

#[test]
fn nan_dynamics_at_the_start_is_an_invalid_number() {
    let model = Faulty::new(Fault::NanBeyond(1.0));
    let mut sc = swing_up(30);
    // Start with every state at theta = 2, inside the NaN region.
    sc.initial_guess.trajectory = TrajectoryGuess::Given {
        states: vec![vec![2.0, 0.0]; 31],
        controls: vec![vec![0.0]; 30],
    };
    let sol = solve_faulty(&model, &sc);
    assert_eq!(sol.status, Status::InvalidNumberDetected);
    assert!(
        sol.ipm.message.contains("non-finite dynamics at stage"),
        "the message should say where: {}",
        sol.ipm.message
    );
    assert!(model.hits() > 0);
    assert_eq!(
        sol.states,
        vec![[2.0, 0.0]; 31],
        "the starting point comes back"
    );
    assert!(sol.d_max.iter().all(|d| d.is_nan()));
}

#[test]
fn nan_dynamics_where_the_line_search_probes_is_backed_off() {
    // The optimal swing ends at theta = pi and never goes beyond; early steps overshoot 3.3.
    let model = Faulty::new(Fault::NanBeyond(3.3));
    let sol = solve_faulty(&model, &swing_up(30));
    assert_eq!(sol.status, Status::Optimal, "{}", sol.ipm.message);
    assert!(
        model.hits() > 0,
        "the line search never probed the NaN region"
    );
    let last = sol.states.last().unwrap();
    assert!(
        (last[0] - PI).abs() < 1e-6 && last[1].abs() < 1e-6,
        "{last:?}"
    );
    assert!(sol.states.iter().all(|s| s[0].abs() <= 3.3));
    assert!(sol.d_max.iter().all(|d| d.is_finite()));
}

#[test]
fn dynamics_that_panic_in_a_region_end_with_a_status() {
    let model = Faulty::new(Fault::PanicBeyond(3.3));
    let sol = solve_faulty(&model, &swing_up(30));
    assert!(
        model.hits() > 0,
        "the solve never reached the panicking region"
    );
    assert_eq!(sol.status, Status::UnrecoverableException);
    assert!(
        sol.ipm.message.contains("dynamics called at theta"),
        "the message should carry the panic's text: {}",
        sol.ipm.message
    );
    // The last good iterate comes back, finite and of the right size.
    assert_eq!(sol.states.len(), 31);
    assert_eq!(sol.controls.len(), 30);
    assert!(sol.ipm.x.iter().all(|v| v.is_finite()));
}

#[test]
fn dynamics_that_panic_everywhere_end_with_a_status() {
    let model = Faulty::new(Fault::PanicEverywhere);
    let result: Result<TrajectorySolution<2, 1>, _> =
        solve_trajectory(&model, &swing_up(10), &Settings::default(), &mut Silent);
    let sol = result.unwrap_or_else(|e| panic!("expected a status, got {e}"));
    assert_eq!(sol.status, Status::UnrecoverableException);
    assert!(
        sol.ipm.message.contains("dynamics called at theta"),
        "{}",
        sol.ipm.message
    );
    // The starting point comes back; the diagnostics cannot be evaluated there.
    assert_eq!(sol.states, vec![[0.0, 0.0]; 11]);
    assert!(sol.d_max.iter().all(|d| d.is_nan()));
    assert_eq!(sol.cluster, vec![0; 10]);
}

// ---------------------------------------------------------------- infeasible by construction

#[test]
fn unreachable_terminal_state_is_infeasible_never_optimal() {
    // The double integrator must travel 100 m in 1 s with |force| <= 1 N: at most 0.5 m.
    let mut sc = Scenario::new(20, 0.05, vec![0.0, 0.0], vec![100.0, 0.0]);
    sc.terminal_constraint = true;
    sc.cost.r = Some(Weight::Diagonal(vec![1.0]));
    sc.bounds.control_lower = Some(vec![-1.0]);
    sc.bounds.control_upper = Some(vec![1.0]);
    let sol: TrajectorySolution<2, 1> = solve_trajectory(
        &DoubleIntegrator::default(),
        &sc,
        &Settings::default(),
        &mut Silent,
    )
    .unwrap();
    assert_eq!(sol.status, Status::InfeasibleProblemDetected);
    assert!(sol.ipm.constraint_violation > 1.0);
    assert!(sol.ipm.x.iter().all(|v| v.is_finite()));
}

#[test]
fn terminal_state_outside_the_state_bounds_is_rejected_before_solving() {
    let mut sc = Scenario::new(20, 0.05, vec![0.0, 0.0], vec![2.0, 0.0]);
    sc.terminal_constraint = true;
    sc.bounds.state_lower = Some(vec![-1.0, f64::NEG_INFINITY]);
    sc.bounds.state_upper = Some(vec![1.0, f64::INFINITY]);
    let e = sc.resolve::<2, 1>(DoubleIntegrator::info()).unwrap_err();
    assert_eq!(
        e.to_string(),
        "goal[0] = 2 is outside the state bounds [-1, 1]"
    );
}
