//! The examples run end to end with short horizons: the new robot solves, the pendulum's
//! simulation writes its reports and figures, and the propagated comparison reads reports back.

use robust_core::report::{SimulationReport, SolveReport};
use robust_examples::propagated_figures::{Comparison, RUNS};
use robust_examples::{define_robot, simulate_and_plot};
use std::path::PathBuf;

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    // A previous run's files must not make this one pass.
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn the_new_robot_parks_at_its_goal() {
    let solution = define_robot::solve(20).expect("the unicycle solves");
    assert!(solution.status.is_success(), "{:?}", solution.status);
    let last = solution.states.last().expect("x_N");
    for (x, g) in last.iter().zip([2.0, 1.0, 0.0, 0.0]) {
        assert!((x - g).abs() < 1e-6, "x_N = {last:?}");
    }
    // The controls respect the bounds written in the model! block.
    for u in &solution.controls {
        assert!(
            u[0].abs() <= 2.0 + 1e-8 && u[1].abs() <= 1.5 + 1e-8,
            "u = {u:?}"
        );
    }
    assert!(solution.gain.iter().all(|v| v.is_finite()));
    assert!(solution.d_max.iter().all(|d| d.is_finite() && *d > 0.0));
}

#[test]
fn simulate_and_plot_writes_reports_and_figures() {
    let dir = scratch("simulate_and_plot");
    let options = simulate_and_plot::Options {
        horizon: 60,
        samples: 40,
        ..simulate_and_plot::Options::default()
    };
    let outcome = simulate_and_plot::run(&dir, &options).expect("the example runs");
    assert_eq!(outcome.status, "optimal");
    let [closed, open, tvlqr] = outcome.final_error;
    assert!(closed < open && tvlqr < open, "{:?}", outcome.final_error);
    assert_eq!(outcome.files.len(), 8);
    for file in &outcome.files {
        let size = std::fs::metadata(file).map(|m| m.len()).unwrap_or(0);
        assert!(size > 1000, "{} has {size} bytes", file.display());
    }
    let solve = SolveReport::read_json(dir.join("solve.json")).expect("solve.json reads");
    assert_eq!(solve.horizon, 60);
    assert_eq!(solve.states.len(), 61);
    assert_eq!(solve.gain, vec![outcome.gain.to_vec()]);
    let sim = SimulationReport::read_json(dir.join("simulation.json")).expect("simulation.json");
    assert_eq!(sim.settings.samples, 40);
    assert_eq!(sim.tvlqr_gains.len(), 60);
    assert_eq!(sim.closed_loop.statistics.norm.mean.last(), Some(&closed));
}

#[test]
fn propagated_figures_pick_each_policy_from_its_report() {
    // One real report stands in for all six; each policy must come from the right field.
    let source = scratch("propagated_source");
    let options = simulate_and_plot::Options {
        horizon: 40,
        samples: 8,
        ..simulate_and_plot::Options::default()
    };
    simulate_and_plot::run(&source, &options).expect("the example runs");
    let report = SimulationReport::read_json(source.join("simulation.json")).expect("report");
    let dir = scratch("propagated_figures");
    std::fs::create_dir_all(&dir).expect("scratch folder");
    for run in RUNS {
        for suffix in ["", "-saturated"] {
            std::fs::copy(
                source.join("simulation.json"),
                dir.join(format!("{run}{suffix}.json")),
            )
            .expect("copy");
        }
    }
    let comparison = Comparison::read(&dir).expect("six reports");
    let theta = |p: &robust_core::report::PolicyReport| p.statistics.states[0].mean.clone();
    assert_eq!(comparison.labels.len(), 6);
    assert_eq!(comparison.free[0], theta(&report.open_loop));
    assert_eq!(comparison.free[1], theta(&report.closed_loop));
    assert_eq!(comparison.free[4], theta(&report.tvlqr));
    assert_eq!(comparison.saturated, comparison.free);
    let (free, _) = comparison.final_errors();
    assert_eq!(free[1], *theta(&report.closed_loop).last().expect("N"));
    let files = comparison.write_figures(&dir).expect("figures");
    assert_eq!(files.len(), 2);
    for file in &files {
        assert!(std::fs::metadata(file).map(|m| m.len()).unwrap_or(0) > 1000);
    }

    // A report of another horizon is refused.
    let mut other = report.clone();
    other.horizon += 1;
    other.write_json(dir.join("margin.json")).expect("write");
    assert!(Comparison::read(&dir).is_err());
}
