//! The scenario: everything about one trajectory-optimisation problem except the model.
//!
//! In: plain data (written in Rust or read from TOML/JSON through serde, unknown fields
//! rejected). Out: after [`Scenario::validate`] (sizes and values) and [`Scenario::resolve`]
//! (merged with a model's bounds), a [`Resolved`] problem description with static matrices that
//! the transcription uses directly.

use crate::derivatives::{Discretization, Integrator};
use crate::model::ModelInfo;
use crate::noise::{NoiseError, NoiseModel};
use crate::robust::{self, StageWeights};
use nalgebra::{SMatrix, SVector};
use serde::{Deserialize, Serialize};
use std::ops::Range;
use thiserror::Error;

/// A square weight matrix: its diagonal, or all its rows.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Weight {
    /// The diagonal of a diagonal matrix.
    Diagonal(Vec<f64>),
    /// A full matrix, as a list of rows.
    Full(Vec<Vec<f64>>),
}

impl Weight {
    /// The identity of size `n`.
    pub fn identity(n: usize) -> Self {
        Weight::Diagonal(vec![1.0; n])
    }

    /// Checks the shape and finiteness for size `n`.
    fn check(&self, what: &str, n: usize) -> Result<(), ScenarioError> {
        match self {
            Weight::Diagonal(d) => {
                dims(what, n, d.len())?;
                finite(what, d)
            }
            Weight::Full(rows) => {
                dims(&format!("{what} (rows)"), n, rows.len())?;
                for (i, r) in rows.iter().enumerate() {
                    dims(&format!("{what} (row {i})"), n, r.len())?;
                    finite(what, r)?;
                }
                Ok(())
            }
        }
    }

    /// Checks symmetry and definiteness (positive definite when `strict`, else semidefinite);
    /// the shape must have been checked.
    fn check_definite(&self, what: &str, strict: bool) -> Result<(), ScenarioError> {
        let fail = |reason: String| ScenarioError::NotDefinite {
            what: what.to_string(),
            kind: if strict { "" } else { "semi" },
            reason,
        };
        let m = match self {
            Weight::Diagonal(d) => {
                nalgebra::DMatrix::from_diagonal(&nalgebra::DVector::from_column_slice(d))
            }
            Weight::Full(rows) => {
                let n = rows.len();
                nalgebra::DMatrix::from_fn(n, n, |i, j| rows[i][j])
            }
        };
        let scale = m.amax();
        let asym = (&m - m.transpose()).amax();
        if asym > 1e-10 * scale {
            return Err(fail(format!("not symmetric, max |m - m^T| = {asym:e}")));
        }
        let min = m.symmetric_eigen().eigenvalues.min();
        if strict && min <= 0.0 {
            return Err(fail(format!("smallest eigenvalue {min:e}")));
        }
        if !strict && min < -1e-12 * scale {
            return Err(fail(format!("smallest eigenvalue {min:e}")));
        }
        Ok(())
    }

    /// The matrix; the shape must have been checked.
    pub(crate) fn matrix<const N: usize>(&self) -> SMatrix<f64, N, N> {
        match self {
            Weight::Diagonal(d) => SMatrix::from_fn(|i, j| {
                if i == j {
                    d.get(i).copied().unwrap_or(0.0)
                } else {
                    0.0
                }
            }),
            Weight::Full(rows) => {
                SMatrix::from_fn(|i, j| rows.get(i).and_then(|r| r.get(j)).copied().unwrap_or(0.0))
            }
        }
    }
}

/// How the robust term enters the program (the paper's three variants, or not at all).
///
/// Read from its name (`form = "objective"`); anything else, a table or a list too, is refused
/// with the names it may have.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RobustForm {
    /// `alpha * sum_k d_max,k` in the objective ("RelaxedRobustTrajOpt").
    Objective,
    /// Hard constraints `d_max,k <= eps_k` ("RobustTrajOpt").
    Constraint,
    /// Slacks `s_k >= d_max,k` with `alpha * sum_k s_k` in the objective.
    Epigraph,
    /// The deviation ellipsoid propagated along the trajectory: `E_0 = S^-1`,
    /// `E_{k+1} = M_k E_k M_k^T + Sigma_w` as equality constraints on `E_k` (decision
    /// variables), and `alpha * sum_{k=1..N} tr(P E_k)` in the objective.
    Propagated,
    /// No robust term; `W` is then fixed at its initial value.
    #[default]
    Off,
}

by_name!(RobustForm, "a robust form", "form = \"objective\"", [
    "objective" => RobustForm::Objective,
    "constraint" => RobustForm::Constraint,
    "epigraph" => RobustForm::Epigraph,
    "propagated" => RobustForm::Propagated,
    "off" => RobustForm::Off,
]);

/// The bound `eps_k` of the constraint form: one for all stages or one per stage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Eps {
    /// The same bound at every robust stage.
    Constant(f64),
    /// One bound per stage `k = 0..N-1`.
    PerStage(Vec<f64>),
}

