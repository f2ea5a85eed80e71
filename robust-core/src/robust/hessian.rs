//! The Hessians of the exact maximum at one stage: Gauss-Newton, spectral Gauss-Newton and
//! exact.
//!
//! In: the second derivatives of `F` (and, for the exact Hessian, its third derivatives
//! contracted with the top direction: [`Curvature`]), the gain `W`, the weights and the
//! [`RobustDerivatives`] at the same point. Out: a [`RobustHessian`] over `(x_k, u_k, W)`: the
//! residual Gauss-Newton Hessian `2 J_r^T J_r` ([`GaussNewton`]), plus the eigenvector
//! sensitivity (spectral Gauss-Newton), plus the curvature of `M w` (exact); and the
//! [`StageHessian`] view the transcription writes from.

use super::gradient::{Direction, RobustDerivatives, curvature_cross};
use super::spectrum::{Spectrum, StageWeights, closed_loop};
use super::{CURVATURE_SHARE_MIN, RobustError};
use crate::derivatives::seeding::{dual2, hyper};
use crate::derivatives::{
    Discretization, DualPasses, Jacobians, SecondDerivatives, TaylorPolynomial, add_taylor_second,
};
use crate::model::Model;
use nalgebra::{Const, SMatrix, SVector};
use num_dual::{Dual, Dual2SVec64, HyperDualSVec64};

/// One direction's share of the Gauss-Newton Hessian (for the `W` rows).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct GnMember<const NX: usize, const NU: usize> {
    /// The direction's weight: 1 in a cluster average (the divisor takes the cluster's size),
    /// its share in a smoothed maximum.
    pub(super) weight: f64,
    pub(super) w: SVector<f64, NX>,
    pub(super) btp_gx: SMatrix<f64, NU, NX>,
    pub(super) btp_gu: SMatrix<f64, NU, NU>,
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
    pub(super) members: [GnMember<NX, NU>; NX],
    pub(super) count: usize,
    /// What the members' weighted sum is divided by: the cluster's size, or 1 for shares.
    pub(super) divisor: f64,
    pub(super) btpb: SMatrix<f64, NU, NU>,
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
    let passes = DualPasses::new(model, disc, x, u, 3);
    // Every part stored, zeros included: absent parts make num-dual branch on each operation
    // (see `derivatives`).
    let xs: [Dual<Dual2SVec64<NX>>; NX] =
        std::array::from_fn(|i| Dual::new(dual2(x[i], Some(i)), dual2(dx[i], None)));
    let us: [Dual<Dual2SVec64<NX>>; NU] =
        std::array::from_fn(|a| Dual::new(dual2(u[a], None), dual2(du[a], None)));
    for (i, fi) in passes.step(&xs, &us).iter().enumerate() {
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
    for (i, fi) in passes.step(&xs, &us).iter().enumerate() {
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
    for (i, fi) in passes.step(&xs, &us).iter().enumerate() {
        sd.fuu[i] = fi.re.v2.unwrap_generic(Const::<NU>, Const::<NU>);
        curv.huu += fi.eps.v2.unwrap_generic(Const::<NU>, Const::<NU>) * c[i];
    }
    if let Some(taylor) = &passes.taylor {
        add_taylor_curvature(taylor, &c, dx, &du, &mut sd, &mut curv);
    }
    (sd, curv)
}

/// The step term's part of [`second_with_curvature`]'s results from its Taylor polynomials:
/// its derivatives up to the second, and its third contracted with the direction `(dx, du)`
/// and weighted by `c`.
fn add_taylor_curvature<const NX: usize, const NU: usize>(
    taylor: &[TaylorPolynomial],
    c: &SVector<f64, NX>,
    dx: &SVector<f64, NX>,
    du: &SVector<f64, NU>,
    sd: &mut SecondDerivatives<NX, NU>,
    curv: &mut Curvature<NX, NU>,
) {
    add_taylor_second(taylor, sd);
    let v: Vec<f64> = dx.iter().chain(du.iter()).copied().collect();
    for (t, ci) in taylor.iter().zip(c.iter()) {
        curv.hxx += SMatrix::from_fn(|j, k| t.third_along(j, k, &v) * ci);
        curv.hxu += SMatrix::from_fn(|j, k| t.third_along(j, NX + k, &v) * ci);
        curv.huu += SMatrix::from_fn(|j, k| t.third_along(NX + j, NX + k, &v) * ci);
    }
}

/// The second derivatives of `F` at `(x, u)` and, where the top eigenvalue of `spectrum` is
/// simple, the [`Curvature`] the exact Hessian of `d_max` needs, in one set of passes (about
/// the cost of the curvature alone). At a repeated top eigenvalue the exact Hessian falls back
/// to Gauss-Newton, so only the second derivatives are computed. For a smoothed spectrum the
/// curvature is the shares' sum `sum_j p_j` of each direction's, one pass per direction whose
/// share exceeds `1e-20` (the one [`smoothed_hessian`](super::smoothed_hessian) takes).
/// `first` holds `F`, `A`, `B` at the same point, from [`jacobians`](crate::derivatives::jacobians), and `spectrum` comes
/// from [`spectrum`](super::spectrum) there with `gain`.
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
/// `rd` must come from [`derivatives`](super::derivatives) at the same point, with `sd` its second derivatives.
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
