//! A nonlinear program's matrices as `sprs` sparse matrices, and as MatrixMarket files.
//!
//! In: any [`NlpProblem`], a point `x` and constraint multipliers `lambda` (a solve's final
//! iterate, say). Out: [`NlpMatrices`]: the constraint Jacobian `J = dc/dx` (`m x n`), the
//! Lagrangian Hessian `H = hess f + sum_i lambda_i hess c_i` (`n x n`, both triangles) and the
//! Newton matrix `K = [H + Sigma, J^T; J, 0]` of the primal-dual system, with
//! `Sigma = diag(z_L / (x - x_L) + z_U / (x_U - x))` from the bound multipliers, as compressed
//! sparse row matrices; [`NlpMatrices::write_matrix_market`] writes them for a researcher to
//! inspect (SciPy's `scipy.io.mmread`, MATLAB's `mmread`, Julia's `MatrixMarket`).
//!
//! `K` has the solver's pattern but not its every value: the solver adds its inertia-correcting
//! regularisation, and the barrier terms of inequality rows, when it factorises. Duplicate
//! entries of the problem's triplet structures are summed, as the solver sums them.

use crate::nlp::{EvalError, NlpProblem};
use sprs::{CsMat, TriMat};
use std::path::{Path, PathBuf};
use thiserror::Error;

/// Why the matrices could not be built or written.
#[derive(Debug, Error)]
pub enum ExportError {
    /// The problem refused to evaluate at the point.
    #[error(transparent)]
    Eval(#[from] EvalError),
    /// A vector whose length does not fit the problem.
    #[error("{what} has {got} entries but the problem has {expected}")]
    Dimension {
        /// Which input.
        what: &'static str,
        /// The problem's size.
        expected: usize,
        /// The length given.
        got: usize,
    },
    /// A file could not be written.
    #[error("cannot write {}: {source}", path.display())]
    Write {
        /// The file.
        path: PathBuf,
        /// The reason.
        source: std::io::Error,
    },
}

/// Where the matrices are taken: a point and its multipliers.
#[derive(Debug, Clone, Copy)]
pub struct Point<'a> {
    /// The variables, length `n`.
    pub x: &'a [f64],
    /// The constraint multipliers, length `m`.
    pub lambda: &'a [f64],
    /// The multipliers of the lower variable bounds, length `n`.
    pub z_lower: &'a [f64],
    /// The multipliers of the upper variable bounds, length `n`.
    pub z_upper: &'a [f64],
}

/// The Jacobian, the Lagrangian Hessian and the primal-dual Newton matrix at one point.
#[derive(Debug, Clone, PartialEq)]
pub struct NlpMatrices {
    /// `J = dc/dx`, `m x n`.
    pub jacobian: CsMat<f64>,
    /// `H`, `n x n`, symmetric, both triangles stored.
    pub hessian: CsMat<f64>,
    /// `K = [H + Sigma, J^T; J, 0]`, `(n + m) x (n + m)`, symmetric, both triangles stored.
    pub kkt: CsMat<f64>,
}

impl NlpMatrices {
    /// Evaluates `problem`'s matrices at `point` (the objective's factor in `H` is 1).
    pub fn at(problem: &mut dyn NlpProblem, point: Point<'_>) -> Result<Self, ExportError> {
        let (n, m) = (problem.num_variables(), problem.num_constraints());
        check_len("x", n, point.x)?;
        check_len("lambda", m, point.lambda)?;
        check_len("z_lower", n, point.z_lower)?;
        check_len("z_upper", n, point.z_upper)?;
        let jacobian = jacobian(problem, point.x)?;
        let hessian = hessian(problem, point.x, point.lambda)?;
        let sigma = barrier_diagonal(problem, point);
        let kkt = newton_matrix(&hessian, &jacobian, &sigma);
        Ok(NlpMatrices {
            jacobian,
            hessian,
            kkt,
        })
    }

    /// Writes `jacobian.mtx` (general), `hessian.mtx` and `kkt.mtx` (symmetric: the lower
    /// triangle) into `dir`, which must exist; returns the paths written.
    pub fn write_matrix_market(&self, dir: &Path) -> Result<Vec<PathBuf>, ExportError> {
        let files = [
            ("jacobian.mtx", &self.jacobian, false),
            ("hessian.mtx", &self.hessian, true),
            ("kkt.mtx", &self.kkt, true),
        ];
        let mut written = Vec::with_capacity(files.len());
        for (name, matrix, symmetric) in files {
            let path = dir.join(name);
            let result = if symmetric {
                write_lower_triangle(&path, matrix)
            } else {
                sprs::io::write_matrix_market(&path, matrix)
            };
            result.map_err(|source| ExportError::Write {
                path: path.clone(),
                source,
            })?;
            written.push(path);
        }
        Ok(written)
    }
}