/// The robust term's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobustSpec {
    /// Which form, if any.
    #[serde(default)]
    pub form: RobustForm,
    /// Weight of the term in the objective (objective and epigraph forms), `>= 0`.
    #[serde(default)]
    pub alpha: f64,
    /// `S` of the deviation ellipsoid `dx^T S dx <= 1`, the same at every stage (identity when
    /// absent).
    #[serde(default, rename = "S", alias = "s")]
    pub s: Option<Weight>,
    /// `S_k` for each stage `k = 0..N-1`; overrides `S` when present.
    #[serde(default, rename = "S_stages", alias = "s_stages")]
    pub s_stages: Option<Vec<Weight>>,
    /// The weight `P` of the deviation norm (identity when absent).
    #[serde(default, rename = "P", alias = "p")]
    pub p: Option<Weight>,
    /// The bound of the constraint form.
    #[serde(default)]
    pub eps: Option<Eps>,
    /// The stages `[start, end)` the term applies to (all of `0..N` when absent).
    #[serde(default)]
    pub stages: Option<[usize; 2]>,
    /// Relative eigengap under which the top eigenvalues are averaged (see [`crate::robust`]).
    #[serde(default = "default_gap_tol")]
    pub eigengap_tol: f64,
    /// Input margin `kappa >= 0`: the nominal controls keep `kappa * sqrt(diag(W E_k W^T))`
    /// from their bounds (`E_k = S_k^-1` for the paper's forms); zero for none.
    #[serde(default)]
    pub margin: f64,
    /// Width `mu >= 0` of the smoothed maximum `mu ln sum_j exp(lambda_j / mu)` that replaces
    /// `d_max,k = lambda_1` in the program (zero: the exact maximum, the paper's term). Smooth
    /// where eigenvalues cross, within `mu ln nx` above `d_max`; for the objective, constraint
    /// and epigraph forms with the constant gain. See [`crate::robust::Spectrum::value`].
    #[serde(default)]
    pub smoothing: f64,
}

fn default_gap_tol() -> f64 {
    robust::DEFAULT_EIGENGAP_TOL
}

impl Default for RobustSpec {
    fn default() -> Self {
        RobustSpec {
            form: RobustForm::Off,
            alpha: 0.0,
            s: None,
            s_stages: None,
            p: None,
            eps: None,
            stages: None,
            eigengap_tol: default_gap_tol(),
            margin: 0.0,
            smoothing: 0.0,
        }
    }
}

/// Which Hessian of the robust term the solver gets (the rest of the Lagrangian is always exact).
/// Read from its name (`hessian = "exact"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum HessianMode {
    /// Gauss-Newton for the spectral norm: with `M` linearised at the current point, the exact
    /// Hessian of the convex `||P^1/2 M_lin S^-1/2||_2^2`, i.e. `2 J_r^T J_r` plus the
    /// eigenvector-sensitivity term. Positive semidefinite, second derivatives of `F` only.
    #[default]
    GaussNewton,
    /// `2 J_r^T J_r` alone, with the top eigenvector held fixed. Positive semidefinite but blind
    /// to the curvature of turning the eigenvector: on the paper's pendulum the solver stalls
    /// with it. Kept for comparison.
    ResidualGaussNewton,
    /// The exact Hessian of `d_max` where its top eigenvalue is simple (Gauss-Newton plus the
    /// third derivatives of `F` contracted with the worst deviation); the Gauss-Newton Hessian
    /// of the cluster average at a repeated top eigenvalue.
    Exact,
}

by_name!(HessianMode, "a Hessian of the robust term", "hessian = \"exact\"", [
    "gauss_newton" => HessianMode::GaussNewton,
    "residual_gauss_newton" => HessianMode::ResidualGaussNewton,
    "exact" => HessianMode::Exact,
]);

/// Quadratic costs around the goal: `(x - x_g)^T Q (x - x_g) + u^T R u` per stage
/// `k = 0..N-1` and `(x_N - x_g)^T Q_N (x_N - x_g)`; absent weights are zero.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Costs {
    /// Stage state weight `Q`.
    #[serde(default, rename = "Q", alias = "q")]
    pub q: Option<Weight>,
    /// Stage control weight `R`.
    #[serde(default, rename = "R", alias = "r")]
    pub r: Option<Weight>,
    /// Terminal weight `Q_N`.
    #[serde(default, rename = "Q_N", alias = "qn")]
    pub qn: Option<Weight>,
}

/// Box bounds overriding the model's (absent: the model's own; use `inf` for none).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bounds {
    /// Lower bounds of the controls.
    #[serde(default)]
    pub control_lower: Option<Vec<f64>>,
    /// Upper bounds of the controls.
    #[serde(default)]
    pub control_upper: Option<Vec<f64>>,
    /// Lower bounds of the states.
    #[serde(default)]
    pub state_lower: Option<Vec<f64>>,
    /// Upper bounds of the states.
    #[serde(default)]
    pub state_upper: Option<Vec<f64>>,
}

/// The starting trajectory.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TrajectoryGuess {
    /// All states and controls zero.
    #[default]
    Zeros,
    /// States on the line from `x0` to the goal, controls zero.
    Linear,
    /// States on the line from `x0` to the goal over the first `stages` stages and at the goal
    /// afterwards, controls zero: the start for a long task that reaches its goal early and
    /// holds it (`trajectory = { reach = 120 }`). At or above `N` stages it is `linear`.
    Reach(usize),
    /// Given states (`N + 1` rows) and controls (`N` rows).
    Given {
        /// `N + 1` rows of `nx`.
        states: Vec<Vec<f64>>,
        /// `N` rows of `nu`.
        controls: Vec<Vec<f64>>,
    },
}

