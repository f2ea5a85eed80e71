//! Exact derivatives of every registered robot against central finite differences.
//!
//! In: each model of `robust_models::all()`, reached through `visit`, with Euler and RK4, at
//! seeded random points inside its box bounds. Out: pass or a message naming the model, the
//! integrator, the point and the entry. Checked: `A`, `B` against differences of the `f64` step;
//! `dA/dz`, `dB/dz` and the Hessian of `lambda^T F` against differences of the (already checked)
//! dual Jacobians; the third derivatives against differences of the second; every dual type's
//! real part against the `f64` step.
//!
//! The error measure is `|exact - fd| <= 1e-6 * max(1, |exact|)` on each entry, with the step
//! `h = 1e-5 * max(1, |z_j|)` (and `h / 2` for the Richardson-extrapolated differences of the
//! Jacobians).

use nalgebra::{SMatrix, SVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robust_core::derivatives::{
    Discretization, Integrator, Jacobians, SecondDerivatives, jacobians, second_derivatives,
    third_derivatives,
};
use robust_core::num_dual::{Dual2SVec64, DualSVec64, HyperDualSVec64};
use robust_core::{Model, ModelVisitor, VarInfo};
use robust_models::{all, visit};
use std::array;

const POINTS: usize = 8;
const TOL: f64 = 1e-6;
const REL_STEP: f64 = 1e-5;
/// `num-dual` rounds a quotient of two variables, `tanh`, `tan`, `powf` and `powi(n >= 4)` in its
/// real part differently from `f64` (a reciprocal then a product): the dual real parts agree to a
/// few ulps, not always bit for bit. `F` as returned by `jacobians` is the `f64` step exactly.
const REAL_PART_TOL: f64 = 1e-14;

/// A point inside the box `[lower, upper]`: in `[-1.5, 1.5]` where the box allows, else in a
/// window of width 3 at the box's finite end.
fn sample<const N: usize>(rng: &mut ChaCha8Rng, vars: &[VarInfo]) -> [f64; N] {
    array::from_fn(|i| {
        let (lower, upper) = (vars[i].lower, vars[i].upper);
        let (lo, hi) = if lower > 1.5 {
            (lower, upper.min(lower + 3.0))
        } else if upper < -1.5 {
            (lower.max(upper - 3.0), upper)
        } else {
            (lower.max(-1.5), upper.min(1.5))
        };
        rng.random_range(lo..=hi)
    })
}

struct Checker<'a> {
    name: &'a str,
    integrator: Integrator,
    /// Entries compared, so that a test that checked nothing fails.
    compared: usize,
}

impl Checker<'_> {
    fn close(&mut self, what: &str, at: &str, exact: f64, approx: f64) {
        self.compared += 1;
        assert!(
            (exact - approx).abs() <= TOL * exact.abs().max(1.0),
            "{} ({:?}) {what} at {at}: exact {exact:e}, finite difference {approx:e}",
            self.name,
            self.integrator
        );
    }

    fn close_matrix<const R: usize, const C: usize>(
        &mut self,
        what: &str,
        at: &str,
        exact: &SMatrix<f64, R, C>,
        approx: &SMatrix<f64, R, C>,
    ) {
        for r in 0..R {
            for c in 0..C {
                self.close(
                    &format!("{what}[({r}, {c})]"),
                    at,
                    exact[(r, c)],
                    approx[(r, c)],
                );
            }
        }
    }

    fn real_parts(&mut self, what: &str, at: &str, re: &[f64], f: &[f64]) {
        for (i, (r, v)) in re.iter().zip(f).enumerate() {
            self.compared += 1;
            assert!(
                (r - v).abs() <= REAL_PART_TOL * v.abs().max(1.0),
                "{} ({:?}) real part of {what}, entry {i}, at {at}: {r:e} vs f64 {v:e}",
                self.name,
                self.integrator
            );
        }
    }
}

/// `v` with entry `j` moved by `s h`, and `h`.
fn moved<const N: usize>(v: &[f64; N], j: usize, s: f64) -> ([f64; N], f64) {
    let h = REL_STEP * v[j].abs().max(1.0);
    let mut w = *v;
    w[j] += s * h;
    (w, h)
}

/// Central difference of the Jacobians along `x_j` (`wrt_u = false`) or `u_j`, Richardson
/// extrapolated from the steps `h` and `h / 2` (error `O(h^4)`: the smoothed dry friction's
/// `tanh(xdot / 0.01)` of the ball and beam has derivatives of order `100^n`, and a plain
/// central difference at a velocity of a few `v_eps` misses by its truncation error).
fn jacobian_difference<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    m: &M,
    d: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
    j: usize,
    wrt_u: bool,
) -> (SMatrix<f64, NX, NX>, SMatrix<f64, NX, NU>) {
    let central = |step: f64| {
        let (p, q, h): (Jacobians<NX, NU>, Jacobians<NX, NU>, f64) = if wrt_u {
            let ((up, h), (um, _)) = (moved(u, j, step), moved(u, j, -step));
            (jacobians(m, d, x, &up), jacobians(m, d, x, &um), h * step)
        } else {
            let ((xp, h), (xm, _)) = (moved(x, j, step), moved(x, j, -step));
            (jacobians(m, d, &xp, u), jacobians(m, d, &xm, u), h * step)
        };
        ((p.a - q.a) / (2.0 * h), (p.b - q.b) / (2.0 * h))
    };
    let ((a1, b1), (a2, b2)) = (central(1.0), central(0.5));
    ((a2 * 4.0 - a1) / 3.0, (b2 * 4.0 - b1) / 3.0)
}

