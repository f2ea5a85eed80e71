//! Plants for the registered robots: the model with other parameters and unmodelled effects.
//!
//! In: a model name, the nominal model, its discretisation and `NAME=VALUE` assignments (a
//! parameter of the model, an actuator or integration option, or an effect the model leaves
//! out, or `paper`). Out: a [`SimulatedPlant`] for closed-loop evaluation and learning.
//!
//! | option | models | what the plant does |
//! |---|---|---|
//! | any parameter, e.g. `b2=0.02` | all | the plant's parameter value |
//! | `coulomb=C` | `pendulum` (N m), `cart-pole` (N), `ball-and-beam` (coefficient) | Coulomb friction with a hard sign: on the pivot, on the cart, on the ball (`C m g cos(theta)`) |
//! | `lag=SECONDS` | all | first-order actuator (servo) lag on every control |
//! | `delay=STEPS` | all | transport delay of the controls in control periods |
//! | `substeps=N` | all | integration substeps per control period (default 10 once any option is given) |
//! | `paper` | `ball-and-beam`, `ball-and-beam-servo` | the paper's experiment: `coulomb=0.02`, `lag=0.05`, `delay=1` |
//!
//! `ball-and-beam-servo` carries the servo's actuator in its states `theta_r` (the lag's
//! output) and `theta_d` (the command entering the lag). With any option its plant is the
//! rig of `ball-and-beam`'s plant with the same options: the four physical states integrated
//! in substeps, the actuator's delay and exact lag (by default the model's `tau` and
//! `t_delay`, a whole number of control periods; `lag=`, `delay=` override them) read from and
//! written back to those two states ([`ActuatorStates`]). For the same command sequence the
//! ball follows the same trajectory on both plants when the servo starts at the first command.

use robust_core::Model;
use robust_core::derivatives::Discretization;
use robust_core::learn::{ActuatorStates, LearnError, SimulatedPlant, Unmodelled};
use std::sync::Arc;
use thiserror::Error;

/// Substeps per control period of a plant with any option (the effects' hard signs and the
/// actuator's lag are resolved finer than the control period).
pub const DEFAULT_SUBSTEPS: usize = 10;

/// A bad plant option.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PlantError {
    /// Not of the form `NAME=VALUE` (or a preset name), or the value is not a number.
    #[error("plant option `{0}` is not NAME=VALUE with a number VALUE")]
    Syntax(String),
    /// Neither a parameter nor an option of this model.
    #[error(
        "`{name}` is neither a parameter of {model} nor a plant option of it (options: {known})"
    )]
    Unknown {
        /// The model.
        model: String,
        /// The name given.
        name: String,
        /// The options it has.
        known: String,
    },
    /// A value out of range.
    #[error("plant option `{name}` must be {what}, got {value}")]
    Value {
        /// The option.
        name: String,
        /// The range.
        what: &'static str,
        /// The value given.
        value: f64,
    },
    /// A parameter value the model refuses.
    #[error(transparent)]
    Model(#[from] robust_core::ModelError),
    /// A plant the learning API refuses.
    #[error(transparent)]
    Learn(#[from] LearnError),
}

/// The model whose states carry the servo's actuator.
const SERVO_MODEL: &str = "ball-and-beam-servo";

/// The plant of `model_name` for `model` stepped by `disc`, with the options `assignments`.
pub fn build<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model_name: &str,
    model: M,
    disc: Discretization,
    assignments: &[String],
) -> Result<SimulatedPlant<M>, PlantError> {
    let mut plant = SimulatedPlant::new(model, disc);
    let mut effects = Vec::new();
    let (mut lag, mut delay) = (None, None);
    for (name, value) in expand(model_name, assignments)? {
        if plant.model.model_info().param_index(&name).is_some() {
            plant.model.set_param(&name, value)?;
            continue;
        }
        match name.as_str() {
            "lag" => lag = Some(non_negative(&name, value)?),
            "delay" => delay = Some(whole(&name, value)?),
            "substeps" => plant.substeps = whole(&name, value)?.max(1),
            "coulomb" if effect_models().contains(&model_name) => {
                effects.push(non_negative(&name, value)?)
            }
            _ => {
                return Err(PlantError::Unknown {
                    model: model_name.to_string(),
                    name,
                    known: options(model_name).join(", "),
                });
            }
        }
    }
    if !assignments.is_empty() && !assignments.iter().any(|a| a.starts_with("substeps=")) {
        plant.substeps = DEFAULT_SUBSTEPS;
    }
    // Effects read the plant's parameter values, whatever the order of the options.
    let params = plant.model.params();
    let info = plant.model.model_info();
    let p = |n: &str| {
        info.param_index(n)
            .and_then(|i| params.get(i).copied())
            .unwrap_or(f64::NAN)
    };
    for c in effects {
        plant.effects.push(coulomb(model_name, c, &p));
    }
    if model_name == SERVO_MODEL && !assignments.is_empty() {
        // The rig's servo: the model's own unless an option says otherwise.
        plant.actuator.lag = lag.unwrap_or(p("tau"));
        plant.actuator.delay = match delay {
            Some(d) => d,
            None => whole("t_delay / dt", periods(p("t_delay"), disc.dt))?,
        };
        return Ok(plant.with_actuator_states(ActuatorStates {
            applied: vec![4],
            next_input: vec![5],
        })?);
    }
    plant.actuator.lag = lag.unwrap_or(0.0);
    plant.actuator.delay = delay.unwrap_or(0);
    Ok(plant)
}

