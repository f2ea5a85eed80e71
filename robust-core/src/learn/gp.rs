//! Gaussian-process regression with an ARD squared-exponential kernel, one output at a time.
//!
//! In: `n` input points `z_j` of dimension `d` and one output `y_j` each, and [`GpSettings`].
//! Out: a fitted [`Gp`] whose posterior mean [`Gp::mean`] is a kernel sum generic over the
//! scalar (so dual numbers carry exact derivatives of it through a model's dynamics) and whose
//! predictive variance [`Gp::variance`] is evaluated in `f64`.
//!
//! The kernel is `k(a, b) = sf^2 exp(-1/2 sum_i (a_i - b_i)^2 / l_i^2)` with one length scale
//! `l_i` per input and observation noise `sn^2`. The outputs are centred and scaled to unit
//! variance first. The hyperparameters `(l, sf, sn)` maximise the exact log marginal likelihood
//! on at most [`GpSettings::hyper_points`] points (spread through the data by the golden-ratio
//! sequence), by Rprop on their logarithms with the analytic gradient. The predictor is the
//! deterministic training conditional (DTC, "projected process") on at most
//! [`GpSettings::inducing`] inducing points taken from the data as a greedy farthest-point cover
//! of the scaled inputs, and every data point:
//!
//! `A = sn^2 K_mm + K_mn K_nm`, `mean(z) = k_m(z)^T A^-1 K_mn y`,
//! `var(z) = k(z, z) - k_m^T K_mm^-1 k_m + sn^2 k_m^T A^-1 k_m`,
//!
//! which is the exact GP posterior when the inducing points are all the data (`n <= inducing`).
//! Its cost is `O(n m^2)`: 10,000 points with 200 inducing points fit in a fraction of a second.

use crate::derivatives::TaylorPolynomial;
use crate::derivatives::taylor::{pair_index, pairs, triple_index, triples};
use crate::model::Scalar;
use nalgebra::{Cholesky, DMatrix, DVector, Dyn};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// The fewest data points a fit accepts.
pub const MIN_POINTS: usize = 5;

/// Errors from bad data or settings, and from a fit that cannot be completed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GpError {
    /// Fewer points than [`MIN_POINTS`].
    #[error("a Gaussian process needs at least {need} data points, got {got}")]
    TooFewPoints {
        /// The points given.
        got: usize,
        /// The minimum.
        need: usize,
    },
    /// Inputs and outputs of different counts.
    #[error("{inputs} input points but {outputs} outputs")]
    CountMismatch {
        /// Number of input points.
        inputs: usize,
        /// Number of outputs.
        outputs: usize,
    },
    /// An input point whose dimension differs from the first one's (or an empty one).
    #[error("input point {index} has {got} entries, expected {expected}")]
    Dimension {
        /// The point.
        index: usize,
        /// The dimension of the first point.
        expected: usize,
        /// Its dimension.
        got: usize,
    },
    /// A NaN or infinite number in the data.
    #[error("{what} {index} is not finite")]
    NonFinite {
        /// `"input point"` or `"output"`.
        what: &'static str,
        /// Its index.
        index: usize,
    },
    /// A setting out of range.
    #[error("invalid Gaussian-process setting: {0}")]
    Settings(String),
    /// A kernel matrix that could not be factorised even with added jitter.
    #[error("the kernel matrix is not positive definite ({0})")]
    NotPositiveDefinite(&'static str),
}

/// How a [`Gp`] is fitted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GpSettings {
    /// Most inducing points of the predictor (at least 1). Default 200.
    pub inducing: usize,
    /// Most points of the marginal-likelihood fit (at least [`MIN_POINTS`]). Default 100.
    pub hyper_points: usize,
    /// Rprop iterations of the hyperparameter fit (0 keeps the starting values). Default 60.
    pub iterations: usize,
    /// The shortest length scale the fit may choose, in standard deviations of the input over
    /// the data (at most 1, the fit's start). Default `0.01`. A larger floor is a smoothness
    /// prior: on residuals that are mostly noise the marginal likelihood can pick length
    /// scales far below the data's spread, and a mean that bends that fast is one the
    /// solver's Newton steps cannot follow.
    pub min_length_scale: f64,
}