/// The starting point of the solve.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialGuess {
    /// The trajectory.
    #[serde(default)]
    pub trajectory: TrajectoryGuess,
    /// The gain `W` as `nu` rows of `nx` (zero when absent).
    #[serde(default)]
    pub gain: Option<Vec<Vec<f64>>>,
}

/// One trajectory-optimisation problem for a model of known sizes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    /// Number of stages `N` (`x_0..x_N`, `u_0..u_{N-1}`), at least 1.
    pub horizon: usize,
    /// Time step in seconds, positive.
    pub dt: f64,
    /// Integration rule of the defects.
    #[serde(default)]
    pub integrator: Integrator,
    /// The initial state `x_0`.
    pub x0: Vec<f64>,
    /// The goal `x_g` of the costs (and of the terminal constraint).
    pub goal: Vec<f64>,
    /// Whether `x_N = x_g` is imposed.
    #[serde(default)]
    pub terminal_constraint: bool,
    /// Quadratic costs.
    #[serde(default)]
    pub cost: Costs,
    /// Bound overrides.
    #[serde(default)]
    pub bounds: Bounds,
    /// The robust term.
    #[serde(default)]
    pub robust: RobustSpec,
    /// The robust term's Hessian.
    #[serde(default)]
    pub hessian: HessianMode,
    /// The starting point.
    #[serde(default)]
    pub initial_guess: InitialGuess,
    /// The process noise the trajectory must withstand: what closed-loop simulation draws
    /// (none when absent).
    #[serde(default)]
    pub noise: NoiseModel,
    /// The feedback policy class optimised with the trajectory: `"constant"` (the paper's gain
    /// `W`, also when absent), `"time-varying"`, `"mlp:H"`, `"scheduled"` or
    /// `"scheduled:trig"` (see [`crate::policy`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy: Option<crate::policy::Builtin>,
    /// The sampled worst case of the nonlinear closed loop: with `M` samples, the objective
    /// gains `alpha sum_k smax_j g_j` over fixed directions on each robust stage's ellipsoid
    /// boundary (see [`crate::policy::sampled`]); the policy (the constant gain too) is then
    /// optimised through [`crate::policy::PolicyProblem`]. Absent: off.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub worst_case_samples: Option<usize>,
    /// A weight `rho` on the policy's shared parameters: the objective gains
    /// `rho / 2 |theta - theta_start|^2`, `theta_start` the class's starting parameters (see
    /// [`crate::policy::PolicyProblem::with_param_weight`]). For a class other than the
    /// constant gain only; absent or zero: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub policy_weight: Option<f64>,
    /// Path constraints `g_i(x_k, u_k) >= 0` at `k = 0..N-1` as expressions of the model's
    /// states, controls and parameters (see [`crate::expr`]), e.g. `["omega + 8"]`. Compiled by
    /// [`super::solve_trajectory`]; [`super::solve_trajectory_with`] takes its constraints as an
    /// argument and refuses a scenario that has these.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub path: Vec<String>,
    /// A stage cost `l(x_k, u_k)` added at `k = 0..N-1`, as an expression (as `path`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stage_cost: Option<String>,
}

/// The longest horizon a scenario may have: beyond it the start alone would take gigabytes,
/// and an absurd `N` (a typo) would abort the process on a failed allocation.
pub const MAX_HORIZON: usize = 1_000_000;

