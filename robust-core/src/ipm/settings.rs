//! Solver settings: one struct, IPOPT's option names and defaults, validated before a solve.
//!
//! In: the values a user sets (or [`Settings::default`]). Out: a [`Settings`] the algorithm reads,
//! or a [`SettingsError`] naming the offending field.

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::linalg::{LinearSolver, Ordering};

/// How the Hessian of the Lagrangian is obtained (IPOPT's `hessian_approximation`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum HessianApproximation {
    /// The problem's exact Hessian (falls back to L-BFGS when the problem has none).
    #[default]
    Exact,
    /// A limited-memory BFGS approximation built from gradient differences.
    LimitedMemory,
}

/// How the barrier parameter is updated (IPOPT's `mu_strategy`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MuStrategy {
    /// Fiacco-McCormick: `mu` falls once the barrier problem is solved to `barrier_tol_factor *
    /// mu` (IPOPT's default).
    #[default]
    Monotone,
    /// IPOPT's adaptive update: in free mode `mu` is set every iteration by an oracle
    /// (`mu_oracle`: the quality function, IPOPT's default, or LOQO's rule); when free mode
    /// stops making progress (`adaptive_mu_globalization`) the solver switches to monotone
    /// decreases until it does again.
    Adaptive,
}

/// How the adaptive update sets `mu` in free mode (IPOPT's `mu_oracle`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MuOracle {
    /// IPOPT's default: `mu = sigma avg(s z)` with the centring parameter `sigma` that
    /// minimises a quality function of the step it gives (the linearised dual and primal
    /// infeasibility and the complementarity after the fraction-to-the-boundary step), found by
    /// a golden-section search over the affine-scaling and centring steps. Costs one solve per
    /// iteration more than the other rules, no factorisation.
    #[default]
    QualityFunction,
    /// LOQO's rule: `sigma = 0.1 min(0.05 (1 - xi) / xi, 2)^3` from the centrality
    /// `xi = min(s z) / avg(s z)`.
    Loqo,
}

/// When the adaptive barrier update leaves free mode (IPOPT's `adaptive_mu_globalization`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AdaptiveMuGlobalization {
    /// A free-mode iterate must be acceptable to a filter of the objective and the constraint
    /// violation of the earlier ones, with a margin (IPOPT's default).
    #[default]
    ObjConstrFilter,
    /// The primal-dual error must fall below `adaptive_mu_kkterror_red_fact` times one of the
    /// last `adaptive_mu_kkterror_red_iters` accepted values.
    KktError,
}

/// Which finite-difference derivative test runs at the starting point (IPOPT's `derivative_test`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum DerivativeTest {
    /// No test.
    #[default]
    None,
    /// Gradient and constraint Jacobian.
    FirstOrder,
    /// Gradient, Jacobian and the Hessian of the Lagrangian.
    SecondOrder,
}

/// A starting point with multipliers, replacing the default initialisation.
///
/// Multipliers follow IPOPT's sign convention: `grad f + J^T lambda - z_L + z_U = 0`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct WarmStart {
    /// Primal values, length `n`.
    pub x: Vec<f64>,
    /// Constraint multipliers, length `m`.
    pub lambda: Vec<f64>,
    /// Lower-bound multipliers, length `n` (ignored where a bound is infinite).
    pub z_lower: Vec<f64>,
    /// Upper-bound multipliers, length `n` (ignored where a bound is infinite).
    pub z_upper: Vec<f64>,
}

