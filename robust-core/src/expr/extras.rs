//! A scenario's stage cost and path constraints written as expressions.
//!
//! In: the expressions (`stage_cost = "0.1 * torque^2"`, `path = ["omega + 8"]`, meaning
//! `omega + 8 >= 0`) and the model whose names they use. Out: an [`ExprCost`] and an
//! [`ExprPath`], the [`StageCost`] and [`PathConstraints`] the transcription adds at every stage
//! `k = 0..N-1`, evaluated over the solver's dual numbers like the dynamics.

use super::{ExpressionError, Names, Program, compile};
use crate::model::{Model, Scalar};
use crate::transcription::{PathConstraints, StageCost};

/// The names of `model`'s states, controls and parameters, with the parameters' values.
fn names_of<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
) -> (Vec<String>, Vec<String>, Vec<(String, f64)>) {
    let info = model.model_info();
    let names = |vars: &[crate::model::VarInfo]| vars.iter().map(|v| v.name.to_string()).collect();
    let params = info
        .params
        .iter()
        .map(|p| p.name.to_string())
        .zip(model.params())
        .collect();
    (names(info.states), names(info.controls), params)
}

/// Compiles each of `texts` against `model`'s names; an error says which one (`what[i]`).
fn compile_all<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    texts: &[String],
    what: &str,
) -> Result<Vec<Program>, ExpressionError> {
    let (states, controls, params) = names_of(model);
    let names = Names {
        states: &states,
        controls: &controls,
        params: &params,
    };
    texts
        .iter()
        .enumerate()
        .map(|(i, text)| {
            compile(text, &names).map_err(|source| ExpressionError {
                what: if what == "stage_cost" {
                    what.to_string()
                } else {
                    format!("{what}[{i}]")
                },
                text: text.clone(),
                source,
            })
        })
        .collect()
}

/// A stage cost `l(x_k, u_k)` from one expression.
#[derive(Debug, Clone)]
pub struct ExprCost {
    program: Option<Program>,
}

impl ExprCost {
    /// The cost `text` over `model`'s names (`None`: no cost); an error says which expression
    /// and why.
    pub fn new<M: Model<NX, NU>, const NX: usize, const NU: usize>(
        model: &M,
        text: Option<&str>,
    ) -> Result<Self, ExpressionError> {
        let program = match text {
            Some(t) => compile_all(model, &[t.to_string()], "stage_cost")?.pop(),
            None => None,
        };
        Ok(ExprCost { program })
    }
}

impl<const NX: usize, const NU: usize> StageCost<NX, NU> for ExprCost {
    fn cost<D: Scalar>(&self, _stage: usize, x: &[D; NX], u: &[D; NU]) -> D {
        match &self.program {
            Some(p) => p.eval(x, u),
            None => D::zero(),
        }
    }

    fn is_active(&self) -> bool {
        self.program.is_some()
    }
}

/// Path constraints `g_i(x_k, u_k) >= 0` from expressions.
#[derive(Debug, Clone)]
pub struct ExprPath {
    programs: Vec<Program>,
}

impl ExprPath {
    /// The constraints `texts` over `model`'s names; an error says which
    /// expression and why.
    pub fn new<M: Model<NX, NU>, const NX: usize, const NU: usize>(
        model: &M,
        texts: &[String],
    ) -> Result<Self, ExpressionError> {
        Ok(ExprPath {
            programs: compile_all(model, texts, "path")?,
        })
    }
}

impl<const NX: usize, const NU: usize> PathConstraints<NX, NU> for ExprPath {
    fn count(&self) -> usize {
        self.programs.len()
    }

    fn value<D: Scalar>(&self, index: usize, _stage: usize, x: &[D; NX], u: &[D; NU]) -> D {
        self.programs[index].eval(x, u)
    }
}
