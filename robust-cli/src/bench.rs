//! `robust bench`: the long-horizon benchmark of the pendulum (issue 5).
//!
//! In: a list of horizons and which robust settings to run. Out: one table row per run on
//! stdout (status, iterations, total time, time per iteration, the shares of function
//! evaluation, linear algebra and the rest, peak memory), optionally the rows as JSON.
//!
//! Each run is the default pendulum scenario at dt = 1/30 and alpha = 10 with a longer horizon:
//! a swing-up followed by a long hold at the top (the terminal constraint stays at the top).
//! Every run executes in a child process of the same binary, so the peak resident memory read
//! from `/proc/self/status` (VmHWM) belongs to that run alone.

use crate::args::{BenchArgs, BenchStart, HessianArg, LinearSolverArg, RobustChoice};
use crate::error::CliError;
use robust_core::ipm::{self, Settings};
use robust_core::report::{status_name, variant_name};
use robust_core::transcription::{self, HessianMode, RobustForm, Scenario, TrajectoryGuess};
use robust_models::Pendulum;
use serde::{Deserialize, Serialize};
use std::io::Write;
use std::path::Path;
use std::process::Command;

/// Stages of the reach start's line to the top: the paper's swing-up time (4 s at dt = 1/30).
const REACH_STAGES: usize = 120;

/// The measurements of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BenchRow {
    /// Number of stages.
    pub horizon: usize,
    /// Whether the robust term was in the objective.
    pub robust: bool,
    /// The Hessian of the robust term, snake case.
    pub hessian: String,
    /// The width of the smoothed maximum (0: the exact `d_max`).
    #[serde(default)]
    pub smoothing: f64,
    /// The KKT factorisation that ran (`banded` or `faer`).
    #[serde(default)]
    pub linear_solver: String,
    /// The starting trajectory (`zeros` or `reach`).
    #[serde(default)]
    pub start: String,
    /// The solver options set with `--option`, as given.
    #[serde(default)]
    pub options: Vec<String>,
    /// The solver's status, snake case.
    pub status: String,
    /// Interior-point iterations.
    pub iterations: usize,
    /// The objective at the returned point (to tell whether two starts reach the same optimum).
    #[serde(default)]
    pub objective: f64,
    /// Wall-clock seconds of the whole solve (transcription and final evaluation included).
    pub total_seconds: f64,
    /// Seconds inside the interior-point solver.
    pub solver_seconds: f64,
    /// Seconds in the problem's callbacks (function and derivative evaluation).
    pub function_seconds: f64,
    /// Seconds in KKT assembly, factorisation and solves.
    pub linear_algebra_seconds: f64,
    /// Numeric factorisations.
    pub factorizations: usize,
    /// Solves with the factors, refinement steps included.
    #[serde(default)]
    pub linear_solves: usize,
    /// With `--repeat R`: the total seconds of every repeat, in order (the row is the fastest).
    #[serde(default)]
    pub repeat_totals: Vec<f64>,
    /// Peak resident memory of the process in bytes (VmHWM), if the system reports it.
    pub peak_memory_bytes: Option<u64>,
}

impl BenchRow {
    /// Seconds per iteration of the whole solve (the total when no iteration ran).
    pub fn seconds_per_iteration(&self) -> f64 {
        self.total_seconds / self.iterations.max(1) as f64
    }
}

