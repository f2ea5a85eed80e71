//! Sweeps: one model solved at every point of a grid of scenario values, in parallel on rayon.
//!
//! In: a model, a base [`Scenario`], a [`Grid`] (axes, each a key such as `robust.alpha`, `x0`,
//! `seed` or `params.m` with its values; the points are their cartesian product, the first axis
//! outermost) and [`SweepOptions`] (solver settings, an optional Monte Carlo per point, the
//! number of threads). Out: one [`PointResult`] per point, in grid order: the point's values,
//! the solver's status, iterations, objective, gain and solve time, and with a simulation the
//! Monte Carlo's tracking errors. A point that does not converge is a result with its status;
//! a value that does not fit its key or the model is a [`SweepError`] before any solve.
//!
//! The results do not depend on the number of threads: each point is one solve with its own
//! state, the solver's parallel loops give the same bits on any pool, and the Monte Carlo of
//! a point is seeded. [`solve_point`] runs one point alone (what a distributed worker runs).
//!
//! ```
//! use robust_core::sweep::Grid;
//!
//! let grid: Grid = serde_json::from_value(serde_json::json!([
//!     { "key": "robust.alpha", "values": [1.0, 10.0] },
//!     { "key": "x0", "values": [[0.0, 0.0], [0.5, 0.0]] },
//! ]))
//! .unwrap();
//! let points = grid.points().unwrap();
//! assert_eq!(points.len(), 4);
//! assert_eq!(points[1].describe(), "robust.alpha = 1.0, x0 = [0.5,0.0]");
//! ```

use crate::Model;
use crate::evaluate;
use crate::ipm::{Settings, Silent};
use crate::report::{matrix_rows, status_name};
pub use crate::sim::ErrorSummary;
use crate::sim::{MonteCarloSettings, SimError};
use crate::transcription::{Scenario, TrajectorySolution, solve_trajectory};
use rayon::prelude::*;
use serde::de::{self, DeserializeOwned, Deserializer, MapAccess, Visitor};
use serde::ser::{SerializeMap, Serializer};
use serde::{Deserialize, Serialize};
use serde_json::Value;
use std::fmt;
use thiserror::Error;

/// The scenario fields an axis may set, by their names in a scenario file.
pub const SCENARIO_KEYS: &[&str] = &[
    "horizon",
    "dt",
    "integrator",
    "x0",
    "goal",
    "terminal_constraint",
    "cost.Q",
    "cost.R",
    "cost.Q_N",
    "robust.form",
    "robust.alpha",
    "robust.S",
    "robust.P",
    "robust.eps",
    "robust.stages",
    "robust.margin",
    "robust.smoothing",
    "hessian",
    "policy",
    "worst_case_samples",
    "policy_weight",
    "noise",
    "initial_guess",
];

/// The most points a grid may have.
pub const MAX_POINTS: usize = 1_000_000;

/// What an axis varies.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Key {
    /// A scenario field, one of [`SCENARIO_KEYS`].
    Scenario(&'static str),
    /// The seed of the point's Monte Carlo (`seed`).
    Seed,
    /// A model parameter (`params.NAME`).
    Param(String),
}

impl Key {
    /// The key as written: `robust.alpha`, `seed`, `params.m`.
    pub fn name(&self) -> String {
        match self {
            Key::Scenario(name) => (*name).to_string(),
            Key::Seed => "seed".to_string(),
            Key::Param(name) => format!("params.{name}"),
        }
    }
}

impl std::str::FromStr for Key {
    type Err = SweepError;

    fn from_str(text: &str) -> Result<Key, SweepError> {
        if text == "seed" {
            return Ok(Key::Seed);
        }
        if let Some(name) = text.strip_prefix("params.")
            && !name.is_empty()
        {
            return Ok(Key::Param(name.to_string()));
        }
        SCENARIO_KEYS
            .iter()
            .find(|k| **k == text)
            .map(|k| Key::Scenario(k))
            .ok_or_else(|| SweepError::UnknownKey(text.to_string()))
    }
}

impl fmt::Display for Key {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.name())
    }
}

impl Serialize for Key {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_str(&self.name())
    }
}

impl<'de> Deserialize<'de> for Key {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let text = String::deserialize(deserializer)?;
        text.parse().map_err(de::Error::custom)
    }
}

/// One axis of a grid: a key and the values it takes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Axis {
    /// What the axis varies.
    pub key: Key,
    /// Its values, each what the scenario file would hold at the key (a number for
    /// `robust.alpha`, a list for `x0`, a string for `robust.form`, an integer for `seed`).
    pub values: Vec<Value>,
}

