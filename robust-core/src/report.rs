//! The JSON reports: one for a solve, one for a Monte Carlo evaluation.
//!
//! In: a solve (model, parameters, settings of the robust term, status, the optimal `X`, `U`,
//! `W`, `d_max`), built by [`SolveReport::new`], or a run of [`crate::sim::compare`] (the per-step
//! error statistics of closed loop, open loop and TVLQR), built by [`SimulationReport::new`]. Out: [`SolveReport`] and
//! [`SimulationReport`], non-generic serde structs whose field names are the documented JSON
//! keys, written with [`SolveReport::write_json`] / [`SimulationReport::write_json`].
//! The helpers [`matrix_rows`] and [`rows`] turn nalgebra matrices and state arrays into the
//! `Vec<Vec<f64>>` rows of the JSON.

use crate::Model;
use crate::evaluate::TunedBaseline;
use crate::ipm::Status;
use crate::sim::{Comparison, ErrorStatistics, MonteCarlo, MonteCarloSettings};
use crate::transcription::{Eps, RobustForm, Scenario, TrajectorySolution, Weight};
use nalgebra::SMatrix;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Errors from writing or reading a report.
#[derive(Debug, Error)]
pub enum ReportError {
    /// The file could not be created, written or read.
    #[error("cannot write or read the report {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Serialisation or parsing failed.
    #[error("invalid report JSON: {0}")]
    Json(#[from] serde_json::Error),
}

/// A matrix given either once for every stage or once per stage (the robust term's `S_k`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum StageMatrices {
    /// One matrix (rows) used at every stage.
    Constant(Vec<Vec<f64>>),
    /// One matrix per stage `k = 0..N-1`.
    PerStage(Vec<Vec<Vec<f64>>>),
}

/// How the robust term entered the problem.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobustReport {
    /// `"objective"`, `"constraint"`, `"epigraph"` or `"off"`.
    pub form: String,
    /// The uncertainty ellipsoid shape `S_k`, constant or per stage.
    #[serde(rename = "S")]
    pub s: StageMatrices,
    /// The weight `P` of the deviation norm (rows).
    #[serde(rename = "P")]
    pub p: Vec<Vec<f64>>,
    /// The bounds `eps_k` of `d_max,k <= eps_k` (constraint form only; omitted otherwise).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub eps: Option<Vec<f64>>,
    /// The input margin `kappa` (omitted when there is none).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub margin: Option<f64>,
    /// The width of the smoothed maximum that replaced `d_max` in the program (omitted for
    /// the exact maximum; the report's `d_max` is always the exact one).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub smoothing: Option<f64>,
}

/// The report of one solve (`robust solve --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SolveReport {
    /// The model's name.
    pub model: String,
    /// Parameter name to value.
    pub parameters: BTreeMap<String, f64>,
    /// The number of stages `N`.
    pub horizon: usize,
    /// The time step in seconds.
    pub dt: f64,
    /// The weight of the robust term in the objective (0 when the form has none).
    pub alpha: f64,
    /// The robust term's form and weights.
    pub robust: RobustReport,
    /// The solver's status in snake case, e.g. `"optimal"`.
    pub status: String,
    /// Interior-point iterations.
    pub iterations: usize,
    /// The iterations of the constant gain's solve that a policy class started from (omitted
    /// when there was none: the constant gain itself, or a warm start given in the settings).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub start_iterations: Option<usize>,
    /// The final objective value.
    pub objective: f64,
    /// The gain `W`: `nu` rows of `nx`.
    pub gain: Vec<Vec<f64>>,
    /// The states `x_0 .. x_N` (`N + 1` rows).
    pub states: Vec<Vec<f64>>,
    /// The controls `u_0 .. u_{N-1}` (`N` rows).
    pub controls: Vec<Vec<f64>>,
    /// `d_max,k` at the solution, one per stage.
    pub d_max: Vec<f64>,
    /// `tr(P E_k)` for `k = 1..N` (propagated form only; omitted otherwise).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub traces: Option<Vec<f64>>,
    /// The margins `kappa * sqrt((W E_k W^T)_aa)`, `N` rows of `nu` (omitted without a margin).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub margins: Option<Vec<Vec<f64>>>,
    /// The policy class and its parameters (omitted for the paper's constant gain, whose
    /// parameters are `gain`).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub policy: Option<PolicyParameters>,
    /// Wall-clock time of the solve in seconds.
    pub solve_seconds: f64,
    /// The KKT factorisation that ran (`faer`, `banded` or `structured`; empty in reports
    /// written before it was recorded).
    #[serde(default)]
    pub linear_solver: String,
}

