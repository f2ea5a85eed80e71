//! `robust learn` and `robust simulate --plant` end to end: the table, the JSON report, the
//! figures, and bad plant options.

use std::path::PathBuf;
use std::process::{Command, Output};

fn robust(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_robust"))
        .args(args)
        .output()
        .expect("the robust binary runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

#[test]
fn learn_writes_one_record_per_episode_and_the_figures() {
    let dir = scratch("learn_double_integrator");
    let json = dir.join("learn.json");
    let o = robust(&[
        "learn",
        "double-integrator",
        "--plant",
        "m=1.3",
        "--plant",
        "lag=0.05",
        "--episodes",
        "1",
        "--rollouts",
        "4",
        "--samples",
        "10",
        "--inducing",
        "40",
        "--json",
        json.to_str().unwrap(),
        "--out",
        dir.to_str().unwrap(),
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("actuator lag 0.05 s"), "{out}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let episodes = report["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 2);
    // 4 rollouts of 40 steps, none diverged on this stable plant.
    assert_eq!(episodes[1]["data_points"], 160);
    for key in [
        "episode",
        "status",
        "deployed",
        "iterations",
        "objective",
        "gain",
        "closed_loop_final_error",
        "open_loop_final_error",
        "tvlqr_final_error",
        "closed_loop_final_state_errors",
        "open_loop_final_state_errors",
        "tvlqr_final_state_errors",
        "data_points",
        "kernels",
        "fit_seconds",
    ] {
        assert!(episodes[1].get(key).is_some(), "missing {key}");
    }
    // One mean final error per state; their sum bounds the mean of the norm (triangle
    // inequality).
    let per_state = episodes[1]["closed_loop_final_state_errors"]
        .as_array()
        .unwrap();
    assert_eq!(per_state.len(), 2);
    let sum: f64 = per_state.iter().map(|v| v.as_f64().unwrap()).sum();
    let norm = episodes[1]["closed_loop_final_error"].as_f64().unwrap();
    assert!(norm <= sum + 1e-12, "{norm} > {sum}");
    assert!(out.contains("final |dx_i|: closed ["), "{out}");
    // Without --quiet every solve's log comes before its row.
    assert_eq!(out.matches("EXIT:").count(), 2, "{out}");
    // One fitted kernel per state, one length scale per input (x, u).
    let kernels = episodes[1]["kernels"].as_array().unwrap();
    assert_eq!(kernels.len(), 2);
    assert_eq!(kernels[0]["length_scales"].as_array().unwrap().len(), 3);
    assert_eq!(episodes[0]["kernels"].as_array().unwrap().len(), 0);
    // Episode 0 is always deployed; a re-solve when it converged.
    assert_eq!(episodes[0]["deployed"], true);
    let converged = ["optimal", "solved_to_acceptable_level"]
        .contains(&episodes[1]["status"].as_str().unwrap());
    assert_eq!(episodes[1]["deployed"], converged);
    assert!(out.contains("deployed"), "{out}");
    for figure in ["learn_errors.svg", "learn_ellipsoids.png"] {
        assert!(dir.join(figure).is_file(), "no {figure}");
    }
}

#[test]
fn bad_plant_options_are_one_line_errors() {
    let o = robust(&["learn", "pendulum", "--plant", "spin=2"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("`spin` is neither a parameter of pendulum"),
        "{err}"
    );
    let o = robust(&["learn", "pendulum", "--plant", "lag"]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("not NAME=VALUE"));
    // The robust term's gradients need the mean's curvature: refused before any solve.
    let o = robust(&["learn", "pendulum", "--mean-derivatives", "first-order"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("use the third-order (the default), second-order or exact mean"),
        "{err}"
    );
    assert!(!String::from_utf8_lossy(&o.stdout).contains("EXIT:"));
    // A floor on the length scales above the fit's start is refused before any solve.
    let o = robust(&["learn", "pendulum", "--min-length-scale", "2"]);
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("min_length_scale must be in (0, 1]"), "{err}");
    assert!(!String::from_utf8_lossy(&o.stdout).contains("EXIT:"));
    // simulate refuses it before the solve: no iteration log, no summary.
    let o = robust(&["simulate", "pendulum", "--plant", "spin=2"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("`spin` is neither"));
    assert!(
        String::from_utf8_lossy(&o.stdout).is_empty(),
        "solved first"
    );
}

#[test]
fn simulate_runs_on_a_plant() {
    let o = robust(&[
        "simulate",
        "double-integrator",
        "--quiet",
        "--samples",
        "5",
        "--plant",
        "delay=2",
    ]);
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(out.contains("actuator delay 2 steps"), "{out}");
}