/// The axes of a sweep; its points are their cartesian product, the first axis outermost.
/// No axes: one point, the base scenario.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Grid {
    /// The axes, in order.
    pub axes: Vec<Axis>,
}

/// The values of one point, in axis order (a map from key to value in JSON).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PointValues(pub Vec<(Key, Value)>);

impl Serialize for PointValues {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (key, value) in &self.0 {
            map.serialize_entry(&key.name(), value)?;
        }
        map.end()
    }
}

impl<'de> Deserialize<'de> for PointValues {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = PointValues;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a table from sweep key to value")
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<PointValues, A::Error> {
                let mut out = Vec::new();
                while let Some(entry) = map.next_entry::<Key, Value>()? {
                    out.push(entry);
                }
                Ok(PointValues(out))
            }
        }
        deserializer.deserialize_map(V)
    }
}

/// One point of a grid.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Point {
    /// Its place in the grid's order.
    pub index: usize,
    /// The value of each axis.
    pub values: PointValues,
}

impl Point {
    /// `key = value, key = value` (values as compact JSON).
    pub fn describe(&self) -> String {
        describe(&self.values)
    }
}

fn describe(values: &PointValues) -> String {
    let parts: Vec<String> = values
        .0
        .iter()
        .map(|(key, value)| format!("{key} = {}", compact(value)))
        .collect();
    parts.join(", ")
}

/// A value as compact JSON, floats with a decimal point (`1.0`, `[0.5,0.0]`).
pub fn compact(value: &Value) -> String {
    match value {
        Value::Number(n) if n.is_f64() => {
            let x = n.as_f64().unwrap_or(f64::NAN);
            if x.fract() == 0.0 && x.abs() < 1e15 {
                format!("{x:.1}")
            } else {
                format!("{x}")
            }
        }
        Value::Array(items) => {
            let parts: Vec<String> = items.iter().map(compact).collect();
            format!("[{}]", parts.join(","))
        }
        other => other.to_string(),
    }
}

impl Grid {
    /// Checks the axes: each has values, no key appears twice.
    pub fn validate(&self) -> Result<(), SweepError> {
        for (i, axis) in self.axes.iter().enumerate() {
            if axis.values.is_empty() {
                return Err(SweepError::EmptyAxis(axis.key.name()));
            }
            if self.axes[..i].iter().any(|a| a.key == axis.key) {
                return Err(SweepError::DuplicateAxis(axis.key.name()));
            }
        }
        Ok(())
    }

    /// The number of points, or the error when there are more than [`MAX_POINTS`].
    pub fn point_count(&self) -> Result<usize, SweepError> {
        self.axes
            .iter()
            .try_fold(1usize, |n, a| n.checked_mul(a.values.len()))
            .filter(|&n| n <= MAX_POINTS)
            .ok_or(SweepError::TooManyPoints)
    }

    /// Whether a simulation is needed to give every value a meaning (a `seed` axis).
    pub fn has_seed(&self) -> bool {
        self.axes.iter().any(|a| a.key == Key::Seed)
    }

    /// The points in order: the last axis varies fastest.
    pub fn points(&self) -> Result<Vec<Point>, SweepError> {
        self.validate()?;
        let count = self.point_count()?;
        Ok((0..count)
            .map(|index| {
                let mut rest = index;
                let mut values = vec![(Key::Seed, Value::Null); self.axes.len()];
                for (slot, axis) in values.iter_mut().zip(&self.axes).rev() {
                    let n = axis.values.len();
                    *slot = (axis.key.clone(), axis.values[rest % n].clone());
                    rest /= n;
                }
                Point {
                    index,
                    values: PointValues(values),
                }
            })
            .collect())
    }
}

/// The Monte Carlo run at each point of a sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Simulation {
    /// Noisy rollouts per point (positive).
    #[serde(default = "default_samples")]
    pub samples: usize,
    /// The seed of the noise, where no `seed` axis gives one.
    #[serde(default)]
    pub seed: u64,
    /// Clip the applied controls to the control bounds.
    #[serde(default)]
    pub saturate: bool,
}

fn default_samples() -> usize {
    12
}

impl Default for Simulation {
    fn default() -> Self {
        Simulation {
            samples: default_samples(),
            seed: 0,
            saturate: false,
        }
    }
}