/// Options of the interior-point solver; `Default` gives IPOPT 3.14's defaults.
///
/// Field names are IPOPT's option names, so IPOPT's documentation describes each one.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Settings {
    /// Desired convergence tolerance on the scaled optimality error.
    pub tol: f64,
    /// Maximum number of iterations (restoration iterations included).
    pub max_iter: usize,
    /// Maximum wall-clock time in seconds.
    pub max_wall_time: f64,
    /// Tolerance of the "acceptable" termination.
    pub acceptable_tol: f64,
    /// Number of consecutive acceptable iterations that end the solve.
    pub acceptable_iter: usize,
    /// Acceptable threshold on the unscaled constraint violation.
    pub acceptable_constr_viol_tol: f64,
    /// Acceptable threshold on the unscaled dual infeasibility.
    pub acceptable_dual_inf_tol: f64,
    /// Acceptable threshold on the unscaled complementarity.
    pub acceptable_compl_inf_tol: f64,
    /// Acceptable relative change of the objective between iterations.
    pub acceptable_obj_change_tol: f64,
    /// Threshold on the unscaled dual infeasibility for optimality.
    pub dual_inf_tol: f64,
    /// Threshold on the unscaled constraint violation for optimality.
    pub constr_viol_tol: f64,
    /// Threshold on the unscaled complementarity for optimality.
    pub compl_inf_tol: f64,
    /// Iterates with a component above this magnitude are "diverging".
    pub diverging_iterates_tol: f64,
    /// Initial barrier parameter.
    pub mu_init: f64,
    /// Barrier update: monotone (the default) or adaptive.
    pub mu_strategy: MuStrategy,
    /// Adaptive update: `mu` stays below this factor times the average complementarity at the
    /// first update.
    pub mu_max_fact: f64,
    /// Adaptive update: the rule that sets `mu` in free mode.
    pub mu_oracle: MuOracle,
    /// Quality-function oracle: the largest centring parameter `sigma`.
    pub sigma_max: f64,
    /// Quality-function oracle: the smallest centring parameter `sigma`.
    pub sigma_min: f64,
    /// Quality-function oracle: at most this many golden-section steps.
    pub quality_function_max_section_steps: usize,
    /// Quality-function oracle: the search stops once its interval is shorter than this
    /// fraction of its upper end.
    pub quality_function_section_sigma_tol: f64,
    /// Adaptive update: the test that keeps free mode.
    pub adaptive_mu_globalization: AdaptiveMuGlobalization,
    /// Adaptive update, filter globalisation: the margin is this factor times the optimality
    /// error (at most `filter_max_margin`).
    pub filter_margin_fact: f64,
    /// Adaptive update, filter globalisation: the largest margin.
    pub filter_max_margin: f64,
    /// Adaptive update, KKT-error globalisation: free mode continues while the primal-dual error falls below
    /// `adaptive_mu_kkterror_red_fact` times one of the last this many accepted values.
    pub adaptive_mu_kkterror_red_iters: usize,
    /// Adaptive update: required reduction of the primal-dual error in free mode.
    pub adaptive_mu_kkterror_red_fact: f64,
    /// Adaptive update: on the switch to monotone mode, `mu` is this factor times the average
    /// complementarity.
    pub adaptive_mu_monotone_init_factor: f64,
    /// Lower bound on the barrier parameter.
    pub mu_min: f64,
    /// A barrier subproblem is solved when its error is below this factor times mu.
    pub barrier_tol_factor: f64,
    /// Linear decrease factor of mu.
    pub mu_linear_decrease_factor: f64,
    /// Superlinear decrease power of mu.
    pub mu_superlinear_decrease_power: f64,
    /// Lower bound of the fraction-to-the-boundary parameter tau.
    pub tau_min: f64,
    /// Absolute push of the starting point into the bounds.
    pub bound_push: f64,
    /// Relative push (fraction of the bound interval) of the starting point.
    pub bound_frac: f64,
    /// Absolute push of the slacks into their bounds.
    pub slack_bound_push: f64,
    /// Relative push of the slacks into their bounds.
    pub slack_bound_frac: f64,
    /// Relative relaxation of every bound before the solve (times `max(1, |bound|)`, at most
    /// `constr_viol_tol`).
    pub bound_relax_factor: f64,
    /// Initial value of the bound multipliers.
    pub bound_mult_init_val: f64,
    /// Least-squares multipliers larger than this are discarded (set to zero).
    pub constr_mult_init_max: f64,
    /// Gradient-based scaling: largest gradient entry after scaling.
    pub nlp_scaling_max_gradient: f64,
    /// Gradient-based scaling: smallest scaling factor.
    pub nlp_scaling_min_value: f64,
    /// Additional scaling of the objective.
    pub obj_scaling_factor: f64,
    /// Safeguard of the bound multipliers against the primal Hessian.
    pub kappa_sigma: f64,
    /// Weight of the linear damping term for variables with one bound.
    pub kappa_d: f64,
    /// Maximum number of second-order corrections per iteration.
    pub max_soc: usize,
    /// Required reduction of the infeasibility by each second-order correction.
    pub kappa_soc: f64,
    /// Watchdog: after this many consecutive iterations whose step the line search shortened,
    /// full steps are tried without the acceptance test (0 switches the watchdog off).
    pub watchdog_shortened_iter_trigger: usize,
    /// Watchdog: full steps taken before the solver returns to the point where the watchdog
    /// started and backtracks from there.
    pub watchdog_trial_iter_max: usize,
    /// Filter: factor of the largest allowed constraint violation.
    pub theta_max_fact: f64,
    /// Filter: factor of the violation below which f-type steps need Armijo.
    pub theta_min_fact: f64,
    /// Armijo relaxation factor.
    pub eta_phi: f64,
    /// Switching condition: multiplier of the violation.
    pub delta: f64,
    /// Switching condition: exponent of the decrease of the barrier function.
    pub s_phi: f64,
    /// Switching condition: exponent of the violation.
    pub s_theta: f64,
    /// Filter margin on the violation.
    pub gamma_theta: f64,
    /// Filter margin on the barrier function.
    pub gamma_phi: f64,
    /// Safety factor of the smallest step size.
    pub alpha_min_frac: f64,
    /// Orders of magnitude the barrier objective may grow in one step.
    pub obj_max_inc: f64,
    /// First Hessian perturbation tried when the inertia is wrong.
    pub first_hessian_perturbation: f64,
    /// Smallest Hessian perturbation.
    pub min_hessian_perturbation: f64,
    /// Largest Hessian perturbation; above it the step computation fails.
    pub max_hessian_perturbation: f64,
    /// Increase factor of the perturbation the first time.
    pub perturb_inc_fact_first: f64,
    /// Increase factor of the perturbation afterwards.
    pub perturb_inc_fact: f64,
    /// Decrease factor of the perturbation from one iteration to the next.
    pub perturb_dec_fact: f64,
    /// Size of the Jacobian regularisation delta_c (times mu to the exponent below).
    pub jacobian_regularization_value: f64,
    /// Exponent of mu in the Jacobian regularisation.
    pub jacobian_regularization_exponent: f64,
    /// Regularise the constraints (`delta_c` above) in every factorisation, not only after a
    /// singular one. On by default, unlike IPOPT: IPOPT's factorisations pivot, ours do not, so
    /// a constraint row eliminated before its variables has the pivot `-delta_c`, which at
    /// `delta_c = 0` costs a factorisation (the band ordering of a trajectory starts and ends
    /// at constraint rows; docs/decisions/linear-solver.md, "Constraint regularisation").
    pub perturb_always_cd: bool,
    /// Reduction of the violation that ends the restoration phase.
    pub required_infeasibility_reduction: f64,
    /// Hessian source.
    pub hessian_approximation: HessianApproximation,
    /// Number of pairs kept by L-BFGS.
    pub limited_memory_max_history: usize,
    /// Finite-difference derivative test at the starting point.
    pub derivative_test: DerivativeTest,
    /// Relative perturbation of the derivative test.
    pub derivative_test_perturbation: f64,
    /// Relative error above which the derivative test reports an entry.
    pub derivative_test_tol: f64,
    /// Starting point and multipliers replacing the default initialisation.
    pub warm_start: Option<WarmStart>,
    /// Bound push of a warm-started primal point.
    pub warm_start_bound_push: f64,
    /// Relative bound push of a warm-started primal point.
    pub warm_start_bound_frac: f64,
    /// Smallest bound multiplier of a warm start.
    pub warm_start_mult_bound_push: f64,
    /// Minimum number of iterative-refinement steps per solve. 0 (IPOPT: 1): the refinement
    /// works on the condensed KKT system, whose residual already decides whether a step is
    /// needed; IPOPT's required step refines its full, uncondensed system instead.
    pub min_refinement_steps: usize,
    /// Maximum number of iterative-refinement steps per solve.
    pub max_refinement_steps: usize,
    /// Iterative refinement stops when the relative residual is below this.
    pub residual_ratio_max: f64,
    /// A relative residual above this marks the matrix as singular.
    pub residual_ratio_singular: f64,
    /// Fill-reducing ordering of the KKT matrix. A `Custom` permutation applies to the main KKT
    /// matrix, laid out as `[x_free, slacks | lambda | L-BFGS block]` (fixed variables removed,
    /// one slack per inequality in constraint order); one of another length ends the solve
    /// with `InvalidOption`. The restoration phase's larger matrix uses AMD.
    pub ordering: Ordering,
    /// The KKT factorisation (IPOPT's `linear_solver`): `auto` (the default) takes the
    /// stage-structured `L D L^T` the problem offers for KKT matrices below
    /// [`AUTO_STRUCTURED_MAX_DIM`](crate::linalg::AUTO_STRUCTURED_MAX_DIM) rows, else the band
    /// `L D L^T` with the dense rows (the gain `W`) last for KKT matrices of at least
    /// [`AUTO_BAND_MIN_DIM`](crate::linalg::AUTO_BAND_MIN_DIM) rows with a usable band, and
    /// faer's sparse `L D L^T` otherwise; `banded` asks for the band at any size (falling back
    /// to faer, with a message, when the pattern has none); `faer` always takes faer's;
    /// `structured` the stage-structured `L D L^T` the problem offers
    /// ([`NlpProblem::structured_kkt`](crate::nlp::NlpProblem::structured_kkt)), falling back
    /// to `banded`, with a message, for problems and forms without one. On the
    /// band path [`Ordering::Amd`] means the band ordering. The solution's
    /// [`SolveStats::linear_solver`](crate::ipm::SolveStats::linear_solver) says which ran.
    pub linear_solver: LinearSolver,
}

