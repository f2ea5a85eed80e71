//! The `robust._robust` extension module: the Rust solver behind the `robust` Python package.
//!
//! In: Python objects (a model name or a [`Model`] built from expressions, scenario and settings
//! dicts). Out: [`Solution`] and [`Simulation`] objects with numpy arrays, or a
//! `robust.RobustError` with the library's message. Dicts go through serde
//! (`pythonize`, with `serde_path_to_error` for the key path), so a scenario dict has exactly the
//! fields of a TOML scenario file. Solves run with the GIL released; the optional log is written
//! to Python's `sys.stdout`. Sweeps run on rayon ([`robust_core::sweep`]) or one point at a time
//! (what a distributed worker runs); their results are plain dicts, and a [`Model`] pickles, so
//! both travel between processes.

use numpy::{IntoPyArray, PyArray1, PyArray2};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList, PyTuple, PyType};
use robust_core::expr::{ModelFile, ModelSpec, RuntimeModel};
use robust_core::ipm::{LogWriter, Observer, Settings, Silent};
use robust_core::report::{SimulationReport, status_name};
use robust_core::sim::{self, MonteCarloSettings};
use robust_core::sweep::{
    self as core_sweep, Axis, Grid, Point, PointResult, Simulation as SweepSimulation,
};
use robust_core::transcription::{Scenario, TrajectorySolution, solve_trajectory};
use robust_core::{Model as CoreModel, ModelVisitor};
use serde::de::DeserializeOwned;

pyo3::create_exception!(
    _robust,
    RobustError,
    PyValueError,
    "A bad model, expression, scenario or setting, or a solve the library refused."
);

fn error(message: impl std::fmt::Display) -> PyErr {
    RobustError::new_err(message.to_string())
}

/// A Python object as a `T` through serde; the message names the key path (`robust.form`).
fn from_python<T: DeserializeOwned>(obj: &Bound<'_, PyAny>, what: &str) -> PyResult<T> {
    let mut de = pythonize::Depythonizer::from_object(obj);
    serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        if path == "." {
            error(format!("invalid {what}: {}", e.inner()))
        } else {
            error(format!("invalid {what}: at `{path}`: {}", e.inner()))
        }
    })
}

/// A robot defined by expressions.
#[pyclass(module = "robust", frozen)]
pub struct Model {
    inner: RuntimeModel,
    /// The description it was built from (what pickling sends).
    spec: ModelSpec,
}

#[pymethods]
impl Model {
    /// Builds and compiles the model; see the package's documentation for the fields.
    #[new]
    #[pyo3(signature = (states, dynamics, controls = None, params = None, name = None))]
    fn new(
        py: Python<'_>,
        states: Bound<'_, PyAny>,
        dynamics: Bound<'_, PyAny>,
        controls: Option<Bound<'_, PyAny>>,
        params: Option<Bound<'_, PyAny>>,
        name: Option<String>,
    ) -> PyResult<Self> {
        let fields = PyDict::new(py);
        fields.set_item("states", states)?;
        fields.set_item("dynamics", dynamics)?;
        fields.set_item(
            "controls",
            controls.unwrap_or_else(|| PyList::empty(py).into_any()),
        )?;
        if let Some(params) = params {
            fields.set_item("params", params)?;
        }
        fields.set_item("name", name.unwrap_or_else(|| "model".to_string()))?;
        let file: ModelFile = from_python(fields.as_any(), "model")?;
        let spec = file.spec();
        let inner = RuntimeModel::new(&spec).map_err(error)?;
        Ok(Model { inner, spec })
    }

