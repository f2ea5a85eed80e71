//! Robots defined with the `model!` macro, and a registry of them by name.
//!
//! In: nothing (each robot is a file here). Out: the model types ([`Pendulum`], ...), the
//! registry [`all`] of [`ModelEntry`] (name, static info, sizes) that tests iterate over, [`find`]
//! to look a name up, and [`visit`], which runs a [`robust_core::ModelVisitor`] on the model of a
//! name chosen at run time (the one place that maps names to concrete types).
//!
//! | name                | type                | states                                   | controls   |
//! |---------------------|---------------------|------------------------------------------|------------|
//! | `pendulum`          | [`Pendulum`]        | theta, omega                             | torque     |
//! | `ball-and-beam`     | [`BallAndBeam`]     | x, xdot, theta, thetadot                 | theta_ref  |
//! | `cart-pole`         | [`CartPole`]        | x, theta, xdot, thetadot                 | force      |
//! | `acrobot`           | [`Acrobot`]         | theta1, theta2, theta1dot, theta2dot     | tau        |
//! | `planar-quadrotor`  | [`PlanarQuadrotor`] | x, y, phi, xdot, ydot, phidot            | u1, u2     |
//! | `double-integrator` | [`DoubleIntegrator`]| p, v                                     | force      |
//! | `ball-and-beam-servo` | [`BallAndBeamServo`] | x, xdot, theta, thetadot, theta_r, theta_d | theta_cmd |
//!
//! Adding a robot: write `src/<robot>.rs` with one `robust_core::model!` (its doc comment gives
//! the equations, units and the source of the parameters), declare and re-export it below, and
//! add one `"name" => Type` line to the list in `registry.rs`. Every test that iterates over
//! [`all`] (the finite-difference derivative checks among them) then covers it.

mod acrobot;
mod ball_and_beam;
mod ball_and_beam_servo;
mod cart_pole;
mod double_integrator;
mod pendulum;
mod planar_quadrotor;
pub mod plants;
mod registry;
pub mod scenarios;

pub use acrobot::Acrobot;
pub use ball_and_beam::BallAndBeam;
pub use ball_and_beam_servo::BallAndBeamServo;
pub use cart_pole::CartPole;
pub use double_integrator::DoubleIntegrator;
pub use pendulum::Pendulum;
pub use planar_quadrotor::PlanarQuadrotor;
pub use registry::{ModelEntry, UnknownModel, all, find, visit};