impl Default for GpSettings {
    fn default() -> Self {
        Self {
            inducing: 200,
            hyper_points: 100,
            iterations: 60,
            min_length_scale: 0.01,
        }
    }
}

impl GpSettings {
    /// Check the ranges.
    pub fn validate(&self) -> Result<(), GpError> {
        if self.inducing == 0 {
            return Err(GpError::Settings("inducing must be at least 1".into()));
        }
        if self.hyper_points < MIN_POINTS {
            return Err(GpError::Settings(format!(
                "hyper_points must be at least {MIN_POINTS}, got {}",
                self.hyper_points
            )));
        }
        if !(self.min_length_scale > 0.0 && self.min_length_scale <= 1.0) {
            return Err(GpError::Settings(format!(
                "min_length_scale must be in (0, 1] input standard deviations, got {}",
                self.min_length_scale
            )));
        }
        Ok(())
    }
}

/// The kernel's hyperparameters, in the units of the centred and scaled outputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Kernel {
    /// One length scale `l_i` per input, in the input's units.
    pub length_scales: Vec<f64>,
    /// The signal variance `sf^2`.
    pub signal_variance: f64,
    /// The observation-noise variance `sn^2`.
    pub noise_variance: f64,
}

impl Kernel {
    /// `k(a, b)` without the noise.
    pub fn eval(&self, a: &[f64], b: &[f64]) -> f64 {
        let s: f64 = a
            .iter()
            .zip(b)
            .zip(&self.length_scales)
            .map(|((x, y), l)| ((x - y) / l).powi(2))
            .sum();
        self.signal_variance * (-0.5 * s).exp()
    }

    /// The matrix `k(a_i, b_j)`.
    fn matrix(&self, a: &[&[f64]], b: &[&[f64]]) -> DMatrix<f64> {
        DMatrix::from_fn(a.len(), b.len(), |i, j| self.eval(a[i], b[j]))
    }
}

/// A fitted Gaussian process of one output.
#[derive(Debug, Clone)]
pub struct Gp {
    kernel: Kernel,
    /// The inducing points, `dim` entries each, one after another.
    centres: Vec<f64>,
    dim: usize,
    /// `1 / l_i^2`.
    inv_sq: Vec<f64>,
    /// `sum_i c_i^2 / l_i^2` per centre.
    centre_norms: Vec<f64>,
    /// The mean's weights in output units (`scale sf^2 (A^-1 K_mn y)_j`).
    weights: Vec<f64>,
    /// The outputs' mean and standard deviation.
    offset: f64,
    scale: f64,
    /// Factors for the variance (`None` for an output without variation).
    factors: Option<(Cholesky<f64, Dyn>, Cholesky<f64, Dyn>)>,
    points: usize,
    log_likelihood: f64,
}

impl Gp {
    /// Fit one output `y` on the input points `z`.
    pub fn fit(z: &[Vec<f64>], y: &[f64], settings: &GpSettings) -> Result<Self, GpError> {
        settings.validate()?;
        let dim = check_data(z, y)?;
        let n = y.len();
        let offset = y.iter().sum::<f64>() / n as f64;
        let var = y.iter().map(|v| (v - offset).powi(2)).sum::<f64>() / n as f64;
        let scale = var.sqrt();
        let input_scales = input_scales(z, dim);
        // An output without variation (to rounding) is its mean: nothing to learn.
        if scale <= 1e-12 * offset.abs().max(f64::MIN_POSITIVE) {
            return Ok(Self::constant(offset, dim, input_scales, n));
        }
        let yn: Vec<f64> = y.iter().map(|v| (v - offset) / scale).collect();
        let hyper = spread(n, settings.hyper_points);
        let (kernel, log_likelihood) =
            fit_hyperparameters(z, &yn, &hyper, &input_scales, settings)?;
        let inducing = covering(z, settings.inducing, &input_scales);
        Self::condition(z, &yn, &inducing, kernel, offset, scale, log_likelihood)
    }