/// How a sweep runs.
#[derive(Debug, Clone, Default)]
pub struct SweepOptions {
    /// The solver's settings, the same at every point.
    pub settings: Settings,
    /// The Monte Carlo at each point, if any.
    pub simulation: Option<Simulation>,
    /// Threads of a dedicated pool; 0 runs on the current rayon pool (the global one, sized to
    /// the machine, unless called inside another).
    pub threads: usize,
}

/// A point's Monte Carlo: the optimised policy against open loop and TVLQR on the same draws.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MonteCarloSummary {
    /// Rollouts.
    pub samples: usize,
    /// The seed of the noise.
    pub seed: u64,
    /// The optimised policy.
    pub closed_loop: ErrorSummary,
    /// The nominal controls alone.
    pub open_loop: ErrorSummary,
    /// Time-varying LQR along the solved trajectory.
    pub tvlqr: ErrorSummary,
}

/// The result at one point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PointResult {
    /// The point's place in the grid's order.
    pub index: usize,
    /// The point's values.
    pub point: PointValues,
    /// The solver's status (`optimal`, `max_iterations_exceeded`, ...), or `error` when the
    /// solve or the Monte Carlo refused the point (see `error`).
    pub status: String,
    /// Whether the solve found a (locally) optimal point (`optimal` or
    /// `solved_to_acceptable_level`).
    pub converged: bool,
    /// Interior-point iterations.
    pub iterations: usize,
    /// The final objective (NaN, `null` in JSON, after an error).
    pub objective: f64,
    /// The feedback gain (`W`, or the policy's first-stage gain), `nu` rows of `nx`.
    pub gain: Vec<Vec<f64>>,
    /// The largest `d_max,k` over the robust stages (absent without a robust term).
    pub max_d_max: Option<f64>,
    /// Wall-clock seconds of the solve.
    pub solve_seconds: f64,
    /// The Monte Carlo, when the sweep asks for one and the solve gave a trajectory.
    pub monte_carlo: Option<MonteCarloSummary>,
    /// Why the point has no solution (status `error`).
    pub error: Option<String>,
}

