//! A profile (envelope) `L D L^T` for banded matrices with a few dense rows, the shape of a
//! trajectory KKT matrix whose shared gain `W` touches every stage.
//!
//! In: a [`SymmetricPattern`] and an [`Ordering`], then values in the pattern's order.
//! Out: the inertia from the signs of `D` (no pivoting, exactly like
//! [`FaerLdlt`](super::faer::FaerLdlt), so the solver's inertia correction is unchanged) and
//! solves with the factor, behind [`SymmetricFactorization`].
//!
//! The ordering [`Ordering::Amd`] is read here as "the band ordering": the rows of high degree
//! (the border) go last, the others in reverse Cuthill-McKee order. In that order the envelope
//! of each row (from its first nonzero to the diagonal) holds all of its fill, so the factor is
//! stored row by row in one contiguous array and each entry is a dot product of two contiguous
//! slices.
//!
//! The solver's band path is the blocked [`BandLdlt`](super::band::BandLdlt), which reuses
//! [`band_ordering`] and is faster per entry; this row-by-row version is a second
//! implementation for the tests to check it against (compiled for the tests only).

use super::factor::{Inertia, LinsolveError, SymmetricFactorization};
use super::ordering::{Ordering, band_ordering, check_permutation};
use super::pattern::{SymmetricPattern, non_finite};

/// Profile `L D L^T` without pivoting.
#[derive(Debug, Clone, Default)]
pub struct ProfileLdlt {
    n: usize,
    /// `perm[k]`: the original index eliminated `k`-th.
    perm: Vec<usize>,
    /// Number of dense rows ordered last (0 for a given ordering).
    border: usize,
    /// The pattern's column starts (to name the column of a bad value).
    col_ptr: Vec<usize>,
    /// First column of row `k`'s envelope (`first[k] <= k`).
    first: Vec<usize>,
    /// Start of row `k`'s off-diagonal entries in `l`, length `n + 1`.
    row_start: Vec<usize>,
    /// For each slot of the pattern, its place: `l` index, or `usize::MAX - k` for `d[k]`.
    place: Vec<usize>,
    l: Vec<f64>,
    d: Vec<f64>,
    /// `L_ik d_k` of the row being factored.
    scratch: Vec<f64>,
    /// The right-hand side in elimination order.
    work: Vec<f64>,
    factored: bool,
}

impl ProfileLdlt {
    /// An empty factorisation; call [`SymmetricFactorization::analyze`] first.
    pub fn new() -> Self {
        Self::default()
    }

    /// The elimination order computed by the last analysis: `perm[k]` is eliminated `k`-th.
    pub fn permutation(&self) -> &[usize] {
        &self.perm
    }

    /// Number of dense rows the band ordering put last.
    pub fn border(&self) -> usize {
        self.border
    }

    /// The largest distance from a row's first envelope entry to its diagonal, over the rows
    /// before the border.
    pub fn bandwidth(&self) -> usize {
        (0..self.n - self.border)
            .map(|k| k - self.first[k])
            .max()
            .unwrap_or(0)
    }
}

impl SymmetricFactorization for ProfileLdlt {
    fn analyze(
        &mut self,
        pattern: &SymmetricPattern,
        ordering: &Ordering,
    ) -> Result<(), LinsolveError> {
        pattern.validate()?;
        let n = pattern.n;
        let (perm, border) = match ordering {
            Ordering::Amd => band_ordering(pattern),
            Ordering::Natural => ((0..n).collect(), 0),
            Ordering::Custom(p) => {
                check_permutation(p, n)?;
                (p.clone(), 0)
            }
        };
        let mut inverse = vec![0usize; n];
        for (k, &p) in perm.iter().enumerate() {
            inverse[p] = k;
        }
        let mut first: Vec<usize> = (0..n).collect();
        for j in 0..n {
            for &i in &pattern.row_idx[pattern.col_ptr[j]..pattern.col_ptr[j + 1]] {
                let (a, b) = (inverse[i], inverse[j]);
                let (row, col) = (a.max(b), a.min(b));
                first[row] = first[row].min(col);
            }
        }
        let mut row_start = Vec::with_capacity(n + 1);
        row_start.push(0usize);
        for k in 0..n {
            row_start.push(row_start[k] + (k - first[k]));
        }
        let mut place = Vec::with_capacity(pattern.nnz());
        for j in 0..n {
            for &i in &pattern.row_idx[pattern.col_ptr[j]..pattern.col_ptr[j + 1]] {
                let (a, b) = (inverse[i], inverse[j]);
                let (row, col) = (a.max(b), a.min(b));
                place.push(if row == col {
                    usize::MAX - row
                } else {
                    row_start[row] + (col - first[row])
                });
            }
        }
        self.n = n;
        self.l = vec![0.0; row_start[n]];
        self.d = vec![0.0; n];
        self.scratch = vec![0.0; n];
        self.work = vec![0.0; n];
        self.perm = perm;
        self.border = border;
        self.col_ptr = pattern.col_ptr.clone();
        self.first = first;
        self.row_start = row_start;
        self.place = place;
        self.factored = false;
        Ok(())
    }

