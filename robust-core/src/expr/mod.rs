//! Robots, stage costs and path constraints defined at run time by expressions.
//!
//! In: text, such as `"(torque - b*omega - m*g*l*sin(theta)) / (m*l^2)"`, and the names it may
//! use. Out: [`Program`]s (flat instruction lists evaluated generically over [`crate::Scalar`],
//! so dual numbers give their exact Jacobians and second and third derivatives just as for a
//! [`crate::model!`] robot) and, from a [`ModelSpec`], a [`RuntimeModel`] that [`visit`] hands to
//! a [`crate::ModelVisitor`] as an [`ExprModel<NX, NU>`] of the right sizes.
//!
//! The pipeline is parse ([`parse`]: text to [`Ast`], errors name the column and the token),
//! then compile ([`Program::compile`]: names resolved, parameters and constants folded, the tree
//! flattened to postfix code), then evaluate ([`Program::eval`]: one loop over the code, a stack
//! of scalars). The language: numbers, names, `+ - * / ^`, unary `-`, parentheses, the
//! functions `sin cos tan exp log sqrt tanh abs` and `pow(a, b)`, `min(a, b)`, `max(a, b)`
//! (piecewise without `if`), and the constant `pi`.

mod compile;
mod extras;
mod file;
mod model;
mod parse;

pub use compile::{Binary, Function, Instr, Names, Program};
pub use extras::{ExprCost, ExprPath};
pub use file::ModelFile;
pub use model::{
    ExprModel, ModelSpec, ModelSpecError, Parameter, RuntimeModel, SUPPORTED_SIZES, Variable, visit,
};
pub use parse::{Ast, BinaryOp, ParseError, parse};

use thiserror::Error;

/// Why an expression cannot be compiled.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
pub enum ExprError {
    /// The text does not parse.
    #[error(transparent)]
    Parse(#[from] ParseError),
    /// A name that is no state, control, parameter or constant.
    #[error("column {column}: unknown name `{name}` (known: {known})")]
    UnknownName {
        /// The name.
        name: String,
        /// 1-based column.
        column: usize,
        /// The names that are known, comma-separated.
        known: String,
    },
    /// A function that does not exist.
    #[error(
        "column {column}: unknown function `{name}` (known: sin, cos, tan, exp, log, sqrt, tanh, \
         abs, pow, min, max)"
    )]
    UnknownFunction {
        /// The name.
        name: String,
        /// 1-based column.
        column: usize,
    },
    /// A function called with the wrong number of arguments.
    #[error("column {column}: `{function}` takes {expected} argument(s), got {found}")]
    Arity {
        /// The function.
        function: String,
        /// How many it takes.
        expected: usize,
        /// How many were given.
        found: usize,
        /// 1-based column of the function's name.
        column: usize,
    },
}

/// An [`ExprError`] with the expression it is about and where that expression sits
/// (`dynamics[1]`, `path[0]`, `stage_cost`).
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("{what} `{text}`: {source}")]
pub struct ExpressionError {
    /// Where the expression sits, e.g. `dynamics[1]`.
    pub what: String,
    /// The expression.
    pub text: String,
    /// Why it does not compile.
    pub source: ExprError,
}

/// Parses and compiles one expression.
pub fn compile(text: &str, names: &Names) -> Result<Program, ExprError> {
    Program::compile(&parse(text)?, names)
}