/// What is wrong with a sweep.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SweepError {
    /// A key that is not a scenario field, `seed` or `params.NAME`.
    #[error(
        "unknown sweep key `{0}`; expected `seed`, `params.NAME` or one of the scenario fields {keys}",
        keys = SCENARIO_KEYS.iter().map(|k| format!("`{k}`")).collect::<Vec<_>>().join(", ")
    )]
    UnknownKey(String),
    /// An axis without values.
    #[error("axis `{0}` has no values")]
    EmptyAxis(String),
    /// Two axes with the same key.
    #[error("axis `{0}` appears twice")]
    DuplicateAxis(String),
    /// A grid of more than [`MAX_POINTS`] points.
    #[error("the grid has more than {MAX_POINTS} points")]
    TooManyPoints,
    /// A `seed` axis without a simulation to seed.
    #[error("the `seed` axis seeds the Monte Carlo: the sweep needs a simulation")]
    SeedWithoutSimulation,
    /// A simulation of no samples.
    #[error(transparent)]
    Simulation(#[from] SimError),
    /// A value that does not fit its key, or a point the model or the scenario refuses.
    #[error("point {index} ({point}): {message}")]
    Point {
        /// The point's index.
        index: usize,
        /// Its values.
        point: String,
        /// What is wrong.
        message: String,
    },
    /// Solver settings that do not hold together.
    #[error("invalid solver setting: {0}")]
    Settings(#[from] crate::ipm::SettingsError),
    /// The dedicated thread pool could not be built.
    #[error("cannot build a thread pool of {threads} threads: {message}")]
    ThreadPool {
        /// Threads asked for.
        threads: usize,
        /// The reason rayon gave.
        message: String,
    },
}

/// A point made concrete: the model with its parameters, the scenario and the Monte Carlo.
struct Prepared<M> {
    model: M,
    scenario: Scenario,
    monte_carlo: Option<MonteCarloSettings>,
}

fn value<T: DeserializeOwned>(key: &str, value: &Value) -> Result<T, String> {
    T::deserialize(value).map_err(|e| format!("at `{key}`: {e}"))
}

/// Sets the scenario field `key` (one of [`SCENARIO_KEYS`]) to `v`.
fn set_field(scenario: &mut Scenario, key: &str, v: &Value) -> Result<(), String> {
    let s = scenario;
    match key {
        "horizon" => s.set_horizon(value(key, v)?),
        "dt" => s.dt = value(key, v)?,
        "integrator" => s.integrator = value(key, v)?,
        "x0" => s.x0 = value(key, v)?,
        "goal" => s.goal = value(key, v)?,
        "terminal_constraint" => s.terminal_constraint = value(key, v)?,
        "cost.Q" => s.cost.q = Some(value(key, v)?),
        "cost.R" => s.cost.r = Some(value(key, v)?),
        "cost.Q_N" => s.cost.qn = Some(value(key, v)?),
        "robust.form" => s.robust.form = value(key, v)?,
        "robust.alpha" => s.robust.alpha = value(key, v)?,
        "robust.S" => s.robust.s = Some(value(key, v)?),
        "robust.P" => s.robust.p = Some(value(key, v)?),
        "robust.eps" => s.robust.eps = Some(value(key, v)?),
        "robust.stages" => s.robust.stages = Some(value(key, v)?),
        "robust.margin" => s.robust.margin = value(key, v)?,
        "robust.smoothing" => s.robust.smoothing = value(key, v)?,
        "hessian" => s.hessian = value(key, v)?,
        "policy" => s.policy = Some(value(key, v)?),
        "worst_case_samples" => s.worst_case_samples = Some(value(key, v)?),
        "policy_weight" => s.policy_weight = Some(value(key, v)?),
        "noise" => s.noise = value(key, v)?,
        "initial_guess" => s.initial_guess = value(key, v)?,
        other => return Err(format!("`{other}` is not a sweep key")),
    }
    Ok(())
}

fn prepare<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    base: &Scenario,
    point: &Point,
    simulation: Option<&Simulation>,
) -> Result<Prepared<M>, SweepError> {
    let fail = |message: String| SweepError::Point {
        index: point.index,
        point: point.describe(),
        message,
    };
    let mut model = model.clone();
    let mut scenario = base.clone();
    let mut seed = simulation.map(|s| s.seed);
    for (key, v) in &point.values.0 {
        match key {
            Key::Scenario(name) => set_field(&mut scenario, name, v).map_err(fail)?,
            Key::Seed => {
                if simulation.is_none() {
                    return Err(SweepError::SeedWithoutSimulation);
                }
                seed = Some(value("seed", v).map_err(fail)?);
            }
            Key::Param(name) => {
                let x: f64 = value(&key.name(), v).map_err(fail)?;
                model.set_param(name, x).map_err(|e| fail(e.to_string()))?;
            }
        }
    }
    scenario
        .resolve::<NX, NU>(model.model_info())
        .map_err(|e| fail(e.to_string()))?;
    let monte_carlo = match (simulation, seed) {
        (Some(sim), Some(seed)) => {
            if sim.samples == 0 {
                return Err(SimError::NoSamples.into());
            }
            Some(evaluate::monte_carlo_settings(
                &scenario,
                sim.samples,
                seed,
                sim.saturate,
            ))
        }
        _ => None,
    };
    Ok(Prepared {
        model,
        scenario,
        monte_carlo,
    })
}

fn largest(values: &[f64]) -> Option<f64> {
    values.iter().copied().reduce(f64::max)
}

fn solve_prepared<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    point: &Point,
    prepared: &Prepared<M>,
    settings: &Settings,
) -> PointResult {
    let mut result = PointResult {
        index: point.index,
        point: point.values.clone(),
        status: "error".to_string(),
        converged: false,
        iterations: 0,
        objective: f64::NAN,
        gain: Vec::new(),
        max_d_max: None,
        solve_seconds: 0.0,
        monte_carlo: None,
        error: None,
    };
    let solution: TrajectorySolution<NX, NU> =
        match solve_trajectory(&prepared.model, &prepared.scenario, settings, &mut Silent) {
            Ok(s) => s,
            Err(e) => {
                result.error = Some(e.to_string());
                return result;
            }
        };
    result.status = status_name(solution.status);
    result.converged = solution.status.is_success();
    result.iterations = solution.iterations;
    result.objective = solution.objective;
    result.gain = matrix_rows(&solution.gain);
    result.max_d_max = largest(&solution.d_max);
    result.solve_seconds = solution.solve_seconds;
    if let Some(mc) = &prepared.monte_carlo {
        match evaluate::run(&prepared.model, &prepared.scenario, &solution, mc, &|| {}) {
            Ok(evaluation) => {
                let c = &evaluation.comparison;
                result.monte_carlo = Some(MonteCarloSummary {
                    samples: mc.samples,
                    seed: mc.seed,
                    closed_loop: ErrorSummary::of(&c.closed_loop),
                    open_loop: ErrorSummary::of(&c.open_loop),
                    tvlqr: ErrorSummary::of(&c.tvlqr),
                });
            }
            Err(e) => {
                result.status = "error".to_string();
                result.converged = false;
                result.error = Some(format!("Monte Carlo: {e}"));
            }
        }
    }
    result
}

