//! Robust trajectory optimisation with a local feedback policy.
//!
//! A trajectory `(X, U)` and a time-invariant feedback gain `W` are optimised together in one
//! nonlinear program whose robust term bounds how far one step of the closed loop
//! `dx_{k+1} = (A_k + B_k W) dx_k` can stretch an ellipsoid of deviations (Kolaric et al.,
//! ICRA 2020). Data flows one way through the modules:
//!
//! * [`model`](mod@model): a robot's continuous dynamics, generic over the scalar (written
//!   with [`model!`](macro@model));
//! * [`derivatives`]: discretisation (Euler, RK4) and exact derivatives from dual numbers;
//! * [`nlp`]: the interface every nonlinear program implements for the solver;
//! * [`linsolve`], [`kkt`], [`ipm`]: the sparse primal-dual interior-point solver;
//! * [`transcription`], [`robust`]: a model and a scenario turned into an NLP, with the robust term;
//! * [`policy`]: feedback policy classes beyond the constant gain, composed with the robust term;
//! * [`sim`], [`lqr`], [`report`], [`plot`]: closed-loop evaluation, baselines, JSON and figures.

// The `model!` macro expands to `::robust_core::...` paths; this makes them resolve here too.
extern crate self as robust_core;

pub mod band_ldlt;
pub mod banded;
pub mod derivatives;
pub mod ipm;
pub mod kkt;
pub mod linsolve;
pub mod lqr;
pub mod model;
pub mod nlp;
pub mod plot;
pub mod policy;
pub mod report;
pub mod robust;
pub mod sim;
pub mod transcription;

pub use model::{Model, ModelError, ModelInfo, ModelVisitor, ParamInfo, Scalar, VarInfo};
pub use num_dual;
pub use robust_macros::model;
