//! Figures of a closed-loop evaluation, as SVG or PNG, with no system libraries.
//!
//! In: a [`FigureData`] (built from a nominal trajectory, the gain `W`, the TVLQR gains and a
//! [`Comparison`] by [`FigureData::new`], or filled by hand). Out: the paper's three figures,
//! written by [`state_space`], [`controls`] and [`error_statistics`] (format from the file
//! extension, `.svg` or `.png`) or all at once by [`write_all`]:
//!
//! * the state-space trajectory (first two states) with the nominal, closed-loop and open-loop
//!   samples (figure 2 of the paper);
//! * the nominal controls with the closed-loop controls, and the constant gain `W` against the
//!   TVLQR gains `K_k` over time (figure 3);
//! * the tracking-error statistics over time, mean +- one standard deviation per state, for
//!   closed loop, open loop and TVLQR (figure 4).
//!
//! For comparisons of more policies than these three, [`curves`] draws a [`CurveFigure`] (one
//! curve per policy over time, in panels) and [`bars`] a [`BarFigure`] (grouped bars).
//!
//! Text is rendered with the bundled DejaVu Sans font (`assets/`), registered with plotters'
//! `ab_glyph` backend, so nothing links fontconfig or freetype.

use crate::model::{ModelInfo, VarInfo};
use crate::report::{matrix_rows, rows};
use crate::sim::{Comparison, ErrorStatistics, Series};
use nalgebra::SMatrix;
use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, register_font};
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use thiserror::Error;

/// Errors from drawing a figure.
#[derive(Debug, Error)]
pub enum PlotError {
    /// The file (or its folder) could not be created.
    #[error("cannot write the figure {path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The extension is neither `.svg` nor `.png`.
    #[error("unsupported figure format for {0}: use .svg or .png")]
    UnsupportedFormat(PathBuf),
    /// The figure data are inconsistent (lengths, too few states).
    #[error("invalid figure data: {0}")]
    InvalidData(String),
    /// The bundled font could not be loaded.
    #[error("the bundled font could not be registered")]
    Font,
    /// The drawing backend failed.
    #[error("drawing {path} failed: {message}")]
    Draw {
        /// The path.
        path: PathBuf,
        /// The backend's message.
        message: String,
    },
}

/// Name, unit and bounds of one state or control, for axis labels.
#[derive(Debug, Clone, PartialEq)]
pub struct VarLabel {
    /// Name, e.g. `"theta"`.
    pub name: String,
    /// Unit, e.g. `"rad"` (may be empty).
    pub unit: String,
    /// Lower bound (`-inf` when unbounded).
    pub lower: f64,
    /// Upper bound (`+inf` when unbounded).
    pub upper: f64,
}

impl From<&VarInfo> for VarLabel {
    fn from(v: &VarInfo) -> Self {
        Self {
            name: v.name.to_string(),
            unit: v.unit.to_string(),
            lower: v.lower,
            upper: v.upper,
        }
    }
}

impl VarLabel {
    /// `"name [unit]"`, or the bare name without a unit.
    pub fn axis(&self) -> String {
        with_unit(&self.name, &self.unit)
    }
}

fn with_unit(text: &str, unit: &str) -> String {
    if unit.is_empty() {
        text.to_string()
    } else {
        format!("{text} [{unit}]")
    }
}

/// Everything the three figures show, in plain vectors.
#[derive(Debug, Clone, PartialEq)]
pub struct FigureData {
    /// The model's name (in titles).
    pub model: String,
    /// The time step in seconds.
    pub dt: f64,
    /// The states' labels.
    pub states: Vec<VarLabel>,
    /// The controls' labels.
    pub controls: Vec<VarLabel>,
    /// The nominal states `x_0 .. x_N`.
    pub nominal_states: Vec<Vec<f64>>,
    /// The nominal controls `u_0 .. u_{N-1}`.
    pub nominal_controls: Vec<Vec<f64>>,
    /// The constant gain `W` (`nu` rows of `nx`).
    pub gain: Vec<Vec<f64>>,
    /// The TVLQR gains `K_k` (`N` matrices of `nu` rows of `nx`); may be empty.
    pub tvlqr_gains: Vec<Vec<Vec<f64>>>,
    /// States of the kept closed-loop rollouts.
    pub closed_loop_states: Vec<Vec<Vec<f64>>>,
    /// Controls applied in the kept closed-loop rollouts.
    pub closed_loop_controls: Vec<Vec<Vec<f64>>>,
    /// States of the kept open-loop rollouts.
    pub open_loop_states: Vec<Vec<Vec<f64>>>,
    /// Number of Monte Carlo samples behind the statistics (in titles).
    pub samples: usize,
    /// Error statistics of the closed loop with `W`.
    pub closed_loop: ErrorStatistics,
    /// Error statistics of the open loop.
    pub open_loop: ErrorStatistics,
    /// Error statistics of TVLQR.
    pub tvlqr: ErrorStatistics,
    /// The closed loop's name in the legends: `closed loop (W)` from [`FigureData::new`];
    /// [`FigureData::with_closed_loop_label`] names another policy class.
    pub closed_loop_label: String,
}

