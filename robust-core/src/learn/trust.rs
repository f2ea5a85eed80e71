//! A trust region around the data: a proximal stage cost that keeps a re-solve near the
//! trajectory the data were collected along.
//!
//! In: the previous trajectory `(x̄_k, ū_k)`, the learned residual's processes and a weight
//! `rho`. Out: a [`StageCost`] `rho sum_i ((z_i - z̄_k,i) / l_i)^2` over the inputs
//! `z = (x, u)`, with `l_i` the shortest length scale any process fitted for input `i`: one unit
//! of it is one correlation length of the learned kernel, the distance over which the data
//! still inform the residual's mean. The solver then trades the cost it sees on the learned
//! model against leaving the region where that model was learned.

use super::gp::Gp;
use crate::model::Scalar;
use crate::transcription::StageCost;

/// The proximal stage cost around a previous trajectory (see the module documentation).
#[derive(Debug, Clone, PartialEq)]
pub struct TrustRegion<const NX: usize, const NU: usize> {
    states: Vec<[f64; NX]>,
    controls: Vec<[f64; NU]>,
    state_weights: [f64; NX],
    control_weights: [f64; NU],
}

impl<const NX: usize, const NU: usize> TrustRegion<NX, NU> {
    /// The region of weight `rho` around `(states, controls)` in the length scales of `gps`
    /// (processes on `(x, u)`; an input no process scales gets no weight).
    pub fn new(states: &[[f64; NX]], controls: &[[f64; NU]], gps: &[Gp], rho: f64) -> Self {
        let weight = |i: usize| {
            let shortest = gps
                .iter()
                .filter_map(|g| g.kernel().length_scales.get(i).copied())
                .fold(f64::INFINITY, f64::min);
            if shortest.is_finite() && shortest > 0.0 {
                rho / (shortest * shortest)
            } else {
                0.0
            }
        };
        Self {
            states: states.to_vec(),
            controls: controls.to_vec(),
            state_weights: std::array::from_fn(weight),
            control_weights: std::array::from_fn(|j| weight(NX + j)),
        }
    }

    /// The weight `rho / l_i^2` of each state and then each control.
    pub fn weights(&self) -> (&[f64; NX], &[f64; NU]) {
        (&self.state_weights, &self.control_weights)
    }
}

impl<const NX: usize, const NU: usize> StageCost<NX, NU> for TrustRegion<NX, NU> {
    fn cost<D: Scalar>(&self, stage: usize, x: &[D; NX], u: &[D; NU]) -> D {
        let (Some(xs), Some(us)) = (self.states.get(stage), self.controls.get(stage)) else {
            return D::zero();
        };
        let squares = |v: &[D], centre: &[f64], w: &[f64]| {
            v.iter()
                .zip(centre)
                .zip(w)
                .fold(D::zero(), |acc, ((v, c), w)| {
                    let d = *v - *c;
                    acc + d * d * *w
                })
        };
        squares(x, xs, &self.state_weights) + squares(u, us, &self.control_weights)
    }
}
