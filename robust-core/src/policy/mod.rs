//! Feedback policy classes: the seam between a parametric policy and the robust term.
//!
//! In: a [`PolicyClass`], a user type (or a built-in: [`ConstantGain`], [`TimeVaryingGain`],
//! [`Mlp`], [`Scheduled`]) whose feedback `pi(theta, theta_k, x_k, dx)` is written once,
//! generic over the scalar, with `pi(.., dx = 0) = 0`; its parameters `theta` (one set for the
//! whole horizon) and `theta_k` (one set per stage). Out: the policy's linearisation
//! `K(theta, theta_k, x_k) = d pi / d dx` at `dx = 0` (what the robust terms see:
//! `M_k = A_k + B_k K_k`), its Jacobian in `y = (x_k, theta_k, theta)` and its contracted
//! Hessian `sum_q c_q hess_y K_q`, all from num-dual (hyper-dual numbers carry the direction in
//! `dx` together with one or two directions in `y`); and [`ParametricPolicy`], the closed loop
//! `u = u_k + pi(theta, theta_k, x_k, x_hat - x_k)` for simulation. As an option, [`sampled`]
//! adds the sampled worst case of the full nonlinear closed loop on each stage's ellipsoid
//! boundary to the objective ([`PolicyProblem::with_worst_case`]).
//!
//! The transcription composes the robust terms, written in terms of `K`, with this map
//! ([`PolicyProblem`]); the constant gain, whose `K` is its parameter vector, keeps the direct
//! path of [`crate::transcription::TrajectoryProblem`].

mod classes;
mod problem;
pub mod sampled;

pub use classes::{Builtin, ConstantGain, Mlp, ScheduleFeatures, Scheduled, TimeVaryingGain};
pub use problem::{PolicyProblem, StageGainLayout};
pub use sampled::WorstCaseTerm;

use crate::derivatives::seeding::{ChunkHyper, chunk_hyper, dual64, hyper_dual64, unit};
use crate::model::Scalar;
use nalgebra::{Const, DMatrix, SMatrix, SVector};
use num_dual::{Dual64, HyperDual64};
use std::sync::Arc;
use thiserror::Error;

/// What is wrong with a policy or its parameters.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum PolicyError {
    /// A parameter vector of the wrong length.
    #[error("{what}: expected {expected} parameters, got {got}")]
    ParamCount {
        /// Which parameters (shared, or the stage-`k` ones).
        what: String,
        /// The number the class needs.
        expected: usize,
        /// The number given.
        got: usize,
    },
    /// A NaN or infinite parameter.
    #[error("{what}: parameter {index} is not finite")]
    NonFinite {
        /// Which parameters.
        what: String,
        /// Index of the first non-finite entry.
        index: usize,
    },
    /// The feedback is not zero at `dx = 0`, which the robust term's linearisation assumes.
    #[error("the policy's feedback at dx = 0 is {value:e}, not zero (stage {stage})")]
    NonZeroAtOrigin {
        /// The stage checked.
        stage: usize,
        /// The largest absolute feedback found.
        value: f64,
    },
    /// The feedback or its linearisation is NaN or infinite at a nominal state.
    #[error("the policy's linearisation is not finite at stage {stage}")]
    NonFiniteGain {
        /// The stage.
        stage: usize,
    },
    /// A class that cannot be built (e.g. zero hidden units) or a name that is not a class.
    #[error("invalid policy class: {0}")]
    InvalidClass(String),
    /// A weight on the parameters that is negative or not finite.
    #[error("the weight on the policy's parameters must be finite and non-negative, got {0}")]
    InvalidWeight(f64),
}