impl ModelVisitor for &mut Checker<'_> {
    type Output = ();

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, m: M) {
        let info = M::info();
        let d = Discretization::new(self.integrator, 0.05).expect("valid step");
        let mut rng = ChaCha8Rng::seed_from_u64(20_201_231);
        for _ in 0..POINTS {
            let x: [f64; NX] = sample(&mut rng, info.states);
            let u: [f64; NU] = sample(&mut rng, info.controls);
            let lambda = SVector::<f64, NX>::from_fn(|_, _| rng.random_range(-2.0..2.0));
            let at = format!("x = {x:?}, u = {u:?}");
            let f = d.step(&m, &x, &u);
            let jac = jacobians(&m, &d, &x, &u);
            let sd = second_derivatives(&m, &d, &x, &u);

            // Values: F is the f64 step exactly; dual real parts agree to rounding.
            assert_eq!(
                jac.f.as_slice(),
                f.as_slice(),
                "{} F of jacobians",
                self.name
            );
            assert_eq!(sd.first.f, jac.f, "{} F of second_derivatives", self.name);
            let xs: [DualSVec64<NX>; NX] =
                array::from_fn(|i| DualSVec64::from_re(x[i]).derivative(i));
            let us: [DualSVec64<NX>; NU] = array::from_fn(|i| DualSVec64::from_re(u[i]));
            self.real_parts(
                "DualSVec64<NX>",
                &at,
                &d.step(&m, &xs, &us).map(|v| v.re),
                &f,
            );
            let xs: [Dual2SVec64<NU>; NX] = array::from_fn(|i| Dual2SVec64::from_re(x[i]));
            let us: [Dual2SVec64<NU>; NU] =
                array::from_fn(|i| Dual2SVec64::from_re(u[i]).derivative(i));
            self.real_parts(
                "Dual2SVec64<NU>",
                &at,
                &d.step(&m, &xs, &us).map(|v| v.re),
                &f,
            );
            let xs: [HyperDualSVec64<NX, NU>; NX] =
                array::from_fn(|i| HyperDualSVec64::from_re(x[i]).derivative1(i));
            let us: [HyperDualSVec64<NX, NU>; NU] =
                array::from_fn(|i| HyperDualSVec64::from_re(u[i]).derivative2(i));
            self.real_parts(
                "HyperDualSVec64",
                &at,
                &d.step(&m, &xs, &us).map(|v| v.re),
                &f,
            );

            // A and B against differences of the f64 step.
            for j in 0..NX {
                let ((xp, h), (xm, _)) = (moved(&x, j, 1.0), moved(&x, j, -1.0));
                let (fp, fm) = (d.step(&m, &xp, &u), d.step(&m, &xm, &u));
                for i in 0..NX {
                    let fd = (fp[i] - fm[i]) / (2.0 * h);
                    self.close(&format!("A[({i}, {j})]"), &at, jac.a[(i, j)], fd);
                    self.close(&format!("A[({i}, {j})] (2nd)"), &at, sd.first.a[(i, j)], fd);
                }
            }
            for j in 0..NU {
                let ((up, h), (um, _)) = (moved(&u, j, 1.0), moved(&u, j, -1.0));
                let (fp, fm) = (d.step(&m, &x, &up), d.step(&m, &x, &um));
                for i in 0..NX {
                    let fd = (fp[i] - fm[i]) / (2.0 * h);
                    self.close(&format!("B[({i}, {j})]"), &at, jac.b[(i, j)], fd);
                    self.close(&format!("B[({i}, {j})] (2nd)"), &at, sd.first.b[(i, j)], fd);
                }
            }

            // dA/dz, dB/dz and the Lagrangian Hessian against differences of the Jacobians.
            let (hxx, hxu, huu) = sd.lagrangian_hessian(&lambda);
            for j in 0..NX {
                let (da, db) = jacobian_difference(&m, &d, &x, &u, j, false);
                self.close_matrix(&format!("dA/dx_{j}"), &at, &sd.da_dx(j), &da);
                self.close_matrix(&format!("dB/dx_{j}"), &at, &sd.db_dx(j), &db);
                // Column j of the x-x block: d/dx_j of lambda^T A.
                let fd = da.transpose() * lambda;
                for k in 0..NX {
                    self.close(&format!("hxx[({k}, {j})]"), &at, hxx[(k, j)], fd[k]);
                }
            }
            for j in 0..NU {
                let (da, db) = jacobian_difference(&m, &d, &x, &u, j, true);
                self.close_matrix(&format!("dA/du_{j}"), &at, &sd.da_du(j), &da);
                self.close_matrix(&format!("dB/du_{j}"), &at, &sd.db_du(j), &db);
                let (fdx, fdu) = (da.transpose() * lambda, db.transpose() * lambda);
                for k in 0..NX {
                    self.close(&format!("hxu[({k}, {j})]"), &at, hxu[(k, j)], fdx[k]);
                }
                for k in 0..NU {
                    self.close(&format!("huu[({k}, {j})]"), &at, huu[(k, j)], fdu[k]);
                }
            }
        }
    }
}

