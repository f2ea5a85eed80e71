//! The robust term `d_max,k` of one stage, its Danskin gradient and its Gauss-Newton Hessian.
//!
//! In: the Jacobians `A_k`, `B_k` of the discrete dynamics at `(x_k, u_k)` (and, for
//! derivatives, their second derivatives from
//! [`SecondDerivatives`](crate::derivatives::SecondDerivatives)), the gain `W` (nu x nx) and the
//! stage's weights `S_k`, `P`. Out: `d_max,k = lambda_max(H_k)` with
//! `H_k = S_k^-1/2 M_k^T P M_k S_k^-1/2`, `M_k = A_k + B_k W`, the relative eigengap, and the
//! derivatives with respect to `x_k`, `u_k` and `W`.
//!
//! The eigenproblem is solved numerically in `f64` for any `nx` (nalgebra's `SymmetricEigen`).
//! By Danskin's theorem the gradient of a simple top eigenvalue is the gradient of
//! `|P^1/2 M(z) w|^2` with `w = S^-1/2 v` held fixed (`v` the unit top eigenvector). When the
//! top eigenvalue is (nearly) repeated, `lambda_1 - lambda_j <= tol * lambda_1` for `j` in a
//! cluster of size `m > 1`, `lambda_max` has no gradient; we then return the average of the
//! cluster's Danskin gradients (an element of the subdifferential, the gradient of the smooth
//! function `trace(V_c^T H V_c) / m`) and the average of their Gauss-Newton Hessians, and report
//! the gap and the cluster size. The value stays `lambda_1`. Nothing here returns NaN: non-finite
//! input is an error.
//!
//! A spectrum with a smoothing width `mu > 0` ([`Spectrum::smoothed`]) stands for the smoothed
//! maximum `mu ln sum_j exp(lambda_j / mu)` instead, smooth where eigenvalues cross: its gradient
//! weights every direction's Danskin gradient by its softmax share, and [`smoothed_hessian`]
//! gives its Hessian.
//!
//! The folder, one concern a file (everything public is re-exported here): `spectrum` (the
//! weights and the eigen-decomposition of `H_k`), `gradient` (Danskin's gradient and the
//! residual Gauss-Newton Hessian built with it), `hessian` (the Gauss-Newton, spectral
//! Gauss-Newton and exact Hessians of the exact maximum, with the curvature passes), `smoothed`
//! (the smoothed maximum's Hessian) and [`propagated`] (the propagated form and the input
//! margins, the alternative to `d_max`).

mod gradient;
mod hessian;
pub mod propagated;
mod smoothed;
mod spectrum;

pub use gradient::{RobustDerivatives, derivatives, derivatives_with_spectrum};
pub use hessian::{
    Curvature, GaussNewton, RobustHessian, StageHessian, exact_hessian,
    exact_hessian_with_curvature, second_derivatives_with_curvature, spectral_gauss_newton,
};
pub use smoothed::{SmoothedHessian, smoothed_hessian};
pub use spectrum::{
    Spectrum, StageWeights, check_positive_definite, closed_loop, spectrum, symmetric_eigen,
    symmetric_eigen_2x2,
};

use thiserror::Error;

/// The default relative eigengap below which the top eigenvalues are treated as one cluster.
pub const DEFAULT_EIGENGAP_TOL: f64 = 1e-8;

/// Shares of a smoothed maximum at or below this get no curvature pass (their terms are that
/// small a fraction of the largest share's).
const CURVATURE_SHARE_MIN: f64 = 1e-20;

/// Errors from building the weights or evaluating the robust term.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RobustError {
    /// A weight matrix that is not symmetric positive definite.
    #[error("{name} is not symmetric positive definite ({reason})")]
    NotPositiveDefinite {
        /// Which matrix (`"S"`, `"P"`, ...).
        name: String,
        /// What fails: asymmetry, a non-positive eigenvalue, a non-finite entry.
        reason: String,
    },
    /// A NaN or infinite number in `A`, `B`, `W` or their derivatives.
    #[error("non-finite value in the robust term ({0})")]
    NonFinite(&'static str),
    /// The symmetric eigensolver did not converge.
    #[error("the symmetric eigensolver did not converge")]
    EigenFailed,
}