/// A parametric feedback policy `du = pi(theta, theta_k, x_k, dx)`, `dx = x_hat - x_k`.
///
/// Contract: `feedback(.., dx = 0) == 0` for every parameter and nominal state, so that the
/// nominal trajectory is the closed loop's noise-free rollout and the robust term's
/// linearisation at `dx = 0` is the policy's gain. [`check_origin`] verifies it at a point.
///
/// The feedback is generic over the scalar: `f64` for simulation and dual numbers of num-dual
/// for every derivative the transcription needs. Write constants on the right of products
/// (`x * 2.0`, not `2.0 * x`).
pub trait PolicyClass<const NX: usize, const NU: usize>: Send + Sync {
    /// A short name for reports and logs, e.g. `"constant"` or `"mlp:4"`.
    fn name(&self) -> String;

    /// Number of shared parameters `theta` (one set for the whole horizon).
    fn shared_params(&self) -> usize;

    /// Number of parameters `theta_k` of each stage (zero unless the policy varies in time).
    fn stage_params(&self) -> usize {
        0
    }

    /// The feedback `pi(theta, theta_k, nominal, dx)`; must vanish at `dx = 0`.
    fn feedback<D: Scalar>(
        &self,
        theta: &[D],
        theta_k: &[D],
        nominal: &[D; NX],
        dx: &[D; NX],
    ) -> [D; NU];

    /// Starting parameters `(theta, theta_k)` whose linearisation is `w`: at every nominal state
    /// where the class can (then the class nests the constant gain, and its program started at
    /// the constant gain's optimum has that optimum's objective), else at the origin of the
    /// nominal state or as near as the class allows; `theta_k` is used at every stage.
    fn initial_params(&self, w: &SMatrix<f64, NU, NX>) -> (Vec<f64>, Vec<f64>);

    /// Whether the class is the paper's constant gain itself: its solve then needs no
    /// continuation from the constant gain's optimum ([`ConstantOptimum`](crate::transcription::ConstantOptimum)).
    fn is_constant_gain(&self) -> bool {
        false
    }

    /// `K`, with its Jacobian in `y = (x_k, theta_k, theta)` written into `jac` (`nu nx` rows,
    /// `ny` columns, overwritten), as [`gain_jacobian`] returns them. By default from
    /// [`PolicyClass::feedback`] over hyper-dual numbers ([`gain_jacobian_by_duals`]); a class
    /// with closed forms may override it (the built-in network does, without allocating),
    /// keeping `K` equal to [`gain`]'s to rounding.
    fn gain_jacobian_into(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        jac: &mut DMatrix<f64>,
    ) -> SMatrix<f64, NU, NX> {
        let (k, by_duals) = gain_jacobian_by_duals(self, theta, theta_k, nominal);
        jac.copy_from(&by_duals);
        k
    }

    /// `sum_q c_q hess_y K_q` written into `hess` (`ny x ny`, overwritten), as
    /// [`gain_hessian`] returns it. By default over dual numbers ([`gain_hessian_by_duals`]);
    /// a class with closed forms may override it.
    fn gain_hessian_into(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        c: &SMatrix<f64, NU, NX>,
        hess: &mut DMatrix<f64>,
    ) {
        hess.copy_from(&gain_hessian_by_duals(self, theta, theta_k, nominal, c));
    }
}

/// Checks the lengths and finiteness of a parameter set for `class`.
pub fn check_params<C: PolicyClass<NX, NU>, const NX: usize, const NU: usize>(
    class: &C,
    theta: &[f64],
    theta_stages: &[Vec<f64>],
) -> Result<(), PolicyError> {
    check_vector("shared parameters", class.shared_params(), theta)?;
    for (k, t) in theta_stages.iter().enumerate() {
        check_vector(&format!("stage-{k} parameters"), class.stage_params(), t)?;
    }
    Ok(())
}

pub(crate) fn check_vector(what: &str, expected: usize, v: &[f64]) -> Result<(), PolicyError> {
    if v.len() != expected {
        return Err(PolicyError::ParamCount {
            what: what.to_string(),
            expected,
            got: v.len(),
        });
    }
    match v.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(PolicyError::NonFinite {
            what: what.to_string(),
            index,
        }),
        None => Ok(()),
    }
}

