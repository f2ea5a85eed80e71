//! Dual numbers seeded for forward-mode differentiation: the one place where the crate builds
//! them.
//!
//! In: a value (or a stage point `(x, u)`) and the directions it is differentiated along. Out:
//! `num-dual` numbers whose derivative parts are all stored, zeros included, for the dynamics'
//! derivatives ([`super::jacobians`], [`super::second_derivatives`],
//! [`super::third_derivatives`]), the robust term's curvature passes, the transcription's stage
//! costs and path constraints, and the policy classes' gains.
//!
//! `num-dual` also allows an absent derivative part (`from_re`), meant to skip work on
//! constants. Measured here, passes whose constants had absent parts ran 1.4-2.4x slower on the
//! registry's robots and 5x in a stand-alone pendulum (second derivatives: 810 ns against
//! 165 ns; `docs/derivatives.md`): every operation then branches on which parts are there. A
//! stored zero adds `+0.0` where an absent part adds nothing, so the values are the same; only
//! the sign of an exactly zero derivative can differ (`-0.0 + 0.0 = 0.0`).
//!
//! The exception is the second derivatives of the transcription's stage scalars (user costs
//! and path constraints): each of their passes seeds either `x` or `u`, so half the inputs or
//! more are constants, and there the absent parts are the faster choice ([`sparse_dual2`],
//! [`sparse_over_x_then_u`]): measured with `eval_phases -- 40 1000 terms` (a stage cost and a
//! path constraint on the pendulum, 2026-12-24), the Hessian callback took 0.27 ms with them
//! against 0.39-0.40 ms with stored zeros. Their gradients showed no difference, and keep the
//! stored zeros.

use nalgebra::{SMatrix, SVector};
use num_dual::{
    Derivative, Dual2SVec, Dual2SVec64, Dual64, DualSVec64, HyperDual64, HyperDualSVec64,
    HyperDualVec, HyperHyperDual64,
};
use std::array;

/// A first-order dual with `N` directions, seeded along direction `dir` (none: a constant).
pub fn dual<const N: usize>(re: f64, dir: Option<usize>) -> DualSVec64<N> {
    let mut eps = SVector::<f64, N>::zeros();
    if let Some(i) = dir {
        eps[i] = 1.0;
    }
    DualSVec64::new(re, Derivative::some(eps))
}

/// A second-order dual with `N` directions, seeded along `dir` (none: a constant).
pub fn dual2<const N: usize>(re: f64, dir: Option<usize>) -> Dual2SVec64<N> {
    let mut v1 = SMatrix::<f64, 1, N>::zeros();
    if let Some(i) = dir {
        v1[i] = 1.0;
    }
    Dual2SVec64::new(re, Derivative::some(v1), Derivative::some(SMatrix::zeros()))
}

/// [`dual2`] with the derivative parts of a constant absent (`dir` none).
pub fn sparse_dual2<const N: usize>(re: f64, dir: Option<usize>) -> Dual2SVec64<N> {
    match dir {
        Some(i) => Dual2SVec64::from_re(re).derivative(i),
        None => Dual2SVec64::from_re(re),
    }
}

/// A hyper-dual with `M` first and `N` second directions, seeded along `d1` and `d2`.
pub fn hyper<const M: usize, const N: usize>(
    re: f64,
    d1: Option<usize>,
    d2: Option<usize>,
) -> HyperDualSVec64<M, N> {
    let mut e1 = SVector::<f64, M>::zeros();
    let mut e2 = SMatrix::<f64, 1, N>::zeros();
    if let Some(i) = d1 {
        e1[i] = 1.0;
    }
    if let Some(i) = d2 {
        e2[i] = 1.0;
    }
    HyperDualSVec64::new(
        re,
        Derivative::some(e1),
        Derivative::some(e2),
        Derivative::some(SMatrix::zeros()),
    )
}

/// Second-order duals (over `N` outer directions) of first-order duals (over `K` inner
/// directions): the third derivatives of a pass are the inner derivatives of its Hessian part.
pub type Nested<const N: usize, const K: usize> = Dual2SVec<DualSVec64<K>, N>;

/// A nested dual seeded along outer direction `outer` and inner direction `inner`.
pub fn nested<const N: usize, const K: usize>(
    re: f64,
    outer: Option<usize>,
    inner: Option<usize>,
) -> Nested<N, K> {
    let zero = dual::<K>(0.0, None);
    let mut v1 = SMatrix::<DualSVec64<K>, 1, N>::from_element(zero);
    if let Some(i) = outer {
        v1[i] = dual(1.0, None);
    }
    Nested::new(
        dual(re, inner),
        Derivative::some(v1),
        Derivative::some(SMatrix::from_element(zero)),
    )
}

