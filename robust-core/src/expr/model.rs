//! A robot from expressions: its description, its validation and compilation, and the dispatch
//! from its run-time sizes to a statically sized [`ExprModel<NX, NU>`].
//!
//! In: a [`ModelSpec`] (states and controls with bounds, parameters with defaults, one
//! expression per state derivative). Out: a [`RuntimeModel`] (validated, compiled, sizes known
//! at run time) or a typed [`ModelSpecError`]; [`visit`] then runs a [`ModelVisitor`] on it as an
//! [`ExprModel<NX, NU>`], which implements [`Model`] like any [`crate::model!`] robot.

use super::{ExpressionError, Names, Program, parse};
use crate::model::{Model, ModelError, ModelInfo, ModelVisitor, ParamInfo, Scalar, VarInfo};
use std::collections::HashSet;
use std::sync::{Arc, Mutex};
use thiserror::Error;

/// One state or control of a [`ModelSpec`].
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    /// The name the expressions use.
    pub name: String,
    /// Lower bound (`-inf` when unbounded).
    pub lower: f64,
    /// Upper bound (`inf` when unbounded).
    pub upper: f64,
}

impl Variable {
    /// An unbounded variable.
    pub fn free(name: &str) -> Self {
        Variable {
            name: name.to_string(),
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
        }
    }

    /// A variable in `[lower, upper]`.
    pub fn bounded(name: &str, lower: f64, upper: f64) -> Self {
        Variable {
            name: name.to_string(),
            lower,
            upper,
        }
    }
}

/// One parameter of a [`ModelSpec`] and its default value.
#[derive(Debug, Clone, PartialEq)]
pub struct Parameter {
    /// The name the expressions use.
    pub name: String,
    /// Its default value.
    pub value: f64,
}

/// A robot described by expressions, before validation.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ModelSpec {
    /// The model's name (shown in logs and reports).
    pub name: String,
    /// The states, in order.
    pub states: Vec<Variable>,
    /// The controls, in order.
    pub controls: Vec<Variable>,
    /// The parameters, in order.
    pub params: Vec<Parameter>,
    /// `xdot_i = dynamics[i]`, one expression per state.
    pub dynamics: Vec<String>,
}

/// Calls `$m!` with the supported `(nx, nu)` pairs: the one list of them.
macro_rules! with_sizes {
    ($m:ident) => {
        $m!((1, 1), (2, 1), (3, 1), (4, 1), (2, 2), (4, 2), (6, 2))
    };
}

macro_rules! size_list {
    ($(($nx:literal, $nu:literal)),* $(,)?) => {
        &[$(($nx, $nu)),*]
    };
}

/// The `(nx, nu)` pairs [`visit`] supports. Each instantiates the whole generic solve and
/// simulate path in every binary that visits (the compile time of each was measured: see
/// `docs/expressions.md`).
pub const SUPPORTED_SIZES: &[(usize, usize)] = with_sizes!(size_list);

/// What is wrong with a [`ModelSpec`].
#[derive(Debug, Clone, PartialEq, Error)]
pub enum ModelSpecError {
    /// A model with no state.
    #[error("a model needs at least one state")]
    NoStates,
    /// A name that is not an identifier, or is taken by a function or a constant.
    #[error(
        "`{0}` cannot be a name: use letters, digits and `_`, not starting with a digit, and not a function name or `pi`"
    )]
    InvalidName(String),
    /// The same name twice among the states, controls and parameters.
    #[error("the name `{0}` is used twice")]
    DuplicateName(String),
    /// Not one dynamics expression per state.
    #[error("dynamics: expected one expression per state ({expected}), got {found}")]
    DynamicsCount {
        /// Number of states.
        expected: usize,
        /// Number of expressions.
        found: usize,
    },
    /// A lower bound above its upper bound, or a NaN bound.
    #[error("bounds of `{name}` are the wrong way round: lower {lower} > upper {upper}")]
    CrossedBounds {
        /// The variable.
        name: String,
        /// Lower bound.
        lower: f64,
        /// Upper bound.
        upper: f64,
    },
    /// A parameter default that is NaN or infinite.
    #[error("parameter `{name}` must be finite, got {value}")]
    NonFiniteParameter {
        /// The parameter.
        name: String,
        /// Its value.
        value: f64,
    },
    /// An expression that does not compile.
    #[error(transparent)]
    Expression(#[from] ExpressionError),
    /// Sizes without an instantiation of the solve path.
    #[error(
        "a model with {nx} states and {nu} controls is not supported (supported (states, controls): {})",
        supported_list()
    )]
    UnsupportedSize {
        /// Number of states.
        nx: usize,
        /// Number of controls.
        nu: usize,
    },
}

