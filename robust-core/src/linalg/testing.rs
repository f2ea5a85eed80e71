//! Fixtures of the linear algebra's tests (compiled for the tests only).
//!
//! In: a seeded random generator or `(row, col, value)` entries. Out: random banded matrices
//! with a dense border, their pattern and values, and the inertia of the dense matrix from its
//! eigenvalues (the oracle every factorisation is checked against).

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::factor::Inertia;
use super::pattern::{SymmetricPattern, pattern_from_entries};

/// A random symmetric band (half-bandwidth `b`) with `border` dense rows, scattered over
/// random indices, as (row, col, value) of either triangle, and its dimension;
/// `coupled_border`: the border rows are coupled with each other too.
pub(crate) fn banded_plus_border(
    rng: &mut ChaCha8Rng,
    n: usize,
    b: usize,
    border: usize,
    definite: bool,
    coupled_border: bool,
) -> (usize, Vec<(usize, usize, f64)>) {
    let dim = n + border;
    let mut at: Vec<usize> = (0..dim).collect();
    for i in (1..dim).rev() {
        let j = rng.random_range(0..=i);
        at.swap(i, j);
    }
    let mut e = Vec::new();
    for i in 0..n {
        let d: f64 = rng.random_range(0.5..2.0);
        let diag = if definite {
            d + 2.0 * b as f64 + border as f64
        } else if rng.random_bool(0.5) {
            d
        } else {
            -d
        };
        e.push((at[i], at[i], diag));
        for j in i.saturating_sub(b)..i {
            if rng.random_bool(0.7) {
                e.push((at[i], at[j], rng.random_range(-1.0..1.0)));
            }
        }
    }
    for r in 0..border {
        let row = at[n + r];
        e.push((row, row, if definite { n as f64 } else { -1.0 }));
        if coupled_border {
            for q in 0..r {
                e.push((row, at[n + q], rng.random_range(-0.5..0.5)));
            }
        }
        for j in 0..n {
            if rng.random_bool(0.8) {
                e.push((row, at[j], rng.random_range(-0.5..0.5)));
            }
        }
    }
    (dim, e)
}

/// The pattern and values of `(row, col, value)` entries (duplicates summed).
pub(crate) fn setup(dim: usize, e: &[(usize, usize, f64)]) -> (SymmetricPattern, Vec<f64>) {
    let pairs: Vec<(usize, usize)> = e.iter().map(|&(i, j, _)| (i, j)).collect();
    let (pattern, slot) = pattern_from_entries(dim, &pairs).expect("valid entries");
    let mut values = vec![0.0; pattern.nnz()];
    for (&s, &(_, _, v)) in slot.iter().zip(e) {
        values[s] += v;
    }
    (pattern, values)
}

/// Inertia `(positive, non-positive)` of the dense symmetric matrix of `(row, col, value)`
/// entries of either triangle (duplicates summed), from its eigenvalues.
pub(crate) fn dense_inertia(dim: usize, e: &[(usize, usize, f64)]) -> (usize, usize) {
    let mut m = nalgebra::DMatrix::<f64>::zeros(dim, dim);
    for &(i, j, v) in e {
        m[(i, j)] += v;
        if i != j {
            m[(j, i)] += v;
        }
    }
    let eig = m.symmetric_eigen();
    let pos = eig.eigenvalues.iter().filter(|&&v| v > 0.0).count();
    (pos, dim - pos)
}

/// How many of `eigenvalues` are positive, negative and zero, zero meaning within `tol`.
pub(crate) fn eigenvalue_inertia(eigenvalues: &[f64], tol: f64) -> Inertia {
    let mut inertia = Inertia::default();
    for &v in eigenvalues {
        if v > tol {
            inertia.positive += 1;
        } else if v < -tol {
            inertia.negative += 1;
        } else {
            inertia.zero += 1;
        }
    }
    inertia
}