/// The stage point `(x, u)` with `x_i` seeded along direction `i` and `u` constant, each entry
/// built by `seed(value, direction)` (one of the constructors above).
pub fn over_x<T, const NX: usize, const NU: usize>(
    x: &[f64; NX],
    u: &[f64; NU],
    seed: impl Fn(f64, Option<usize>) -> T,
) -> ([T; NX], [T; NU]) {
    (
        array::from_fn(|i| seed(x[i], Some(i))),
        array::from_fn(|a| seed(u[a], None)),
    )
}

/// The stage point `(x, u)` with `x` constant and `u_a` seeded along direction `a`.
pub fn over_u<T, const NX: usize, const NU: usize>(
    x: &[f64; NX],
    u: &[f64; NU],
    seed: impl Fn(f64, Option<usize>) -> T,
) -> ([T; NX], [T; NU]) {
    (
        array::from_fn(|i| seed(x[i], None)),
        array::from_fn(|a| seed(u[a], Some(a))),
    )
}

/// The stage point `(x, u)` as hyper-duals: `x_i` along first direction `i`, `u_a` along
/// second direction `a` (the mixed `x`-`u` second derivatives in one pass).
pub fn over_x_then_u<const NX: usize, const NU: usize>(
    x: &[f64; NX],
    u: &[f64; NU],
) -> ([HyperDualSVec64<NX, NU>; NX], [HyperDualSVec64<NX, NU>; NU]) {
    (
        array::from_fn(|i| hyper(x[i], Some(i), None)),
        array::from_fn(|a| hyper(u[a], None, Some(a))),
    )
}

/// [`over_x_then_u`] with the absent parts of [`sparse_dual2`]: each entry carries only the
/// part it is seeded along.
pub fn sparse_over_x_then_u<const NX: usize, const NU: usize>(
    x: &[f64; NX],
    u: &[f64; NU],
) -> ([HyperDualSVec64<NX, NU>; NX], [HyperDualSVec64<NX, NU>; NU]) {
    (
        array::from_fn(|i| HyperDualSVec64::from_re(x[i]).derivative1(i)),
        array::from_fn(|a| HyperDualSVec64::from_re(u[a]).derivative2(a)),
    )
}

/// A hyper-dual over `C` first and `C` second directions whose parts are first-order duals:
/// the dual parts carry a third, inner direction, so that one pass gives a `C x C` block of
/// second derivatives of a first derivative (the policy gain's curvature, [`crate::policy`]).
pub type ChunkHyper<const C: usize> = HyperDualVec<Dual64, nalgebra::Const<C>, nalgebra::Const<C>>;

/// A [`ChunkHyper`] with real part `re`, inner derivative `inner`, seeded along first
/// direction `d1` and second direction `d2`; the parts of the directions it is not seeded
/// along are absent (most inputs of a pass are constants of it).
pub fn chunk_hyper<const C: usize>(
    re: f64,
    inner: f64,
    d1: Option<usize>,
    d2: Option<usize>,
) -> ChunkHyper<C> {
    let mut v = ChunkHyper::<C>::from_re(Dual64::new(re, inner));
    if let Some(i) = d1 {
        v = v.derivative1(i);
    }
    if let Some(i) = d2 {
        v = v.derivative2(i);
    }
    v
}

/// A scalar first-order dual with derivative part `eps`.
pub fn dual64(re: f64, eps: f64) -> Dual64 {
    Dual64::new(re, eps)
}

/// A scalar hyper-dual with first parts `eps1`, `eps2` and a zero mixed part.
pub fn hyper_dual64(re: f64, eps1: f64, eps2: f64) -> HyperDual64 {
    HyperDual64::new(re, eps1, eps2, 0.0)
}

/// A scalar hyper-hyper-dual with first parts `eps` and zero mixed parts.
pub fn hyper_hyper_dual64(re: f64, eps: [f64; 3]) -> HyperHyperDual64 {
    HyperHyperDual64::new(re, eps[0], eps[1], eps[2], 0.0, 0.0, 0.0, 0.0)
}

/// `1.0` when `seeded`, else `0.0`: the unit derivative part of a scalar seed.
pub fn unit(seeded: bool) -> f64 {
    if seeded { 1.0 } else { 0.0 }
}