fn supported_list() -> String {
    SUPPORTED_SIZES
        .iter()
        .map(|(nx, nu)| format!("({nx}, {nu})"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// What every copy of one run-time model shares: the parsed expressions and the description.
#[derive(Debug)]
struct Definition {
    info: &'static ModelInfo,
    states: Vec<String>,
    controls: Vec<String>,
    param_names: Vec<String>,
    texts: Vec<String>,
    dynamics: Vec<super::Ast>,
}

/// A validated, compiled robot whose sizes are known at run time.
#[derive(Debug, Clone)]
pub struct RuntimeModel {
    definition: Arc<Definition>,
    params: Vec<f64>,
    program: Arc<Program>,
}

const RESERVED: &[&str] = &[
    "sin", "cos", "tan", "exp", "log", "ln", "sqrt", "tanh", "abs", "pow", "min", "max", "pi",
];

fn check_name(name: &str, seen: &mut HashSet<String>) -> Result<(), ModelSpecError> {
    let mut chars = name.chars();
    let identifier = chars.next().is_some_and(|c| c.is_alphabetic() || c == '_')
        && chars.all(|c| c.is_alphanumeric() || c == '_');
    if !identifier || RESERVED.contains(&name) {
        return Err(ModelSpecError::InvalidName(name.to_string()));
    }
    if !seen.insert(name.to_string()) {
        return Err(ModelSpecError::DuplicateName(name.to_string()));
    }
    Ok(())
}

fn check_bounds(v: &Variable) -> Result<(), ModelSpecError> {
    if v.lower <= v.upper {
        Ok(())
    } else {
        Err(ModelSpecError::CrossedBounds {
            name: v.name.clone(),
            lower: v.lower,
            upper: v.upper,
        })
    }
}

impl RuntimeModel {
    /// Validates and compiles `spec`.
    pub fn new(spec: &ModelSpec) -> Result<Self, ModelSpecError> {
        if spec.states.is_empty() {
            return Err(ModelSpecError::NoStates);
        }
        let mut seen = HashSet::new();
        for v in spec.states.iter().chain(&spec.controls) {
            check_name(&v.name, &mut seen)?;
            check_bounds(v)?;
        }
        for p in &spec.params {
            check_name(&p.name, &mut seen)?;
            if !p.value.is_finite() {
                return Err(ModelSpecError::NonFiniteParameter {
                    name: p.name.clone(),
                    value: p.value,
                });
            }
        }
        if spec.dynamics.len() != spec.states.len() {
            return Err(ModelSpecError::DynamicsCount {
                expected: spec.states.len(),
                found: spec.dynamics.len(),
            });
        }
        let dynamics = spec
            .dynamics
            .iter()
            .enumerate()
            .map(|(i, text)| {
                parse(text).map_err(|e| ExpressionError {
                    what: format!("dynamics[{i}]"),
                    text: text.clone(),
                    source: e.into(),
                })
            })
            .collect::<Result<Vec<_>, _>>()?;
        let definition = Arc::new(Definition {
            info: intern_info(spec),
            states: spec.states.iter().map(|v| v.name.clone()).collect(),
            controls: spec.controls.iter().map(|v| v.name.clone()).collect(),
            param_names: spec.params.iter().map(|p| p.name.clone()).collect(),
            texts: spec.dynamics.clone(),
            dynamics,
        });
        let params = spec.params.iter().map(|p| p.value).collect();
        Self::compiled(definition, params)
    }

    /// Compiles the definition's expressions with the parameter values `params`.
    fn compiled(definition: Arc<Definition>, params: Vec<f64>) -> Result<Self, ModelSpecError> {
        let named: Vec<(String, f64)> = definition
            .param_names
            .iter()
            .cloned()
            .zip(params.iter().copied())
            .collect();
        let names = Names {
            states: &definition.states,
            controls: &definition.controls,
            params: &named,
        };
        let program =
            Program::compile_all(&definition.dynamics, &names).map_err(|(i, source)| {
                ExpressionError {
                    what: format!("dynamics[{i}]"),
                    text: definition.texts[i].clone(),
                    source,
                }
            })?;
        Ok(RuntimeModel {
            definition,
            params,
            program: Arc::new(program),
        })
    }

    /// Names, bounds and parameters.
    pub fn info(&self) -> &'static ModelInfo {
        self.definition.info
    }

    /// Number of states.
    pub fn nx(&self) -> usize {
        self.definition.states.len()
    }

    /// Number of controls.
    pub fn nu(&self) -> usize {
        self.definition.controls.len()
    }

    /// Current parameter values, in declaration order.
    pub fn params(&self) -> &[f64] {
        &self.params
    }

    /// The compiled dynamics: one program with one result per state.
    pub fn program(&self) -> &Program {
        &self.program
    }

    /// Sets the parameter called `name` (recompiling the dynamics, whose constants fold it in).
    pub fn set_param(&mut self, name: &str, value: f64) -> Result<(), ModelError> {
        let Some(index) = self.definition.param_names.iter().position(|n| n == name) else {
            return Err(crate::model::unknown_parameter(self.info(), name));
        };
        if !value.is_finite() {
            return Err(ModelError::NonFiniteParameter {
                name: name.to_string(),
                value,
            });
        }
        let mut params = self.params.clone();
        params[index] = value;
        // The expressions compiled once already; with other constants they compile again.
        *self = Self::compiled(self.definition.clone(), params)
            .expect("expressions that compiled once compile with other parameter values");
        Ok(())
    }
}

/// The `'static` description [`Model::info`] needs, shared by every model with the same
/// description (so that building the same model again does not grow the process).
fn intern_info(spec: &ModelSpec) -> &'static ModelInfo {
    static INTERNED: Mutex<Vec<&'static ModelInfo>> = Mutex::new(Vec::new());
    static STRINGS: Mutex<Vec<&'static str>> = Mutex::new(Vec::new());
    let intern = |s: &str| -> &'static str {
        let mut strings = STRINGS.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(found) = strings.iter().find(|t| **t == s) {
            return found;
        }
        let leaked: &'static str = Box::leak(s.to_string().into_boxed_str());
        strings.push(leaked);
        leaked
    };
    let var = |v: &Variable| VarInfo {
        name: intern(&v.name),
        unit: "",
        lower: v.lower,
        upper: v.upper,
    };
    let states: Vec<VarInfo> = spec.states.iter().map(var).collect();
    let controls: Vec<VarInfo> = spec.controls.iter().map(var).collect();
    let params: Vec<ParamInfo> = spec
        .params
        .iter()
        .map(|p| ParamInfo {
            name: intern(&p.name),
            default: p.value,
            unit: "",
            doc: "",
        })
        .collect();
    let name = intern(if spec.name.is_empty() {
        "expression model"
    } else {
        &spec.name
    });
    let mut interned = INTERNED.lock().unwrap_or_else(|e| e.into_inner());
    let same = |i: &&&'static ModelInfo| {
        i.name == name && i.states == states && i.controls == controls && i.params == params
    };
    if let Some(found) = interned.iter().find(same) {
        return found;
    }
    let info: &'static ModelInfo = Box::leak(Box::new(ModelInfo {
        name,
        doc: "A model defined at run time by expressions.",
        states: Box::leak(states.into_boxed_slice()),
        controls: Box::leak(controls.into_boxed_slice()),
        params: Box::leak(params.into_boxed_slice()),
    }));
    interned.push(info);
    info
}