impl FigureData {
    /// Collect the figure data of a [`Comparison`] run on the nominal `(states, controls)`.
    pub fn new<const NX: usize, const NU: usize>(
        info: &ModelInfo,
        dt: f64,
        states: &[[f64; NX]],
        controls: &[[f64; NU]],
        gain: &SMatrix<f64, NU, NX>,
        tvlqr_gains: &[SMatrix<f64, NU, NX>],
        comparison: &Comparison<NX, NU>,
        samples: usize,
    ) -> Self {
        let kept = |m: &crate::sim::MonteCarlo<NX, NU>| -> Vec<Vec<Vec<f64>>> {
            m.samples.iter().map(|r| rows(&r.states)).collect()
        };
        Self {
            model: info.name.to_string(),
            dt,
            states: info.states.iter().map(VarLabel::from).collect(),
            controls: info.controls.iter().map(VarLabel::from).collect(),
            nominal_states: rows(states),
            nominal_controls: rows(controls),
            gain: matrix_rows(gain),
            tvlqr_gains: tvlqr_gains.iter().map(matrix_rows).collect(),
            closed_loop_states: kept(&comparison.closed_loop),
            closed_loop_controls: comparison
                .closed_loop
                .samples
                .iter()
                .map(|r| rows(&r.controls))
                .collect(),
            open_loop_states: kept(&comparison.open_loop),
            samples,
            closed_loop: comparison.closed_loop.statistics.clone(),
            open_loop: comparison.open_loop.statistics.clone(),
            tvlqr: comparison.tvlqr.statistics.clone(),
            closed_loop_label: "closed loop (W)".to_string(),
        }
    }

    /// Name the closed loop in the legends, e.g. `closed loop (mlp:4)` for a policy class
    /// other than the constant gain.
    pub fn with_closed_loop_label(mut self, label: impl Into<String>) -> Self {
        self.closed_loop_label = label.into();
        self
    }

    /// Replace the control bounds drawn in the controls figure (a scenario's limits, when the
    /// model itself has none). Extra entries are ignored.
    pub fn with_control_bounds(mut self, lower: &[f64], upper: &[f64]) -> Self {
        for ((c, lo), hi) in self.controls.iter_mut().zip(lower).zip(upper) {
            c.lower = *lo;
            c.upper = *hi;
        }
        self
    }

    fn validate(&self) -> Result<(), PlotError> {
        let nx = self.states.len();
        let nu = self.controls.len();
        let bad = |m: &str| Err(PlotError::InvalidData(m.to_string()));
        if nx == 0 || nu == 0 {
            return bad("the model needs at least one state and one control");
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return bad("the time step must be positive and finite");
        }
        if self.nominal_controls.is_empty()
            || self.nominal_states.len() != self.nominal_controls.len() + 1
        {
            return bad("the nominal trajectory needs N >= 1 controls and N + 1 states");
        }
        if self.nominal_states.iter().any(|x| x.len() != nx)
            || self
                .closed_loop_states
                .iter()
                .flatten()
                .any(|x| x.len() != nx)
            || self
                .open_loop_states
                .iter()
                .flatten()
                .any(|x| x.len() != nx)
        {
            return bad("every state row needs one entry per state");
        }
        if self.nominal_controls.iter().any(|u| u.len() != nu)
            || self
                .closed_loop_controls
                .iter()
                .flatten()
                .any(|u| u.len() != nu)
        {
            return bad("every control row needs one entry per control");
        }
        let gain_ok = |g: &Vec<Vec<f64>>| g.len() == nu && g.iter().all(|r| r.len() == nx);
        if !gain_ok(&self.gain) || !self.tvlqr_gains.iter().all(gain_ok) {
            return bad("gains need nu rows of nx entries");
        }
        for s in [&self.closed_loop, &self.open_loop, &self.tvlqr] {
            if s.states.len() != nx {
                return bad("the error statistics need one series per state");
            }
            for series in std::iter::once(&s.norm).chain(&s.states) {
                let len = series.mean.len();
                let columns = [
                    &series.std,
                    &series.q05,
                    &series.q25,
                    &series.q50,
                    &series.q75,
                    &series.q95,
                ];
                if columns.iter().any(|c| c.len() != len) {
                    return bad("every statistic of a series needs one value per step");
                }
            }
        }
        Ok(())
    }
}

/// Register the bundled font once per process.
fn ensure_font() -> Result<(), PlotError> {
    static FONT: OnceLock<bool> = OnceLock::new();
    let ok = *FONT.get_or_init(|| {
        register_font(
            FONT_FAMILY,
            FontStyle::Normal,
            include_bytes!("../assets/DejaVuSans.ttf"),
        )
        .is_ok()
    });
    if ok { Ok(()) } else { Err(PlotError::Font) }
}

const FONT_FAMILY: &str = "sans-serif";
// Sized for a figure shown at full text width; still legible at column width.
const TITLE_SIZE: u32 = 34;
const DESC_SIZE: u32 = 30;
const LABEL_SIZE: u32 = 26;
const LEGEND_SIZE: u32 = 26;
const LEGEND_ROW: u32 = 38;
const WIDTH: u32 = 1200;

// Colours of the paper's figures: nominal green, closed loop blue, open loop red; TVLQR orange.
const NOMINAL: RGBColor = RGBColor(0, 140, 60);
const CLOSED: RGBColor = RGBColor(31, 100, 200);
const OPEN: RGBColor = RGBColor(214, 39, 40);
const LQR: RGBColor = RGBColor(235, 140, 0);
const BOUND: RGBColor = RGBColor(110, 110, 110);
// Ten distinguishable colours for gain entries and multiple controls.
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 100, 200),
    RGBColor(214, 39, 40),
    RGBColor(0, 140, 60),
    RGBColor(230, 130, 0),
    RGBColor(140, 80, 180),
    RGBColor(90, 90, 90),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(188, 189, 34),
];

