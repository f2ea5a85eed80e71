//! The Danskin gradient of the robust term and its Gauss-Newton Hessian, at one stage.
//!
//! In: the second derivatives of `F` at `(x_k, u_k)`, the gain `W`, the weights and the
//! stage's [`Spectrum`]. Out: [`RobustDerivatives`]: the gradient of the term's value with
//! respect to `x_k`, `u_k` and `W` (each direction's `|P^1/2 M(z) w|^2` gradient, weighted by its
//! share) and the residual Gauss-Newton Hessian built in the same loop. The eigen-directions as
//! the Hessians use them ([`Direction`]) are here too.

use super::RobustError;
use super::hessian::{GaussNewton, GnMember};
use super::spectrum::{Spectrum, StageWeights, closed_loop, spectrum};
use crate::derivatives::SecondDerivatives;
use nalgebra::{SMatrix, SVector};

/// `(dM/dx_j) w` as column `j` of the first matrix and `(dM/du_a) w` as column `a` of the second.
///
/// `dM/dz w` is the Hessian of each `F_i` applied to the direction `(w, W w)`, so only the second
/// derivatives of `F` are needed.
pub(super) fn directional_second<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    gain: &SMatrix<f64, NU, NX>,
    w: &SVector<f64, NX>,
) -> (SMatrix<f64, NX, NX>, SMatrix<f64, NX, NU>) {
    let ww = gain * w;
    let mut gx = SMatrix::<f64, NX, NX>::zeros();
    let mut gu = SMatrix::<f64, NX, NU>::zeros();
    for i in 0..NX {
        let hx = sd.fxx[i] * w + sd.fxu[i] * ww;
        let hu = sd.fxu[i].transpose() * w + sd.fuu[i] * ww;
        for j in 0..NX {
            gx[(i, j)] = hx[j];
        }
        for a in 0..NU {
            gu[(i, a)] = hu[a];
        }
    }
    (gx, gu)
}

/// One eigen-direction of `H` as the Hessians use it: `w = S^-1/2 v`, `P M w` and
/// `(dM/dx w, dM/du w)` (from [`directional_second`]).
pub(super) struct Direction<const NX: usize, const NU: usize> {
    pub(super) w: SVector<f64, NX>,
    pub(super) pmw: SVector<f64, NX>,
    pub(super) dmx: SMatrix<f64, NX, NX>,
    pub(super) dmu: SMatrix<f64, NX, NU>,
}

impl<const NX: usize, const NU: usize> Direction<NX, NU> {
    #[inline(always)]
    pub(super) fn new(
        sd: &SecondDerivatives<NX, NU>,
        gain: &SMatrix<f64, NU, NX>,
        m: &SMatrix<f64, NX, NX>,
        p: &SMatrix<f64, NX, NX>,
        w: SVector<f64, NX>,
    ) -> Self {
        let (dmx, dmu) = directional_second(sd, gain, &w);
        Direction {
            w,
            pmw: p * (m * w),
            dmx,
            dmu,
        }
    }

    /// `v_i^T dH v_j` over `(x, u, W)` for this direction `i` and `other` `j`: the gradient of
    /// `lambda_i` when both are the same, the eigenvector sensitivity's direction otherwise.
    #[inline(always)]
    pub(super) fn pair(
        &self,
        other: &Self,
        b: &SMatrix<f64, NX, NU>,
    ) -> (SVector<f64, NX>, SVector<f64, NU>, SMatrix<f64, NU, NX>) {
        let ex = self.dmx.transpose() * other.pmw + other.dmx.transpose() * self.pmw;
        let eu = self.dmu.transpose() * other.pmw + other.dmu.transpose() * self.pmw;
        let ew = (b.transpose() * other.pmw) * self.w.transpose()
            + (b.transpose() * self.pmw) * other.w.transpose();
        (ex, eu, ew)
    }
}

/// The `(z, W)` rows' factors of the curvature of `M w`, `sum_i c_i dB_i/dx` and
/// `sum_i c_i dB_i/du` (as `nu x nx` and `nu x nu`), for `c = 2 (weight) P M w`: entry
/// `(W_ab, x_j)` of the curvature is `w_b` times entry `(a, j)` of the first.
#[inline(always)]
pub(super) fn curvature_cross<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    c: &SVector<f64, NX>,
) -> (SMatrix<f64, NU, NX>, SMatrix<f64, NU, NU>) {
    let mut cx = SMatrix::<f64, NU, NX>::zeros();
    let mut cu = SMatrix::<f64, NU, NU>::zeros();
    for i in 0..NX {
        cx += sd.fxu[i].transpose() * c[i];
        cu += sd.fuu[i].transpose() * c[i];
    }
    (cx, cu)
}

/// Value, Danskin gradient and Gauss-Newton Hessian of `d_max` at one stage.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustDerivatives<const NX: usize, const NU: usize> {
    /// The spectrum (value, eigengap, cluster).
    pub spectrum: Spectrum<NX>,
    /// `d d_max / d x_k`.
    pub grad_x: SVector<f64, NX>,
    /// `d d_max / d u_k`.
    pub grad_u: SVector<f64, NU>,
    /// `d d_max / d W` (same shape as `W`).
    pub grad_w: SMatrix<f64, NU, NX>,
    /// The Gauss-Newton Hessian.
    pub gauss_newton: GaussNewton<NX, NU>,
}