/// A symmetric matrix as MatrixMarket's `symmetric` format wants it: the lower triangle
/// (`sprs::io::write_matrix_market_sym` writes the upper one, which strict readers refuse).
fn write_lower_triangle(path: &Path, matrix: &CsMat<f64>) -> std::io::Result<()> {
    use std::io::Write;
    let mut w = std::io::BufWriter::new(std::fs::File::create(path)?);
    let lower = || matrix.iter().filter(|&(_, (i, j))| i >= j);
    writeln!(w, "%%MatrixMarket matrix coordinate real symmetric")?;
    writeln!(w, "{} {} {}", matrix.rows(), matrix.cols(), lower().count())?;
    for (v, (i, j)) in lower() {
        writeln!(w, "{} {} {v:e}", i + 1, j + 1)?;
    }
    w.flush()
}

fn check_len(what: &'static str, expected: usize, v: &[f64]) -> Result<(), ExportError> {
    match v.len() == expected {
        true => Ok(()),
        false => Err(ExportError::Dimension {
            what,
            expected,
            got: v.len(),
        }),
    }
}

/// `dc/dx` at `x` as an `m x n` matrix.
pub fn jacobian(problem: &mut dyn NlpProblem, x: &[f64]) -> Result<CsMat<f64>, EvalError> {
    let (n, m) = (problem.num_variables(), problem.num_constraints());
    let structure = problem.jacobian_structure();
    let mut values = vec![0.0; structure.len()];
    problem.jacobian_values(x, &mut values)?;
    let mut t = TriMat::with_capacity((m, n), structure.len());
    for (&(row, col), &v) in structure.iter().zip(&values) {
        t.add_triplet(row, col, v);
    }
    Ok(t.to_csr())
}

/// The Lagrangian Hessian `hess f + sum_i lambda_i hess c_i` at `x`, both triangles stored.
/// A problem without an exact Hessian gives the empty `n x n` matrix.
pub fn hessian(
    problem: &mut dyn NlpProblem,
    x: &[f64],
    lambda: &[f64],
) -> Result<CsMat<f64>, EvalError> {
    let n = problem.num_variables();
    if !problem.has_exact_hessian() {
        return Ok(CsMat::zero((n, n)));
    }
    let structure = problem.hessian_structure();
    let mut values = vec![0.0; structure.len()];
    problem.hessian_values(x, 1.0, lambda, &mut values)?;
    let mut t = TriMat::with_capacity((n, n), 2 * structure.len());
    for (&(row, col), &v) in structure.iter().zip(&values) {
        t.add_triplet(row, col, v);
        if row != col {
            t.add_triplet(col, row, v);
        }
    }
    Ok(t.to_csr())
}

/// `z_L / (x - x_L) + z_U / (x_U - x)` per variable, over the finite bounds only.
fn barrier_diagonal(problem: &dyn NlpProblem, point: Point<'_>) -> Vec<f64> {
    let n = problem.num_variables();
    let (mut lo, mut hi) = (vec![0.0; n], vec![0.0; n]);
    problem.variable_bounds(&mut lo, &mut hi);
    (0..n)
        .map(|i| {
            let mut s = 0.0;
            if lo[i].is_finite() {
                s += point.z_lower[i] / (point.x[i] - lo[i]);
            }
            if hi[i].is_finite() {
                s += point.z_upper[i] / (hi[i] - point.x[i]);
            }
            s
        })
        .collect()
}

