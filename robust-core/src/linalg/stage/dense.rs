//! The pivot blocks of the stage factorisation: a dense symmetric indefinite `L D L^T` with
//! Bunch-Kaufman pivoting on small column-major matrices.
//!
//! In: a symmetric `n x n` matrix in full column-major storage (both triangles). Out: in
//! place, `P A P^T = L D L^T` with `D` made of 1x1 and 2x2 blocks, the signs of `D` (the
//! matrix's inertia, by Sylvester's law) and solves with it. Nothing allocates: the caller
//! owns the storage, so stage blocks of compile-time size (`SMatrix::as_mut_slice`) and the
//! border's run-time sized block use the same code.

use crate::linalg::Inertia;

/// Bunch and Kaufman's threshold `(1 + sqrt 17) / 8`, which bounds the growth of the entries.
const ALPHA: f64 = 0.640_388_203_202_208_4;

/// Marks the second column of a 2x2 pivot block in the pivot record.
const SECOND: usize = usize::MAX;

/// Factors the symmetric `a` (`n x n`, column-major, both triangles) in place: afterwards its
/// strict lower triangle holds `L` (unit diagonal), its diagonal and the first subdiagonal of
/// each 2x2 block hold `D`, and `swap[k]` is the row exchanged with row `k` at step `k`
/// (`SECOND` for the second column of a 2x2 block, whose exchange is at the first one).
/// Returns the inertia of `a`, or `None` at a zero (or non-finite) pivot: the matrix is
/// singular and cannot be solved with.
#[inline(always)]
pub(crate) fn factor(a: &mut [f64], n: usize, swap: &mut [usize]) -> Option<Inertia> {
    debug_assert!(a.len() >= n * n && swap.len() >= n);
    let at = |i: usize, j: usize| i + j * n;
    let mut inertia = Inertia::default();
    let mut k = 0;
    while k < n {
        let diag = a[at(k, k)].abs();
        let (mut imax, mut colmax) = (k, 0.0_f64);
        for i in k + 1..n {
            if a[at(i, k)].abs() > colmax {
                (imax, colmax) = (i, a[at(i, k)].abs());
            }
        }
        if diag.max(colmax) == 0.0 || !diag.is_finite() || !colmax.is_finite() {
            return None;
        }
        let (pivot, two) = if diag >= ALPHA * colmax {
            (k, false)
        } else {
            let mut rowmax = 0.0_f64;
            for j in k..n {
                if j != imax {
                    rowmax = rowmax.max(a[at(imax, j)].abs());
                }
            }
            if diag * rowmax >= ALPHA * colmax * colmax {
                (k, false)
            } else if a[at(imax, imax)].abs() >= ALPHA * rowmax {
                (imax, false)
            } else {
                (imax, true)
            }
        };
        let target = if two { k + 1 } else { k };
        exchange(a, n, target, pivot);
        swap[k] = pivot;
        if two {
            swap[k + 1] = SECOND;
            let (d11, d21, d22) = (a[at(k, k)], a[at(k + 1, k)], a[at(k + 1, k + 1)]);
            let det = d11 * d22 - d21 * d21;
            if det == 0.0 || !det.is_finite() {
                return None;
            }
            if det < 0.0 {
                inertia.positive += 1;
                inertia.negative += 1;
            } else if d11 > 0.0 {
                inertia.positive += 2;
            } else {
                inertia.negative += 2;
            }
            eliminate_two(a, n, k, [d11, d21, d22], det);
            k += 2;
        } else {
            let d = a[at(k, k)];
            if d > 0.0 {
                inertia.positive += 1;
            } else {
                inertia.negative += 1;
            }
            eliminate_one(a, n, k, d);
            k += 1;
        }
    }
    Some(inertia)
}

/// Exchanges rows and columns `p` and `q` of the symmetric `a` (the rows of the columns of
/// `L` already computed move with them, so that `L` is that of `P A P^T`).
#[inline(always)]
fn exchange(a: &mut [f64], n: usize, p: usize, q: usize) {
    if p == q {
        return;
    }
    for j in 0..n {
        a.swap(p + j * n, q + j * n);
    }
    for i in 0..n {
        a.swap(i + p * n, i + q * n);
    }
}

/// The 1x1 pivot `d` at `k`: the trailing block's update (the lower triangle, mirrored, so
/// that the block stays exactly symmetric) and `L`'s column.
#[inline(always)]
fn eliminate_one(a: &mut [f64], n: usize, k: usize, d: f64) {
    let inv = 1.0 / d;
    for j in k + 1..n {
        for i in j..n {
            a[i + j * n] -= a[i + k * n] * a[j + k * n] * inv;
            a[j + i * n] = a[i + j * n];
        }
    }
    for i in k + 1..n {
        a[i + k * n] *= inv;
        a[k + i * n] = 0.0;
    }
}

/// The 2x2 pivot `[[d11, d21], [d21, d22]]` (determinant `det`) at `k, k + 1`.
#[inline(always)]
fn eliminate_two(a: &mut [f64], n: usize, k: usize, d: [f64; 3], det: f64) {
    let [d11, d21, d22] = d;
    let inv = 1.0 / det;
    // L's two columns: [a_ik, a_ik1] D^-1, with D^-1 = [[d22, -d21], [-d21, d11]] / det.
    for j in k + 2..n {
        let (ajk, ajk1) = (a[j + k * n], a[j + (k + 1) * n]);
        let l1 = (ajk * d22 - ajk1 * d21) * inv;
        let l2 = (ajk1 * d11 - ajk * d21) * inv;
        for i in j..n {
            a[i + j * n] -= a[i + k * n] * l1 + a[i + (k + 1) * n] * l2;
            a[j + i * n] = a[i + j * n];
        }
    }
    for i in k + 2..n {
        let (aik, aik1) = (a[i + k * n], a[i + (k + 1) * n]);
        a[i + k * n] = (aik * d22 - aik1 * d21) * inv;
        a[i + (k + 1) * n] = (aik1 * d11 - aik * d21) * inv;
        a[k + i * n] = 0.0;
        a[k + 1 + i * n] = 0.0;
    }
}

