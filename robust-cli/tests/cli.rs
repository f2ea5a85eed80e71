//! The `robust` command end to end: exit codes, messages, the JSON report, figures.

use std::path::PathBuf;
use std::process::{Command, Output};

fn robust(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_robust"))
        .args(args)
        .output()
        .expect("the robust binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A fresh directory under the target directory for one test's outputs.
fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

#[test]
fn models_lists_every_registered_robot() {
    let o = robust(&["models"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    for name in [
        "pendulum",
        "ball-and-beam",
        "cart-pole",
        "acrobot",
        "planar-quadrotor",
        "double-integrator",
    ] {
        assert!(text.contains(name), "missing {name} in:\n{text}");
    }
    assert!(text.contains("theta [rad]"), "{text}");
}

#[test]
fn solve_pendulum_writes_report_and_figures() {
    let dir = scratch("solve_pendulum");
    let json = dir.join("pendulum.json");
    let figures = dir.join("figures");
    let o = robust(&[
        "solve",
        "pendulum",
        "--hessian",
        "exact",
        "--json",
        json.to_str().unwrap(),
        "--out",
        figures.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let log = stdout(&o);
    assert!(log.contains("iter    objective    inf_pr"), "{log}");
    assert!(log.contains("EXIT: Optimal Solution Found."), "{log}");

    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    for field in [
        "model",
        "parameters",
        "horizon",
        "dt",
        "alpha",
        "robust",
        "status",
        "iterations",
        "objective",
        "gain",
        "states",
        "controls",
        "d_max",
        "solve_seconds",
    ] {
        assert!(report.get(field).is_some(), "report lacks `{field}`");
    }
    assert_eq!(report["model"], "pendulum");
    assert_eq!(report["status"], "optimal");
    assert_eq!(report["horizon"], 120);
    assert_eq!(report["robust"]["form"], "objective");
    assert_eq!(report["states"].as_array().unwrap().len(), 121);
    assert_eq!(report["controls"].as_array().unwrap().len(), 120);
    assert_eq!(report["d_max"].as_array().unwrap().len(), 120);
    let objective = report["objective"].as_f64().unwrap();
    assert!(
        (objective - 2468.1723).abs() <= 1e-6 * 2468.1723 + 1e-4,
        "{objective}"
    );
    let w = &report["gain"][0];
    assert!((w[0].as_f64().unwrap() - 2.4714).abs() <= 1e-4, "{w}");
    assert!((w[1].as_f64().unwrap() + 7.2821).abs() <= 1e-4, "{w}");

    for name in ["state_space", "controls", "errors"] {
        for ext in ["svg", "png"] {
            let path = figures.join(format!("{name}.{ext}"));
            let size = std::fs::metadata(&path).map(|m| m.len()).unwrap_or(0);
            assert!(size > 1000, "{} missing or empty", path.display());
        }
    }
}

#[test]
fn simulate_prints_the_three_policies_and_writes_statistics() {
    let dir = scratch("simulate_pendulum");
    let json = dir.join("sim.json");
    let o = robust(&[
        "simulate",
        "pendulum",
        "--quiet",
        "--samples",
        "8",
        "--seed",
        "3",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let text = stdout(&o);
    for policy in ["closed loop W", "open loop", "TVLQR", "TVLQR tuned"] {
        assert!(text.contains(policy), "{text}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["status"], "optimal");
    assert_eq!(report["iterations"], 24);
    // The tuned TVLQR: a point of the default grid, chosen on draws other than these.
    let tuned = &report["tvlqr_tuned"];
    let q = tuned["q_scale"].as_f64().unwrap();
    let r = tuned["r_scale"].as_f64().unwrap();
    assert!(
        [1.0, 10.0, 100.0, 1000.0].contains(&q) && [0.01, 0.1, 1.0].contains(&r),
        "{tuned}"
    );
    assert_ne!(tuned["tuning_seed"], 3);
    assert_eq!(
        tuned["statistics"]["norm"]["mean"]
            .as_array()
            .unwrap()
            .len(),
        121
    );
    assert_eq!(report["settings"]["samples"], 8);
    assert_eq!(report["settings"]["seed"], 3);
    let steps = report["closed_loop"]["statistics"]["norm"]["mean"]
        .as_array()
        .unwrap()
        .len();
    assert_eq!(steps, 121);
    // The same seed gives the same statistics.
    let again = dir.join("again.json");
    let o2 = robust(&[
        "simulate",
        "pendulum",
        "--quiet",
        "--samples",
        "8",
        "--seed",
        "3",
        "--json",
        again.to_str().unwrap(),
    ]);
    assert!(o2.status.success());
    let a: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&again).unwrap()).unwrap();
    assert_eq!(a["open_loop"], report["open_loop"]);
    assert_eq!(a["closed_loop"], report["closed_loop"]);
}

/// `simulate` names the noise it draws: a fifth of the deviation ellipsoid for the default
/// ball-and-beam (whose closed loop then moves off the nominal), and a scenario without noise
/// is said to have none.
#[test]
fn simulate_names_the_noise_it_draws() {
    let o = robust(&["simulate", "ball-and-beam", "--quiet", "--samples", "4"]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let text = stdout(&o);
    assert!(
        text.contains("noise        uniform, half-widths [0.0020, 0.0100, 0.0040, 0.0400]"),
        "{text}"
    );
    let row = text
        .lines()
        .find(|l| l.starts_with("closed loop W"))
        .unwrap_or_else(|| panic!("no closed-loop row: {text}"));
    let final_mean: f64 = row.split_whitespace().nth(3).unwrap().parse().unwrap();
    assert!(final_mean > 0.0, "{row}");

    let dir = scratch("simulate_without_noise");
    let file = dir.join("quiet.toml");
    std::fs::write(
        &file,
        "horizon = 20\ndt = 0.05\nx0 = [0.0, 0.0]\ngoal = [1.0, 0.0]\nterminal_constraint = true\n",
    )
    .unwrap();
    let o = robust(&[
        "simulate",
        "double-integrator",
        "--quiet",
        "--samples",
        "2",
        "--scenario",
        file.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    assert!(
        stdout(&o).contains("noise        none: the scenario has no noise model"),
        "{}",
        stdout(&o)
    );
}

/// A failing invocation: exit code `code`, one line on stderr containing `needle`.
fn fails_with(args: &[&str], code: i32, needle: &str) {
    let o = robust(args);
    assert_eq!(o.status.code(), Some(code), "{args:?}: {}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains(needle),
        "{args:?}: expected `{needle}` in: {err}"
    );
    if code == 1 {
        assert_eq!(
            err.trim_end().lines().count(),
            1,
            "{args:?}: not one line: {err}"
        );
    }
}

#[test]
fn unknown_model_is_one_line_listing_the_known_ones() {
    fails_with(&["solve", "segway"], 1, "unknown model `segway`");
    fails_with(&["solve", "segway"], 1, "pendulum");
}

#[test]
fn bad_flags_are_rejected_with_a_message() {
    fails_with(
        &["solve", "pendulum", "--robust", "sometimes"],
        2,
        "invalid value",
    );
    fails_with(
        &["solve", "pendulum", "--horizon", "ten"],
        2,
        "invalid value",
    );
    fails_with(&["solve"], 2, "MODEL");
    fails_with(&["frobnicate"], 2, "unrecognized subcommand");
}

#[test]
fn bad_values_are_rejected_with_a_message() {
    fails_with(&["solve", "pendulum", "--horizon", "0"], 1, "horizon");
    fails_with(&["solve", "pendulum", "--dt", "-0.1"], 1, "dt");
    fails_with(&["solve", "pendulum", "--alpha", "-1"], 1, "alpha");
    fails_with(
        &["solve", "pendulum", "--param", "mass=2"],
        1,
        "no parameter `mass`",
    );
    fails_with(&["solve", "pendulum", "--param", "m"], 1, "NAME=VALUE");
    fails_with(&["solve", "pendulum", "--param", "m=NaN"], 1, "finite");
    fails_with(&["solve", "pendulum", "--tol", "-1"], 1, "tol");
}

#[test]
fn scenario_files_are_read_and_checked() {
    let dir = scratch("scenario_files");
    let good = dir.join("good.toml");
    // The paper's pendulum written out as a file reaches the built-in scenario's optimum.
    std::fs::write(
        &good,
        r#"
horizon = 120
dt = 0.03333333333333333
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

[robust]
form = "objective"
alpha = 10.0
S = [1.0, 5.5]
P = [1.0, 1.0]
"#,
    )
    .unwrap();
    let json = dir.join("good.json");
    let o = robust(&[
        "solve",
        "pendulum",
        "--quiet",
        "--scenario",
        good.to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}\n{}", stdout(&o), stderr(&o));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["status"], "optimal");
    let objective = report["objective"].as_f64().unwrap();
    assert!(
        (objective - 2468.1723).abs() <= 1e-6 * 2468.1723 + 1e-4,
        "{objective}"
    );

    let unknown_field = dir.join("unknown.toml");
    std::fs::write(
        &unknown_field,
        "horizon = 20\ndt = 0.05\nx0 = [0.0, 0.0]\ngoal = [1.0, 0.0]\nhorizn = 3\n",
    )
    .unwrap();
    fails_with(
        &[
            "solve",
            "double-integrator",
            "--scenario",
            unknown_field.to_str().unwrap(),
        ],
        1,
        "horizn",
    );
    let incomplete = dir.join("incomplete.toml");
    std::fs::write(&incomplete, "horizon = 20\n").unwrap();
    fails_with(
        &[
            "solve",
            "double-integrator",
            "--scenario",
            incomplete.to_str().unwrap(),
        ],
        1,
        "missing field",
    );
    let wrong_size = dir.join("wrong_size.toml");
    std::fs::write(
        &wrong_size,
        "horizon = 20\ndt = 0.05\nx0 = [0.0, 0.0, 0.0]\ngoal = [1.0, 0.0]\n",
    )
    .unwrap();
    fails_with(
        &[
            "solve",
            "double-integrator",
            "--scenario",
            wrong_size.to_str().unwrap(),
        ],
        1,
        "x0",
    );
    fails_with(
        &[
            "solve",
            "double-integrator",
            "--scenario",
            "/nonexistent/s.toml",
        ],
        1,
        "cannot read",
    );
}

#[test]
fn unwritable_outputs_fail_cleanly() {
    fails_with(
        &[
            "solve",
            "double-integrator",
            "--quiet",
            "--json",
            "/nonexistent/dir/r.json",
        ],
        1,
        "/nonexistent/dir/r.json",
    );
}

#[test]
fn a_solve_that_stops_early_exits_3_and_still_writes_the_report() {
    let dir = scratch("max_iter");
    let json = dir.join("r.json");
    let o = robust(&[
        "solve",
        "pendulum",
        "--quiet",
        "--max-iter",
        "3",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("maximum_iterations_exceeded"),
        "{}",
        stderr(&o)
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["status"], "maximum_iterations_exceeded");
}

/// `--option` reaches the solver: `max_iter=3` stops the solve as `--max-iter 3` does, and an
/// option given after a flag wins over it.
#[test]
fn solver_options_reach_the_solver() {
    let o = robust(&[
        "solve",
        "pendulum",
        "--quiet",
        "--max-iter",
        "100",
        "--option",
        "max_iter=3",
    ]);
    assert_eq!(o.status.code(), Some(3), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("maximum_iterations_exceeded"),
        "{}",
        stderr(&o)
    );
}

/// The size line of a MatrixMarket file: `(rows, cols, entries)` and whether it is symmetric.
fn matrix_market_size(path: &std::path::Path) -> ((usize, usize, usize), bool) {
    let text = std::fs::read_to_string(path).expect("a matrix file");
    let header = text.lines().next().unwrap_or_default().to_string();
    assert!(
        header.starts_with("%%MatrixMarket matrix coordinate real"),
        "{header}"
    );
    let size: Vec<usize> = text
        .lines()
        .find(|l| !l.starts_with('%'))
        .expect("a size line")
        .split_whitespace()
        .map(|s| s.parse().expect("a size"))
        .collect();
    let entries = text.lines().filter(|l| !l.starts_with('%')).count() - 1;
    assert_eq!(size[2], entries, "{}", path.display());
    ((size[0], size[1], size[2]), header.ends_with("symmetric"))
}

#[test]
fn solve_exports_the_programs_matrices_in_matrix_market_form() {
    let dir = scratch("export_kkt");
    let out = dir.join("matrices");
    let o = robust(&[
        "solve",
        "pendulum",
        "-q",
        "--export-kkt",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    for name in ["jacobian.mtx", "hessian.mtx", "kkt.mtx"] {
        assert!(
            text.contains(&format!("matrix       {}", out.join(name).display())),
            "{text}"
        );
    }
    let ((m, n, jac_entries), jac_symmetric) = matrix_market_size(&out.join("jacobian.mtx"));
    let ((hn, hn2, _), hess_symmetric) = matrix_market_size(&out.join("hessian.mtx"));
    let ((kn, kn2, kkt_entries), kkt_symmetric) = matrix_market_size(&out.join("kkt.mtx"));
    assert!(!jac_symmetric && hess_symmetric && kkt_symmetric);
    // The pendulum's 120 stages: (x_k, u_k), x_N and the 1 x 2 gain W.
    assert_eq!(n, 120 * 3 + 2 + 2);
    assert_eq!((hn, hn2), (n, n));
    assert_eq!((kn, kn2), (n + m, n + m));
    // The KKT matrix's lower triangle holds J once, below the Hessian block.
    assert!(kkt_entries > jac_entries, "{kkt_entries} <= {jac_entries}");
}