impl Default for Settings {
    fn default() -> Self {
        Settings {
            tol: 1e-8,
            max_iter: 3000,
            max_wall_time: 1e20,
            acceptable_tol: 1e-6,
            acceptable_iter: 15,
            acceptable_constr_viol_tol: 1e-2,
            acceptable_dual_inf_tol: 1e10,
            acceptable_compl_inf_tol: 1e-2,
            acceptable_obj_change_tol: 1e20,
            dual_inf_tol: 1.0,
            constr_viol_tol: 1e-4,
            compl_inf_tol: 1e-4,
            diverging_iterates_tol: 1e20,
            mu_init: 0.1,
            mu_strategy: MuStrategy::Monotone,
            mu_max_fact: 1000.0,
            mu_oracle: MuOracle::QualityFunction,
            sigma_max: 100.0,
            sigma_min: 1e-6,
            quality_function_max_section_steps: 8,
            quality_function_section_sigma_tol: 1e-2,
            adaptive_mu_globalization: AdaptiveMuGlobalization::ObjConstrFilter,
            filter_margin_fact: 1e-5,
            filter_max_margin: 1.0,
            adaptive_mu_kkterror_red_iters: 4,
            adaptive_mu_kkterror_red_fact: 0.9999,
            adaptive_mu_monotone_init_factor: 0.8,
            mu_min: 1e-11,
            barrier_tol_factor: 10.0,
            mu_linear_decrease_factor: 0.2,
            mu_superlinear_decrease_power: 1.5,
            tau_min: 0.99,
            bound_push: 1e-2,
            bound_frac: 1e-2,
            slack_bound_push: 1e-2,
            slack_bound_frac: 1e-2,
            bound_relax_factor: 1e-8,
            bound_mult_init_val: 1.0,
            constr_mult_init_max: 1e3,
            nlp_scaling_max_gradient: 100.0,
            nlp_scaling_min_value: 1e-8,
            obj_scaling_factor: 1.0,
            kappa_sigma: 1e10,
            kappa_d: 1e-5,
            max_soc: 4,
            kappa_soc: 0.99,
            watchdog_shortened_iter_trigger: 10,
            watchdog_trial_iter_max: 3,
            theta_max_fact: 1e4,
            theta_min_fact: 1e-4,
            eta_phi: 1e-8,
            delta: 1.0,
            s_phi: 2.3,
            s_theta: 1.1,
            gamma_theta: 1e-5,
            gamma_phi: 1e-8,
            alpha_min_frac: 0.05,
            obj_max_inc: 5.0,
            first_hessian_perturbation: 1e-4,
            min_hessian_perturbation: 1e-20,
            max_hessian_perturbation: 1e20,
            perturb_inc_fact_first: 100.0,
            perturb_inc_fact: 8.0,
            perturb_dec_fact: 1.0 / 3.0,
            jacobian_regularization_value: 1e-8,
            jacobian_regularization_exponent: 0.25,
            perturb_always_cd: true,
            required_infeasibility_reduction: 0.9,
            hessian_approximation: HessianApproximation::Exact,
            limited_memory_max_history: 6,
            derivative_test: DerivativeTest::None,
            derivative_test_perturbation: 1e-8,
            derivative_test_tol: 1e-4,
            warm_start: None,
            warm_start_bound_push: 1e-3,
            warm_start_bound_frac: 1e-3,
            warm_start_mult_bound_push: 1e-3,
            min_refinement_steps: 0,
            max_refinement_steps: 10,
            residual_ratio_max: 1e-10,
            residual_ratio_singular: 1e-5,
            ordering: Ordering::Amd,
            linear_solver: LinearSolver::Auto,
        }
    }
}