/// `[H + diag(sigma), J^T; J, 0]`.
fn newton_matrix(hessian: &CsMat<f64>, jacobian: &CsMat<f64>, sigma: &[f64]) -> CsMat<f64> {
    let (m, n) = (jacobian.rows(), jacobian.cols());
    let mut t = TriMat::with_capacity(
        (n + m, n + m),
        hessian.nnz() + 2 * jacobian.nnz() + sigma.len(),
    );
    for (&v, (i, j)) in hessian.iter() {
        t.add_triplet(i, j, v);
    }
    for (i, &s) in sigma.iter().enumerate() {
        if s != 0.0 {
            t.add_triplet(i, i, s);
        }
    }
    for (&v, (i, j)) in jacobian.iter() {
        t.add_triplet(n + i, j, v);
        t.add_triplet(j, n + i, v);
    }
    t.to_csr()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `min x0^2 x1 + x1  s.t.  x0 + x1^2 = 1,  0 <= x0`: small enough to write out by hand.
    struct Small;

    impl NlpProblem for Small {
        fn num_variables(&self) -> usize {
            2
        }
        fn num_constraints(&self) -> usize {
            1
        }
        fn variable_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
            lower.copy_from_slice(&[0.0, f64::NEG_INFINITY]);
            upper.copy_from_slice(&[f64::INFINITY, f64::INFINITY]);
        }
        fn constraint_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
            lower[0] = 1.0;
            upper[0] = 1.0;
        }
        fn initial_point(&self, x: &mut [f64]) {
            x.fill(0.5);
        }
        fn jacobian_structure(&self) -> Vec<(usize, usize)> {
            vec![(0, 0), (0, 1)]
        }
        fn hessian_structure(&self) -> Vec<(usize, usize)> {
            // (1, 1) twice: duplicates are summed.
            vec![(0, 0), (1, 0), (1, 1), (1, 1)]
        }
        fn objective(&mut self, x: &[f64]) -> Result<f64, EvalError> {
            Ok(x[0] * x[0] * x[1] + x[1])
        }
        fn gradient(&mut self, x: &[f64], g: &mut [f64]) -> Result<(), EvalError> {
            g.copy_from_slice(&[2.0 * x[0] * x[1], x[0] * x[0] + 1.0]);
            Ok(())
        }
        fn constraints(&mut self, x: &[f64], c: &mut [f64]) -> Result<(), EvalError> {
            c[0] = x[0] + x[1] * x[1];
            Ok(())
        }
        fn jacobian_values(&mut self, x: &[f64], v: &mut [f64]) -> Result<(), EvalError> {
            v.copy_from_slice(&[1.0, 2.0 * x[1]]);
            Ok(())
        }
        fn hessian_values(
            &mut self,
            x: &[f64],
            obj: f64,
            lambda: &[f64],
            v: &mut [f64],
        ) -> Result<(), EvalError> {
            v.copy_from_slice(&[obj * 2.0 * x[1], obj * 2.0 * x[0], lambda[0], lambda[0]]);
            Ok(())
        }
    }

    fn dense(m: &CsMat<f64>) -> Vec<Vec<f64>> {
        let mut d = vec![vec![0.0; m.cols()]; m.rows()];
        for (&v, (i, j)) in m.iter() {
            d[i][j] += v;
        }
        d
    }

    fn at_point() -> NlpMatrices {
        let point = Point {
            x: &[0.5, 3.0],
            lambda: &[-2.0],
            z_lower: &[0.25, 0.0],
            z_upper: &[0.0, 0.0],
        };
        NlpMatrices::at(&mut Small, point).unwrap()
    }

    #[test]
    fn matrices_match_the_hand_written_ones() {
        let m = at_point();
        assert_eq!(dense(&m.jacobian), vec![vec![1.0, 6.0]]);
        // hess f = [2 x1, 2 x0; 2 x0, 0], lambda hess c = [0, 0; 0, 2 lambda].
        assert_eq!(dense(&m.hessian), vec![vec![6.0, 1.0], vec![1.0, -4.0]]);
        // Sigma_00 = z_L / (x0 - 0) = 0.5.
        let k = vec![
            vec![6.5, 1.0, 1.0],
            vec![1.0, -4.0, 6.0],
            vec![1.0, 6.0, 0.0],
        ];
        assert_eq!(dense(&m.kkt), k);
    }

    #[test]
    fn matrix_market_files_read_back_as_the_same_matrices() {
        let m = at_point();
        let dir = std::env::temp_dir().join(format!("robust-export-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let files = m.write_matrix_market(&dir).unwrap();
        assert_eq!(files.len(), 3);
        for (file, matrix) in files.iter().zip([&m.jacobian, &m.hessian, &m.kkt]) {
            let read: TriMat<f64> = sprs::io::read_matrix_market(file).unwrap();
            assert_eq!(dense(&read.to_csr()), dense(matrix), "{}", file.display());
        }
        let text = std::fs::read_to_string(dir.join("kkt.mtx")).unwrap();
        assert!(text.starts_with("%%MatrixMarket matrix coordinate real symmetric"));
        // The lower triangle only: no entry with row < column.
        for line in text.lines().filter(|l| !l.starts_with('%')).skip(1) {
            let ij: Vec<usize> = line
                .split_whitespace()
                .take(2)
                .map(|s| s.parse().unwrap())
                .collect();
            assert!(ij[0] >= ij[1], "{line}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn wrong_lengths_are_errors() {
        let point = Point {
            x: &[0.5],
            lambda: &[0.0],
            z_lower: &[0.0, 0.0],
            z_upper: &[0.0, 0.0],
        };
        let e = NlpMatrices::at(&mut Small, point).unwrap_err();
        assert_eq!(e.to_string(), "x has 1 entries but the problem has 2");
    }
}
