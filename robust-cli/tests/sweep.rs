//! `robust sweep GRID.toml`: a grid of solves in parallel, a table and a JSON report.
//!
//! In: `examples/sweeps/pendulum.toml` (six points of a 30-stage pendulum with an 8-sample Monte
//! Carlo each) and broken or small grid files written to a scratch directory. Out: one row and
//! one JSON result per point in grid order, the same results on one thread as on two, a point
//! that does not converge as a row with its status, and a bad grid file as one line naming the
//! line, the column and the key.

use serde_json::Value;
use std::path::PathBuf;
use std::process::{Command, Output};

const GRID: &str = "examples/sweeps/pendulum.toml";

fn robust(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_robust"))
        .args(args)
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
        .output()
        .expect("the robust binary runs")
}

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("sweep");
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir.join(name)
}

fn write(name: &str, text: &str) -> String {
    let path = scratch(name);
    std::fs::write(&path, text).expect("write");
    path.to_string_lossy().into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Runs the sweep with `--json` and returns the report.
fn sweep_json(grid: &str, name: &str, extra: &[&str]) -> (Output, Value) {
    let json = scratch(name);
    let json_arg = json.to_string_lossy().into_owned();
    let mut args = vec!["sweep", grid, "--json", &json_arg];
    args.extend_from_slice(extra);
    let out = robust(&args);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = std::fs::read_to_string(&json).expect("the report is written");
    (
        out,
        serde_json::from_str(&text).expect("the report is JSON"),
    )
}

/// The results without their timings.
fn untimed(report: &Value) -> Vec<Value> {
    report["results"]
        .as_array()
        .expect("results")
        .iter()
        .map(|r| {
            let mut r = r.clone();
            r.as_object_mut().expect("a result").remove("solve_seconds");
            r
        })
        .collect()
}

#[test]
fn the_example_grid_gives_a_row_and_a_result_per_point_on_any_number_of_threads() {
    let (out, one) = sweep_json(GRID, "one.json", &["--threads", "1"]);
    let (_, two) = sweep_json(GRID, "two.json", &["--threads", "2"]);
    let table = stdout(&out);
    let lines: Vec<&str> = table.lines().collect();
    let header = lines[0];
    for column in [
        "point",
        "robust.alpha",
        "x0",
        "status",
        "iter",
        "objective",
        "gain",
        "time (s)",
        "final |dx|",
        "diverged",
    ] {
        assert!(header.contains(column), "{column} missing: {table}");
    }
    // Six points, the last axis fastest.
    assert!(
        lines[1].starts_with("0 ") && lines[1].contains("0.0") && lines[1].contains("[0.5,0.0]")
    );
    assert!(
        lines[2].starts_with("1 ") && lines[2].contains("[-1.0,0.5]"),
        "{table}"
    );
    assert!(
        lines[6].starts_with("5 ") && lines[6].contains("10.0"),
        "{table}"
    );
    assert!(table.contains("converged    6 of 6 points"), "{table}");

    assert_eq!(one["model"], "pendulum");
    assert_eq!(one["keys"], serde_json::json!(["robust.alpha", "x0"]));
    assert_eq!(one["simulate"]["samples"], 8);
    assert_eq!(one["converged"], 6);
    let results = one["results"].as_array().expect("results");
    assert_eq!(results.len(), 6);
    let alphas = [0.0, 0.0, 1.0, 1.0, 10.0, 10.0];
    for (i, r) in results.iter().enumerate() {
        assert_eq!(r["index"], i);
        assert_eq!(r["point"]["robust.alpha"], alphas[i]);
        assert_eq!(r["status"], "optimal");
        assert_eq!(r["converged"], true);
        assert!(r["iterations"].as_u64().is_some_and(|n| n > 0));
        assert!(r["objective"].as_f64().is_some_and(f64::is_finite));
        assert_eq!(r["gain"].as_array().map(Vec::len), Some(1));
        assert_eq!(r["gain"][0].as_array().map(Vec::len), Some(2));
        assert!(r["solve_seconds"].as_f64().is_some_and(|t| t > 0.0));
        let mc = &r["monte_carlo"];
        assert_eq!(mc["samples"], 8);
        assert_eq!(mc["seed"], 0);
        for policy in ["closed_loop", "open_loop", "tvlqr"] {
            assert!(
                mc[policy]["final_mean"]
                    .as_f64()
                    .is_some_and(f64::is_finite)
            );
        }
        assert!(r["error"].is_null());
    }
    // Without a robust term the gain stays zero; with one it does not.
    assert_eq!(results[0]["gain"][0], serde_json::json!([0.0, 0.0]));
    assert_ne!(results[4]["gain"][0], serde_json::json!([0.0, 0.0]));
    // The robust term halves the worst one-step stretch of the deviation ellipsoid.
    let d = |i: usize| results[i]["max_d_max"].as_f64().expect("d_max");
    assert!(
        d(2) < 0.6 * d(0) && d(4) < 0.6 * d(0),
        "{} {} {}",
        d(0),
        d(2),
        d(4)
    );

    assert_eq!(untimed(&one), untimed(&two));
}

#[test]
fn a_point_that_does_not_converge_is_a_row_with_its_status() {
    let grid = write(
        "short.toml",
        "model = \"pendulum\"\n[settings]\nmax_iter = 3\n[[axis]]\nkey = \"robust.alpha\"\nvalues = [1.0, 10.0]\n",
    );
    let (out, report) = sweep_json(&grid, "short.json", &["--threads", "2"]);
    let table = stdout(&out);
    assert!(table.contains("maximum_iterations_exceeded"), "{table}");
    assert!(table.contains("converged    0 of 2 points"), "{table}");
    assert_eq!(report["converged"], 0);
    for r in report["results"].as_array().expect("results") {
        assert_eq!(r["status"], "maximum_iterations_exceeded");
        assert_eq!(r["converged"], false);
        assert_eq!(r["iterations"], 3);
    }
}

#[test]
fn bad_grid_files_are_one_line_naming_the_place() {
    let one_line = |o: &Output| {
        let e = stderr(o);
        assert_eq!(o.status.code(), Some(1), "{e}");
        assert_eq!(e.trim_end().lines().count(), 1, "{e}");
        e
    };
    let grid = write(
        "bad_key.toml",
        "model = \"pendulum\"\n\n[[axis]]\nkey = \"robust.alfa\"\nvalues = [1.0]\n",
    );
    let e = one_line(&robust(&["sweep", &grid]));
    assert!(
        e.contains("line 4, column 7: at `axis[0].key`: unknown sweep key `robust.alfa`"),
        "{e}"
    );
    assert!(
        e.contains("`robust.alpha`") && e.contains("params.NAME"),
        "{e}"
    );

    let grid = write(
        "bad_field.toml",
        "model = \"pendulum\"\n[simulate]\nsample = 3\n",
    );
    let e = one_line(&robust(&["sweep", &grid]));
    assert!(
        e.contains("line 3, column 1: at `simulate.sample`: unknown field"),
        "{e}"
    );

    let grid = write(
        "bad_value.toml",
        "model = \"pendulum\"\n[[axis]]\nkey = \"x0\"\nvalues = [[0.0, 0.0], [1.0]]\n",
    );
    let e = one_line(&robust(&["sweep", &grid]));
    assert!(
        e.contains("point 1 (x0 = [1.0])") && e.contains("x0"),
        "{e}"
    );

    let grid = write(
        "bad_type.toml",
        "model = \"pendulum\"\n[[axis]]\nkey = \"robust.alpha\"\nvalues = [\"ten\"]\n",
    );
    let e = one_line(&robust(&["sweep", &grid]));
    assert!(
        e.contains("point 0 (robust.alpha = \"ten\"): at `robust.alpha`: invalid type: string"),
        "{e}"
    );

    let grid = write(
        "seed.toml",
        "model = \"pendulum\"\n[[axis]]\nkey = \"seed\"\nvalues = [1, 2]\n",
    );
    let e = one_line(&robust(&["sweep", &grid]));
    assert!(e.contains("the sweep needs a simulation"), "{e}");

    let grid = write("no_model.toml", "[[axis]]\nkey = \"dt\"\nvalues = [0.1]\n");
    let e = one_line(&robust(&["sweep", &grid]));
    assert!(e.contains("name the model"), "{e}");
}
