//! Figures and JSON reports: files written, readable, with the documented field names, and
//! typed errors for paths that cannot be written.

use nalgebra::{Matrix2, SMatrix};
use robust_core::derivatives::{Discretization, Integrator};
use robust_core::lqr::{LqrWeights, tvlqr};
use robust_core::model::Model;
use robust_core::plot::{self, FigureData, PlotError};
use robust_core::report::{
    PolicyReport, ReportError, RobustReport, SimulationReport, SolveReport, StageMatrices,
    matrix_rows, rows,
};
use robust_core::sim::{Comparison, MonteCarloSettings, NoiseModel, Saturation, compare};
use robust_models::Pendulum;
use std::collections::BTreeSet;
use std::path::PathBuf;

const N: usize = 120;
const DT: f64 = 1.0 / 30.0;
const U_MAX: f64 = 1.7;

fn disc() -> Discretization {
    Discretization {
        integrator: Integrator::Euler,
        dt: DT,
    }
}

/// A fresh, empty folder for one test's files.
fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("robust-figures-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A swing-up-like nominal: energy pumping `u = sat(k omega (E* - E))` simulated without noise.
fn swing_up() -> (Vec<[f64; 2]>, Vec<[f64; 1]>) {
    let model = Pendulum::default();
    let (m, l, g) = (model.m, model.l, model.g);
    let target = 2.0 * m * g * l;
    let mut states = vec![[0.05, 0.0]];
    let mut controls = Vec::new();
    for _ in 0..N {
        let [theta, omega] = *states.last().unwrap();
        let energy = 0.5 * m * l * l * omega * omega + m * g * l * (1.0 - theta.cos());
        let push = if omega == 0.0 { 1.0 } else { omega };
        let u = (2.0 * push * (target - energy)).clamp(-U_MAX, U_MAX);
        controls.push([u]);
        states.push(disc().step(&model, states.last().unwrap(), &[u]));
    }
    (states, controls)
}

struct Evaluation {
    states: Vec<[f64; 2]>,
    controls: Vec<[f64; 1]>,
    w: SMatrix<f64, 1, 2>,
    gains: Vec<SMatrix<f64, 1, 2>>,
    comparison: Comparison<2, 1>,
    settings: MonteCarloSettings,
}

fn evaluate() -> Evaluation {
    let (states, controls) = swing_up();
    let model = Pendulum::default();
    let weights = LqrWeights::<2, 1> {
        q: Matrix2::new(1.0, 0.0, 0.0, 0.1),
        r: SMatrix::from_element(0.1),
        q_n: Matrix2::new(1.0, 0.0, 0.0, 0.1),
    };
    let gains = tvlqr(&model, &disc(), &states, &controls, &weights)
        .unwrap()
        .gains;
    let w = SMatrix::<f64, 1, 2>::new(-2.47, -0.73);
    let settings = MonteCarloSettings {
        samples: 12,
        seed: 0,
        noise: NoiseModel::paper_pendulum(),
        saturation: Saturation::Bounds {
            lower: vec![-U_MAX],
            upper: vec![U_MAX],
        },
        ..MonteCarloSettings::default()
    };
    let comparison = compare(
        &model,
        &disc(),
        &states,
        &controls,
        &w,
        &gains,
        &settings,
        &|| {},
    )
    .unwrap();
    Evaluation {
        states,
        controls,
        w,
        gains,
        comparison,
        settings,
    }
}

fn figure_data(e: &Evaluation) -> FigureData {
    FigureData::new(
        Pendulum::info(),
        DT,
        &e.states,
        &e.controls,
        &e.w,
        &e.gains,
        &e.comparison,
        e.settings.samples,
    )
    .with_control_bounds(&[-U_MAX], &[U_MAX])
}

/// Width and height from a decoded PNG, after reading every frame byte.
fn decode_png(path: &PathBuf) -> (u32, u32) {
    let file = std::fs::File::open(path).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    // A blank image would mean nothing was drawn.
    assert!(
        buf.chunks(3).any(|px| px != [255, 255, 255]),
        "{} is blank",
        path.display()
    );
    (info.width, info.height)
}

/// Every element closed, in order: a light well-formedness check of the SVG's tag structure.
fn check_xml_nesting(text: &str) -> Result<(), String> {
    let mut open: Vec<&str> = Vec::new();
    let mut rest = text;
    while let Some(start) = rest.find('<') {
        let end = rest[start..].find('>').ok_or("unterminated tag")? + start;
        let tag = &rest[start + 1..end];
        rest = &rest[end + 1..];
        if tag.starts_with('?') || tag.starts_with('!') || tag.ends_with('/') {
            continue;
        }
        if let Some(name) = tag.strip_prefix('/') {
            match open.pop() {
                Some(top) if top == name.trim() => {}
                top => return Err(format!("</{name}> closes {top:?}")),
            }
        } else {
            let name = tag.split_whitespace().next().ok_or("empty tag")?;
            open.push(name);
        }
    }
    if open.is_empty() {
        Ok(())
    } else {
        Err(format!("unclosed {open:?}"))
    }
}

#[test]
fn xml_nesting_check_rejects_broken_text() {
    assert!(check_xml_nesting("<svg a=\"1\"><g><path d=\"M0\"/></g></svg>").is_ok());
    assert!(check_xml_nesting("<svg><g></svg>").is_err());
    assert!(check_xml_nesting("<svg><g>").is_err());
}

#[test]
fn figures_are_written_as_png_and_svg() {
    let e = evaluate();
    let data = figure_data(&e);
    // Set ROBUST_FIGURE_DIR to keep the figures (e.g. to look at them).
    let dir = std::env::var_os("ROBUST_FIGURE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| scratch("all"));
    let written = plot::write_all(&data, &dir).unwrap();
    let names: BTreeSet<String> = written
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    let expected: BTreeSet<String> = ["state_space", "controls", "errors"]
        .iter()
        .flat_map(|n| [format!("{n}.svg"), format!("{n}.png")])
        .collect();
    assert_eq!(names, expected);
    for path in &written {
        let size = std::fs::metadata(path).unwrap().len();
        assert!(size > 1000, "{} has only {size} bytes", path.display());
        match path.extension().and_then(|e| e.to_str()) {
            Some("png") => {
                let (w, h) = decode_png(path);
                assert_eq!(w, 1200);
                assert!(h >= 800, "{h}");
            }
            _ => {
                let text = std::fs::read_to_string(path).unwrap();
                assert!(text.trim_start().starts_with("<svg"), "{}", path.display());
                assert!(text.trim_end().ends_with("</svg>"));
                assert_eq!(text.matches("<svg").count(), text.matches("</svg>").count());
                if let Err(e) = check_xml_nesting(&text) {
                    panic!("{} is not well nested: {e}", path.display());
                }
                assert!(text.contains("<text"));
            }
        }
    }
    // Axis labels carry the model's units; legends name the three policies.
    let svg = |n: &str| std::fs::read_to_string(dir.join(n)).unwrap();
    let state_space = svg("state_space.svg");
    for label in [
        "theta [rad]",
        "omega [rad/s]",
        "nominal",
        "open loop",
        "closed loop (W)",
    ] {
        assert!(state_space.contains(label), "state space lacks {label:?}");
    }
    let controls = svg("controls.svg");
    for label in ["torque [N m]", "time [s]", "TVLQR", "W theta", "bounds"] {
        assert!(controls.contains(label), "controls lack {label:?}");
    }
    let errors = svg("errors.svg");
    for label in [
        "|error theta| [rad]",
        "|error omega| [rad/s]",
        "TVLQR",
        "open loop",
    ] {
        assert!(errors.contains(label), "errors lack {label:?}");
    }
    if std::env::var_os("ROBUST_FIGURE_DIR").is_none() {
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

/// A closed loop that diverged to values near the largest float (a gain of an unconverged solve
/// on a long horizon) still gives its figures, with the nominal trajectory in them.
#[test]
fn figures_of_a_diverged_closed_loop_are_written() {
    let e = evaluate();
    let mut data = figure_data(&e);
    for run in &mut data.closed_loop_states {
        for (k, x) in run.iter_mut().enumerate() {
            x[0] = if k % 2 == 0 { 1.7e308 } else { -1.7e308 };
        }
    }
    for run in &mut data.closed_loop_controls {
        for (k, u) in run.iter_mut().enumerate() {
            u[0] = if k % 2 == 0 { 1.7e308 } else { -1.7e308 };
        }
    }
    let dir = scratch("diverged");
    let written = plot::write_all(&data, &dir).unwrap();
    assert_eq!(written.len(), 6);
    let controls = std::fs::read_to_string(dir.join("controls.svg")).unwrap();
    assert!(controls.contains("nominal torque"));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A policy class other than the constant gain is named in every legend that shows the closed
/// loop, and the constant gain's default label is gone.
#[test]
fn legends_name_the_policy_class() {
    let e = evaluate();
    let data = figure_data(&e).with_closed_loop_label("closed loop (mlp:4)");
    let dir = scratch("legend_label");
    plot::write_all(&data, &dir).unwrap();
    for name in ["state_space.svg", "controls.svg", "errors.svg"] {
        let text = std::fs::read_to_string(dir.join(name)).unwrap();
        assert!(
            text.contains("closed loop (mlp:4)"),
            "{name} lacks the label"
        );
        assert!(!text.contains("closed loop (W)"), "{name} still says W");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn unwritable_or_unsupported_figure_paths_give_typed_errors() {
    let e = evaluate();
    let data = figure_data(&e);
    let dir = scratch("errors");
    let file = dir.join("plain-file");
    std::fs::write(&file, "not a folder").unwrap();

    let under_file = file.join("state_space.png");
    assert!(matches!(
        plot::state_space(&data, &under_file),
        Err(PlotError::Io { path, .. }) if path == under_file
    ));
    assert!(matches!(
        plot::error_statistics(&data, file.join("errors.svg")),
        Err(PlotError::Io { .. })
    ));
    assert!(matches!(
        plot::write_all(&data, file.join("sub")),
        Err(PlotError::Io { .. })
    ));
    assert!(matches!(
        plot::controls(&data, dir.join("controls.jpg")),
        Err(PlotError::UnsupportedFormat(_))
    ));
    assert!(!dir.join("controls.jpg").exists());

    let mut broken = data.clone();
    broken.nominal_states.pop();
    assert!(matches!(
        plot::state_space(&broken, dir.join("x.svg")),
        Err(PlotError::InvalidData(_))
    ));
    let mut broken = data;
    broken.gain[0].push(1.0);
    let err = plot::controls(&broken, dir.join("x.png")).unwrap_err();
    assert!(err.to_string().contains("gains"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn solve_report(eps: Option<Vec<f64>>, s: StageMatrices) -> SolveReport {
    let (states, controls) = swing_up();
    SolveReport {
        model: "Pendulum".into(),
        parameters: [("m", 1.0), ("l", 0.5), ("b", 0.1), ("g", 9.81)]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect(),
        horizon: N,
        dt: DT,
        alpha: 10.0,
        robust: RobustReport {
            form: "objective".into(),
            s,
            p: matrix_rows(&Matrix2::<f64>::identity()),
            eps,
            margin: None,
            smoothing: None,
        },
        status: "optimal".into(),
        iterations: 24,
        start_iterations: None,
        traces: None,
        margins: None,
        policy: None,
        objective: 2468.1723,
        gain: matrix_rows(&SMatrix::<f64, 1, 2>::new(2.4714, -7.2821)),
        states: rows(&states),
        controls: rows(&controls),
        d_max: vec![0.5; N],
        solve_seconds: 0.05,
        linear_solver: "faer".into(),
    }
}

fn keys(v: &serde_json::Value) -> BTreeSet<String> {
    v.as_object().unwrap().keys().cloned().collect()
}

fn set(names: &[&str]) -> BTreeSet<String> {
    names.iter().map(|s| s.to_string()).collect()
}

#[test]
fn solve_report_has_the_documented_fields() {
    let dir = scratch("solve-report");
    let path = dir.join("report.json");
    let constant = StageMatrices::Constant(vec![vec![1.0, 0.0], vec![0.0, 5.5]]);
    let report = solve_report(None, constant);
    report.write_json(&path).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(
        keys(&v),
        set(&[
            "model",
            "parameters",
            "horizon",
            "dt",
            "alpha",
            "robust",
            "status",
            "iterations",
            "objective",
            "gain",
            "states",
            "controls",
            "d_max",
            "solve_seconds",
            "linear_solver"
        ])
    );
    assert_eq!(keys(&v["robust"]), set(&["form", "S", "P"]));
    assert_eq!(v["status"], "optimal");
    assert_eq!(v["parameters"]["g"], 9.81);
    assert_eq!(v["gain"], serde_json::json!([[2.4714, -7.2821]]));
    assert_eq!(v["states"].as_array().unwrap().len(), N + 1);
    assert_eq!(v["controls"].as_array().unwrap().len(), N);
    assert_eq!(v["d_max"].as_array().unwrap().len(), N);
    assert_eq!(
        v["robust"]["S"],
        serde_json::json!([[1.0, 0.0], [0.0, 5.5]])
    );
    assert_eq!(SolveReport::read_json(&path).unwrap(), report);

    // Constraint form: eps appears, S may be given per stage.
    let per_stage = StageMatrices::PerStage(vec![vec![vec![1.0, 0.0], vec![0.0, 5.5]]; N]);
    let report = solve_report(Some(vec![0.1; N]), per_stage);
    report.write_json(&path).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(keys(&v["robust"]), set(&["form", "S", "P", "eps"]));
    assert_eq!(v["robust"]["S"].as_array().unwrap().len(), N);
    assert_eq!(SolveReport::read_json(&path).unwrap(), report);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn simulation_report_has_statistics_per_step_for_each_policy() {
    let e = evaluate();
    let report = SimulationReport {
        model: "Pendulum".into(),
        parameters: Default::default(),
        horizon: N,
        dt: DT,
        settings: e.settings.clone(),
        gain: matrix_rows(&e.w),
        policy: None,
        tvlqr_gains: e.gains.iter().map(matrix_rows).collect(),
        closed_loop: PolicyReport::from(&e.comparison.closed_loop),
        open_loop: PolicyReport::from(&e.comparison.open_loop),
        tvlqr: PolicyReport::from(&e.comparison.tvlqr),
        status: "optimal".into(),
        iterations: 24,
        start_iterations: None,
        tvlqr_tuned: None,
    };
    let dir = scratch("sim-report");
    let path = dir.join("simulate.json");
    report.write_json(&path).unwrap();
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(
        keys(&v),
        set(&[
            "model",
            "parameters",
            "horizon",
            "dt",
            "settings",
            "gain",
            "tvlqr_gains",
            "closed_loop",
            "open_loop",
            "tvlqr",
            "status",
            "iterations"
        ])
    );
    for policy in ["closed_loop", "open_loop", "tvlqr"] {
        let stats = &v[policy]["statistics"];
        assert_eq!(keys(stats), set(&["count", "norm", "states"]));
        assert_eq!(
            keys(&stats["norm"]),
            set(&["mean", "std", "q05", "q25", "q50", "q75", "q95"])
        );
        assert_eq!(stats["norm"]["mean"].as_array().unwrap().len(), N + 1);
        assert_eq!(stats["states"].as_array().unwrap().len(), 2);
        assert_eq!(v[policy]["diverged"], 0);
    }
    assert_eq!(v["settings"]["noise"]["kind"], "uniform");
    assert_eq!(v["settings"]["samples"], 12);
    assert_eq!(SimulationReport::read_json(&path).unwrap(), report);

    // An unwritable path is a typed error naming the path.
    let bad = dir.join("missing-folder").join("simulate.json");
    match report.write_json(&bad) {
        Err(ReportError::Io { path, .. }) => assert_eq!(path, bad),
        other => panic!("expected an I/O error, got {other:?}"),
    }
    let msg = report.write_json(&bad).unwrap_err().to_string();
    assert!(msg.contains("missing-folder"), "{msg}");
    assert!(matches!(
        SolveReport::read_json(dir.join("nothing.json")),
        Err(ReportError::Io { .. })
    ));
    std::fs::write(dir.join("garbage.json"), "{ not json").unwrap();
    assert!(matches!(
        SolveReport::read_json(dir.join("garbage.json")),
        Err(ReportError::Json(_))
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `xdot = A x + B u` with 4 states and 2 controls (one unbounded, one without unit).
#[derive(Debug, Clone)]
struct Coupled;

static COUPLED_INFO: robust_core::model::ModelInfo = robust_core::model::ModelInfo {
    name: "Coupled",
    doc: "Two coupled carts.",
    states: &[
        var("p1", "m"),
        var("v1", "m/s"),
        var("p2", "m"),
        var("v2", "m/s"),
    ],
    controls: &[var("f1", "N"), var("ratio", "")],
    params: &[],
};

const fn var(name: &'static str, unit: &'static str) -> robust_core::model::VarInfo {
    robust_core::model::VarInfo {
        name,
        unit,
        lower: f64::NEG_INFINITY,
        upper: f64::INFINITY,
    }
}

impl Model<4, 2> for Coupled {
    fn info() -> &'static robust_core::model::ModelInfo {
        &COUPLED_INFO
    }
    fn params(&self) -> Vec<f64> {
        Vec::new()
    }
    fn set_param(&mut self, name: &str, _: f64) -> Result<(), robust_core::model::ModelError> {
        Err(robust_core::model::unknown_parameter(Self::info(), name))
    }
    fn dynamics<D: robust_core::model::Scalar>(&self, x: &[D; 4], u: &[D; 2]) -> [D; 4] {
        [
            x[1],
            (x[2] - x[0]) * 2.0 + u[0],
            x[3],
            (x[0] - x[2]) * 2.0 + u[1] * 0.5,
        ]
    }
}

#[test]
fn figures_work_for_four_states_and_two_controls() {
    let n = 60;
    let controls: Vec<[f64; 2]> = (0..n)
        .map(|k| [(k as f64 * 0.1).sin(), (k as f64 * 0.05).cos()])
        .collect();
    let mut states = vec![[0.1, 0.0, -0.1, 0.0]];
    for u in &controls {
        states.push(disc().step(&Coupled, states.last().unwrap(), u));
    }
    let gains = tvlqr(
        &Coupled,
        &disc(),
        &states,
        &controls,
        &LqrWeights::default(),
    )
    .unwrap()
    .gains;
    let w = SMatrix::<f64, 2, 4>::from_row_slice(&[-1.0, -1.5, 0.2, 0.0, 0.1, 0.0, -1.0, -1.2]);
    let settings = MonteCarloSettings {
        samples: 8,
        noise: NoiseModel::Gaussian {
            variance: vec![1e-4, 1e-3, 1e-4, 1e-3],
        },
        ..MonteCarloSettings::default()
    };
    let comparison = compare(
        &Coupled,
        &disc(),
        &states,
        &controls,
        &w,
        &gains,
        &settings,
        &|| {},
    )
    .unwrap();
    let data = FigureData::new(
        Coupled::info(),
        DT,
        &states,
        &controls,
        &w,
        &gains,
        &comparison,
        8,
    );
    let keep = std::env::var_os("ROBUST_FIGURE_DIR").map(|d| PathBuf::from(d).join("coupled"));
    let dir = keep.clone().unwrap_or_else(|| scratch("coupled"));
    let written = plot::write_all(&data, &dir).unwrap();
    assert_eq!(written.len(), 6);
    let (_, h) = decode_png(&dir.join("errors.png"));
    assert!(h > 4 * 400, "one panel per state: height {h}");
    let controls_svg = std::fs::read_to_string(dir.join("controls.svg")).unwrap();
    // Entry labels name control and state; a unitless control divides nothing.
    for label in [
        "W f1, p1 [N/m]",
        "W f1, v1 [N/(m/s)]",
        "W ratio, p2 [1/m]",
        "nominal ratio",
    ] {
        assert!(controls_svg.contains(label), "controls lack {label:?}");
    }
    assert!(!controls_svg.contains("bounds"), "no bounds to draw");
    if keep.is_none() {
        std::fs::remove_dir_all(&dir).unwrap();
    }

    // Inconsistent statistics are rejected, not drawn.
    let mut broken = data;
    broken.tvlqr.states[2].q95.pop();
    assert!(matches!(
        plot::error_statistics(&broken, std::env::temp_dir().join("never-written.svg")),
        Err(PlotError::InvalidData(_))
    ));
}