type DrawResult = Result<(), String>;
type Points = Vec<(f64, f64)>;

/// One figure, drawable on any plotters backend.
trait Draw {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult;
}

/// Render `figure` into `path` (SVG or PNG by extension) at `size` pixels.
fn render(path: &Path, size: (u32, u32), figure: &impl Draw) -> Result<(), PlotError> {
    ensure_font()?;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let draw_error = |message: String| PlotError::Draw {
        path: path.to_path_buf(),
        message,
    };
    let svg = match ext.as_deref() {
        Some("svg") => true,
        Some("png") => false,
        _ => return Err(PlotError::UnsupportedFormat(path.to_path_buf())),
    };
    // Create the file first: an unwritable path is an I/O error, not a drawing error.
    std::fs::File::create(path).map_err(|source| PlotError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    if svg {
        let root = SVGBackend::new(path, size).into_drawing_area();
        figure.draw(&root).map_err(draw_error)?;
        root.present().map_err(|e| draw_error(e.to_string()))
    } else {
        let root = BitMapBackend::new(path, size).into_drawing_area();
        figure.draw(&root).map_err(draw_error)?;
        root.present().map_err(|e| draw_error(e.to_string()))
    }
}

/// Smallest and largest finite value, padded by 5 % (a unit-wide range when flat or empty).
///
/// The ends stay within a quarter of `f64::MAX` (values beyond are clipped), so the span is
/// finite even for a diverged simulation: plotters' tick placement never ends on an infinite
/// span.
fn padded_range(values: impl IntoIterator<Item = f64>) -> Range<f64> {
    const LIMIT: f64 = f64::MAX / 4.0;
    let (lo, hi) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if lo > hi {
        return -1.0..1.0;
    }
    let (lo, hi) = (lo.clamp(-LIMIT, LIMIT), hi.clamp(-LIMIT, LIMIT));
    let span = hi - lo;
    if span <= 1e-12 * (1.0 + lo.abs().max(hi.abs())) {
        let half = 0.5 * (1.0 + lo.abs() * 0.1);
        return (lo - half)..(hi + half);
    }
    (lo - 0.05 * span)..(hi + 0.05 * span)
}

/// Tick labels without trailing zeros: `2`, `-0.5`, `0.25`.
fn tick(v: &f64) -> String {
    let s = format!("{v:.3}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" {
        "0".to_string()
    } else {
        s.to_string()
    }
}

fn err<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

fn font(size: u32) -> TextStyle<'static> {
    (FONT_FAMILY, size).into_font().into()
}

/// Finite points only: a diverged sample's NaN must not reach the backend.
fn finite_points(points: impl Iterator<Item = (f64, f64)>) -> Points {
    points
        .filter(|(x, y)| x.is_finite() && y.is_finite())
        .collect()
}

/// A chart with both axes in `f64`, as [`axes`] builds it.
type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The finite `points` without those that fall on the same pixel of `chart` as the point kept
/// before them. Backends draw between whole pixels, so the path drawn is the same; a long
/// trajectory that holds still (100,000 stages at the top) draws a few segments instead of
/// one per stage, which would otherwise take seconds for each figure.
fn on_pixels<DB: DrawingBackend>(
    chart: &Chart<'_, DB>,
    points: impl IntoIterator<Item = (f64, f64)>,
) -> Points {
    let mut last = None;
    let mut kept = Vec::new();
    for p in points {
        if !(p.0.is_finite() && p.1.is_finite()) {
            continue;
        }
        let pixel = Some(chart.backend_coord(&p));
        if pixel != last {
            last = pixel;
            kept.push(p);
        }
    }
    kept
}

/// Points per piece of a polyline in [`polyline`].
const POLYLINE_PIECE: usize = 64;

/// Draws the polyline through `points` (see [`on_pixels`]) on `chart` in pieces of
/// [`POLYLINE_PIECE`] points, each piece starting where the one before ends. A thick line is
/// filled as one polygon, and a polygon of 100,000 vertices that crosses itself (a long noisy
/// rollout) costs the scanline fill seconds. Measured on the figures of a 100,000-stage
/// pendulum whose rollouts wander: 9 s in one piece, 6.4 s in pieces of 512, 5.6 s of 16 to
/// 64, 7.7 s segment by segment.
fn polyline<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    points: impl IntoIterator<Item = (f64, f64)>,
    style: ShapeStyle,
) -> DrawResult {
    let points = on_pixels(chart, points);
    let mut start = 0;
    loop {
        let end = (start + POLYLINE_PIECE).min(points.len());
        chart
            .draw_series(LineSeries::new(points[start..end].iter().copied(), style))
            .map_err(err)?;
        if end == points.len() {
            return Ok(());
        }
        start = end - 1;
    }
}

/// One legend entry: a line sample (solid or dashed) and its label.
struct Entry {
    label: String,
    style: ShapeStyle,
    dashed: bool,
}

impl Entry {
    fn solid(label: impl Into<String>, style: ShapeStyle) -> Self {
        Self {
            label: label.into(),
            style,
            dashed: false,
        }
    }