/// Relative size under which the feedback at `dx = 0` counts as zero.
const ORIGIN_TOL: f64 = 1e-12;

/// Checks the contract `pi(theta, theta_k, x, 0) = 0` at one nominal state (`stage` is only
/// reported), and that the linearisation there is finite.
pub fn check_origin<C: PolicyClass<NX, NU>, const NX: usize, const NU: usize>(
    class: &C,
    theta: &[f64],
    theta_k: &[f64],
    nominal: &[f64; NX],
    stage: usize,
) -> Result<(), PolicyError> {
    let du = class.feedback(theta, theta_k, nominal, &[0.0; NX]);
    let value = du.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    let k = gain(class, theta, theta_k, nominal);
    if !(value.is_finite() && k.iter().all(|v| v.is_finite())) {
        return Err(PolicyError::NonFiniteGain { stage });
    }
    let scale = 1.0 + k.amax() + nominal.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    if value > ORIGIN_TOL * scale {
        return Err(PolicyError::NonZeroAtOrigin { stage, value });
    }
    Ok(())
}

/// The linearisation `K = d pi / d dx` at `dx = 0` (nu x nx).
pub fn gain<C: PolicyClass<NX, NU> + ?Sized, const NX: usize, const NU: usize>(
    class: &C,
    theta: &[f64],
    theta_k: &[f64],
    nominal: &[f64; NX],
) -> SMatrix<f64, NU, NX> {
    let th: Vec<Dual64> = theta.iter().map(|&v| dual64(v, 0.0)).collect();
    let tk: Vec<Dual64> = theta_k.iter().map(|&v| dual64(v, 0.0)).collect();
    let x: [Dual64; NX] = nominal.map(|v| dual64(v, 0.0));
    let mut k = SMatrix::<f64, NU, NX>::zeros();
    for b in 0..NX {
        let dx: [Dual64; NX] = std::array::from_fn(|i| dual64(0.0, unit(i == b)));
        let du = class.feedback(&th, &tk, &x, &dx);
        for a in 0..NU {
            k[(a, b)] = du[a].eps;
        }
    }
    k
}

/// The number of entries of `y = (x_k, theta_k, theta)`, the variables `K` depends on.
pub fn dependency_len<C: PolicyClass<NX, NU>, const NX: usize, const NU: usize>(
    class: &C,
) -> usize {
    NX + class.stage_params() + class.shared_params()
}

/// The entries of `y = (x, theta_k, theta)` in a scalar type, with `seed(i)` for entry `i`.
fn seeded<T: Copy, const NX: usize>(
    theta: &[f64],
    theta_k: &[f64],
    nominal: &[f64; NX],
    seed: impl Fn(usize, f64) -> T,
) -> ([T; NX], Vec<T>, Vec<T>) {
    let x = std::array::from_fn(|i| seed(i, nominal[i]));
    let tk = (0..theta_k.len())
        .map(|i| seed(NX + i, theta_k[i]))
        .collect();
    let th = (0..theta.len())
        .map(|i| seed(NX + theta_k.len() + i, theta[i]))
        .collect();
    (x, tk, th)
}

/// `K` and its Jacobian `dK_q / dy_j` (`q = a * nx + b` row-major, `y = (x_k, theta_k, theta)`):
/// the class's [`PolicyClass::gain_jacobian_into`].
pub fn gain_jacobian<C: PolicyClass<NX, NU>, const NX: usize, const NU: usize>(
    class: &C,
    theta: &[f64],
    theta_k: &[f64],
    nominal: &[f64; NX],
) -> (SMatrix<f64, NU, NX>, DMatrix<f64>) {
    let mut jac = DMatrix::zeros(NU * NX, NX + theta_k.len() + theta.len());
    let k = class.gain_jacobian_into(theta, theta_k, nominal, &mut jac);
    (k, jac)
}

