//! The figures of `docs/propagated.md`: six policies on the pendulum, without and with saturation.
//!
//! In: a folder of `robust simulate --json` reports, one per trajectory and saturation setting,
//! named as in [`RUNS`] (`objective.json`, `objective-saturated.json`, `propagated.json`, ...).
//! Out: [`Comparison`], the mean `|dtheta_k|` over `k` of open loop, the paper's `W`, the
//! propagated `W`, the tightened `W`, TVLQR along the paper's trajectory and TVLQR along the
//! tightened trajectory; and two figures drawn from it with [`robust_core::plot`]:
//! `propagated-errors.png` (the means over time, one panel per saturation setting) and
//! `propagated-final.png` (the final means as grouped bars).

use crate::{ExampleError, create_dir};
use robust_core::plot::{self, BarFigure, CurveFigure};
use robust_core::report::{PolicyReport, SimulationReport};
use std::path::{Path, PathBuf};

/// The trajectories, by report name: the paper's form, the propagated form, and the propagated
/// form with input margins (`--margin 0.5`).
pub const RUNS: [&str; 3] = ["objective", "propagated", "margin"];

/// The policies compared, as (label, report name, which policy of that report).
const POLICIES: [(&str, &str, Which); 6] = [
    ("open loop", "objective", Which::OpenLoop),
    ("paper W", "objective", Which::ClosedLoop),
    ("propagated W", "propagated", Which::ClosedLoop),
    ("tightened W", "margin", Which::ClosedLoop),
    ("TVLQR", "objective", Which::Tvlqr),
    ("TVLQR, tightened", "margin", Which::Tvlqr),
];

#[derive(Debug, Clone, Copy)]
enum Which {
    OpenLoop,
    ClosedLoop,
    Tvlqr,
}

impl Which {
    fn pick(self, report: &SimulationReport) -> &PolicyReport {
        match self {
            Which::OpenLoop => &report.open_loop,
            Which::ClosedLoop => &report.closed_loop,
            Which::Tvlqr => &report.tvlqr,
        }
    }
}

/// The mean `|dtheta_k|` of every policy, without and with saturation.
#[derive(Debug, Clone, PartialEq)]
pub struct Comparison {
    /// The time step of the reports.
    pub dt: f64,
    /// The Monte Carlo samples of each report.
    pub samples: usize,
    /// The policies' labels, in the order of the series below.
    pub labels: Vec<String>,
    /// Mean `|dtheta_k|`, `k = 0..N`, per policy, without saturation.
    pub free: Vec<Vec<f64>>,
    /// The same with the controls clipped to the torque limit.
    pub saturated: Vec<Vec<f64>>,
}

impl Comparison {
    /// Reads the six reports of `dir` (see [`RUNS`]).
    pub fn read(dir: &Path) -> Result<Self, ExampleError> {
        let mut reports = Vec::new();
        for run in RUNS {
            for suffix in ["", "-saturated"] {
                let path = dir.join(format!("{run}{suffix}.json"));
                reports.push((
                    format!("{run}{suffix}"),
                    SimulationReport::read_json(&path)?,
                ));
            }
        }
        let first = &reports[0].1;
        let (dt, horizon, samples) = (first.dt, first.horizon, first.settings.samples);
        if let Some((name, _)) = reports
            .iter()
            .find(|(_, r)| r.horizon != horizon || r.dt != dt || r.settings.samples != samples)
        {
            return Err(ExampleError::Mismatch(format!(
                "{name}.json has another horizon, step or sample count than objective.json"
            )));
        }
        let series = |suffix: &str| -> Result<Vec<Vec<f64>>, ExampleError> {
            POLICIES
                .iter()
                .map(|(_, run, which)| {
                    let name = format!("{run}{suffix}");
                    let report = reports
                        .iter()
                        .find(|(n, _)| *n == name)
                        .map(|(_, r)| r)
                        .ok_or_else(|| ExampleError::Mismatch(format!("no report {name}")))?;
                    which
                        .pick(report)
                        .statistics
                        .states
                        .first()
                        .map(|s| s.mean.clone())
                        .ok_or_else(|| {
                            ExampleError::Mismatch(format!("{name}.json has no state statistics"))
                        })
                })
                .collect()
        };
        Ok(Self {
            dt,
            samples,
            labels: POLICIES.iter().map(|(l, _, _)| l.to_string()).collect(),
            free: series("")?,
            saturated: series("-saturated")?,
        })
    }

    /// The final mean `|dtheta_N|` per policy, without and with saturation.
    pub fn final_errors(&self) -> (Vec<f64>, Vec<f64>) {
        let last = |s: &Vec<Vec<f64>>| {
            s.iter()
                .map(|v| v.last().copied().unwrap_or(f64::NAN))
                .collect()
        };
        (last(&self.free), last(&self.saturated))
    }

    /// Writes `propagated-errors.png` and `propagated-final.png` into `dir`.
    pub fn write_figures(&self, dir: &Path) -> Result<Vec<PathBuf>, ExampleError> {
        create_dir(dir)?;
        let curves = CurveFigure {
            title: format!(
                "pendulum: mean |dtheta_k| over {} samples, six policies",
                self.samples
            ),
            dt: self.dt,
            y_desc: "mean |dtheta| [rad]".into(),
            labels: self.labels.clone(),
            panels: vec![
                ("without saturation".into(), self.free.clone()),
                (
                    "with saturation, |u| <= 1.7 N m".into(),
                    self.saturated.clone(),
                ),
            ],
        };
        let (free, saturated) = self.final_errors();
        let bars = BarFigure {
            title: format!(
                "pendulum: final mean |dtheta_N| over {} samples",
                self.samples
            ),
            y_desc: "mean |dtheta_N| [rad]".into(),
            categories: self.labels.iter().map(|l| l.replace(", ", ",\n")).collect(),
            series: vec![
                ("without saturation".into(), free),
                ("with saturation".into(), saturated),
            ],
        };
        let errors = dir.join("propagated-errors.png");
        plot::curves(&curves, &errors)?;
        let last = dir.join("propagated-final.png");
        plot::bars(&bars, &last)?;
        Ok(vec![errors, last])
    }
}
