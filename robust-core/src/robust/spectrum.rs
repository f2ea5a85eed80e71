//! The eigen-decomposition behind the robust term: the stage weights and the spectrum of `H_k`.
//!
//! In: `A_k`, `B_k`, the gain `W` and the stage's weights `S_k`, `P`. Out: the [`Spectrum`] of
//! `H_k = S_k^-1/2 M_k^T P M_k S_k^-1/2` (`M_k = A_k + B_k W`): its eigenvalues, largest first,
//! the worst deviations `S^-1/2 v_j`, the relative eigengap and the top cluster, and the value
//! the term takes (the exact or the smoothed maximum).

use super::RobustError;
use nalgebra::{DMatrix, SMatrix, SVector, SymmetricEigen};

/// Iteration cap of the symmetric eigensolver (it converges in a few sweeps for small matrices).
const EIGEN_MAX_ITER: usize = 10_000;

/// Eigenvalues and eigenvectors (columns) of a symmetric matrix, in no particular order.
///
/// `2 x 2` matrices (every stage of a two-state robot) take the closed form of
/// [`symmetric_eigen_2x2`]. Larger ones go through nalgebra's `SymmetricEigen`, which needs a
/// type-level size that a const generic cannot name, so the common sizes are copied into
/// concrete static matrices (no allocation); sizes above 16 go through a heap matrix.
pub fn symmetric_eigen<const N: usize>(
    h: &SMatrix<f64, N, N>,
) -> Option<(SVector<f64, N>, SMatrix<f64, N, N>)> {
    if N == 2 {
        let (values, vectors) = symmetric_eigen_2x2(h[(0, 0)], h[(0, 1)], h[(1, 1)])?;
        return Some((
            SVector::from_fn(|i, _| values[i]),
            SMatrix::from_fn(|i, j| vectors[j][i]),
        ));
    }
    macro_rules! fixed {
        ($($n:literal)*) => {$(
            if N == $n {
                let m = SMatrix::<f64, $n, $n>::from_fn(|i, j| h[(i, j)]);
                let e = SymmetricEigen::try_new(m, f64::EPSILON, EIGEN_MAX_ITER)?;
                return Some((
                    SVector::from_fn(|i, _| e.eigenvalues[i]),
                    SMatrix::from_fn(|i, j| e.eigenvectors[(i, j)]),
                ));
            }
        )*};
    }
    fixed!(1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16);
    let m = DMatrix::from_fn(N, N, |i, j| h[(i, j)]);
    let e = SymmetricEigen::try_new(m, f64::EPSILON, EIGEN_MAX_ITER)?;
    Some((
        SVector::from_fn(|i, _| e.eigenvalues[i]),
        SMatrix::from_fn(|i, j| e.eigenvectors[(i, j)]),
    ))
}

/// Eigen-decomposition of the symmetric `[[a, b], [b, c]]` in closed form: eigenvalues
/// `(a + c)/2 +- r` with `r = hypot((a - c)/2, b)`, the larger first, and unit eigenvectors.
///
/// The eigenvector of the larger eigenvalue is formed from the two terms that do not cancel
/// (`(d + r, b)` for `d = (a - c)/2 >= 0`, `(b, r - d)` otherwise), so it is accurate to
/// rounding for any gap; the second is its rotation by 90 degrees. `None` for non-finite input.
/// Several times faster than the iterative solver on the robust term's hot path.
pub fn symmetric_eigen_2x2(a: f64, b: f64, c: f64) -> Option<([f64; 2], [[f64; 2]; 2])> {
    if !(a.is_finite() && b.is_finite() && c.is_finite()) {
        return None;
    }
    let mean = 0.5 * (a + c);
    let d = 0.5 * (a - c);
    let r = hypot(d, b);
    let (vx, vy) = if d >= 0.0 { (d + r, b) } else { (b, r - d) };
    let norm = hypot(vx, vy);
    let v = if norm > 0.0 {
        [vx / norm, vy / norm]
    } else {
        // A multiple of the identity: every direction is an eigenvector.
        [1.0, 0.0]
    };
    Some(([mean + r, mean - r], [v, [-v[1], v[0]]]))
}