/// A policy class and its optimised parameters, in a report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyParameters {
    /// The class's name, e.g. `"mlp:4"`.
    pub class: String,
    /// The shared parameters `theta`.
    pub theta: Vec<f64>,
    /// The per-stage parameters `theta_k`, one row per stage (omitted when the class has none).
    #[serde(skip_serializing_if = "Vec::is_empty", default)]
    pub theta_stages: Vec<Vec<f64>>,
    /// The linearisations `K_k = d pi / d dx` at the nominal states, one `nu x nx` matrix
    /// (rows) per stage.
    pub gains: Vec<Vec<Vec<f64>>>,
}

impl<const NX: usize, const NU: usize> From<&crate::policy::ParametricPolicy<NX, NU>>
    for PolicyParameters
{
    fn from(p: &crate::policy::ParametricPolicy<NX, NU>) -> Self {
        PolicyParameters {
            class: p.name().to_string(),
            theta: p.theta().to_vec(),
            theta_stages: p.theta_stages().to_vec(),
            gains: p.gains().iter().map(matrix_rows).collect(),
        }
    }
}

/// The outcome of one policy in a simulation report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyReport {
    /// How many rollouts diverged (a state became NaN or infinite).
    pub diverged: usize,
    /// Per-step statistics of the tracking error.
    pub statistics: ErrorStatistics,
}

impl<const NX: usize, const NU: usize> From<&MonteCarlo<NX, NU>> for PolicyReport {
    fn from(m: &MonteCarlo<NX, NU>) -> Self {
        Self {
            diverged: m.diverged,
            statistics: m.statistics.clone(),
        }
    }
}

/// The report of a Monte Carlo evaluation (`robust simulate --json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimulationReport {
    /// The model's name.
    pub model: String,
    /// Parameter name to value.
    pub parameters: BTreeMap<String, f64>,
    /// The number of stages `N`.
    pub horizon: usize,
    /// The time step in seconds.
    pub dt: f64,
    /// The settings of the run: samples, seed, noise, saturation.
    pub settings: MonteCarloSettings,
    /// The constant gain `W` that was evaluated (`nu` rows of `nx`; with a policy class, its
    /// linearisation at the first stage).
    pub gain: Vec<Vec<f64>>,
    /// The policy class evaluated as `closed_loop` and its parameters (omitted for the
    /// constant gain `W`).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub policy: Option<PolicyParameters>,
    /// The TVLQR gains `K_k`, one `nu x nx` matrix (rows) per stage.
    pub tvlqr_gains: Vec<Vec<Vec<f64>>>,
    /// `u_hat = u_k + W dx` (or `u_k + pi(dx)` with a policy class).
    pub closed_loop: PolicyReport,
    /// `u_hat = u_k`.
    pub open_loop: PolicyReport,
    /// `u_hat = u_k + K_k dx`.
    pub tvlqr: PolicyReport,
    /// The solve's status, e.g. `optimal`.
    #[serde(default)]
    pub status: String,
    /// The solve's iterations.
    #[serde(default)]
    pub iterations: usize,
    /// The iterations of the constant gain's solve that a policy class started from (omitted
    /// when there was none).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub start_iterations: Option<usize>,
    /// TVLQR with the weights of a grid that tracked best on draws of their own, on the same
    /// draws as the policies above (omitted when not run).
    #[serde(skip_serializing_if = "Option::is_none", default)]
    pub tvlqr_tuned: Option<TunedReport>,
}

