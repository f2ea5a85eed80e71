//! The robust term `d_max,k` of one stage, its Danskin gradient and its Gauss-Newton Hessian.
//!
//! In: the Jacobians `A_k`, `B_k` of the discrete dynamics at `(x_k, u_k)` (and, for derivatives,
//! their second derivatives from [`SecondDerivatives`]), the gain `W` (nu x nx) and the stage's
//! weights `S_k`, `P`. Out: `d_max,k = lambda_max(H_k)` with
//! `H_k = S_k^-1/2 M_k^T P M_k S_k^-1/2`, `M_k = A_k + B_k W`, the relative eigengap, and the
//! derivatives with respect to `x_k`, `u_k` and `W`.
//!
//! The eigenproblem is solved numerically in `f64` for any `nx` (nalgebra's `SymmetricEigen`).
//! By Danskin's theorem the gradient of a simple top eigenvalue is the gradient of
//! `|P^1/2 M(z) w|^2` with `w = S^-1/2 v` held fixed (`v` the unit top eigenvector). When the
//! top eigenvalue is (nearly) repeated, `lambda_1 - lambda_j <= tol * lambda_1` for `j` in a
//! cluster of size `m > 1`, `lambda_max` has no gradient; we then return the average of the
//! cluster's Danskin gradients (an element of the subdifferential, the gradient of the smooth
//! function `trace(V_c^T H V_c) / m`) and the average of their Gauss-Newton Hessians, and report
//! the gap and the cluster size. The value stays `lambda_1`. Nothing here returns NaN: non-finite
//! input is an error.
//!
//! A spectrum with a smoothing width `mu > 0` ([`Spectrum::smoothed`]) stands for the smoothed
//! maximum `mu ln sum_j exp(lambda_j / mu)` instead, smooth where eigenvalues cross: its gradient
//! weights every direction's Danskin gradient by its softmax share, and [`smoothed_hessian`]
//! gives its Hessian.

use crate::derivatives::seeding::{dual2, hyper};
use crate::derivatives::{Discretization, Jacobians, SecondDerivatives};
use crate::model::Model;
use nalgebra::{Const, DMatrix, SMatrix, SVector, SymmetricEigen};
use num_dual::{Dual, Dual2SVec64, HyperDualSVec64};
use thiserror::Error;

/// The default relative eigengap below which the top eigenvalues are treated as one cluster.
pub const DEFAULT_EIGENGAP_TOL: f64 = 1e-8;

/// Shares of a smoothed maximum at or below this get no curvature pass (their terms are that
/// small a fraction of the largest share's).
const CURVATURE_SHARE_MIN: f64 = 1e-20;

/// Iteration cap of the symmetric eigensolver (it converges in a few sweeps for small matrices).
const EIGEN_MAX_ITER: usize = 10_000;

/// Errors from building the weights or evaluating the robust term.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum RobustError {
    /// A weight matrix that is not symmetric positive definite.
    #[error("{name} is not symmetric positive definite ({reason})")]
    NotPositiveDefinite {
        /// Which matrix (`"S"`, `"P"`, ...).
        name: String,
        /// What fails: asymmetry, a non-positive eigenvalue, a non-finite entry.
        reason: String,
    },
    /// A NaN or infinite number in `A`, `B`, `W` or their derivatives.
    #[error("non-finite value in the robust term ({0})")]
    NonFinite(&'static str),
    /// The symmetric eigensolver did not converge.
    #[error("the symmetric eigensolver did not converge")]
    EigenFailed,
}

