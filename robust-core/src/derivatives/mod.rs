//! Discretisation of a model's continuous dynamics and its exact derivatives.
//!
//! In: a [`Model`] and a [`Discretization`] (explicit Euler, the paper's, or RK4, with a step
//! `dt`). Out: the discrete map `F(x, u)`, its Jacobians `A = dF/dx`, `B = dF/du`, and its second
//! derivatives (for the Lagrangian Hessian and for the derivatives of `A` and `B` that the robust
//! term's Danskin gradient needs), and on request its third derivatives (for the robust term's
//! exact Hessian). Everything comes from one generic [`Discretization::step`] evaluated with
//! statically sized `num-dual` numbers, seeded by [`seeding`]: no finite differences, no
//! allocation. The measurements behind the choice of dual types are in `docs/derivatives.md`.

pub mod seeding;
pub mod taylor;

pub use taylor::TaylorPolynomial;

use crate::model::{Model, Scalar};
use nalgebra::{SMatrix, SVector};
use num_dual::{Dual2SVec64, DualSVec64};
use seeding::{Nested, dual, dual2, nested, over_u, over_x, over_x_then_u};
use std::array;
use std::sync::Arc;
use thiserror::Error;

/// The integration rule that turns `xdot = f(x, u)` into `x_{k+1} = F(x_k, u_k)`. Read from
/// its name (`integrator = "rk4"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Integrator {
    /// Explicit Euler, `F = x + dt f(x, u)` (the paper's).
    #[default]
    Euler,
    /// Classical fourth-order Runge-Kutta with the control held over the step.
    Rk4,
}

by_name!(Integrator, "an integration rule", "integrator = \"rk4\"", [
    "euler" => Integrator::Euler,
    "rk4" => Integrator::Rk4,
]);

/// An integration rule with its step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Discretization {
    /// The rule.
    pub integrator: Integrator,
    /// The step `dt` in seconds (positive).
    pub dt: f64,
}

/// `F(x, u)` with its first derivatives, at one point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jacobians<const NX: usize, const NU: usize> {
    /// `F(x, u)`.
    pub f: SVector<f64, NX>,
    /// `A = dF/dx`.
    pub a: SMatrix<f64, NX, NX>,
    /// `B = dF/du`.
    pub b: SMatrix<f64, NX, NU>,
}

/// `F(x, u)` with its first and second derivatives, at one point.
///
/// For output `i`: `fxx[i][(j, k)] = d2 F_i / dx_j dx_k`, `fxu[i][(j, k)] = d2 F_i / dx_j du_k`,
/// `fuu[i][(j, k)] = d2 F_i / du_j du_k`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SecondDerivatives<const NX: usize, const NU: usize> {
    /// Value and first derivatives.
    pub first: Jacobians<NX, NU>,
    /// Second derivatives with respect to `x` twice, one matrix per output.
    pub fxx: [SMatrix<f64, NX, NX>; NX],
    /// Mixed second derivatives with respect to `x` and `u`, one matrix per output.
    pub fxu: [SMatrix<f64, NX, NU>; NX],
    /// Second derivatives with respect to `u` twice, one matrix per output.
    pub fuu: [SMatrix<f64, NU, NU>; NX],
}

/// A step `dt` that cannot define a discretisation.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum DiscretizationError {
    /// `dt` is zero or negative.
    #[error("the time step must be positive, got dt = {0}")]
    NonPositiveStep(f64),
    /// `dt` is NaN or infinite.
    #[error("the time step must be finite, got dt = {0}")]
    NonFiniteStep(f64),
}

impl Discretization {
    /// An integration rule with step `dt`, which must be positive and finite.
    pub fn new(integrator: Integrator, dt: f64) -> Result<Self, DiscretizationError> {
        if !dt.is_finite() {
            Err(DiscretizationError::NonFiniteStep(dt))
        } else if dt <= 0.0 {
            Err(DiscretizationError::NonPositiveStep(dt))
        } else {
            Ok(Self { integrator, dt })
        }
    }

    /// One step of the discrete map, `x_{k+1} = F(x_k, u_k)`, over any scalar: the
    /// integration rule plus the model's step term, if it has one ([`Model::step_term`]).
    ///
    /// With `D = f64` this is the plain evaluation; with a dual type it carries derivatives.
    /// The control is held constant over the step.
    pub fn step<M: Model<NX, NU>, D: Scalar, const NX: usize, const NU: usize>(
        &self,
        model: &M,
        x: &[D; NX],
        u: &[D; NU],
    ) -> [D; NX] {
        let f = self.rule(model, x, u);
        match model.step_term(x, u) {
            Some(term) => array::from_fn(|i| f[i] + term[i]),
            None => f,
        }
    }