/// The tuned TVLQR of a simulation report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TunedReport {
    /// The factor of the scenario's `Q` and `Q_N`.
    pub q_scale: f64,
    /// The factor of the scenario's `R`.
    pub r_scale: f64,
    /// The seed of the draws the weights were chosen on.
    pub tuning_seed: u64,
    /// Its outcome on the evaluation draws.
    #[serde(flatten)]
    pub outcome: PolicyReport,
}

impl<const NX: usize, const NU: usize> From<&TunedBaseline<NX, NU>> for TunedReport {
    fn from(t: &TunedBaseline<NX, NU>) -> Self {
        Self {
            q_scale: t.tuned.q_scale,
            r_scale: t.tuned.r_scale,
            tuning_seed: t.tuning_seed,
            outcome: (&t.monte_carlo).into(),
        }
    }
}

/// The constant gain's iterations before a policy class's solve, if it had that start.
fn start_iterations<const NX: usize, const NU: usize>(
    solution: &TrajectorySolution<NX, NU>,
) -> Option<usize> {
    (solution.start_iterations > 0).then_some(solution.start_iterations)
}

fn write_json_file<T: Serialize>(value: &T, path: &Path) -> Result<(), ReportError> {
    let mut text = serde_json::to_string_pretty(value)?;
    text.push('\n');
    std::fs::write(path, text).map_err(|source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    })
}

fn read_json_file<T: for<'de> Deserialize<'de>>(path: &Path) -> Result<T, ReportError> {
    let text = std::fs::read_to_string(path).map_err(|source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(serde_json::from_str(&text)?)
}

/// A model's parameters by name, for the reports.
fn parameters<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
) -> BTreeMap<String, f64> {
    model
        .model_info()
        .params
        .iter()
        .map(|p| p.name.to_string())
        .zip(model.params())
        .collect()
}

impl SolveReport {
    /// The report of `solution`, a solve of `scenario` for `model` registered as `name`.
    pub fn new<M: Model<NX, NU>, const NX: usize, const NU: usize>(
        name: &str,
        model: &M,
        scenario: &Scenario,
        solution: &TrajectorySolution<NX, NU>,
    ) -> Self {
        // Weights as rows, the identity when absent (the solve checked their shapes).
        let square = |w: &Weight| matrix_rows(&w.matrix::<NX>());
        let weight = |w: &Option<Weight>| square(w.as_ref().unwrap_or(&Weight::identity(NX)));
        let s = match &scenario.robust.s_stages {
            Some(stages) => StageMatrices::PerStage(stages.iter().map(square).collect()),
            None => StageMatrices::Constant(weight(&scenario.robust.s)),
        };
        let form = scenario.robust.form;
        let eps = match (form, &scenario.robust.eps) {
            (RobustForm::Constraint, Some(Eps::Constant(e))) => Some(vec![*e; scenario.horizon]),
            (RobustForm::Constraint, Some(Eps::PerStage(e))) => Some(e.clone()),
            _ => None,
        };
        Self {
            model: name.to_string(),
            parameters: parameters(model),
            horizon: scenario.horizon,
            dt: scenario.dt,
            alpha: match form {
                RobustForm::Objective | RobustForm::Epigraph | RobustForm::Propagated => {
                    scenario.robust.alpha
                }
                RobustForm::Constraint | RobustForm::Off => 0.0,
            },
            robust: RobustReport {
                form: snake_case_name(&form).unwrap_or_default(),
                s,
                p: weight(&scenario.robust.p),
                eps,
                margin: (scenario.robust.margin > 0.0).then_some(scenario.robust.margin),
                smoothing: (scenario.robust.smoothing > 0.0).then_some(scenario.robust.smoothing),
            },
            status: status_name(solution.status),
            iterations: solution.iterations,
            start_iterations: start_iterations(solution),
            objective: solution.objective,
            gain: matrix_rows(&solution.gain),
            states: rows(&solution.states),
            controls: rows(&solution.controls),
            d_max: solution.d_max.clone(),
            traces: solution.traces.clone(),
            margins: solution
                .margins
                .as_ref()
                .map(|m| m.iter().map(|r| r.to_vec()).collect()),
            policy: solution.policy.as_ref().map(Into::into),
            solve_seconds: solution.solve_seconds,
            linear_solver: variant_name(&solution.ipm.stats.linear_solver),
        }
    }

