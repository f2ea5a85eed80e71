//! Cost of the discrete map and its derivatives, in nanoseconds per evaluation.
//!
//! In: the pendulum (2 states, 1 control) and the planar quadrotor (6 states, 2 controls) from
//! `robust-models`, with Euler and RK4. Out: a table on stdout of ns per call of the plain `f64`
//! step, of [`jacobians`] (F, A, B), of [`second_derivatives`] (F, A, B and every second
//! derivative), of [`third_derivatives`], and of the alternatives the library was chosen
//! against: one hyper-dual pass for A and B, hyper-duals instead of second-order duals for `fxx`,
//! and `num-dual`'s absent derivative parts for constants instead of stored zeros. The
//! `stage scalar` rows time the transcription's passes over a user stage cost or path
//! constraint, seeded by [`seeding`] against absent parts.
//!
//! The `callbacks` rows time one iteration's worth of the transcription's callbacks on the
//! pendulum at 10,000 and 100,000 stages, one and two threads, in ns per stage.
//!
//! Run with `cargo bench -p robust-core --bench derivatives [-- FILTER]` (bench profile: fat
//! LTO); FILTER picks `pendulum`, `hand-pendulum`, `planar-quadrotor` or `callbacks`.

use nalgebra::{SMatrix, SVector};
use num_dual::{Dual2SVec64, DualSVec64, HyperDualSVec64};
use robust_core::derivatives::seeding::{self, dual, dual2, hyper};
use robust_core::derivatives::{
    Discretization, Integrator, Jacobians, jacobians, second_derivatives, third_derivatives,
};
use robust_core::nlp::NlpProblem;
use robust_core::robust;
use robust_core::transcription::{HessianMode, TrajectoryProblem};
use robust_core::{Model, ModelError, ModelInfo, Scalar};
use robust_models::{Pendulum, PlanarQuadrotor};
use std::array;
use std::hint::black_box;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

/// Points evaluated in turn, so that no single input is specialised for.
const POINTS: usize = 64;
/// Timed repetitions per case; the fastest is reported (the machine is shared: slower
/// repetitions measure the other processes, and short ones are more often left alone).
const REPEATS: usize = 41;
/// Minimum duration of one repetition.
const MIN_TIME: Duration = Duration::from_millis(5);

/// Set when the binary runs without `--bench` (as `cargo test --benches` does): one sweep per
/// case, to check that everything runs, with figures that mean nothing.
static SMOKE: AtomicBool = AtomicBool::new(false);

/// Best ns per call of `f` over the points, of [`REPEATS`] repetitions.
fn time<P, R>(points: &[P], mut f: impl FnMut(&P) -> R) -> f64 {
    if SMOKE.load(Ordering::Relaxed) {
        let t = Instant::now();
        for p in points {
            black_box(f(black_box(p)));
        }
        return t.elapsed().as_nanos() as f64 / points.len() as f64;
    }
    // Calibrate the number of sweeps so that one repetition lasts at least MIN_TIME.
    let mut sweeps = 1usize;
    loop {
        let t = Instant::now();
        for _ in 0..sweeps {
            for p in points {
                black_box(f(black_box(p)));
            }
        }
        if t.elapsed() >= MIN_TIME / 4 {
            break;
        }
        sweeps *= 2;
    }
    sweeps *= 4;
    (0..REPEATS)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..sweeps {
                for p in points {
                    black_box(f(black_box(p)));
                }
            }
            t.elapsed().as_nanos() as f64 / (sweeps * points.len()) as f64
        })
        .fold(f64::INFINITY, f64::min)
}