    /// The integration rule alone over the model's continuous dynamics, without its step term.
    pub fn rule<M: Model<NX, NU>, D: Scalar, const NX: usize, const NU: usize>(
        &self,
        model: &M,
        x: &[D; NX],
        u: &[D; NU],
    ) -> [D; NX] {
        let h = self.dt;
        match self.integrator {
            Integrator::Euler => {
                let k = model.dynamics(x, u);
                array::from_fn(|i| x[i] + k[i] * h)
            }
            Integrator::Rk4 => {
                let half = 0.5 * h;
                let k1 = model.dynamics(x, u);
                let x2: [D; NX] = array::from_fn(|i| x[i] + k1[i] * half);
                let k2 = model.dynamics(&x2, u);
                let x3: [D; NX] = array::from_fn(|i| x[i] + k2[i] * half);
                let k3 = model.dynamics(&x3, u);
                let x4: [D; NX] = array::from_fn(|i| x[i] + k3[i] * h);
                let k4 = model.dynamics(&x4, u);
                let sixth = h / 6.0;
                array::from_fn(|i| x[i] + (k1[i] + (k2[i] + k3[i]) * 2.0 + k4[i]) * sixth)
            }
        }
    }
}

/// The step the dual-number passes at one point differentiate: the whole step, or the rule
/// alone when the model hands over its step term's Taylor polynomials there
/// ([`Model::step_term_taylor`]), whose coefficients are then added to the passes' derivatives.
pub(crate) struct DualPasses<'a, M> {
    model: &'a M,
    disc: &'a Discretization,
    /// The step term's polynomials, one per state, when the passes leave the term out.
    pub(crate) taylor: Option<Arc<[TaylorPolynomial]>>,
}

impl<'a, M> DualPasses<'a, M> {
    /// The passes at `(x, u)` for derivatives up to `order`.
    pub(crate) fn new<const NX: usize, const NU: usize>(
        model: &'a M,
        disc: &'a Discretization,
        x: &[f64; NX],
        u: &[f64; NU],
        order: usize,
    ) -> Self
    where
        M: Model<NX, NU>,
    {
        let taylor = model.step_term_taylor(x, u, order);
        Self {
            model,
            disc,
            taylor,
        }
    }

    /// The step over dual numbers (without the step term when its polynomials are at hand).
    pub(crate) fn step<D: Scalar, const NX: usize, const NU: usize>(
        &self,
        x: &[D; NX],
        u: &[D; NU],
    ) -> [D; NX]
    where
        M: Model<NX, NU>,
    {
        match self.taylor {
            Some(_) => self.disc.rule(self.model, x, u),
            None => self.disc.step(self.model, x, u),
        }
    }
}

/// The step term's first derivatives added to `out`'s `A` and `B`. The polynomials' variables
/// are `z = (x, u)`: `x_j` is variable `j`, `u_j` variable `NX + j`.
fn add_taylor_first<const NX: usize, const NU: usize>(
    taylor: &[TaylorPolynomial],
    out: &mut Jacobians<NX, NU>,
) {
    for (i, t) in taylor.iter().enumerate() {
        for j in 0..NX {
            out.a[(i, j)] += t.first(j);
        }
        for j in 0..NU {
            out.b[(i, j)] += t.first(NX + j);
        }
    }
}

/// The step term's first and second derivatives added to `out`'s.
pub(crate) fn add_taylor_second<const NX: usize, const NU: usize>(
    taylor: &[TaylorPolynomial],
    out: &mut SecondDerivatives<NX, NU>,
) {
    add_taylor_first(taylor, &mut out.first);
    for (i, t) in taylor.iter().enumerate() {
        out.fxx[i] += SMatrix::from_fn(|j, k| t.second(j, k));
        out.fxu[i] += SMatrix::from_fn(|j, k| t.second(j, NX + k));
        out.fuu[i] += SMatrix::from_fn(|j, k| t.second(NX + j, NX + k));
    }
}

/// The step term's third derivatives added to `out`'s (in [`ThirdDerivatives`]' layout).
fn add_taylor_third<const NX: usize, const NU: usize>(
    taylor: &[TaylorPolynomial],
    out: &mut ThirdDerivatives<NX, NU>,
) {
    for (i, t) in taylor.iter().enumerate() {
        for l in 0..NX {
            out.fxxx[i][l] += SMatrix::from_fn(|j, k| t.third(j, k, l));
        }
        for l in 0..NU {
            out.fxxu[i][l] += SMatrix::from_fn(|j, k| t.third(j, k, NX + l));
            out.fxuu[i][l] += SMatrix::from_fn(|j, k| t.third(j, NX + k, NX + l));
            out.fuuu[i][l] += SMatrix::from_fn(|j, k| t.third(NX + j, NX + k, NX + l));
        }
    }
}

