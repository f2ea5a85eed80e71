//! The robust term against independent computations: its value against the spectral norm of
//! `L_P^T M L_S^-T` (Cholesky factors and an SVD), its gradient and exact Hessian against central
//! differences, its Gauss-Newton Hessian against differences of the residual, the eigengap
//! behaviour, the linear-model gain against an independent minimisation, and the transcribed
//! NLP's derivatives against differences for every robust form, with user costs and path
//! constraints, and on the parallel path of long horizons.

use nalgebra::{DMatrix, SMatrix, SVector};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robust_core::derivatives::{self, Discretization, Integrator};
use robust_core::nlp::NlpProblem;
use robust_core::robust::{self, StageHessian, StageWeights};
use robust_core::transcription::{
    Eps, HessianMode, PathConstraints, RobustForm, Scenario, StageCost, TrajectoryProblem, Weight,
};
use robust_core::{Model, Scalar};
use robust_models::{CartPole, DoubleIntegrator, Pendulum};

fn random_spd<const N: usize>(rng: &mut ChaCha8Rng) -> SMatrix<f64, N, N> {
    let a = SMatrix::<f64, N, N>::from_fn(|_, _| rng.random_range(-1.0..1.0));
    a * a.transpose() + SMatrix::identity() * 0.5
}

/// `d_max` from scratch: `max_{dx^T S dx <= 1} |M dx|_P^2 = ||L_P^T M L_S^-T||_2^2`.
fn d_max_independent<const NX: usize>(
    m: &SMatrix<f64, NX, NX>,
    s: &SMatrix<f64, NX, NX>,
    p: &SMatrix<f64, NX, NX>,
) -> f64 {
    let ls = s.cholesky().expect("S is SPD").l();
    let lp = p.cholesky().expect("P is SPD").l();
    let ls_inv_t = ls.try_inverse().expect("invertible").transpose();
    let k = lp.transpose() * m * ls_inv_t;
    let k = DMatrix::from_fn(NX, NX, |i, j| k[(i, j)]);
    let sv = k.singular_values();
    sv.max().powi(2)
}

/// The point `z = (x, u, W row-major)` split into its parts.
fn split<const NX: usize, const NU: usize>(
    z: &[f64],
) -> ([f64; NX], [f64; NU], SMatrix<f64, NU, NX>) {
    let x = std::array::from_fn(|i| z[i]);
    let u = std::array::from_fn(|i| z[NX + i]);
    let w = SMatrix::from_fn(|a, b| z[NX + NU + a * NX + b]);
    (x, u, w)
}

/// The robust term's value at `z`: `d_max`, or its smoothed maximum for a width `mu > 0`.
fn value<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    weights: &StageWeights<NX>,
    z: &[f64],
    mu: f64,
) -> f64 {
    let (x, u, w) = split::<NX, NU>(z);
    let j = derivatives::jacobians(model, disc, &x, &u);
    robust::spectrum(&j.a, &j.b, &w, weights, robust::DEFAULT_EIGENGAP_TOL)
        .expect("finite")
        .smoothed(mu)
        .value()
}

fn gradient<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    weights: &StageWeights<NX>,
    z: &[f64],
) -> Vec<f64> {
    let (x, u, w) = split::<NX, NU>(z);
    let sd = derivatives::second_derivatives(model, disc, &x, &u);
    let rd = robust::derivatives(&sd, &w, weights, robust::DEFAULT_EIGENGAP_TOL).expect("finite");
    flat(&rd)
}

/// The gradient of a stage's robust term over `z = (x, u, W row-major)`.
fn flat<const NX: usize, const NU: usize>(rd: &robust::RobustDerivatives<NX, NU>) -> Vec<f64> {
    let mut g: Vec<f64> = rd.grad_x.iter().chain(rd.grad_u.iter()).copied().collect();
    for a in 0..NU {
        for b in 0..NX {
            g.push(rd.grad_w[(a, b)]);
        }
    }
    g
}

/// Which Hessian of the robust term.
#[derive(Clone, Copy)]
enum Kind {
    Exact,
    Spectral,
    Residual,
}

/// Dense Hessian over `z` from the block accessors.
fn hessian<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    weights: &StageWeights<NX>,
    z: &[f64],
    kind: Kind,
) -> DMatrix<f64> {
    let (x, u, w) = split::<NX, NU>(z);
    let sd = derivatives::second_derivatives(model, disc, &x, &u);
    let rd = robust::derivatives(&sd, &w, weights, robust::DEFAULT_EIGENGAP_TOL).expect("finite");
    let h = match kind {
        Kind::Exact => {
            let h =
                robust::exact_hessian(model, disc, &x, &u, &sd, &w, weights, &rd).expect("finite");
            assert!(h.is_exact(), "top eigenvalue unexpectedly repeated");
            h
        }
        Kind::Spectral => robust::spectral_gauss_newton(&sd, &w, weights, &rd).expect("finite"),
        Kind::Residual => robust::RobustHessian::gauss_newton(&rd.gauss_newton),
    };
    dense(&h)
}

/// A stage Hessian as a dense matrix over `z = (x, u, W row-major)`.
fn dense<H: StageHessian<NX, NU>, const NX: usize, const NU: usize>(h: &H) -> DMatrix<f64> {
    let ns = NX + NU;
    let nw = NX * NU;
    let n = ns + nw;
    let mut out = DMatrix::zeros(n, n);
    for i in 0..ns {
        for j in 0..ns {
            out[(i, j)] = match (i < NX, j < NX) {
                (true, true) => h.xx()[(i, j)],
                (true, false) => h.xu()[(i, j - NX)],
                (false, true) => h.xu()[(j, i - NX)],
                (false, false) => h.uu()[(i - NX, j - NX)],
            };
        }
    }
    for q in 0..nw {
        for j in 0..ns {
            let v = if j < NX { h.wx(q, j) } else { h.wu(q, j - NX) };
            out[(ns + q, j)] = v;
            out[(j, ns + q)] = v;
        }
        for r in 0..nw {
            out[(ns + q, ns + r)] = h.ww(q, r);
        }
    }
    out
}