/// A, B from two first-order passes, with the duals built by `make(re, dir)`.
fn two_passes<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    m: &M,
    d: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
    make_x: impl Fn(f64, Option<usize>) -> DualSVec64<NX>,
    make_u: impl Fn(f64, Option<usize>) -> DualSVec64<NU>,
) -> Jacobians<NX, NU> {
    let mut out = Jacobians {
        f: SVector::from(d.step(m, x, u)),
        a: SMatrix::zeros(),
        b: SMatrix::zeros(),
    };
    let xs: [DualSVec64<NX>; NX] = array::from_fn(|i| make_x(x[i], Some(i)));
    let us: [DualSVec64<NX>; NU] = array::from_fn(|i| make_x(u[i], None));
    for (i, yi) in d.step(m, &xs, &us).iter().enumerate() {
        if let Some(g) = &yi.eps.0 {
            out.a.set_row(i, &g.transpose());
        }
    }
    let xs: [DualSVec64<NU>; NX] = array::from_fn(|i| make_u(x[i], None));
    let us: [DualSVec64<NU>; NU] = array::from_fn(|i| make_u(u[i], Some(i)));
    for (i, yi) in d.step(m, &xs, &us).iter().enumerate() {
        if let Some(g) = &yi.eps.0 {
            out.b.set_row(i, &g.transpose());
        }
    }
    out
}

/// `num-dual`'s own constructor: derivative parts of constants absent rather than zero.
fn dual_absent<const N: usize>(re: f64, dir: Option<usize>) -> DualSVec64<N> {
    match dir {
        Some(i) => DualSVec64::from_re(re).derivative(i),
        None => DualSVec64::from_re(re),
    }
}

/// A stage scalar (a user stage cost or path constraint) touching every state and control.
fn stage_scalar<D: Scalar, const NX: usize, const NU: usize>(x: &[D; NX], u: &[D; NU]) -> D {
    let mut sq = D::one();
    let mut v = D::zero();
    for (i, xi) in x.iter().enumerate() {
        sq += *xi * *xi;
        v += xi.sin() * u[i % NU];
    }
    v + sq.sqrt() + u.iter().fold(D::zero(), |s, ua| s + *ua * *ua * 0.1)
}

/// The transcription's stage-scalar passes (value and gradient over `x` then `u`; Hessian
/// blocks `xx`, `uu`, `xu`), with the duals built by the seeding module or with `num-dual`'s
/// absent parts (how they were built before), summed so that nothing is optimised away.
fn stage_scalar_derivatives<const NX: usize, const NU: usize>(
    x: &[f64; NX],
    u: &[f64; NU],
    absent: bool,
    hessian: bool,
) -> f64 {
    if !hessian {
        let (xs, us): ([DualSVec64<NX>; NX], _) = if absent {
            seeding::over_x(x, u, dual_absent)
        } else {
            seeding::over_x(x, u, dual)
        };
        let rx = stage_scalar(&xs, &us);
        let (xs, us): ([DualSVec64<NU>; NX], _) = if absent {
            seeding::over_u(x, u, dual_absent)
        } else {
            seeding::over_u(x, u, dual)
        };
        let ru = stage_scalar(&xs, &us);
        return rx.re + rx.eps.0.map_or(0.0, |m| m.sum()) + ru.eps.0.map_or(0.0, |m| m.sum());
    }
    let (xs, us): ([Dual2SVec64<NX>; NX], _) = if absent {
        seeding::over_x(x, u, dual2_absent)
    } else {
        seeding::over_x(x, u, dual2)
    };
    let hxx = stage_scalar(&xs, &us).v2.0.map_or(0.0, |m| m.sum());
    let (xs, us): ([Dual2SVec64<NU>; NX], _) = if absent {
        seeding::over_u(x, u, dual2_absent)
    } else {
        seeding::over_u(x, u, dual2)
    };
    let huu = stage_scalar(&xs, &us).v2.0.map_or(0.0, |m| m.sum());
    let (xs, us): ([HyperDualSVec64<NX, NU>; NX], [HyperDualSVec64<NX, NU>; NU]) = if absent {
        (
            array::from_fn(|i| HyperDualSVec64::from_re(x[i]).derivative1(i)),
            array::from_fn(|a| HyperDualSVec64::from_re(u[a]).derivative2(a)),
        )
    } else {
        seeding::over_x_then_u(x, u)
    };
    let hxu = stage_scalar(&xs, &us).eps1eps2.0.map_or(0.0, |m| m.sum());
    hxx + huu + hxu
}