/// The option names of a model (parameters excluded).
pub fn options(model_name: &str) -> Vec<&'static str> {
    let mut v = vec!["lag", "delay", "substeps"];
    if effect_models().contains(&model_name) {
        v.push("coulomb");
    }
    if has_paper_preset(model_name) {
        v.push("paper");
    }
    v
}

fn effect_models() -> [&'static str; 4] {
    ["pendulum", "cart-pole", "ball-and-beam", SERVO_MODEL]
}

fn has_paper_preset(model_name: &str) -> bool {
    model_name == "ball-and-beam" || model_name == SERVO_MODEL
}

/// `NAME=VALUE` pairs, with presets expanded in place.
fn expand(model_name: &str, assignments: &[String]) -> Result<Vec<(String, f64)>, PlantError> {
    let mut out = Vec::new();
    for a in assignments {
        if a.trim() == "paper" && has_paper_preset(model_name) {
            out.extend([
                ("coulomb".to_string(), 0.02),
                ("lag".to_string(), 0.05),
                ("delay".to_string(), 1.0),
            ]);
            continue;
        }
        let (name, value) = a
            .split_once('=')
            .ok_or_else(|| PlantError::Syntax(a.clone()))?;
        let value: f64 = value
            .trim()
            .parse()
            .map_err(|_| PlantError::Syntax(a.clone()))?;
        out.push((name.trim().to_string(), value));
    }
    Ok(out)
}

fn non_negative(name: &str, value: f64) -> Result<f64, PlantError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(PlantError::Value {
            name: name.to_string(),
            what: "finite and non-negative",
            value,
        })
    }
}

fn whole(name: &str, value: f64) -> Result<usize, PlantError> {
    if value.is_finite() && value >= 0.0 && value.fract() == 0.0 && value <= 1e6 {
        Ok(value as usize)
    } else {
        Err(PlantError::Value {
            name: name.to_string(),
            what: "a whole number from 0 to 1e6",
            value,
        })
    }
}

/// `seconds / dt`, rounded when it is a whole number to rounding.
fn periods(seconds: f64, dt: f64) -> f64 {
    let ratio = seconds / dt;
    if (ratio - ratio.round()).abs() < 1e-9 {
        ratio.round()
    } else {
        ratio
    }
}

/// `sgn(v)` with `sgn(0) = 0`.
fn sign(v: f64) -> f64 {
    if v > 0.0 {
        1.0
    } else if v < 0.0 {
        -1.0
    } else {
        0.0
    }
}

/// The Coulomb friction of a model, with its parameters read through `p`.
fn coulomb(model_name: &str, c: f64, p: &dyn Fn(&str) -> f64) -> Arc<dyn Unmodelled> {
    match model_name {
        "pendulum" => Arc::new(PivotFriction {
            torque: c,
            inertia: p("m") * p("l") * p("l"),
        }),
        "cart-pole" => Arc::new(CartFriction {
            force: c,
            m_cart: p("m_cart"),
            m_pole: p("m_pole"),
            l: p("l"),
        }),
        _ => Arc::new(BallFriction {
            coefficient: c,
            weight: p("m_ball") * p("g"),
            effective_mass: p("i_ball") / (p("r_ball") * p("r_ball")) + p("m_ball"),
        }),
    }
}

/// Coulomb friction at the pendulum's pivot: `omega' -= T sgn(omega) / (m l^2)`.
#[derive(Debug)]
struct PivotFriction {
    torque: f64,
    inertia: f64,
}

impl Unmodelled for PivotFriction {
    fn describe(&self) -> String {
        format!("Coulomb friction {} N m at the pivot", self.torque)
    }

    fn add(&self, x: &[f64], _u: &[f64], xdot: &mut [f64]) {
        xdot[1] -= self.torque * sign(x[1]) / self.inertia;
    }
}

/// Coulomb friction of the cart on its track: a force `-F sgn(xdot)` added to the push.
#[derive(Debug)]
struct CartFriction {
    force: f64,
    m_cart: f64,
    m_pole: f64,
    l: f64,
}

impl Unmodelled for CartFriction {
    fn describe(&self) -> String {
        format!("Coulomb friction {} N on the cart", self.force)
    }

    fn add(&self, x: &[f64], _u: &[f64], xdot: &mut [f64]) {
        // The cart-pole's accelerations are affine in the force: add their slopes times the
        // friction force.
        let f = -self.force * sign(x[2]);
        let total = self.m_cart + self.m_pole;
        let c = x[1].cos();
        let dtheta = -c / total / (self.l * (4.0 / 3.0 - self.m_pole * c * c / total));
        let dx = 1.0 / total - self.m_pole * self.l * dtheta * c / total;
        xdot[3] += dtheta * f;
        xdot[2] += dx * f;
    }
}

/// Dry friction of the ball on the beam with a hard sign:
/// `xddot -= C m g cos(theta) sgn(xdot) / (I / r^2 + m)`.
#[derive(Debug)]
struct BallFriction {
    coefficient: f64,
    weight: f64,
    effective_mass: f64,
}

impl Unmodelled for BallFriction {
    fn describe(&self) -> String {
        format!("dry friction {} on the ball (hard sign)", self.coefficient)
    }

    fn add(&self, x: &[f64], _u: &[f64], xdot: &mut [f64]) {
        xdot[1] -= self.coefficient * self.weight * x[2].cos() * sign(x[1]) / self.effective_mass;
    }
}
