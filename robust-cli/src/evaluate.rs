//! The closed-loop evaluation shared by `solve --out` and `simulate`: TVLQR along the solved
//! trajectory, the seeded Monte Carlo of the three policies, and the figures.

use crate::error::CliError;
use indicatif::{ProgressBar, ProgressStyle};
use robust_core::Model;
use robust_core::plot::{self, FigureData};
use robust_core::sim::{ErrorSummary, MonteCarlo, MonteCarloSettings};
use robust_core::transcription::{Scenario, TrajectorySolution};
use std::path::{Path, PathBuf};

pub use robust_core::evaluate::{Evaluation, lqr_weights};

/// Run TVLQR and the Monte Carlo for the solved trajectory, with a progress bar on stderr.
pub fn run<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    scenario: &Scenario,
    solution: &TrajectorySolution<NX, NU>,
    settings: &MonteCarloSettings,
) -> Result<Evaluation<NX, NU>, CliError> {
    let bar = ProgressBar::new(settings.samples as u64).with_style(
        ProgressStyle::with_template("{msg} [{bar:30}] {pos}/{len} samples ({elapsed})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_message("Monte Carlo");
    let evaluation =
        robust_core::evaluate::run(model, scenario, solution, settings, &|| bar.inc(1))?;
    bar.finish_and_clear();
    Ok(evaluation)
}

/// [`run`] with the Monte Carlo on `plant` instead of the model (TVLQR still on the model).
pub fn run_on_plant<M, P, const NX: usize, const NU: usize>(
    plant: &P,
    model: &M,
    scenario: &Scenario,
    solution: &TrajectorySolution<NX, NU>,
    settings: &MonteCarloSettings,
) -> Result<Evaluation<NX, NU>, CliError>
where
    M: Model<NX, NU>,
    P: robust_core::sim::Plant<NX, NU>,
{
    let evaluation =
        robust_core::evaluate::run_on(plant, model, scenario, solution, settings, &|| {})?;
    Ok(evaluation)
}

/// Write the three figures (SVG and PNG) into `dir`; returns the files written.
pub fn figures<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    dir: &Path,
    scenario: &Scenario,
    solution: &TrajectorySolution<NX, NU>,
    evaluation: &Evaluation<NX, NU>,
    samples: usize,
) -> Result<Vec<PathBuf>, CliError> {
    std::fs::create_dir_all(dir).map_err(|source| CliError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut data = FigureData::new(
        model.model_info(),
        scenario.dt,
        &solution.states,
        &solution.controls,
        &solution.gain,
        &evaluation.tvlqr.gains,
        &evaluation.comparison,
        samples,
    );
    if let Ok(resolved) = scenario.resolve::<NX, NU>(model.model_info()) {
        data = data.with_control_bounds(&resolved.u_lower, &resolved.u_upper);
    }
    if let Some(policy) = &solution.policy {
        data = data.with_closed_loop_label(format!("closed loop ({})", policy.name()));
    }
    Ok(plot::write_all(&data, dir)?)
}

/// Final-step and time-averaged tracking error norms of each policy, as a table: `rows` are
/// the policies' names and Monte Carlo runs (on the same draws).
pub fn print_comparison<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    out: &mut impl std::io::Write,
    rows: &[(&str, &MonteCarlo<NX, NU>)],
) -> std::io::Result<()> {
    let first = model.model_info().states.first().map_or("x_1", |s| s.name);
    let first_col = format!("final |d{first}|");
    writeln!(out)?;
    writeln!(
        out,
        "{:<14} {:>16} {:>16} {:>16} {:>16} {:>9}",
        "policy", "final |dx| mean", "final |dx| std", &first_col, "mean |dx| (all)", "diverged"
    )?;
    for &(name, mc) in rows {
        let e = ErrorSummary::of(mc);
        let last = mc.statistics.norm.mean.len().saturating_sub(1);
        let final_first = mc
            .statistics
            .states
            .first()
            .and_then(|s| s.mean.get(last))
            .copied()
            .unwrap_or(f64::NAN);
        writeln!(
            out,
            "{name:<14} {:>16.4} {:>16.4} {final_first:>16.4} {:>16.4} {:>9}",
            e.final_mean, e.final_std, e.mean, e.diverged
        )?;
    }
    Ok(())
}
