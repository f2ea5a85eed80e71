//! User stage costs and path constraints, and their derivatives at one stage.
//!
//! In: a [`StageCost`] `l_k(x_k, u_k)` or [`PathConstraints`] `g_i(x_k, u_k) >= 0`, written
//! generic over the scalar, and a stage point. Out: the value, the gradient and the Hessian
//! blocks `(xx, xu, uu)` of one such scalar, from forward passes of dual numbers seeded by
//! [`seeding`] (stored zeros, the measured fastest; the same bits as `num-dual`'s absent parts).

use crate::derivatives::seeding;
use crate::model::Scalar;
use nalgebra::{Const, SMatrix, SVector, U1};
use num_dual::{Dual2SVec64, DualSVec64};

/// A user-written stage cost `l_k(x_k, u_k)`, added for `k = 0..N-1`, generic over the scalar
/// so that num-dual differentiates it.
pub trait StageCost<const NX: usize, const NU: usize>: Send + Sync {
    /// The cost at stage `k`.
    fn cost<D: Scalar>(&self, stage: usize, x: &[D; NX], u: &[D; NU]) -> D;

    /// Whether the cost is there at all (false skips its evaluation).
    fn is_active(&self) -> bool {
        true
    }
}

/// Path constraints `g_i(x_k, u_k) >= 0` for `k = 0..N-1`, generic over the scalar.
pub trait PathConstraints<const NX: usize, const NU: usize>: Send + Sync {
    /// Number of constraints per stage.
    fn count(&self) -> usize;

    /// Constraint `index` at stage `k`.
    fn value<D: Scalar>(&self, index: usize, stage: usize, x: &[D; NX], u: &[D; NU]) -> D;
}

/// No user stage cost.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoCost;

impl<const NX: usize, const NU: usize> StageCost<NX, NU> for NoCost {
    fn cost<D: Scalar>(&self, _stage: usize, _x: &[D; NX], _u: &[D; NU]) -> D {
        D::zero()
    }

    fn is_active(&self) -> bool {
        false
    }
}

/// No path constraints.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NoConstraints;

impl<const NX: usize, const NU: usize> PathConstraints<NX, NU> for NoConstraints {
    fn count(&self) -> usize {
        0
    }

    fn value<D: Scalar>(&self, _index: usize, _stage: usize, _x: &[D; NX], _u: &[D; NU]) -> D {
        D::zero()
    }
}

/// A scalar function of one stage, for the num-dual helpers below.
pub(super) trait StageScalar<const NX: usize, const NU: usize> {
    fn eval<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> D;
}

pub(super) struct CostAt<'a, C>(pub(super) &'a C, pub(super) usize);

impl<C: StageCost<NX, NU>, const NX: usize, const NU: usize> StageScalar<NX, NU> for CostAt<'_, C> {
    fn eval<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> D {
        self.0.cost(self.1, x, u)
    }
}

pub(super) struct PathAt<'a, G>(pub(super) &'a G, pub(super) usize, pub(super) usize);

impl<G: PathConstraints<NX, NU>, const NX: usize, const NU: usize> StageScalar<NX, NU>
    for PathAt<'_, G>
{
    fn eval<D: Scalar>(&self, x: &[D; NX], u: &[D; NU]) -> D {
        self.0.value(self.1, self.2, x, u)
    }
}

/// Value and gradient of a stage scalar: one pass over `x`, one over `u`.
pub(super) fn scalar_gradient<S: StageScalar<NX, NU>, const NX: usize, const NU: usize>(
    f: &S,
    x: &[f64; NX],
    u: &[f64; NU],
) -> (f64, SVector<f64, NX>, SVector<f64, NU>) {
    let (xs, uc): ([DualSVec64<NX>; NX], _) = seeding::over_x(x, u, seeding::dual);
    let rx = f.eval(&xs, &uc);
    let (xc, us): ([DualSVec64<NU>; NX], _) = seeding::over_u(x, u, seeding::dual);
    let ru = f.eval(&xc, &us);
    (
        rx.re,
        rx.eps.unwrap_generic(Const::<NX>, U1),
        ru.eps.unwrap_generic(Const::<NU>, U1),
    )
}

/// Hessian blocks `(xx, xu, uu)` of a stage scalar: second-order passes over `x` and over
/// `u`, and one hyper-dual pass for the mixed block, with the constants' parts absent (the
/// faster seeding here, `seeding`'s module notes).
pub(super) fn scalar_hessian<S: StageScalar<NX, NU>, const NX: usize, const NU: usize>(
    f: &S,
    x: &[f64; NX],
    u: &[f64; NU],
) -> (
    SMatrix<f64, NX, NX>,
    SMatrix<f64, NX, NU>,
    SMatrix<f64, NU, NU>,
) {
    let (xs, uc): ([Dual2SVec64<NX>; NX], _) = seeding::over_x(x, u, seeding::sparse_dual2);
    let hxx = f.eval(&xs, &uc).v2.unwrap_generic(Const::<NX>, Const::<NX>);
    let (xc, us): ([Dual2SVec64<NU>; NX], _) = seeding::over_u(x, u, seeding::sparse_dual2);
    let huu = f.eval(&xc, &us).v2.unwrap_generic(Const::<NU>, Const::<NU>);
    let (xh, uh) = seeding::sparse_over_x_then_u(x, u);
    let hxu = f
        .eval(&xh, &uh)
        .eps1eps2
        .unwrap_generic(Const::<NX>, Const::<NU>);
    (hxx, hxu, huu)
}