/// `F`, `A` and `B` at `(x, u)`: two forward passes, one with `NX` directions over `x` and one
/// with `NU` directions over `u` (measured faster than one hyper-dual pass: docs/derivatives.md).
///
/// `f` is the plain `f64` step, bit for bit: `num-dual` rounds a few operations (a quotient of
/// two variables, `tanh`, `tan`, `powf`, `powi` from 4 on) differently in its real part, and the
/// value the solver sees must be the one the simulation computes.
pub fn jacobians<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
) -> Jacobians<NX, NU> {
    let mut out: Jacobians<NX, NU> = Jacobians {
        f: SVector::from(disc.step(model, x, u)),
        a: SMatrix::zeros(),
        b: SMatrix::zeros(),
    };
    let passes = DualPasses::new(model, disc, x, u, 1);
    let (xs, us): ([DualSVec64<NX>; NX], _) = over_x(x, u, dual);
    let fx = passes.step(&xs, &us);
    for (i, fi) in fx.iter().enumerate() {
        if let Some(g) = &fi.eps.0 {
            out.a.set_row(i, &g.transpose());
        }
    }
    let (xs, us): ([DualSVec64<NU>; NX], _) = over_u(x, u, dual);
    let fu = passes.step(&xs, &us);
    for (i, fi) in fu.iter().enumerate() {
        if let Some(g) = &fi.eps.0 {
            out.b.set_row(i, &g.transpose());
        }
    }
    if let Some(taylor) = &passes.taylor {
        add_taylor_first(taylor, &mut out);
    }
    out
}

/// `F`, `A`, `B` and all second derivatives of `F` at `(x, u)`.
///
/// Three forward passes: second-order duals over `x` (giving `A`, `fxx`), hyper-duals
/// with `x` in the first and `u` in the second direction set (`B`, `fxu`), and second-order
/// duals over `u` (`fuu`). As in [`jacobians`], `first.f` is the plain `f64` step; `first.a`
/// and `first.b` may differ from [`jacobians`]' in the last bit (other rounding order).
pub fn second_derivatives<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
) -> SecondDerivatives<NX, NU> {
    second_derivatives_by(&DualPasses::new(model, disc, x, u, 2), x, u)
}

/// [`second_derivatives`] by `passes` (at the same point, for derivatives up to the second or
/// higher).
fn second_derivatives_by<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    passes: &DualPasses<'_, M>,
    x: &[f64; NX],
    u: &[f64; NU],
) -> SecondDerivatives<NX, NU> {
    let mut out: SecondDerivatives<NX, NU> = SecondDerivatives {
        first: Jacobians {
            f: SVector::from(passes.disc.step(passes.model, x, u)),
            a: SMatrix::zeros(),
            b: SMatrix::zeros(),
        },
        fxx: [SMatrix::zeros(); NX],
        fxu: [SMatrix::zeros(); NX],
        fuu: [SMatrix::zeros(); NX],
    };

    let (xs, us): ([Dual2SVec64<NX>; NX], _) = over_x(x, u, dual2);
    let yx = passes.step(&xs, &us);
    for (i, yi) in yx.iter().enumerate() {
        if let Some(g) = &yi.v1.0 {
            out.first.a.set_row(i, g);
        }
        if let Some(h) = &yi.v2.0 {
            out.fxx[i] = *h;
        }
    }

    let (xs, us) = over_x_then_u(x, u);
    let yxu = passes.step(&xs, &us);
    for (i, yi) in yxu.iter().enumerate() {
        if let Some(g) = &yi.eps2.0 {
            out.first.b.set_row(i, g);
        }
        if let Some(h) = &yi.eps1eps2.0 {
            out.fxu[i] = *h;
        }
    }

    let (xs, us): ([Dual2SVec64<NU>; NX], _) = over_u(x, u, dual2);
    let yu = passes.step(&xs, &us);
    for (i, yi) in yu.iter().enumerate() {
        if let Some(h) = &yi.v2.0 {
            out.fuu[i] = *h;
        }
    }
    if let Some(taylor) = &passes.taylor {
        add_taylor_second(taylor, &mut out);
    }
    out
}

impl<const NX: usize, const NU: usize> SecondDerivatives<NX, NU> {
    /// `dA/dx_j`: entry `(i, k)` is `d2 F_i / dx_k dx_j`.
    ///
    /// # Panics
    /// If `j >= NX`.
    pub fn da_dx(&self, j: usize) -> SMatrix<f64, NX, NX> {
        SMatrix::from_fn(|i, k| self.fxx[i][(k, j)])
    }

    /// `dA/du_j`: entry `(i, k)` is `d2 F_i / dx_k du_j`.
    ///
    /// # Panics
    /// If `j >= NU`.
    pub fn da_du(&self, j: usize) -> SMatrix<f64, NX, NX> {
        SMatrix::from_fn(|i, k| self.fxu[i][(k, j)])
    }

    /// `dB/dx_j`: entry `(i, k)` is `d2 F_i / du_k dx_j`.
    ///
    /// # Panics
    /// If `j >= NX`.
    pub fn db_dx(&self, j: usize) -> SMatrix<f64, NX, NU> {
        SMatrix::from_fn(|i, k| self.fxu[i][(j, k)])
    }

    /// `dB/du_j`: entry `(i, k)` is `d2 F_i / du_k du_j`.
    ///
    /// # Panics
    /// If `j >= NU`.
    pub fn db_du(&self, j: usize) -> SMatrix<f64, NX, NU> {
        SMatrix::from_fn(|i, k| self.fuu[i][(k, j)])
    }

