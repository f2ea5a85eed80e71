//! `robust sweep GRID.toml`: one model solved at every point of a grid, in parallel.
//!
//! In: a grid file naming the model (`model = "pendulum"` or `model_file = "robot.toml"`), the
//! base scenario (`scenario_file = "..."`, an inline `[scenario]` table, or the model's
//! default), solver options (`[settings]`, by IPOPT name), an optional `[simulate]` and the
//! axes (`[[axis]]` with `key` and `values`). Paths are relative to the grid file. Out: a table
//! with one row per point on stdout, progress on stderr, the JSON report where asked.

use crate::args::SweepArgs;
use crate::commands::visit_model;
use crate::error::CliError;
use indicatif::{ProgressBar, ProgressStyle};
use robust_core::ipm::Settings;
use robust_core::sweep::{self, Grid, PointResult, Simulation, SweepError, SweepOptions};
use robust_core::transcription::Scenario;
use robust_core::{Model, ModelVisitor};
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// A grid file's contents.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct GridFile {
    /// A registered model.
    #[serde(default)]
    model: Option<String>,
    /// A model file (relative to the grid file).
    #[serde(default)]
    model_file: Option<PathBuf>,
    /// A scenario file (relative to the grid file).
    #[serde(default)]
    scenario_file: Option<PathBuf>,
    /// The base scenario, inline.
    #[serde(default)]
    scenario: Option<Scenario>,
    /// Solver options by their IPOPT names.
    #[serde(default)]
    settings: toml::Table,
    /// A Monte Carlo at each point.
    #[serde(default)]
    simulate: Option<Simulation>,
    /// The axes, in order.
    #[serde(default, rename = "axis")]
    axes: Grid,
}

/// The JSON report of a sweep.
#[derive(Debug, Serialize)]
struct SweepReport<'a> {
    /// The model's name (or its file).
    model: &'a str,
    /// The grid file.
    grid: String,
    /// The axes' keys, in order.
    keys: Vec<String>,
    /// Threads asked for (0: one per core).
    threads: usize,
    /// The Monte Carlo at each point, if any.
    simulate: Option<Simulation>,
    /// Points whose solve found a (locally) optimal point.
    converged: usize,
    /// Wall-clock seconds of the whole sweep.
    seconds: f64,
    /// One result per point, in grid order.
    results: &'a [PointResult],
}

/// `robust sweep GRID.toml [--json PATH] [--threads N]`.
pub fn run(args: &SweepArgs) -> Result<(), CliError> {
    let file: GridFile = crate::toml_file::read(&args.grid, "grid")?;
    let dir = args.grid.parent().unwrap_or(Path::new(""));
    let grid_error = |message: &str| CliError::Grid {
        path: args.grid.clone(),
        message: message.to_string(),
    };
    let model_file = file.model_file.as_ref().map(|p| dir.join(p));
    let name = match (&file.model, &model_file) {
        (Some(name), None) => name.clone(),
        (None, Some(path)) => path.display().to_string(),
        (Some(_), Some(_)) => return Err(grid_error("give `model` or `model_file`, not both")),
        (None, None) => {
            return Err(grid_error(
                "name the model: `model = \"pendulum\"` (see `robust models`) or `model_file = \"robot.toml\"`",
            ));
        }
    };
    let scenario = match (file.scenario, &file.scenario_file) {
        (Some(_), Some(_)) => {
            return Err(grid_error(
                "give the base scenario as `scenario_file` or as a [scenario] table, not both",
            ));
        }
        (Some(scenario), None) => scenario,
        (None, Some(path)) => crate::toml_file::read(&dir.join(path), "scenario")?,
        (None, None) => crate::problem::default_scenario(&name, model_file.as_deref())?,
    };
    let mut settings = Settings::default();
    for (option, value) in &file.settings {
        let text = match value {
            toml::Value::String(s) => s.clone(),
            toml::Value::Boolean(true) => "yes".to_string(),
            toml::Value::Boolean(false) => "no".to_string(),
            other => other.to_string(),
        };
        settings.set_option(option, &text)?;
    }
    settings.validate()?;
    let options = SweepOptions {
        settings,
        simulation: file.simulate,
        threads: args.threads,
    };
    let job = Job {
        name: &name,
        grid_path: &args.grid,
        grid: &file.axes,
        scenario: &scenario,
        options: &options,
        json: args.json.as_deref(),
    };
    visit_model(&name, model_file.as_deref(), job)
}

struct Job<'a> {
    name: &'a str,
    grid_path: &'a Path,
    grid: &'a Grid,
    scenario: &'a Scenario,
    options: &'a SweepOptions,
    json: Option<&'a Path>,
}