#[cfg(test)]
mod tests {
    use super::*;
    use num_dual::HyperDualSVec64;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A stage scalar with the operations whose dual parts could round differently: products
    /// and quotients of variables, transcendental functions, powers, a branch.
    struct Twisty;

    impl StageScalar<3, 2> for Twisty {
        fn eval<D: Scalar>(&self, x: &[D; 3], u: &[D; 2]) -> D {
            let [a, b, c] = *x;
            let [p, w] = *u;
            let kink = if b > 0.0 { b * 0.3 } else { b * 0.1 };
            (b + p) / (a.sin() * 0.5 + 2.0) + (a * w).tanh() - c.powi(5) * 0.2
                + (b * b + 1.0).powf(0.7)
                + (a * p * w).cos() * c.atan()
                + a.exp() * w * w
                + (c * c + 1.0).sqrt() * p
                - kink
        }
    }

    /// [`scalar_gradient`] and [`scalar_hessian`] seeded by hand with `num-dual`'s absent parts
    /// (`from_re`): the gradient's stored zeros and the Hessian's sparse seeds of the seeding
    /// module must give these bits.
    fn absent_parts<S: StageScalar<NX, NU>, const NX: usize, const NU: usize>(
        f: &S,
        x: &[f64; NX],
        u: &[f64; NU],
    ) -> Vec<f64> {
        let xs: [DualSVec64<NX>; NX] =
            std::array::from_fn(|i| DualSVec64::from_re(x[i]).derivative(i));
        let uc: [DualSVec64<NX>; NU] = std::array::from_fn(|i| DualSVec64::from_re(u[i]));
        let rx = f.eval(&xs, &uc);
        let xc: [DualSVec64<NU>; NX] = std::array::from_fn(|i| DualSVec64::from_re(x[i]));
        let us: [DualSVec64<NU>; NU] =
            std::array::from_fn(|i| DualSVec64::from_re(u[i]).derivative(i));
        let ru = f.eval(&xc, &us);
        let xs: [Dual2SVec64<NX>; NX] =
            std::array::from_fn(|i| Dual2SVec64::from_re(x[i]).derivative(i));
        let uc: [Dual2SVec64<NX>; NU] = std::array::from_fn(|i| Dual2SVec64::from_re(u[i]));
        let hxx = f.eval(&xs, &uc).v2.unwrap_generic(Const::<NX>, Const::<NX>);
        let xc: [Dual2SVec64<NU>; NX] = std::array::from_fn(|i| Dual2SVec64::from_re(x[i]));
        let us: [Dual2SVec64<NU>; NU] =
            std::array::from_fn(|i| Dual2SVec64::from_re(u[i]).derivative(i));
        let huu = f.eval(&xc, &us).v2.unwrap_generic(Const::<NU>, Const::<NU>);
        let xh: [HyperDualSVec64<NX, NU>; NX] =
            std::array::from_fn(|i| HyperDualSVec64::from_re(x[i]).derivative1(i));
        let uh: [HyperDualSVec64<NX, NU>; NU] =
            std::array::from_fn(|i| HyperDualSVec64::from_re(u[i]).derivative2(i));
        let hxu = f
            .eval(&xh, &uh)
            .eps1eps2
            .unwrap_generic(Const::<NX>, Const::<NU>);
        let gx = rx.eps.unwrap_generic(Const::<NX>, U1);
        let gu = ru.eps.unwrap_generic(Const::<NU>, U1);
        let mut v = vec![rx.re];
        v.extend(gx.iter().chain(gu.iter()));
        v.extend(hxx.iter().chain(hxu.iter()).chain(huu.iter()));
        v
    }

    #[test]
    fn stored_zero_seeding_gives_the_bits_of_absent_parts() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let x: [f64; 3] = std::array::from_fn(|_| rng.random_range(-1.5..1.5));
            let u: [f64; 2] = std::array::from_fn(|_| rng.random_range(-1.5..1.5));
            let (v, gx, gu) = scalar_gradient(&Twisty, &x, &u);
            let (hxx, hxu, huu) = scalar_hessian(&Twisty, &x, &u);
            let mut now = vec![v];
            now.extend(gx.iter().chain(gu.iter()));
            now.extend(hxx.iter().chain(hxu.iter()).chain(huu.iter()));
            let before = absent_parts(&Twisty, &x, &u);
            let bits = |v: &[f64]| v.iter().map(|e| e.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&now), bits(&before), "at x = {x:?}, u = {u:?}");
        }
    }
    #[test]
    fn scalar_helpers_match_a_polynomial() {
        struct Poly;
        impl StageScalar<2, 1> for Poly {
            fn eval<D: Scalar>(&self, x: &[D; 2], u: &[D; 1]) -> D {
                x[0] * x[0] * u[0] + x[1].sin()
            }
        }
        let (v, gx, gu) = scalar_gradient(&Poly, &[2.0, 0.5], &[3.0]);
        assert!((v - (12.0 + 0.5f64.sin())).abs() < 1e-14);
        assert!((gx[0] - 12.0).abs() < 1e-14 && (gx[1] - 0.5f64.cos()).abs() < 1e-14);
        assert!((gu[0] - 4.0).abs() < 1e-14);
        let (hxx, hxu, huu) = scalar_hessian(&Poly, &[2.0, 0.5], &[3.0]);
        assert!((hxx[(0, 0)] - 6.0).abs() < 1e-14 && (hxx[(1, 1)] + 0.5f64.sin()).abs() < 1e-14);
        assert!((hxu[(0, 0)] - 4.0).abs() < 1e-14 && hxu[(1, 0)].abs() < 1e-14);
        assert!(huu[(0, 0)].abs() < 1e-14);
    }
}