fn random_point<const NX: usize, const NU: usize>(rng: &mut ChaCha8Rng) -> Vec<f64> {
    (0..NX + NU + NX * NU)
        .map(|_| rng.random_range(-1.5..1.5))
        .collect()
}

/// The second derivatives and exact Hessian from the fused passes
/// (`second_derivatives_with_curvature`, the transcription's path) against the separate ones.
fn check_fused_passes<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    weights: &StageWeights<NX>,
    z: &[f64],
    first: &derivatives::Jacobians<NX, NU>,
    sp: &robust::Spectrum<NX>,
) {
    let (x, u, w) = split::<NX, NU>(z);
    let sd = derivatives::second_derivatives(model, disc, &x, &u);
    let (fused, curvature) =
        robust::second_derivatives_with_curvature(model, disc, &x, &u, first, &w, weights, sp);
    let close = |a: &[f64], b: &[f64], what: &str| {
        for (p, q) in a.iter().zip(b) {
            assert!(
                (p - q).abs() <= 1e-13 * p.abs().max(1.0),
                "{what}: {p} vs {q}"
            );
        }
    };
    close(fused.first.f.as_slice(), sd.first.f.as_slice(), "F");
    close(fused.first.a.as_slice(), sd.first.a.as_slice(), "A");
    close(fused.first.b.as_slice(), sd.first.b.as_slice(), "B");
    for i in 0..NX {
        close(fused.fxx[i].as_slice(), sd.fxx[i].as_slice(), "fxx");
        close(fused.fxu[i].as_slice(), sd.fxu[i].as_slice(), "fxu");
        close(fused.fuu[i].as_slice(), sd.fuu[i].as_slice(), "fuu");
    }
    assert!(
        curvature.is_some(),
        "simple top eigenvalue: the curvature is computed"
    );
    let rd = robust::derivatives(&sd, &w, weights, robust::DEFAULT_EIGENGAP_TOL).expect("finite");
    let separate =
        robust::exact_hessian(model, disc, &x, &u, &sd, &w, weights, &rd).expect("finite");
    let fused_h =
        robust::exact_hessian_with_curvature(&fused, &w, weights, &rd, curvature.as_ref())
            .expect("finite");
    assert!(fused_h.is_exact());
    close(fused_h.hxx.as_slice(), separate.hxx.as_slice(), "hxx");
    close(fused_h.hxu.as_slice(), separate.hxu.as_slice(), "hxu");
    close(fused_h.huu.as_slice(), separate.huu.as_slice(), "huu");
}

/// The robust term with `M = A + B W` linearised at a point `z`: `M(z)`, its central differences
/// along each coordinate of `z`, `S^-1/2` and `P`.
struct Linearised<const NX: usize> {
    m0: SMatrix<f64, NX, NX>,
    dm: Vec<SMatrix<f64, NX, NX>>,
    s_is: SMatrix<f64, NX, NX>,
    p: SMatrix<f64, NX, NX>,
}

impl<const NX: usize> Linearised<NX> {
    fn at<M: Model<NX, NU>, const NU: usize>(
        model: &M,
        disc: &Discretization,
        s: &SMatrix<f64, NX, NX>,
        p: &SMatrix<f64, NX, NX>,
        z: &[f64],
        h: f64,
    ) -> Self {
        let m_at = |z: &[f64]| -> SMatrix<f64, NX, NX> {
            let (x, u, w) = split::<NX, NU>(z);
            let j = derivatives::jacobians(model, disc, &x, &u);
            j.a + j.b * w
        };
        let dm = (0..z.len())
            .map(|i| {
                let mut zp = z.to_vec();
                let mut zm = z.to_vec();
                zp[i] += h;
                zm[i] -= h;
                (m_at(&zp) - m_at(&zm)) / (2.0 * h)
            })
            .collect();
        let (svals, svecs) = robust::symmetric_eigen(s).expect("eigen");
        let s_is = svecs
            * SMatrix::<f64, NX, NX>::from_diagonal(&svals.map(|l| 1.0 / l.sqrt()))
            * svecs.transpose();
        Linearised {
            m0: m_at(z),
            dm,
            s_is,
            p: *p,
        }
    }

    /// The gradient, at the offset `d`, of `lambda_max(S^-1/2 M_lin^T P M_lin S^-1/2)` (Danskin,
    /// `smoothing = None`) or of its smoothed maximum of width `mu` (the softmax-weighted
    /// Danskin gradients), from nalgebra's dense symmetric eigensolver.
    fn gradient(&self, d: &[f64], smoothing: Option<f64>) -> Vec<f64> {
        let mut m = self.m0;
        for (dm, di) in self.dm.iter().zip(d) {
            m += dm * *di;
        }
        let hm = self.s_is * m.transpose() * self.p * m * self.s_is;
        let eig = DMatrix::from_fn(NX, NX, |i, j| hm[(i, j)]).symmetric_eigen();
        let top = eig.eigenvalues.max();
        let weights: Vec<f64> = match smoothing {
            None => (0..NX)
                .map(|j| f64::from(u8::from(j == eig.eigenvalues.imax())))
                .collect(),
            Some(mu) => {
                let e: Vec<f64> = eig
                    .eigenvalues
                    .iter()
                    .map(|l| ((l - top) / mu).exp())
                    .collect();
                let sum: f64 = e.iter().sum();
                e.iter().map(|v| v / sum).collect()
            }
        };
        let mut g = vec![0.0; self.dm.len()];
        for (j, wj) in weights.iter().enumerate() {
            let wv = self.s_is * SVector::<f64, NX>::from_fn(|i, _| eig.eigenvectors[(i, j)]);
            let pmw = self.p * (m * wv);
            for (gi, dm) in g.iter_mut().zip(&self.dm) {
                *gi += wj * 2.0 * (dm * wv).dot(&pmw);
            }
        }
        g
    }
}