/// Solves one point (as a worker of a distributed sweep does); the same result as the point's
/// row of [`run`].
pub fn solve_point<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    base: &Scenario,
    point: &Point,
    settings: &Settings,
    simulation: Option<&Simulation>,
) -> Result<PointResult, SweepError> {
    let prepared = prepare(model, base, point, simulation)?;
    Ok(solve_prepared(point, &prepared, settings))
}

fn prepare_all<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    base: &Scenario,
    grid: &Grid,
    options: &SweepOptions,
) -> Result<(Vec<Point>, Vec<Prepared<M>>), SweepError> {
    if grid.has_seed() && options.simulation.is_none() {
        return Err(SweepError::SeedWithoutSimulation);
    }
    options.settings.validate()?;
    let points = grid.points()?;
    let prepared = points
        .iter()
        .map(|p| prepare(model, base, p, options.simulation.as_ref()))
        .collect::<Result<Vec<_>, _>>()?;
    Ok((points, prepared))
}

/// Checks every point of `grid` as [`run`] does before its first solve (each value fits its
/// key, the model takes the parameters, the scenario fits the model) and returns the points.
pub fn check<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    base: &Scenario,
    grid: &Grid,
    options: &SweepOptions,
) -> Result<Vec<Point>, SweepError> {
    Ok(prepare_all(model, base, grid, options)?.0)
}

