//! The Hessian of the smoothed maximum `mu ln sum_j exp(lambda_j / mu)` at one stage.
//!
//! In: the second derivatives of `F`, the gain `W`, the weights, the [`RobustDerivatives`] of a
//! smoothed spectrum and optionally the shares' [`Curvature`]. Out: a [`SmoothedHessian`] over
//! `(x_k, u_k, W)` by Lewis' formula for a spectral function.

use super::gradient::{Direction, RobustDerivatives, curvature_cross};
use super::hessian::{Curvature, StageHessian};
use super::spectrum::{StageWeights, closed_loop};
use super::{CURVATURE_SHARE_MIN, RobustError};
use crate::derivatives::SecondDerivatives;
use nalgebra::{SMatrix, SVector};

/// The Hessian of the smoothed maximum at one stage ([`smoothed_hessian`]), its `W` rows as
/// dense blocks.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmoothedHessian<const NX: usize, const NU: usize> {
    /// Block `x x`.
    pub hxx: SMatrix<f64, NX, NX>,
    /// Block `x u`.
    pub hxu: SMatrix<f64, NX, NU>,
    /// Block `u u`.
    pub huu: SMatrix<f64, NU, NU>,
    /// `wx[j][(a, b)]` is entry `(W[(a, b)], x_j)`.
    wx: [SMatrix<f64, NU, NX>; NX],
    /// `wu[j][(a, b)]` is entry `(W[(a, b)], u_j)`.
    wu: [SMatrix<f64, NU, NX>; NU],
    /// `ww[c][d][(a, b)]` is entry `(W[(a, b)], W[(c, d)])`.
    ww: [[SMatrix<f64, NU, NX>; NX]; NU],
}

impl<const NX: usize, const NU: usize> SmoothedHessian<NX, NU> {
    /// Adds `coef e e^T` for the gradient-shaped `e = (ex, eu, ew)`. A zero `e` adds nothing,
    /// also with an infinite `coef` (a share over a subnormal width), which would make NaN.
    fn add_outer(
        &mut self,
        coef: f64,
        ex: &SVector<f64, NX>,
        eu: &SVector<f64, NU>,
        ew: &SMatrix<f64, NU, NX>,
    ) {
        if ex
            .iter()
            .chain(eu.iter())
            .chain(ew.iter())
            .all(|&v| v == 0.0)
        {
            return;
        }
        self.hxx += ex * ex.transpose() * coef;
        self.hxu += ex * eu.transpose() * coef;
        self.huu += eu * eu.transpose() * coef;
        let cw = ew * coef;
        for j in 0..NX {
            self.wx[j] += cw * ex[j];
        }
        for j in 0..NU {
            self.wu[j] += cw * eu[j];
        }
        for c in 0..NU {
            for d in 0..NX {
                self.ww[c][d] += cw * ew[(c, d)];
            }
        }
    }
}

impl<const NX: usize, const NU: usize> StageHessian<NX, NU> for SmoothedHessian<NX, NU> {
    fn xx(&self) -> &SMatrix<f64, NX, NX> {
        &self.hxx
    }
    fn xu(&self) -> &SMatrix<f64, NX, NU> {
        &self.hxu
    }
    fn uu(&self) -> &SMatrix<f64, NU, NU> {
        &self.huu
    }
    fn wx(&self, q: usize, j: usize) -> f64 {
        self.wx[j][(q / NX, q % NX)]
    }
    fn wu(&self, q: usize, j: usize) -> f64 {
        self.wu[j][(q / NX, q % NX)]
    }
    fn ww(&self, q: usize, r: usize) -> f64 {
        self.ww[r / NX][r % NX][(q / NX, q % NX)]
    }
}

