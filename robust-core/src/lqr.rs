//! Time-varying LQR along a nominal trajectory: the baseline the paper compares `W` with.
//!
//! In: the Jacobians `A_k`, `B_k` of the discrete dynamics along the trajectory (either given
//! directly to [`riccati`], or computed from a [`Model`] and a [`Discretization`] by [`tvlqr`]),
//! and [`LqrWeights`] `Q`, `R`, `Q_N`. Out: the gains `K_k` (`k = 0..N-1`) of the finite-horizon
//! problem `min sum_k (dx_k^T Q dx_k + du_k^T R du_k) + dx_N^T Q_N dx_N` subject to
//! `dx_{k+1} = A_k dx_k + B_k du_k`, with the sign convention of the constant gain:
//! `u_hat_k = u_k + K_k (x_hat_k - x_k)`; and the cost-to-go matrices `P_k`.
//!
//! A baseline with the problem's own cost weights can be a soft one: [`tune`] picks, from a
//! [`WeightGrid`] of scalings of `Q` and `R`, the weights whose TVLQR tracks best in a Monte
//! Carlo of its own draws, so that a comparison with TVLQR is one with a tuned TVLQR.

use crate::derivatives::{Discretization, jacobians};
use crate::model::Model;
use crate::sim::{self, MonteCarloSettings, Policy, SimError, check_trajectory};
use nalgebra::SMatrix;
use serde::Serialize;
use thiserror::Error;

/// Errors from bad LQR input.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LqrError {
    /// The nominal trajectory is malformed (lengths, NaN).
    #[error(transparent)]
    Trajectory(#[from] SimError),
    /// `A` and `B` sequences of different lengths, or empty.
    #[error("got {a} matrices A_k and {b} matrices B_k; both need the horizon N >= 1")]
    LengthMismatch {
        /// Number of `A_k`.
        a: usize,
        /// Number of `B_k`.
        b: usize,
    },
    /// A NaN or infinite entry.
    #[error("{what} is not finite (stage {stage})")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// The stage (0 for the weights).
        stage: usize,
    },
    /// A weight that is not symmetric.
    #[error("the weight {0} must be symmetric")]
    NotSymmetric(&'static str),
    /// `Q` or `Q_N` not positive semidefinite, or `R` not positive definite.
    #[error("the weight {0} is not positive {1}definite")]
    NotDefinite(&'static str, &'static str),
    /// `R + B_k^T P_{k+1} B_k` could not be factorised (numerically singular).
    #[error("R + B^T P B is not positive definite at stage {0}")]
    Singular(usize),
}

/// The weights of the tracking LQR problem.
///
/// Defaults: `Q = I`, `R = I`, `Q_N = I` (every state and control deviation weighted alike;
/// pass the scenario's stage-cost weights for a problem-specific baseline).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LqrWeights<const NX: usize, const NU: usize> {
    /// State weight (symmetric positive semidefinite).
    pub q: SMatrix<f64, NX, NX>,
    /// Control weight (symmetric positive definite).
    pub r: SMatrix<f64, NU, NU>,
    /// Terminal state weight (symmetric positive semidefinite).
    pub q_n: SMatrix<f64, NX, NX>,
}

impl<const NX: usize, const NU: usize> Default for LqrWeights<NX, NU> {
    fn default() -> Self {
        Self {
            q: SMatrix::identity(),
            r: SMatrix::identity(),
            q_n: SMatrix::identity(),
        }
    }
}

impl<const NX: usize, const NU: usize> LqrWeights<NX, NU> {
    /// Check symmetry and definiteness.
    pub fn validate(&self) -> Result<(), LqrError> {
        check_weight(&self.q, "Q", false)?;
        check_weight(&self.r, "R", true)?;
        check_weight(&self.q_n, "Q_N", false)
    }
}

fn check_weight<const N: usize>(
    m: &SMatrix<f64, N, N>,
    name: &'static str,
    strict: bool,
) -> Result<(), LqrError> {
    if m.iter().any(|v| !v.is_finite()) {
        return Err(LqrError::NonFinite {
            what: name,
            stage: 0,
        });
    }
    let scale = 1.0 + m.amax();
    if (m - m.transpose()).amax() > 1e-12 * scale {
        return Err(LqrError::NotSymmetric(name));
    }
    // Semidefinite: Cholesky succeeds after a shift far below any meaningful weight.
    let shifted = if strict {
        *m
    } else {
        m + SMatrix::<f64, N, N>::identity() * (1e-12 * scale)
    };
    if shifted.cholesky().is_none() {
        return Err(LqrError::NotDefinite(
            name,
            if strict { "" } else { "semi" },
        ));
    }
    Ok(())
}