    /// Condition on the data with given hyperparameters (no marginal-likelihood fit): `kernel`'s
    /// variances are relative to the outputs' variance (the outputs are centred and scaled to
    /// unit variance first), its length scales in the inputs' units. The predictor keeps at most
    /// `inducing` points.
    pub fn with_kernel(
        z: &[Vec<f64>],
        y: &[f64],
        kernel: Kernel,
        inducing: usize,
    ) -> Result<Self, GpError> {
        let dim = check_data(z, y)?;
        let valid = kernel.length_scales.len() == dim
            && kernel
                .length_scales
                .iter()
                .all(|l| l.is_finite() && *l > 0.0)
            && kernel.signal_variance.is_finite()
            && kernel.signal_variance > 0.0
            && kernel.noise_variance.is_finite()
            && kernel.noise_variance > 0.0;
        if !valid || inducing == 0 {
            return Err(GpError::Settings(format!(
                "the kernel needs {dim} positive length scales, positive variances and at least one inducing point"
            )));
        }
        let n = y.len();
        let offset = y.iter().sum::<f64>() / n as f64;
        let scale = (y.iter().map(|v| (v - offset).powi(2)).sum::<f64>() / n as f64).sqrt();
        if scale <= 0.0 {
            return Ok(Self::constant(offset, dim, kernel.length_scales, n));
        }
        let yn: Vec<f64> = y.iter().map(|v| (v - offset) / scale).collect();
        let scales = input_scales(z, dim);
        Self::condition(
            z,
            &yn,
            &covering(z, inducing, &scales),
            kernel,
            offset,
            scale,
            f64::NAN,
        )
    }

    fn constant(offset: f64, dim: usize, length_scales: Vec<f64>, points: usize) -> Self {
        Self {
            inv_sq: vec![0.0; dim],
            kernel: Kernel {
                length_scales,
                signal_variance: 0.0,
                noise_variance: 0.0,
            },
            centres: Vec::new(),
            dim,
            centre_norms: Vec::new(),
            weights: Vec::new(),
            offset,
            scale: 0.0,
            factors: None,
            points,
            log_likelihood: f64::NAN,
        }
    }

    /// The DTC predictor on the inducing points `inducing` (indices into `z`).
    fn condition(
        z: &[Vec<f64>],
        yn: &[f64],
        inducing: &[usize],
        kernel: Kernel,
        offset: f64,
        scale: f64,
        log_likelihood: f64,
    ) -> Result<Self, GpError> {
        let all: Vec<&[f64]> = z.iter().map(Vec::as_slice).collect();
        let centres: Vec<&[f64]> = inducing.iter().map(|&j| all[j]).collect();
        let kmm = kernel.matrix(&centres, &centres);
        let kmn = kernel.matrix(&centres, &all);
        let sn2 = kernel.noise_variance;
        let a = &kmm * sn2 + &kmn * kmn.transpose();
        let kmm_chol = cholesky_with_jitter(kmm, kernel.signal_variance, "K_mm")?;
        let a_chol = cholesky_with_jitter(a, kernel.signal_variance * sn2, "A")?;
        let alpha = a_chol.solve(&(&kmn * DVector::from_column_slice(yn)));
        let dim = kernel.length_scales.len();
        let inv_sq: Vec<f64> = kernel.length_scales.iter().map(|l| 1.0 / (l * l)).collect();
        let centre_norms = centres
            .iter()
            .map(|c| c.iter().zip(&inv_sq).map(|(v, w)| v * v * w).sum())
            .collect();
        Ok(Self {
            weights: alpha
                .iter()
                .map(|a| a * scale * kernel.signal_variance)
                .collect(),
            centres: centres.iter().flat_map(|c| c.iter().copied()).collect(),
            dim,
            inv_sq,
            centre_norms,
            kernel,
            offset,
            scale,
            factors: Some((kmm_chol, a_chol)),
            points: z.len(),
            log_likelihood,
        })
    }