/// Value, gradient, exact Hessian and Gauss-Newton Hessian at a few random points.
fn check_model<M: Model<NX, NU>, const NX: usize, const NU: usize>(model: M, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for integrator in [Integrator::Euler, Integrator::Rk4] {
        let disc = Discretization {
            integrator,
            dt: 0.05,
        };
        for trial in 0..4 {
            let s = random_spd::<NX>(&mut rng);
            let p = random_spd::<NX>(&mut rng);
            let weights = StageWeights::new(&s, &p).expect("SPD");
            let z = random_point::<NX, NU>(&mut rng);
            let (x, u, w) = split::<NX, NU>(&z);
            let j = derivatives::jacobians(&model, &disc, &x, &u);
            let sp = robust::spectrum(&j.a, &j.b, &w, &weights, robust::DEFAULT_EIGENGAP_TOL)
                .expect("finite");
            let reference = d_max_independent(&(j.a + j.b * w), &s, &p);
            assert!(
                (sp.d_max - reference).abs() <= 1e-10 * reference.max(1.0),
                "{integrator:?} trial {trial}: d_max {} vs {reference}",
                sp.d_max
            );
            assert!(
                sp.eigengap > 1e-6,
                "random point with a repeated eigenvalue"
            );
            check_fused_passes(&model, &disc, &weights, &z, &j, &sp);

            let g = gradient(&model, &disc, &weights, &z);
            let h = 1e-6;
            for i in 0..z.len() {
                let mut zp = z.clone();
                let mut zm = z.clone();
                zp[i] += h;
                zm[i] -= h;
                let fd = (value(&model, &disc, &weights, &zp, 0.0)
                    - value(&model, &disc, &weights, &zm, 0.0))
                    / (2.0 * h);
                assert!(
                    (g[i] - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                    "{integrator:?} trial {trial}: gradient[{i}] {} vs {fd}",
                    g[i]
                );
            }

            let hx = hessian(&model, &disc, &weights, &z, Kind::Exact);
            for i in 0..z.len() {
                let mut zp = z.clone();
                let mut zm = z.clone();
                zp[i] += h;
                zm[i] -= h;
                let gp = gradient(&model, &disc, &weights, &zp);
                let gm = gradient(&model, &disc, &weights, &zm);
                for k in 0..z.len() {
                    let fd = (gp[k] - gm[k]) / (2.0 * h);
                    assert!(
                        (hx[(k, i)] - fd).abs() <= 1e-5 * (1.0 + fd.abs()),
                        "{integrator:?} trial {trial}: exact hessian[{k},{i}] {} vs {fd}",
                        hx[(k, i)]
                    );
                }
            }

            // Gauss-Newton: 2 J_r^T P J_r with J_r the derivative of r(z) = M(z) w at fixed w.
            let wdir = sp.directions[0];
            let resid = |z: &[f64]| -> SVector<f64, NX> {
                let (x, u, w) = split::<NX, NU>(z);
                let j = derivatives::jacobians(&model, &disc, &x, &u);
                (j.a + j.b * w) * wdir
            };
            let n = z.len();
            let mut jr = DMatrix::<f64>::zeros(NX, n);
            for i in 0..n {
                let mut zp = z.clone();
                let mut zm = z.clone();
                zp[i] += h;
                zm[i] -= h;
                let d = (resid(&zp) - resid(&zm)) / (2.0 * h);
                for r in 0..NX {
                    jr[(r, i)] = d[r];
                }
            }
            let pd = DMatrix::from_fn(NX, NX, |i, j| p[(i, j)]);
            let gn_ref = jr.transpose() * pd * &jr * 2.0;
            let gn = hessian(&model, &disc, &weights, &z, Kind::Residual);
            let err = (&gn - &gn_ref).amax();
            assert!(
                err <= 1e-6 * (1.0 + gn_ref.amax()),
                "{integrator:?} trial {trial}: Gauss-Newton off by {err}"
            );
            // The Gauss-Newton Hessian is positive semidefinite.
            let scale = gn.amax();
            let min_eig = gn.symmetric_eigen().eigenvalues.min();
            assert!(min_eig >= -1e-9 * (1.0 + scale), "GN not PSD: {min_eig}");

            // Spectral Gauss-Newton: the Hessian of d_max with M linearised at z, by second
            // differences of values of that (convex) function.
            let lin = Linearised::at(&model, &disc, &s, &p, &z, h);
            let grad_lin = |d: &[f64]| lin.gradient(d, None);
            let spec = hessian(&model, &disc, &weights, &z, Kind::Spectral);
            for i in 0..n {
                let mut dp = vec![0.0; n];
                let mut dn = vec![0.0; n];
                dp[i] = h;
                dn[i] = -h;
                let (gp, gm) = (grad_lin(&dp), grad_lin(&dn));
                for k in 0..n {
                    let fd = (gp[k] - gm[k]) / (2.0 * h);
                    assert!(
                        (spec[(k, i)] - fd).abs() <= 1e-5 * (1.0 + fd.abs()),
                        "{integrator:?} trial {trial}: spectral GN [{k},{i}] {} vs {fd}",
                        spec[(k, i)]
                    );
                }
            }
            let min_eig = spec.symmetric_eigen().eigenvalues.min();
            assert!(
                min_eig >= -1e-8 * (1.0 + scale),
                "spectral GN not PSD: {min_eig}"
            );
        }
    }
}

#[test]
fn pendulum_value_gradient_hessian() {
    check_model(Pendulum::default(), 1);
}

#[test]
fn cart_pole_value_gradient_hessian() {
    check_model(CartPole::default(), 2);
}

/// At a repeated top eigenvalue the term stays finite, reports a zero gap and a cluster, and its
/// gradient is that of the cluster average, here `trace(H) / 2`, a smooth function.
#[test]
fn repeated_eigenvalue_gives_cluster_average() {
    let model = DoubleIntegrator::default();
    let disc = Discretization {
        integrator: Integrator::Euler,
        dt: 0.1,
    };
    // Euler: A = [[1, dt], [0, 1]], B = [0, dt]; W = [-1, 0] gives M = [[1, dt], [-dt, 1]],
    // a scaled rotation with M^T M = (1 + dt^2) I: with S = P = I both eigenvalues are equal.
    let dt = disc.dt;
    let s = SMatrix::<f64, 2, 2>::from_diagonal(&SVector::from([1.0, 1.0]));
    let p = SMatrix::<f64, 2, 2>::identity();
    let weights = StageWeights::new(&s, &p).expect("SPD");
    let w = SMatrix::<f64, 1, 2>::new(-1.0, 0.0);
    let x = [0.3, -0.2];
    let u = [0.1];
    let sd = derivatives::second_derivatives(&model, &disc, &x, &u);
    let m = sd.first.a + sd.first.b * w;
    assert!((m - SMatrix::<f64, 2, 2>::new(1.0, dt, -dt, 1.0)).amax() < 1e-14);
    let rd = robust::derivatives(&sd, &w, &weights, robust::DEFAULT_EIGENGAP_TOL).expect("finite");
    assert_eq!(rd.spectrum.cluster, 2);
    assert!(rd.spectrum.eigengap < 1e-12);
    assert!((rd.spectrum.d_max - (1.0 + dt * dt)).abs() < 1e-12);
    let all: Vec<f64> = rd
        .grad_x
        .iter()
        .chain(rd.grad_u.iter())
        .chain(rd.grad_w.iter())
        .copied()
        .collect();
    assert!(all.iter().all(|v| v.is_finite()));
    // Gradient of trace(M^T M) / 2 with respect to W = [w1, w2]: M = A + B W, B = [0, dt].
    let avg = |w1: f64, w2: f64| {
        let m = sd.first.a + sd.first.b * SMatrix::<f64, 1, 2>::new(w1, w2);
        (m.transpose() * m).trace() / 2.0
    };
    let h = 1e-6;
    let g1 = (avg(-1.0 + h, 0.0) - avg(-1.0 - h, 0.0)) / (2.0 * h);
    let g2 = (avg(-1.0, h) - avg(-1.0, -h)) / (2.0 * h);
    assert!(
        (rd.grad_w[(0, 0)] - g1).abs() < 1e-8,
        "{} vs {g1}",
        rd.grad_w[(0, 0)]
    );
    assert!(
        (rd.grad_w[(0, 1)] - g2).abs() < 1e-8,
        "{} vs {g2}",
        rd.grad_w[(0, 1)]
    );
    // The exact Hessian is undefined here: it falls back to Gauss-Newton, finite.
    let eh = robust::exact_hessian(&model, &disc, &x, &u, &sd, &w, &weights, &rd).expect("finite");
    assert!(!eh.is_exact());
    assert!(eh.hxx.iter().chain(eh.huu.iter()).all(|v| v.is_finite()));
    // Just outside the tolerance the cluster splits again.
    let w_apart = SMatrix::<f64, 1, 2>::new(-1.0, 1e-3);
    let rd =
        robust::derivatives(&sd, &w_apart, &weights, robust::DEFAULT_EIGENGAP_TOL).expect("finite");
    assert_eq!(rd.spectrum.cluster, 1);
    assert!(rd.spectrum.eigengap > robust::DEFAULT_EIGENGAP_TOL);
}

#[test]
fn non_finite_input_is_an_error_not_nan() {
    let a = SMatrix::<f64, 2, 2>::new(1.0, f64::NAN, 0.0, 1.0);
    let b = SMatrix::<f64, 2, 1>::new(0.0, 1.0);
    let w = SMatrix::<f64, 1, 2>::zeros();
    let id = SMatrix::<f64, 2, 2>::identity();
    let weights = StageWeights::new(&id, &id).expect("SPD");
    assert!(robust::spectrum(&a, &b, &w, &weights, 1e-8).is_err());
    let not_spd = SMatrix::<f64, 2, 2>::new(1.0, 2.0, 2.0, 1.0);
    assert!(StageWeights::new(&not_spd, &id).is_err());
    assert!(StageWeights::new(&id, &not_spd).is_err());
    let asym = SMatrix::<f64, 2, 2>::new(1.0, 0.5, 0.0, 1.0);
    assert!(StageWeights::new(&asym, &id).is_err());
}

/// For a linear model `A`, `B` are constant: the robust term depends on `W` alone.
#[test]
fn linear_model_term_depends_on_gain_only() {
    let model = DoubleIntegrator::default();
    let disc = Discretization {
        integrator: Integrator::Rk4,
        dt: 0.1,
    };
    let id = SMatrix::<f64, 2, 2>::identity();
    let weights =
        StageWeights::new(&SMatrix::from_diagonal(&SVector::from([1.0, 5.5])), &id).expect("SPD");
    let w = SMatrix::<f64, 1, 2>::new(-2.0, -3.0);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut first = None;
    for _ in 0..5 {
        let x = [rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0)];
        let u = [rng.random_range(-3.0..3.0)];
        let sd = derivatives::second_derivatives(&model, &disc, &x, &u);
        let rd = robust::derivatives(&sd, &w, &weights, 1e-8).expect("finite");
        assert!(rd.grad_x.amax() < 1e-12 && rd.grad_u.amax() < 1e-12);
        let d = rd.spectrum.d_max;
        let d0 = *first.get_or_insert(d);
        assert!((d - d0).abs() < 1e-12 * d0);
    }
}