    fn dashed(label: impl Into<String>, style: ShapeStyle) -> Self {
        Self {
            label: label.into(),
            style,
            dashed: true,
        }
    }
}

const SAMPLE_W: i32 = 40;
const ENTRY_GAP: i32 = 36;

/// Lay the entries out in rows that fit `width` pixels; returns the rows of entry indices.
fn legend_rows<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[Entry],
    width: i32,
) -> Result<Vec<Vec<(usize, i32)>>, String> {
    let mut rows: Vec<Vec<(usize, i32)>> = vec![Vec::new()];
    let mut x = 0;
    for (i, e) in entries.iter().enumerate() {
        let (tw, _) = area
            .estimate_text_size(&e.label, &font(LEGEND_SIZE))
            .map_err(err)?;
        let w = SAMPLE_W + 10 + tw as i32;
        if x > 0 && x + w > width {
            rows.push(Vec::new());
            x = 0;
        }
        if let Some(row) = rows.last_mut() {
            row.push((i, w));
        }
        x += w + ENTRY_GAP;
    }
    Ok(rows)
}

/// Split a strip off the top of `area` for the legend, draw the entries centred in rows, and
/// return the rest of the area. Legends outside the plot never hide data.
fn with_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[Entry],
) -> Result<DrawingArea<DB, Shift>, String> {
    let (width, _) = area.dim_in_pixel();
    let rows = legend_rows(area, entries, width as i32 - 40)?;
    let (strip, rest) = area.split_vertically(rows.len() as u32 * LEGEND_ROW + 8);
    let text = font(LEGEND_SIZE).pos(Pos::new(HPos::Left, VPos::Center));
    for (r, row) in rows.iter().enumerate() {
        let total: i32 =
            row.iter().map(|(_, w)| w).sum::<i32>() + ENTRY_GAP * (row.len() as i32 - 1).max(0);
        let mut x = (width as i32 - total) / 2;
        let y = r as i32 * LEGEND_ROW as i32 + LEGEND_ROW as i32 / 2 + 4;
        for &(i, w) in row {
            let e = &entries[i];
            if e.dashed {
                for (a, b) in [(0, 15), (25, SAMPLE_W)] {
                    strip
                        .draw(&PathElement::new(vec![(x + a, y), (x + b, y)], e.style))
                        .map_err(err)?;
                }
            } else {
                strip
                    .draw(&PathElement::new(vec![(x, y), (x + SAMPLE_W, y)], e.style))
                    .map_err(err)?;
            }
            strip
                .draw(&Text::new(
                    e.label.clone(),
                    (x + SAMPLE_W + 10, y),
                    text.clone(),
                ))
                .map_err(err)?;
            x += w + ENTRY_GAP;
        }
    }
    Ok(rest)
}

/// A chart on `area` with the common axis styling.
fn axes<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    x: Range<f64>,
    y: Range<f64>,
    x_desc: &str,
    y_desc: &str,
) -> Result<Chart<'a, DB>, String> {
    let mut chart = ChartBuilder::on(area)
        .margin(18)
        .x_label_area_size(75)
        .y_label_area_size(105)
        .build_cartesian_2d(x, y)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(font(LABEL_SIZE))
        .axis_desc_style(font(DESC_SIZE))
        .x_labels(10)
        .y_labels(7)
        .x_label_formatter(&tick)
        .y_label_formatter(&tick)
        .light_line_style(TRANSPARENT)
        .bold_line_style(BLACK.mix(0.08))
        .axis_style(BLACK.mix(0.8).stroke_width(2))
        .draw()
        .map_err(err)?;
    Ok(chart)
}

fn title<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    text: &str,
) -> Result<DrawingArea<DB, Shift>, String> {
    root.fill(&WHITE).map_err(err)?;
    root.margin(8, 0, 0, 0)
        .titled(text, font(TITLE_SIZE))
        .map_err(err)
}

struct StateSpace<'a>(&'a FigureData);

impl Draw for StateSpace<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let d = self.0;
        // With one state, plot it against time instead.
        let time = d.states.len() < 2;
        let pick = |k: usize, x: &Vec<f64>| {
            if time {
                (k as f64 * d.dt, x[0])
            } else {
                (x[0], x[1])
            }
        };
        let curves = |set: &Vec<Vec<Vec<f64>>>| -> Vec<Points> {
            set.iter()
                .map(|r| finite_points(r.iter().enumerate().map(|(k, x)| pick(k, x))))
                .collect()
        };
        let nominal = finite_points(d.nominal_states.iter().enumerate().map(|(k, x)| pick(k, x)));
        let open = curves(&d.open_loop_states);
        let closed = curves(&d.closed_loop_states);
        let all = || {
            nominal
                .iter()
                .chain(open.iter().flatten())
                .chain(closed.iter().flatten())
        };
        let xr = padded_range(all().map(|p| p.0));
        let yr = padded_range(all().map(|p| p.1));
        let (x_desc, y_desc) = if time {
            ("time [s]".to_string(), d.states[0].axis())
        } else {
            (d.states[0].axis(), d.states[1].axis())
        };
        let open_style = OPEN.mix(0.55).stroke_width(2);
        let closed_style = CLOSED.mix(0.65).stroke_width(2);
        let nominal_style = NOMINAL.stroke_width(5);
        let mut entries = vec![Entry::solid("nominal", nominal_style)];
        if !closed.is_empty() {
            entries.push(Entry::solid(d.closed_loop_label.as_str(), closed_style));
        }
        if !open.is_empty() {
            entries.push(Entry::solid("open loop", open_style));
        }
        let root = title(
            root,
            &format!(
                "{}: state space, {} rollouts",
                d.model,
                d.closed_loop_states.len()
            ),
        )?;
        let area = with_legend(&root, &entries)?;
        let mut chart = axes(&area, xr, yr, &x_desc, &y_desc)?;
        for (set, style) in [(&open, open_style), (&closed, closed_style)] {
            for pts in set {
                polyline(&mut chart, pts.iter().copied(), style)?;
            }
        }
        polyline(&mut chart, nominal.iter().copied(), nominal_style)?;
        // Start (black) and end (green) of the nominal trajectory.
        if let (Some(first), Some(last)) = (nominal.first(), nominal.last()) {
            chart
                .draw_series([
                    Circle::new(*first, 8, BLACK.filled()),
                    Circle::new(*last, 8, NOMINAL.filled()),
                ])
                .map_err(err)?;
        }
        Ok(())
    }
}