    /// The posterior mean at `z`, over any scalar (`f64` or a dual number).
    ///
    /// `z` must have the dimension of the training inputs ([`Gp::dim`]).
    pub fn mean<D: Scalar>(&self, z: &[D]) -> D {
        // sum_i w_i (z_i - c_i)^2 = |z|_w^2 - 2 z^T W c + |c|_w^2: the dual parts enter only
        // through |z|_w^2 and W z, computed once for all centres.
        let wz: Vec<D> = z.iter().zip(&self.inv_sq).map(|(v, w)| *v * *w).collect();
        let z_norm = wz
            .iter()
            .zip(z)
            .fold(D::zero(), |acc, (a, b)| acc + *a * *b);
        let mut sum = D::zero();
        for ((c, norm), weight) in self
            .centres
            .chunks_exact(self.dim.max(1))
            .zip(&self.centre_norms)
            .zip(&self.weights)
        {
            let cross = wz
                .iter()
                .zip(c)
                .fold(D::zero(), |acc, (a, ci)| acc + *a * *ci);
            let s = z_norm - cross * 2.0 + *norm;
            sum += (s * -0.5).exp() * *weight;
        }
        sum + self.offset
    }

    /// The posterior mean at `z` and its gradient in `z`, in `f64` (one pass over the centres).
    pub fn mean_and_gradient(&self, z: &[f64]) -> (f64, Vec<f64>) {
        let mut value = self.offset;
        let mut gradient = vec![0.0; z.len()];
        for (c, weight) in self
            .centres
            .chunks_exact(self.dim.max(1))
            .zip(&self.weights)
        {
            let s: f64 = z
                .iter()
                .zip(c)
                .zip(&self.inv_sq)
                .map(|((a, b), w)| (a - b) * (a - b) * w)
                .sum();
            let term = weight * (-0.5 * s).exp();
            value += term;
            // d/dz_i of w exp(-s/2) = -w exp(-s/2) (z_i - c_i) / l_i^2.
            for (((g, a), b), w) in gradient.iter_mut().zip(z).zip(c).zip(&self.inv_sq) {
                *g -= term * (a - b) * w;
            }
        }
        (value, gradient)
    }

    /// `each(t, g)` for every centre `c`: its term `t = w exp(-s / 2)` of the mean at `z`,
    /// `s = sum_i (z_i - c_i)^2 / l_i^2`, and `g = (z - c) / l^2`.
    fn for_each_centre(&self, z: &[f64], mut each: impl FnMut(f64, &[f64])) {
        let mut g = vec![0.0; z.len()];
        for (c, weight) in self
            .centres
            .chunks_exact(self.dim.max(1))
            .zip(&self.weights)
        {
            for (((gi, a), b), w) in g.iter_mut().zip(z).zip(c).zip(&self.inv_sq) {
                *gi = (a - b) * w;
            }
            let s: f64 = g
                .iter()
                .zip(z)
                .zip(c)
                .map(|((gi, a), b)| gi * (a - b))
                .sum();
            each(weight * (-0.5 * s).exp(), &g);
        }
    }