/// An option given by name and text ([`Settings::set_option`]) that cannot be applied.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum OptionError {
    /// No setting has this name.
    #[error("unknown solver option `{0}` (the names are IPOPT's, as in `Settings`)")]
    Unknown(String),
    /// The text is not a value of the option's type.
    #[error("solver option `{name}`: cannot read `{value}` ({reason})")]
    Value {
        /// The option.
        name: String,
        /// The text given.
        value: String,
        /// What was expected.
        reason: String,
    },
    /// The value is of the right type but out of range.
    #[error("invalid solver setting: {0}")]
    Invalid(#[from] SettingsError),
}

impl Settings {
    /// Sets the option `name` (IPOPT's option name, the field's) from its text, as an IPOPT
    /// options file would: a number (`1e-3`, `500`), `yes`/`no` or `true`/`false` for a
    /// switch, a name for a choice (`banded`, `limited-memory`; `-` and `_` alike). The
    /// settings are validated with the new value; on any error they are left unchanged.
    /// Options that hold data (a `custom` ordering, a warm start) are not settable by text.
    pub fn set_option(&mut self, name: &str, value: &str) -> Result<(), OptionError> {
        // A warm start's vectors can be long; they take no part in the round trip through JSON.
        let warm_start = self.warm_start.take();
        let result = self.set_option_by_json(name, value);
        self.warm_start = warm_start;
        result
    }