/// [`gain_jacobian`] from the class's feedback over hyper-dual numbers, one pass per entry of
/// `y` and direction of `dx`.
pub fn gain_jacobian_by_duals<C: PolicyClass<NX, NU> + ?Sized, const NX: usize, const NU: usize>(
    class: &C,
    theta: &[f64],
    theta_k: &[f64],
    nominal: &[f64; NX],
) -> (SMatrix<f64, NU, NX>, DMatrix<f64>) {
    let ny = NX + theta_k.len() + theta.len();
    let mut k = SMatrix::<f64, NU, NX>::zeros();
    let mut jac = DMatrix::zeros(NU * NX, ny);
    for j in 0..ny {
        let (x, tk, th) = seeded(theta, theta_k, nominal, |i, v| {
            hyper_dual64(v, 0.0, unit(i == j))
        });
        for b in 0..NX {
            let dx: [HyperDual64; NX] =
                std::array::from_fn(|i| hyper_dual64(0.0, unit(i == b), 0.0));
            let du = class.feedback(&th, &tk, &x, &dx);
            for a in 0..NU {
                k[(a, b)] = du[a].eps1;
                jac[(a * NX + b, j)] = du[a].eps1eps2;
            }
        }
    }
    (k, jac)
}

/// Directions of `y` per pass of [`gain_hessian`]: each pass gives one
/// `HESSIAN_CHUNK x HESSIAN_CHUNK` block of the Hessian.
const HESSIAN_CHUNK: usize = 4;

/// `sum_q c_q hess_y K_q` (ny x ny, symmetric) for the weights `c` (shape of `K`): the class's
/// [`PolicyClass::gain_hessian_into`].
pub fn gain_hessian<C: PolicyClass<NX, NU>, const NX: usize, const NU: usize>(
    class: &C,
    theta: &[f64],
    theta_k: &[f64],
    nominal: &[f64; NX],
    c: &SMatrix<f64, NU, NX>,
) -> DMatrix<f64> {
    let ny = NX + theta_k.len() + theta.len();
    let mut hess = DMatrix::zeros(ny, ny);
    class.gain_hessian_into(theta, theta_k, nominal, c, &mut hess);
    hess
}

/// [`gain_hessian`] from the class's feedback over dual numbers.
///
/// Row `a` of `c` is a direction in `dx`, so `sum_b c_ab dK_ab` is the derivative of `pi_a`
/// along it: the inner dual direction of a [`ChunkHyper`], whose hyper-dual directions take the
/// entries of `y` four at a time. One pass per control and pair of chunks (the
/// lower triangle of blocks), instead of one per pair of entries: the class is evaluated
/// `ceil(ny / 4) (ceil(ny / 4) + 1) / 2` times per control rather than `ny (ny + 1) / 2`.
pub fn gain_hessian_by_duals<C: PolicyClass<NX, NU> + ?Sized, const NX: usize, const NU: usize>(
    class: &C,
    theta: &[f64],
    theta_k: &[f64],
    nominal: &[f64; NX],
    c: &SMatrix<f64, NU, NX>,
) -> DMatrix<f64> {
    const W: usize = HESSIAN_CHUNK;
    let ny = NX + theta_k.len() + theta.len();
    let chunks = ny.div_ceil(W);
    let mut h = DMatrix::zeros(ny, ny);
    // `y = (x, theta_k, theta)` as constants, built once; each pass seeds two chunks of it.
    let values: Vec<f64> = nominal
        .iter()
        .chain(theta_k)
        .chain(theta)
        .copied()
        .collect();
    let constant = |p: usize| chunk_hyper::<W>(values[p], 0.0, None, None);
    let mut y: Vec<ChunkHyper<W>> = (0..ny).map(constant).collect();
    for a in 0..NU {
        if c.row(a).iter().all(|v| *v == 0.0) {
            continue;
        }
        let dx: [ChunkHyper<W>; NX] =
            std::array::from_fn(|b| chunk_hyper(0.0, c[(a, b)], None, None));
        for bi in 0..chunks {
            for bj in 0..=bi {
                // Only the two chunks' entries are seeded; the others stay constants.
                let within = |p: usize, chunk: usize| (p / W == chunk).then_some(p % W);
                let chunk = |b: usize| b * W..((b + 1) * W).min(ny);
                let seeded_entries = || chunk(bi).chain(chunk(bj));
                for p in seeded_entries() {
                    y[p] = chunk_hyper(values[p], 0.0, within(p, bi), within(p, bj));
                }
                let (x, rest) = y.split_at(NX);
                let (tk, th) = rest.split_at(theta_k.len());
                let x: &[ChunkHyper<W>; NX] = x.try_into().expect("NX entries");
                let out = class.feedback(th, tk, x, &dx)[a].eps1eps2;
                for p in seeded_entries() {
                    y[p] = constant(p);
                }
                let block = out.unwrap_generic(Const::<W>, Const::<W>);
                for p in 0..W {
                    for q in 0..W {
                        let (i, j) = (bi * W + p, bj * W + q);
                        if i >= ny || j >= ny {
                            continue;
                        }
                        let v = block[(p, q)].eps;
                        h[(i, j)] += v;
                        // A diagonal block holds both triangles; the others mirror.
                        if bi != bj {
                            h[(j, i)] += v;
                        }
                    }
                }
            }
        }
    }
    h
}

