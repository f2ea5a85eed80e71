//! Transitions observed on a plant, their residuals against the model, and the model with the
//! learned residual added (a semi-parametric model).
//!
//! In: [`Transitions`] `(x_k, u_k, x_{k+1})` (from simulated rollouts, [`Transitions::push_rollout`],
//! or a real system's logs, [`Transitions::push`]), the nominal [`Model`] and its
//! [`Discretization`], and [`GpSettings`]. Out: a [`ResidualModel`]: one Gaussian process per
//! state fitted to the residuals `r_k = x_{k+1} - F(x_k, u_k)` on the inputs `(x_k, u_k)`, and a
//! [`Model`] whose dynamics add the learned mean, `f(x, u) + mean(x, u) / dt`, generic over the
//! scalar (so the solver gets exact derivatives of it); with explicit Euler its discrete step is
//! exactly `F(x, u) + mean(x, u)` (with RK4 the mean enters each stage of the rule, which agrees
//! to first order in `dt`). Along a trajectory it gives the predictive covariance `Sigma_k`
//! ([`ResidualModel::covariance`]) and the ellipsoids `S_k = (c^2 Sigma_k)^-1` for the robust
//! term's per-stage `S_stages` ([`ResidualModel::s_stages`]).

use super::LearnError;
use super::gp::{Gp, GpSettings};
use crate::derivatives::Discretization;
use crate::model::{Model, ModelError, ModelInfo, Scalar};
use crate::sim::Rollout;
use crate::transcription::Weight;
use nalgebra::SMatrix;
use rayon::prelude::*;
use std::sync::Arc;

/// Observed transitions `(x_k, u_k) -> x_{k+1}`, in any order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Transitions<const NX: usize, const NU: usize> {
    /// `x_k`.
    pub states: Vec<[f64; NX]>,
    /// `u_k` as applied.
    pub controls: Vec<[f64; NU]>,
    /// `x_{k+1}`.
    pub next: Vec<[f64; NX]>,
}

impl<const NX: usize, const NU: usize> Transitions<NX, NU> {
    /// No transitions.
    pub fn new() -> Self {
        Self {
            states: Vec::new(),
            controls: Vec::new(),
            next: Vec::new(),
        }
    }

    /// Add one transition.
    pub fn push(&mut self, x: [f64; NX], u: [f64; NU], next: [f64; NX]) {
        self.states.push(x);
        self.controls.push(u);
        self.next.push(next);
    }

    /// Add every step of a rollout (a diverged rollout contributes the steps it completed).
    pub fn push_rollout(&mut self, rollout: &Rollout<NX, NU>) {
        for (k, u) in rollout.controls.iter().enumerate() {
            if let (Some(x), Some(next)) = (rollout.states.get(k), rollout.states.get(k + 1)) {
                self.push(*x, *u, *next);
            }
        }
    }

    /// The number of transitions.
    pub fn len(&self) -> usize {
        self.states.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.states.is_empty()
    }

    /// Check that the three sequences have one length and finite entries.
    pub fn validate(&self) -> Result<(), LearnError> {
        let (s, c, n) = (self.states.len(), self.controls.len(), self.next.len());
        if s != c || s != n {
            return Err(LearnError::LengthMismatch {
                states: s,
                controls: c,
                next: n,
            });
        }
        let bad = |rows: &[&[f64]]| rows.iter().position(|r| r.iter().any(|v| !v.is_finite()));
        let check = |what: &'static str, index: Option<usize>| match index {
            Some(index) => Err(LearnError::NonFinite { what, index }),
            None => Ok(()),
        };
        check(
            "the states x_k",
            bad(&self.states.iter().map(|r| &r[..]).collect::<Vec<_>>()),
        )?;
        check(
            "the controls u_k",
            bad(&self.controls.iter().map(|r| &r[..]).collect::<Vec<_>>()),
        )?;
        check(
            "the next states x_k+1",
            bad(&self.next.iter().map(|r| &r[..]).collect::<Vec<_>>()),
        )
    }

    /// The residuals `x_{k+1} - F(x_k, u_k)` against `model` stepped by `disc`.
    pub fn residuals<M: Model<NX, NU>>(&self, model: &M, disc: &Discretization) -> Vec<[f64; NX]> {
        self.states
            .iter()
            .zip(&self.controls)
            .zip(&self.next)
            .map(|((x, u), next)| {
                let f = disc.step(model, x, u);
                std::array::from_fn(|i| next[i] - f[i])
            })
            .collect()
    }

    /// The GP inputs `(x_k, u_k)`, one vector each.
    fn inputs(&self) -> Vec<Vec<f64>> {
        self.states
            .iter()
            .zip(&self.controls)
            .map(|(x, u)| x.iter().chain(u).copied().collect())
            .collect()
    }
}

/// The nominal model plus a learned residual: `xdot = f(x, u) + mean(x, u) / dt`.
///
/// A [`Model`] itself (the base model's info and parameters), so every part of the library that
/// takes a model (the transcription, TVLQR, simulation) takes it too.
#[derive(Debug, Clone)]
pub struct ResidualModel<M> {
    base: M,
    dt: f64,
    gps: Arc<Vec<Gp>>,
}