/// What is wrong with a scenario.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ScenarioError {
    /// `N = 0`.
    #[error("the horizon must be at least 1 stage")]
    ZeroHorizon,
    /// `N` above [`MAX_HORIZON`]: the program would not fit in memory.
    #[error("the horizon must be at most {max} stages, got {0}", max = MAX_HORIZON)]
    HorizonTooLong(usize),
    /// `dt` not positive and finite.
    #[error("dt must be positive and finite, got {0}")]
    InvalidStep(f64),
    /// A vector or matrix of the wrong size.
    #[error("{what}: expected {expected} entries, got {found}")]
    Dimension {
        /// What has the wrong size.
        what: String,
        /// The size the model needs.
        expected: usize,
        /// The size given.
        found: usize,
    },
    /// NaN where a number is needed, or infinity where only finite values make sense.
    #[error("{what} contains a NaN or infinite value")]
    NonFinite {
        /// Where.
        what: String,
    },
    /// `S`, `P` not symmetric positive definite, or `Q`, `R`, `Q_N` not symmetric positive
    /// semidefinite.
    #[error("{what} is not symmetric positive {kind}definite: {reason}")]
    NotDefinite {
        /// Which matrix.
        what: String,
        /// `"semi"` for the costs, empty for `S` and `P`.
        kind: &'static str,
        /// Why.
        reason: String,
    },
    /// `alpha < 0`.
    #[error("alpha must be non-negative and finite, got {0}")]
    InvalidAlpha(f64),
    /// A lower bound above its upper bound.
    #[error("{what}[{index}]: lower bound {lower} is above upper bound {upper}")]
    CrossedBounds {
        /// Which bound vector.
        what: String,
        /// Which entry.
        index: usize,
        /// The lower bound.
        lower: f64,
        /// The upper bound.
        upper: f64,
    },
    /// A fixed state outside the state bounds.
    #[error("{what}[{index}] = {value} is outside the state bounds [{lower}, {upper}]")]
    FixedStateOutOfBounds {
        /// `x0` or `goal`.
        what: String,
        /// Which entry.
        index: usize,
        /// The value.
        value: f64,
        /// The lower bound.
        lower: f64,
        /// The upper bound.
        upper: f64,
    },
    /// The constraint form without `eps`, or an `eps` that is not positive.
    #[error("robust.eps: {0}")]
    InvalidEps(String),
    /// A stage range that is empty or beyond the horizon.
    #[error("robust.stages [{start}, {end}) must be a non-empty range within 0..{horizon}")]
    InvalidStages {
        /// First stage.
        start: usize,
        /// One past the last stage.
        end: usize,
        /// The horizon.
        horizon: usize,
    },
    /// A non-positive or non-finite eigengap tolerance.
    #[error("robust.eigengap_tol must be positive and below 1, got {0}")]
    InvalidGapTol(f64),
    /// A negative or non-finite margin, or a margin without a robust form.
    #[error("robust.margin: {0}")]
    InvalidMargin(String),
    /// A negative or non-finite smoothing width, or one where the term is not `d_max`.
    #[error("robust.smoothing: {0}")]
    InvalidSmoothing(String),
    /// A path constraint or stage cost expression that does not compile for the model.
    #[error(transparent)]
    Expression(#[from] crate::expr::ExpressionError),
    /// Expressions in a scenario given to a solve that takes its cost and constraints as
    /// arguments.
    #[error(
        "the scenario's `path` and `stage_cost` expressions are compiled by solve_trajectory; solve_trajectory_with takes its cost and constraints as arguments"
    )]
    ExpressionsWithExplicitExtras,
    /// A noise entry that is negative, NaN or infinite.
    #[error("{0}")]
    InvalidNoise(String),
    /// A policy class the scenario cannot optimise.
    #[error("policy: {0}")]
    InvalidPolicy(String),
    /// `trajectory = { reach = 0 }`: the line to the goal needs at least one stage.
    #[error("initial_guess.trajectory.reach must be at least 1 stage")]
    ZeroReach,
}

fn dims(what: &str, expected: usize, found: usize) -> Result<(), ScenarioError> {
    if expected == found {
        Ok(())
    } else {
        Err(ScenarioError::Dimension {
            what: what.to_string(),
            expected,
            found,
        })
    }
}

fn finite(what: &str, v: &[f64]) -> Result<(), ScenarioError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(ScenarioError::NonFinite {
            what: what.to_string(),
        })
    }
}

/// Bounds may be infinite but never NaN.
fn not_nan(what: &str, v: &[f64]) -> Result<(), ScenarioError> {
    if v.iter().any(|x| x.is_nan()) {
        Err(ScenarioError::NonFinite {
            what: what.to_string(),
        })
    } else {
        Ok(())
    }
}

fn crossed(what: &str, lo: &[f64], up: &[f64]) -> Result<(), ScenarioError> {
    match (0..lo.len()).find(|&i| lo[i] > up[i]) {
        Some(i) => Err(ScenarioError::CrossedBounds {
            what: what.to_string(),
            index: i,
            lower: lo[i],
            upper: up[i],
        }),
        None => Ok(()),
    }
}

fn check_psd<const N: usize>(what: &str, m: &SMatrix<f64, N, N>) -> Result<(), ScenarioError> {
    let fail = |reason: String| ScenarioError::NotDefinite {
        what: what.to_string(),
        kind: "semi",
        reason,
    };
    let scale = m.amax();
    let asym = (m - m.transpose()).amax();
    if asym > 1e-10 * scale {
        return Err(fail(format!("max |m - m^T| = {asym:e}")));
    }
    let (values, _) = robust::symmetric_eigen(m).ok_or_else(|| fail("no eigenvalues".into()))?;
    let min = values.min();
    if min < -1e-12 * scale {
        return Err(fail(format!("smallest eigenvalue {min:e}")));
    }
    Ok(())
}

fn check_pd<const N: usize>(what: &str, m: &SMatrix<f64, N, N>) -> Result<(), ScenarioError> {
    robust::check_positive_definite(what, m)
        .map(|_| ())
        .map_err(|e| match e {
            robust::RobustError::NotPositiveDefinite { reason, .. } => ScenarioError::NotDefinite {
                what: what.to_string(),
                kind: "",
                reason,
            },
            other => ScenarioError::NotDefinite {
                what: what.to_string(),
                kind: "",
                reason: other.to_string(),
            },
        })
}

