//! The model interface: a robot's continuous dynamics `xdot = f(x, u; params)`.
//!
//! In: nothing but the user's equations. Out: a type implementing [`Model`], whose
//! [`Model::dynamics`] is generic over the scalar, so `f64` and every dual-number type of
//! `num-dual` run the same code (that is where the exact derivatives come from). Users normally
//! write models with the [`crate::model!`] macro rather than implementing the trait by hand.

use crate::derivatives::TaylorPolynomial;
use num_dual::DualNum;
use std::sync::Arc;
use thiserror::Error;

/// The scalar a model's dynamics are written over: `f64` or any `num-dual` dual number.
///
/// Arithmetic with `f64` works on the right-hand side (`x * 2.0`, `x + 1.0`) and comparisons with
/// `f64` work directly (`x > 0.5`); the [`crate::model!`] macro also rewrites `2.0 * x` for you.
pub trait Scalar: DualNum<Primitive = f64> + Copy + Send + Sync {}

impl<T: DualNum<Primitive = f64> + Copy + Send + Sync> Scalar for T {}

/// One state or control: its name, unit and optional box bounds (infinite when unbounded).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VarInfo {
    /// Name as written in the model, e.g. `"theta"`.
    pub name: &'static str,
    /// Physical unit, e.g. `"rad/s"` (empty when dimensionless or not given).
    pub unit: &'static str,
    /// Lower bound (`f64::NEG_INFINITY` when unbounded).
    pub lower: f64,
    /// Upper bound (`f64::INFINITY` when unbounded).
    pub upper: f64,
}

/// One physical parameter of a model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ParamInfo {
    /// Name as written in the model, e.g. `"m"`.
    pub name: &'static str,
    /// Default value.
    pub default: f64,
    /// Physical unit, e.g. `"kg"`.
    pub unit: &'static str,
    /// The parameter's doc comment.
    pub doc: &'static str,
}

/// Static description of a model: names, units, bounds and parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelInfo {
    /// The model type's name, e.g. `"Pendulum"`.
    pub name: &'static str,
    /// The model's doc comment.
    pub doc: &'static str,
    /// The states, in order.
    pub states: &'static [VarInfo],
    /// The controls, in order.
    pub controls: &'static [VarInfo],
    /// The parameters, in declaration order.
    pub params: &'static [ParamInfo],
}

impl ModelInfo {
    /// Index of the parameter called `name`.
    pub fn param_index(&self, name: &str) -> Option<usize> {
        self.params.iter().position(|p| p.name == name)
    }
}

/// Errors from setting up a model.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelError {
    /// No parameter of that name.
    #[error("model {model} has no parameter `{name}` (its parameters: {known})")]
    UnknownParameter {
        /// The model's name.
        model: &'static str,
        /// The name asked for.
        name: String,
        /// The parameters it does have, comma-separated.
        known: String,
    },
    /// A parameter value that is NaN or infinite.
    #[error("parameter `{name}` must be finite, got {value}")]
    NonFiniteParameter {
        /// The parameter's name.
        name: String,
        /// The value given.
        value: f64,
    },
}

/// A robot: `NX` states, `NU` controls, parameters, and continuous dynamics.
///
/// The sizes are const generics so that every derivative is computed with statically sized
/// dual numbers (no allocation per evaluation).
pub trait Model<const NX: usize, const NU: usize>: Clone + Send + Sync + 'static {
    /// Names, units, bounds and parameters.
    fn info() -> &'static ModelInfo;

    /// This model's names, units, bounds and parameters: [`Model::info`], except for a model
    /// defined at run time ([`crate::expr::ExprModel`]), whose description is per instance.
    /// Code that has the model should ask it rather than its type.
    fn model_info(&self) -> &'static ModelInfo {
        Self::info()
    }

    /// Current parameter values, in the order of [`ModelInfo::params`].
    fn params(&self) -> Vec<f64>;

    /// Set the parameter called `name`; the value must be finite.
    fn set_param(&mut self, name: &str, value: f64) -> Result<(), ModelError>;

    /// The continuous dynamics `xdot = f(x, u)`.
    fn dynamics<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> [D; NX];

    /// A term the model adds to each discrete step after the integration rule,
    /// `F(x, u) = rule(x, u) + term(x, u)` (a learned residual's mean, fitted to
    /// `x_{k+1} - rule(x_k, u_k)`), over any scalar; `None`, the default, for a model of
    /// continuous dynamics alone.
    fn step_term<D: Scalar>(&self, _x: &[D; NX], _u: &[D; NU]) -> Option<[D; NX]> {
        None
    }

    /// The step term's Taylor polynomials at `(x, u)`, one per state in the variables
    /// `(x, u)`, exact to the derivatives of `order`, where the model has them cheaper than
    /// through dual numbers: the derivative code then adds their coefficients to the rule's
    /// derivatives instead of differentiating [`Model::step_term`]. They must agree with it.
    /// `None`, the default: through dual numbers.
    fn step_term_taylor(
        &self,
        _x: &[f64; NX],
        _u: &[f64; NU],
        _order: usize,
    ) -> Option<Arc<[TaylorPolynomial]>> {
        None
    }
}

/// Code that runs on a model chosen at run time (for example by name from a registry), with the
/// model's sizes known statically inside [`ModelVisitor::visit`].
pub trait ModelVisitor {
    /// What the visit produces.
    type Output;
    /// Run on the model.
    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Self::Output;
}

/// The error [`Model::set_param`] implementations return for an unknown name.
pub fn unknown_parameter(info: &ModelInfo, name: &str) -> ModelError {
    ModelError::UnknownParameter {
        model: info.name,
        name: name.to_string(),
        known: info
            .params
            .iter()
            .map(|p| p.name)
            .collect::<Vec<_>>()
            .join(", "),
    }
}
