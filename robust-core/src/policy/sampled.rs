//! The sampled worst case of the nonlinear closed loop on the boundary of each stage's ellipsoid.
//!
//! In: a model's discrete step `F`, a [`PolicyClass`], the stage weights `S_k^-1/2` and `P`, and
//! a number of samples. Out: per robust stage the smooth maximum over fixed directions `s_j` of
//!
//! ```text
//! g_j = (F(x_k + d_j, u_k + pi(theta, theta_k, x_k, d_j)) - F(x_k, u_k))^T P (..),
//! d_j = S_k^-1/2 s_j,
//! ```
//!
//! the full nonlinear closed loop, where the paper's `d_max,k` sees only the linearisation
//! `M_k = A_k + B_k K_k` (for linear `F` and `pi` the maximum over all unit `s` is `d_max,k`).
//! The maximum is smoothed by the power mean `(sum_j g_j^p)^(1/p)`, an upper bound of
//! `max_j g_j` within a factor `n^(1/p)` for `n` directions, free of any scale. Its value,
//! gradient and Hessian in `z = (x_k, u_k, theta_k, theta)` come from num-dual
//! ([`WorstCaseTerm`], used by [`super::PolicyProblem::with_worst_case`]).

use super::PolicyClass;
use crate::derivatives::Discretization;
use crate::model::{Model, Scalar};
use nalgebra::{Const, SMatrix, SVector, U1};
use num_dual::{DualSVec64, HyperDualSVec64};

/// Entries of `z` per chunk of the derivatives' passes: each gradient pass gives `CHUNK`
/// entries, each Hessian pass one `CHUNK x CHUNK` block.
const CHUNK: usize = 4;

/// A dual over one chunk of `z`, the scalar of one gradient pass.
type ChunkedDual = DualSVec64<CHUNK>;

/// A hyper-dual over two chunks of `z`, the scalar of one Hessian pass.
type Chunked = HyperDualSVec64<CHUNK, CHUNK>;

/// Default exponent `p` of the power mean that smooths the maximum over the directions: the
/// smooth value exceeds the maximum by at most a factor `n^(1/p)` (1.06 for 16 directions).
pub const DEFAULT_POWER: f64 = 50.0;

/// Fixed unit directions `s_j` for `samples = M`: for `nx = 2`, `2M` directions evenly spread
/// on the circle; otherwise `+-e_i` and `+-(e_i +- e_j) / sqrt 2` (`M` unused, at least 1).
pub fn directions<const NX: usize>(samples: usize) -> Vec<SVector<f64, NX>> {
    if NX == 2 {
        let n = 2 * samples.max(1);
        return (0..n)
            .map(|i| {
                let a = std::f64::consts::PI * i as f64 / samples.max(1) as f64;
                SVector::<f64, NX>::from_fn(|r, _| if r == 0 { a.cos() } else { a.sin() })
            })
            .collect();
    }
    let mut out = Vec::new();
    for i in 0..NX {
        for sign in [1.0, -1.0] {
            out.push(SVector::<f64, NX>::from_fn(
                |r, _| if r == i { sign } else { 0.0 },
            ));
        }
        for j in i + 1..NX {
            for (si, sj) in [(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)] {
                let h = std::f64::consts::FRAC_1_SQRT_2;
                out.push(SVector::<f64, NX>::from_fn(|r, _| {
                    if r == i {
                        si * h
                    } else if r == j {
                        sj * h
                    } else {
                        0.0
                    }
                }));
            }
        }
    }
    out
}

/// The discrete step of a model behind a trait object, for the scalars the term needs.
pub(crate) trait Step<const NX: usize, const NU: usize>: Send + Sync {
    fn f64(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NX];
    fn chunked_dual(&self, x: &[ChunkedDual; NX], u: &[ChunkedDual; NU]) -> [ChunkedDual; NX];
    fn chunked(&self, x: &[Chunked; NX], u: &[Chunked; NU]) -> [Chunked; NX];
}

struct ModelStep<M> {
    model: M,
    disc: Discretization,
}

impl<M: Model<NX, NU>, const NX: usize, const NU: usize> Step<NX, NU> for ModelStep<M> {
    fn f64(&self, x: &[f64; NX], u: &[f64; NU]) -> [f64; NX] {
        self.disc.step(&self.model, x, u)
    }
    fn chunked_dual(&self, x: &[ChunkedDual; NX], u: &[ChunkedDual; NU]) -> [ChunkedDual; NX] {
        self.disc.step(&self.model, x, u)
    }
    fn chunked(&self, x: &[Chunked; NX], u: &[Chunked; NU]) -> [Chunked; NX] {
        self.disc.step(&self.model, x, u)
    }
}