impl ModelVisitor for Job<'_> {
    type Output = Result<(), CliError>;

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Self::Output {
        let count = self.grid.point_count().unwrap_or(0);
        let bar = ProgressBar::new(count as u64).with_style(
            ProgressStyle::with_template(
                "sweep [{bar:30}] {pos}/{len} points ({elapsed}, eta {eta})",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        let started = Instant::now();
        let results = sweep::run(&model, self.scenario, self.grid, self.options, &|_| {
            bar.inc(1)
        })
        .map_err(|e| match e {
            SweepError::ThreadPool { .. } => CliError::Sweep(e),
            // The rest is about the grid: say which file.
            e => CliError::Grid {
                path: self.grid_path.to_path_buf(),
                message: e.to_string(),
            },
        })?;
        bar.finish_and_clear();
        let seconds = started.elapsed().as_secs_f64();
        let keys: Vec<String> = self.grid.axes.iter().map(|a| a.key.name()).collect();
        let converged = results.iter().filter(|r| r.converged).count();
        let mut out = std::io::stdout().lock();
        print_table(&mut out, &keys, &results, self.options.simulation.is_some())?;
        writeln!(out)?;
        writeln!(out, "model        {}", self.name)?;
        writeln!(
            out,
            "converged    {converged} of {} points in {seconds:.3} s",
            results.len()
        )?;
        if let Some(path) = self.json {
            let report = SweepReport {
                model: self.name,
                grid: self.grid_path.display().to_string(),
                keys,
                threads: self.options.threads,
                simulate: self.options.simulation,
                converged,
                seconds,
                results: &results,
            };
            let text = serde_json::to_string_pretty(&report)
                .map_err(|e| CliError::Io(std::io::Error::other(e)))?;
            std::fs::write(path, text + "\n").map_err(|source| CliError::Write {
                path: path.to_path_buf(),
                source,
            })?;
            writeln!(out, "report       {}", path.display())?;
        }
        Ok(())
    }
}

/// A number in the table: 4 significant figures in scientific form beyond `[1e-3, 1e5)`.
fn number(x: f64) -> String {
    if !x.is_finite() {
        return format!("{x}");
    }
    if x == 0.0 || (1e-3..1e5).contains(&x.abs()) {
        format!("{x:.4}")
    } else {
        format!("{x:.3e}")
    }
}

/// The table: one row per point, the point's values first.
fn print_table(
    out: &mut impl Write,
    keys: &[String],
    results: &[PointResult],
    simulated: bool,
) -> std::io::Result<()> {
    let mut header: Vec<String> = vec!["point".into()];
    header.extend(keys.iter().cloned());
    header.extend(
        [
            "status",
            "iter",
            "objective",
            "gain",
            "max d_max",
            "time (s)",
        ]
        .iter()
        .map(|s| s.to_string()),
    );
    if simulated {
        header.extend(["final |dx|", "mean |dx|", "diverged"].map(String::from));
    }
    let rows: Vec<Vec<String>> = results
        .iter()
        .map(|r| {
            let mut row = vec![r.index.to_string()];
            row.extend(r.point.0.iter().map(|(_, v)| sweep::compact(v)));
            let gain: Vec<String> = r
                .gain
                .iter()
                .map(|g| {
                    let entries: Vec<String> = g.iter().map(|v| format!("{v:.4}")).collect();
                    format!("[{}]", entries.join(", "))
                })
                .collect();
            row.extend([
                r.status.clone(),
                r.iterations.to_string(),
                number(r.objective),
                gain.join(" "),
                r.max_d_max.map_or("-".into(), number),
                format!("{:.3}", r.solve_seconds),
            ]);
            if simulated {
                match &r.monte_carlo {
                    Some(mc) => row.extend([
                        number(mc.closed_loop.final_mean),
                        number(mc.closed_loop.mean),
                        mc.closed_loop.diverged.to_string(),
                    ]),
                    None => row.extend(["-", "-", "-"].map(String::from)),
                }
            }
            row
        })
        .collect();
    let widths: Vec<usize> = (0..header.len())
        .map(|c| {
            rows.iter()
                .map(|r| r[c].chars().count())
                .chain([header[c].chars().count()])
                .max()
                .unwrap_or(0)
        })
        .collect();
    let line = |cells: &[String]| -> String {
        let padded: Vec<String> = cells
            .iter()
            .zip(&widths)
            .map(|(c, w)| format!("{c:<w$}"))
            .collect();
        padded.join("  ").trim_end().to_string()
    };
    writeln!(out, "{}", line(&header))?;
    for row in &rows {
        writeln!(out, "{}", line(row))?;
    }
    for r in results.iter().filter(|r| r.error.is_some()) {
        writeln!(
            out,
            "point {}: {}",
            r.index,
            r.error.as_deref().unwrap_or_default()
        )?;
    }
    Ok(())
}