    /// The posterior mean's Taylor polynomial to `order` (at most 3) at `z`, in `f64` (one
    /// pass over the centres): every derivative up to `order` at `z`, and through
    /// [`TaylorPolynomial::at`] the mean at `z + dz` with those derivatives exact. One
    /// centre's term at `z + dz` is `t exp(-p - q)`, with `t` its value at `z`, `p = g.dz`,
    /// `g = (z - c) / l^2` and `q = 1/2 dz^T diag(1 / l^2) dz`; to third order in `dz`,
    /// `exp(-p - q) = 1 - p - q + p^2 / 2 + p q - p^3 / 6`, summed over the centres.
    pub fn mean_expansion(&self, z: &[f64], order: usize) -> TaylorPolynomial {
        let d = z.len();
        let order = order.min(3);
        // The moments sum_c t_c, sum_c t_c g_c, t_c g_c g_c^T and t_c g_c g_c g_c, the last
        // two packed (entries i <= j (<= k), in that order).
        let (mut m0, mut m1) = (0.0, vec![0.0; d]);
        let mut m2 = vec![0.0; if order >= 2 { pairs(d) } else { 0 }];
        let mut m3 = vec![0.0; if order >= 3 { triples(d) } else { 0 }];
        self.for_each_centre(z, |t, g| {
            m0 += t;
            let (mut pair, mut triple) = (0, 0);
            for i in 0..d {
                let ti = t * g[i];
                m1[i] += ti;
                if order < 2 {
                    continue;
                }
                for j in i..d {
                    let tij = ti * g[j];
                    m2[pair] += tij;
                    pair += 1;
                    if order < 3 {
                        continue;
                    }
                    for (m, gk) in m3[triple..triple + d - j].iter_mut().zip(&g[j..]) {
                        *m += tij * gk;
                    }
                    triple += d - j;
                }
            }
        });
        // sum_c t_c (1 - p_c - q + p_c^2 / 2 + p_c q - p_c^3 / 6), p_c = g_c.dz and
        // q = 1/2 sum_i dz_i^2 / l_i^2, as coefficients of the monomials dz_i dz_j (dz_k),
        // i <= j <= k: a symmetric form counts an entry with two distinct indices twice, with
        // two equal ones of three three times, with three distinct ones six times.
        let mut quadratic = m2;
        if order >= 2 {
            for i in 0..d {
                let ii = pair_index(d, i, i);
                quadratic[ii] = 0.5 * (quadratic[ii] - m0 * self.inv_sq[i]);
            }
        }
        let mut cubic = m3;
        if order >= 3 {
            let mut triple = 0;
            for i in 0..d {
                for j in i..d {
                    for k in j..d {
                        let times = match (i == j, j == k) {
                            (true, true) => 1.0,
                            (false, false) => 6.0,
                            _ => 3.0,
                        };
                        cubic[triple] *= -times / 6.0;
                        triple += 1;
                    }
                }
            }
            // p q: the monomial dz_i^2 dz_k has 1/2 m1_k / l_i^2.
            for i in 0..d {
                for k in 0..d {
                    let (a, b, c) = if k < i { (k, i, i) } else { (i, i, k) };
                    cubic[triple_index(d, a, b, c)] += 0.5 * self.inv_sq[i] * m1[k];
                }
            }
        }
        TaylorPolynomial::new(
            order,
            self.offset + m0,
            m1.iter().map(|v| -v).collect(),
            quadratic,
            cubic,
        )
    }

    /// The predictive variance of the latent function at `z` (output units, noise excluded).
    pub fn variance(&self, z: &[f64]) -> f64 {
        let Some((kmm, a)) = &self.factors else {
            return 0.0;
        };
        let k = DVector::from_iterator(
            self.weights.len(),
            self.centres
                .chunks_exact(self.dim.max(1))
                .map(|c| self.kernel.eval(z, c)),
        );
        let q = k.dot(&kmm.solve(&k));
        let s = k.dot(&a.solve(&k)) * self.kernel.noise_variance;
        (self.kernel.signal_variance - q + s).max(0.0) * self.scale * self.scale
    }

    /// The observation-noise variance in output units.
    pub fn noise_variance(&self) -> f64 {
        self.kernel.noise_variance * self.scale * self.scale
    }

    /// The fitted hyperparameters (in the units of the scaled outputs).
    pub fn kernel(&self) -> &Kernel {
        &self.kernel
    }

    /// The input dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// The number of training points.
    pub fn points(&self) -> usize {
        self.points
    }

    /// The number of inducing points of the predictor (0 for an output without variation).
    pub fn inducing(&self) -> usize {
        self.weights.len()
    }

    /// The log marginal likelihood of the hyperparameter subset at the fitted values (scaled
    /// outputs; NaN for an output without variation).
    pub fn log_likelihood(&self) -> f64 {
        self.log_likelihood
    }
}