/// `num-dual`'s own second-order constructor: constants' derivative parts absent.
fn dual2_absent<const N: usize>(re: f64, dir: Option<usize>) -> Dual2SVec64<N> {
    match dir {
        Some(i) => Dual2SVec64::from_re(re).derivative(i),
        None => Dual2SVec64::from_re(re),
    }
}

/// ns per call of `f` over `sweeps` sweeps of the points.
fn sweep<P, R>(points: &[P], f: &mut impl FnMut(&P) -> R, sweeps: usize) -> f64 {
    let t = Instant::now();
    for _ in 0..sweeps {
        for p in points {
            black_box(f(black_box(p)));
        }
    }
    t.elapsed().as_nanos() as f64 / (sweeps * points.len()) as f64
}

/// Best ns per call of `a` and of `b` over the points, their repetitions interleaved (`a`, `b`,
/// `a`, ...) so that both see the same load of a shared machine.
fn time_pair<P, R>(
    points: &[P],
    mut a: impl FnMut(&P) -> R,
    mut b: impl FnMut(&P) -> R,
) -> [f64; 2] {
    if SMOKE.load(Ordering::Relaxed) {
        return [sweep(points, &mut a, 1), sweep(points, &mut b, 1)];
    }
    let mut sweeps = 1usize;
    loop {
        let t = Instant::now();
        sweep(points, &mut a, sweeps);
        if t.elapsed() >= MIN_TIME / 4 {
            break;
        }
        sweeps *= 2;
    }
    sweeps *= 4;
    let mut best = [f64::INFINITY; 2];
    for _ in 0..REPEATS {
        best[0] = best[0].min(sweep(points, &mut a, sweeps));
        best[1] = best[1].min(sweep(points, &mut b, sweeps));
    }
    best
}

/// The stage-scalar rows: the seeding module's duals against absent parts, interleaved.
fn bench_stage_scalar<const NX: usize, const NU: usize>(name: &str) {
    let points: Vec<([f64; NX], [f64; NU])> = (0..POINTS)
        .map(|k| {
            let v =
                |j: usize| ((k * 7 + j * 13) as f64 * 0.618_033_988_749_895).fract() * 2.0 - 1.0;
            (array::from_fn(v), array::from_fn(|j| v(NX + j)))
        })
        .collect();
    let label = format!("{name} ({NX}x{NU}) stage scalar");
    for (what, hessian) in [("gradient", false), ("Hessian", true)] {
        let [seeded, absent] = time_pair(
            &points,
            |(x, u)| stage_scalar_derivatives(x, u, false, hessian),
            |(x, u)| stage_scalar_derivatives(x, u, true, hessian),
        );
        println!(
            "{label:<28} {:<36} {seeded:>10.1} ns",
            format!("{what}: seeding module")
        );
        println!(
            "{label:<28} {:<36} {absent:>10.1} ns",
            format!("{what}: absent parts")
        );
    }
}

/// A, B from one pass of hyper-duals with `x` in the first and `u` in the second directions.
fn jacobians_one_hyperdual_pass<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    m: &M,
    d: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
) -> Jacobians<NX, NU> {
    let xs: [HyperDualSVec64<NX, NU>; NX] = array::from_fn(|i| hyper(x[i], Some(i), None));
    let us: [HyperDualSVec64<NX, NU>; NU] = array::from_fn(|i| hyper(u[i], None, Some(i)));
    let mut out = Jacobians {
        f: SVector::from(d.step(m, x, u)),
        a: SMatrix::zeros(),
        b: SMatrix::zeros(),
    };
    for (i, yi) in d.step(m, &xs, &us).iter().enumerate() {
        if let Some(g) = &yi.eps1.0 {
            out.a.set_row(i, &g.transpose());
        }
        if let Some(g) = &yi.eps2.0 {
            out.b.set_row(i, g);
        }
    }
    out
}