/// `robust bench`: the runs asked for, each in its own child process, then the table.
pub fn run(args: &BenchArgs) -> Result<(), CliError> {
    let horizons = parse_horizons(&args.horizons)?;
    // Checked here once, so a bad option or width is reported before any child runs.
    crate::problem::apply_options(&mut Settings::default(), &args.options)?;
    scenario(horizons[0], true, args.hessian, args.smoothing, args.start)?
        .validate(2, 1)
        .map_err(transcription::TrajectoryError::from)?;
    let robust: &[bool] = match args.robust {
        RobustChoice::On => &[true],
        RobustChoice::Off => &[false],
        RobustChoice::Both => &[false, true],
    };
    if args.single {
        // The child: the first horizon and setting only, its row as one JSON line.
        let row = run_one(&Case {
            horizon: horizons[0],
            robust: robust[0],
            hessian: args.hessian,
            smoothing: args.smoothing,
            max_iter: args.max_iter,
            linear_solver: args.linear_solver.unwrap_or(LinearSolverArg::Auto),
            start: args.start,
            options: &args.options,
        })?;
        let line = serde_json::to_string(&row).map_err(std::io::Error::other)?;
        println!("{line}");
        return Ok(());
    }
    let exe = std::env::current_exe()?;
    let mut out = std::io::stdout().lock();
    print_header(&mut out)?;
    let mut rows = Vec::new();
    for &horizon in &horizons {
        for &on in robust {
            let mut command = Command::new(&exe);
            command
                .arg("bench")
                .arg("--single")
                .arg("--horizons")
                .arg(horizon.to_string())
                .arg("--robust")
                .arg(if on { "on" } else { "off" })
                .arg("--start")
                .arg(args.start.name());
            if let Some(max_iter) = args.max_iter {
                command.arg("--max-iter").arg(max_iter.to_string());
            }
            if args.smoothing != 0.0 {
                command.arg("--smoothing").arg(args.smoothing.to_string());
            }
            if let Some(solver) = args.linear_solver {
                command.arg("--linear-solver").arg(solver.name());
            }
            for option in &args.options {
                command.arg("--option").arg(option);
            }
            if let Some(hessian) = args.hessian {
                command.arg("--hessian").arg(match hessian {
                    HessianArg::Exact => "exact",
                    HessianArg::GaussNewton => "gauss-newton",
                    HessianArg::ResidualGaussNewton => "residual-gauss-newton",
                });
            }
            // The fastest of the repeats is the row; the totals of all of them go with it.
            let mut best: Option<BenchRow> = None;
            let mut totals = Vec::new();
            for _ in 0..args.repeat {
                let output = command.output()?;
                let text = String::from_utf8_lossy(&output.stdout);
                let row: BenchRow = text
                    .lines()
                    .rev()
                    .find_map(|line| serde_json::from_str(line).ok())
                    .ok_or_else(|| CliError::Bench {
                        horizon,
                        message: String::from_utf8_lossy(&output.stderr).trim().to_string(),
                    })?;
                totals.push(row.total_seconds);
                if best
                    .as_ref()
                    .is_none_or(|b| row.total_seconds < b.total_seconds)
                {
                    best = Some(row);
                }
            }
            let Some(mut row) = best else { continue };
            row.repeat_totals = totals;
            print_row(&mut out, &row)?;
            out.flush()?;
            rows.push(row);
        }
    }
    if let Some(path) = &args.json {
        write_json(path, &rows)?;
        writeln!(out, "report       {}", path.display())?;
    }
    Ok(())
}

/// One run of the benchmark.
pub struct Case<'a> {
    /// Number of stages.
    pub horizon: usize,
    /// Whether the robust term is in the objective.
    pub robust: bool,
    /// The Hessian of the robust term (`None`: the scenario's).
    pub hessian: Option<HessianArg>,
    /// The width of the smoothed maximum (0: the exact `d_max`).
    pub smoothing: f64,
    /// The solver's iteration limit (`None`: its default).
    pub max_iter: Option<usize>,
    /// The KKT factorisation.
    pub linear_solver: LinearSolverArg,
    /// The starting trajectory.
    pub start: BenchStart,
    /// Solver options by their IPOPT names, `NAME=VALUE`.
    pub options: &'a [String],
}

/// Solve the benchmark pendulum of `case` in this process and measure it.
pub fn run_one(case: &Case) -> Result<BenchRow, CliError> {
    let &Case {
        horizon,
        robust,
        hessian,
        smoothing,
        max_iter,
        linear_solver,
        start,
        options,
    } = case;
    let scenario = scenario(horizon, robust, hessian, smoothing, start)?;
    let mut settings = Settings {
        linear_solver: linear_solver.setting(),
        ..Settings::default()
    };
    if let Some(max_iter) = max_iter {
        settings.max_iter = max_iter;
    }
    crate::problem::apply_options(&mut settings, options)?;
    settings.validate()?;
    let solution = transcription::solve_trajectory(
        &Pendulum::default(),
        &scenario,
        &settings,
        &mut ipm::Silent,
    )?;
    let stats = &solution.ipm.stats;
    Ok(BenchRow {
        horizon,
        robust,
        hessian: variant_name(&scenario.hessian),
        smoothing: scenario.robust.smoothing,
        linear_solver: variant_name(&stats.linear_solver),
        start: start.name().to_string(),
        options: options.to_vec(),
        status: status_name(solution.status),
        iterations: solution.iterations,
        objective: solution.objective,
        total_seconds: solution.solve_seconds,
        solver_seconds: stats.total_seconds,
        function_seconds: stats.function_seconds,
        linear_algebra_seconds: stats.linear_algebra_seconds,
        factorizations: stats.factorizations,
        linear_solves: stats.linear_solves,
        repeat_totals: Vec::new(),
        peak_memory_bytes: peak_memory_bytes(),
    })
}