/// A scenario checked and merged with a model: static matrices, per-stage weights, bounds.
#[derive(Debug, Clone, PartialEq)]
pub struct Resolved<const NX: usize, const NU: usize> {
    /// The discretisation.
    pub disc: Discretization,
    /// `N`.
    pub horizon: usize,
    /// `x_0`.
    pub x0: SVector<f64, NX>,
    /// `x_g`.
    pub goal: SVector<f64, NX>,
    /// Whether `x_N = x_g` is imposed.
    pub terminal_constraint: bool,
    /// `Q`.
    pub q: SMatrix<f64, NX, NX>,
    /// `R`.
    pub r: SMatrix<f64, NU, NU>,
    /// `Q_N`.
    pub qn: SMatrix<f64, NX, NX>,
    /// Lower state bounds.
    pub x_lower: [f64; NX],
    /// Upper state bounds.
    pub x_upper: [f64; NX],
    /// Lower control bounds.
    pub u_lower: [f64; NU],
    /// Upper control bounds.
    pub u_upper: [f64; NU],
    /// The robust form.
    pub form: RobustForm,
    /// `alpha`.
    pub alpha: f64,
    /// Stages with a robust term (empty when the form is off).
    pub robust_stages: Range<usize>,
    /// Weights per robust stage (index `k - robust_stages.start`).
    pub weights: Vec<StageWeights<NX>>,
    /// `eps_k` per robust stage (constraint form), else empty.
    pub eps: Vec<f64>,
    /// Relative eigengap tolerance.
    pub eigengap_tol: f64,
    /// The robust term's Hessian.
    pub hessian: HessianMode,
    /// Starting states, `N + 1`.
    pub x_init: Vec<[f64; NX]>,
    /// Starting controls, `N`.
    pub u_init: Vec<[f64; NU]>,
    /// Starting gain.
    pub w_init: SMatrix<f64, NU, NX>,
    /// `P` of the robust term.
    pub p: SMatrix<f64, NX, NX>,
    /// `E_0 = S_0^-1`, the deviation ellipsoid at the start (propagated form).
    pub e0: SMatrix<f64, NX, NX>,
    /// The noise covariance `Sigma_w` (diagonal; `a^2 / 3` for `U(-a, a)`).
    pub sigma_w: SMatrix<f64, NX, NX>,
    /// The input margin `kappa` (zero for none).
    pub margin: f64,
    /// The width of the smoothed maximum (zero: the exact `d_max`).
    pub smoothing: f64,
    /// `S_k^-1` for `k = 0..N-1` when a margin is set with one of the paper's forms, else empty.
    pub s_inv: Vec<SMatrix<f64, NX, NX>>,
}

impl Scenario {
    /// A scenario with no costs, no robust term, the model's bounds and a zero start.
    pub fn new(horizon: usize, dt: f64, x0: Vec<f64>, goal: Vec<f64>) -> Self {
        Scenario {
            horizon,
            dt,
            integrator: Integrator::Euler,
            x0,
            goal,
            terminal_constraint: false,
            cost: Costs::default(),
            bounds: Bounds::default(),
            robust: RobustSpec::default(),
            hessian: HessianMode::GaussNewton,
            initial_guess: InitialGuess::default(),
            noise: NoiseModel::None,
            policy: None,
            worst_case_samples: None,
            policy_weight: None,
            path: Vec::new(),
            stage_cost: None,
        }
    }

    /// The same task over `horizon` stages, its start on the task's own clock: a linear guess
    /// becomes [`TrajectoryGuess::Reach`] over the stages the task was set for (the line to the
    /// goal, then the goal held), and a given guess keeps its rows for those stages and holds
    /// its last state and control after them (a shorter horizon keeps its first rows).
    /// Zeros and reach guesses do not depend on the horizon. The clock counts stages: after a
    /// change of `dt` the reach takes as many stages of the new step. Without this, a swing-up
    /// set for 3 s and solved over 100 s would start from a line crawling to the top over
    /// 100 s (cart-pole: "local infeasibility" after 859 iterations; with this start, optimal
    /// in 60).
    /// A given guess whose rows do not match the current horizon, or a horizon above
    /// [`MAX_HORIZON`], is left for [`Self::validate`] to report (nothing is allocated for it).
    pub fn set_horizon(&mut self, horizon: usize) {
        let own = self.horizon;
        match &mut self.initial_guess.trajectory {
            TrajectoryGuess::Linear => {
                self.initial_guess.trajectory = TrajectoryGuess::Reach(own);
            }
            TrajectoryGuess::Given { states, controls }
                if states.len() == own + 1
                    && controls.len() == own
                    && own > 0
                    && horizon <= MAX_HORIZON =>
            {
                let (last_state, last_control) = (states[own].clone(), controls[own - 1].clone());
                states.resize(horizon + 1, last_state);
                controls.resize(horizon, last_control);
            }
            _ => {}
        }
        self.horizon = horizon;
    }

    /// The stages `[start, end)` carrying a robust term (empty when the form is off).
    pub fn robust_stages(&self) -> Range<usize> {
        if self.robust.form == RobustForm::Off {
            return 0..0;
        }
        match self.robust.stages {
            Some([a, b]) => a..b,
            None => 0..self.horizon,
        }
    }

