//! What every factorisation of a symmetric indefinite matrix shares: the trait, the inertia,
//! the errors, the ordering and the choice of backend.
//!
//! In: a [`SymmetricPattern`] and an [`Ordering`], then values in the pattern's order.
//! Out: the factorisation's [`Inertia`] (positive, negative and zero pivots of `D` in
//! `P A P^T = L D L^T`) and solutions of `A x = b`, behind [`SymmetricFactorization`];
//! [`LinsolveError`] when the input is bad. Which backend a KKT system takes is
//! [`LinearSolver`] (decided in one place, the KKT system's construction).

use serde::{Deserialize, Serialize};
use thiserror::Error;

use super::ordering::Ordering;
use super::pattern::SymmetricPattern;

/// Errors of the linear solver.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LinsolveError {
    /// The pattern is not a valid upper-triangular CSC structure.
    #[error("invalid pattern: {0}")]
    InvalidPattern(String),
    /// A custom ordering is not a permutation of `0..n`.
    #[error("invalid ordering: {0}")]
    InvalidOrdering(String),
    /// A matrix entry is NaN or infinite.
    #[error("matrix entry {index} (column {col}) is not finite")]
    NonFinite {
        /// Position in the values array.
        index: usize,
        /// Column of the entry.
        col: usize,
    },
    /// `values` or a right-hand side has the wrong length.
    #[error("length {got} does not match the expected {expected}")]
    WrongLength {
        /// Expected length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// `factor` or `solve` was called before `analyze`, or `solve` after a failed `factor`.
    #[error("no valid factorisation available")]
    NotFactored,
    /// The backend could not allocate or analyse.
    #[error("factorisation backend failed: {0}")]
    Backend(String),
    /// The band factorisation refuses a pattern without a usable band structure.
    #[error("no usable band structure: {0}")]
    NoBandStructure(String),
    /// The stage factorisation refuses a matrix (or a problem offers none): why.
    #[error("no stage structure: {0}")]
    NoStageStructure(String),
}

/// KKT matrices from this dimension on go to the band factorisation under
/// [`LinearSolver::Auto`]. Below it a band saves little, and on small dense problems the
/// elimination order decides more than the band (docs/decisions/linear-solver.md): a
/// trajectory of 400 pendulum stages is about this size.
pub const AUTO_BAND_MIN_DIM: usize = 2000;

/// KKT matrices below this dimension go to the stage-structured factorisation under
/// [`LinearSolver::Auto`] when the problem offers one: there the band factors on one core
/// ([`band::SPLIT_MIN_ROWS`](super::band::SPLIT_MIN_ROWS)), and the stage recursion does the
/// same elimination with fewer operations; from it on the band's two segments use both cores
/// (docs/decisions/stage-kkt-backend.md).
pub const AUTO_STRUCTURED_MAX_DIM: usize = super::band::SPLIT_MIN_ROWS;

/// Which factorisation the KKT system uses (IPOPT's `linear_solver`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinearSolver {
    /// The stage-structured factorisation the problem offers below
    /// [`AUTO_STRUCTURED_MAX_DIM`]; otherwise the band factorisation for long banded matrices
    /// (dimension at least [`AUTO_BAND_MIN_DIM`] and a pattern the band analysis accepts),
    /// faer's otherwise.
    #[default]
    Auto,
    /// faer's general sparse `L D L^T` ([`FaerLdlt`](super::FaerLdlt)) with the chosen ordering.
    Faer,
    /// The band `L D L^T` with a dense border
    /// ([`BandLdlt`](crate::linalg::BandLdlt)); falls back to faer when the pattern has no
    /// usable band.
    Banded,
    /// The stage-structured `L D L^T` a trajectory program offers
    /// ([`StageLdlt`](crate::linalg::StageLdlt), through
    /// [`NlpProblem::structured_kkt`](crate::nlp::NlpProblem::structured_kkt)); falls back to
    /// [`LinearSolver::Banded`] (the reason in the log) for problems and forms it does not
    /// cover.
    Structured,
}

/// Signs of the pivots of `D`: equal to the inertia of the matrix when the factorisation exists.
///
/// A factorisation that stops early reports the pivots it took, fewer than the dimension, and
/// cannot be used to solve: at a zero pivot (`zero` is 1), or, for a KKT system on the band
/// path, as soon as its pivots show more negative eigenvalues than constraint rows
/// ([`BandLdlt::watch_negative_rows`](crate::linalg::BandLdlt::watch_negative_rows)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Inertia {
    /// Positive pivots.
    pub positive: usize,
    /// Negative pivots.
    pub negative: usize,
    /// Zero pivots; when nonzero the factorisation stopped there and cannot be used to solve.
    pub zero: usize,
}

/// A symmetric factorisation: symbolic analysis once per pattern, numeric factorisation per
/// set of values, then any number of solves.
pub trait SymmetricFactorization {
    /// Orders the matrix and computes the symbolic factor.
    fn analyze(
        &mut self,
        pattern: &SymmetricPattern,
        ordering: &Ordering,
    ) -> Result<(), LinsolveError>;
    /// Factors the matrix with these values (in the pattern's order) and returns the inertia.
    /// A zero pivot is not an error: it shows in [`Inertia::zero`]; an early stop shows as
    /// fewer pivots than rows (see [`Inertia`]).
    fn factor(&mut self, values: &[f64]) -> Result<Inertia, LinsolveError>;
    /// Overwrites `rhs` with `A^-1 rhs`, using the last successful factorisation.
    fn solve_in_place(&mut self, rhs: &mut [f64]) -> Result<(), LinsolveError>;
    /// Entries of the factor `L` (with its diagonal), a measure of fill.
    fn factor_nnz(&self) -> usize;
}
