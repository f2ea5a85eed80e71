//! What a finished solve returns: the iterate, all multipliers, per-iteration records, counts
//! and timings.
//!
//! In: the algorithm's final state mapped back to the user's (unscaled, unrelaxed) problem.
//! Out: [`Solution`], [`IterationRecord`] (with its [`StepTag`]), [`SolveStats`],
//! [`DerivativeReport`].

use serde::{Deserialize, Serialize};

use super::status::Status;
use crate::linalg::LinearSolver;

/// One line of the iteration log.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IterationRecord {
    /// Iteration number (0 is the starting point).
    pub iter: usize,
    /// Unscaled objective (in restoration: the restoration objective).
    pub objective: f64,
    /// Constraint violation (max norm, unscaled, of the original problem).
    pub inf_pr: f64,
    /// Scaled dual infeasibility (max norm) of the problem being solved.
    pub inf_du: f64,
    /// `log10` of the barrier parameter.
    pub lg_mu: f64,
    /// Max norm of the primal step.
    pub d_norm: f64,
    /// `log10` of the Hessian perturbation `delta_w`, if one was used.
    pub lg_rg: Option<f64>,
    /// Step size of the bound multipliers.
    pub alpha_du: f64,
    /// Primal step size.
    pub alpha_pr: f64,
    /// Number of line-search trials.
    pub ls: usize,
    /// IPOPT's tags: the step type (`f`, `h`, `F`, `H`, `r`, `R`, ...) and info chars (`s`, `e`, `w`, ...).
    /// A short inline string (it reads as `&str`), so that recording an iteration does not
    /// allocate.
    pub tag: StepTag,
    /// Whether the iteration belongs to the restoration phase.
    pub restoration: bool,
}

/// The tag of an iteration: up to [`StepTag::CAPACITY`] bytes stored inline (`Copy`, no heap).
/// Reads as a `&str` through `Deref`; serialised as a string.
#[derive(Clone, Copy, Default, PartialEq, Eq, Hash)]
pub struct StepTag {
    len: u8,
    bytes: [u8; StepTag::CAPACITY],
}

impl StepTag {
    /// Bytes a tag holds; characters beyond are dropped.
    pub const CAPACITY: usize = 8;

    /// The tag from `s`, keeping the characters that fit.
    pub fn from_str_lossy(s: &str) -> Self {
        let mut t = Self::default();
        s.chars().for_each(|c| t.push(c));
        t
    }

    /// The tag as a string slice.
    pub fn as_str(&self) -> &str {
        // Only whole characters are ever stored, so the bytes are valid UTF-8.
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or("")
    }

    /// Appends `c` if it fits.
    pub fn push(&mut self, c: char) {
        let len = usize::from(self.len);
        let w = c.len_utf8();
        if len + w <= Self::CAPACITY {
            c.encode_utf8(&mut self.bytes[len..len + w]);
            self.len += w as u8;
        }
    }

    /// Prepends `c` if it fits.
    pub fn push_front(&mut self, c: char) {
        let len = usize::from(self.len);
        let w = c.len_utf8();
        if len + w <= Self::CAPACITY {
            self.bytes.copy_within(..len, w);
            c.encode_utf8(&mut self.bytes[..w]);
            self.len += w as u8;
        }
    }
}

impl std::ops::Deref for StepTag {
    type Target = str;
    fn deref(&self) -> &str {
        self.as_str()
    }
}

impl std::fmt::Debug for StepTag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        std::fmt::Debug::fmt(self.as_str(), f)
    }
}

impl std::fmt::Display for StepTag {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl From<&str> for StepTag {
    fn from(s: &str) -> Self {
        Self::from_str_lossy(s)
    }
}

impl PartialEq<str> for StepTag {
    fn eq(&self, other: &str) -> bool {
        self.as_str() == other
    }
}

impl PartialEq<&str> for StepTag {
    fn eq(&self, other: &&str) -> bool {
        self.as_str() == *other
    }
}

impl Serialize for StepTag {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> Deserialize<'de> for StepTag {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let s = String::deserialize(d)?;
        if s.len() > Self::CAPACITY {
            return Err(serde::de::Error::custom(format!(
                "iteration tag {s:?} is longer than {} bytes",
                Self::CAPACITY
            )));
        }
        Ok(Self::from_str_lossy(&s))
    }
}