    fn factor(&mut self, values: &[f64]) -> Result<Inertia, LinsolveError> {
        self.factored = false;
        if self.perm.len() != self.n || self.row_start.len() != self.n + 1 {
            return Err(LinsolveError::NotFactored);
        }
        if values.len() != self.place.len() {
            return Err(LinsolveError::WrongLength {
                expected: self.place.len(),
                got: values.len(),
            });
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(non_finite(values, &self.col_ptr));
        }
        self.l.fill(0.0);
        self.d.fill(0.0);
        for (&p, &v) in self.place.iter().zip(values) {
            if p >= self.l.len() {
                self.d[usize::MAX - p] += v;
            } else {
                self.l[p] += v;
            }
        }
        let mut inertia = Inertia::default();
        for i in 0..self.n {
            let fi = self.first[i];
            let ri = self.row_start[i];
            // Row i: t_j = a_ij - sum_k t_k L_jk, L_ij = t_j / d_j, d_i = a_ii - sum_j t_j L_ij.
            let mut di = self.d[i];
            for j in fi..i {
                let fj = self.first[j];
                let k0 = fi.max(fj);
                let rj = self.row_start[j];
                let t_row = &self.scratch[k0..j];
                let l_j = &self.l[rj + (k0 - fj)..rj + (j - fj)];
                let dot: f64 = t_row.iter().zip(l_j).map(|(a, b)| a * b).sum();
                let t = self.l[ri + (j - fi)] - dot;
                self.scratch[j] = t;
                let lij = t / self.d[j];
                self.l[ri + (j - fi)] = lij;
                di -= t * lij;
            }
            if di == 0.0 || !di.is_finite() {
                // The factorisation stops at a zero pivot, as the faer path does.
                return Ok(Inertia {
                    positive: 0,
                    negative: 0,
                    zero: 1,
                });
            }
            self.d[i] = di;
            if di > 0.0 {
                inertia.positive += 1;
            } else {
                inertia.negative += 1;
            }
        }
        self.factored = true;
        Ok(inertia)
    }

    fn solve_in_place(&mut self, rhs: &mut [f64]) -> Result<(), LinsolveError> {
        if !self.factored {
            return Err(LinsolveError::NotFactored);
        }
        if rhs.len() != self.n {
            return Err(LinsolveError::WrongLength {
                expected: self.n,
                got: rhs.len(),
            });
        }
        let y = &mut self.work;
        for (k, &p) in self.perm.iter().enumerate() {
            y[k] = rhs[p];
        }
        for i in 0..self.n {
            let fi = self.first[i];
            let row = &self.l[self.row_start[i]..self.row_start[i + 1]];
            let dot: f64 = row.iter().zip(&y[fi..i]).map(|(a, b)| a * b).sum();
            y[i] -= dot;
        }
        for (v, d) in y.iter_mut().zip(&self.d) {
            *v /= d;
        }
        for i in (0..self.n).rev() {
            let fi = self.first[i];
            let yi = y[i];
            let row = &self.l[self.row_start[i]..self.row_start[i + 1]];
            for (v, l) in y[fi..i].iter_mut().zip(row) {
                *v -= l * yi;
            }
        }
        for (k, &p) in self.perm.iter().enumerate() {
            rhs[p] = y[k];
        }
        Ok(())
    }