/// `fxx` from hyper-duals with `x` in both direction sets (the alternative to `Dual2SVec64`).
fn fxx_hyperdual<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    m: &M,
    d: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
) -> [SMatrix<f64, NX, NX>; NX] {
    let xs: [HyperDualSVec64<NX, NX>; NX] = array::from_fn(|i| hyper(x[i], Some(i), Some(i)));
    let us: [HyperDualSVec64<NX, NX>; NU] = array::from_fn(|i| hyper(u[i], None, None));
    d.step(m, &xs, &us)
        .map(|v| v.eps1eps2.0.unwrap_or_else(SMatrix::zeros))
}

/// `fxx` alone from second-order duals over `x` (what [`second_derivatives`] uses).
fn fxx_dual2<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    m: &M,
    d: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
) -> [SMatrix<f64, NX, NX>; NX] {
    let xs: [Dual2SVec64<NX>; NX] = array::from_fn(|i| dual2(x[i], Some(i)));
    let us: [Dual2SVec64<NX>; NU] = array::from_fn(|i| dual2(u[i], None));
    d.step(m, &xs, &us)
        .map(|v| v.v2.0.unwrap_or_else(SMatrix::zeros))
}

/// The pendulum of `robust-models` written by hand, with its parameters kept as `f64`: the
/// reference for the `model!` expansion, which binds parameters as `f64` too (it once bound
/// them as scalars `D`, making every product with a parameter a dual-by-dual product).
#[derive(Clone, Default)]
struct HandPendulum(Pendulum);

impl Model<2, 1> for HandPendulum {
    fn info() -> &'static ModelInfo {
        <Pendulum as Model<2, 1>>::info()
    }
    fn params(&self) -> Vec<f64> {
        self.0.params()
    }
    fn set_param(&mut self, name: &str, value: f64) -> Result<(), ModelError> {
        self.0.set_param(name, value)
    }
    fn dynamics<D: Scalar>(&self, x: &[D; 2], u: &[D; 1]) -> [D; 2] {
        let Pendulum { m, l, b, g } = self.0;
        let inertia = m * l * l;
        [x[1], (u[0] - x[1] * b - x[0].sin() * (m * g * l)) / inertia]
    }
}

fn bench_model<M: Model<NX, NU> + Default, const NX: usize, const NU: usize>(name: &str) {
    let m = M::default();
    // Deterministic points in [-1, 1] (a Weyl sequence; no randomness needed for timing).
    let points: Vec<([f64; NX], [f64; NU])> = (0..POINTS)
        .map(|k| {
            let v =
                |j: usize| ((k * 7 + j * 13) as f64 * 0.618_033_988_749_895).fract() * 2.0 - 1.0;
            (array::from_fn(v), array::from_fn(|j| v(NX + j)))
        })
        .collect();
    for integrator in [Integrator::Euler, Integrator::Rk4] {
        let d = match Discretization::new(integrator, 0.02) {
            Ok(d) => d,
            Err(e) => panic!("bench step rejected: {e}"),
        };
        let label = format!("{name} ({NX}x{NU}) {integrator:?}");
        let rows = [
            ("F (f64)", time(&points, |(x, u)| d.step(&m, x, u))),
            (
                "F, A, B: jacobians",
                time(&points, |(x, u)| jacobians(&m, &d, x, u)),
            ),
            (
                "F, A, B: two passes, stored zeros",
                time(&points, |(x, u)| two_passes(&m, &d, x, u, dual, dual)),
            ),
            (
                "F, A, B: two passes, absent parts",
                time(&points, |(x, u)| {
                    two_passes(&m, &d, x, u, dual_absent, dual_absent)
                }),
            ),
            (
                "F, A, B: one hyper-dual pass",
                time(&points, |(x, u)| jacobians_one_hyperdual_pass(&m, &d, x, u)),
            ),
            (
                "F, A, B, 2nd: second_derivatives",
                time(&points, |(x, u)| second_derivatives(&m, &d, x, u)),
            ),
            (
                "F .. 3rd: third_derivatives",
                time(&points, |(x, u)| third_derivatives(&m, &d, x, u)),
            ),
            (
                "fxx only: Dual2SVec64",
                time(&points, |(x, u)| fxx_dual2(&m, &d, x, u)),
            ),
            (
                "fxx only: HyperDualSVec64<NX,NX>",
                time(&points, |(x, u)| fxx_hyperdual(&m, &d, x, u)),
            ),
        ];
        for (what, ns) in rows {
            println!("{label:<28} {what:<36} {ns:>10.1} ns");
        }
    }
}