/// The f64 feedback of a policy class, behind a trait object (for [`ParametricPolicy`]).
trait Feedback<const NX: usize, const NU: usize>: Send + Sync {
    fn eval(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        dx: &[f64; NX],
    ) -> [f64; NU];
    fn gain(&self, theta: &[f64], theta_k: &[f64], nominal: &[f64; NX]) -> SMatrix<f64, NU, NX>;
}

struct ClassFeedback<C>(C);

impl<C: PolicyClass<NX, NU>, const NX: usize, const NU: usize> Feedback<NX, NU>
    for ClassFeedback<C>
{
    fn eval(
        &self,
        theta: &[f64],
        theta_k: &[f64],
        nominal: &[f64; NX],
        dx: &[f64; NX],
    ) -> [f64; NU] {
        self.0.feedback(theta, theta_k, nominal, dx)
    }

    fn gain(&self, theta: &[f64], theta_k: &[f64], nominal: &[f64; NX]) -> SMatrix<f64, NU, NX> {
        gain(&self.0, theta, theta_k, nominal)
    }
}

/// A policy class with its parameters and the nominal states it tracks: the closed loop
/// `u_hat_k = u_k + pi(theta, theta_k, x_k, x_hat_k - x_k)` of a solve, for simulation.
#[derive(Clone)]
pub struct ParametricPolicy<const NX: usize, const NU: usize> {
    name: String,
    feedback: Arc<dyn Feedback<NX, NU>>,
    theta: Vec<f64>,
    theta_stages: Vec<Vec<f64>>,
    nominal: Vec<[f64; NX]>,
}

impl<const NX: usize, const NU: usize> std::fmt::Debug for ParametricPolicy<NX, NU> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ParametricPolicy")
            .field("name", &self.name)
            .field("theta", &self.theta)
            .field("theta_stages", &self.theta_stages)
            .finish_non_exhaustive()
    }
}

/// Equal when the class name, the parameters and the nominal states are.
impl<const NX: usize, const NU: usize> PartialEq for ParametricPolicy<NX, NU> {
    fn eq(&self, other: &Self) -> bool {
        self.name == other.name
            && self.theta == other.theta
            && self.theta_stages == other.theta_stages
            && self.nominal == other.nominal
    }
}