/// Eigenvalues and eigenvectors (columns) of a symmetric matrix, in no particular order.
///
/// `2 x 2` matrices (every stage of a two-state robot) take the closed form of
/// [`symmetric_eigen_2x2`]. Larger ones go through nalgebra's `SymmetricEigen`, which needs a
/// type-level size that a const generic cannot name, so the common sizes are copied into
/// concrete static matrices (no allocation); sizes above 16 go through a heap matrix.
pub fn symmetric_eigen<const N: usize>(
    h: &SMatrix<f64, N, N>,
) -> Option<(SVector<f64, N>, SMatrix<f64, N, N>)> {
    if N == 2 {
        let (values, vectors) = symmetric_eigen_2x2(h[(0, 0)], h[(0, 1)], h[(1, 1)])?;
        return Some((
            SVector::from_fn(|i, _| values[i]),
            SMatrix::from_fn(|i, j| vectors[j][i]),
        ));
    }
    macro_rules! fixed {
        ($($n:literal)*) => {$(
            if N == $n {
                let m = SMatrix::<f64, $n, $n>::from_fn(|i, j| h[(i, j)]);
                let e = SymmetricEigen::try_new(m, f64::EPSILON, EIGEN_MAX_ITER)?;
                return Some((
                    SVector::from_fn(|i, _| e.eigenvalues[i]),
                    SMatrix::from_fn(|i, j| e.eigenvectors[(i, j)]),
                ));
            }
        )*};
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
    let m = DMatrix::from_fn(N, N, |i, j| h[(i, j)]);
    let e = SymmetricEigen::try_new(m, f64::EPSILON, EIGEN_MAX_ITER)?;
    Some((
        SVector::from_fn(|i, _| e.eigenvalues[i]),
        SMatrix::from_fn(|i, j| e.eigenvectors[(i, j)]),
    ))
}

/// Eigen-decomposition of the symmetric `[[a, b], [b, c]]` in closed form: eigenvalues
/// `(a + c)/2 +- r` with `r = hypot((a - c)/2, b)`, the larger first, and unit eigenvectors.
///
/// The eigenvector of the larger eigenvalue is formed from the two terms that do not cancel
/// (`(d + r, b)` for `d = (a - c)/2 >= 0`, `(b, r - d)` otherwise), so it is accurate to
/// rounding for any gap; the second is its rotation by 90 degrees. `None` for non-finite input.
/// Several times faster than the iterative solver on the robust term's hot path.
pub fn symmetric_eigen_2x2(a: f64, b: f64, c: f64) -> Option<([f64; 2], [[f64; 2]; 2])> {
    if !(a.is_finite() && b.is_finite() && c.is_finite()) {
        return None;
    }
    let mean = 0.5 * (a + c);
    let d = 0.5 * (a - c);
    let r = hypot(d, b);
    let (vx, vy) = if d >= 0.0 { (d + r, b) } else { (b, r - d) };
    let norm = hypot(vx, vy);
    let v = if norm > 0.0 {
        [vx / norm, vy / norm]
    } else {
        // A multiple of the identity: every direction is an eigenvector.
        [1.0, 0.0]
    };
    Some(([mean + r, mean - r], [v, [-v[1], v[0]]]))
}

/// `sqrt(x^2 + y^2)`: the plain formula (within 2 ulps) when the squares neither overflow nor
/// underflow, else the library's `hypot`, which scales. The plain one is several times faster,
/// and the robust term takes two per stage and evaluation.
fn hypot(x: f64, y: f64) -> f64 {
    let s = x * x + y * y;
    if (1e-290..1e290).contains(&s) {
        s.sqrt()
    } else {
        x.hypot(y)
    }
}

/// Checks that `m` is symmetric (to a relative 1e-10) and positive definite; returns its
/// eigenvalues and eigenvectors (columns).
pub fn check_positive_definite<const N: usize>(
    name: &str,
    m: &SMatrix<f64, N, N>,
) -> Result<(SVector<f64, N>, SMatrix<f64, N, N>), RobustError> {
    let fail = |reason: String| RobustError::NotPositiveDefinite {
        name: name.to_string(),
        reason,
    };
    if m.iter().any(|v| !v.is_finite()) {
        return Err(fail("non-finite entry".into()));
    }
    let scale = m.amax().max(f64::MIN_POSITIVE);
    let asym = (m - m.transpose()).amax();
    if asym > 1e-10 * scale {
        return Err(fail(format!("not symmetric, max |m - m^T| = {asym:e}")));
    }
    let sym = (m + m.transpose()) * 0.5;
    let eig = symmetric_eigen(&sym).ok_or_else(|| fail("eigensolver did not converge".into()))?;
    let min = eig.0.min();
    if min <= 0.0 {
        return Err(fail(format!("smallest eigenvalue {min:e}")));
    }
    Ok(eig)
}

/// The weights of one stage: `S^-1/2` (of the deviation ellipsoid `dx^T S dx <= 1`) and `P`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageWeights<const NX: usize> {
    s_inv_sqrt: SMatrix<f64, NX, NX>,
    p: SMatrix<f64, NX, NX>,
}

impl<const NX: usize> StageWeights<NX> {
    /// Weights from `S` and `P`, both symmetric positive definite.
    pub fn new(s: &SMatrix<f64, NX, NX>, p: &SMatrix<f64, NX, NX>) -> Result<Self, RobustError> {
        let (values, vectors) = check_positive_definite("S", s)?;
        check_positive_definite("P", p)?;
        let inv_sqrt = values.map(|l| 1.0 / l.sqrt());
        let s_inv_sqrt =
            vectors * SMatrix::<f64, NX, NX>::from_diagonal(&inv_sqrt) * vectors.transpose();
        Ok(StageWeights {
            s_inv_sqrt: (s_inv_sqrt + s_inv_sqrt.transpose()) * 0.5,
            p: (p + p.transpose()) * 0.5,
        })
    }

    /// `S^-1/2` (the symmetric inverse square root).
    pub fn s_inv_sqrt(&self) -> &SMatrix<f64, NX, NX> {
        &self.s_inv_sqrt
    }

    /// `P`.
    pub fn p(&self) -> &SMatrix<f64, NX, NX> {
        &self.p
    }
}