/// The robust term's pieces at one stage, in the order a solver iteration calls them: values
/// (`F`, `A`, `B`, the spectrum), derivatives (second derivatives of `F`, Danskin gradient and
/// Gauss-Newton Hessian), and the two Hessians of the term.
fn bench_robust_stage<M: Model<NX, NU> + Default, const NX: usize, const NU: usize>(name: &str) {
    let m = M::default();
    let d = Discretization::new(Integrator::Euler, 1.0 / 30.0).expect("valid step");
    let s = SMatrix::<f64, NX, NX>::from_fn(|i, j| if i == j { 1.0 + i as f64 } else { 0.0 });
    let weights = robust::StageWeights::new(&s, &SMatrix::identity()).expect("weights");
    let gain = SMatrix::<f64, NU, NX>::from_fn(|a, b| 0.5 - 0.3 * (a + b) as f64);
    let tol = robust::DEFAULT_EIGENGAP_TOL;
    let points: Vec<([f64; NX], [f64; NU])> = (0..POINTS)
        .map(|k| {
            let v =
                |j: usize| ((k * 7 + j * 13) as f64 * 0.618_033_988_749_895).fract() * 2.0 - 1.0;
            (array::from_fn(v), array::from_fn(|j| v(NX + j)))
        })
        .collect();
    let stages: Vec<_> = points
        .iter()
        .map(|(x, u)| {
            let sd = second_derivatives(&m, &d, x, u);
            let rd = robust::derivatives(&sd, &gain, &weights, tol).expect("robust derivatives");
            (*x, *u, sd, rd)
        })
        .collect();
    let label = format!("{name} ({NX}x{NU}) Euler");
    let rows = [
        (
            "spectrum",
            time(&stages, |(_, _, sd, _)| {
                robust::spectrum(&sd.first.a, &sd.first.b, &gain, &weights, tol)
            }),
        ),
        (
            "robust::derivatives",
            time(&stages, |(_, _, sd, _)| {
                robust::derivatives(sd, &gain, &weights, tol)
            }),
        ),
        (
            "spectral_gauss_newton",
            time(&stages, |(_, _, sd, rd)| {
                robust::spectral_gauss_newton(sd, &gain, &weights, rd)
            }),
        ),
        (
            "exact_hessian",
            time(&stages, |(x, u, sd, rd)| {
                robust::exact_hessian(&m, &d, x, u, sd, &gain, &weights, rd)
            }),
        ),
    ];
    for (what, ns) in rows {
        println!("{label:<28} {what:<36} {ns:>10.1} ns");
    }
}