/// The weights of one stage of the sampled term.
#[derive(Debug, Clone, Copy)]
struct StageTerm<const NX: usize> {
    /// The stage `k`.
    stage: usize,
    s_inv_sqrt: SMatrix<f64, NX, NX>,
}

/// The sampled worst-case term `alpha sum_k smax_j g_j` of a model, its weights and directions.
pub struct WorstCaseTerm<const NX: usize, const NU: usize> {
    step: Box<dyn Step<NX, NU>>,
    alpha: f64,
    power: f64,
    p: SMatrix<f64, NX, NX>,
    stages: Vec<StageTerm<NX>>,
    directions: Vec<SVector<f64, NX>>,
}

impl<const NX: usize, const NU: usize> std::fmt::Debug for WorstCaseTerm<NX, NU> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("WorstCaseTerm")
            .field("alpha", &self.alpha)
            .field("power", &self.power)
            .field("stages", &self.stages.len())
            .field("directions", &self.directions.len())
            .finish_non_exhaustive()
    }
}

impl<const NX: usize, const NU: usize> WorstCaseTerm<NX, NU> {
    /// The term of `model` stepped by `disc`, with weight `alpha`, deviation weight `P`, the
    /// stages `k` with their `S_k^-1/2`, and the directions of [`directions`]`(samples)`.
    pub fn new<M: Model<NX, NU>>(
        model: M,
        disc: Discretization,
        alpha: f64,
        p: SMatrix<f64, NX, NX>,
        stages: Vec<(usize, SMatrix<f64, NX, NX>)>,
        samples: usize,
    ) -> Self {
        WorstCaseTerm {
            step: Box::new(ModelStep { model, disc }),
            alpha,
            power: DEFAULT_POWER,
            p,
            stages: stages
                .into_iter()
                .map(|(stage, s_inv_sqrt)| StageTerm { stage, s_inv_sqrt })
                .collect(),
            directions: directions::<NX>(samples),
        }
    }

    /// The same term with the power-mean exponent `p` (at least 1; larger is closer to the max).
    pub fn with_power(mut self, power: f64) -> Self {
        self.power = power.max(1.0);
        self
    }

    /// The weight `alpha`.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// The number of directions.
    pub fn direction_count(&self) -> usize {
        self.directions.len()
    }

    /// The stages the term applies to.
    pub fn stages(&self) -> impl Iterator<Item = usize> + '_ {
        self.stages.iter().map(|s| s.stage)
    }

    /// `g_j` of every direction at stage entry `i`, stepped in the scalar of `step`.
    fn stage_samples<D: Scalar, C: PolicyClass<NX, NU>>(
        &self,
        step: &StepFn<'_, D, NX, NU>,
        class: &C,
        i: usize,
        z: &[D],
    ) -> Vec<D> {
        samples(
            step,
            class,
            &self.p,
            &self.stages[i].s_inv_sqrt,
            &self.directions,
            z,
        )
    }

    /// The largest `g_j` of stage entry `i` (no smoothing), in f64.
    pub fn max_sample<C: PolicyClass<NX, NU>>(&self, class: &C, i: usize, z: &[f64]) -> f64 {
        let g = self.stage_samples(&|x, u| self.step.f64(x, u), class, i, z);
        g.into_iter().fold(0.0, f64::max)
    }

    /// The smoothed value `smax_j g_j` (without `alpha`) of stage entry `i` at
    /// `z = (x_k, u_k, theta_k, theta)`.
    pub fn value<C: PolicyClass<NX, NU>>(&self, class: &C, i: usize, z: &[f64]) -> f64 {
        let g = self.stage_samples(&|x, u| self.step.f64(x, u), class, i, z);
        power_mean(&g, self.power)
    }

    /// The gradient of [`WorstCaseTerm::value`] in `z`, one pass per chunk of four
    /// entries (a dual number over the chunk's directions).
    pub fn gradient<C: PolicyClass<NX, NU>>(&self, class: &C, i: usize, z: &[f64]) -> Vec<f64> {
        let nz = z.len();
        let mut out = vec![0.0; nz];
        let mut zd: Vec<ChunkedDual> = z.iter().map(|&v| ChunkedDual::from_re(v)).collect();
        for c in 0..nz.div_ceil(CHUNK) {
            let entries = chunk(c, nz);
            for p in entries.clone() {
                zd[p] = ChunkedDual::from_re(z[p]).derivative(p % CHUNK);
            }
            let g = self.stage_samples(&|x, u| self.step.chunked_dual(x, u), class, i, &zd);
            let grad = power_mean(&g, self.power)
                .eps
                .unwrap_generic(Const::<CHUNK>, U1);
            for p in entries {
                out[p] = grad[p % CHUNK];
                zd[p] = ChunkedDual::from_re(z[p]);
            }
        }
        out
    }

    /// The lower triangle `(a, b)`, `b <= a`, of the Hessian of [`WorstCaseTerm::value`] in
    /// `z`, row by row.
    ///
    /// Each pass seeds two chunks of four entries of `z` (the first and second directions
    /// of a hyper-dual) and gives their block of the Hessian: `c (c + 1) / 2` passes for
    /// `c = ceil(nz / 4)` chunks instead of `nz (nz + 1) / 2`, and the entries outside the
    /// two chunks carry no derivative parts.
    pub fn hessian<C: PolicyClass<NX, NU>>(&self, class: &C, i: usize, z: &[f64]) -> Vec<f64> {
        let nz = z.len();
        let mut out = vec![0.0; nz * (nz + 1) / 2];
        let mut zd: Vec<Chunked> = z.iter().map(|&v| Chunked::from_re(v)).collect();
        for bi in 0..nz.div_ceil(CHUNK) {
            for bj in 0..=bi {
                for p in chunk(bi, nz).chain(chunk(bj, nz)) {
                    let mut v = Chunked::from_re(z[p]);
                    if p / CHUNK == bi {
                        v = v.derivative1(p % CHUNK);
                    }
                    if p / CHUNK == bj {
                        v = v.derivative2(p % CHUNK);
                    }
                    zd[p] = v;
                }
                let g = self.stage_samples(&|x, u| self.step.chunked(x, u), class, i, &zd);
                let block = power_mean(&g, self.power)
                    .eps1eps2
                    .unwrap_generic(Const::<CHUNK>, Const::<CHUNK>);
                for a in chunk(bi, nz) {
                    for b in chunk(bj, nz).filter(|&b| b <= a) {
                        out[a * (a + 1) / 2 + b] = block[(a % CHUNK, b % CHUNK)];
                    }
                }
                for p in chunk(bi, nz).chain(chunk(bj, nz)) {
                    zd[p] = Chunked::from_re(z[p]);
                }
            }
        }
        out
    }
}