/// The spectrum of `H_k` as the robust term uses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spectrum<const NX: usize> {
    /// `d_max = lambda_1(H)`.
    pub d_max: f64,
    /// The relative eigengap `(lambda_1 - lambda_2) / lambda_1` (1 when `nx = 1`, 0 when `H = 0`).
    pub eigengap: f64,
    /// How many eigenvalues form the top cluster (1 when the top eigenvalue is simple).
    pub cluster: usize,
    /// The eigenvalues of `H`, largest first (clamped at 0: `H` is positive semidefinite).
    pub eigenvalues: SVector<f64, NX>,
    /// `S^-1/2 v_j` for the unit eigenvectors `v_j`, in the order of `eigenvalues`; the first
    /// `cluster` are the worst deviations on the ellipsoid boundary.
    pub directions: [SVector<f64, NX>; NX],
    /// The width `mu` of the smoothed maximum (0: the exact maximum `d_max`); see
    /// [`Spectrum::value`].
    pub smoothing: f64,
}

impl<const NX: usize> Spectrum<NX> {
    /// This spectrum with the smoothed maximum of width `mu` as its [`value`](Self::value)
    /// (`mu = 0`: the exact maximum).
    pub fn smoothed(mut self, mu: f64) -> Self {
        self.smoothing = mu;
        self
    }

    /// The value the robust term takes: `d_max`, or for a width `mu > 0` the smoothed maximum
    /// `mu ln sum_j exp(lambda_j / mu)`, which lies in `[d_max, d_max + mu ln nx]` and is smooth
    /// and convex in `H` (computed as `lambda_1 + mu ln sum_j exp((lambda_j - lambda_1) / mu)`,
    /// without overflow).
    pub fn value(&self) -> f64 {
        if self.smoothing > 0.0 {
            let sum: f64 = self.shifted_exponentials().iter().sum();
            self.eigenvalues[0] + self.smoothing * sum.ln()
        } else {
            self.d_max
        }
    }

    /// The weight of each eigenvalue in the gradient of [`value`](Self::value), in the order of
    /// `eigenvalues` (they sum to 1): the softmax `exp(lambda_j / mu) / sum_i exp(lambda_i / mu)`
    /// of the smoothed maximum, or for the exact maximum `1 / cluster` on the top cluster (the
    /// cluster average's gradient) and 0 elsewhere.
    pub fn shares(&self) -> [f64; NX] {
        if self.smoothing > 0.0 {
            let mut shares = self.shifted_exponentials();
            let sum: f64 = shares.iter().sum();
            shares.iter_mut().for_each(|s| *s /= sum);
            shares
        } else {
            let mut shares = [0.0; NX];
            shares[..self.cluster].fill(1.0 / self.cluster as f64);
            shares
        }
    }

    /// `exp((lambda_j - lambda_1) / mu)` for each eigenvalue: at most 1, so their sum does not
    /// overflow.
    fn shifted_exponentials(&self) -> [f64; NX] {
        let l1 = self.eigenvalues[0];
        std::array::from_fn(|j| ((self.eigenvalues[j] - l1) / self.smoothing).exp())
    }
}

/// `M = A + B W`.
pub fn closed_loop<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    w: &SMatrix<f64, NU, NX>,
) -> SMatrix<f64, NX, NX> {
    a + b * w
}

/// The spectrum of `H = S^-1/2 M^T P M S^-1/2` for `M = A + B W`.
///
/// `eigengap_tol` is the relative gap under which eigenvalues join the top cluster.
pub fn spectrum<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    w: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    eigengap_tol: f64,
) -> Result<Spectrum<NX>, RobustError> {
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return Err(RobustError::NonFinite("A or B"));
    }
    if w.iter().any(|v| !v.is_finite()) {
        return Err(RobustError::NonFinite("W"));
    }
    let ms = closed_loop(a, b, w) * weights.s_inv_sqrt;
    let h = ms.transpose() * weights.p * ms;
    let h = (h + h.transpose()) * 0.5;
    if h.iter().any(|v| !v.is_finite()) {
        return Err(RobustError::NonFinite("H"));
    }
    let (values, vectors) = symmetric_eigen(&h).ok_or(RobustError::EigenFailed)?;
    // Indices sorted by decreasing eigenvalue.
    let mut order = [0usize; NX];
    for (i, o) in order.iter_mut().enumerate() {
        *o = i;
    }
    order.sort_by(|&i, &j| values[j].total_cmp(&values[i]));
    // H is PSD: negative eigenvalues are rounding.
    let lambda = |i: usize| values[order[i]].max(0.0);
    let l1 = lambda(0);
    let eigengap = if NX < 2 {
        1.0
    } else if l1 > 0.0 {
        (l1 - lambda(1)) / l1
    } else {
        0.0
    };
    let cluster = (1..NX)
        .take_while(|&i| l1 - lambda(i) <= eigengap_tol * l1)
        .count()
        + 1;
    let mut directions = [SVector::<f64, NX>::zeros(); NX];
    for c in 0..NX {
        directions[c] = weights.s_inv_sqrt * vectors.column(order[c]);
    }
    Ok(Spectrum {
        d_max: l1,
        eigengap,
        cluster,
        eigenvalues: SVector::from_fn(|i, _| lambda(i)),
        directions,
        smoothing: 0.0,
    })
}