/// `sqrt(x^2 + y^2)`: the plain formula (within 2 ulps) when the squares neither overflow nor
/// underflow, else the library's `hypot`, which scales. The plain one is several times faster,
/// and the robust term takes two per stage and evaluation.
fn hypot(x: f64, y: f64) -> f64 {
    let s = x * x + y * y;
    if (1e-290..1e290).contains(&s) {
        s.sqrt()
    } else {
        x.hypot(y)
    }
}

/// Checks that `m` is symmetric (to a relative 1e-10) and positive definite; returns its
/// eigenvalues and eigenvectors (columns).
pub fn check_positive_definite<const N: usize>(
    name: &str,
    m: &SMatrix<f64, N, N>,
) -> Result<(SVector<f64, N>, SMatrix<f64, N, N>), RobustError> {
    let fail = |reason: String| RobustError::NotPositiveDefinite {
        name: name.to_string(),
        reason,
    };
    if m.iter().any(|v| !v.is_finite()) {
        return Err(fail("non-finite entry".into()));
    }
    let scale = m.amax().max(f64::MIN_POSITIVE);
    let asym = (m - m.transpose()).amax();
    if asym > 1e-10 * scale {
        return Err(fail(format!("not symmetric, max |m - m^T| = {asym:e}")));
    }
    let sym = (m + m.transpose()) * 0.5;
    let eig = symmetric_eigen(&sym).ok_or_else(|| fail("eigensolver did not converge".into()))?;
    let min = eig.0.min();
    if min <= 0.0 {
        return Err(fail(format!("smallest eigenvalue {min:e}")));
    }
    Ok(eig)
}

/// The weights of one stage: `S^-1/2` (of the deviation ellipsoid `dx^T S dx <= 1`) and `P`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageWeights<const NX: usize> {
    pub(super) s_inv_sqrt: SMatrix<f64, NX, NX>,
    pub(super) p: SMatrix<f64, NX, NX>,
}

impl<const NX: usize> StageWeights<NX> {
    /// Weights from `S` and `P`, both symmetric positive definite.
    pub fn new(s: &SMatrix<f64, NX, NX>, p: &SMatrix<f64, NX, NX>) -> Result<Self, RobustError> {
        let (values, vectors) = check_positive_definite("S", s)?;
        check_positive_definite("P", p)?;
        let inv_sqrt = values.map(|l| 1.0 / l.sqrt());
        let s_inv_sqrt =
            vectors * SMatrix::<f64, NX, NX>::from_diagonal(&inv_sqrt) * vectors.transpose();
        Ok(StageWeights {
            s_inv_sqrt: (s_inv_sqrt + s_inv_sqrt.transpose()) * 0.5,
            p: (p + p.transpose()) * 0.5,
        })
    }

    /// `S^-1/2` (the symmetric inverse square root).
    pub fn s_inv_sqrt(&self) -> &SMatrix<f64, NX, NX> {
        &self.s_inv_sqrt
    }

    /// `P`.
    pub fn p(&self) -> &SMatrix<f64, NX, NX> {
        &self.p
    }
}

/// The spectrum of `H_k` as the robust term uses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spectrum<const NX: usize> {
    /// `d_max = lambda_1(H)`.
    pub d_max: f64,
    /// The relative eigengap `(lambda_1 - lambda_2) / lambda_1` (1 when `nx = 1`, 0 when `H = 0`).
    pub eigengap: f64,
    /// How many eigenvalues form the top cluster (1 when the top eigenvalue is simple).
    pub cluster: usize,
    /// The eigenvalues of `H`, largest first (clamped at 0: `H` is positive semidefinite).
    pub eigenvalues: SVector<f64, NX>,
    /// `S^-1/2 v_j` for the unit eigenvectors `v_j`, in the order of `eigenvalues`; the first
    /// `cluster` are the worst deviations on the ellipsoid boundary.
    pub directions: [SVector<f64, NX>; NX],
    /// The width `mu` of the smoothed maximum (0: the exact maximum `d_max`); see
    /// [`Spectrum::value`].
    pub smoothing: f64,
}

impl<const NX: usize> Spectrum<NX> {
    /// This spectrum with the smoothed maximum of width `mu` as its [`value`](Self::value)
    /// (`mu = 0`: the exact maximum).
    pub fn smoothed(mut self, mu: f64) -> Self {
        self.smoothing = mu;
        self
    }