impl<const NX: usize, const NU: usize> RobustDerivatives<NX, NU> {
    /// The derivatives of a term that is identically zero (a placeholder for buffers).
    pub fn zero() -> Self {
        let blank = GnMember {
            weight: 0.0,
            w: SVector::zeros(),
            btp_gx: SMatrix::zeros(),
            btp_gu: SMatrix::zeros(),
        };
        RobustDerivatives {
            spectrum: Spectrum {
                d_max: 0.0,
                eigengap: 0.0,
                cluster: 1,
                eigenvalues: SVector::zeros(),
                directions: [SVector::zeros(); NX],
                smoothing: 0.0,
            },
            grad_x: SVector::zeros(),
            grad_u: SVector::zeros(),
            grad_w: SMatrix::zeros(),
            gauss_newton: GaussNewton {
                hxx: SMatrix::zeros(),
                hxu: SMatrix::zeros(),
                huu: SMatrix::zeros(),
                members: [blank; NX],
                count: 1,
                divisor: 1.0,
                btpb: SMatrix::zeros(),
            },
        }
    }
}

/// Value, gradient and Gauss-Newton Hessian of `d_max` at `(x_k, u_k, W)`.
///
/// `sd` holds `F`, `A`, `B` and the second derivatives of `F` at `(x_k, u_k)`.
pub fn derivatives<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    gain: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    eigengap_tol: f64,
) -> Result<RobustDerivatives<NX, NU>, RobustError> {
    let second_finite = sd.fxx.iter().all(|m| m.iter().all(|v| v.is_finite()))
        && sd.fxu.iter().all(|m| m.iter().all(|v| v.is_finite()))
        && sd.fuu.iter().all(|m| m.iter().all(|v| v.is_finite()));
    if !second_finite {
        return Err(RobustError::NonFinite("second derivatives of F"));
    }
    let spectrum = spectrum(&sd.first.a, &sd.first.b, gain, weights, eigengap_tol)?;
    Ok(derivatives_with_spectrum(sd, gain, weights, spectrum))
}

/// [`derivatives`] from a spectrum already computed at the same point (by [`spectrum`] from
/// `A`, `B` of the same `(x_k, u_k)` and the same `W`), saving its eigendecomposition.
///
/// The second derivatives in `sd` are taken as finite (as [`derivatives`] checks).
pub fn derivatives_with_spectrum<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    gain: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    spectrum: Spectrum<NX>,
) -> RobustDerivatives<NX, NU> {
    let (a, b) = (&sd.first.a, &sd.first.b);
    let m = closed_loop(a, b, gain);
    let p = &weights.p;
    let btp = b.transpose() * p;
    let mut grad_x = SVector::<f64, NX>::zeros();
    let mut grad_u = SVector::<f64, NU>::zeros();
    let mut grad_w = SMatrix::<f64, NU, NX>::zeros();
    let mut hxx = SMatrix::<f64, NX, NX>::zeros();
    let mut hxu = SMatrix::<f64, NX, NU>::zeros();
    let mut huu = SMatrix::<f64, NU, NU>::zeros();
    let blank = GnMember {
        weight: 0.0,
        w: SVector::zeros(),
        btp_gx: SMatrix::zeros(),
        btp_gu: SMatrix::zeros(),
    };
    let mut members = [blank; NX];
    let smoothed = spectrum.smoothing > 0.0;
    let shares = spectrum.shares();
    let mut count = 0;
    // The top cluster's directions (each with share 1 / cluster), or every direction with a
    // share that did not underflow for a smoothed maximum.
    for (&share, &w) in shares.iter().zip(spectrum.directions.iter()) {
        if share == 0.0 {
            continue;
        }
        let Direction {
            pmw: py,
            dmx: gx,
            dmu: gu,
            ..
        } = Direction::new(sd, gain, &m, p, w);
        grad_x += gx.transpose() * py * (2.0 * share);
        grad_u += gu.transpose() * py * (2.0 * share);
        grad_w += (b.transpose() * py) * w.transpose() * (2.0 * share);
        let pgx = p * gx;
        let pgu = p * gu;
        hxx += gx.transpose() * pgx * (2.0 * share);
        hxu += gx.transpose() * pgu * (2.0 * share);
        huu += gu.transpose() * pgu * (2.0 * share);
        members[count] = GnMember {
            weight: if smoothed { share } else { 1.0 },
            w,
            btp_gx: btp * gx,
            btp_gu: btp * gu,
        };
        count += 1;
    }
    let divisor = if smoothed { 1.0 } else { count as f64 };
    RobustDerivatives {
        spectrum,
        grad_x,
        grad_u,
        grad_w,
        gauss_newton: GaussNewton {
            hxx,
            hxu,
            huu,
            members,
            count,
            divisor,
            btpb: btp * b,
        },
    }
}