/// `(dM/dx_j) w` as column `j` of the first matrix and `(dM/du_a) w` as column `a` of the second.
///
/// `dM/dz w` is the Hessian of each `F_i` applied to the direction `(w, W w)`, so only the second
/// derivatives of `F` are needed.
fn directional_second<const NX: usize, const NU: usize>(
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
struct Direction<const NX: usize, const NU: usize> {
    w: SVector<f64, NX>,
    pmw: SVector<f64, NX>,
    dmx: SMatrix<f64, NX, NX>,
    dmu: SMatrix<f64, NX, NU>,
}

impl<const NX: usize, const NU: usize> Direction<NX, NU> {
    #[inline(always)]
    fn new(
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
    fn pair(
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
fn curvature_cross<const NX: usize, const NU: usize>(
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

/// One direction's share of the Gauss-Newton Hessian (for the `W` rows).
#[derive(Debug, Clone, Copy, PartialEq)]
struct GnMember<const NX: usize, const NU: usize> {
    /// The direction's weight: 1 in a cluster average (the divisor takes the cluster's size),
    /// its share in a smoothed maximum.
    weight: f64,
    w: SVector<f64, NX>,
    btp_gx: SMatrix<f64, NU, NX>,
    btp_gu: SMatrix<f64, NU, NU>,
}

/// The Gauss-Newton Hessian `2 J_r^T J_r` of the robust term (averaged over the top cluster, or
/// weighted by the shares of a smoothed maximum), in blocks over `x_k`, `u_k` and `W` (row-major,
/// index `q = a * nx + b` for `W[(a, b)]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GaussNewton<const NX: usize, const NU: usize> {
    /// Block `x x`.
    pub hxx: SMatrix<f64, NX, NX>,
    /// Block `x u`.
    pub hxu: SMatrix<f64, NX, NU>,
    /// Block `u u`.
    pub huu: SMatrix<f64, NU, NU>,
    members: [GnMember<NX, NU>; NX],
    count: usize,
    /// What the members' weighted sum is divided by: the cluster's size, or 1 for shares.
    divisor: f64,
    btpb: SMatrix<f64, NU, NU>,
}

impl<const NX: usize, const NU: usize> GaussNewton<NX, NU> {
    /// Entry `(W_q, x_j)`.
    pub fn wx(&self, q: usize, j: usize) -> f64 {
        let (a, b) = (q / NX, q % NX);
        let s: f64 = self.members[..self.count]
            .iter()
            .map(|m| m.weight * m.w[b] * m.btp_gx[(a, j)])
            .sum();
        2.0 * s / self.divisor
    }

    /// Entry `(W_q, u_j)`.
    pub fn wu(&self, q: usize, j: usize) -> f64 {
        let (a, b) = (q / NX, q % NX);
        let s: f64 = self.members[..self.count]
            .iter()
            .map(|m| m.weight * m.w[b] * m.btp_gu[(a, j)])
            .sum();
        2.0 * s / self.divisor
    }

    /// Entry `(W_q, W_r)`.
    pub fn ww(&self, q: usize, r: usize) -> f64 {
        let (a, b) = (q / NX, q % NX);
        let (c, d) = (r / NX, r % NX);
        let s: f64 = self.members[..self.count]
            .iter()
            .map(|m| m.weight * m.w[b] * m.w[d])
            .sum();
        2.0 * s * self.btpb[(a, c)] / self.divisor
    }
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

/// One eigenvector-sensitivity term `coef * e e^T` of the exact Hessian, `e_z = v_1^T dH/dz v_j`.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Sensitivity<const NX: usize, const NU: usize> {
    coef: f64,
    ex: SVector<f64, NX>,
    eu: SVector<f64, NU>,
    ew: SMatrix<f64, NU, NX>,
}

/// The Hessian of the robust term that the transcription writes: the Gauss-Newton Hessian, or
/// the exact one (Gauss-Newton plus the curvature of `M` and the eigenvector sensitivity).
///
/// Blocks over `x_k`, `u_k` are stored; the `W` rows are given entry by entry (`q = a * nx + b`
/// for `W[(a, b)]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobustHessian<const NX: usize, const NU: usize> {
    /// Block `x x`.
    pub hxx: SMatrix<f64, NX, NX>,
    /// Block `x u`.
    pub hxu: SMatrix<f64, NX, NU>,
    /// Block `u u`.
    pub huu: SMatrix<f64, NU, NU>,
    gn: GaussNewton<NX, NU>,
    w: SVector<f64, NX>,
    cx: SMatrix<f64, NU, NX>,
    cu: SMatrix<f64, NU, NU>,
    sens: [Sensitivity<NX, NU>; NX],
    nsens: usize,
    exact: bool,
}

impl<const NX: usize, const NU: usize> RobustHessian<NX, NU> {
    /// The Gauss-Newton Hessian `2 J_r^T J_r`.
    pub fn gauss_newton(gn: &GaussNewton<NX, NU>) -> Self {
        let blank = Sensitivity {
            coef: 0.0,
            ex: SVector::zeros(),
            eu: SVector::zeros(),
            ew: SMatrix::zeros(),
        };
        RobustHessian {
            hxx: gn.hxx,
            hxu: gn.hxu,
            huu: gn.huu,
            gn: *gn,
            w: SVector::zeros(),
            cx: SMatrix::zeros(),
            cu: SMatrix::zeros(),
            sens: [blank; NX],
            nsens: 0,
            exact: false,
        }
    }

    /// Whether this is the exact Hessian (false: Gauss-Newton, also the fallback of
    /// [`exact_hessian`] at a repeated top eigenvalue).
    pub fn is_exact(&self) -> bool {
        self.exact
    }

    /// Entry `(W_q, x_j)`.
    pub fn wx(&self, q: usize, j: usize) -> f64 {
        let (a, b) = (q / NX, q % NX);
        let mut h = self.gn.wx(q, j) + self.w[b] * self.cx[(a, j)];
        for s in &self.sens[..self.nsens] {
            h += s.coef * s.ew[(a, b)] * s.ex[j];
        }
        h
    }

    /// Entry `(W_q, u_j)`.
    pub fn wu(&self, q: usize, j: usize) -> f64 {
        let (a, b) = (q / NX, q % NX);
        let mut h = self.gn.wu(q, j) + self.w[b] * self.cu[(a, j)];
        for s in &self.sens[..self.nsens] {
            h += s.coef * s.ew[(a, b)] * s.eu[j];
        }
        h
    }

    /// Entry `(W_q, W_r)`.
    pub fn ww(&self, q: usize, r: usize) -> f64 {
        let (a, b) = (q / NX, q % NX);
        let (c, d) = (r / NX, r % NX);
        let mut h = self.gn.ww(q, r);
        for s in &self.sens[..self.nsens] {
            h += s.coef * s.ew[(a, b)] * s.ew[(c, d)];
        }
        h
    }
}

/// The curvature term of the exact Hessian of `d_max`: `grad^2_{(x,u)} [c^T (dF/dx w + dF/du W
/// w)]` with `w` the top eigenvector of a simple top eigenvalue and `c = 2 P (A + B W) w`, in
/// the blocks `(x, x)`, `(x, u)`, `(u, u)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Curvature<const NX: usize, const NU: usize> {
    /// The `(x, x)` block.
    pub hxx: SMatrix<f64, NX, NX>,
    /// The `(x, u)` block.
    pub hxu: SMatrix<f64, NX, NU>,
    /// The `(u, u)` block.
    pub huu: SMatrix<f64, NU, NU>,
}

/// The second derivatives of `F` at `(x, u)` and the [`Curvature`] along `w`, from the three
/// passes of [`second_derivatives`](crate::derivatives::second_derivatives) nested inside
/// first-order duals carrying the direction `(w, W w)`: the real parts are those passes, bit for
/// bit, and the dual parts the third derivatives contracted with the direction. `first` holds
/// `F`, `A`, `B` at the same point (the values pass's): its `F` is the result's, and `A`, `B`
/// give `c`.
fn second_with_curvature<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
    first: &Jacobians<NX, NU>,
    gain: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    w: &SVector<f64, NX>,
) -> (SecondDerivatives<NX, NU>, Curvature<NX, NU>) {
    let c = weights.p * (closed_loop(&first.a, &first.b, gain) * w) * 2.0;
    let (dx, du) = (w, gain * w);
    let mut sd = SecondDerivatives {
        first: *first,
        fxx: [SMatrix::zeros(); NX],
        fxu: [SMatrix::zeros(); NX],
        fuu: [SMatrix::zeros(); NX],
    };
    let mut curv = Curvature {
        hxx: SMatrix::zeros(),
        hxu: SMatrix::zeros(),
        huu: SMatrix::zeros(),
    };
    // Every part stored, zeros included: absent parts make num-dual branch on each operation
    // (see `derivatives`).
    let xs: [Dual<Dual2SVec64<NX>>; NX] =
        std::array::from_fn(|i| Dual::new(dual2(x[i], Some(i)), dual2(dx[i], None)));
    let us: [Dual<Dual2SVec64<NX>>; NU] =
        std::array::from_fn(|a| Dual::new(dual2(u[a], None), dual2(du[a], None)));
    for (i, fi) in disc.step(model, &xs, &us).iter().enumerate() {
        sd.first
            .a
            .set_row(i, &fi.re.v1.unwrap_generic(Const::<1>, Const::<NX>));
        sd.fxx[i] = fi.re.v2.unwrap_generic(Const::<NX>, Const::<NX>);
        curv.hxx += fi.eps.v2.unwrap_generic(Const::<NX>, Const::<NX>) * c[i];
    }
    let xs: [Dual<HyperDualSVec64<NX, NU>>; NX] =
        std::array::from_fn(|i| Dual::new(hyper(x[i], Some(i), None), hyper(dx[i], None, None)));
    let us: [Dual<HyperDualSVec64<NX, NU>>; NU] =
        std::array::from_fn(|a| Dual::new(hyper(u[a], None, Some(a)), hyper(du[a], None, None)));
    for (i, fi) in disc.step(model, &xs, &us).iter().enumerate() {
        sd.first
            .b
            .set_row(i, &fi.re.eps2.unwrap_generic(Const::<1>, Const::<NU>));
        sd.fxu[i] = fi.re.eps1eps2.unwrap_generic(Const::<NX>, Const::<NU>);
        curv.hxu += fi.eps.eps1eps2.unwrap_generic(Const::<NX>, Const::<NU>) * c[i];
    }
    let xs: [Dual<Dual2SVec64<NU>>; NX] =
        std::array::from_fn(|i| Dual::new(dual2(x[i], None), dual2(dx[i], None)));
    let us: [Dual<Dual2SVec64<NU>>; NU] =
        std::array::from_fn(|a| Dual::new(dual2(u[a], Some(a)), dual2(du[a], None)));
    for (i, fi) in disc.step(model, &xs, &us).iter().enumerate() {
        sd.fuu[i] = fi.re.v2.unwrap_generic(Const::<NU>, Const::<NU>);
        curv.huu += fi.eps.v2.unwrap_generic(Const::<NU>, Const::<NU>) * c[i];
    }
    (sd, curv)
}

/// The second derivatives of `F` at `(x, u)` and, where the top eigenvalue of `spectrum` is
/// simple, the [`Curvature`] the exact Hessian of `d_max` needs, in one set of passes (about
/// the cost of the curvature alone). At a repeated top eigenvalue the exact Hessian falls back
/// to Gauss-Newton, so only the second derivatives are computed. For a smoothed spectrum the
/// curvature is the shares' sum `sum_j p_j` of each direction's, one pass per direction whose
/// share exceeds `1e-20` (the one [`smoothed_hessian`] takes). `first` holds `F`, `A`, `B`
/// at the same point, from [`jacobians`](crate::derivatives::jacobians), and `spectrum` comes
/// from [`spectrum`] there with `gain`.
#[allow(clippy::too_many_arguments)]
pub fn second_derivatives_with_curvature<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
    first: &Jacobians<NX, NU>,
    gain: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    spectrum: &Spectrum<NX>,
) -> (SecondDerivatives<NX, NU>, Option<Curvature<NX, NU>>) {
    if spectrum.smoothing > 0.0 {
        // Every direction with a share that counts, weighted by it; the first (the largest
        // share) also gives the second derivatives.
        let shares = spectrum.shares();
        let pass = |w| second_with_curvature(model, disc, x, u, first, gain, weights, w);
        let (sd, c) = pass(&spectrum.directions[0]);
        let mut curv = Curvature {
            hxx: c.hxx * shares[0],
            hxu: c.hxu * shares[0],
            huu: c.huu * shares[0],
        };
        for j in 1..NX {
            if shares[j] > CURVATURE_SHARE_MIN {
                let (_, c) = pass(&spectrum.directions[j]);
                curv.hxx += c.hxx * shares[j];
                curv.hxu += c.hxu * shares[j];
                curv.huu += c.huu * shares[j];
            }
        }
        return (sd, Some(curv));
    }
    if spectrum.cluster > 1 {
        return (
            crate::derivatives::second_derivatives(model, disc, x, u),
            None,
        );
    }
    let (sd, curv) = second_with_curvature(
        model,
        disc,
        x,
        u,
        first,
        gain,
        weights,
        &spectrum.directions[0],
    );
    (sd, Some(curv))
}