    /// The value the robust term takes: `d_max`, or for a width `mu > 0` the smoothed maximum
    /// `mu ln sum_j exp(lambda_j / mu)`, which lies in `[d_max, d_max + mu ln nx]` and is smooth
    /// and convex in `H` (computed as `lambda_1 + mu ln sum_j exp((lambda_j - lambda_1) / mu)`,
    /// without overflow).
    pub fn value(&self) -> f64 {
        if self.smoothing > 0.0 {
            let sum: f64 = self.shifted_exponentials().iter().sum();
            self.eigenvalues[0] + self.smoothing * sum.ln()
        } else {
            self.d_max
        }
    }

    /// The weight of each eigenvalue in the gradient of [`value`](Self::value), in the order of
    /// `eigenvalues` (they sum to 1): the softmax `exp(lambda_j / mu) / sum_i exp(lambda_i / mu)`
    /// of the smoothed maximum, or for the exact maximum `1 / cluster` on the top cluster (the
    /// cluster average's gradient) and 0 elsewhere.
    pub fn shares(&self) -> [f64; NX] {
        if self.smoothing > 0.0 {
            let mut shares = self.shifted_exponentials();
            let sum: f64 = shares.iter().sum();
            shares.iter_mut().for_each(|s| *s /= sum);
            shares
        } else {
            let mut shares = [0.0; NX];
            shares[..self.cluster].fill(1.0 / self.cluster as f64);
            shares
        }
    }

    /// `exp((lambda_j - lambda_1) / mu)` for each eigenvalue: at most 1, so their sum does not
    /// overflow.
    fn shifted_exponentials(&self) -> [f64; NX] {
        let l1 = self.eigenvalues[0];
        std::array::from_fn(|j| ((self.eigenvalues[j] - l1) / self.smoothing).exp())
    }
}

/// `M = A + B W`.
pub fn closed_loop<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    w: &SMatrix<f64, NU, NX>,
) -> SMatrix<f64, NX, NX> {
    a + b * w
}