    /// Pickling: the class and the arguments that build the same model (states and controls
    /// with their bounds, the dynamics' texts, the parameters' defaults, the name).
    fn __reduce__<'py>(
        slf: &Bound<'py, Self>,
    ) -> PyResult<(Bound<'py, PyType>, Bound<'py, PyTuple>)> {
        let py = slf.py();
        let spec = &slf.get().spec;
        let variables = |vars: &[robust_core::expr::Variable]| -> PyResult<Bound<'py, PyDict>> {
            let d = PyDict::new(py);
            for v in vars {
                d.set_item(&v.name, (v.lower, v.upper))?;
            }
            Ok(d)
        };
        let params = PyDict::new(py);
        for p in &spec.params {
            params.set_item(&p.name, p.value)?;
        }
        let args = PyTuple::new(
            py,
            [
                variables(&spec.states)?.into_any(),
                PyList::new(py, &spec.dynamics)?.into_any(),
                variables(&spec.controls)?.into_any(),
                params.into_any(),
                spec.name.clone().into_pyobject(py)?.into_any(),
            ],
        )?;
        Ok((py.get_type::<Model>(), args))
    }

    /// The model's name.
    #[getter]
    fn name(&self) -> &'static str {
        self.inner.info().name
    }

    /// The state names, in order.
    #[getter]
    fn states(&self) -> Vec<&'static str> {
        self.inner.info().states.iter().map(|v| v.name).collect()
    }

    /// The control names, in order.
    #[getter]
    fn controls(&self) -> Vec<&'static str> {
        self.inner.info().controls.iter().map(|v| v.name).collect()
    }

    /// The parameters and their current values.
    #[getter]
    fn params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let out = PyDict::new(py);
        for (p, v) in self.inner.info().params.iter().zip(self.inner.params()) {
            out.set_item(p.name, v)?;
        }
        Ok(out)
    }

    /// The derivative `xdot = f(x, u)` at one point, as a list.
    fn dynamics(&self, x: Vec<f64>, u: Vec<f64>) -> PyResult<Vec<f64>> {
        if x.len() != self.inner.nx() || u.len() != self.inner.nu() {
            return Err(error(format!(
                "dynamics: expected {} states and {} controls, got {} and {}",
                self.inner.nx(),
                self.inner.nu(),
                x.len(),
                u.len()
            )));
        }
        let mut xdot = vec![0.0; x.len()];
        self.inner.program().eval_into(&x, &u, &mut xdot);
        Ok(xdot)
    }

    fn __repr__(&self) -> String {
        format!(
            "Model(name={:?}, states={:?}, controls={:?})",
            self.name(),
            self.states(),
            self.controls()
        )
    }
}

/// The result of a solve.
#[pyclass(module = "robust", frozen, get_all)]
pub struct Solution {
    /// The solver's status, e.g. `"optimal"`.
    status: String,
    /// The final objective.
    objective: f64,
    /// Interior-point iterations.
    iterations: usize,
    /// The feedback gain `W`, shape `(nu, nx)`.
    gain: Py<PyArray2<f64>>,
    /// The states `x_0..x_N`, shape `(N + 1, nx)`.
    states: Py<PyArray2<f64>>,
    /// The controls `u_0..u_{N-1}`, shape `(N, nu)`.
    controls: Py<PyArray2<f64>>,
    /// `d_max,k` per stage, shape `(N,)`.
    d_max: Py<PyArray1<f64>>,
    /// Wall-clock seconds of the solve.
    solve_seconds: f64,
}

#[pymethods]
impl Solution {
    fn __repr__(&self) -> String {
        format!(
            "Solution(status={:?}, objective={}, iterations={})",
            self.status, self.objective, self.iterations
        )
    }
}

/// The result of `simulate`: the solution and the Monte Carlo report.
#[pyclass(module = "robust", frozen, get_all)]
pub struct Simulation {
    /// The solve that was simulated.
    solution: Py<Solution>,
    /// The report as a dict (the JSON report of `robust simulate --json`).
    report: Py<PyAny>,
}

/// The solve's arrays and figures without sizes in the type.
struct Solved {
    status: String,
    objective: f64,
    iterations: usize,
    gain: Vec<Vec<f64>>,
    states: Vec<Vec<f64>>,
    controls: Vec<Vec<f64>>,
    d_max: Vec<f64>,
    solve_seconds: f64,
}

impl Solved {
    fn new<const NX: usize, const NU: usize>(s: &TrajectorySolution<NX, NU>) -> Self {
        Solved {
            status: status_name(s.status),
            objective: s.objective,
            iterations: s.iterations,
            gain: robust_core::report::matrix_rows(&s.gain),
            states: s.states.iter().map(|r| r.to_vec()).collect(),
            controls: s.controls.iter().map(|r| r.to_vec()).collect(),
            d_max: s.d_max.clone(),
            solve_seconds: s.solve_seconds,
        }
    }