    /// Write the report as pretty-printed JSON (NaN and infinities become `null`).
    pub fn write_json(&self, path: impl AsRef<Path>) -> Result<(), ReportError> {
        write_json_file(self, path.as_ref())
    }

    /// Read a report written by [`SolveReport::write_json`].
    pub fn read_json(path: impl AsRef<Path>) -> Result<Self, ReportError> {
        read_json_file(path.as_ref())
    }
}

impl SimulationReport {
    /// The report of `comparison`, a Monte Carlo run with `settings` of `solution` (a solve of
    /// `scenario` for `model`, registered as `name`) against the TVLQR gains `tvlqr_gains`.
    pub fn new<M: Model<NX, NU>, const NX: usize, const NU: usize>(
        name: &str,
        model: &M,
        scenario: &Scenario,
        solution: &TrajectorySolution<NX, NU>,
        settings: &MonteCarloSettings,
        tvlqr_gains: &[SMatrix<f64, NU, NX>],
        comparison: &Comparison<NX, NU>,
    ) -> Self {
        Self {
            model: name.to_string(),
            parameters: parameters(model),
            horizon: scenario.horizon,
            dt: scenario.dt,
            settings: settings.clone(),
            gain: matrix_rows(&solution.gain),
            policy: solution.policy.as_ref().map(Into::into),
            tvlqr_gains: tvlqr_gains.iter().map(matrix_rows).collect(),
            closed_loop: (&comparison.closed_loop).into(),
            open_loop: (&comparison.open_loop).into(),
            tvlqr: (&comparison.tvlqr).into(),
            status: status_name(solution.status),
            iterations: solution.iterations,
            start_iterations: start_iterations(solution),
            tvlqr_tuned: None,
        }
    }

    /// The report with the tuned TVLQR of `tuned` added.
    pub fn with_tuned<const NX: usize, const NU: usize>(
        mut self,
        tuned: &TunedBaseline<NX, NU>,
    ) -> Self {
        self.tvlqr_tuned = Some(tuned.into());
        self
    }

    /// Write the report as pretty-printed JSON (statistics of steps no sample reached are
    /// NaN and become `null`).
    pub fn write_json(&self, path: impl AsRef<Path>) -> Result<(), ReportError> {
        write_json_file(self, path.as_ref())
    }

    /// Read a report written by [`SimulationReport::write_json`].
    pub fn read_json(path: impl AsRef<Path>) -> Result<Self, ReportError> {
        read_json_file(path.as_ref())
    }
}

/// A matrix as rows, e.g. `W` (`nu x nx`) as `nu` rows of `nx` numbers.
pub fn matrix_rows<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Vec<Vec<f64>> {
    (0..R)
        .map(|i| (0..C).map(|j| m[(i, j)]).collect())
        .collect()
}

/// A sequence of fixed-size vectors (states or controls) as rows.
pub fn rows<const N: usize>(values: &[[f64; N]]) -> Vec<Vec<f64>> {
    values.iter().map(|v| v.to_vec()).collect()
}

/// The solver status's name in the reports, e.g. `optimal`, `maximum_iterations_exceeded`.
pub fn status_name(status: Status) -> String {
    variant_name(&status)
}

/// The snake-case name of a unit enum variant ([`snake_case_name`]), or its `Debug` form for
/// a variant with data.
pub fn variant_name<T: Serialize + std::fmt::Debug>(value: &T) -> String {
    snake_case_name(value).unwrap_or_else(|| format!("{value:?}"))
}

/// The snake-case name serde gives a unit enum variant (e.g. a solver status), if it has one.
pub fn snake_case_name<T: Serialize>(value: &T) -> Option<String> {
    match serde_json::to_value(value) {
        Ok(serde_json::Value::String(s)) => Some(s),
        _ => None,
    }
}
