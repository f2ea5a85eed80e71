//! `robust solve --model-file`: a robot from a TOML file of expressions.
//!
//! In: `examples/models/pendulum.toml` and broken model files written to a scratch directory.
//! Out: the file's pendulum reaches the registered pendulum's optimum with the same iteration
//! lines; scenario expressions constrain the solve; each bad file exits 1 with one line naming
//! what is wrong.

use std::path::PathBuf;
use std::process::{Command, Output};

fn robust(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_robust"))
        .args(args)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .expect("the robust binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn scratch(name: &str, text: &str) -> String {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("model_file");
    std::fs::create_dir_all(&dir).expect("scratch dir");
    let path = dir.join(name);
    std::fs::write(&path, text).expect("write");
    path.to_string_lossy().into_owned()
}

/// The iteration lines of a solve's log (the table rows that start with an iteration number).
fn iteration_lines(log: &str) -> Vec<&str> {
    log.lines()
        .filter(|l| {
            l.trim_start()
                .split(' ')
                .next()
                .is_some_and(|w| w.parse::<usize>().is_ok())
        })
        .collect()
}

const FILE: &str = "examples/models/pendulum.toml";

#[test]
fn the_file_pendulum_reaches_the_registered_optimum_line_for_line() {
    let file = robust(&["solve", "--model-file", FILE]);
    let named = robust(&["solve", "pendulum"]);
    assert!(
        file.status.success(),
        "{}",
        String::from_utf8_lossy(&file.stderr)
    );
    let (a, b) = (stdout(&file), stdout(&named));
    assert!(a.contains("objective    2.4681723158e3"), "{a}");
    assert!(a.contains("gain W       [2.471370, -7.282142]"), "{a}");
    let (la, lb) = (iteration_lines(&a), iteration_lines(&b));
    assert_eq!(la.len(), 25, "{a}");
    assert_eq!(la, lb);
}

#[test]
fn scenario_expressions_constrain_the_solve() {
    let scenario = scratch(
        "limited.toml",
        "horizon = 120\ndt = 0.03333333333333333\nx0 = [0.0, 0.0]\ngoal = [3.141592653589793, 0.0]\n\
         terminal_constraint = true\ncost = { Q = [1.0, 0.1], R = [0.1] }\n\
         robust = { form = \"objective\", alpha = 10.0, S = [1.0, 5.5] }\n\
         path = [\"omega + 3.5\"]\nstage_cost = \"0.01 * torque^2\"\n",
    );
    let json = scratch("limited.json", "");
    let o = robust(&[
        "solve",
        "--model-file",
        FILE,
        "--scenario",
        &scenario,
        "-q",
        "--json",
        &json,
    ]);
    assert!(
        o.status.success(),
        "{}{}",
        stdout(&o),
        String::from_utf8_lossy(&o.stderr)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("report")).expect("json");
    let omega_min = report["states"]
        .as_array()
        .expect("states")
        .iter()
        .map(|row| row[1].as_f64().expect("number"))
        .fold(f64::INFINITY, f64::min);
    assert!(omega_min >= -3.5 - 1e-6, "{omega_min}");
    assert!(omega_min < -3.49, "the bound is active: {omega_min}");
    // The same expressions on a registered model.
    let o = robust(&["solve", "pendulum", "--scenario", &scenario, "-q"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

/// Exit code 1 and one line on stderr containing `needle`.
fn fails_with(args: &[&str], needle: &str) {
    let o = robust(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(
        err.starts_with("error: ") && err.contains(needle),
        "expected `{needle}` in {err}"
    );
}

#[test]
fn bad_model_files_give_one_line_errors() {
    let head = "states = [\"theta\", \"omega\"]\ncontrols = [\"torque\"]\n";
    let case = |name: &str, body: &str, needle: &str| {
        let path = scratch(name, &format!("{head}{body}"));
        fails_with(&["solve", "--model-file", &path], needle);
    };
    case(
        "parse.toml",
        "dynamics = [\"omega\", \"sin(theta\"]\n",
        "dynamics[1] `sin(theta`: column 10: unexpected end of expression",
    );
    case(
        "name.toml",
        "dynamics = [\"omega\", \"-g * sin(theta)\"]\n",
        "column 2: unknown name `g` (known: theta, omega, torque, pi)",
    );
    case(
        "count.toml",
        "dynamics = [\"omega\"]\n",
        "expected one expression per state (2), got 1",
    );
    case(
        "bounds.toml",
        "dynamics = [\"omega\", \"torque\"]\n[scenario]\n",
        "line 4, column 1: at `scenario`: missing field `horizon`",
    );
    case(
        "key.toml",
        "dynamics = [\"omega\", \"torque\"]\nparams = { m = \"heavy\" }\n",
        "line 4, column 16: at `params.m`: invalid type: string \"heavy\", expected f64",
    );
    case(
        "unknown.toml",
        "dynamics = [\"omega\", \"torque\"]\nstate = 1\n",
        "unknown field `state`",
    );
    case(
        "no_scenario.toml",
        "dynamics = [\"omega\", \"torque\"]\n",
        "has no default scenario; give one with --scenario",
    );
    let crossed = scratch(
        "crossed.toml",
        "states = [\"x\"]\ncontrols = { u = [1.0, -1.0] }\ndynamics = [\"u\"]\n",
    );
    fails_with(
        &["solve", "--model-file", &crossed],
        "bounds of `u` are the wrong way round",
    );
    let wide = scratch(
        "wide.toml",
        "states = [\"a\", \"b\", \"c\", \"d\", \"e\", \"f\", \"g\", \"h\", \"i\"]\n\
         dynamics = [\"a\", \"b\", \"c\", \"d\", \"e\", \"f\", \"g\", \"h\", \"i\"]\n",
    );
    fails_with(
        &["solve", "--model-file", &wide],
        "9 states and 0 controls is not supported",
    );
    fails_with(
        &["solve", "--model-file", "no/such/file.toml"],
        "cannot read no/such/file.toml",
    );
}