    /// [`Self::set_option`] on the settings as a JSON object: the field replaced, the object
    /// read back and validated.
    fn set_option_by_json(&mut self, name: &str, value: &str) -> Result<(), OptionError> {
        use serde_json::Value;
        let bad = |reason: &str| OptionError::Value {
            name: name.to_string(),
            value: value.to_string(),
            reason: reason.to_string(),
        };
        let mut all = serde_json::to_value(&*self).map_err(|e| bad(&e.to_string()))?;
        let slot = all
            .as_object_mut()
            .and_then(|fields| fields.get_mut(name))
            .ok_or_else(|| OptionError::Unknown(name.to_string()))?;
        let text = value.trim();
        *slot = match slot {
            Value::Number(_) => {
                let number = if let Ok(i) = text.parse::<u64>() {
                    serde_json::Number::from(i)
                } else {
                    text.parse::<f64>()
                        .ok()
                        .and_then(serde_json::Number::from_f64)
                        .ok_or_else(|| bad("expected a finite number"))?
                };
                Value::Number(number)
            }
            Value::Bool(_) => match text {
                "yes" | "true" => Value::Bool(true),
                "no" | "false" => Value::Bool(false),
                _ => return Err(bad("expected yes or no")),
            },
            // A choice: a unit variant by name (also over a `custom` ordering).
            Value::String(_) | Value::Object(_) => Value::String(text.replace('-', "_")),
            _ => return Err(bad("this option is not set by text")),
        };
        let new: Settings = serde_json::from_value(all).map_err(|e| bad(&e.to_string()))?;
        new.validate()?;
        *self = new;
        Ok(())
    }
}