/// Central difference of the second derivatives along `x_j` (`wrt_u = false`) or `u_j`.
fn second_difference<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    m: &M,
    d: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
    j: usize,
    wrt_u: bool,
) -> (SecondDerivatives<NX, NU>, SecondDerivatives<NX, NU>, f64) {
    if wrt_u {
        let ((up, h), (um, _)) = (moved(u, j, 1.0), moved(u, j, -1.0));
        (
            second_derivatives(m, d, x, &up),
            second_derivatives(m, d, x, &um),
            h,
        )
    } else {
        let ((xp, h), (xm, _)) = (moved(x, j, 1.0), moved(x, j, -1.0));
        (
            second_derivatives(m, d, &xp, u),
            second_derivatives(m, d, &xm, u),
            h,
        )
    }
}

/// The third derivatives, checked at fewer points (they are only needed for the exact Hessian).
struct ThirdChecker<'a>(Checker<'a>);

const THIRD_POINTS: usize = 3;

impl ModelVisitor for &mut ThirdChecker<'_> {
    type Output = ();

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, m: M) {
        let c = &mut self.0;
        let info = M::info();
        let d = Discretization::new(c.integrator, 0.05).expect("valid step");
        let mut rng = ChaCha8Rng::seed_from_u64(4_242);
        for _ in 0..THIRD_POINTS {
            let x: [f64; NX] = sample(&mut rng, info.states);
            let u: [f64; NU] = sample(&mut rng, info.controls);
            let at = format!("x = {x:?}, u = {u:?}");
            let td = third_derivatives(&m, &d, &x, &u);
            assert_eq!(td.second, second_derivatives(&m, &d, &x, &u), "{}", c.name);
            for l in 0..NX {
                let (p, q, h) = second_difference(&m, &d, &x, &u, l, false);
                for i in 0..NX {
                    let fd = (p.fxx[i] - q.fxx[i]) / (2.0 * h);
                    c.close_matrix(&format!("fxxx[{i}][{l}]"), &at, &td.fxxx[i][l], &fd);
                }
            }
            for l in 0..NU {
                let (p, q, h) = second_difference(&m, &d, &x, &u, l, true);
                for i in 0..NX {
                    let fd = (p.fxx[i] - q.fxx[i]) / (2.0 * h);
                    c.close_matrix(&format!("fxxu[{i}][{l}]"), &at, &td.fxxu[i][l], &fd);
                    let fd = (p.fxu[i] - q.fxu[i]) / (2.0 * h);
                    c.close_matrix(&format!("fxuu[{i}][{l}]"), &at, &td.fxuu[i][l], &fd);
                    let fd = (p.fuu[i] - q.fuu[i]) / (2.0 * h);
                    c.close_matrix(&format!("fuuu[{i}][{l}]"), &at, &td.fuuu[i][l], &fd);
                }
            }
        }
    }
}

fn check_every_model(integrator: Integrator) {
    assert!(!all().is_empty());
    for entry in all() {
        let mut checker = Checker {
            name: entry.name,
            integrator,
            compared: 0,
        };
        visit(entry.name, &mut checker).expect("registered name");
        // Per point: 3 NX real parts, 2 NX (NX + NU) first derivatives, NX (NX + NU)^2 derivatives
        // of A and B, and the NX^2 + NX NU + NU^2 Hessian entries.
        let (nx, nu) = (entry.nx, entry.nu);
        let per_point =
            3 * nx + 2 * nx * (nx + nu) + nx * (nx + nu) * (nx + nu) + nx * (nx + nu) + nu * nu;
        assert_eq!(checker.compared, POINTS * per_point, "{}", entry.name);

        let mut third = ThirdChecker(Checker {
            name: entry.name,
            integrator,
            compared: 0,
        });
        visit(entry.name, &mut third).expect("registered name");
        // The blocks fxxx, fxxu, fxuu, fuuu.
        let per_point = nx * (nx * nx * nx + nx * nx * nu + nx * nu * nu + nu * nu * nu);
        assert_eq!(third.0.compared, THIRD_POINTS * per_point, "{}", entry.name);
    }
}

#[test]
fn euler_derivatives_of_every_model_match_finite_differences() {
    check_every_model(Integrator::Euler);
}

#[test]
fn rk4_derivatives_of_every_model_match_finite_differences() {
    check_every_model(Integrator::Rk4);
}
