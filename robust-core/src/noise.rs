//! Additive noise on the state: the model of what the closed loop is evaluated against.
//!
//! In: a [`NoiseModel`] (none, uniform with per-state half-widths, Gaussian with a diagonal
//! covariance), written in a scenario or built in code. Out: its check against a model's number
//! of states ([`NoiseModel::validate`], a [`NoiseError`]), its per-state variance (what the
//! propagated robust form takes as `Sigma_w`) and seeded draws for the simulation.
//!
//! The transcription reads the variance and the simulation draws samples; neither depends on
//! the other through this module.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A noise model that does not fit the model it is used with.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum NoiseError {
    /// Not one entry per state.
    #[error("{what} has {got} entries but the model has {expected} states")]
    Dimension {
        /// Which noise model.
        what: &'static str,
        /// The model's number of states.
        expected: usize,
        /// The number given.
        got: usize,
    },
    /// A negative, NaN or infinite entry.
    #[error("{what}: entry {index} must be finite and non-negative, got {value}")]
    Invalid {
        /// Which noise model.
        what: &'static str,
        /// The state index.
        index: usize,
        /// The value given.
        value: f64,
    },
}

/// Additive noise on the state, one independent draw per state and step.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum NoiseModel {
    /// No noise.
    #[default]
    None,
    /// `w_i ~ U(-half_width_i, half_width_i)` (the paper's model).
    Uniform {
        /// Half-width of the interval, one per state.
        half_width: Vec<f64>,
    },
    /// `w_i ~ N(0, variance_i)`: Gaussian with a diagonal covariance.
    Gaussian {
        /// The covariance diagonal, one per state.
        variance: Vec<f64>,
    },
}

impl NoiseModel {
    /// The paper's pendulum noise: `w_theta ~ U(-0.2, 0.2)` rad, `w_omega ~ U(-0.05, 0.05)` rad/s.
    pub fn paper_pendulum() -> Self {
        NoiseModel::Uniform {
            half_width: vec![0.2, 0.05],
        }
    }

    /// Check the model against `nx` states: right length, finite, non-negative entries.
    pub fn validate(&self, nx: usize, what: &'static str) -> Result<(), NoiseError> {
        let values = match self {
            NoiseModel::None => return Ok(()),
            NoiseModel::Uniform { half_width } => half_width,
            NoiseModel::Gaussian { variance } => variance,
        };
        if values.len() != nx {
            return Err(NoiseError::Dimension {
                what,
                expected: nx,
                got: values.len(),
            });
        }
        match values.iter().position(|v| !v.is_finite() || *v < 0.0) {
            Some(index) => Err(NoiseError::Invalid {
                what,
                index,
                value: values[index],
            }),
            None => Ok(()),
        }
    }

    /// Uniform noise on the scale of the deviation ellipsoid `{dx : dx^T S dx <= 1}`: state
    /// `i`'s half-width is the ellipsoid's extent along that state, `sqrt((S^-1)_ii)`, divided
    /// by `divisor`. The default scenarios and `robust learn` (for a scenario without noise)
    /// take a fifth (`divisor = 5`). `None` when `S` is singular or its inverse has a diagonal entry
    /// that is not positive.
    pub fn within_ellipsoid(s: &nalgebra::DMatrix<f64>, divisor: f64) -> Option<Self> {
        let inverse = s.clone().try_inverse()?;
        let half_width: Vec<f64> = (0..s.nrows())
            .map(|i| inverse[(i, i)].sqrt() / divisor)
            .collect();
        half_width
            .iter()
            .all(|h| h.is_finite() && *h > 0.0)
            .then_some(NoiseModel::Uniform { half_width })
    }

    /// The variance of state `i`'s noise (`h^2 / 3` for a uniform half-width `h`). The model
    /// must have been validated.
    pub fn variance(&self, i: usize) -> f64 {
        match self {
            NoiseModel::None => 0.0,
            NoiseModel::Uniform { half_width } => half_width[i] * half_width[i] / 3.0,
            NoiseModel::Gaussian { variance } => variance[i],
        }
    }

    /// One draw; `None` consumes no random numbers. The model must have been validated.
    pub(crate) fn sample<const NX: usize>(&self, rng: &mut ChaCha8Rng) -> [f64; NX] {
        match self {
            NoiseModel::None => [0.0; NX],
            NoiseModel::Uniform { half_width } => std::array::from_fn(|i| {
                let r: f64 = rng.random();
                half_width[i] * (2.0 * r - 1.0)
            }),
            NoiseModel::Gaussian { variance } => {
                std::array::from_fn(|i| variance[i].sqrt() * standard_normal(rng))
            }
        }
    }
}

/// A standard normal draw by the Box-Muller transform (one of the pair is used).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    // 1 - U lies in (0, 1], so the logarithm is finite.
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