/// The time-varying LQR solution.
#[derive(Debug, Clone, PartialEq)]
pub struct Tvlqr<const NX: usize, const NU: usize> {
    /// `K_k`, `k = 0..N-1`: `u_hat_k = u_k + K_k (x_hat_k - x_k)`.
    pub gains: Vec<SMatrix<f64, NU, NX>>,
    /// Cost-to-go `P_k`, `k = 0..N` (`P_N = Q_N`).
    pub cost_to_go: Vec<SMatrix<f64, NX, NX>>,
}

/// The backward Riccati recursion on given `A_k`, `B_k` (`k = 0..N-1`).
///
/// `P_N = Q_N`; `K_k = -(R + B^T P B)^-1 B^T P A` and, in Joseph form (symmetric and PSD by
/// construction), `P_k = Q + K^T R K + (A + B K)^T P (A + B K)` with `P = P_{k+1}`.
pub fn riccati<const NX: usize, const NU: usize>(
    a: &[SMatrix<f64, NX, NX>],
    b: &[SMatrix<f64, NX, NU>],
    weights: &LqrWeights<NX, NU>,
) -> Result<Tvlqr<NX, NU>, LqrError> {
    if a.is_empty() || a.len() != b.len() {
        return Err(LqrError::LengthMismatch {
            a: a.len(),
            b: b.len(),
        });
    }
    weights.validate()?;
    for (k, (ak, bk)) in a.iter().zip(b).enumerate() {
        if ak.iter().chain(bk.iter()).any(|v| !v.is_finite()) {
            return Err(LqrError::NonFinite {
                what: "the Jacobians A_k, B_k",
                stage: k,
            });
        }
    }
    let n = a.len();
    let mut gains = vec![SMatrix::<f64, NU, NX>::zeros(); n];
    let mut cost_to_go = vec![SMatrix::<f64, NX, NX>::zeros(); n + 1];
    let mut p = weights.q_n;
    cost_to_go[n] = p;
    for k in (0..n).rev() {
        let (ak, bk) = (&a[k], &b[k]);
        let pb = p * bk;
        let s = weights.r + bk.transpose() * pb;
        let chol = s.cholesky().ok_or(LqrError::Singular(k))?;
        let gain = -chol.solve(&(pb.transpose() * ak));
        let closed = ak + bk * gain;
        let next =
            weights.q + gain.transpose() * weights.r * gain + closed.transpose() * p * closed;
        p = (next + next.transpose()) * 0.5;
        gains[k] = gain;
        cost_to_go[k] = p;
    }
    Ok(Tvlqr { gains, cost_to_go })
}

/// TVLQR along a nominal trajectory of `model`: the Jacobians `A_k`, `B_k` at
/// `(x_k, u_k)`, `k = 0..N-1`, then [`riccati`].
pub fn tvlqr<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    weights: &LqrWeights<NX, NU>,
) -> Result<Tvlqr<NX, NU>, LqrError> {
    check_trajectory(states, controls)?;
    let (a, b) = linearise(model, disc, states, controls);
    riccati(&a, &b, weights)
}

/// `A_k` and `B_k` of every stage.
type Linearisation<const NX: usize, const NU: usize> =
    (Vec<SMatrix<f64, NX, NX>>, Vec<SMatrix<f64, NX, NU>>);

/// The Jacobians along a nominal trajectory whose lengths have been checked.
fn linearise<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
) -> Linearisation<NX, NU> {
    states
        .iter()
        .zip(controls)
        .map(|(x, u)| {
            let j = jacobians(model, disc, x, u);
            (j.a, j.b)
        })
        .unzip()
}

/// Scalings of the TVLQR weights that [`tune`] tries: `Q` and `Q_N` times each of `q_scales`,
/// `R` times each of `r_scales`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WeightGrid {
    /// Factors of `Q` and `Q_N` (positive).
    pub q_scales: Vec<f64>,
    /// Factors of `R` (positive).
    pub r_scales: Vec<f64>,
}