    /// The Hessian of `sum_i lambda_i F_i(x, u)` in blocks: `(d2/dx2, d2/dx du, d2/du2)`.
    pub fn lagrangian_hessian(
        &self,
        lambda: &SVector<f64, NX>,
    ) -> (
        SMatrix<f64, NX, NX>,
        SMatrix<f64, NX, NU>,
        SMatrix<f64, NU, NU>,
    ) {
        let mut hxx = SMatrix::zeros();
        let mut hxu = SMatrix::zeros();
        let mut huu = SMatrix::zeros();
        for i in 0..NX {
            hxx += self.fxx[i] * lambda[i];
            hxu += self.fxu[i] * lambda[i];
            huu += self.fuu[i] * lambda[i];
        }
        (hxx, hxu, huu)
    }
}

/// `F` with its derivatives up to third order, at one point (for the exact Hessian of the robust
/// term, whose residual is linear in `A` and `B`: its second derivatives are third derivatives
/// of `F`).
///
/// For output `i`, with `(j, k)` the entry of a matrix and `l` the index of the outer array:
///
/// * `fxxx[i][l][(j, k)] = d3 F_i / dx_j dx_k dx_l`,
/// * `fxxu[i][l][(j, k)] = d3 F_i / dx_j dx_k du_l`,
/// * `fxuu[i][l][(j, k)] = d3 F_i / dx_j du_k du_l`,
/// * `fuuu[i][l][(j, k)] = d3 F_i / du_j du_k du_l`.
///
/// So `fxxx[i][l]` is `d/dx_l` of `fxx[i]`, `fxxu[i][l]` is `d/du_l` of `fxx[i]`, `fxuu[i][l]`
/// is `d/du_l` of `fxu[i]`, `fuuu[i][l]` is `d/du_l` of `fuu[i]`; the remaining mixed orders
/// follow by symmetry (`d/dx_l` of `fxu[i][(j, k)]` is `fxxu[i][k][(j, l)]`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ThirdDerivatives<const NX: usize, const NU: usize> {
    /// Value, first and second derivatives.
    pub second: SecondDerivatives<NX, NU>,
    /// Third derivatives with respect to `x` three times.
    pub fxxx: [[SMatrix<f64, NX, NX>; NX]; NX],
    /// Third derivatives with respect to `x` twice and `u` once.
    pub fxxu: [[SMatrix<f64, NX, NX>; NU]; NX],
    /// Third derivatives with respect to `x` once and `u` twice.
    pub fxuu: [[SMatrix<f64, NX, NU>; NU]; NX],
    /// Third derivatives with respect to `u` three times.
    pub fuuu: [[SMatrix<f64, NU, NU>; NU]; NX],
}

/// `t[l][(j, k)]` = inner derivative `l` of the Hessian entry `(j, k)` of `y`.
fn unpack_third<const N: usize, const K: usize>(y: &Nested<N, K>) -> [SMatrix<f64, N, N>; K] {
    let mut t = [SMatrix::zeros(); K];
    if let Some(h) = &y.v2.0 {
        for j in 0..N {
            for k in 0..N {
                if let Some(g) = &h[(j, k)].eps.0 {
                    for l in 0..K {
                        t[l][(j, k)] = g[l];
                    }
                }
            }
        }
    }
    t
}