/// The benchmark pendulum: the default scenario at `dt = 1/30`, `alpha = 10` over `horizon`
/// stages, with the robust term (and its smoothing width) or without.
fn scenario(
    horizon: usize,
    robust: bool,
    hessian: Option<HessianArg>,
    smoothing: f64,
    start: BenchStart,
) -> Result<Scenario, CliError> {
    let mut scenario = robust_models::scenarios::default_scenario("pendulum")
        .ok_or_else(|| CliError::NoDefaultScenario("pendulum".to_string()))?;
    scenario.set_horizon(horizon);
    scenario.dt = 1.0 / 30.0;
    scenario.robust.alpha = 10.0;
    if !robust {
        scenario.robust.form = RobustForm::Off;
    } else {
        scenario.robust.smoothing = smoothing;
    }
    if start == BenchStart::Reach {
        scenario.initial_guess.trajectory = TrajectoryGuess::Reach(REACH_STAGES);
    }
    match hessian {
        Some(HessianArg::Exact) => scenario.hessian = HessianMode::Exact,
        Some(HessianArg::GaussNewton) => scenario.hessian = HessianMode::GaussNewton,
        Some(HessianArg::ResidualGaussNewton) => {
            scenario.hessian = HessianMode::ResidualGaussNewton;
        }
        None => {}
    }
    Ok(scenario)
}

/// `120,1000` to a list of positive horizons.
fn parse_horizons(text: &str) -> Result<Vec<usize>, CliError> {
    let horizons: Vec<usize> = text
        .split(',')
        .map(|s| s.trim().parse::<usize>().ok().filter(|&n| n > 0))
        .collect::<Option<_>>()
        .ok_or_else(|| CliError::Horizons(text.to_string()))?;
    if horizons.is_empty() {
        return Err(CliError::Horizons(text.to_string()));
    }
    Ok(horizons)
}

/// The process's peak resident set size (VmHWM) in bytes, where `/proc` reports it.
fn peak_memory_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

fn print_header(out: &mut impl Write) -> std::io::Result<()> {
    writeln!(
        out,
        "{:>8} {:>6} {:<12} {:>6} {:<6} {:<6} {:<28} {:>5} {:>5} {:>10} {:>10} {:>6} {:>6} {:>6} {:>9}",
        "N",
        "robust",
        "hessian",
        "mu",
        "kkt",
        "start",
        "status",
        "iter",
        "fact",
        "total s",
        "s/iter",
        "eval",
        "linalg",
        "rest",
        "peak MiB"
    )
}

fn print_row(out: &mut impl Write, row: &BenchRow) -> std::io::Result<()> {
    let share = |s: f64| {
        if row.solver_seconds > 0.0 {
            100.0 * s / row.solver_seconds
        } else {
            0.0
        }
    };
    let rest = row.solver_seconds - row.function_seconds - row.linear_algebra_seconds;
    let memory = row.peak_memory_bytes.map_or_else(
        || "-".to_string(),
        |b| format!("{:.1}", b as f64 / 1048576.0),
    );
    writeln!(
        out,
        "{:>8} {:>6} {:<12} {:>6} {:<6} {:<6} {:<28} {:>5} {:>5} {:>10.3} {:>10.5} {:>5.1}% {:>5.1}% {:>5.1}% {:>9}",
        row.horizon,
        if row.robust { "on" } else { "off" },
        row.hessian,
        row.smoothing,
        row.linear_solver,
        row.start,
        row.status,
        row.iterations,
        row.factorizations,
        row.total_seconds,
        row.seconds_per_iteration(),
        share(row.function_seconds),
        share(row.linear_algebra_seconds),
        share(rest.max(0.0)),
        memory
    )
}

fn write_json(path: &Path, rows: &[BenchRow]) -> Result<(), CliError> {
    let text = serde_json::to_string_pretty(rows).map_err(std::io::Error::other)?;
    std::fs::write(path, text).map_err(|source| CliError::Write {
        path: path.to_path_buf(),
        source,
    })
}