impl Default for WeightGrid {
    /// `Q` times 1, 10, 100 and 1,000; `R` times 0.01, 0.1 and 1.
    fn default() -> Self {
        Self {
            q_scales: vec![1.0, 10.0, 100.0, 1000.0],
            r_scales: vec![0.01, 0.1, 1.0],
        }
    }
}

impl WeightGrid {
    /// The grid's points in order (`Q` scale major), each `(q_scale, r_scale)`.
    pub fn points(&self) -> Vec<(f64, f64)> {
        self.q_scales
            .iter()
            .flat_map(|&q| self.r_scales.iter().map(move |&r| (q, r)))
            .collect()
    }
}

/// The TVLQR of the grid point that tracked best.
#[derive(Debug, Clone, PartialEq)]
pub struct TunedTvlqr<const NX: usize, const NU: usize> {
    /// The factor of `Q` and `Q_N`.
    pub q_scale: f64,
    /// The factor of `R`.
    pub r_scale: f64,
    /// The scaled weights.
    pub weights: LqrWeights<NX, NU>,
    /// Its gains along the trajectory.
    pub tvlqr: Tvlqr<NX, NU>,
    /// Its mean final error norm `|x_hat_N - x_N|` on the tuning draws.
    pub final_error: f64,
}

/// Errors of [`tune`].
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TuneError {
    /// A grid without points, or with a factor that is not positive and finite.
    #[error("the TVLQR weight grid needs positive, finite factors of Q and R, at least one each")]
    BadGrid,
    /// The Riccati recursion failed on the base weights or a scaling of them.
    #[error(transparent)]
    Lqr(#[from] LqrError),
    /// The Monte Carlo failed.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// Every grid point diverged on some draw.
    #[error("TVLQR diverged on the tuning draws with every weight of the grid")]
    AllDiverged,
}

/// TVLQR along `(states, controls)` with the weights of `grid` (scalings of `base`) that give
/// the lowest mean final error norm in a Monte Carlo with `settings` (its draws are the tuning
/// draws: give them a seed of their own, not the evaluation's, so that the evaluation does not
/// test on what was tuned). A grid point with a diverged rollout is out; ties keep the first
/// point in [`WeightGrid::points`] order. Deterministic for given settings.
pub fn tune<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    states: &[[f64; NX]],
    controls: &[[f64; NU]],
    base: &LqrWeights<NX, NU>,
    grid: &WeightGrid,
    settings: &MonteCarloSettings,
) -> Result<TunedTvlqr<NX, NU>, TuneError> {
    let points = grid.points();
    let positive = |v: &f64| v.is_finite() && *v > 0.0;
    if points.is_empty() || !grid.q_scales.iter().chain(&grid.r_scales).all(positive) {
        return Err(TuneError::BadGrid);
    }
    check_trajectory(states, controls)?;
    let (a, b) = linearise(model, disc, states, controls);
    let mut candidates = points
        .iter()
        .map(|&(q_scale, r_scale)| {
            let weights = LqrWeights {
                q: base.q * q_scale,
                r: base.r * r_scale,
                q_n: base.q_n * q_scale,
            };
            Ok((q_scale, r_scale, weights, riccati(&a, &b, &weights)?))
        })
        .collect::<Result<Vec<_>, LqrError>>()?;
    let policies: Vec<Policy<NX, NU>> = candidates
        .iter()
        .map(|c| Policy::TimeVarying(c.3.gains.clone()))
        .collect();
    let runs = sim::monte_carlo(model, disc, states, controls, &policies, settings)?;
    let scores = runs.iter().map(|mc| match mc.final_error() {
        e if mc.diverged == 0 && e.is_finite() => e,
        _ => f64::INFINITY,
    });
    let (best, final_error) =
        scores.enumerate().fold(
            (0, f64::INFINITY),
            |acc, (i, e)| if e < acc.1 { (i, e) } else { acc },
        );
    if !final_error.is_finite() {
        return Err(TuneError::AllDiverged);
    }
    let (q_scale, r_scale, weights, tvlqr) = candidates.swap_remove(best);
    Ok(TunedTvlqr {
        q_scale,
        r_scale,
        weights,
        tvlqr,
        final_error,
    })
}