struct Controls<'a>(&'a FigureData);

impl Draw for Controls<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let d = self.0;
        let root = title(root, &format!("{}: controls and feedback gains", d.model))?;
        let (top, bottom) = root.split_vertically(root.dim_in_pixel().1 / 2);
        let n = d.nominal_controls.len();
        let t_end = n as f64 * d.dt;
        let single = d.controls.len() == 1;

        // Top: nominal controls, the controls the closed loop applied, finite bounds.
        let mut values: Vec<f64> = d.nominal_controls.iter().flatten().copied().collect();
        values.extend(d.closed_loop_controls.iter().flatten().flatten().copied());
        let bounded = |b: f64| b.is_finite();
        for c in &d.controls {
            values.extend([c.lower, c.upper].into_iter().filter(|b| bounded(*b)));
        }
        let shared_unit = d.controls.iter().all(|c| c.unit == d.controls[0].unit);
        let y_desc = if single {
            d.controls[0].axis()
        } else if shared_unit {
            with_unit("control", &d.controls[0].unit)
        } else {
            "control".to_string()
        };
        // One colour per control; the applied controls are a light shade of it.
        let closed = CLOSED.mix(0.35).stroke_width(2);
        let applied = |j: usize| {
            if single {
                closed
            } else {
                PALETTE[j % PALETTE.len()].mix(0.3).stroke_width(2)
            }
        };
        let bound_style = BOUND.stroke_width(2);
        let color = |j: usize| {
            if single {
                NOMINAL
            } else {
                PALETTE[j % PALETTE.len()]
            }
        };
        let mut entries: Vec<Entry> = d
            .controls
            .iter()
            .enumerate()
            .map(|(j, c)| Entry::solid(format!("nominal {}", c.name), color(j).stroke_width(5)))
            .collect();
        if !d.closed_loop_controls.is_empty() {
            let label = if single {
                format!("{}, applied", d.closed_loop_label)
            } else {
                format!("{}, applied (light)", d.closed_loop_label)
            };
            entries.push(Entry::solid(label, closed));
        }
        if d.controls
            .iter()
            .any(|c| bounded(c.lower) || bounded(c.upper))
        {
            entries.push(Entry::dashed("bounds", bound_style));
        }
        let area = with_legend(&top, &entries)?;
        let mut chart = axes(&area, 0.0..t_end, padded_range(values), "time [s]", &y_desc)?;
        for (j, c) in d.controls.iter().enumerate() {
            for r in &d.closed_loop_controls {
                let pts = r.iter().enumerate().map(|(k, u)| (k as f64 * d.dt, u[j]));
                polyline(&mut chart, pts, applied(j))?;
            }
            let pts = d
                .nominal_controls
                .iter()
                .enumerate()
                .map(|(k, u)| (k as f64 * d.dt, u[j]));
            polyline(&mut chart, pts, color(j).stroke_width(5))?;
            for bound in [c.lower, c.upper].into_iter().filter(|b| bounded(*b)) {
                chart
                    .draw_series(DashedLineSeries::new(
                        [(0.0, bound), (t_end, bound)],
                        14,
                        10,
                        bound_style,
                    ))
                    .map_err(err)?;
            }
        }

        // Bottom: each entry of W (dashed, constant) against the same entry of K_k (solid).
        let mut values: Vec<f64> = d.gain.iter().flatten().copied().collect();
        values.extend(d.tvlqr_gains.iter().flatten().flatten().copied());
        let nx = d.states.len();
        let mut entries = Vec::new();
        let mut lines = Vec::new();
        for (j, c) in d.controls.iter().enumerate() {
            for (i, s) in d.states.iter().enumerate() {
                let color = PALETTE[(j * nx + i) % PALETTE.len()];
                let entry = if single {
                    s.name.clone()
                } else {
                    format!("{}, {}", c.name, s.name)
                };
                // Compound denominators get parentheses: N m/rad, N m/(rad/s).
                let den = if s.unit.contains(['/', ' ']) {
                    format!("({})", s.unit)
                } else {
                    s.unit.clone()
                };
                let unit = match (c.unit.is_empty(), s.unit.is_empty()) {
                    (false, false) => format!(" [{}/{den}]", c.unit),
                    (false, true) => format!(" [{}]", c.unit),
                    (true, false) => format!(" [1/{den}]"),
                    (true, true) => String::new(),
                };
                let dashed = color.stroke_width(4);
                let solid = color.mix(0.85).stroke_width(3);
                entries.push(Entry::dashed(format!("W {entry}{unit}"), dashed));
                if !d.tvlqr_gains.is_empty() {
                    entries.push(Entry::solid(format!("TVLQR K_k {entry}"), solid));
                }
                lines.push((j, i, dashed, solid));
            }
        }
        let area = with_legend(&bottom, &entries)?;
        let mut chart = axes(
            &area,
            0.0..t_end,
            padded_range(values),
            "time [s]",
            "feedback gain",
        )?;
        for (j, i, dashed, solid) in lines {
            chart
                .draw_series(DashedLineSeries::new(
                    [(0.0, d.gain[j][i]), (t_end, d.gain[j][i])],
                    16,
                    10,
                    dashed,
                ))
                .map_err(err)?;
            if !d.tvlqr_gains.is_empty() {
                let pts = d
                    .tvlqr_gains
                    .iter()
                    .enumerate()
                    .map(|(k, g)| (k as f64 * d.dt, g[j][i]));
                polyline(&mut chart, pts, solid)?;
            }
        }
        Ok(())
    }
}