/// Everything of [`second_derivatives`] and the third derivatives of `F` at `(x, u)`.
///
/// Four passes of second-order duals over `x` or `u` nested over first-order duals over `x` or
/// `u` (static sizes, no allocation). Much dearer than [`second_derivatives`]: meant for the
/// exact Hessian of the robust term, not for every iteration of a Gauss-Newton solve.
pub fn third_derivatives<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
) -> ThirdDerivatives<NX, NU> {
    let passes = DualPasses::new(model, disc, x, u, 3);
    let mut out: ThirdDerivatives<NX, NU> = ThirdDerivatives {
        second: second_derivatives_by(&passes, x, u),
        fxxx: [[SMatrix::zeros(); NX]; NX],
        fxxu: [[SMatrix::zeros(); NU]; NX],
        fxuu: [[SMatrix::zeros(); NU]; NX],
        fuuu: [[SMatrix::zeros(); NU]; NX],
    };

    let xs: [Nested<NX, NX>; NX] = array::from_fn(|i| nested(x[i], Some(i), Some(i)));
    let us: [Nested<NX, NX>; NU] = array::from_fn(|i| nested(u[i], None, None));
    for (i, yi) in passes.step(&xs, &us).iter().enumerate() {
        out.fxxx[i] = unpack_third(yi);
    }

    let xs: [Nested<NX, NU>; NX] = array::from_fn(|i| nested(x[i], Some(i), None));
    let us: [Nested<NX, NU>; NU] = array::from_fn(|i| nested(u[i], None, Some(i)));
    for (i, yi) in passes.step(&xs, &us).iter().enumerate() {
        out.fxxu[i] = unpack_third(yi);
    }

    // Outer over u, inner over x: entry (k, l) of the Hessian, inner derivative j, is
    // d3 F_i / du_k du_l dx_j = fxuu[i][l][(j, k)].
    let xs: [Nested<NU, NX>; NX] = array::from_fn(|i| nested(x[i], None, Some(i)));
    let us: [Nested<NU, NX>; NU] = array::from_fn(|i| nested(u[i], Some(i), None));
    for (i, yi) in passes.step(&xs, &us).iter().enumerate() {
        let t = unpack_third(yi);
        for j in 0..NX {
            for k in 0..NU {
                for l in 0..NU {
                    out.fxuu[i][l][(j, k)] = t[j][(k, l)];
                }
            }
        }
    }

    let xs: [Nested<NU, NU>; NX] = array::from_fn(|i| nested(x[i], None, None));
    let us: [Nested<NU, NU>; NU] = array::from_fn(|i| nested(u[i], Some(i), Some(i)));
    for (i, yi) in passes.step(&xs, &us).iter().enumerate() {
        out.fuuu[i] = unpack_third(yi);
    }
    if let Some(taylor) = &passes.taylor {
        add_taylor_third(taylor, &mut out);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::seeding::hyper;
    use super::*;
    use crate::model::{ModelError, ModelInfo, VarInfo, unknown_parameter};
    use num_dual::HyperDualSVec64;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const fn var(name: &'static str) -> VarInfo {
        VarInfo {
            name,
            unit: "",
            lower: f64::NEG_INFINITY,
            upper: f64::INFINITY,
        }
    }

    /// `p'' = -omega^2 p + u`: a linear oscillator with a known solution.
    #[derive(Clone)]
    struct Oscillator {
        omega: f64,
    }

    static OSCILLATOR: ModelInfo = ModelInfo {
        name: "Oscillator",
        doc: "Linear oscillator.",
        states: &[var("p"), var("v")],
        controls: &[var("u")],
        params: &[],
    };

    impl Model<2, 1> for Oscillator {
        fn info() -> &'static ModelInfo {
            &OSCILLATOR
        }
        fn params(&self) -> Vec<f64> {
            vec![]
        }
        fn set_param(&mut self, name: &str, _value: f64) -> Result<(), ModelError> {
            Err(unknown_parameter(Self::info(), name))
        }
        fn dynamics<D: Scalar>(&self, x: &[D; 2], u: &[D; 1]) -> [D; 2] {
            [x[1], u[0] - x[0] * (self.omega * self.omega)]
        }
    }

    /// A nonlinear model touching every kind of operation: products and quotients of
    /// variables, transcendental functions, powers, a branch.
    #[derive(Clone)]
    struct Twisty;

    static TWISTY: ModelInfo = ModelInfo {
        name: "Twisty",
        doc: "Nonlinear test model.",
        states: &[var("a"), var("b"), var("c")],
        controls: &[var("u"), var("w")],
        params: &[],
    };

    impl Model<3, 2> for Twisty {
        fn info() -> &'static ModelInfo {
            &TWISTY
        }
        fn params(&self) -> Vec<f64> {
            vec![]
        }
        fn set_param(&mut self, name: &str, _value: f64) -> Result<(), ModelError> {
            Err(unknown_parameter(Self::info(), name))
        }
        fn dynamics<D: Scalar>(&self, x: &[D; 3], u: &[D; 2]) -> [D; 3] {
            let [a, b, c] = *x;
            let [p, w] = *u;
            let damping = if b > 0.0 { b * 0.3 } else { b * 0.1 };
            [
                b * p.sin() + c * (a * a + 1.0).recip(),
                a.exp() * w - b * c - damping,
                (a * p * w).cos() + c.atan() * 2.0 + p.powi(3) * 0.1 + (b * b + 1.0).sqrt(),
            ]
        }
    }

    /// A model with the operations whose real part `num-dual` rounds differently from `f64`:
    /// a quotient of variables, `tanh`, `powi(5)`, `powf`.
    #[derive(Clone)]
    struct Quotient;

    static QUOTIENT: ModelInfo = ModelInfo {
        name: "Quotient",
        doc: "Nonlinear test model with quotients.",
        states: &[var("a"), var("b")],
        controls: &[var("u")],
        params: &[],
    };

    impl Model<2, 1> for Quotient {
        fn info() -> &'static ModelInfo {
            &QUOTIENT
        }
        fn params(&self) -> Vec<f64> {
            vec![]
        }
        fn set_param(&mut self, name: &str, _value: f64) -> Result<(), ModelError> {
            Err(unknown_parameter(Self::info(), name))
        }
        fn dynamics<D: Scalar>(&self, x: &[D; 2], u: &[D; 1]) -> [D; 2] {
            let [a, b] = *x;
            let denom = a.sin() * 0.5 + 2.0;
            [
                (b + u[0]) / denom,
                (a * u[0]).tanh() - b.powi(5) * 0.2 + (b * b + 1.0).powf(0.7),
            ]
        }
    }

    fn disc(integrator: Integrator, dt: f64) -> Discretization {
        Discretization::new(integrator, dt).expect("valid step")
    }

    /// `|a - b| <= tol * max(1, |a|)`, entry by entry.
    fn assert_close(what: &str, exact: f64, approx: f64, tol: f64) {
        assert!(
            (exact - approx).abs() <= tol * exact.abs().max(1.0),
            "{what}: exact {exact:e} vs finite difference {approx:e}"
        );
    }

    #[test]
    fn new_rejects_bad_steps() {
        assert_eq!(
            Discretization::new(Integrator::Euler, 0.0),
            Err(DiscretizationError::NonPositiveStep(0.0))
        );
        assert_eq!(
            Discretization::new(Integrator::Rk4, -0.1),
            Err(DiscretizationError::NonPositiveStep(-0.1))
        );
        assert!(matches!(
            Discretization::new(Integrator::Rk4, f64::NAN),
            Err(DiscretizationError::NonFiniteStep(_))
        ));
        assert!(matches!(
            Discretization::new(Integrator::Euler, f64::INFINITY),
            Err(DiscretizationError::NonFiniteStep(_))
        ));
        let d = disc(Integrator::Rk4, 0.05);
        assert_eq!((d.integrator, d.dt), (Integrator::Rk4, 0.05));
    }

    #[test]
    fn euler_is_one_explicit_step() {
        let m = Oscillator { omega: 2.0 };
        let x1 = disc(Integrator::Euler, 0.1).step(&m, &[1.0, 0.5], &[0.3]);
        assert_eq!(x1, [1.0 + 0.1 * 0.5, 0.5 + 0.1 * (0.3 - 4.0)]);
    }

    /// Error at `t = 1` of the free oscillator started at `(1, 0)`: `p = cos(omega t)`.
    fn oscillator_error(integrator: Integrator, steps: usize) -> f64 {
        let omega = 2.0;
        let m = Oscillator { omega };
        let d = disc(integrator, 1.0 / steps as f64);
        let mut x = [1.0, 0.0];
        for _ in 0..steps {
            x = d.step(&m, &x, &[0.0]);
        }
        let exact = [omega.cos(), -omega * omega.sin()];
        ((x[0] - exact[0]).powi(2) + (x[1] - exact[1]).powi(2)).sqrt()
    }

    #[test]
    fn integrators_converge_at_their_order() {
        let (e1, e2) = (
            oscillator_error(Integrator::Euler, 200),
            oscillator_error(Integrator::Euler, 400),
        );
        let (r1, r2) = (
            oscillator_error(Integrator::Rk4, 20),
            oscillator_error(Integrator::Rk4, 40),
        );
        // First order: halving dt halves the error; fourth order: divides it by 16.
        assert!((e1 / e2 - 2.0).abs() < 0.1, "Euler ratio {}", e1 / e2);
        assert!((r1 / r2 - 16.0).abs() < 1.0, "RK4 ratio {}", r1 / r2);
        assert!(r2 < 1e-6 && e2 > 1e-3, "Euler {e2:e}, RK4 {r2:e}");
    }

    #[test]
    fn rk4_matches_forced_linear_solution() {
        // p'' = -omega^2 p + u with constant u: p = u/omega^2 + (p0 - u/omega^2) cos(omega t).
        let (omega, u) = (3.0, 0.7);
        let m = Oscillator { omega };
        let d = disc(Integrator::Rk4, 0.001);
        let mut x = [0.2, 0.0];
        for _ in 0..1000 {
            x = d.step(&m, &x, &[u]);
        }
        let ps = u / (omega * omega);
        let p = ps + (0.2 - ps) * omega.cos();
        let v = -(0.2 - ps) * omega * omega.sin();
        assert!((x[0] - p).abs() < 1e-11 && (x[1] - v).abs() < 1e-11);
    }

    fn random_point<const N: usize>(rng: &mut ChaCha8Rng) -> [f64; N] {
        array::from_fn(|_| rng.random_range(-1.5..1.5))
    }

    const H: f64 = 1e-5;

    fn perturbed<const N: usize>(v: &[f64; N], j: usize, s: f64) -> ([f64; N], f64) {
        let h = H * v[j].abs().max(1.0);
        let mut w = *v;
        w[j] += s * h;
        (w, h)
    }

    fn close_matrices<const R: usize, const C: usize>(
        what: &str,
        exact: &SMatrix<f64, R, C>,
        approx: &SMatrix<f64, R, C>,
        tol: f64,
    ) {
        for (e, a) in exact.iter().zip(approx.iter()) {
            assert_close(what, *e, *a, tol);
        }
    }

    /// Checks `A`, `B` and every second derivative against central differences of the `f64`
    /// step and of the Jacobians, at seeded random points.
    fn check_against_finite_differences<M: Model<NX, NU>, const NX: usize, const NU: usize>(
        m: &M,
        integrator: Integrator,
    ) {
        let d = disc(integrator, 0.1);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let x: [f64; NX] = random_point(&mut rng);
            let u: [f64; NU] = random_point(&mut rng);
            let f = d.step(m, &x, &u);
            let jac = jacobians(m, &d, &x, &u);
            let sd = second_derivatives(m, &d, &x, &u);
            assert_eq!(jac.f.as_slice(), f.as_slice());
            assert_eq!(sd.first.f, jac.f);
            close_matrices("A (two passes)", &jac.a, &sd.first.a, 1e-14);
            close_matrices("B (two passes)", &jac.b, &sd.first.b, 1e-14);
            for j in 0..NX {
                let ((xp, h), (xm, _)) = (perturbed(&x, j, 1.0), perturbed(&x, j, -1.0));
                let (fp, fm) = (d.step(m, &xp, &u), d.step(m, &xm, &u));
                let (jp, jm) = (jacobians(m, &d, &xp, &u), jacobians(m, &d, &xm, &u));
                for i in 0..NX {
                    assert_close("A", jac.a[(i, j)], (fp[i] - fm[i]) / (2.0 * h), 1e-6);
                }
                close_matrices("dA/dx", &sd.da_dx(j), &((jp.a - jm.a) / (2.0 * h)), 1e-6);
                close_matrices("dB/dx", &sd.db_dx(j), &((jp.b - jm.b) / (2.0 * h)), 1e-6);
            }
            for j in 0..NU {
                let ((up, h), (um, _)) = (perturbed(&u, j, 1.0), perturbed(&u, j, -1.0));
                let (fp, fm) = (d.step(m, &x, &up), d.step(m, &x, &um));
                let (jp, jm) = (jacobians(m, &d, &x, &up), jacobians(m, &d, &x, &um));
                for i in 0..NX {
                    assert_close("B", jac.b[(i, j)], (fp[i] - fm[i]) / (2.0 * h), 1e-6);
                }
                close_matrices("dA/du", &sd.da_du(j), &((jp.a - jm.a) / (2.0 * h)), 1e-6);
                close_matrices("dB/du", &sd.db_du(j), &((jp.b - jm.b) / (2.0 * h)), 1e-6);
            }
        }
    }

    #[test]
    fn euler_derivatives_match_finite_differences() {
        check_against_finite_differences(&Twisty, Integrator::Euler);
        check_against_finite_differences(&Quotient, Integrator::Euler);
        check_against_finite_differences(&Oscillator { omega: 1.7 }, Integrator::Euler);
    }

    #[test]
    fn rk4_derivatives_match_finite_differences() {
        check_against_finite_differences(&Twisty, Integrator::Rk4);
        check_against_finite_differences(&Quotient, Integrator::Rk4);
        check_against_finite_differences(&Oscillator { omega: 1.7 }, Integrator::Rk4);
    }

    #[test]
    fn second_derivatives_are_symmetric_and_blocks_agree() {
        let d = disc(Integrator::Rk4, 0.1);
        let sd = second_derivatives(&Twisty, &d, &[0.3, -0.4, 0.9], &[0.2, 1.1]);
        for i in 0..3 {
            assert!((sd.fxx[i] - sd.fxx[i].transpose()).abs().max() < 1e-14);
            assert!((sd.fuu[i] - sd.fuu[i].transpose()).abs().max() < 1e-14);
        }
        let lambda = SVector::<f64, 3>::new(0.5, -2.0, 1.5);
        let (hxx, hxu, huu) = sd.lagrangian_hessian(&lambda);
        for j in 0..3 {
            for k in 0..3 {
                let want: f64 = (0..3).map(|i| lambda[i] * sd.fxx[i][(j, k)]).sum();
                assert!((hxx[(j, k)] - want).abs() < 1e-14);
                // Row j of dA/dx_k against entry (j, k) of the Hessian of F_i.
                assert_eq!(sd.da_dx(k)[(1, j)], sd.fxx[1][(j, k)]);
            }
            for k in 0..2 {
                let want: f64 = (0..3).map(|i| lambda[i] * sd.fxu[i][(j, k)]).sum();
                assert!((hxu[(j, k)] - want).abs() < 1e-14);
                assert_eq!(sd.db_dx(j)[(2, k)], sd.da_du(k)[(2, j)]);
            }
        }
        assert!(huu.iter().all(|v| v.is_finite()) && huu.abs().max() > 0.0);
    }

    /// The real part of each dual type's evaluation against the `f64` evaluation:
    /// `|re - f| <= tol * max(1, |f|)` per entry (`tol = 0`: bit for bit).
    fn real_parts_match<M: Model<NX, NU>, const NX: usize, const NU: usize>(
        m: &M,
        d: &Discretization,
        x: &[f64; NX],
        u: &[f64; NU],
        tol: f64,
    ) {
        let f = d.step(m, x, u);
        let check = |re: [f64; NX], what: &str| {
            for (r, v) in re.iter().zip(f.iter()) {
                assert!(
                    (r - v).abs() <= tol * v.abs().max(1.0),
                    "{what}: {r:e} vs {v:e}"
                );
            }
        };
        let xs: [DualSVec64<NX>; NX] = array::from_fn(|i| dual(x[i], Some(i)));
        let us: [DualSVec64<NX>; NU] = array::from_fn(|i| dual(u[i], None));
        check(d.step(m, &xs, &us).map(|v| v.re), "DualSVec64 over x");
        let xs: [DualSVec64<NU>; NX] = array::from_fn(|i| DualSVec64::from_re(x[i]));
        let us: [DualSVec64<NU>; NU] = array::from_fn(|i| DualSVec64::from_re(u[i]).derivative(i));
        check(
            d.step(m, &xs, &us).map(|v| v.re),
            "DualSVec64 over u, absent parts",
        );
        let xs: [Dual2SVec64<NX>; NX] = array::from_fn(|i| dual2(x[i], Some(i)));
        let us: [Dual2SVec64<NX>; NU] = array::from_fn(|i| dual2(u[i], None));
        check(d.step(m, &xs, &us).map(|v| v.re), "Dual2SVec64 over x");
        let xs: [Dual2SVec64<NU>; NX] = array::from_fn(|i| dual2(x[i], None));
        let us: [Dual2SVec64<NU>; NU] = array::from_fn(|i| dual2(u[i], Some(i)));
        check(d.step(m, &xs, &us).map(|v| v.re), "Dual2SVec64 over u");
        let xs: [HyperDualSVec64<NX, NU>; NX] = array::from_fn(|i| hyper(x[i], Some(i), None));
        let us: [HyperDualSVec64<NX, NU>; NU] = array::from_fn(|i| hyper(u[i], None, Some(i)));
        let y = d.step(m, &xs, &us);
        check(y.map(|v| v.re), "HyperDualSVec64");
    }

    #[test]
    fn real_parts_equal_the_f64_step() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for integrator in [Integrator::Euler, Integrator::Rk4] {
            let d = disc(integrator, 0.05);
            for _ in 0..50 {
                let x: [f64; 3] = random_point(&mut rng);
                let u: [f64; 2] = random_point(&mut rng);
                real_parts_match(&Twisty, &d, &x, &u, 0.0);
                real_parts_match(&Oscillator { omega: 1.3 }, &d, &[x[0], x[1]], &[u[0]], 0.0);
                // Quotients and `tanh` round differently in num-dual's real part: a few ulps.
                real_parts_match(&Quotient, &d, &[x[0], x[1]], &[u[0]], 1e-14);
            }
        }
    }

    #[test]
    fn third_derivatives_match_finite_differences_of_the_second() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for integrator in [Integrator::Euler, Integrator::Rk4] {
            let d = disc(integrator, 0.1);
            for _ in 0..10 {
                let x: [f64; 3] = random_point(&mut rng);
                let u: [f64; 2] = random_point(&mut rng);
                let td = third_derivatives(&Twisty, &d, &x, &u);
                assert_eq!(td.second, second_derivatives(&Twisty, &d, &x, &u));
                for l in 0..3 {
                    let ((xp, h), (xm, _)) = (perturbed(&x, l, 1.0), perturbed(&x, l, -1.0));
                    let (p, m) = (
                        second_derivatives(&Twisty, &d, &xp, &u),
                        second_derivatives(&Twisty, &d, &xm, &u),
                    );
                    for i in 0..3 {
                        let fd = (p.fxx[i] - m.fxx[i]) / (2.0 * h);
                        close_matrices("fxxx", &td.fxxx[i][l], &fd, 1e-6);
                        // d/dx_l of fxu[i][(j, k)] is fxxu[i][k][(j, l)].
                        let fd = (p.fxu[i] - m.fxu[i]) / (2.0 * h);
                        let exact = SMatrix::<f64, 3, 2>::from_fn(|j, k| td.fxxu[i][k][(j, l)]);
                        close_matrices("fxxu via fxu", &exact, &fd, 1e-6);
                    }
                }
                for l in 0..2 {
                    let ((up, h), (um, _)) = (perturbed(&u, l, 1.0), perturbed(&u, l, -1.0));
                    let (p, m) = (
                        second_derivatives(&Twisty, &d, &x, &up),
                        second_derivatives(&Twisty, &d, &x, &um),
                    );
                    for i in 0..3 {
                        let fd = (p.fxx[i] - m.fxx[i]) / (2.0 * h);
                        close_matrices("fxxu", &td.fxxu[i][l], &fd, 1e-6);
                        let fd = (p.fxu[i] - m.fxu[i]) / (2.0 * h);
                        close_matrices("fxuu", &td.fxuu[i][l], &fd, 1e-6);
                        let fd = (p.fuu[i] - m.fuu[i]) / (2.0 * h);
                        close_matrices("fuuu", &td.fuuu[i][l], &fd, 1e-6);
                    }
                }
            }
        }
    }

    #[test]
    fn non_finite_inputs_give_non_finite_values_without_panicking() {
        let d = disc(Integrator::Rk4, 0.1);
        let (x, u) = ([f64::NAN, 0.2, -0.1], [f64::INFINITY, 0.0]);
        assert!(d.step(&Twisty, &x, &u).iter().any(|v| !v.is_finite()));
        let td = third_derivatives(&Twisty, &d, &x, &u);
        assert!(td.second.first.f.iter().any(|v| !v.is_finite()));
        assert!(td.second.first.a.iter().any(|v| !v.is_finite()));
        assert!(
            td.second
                .fxx
                .iter()
                .any(|m| m.iter().any(|v| !v.is_finite()))
        );
    }
}