/// Overwrites `b` with `A^-1 b` for the factorisation [`factor`] left in `a` and `swap`.
#[inline(always)]
pub(crate) fn solve(a: &[f64], n: usize, swap: &[usize], b: &mut [f64]) {
    let at = |i: usize, j: usize| i + j * n;
    for k in 0..n {
        exchange_entries(b, swap, k, n);
    }
    // L^-1, one column at a time (a 2x2 block's two columns have no entry between them).
    let mut k = 0;
    while k < n {
        let step = block_len(swap, k, n);
        for c in k..k + step {
            let bc = b[c];
            for i in k + step..n {
                b[i] -= a[at(i, c)] * bc;
            }
        }
        k += step;
    }
    // D^-1.
    let mut k = 0;
    while k < n {
        if block_len(swap, k, n) == 2 {
            let (d11, d21, d22) = (a[at(k, k)], a[at(k + 1, k)], a[at(k + 1, k + 1)]);
            let det = d11 * d22 - d21 * d21;
            let (b1, b2) = (b[k], b[k + 1]);
            b[k] = (d22 * b1 - d21 * b2) / det;
            b[k + 1] = (d11 * b2 - d21 * b1) / det;
            k += 2;
        } else {
            b[k] /= a[at(k, k)];
            k += 1;
        }
    }
    // L^-T.
    for c in (0..n).rev() {
        let first = if c + 1 < n && swap[c + 1] == SECOND {
            c + 2
        } else {
            c + 1
        };
        let mut s = b[c];
        for i in first..n {
            s -= a[at(i, c)] * b[i];
        }
        b[c] = s;
    }
    for k in (0..n).rev() {
        exchange_entries(b, swap, k, n);
    }
}

/// The length of the pivot block starting at column `k`.
#[inline(always)]
fn block_len(swap: &[usize], k: usize, n: usize) -> usize {
    if k + 1 < n && swap[k + 1] == SECOND {
        2
    } else {
        1
    }
}

/// The exchange of step `k` (of `n`) applied to a vector.
#[inline(always)]
fn exchange_entries(b: &mut [f64], swap: &[usize], k: usize, n: usize) {
    let p = swap[k];
    if p == SECOND {
        return;
    }
    // A 2x2 block at k exchanged row k + 1 with p; a 1x1 one row k.
    b.swap(k + block_len(swap, k, n) - 1, p);
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn eigen_inertia(m: &DMatrix<f64>) -> Inertia {
        let eig = m.clone().symmetric_eigen();
        let tol = 1e-12 * m.amax().max(1.0);
        crate::linalg::testing::eigenvalue_inertia(eig.eigenvalues.as_slice(), tol)
    }

    #[test]
    fn factor_gives_the_eigenvalue_inertia_and_solves() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for trial in 0..400 {
            let n = 1 + trial % 9;
            let mut m = DMatrix::<f64>::zeros(n, n);
            for j in 0..n {
                for i in j..n {
                    // Small diagonals force the 2x2 pivots and the exchanges.
                    let scale = if i == j && trial % 3 == 0 { 1e-3 } else { 1.0 };
                    let v = scale * rng.random_range(-1.0..1.0);
                    m[(i, j)] = v;
                    m[(j, i)] = v;
                }
            }
            if trial % 5 == 0 && n > 1 {
                m[(0, 0)] = 0.0;
            }
            let mut a = m.as_slice().to_vec();
            let mut swap = vec![0; n];
            let inertia = factor(&mut a, n, &mut swap).expect("nonsingular");
            assert_eq!(inertia, eigen_inertia(&m), "trial {trial}: {m}");
            let x: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).cos()).collect();
            let mut b = (&m * DMatrix::from_column_slice(n, 1, &x))
                .as_slice()
                .to_vec();
            solve(&a, n, &swap, &mut b);
            let cond = {
                let s = m.clone().svd(false, false).singular_values;
                s.max() / s.min()
            };
            for (p, q) in b.iter().zip(&x) {
                assert!(
                    (p - q).abs() <= 1e-12 * cond.max(1.0),
                    "trial {trial}: {p} vs {q}"
                );
            }
        }
    }

    #[test]
    fn a_singular_matrix_stops_at_a_zero_pivot() {
        // [[1, 1], [1, 1]] is singular; so is the zero matrix and one with a zero column.
        for m in [
            vec![1.0, 1.0, 1.0, 1.0],
            vec![0.0, 0.0, 0.0, 0.0],
            vec![2.0, 0.0, 0.0, 0.0],
        ] {
            let mut a = m.clone();
            let mut swap = [0; 2];
            assert_eq!(factor(&mut a, 2, &mut swap), None, "{m:?}");
        }
        let mut a = vec![1.0, f64::NAN, f64::NAN, 1.0];
        assert_eq!(factor(&mut a, 2, &mut [0; 2]), None);
    }
}