/// The exact Hessian of `d_max` at `(x_k, u_k, W)` where the top eigenvalue is simple.
///
/// `rd` must come from [`derivatives`] at the same point, with `sd` its second derivatives.
/// At a top cluster of more than one eigenvalue `d_max` has no Hessian; the Gauss-Newton
/// Hessian of the cluster average is returned instead (and [`RobustHessian::is_exact`] says so).
#[allow(clippy::too_many_arguments)]
pub fn exact_hessian<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
    sd: &SecondDerivatives<NX, NU>,
    gain: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    rd: &RobustDerivatives<NX, NU>,
) -> Result<RobustHessian<NX, NU>, RobustError> {
    let curv = (rd.spectrum.cluster == 1).then(|| {
        let w = rd.spectrum.directions[0];
        second_with_curvature(model, disc, x, u, &sd.first, gain, weights, &w).1
    });
    exact_hessian_with_curvature(sd, gain, weights, rd, curv.as_ref())
}

/// [`exact_hessian`] with the [`Curvature`] already computed, as
/// [`second_derivatives_with_curvature`] gives it (`None` at a repeated top eigenvalue, where
/// the result is the Gauss-Newton Hessian of the cluster average).
// Inlined with `assemble`, for the same reason: the stage's Hessian is built in its caller.
#[inline(always)]
pub fn exact_hessian_with_curvature<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    gain: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    rd: &RobustDerivatives<NX, NU>,
    curvature: Option<&Curvature<NX, NU>>,
) -> Result<RobustHessian<NX, NU>, RobustError> {
    match curvature {
        Some(c) if rd.spectrum.cluster == 1 => assemble(sd, gain, weights, rd, Some(c)),
        _ => Ok(RobustHessian::gauss_newton(&rd.gauss_newton)),
    }
}