/// Evaluation counts and timings of a solve.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct SolveStats {
    /// Objective evaluations.
    pub objective_evals: usize,
    /// Gradient evaluations.
    pub gradient_evals: usize,
    /// Constraint evaluations.
    pub constraint_evals: usize,
    /// Jacobian evaluations.
    pub jacobian_evals: usize,
    /// Hessian evaluations.
    pub hessian_evals: usize,
    /// Numeric factorisations of the KKT matrix.
    pub factorizations: usize,
    /// Triangular solves with the factors (iterative refinement included).
    pub linear_solves: usize,
    /// Seconds spent in the problem's callbacks.
    pub function_seconds: f64,
    /// Seconds spent in the KKT factorisation and solves (assembly included).
    pub linear_algebra_seconds: f64,
    /// Total wall-clock seconds of the solve.
    pub total_seconds: f64,
    /// The factorisation of the main KKT matrix (`banded` or `faer`, as chosen by
    /// [`Settings::linear_solver`](crate::ipm::Settings::linear_solver); the setting itself
    /// when the solve ended before the KKT analysis).
    pub linear_solver: LinearSolver,
}

/// One entry flagged by the derivative test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DerivativeMismatch {
    /// What the entry is: "gradient", "jacobian" or "hessian".
    pub kind: String,
    /// Row (constraint index for the Jacobian, 0 for the gradient).
    pub row: usize,
    /// Column (variable index).
    pub col: usize,
    /// The value the problem returned.
    pub given: f64,
    /// The finite-difference estimate.
    pub estimate: f64,
    /// `|given - estimate| / max(1, |estimate|)`.
    pub relative_error: f64,
}

/// Result of the finite-difference derivative test.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct DerivativeReport {
    /// Entries compared.
    pub checked: usize,
    /// Entries whose relative error exceeds `derivative_test_tol`, worst first.
    pub mismatches: Vec<DerivativeMismatch>,
}

/// The result of a finished solve (whatever its status).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Solution {
    /// How the solve ended.
    pub status: Status,
    /// Final iterate, length `n`.
    pub x: Vec<f64>,
    /// Unscaled objective at `x`.
    pub objective: f64,
    /// Constraint values `c(x)`, length `m`.
    pub constraints: Vec<f64>,
    /// Constraint multipliers, IPOPT's sign: `grad f + J^T lambda - z_L + z_U = 0`.
    pub lambda: Vec<f64>,
    /// Lower-bound multipliers, length `n`.
    pub z_lower: Vec<f64>,
    /// Upper-bound multipliers, length `n`.
    pub z_upper: Vec<f64>,
    /// Iterations done (restoration included).
    pub iterations: usize,
    /// One record per iteration, the starting point first.
    pub records: Vec<IterationRecord>,
    /// Unscaled dual infeasibility (max norm).
    pub dual_infeasibility: f64,
    /// Unscaled constraint violation (max norm, against the original bounds).
    pub constraint_violation: f64,
    /// Unscaled complementarity (max norm).
    pub complementarity: f64,
    /// Scaled overall NLP error, the quantity compared with `tol`.
    pub nlp_error: f64,
    /// Evaluation counts and timings.
    pub stats: SolveStats,
    /// The derivative test's findings, when it ran.
    pub derivative_report: Option<DerivativeReport>,
    /// Details of the ending (where an invalid number was, what a callback said, ...).
    pub message: String,
}

impl Solution {
    /// The final iterate with its multipliers, to start another solve of a program of the
    /// same layout ([`super::Settings::warm_start`]).
    pub fn warm_start(&self) -> super::WarmStart {
        super::WarmStart {
            x: self.x.clone(),
            lambda: self.lambda.clone(),
            z_lower: self.z_lower.clone(),
            z_upper: self.z_upper.clone(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::StepTag;

    #[test]
    fn step_tag_reads_and_serialises_as_a_string() {
        let mut t = StepTag::default();
        t.push('s');
        t.push_front('h');
        t.push('e');
        assert_eq!(t, "hse");
        assert_eq!(format!("{t} {t:?}"), "hse \"hse\"");
        let json = serde_json::to_string(&t).expect("serialise");
        assert_eq!(json, "\"hse\"");
        let back: StepTag = serde_json::from_str(&json).expect("deserialise");
        assert_eq!(back, t);
        // Characters beyond the capacity are dropped; a longer string does not deserialise.
        let long = StepTag::from_str_lossy("abcdefghij");
        assert_eq!(long.len(), StepTag::CAPACITY);
        assert!(serde_json::from_str::<StepTag>("\"abcdefghij\"").is_err());
    }
}