/// The dimension of the inputs after checking counts, sizes and finiteness.
fn check_data(z: &[Vec<f64>], y: &[f64]) -> Result<usize, GpError> {
    if z.len() != y.len() {
        return Err(GpError::CountMismatch {
            inputs: z.len(),
            outputs: y.len(),
        });
    }
    if y.len() < MIN_POINTS {
        return Err(GpError::TooFewPoints {
            got: y.len(),
            need: MIN_POINTS,
        });
    }
    let dim = z[0].len();
    for (index, p) in z.iter().enumerate() {
        if p.len() != dim || dim == 0 {
            return Err(GpError::Dimension {
                index,
                expected: dim,
                got: p.len(),
            });
        }
        if p.iter().any(|v| !v.is_finite()) {
            return Err(GpError::NonFinite {
                what: "input point",
                index,
            });
        }
    }
    if let Some(index) = y.iter().position(|v| !v.is_finite()) {
        return Err(GpError::NonFinite {
            what: "output",
            index,
        });
    }
    Ok(dim)
}

/// The standard deviation of each input (1 where an input does not vary).
fn input_scales(z: &[Vec<f64>], dim: usize) -> Vec<f64> {
    let n = z.len() as f64;
    (0..dim)
        .map(|i| {
            let mean = z.iter().map(|p| p[i]).sum::<f64>() / n;
            let sd = (z.iter().map(|p| (p[i] - mean).powi(2)).sum::<f64>() / n).sqrt();
            if sd > 0.0 { sd } else { 1.0 }
        })
        .collect()
}

/// At most `m` indices spread through `0..n` by the golden-ratio sequence (all of them when
/// `n <= m`): unlike an even stride it does not fall on the same step of every rollout when
/// the data are rollouts of one length.
fn spread(n: usize, m: usize) -> Vec<usize> {
    if n <= m {
        return (0..n).collect();
    }
    let golden = 0.5 * (5f64.sqrt() - 1.0);
    let mut picked: Vec<usize> = (0..m)
        .map(|i| (((i as f64 * golden).fract()) * n as f64) as usize)
        .collect();
    picked.sort_unstable();
    picked.dedup();
    picked
}

/// At most `m` indices of points that cover the data (all of them when `n <= m`): greedy
/// farthest points in the inputs scaled by `scales`, from the first point. Rollouts along one
/// trajectory put many points close together; the cover spends the inducing points along the
/// whole of it instead.
fn covering(z: &[Vec<f64>], m: usize, scales: &[f64]) -> Vec<usize> {
    let n = z.len();
    if n <= m {
        return (0..n).collect();
    }
    let distance = |a: &[f64], b: &[f64]| -> f64 {
        a.iter()
            .zip(b)
            .zip(scales)
            .map(|((x, y), s)| ((x - y) / s).powi(2))
            .sum()
    };
    let mut picked = vec![0];
    let mut nearest: Vec<f64> = z.iter().map(|p| distance(p, &z[0])).collect();
    while picked.len() < m {
        let (far, gap) =
            nearest.iter().enumerate().fold(
                (0, -1.0),
                |best, (j, d)| if *d > best.1 { (j, *d) } else { best },
            );
        if gap <= 0.0 {
            break;
        }
        picked.push(far);
        for (d, p) in nearest.iter_mut().zip(z) {
            *d = d.min(distance(p, &z[far]));
        }
    }
    picked.sort_unstable();
    picked
}

/// The Cholesky factor of `m + jitter I`, with the jitter grown from `1e-10 scale` until it
/// factorises.
fn cholesky_with_jitter(
    m: DMatrix<f64>,
    scale: f64,
    what: &'static str,
) -> Result<Cholesky<f64, Dyn>, GpError> {
    let n = m.nrows();
    let mut jitter = 1e-10 * scale.max(f64::MIN_POSITIVE);
    for _ in 0..8 {
        let shifted = &m + DMatrix::identity(n, n) * jitter;
        if let Some(c) = Cholesky::new(shifted) {
            return Ok(c);
        }
        jitter *= 100.0;
    }
    Err(GpError::NotPositiveDefinite(what))
}

/// The box on the logarithms of the hyperparameters: length scales within
/// `min_length_scale..1e3` input standard deviations, `sf^2` within `1e-6..1e3`, `sn^2` within
/// `1e-8..10` (scaled outputs).
fn log_bounds(input_scales: &[f64], min_length_scale: f64) -> Vec<(f64, f64)> {
    let mut b: Vec<(f64, f64)> = input_scales
        .iter()
        .map(|s| ((min_length_scale * s).ln(), (1e3 * s).ln()))
        .collect();
    b.push((0.5 * 1e-6f64.ln(), 0.5 * 1e3f64.ln()));
    b.push((0.5 * 1e-8f64.ln(), 0.5 * 10f64.ln()));
    b
}

