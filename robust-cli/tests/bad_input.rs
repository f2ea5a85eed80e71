//! Bad input to the `robust` command: each case exits non-zero with one line on stderr that
//! says what is wrong (exit 1 for an error, 2 for a usage error, 3 for a solve that ran but did
//! not reach an optimum), and never panics.
//!
//! In: command lines and scenario files written to a scratch directory. Out: assertions on the
//! exit code and the message; cases already covered by `cli.rs` are not repeated here.

use std::path::PathBuf;
use std::process::{Command, Output};

fn robust(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_robust"))
        .args(args)
        .output()
        .expect("the robust binary runs")
}

/// A fresh directory under the target directory for one test's files.
fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("bad_input_{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

/// Runs `args`; asserts the exit code, that stderr's first line is `error: ...` containing
/// `needle`, that no panic was printed, and (for errors, exit 1 and 3) that stderr is that one
/// line alone. Returns stderr.
fn fails_with(args: &[&str], code: i32, needle: &str) -> String {
    let o = robust(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(code), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    let first = err.lines().next().unwrap_or_default();
    assert!(first.starts_with("error: "), "{args:?}: {err}");
    assert!(
        first.contains(needle),
        "{args:?}: expected `{needle}` in: {err}"
    );
    if code != 2 {
        assert_eq!(
            err.trim_end().lines().count(),
            1,
            "{args:?}: not one line: {err}"
        );
    }
    err
}

/// Writes `text` as a scenario file in `dir` and returns its path as a string.
fn scenario_file(dir: &std::path::Path, name: &str, text: &str) -> String {
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write scenario");
    path.to_string_lossy().into_owned()
}

/// A valid double-integrator scenario to which each test adds one mistake.
const BASE: &str = "horizon = 20\ndt = 0.05\nx0 = [0.0, 0.0]\ngoal = [1.0, 0.0]\n";

/// `robust solve double-integrator --scenario FILE` where FILE is `BASE` plus `extra`.
fn solve_with_scenario(test: &str, extra: &str, code: i32, needle: &str) -> String {
    let dir = scratch(test);
    let file = scenario_file(&dir, "s.toml", &format!("{BASE}{extra}"));
    fails_with(
        &["solve", "double-integrator", "--quiet", "--scenario", &file],
        code,
        needle,
    )
}

// ---------------------------------------------------------------- names

#[test]
fn simulate_of_an_unknown_model_is_one_line() {
    fails_with(
        &["simulate", "segway"],
        1,
        "unknown model `segway` (known models: pendulum,",
    );
}

#[test]
fn unknown_parameter_is_named_with_the_known_ones() {
    fails_with(
        &["solve", "double-integrator", "--param", "k=2"],
        1,
        "model DoubleIntegrator has no parameter `k` (its parameters: m)",
    );
}

#[test]
fn infinite_parameter_is_rejected() {
    fails_with(
        &["solve", "pendulum", "--param", "l=inf"],
        1,
        "parameter `l` must be finite, got inf",
    );
}

#[test]
fn parameter_without_a_name_is_a_syntax_error() {
    fails_with(
        &["solve", "pendulum", "--param", "=2"],
        1,
        "model Pendulum has no parameter `` (its parameters: m, l, b, g)",
    );
}

// ---------------------------------------------------------------- option values

#[test]
fn zero_time_step_is_rejected() {
    fails_with(
        &["solve", "pendulum", "--dt", "0"],
        1,
        "invalid scenario: dt must be positive and finite, got 0",
    );
}

#[test]
fn infinite_time_step_is_rejected() {
    fails_with(
        &["solve", "pendulum", "--dt", "inf"],
        1,
        "invalid scenario: dt must be positive and finite, got inf",
    );
}

#[test]
fn nan_alpha_is_rejected() {
    fails_with(
        &["solve", "pendulum", "--alpha", "NaN"],
        1,
        "invalid scenario: alpha must be non-negative and finite, got NaN",
    );
}

#[test]
fn nan_tolerance_is_rejected() {
    fails_with(
        &["solve", "pendulum", "--tol", "NaN"],
        1,
        "invalid solver setting: tol must be positive, got NaN",
    );
}

#[test]
fn absurd_horizon_is_rejected_not_an_allocation_failure() {
    fails_with(
        &["solve", "pendulum", "--horizon", "100000000000000000"],
        1,
        "invalid scenario: the horizon must be at most 1000000 stages, got 100000000000000000",
    );
    // A given start is held to the new horizon only below the limit: nothing is allocated.
    fails_with(
        &[
            "solve",
            "planar-quadrotor",
            "--horizon",
            "100000000000000000",
        ],
        1,
        "invalid scenario: the horizon must be at most 1000000 stages, got 100000000000000000",
    );
}

#[test]
fn negative_smoothing_is_rejected() {
    fails_with(
        &["solve", "pendulum", "--smoothing", "-1"],
        1,
        "invalid scenario: robust.smoothing: must be non-negative and finite, got -1",
    );
    fails_with(
        &["bench", "--horizons", "30", "--smoothing", "NaN"],
        1,
        "invalid scenario: robust.smoothing: must be non-negative and finite, got NaN",
    );
}

#[test]
fn smoothing_without_d_max_is_rejected() {
    fails_with(
        &[
            "solve",
            "pendulum",
            "--robust",
            "propagated",
            "--smoothing",
            "0.01",
        ],
        1,
        "invalid scenario: robust.smoothing: the propagated form has no d_max to smooth",
    );
}

#[test]
fn constraint_form_without_eps_is_rejected() {
    fails_with(
        &["solve", "pendulum", "--robust", "constraint"],
        1,
        "invalid scenario: robust.eps: the constraint form needs eps",
    );
}

#[test]
fn negative_iteration_limit_is_a_usage_error() {
    fails_with(
        &["solve", "pendulum", "--max-iter", "-1"],
        2,
        "invalid value '-1' for '--max-iter <N>'",
    );
}

#[test]
fn horizon_beyond_the_integer_range_is_a_usage_error() {
    fails_with(
        &["solve", "pendulum", "--horizon", "99999999999999999999999"],
        2,
        "invalid value '99999999999999999999999' for '--horizon <N>'",
    );
}

#[test]
fn unknown_integrator_is_a_usage_error() {
    fails_with(
        &["solve", "pendulum", "--integrator", "rk45"],
        2,
        "invalid value 'rk45' for '--integrator <INTEGRATOR>'",
    );
}

// ---------------------------------------------------------------- scenario files

#[test]
fn scenario_file_with_a_syntax_error_is_one_line() {
    solve_with_scenario(
        "syntax",
        "[cost\nQ = [1.0, 0.1]\n",
        1,
        "invalid scenario file ",
    );
}

#[test]
fn scenario_file_errors_name_line_column_and_key() {
    // What was expected, in the words of a scenario file (`BASE` has four lines).
    let expected = "expected the name of a robust form, one of \"objective\", \"constraint\", \
                    \"epigraph\", \"propagated\" or \"off\" (e.g. form = \"objective\")";
    let at_form = "line 6, column 8: at `robust.form`:";
    solve_with_scenario(
        "key_map",
        "[robust]\nform = {}\n",
        1,
        &format!("{at_form} invalid type: map, {expected}"),
    );
    solve_with_scenario(
        "key_sequence",
        "[robust]\nform = [1.0, 2.0, 3.0]\n",
        1,
        &format!("{at_form} invalid type: sequence, {expected}"),
    );
    solve_with_scenario(
        "key_variant",
        "[robust]\nform = \"sideways\"\n",
        1,
        &format!("{at_form} unknown variant `sideways`, expected one of `objective`"),
    );
    let err = solve_with_scenario("key_field", "[cost]\nQq = [1.0]\n", 1, "at `cost.Qq`");
    assert!(err.contains("unknown field"), "{err}");
}

#[test]
fn empty_scenario_file_names_a_missing_field() {
    let dir = scratch("empty");
    let file = scenario_file(&dir, "empty.toml", "");
    fails_with(
        &["solve", "pendulum", "--scenario", &file],
        1,
        "missing field `horizon`",
    );
}

#[test]
fn scenario_file_with_a_string_for_a_number_is_rejected() {
    let dir = scratch("wrong_type");
    let file = scenario_file(
        &dir,
        "s.toml",
        "horizon = 20\ndt = \"fast\"\nx0 = [0.0, 0.0]\ngoal = [1.0, 0.0]\n",
    );
    fails_with(
        &["solve", "double-integrator", "--scenario", &file],
        1,
        "invalid scenario file ",
    );
}

#[test]
fn scenario_file_that_is_not_utf8_cannot_be_read() {
    let dir = scratch("binary");
    let path = dir.join("s.toml");
    std::fs::write(&path, [0xff, 0xfe, 0x00, 0x80, b'\n']).unwrap();
    fails_with(
        &["solve", "pendulum", "--scenario", path.to_str().unwrap()],
        1,
        "cannot read ",
    );
}

#[test]
fn scenario_path_that_is_a_directory_cannot_be_read() {
    let dir = scratch("directory");
    fails_with(
        &["solve", "pendulum", "--scenario", dir.to_str().unwrap()],
        1,
        "cannot read ",
    );
}

#[test]
fn nan_initial_state_in_a_file_is_rejected() {
    let dir = scratch("nan_x0");
    let file = scenario_file(
        &dir,
        "s.toml",
        "horizon = 20\ndt = 0.05\nx0 = [nan, 0.0]\ngoal = [1.0, 0.0]\n",
    );
    fails_with(
        &["solve", "double-integrator", "--scenario", &file],
        1,
        "invalid scenario: x0 contains a NaN or infinite value",
    );
}

#[test]
fn zero_horizon_in_a_file_is_rejected() {
    let dir = scratch("zero_horizon");
    let file = scenario_file(
        &dir,
        "s.toml",
        "horizon = 0\ndt = 0.05\nx0 = [0.0, 0.0]\ngoal = [1.0, 0.0]\n",
    );
    fails_with(
        &["solve", "double-integrator", "--scenario", &file],
        1,
        "invalid scenario: the horizon must be at least 1 stage",
    );
}

#[test]
fn crossed_bounds_in_a_file_are_rejected() {
    solve_with_scenario(
        "crossed",
        "[bounds]\ncontrol_lower = [1.0]\ncontrol_upper = [-1.0]\n",
        1,
        "invalid scenario: control bounds[0]: lower bound 1 is above upper bound -1",
    );
}

#[test]
fn indefinite_s_in_a_file_is_rejected() {
    solve_with_scenario(
        "indefinite_s",
        "[robust]\nform = \"objective\"\nalpha = 1.0\nS = [1.0, -2.0]\n",
        1,
        "invalid scenario: robust.S is not symmetric positive definite",
    );
}

#[test]
fn nan_in_p_in_a_file_is_rejected() {
    solve_with_scenario(
        "nan_p",
        "[robust]\nform = \"objective\"\nalpha = 1.0\nP = [[1.0, 0.0], [0.0, nan]]\n",
        1,
        "invalid scenario: robust.P contains a NaN or infinite value",
    );
}

#[test]
fn negative_alpha_in_a_file_is_rejected() {
    solve_with_scenario(
        "negative_alpha",
        "[robust]\nform = \"objective\"\nalpha = -0.5\n",
        1,
        "invalid scenario: alpha must be non-negative and finite, got -0.5",
    );
}

#[test]
fn negative_noise_in_a_file_is_rejected_before_solving() {
    let err = solve_with_scenario(
        "negative_noise",
        "[noise]\nkind = \"uniform\"\nhalf_width = [0.1, -0.1]\n",
        1,
        "invalid scenario: noise: entry 1 must be finite and non-negative, got -0.1",
    );
    assert!(!err.contains("status"), "{err}");
}

#[test]
fn scenario_of_another_model_is_a_dimension_error() {
    // A two-state scenario given to the four-state cart-pole.
    let dir = scratch("other_model");
    let file = scenario_file(&dir, "s.toml", BASE);
    fails_with(
        &["solve", "cart-pole", "--scenario", &file],
        1,
        "invalid scenario: x0: expected 4 entries, got 2",
    );
}

#[test]
fn initial_guess_of_the_wrong_size_in_a_file_is_rejected() {
    solve_with_scenario(
        "guess_size",
        "[initial_guess.trajectory.given]\nstates = [[0.0, 0.0]]\ncontrols = [[0.0]]\n",
        1,
        "invalid scenario: initial_guess.states (rows): expected 21 entries, got 1",
    );
}

// ---------------------------------------------------------------- outputs and outcomes

#[test]
fn figure_directory_under_a_file_cannot_be_created() {
    let dir = scratch("out_under_file");
    let file = dir.join("plain.txt");
    std::fs::write(&file, "not a directory").unwrap();
    let out = file.join("figures");
    fails_with(
        &[
            "solve",
            "double-integrator",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ],
        1,
        out.to_str().unwrap(),
    );
}

#[test]
fn json_path_that_is_a_directory_cannot_be_written() {
    let dir = scratch("json_dir");
    fails_with(
        &[
            "solve",
            "double-integrator",
            "--quiet",
            "--json",
            dir.to_str().unwrap(),
        ],
        1,
        &format!("cannot write or read the report {}", dir.display()),
    );
}

#[test]
fn simulate_with_no_samples_is_rejected() {
    fails_with(
        &["simulate", "double-integrator", "--quiet", "--samples", "0"],
        1,
        "the number of Monte Carlo samples must be positive",
    );
}

#[test]
fn unreachable_goal_exits_3_as_infeasible() {
    // 100 m in 1 s with |force| <= 1 N: at most 0.5 m can be covered.
    let dir = scratch("infeasible");
    let json = dir.join("r.json");
    let file = scenario_file(
        &dir,
        "s.toml",
        "horizon = 20\ndt = 0.05\nx0 = [0.0, 0.0]\ngoal = [100.0, 0.0]\n\
         terminal_constraint = true\n[cost]\nR = [1.0]\n\
         [bounds]\ncontrol_lower = [-1.0]\ncontrol_upper = [1.0]\n",
    );
    fails_with(
        &[
            "solve",
            "double-integrator",
            "--quiet",
            "--scenario",
            &file,
            "--json",
            json.to_str().unwrap(),
        ],
        3,
        "the solve ended with status infeasible_problem_detected",
    );
    // The report of the failed solve is still written, with its status.
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["status"], "infeasible_problem_detected");
}

#[test]
fn solver_options_by_name_are_checked() {
    fails_with(
        &["solve", "double-integrator", "--option", "mu_start=0.1"],
        1,
        "unknown solver option `mu_start`",
    );
    fails_with(
        &["solve", "double-integrator", "--option", "mu_init"],
        1,
        "--option expects NAME=VALUE",
    );
    fails_with(
        &["solve", "double-integrator", "--option", "max_iter=many"],
        1,
        "solver option `max_iter`: cannot read `many`",
    );
    fails_with(
        &["bench", "--horizons", "30", "--option", "mu_init=-1"],
        1,
        "mu_init must be positive",
    );
}

#[test]
fn export_of_a_policy_class_program_is_refused_before_the_solve() {
    let dir = scratch("export_policy");
    let out = dir.join("m");
    fails_with(
        &[
            "solve",
            "pendulum",
            "--policy",
            "mlp:4",
            "--export-kkt",
            out.to_str().unwrap(),
        ],
        1,
        "--export-kkt covers the constant-gain program, not a policy class",
    );
    assert!(!out.exists(), "nothing written for a refused export");
}