/// A [`RuntimeModel`] with its sizes as const generics: a [`Model`] like any other.
///
/// Its description is per instance ([`Model::model_info`]); the type-level [`Model::info`] has
/// no instance to ask and returns a description without states or controls, so that code which
/// asks the type rather than the model fails with a dimension error instead of using wrong
/// bounds.
#[derive(Debug, Clone)]
pub struct ExprModel<const NX: usize, const NU: usize>(RuntimeModel);

impl<const NX: usize, const NU: usize> ExprModel<NX, NU> {
    /// `model` at its sizes, or `None` when they are not `(NX, NU)`.
    pub fn new(model: RuntimeModel) -> Option<Self> {
        (model.nx() == NX && model.nu() == NU).then_some(ExprModel(model))
    }

    /// The run-time model inside.
    pub fn runtime(&self) -> &RuntimeModel {
        &self.0
    }
}

static TYPE_INFO: ModelInfo = ModelInfo {
    name: "expression model",
    doc: "A model defined at run time: its description is the instance's (Model::model_info).",
    states: &[],
    controls: &[],
    params: &[],
};

impl<const NX: usize, const NU: usize> Model<NX, NU> for ExprModel<NX, NU> {
    fn info() -> &'static ModelInfo {
        &TYPE_INFO
    }

    fn model_info(&self) -> &'static ModelInfo {
        self.0.info()
    }

    fn params(&self) -> Vec<f64> {
        self.0.params.clone()
    }

    fn set_param(&mut self, name: &str, value: f64) -> Result<(), ModelError> {
        self.0.set_param(name, value)
    }

    fn dynamics<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> [D; NX] {
        let mut xdot = [D::zero(); NX];
        self.0.program.eval_into(x, u, &mut xdot);
        xdot
    }
}

/// Runs `visitor` on `model` as the [`ExprModel`] of its sizes, or says which sizes exist.
pub fn visit<V: ModelVisitor>(
    model: RuntimeModel,
    visitor: V,
) -> Result<V::Output, ModelSpecError> {
    macro_rules! dispatch {
        ($(($nx:literal, $nu:literal)),* $(,)?) => {
            match (model.nx(), model.nu()) {
                $(($nx, $nu) => Ok(visitor.visit(ExprModel::<$nx, $nu>(model))),)*
                (nx, nu) => Err(ModelSpecError::UnsupportedSize { nx, nu }),
            }
        };
    }
    with_sizes!(dispatch)
}