struct Errors<'a>(&'a FigureData);

impl Draw for Errors<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let d = self.0;
        let root = title(
            root,
            &format!(
                "{}: tracking error, mean \u{b1} std over {} samples",
                d.model, d.samples
            ),
        )?;
        let policies: [(&ErrorStatistics, RGBColor, &str); 3] = [
            (&d.open_loop, OPEN, "open loop"),
            (&d.tvlqr, LQR, "TVLQR"),
            (&d.closed_loop, CLOSED, d.closed_loop_label.as_str()),
        ];
        let entries: Vec<Entry> = policies
            .iter()
            .map(|(_, color, label)| Entry::solid(*label, color.stroke_width(4)))
            .collect();
        let root = with_legend(&root, &entries)?;
        let panels = root.split_evenly((d.states.len(), 1));
        let steps = d.nominal_states.len();
        let t_end = (steps - 1) as f64 * d.dt;
        for (i, (panel, s)) in panels.iter().zip(&d.states).enumerate() {
            // Bands are clipped at zero: the error is a magnitude.
            let band = |series: &Series| -> (Points, Points) {
                let lower = (0..series.mean.len())
                    .map(|k| (k as f64 * d.dt, (series.mean[k] - series.std[k]).max(0.0)));
                let upper = (0..series.mean.len())
                    .map(|k| (k as f64 * d.dt, series.mean[k] + series.std[k]));
                (finite_points(lower), finite_points(upper))
            };
            let top = policies
                .iter()
                .flat_map(|(stats, _, _)| band(&stats.states[i]).1.into_iter().map(|p| p.1))
                .fold(0.0_f64, f64::max);
            let y_top = if top > 0.0 { top * 1.05 } else { 1.0 };
            let y_desc = with_unit(&format!("|error {}|", s.name), &s.unit);
            let mut chart = axes(panel, 0.0..t_end, 0.0..y_top, "time [s]", &y_desc)?;
            for (stats, color, _) in policies {
                let series = &stats.states[i];
                let (lower, upper) = band(series);
                let outline = on_pixels(
                    &chart,
                    upper.iter().copied().chain(lower.iter().rev().copied()),
                );
                if outline.len() > 2 {
                    chart
                        .draw_series(std::iter::once(Polygon::new(
                            outline,
                            color.mix(0.18).filled(),
                        )))
                        .map_err(err)?;
                }
            }
            // Means on top of all bands.
            for (stats, color, _) in policies {
                let mean = stats.states[i]
                    .mean
                    .iter()
                    .enumerate()
                    .map(|(k, m)| (k as f64 * d.dt, *m));
                polyline(&mut chart, mean, color.stroke_width(4))?;
            }
        }
        Ok(())
    }
}

/// Draw the state-space figure (nominal, closed-loop and open-loop rollouts) into `path`.
pub fn state_space(data: &FigureData, path: impl AsRef<Path>) -> Result<(), PlotError> {
    data.validate()?;
    render(path.as_ref(), (WIDTH, 950), &StateSpace(data))
}

/// Draw the controls and gains figure (nominal and closed-loop controls; `W` against the
/// TVLQR gains over time) into `path`.
pub fn controls(data: &FigureData, path: impl AsRef<Path>) -> Result<(), PlotError> {
    data.validate()?;
    // The gain legend has two entries per entry of W: give it room beyond three rows.
    let entries = 2 * data.states.len() * data.controls.len();
    let extra = entries.div_ceil(3).saturating_sub(3) as u32 * LEGEND_ROW;
    render(path.as_ref(), (WIDTH, 1250 + extra), &Controls(data))
}

/// Draw the error-statistics figure (one panel per state, mean +- std bands for closed loop,
/// open loop and TVLQR) into `path`.
pub fn error_statistics(data: &FigureData, path: impl AsRef<Path>) -> Result<(), PlotError> {
    data.validate()?;
    let height = 140 + 420 * data.states.len() as u32;
    render(path.as_ref(), (WIDTH, height), &Errors(data))
}