/// The Hessian of the smoothed maximum ([`Spectrum::value`](super::Spectrum::value) with a width `mu > 0`) at
/// `(x_k, u_k, W)`, by Lewis' formula for a spectral function:
///
/// ```text
/// sum_j p_j v_j^T d2H v_j + sum_{i<j} 2 (p_i - p_j) / (lambda_i - lambda_j) e_ij e_ij^T
///                         + (1 / mu) sum_j p_j (g_j - g) (g_j - g)^T
/// ```
///
/// with `p` the shares, `e_ij = v_i^T dH v_j`, `g_j = e_jj` the gradient of `lambda_j` and `g`
/// the term's gradient. The first sum is the shares' Gauss-Newton Hessian `2 J_j^T P J_j` plus,
/// with `curvature` (from [`second_derivatives_with_curvature`](super::second_derivatives_with_curvature) for the same smoothed spectrum),
/// the shares' curvature of `M w_j`; without it the result is the exact Hessian of the smoothed
/// maximum of `M` linearised at the point, which is convex, so positive semidefinite (the
/// Gauss-Newton mode). The divided differences are taken as `p_i (1 - exp(-gap / mu)) / gap`,
/// which does not cancel and tends to `p_i / mu` at a tie, where the formula stays exact.
///
/// `rd` must come from [`derivatives_with_spectrum`](super::derivatives_with_spectrum) (or
/// [`derivatives`](super::derivatives)) with the smoothed spectrum, and `sd` be its second
/// derivatives.
pub fn smoothed_hessian<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    gain: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    rd: &RobustDerivatives<NX, NU>,
    curvature: Option<&Curvature<NX, NU>>,
) -> Result<SmoothedHessian<NX, NU>, RobustError> {
    let sp = &rd.spectrum;
    let mu = sp.smoothing;
    if !(mu > 0.0 && mu.is_finite()) {
        return Err(RobustError::NonFinite("smoothing width"));
    }
    let shares = sp.shares();
    let gn = &rd.gauss_newton;
    let mut h = SmoothedHessian {
        hxx: gn.hxx,
        hxu: gn.hxu,
        huu: gn.huu,
        wx: std::array::from_fn(|j| SMatrix::from_fn(|a, b| gn.wx(a * NX + b, j))),
        wu: std::array::from_fn(|j| SMatrix::from_fn(|a, b| gn.wu(a * NX + b, j))),
        ww: std::array::from_fn(|c| {
            std::array::from_fn(|d| SMatrix::from_fn(|a, b| gn.ww(a * NX + b, c * NX + d)))
        }),
    };
    let b = &sd.first.b;
    let m = closed_loop(&sd.first.a, b, gain);
    let dirs: [_; NX] =
        std::array::from_fn(|j| Direction::new(sd, gain, &m, &weights.p, sp.directions[j]));
    if let Some(c) = curvature {
        h.hxx += c.hxx;
        h.hxu += c.hxu;
        h.huu += c.huu;
        // The (z, W) rows of each direction's curvature: 2 p_j w_j[b] (P M w_j)^T dB/dz e_a.
        for (d, share) in dirs.iter().zip(shares) {
            if share > CURVATURE_SHARE_MIN {
                let (cx, cu) = curvature_cross(sd, &(d.pmw * (2.0 * share)));
                for l in 0..NX {
                    h.wx[l] += cx.column(l) * d.w.transpose();
                }
                for l in 0..NU {
                    h.wu[l] += cu.column(l) * d.w.transpose();
                }
            }
        }
    }
    let lambda = &sp.eigenvalues;
    for i in 0..NX {
        for j in i + 1..NX {
            let gap = lambda[i] - lambda[j];
            let divided = if gap > 0.0 {
                -shares[i] * (-gap / mu).exp_m1() / gap
            } else {
                shares[i] / mu
            };
            if divided != 0.0 {
                let (ex, eu, ew) = dirs[i].pair(&dirs[j], b);
                h.add_outer(2.0 * divided, &ex, &eu, &ew);
            }
        }
    }
    for j in (0..NX).filter(|&j| shares[j] > 0.0) {
        // v_j^T dH v_j, the gradient of lambda_j.
        let (ex, eu, ew) = dirs[j].pair(&dirs[j], b);
        let (ex, eu, ew) = (ex - rd.grad_x, eu - rd.grad_u, ew - rd.grad_w);
        h.add_outer(shares[j] / mu, &ex, &eu, &ew);
    }
    let finite = |m: &[f64]| m.iter().all(|v| v.is_finite());
    if !(finite(h.hxx.as_slice())
        && finite(h.hxu.as_slice())
        && finite(h.huu.as_slice())
        && h.wx.iter().all(|m| finite(m.as_slice()))
        && h.wu.iter().all(|m| finite(m.as_slice()))
        && h.ww.iter().flatten().all(|m| finite(m.as_slice())))
    {
        return Err(RobustError::NonFinite("robust-term Hessian"));
    }
    Ok(h)
}
