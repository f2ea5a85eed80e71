//! `robust solve|simulate --policy CLASS` end to end: the reports carry the class, its
//! parameters and its per-stage linearisations; the constant gain's reports stay without them;
//! a weight on the network's parameters makes its sampled solve converge; an unknown class and a
//! negative weight are refused with a one-line error.

use std::path::PathBuf;
use std::process::Command;

fn run_json(name: &str, command: &str, args: &[&str]) -> serde_json::Value {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    std::fs::create_dir_all(&dir).expect("scratch directory");
    let path = dir.join("report.json");
    let out = Command::new(env!("CARGO_BIN_EXE_robust"))
        .args([command, "pendulum", "-q", "--json"])
        .arg(&path)
        .args(args)
        .output()
        .expect("run robust");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    // The summary names a class other than the constant gain.
    if args.contains(&"--policy") && !args.contains(&"constant") {
        assert!(stdout.contains("policy       "), "{stdout}");
    }
    let text = std::fs::read_to_string(&path).expect("report written");
    serde_json::from_str(&text).expect("valid JSON")
}

#[test]
fn scheduled_policy_reports_its_parameters_and_gains() {
    let r = run_json(
        "policy-scheduled",
        "solve",
        &["--robust", "propagated", "--policy", "scheduled"],
    );
    let p = &r["policy"];
    assert_eq!(p["class"], "scheduled");
    assert_eq!(p["theta"].as_array().expect("theta").len(), 6);
    assert!(p.get("theta_stages").is_none());
    let gains = p["gains"].as_array().expect("gains");
    assert_eq!(gains.len(), 120);
    // `gain` is the first stage's linearisation.
    assert_eq!(r["gain"], gains[0]);
    // The class started at the constant gain's optimum.
    assert!(r["start_iterations"].as_u64().is_some_and(|i| i > 0), "{r}");
}

#[test]
fn simulation_report_names_the_class() {
    let r = run_json(
        "policy-simulate",
        "simulate",
        &[
            "--robust",
            "propagated",
            "--policy",
            "time-varying",
            "--samples",
            "8",
        ],
    );
    assert_eq!(r["policy"]["class"], "time-varying");
    assert!(r["start_iterations"].as_u64().is_some_and(|i| i > 0), "{r}");
    assert_eq!(
        r["policy"]["theta_stages"]
            .as_array()
            .expect("stages")
            .len(),
        120
    );
    assert!(r["closed_loop"]["statistics"]["norm"]["mean"].is_array());
}

#[test]
fn constant_policy_reports_have_no_policy_field() {
    let r = run_json("policy-constant", "solve", &["--policy", "constant"]);
    assert!(r.get("policy").is_none());
    assert!(r.get("start_iterations").is_none());
    let objective = r["objective"].as_f64().expect("objective");
    assert!((objective - 2468.1723158).abs() < 1e-6, "{objective}");
}

#[test]
fn unknown_class_is_refused() {
    let out = Command::new(env!("CARGO_BIN_EXE_robust"))
        .args(["solve", "pendulum", "-q", "--policy", "mlp:0"])
        .output()
        .expect("run robust");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("invalid policy class"), "{err}");
    let out = Command::new(env!("CARGO_BIN_EXE_robust"))
        .args([
            "solve",
            "pendulum",
            "-q",
            "--robust",
            "off",
            "--policy",
            "scheduled",
        ])
        .output()
        .expect("run robust");
    assert_eq!(out.status.code(), Some(1));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("policy"), "{err}");
}

#[test]
fn a_weight_on_the_networks_parameters_makes_its_sampled_solve_converge() {
    // The short pendulum of the library's test: with the sampled worst case the network stops
    // at the iteration limit without the weight and is optimal with it.
    let args = [
        "--horizon",
        "40",
        "--dt",
        "0.1",
        "--policy",
        "mlp:2",
        "--worst-case-samples",
        "2",
        "--max-iter",
        "300",
        "--policy-weight",
        "0.1",
    ];
    let r = run_json("policy-weight", "solve", &args);
    assert_eq!(r["status"], "optimal", "{r}");
    assert_eq!(r["policy"]["class"], "mlp:2");
    assert!(r["iterations"].as_u64().is_some_and(|i| i <= 300), "{r}");
}

#[test]
fn a_negative_weight_on_the_parameters_is_refused_in_one_line() {
    let out = Command::new(env!("CARGO_BIN_EXE_robust"))
        .args([
            "solve",
            "pendulum",
            "-q",
            "--policy",
            "mlp:2",
            "--policy-weight",
            "-1",
        ])
        .output()
        .expect("run robust");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.starts_with("error: "), "{err}");
    assert!(err.contains("weight"), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
}
