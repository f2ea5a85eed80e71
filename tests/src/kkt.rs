//! KKT matrices for the linear algebra's tests and figures.
//!
//! In: a transcription (any [`NlpProblem`](robust_core::nlp::NlpProblem)) and a seed, or a
//! number of stages. Out: the KKT data of a real transcription at a random point in the
//! solver's layout ([`real_kkt`]), and the pattern of a synthetic trajectory problem with a
//! shared gain ([`trajectory_pattern`], for the KKT system's tests and figures).

/// A path constraint `1 - x_1^2 / 100 - u_0^2 / 4 >= 0` (speed and torque in an ellipse).
pub struct Ellipse;

impl<const NX: usize, const NU: usize> robust_core::transcription::PathConstraints<NX, NU>
    for Ellipse
{
    fn count(&self) -> usize {
        1
    }

    fn value<D: robust_core::Scalar>(&self, _: usize, _: usize, x: &[D; NX], u: &[D; NU]) -> D {
        D::one() - x[1] * x[1] / 100.0 - u[0] * u[0] / 4.0
    }
}

/// The KKT data of a real transcription at a random point: `(n, m, hessian, jacobian)` with
/// one slack per inequality row (as the solver adds them), and the values.
pub struct RealKkt {
    /// Variables, slacks included.
    pub n: usize,
    /// Constraints.
    pub m: usize,
    /// The Hessian pattern (lower triangle).
    pub hess: Vec<(usize, usize)>,
    /// The Jacobian pattern, the slacks' `-1` entries included.
    pub jac: Vec<(usize, usize)>,
    /// Hessian values in the pattern's order.
    pub hv: Vec<f64>,
    /// Jacobian values in the pattern's order.
    pub jv: Vec<f64>,
}

impl RealKkt {
    /// Its dimensions and patterns.
    pub fn shape(&self) -> robust_core::ipm::kkt::KktShape<'_> {
        robust_core::ipm::kkt::KktShape {
            n: self.n,
            m: self.m,
            hessian: &self.hess,
            jacobian: &self.jac,
            low_rank: 0,
        }
    }

    /// Its KKT system, analysed for `solver`.
    pub fn system(
        &self,
        solver: robust_core::linalg::LinearSolver,
    ) -> Result<robust_core::ipm::kkt::KktSystem, robust_core::linalg::LinsolveError> {
        let options = robust_core::ipm::kkt::KktOptions {
            linear_solver: solver,
            ..Default::default()
        };
        robust_core::ipm::kkt::KktSystem::new(&self.shape(), &options)
    }
}

/// The KKT data of `nlp` near its initial point (perturbed by `seed`), with random
/// multipliers for a rich Hessian and one slack per inequality row.
pub fn real_kkt<P: robust_core::nlp::NlpProblem>(nlp: &mut P, seed: u64) -> RealKkt {
    use rand::{RngExt, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (nv, m) = (nlp.num_variables(), nlp.num_constraints());
    let mut x = vec![0.0; nv];
    nlp.initial_point(&mut x);
    // Close to the start, where every term is defined (the propagated ellipsoids stay positive
    // definite under the margins' square roots); the random multipliers make the Hessian rich.
    x.iter_mut()
        .for_each(|v| *v += rng.random_range(-0.05..0.05));
    let lam: Vec<f64> = (0..m).map(|_| rng.random_range(-1.0..1.0)).collect();
    let (mut lo, mut hi) = (vec![0.0; m], vec![0.0; m]);
    nlp.constraint_bounds(&mut lo, &mut hi);
    let mut jac = nlp.jacobian_structure();
    let mut jv = vec![0.0; jac.len()];
    nlp.jacobian_values(&x, &mut jv).expect("jacobian");
    let mut n = nv;
    for r in 0..m {
        if lo[r] != hi[r] {
            jac.push((r, n));
            jv.push(-1.0);
            n += 1;
        }
    }
    let hess = nlp.hessian_structure();
    let mut hv = vec![0.0; hess.len()];
    nlp.hessian_values(&x, 1.0, &lam, &mut hv).expect("hessian");
    RealKkt {
        n,
        m,
        hess,
        jac,
        hv,
        jv,
    }
}

/// `(n, m, hessian, jacobian)` of a test problem.
pub type TrajectoryPattern = (usize, usize, Vec<(usize, usize)>, Vec<(usize, usize)>);

/// The KKT pattern of a trajectory problem: `stages` stages of 4 states and 1 control,
/// dynamics defects `x_{k+1} - F(x_k, u_k, W) = 0`, and 4 shared variables (a gain `W`)
/// entering every stage. Returns `(n, m, hessian, jacobian)`.
pub fn trajectory_pattern(stages: usize) -> TrajectoryPattern {
    let (nx, nu, nw) = (4, 1, 4);
    let per = nx + nu;
    let n = stages * per + nx + nw;
    let m = stages * nx;
    let shared = stages * per + nx;
    let mut hess = Vec::new();
    let mut jac = Vec::new();
    for k in 0..stages {
        let base = k * per;
        for i in 0..per {
            for j in 0..=i {
                hess.push((base + i, base + j));
            }
            for w in 0..nw {
                hess.push((shared + w, base + i));
            }
        }
        for r in 0..nx {
            let row = k * nx + r;
            for j in 0..per {
                jac.push((row, base + j));
            }
            jac.push((row, base + per + r));
            for w in 0..nw {
                jac.push((row, shared + w));
            }
        }
    }
    for i in 0..nw {
        for j in 0..=i {
            hess.push((shared + i, shared + j));
        }
    }
    (n, m, hess, jac)
}

/// The KKT system of `nlp`'s patterns (an NLP without inequality rows, whose variables and
/// rows are the KKT matrix's) factored by `solver`, offered the problem's stage structure: the
/// roles of its variables, then of its rows.
pub fn kkt_system<P: robust_core::nlp::NlpProblem>(
    nlp: &P,
    hessian: &[(usize, usize)],
    jacobian: &[(usize, usize)],
    solver: robust_core::linalg::LinearSolver,
) -> Result<robust_core::ipm::kkt::KktSystem, robust_core::linalg::LinsolveError> {
    use robust_core::ipm::kkt::{KktOptions, KktShape, KktSystem};
    let offer = || {
        let s = nlp.structured_kkt()?;
        let mut f = s.factorization;
        f.set_roles(s.variables.iter().chain(&s.rows).copied().collect());
        Ok(f)
    };
    KktSystem::with_structure(
        &KktShape {
            n: nlp.num_variables(),
            m: nlp.num_constraints(),
            hessian,
            jacobian,
            low_rank: 0,
        },
        &KktOptions {
            linear_solver: solver,
            ..KktOptions::default()
        },
        offer,
    )
}