    fn factor_nnz(&self) -> usize {
        self.l.len() + self.n
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::faer::FaerLdlt;
    use crate::linalg::testing::{banded_plus_border, dense_inertia, setup};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn band_ordering_is_a_permutation_with_the_border_last() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (dim, e) = banded_plus_border(&mut rng, 300, 3, 2, true, false);
        let (pattern, _) = setup(dim, &e);
        let (perm, border) = band_ordering(&pattern);
        check_permutation(&perm, dim).expect("a permutation");
        assert_eq!(border, 2);
        let mut f = ProfileLdlt::new();
        f.analyze(&pattern, &Ordering::Amd).expect("analysis");
        assert_eq!(f.permutation(), &perm[..]);
        assert_eq!(f.border(), 2);
        // The band is recovered: RCM on a scattered band of half-width 3.
        assert!(f.bandwidth() <= 12, "bandwidth {}", f.bandwidth());
        // The profile is linear in the size, not quadratic.
        assert!(f.factor_nnz() < 30 * dim, "nnz(L) {}", f.factor_nnz());
    }

    #[test]
    fn inertia_and_residual_match_the_dense_oracle_and_faer() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut compared = 0;
        for case in 0..24 {
            let n = rng.random_range(5..80);
            let b = rng.random_range(1..5);
            let border = rng.random_range(0..4);
            let definite = case % 3 == 0;
            let (dim, e) = banded_plus_border(&mut rng, n, b, border, definite, false);
            let (pattern, values) = setup(dim, &e);
            let mut f = ProfileLdlt::new();
            f.analyze(&pattern, &Ordering::Amd).expect("analysis");
            let inertia = f.factor(&values).expect("finite values");
            let mut faer = FaerLdlt::new();
            faer.analyze(&pattern, &Ordering::Amd).expect("analysis");
            let faer_inertia = faer.factor(&values).expect("finite values");
            if inertia.zero > 0 || faer_inertia.zero > 0 {
                continue;
            }
            let (pos, neg) = dense_inertia(dim, &e);
            assert_eq!(
                (inertia.positive, inertia.negative),
                (pos, neg),
                "case {case}"
            );
            assert_eq!(inertia, faer_inertia, "case {case}");
            let x: Vec<f64> = (0..dim).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut rhs = vec![0.0; dim];
            pattern.sym_matvec(&values, &x, &mut rhs);
            let norm_b = rhs.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            f.solve_in_place(&mut rhs).expect("solve");
            let mut r = vec![0.0; dim];
            pattern.sym_matvec(&values, &rhs, &mut r);
            let mut back = vec![0.0; dim];
            pattern.sym_matvec(&values, &x, &mut back);
            let res = r
                .iter()
                .zip(&back)
                .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(
                res <= 1e-9 * norm_b.max(1.0),
                "case {case}: residual {res:e}"
            );
            compared += 1;
        }
        assert!(compared >= 20, "only {compared} cases without a zero pivot");
    }

    #[test]
    fn refactor_on_the_same_pattern_and_reject_bad_input() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (dim, e) = banded_plus_border(&mut rng, 40, 2, 1, true, false);
        let (pattern, mut values) = setup(dim, &e);
        let mut f = ProfileLdlt::new();
        assert_eq!(f.factor(&values), Err(LinsolveError::NotFactored));
        f.analyze(&pattern, &Ordering::Natural).expect("analysis");
        assert_eq!(f.factor(&values).expect("factor").positive, dim);
        for v in values.iter_mut() {
            *v = -*v;
        }
        assert_eq!(f.factor(&values).expect("factor").negative, dim);
        values[0] = f64::NAN;
        assert!(matches!(
            f.factor(&values),
            Err(LinsolveError::NonFinite { index: 0, .. })
        ));
        assert!(f.solve_in_place(&mut vec![0.0; dim]).is_err());
        assert!(
            f.analyze(&pattern, &Ordering::Custom(vec![0; dim]))
                .is_err()
        );
        assert!(f.factor(&values[..3]).is_err());
    }

    #[test]
    fn a_zero_pivot_is_reported() {
        // [[0, 1], [1, 0]] in the natural order has a zero first pivot.
        let e = [(0, 1, 1.0), (0, 0, 0.0), (1, 1, 0.0)];
        let (pattern, values) = setup(2, &e);
        let mut f = ProfileLdlt::new();
        f.analyze(&pattern, &Ordering::Natural).expect("analysis");
        assert_eq!(f.factor(&values).expect("factor").zero, 1);
        assert!(f.solve_in_place(&mut [1.0, 1.0]).is_err());
    }
}