/// The spectrum of `H = S^-1/2 M^T P M S^-1/2` for `M = A + B W`.
///
/// `eigengap_tol` is the relative gap under which eigenvalues join the top cluster.
pub fn spectrum<const NX: usize, const NU: usize>(
    a: &SMatrix<f64, NX, NX>,
    b: &SMatrix<f64, NX, NU>,
    w: &SMatrix<f64, NU, NX>,
    weights: &StageWeights<NX>,
    eigengap_tol: f64,
) -> Result<Spectrum<NX>, RobustError> {
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return Err(RobustError::NonFinite("A or B"));
    }
    if w.iter().any(|v| !v.is_finite()) {
        return Err(RobustError::NonFinite("W"));
    }
    let ms = closed_loop(a, b, w) * weights.s_inv_sqrt;
    let h = ms.transpose() * weights.p * ms;
    let h = (h + h.transpose()) * 0.5;
    if h.iter().any(|v| !v.is_finite()) {
        return Err(RobustError::NonFinite("H"));
    }
    let (values, vectors) = symmetric_eigen(&h).ok_or(RobustError::EigenFailed)?;
    // Indices sorted by decreasing eigenvalue.
    let mut order = [0usize; NX];
    for (i, o) in order.iter_mut().enumerate() {
        *o = i;
    }
    order.sort_by(|&i, &j| values[j].total_cmp(&values[i]));
    // H is PSD: negative eigenvalues are rounding.
    let lambda = |i: usize| values[order[i]].max(0.0);
    let l1 = lambda(0);
    let eigengap = if NX < 2 {
        1.0
    } else if l1 > 0.0 {
        (l1 - lambda(1)) / l1
    } else {
        0.0
    };
    let cluster = (1..NX)
        .take_while(|&i| l1 - lambda(i) <= eigengap_tol * l1)
        .count()
        + 1;
    let mut directions = [SVector::<f64, NX>::zeros(); NX];
    for c in 0..NX {
        directions[c] = weights.s_inv_sqrt * vectors.column(order[c]);
    }
    Ok(Spectrum {
        d_max: l1,
        eigengap,
        cluster,
        eigenvalues: SVector::from_fn(|i, _| lambda(i)),
        directions,
        smoothing: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix2;

    /// The fast `hypot` within 2 ulps of the library's, across the range where it takes the
    /// plain formula and at both ends where it falls back.
    #[test]
    fn hypot_matches_the_library_to_two_ulps() {
        let mut cases = vec![
            (0.0, 0.0),
            (3.0, 4.0),
            (-1e-300, 0.0),
            (1e300, 1e300),
            (5e-150, 0.0),
        ];
        let mut x = 0.7_f64;
        for k in 0..2000_i32 {
            // A deterministic spread over 600 orders of magnitude and both signs.
            x = (x * 3.7 + 0.1).fract();
            let e = k % 600 - 300;
            cases.push((
                x * 10f64.powi(e),
                (1.0 - x) * 10f64.powi(-e / 2) * if k % 3 == 0 { -1.0 } else { 1.0 },
            ));
        }
        for (a, b) in cases {
            let (fast, lib) = (hypot(a, b), a.hypot(b));
            assert!(
                (fast - lib).abs() <= 2.0 * f64::EPSILON * lib,
                "{a:e} {b:e}: {fast:e} {lib:e}"
            );
        }
    }

    /// The closed form against its definition: `H v = lambda v` to rounding, orthonormal
    /// vectors, the larger eigenvalue first, and the eigenvalues of nalgebra's solver, over
    /// ordinary, nearly repeated, repeated, diagonal and badly scaled matrices.
    #[test]
    fn closed_form_2x2_is_an_eigen_decomposition() {
        let cases = [
            (2.0, 1.0, 3.0),
            (5.0, -0.3, -1.0),
            (1.0, 1e-12, 1.0),
            (1.0, 0.0, 1.0),
            (4.0, 0.0, 9.0),
            (9.0, 0.0, 4.0),
            (0.0, 0.0, 0.0),
            (1e8, 3e3, 1e-4),
            (1e-6, -2e-7, 3e-6),
            (-2.0, 5.0, -2.0),
            // Squares that overflow and underflow: the scaled `hypot`.
            (1e200, 1e199, 1e-200),
            (1e-200, 3e-201, 2e-200),
        ];
        for (a, b, c) in cases {
            let (values, vectors) = symmetric_eigen_2x2(a, b, c).unwrap();
            let h = Matrix2::new(a, b, b, c);
            let scale = h.amax().max(f64::MIN_POSITIVE);
            assert!(values[0] >= values[1], "{a} {b} {c}: order");
            for k in 0..2 {
                let v = nalgebra::Vector2::new(vectors[k][0], vectors[k][1]);
                assert!((v.norm() - 1.0).abs() < 1e-15, "{a} {b} {c}: norm");
                let res = (h * v - v * values[k]).amax();
                assert!(
                    res <= 4.0 * f64::EPSILON * scale,
                    "{a} {b} {c}: residual {res:e}"
                );
            }
            let dot = vectors[0][0] * vectors[1][0] + vectors[0][1] * vectors[1][1];
            assert!(dot.abs() < 1e-15, "{a} {b} {c}: orthogonality");
            let mut reference: Vec<f64> = h.symmetric_eigen().eigenvalues.iter().copied().collect();
            reference.sort_by(|x, y| y.total_cmp(x));
            for k in 0..2 {
                assert!(
                    (values[k] - reference[k]).abs() <= 4.0 * f64::EPSILON * scale,
                    "{a} {b} {c}: eigenvalue {k}"
                );
            }
        }
        assert!(symmetric_eigen_2x2(f64::NAN, 0.0, 1.0).is_none());
        assert!(symmetric_eigen_2x2(1.0, f64::INFINITY, 1.0).is_none());
        // The generic entry point takes the closed form for N = 2.
        let m = SMatrix::<f64, 2, 2>::new(2.0, 1.0, 1.0, 3.0);
        let (values, vectors) = symmetric_eigen(&m).unwrap();
        for k in 0..2 {
            let res = (m * vectors.column(k) - vectors.column(k) * values[k]).amax();
            assert!(res < 1e-15);
        }
    }
}