impl<const NX: usize, const NU: usize> ParametricPolicy<NX, NU> {
    /// The policy of `class` with shared parameters `theta`, per-stage parameters
    /// `theta_stages` (one set per stage `k = 0..N-1`, or empty when the class has none) and
    /// the nominal states `x_0..x_N` of the trajectory it tracks. Checks every count, that the
    /// parameters are finite and that the feedback vanishes at `dx = 0` at every nominal state.
    pub fn new<C: PolicyClass<NX, NU> + 'static>(
        class: C,
        theta: Vec<f64>,
        theta_stages: Vec<Vec<f64>>,
        nominal: Vec<[f64; NX]>,
    ) -> Result<Self, PolicyError> {
        check_params(&class, &theta, &theta_stages)?;
        let n = nominal.len().saturating_sub(1);
        if class.stage_params() > 0 && theta_stages.len() != n {
            return Err(PolicyError::ParamCount {
                what: "stage parameter sets (one per stage)".into(),
                expected: n,
                got: theta_stages.len(),
            });
        }
        if let Some(index) = nominal
            .iter()
            .position(|x| x.iter().any(|v| !v.is_finite()))
        {
            return Err(PolicyError::NonFinite {
                what: "nominal states".into(),
                index,
            });
        }
        let empty = Vec::new();
        for (k, x) in nominal.iter().enumerate().take(n) {
            let tk = theta_stages.get(k).unwrap_or(&empty);
            check_origin(&class, &theta, tk, x, k)?;
        }
        Ok(ParametricPolicy {
            name: class.name(),
            feedback: Arc::new(ClassFeedback(class)),
            theta,
            theta_stages,
            nominal,
        })
    }

    /// The class name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The shared parameters `theta`.
    pub fn theta(&self) -> &[f64] {
        &self.theta
    }

    /// The per-stage parameters `theta_k` (empty when the class has none).
    pub fn theta_stages(&self) -> &[Vec<f64>] {
        &self.theta_stages
    }

    /// The number of stages `N` of the nominal trajectory.
    pub fn horizon(&self) -> usize {
        self.nominal.len().saturating_sub(1)
    }

    fn stage(&self, k: usize) -> &[f64] {
        self.theta_stages.get(k).map_or(&[], |v| v.as_slice())
    }

    /// The feedback `pi(theta, theta_k, x_k, dx)` at stage `k` (zero past the last stage).
    pub fn feedback(&self, k: usize, dx: &SVector<f64, NX>) -> [f64; NU] {
        match self.nominal.get(k) {
            Some(x) if k < self.horizon() => {
                let d: [f64; NX] = std::array::from_fn(|i| dx[i]);
                self.feedback.eval(&self.theta, self.stage(k), x, &d)
            }
            _ => [0.0; NU],
        }
    }

    /// The linearisation `K_k` at stage `k` (`None` past the last stage).
    pub fn gain(&self, k: usize) -> Option<SMatrix<f64, NU, NX>> {
        (k < self.horizon()).then(|| {
            self.feedback
                .gain(&self.theta, self.stage(k), &self.nominal[k])
        })
    }

    /// `K_k` for every stage `k = 0..N-1`.
    pub fn gains(&self) -> Vec<SMatrix<f64, NU, NX>> {
        (0..self.horizon()).filter_map(|k| self.gain(k)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_gain_linearisation_is_its_parameters() {
        let c = ConstantGain;
        let theta = [1.5, -2.0];
        let k = gain::<_, 2, 1>(&c, &theta, &[], &[0.3, 0.1]);
        assert_eq!(k, SMatrix::<f64, 1, 2>::new(1.5, -2.0));
        let (_, j) = gain_jacobian::<_, 2, 1>(&c, &theta, &[], &[0.3, 0.1]);
        // dK/dx = 0, dK/dtheta = I.
        assert_eq!(j.ncols(), 4);
        assert_eq!(j[(0, 2)], 1.0);
        assert_eq!(j[(1, 3)], 1.0);
        assert_eq!(j[(0, 0)], 0.0);
        assert_eq!(j[(0, 3)], 0.0);
    }
}
