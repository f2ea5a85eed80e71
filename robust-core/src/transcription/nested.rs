//! The nested start: a class's program started at the constant gain's optimum.
//!
//! In: the constant gain's composed program ([`PolicyProblem`] with [`ConstantGain`]) and its
//! solution, then the program of another class over the same inner program. Out: a
//! [`WarmStart`] for the class: the same states, controls and other inner variables, the
//! class's parameters from [`PolicyClass::initial_params`] at the optimum `W` (for the built-in
//! classes a linearisation equal to `W` at every nominal state, so that the linearised robust
//! terms and with them the objective are the constant gain's), the constraint multipliers and
//! the bound multipliers. This is the continuation of the policy classes: solve the constant
//! gain, then free the nonlinear parameters.

use crate::ipm::{Settings, Solution, WarmStart};
use crate::policy::{
    ConstantGain, PolicyClass, PolicyError, PolicyProblem, StageGainLayout, check_params,
};
use nalgebra::SMatrix;

/// The constant gain's final iterate in terms of the inner program (which the constant
/// gain's program and the class's share), read before the inner program moves on.
#[derive(Debug, Clone, PartialEq)]
pub struct ConstantOptimum<const NX: usize, const NU: usize> {
    gain: SMatrix<f64, NU, NX>,
    inner: Vec<f64>,
    lambda: Vec<f64>,
    z_lower: Vec<f64>,
    z_upper: Vec<f64>,
}

impl<const NX: usize, const NU: usize> ConstantOptimum<NX, NU> {
    /// The final iterate `solution` of the constant gain's program `constant`.
    pub fn new<P: StageGainLayout<NX, NU>>(
        constant: &PolicyProblem<P, ConstantGain, NX, NU>,
        solution: &Solution,
    ) -> Self {
        let theta = constant.theta(&solution.x);
        ConstantOptimum {
            gain: SMatrix::from_fn(|a, b| theta[a * NX + b]),
            inner: constant.inner_point(&solution.x),
            lambda: solution.lambda.clone(),
            z_lower: constant.inner_values(&solution.z_lower),
            z_upper: constant.inner_values(&solution.z_upper),
        }
    }

    /// The constant gain `W`.
    pub fn gain(&self) -> &SMatrix<f64, NU, NX> {
        &self.gain
    }

    /// The point of `target` (over the same inner program) at this optimum: the inner
    /// variables and the class's starting parameters for `W`.
    pub fn point<P, C>(&self, target: &PolicyProblem<P, C, NX, NU>) -> Result<Vec<f64>, PolicyError>
    where
        P: StageGainLayout<NX, NU>,
        C: PolicyClass<NX, NU>,
    {
        let (theta, theta_k) = target.class().initial_params(&self.gain);
        check_params(target.class(), &theta, std::slice::from_ref(&theta_k))?;
        Ok(target.outer_point(&self.inner, &theta, &theta_k))
    }

    /// The warm start of `target` at this optimum ([`Self::point`] with the multipliers); an
    /// error when the class's starting parameters do not fit it or are not finite.
    pub fn warm_start<P, C>(
        &self,
        target: &PolicyProblem<P, C, NX, NU>,
    ) -> Result<WarmStart, PolicyError>
    where
        P: StageGainLayout<NX, NU>,
        C: PolicyClass<NX, NU>,
    {
        Ok(WarmStart {
            x: self.point(target)?,
            lambda: self.lambda.clone(),
            z_lower: target.outer_values(&self.z_lower),
            z_upper: target.outer_values(&self.z_upper),
        })
    }

    /// `settings` with the warm start of `target` at this optimum ([`warm_settings`]).
    pub fn warm_settings<P, C>(
        &self,
        target: &PolicyProblem<P, C, NX, NU>,
        settings: &Settings,
    ) -> Result<Settings, PolicyError>
    where
        P: StageGainLayout<NX, NU>,
        C: PolicyClass<NX, NU>,
    {
        Ok(warm_settings(
            settings,
            self.warm_start(target)?,
            target.has_worst_case(),
        ))
    }
}

/// `settings` started at `warm` (a primal-dual point of the program to solve), its variables
/// and bound multipliers kept where they are (IPOPT's warm-start advice: a push of `1e-9`
/// instead of `1e-3`, which would move the controls at a bound off the optimum), and the
/// barrier parameter of [`warm_mu`].
pub fn warm_settings(settings: &Settings, warm: WarmStart, with_worst_case: bool) -> Settings {
    Settings {
        warm_start: Some(warm),
        warm_start_bound_push: WARM_PUSH,
        warm_start_bound_frac: WARM_PUSH,
        warm_start_mult_bound_push: WARM_PUSH,
        mu_init: warm_mu(with_worst_case, settings.mu_init),
        ..settings.clone()
    }
}

/// How far the warm start moves variables and bound multipliers from their bounds.
const WARM_PUSH: f64 = 1e-9;

/// The barrier parameter the class's solve starts at, given the settings' `mu_init`: that
/// one with the sampled worst case, at most `1e-4` without it.
///
/// Measured (scheduled from the nested start, iterations of the class's solve, 300 at most;
/// docs/policies.md): without the sampled term the propagated pendulum needs a small start
/// (`mu_init` 0.1: iteration limit; 1e-2: 20; 1e-4: 18). With it the default 0.1 is the best
/// or near it (pendulum 78 against 126, 233, 266 at 1e-2, 1e-4, 1e-6; propagated pendulum 222
/// against 258 and the limit; propagated ball-and-beam 58 against the limit at 1e-2, 26 at
/// 1e-4; cart-pole 22-24 at all four).
pub fn warm_mu(with_worst_case: bool, mu_init: f64) -> f64 {
    if with_worst_case {
        mu_init
    } else {
        mu_init.min(LINEARISED_WARM_MU)
    }
}

/// The largest barrier parameter a warm start of a program without the sampled term takes.
const LINEARISED_WARM_MU: f64 = 1e-4;