    fn into_python(self, py: Python<'_>) -> PyResult<Solution> {
        let matrix = |rows: Vec<Vec<f64>>, cols: usize| -> PyResult<Py<PyArray2<f64>>> {
            let r = rows.len();
            let flat: Vec<f64> = rows.into_iter().flatten().collect();
            let array = numpy::ndarray::Array2::from_shape_vec((r, cols), flat)
                .map_err(|e| error(format!("internal shape error: {e}")))?;
            Ok(array.into_pyarray(py).unbind())
        };
        let nx = self.states.first().map_or(0, Vec::len);
        let nu = self.gain.len();
        Ok(Solution {
            status: self.status,
            objective: self.objective,
            iterations: self.iterations,
            gain: matrix(self.gain, nx)?,
            states: matrix(self.states, nx)?,
            controls: matrix(self.controls, nu)?,
            d_max: self.d_max.into_pyarray(py).unbind(),
            solve_seconds: self.solve_seconds,
        })
    }
}

/// `sys.stdout` as a `Write`: each write takes the GIL (the solve runs without it).
struct PythonStdout;

impl std::io::Write for PythonStdout {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let text = String::from_utf8_lossy(buf).into_owned();
        Python::attach(|py| {
            py.import("sys")
                .and_then(|sys| sys.getattr("stdout"))
                .and_then(|out| out.call_method1("write", (text,)))
                .map(drop)
                .map_err(|e| std::io::Error::other(e.to_string()))
        })?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Everything a solve needs, without the GIL.
struct Job {
    scenario: Scenario,
    settings: Settings,
    params: Vec<(String, f64)>,
    log: bool,
    name: String,
    monte_carlo: Option<MonteCarloSettings>,
}

/// What a job produces.
struct Outcome {
    solved: Solved,
    report: Option<SimulationReport>,
}

impl Job {
    fn run<M: CoreModel<NX, NU>, const NX: usize, const NU: usize>(
        self,
        mut model: M,
    ) -> Result<Outcome, String> {
        for (name, value) in &self.params {
            model.set_param(name, *value).map_err(|e| e.to_string())?;
        }
        let mut silent = Silent;
        let mut log = LogWriter::new(PythonStdout);
        let observer: &mut dyn Observer = if self.log { &mut log } else { &mut silent };
        let solution = solve_trajectory(&model, &self.scenario, &self.settings, observer)
            .map_err(|e| e.to_string())?;
        let report = match &self.monte_carlo {
            Some(settings) => Some(self.evaluate(&model, &solution, settings)?),
            None => None,
        };
        Ok(Outcome {
            solved: Solved::new(&solution),
            report,
        })
    }

    /// TVLQR along the solution and the Monte Carlo of the three policies.
    fn evaluate<M: CoreModel<NX, NU>, const NX: usize, const NU: usize>(
        &self,
        model: &M,
        solution: &TrajectorySolution<NX, NU>,
        settings: &MonteCarloSettings,
    ) -> Result<SimulationReport, String> {
        let evaluation =
            robust_core::evaluate::run(model, &self.scenario, solution, settings, &|| {})
                .map_err(|e| e.to_string())?;
        Ok(SimulationReport::new(
            &self.name,
            model,
            &self.scenario,
            solution,
            settings,
            &evaluation.tvlqr.gains,
            &evaluation.comparison,
        ))
    }
}

impl ModelVisitor for Job {
    type Output = Result<Outcome, String>;

    fn visit<M: CoreModel<NX, NU>, const NX: usize, const NU: usize>(
        self,
        model: M,
    ) -> Self::Output {
        self.run(model)
    }
}

/// The model argument: a registered name or a [`Model`].
enum Target {
    Named(String),
    Expr(RuntimeModel),
}

impl Target {
    fn from_python(obj: &Bound<'_, PyAny>) -> PyResult<Self> {
        if let Ok(name) = obj.extract::<String>() {
            robust_models::find(&name).map_err(error)?;
            return Ok(Target::Named(name));
        }
        match obj.cast::<Model>() {
            Ok(m) => Ok(Target::Expr(m.get().inner.clone())),
            Err(_) => Err(error(
                "model must be a registered name (see robust.models()) or a robust.Model",
            )),
        }
    }

    fn name(&self) -> String {
        match self {
            Target::Named(n) => n.clone(),
            Target::Expr(m) => m.info().name.to_string(),
        }
    }

    fn default_scenario(&self) -> PyResult<Scenario> {
        match self {
            Target::Named(n) => robust_models::scenarios::default_scenario(n).ok_or_else(|| {
                error(format!(
                    "model `{n}` has no default scenario; pass scenario="
                ))
            }),
            Target::Expr(_) => Err(error(
                "a robust.Model has no default scenario; pass scenario=",
            )),
        }
    }