/// Solves every point of `grid`, in parallel; `progress` is called with each finished point
/// (from the worker threads, in any order). Every point is checked before the first solve.
pub fn run<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    base: &Scenario,
    grid: &Grid,
    options: &SweepOptions,
    progress: &(dyn Fn(&PointResult) + Sync),
) -> Result<Vec<PointResult>, SweepError> {
    let (points, prepared) = prepare_all(model, base, grid, options)?;
    let work = || {
        points
            .par_iter()
            .zip(prepared.par_iter())
            .map(|(point, prepared)| {
                let result = solve_prepared(point, prepared, &options.settings);
                progress(&result);
                result
            })
            .collect()
    };
    if options.threads == 0 {
        return Ok(work());
    }
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(options.threads)
        .build()
        .map_err(|e| SweepError::ThreadPool {
            threads: options.threads,
            message: e.to_string(),
        })?;
    Ok(pool.install(work))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(json: serde_json::Value) -> Grid {
        serde_json::from_value(json).unwrap()
    }

    #[test]
    fn points_are_the_cartesian_product_last_axis_fastest() {
        let g = grid(serde_json::json!([
            { "key": "robust.alpha", "values": [1.0, 2.0, 3.0] },
            { "key": "params.m", "values": [0.5, 1.5] },
        ]));
        let points = g.points().unwrap();
        assert_eq!(points.len(), 6);
        let pairs: Vec<(f64, f64)> = points
            .iter()
            .map(|p| {
                (
                    p.values.0[0].1.as_f64().unwrap(),
                    p.values.0[1].1.as_f64().unwrap(),
                )
            })
            .collect();
        assert_eq!(
            pairs,
            [
                (1.0, 0.5),
                (1.0, 1.5),
                (2.0, 0.5),
                (2.0, 1.5),
                (3.0, 0.5),
                (3.0, 1.5)
            ]
        );
        assert!(points.iter().enumerate().all(|(i, p)| p.index == i));
        assert_eq!(Grid::default().points().unwrap().len(), 1);
    }

    #[test]
    fn bad_grids_are_refused() {
        let e = serde_json::from_value::<Grid>(serde_json::json!([
            { "key": "robust.alfa", "values": [1.0] }
        ]))
        .unwrap_err()
        .to_string();
        assert!(e.contains("unknown sweep key `robust.alfa`"), "{e}");
        let empty = grid(serde_json::json!([{ "key": "dt", "values": [] }]));
        assert_eq!(empty.points(), Err(SweepError::EmptyAxis("dt".into())));
        let twice = grid(serde_json::json!([
            { "key": "dt", "values": [0.1] },
            { "key": "dt", "values": [0.2] },
        ]));
        assert_eq!(twice.points(), Err(SweepError::DuplicateAxis("dt".into())));
        let big: Vec<serde_json::Value> = (0..7)
            .map(|i| serde_json::json!({ "key": SCENARIO_KEYS[i], "values": vec![0; 10] }))
            .collect();
        let big = grid(serde_json::Value::Array(big));
        assert_eq!(big.point_count(), Err(SweepError::TooManyPoints));
    }

    #[test]
    fn point_values_round_trip_in_order() {
        let point = Point {
            index: 3,
            values: PointValues(vec![
                (Key::Scenario("x0"), serde_json::json!([0.5, 0.0])),
                (Key::Seed, serde_json::json!(7)),
                (Key::Param("m".into()), serde_json::json!(1.2)),
            ]),
        };
        let text = serde_json::to_string(&point).unwrap();
        assert_eq!(
            text,
            r#"{"index":3,"values":{"x0":[0.5,0.0],"seed":7,"params.m":1.2}}"#
        );
        assert_eq!(serde_json::from_str::<Point>(&text).unwrap(), point);
        assert_eq!(point.describe(), "x0 = [0.5,0.0], seed = 7, params.m = 1.2");
    }

    #[test]
    fn every_scenario_key_sets_its_field() {
        let mut s: Scenario = serde_json::from_value(serde_json::json!({
            "horizon": 10, "dt": 0.1, "x0": [0.0, 0.0], "goal": [1.0, 0.0]
        }))
        .unwrap();
        let values = [
            ("horizon", serde_json::json!(20)),
            ("dt", serde_json::json!(0.05)),
            ("integrator", serde_json::json!("rk4")),
            ("x0", serde_json::json!([0.5, 0.0])),
            ("goal", serde_json::json!([2.0, 0.0])),
            ("terminal_constraint", serde_json::json!(true)),
            ("cost.Q", serde_json::json!([1.0, 2.0])),
            ("cost.R", serde_json::json!([0.5])),
            ("cost.Q_N", serde_json::json!([3.0, 3.0])),
            ("robust.form", serde_json::json!("epigraph")),
            ("robust.alpha", serde_json::json!(4)),
            ("robust.S", serde_json::json!([1.0, 5.5])),
            ("robust.P", serde_json::json!([[1.0, 0.0], [0.0, 2.0]])),
            ("robust.eps", serde_json::json!(0.3)),
            ("robust.stages", serde_json::json!([1, 5])),
            ("robust.margin", serde_json::json!(1.5)),
            ("robust.smoothing", serde_json::json!(0.01)),
            ("hessian", serde_json::json!("exact")),
            ("policy", serde_json::json!("time-varying")),
            ("worst_case_samples", serde_json::json!(3)),
            ("policy_weight", serde_json::json!(0.01)),
            (
                "noise",
                serde_json::json!({ "kind": "gaussian", "variance": [0.1, 0.1] }),
            ),
            (
                "initial_guess",
                serde_json::json!({ "trajectory": "linear" }),
            ),
        ];
        assert_eq!(values.len(), SCENARIO_KEYS.len());
        for (key, v) in &values {
            assert!(SCENARIO_KEYS.contains(key), "{key}");
            set_field(&mut s, key, v).unwrap_or_else(|e| panic!("{key}: {e}"));
        }
        let expected: Scenario = serde_json::from_value(serde_json::json!({
            "horizon": 20, "dt": 0.05, "integrator": "rk4", "x0": [0.5, 0.0], "goal": [2.0, 0.0],
            "terminal_constraint": true,
            "cost": { "Q": [1.0, 2.0], "R": [0.5], "Q_N": [3.0, 3.0] },
            "robust": { "form": "epigraph", "alpha": 4.0, "S": [1.0, 5.5],
                        "P": [[1.0, 0.0], [0.0, 2.0]], "eps": 0.3, "stages": [1, 5],
                        "margin": 1.5, "smoothing": 0.01 },
            "hessian": "exact", "policy": "time-varying", "worst_case_samples": 3,
            "policy_weight": 0.01,
            "noise": { "kind": "gaussian", "variance": [0.1, 0.1] },
            "initial_guess": { "trajectory": "linear" }
        }))
        .unwrap();
        assert_eq!(s, expected);
        let e = set_field(&mut s, "robust.alpha", &serde_json::json!("ten")).unwrap_err();
        assert!(
            e.starts_with("at `robust.alpha`: invalid type: string"),
            "{e}"
        );
    }
}