/// Log length scales, log sf and log sn as one vector.
fn kernel_of(theta: &[f64]) -> Kernel {
    let d = theta.len() - 2;
    Kernel {
        length_scales: theta[..d].iter().map(|t| t.exp()).collect(),
        signal_variance: (2.0 * theta[d]).exp(),
        noise_variance: (2.0 * theta[d + 1]).exp(),
    }
}

/// The log marginal likelihood of `y` on the points `z` and its gradient in the log
/// hyperparameters; `None` where the kernel matrix does not factorise.
fn log_likelihood(z: &[&[f64]], y: &DVector<f64>, theta: &[f64]) -> Option<(f64, Vec<f64>)> {
    let kernel = kernel_of(theta);
    let n = z.len();
    let kf = kernel.matrix(z, z);
    let k = &kf + DMatrix::identity(n, n) * kernel.noise_variance;
    let chol = Cholesky::new(k)?;
    let alpha = chol.solve(y);
    let log_det: f64 = chol
        .l_dirty()
        .diagonal()
        .iter()
        .map(|v| v.ln())
        .sum::<f64>()
        * 2.0;
    let value = -0.5 * y.dot(&alpha) - 0.5 * log_det - 0.5 * n as f64 * std::f64::consts::TAU.ln();
    // dL/dtheta = 1/2 tr((alpha alpha^T - K^-1) dK/dtheta).
    let w = &alpha * alpha.transpose() - chol.inverse();
    let d = theta.len() - 2;
    let mut grad = vec![0.0; theta.len()];
    for i in 0..n {
        for j in 0..n {
            let wk = w[(i, j)] * kf[(i, j)];
            for (p, g) in grad[..d].iter_mut().enumerate() {
                let l = kernel.length_scales[p];
                *g += 0.5 * wk * ((z[i][p] - z[j][p]) / l).powi(2);
            }
            grad[d] += wk;
        }
    }
    grad[d + 1] = w.trace() * kernel.noise_variance;
    Some((value, grad))
}