/// A setting outside its valid range.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{field} {requirement}, got {value}")]
pub struct SettingsError {
    /// The field's name (IPOPT's option name).
    pub field: &'static str,
    /// What the value must satisfy, e.g. "must be positive".
    pub requirement: &'static str,
    /// The rejected value, formatted.
    pub value: String,
}

fn positive(field: &'static str, v: f64) -> Result<(), SettingsError> {
    if v > 0.0 && !v.is_nan() {
        Ok(())
    } else {
        Err(SettingsError {
            field,
            requirement: "must be positive",
            value: format!("{v}"),
        })
    }
}

fn nonnegative(field: &'static str, v: f64) -> Result<(), SettingsError> {
    if v >= 0.0 {
        Ok(())
    } else {
        Err(SettingsError {
            field,
            requirement: "must be non-negative",
            value: format!("{v}"),
        })
    }
}

fn open_unit(field: &'static str, v: f64) -> Result<(), SettingsError> {
    if v > 0.0 && v < 1.0 {
        Ok(())
    } else {
        Err(SettingsError {
            field,
            requirement: "must lie in (0, 1)",
            value: format!("{v}"),
        })
    }
}

fn above_one(field: &'static str, v: f64) -> Result<(), SettingsError> {
    if v > 1.0 {
        Ok(())
    } else {
        Err(SettingsError {
            field,
            requirement: "must be greater than 1",
            value: format!("{v}"),
        })
    }
}