/// Write the three figures into `dir` (created if missing) as `state_space`, `controls` and
/// `errors`, each in SVG and PNG. Returns the paths written.
pub fn write_all(data: &FigureData, dir: impl AsRef<Path>) -> Result<Vec<PathBuf>, PlotError> {
    let dir = dir.as_ref();
    std::fs::create_dir_all(dir).map_err(|source| PlotError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut written = Vec::new();
    for ext in ["svg", "png"] {
        let path = dir.join(format!("state_space.{ext}"));
        state_space(data, &path)?;
        written.push(path);
        let path = dir.join(format!("controls.{ext}"));
        controls(data, &path)?;
        written.push(path);
        let path = dir.join(format!("errors.{ext}"));
        error_statistics(data, &path)?;
        written.push(path);
    }
    Ok(written)
}

/// Curves of several policies over time, in one or more panels with a shared legend: e.g. the
/// mean error of one state per policy, without and with saturation.
#[derive(Debug, Clone, PartialEq)]
pub struct CurveFigure {
    /// The title above all panels.
    pub title: String,
    /// The time step in seconds (step `k` is drawn at `k * dt`).
    pub dt: f64,
    /// The label of the vertical axis.
    pub y_desc: String,
    /// One legend label per curve; curve `i` of every panel gets colour `i`.
    pub labels: Vec<String>,
    /// Each panel: its title and one series per label (values per step, NaN where missing).
    pub panels: Vec<(String, Vec<Vec<f64>>)>,
}

/// A grouped bar chart: one group of bars per category, one bar per series.
#[derive(Debug, Clone, PartialEq)]
pub struct BarFigure {
    /// The title.
    pub title: String,
    /// The label of the vertical axis.
    pub y_desc: String,
    /// The categories along the horizontal axis (`\n` breaks a label into lines).
    pub categories: Vec<String>,
    /// Each series: its legend label and one value per category (NaN draws no bar).
    pub series: Vec<(String, Vec<f64>)>,
}

struct Curves<'a>(&'a CurveFigure);

impl Draw for Curves<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let f = self.0;
        let color = |i: usize| PALETTE[i % PALETTE.len()];
        let entries: Vec<Entry> = f
            .labels
            .iter()
            .enumerate()
            .map(|(i, l)| Entry::solid(l.clone(), color(i).stroke_width(4)))
            .collect();
        let root = title(root, &f.title)?;
        let root = with_legend(&root, &entries)?;
        let steps = f
            .panels
            .iter()
            .flat_map(|(_, s)| s.iter().map(Vec::len))
            .max()
            .unwrap_or(1);
        let t_end = (steps.max(2) - 1) as f64 * f.dt;
        let top = f
            .panels
            .iter()
            .flat_map(|(_, s)| s.iter().flatten().copied())
            .filter(|v| v.is_finite())
            .fold(0.0_f64, f64::max);
        let y_top = if top > 0.0 { top * 1.05 } else { 1.0 };
        for (area, (name, series)) in root.split_evenly((f.panels.len(), 1)).iter().zip(&f.panels) {
            let area = area.titled(name, font(DESC_SIZE)).map_err(err)?;
            let mut chart = axes(&area, 0.0..t_end, 0.0..y_top, "time [s]", &f.y_desc)?;
            for (i, values) in series.iter().enumerate() {
                let pts = values
                    .iter()
                    .enumerate()
                    .map(|(k, v)| (k as f64 * f.dt, *v));
                polyline(&mut chart, pts, color(i).stroke_width(4))?;
            }
        }
        Ok(())
    }
}

struct Bars<'a>(&'a BarFigure);

impl Draw for Bars<'_> {
    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> DrawResult {
        let f = self.0;
        let color = |i: usize| PALETTE[i % PALETTE.len()];
        let entries: Vec<Entry> = f
            .series
            .iter()
            .enumerate()
            .map(|(i, (l, _))| Entry::solid(l.clone(), color(i).stroke_width(14)))
            .collect();
        let full = root;
        let root = title(root, &f.title)?;
        let root = with_legend(&root, &entries)?;
        // Room below the axis for category labels of up to three lines.
        let lines = f
            .categories
            .iter()
            .map(|c| c.lines().count())
            .max()
            .unwrap_or(1) as u32;
        let (plot_area, _) = root.split_vertically(root.dim_in_pixel().1 - lines * 32);
        let n = f.categories.len() as f64;
        let top = f
            .series
            .iter()
            .flat_map(|(_, v)| v.iter().copied())
            .filter(|v| v.is_finite())
            .fold(0.0_f64, f64::max);
        let y_top = if top > 0.0 { top * 1.12 } else { 1.0 };
        let mut chart = ChartBuilder::on(&plot_area)
            .margin(18)
            .x_label_area_size(10)
            .y_label_area_size(105)
            .build_cartesian_2d(0.0..n, 0.0..y_top)
            .map_err(err)?;
        chart
            .configure_mesh()
            .disable_x_mesh()
            .disable_x_axis()
            .y_desc(f.y_desc.as_str())
            .label_style(font(LABEL_SIZE))
            .axis_desc_style(font(DESC_SIZE))
            .y_labels(7)
            .y_label_formatter(&tick)
            .light_line_style(TRANSPARENT)
            .bold_line_style(BLACK.mix(0.08))
            .axis_style(BLACK.mix(0.8).stroke_width(2))
            .draw()
            .map_err(err)?;
        let groups = f.series.len().max(1) as f64;
        let width = 0.8 / groups;
        let value_style = font(LABEL_SIZE - 4).pos(Pos::new(HPos::Center, VPos::Bottom));
        for (s, (_, values)) in f.series.iter().enumerate() {
            for (c, v) in values.iter().enumerate() {
                if !v.is_finite() || c >= f.categories.len() {
                    continue;
                }
                let x0 = c as f64 + 0.1 + s as f64 * width;
                chart
                    .draw_series(std::iter::once(Rectangle::new(
                        [(x0, 0.0), (x0 + width * 0.92, *v)],
                        color(s).filled(),
                    )))
                    .map_err(err)?;
                chart
                    .draw_series(std::iter::once(Text::new(
                        format!("{v:.2}"),
                        (x0 + width * 0.46, *v),
                        value_style.clone(),
                    )))
                    .map_err(err)?;
            }
        }
        // Category names under the axis, in backend pixels on the whole figure.
        let label_style = font(LABEL_SIZE).pos(Pos::new(HPos::Center, VPos::Top));
        for (c, name) in f.categories.iter().enumerate() {
            let (x, y) = chart.backend_coord(&(c as f64 + 0.5, 0.0));
            for (line, text) in name.lines().enumerate() {
                full.draw(&Text::new(
                    text.to_string(),
                    (x, y + 12 + line as i32 * 30),
                    label_style.clone(),
                ))
                .map_err(err)?;
            }
        }
        Ok(())
    }
}