/// The Hessian of `||P^1/2 M_lin(z) S^-1/2||_2^2` with `M` linearised at the current point: the
/// Gauss-Newton Hessian `2 J_r^T J_r` plus the eigenvector-sensitivity term
/// `2 sum_{j>1} e_j e_j^T / (lambda_1 - lambda_j)`, `e_j = v_1^T dH v_j` (first derivatives of `M`
/// only). The spectral norm of an affine matrix function is convex, so this is positive
/// semidefinite; unlike `2 J_r^T J_r` alone it sees the curvature that turning the top
/// eigenvector adds. At a repeated top eigenvalue it is the cluster's Gauss-Newton Hessian.
pub fn spectral_gauss_newton<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    gain: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    rd: &RobustDerivatives<NX, NU>,
) -> Result<RobustHessian<NX, NU>, RobustError> {
    if rd.spectrum.cluster > 1 {
        return Ok(RobustHessian::gauss_newton(&rd.gauss_newton));
    }
    let mut h = assemble(sd, gain, weights, rd, None)?;
    h.exact = false;
    Ok(h)
}

/// Gauss-Newton plus eigenvector sensitivity, plus (with `third`) the curvature of `M w`.
// Inlined into its callers, so that the result is built in place: as a call, each stage's
// Hessian (a few hundred bytes) was copied several times on its way out.
#[inline(always)]
fn assemble<const NX: usize, const NU: usize>(
    sd: &SecondDerivatives<NX, NU>,
    gain: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    rd: &RobustDerivatives<NX, NU>,
    third: Option<&Curvature<NX, NU>>,
) -> Result<RobustHessian<NX, NU>, RobustError> {
    let mut h = RobustHessian::gauss_newton(&rd.gauss_newton);
    let sp = &rd.spectrum;
    let (a, b) = (&sd.first.a, &sd.first.b);
    let m = closed_loop(a, b, gain);
    let p = &weights.p;
    let top = Direction::new(sd, gain, &m, p, sp.directions[0]);
    let mut hxx = h.hxx;
    let mut hxu = h.hxu;
    let mut huu = h.huu;
    if let Some(t) = third {
        // Curvature of M w: third derivatives of F in the (x, u) block, and dB/dz in the
        // (z, W) rows: 2 w_b (P y)^T dB/dz_j e_a.
        let (cx, cu) = curvature_cross(sd, &(top.pmw * 2.0));
        hxx += t.hxx;
        hxu += t.hxu;
        huu += t.huu;
        h.w = top.w;
        h.cx = cx;
        h.cu = cu;
    }
    // Eigenvector sensitivity: 2 sum_j (v^T dH v_j)^2 / (lambda_1 - lambda_j).
    let l1 = sp.eigenvalues[0];
    let mut nsens = 0;
    for j in 1..NX {
        let gap = l1 - sp.eigenvalues[j];
        if gap <= 0.0 {
            return Err(RobustError::EigenFailed);
        }
        let (ex, eu, ew) = top.pair(&Direction::new(sd, gain, &m, p, sp.directions[j]), b);
        let coef = 2.0 / gap;
        hxx += ex * ex.transpose() * coef;
        hxu += ex * eu.transpose() * coef;
        huu += eu * eu.transpose() * coef;
        h.sens[nsens] = Sensitivity { coef, ex, eu, ew };
        nsens += 1;
    }
    h.hxx = hxx;
    h.hxu = hxu;
    h.huu = huu;
    h.nsens = nsens;
    h.exact = true;
    if hxx
        .iter()
        .chain(hxu.iter())
        .chain(huu.iter())
        .any(|v| !v.is_finite())
    {
        return Err(RobustError::NonFinite("robust-term Hessian"));
    }
    Ok(h)
}