/// A small problem with every kind of term, for the derivatives check.
fn small_scenario(nx: usize, nu: usize, form: RobustForm, hessian: HessianMode) -> Scenario {
    let x0: Vec<f64> = (0..nx).map(|i| 0.1 * (i as f64 + 1.0)).collect();
    let goal: Vec<f64> = (0..nx).map(|i| 0.5 - 0.2 * i as f64).collect();
    let mut sc = Scenario::new(4, 0.1, x0, goal);
    sc.cost.q = Some(Weight::Diagonal((0..nx).map(|i| 1.0 + i as f64).collect()));
    sc.cost.r = Some(Weight::Diagonal(vec![0.1; nu]));
    let mut qn = vec![vec![0.0; nx]; nx];
    for i in 0..nx {
        qn[i][i] = 2.0;
        if i + 1 < nx {
            qn[i][i + 1] = 0.3;
            qn[i + 1][i] = 0.3;
        }
    }
    sc.cost.qn = Some(Weight::Full(qn));
    sc.terminal_constraint = true;
    sc.robust.form = form;
    sc.robust.alpha = 3.0;
    sc.robust.s = Some(Weight::Diagonal(
        (0..nx).map(|i| 1.0 + 1.5 * i as f64).collect(),
    ));
    let mut p = vec![vec![0.0; nx]; nx];
    for i in 0..nx {
        p[i][i] = 1.5 - 0.1 * i as f64;
        if i + 1 < nx {
            p[i][i + 1] = 0.2;
            p[i + 1][i] = 0.2;
        }
    }
    sc.robust.p = Some(Weight::Full(p));
    sc.robust.stages = Some([1, 4]);
    sc.robust.eps = Some(Eps::Constant(2.0));
    sc.hessian = hessian;
    sc
}