    /// Checks every size and value for a model with `nx` states and `nu` controls.
    pub fn validate(&self, nx: usize, nu: usize) -> Result<(), ScenarioError> {
        let n = self.horizon;
        if n == 0 {
            return Err(ScenarioError::ZeroHorizon);
        }
        if n > MAX_HORIZON {
            return Err(ScenarioError::HorizonTooLong(n));
        }
        if !(self.dt.is_finite() && self.dt > 0.0) {
            return Err(ScenarioError::InvalidStep(self.dt));
        }
        dims("x0", nx, self.x0.len())?;
        finite("x0", &self.x0)?;
        dims("goal", nx, self.goal.len())?;
        finite("goal", &self.goal)?;
        for (name, w, size) in [
            ("cost.Q", &self.cost.q, nx),
            ("cost.R", &self.cost.r, nu),
            ("cost.Q_N", &self.cost.qn, nx),
            ("robust.S", &self.robust.s, nx),
            ("robust.P", &self.robust.p, nx),
        ] {
            if let Some(w) = w {
                w.check(name, size)?;
            }
        }
        for (name, b, size) in [
            ("bounds.control_lower", &self.bounds.control_lower, nu),
            ("bounds.control_upper", &self.bounds.control_upper, nu),
            ("bounds.state_lower", &self.bounds.state_lower, nx),
            ("bounds.state_upper", &self.bounds.state_upper, nx),
        ] {
            if let Some(b) = b {
                dims(name, size, b.len())?;
                not_nan(name, b)?;
            }
        }
        for (name, w, strict) in [
            ("cost.Q", &self.cost.q, false),
            ("cost.R", &self.cost.r, false),
            ("cost.Q_N", &self.cost.qn, false),
            ("robust.S", &self.robust.s, true),
            ("robust.P", &self.robust.p, true),
        ] {
            if let Some(w) = w {
                w.check_definite(name, strict)?;
            }
        }
        for (what, lo, up) in [
            (
                "control bounds",
                &self.bounds.control_lower,
                &self.bounds.control_upper,
            ),
            (
                "state bounds",
                &self.bounds.state_lower,
                &self.bounds.state_upper,
            ),
        ] {
            if let (Some(lo), Some(up)) = (lo, up) {
                crossed(what, lo, up)?;
            }
        }
        let rb = &self.robust;
        if !(rb.alpha.is_finite() && rb.alpha >= 0.0) {
            return Err(ScenarioError::InvalidAlpha(rb.alpha));
        }
        if !(rb.eigengap_tol.is_finite() && rb.eigengap_tol > 0.0 && rb.eigengap_tol < 1.0) {
            return Err(ScenarioError::InvalidGapTol(rb.eigengap_tol));
        }
        if let Some(stages) = &rb.s_stages {
            dims("robust.S_stages", n, stages.len())?;
            for (k, s) in stages.iter().enumerate() {
                s.check(&format!("robust.S_stages[{k}]"), nx)?;
                s.check_definite(&format!("robust.S_stages[{k}]"), true)?;
            }
        }
        if let Some([a, b]) = rb.stages
            && !(a < b && b <= n)
        {
            return Err(ScenarioError::InvalidStages {
                start: a,
                end: b,
                horizon: n,
            });
        }
        if !(rb.margin.is_finite() && rb.margin >= 0.0) {
            return Err(ScenarioError::InvalidMargin(format!(
                "must be non-negative and finite, got {}",
                rb.margin
            )));
        }
        if rb.margin > 0.0 && rb.form == RobustForm::Off {
            return Err(ScenarioError::InvalidMargin(
                "a margin needs a robust form (the gain is fixed when it is off)".into(),
            ));
        }
        self.validate_policy()?;
        self.validate_smoothing()?;
        if rb.form == RobustForm::Constraint {
            match &rb.eps {
                None => {
                    return Err(ScenarioError::InvalidEps(
                        "the constraint form needs eps".into(),
                    ));
                }
                Some(Eps::Constant(e)) => check_eps(&[*e])?,
                Some(Eps::PerStage(v)) => {
                    dims("robust.eps", n, v.len())?;
                    check_eps(v)?;
                }
            }
        }
        self.noise.validate(nx, "noise").map_err(|e| match e {
            NoiseError::Dimension { expected, got, .. } => ScenarioError::Dimension {
                what: "noise".to_string(),
                expected,
                found: got,
            },
            other => ScenarioError::InvalidNoise(other.to_string()),
        })?;
        let guess = &self.initial_guess;
        if guess.trajectory == TrajectoryGuess::Reach(0) {
            return Err(ScenarioError::ZeroReach);
        }
        if let TrajectoryGuess::Given { states, controls } = &guess.trajectory {
            dims("initial_guess.states (rows)", n + 1, states.len())?;
            for (k, s) in states.iter().enumerate() {
                dims(&format!("initial_guess.states[{k}]"), nx, s.len())?;
                finite("initial_guess.states", s)?;
            }
            dims("initial_guess.controls (rows)", n, controls.len())?;
            for (k, c) in controls.iter().enumerate() {
                dims(&format!("initial_guess.controls[{k}]"), nu, c.len())?;
                finite("initial_guess.controls", c)?;
            }
        }
        if let Some(rows) = &guess.gain {
            dims("initial_guess.gain (rows)", nu, rows.len())?;
            for (a, r) in rows.iter().enumerate() {
                dims(&format!("initial_guess.gain[{a}]"), nx, r.len())?;
                finite("initial_guess.gain", r)?;
            }
        }
        Ok(())
    }