    fn run<T, V: ModelVisitor<Output = Result<T, String>>>(self, job: V) -> Result<T, String> {
        match self {
            Target::Named(n) => robust_models::visit(&n, job).map_err(|e| e.to_string())?,
            Target::Expr(m) => robust_core::expr::visit(m, job).map_err(|e| e.to_string())?,
        }
    }
}

/// The solver settings: the defaults with each `name: value` set by its IPOPT name.
fn settings_from(dict: Option<&Bound<'_, PyDict>>) -> PyResult<Settings> {
    let mut settings = Settings::default();
    for (name, value) in dict.into_iter().flat_map(|d| d.iter()) {
        let name: String = name
            .extract()
            .map_err(|_| error("settings: option names must be strings"))?;
        let text = match value.extract::<bool>() {
            Ok(true) => "yes".to_string(),
            Ok(false) => "no".to_string(),
            Err(_) => value.str()?.to_string(),
        };
        settings.set_option(&name, &text).map_err(error)?;
    }
    settings.validate().map_err(error)?;
    Ok(settings)
}

/// The scenario dict, or the model's default scenario when there is none.
fn scenario_from(target: &Target, scenario: Option<&Bound<'_, PyAny>>) -> PyResult<Scenario> {
    match scenario {
        Some(s) if !s.is_none() => from_python(s, "scenario"),
        _ => target.default_scenario(),
    }
}

fn job(
    target: &Target,
    scenario: Option<&Bound<'_, PyAny>>,
    settings: Option<&Bound<'_, PyDict>>,
    params: Option<&Bound<'_, PyDict>>,
    log: bool,
) -> PyResult<Job> {
    let scenario = scenario_from(target, scenario)?;
    let params = match params {
        Some(p) => p.extract::<Vec<(String, f64)>>().or_else(|_| {
            p.iter()
                .map(|(k, v)| Ok((k.extract::<String>()?, v.extract::<f64>()?)))
                .collect::<PyResult<Vec<_>>>()
                .map_err(|_| error("params must map parameter names to numbers"))
        })?,
        None => Vec::new(),
    };
    Ok(Job {
        scenario,
        settings: settings_from(settings)?,
        params,
        log,
        name: target.name(),
        monte_carlo: None,
    })
}

fn run(py: Python<'_>, target: Target, job: Job) -> PyResult<Outcome> {
    py.detach(move || target.run(job)).map_err(error)
}

/// Solves the robust trajectory problem of `model` (a registered name or a `Model`).
#[pyfunction]
#[pyo3(signature = (model, scenario = None, settings = None, params = None, log = false))]
fn solve(
    py: Python<'_>,
    model: &Bound<'_, PyAny>,
    scenario: Option<&Bound<'_, PyAny>>,
    settings: Option<&Bound<'_, PyDict>>,
    params: Option<&Bound<'_, PyDict>>,
    log: bool,
) -> PyResult<Solution> {
    let target = Target::from_python(model)?;
    let job = job(&target, scenario, settings, params, log)?;
    run(py, target, job)?.solved.into_python(py)
}

/// Solves, then runs the seeded Monte Carlo of the closed loop against open loop and TVLQR.
#[pyfunction]
#[pyo3(signature = (model, scenario = None, settings = None, params = None, samples = 12, seed = 0, saturate = false, log = false))]
#[allow(clippy::too_many_arguments)]
fn simulate(
    py: Python<'_>,
    model: &Bound<'_, PyAny>,
    scenario: Option<&Bound<'_, PyAny>>,
    settings: Option<&Bound<'_, PyDict>>,
    params: Option<&Bound<'_, PyDict>>,
    samples: usize,
    seed: u64,
    saturate: bool,
    log: bool,
) -> PyResult<Simulation> {
    if samples == 0 {
        return Err(error(sim::SimError::NoSamples));
    }
    let target = Target::from_python(model)?;
    let mut job = job(&target, scenario, settings, params, log)?;
    job.monte_carlo = Some(robust_core::evaluate::monte_carlo_settings(
        &job.scenario,
        samples,
        seed,
        saturate,
    ));
    let outcome = run(py, target, job)?;
    let report = outcome
        .report
        .ok_or_else(|| error("internal: the simulation produced no report"))?;
    let report = pythonize::pythonize(py, &report).map_err(|e| error(e.to_string()))?;
    Ok(Simulation {
        solution: Py::new(py, outcome.solved.into_python(py)?)?,
        report: report.unbind(),
    })
}

/// A sweep's grid from a dict `{key: [values]}`, in the dict's order.
fn grid_from(grid: Option<&Bound<'_, PyAny>>) -> PyResult<Grid> {
    let Some(grid) = grid.filter(|g| !g.is_none()) else {
        return Ok(Grid::default());
    };
    let dict = grid
        .cast::<PyDict>()
        .map_err(|_| error("grid must be a dict from sweep key to a list of values"))?;
    let mut axes = Vec::new();
    for (key, values) in dict.iter() {
        let key: String = key
            .extract()
            .map_err(|_| error("grid: keys must be strings such as \"robust.alpha\""))?;
        let key: core_sweep::Key = key.parse().map_err(error)?;
        let values: Vec<serde_json::Value> = from_python(&values, &format!("grid `{key}`"))?;
        axes.push(Axis { key, values });
    }
    Ok(Grid { axes })
}

/// The simulation of a sweep: `None`, `True` (the defaults) or a dict of `samples`, `seed`,
/// `saturate`.
fn simulation_from(simulate: Option<&Bound<'_, PyAny>>) -> PyResult<Option<SweepSimulation>> {
    match simulate {
        None => Ok(None),
        Some(s) if s.is_none() => Ok(None),
        Some(s) => match s.extract::<bool>() {
            Ok(true) => Ok(Some(SweepSimulation::default())),
            Ok(false) => Ok(None),
            Err(_) => from_python(s, "simulate").map(Some),
        },
    }
}

/// A result as a plain dict (picklable: strings, numbers, lists, dicts, `None`).
fn result_to_python<'py>(py: Python<'py>, result: &PointResult) -> PyResult<Bound<'py, PyAny>> {
    pythonize::pythonize(py, result).map_err(|e| error(e.to_string()))
}