/// Objective gradient, constraint Jacobian and (exact) Lagrangian Hessian of the NLP against
/// central differences, for every robust form.
fn check_nlp<M: Model<NX, NU>, const NX: usize, const NU: usize>(model: M, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for form in [
        RobustForm::Objective,
        RobustForm::Constraint,
        RobustForm::Epigraph,
        RobustForm::Off,
    ] {
        let sc = small_scenario(NX, NU, form, HessianMode::Exact);
        let res = sc.resolve::<NX, NU>(M::info()).expect("valid scenario");
        let mut nlp = TrajectoryProblem::new(model.clone(), res);
        check_nlp_derivatives(&mut nlp, &mut rng, &format!("{form:?}"));
    }
}

/// Gradient, Jacobian and Lagrangian Hessian of any NLP against central differences at a
/// random point with random multipliers.
fn check_nlp_derivatives<P: NlpProblem>(nlp: &mut P, rng: &mut ChaCha8Rng, form: &str) {
    {
        let n = nlp.num_variables();
        let m = nlp.num_constraints();
        let x: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let lambda: Vec<f64> = (0..m).map(|_| rng.random_range(-1.0..1.0)).collect();
        let sigma = 0.7;
        let h = 1e-6;

        let mut grad = vec![0.0; n];
        nlp.gradient(&x, &mut grad).expect("gradient");
        let jac_s = nlp.jacobian_structure();
        let mut jac_v = vec![0.0; jac_s.len()];
        nlp.jacobian_values(&x, &mut jac_v).expect("jacobian");
        let mut jac = DMatrix::<f64>::zeros(m, n);
        for (&(r, c), v) in jac_s.iter().zip(&jac_v) {
            jac[(r, c)] += v;
        }
        let lag_grad = |nlp: &mut P, x: &[f64]| -> Vec<f64> {
            let mut g = vec![0.0; n];
            nlp.gradient(x, &mut g).expect("gradient");
            let mut v = vec![0.0; jac_s.len()];
            nlp.jacobian_values(x, &mut v).expect("jacobian");
            for gi in g.iter_mut() {
                *gi *= sigma;
            }
            for (&(r, c), val) in jac_s.iter().zip(&v) {
                g[c] += lambda[r] * val;
            }
            g
        };
        let hess_s = nlp.hessian_structure();
        assert!(hess_s.iter().all(|&(r, c)| r >= c), "upper-triangle entry");
        let mut hess_v = vec![0.0; hess_s.len()];
        nlp.hessian_values(&x, sigma, &lambda, &mut hess_v)
            .expect("hessian");
        let mut hess = DMatrix::<f64>::zeros(n, n);
        for (&(r, c), v) in hess_s.iter().zip(&hess_v) {
            hess[(r, c)] += v;
            if r != c {
                hess[(c, r)] += v;
            }
        }
        for i in 0..n {
            let mut xp = x.clone();
            let mut xm = x.clone();
            xp[i] += h;
            xm[i] -= h;
            let fd = (nlp.objective(&xp).expect("f") - nlp.objective(&xm).expect("f")) / (2.0 * h);
            assert!(
                (grad[i] - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                "{form:?}: gradient[{i}] {} vs {fd}",
                grad[i]
            );
            let mut cp = vec![0.0; m];
            let mut cm = vec![0.0; m];
            nlp.constraints(&xp, &mut cp).expect("c");
            nlp.constraints(&xm, &mut cm).expect("c");
            for r in 0..m {
                let fd = (cp[r] - cm[r]) / (2.0 * h);
                assert!(
                    (jac[(r, i)] - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                    "{form:?}: jacobian[{r},{i}] {} vs {fd}",
                    jac[(r, i)]
                );
            }
            let gp = lag_grad(nlp, &xp);
            let gm = lag_grad(nlp, &xm);
            for r in 0..n {
                let fd = (gp[r] - gm[r]) / (2.0 * h);
                assert!(
                    (hess[(r, i)] - fd).abs() <= 1e-5 * (1.0 + fd.abs()),
                    "{form:?}: hessian[{r},{i}] {} vs {fd}",
                    hess[(r, i)]
                );
            }
        }
    }
}

/// A user stage cost and path constraints, generic over the scalar.
struct Extras;

impl StageCost<2, 1> for Extras {
    fn cost<D: Scalar>(&self, stage: usize, x: &[D; 2], u: &[D; 1]) -> D {
        x[0] * x[0] * u[0] * 0.5 + (x[1] * (stage as f64 + 1.0)).sin()
    }
}

impl PathConstraints<2, 1> for Extras {
    fn count(&self) -> usize {
        2
    }

    fn value<D: Scalar>(&self, index: usize, _stage: usize, x: &[D; 2], u: &[D; 1]) -> D {
        match index {
            0 => -(x[0] * x[0]) - u[0] * u[0] + 4.0,
            _ => (x[1] * u[0]).exp() - 0.5,
        }
    }
}

#[test]
fn transcription_derivatives_with_user_cost_and_path_constraints() {
    let mut rng = ChaCha8Rng::seed_from_u64(21);
    for form in [RobustForm::Objective, RobustForm::Epigraph] {
        let sc = small_scenario(2, 1, form, HessianMode::Exact);
        let res = sc
            .resolve::<2, 1>(Pendulum::info())
            .expect("valid scenario");
        let mut nlp = TrajectoryProblem::with_extras(Pendulum::default(), res, Extras, Extras);
        assert_eq!(
            nlp.num_constraints(),
            2 + 4 * (2 + 2) + 2 + usize::from(form == RobustForm::Epigraph) * 3
        );
        check_nlp_derivatives(&mut nlp, &mut rng, &format!("{form:?} with extras"));
    }
}

#[test]
fn transcription_derivatives_pendulum() {
    check_nlp(Pendulum::default(), 11);
}

#[test]
fn transcription_derivatives_cart_pole() {
    check_nlp(CartPole::default(), 12);
}

#[test]
fn transcription_derivatives_planar_quadrotor() {
    check_nlp(robust_models::PlanarQuadrotor::default(), 13);
}

#[test]
fn planar_quadrotor_value_gradient_hessian() {
    check_model(robust_models::PlanarQuadrotor::default(), 3);
}

/// `sum_k lambda_max(S_k^-1/2 M^T P M S_k^-1/2)` for the constant `M = A + B W` of a linear model,
/// computed from scratch (the 2 x 2 symmetric eigenvalue in closed form).
fn linear_objective(
    a: &SMatrix<f64, 2, 2>,
    b: &SMatrix<f64, 2, 1>,
    p: &SMatrix<f64, 2, 2>,
    s_diag: &[[f64; 2]],
    w: [f64; 2],
) -> f64 {
    let m = a + b * SMatrix::<f64, 1, 2>::new(w[0], w[1]);
    s_diag
        .iter()
        .map(|s| {
            let si = SMatrix::<f64, 2, 2>::from_diagonal(&SVector::from([
                1.0 / s[0].sqrt(),
                1.0 / s[1].sqrt(),
            ]));
            let h = si * m.transpose() * p * m * si;
            let (t, d) = (h.trace(), h.determinant());
            t / 2.0 + ((t * t / 4.0 - d).max(0.0)).sqrt()
        })
        .sum()
}

/// Compass search on a convex function of two variables: steps halve until below `tol`.
fn compass_search(f: impl Fn([f64; 2]) -> f64, mut x: [f64; 2], tol: f64) -> [f64; 2] {
    let mut step = 1.0;
    let mut fx = f(x);
    while step > tol {
        let mut moved = false;
        for (dx, dy) in [(1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0)] {
            let y = [x[0] + dx * step, x[1] + dy * step];
            let fy = f(y);
            if fy < fx {
                x = y;
                fx = fy;
                moved = true;
                break;
            }
        }
        if !moved {
            step /= 2.0;
        }
    }
    x
}

/// For a linear model the robust term is a convex spectral-norm function of `W` alone; the
/// solver's `W` must be its minimiser, found here independently by a compass search (and, for
/// this 2-state 1-input system, in closed form: `W* = -(B^T P B)^-1 B^T P A`, the gain that
/// zeroes the `P`-weighted component of `M` along `B`, where the per-stage minimiser sets of two
/// different ellipsoids `S_k` meet).
#[test]
fn linear_model_gain_minimises_the_spectral_norm() {
    use robust_core::ipm::{Settings, Silent, Status};
    use robust_core::transcription::solve_trajectory;
    let dt = 0.1;
    let s_diag = [[1.0, 4.0], [3.0, 1.0]];
    let n = 6;
    let mut sc = Scenario::new(n, dt, vec![1.0, 0.0], vec![0.0, 0.0]);
    sc.cost.q = Some(Weight::Diagonal(vec![1.0, 0.1]));
    sc.cost.r = Some(Weight::Diagonal(vec![0.1]));
    sc.robust.form = RobustForm::Objective;
    sc.robust.alpha = 1.0;
    sc.robust.p = Some(Weight::Diagonal(vec![1.0, 2.0]));
    let stages: Vec<[f64; 2]> = (0..n).map(|k| s_diag[k % 2]).collect();
    sc.robust.s_stages = Some(
        stages
            .iter()
            .map(|s| Weight::Diagonal(s.to_vec()))
            .collect(),
    );
    let sol = solve_trajectory(
        &DoubleIntegrator::default(),
        &sc,
        &Settings::default(),
        &mut Silent,
    )
    .expect("valid scenario");
    assert_eq!(sol.status, Status::Optimal, "{}", sol.ipm.message);

    // Euler on p' = v, v' = u (m = 1).
    let a = SMatrix::<f64, 2, 2>::new(1.0, dt, 0.0, 1.0);
    let b = SMatrix::<f64, 2, 1>::new(0.0, dt);
    let p = SMatrix::<f64, 2, 2>::from_diagonal(&SVector::from([1.0, 2.0]));
    let w_search = compass_search(
        |w| linear_objective(&a, &b, &p, &stages, w),
        [0.0, 0.0],
        1e-10,
    );
    let closed = -(b.transpose() * p * a) / (b.transpose() * p * b)[(0, 0)];
    for j in 0..2 {
        assert!(
            (w_search[j] - closed[(0, j)]).abs() < 1e-6,
            "compass search {w_search:?} vs closed form {closed}"
        );
        assert!(
            (sol.gain[(0, j)] - w_search[j]).abs() < 1e-6,
            "solver W {} vs independent {w_search:?}",
            sol.gain
        );
    }
    let best = linear_objective(&a, &b, &p, &stages, w_search);
    let at_solver = linear_objective(&a, &b, &p, &stages, [sol.gain[(0, 0)], sol.gain[(0, 1)]]);
    assert!((at_solver - best).abs() < 1e-9 * best);
    let reported: f64 = sol.d_max.iter().sum();
    assert!((reported - best).abs() < 1e-8 * best);
}

/// Above the parallel threshold (2048 stages) the stage evaluations run on rayon: the gradient
/// and the constraint Jacobian still match differences.
#[test]
fn long_horizon_parallel_evaluations_match_differences() {
    let mut sc = small_scenario(2, 1, RobustForm::Constraint, HessianMode::GaussNewton);
    sc.horizon = 2500;
    sc.robust.stages = None;
    sc.robust.alpha = 0.0;
    sc.cost.q = Some(Weight::Diagonal(vec![1.0, 0.1]));
    let res = sc.resolve::<2, 1>(Pendulum::info()).expect("valid");
    let mut nlp = TrajectoryProblem::new(Pendulum::default(), res);
    let n = nlp.num_variables();
    let m = nlp.num_constraints();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let x: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let js = nlp.jacobian_structure();
    let mut jv = vec![0.0; js.len()];
    nlp.jacobian_values(&x, &mut jv).expect("jacobian");
    let mut grad = vec![0.0; n];
    nlp.gradient(&x, &mut grad).expect("gradient");
    let h = 1e-6;
    for _ in 0..20 {
        let i = rng.random_range(0..n);
        let mut xp = x.clone();
        let mut xm = x.clone();
        xp[i] += h;
        xm[i] -= h;
        let fd = (nlp.objective(&xp).expect("f") - nlp.objective(&xm).expect("f")) / (2.0 * h);
        assert!(
            (grad[i] - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
            "gradient[{i}]"
        );
        let mut cp = vec![0.0; m];
        let mut cm = vec![0.0; m];
        nlp.constraints(&xp, &mut cp).expect("c");
        nlp.constraints(&xm, &mut cm).expect("c");
        let mut col = vec![0.0; m];
        for (&(r, c), v) in js.iter().zip(&jv) {
            if c == i {
                col[r] += v;
            }
        }
        for r in 0..m {
            let fd = (cp[r] - cm[r]) / (2.0 * h);
            assert!(
                (col[r] - fd).abs() <= 1e-6 * (1.0 + fd.abs()),
                "jacobian[{r},{i}]"
            );
        }
    }
}

/// The smoothed maximum of width `mu` at `z`: its spectrum, derivatives and second derivatives
/// (with the curvature of the exact Hessian), through the passes the transcription uses.
struct Smoothed<const NX: usize, const NU: usize> {
    sd: derivatives::SecondDerivatives<NX, NU>,
    rd: robust::RobustDerivatives<NX, NU>,
    curvature: Option<robust::Curvature<NX, NU>>,
    gain: SMatrix<f64, NU, NX>,
}

impl<const NX: usize, const NU: usize> Smoothed<NX, NU> {
    fn at<M: Model<NX, NU>>(
        model: &M,
        disc: &Discretization,
        weights: &StageWeights<NX>,
        z: &[f64],
        mu: f64,
    ) -> Self {
        let (x, u, gain) = split::<NX, NU>(z);
        let j = derivatives::jacobians(model, disc, &x, &u);
        let sp = robust::spectrum(&j.a, &j.b, &gain, weights, robust::DEFAULT_EIGENGAP_TOL)
            .expect("finite")
            .smoothed(mu);
        let (sd, curvature) =
            robust::second_derivatives_with_curvature(model, disc, &x, &u, &j, &gain, weights, &sp);
        let rd = robust::derivatives_with_spectrum(&sd, &gain, weights, sp);
        Smoothed {
            sd,
            rd,
            curvature,
            gain,
        }
    }

    fn gradient(&self) -> Vec<f64> {
        flat(&self.rd)
    }

    /// The exact Hessian (`exact`) or the Gauss-Newton mode's (no curvature of `M`).
    fn hessian(&self, weights: &StageWeights<NX>, exact: bool) -> DMatrix<f64> {
        let curvature = if exact { self.curvature.as_ref() } else { None };
        let h = robust::smoothed_hessian(&self.sd, &self.gain, weights, &self.rd, curvature)
            .expect("finite");
        dense(&h)
    }
}

/// `mu ln sum_j exp(sigma_j^2 / mu)` over the singular values of `L_P^T M L_S^-T` (whose
/// squares are the eigenvalues of `H`), shifted by the largest so that nothing overflows.
fn smoothed_independent<const NX: usize>(
    m: &SMatrix<f64, NX, NX>,
    s: &SMatrix<f64, NX, NX>,
    p: &SMatrix<f64, NX, NX>,
    mu: f64,
) -> f64 {
    let ls_inv_t = s
        .cholesky()
        .expect("SPD")
        .l()
        .try_inverse()
        .expect("invertible");
    let k = p.cholesky().expect("SPD").l().transpose() * m * ls_inv_t.transpose();
    let sv = DMatrix::from_fn(NX, NX, |i, j| k[(i, j)]).singular_values();
    let top = sv.max().powi(2);
    let sum: f64 = sv.iter().map(|v| ((v * v - top) / mu).exp()).sum();
    top + mu * sum.ln()
}

/// Central differences of `f` along each coordinate of `z`, compared with `expected` (a vector
/// of the same length for a scalar `f`, or the columns of a matrix for a vector `f`).
fn assert_differences(
    z: &[f64],
    f: impl Fn(&[f64]) -> Vec<f64>,
    expected: &DMatrix<f64>,
    tol: f64,
    what: &str,
) {
    let h = 1e-6;
    for i in 0..z.len() {
        let mut zp = z.to_vec();
        let mut zm = z.to_vec();
        zp[i] += h;
        zm[i] -= h;
        let (fp, fm) = (f(&zp), f(&zm));
        for k in 0..fp.len() {
            let fd = (fp[k] - fm[k]) / (2.0 * h);
            let got = expected[(k, i)];
            assert!(
                (got - fd).abs() <= tol * (1.0 + fd.abs()),
                "{what}: [{k},{i}] {got} vs {fd}"
            );
        }
    }
}

/// The smoothed maximum's value against the singular values, its gradient against differences
/// of the value, its exact Hessian against differences of the gradient, its Gauss-Newton mode
/// against differences of the linearised term's independent gradient (and positive
/// semidefinite), and its residual Gauss-Newton Hessian against the shares' `2 J_j^T P J_j` by
/// differences, at random points and two widths relative to the top eigengap.
fn check_smoothed<M: Model<NX, NU>, const NX: usize, const NU: usize>(model: M, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let disc = Discretization {
        integrator: Integrator::Rk4,
        dt: 0.05,
    };
    for trial in 0..3 {
        let s = random_spd::<NX>(&mut rng);
        let p = random_spd::<NX>(&mut rng);
        let weights = StageWeights::new(&s, &p).expect("SPD");
        let z = random_point::<NX, NU>(&mut rng);
        let (x, u, w) = split::<NX, NU>(&z);
        let j = derivatives::jacobians(&model, &disc, &x, &u);
        let exact = robust::spectrum(&j.a, &j.b, &w, &weights, robust::DEFAULT_EIGENGAP_TOL)
            .expect("finite");
        // Widths of twice and a third of the gap between the two largest eigenvalues.
        let gap = exact.eigenvalues[0] - exact.eigenvalues[1];
        for relative in [2.0, 0.3] {
            let mu = relative * gap;
            let what = format!("trial {trial}, mu = {relative} gap");
            let sp = exact.smoothed(mu);
            let d_mu = sp.value();
            let reference = smoothed_independent(&(j.a + j.b * w), &s, &p, mu);
            assert!(
                (d_mu - reference).abs() <= 1e-10 * reference.max(1.0),
                "{what}: value {d_mu} vs {reference}"
            );
            assert!(d_mu >= sp.d_max && d_mu <= sp.d_max + mu * (NX as f64).ln() + 1e-12);
            let shares = sp.shares();
            assert!((shares.iter().sum::<f64>() - 1.0).abs() < 1e-14);
            assert!(shares[1] > 1e-6, "{what}: the second share should count");

            let here = Smoothed::at(&model, &disc, &weights, &z, mu);
            let value_at = |z: &[f64]| vec![value(&model, &disc, &weights, z, mu)];
            let g = DMatrix::from_row_slice(1, z.len(), &here.gradient());
            assert_differences(&z, value_at, &g, 1e-6, &format!("{what}: gradient"));

            let gradient_at = |z: &[f64]| Smoothed::at(&model, &disc, &weights, z, mu).gradient();
            let hx = here.hessian(&weights, true);
            assert_differences(
                &z,
                gradient_at,
                &hx,
                1e-5,
                &format!("{what}: exact Hessian"),
            );

            let h = 1e-6;
            let lin = Linearised::at(&model, &disc, &s, &p, &z, h);
            let grad_lin = |d: &[f64]| {
                let offset: Vec<f64> = d.iter().zip(&z).map(|(a, b)| a - b).collect();
                lin.gradient(&offset, Some(mu))
            };
            let gn = here.hessian(&weights, false);
            assert_differences(&z, grad_lin, &gn, 1e-5, &format!("{what}: Gauss-Newton"));
            let min_eig = gn.clone().symmetric_eigen().eigenvalues.min();
            assert!(
                min_eig >= -1e-8 * (1.0 + gn.amax()),
                "{what}: Gauss-Newton not PSD: {min_eig}"
            );

            // Residual Gauss-Newton: sum_j p_j 2 J_j^T P J_j, J_j = d(M w_j)/dz at fixed w_j.
            let n = z.len();
            let pd = DMatrix::from_fn(NX, NX, |i, j| p[(i, j)]);
            let mut reference = DMatrix::<f64>::zeros(n, n);
            for (share, wdir) in shares.iter().zip(sp.directions.iter()) {
                let jr = DMatrix::from_fn(NX, n, |r, i| (lin.dm[i] * wdir)[r]);
                reference += jr.transpose() * &pd * &jr * (2.0 * share);
            }
            let residual = dense(&robust::RobustHessian::gauss_newton(&here.rd.gauss_newton));
            let err = (&residual - &reference).amax();
            assert!(
                err <= 1e-6 * (1.0 + reference.amax()),
                "{what}: residual Gauss-Newton off by {err}"
            );
        }
    }
}

#[test]
fn smoothed_maximum_pendulum() {
    check_smoothed(Pendulum::default(), 31);
}

#[test]
fn smoothed_maximum_cart_pole() {
    check_smoothed(CartPole::default(), 32);
}

#[test]
fn smoothed_maximum_planar_quadrotor() {
    check_smoothed(robust_models::PlanarQuadrotor::default(), 33);
}

/// At an exact tie of the two eigenvalues (where `d_max` has a kink) the smoothed maximum is
/// `d_max + mu ln 2`, and its gradient and exact Hessian still match differences across the tie.
#[test]
fn smoothed_maximum_is_smooth_through_a_tie() {
    let model = DoubleIntegrator::default();
    let disc = Discretization {
        integrator: Integrator::Euler,
        dt: 0.1,
    };
    // M = [[1, dt], [-dt, 1]] (see `repeated_eigenvalue_gives_cluster_average`): M^T M is a
    // multiple of the identity.
    let weights = StageWeights::new(&SMatrix::identity(), &SMatrix::identity()).expect("SPD");
    let z = [0.3, -0.2, 0.1, -1.0, 0.0];
    let mu = 0.05;
    let here = Smoothed::at(&model, &disc, &weights, &z, mu);
    let sp = &here.rd.spectrum;
    assert_eq!(sp.cluster, 2);
    let d_max = 1.0 + disc.dt * disc.dt;
    assert!((sp.d_max - d_max).abs() < 1e-14);
    assert!((sp.value() - (d_max + mu * 2f64.ln())).abs() < 1e-14);
    assert_eq!(sp.shares(), [0.5, 0.5]);
    let value_at = |z: &[f64]| vec![value(&model, &disc, &weights, z, mu)];
    let g = DMatrix::from_row_slice(1, z.len(), &here.gradient());
    assert_differences(&z, value_at, &g, 1e-6, "gradient at the tie");
    let gradient_at = |z: &[f64]| Smoothed::at(&model, &disc, &weights, z, mu).gradient();
    let hx = here.hessian(&weights, true);
    assert_differences(&z, gradient_at, &hx, 1e-5, "exact Hessian at the tie");
}

/// The transcribed NLP's derivatives with the smoothed maximum, for the three forms that carry
/// `d_max` (exact Hessian), against central differences.
#[test]
fn transcription_derivatives_with_the_smoothed_maximum() {
    fn check<M: Model<NX, NU>, const NX: usize, const NU: usize>(model: M, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for form in [
            RobustForm::Objective,
            RobustForm::Constraint,
            RobustForm::Epigraph,
        ] {
            let mut sc = small_scenario(NX, NU, form, HessianMode::Exact);
            sc.robust.smoothing = 0.3;
            let res = sc.resolve::<NX, NU>(M::info()).expect("valid scenario");
            let mut nlp = TrajectoryProblem::new(model.clone(), res);
            check_nlp_derivatives(&mut nlp, &mut rng, &format!("{form:?}, smoothed"));
        }
    }
    check(Pendulum::default(), 41);
    check(CartPole::default(), 42);
}
