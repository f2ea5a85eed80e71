//! The interface between a nonlinear program and the interior-point solver.
//!
//! In: a problem `min f(x)  s.t.  c_L <= c(x) <= c_U,  x_L <= x <= x_U` (equalities where
//! `c_L = c_U`, infinite bounds allowed), its sparsity declared once as triplets, values filled
//! each iteration into that fixed pattern. Out: whatever the solver asks for. The solver knows
//! nothing about trajectories; everything it needs comes through [`NlpProblem`].

use thiserror::Error;

use crate::linalg::{LinsolveError, StructuredKkt};

/// A problem's refusal to evaluate at a point (outside the model's domain, a non-finite value).
///
/// In the line search the solver cuts the step back; at the starting point the solve ends with
/// the status "invalid number detected".
#[derive(Debug, Clone, PartialEq, Error)]
#[error("evaluation failed: {0}")]
pub struct EvalError(pub String);

impl EvalError {
    /// An evaluation error with this message.
    pub fn new(message: impl Into<String>) -> Self {
        EvalError(message.into())
    }
}

/// A smooth nonlinear program, as the interior-point solver sees it.
///
/// Sparsity: [`NlpProblem::jacobian_structure`] and [`NlpProblem::hessian_structure`] are called
/// once per solve; the value callbacks then fill `values` in exactly that order. Duplicate
/// entries in a structure are allowed and summed. The Hessian structure lists the lower triangle
/// only (`row >= col`).
///
/// `Send`, because the solver runs on a thread of rayon's pool ([`crate::ipm::solve_with`]).
pub trait NlpProblem: Send {
    /// Number of variables `n`.
    fn num_variables(&self) -> usize;
    /// Number of general constraints `m`.
    fn num_constraints(&self) -> usize;
    /// Bounds on the variables (`f64::NEG_INFINITY` / `f64::INFINITY` where absent); slices of length `n`.
    fn variable_bounds(&self, lower: &mut [f64], upper: &mut [f64]);
    /// Bounds on the constraints (equal for equalities); slices of length `m`.
    fn constraint_bounds(&self, lower: &mut [f64], upper: &mut [f64]);
    /// The starting point; a slice of length `n`.
    fn initial_point(&self, x: &mut [f64]);
    /// `(row, col)` of every structurally nonzero entry of the constraint Jacobian `dc/dx`.
    fn jacobian_structure(&self) -> Vec<(usize, usize)>;
    /// `(row, col)`, `row >= col`, of every structurally nonzero entry of the lower triangle of
    /// the Lagrangian Hessian. Empty when [`NlpProblem::has_exact_hessian`] is false.
    fn hessian_structure(&self) -> Vec<(usize, usize)>;
    /// The objective `f(x)`.
    fn objective(&mut self, x: &[f64]) -> Result<f64, EvalError>;
    /// The gradient of the objective; `grad` has length `n`.
    fn gradient(&mut self, x: &[f64], grad: &mut [f64]) -> Result<(), EvalError>;
    /// The constraint values `c(x)`; `c` has length `m`.
    fn constraints(&mut self, x: &[f64], c: &mut [f64]) -> Result<(), EvalError>;
    /// The Jacobian values, in the order of [`NlpProblem::jacobian_structure`].
    fn jacobian_values(&mut self, x: &[f64], values: &mut [f64]) -> Result<(), EvalError>;
    /// The values of `obj_factor * hess f(x) + sum_i lambda_i hess c_i(x)`, in the order of
    /// [`NlpProblem::hessian_structure`].
    fn hessian_values(
        &mut self,
        x: &[f64],
        obj_factor: f64,
        lambda: &[f64],
        values: &mut [f64],
    ) -> Result<(), EvalError>;
    /// Whether [`NlpProblem::hessian_values`] is available; when false the solver uses a
    /// limited-memory quasi-Newton (L-BFGS) approximation.
    fn has_exact_hessian(&self) -> bool {
        true
    }
    /// A stage-structured factorisation of the KKT matrix, for problems that have stages
    /// (a trajectory program, which knows its stage sizes at compile time), used under
    /// [`LinearSolver::Structured`](crate::linalg::LinearSolver::Structured). The default
    /// offers none; the error says why, for the solver's log, and the band backend factors.
    fn structured_kkt(&self) -> Result<StructuredKkt, LinsolveError> {
        Err(LinsolveError::NoStageStructure(
            "the problem offers no stage structure".into(),
        ))
    }
}