    /// A smoothing width is finite and non-negative, and a positive one needs the paper's
    /// `d_max` (objective, constraint or epigraph form).
    fn validate_smoothing(&self) -> Result<(), ScenarioError> {
        let mu = self.robust.smoothing;
        let fail = |why: String| Err(ScenarioError::InvalidSmoothing(why));
        if !(mu.is_finite() && mu >= 0.0) {
            return fail(format!("must be non-negative and finite, got {mu}"));
        }
        if mu == 0.0 {
            return Ok(());
        }
        match self.robust.form {
            RobustForm::Off => return fail("needs a robust form (it smooths d_max)".into()),
            RobustForm::Propagated => {
                return fail("the propagated form has no d_max to smooth".into());
            }
            _ => {}
        }
        Ok(())
    }

    /// Whether the policy is a class other than the constant gain.
    pub fn has_policy_class(&self) -> bool {
        !matches!(self.policy, None | Some(crate::policy::Builtin::Constant))
    }

    /// A class other than the constant gain needs a robust form (it is fixed otherwise); one
    /// with per-stage parameters needs the robust term at every stage (else a stage's gain
    /// would be a free variable with no curvature).
    fn validate_policy(&self) -> Result<(), ScenarioError> {
        if let Some(m) = self.worst_case_samples {
            if m == 0 {
                return Err(ScenarioError::InvalidPolicy(
                    "worst_case_samples must be at least 1".into(),
                ));
            }
            if self.robust.form == RobustForm::Off {
                return Err(ScenarioError::InvalidPolicy(
                    "the sampled worst case needs a robust form (its stages and weights)".into(),
                ));
            }
        }
        if let Some(rho) = self.policy_weight {
            if !(rho.is_finite() && rho >= 0.0) {
                return Err(ScenarioError::InvalidPolicy(format!(
                    "policy_weight must be finite and non-negative, got {rho}"
                )));
            }
            if rho > 0.0 && !self.has_policy_class() {
                return Err(ScenarioError::InvalidPolicy(
                    "policy_weight needs a policy class other than the constant gain".into(),
                ));
            }
        }
        if !self.has_policy_class() {
            return Ok(());
        }
        let rb = &self.robust;
        if rb.form == RobustForm::Off {
            return Err(ScenarioError::InvalidPolicy(
                "a policy class needs a robust form (the policy is fixed when it is off)".into(),
            ));
        }
        let every_stage = rb.form == RobustForm::Propagated
            || rb.margin > 0.0
            || self.robust_stages() == (0..self.horizon);
        if self.policy == Some(crate::policy::Builtin::TimeVarying) && !every_stage {
            return Err(ScenarioError::InvalidPolicy(
                "time-varying gains need the robust term at every stage".into(),
            ));
        }
        Ok(())
    }

