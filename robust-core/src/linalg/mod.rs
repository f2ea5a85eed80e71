//! The linear algebra under the interior-point solver: sparse symmetric indefinite
//! factorisations with inertia, behind one small trait.
//!
//! In: a symmetric matrix as the upper triangle of a CSC pattern ([`SymmetricPattern`], built
//! once) and its values (written in place each iteration). Out: the factorisation's
//! [`Inertia`] (positive, negative and zero pivots of `D` in `P A P^T = L D L^T`) and solutions
//! of `A x = b`. The pieces:
//!
//! * [`factor`]: the [`SymmetricFactorization`] trait, [`Inertia`], [`LinsolveError`] and the
//!   choice of backend [`LinearSolver`];
//! * [`pattern`]: [`SymmetricPattern`], its products, the pattern builders;
//! * [`ordering`]: [`Ordering`] and the band ordering;
//! * one file per backend: [`faer`] ([`FaerLdlt`], faer's `L D L^T`) and [`band`]
//!   ([`BandLdlt`], the blocked band `L D L^T` with a dense border); one folder, [`stage`]
//!   ([`StageLdlt`], the stage-structured `L D L^T` with compile-time stage sizes, which a
//!   trajectory program offers through [`StructuredKkt`]);
//! * [`vector`]: the dot products, norms and finiteness test of the solver and the backends.
//!
//! Nothing here knows the solver or the problem: the KKT system that assembles the matrix is
//! the solver's ([`crate::ipm::kkt`]).

pub mod band;
pub mod factor;
pub mod faer;
pub mod ordering;
pub mod pattern;
#[cfg(test)]
mod profile;
pub mod stage;
#[cfg(test)]
mod testing;
pub mod vector;

pub use band::BandLdlt;
pub use factor::{
    AUTO_BAND_MIN_DIM, AUTO_STRUCTURED_MAX_DIM, Inertia, LinearSolver, LinsolveError,
    SymmetricFactorization,
};
pub use faer::{FaerLdlt, Variant};
pub use ordering::{Ordering, band_ordering};
pub use pattern::{RowMatvec, SymmetricPattern, pattern_from_entries};
pub use stage::{StageFactorization, StageLdlt, StageRole, StructuredKkt};
pub use vector::{all_finite, max_abs};
