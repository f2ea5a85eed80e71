//! The registry: model names (kebab-case) in, static descriptions and typed visits out.

use robust_core::{Model, ModelInfo, ModelVisitor};
use thiserror::Error;

use crate::{
    Acrobot, BallAndBeam, BallAndBeamServo, CartPole, DoubleIntegrator, Pendulum, PlanarQuadrotor,
};

/// One registered robot.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelEntry {
    /// Registry name, kebab-case (e.g. `"ball-and-beam"`).
    pub name: &'static str,
    /// Names, units, bounds and parameters.
    pub info: &'static ModelInfo,
    /// Number of states.
    pub nx: usize,
    /// Number of controls.
    pub nu: usize,
}

/// A model name that is not registered.
#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("unknown model `{name}` (known models: {})", known.join(", "))]
pub struct UnknownModel {
    /// The name asked for.
    pub name: String,
    /// The registered names.
    pub known: Vec<&'static str>,
}

/// Calls `$f!(name, Type)` for every registered model, so that the list of models and the
/// name-to-type mapping are written once.
macro_rules! for_each_model {
    ($f:ident) => {
        $f! {
            "pendulum" => Pendulum,
            "ball-and-beam" => BallAndBeam,
            "cart-pole" => CartPole,
            "acrobot" => Acrobot,
            "planar-quadrotor" => PlanarQuadrotor,
            "double-integrator" => DoubleIntegrator,
            "ball-and-beam-servo" => BallAndBeamServo,
        }
    };
}

macro_rules! entries {
    ($($name:literal => $ty:ty),* $(,)?) => {
        &[$(ModelEntry {
            name: $name,
            info: <$ty as Model<{ <$ty>::NX }, { <$ty>::NU }>>::info(),
            nx: <$ty>::NX,
            nu: <$ty>::NU,
        }),*]
    };
}

/// Every registered robot, in a fixed order.
pub fn all() -> &'static [ModelEntry] {
    static ALL: std::sync::OnceLock<Vec<ModelEntry>> = std::sync::OnceLock::new();
    ALL.get_or_init(|| {
        let entries: &[ModelEntry] = for_each_model!(entries);
        entries.to_vec()
    })
}

/// The registered robot called `name`.
pub fn find(name: &str) -> Result<&'static ModelEntry, UnknownModel> {
    all()
        .iter()
        .find(|e| e.name == name)
        .ok_or_else(|| unknown(name))
}

fn unknown(name: &str) -> UnknownModel {
    UnknownModel {
        name: name.to_string(),
        known: all().iter().map(|e| e.name).collect(),
    }
}

macro_rules! dispatch {
    ($name:expr, $visitor:expr; $($n:literal => $ty:ty),* $(,)?) => {
        match $name {
            $($n => Ok($visitor.visit(<$ty>::default())),)*
            other => Err(unknown(other)),
        }
    };
}

/// Run `visitor` on the robot called `name`, with its default parameters.
pub fn visit<V: ModelVisitor>(name: &str, visitor: V) -> Result<V::Output, UnknownModel> {
    macro_rules! go {
        ($($t:tt)*) => { dispatch!(name, visitor; $($t)*) };
    }
    for_each_model!(go)
}
