//! Robust trajectory optimisation with a local feedback policy.
//!
//! A trajectory `(X, U)` and a time-invariant feedback gain `W` are optimised together in one
//! nonlinear program whose robust term bounds how far one step of the closed loop
//! `dx_{k+1} = (A_k + B_k W) dx_k` can stretch an ellipsoid of deviations (Kolaric et al.,
//! ICRA 2020). Data flows one way through the modules:
//!
//! * [`model`](mod@model): a robot's continuous dynamics, generic over the scalar (written
//!   with [`model!`](macro@model)), or defined at run time by expressions ([`expr`]);
//! * [`derivatives`]: discretisation (Euler, RK4) and exact derivatives from dual numbers;
//! * [`nlp`]: the interface every nonlinear program implements for the solver;
//! * [`linalg`], [`ipm`] (with its KKT system [`ipm::kkt`]): the sparse primal-dual
//!   interior-point solver on faer's or the band `L D L^T`;
//! * [`transcription`], [`robust`]: a model and a scenario turned into an NLP, with the robust term;
//! * [`policy`]: feedback policy classes beyond the constant gain, composed with the robust term;
//! * [`noise`], [`sim`], [`lqr`], [`report`]: the noise model, closed-loop evaluation,
//!   baselines and JSON; `plot` (the default-on `plot` feature): figures.
//! * [`learn`]: plants that differ from the model, the residual learned by Gaussian processes,
//!   and the loop that alternates solving and learning.
//!
//! # Where to start
//!
//! A robot is a [`model!`](macro@model) block (the `robust-models` crate has six); a problem is
//! a [`transcription::Scenario`] (plain data, also read from TOML), solved by
//! [`transcription::solve_trajectory`] into a [`transcription::TrajectorySolution`] with the
//! trajectory, the gain `W` and `d_max,k` per stage; [`sim::compare`] with [`lqr::tvlqr`]
//! evaluates it against open loop and TVLQR. A mass on a damped spring, pushed to 0.5 m and
//! held there:
//!
//! ```
//! use robust_core::ipm::{Settings, Silent};
//! use robust_core::transcription::{RobustForm, Scenario, Weight, solve_trajectory};
//!
//! robust_core::model! {
//!     /// A unit mass on a spring with viscous damping, pushed by a force.
//!     pub struct SpringMass {
//!         state p "m",
//!         state v "m/s",
//!         control force "N" in [-5.0, 5.0],
//!         /// Spring stiffness.
//!         param k = 2.0 "N/m",
//!         /// Damping coefficient.
//!         param c = 0.5 "N s/m",
//!     }
//!     dynamics {
//!         [v, force - k * p - c * v]
//!     }
//! }
//!
//! let mut scenario = Scenario::new(30, 0.05, vec![0.0, 0.0], vec![0.5, 0.0]);
//! scenario.terminal_constraint = true;
//! scenario.cost.r = Some(Weight::Diagonal(vec![0.01]));
//! scenario.robust.form = RobustForm::Objective; // alpha * sum_k d_max,k
//! scenario.robust.alpha = 1.0;
//! let solution =
//!     solve_trajectory(&SpringMass::default(), &scenario, &Settings::default(), &mut Silent)?;
//! assert!(solution.status.is_success());
//! assert!((solution.states[30][0] - 0.5).abs() < 1e-6);
//! println!("W = {}", solution.gain); // u_hat = u_k + W (x_hat_k - x_k)
//! # Ok::<(), robust_core::transcription::TrajectoryError>(())
//! ```
//!
//! The repository's `docs/tutorial.md` goes on from here (simulation, figures, the command
//! line), `docs/mathematics.md` has the equations and `docs/architecture.md` the data flow.

// The `model!` macro expands to `::robust_core::...` paths; this makes them resolve here too.
extern crate self as robust_core;

#[macro_use]
mod by_name;
pub mod derivatives;
pub mod evaluate;
pub mod expr;
pub mod ipm;
pub mod learn;
pub mod linalg;
pub mod lqr;
pub mod model;
pub mod nlp;
pub mod noise;
#[cfg(feature = "plot")]
pub mod plot;
pub mod policy;
pub mod report;
pub mod robust;
pub mod sim;
pub mod sparse;
pub mod sweep;
pub mod transcription;

/// The KKT system's former path, kept for callers: [`ipm::kkt`].
pub use ipm::kkt;
/// The linear algebra's former path, kept for callers: [`linalg`].
pub use linalg as linsolve;
pub use model::{Model, ModelError, ModelInfo, ModelVisitor, ParamInfo, Scalar, VarInfo};
pub use nalgebra;
pub use num_dual;
pub use robust_macros::model;