/// Everything a sweep needs, without the GIL.
struct SweepJob {
    scenario: Scenario,
    grid: Grid,
    options: core_sweep::SweepOptions,
    /// Only check the points (every one set up, none solved) and return them.
    check_only: bool,
    /// `Some`: solve this point alone.
    point: Option<Point>,
}

/// What a sweep job produces: the points it checked, or the results.
enum SweepOutput {
    Points(Vec<Point>),
    Results(Vec<PointResult>),
}

impl ModelVisitor for SweepJob {
    type Output = Result<SweepOutput, String>;

    fn visit<M: CoreModel<NX, NU>, const NX: usize, const NU: usize>(
        self,
        model: M,
    ) -> Self::Output {
        let text = |e: core_sweep::SweepError| e.to_string();
        if let Some(point) = &self.point {
            let result = core_sweep::solve_point(
                &model,
                &self.scenario,
                point,
                &self.options.settings,
                self.options.simulation.as_ref(),
            )
            .map_err(text)?;
            return Ok(SweepOutput::Results(vec![result]));
        }
        if self.check_only {
            let points = core_sweep::check(&model, &self.scenario, &self.grid, &self.options)
                .map_err(text)?;
            return Ok(SweepOutput::Points(points));
        }
        core_sweep::run(&model, &self.scenario, &self.grid, &self.options, &|_| {})
            .map(SweepOutput::Results)
            .map_err(text)
    }
}

fn sweep_job(
    target: &Target,
    scenario: Option<&Bound<'_, PyAny>>,
    grid: Option<&Bound<'_, PyAny>>,
    settings: Option<&Bound<'_, PyDict>>,
    simulate: Option<&Bound<'_, PyAny>>,
    threads: usize,
) -> PyResult<SweepJob> {
    Ok(SweepJob {
        scenario: scenario_from(target, scenario)?,
        grid: grid_from(grid)?,
        options: core_sweep::SweepOptions {
            settings: settings_from(settings)?,
            simulation: simulation_from(simulate)?,
            threads,
        },
        check_only: false,
        point: None,
    })
}