/// The entries of chunk `c` of a vector of `n`.
fn chunk(c: usize, n: usize) -> std::ops::Range<usize> {
    c * CHUNK..((c + 1) * CHUNK).min(n)
}

/// A discrete step in one scalar type.
type StepFn<'a, D, const NX: usize, const NU: usize> = dyn Fn(&[D; NX], &[D; NU]) -> [D; NX] + 'a;

/// `g_j` for every direction at `z = (x_k, u_k, theta_k, theta)` (lengths from the class).
fn samples<D: Scalar, C: PolicyClass<NX, NU>, const NX: usize, const NU: usize>(
    step: &StepFn<'_, D, NX, NU>,
    class: &C,
    p: &SMatrix<f64, NX, NX>,
    s_inv_sqrt: &SMatrix<f64, NX, NX>,
    directions: &[SVector<f64, NX>],
    z: &[D],
) -> Vec<D> {
    let ntk = class.stage_params();
    let x: [D; NX] = std::array::from_fn(|i| z[i]);
    let u: [D; NU] = std::array::from_fn(|i| z[NX + i]);
    let tk = &z[NX + NU..NX + NU + ntk];
    let th = &z[NX + NU + ntk..];
    let nominal = step(&x, &u);
    directions
        .iter()
        .map(|s| {
            let d = s_inv_sqrt * s;
            let dx: [D; NX] = std::array::from_fn(|i| D::from(d[i]));
            let du = class.feedback(th, tk, &x, &dx);
            let xh: [D; NX] = std::array::from_fn(|i| x[i] + dx[i]);
            let uh: [D; NU] = std::array::from_fn(|i| u[i] + du[i]);
            let next = step(&xh, &uh);
            let e: [D; NX] = std::array::from_fn(|i| next[i] - nominal[i]);
            let mut g = D::zero();
            for r in 0..NX {
                for c in 0..NX {
                    g += e[r] * e[c] * p[(r, c)];
                }
            }
            g
        })
        .collect()
}

/// `(sum_j g_j^p)^(1/p)`, computed as `m (sum_j (g_j / m)^p)^(1/p)` with `m` the largest real
/// part (the same function: it is homogeneous of degree one), so that nothing overflows.
fn power_mean<D: Scalar>(g: &[D], power: f64) -> D {
    let m = g.iter().fold(0.0f64, |m, v| m.max(v.re()));
    if m <= 0.0 || !m.is_finite() {
        // All samples zero (or not finite): the maximum, without smoothing.
        return g
            .iter()
            .copied()
            .fold(D::zero(), |a, v| if v.re() > a.re() { v } else { a });
    }
    let sum = g
        .iter()
        .fold(D::zero(), |a, v| a + (*v * (1.0 / m)).powf(power));
    sum.powf(1.0 / power) * m
}