/// Rprop (iRprop-) ascent of the log marginal likelihood on the points `subset`.
fn fit_hyperparameters(
    z: &[Vec<f64>],
    yn: &[f64],
    subset: &[usize],
    input_scales: &[f64],
    settings: &GpSettings,
) -> Result<(Kernel, f64), GpError> {
    let points: Vec<&[f64]> = subset.iter().map(|&j| z[j].as_slice()).collect();
    let y = DVector::from_iterator(subset.len(), subset.iter().map(|&j| yn[j]));
    let bounds = log_bounds(input_scales, settings.min_length_scale);
    // Start: length scales at the inputs' spreads, sf^2 = 1, sn^2 = 0.1.
    let mut theta: Vec<f64> = input_scales.iter().map(|s| s.ln()).collect();
    theta.push(0.0);
    theta.push(0.5 * 0.1f64.ln());
    let (mut best_value, mut grad) = log_likelihood(&points, &y, &theta)
        .ok_or(GpError::NotPositiveDefinite("the starting kernel matrix"))?;
    let mut best = theta.clone();
    let mut step = vec![0.1f64; theta.len()];
    let mut previous = vec![0.0; theta.len()];
    for _ in 0..settings.iterations {
        for p in 0..theta.len() {
            let product = grad[p] * previous[p];
            if product > 0.0 {
                step[p] = (step[p] * 1.2).min(1.0);
            } else if product < 0.0 {
                step[p] = (step[p] * 0.5).max(1e-6);
                grad[p] = 0.0;
            }
            theta[p] = (theta[p] + grad[p].signum() * step[p] * (grad[p] != 0.0) as u8 as f64)
                .clamp(bounds[p].0, bounds[p].1);
        }
        previous.clone_from(&grad);
        match log_likelihood(&points, &y, &theta) {
            Some((value, g)) => {
                if value > best_value {
                    best_value = value;
                    best.clone_from(&theta);
                }
                grad = g;
            }
            // Back to the best point with smaller steps.
            None => {
                theta.clone_from(&best);
                step.iter_mut().for_each(|s| *s *= 0.5);
                previous.iter_mut().for_each(|p| *p = 0.0);
            }
        }
        if step.iter().all(|s| *s < 1e-4) {
            break;
        }
    }
    Ok((kernel_of(&best), best_value))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mean_hessian_is_the_gradient_differentiated() {
        let z: Vec<Vec<f64>> = (0..30)
            .map(|i| {
                let t = i as f64 * 0.37;
                vec![t.sin(), (0.7 * t).cos(), 0.1 * t]
            })
            .collect();
        let y: Vec<f64> = z.iter().map(|p| (2.0 * p[0]).sin() * p[1] + p[2]).collect();
        let gp = Gp::fit(&z, &y, &GpSettings::default()).unwrap();
        let at = [0.3, -0.2, 0.5];
        let e = gp.mean_expansion(&at, 2);
        let (value, gradient) = (e.value(), [e.first(0), e.first(1), e.first(2)]);
        let hessian: Vec<f64> = (0..9).map(|ij| e.second(ij / 3, ij % 3)).collect();
        let (v, g) = gp.mean_and_gradient(&at);
        assert!((value - v).abs() < 1e-12);
        assert!(gradient.iter().zip(&g).all(|(a, b)| (a - b).abs() < 1e-12));
        let h = 1e-5;
        for j in 0..3 {
            let shifted = |s: f64| {
                let mut p = at;
                p[j] += s;
                gp.mean_and_gradient(&p).1
            };
            let (plus, minus) = (shifted(h), shifted(-h));
            for i in 0..3 {
                let difference = (plus[i] - minus[i]) / (2.0 * h);
                let given = hessian[i * 3 + j];
                assert!(
                    (given - difference).abs() < 1e-6 * given.abs().max(1.0),
                    "H[{i}][{j}] = {given} against {difference}"
                );
            }
        }
    }

    #[test]
    fn subsets_are_spread_and_complete_when_small() {
        assert_eq!(spread(4, 10), vec![0, 1, 2, 3]);
        // 20 rollouts of 100 steps: an even stride of 20 would see 5 steps of each.
        let steps: std::collections::BTreeSet<usize> =
            spread(2000, 100).iter().map(|i| i % 100).collect();
        assert!(steps.len() > 50, "{} distinct steps", steps.len());
        // Points on a line in three clusters: the cover takes one of each first.
        let z: Vec<Vec<f64>> = [0.0, 0.1, 5.0, 10.0, 10.1]
            .iter()
            .map(|v| vec![*v])
            .collect();
        assert_eq!(covering(&z, 3, &[1.0]), vec![0, 2, 4]);
        assert_eq!(covering(&z, 10, &[1.0]).len(), 5);
    }

    #[test]
    fn the_likelihood_gradient_matches_differences() {
        let z: Vec<Vec<f64>> = (0..12)
            .map(|i| vec![(i as f64 * 0.7).sin(), i as f64 * 0.1])
            .collect();
        let points: Vec<&[f64]> = z.iter().map(Vec::as_slice).collect();
        let y = DVector::from_iterator(12, (0..12).map(|i| (i as f64 * 0.3).cos()));
        let theta = vec![-0.3, 0.2, 0.1, -1.0];
        let (_, grad) = log_likelihood(&points, &y, &theta).unwrap();
        for p in 0..theta.len() {
            let h = 1e-6;
            let mut up = theta.clone();
            up[p] += h;
            let mut down = theta.clone();
            down[p] -= h;
            let fd = (log_likelihood(&points, &y, &up).unwrap().0
                - log_likelihood(&points, &y, &down).unwrap().0)
                / (2.0 * h);
            assert!(
                (fd - grad[p]).abs() < 1e-6 * (1.0 + fd.abs()),
                "{p}: {fd} vs {}",
                grad[p]
            );
        }
    }
}