/// Draw a [`CurveFigure`] into `path` (SVG or PNG by extension).
pub fn curves(figure: &CurveFigure, path: impl AsRef<Path>) -> Result<(), PlotError> {
    let bad = |m: &str| Err(PlotError::InvalidData(m.to_string()));
    if !(figure.dt.is_finite() && figure.dt > 0.0) {
        return bad("the time step must be positive and finite");
    }
    if figure.panels.is_empty() || figure.labels.is_empty() {
        return bad("a curve figure needs at least one panel and one label");
    }
    if figure
        .panels
        .iter()
        .any(|(_, s)| s.len() != figure.labels.len())
    {
        return bad("every panel needs one series per label");
    }
    let legend_rows = figure.labels.len().div_ceil(3) as u32;
    let height = 120 + legend_rows * LEGEND_ROW + 520 * figure.panels.len() as u32;
    render(path.as_ref(), (WIDTH, height), &Curves(figure))
}

/// Draw a [`BarFigure`] into `path` (SVG or PNG by extension).
pub fn bars(figure: &BarFigure, path: impl AsRef<Path>) -> Result<(), PlotError> {
    if figure.categories.is_empty() || figure.series.is_empty() {
        return Err(PlotError::InvalidData(
            "a bar chart needs at least one category and one series".to_string(),
        ));
    }
    if figure
        .series
        .iter()
        .any(|(_, v)| v.len() != figure.categories.len())
    {
        return Err(PlotError::InvalidData(
            "every series needs one value per category".to_string(),
        ));
    }
    render(path.as_ref(), (WIDTH, 800), &Bars(figure))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A point that lands on the pixel of the point kept before it is dropped, and so is a
    /// non-finite one; every change of pixel is kept, the last point's included.
    #[test]
    fn on_pixels_keeps_one_point_per_pixel_change() {
        let mut buffer = vec![0u8; 200 * 100 * 3];
        let root = BitMapBackend::with_buffer(&mut buffer, (200, 100)).into_drawing_area();
        let chart = ChartBuilder::on(&root)
            .build_cartesian_2d(0.0..1.0, 0.0..1.0)
            .unwrap();
        // A hold: a thousand points within a millionth of each other, one NaN among them.
        let mut hold: Vec<(f64, f64)> = (0..1000).map(|i| (0.5, 0.5 + 1e-9 * i as f64)).collect();
        hold[10] = (f64::NAN, 0.5);
        assert_eq!(on_pixels(&chart, hold), vec![(0.5, 0.5)]);
        // A line of 10,000 points across the 200 pixels: one point per pixel change.
        let line: Vec<(f64, f64)> = (0..10_000).map(|i| (i as f64 / 9999.0, 0.3)).collect();
        let kept = on_pixels(&chart, line.iter().copied());
        let pixels: Vec<_> = kept.iter().map(|p| chart.backend_coord(p)).collect();
        assert!(pixels.windows(2).all(|w| w[0] != w[1]));
        assert_eq!(kept.first(), line.first());
        assert!(
            (190..=201).contains(&kept.len()),
            "{} points kept",
            kept.len()
        );
        let last = chart.backend_coord(line.last().unwrap());
        assert_eq!(pixels.last(), Some(&last));
    }

    #[test]
    fn padded_range_is_finite_for_values_near_the_largest_float() {
        for values in [
            vec![-1.7e308, 1.7e308],
            vec![0.0, 1.7e308],
            vec![-1.7e308, -1.6e308],
            vec![1.7e308],
            vec![f64::NAN, -3e307, f64::INFINITY, 5.0],
        ] {
            let r = padded_range(values.iter().copied());
            assert!(
                r.start.is_finite() && r.end.is_finite(),
                "{values:?}: {r:?}"
            );
            assert!(
                (r.end - r.start).is_finite() && r.end > r.start,
                "{values:?}: {r:?}"
            );
        }
        assert_eq!(padded_range([0.0, 1.0]), -0.05..1.05);
        assert_eq!(padded_range([]), -1.0..1.0);
    }
}