/// Solves `model` at every point of `grid` on rayon's threads (the GIL released); a list of
/// result dicts in grid order.
#[pyfunction]
#[pyo3(signature = (model, scenario = None, grid = None, settings = None, simulate = None, threads = 0))]
fn sweep<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyAny>,
    scenario: Option<&Bound<'py, PyAny>>,
    grid: Option<&Bound<'py, PyAny>>,
    settings: Option<&Bound<'py, PyDict>>,
    simulate: Option<&Bound<'py, PyAny>>,
    threads: usize,
) -> PyResult<Vec<Bound<'py, PyAny>>> {
    let target = Target::from_python(model)?;
    let job = sweep_job(&target, scenario, grid, settings, simulate, threads)?;
    match py.detach(move || target.run(job)).map_err(error)? {
        SweepOutput::Results(results) => results.iter().map(|r| result_to_python(py, r)).collect(),
        SweepOutput::Points(_) => Err(error("internal: the sweep returned no results")),
    }
}

/// Checks every point of a sweep as [`sweep`] does before it solves, and returns the points
/// as dicts (`index`, `values`) for [`sweep_point`].
#[pyfunction]
#[pyo3(signature = (model, scenario = None, grid = None, settings = None, simulate = None))]
fn sweep_points<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyAny>,
    scenario: Option<&Bound<'py, PyAny>>,
    grid: Option<&Bound<'py, PyAny>>,
    settings: Option<&Bound<'py, PyDict>>,
    simulate: Option<&Bound<'py, PyAny>>,
) -> PyResult<Vec<Bound<'py, PyAny>>> {
    let target = Target::from_python(model)?;
    let mut job = sweep_job(&target, scenario, grid, settings, simulate, 0)?;
    job.check_only = true;
    match py.detach(move || target.run(job)).map_err(error)? {
        SweepOutput::Points(points) => points
            .iter()
            .map(|p| pythonize::pythonize(py, p).map_err(|e| error(e.to_string())))
            .collect(),
        SweepOutput::Results(_) => Err(error("internal: the check returned no points")),
    }
}

/// Solves one point of a sweep (a dict from [`sweep_points`]); the same dict as its row of
/// [`sweep`].
#[pyfunction]
#[pyo3(signature = (model, point, scenario = None, settings = None, simulate = None))]
fn sweep_point<'py>(
    py: Python<'py>,
    model: &Bound<'py, PyAny>,
    point: &Bound<'py, PyAny>,
    scenario: Option<&Bound<'py, PyAny>>,
    settings: Option<&Bound<'py, PyDict>>,
    simulate: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyAny>> {
    let target = Target::from_python(model)?;
    let mut job = sweep_job(&target, scenario, None, settings, simulate, 0)?;
    job.point = Some(from_python(point, "point")?);
    match py.detach(move || target.run(job)).map_err(error)? {
        SweepOutput::Results(results) => match results.first() {
            Some(r) => result_to_python(py, r),
            None => Err(error("internal: the point returned no result")),
        },
        SweepOutput::Points(_) => Err(error("internal: the point returned no result")),
    }
}

/// The registered robots: name, sizes, states, controls and parameters.
#[pyfunction]
fn models(py: Python<'_>) -> PyResult<Vec<Bound<'_, PyDict>>> {
    robust_models::all()
        .iter()
        .map(|entry| {
            let d = PyDict::new(py);
            d.set_item("name", entry.name)?;
            d.set_item("nx", entry.nx)?;
            d.set_item("nu", entry.nu)?;
            let names = |vars: &[robust_core::VarInfo]| -> Vec<&'static str> {
                vars.iter().map(|v| v.name).collect()
            };
            d.set_item("states", names(entry.info.states))?;
            d.set_item("controls", names(entry.info.controls))?;
            let params = PyDict::new(py);
            for p in entry.info.params {
                params.set_item(p.name, p.default)?;
            }
            d.set_item("params", params)?;
            d.set_item("doc", entry.info.doc)?;
            Ok(d)
        })
        .collect()
}

/// The sizes `(nx, nu)` a `Model` may have.
#[pyfunction]
fn supported_sizes() -> Vec<(usize, usize)> {
    robust_core::expr::SUPPORTED_SIZES.to_vec()
}

/// The extension module.
#[pymodule]
fn _robust(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Model>()?;
    m.add_class::<Solution>()?;
    m.add_class::<Simulation>()?;
    m.add_function(wrap_pyfunction!(solve, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(sweep, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_points, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_point, m)?)?;
    m.add_function(wrap_pyfunction!(models, m)?)?;
    m.add_function(wrap_pyfunction!(supported_sizes, m)?)?;
    m.add("RobustError", m.py().get_type::<RobustError>())?;
    Ok(())
}