/// One stage's Hessian of the robust term as the transcription writes it: blocks over `x_k`
/// and `u_k`, and the `W` rows entry by entry (`q = a * nx + b` for `W[(a, b)]`).
pub trait StageHessian<const NX: usize, const NU: usize> {
    /// Block `x x`.
    fn xx(&self) -> &SMatrix<f64, NX, NX>;
    /// Block `x u`.
    fn xu(&self) -> &SMatrix<f64, NX, NU>;
    /// Block `u u`.
    fn uu(&self) -> &SMatrix<f64, NU, NU>;
    /// Entry `(W_q, x_j)`.
    fn wx(&self, q: usize, j: usize) -> f64;
    /// Entry `(W_q, u_j)`.
    fn wu(&self, q: usize, j: usize) -> f64;
    /// Entry `(W_q, W_r)`.
    fn ww(&self, q: usize, r: usize) -> f64;
}

impl<const NX: usize, const NU: usize> StageHessian<NX, NU> for RobustHessian<NX, NU> {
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
        RobustHessian::wx(self, q, j)
    }
    fn wu(&self, q: usize, j: usize) -> f64 {
        RobustHessian::wu(self, q, j)
    }
    fn ww(&self, q: usize, r: usize) -> f64 {
        RobustHessian::ww(self, q, r)
    }
}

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