impl Settings {
    /// Checks every field's range; the error names the first offending field.
    pub fn validate(&self) -> Result<(), SettingsError> {
        positive("tol", self.tol)?;
        positive("max_wall_time", self.max_wall_time)?;
        positive("acceptable_tol", self.acceptable_tol)?;
        positive(
            "acceptable_constr_viol_tol",
            self.acceptable_constr_viol_tol,
        )?;
        positive("acceptable_dual_inf_tol", self.acceptable_dual_inf_tol)?;
        positive("acceptable_compl_inf_tol", self.acceptable_compl_inf_tol)?;
        positive("acceptable_obj_change_tol", self.acceptable_obj_change_tol)?;
        positive("dual_inf_tol", self.dual_inf_tol)?;
        positive("constr_viol_tol", self.constr_viol_tol)?;
        nonnegative("compl_inf_tol", self.compl_inf_tol)?;
        positive("diverging_iterates_tol", self.diverging_iterates_tol)?;
        positive("mu_init", self.mu_init)?;
        positive("mu_max_fact", self.mu_max_fact)?;
        positive("sigma_max", self.sigma_max)?;
        nonnegative("sigma_min", self.sigma_min)?;
        if !(0.0..1.0).contains(&self.quality_function_section_sigma_tol) {
            return Err(SettingsError {
                field: "quality_function_section_sigma_tol",
                requirement: "must lie in [0, 1)",
                value: format!("{}", self.quality_function_section_sigma_tol),
            });
        }
        open_unit("filter_margin_fact", self.filter_margin_fact)?;
        positive("filter_max_margin", self.filter_max_margin)?;
        positive(
            "adaptive_mu_kkterror_red_iters",
            self.adaptive_mu_kkterror_red_iters as f64,
        )?;
        open_unit(
            "adaptive_mu_kkterror_red_fact",
            self.adaptive_mu_kkterror_red_fact,
        )?;
        open_unit(
            "adaptive_mu_monotone_init_factor",
            self.adaptive_mu_monotone_init_factor,
        )?;
        positive("mu_min", self.mu_min)?;
        positive("barrier_tol_factor", self.barrier_tol_factor)?;
        open_unit("mu_linear_decrease_factor", self.mu_linear_decrease_factor)?;
        if !(self.mu_superlinear_decrease_power > 1.0 && self.mu_superlinear_decrease_power < 2.0) {
            return Err(SettingsError {
                field: "mu_superlinear_decrease_power",
                requirement: "must lie in (1, 2)",
                value: format!("{}", self.mu_superlinear_decrease_power),
            });
        }
        open_unit("tau_min", self.tau_min)?;
        positive("bound_push", self.bound_push)?;
        if !(self.bound_frac > 0.0 && self.bound_frac <= 0.5) {
            return Err(SettingsError {
                field: "bound_frac",
                requirement: "must lie in (0, 0.5]",
                value: format!("{}", self.bound_frac),
            });
        }
        positive("slack_bound_push", self.slack_bound_push)?;
        if !(self.slack_bound_frac > 0.0 && self.slack_bound_frac <= 0.5) {
            return Err(SettingsError {
                field: "slack_bound_frac",
                requirement: "must lie in (0, 0.5]",
                value: format!("{}", self.slack_bound_frac),
            });
        }
        nonnegative("bound_relax_factor", self.bound_relax_factor)?;
        positive("bound_mult_init_val", self.bound_mult_init_val)?;
        nonnegative("constr_mult_init_max", self.constr_mult_init_max)?;
        positive("nlp_scaling_max_gradient", self.nlp_scaling_max_gradient)?;
        positive("nlp_scaling_min_value", self.nlp_scaling_min_value)?;
        positive("obj_scaling_factor", self.obj_scaling_factor)?;
        above_one("kappa_sigma", self.kappa_sigma)?;
        nonnegative("kappa_d", self.kappa_d)?;
        open_unit("kappa_soc", self.kappa_soc)?;
        positive(
            "watchdog_trial_iter_max",
            self.watchdog_trial_iter_max as f64,
        )?;
        positive("theta_max_fact", self.theta_max_fact)?;
        positive("theta_min_fact", self.theta_min_fact)?;
        if !(self.eta_phi > 0.0 && self.eta_phi < 0.5) {
            return Err(SettingsError {
                field: "eta_phi",
                requirement: "must lie in (0, 0.5)",
                value: format!("{}", self.eta_phi),
            });
        }
        positive("delta", self.delta)?;
        above_one("s_phi", self.s_phi)?;
        above_one("s_theta", self.s_theta)?;
        open_unit("gamma_theta", self.gamma_theta)?;
        open_unit("gamma_phi", self.gamma_phi)?;
        open_unit("alpha_min_frac", self.alpha_min_frac)?;
        above_one("obj_max_inc", self.obj_max_inc)?;
        positive(
            "first_hessian_perturbation",
            self.first_hessian_perturbation,
        )?;
        positive("min_hessian_perturbation", self.min_hessian_perturbation)?;
        positive("max_hessian_perturbation", self.max_hessian_perturbation)?;
        above_one("perturb_inc_fact_first", self.perturb_inc_fact_first)?;
        above_one("perturb_inc_fact", self.perturb_inc_fact)?;
        open_unit("perturb_dec_fact", self.perturb_dec_fact)?;
        nonnegative(
            "jacobian_regularization_value",
            self.jacobian_regularization_value,
        )?;
        nonnegative(
            "jacobian_regularization_exponent",
            self.jacobian_regularization_exponent,
        )?;
        open_unit(
            "required_infeasibility_reduction",
            self.required_infeasibility_reduction,
        )?;
        if self.limited_memory_max_history == 0 {
            return Err(SettingsError {
                field: "limited_memory_max_history",
                requirement: "must be at least 1",
                value: "0".into(),
            });
        }
        positive(
            "derivative_test_perturbation",
            self.derivative_test_perturbation,
        )?;
        positive("derivative_test_tol", self.derivative_test_tol)?;
        positive("warm_start_bound_push", self.warm_start_bound_push)?;
        if !(self.warm_start_bound_frac > 0.0 && self.warm_start_bound_frac <= 0.5) {
            return Err(SettingsError {
                field: "warm_start_bound_frac",
                requirement: "must lie in (0, 0.5]",
                value: format!("{}", self.warm_start_bound_frac),
            });
        }
        positive(
            "warm_start_mult_bound_push",
            self.warm_start_mult_bound_push,
        )?;
        if self.min_refinement_steps > self.max_refinement_steps {
            return Err(SettingsError {
                field: "min_refinement_steps",
                requirement: "must not exceed max_refinement_steps",
                value: format!("{}", self.min_refinement_steps),
            });
        }
        positive("residual_ratio_max", self.residual_ratio_max)?;
        positive("residual_ratio_singular", self.residual_ratio_singular)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        assert_eq!(Settings::default().validate(), Ok(()));
    }

