//! `robust bench` end to end: one child process per run, the table and the JSON rows, and a bad
//! horizon list rejected with a usage message.

use std::path::PathBuf;
use std::process::Command;

/// A fresh directory under the target directory for one test's files.
fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create scratch dir");
    dir
}

#[test]
fn bench_runs_each_case_in_a_child_and_writes_the_rows() {
    let json = scratch("bench_rows").join("bench.json");
    let out = Command::new(env!("CARGO_BIN_EXE_robust"))
        .args(["bench", "--horizons", "30,60", "--robust", "both", "--json"])
        .arg(&json)
        .output()
        .expect("the robust binary runs");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}");
    let rows: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("report written"))
            .expect("JSON rows");
    let cases: Vec<(u64, bool)> = rows
        .iter()
        .map(|r| {
            (
                r["horizon"].as_u64().expect("horizon"),
                r["robust"].as_bool().expect("robust"),
            )
        })
        .collect();
    assert_eq!(cases, [(30, false), (30, true), (60, false), (60, true)]);
    for r in &rows {
        assert!(r["iterations"].as_u64().is_some_and(|i| i > 0));
        assert!(r["linear_solves"].as_u64().is_some_and(|s| s > 0));
        assert_eq!(r["hessian"], "exact");
        // The default `auto` takes the transcription's stage factorisation at these horizons.
        assert_eq!(r["linear_solver"], "structured");
        assert!(r["peak_memory_bytes"].as_u64().is_some_and(|b| b > 0));
    }
    // The header and one line per run.
    assert_eq!(text.lines().filter(|l| l.contains("exact")).count(), 4);
}

#[test]
fn bench_rejects_a_bad_horizon_list() {
    for list in ["30,abc", "0", "", "30,"] {
        let out = Command::new(env!("CARGO_BIN_EXE_robust"))
            .args(["bench", "--horizons", list])
            .output()
            .expect("the robust binary runs");
        assert_eq!(out.status.code(), Some(1), "--horizons {list:?}");
        assert!(String::from_utf8_lossy(&out.stderr).contains("--horizons"));
    }
}

#[test]
fn bench_rows_carry_the_settings_and_consistent_times() {
    let json = scratch("bench_settings").join("bench.json");
    let out = Command::new(env!("CARGO_BIN_EXE_robust"))
        .args([
            "bench",
            "--horizons",
            " 30",
            "--robust",
            "on",
            "--hessian",
            "gauss-newton",
            "--smoothing",
            "0.01",
            "--linear-solver",
            "banded",
            "--start",
            "reach",
            "--option",
            "mu_init=0.01",
            "--json",
        ])
        .arg(&json)
        .output()
        .expect("the robust binary runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("report written"))
            .expect("JSON rows");
    let [row] = rows.as_slice() else {
        panic!("one row expected: {rows:?}");
    };
    assert_eq!(row["horizon"], 30);
    assert_eq!(row["hessian"], "gauss_newton");
    assert_eq!(row["smoothing"], 0.01);
    assert_eq!(row["linear_solver"], "banded");
    assert_eq!(row["start"], "reach");
    assert_eq!(row["options"], serde_json::json!(["mu_init=0.01"]));
    assert!(row["iterations"].as_u64().is_some_and(|i| i > 0));
    assert!(
        row["objective"]
            .as_f64()
            .is_some_and(|f| f.is_finite() && f > 0.0)
    );
    let seconds = |key: &str| row[key].as_f64().expect(key);
    assert!(
        seconds("function_seconds") + seconds("linear_algebra_seconds")
            <= seconds("solver_seconds") * 1.01
    );
    assert!(seconds("total_seconds") >= seconds("solver_seconds") * 0.99);
}

#[test]
fn bench_repeats_each_case_and_keeps_the_fastest() {
    let json = scratch("bench_repeat").join("bench.json");
    let out = Command::new(env!("CARGO_BIN_EXE_robust"))
        .args([
            "bench",
            "--horizons",
            "30",
            "--robust",
            "on",
            "--repeat",
            "3",
        ])
        .arg("--json")
        .arg(&json)
        .output()
        .expect("the robust binary runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rows: Vec<serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("report written"))
            .expect("JSON rows");
    assert_eq!(rows.len(), 1);
    let totals: Vec<f64> = rows[0]["repeat_totals"]
        .as_array()
        .expect("repeat totals")
        .iter()
        .map(|t| t.as_f64().expect("a number"))
        .collect();
    assert_eq!(totals.len(), 3);
    let fastest = totals.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(rows[0]["total_seconds"].as_f64(), Some(fastest));
}