/// The Hessian of the smoothed maximum ([`Spectrum::value`] with a width `mu > 0`) at
/// `(x_k, u_k, W)`, by Lewis' formula for a spectral function:
///
/// ```text
/// sum_j p_j v_j^T d2H v_j + sum_{i<j} 2 (p_i - p_j) / (lambda_i - lambda_j) e_ij e_ij^T
///                         + (1 / mu) sum_j p_j (g_j - g) (g_j - g)^T
/// ```
///
/// with `p` the shares, `e_ij = v_i^T dH v_j`, `g_j = e_jj` the gradient of `lambda_j` and `g`
/// the term's gradient. The first sum is the shares' Gauss-Newton Hessian `2 J_j^T P J_j` plus,
/// with `curvature` (from [`second_derivatives_with_curvature`] for the same smoothed spectrum),
/// the shares' curvature of `M w_j`; without it the result is the exact Hessian of the smoothed
/// maximum of `M` linearised at the point, which is convex, so positive semidefinite (the
/// Gauss-Newton mode). The divided differences are taken as `p_i (1 - exp(-gap / mu)) / gap`,
/// which does not cancel and tends to `p_i / mu` at a tie, where the formula stays exact.
///
/// `rd` must come from [`derivatives_with_spectrum`] (or [`derivatives`]) with the smoothed
/// spectrum, and `sd` be its second derivatives.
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

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix2;

    /// The fast `hypot` within 2 ulps of the library's, across the range where it takes the
    /// plain formula and at both ends where it falls back.
    #[test]
    fn hypot_matches_the_library_to_two_ulps() {
        let mut cases = vec![
            (0.0, 0.0),
            (3.0, 4.0),
            (-1e-300, 0.0),
            (1e300, 1e300),
            (5e-150, 0.0),
        ];
        let mut x = 0.7_f64;
        for k in 0..2000_i32 {
            // A deterministic spread over 600 orders of magnitude and both signs.
            x = (x * 3.7 + 0.1).fract();
            let e = k % 600 - 300;
            cases.push((
                x * 10f64.powi(e),
                (1.0 - x) * 10f64.powi(-e / 2) * if k % 3 == 0 { -1.0 } else { 1.0 },
            ));
        }
        for (a, b) in cases {
            let (fast, lib) = (hypot(a, b), a.hypot(b));
            assert!(
                (fast - lib).abs() <= 2.0 * f64::EPSILON * lib,
                "{a:e} {b:e}: {fast:e} {lib:e}"
            );
        }
    }

    /// The closed form against its definition: `H v = lambda v` to rounding, orthonormal
    /// vectors, the larger eigenvalue first, and the eigenvalues of nalgebra's solver, over
    /// ordinary, nearly repeated, repeated, diagonal and badly scaled matrices.
    #[test]
    fn closed_form_2x2_is_an_eigen_decomposition() {
        let cases = [
            (2.0, 1.0, 3.0),
            (5.0, -0.3, -1.0),
            (1.0, 1e-12, 1.0),
            (1.0, 0.0, 1.0),
            (4.0, 0.0, 9.0),
            (9.0, 0.0, 4.0),
            (0.0, 0.0, 0.0),
            (1e8, 3e3, 1e-4),
            (1e-6, -2e-7, 3e-6),
            (-2.0, 5.0, -2.0),
            // Squares that overflow and underflow: the scaled `hypot`.
            (1e200, 1e199, 1e-200),
            (1e-200, 3e-201, 2e-200),
        ];
        for (a, b, c) in cases {
            let (values, vectors) = symmetric_eigen_2x2(a, b, c).unwrap();
            let h = Matrix2::new(a, b, b, c);
            let scale = h.amax().max(f64::MIN_POSITIVE);
            assert!(values[0] >= values[1], "{a} {b} {c}: order");
            for k in 0..2 {
                let v = nalgebra::Vector2::new(vectors[k][0], vectors[k][1]);
                assert!((v.norm() - 1.0).abs() < 1e-15, "{a} {b} {c}: norm");
                let res = (h * v - v * values[k]).amax();
                assert!(
                    res <= 4.0 * f64::EPSILON * scale,
                    "{a} {b} {c}: residual {res:e}"
                );
            }
            let dot = vectors[0][0] * vectors[1][0] + vectors[0][1] * vectors[1][1];
            assert!(dot.abs() < 1e-15, "{a} {b} {c}: orthogonality");
            let mut reference: Vec<f64> = h.symmetric_eigen().eigenvalues.iter().copied().collect();
            reference.sort_by(|x, y| y.total_cmp(x));
            for k in 0..2 {
                assert!(
                    (values[k] - reference[k]).abs() <= 4.0 * f64::EPSILON * scale,
                    "{a} {b} {c}: eigenvalue {k}"
                );
            }
        }
        assert!(symmetric_eigen_2x2(f64::NAN, 0.0, 1.0).is_none());
        assert!(symmetric_eigen_2x2(1.0, f64::INFINITY, 1.0).is_none());
        // The generic entry point takes the closed form for N = 2.
        let m = SMatrix::<f64, 2, 2>::new(2.0, 1.0, 1.0, 3.0);
        let (values, vectors) = symmetric_eigen(&m).unwrap();
        for k in 0..2 {
            let res = (m * vectors.column(k) - vectors.column(k) * values[k]).amax();
            assert!(res < 1e-15);
        }
    }
}