/// One iteration's callbacks of the transcribed pendulum (default scenario, robust term in the
/// objective) at `horizon` stages on a pool of `threads`, in ns per stage: the values at a new
/// point (objective and constraints), the first derivatives (gradient and Jacobian) and the
/// Lagrangian Hessian. The point alternates between two, so that every call recomputes; the
/// fastest of a few repetitions is reported.
fn bench_callbacks(horizon: usize, hessian: HessianMode, threads: usize) {
    let mut sc = robust_models::scenarios::default_scenario("pendulum").expect("registered");
    sc.horizon = horizon;
    sc.hessian = hessian;
    let res = sc
        .resolve::<2, 1>(Pendulum::info())
        .expect("valid scenario");
    let mut nlp = TrajectoryProblem::new(Pendulum::default(), res);
    let (n, m) = (nlp.num_variables(), nlp.num_constraints());
    let mut x0 = vec![0.0; n];
    nlp.initial_point(&mut x0);
    let points: Vec<Vec<f64>> = (0..2)
        .map(|p| {
            x0.iter()
                .enumerate()
                .map(|(i, v)| v + 0.3 * ((i * 7 + p * 13) as f64 * 0.618_033_988_749_895).fract())
                .collect()
        })
        .collect();
    let lambda: Vec<f64> = (0..m).map(|i| (i as f64 * 0.37).sin()).collect();
    let mut c = vec![0.0; m];
    let mut g = vec![0.0; n];
    let mut jac = vec![0.0; nlp.jacobian_structure().len()];
    let mut hess = vec![0.0; nlp.hessian_structure().len()];
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    let repeats = if SMOKE.load(Ordering::Relaxed) { 1 } else { 9 };
    let mut best = [f64::INFINITY; 3];
    pool.install(|| {
        for r in 0..repeats {
            let x = &points[r % 2];
            let t = Instant::now();
            black_box(nlp.objective(x).expect("objective"));
            nlp.constraints(x, &mut c).expect("constraints");
            let t1 = t.elapsed();
            nlp.gradient(x, &mut g).expect("gradient");
            nlp.jacobian_values(x, &mut jac).expect("jacobian");
            let t2 = t.elapsed();
            nlp.hessian_values(x, 1.0, &lambda, &mut hess)
                .expect("hessian");
            let t3 = t.elapsed();
            let times = [t1, t2 - t1, t3 - t2];
            for (b, t) in best.iter_mut().zip(times) {
                *b = b.min(t.as_nanos() as f64 / horizon as f64);
            }
        }
    });
    let label = format!("pendulum N={horizon} {hessian:?} {threads} thr");
    println!(
        "{label:<40} values {:>7.1}  first {:>7.1}  hessian {:>7.1}  total {:>7.1} ns/stage",
        best[0],
        best[1],
        best[2],
        best.iter().sum::<f64>()
    );
}

fn main() {
    // `cargo bench` passes `--bench`; any other argument is a filter on the model name.
    if !std::env::args().any(|a| a == "--bench") {
        SMOKE.store(true, Ordering::Relaxed);
        println!("smoke run (no --bench): one sweep per case, figures not meaningful");
    }
    let filter: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let wanted = |name: &str| filter.is_empty() || filter.iter().any(|f| name.contains(f.as_str()));
    println!(
        "{:<28} {:<36} {:>13}",
        "model, integrator", "evaluation", "time per call"
    );
    if wanted("pendulum") {
        bench_model::<Pendulum, { Pendulum::NX }, { Pendulum::NU }>("pendulum");
        bench_stage_scalar::<{ Pendulum::NX }, { Pendulum::NU }>("pendulum");
        bench_robust_stage::<Pendulum, { Pendulum::NX }, { Pendulum::NU }>("pendulum");
    }
    if wanted("hand-pendulum") {
        // Same equations as the macro's pendulum: check before timing.
        let (hand, generated) = (HandPendulum::default(), Pendulum::default());
        let d = Discretization::new(Integrator::Rk4, 0.02).expect("valid step");
        let (x, u) = ([0.4, -0.3], [0.2]);
        let (jh, jg) = (
            jacobians(&hand, &d, &x, &u),
            jacobians(&generated, &d, &x, &u),
        );
        assert!((jh.a - jg.a).abs().max() < 1e-14 && (jh.f - jg.f).abs().max() < 1e-15);
        bench_model::<HandPendulum, 2, 1>("hand-pendulum");
        bench_robust_stage::<HandPendulum, 2, 1>("hand-pendulum");
    }
    if wanted("callbacks") {
        for horizon in [10_000, 100_000] {
            for hessian in [HessianMode::Exact, HessianMode::GaussNewton] {
                for threads in [1, 2] {
                    bench_callbacks(horizon, hessian, threads);
                }
            }
        }
    }
    if wanted("planar-quadrotor") {
        bench_model::<PlanarQuadrotor, { PlanarQuadrotor::NX }, { PlanarQuadrotor::NU }>(
            "planar-quadrotor",
        );
        bench_stage_scalar::<{ PlanarQuadrotor::NX }, { PlanarQuadrotor::NU }>("planar-quadrotor");
    }
}