    #[test]
    fn negative_tol_is_named() {
        let s = Settings {
            tol: -1.0,
            ..Settings::default()
        };
        let e = s.validate().unwrap_err();
        assert_eq!(e.field, "tol");
        assert_eq!(e.to_string(), "tol must be positive, got -1");
    }

    #[test]
    fn nan_is_rejected() {
        let s = Settings {
            mu_init: f64::NAN,
            ..Settings::default()
        };
        assert_eq!(s.validate().unwrap_err().field, "mu_init");
    }

    #[test]
    fn options_are_set_by_name_and_text() {
        let mut s = Settings::default();
        s.set_option("mu_init", "1e-3").unwrap();
        s.set_option("max_iter", "500").unwrap();
        s.set_option("tol", "1").unwrap();
        s.set_option("linear_solver", "banded").unwrap();
        s.set_option("hessian_approximation", "limited-memory")
            .unwrap();
        s.set_option("ordering", "natural").unwrap();
        assert_eq!(s.mu_init, 1e-3);
        assert_eq!(s.max_iter, 500);
        assert_eq!(s.tol, 1.0);
        assert_eq!(s.linear_solver, LinearSolver::Banded);
        assert_eq!(s.hessian_approximation, HessianApproximation::LimitedMemory);
        assert_eq!(s.ordering, Ordering::Natural);
        // A custom ordering is replaced by a named one.
        s.ordering = Ordering::Custom(vec![0]);
        s.set_option("ordering", "amd").unwrap();
        assert_eq!(s.ordering, Ordering::Amd);
    }

    #[test]
    fn setting_an_option_keeps_the_warm_start() {
        let warm = WarmStart {
            x: vec![0.1 + 0.2, -1e-300, 7.0],
            lambda: vec![f64::MAX],
            z_lower: vec![1.0; 3],
            z_upper: vec![0.5; 3],
        };
        let mut s = Settings {
            warm_start: Some(warm.clone()),
            ..Settings::default()
        };
        s.set_option("mu_init", "1e-4").unwrap();
        assert_eq!(s.mu_init, 1e-4);
        assert_eq!(s.warm_start.as_ref(), Some(&warm));
        // It is not settable by text, and an attempt leaves it in place.
        assert!(s.set_option("warm_start", "yes").is_err());
        assert_eq!(s.warm_start.as_ref(), Some(&warm));
    }

    #[test]
    fn bad_options_are_named_and_change_nothing() {
        let mut s = Settings::default();
        let before = s.clone();
        assert_eq!(
            s.set_option("mu_start", "0.1"),
            Err(OptionError::Unknown("mu_start".to_string()))
        );
        for (name, value) in [
            ("mu_init", "small"),
            ("mu_init", "nan"),
            ("max_iter", "1.5"),
            ("max_iter", "-3"),
            ("linear_solver", "mumps"),
        ] {
            let e = s.set_option(name, value).unwrap_err();
            assert!(
                matches!(e, OptionError::Value { .. }),
                "{name}={value}: {e}"
            );
            assert!(e.to_string().contains(name), "{e}");
        }
        let e = s.set_option("mu_init", "-1").unwrap_err();
        assert!(matches!(
            e,
            OptionError::Invalid(SettingsError {
                field: "mu_init",
                ..
            })
        ));
        assert_eq!(s, before);
    }
}