    /// Validates the scenario for the model described by `info` and builds the static data the
    /// transcription uses (bounds merged with the model's, matrices checked for definiteness).
    pub fn resolve<const NX: usize, const NU: usize>(
        &self,
        info: &ModelInfo,
    ) -> Result<Resolved<NX, NU>, ScenarioError> {
        dims("model states", NX, info.states.len())?;
        dims("model controls", NU, info.controls.len())?;
        self.validate(NX, NU)?;
        let n = self.horizon;
        let disc = Discretization {
            integrator: self.integrator,
            dt: self.dt,
        };
        let q: SMatrix<f64, NX, NX> = mat_or_zero(&self.cost.q);
        let r: SMatrix<f64, NU, NU> = mat_or_zero(&self.cost.r);
        let qn: SMatrix<f64, NX, NX> = mat_or_zero(&self.cost.qn);
        check_psd("cost.Q", &q)?;
        check_psd("cost.R", &r)?;
        check_psd("cost.Q_N", &qn)?;

        let pick = |over: &Option<Vec<f64>>, i: usize, model: f64| {
            over.as_ref()
                .and_then(|v| v.get(i).copied())
                .unwrap_or(model)
        };
        let b = &self.bounds;
        let x_lower: [f64; NX] =
            std::array::from_fn(|i| pick(&b.state_lower, i, info.states[i].lower));
        let x_upper: [f64; NX] =
            std::array::from_fn(|i| pick(&b.state_upper, i, info.states[i].upper));
        let u_lower: [f64; NU] =
            std::array::from_fn(|i| pick(&b.control_lower, i, info.controls[i].lower));
        let u_upper: [f64; NU] =
            std::array::from_fn(|i| pick(&b.control_upper, i, info.controls[i].upper));
        for (what, lo, up) in [
            ("state bounds", &x_lower[..], &x_upper[..]),
            ("control bounds", &u_lower[..], &u_upper[..]),
        ] {
            for i in 0..lo.len() {
                if lo[i] > up[i] {
                    return Err(ScenarioError::CrossedBounds {
                        what: what.to_string(),
                        index: i,
                        lower: lo[i],
                        upper: up[i],
                    });
                }
            }
        }
        let mut fixed = vec![("x0", &self.x0)];
        if self.terminal_constraint {
            fixed.push(("goal", &self.goal));
        }
        for (what, v) in fixed {
            for i in 0..NX {
                if v[i] < x_lower[i] || v[i] > x_upper[i] {
                    return Err(ScenarioError::FixedStateOutOfBounds {
                        what: what.to_string(),
                        index: i,
                        value: v[i],
                        lower: x_lower[i],
                        upper: x_upper[i],
                    });
                }
            }
        }

        let rb = &self.robust;
        let robust_stages = self.robust_stages();
        let p: SMatrix<f64, NX, NX> =
            rb.p.as_ref()
                .map(|w| w.matrix())
                .unwrap_or_else(SMatrix::identity);
        check_pd("robust.P", &p)?;
        let s_const: SMatrix<f64, NX, NX> =
            rb.s.as_ref()
                .map(|w| w.matrix())
                .unwrap_or_else(SMatrix::identity);
        let s_at = |k: usize| match &rb.s_stages {
            Some(v) => (format!("robust.S_stages[{k}]"), v[k].matrix()),
            None => ("robust.S".to_string(), s_const),
        };
        let inverse = |k: usize| -> Result<SMatrix<f64, NX, NX>, ScenarioError> {
            let (what, s) = s_at(k);
            check_pd(&what, &s)?;
            let inv = s.try_inverse().ok_or_else(|| ScenarioError::NotDefinite {
                what,
                kind: "",
                reason: "not invertible".into(),
            })?;
            Ok((inv + inv.transpose()) * 0.5)
        };
        let e0 = inverse(0)?;
        let propagated = rb.form == RobustForm::Propagated;
        let s_inv = if rb.margin > 0.0 && !propagated {
            (0..n).map(inverse).collect::<Result<Vec<_>, _>>()?
        } else {
            Vec::new()
        };
        let sigma_w = SMatrix::from_diagonal(&SVector::from_fn(|i, _| self.noise.variance(i)));
        let paper_stages = if propagated {
            0..0
        } else {
            robust_stages.clone()
        };
        let mut weights = Vec::with_capacity(paper_stages.len());
        for k in paper_stages {
            let (what, s) = match &rb.s_stages {
                Some(v) => (format!("robust.S_stages[{k}]"), v[k].matrix()),
                None => ("robust.S".to_string(), s_const),
            };
            check_pd(&what, &s)?;
            let w = StageWeights::new(&s, &p).map_err(|e| ScenarioError::NotDefinite {
                what,
                kind: "",
                reason: e.to_string(),
            })?;
            weights.push(w);
        }
        let eps = match (rb.form, &rb.eps) {
            (RobustForm::Constraint, Some(Eps::Constant(e))) => vec![*e; robust_stages.len()],
            (RobustForm::Constraint, Some(Eps::PerStage(v))) => v[robust_stages.clone()].to_vec(),
            _ => Vec::new(),
        };

        let to_x = |v: &[f64]| -> [f64; NX] { std::array::from_fn(|i| v[i]) };
        // States on the line from x0 to the goal over the first `stages` stages, then the goal.
        let reach = |stages: usize| -> (Vec<[f64; NX]>, Vec<[f64; NU]>) {
            let states = (0..=n)
                .map(|k| {
                    let t = (k as f64 / stages as f64).min(1.0);
                    std::array::from_fn(|i| self.x0[i] + t * (self.goal[i] - self.x0[i]))
                })
                .collect();
            (states, vec![[0.0; NU]; n])
        };
        let (x_init, u_init) = match &self.initial_guess.trajectory {
            TrajectoryGuess::Zeros => (vec![[0.0; NX]; n + 1], vec![[0.0; NU]; n]),
            TrajectoryGuess::Linear => reach(n),
            TrajectoryGuess::Reach(stages) => reach((*stages).min(n)),
            TrajectoryGuess::Given { states, controls } => (
                states.iter().map(|s| to_x(s)).collect(),
                controls
                    .iter()
                    .map(|c| std::array::from_fn(|i| c[i]))
                    .collect(),
            ),
        };
        let w_init = match &self.initial_guess.gain {
            Some(rows) => SMatrix::from_fn(|a, b| rows[a][b]),
            None => SMatrix::zeros(),
        };
        Ok(Resolved {
            disc,
            horizon: n,
            x0: SVector::from_column_slice(&self.x0),
            goal: SVector::from_column_slice(&self.goal),
            terminal_constraint: self.terminal_constraint,
            q,
            r,
            qn,
            x_lower,
            x_upper,
            u_lower,
            u_upper,
            form: rb.form,
            alpha: rb.alpha,
            robust_stages,
            weights,
            eps,
            eigengap_tol: rb.eigengap_tol,
            hessian: self.hessian,
            x_init,
            u_init,
            w_init,
            p,
            e0,
            sigma_w,
            margin: rb.margin,
            smoothing: rb.smoothing,
            s_inv,
        })
    }
}

fn mat_or_zero<const N: usize>(w: &Option<Weight>) -> SMatrix<f64, N, N> {
    w.as_ref()
        .map(|w| w.matrix())
        .unwrap_or_else(SMatrix::zeros)
}

fn check_eps(v: &[f64]) -> Result<(), ScenarioError> {
    match v.iter().find(|e| !(e.is_finite() && **e > 0.0)) {
        Some(e) => Err(ScenarioError::InvalidEps(format!(
            "must be positive and finite, got {e}"
        ))),
        None => Ok(()),
    }
}