impl<M> ResidualModel<M> {
    /// The nominal model.
    pub fn base(&self) -> &M {
        &self.base
    }

    /// The Gaussian process of each state's residual.
    pub fn gps(&self) -> &[Gp] {
        &self.gps
    }

    /// The number of transitions the residual was fitted on.
    pub fn points(&self) -> usize {
        self.gps.first().map_or(0, Gp::points)
    }
}

impl<M> ResidualModel<M> {
    /// Fit one Gaussian process per state to the residuals of `data` against `base` stepped by
    /// `disc` (the outputs in parallel).
    pub fn fit<const NX: usize, const NU: usize>(
        base: M,
        disc: &Discretization,
        data: &Transitions<NX, NU>,
        settings: &GpSettings,
    ) -> Result<Self, LearnError>
    where
        M: Model<NX, NU>,
    {
        data.validate()?;
        settings.validate()?;
        let inputs = data.inputs();
        let residuals = data.residuals(&base, disc);
        let gps = (0..NX)
            .into_par_iter()
            .map(|i| {
                let y: Vec<f64> = residuals.iter().map(|r| r[i]).collect();
                Gp::fit(&inputs, &y, settings)
                    .map_err(|source| LearnError::Fit { state: i, source })
            })
            .collect::<Result<Vec<_>, _>>()?;
        Self::from_gps::<NX, NU>(base, disc, gps)
    }

    /// The residual model of given processes (one per state, on the inputs `(x, u)`), e.g. fitted
    /// elsewhere on a real system's data.
    pub fn from_gps<const NX: usize, const NU: usize>(
        base: M,
        disc: &Discretization,
        gps: Vec<Gp>,
    ) -> Result<Self, LearnError> {
        if gps.len() != NX {
            return Err(LearnError::ProcessCount {
                expected: NX,
                got: gps.len(),
            });
        }
        if let Some(state) = gps.iter().position(|g| g.dim() != NX + NU) {
            return Err(LearnError::ProcessInputs {
                state,
                expected: NX + NU,
                got: gps[state].dim(),
            });
        }
        Ok(Self {
            base,
            dt: disc.dt,
            gps: Arc::new(gps),
        })
    }

    /// The learned residual's mean at `(x, u)`: the correction to one discrete step.
    pub fn residual_mean<const NX: usize, const NU: usize>(
        &self,
        x: &[f64; NX],
        u: &[f64; NU],
    ) -> [f64; NX] {
        let z: Vec<f64> = x.iter().chain(u).copied().collect();
        std::array::from_fn(|i| self.gps[i].mean(&z))
    }

    /// The predictive covariance `Sigma` of the next state at `(x, u)`: diagonal, the latent
    /// variance of each state's residual plus its observation noise.
    pub fn covariance<const NX: usize, const NU: usize>(
        &self,
        x: &[f64; NX],
        u: &[f64; NU],
    ) -> SMatrix<f64, NX, NX> {
        let z: Vec<f64> = x.iter().chain(u).copied().collect();
        SMatrix::from_fn(|i, j| {
            if i == j {
                self.gps[i].variance(&z) + self.gps[i].noise_variance()
            } else {
                0.0
            }
        })
    }

    /// `S_k = (c^2 Sigma_k + floor I)^-1` at the stages `(x_k, u_k)`, `k = 0..N-1`, as the
    /// per-stage `S_stages` of a scenario's robust term: the ellipsoid holding a deviation of
    /// `c` predictive standard deviations. `floor > 0` keeps `S_k` finite where a residual has
    /// no variance at all (a state the model predicts exactly).
    pub fn s_stages<const NX: usize, const NU: usize>(
        &self,
        states: &[[f64; NX]],
        controls: &[[f64; NU]],
        confidence: f64,
        floor: f64,
    ) -> Result<Vec<Weight>, LearnError> {
        if !(confidence.is_finite() && confidence > 0.0 && floor.is_finite() && floor > 0.0) {
            return Err(LearnError::Scale { confidence, floor });
        }
        Ok(states
            .iter()
            .zip(controls)
            .map(|(x, u)| {
                let sigma = self.covariance(x, u);
                Weight::Diagonal(
                    (0..NX)
                        .map(|i| 1.0 / (confidence * confidence * sigma[(i, i)] + floor))
                        .collect(),
                )
            })
            .collect())
    }
}

impl<M: Model<NX, NU>, const NX: usize, const NU: usize> Model<NX, NU> for ResidualModel<M> {
    fn info() -> &'static ModelInfo {
        M::info()
    }

    fn model_info(&self) -> &'static ModelInfo {
        self.base.model_info()
    }

    fn params(&self) -> Vec<f64> {
        self.base.params()
    }

    fn set_param(&mut self, name: &str, value: f64) -> Result<(), ModelError> {
        self.base.set_param(name, value)
    }

    fn dynamics<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> [D; NX] {
        let f = self.base.dynamics(x, u);
        let z: Vec<D> = x.iter().chain(u).copied().collect();
        let inv_dt = 1.0 / self.dt;
        std::array::from_fn(|i| f[i] + self.gps[i].mean(&z) * inv_dt)
    }
}
