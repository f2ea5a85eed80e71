//! A blocked band `L D L^T` with a dense border: the KKT factorisation that keeps the stage
//! structure of a trajectory problem and eliminates the shared gain `W` last.
//!
//! In: a [`SymmetricPattern`] and an [`Ordering`], then values in the pattern's order.
//! Out: the inertia from the signs of `D` (no pivoting, like
//! [`FaerLdlt`](crate::linsolve::FaerLdlt), so the solver's inertia correction is unchanged) and
//! solves with the factor, behind [`SymmetricFactorization`].
//!
//! The analysis orders the matrix with [`band_ordering`] (reverse Cuthill-McKee, the rows of
//! high degree last; [`Ordering::Natural`] and [`Ordering::Custom`] are taken as given, with no
//! border). The first `nb` rows then form a band whose column `k` reaches down to row
//! `last[k]`, with `last` made non-decreasing so that every fill entry falls inside it. The
//! factor is stored as three dense pieces, all allocated at analysis:
//!
//! * the band, column by column (`1 + last[k] - k` values each, the pivot first);
//! * the border, `nbord` values per band column (the coupling of the dense rows to column `k`);
//! * the border's own block, `nbord x nbord`, which receives the Schur complement of the band and
//!   is factored last as a small dense matrix.
//!
//! The numeric factorisation is right-looking: each pivot updates the few columns of the band
//! below it, the border values of those columns, and the border block, all with contiguous
//! slices and no index look-ups. An analysis whose band would be too wide for this to pay
//! (see [`BandLdlt::analyze`]) is refused with [`LinsolveError::NoBandStructure`], so the caller
//! can fall back to the general sparse path.

use crate::banded::{band_ordering, check_permutation};
use crate::linsolve::{Inertia, LinsolveError, Ordering, SymmetricFactorization, SymmetricPattern};

/// More border rows than this and the dense border block costs more than it saves.
const MAX_BORDER: usize = 256;

/// The factor may hold at most this many times the entries of the matrix (plus its dimension);
/// beyond that the band is not a band and the general sparse path is the better choice.
const MAX_FILL: usize = 12;

/// Band `L D L^T` with a dense border, without pivoting.
#[derive(Debug, Clone, Default)]
pub struct BandLdlt {
    n: usize,
    /// Rows in the band (the border is `n - nb` rows, eliminated last).
    nb: usize,
    /// Rows in the border.
    nbord: usize,
    /// `perm[k]`: the original index eliminated `k`-th.
    perm: Vec<usize>,
    /// The pattern's column starts (to name the column of a bad value).
    col_ptr: Vec<usize>,
    /// Start of band column `k` in `band` (its pivot), length `nb + 1`.
    start: Vec<usize>,
    /// For each slot of the pattern, its index in the concatenation `band | border | dense`.
    place: Vec<usize>,
    /// The factor, in three consecutive pieces (one array, so the values scatter without
    /// branches): the band columns (pivot `d_k`, then `L_{k+i,k}` for `i = 1..=last[k] - k`),
    /// the border (`L_{nb+r,k}` at `band_len + k * nbord + r`) and the border block (row-major
    /// lower triangle in full storage, pivots on the diagonal).
    store: Vec<f64>,
    /// Entries of the band piece.
    band_len: usize,
    /// Entries of the border piece.
    border_len: usize,
    /// The right-hand side in elimination order.
    work: Vec<f64>,
    factored: bool,
}

impl BandLdlt {
    /// An empty factorisation; call [`SymmetricFactorization::analyze`] first.
    pub fn new() -> Self {
        Self::default()
    }

    /// The elimination order of the last analysis: `perm[k]` is eliminated `k`-th.
    pub fn permutation(&self) -> &[usize] {
        &self.perm
    }

    /// Number of dense rows eliminated last.
    pub fn border(&self) -> usize {
        self.nbord
    }

    /// The largest number of subdiagonal entries of a band column.
    pub fn bandwidth(&self) -> usize {
        self.start
            .windows(2)
            .map(|w| w[1] - w[0] - 1)
            .max()
            .unwrap_or(0)
    }
}

/// Factors the border block `s` (`nd x nd`, the Schur complement left by the band) in place;
/// false at a zero pivot.
fn factor_dense(s: &mut [f64], nd: usize, inertia: &mut Inertia) -> bool {
    for j in 0..nd {
        let d = s[j * nd + j];
        if d == 0.0 || !d.is_finite() {
            return false;
        }
        count(inertia, d);
        let inv = 1.0 / d;
        for i in j + 1..nd {
            let lij = s[i * nd + j] * inv;
            for q in j + 1..=i {
                s[i * nd + q] -= lij * s[q * nd + j];
            }
        }
        for i in j + 1..nd {
            s[i * nd + j] *= inv;
        }
    }
    true
}

/// `y -= a x` over the common length (index loops: no iterator adaptors left to inline).
#[inline(always)]
fn sub_scaled(y: &mut [f64], a: f64, x: &[f64]) {
    let n = y.len().min(x.len());
    let (y, x) = (&mut y[..n], &x[..n]);
    for i in 0..n {
        y[i] -= a * x[i];
    }
}

/// `x *= a`.
#[inline(always)]
fn scale(x: &mut [f64], a: f64) {
    for v in x.iter_mut() {
        *v *= a;
    }
}

/// `x . y` over the common length.
#[inline(always)]
fn dot(x: &[f64], y: &[f64]) -> f64 {
    let n = x.len().min(y.len());
    let (x, y) = (&x[..n], &y[..n]);
    let mut s = 0.0;
    for i in 0..n {
        s += x[i] * y[i];
    }
    s
}

fn count(inertia: &mut Inertia, d: f64) {
    if d > 0.0 {
        inertia.positive += 1;
    } else {
        inertia.negative += 1;
    }
}

/// The inertia reported for a factorisation that stopped at a zero pivot.
const ZERO_PIVOT: Inertia = Inertia {
    positive: 0,
    negative: 0,
    zero: 1,
};

impl SymmetricFactorization for BandLdlt {
    /// Orders the matrix, sizes the band and the border and allocates the factor.
    ///
    /// Fails with [`LinsolveError::NoBandStructure`] when the border has more than 256 rows or
    /// the factor would hold more than 12 times the entries of the matrix.
    fn analyze(
        &mut self,
        pattern: &SymmetricPattern,
        ordering: &Ordering,
    ) -> Result<(), LinsolveError> {
        pattern.validate()?;
        self.factored = false;
        let n = pattern.n;
        let (perm, nbord) = match ordering {
            Ordering::Amd => band_ordering(pattern),
            Ordering::Natural => ((0..n).collect(), 0),
            Ordering::Custom(p) => {
                check_permutation(p, n)?;
                (p.clone(), 0)
            }
        };
        if nbord > MAX_BORDER {
            return Err(LinsolveError::NoBandStructure(format!(
                "{nbord} dense rows (at most {MAX_BORDER})"
            )));
        }
        let nb = n - nbord;
        let mut inverse = vec![0usize; n];
        for (k, &p) in perm.iter().enumerate() {
            inverse[p] = k;
        }
        // The lowest row of each band column, then made non-decreasing: the envelope of the fill.
        let mut last: Vec<usize> = (0..nb).collect();
        for j in 0..n {
            for &i in &pattern.row_idx[pattern.col_ptr[j]..pattern.col_ptr[j + 1]] {
                let (a, b) = (inverse[i], inverse[j]);
                let (row, col) = (a.max(b), a.min(b));
                if row < nb {
                    last[col] = last[col].max(row);
                }
            }
        }
        for k in 1..nb {
            last[k] = last[k].max(last[k - 1]);
        }
        let mut start = Vec::with_capacity(nb + 1);
        start.push(0usize);
        for (k, &l) in last.iter().enumerate() {
            start.push(start[k] + 1 + (l - k));
        }
        let band_len = start[nb];
        let border_len = nb * nbord;
        let total = band_len + border_len + nbord * nbord;
        let limit = MAX_FILL.saturating_mul(pattern.nnz() + n);
        if total > limit {
            return Err(LinsolveError::NoBandStructure(format!(
                "the band factor would hold {total} entries, more than {MAX_FILL} x (nnz + n) = {limit} \
                 (bandwidth {}, border {nbord})",
                last.iter()
                    .enumerate()
                    .map(|(k, &l)| l - k)
                    .max()
                    .unwrap_or(0)
            )));
        }
        let mut place = Vec::with_capacity(pattern.nnz());
        for j in 0..n {
            for &i in &pattern.row_idx[pattern.col_ptr[j]..pattern.col_ptr[j + 1]] {
                let (a, b) = (inverse[i], inverse[j]);
                let (row, col) = (a.max(b), a.min(b));
                place.push(if row < nb {
                    start[col] + (row - col)
                } else if col < nb {
                    band_len + col * nbord + (row - nb)
                } else {
                    band_len + border_len + (row - nb) * nbord + (col - nb)
                });
            }
        }
        self.n = n;
        self.nb = nb;
        self.nbord = nbord;
        self.perm = perm;
        self.col_ptr = pattern.col_ptr.clone();
        self.start = start;
        self.place = place;
        self.store = vec![0.0; total];
        self.band_len = band_len;
        self.border_len = border_len;
        self.work = vec![0.0; n];
        Ok(())
    }

    fn factor(&mut self, values: &[f64]) -> Result<Inertia, LinsolveError> {
        self.factored = false;
        if self.start.len() != self.nb + 1 || self.perm.len() != self.n {
            return Err(LinsolveError::NotFactored);
        }
        if values.len() != self.place.len() {
            return Err(LinsolveError::WrongLength {
                expected: self.place.len(),
                got: values.len(),
            });
        }
        if let Some(index) = values.iter().position(|v| !v.is_finite()) {
            let col = self
                .col_ptr
                .partition_point(|&p| p <= index)
                .saturating_sub(1);
            return Err(LinsolveError::NonFinite { index, col });
        }
        self.store.fill(0.0);
        for (&p, &v) in self.place.iter().zip(values) {
            self.store[p] = v;
        }
        let (band, tail) = self.store.split_at_mut(self.band_len);
        let (border, dense) = tail.split_at_mut(self.border_len);
        let nd = self.nbord;
        let mut inertia = Inertia::default();
        for k in 0..self.nb {
            let s = self.start[k];
            let e = self.start[k + 1];
            let w = e - s - 1;
            // Column k and everything after it, so the updates borrow both at once.
            let (head, rest) = band.split_at_mut(e);
            let col = &mut head[s..];
            let d = col[0];
            if d == 0.0 || !d.is_finite() {
                // The factorisation stops at a zero pivot, as the faer path does.
                return Ok(ZERO_PIVOT);
            }
            count(&mut inertia, d);
            let inv = 1.0 / d;
            let (bhead, brest) = border.split_at_mut((k + 1) * nd);
            let bk = &mut bhead[k * nd..];
            for j in 1..=w {
                let cj = col[j];
                // Structural zeros inside the envelope are common in a KKT band.
                if cj == 0.0 {
                    continue;
                }
                let lj = cj * inv;
                // Rows k+j..=k+w of column k+j: the first w-j+1 entries of that column.
                let t = self.start[k + j] - e;
                sub_scaled(&mut rest[t..t + (w - j + 1)], lj, &col[j..]);
                sub_scaled(&mut brest[(j - 1) * nd..j * nd], lj, bk);
            }
            for r in 0..nd {
                let lr = bk[r] * inv;
                sub_scaled(&mut dense[r * nd..r * nd + r + 1], lr, bk);
            }
            scale(&mut col[1..], inv);
            scale(bk, inv);
        }
        if !factor_dense(dense, nd, &mut inertia) {
            return Ok(ZERO_PIVOT);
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
        let (nb, nd) = (self.nb, self.nbord);
        let (band_len, border_len) = (self.band_len, self.border_len);
        let (band, tail) = self.store.split_at(band_len);
        let (border, dense) = tail.split_at(border_len);
        let start = &self.start;
        let y = &mut self.work;
        for (k, &p) in self.perm.iter().enumerate() {
            y[k] = rhs[p];
        }
        let (yb, yd) = y.split_at_mut(nb);
        // Forward: L z = P b.
        for k in 0..nb {
            let (s, e) = (start[k], start[k + 1]);
            let yk = yb[k];
            if yk == 0.0 {
                continue;
            }
            sub_scaled(&mut yb[k + 1..k + (e - s)], yk, &band[s + 1..e]);
            sub_scaled(yd, yk, &border[k * nd..(k + 1) * nd]);
        }
        for j in 0..nd {
            let yj = yd[j];
            for i in j + 1..nd {
                yd[i] -= dense[i * nd + j] * yj;
            }
        }
        // D.
        for (k, v) in yb.iter_mut().enumerate() {
            *v /= band[start[k]];
        }
        for (j, v) in yd.iter_mut().enumerate() {
            *v /= dense[j * nd + j];
        }
        // Backward: L^T x = z.
        for j in (0..nd).rev() {
            let mut v = yd[j];
            for i in j + 1..nd {
                v -= dense[i * nd + j] * yd[i];
            }
            yd[j] = v;
        }
        for k in (0..nb).rev() {
            let (s, e) = (start[k], start[k + 1]);
            let below = dot(&yb[k + 1..k + (e - s)], &band[s + 1..e]);
            let border = dot(yd, &border[k * nd..(k + 1) * nd]);
            yb[k] -= below + border;
        }
        for (k, &p) in self.perm.iter().enumerate() {
            rhs[p] = y[k];
        }
        Ok(())
    }

    fn factor_nnz(&self) -> usize {
        self.band_len + self.border_len + self.nbord * (self.nbord + 1) / 2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linsolve::{FaerLdlt, pattern_from_entries};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random symmetric band (half-bandwidth `b`) with `border` dense rows, scattered over
    /// random indices, as (row, col, value) of either triangle, and its dimension.
    fn banded_plus_border(
        rng: &mut ChaCha8Rng,
        n: usize,
        b: usize,
        border: usize,
        definite: bool,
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
            for q in 0..r {
                e.push((row, at[n + q], rng.random_range(-0.5..0.5)));
            }
            for j in 0..n {
                if rng.random_bool(0.8) {
                    e.push((row, at[j], rng.random_range(-0.5..0.5)));
                }
            }
        }
        (dim, e)
    }

    fn setup(dim: usize, e: &[(usize, usize, f64)]) -> (SymmetricPattern, Vec<f64>) {
        let pairs: Vec<(usize, usize)> = e.iter().map(|&(i, j, _)| (i, j)).collect();
        let (pattern, slot) = pattern_from_entries(dim, &pairs).expect("valid entries");
        let mut values = vec![0.0; pattern.nnz()];
        for (&s, &(_, _, v)) in slot.iter().zip(e) {
            values[s] += v;
        }
        (pattern, values)
    }

    fn dense_inertia(pattern: &SymmetricPattern, values: &[f64]) -> (usize, usize) {
        let n = pattern.n;
        let mut m = nalgebra::DMatrix::<f64>::zeros(n, n);
        for j in 0..n {
            for k in pattern.col_ptr[j]..pattern.col_ptr[j + 1] {
                let i = pattern.row_idx[k];
                m[(i, j)] = values[k];
                m[(j, i)] = values[k];
            }
        }
        let eig = m.symmetric_eigen();
        let pos = eig.eigenvalues.iter().filter(|&&v| v > 0.0).count();
        (pos, n - pos)
    }

    /// `max |A x - b| / max(1, |b|)` after solving `A x = b` for a known `x`.
    fn residual(f: &mut BandLdlt, pattern: &SymmetricPattern, values: &[f64], seed: u64) -> f64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let n = pattern.n;
        let x: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut b = vec![0.0; n];
        pattern.sym_matvec(values, &x, &mut b);
        let mut sol = b.clone();
        f.solve_in_place(&mut sol).expect("factored");
        let mut r = vec![0.0; n];
        pattern.sym_matvec(values, &sol, &mut r);
        let norm_b = b.iter().fold(1.0f64, |m, v| m.max(v.abs()));
        r.iter()
            .zip(&b)
            .fold(0.0f64, |m, (a, b)| m.max((a - b).abs()))
            / norm_b
    }

    #[test]
    fn inertia_and_residual_match_the_dense_oracle_and_faer() {
        let mut rng = ChaCha8Rng::seed_from_u64(17);
        let mut compared = 0;
        for case in 0..40 {
            let n = rng.random_range(5..120);
            let b = rng.random_range(1..6);
            let border = rng.random_range(0..5);
            let definite = case % 3 == 0;
            let (dim, e) = banded_plus_border(&mut rng, n, b, border, definite);
            let (pattern, values) = setup(dim, &e);
            let mut f = BandLdlt::new();
            f.analyze(&pattern, &Ordering::Amd).expect("analysis");
            let inertia = f.factor(&values).expect("finite values");
            let mut faer = FaerLdlt::new();
            faer.analyze(&pattern, &Ordering::Amd).expect("analysis");
            let faer_inertia = faer.factor(&values).expect("finite values");
            if inertia.zero > 0 || faer_inertia.zero > 0 {
                continue;
            }
            let (pos, neg) = dense_inertia(&pattern, &values);
            assert_eq!(
                (inertia.positive, inertia.negative),
                (pos, neg),
                "case {case}"
            );
            assert_eq!(inertia, faer_inertia, "case {case}");
            let res = residual(&mut f, &pattern, &values, case);
            assert!(res <= 1e-10, "case {case}: residual {res:e}");
            compared += 1;
        }
        assert!(compared >= 30, "only {compared} cases without a zero pivot");
    }

    #[test]
    fn the_border_goes_last_and_the_band_stays_narrow() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (dim, e) = banded_plus_border(&mut rng, 2000, 3, 3, true);
        let (pattern, values) = setup(dim, &e);
        let mut f = BandLdlt::new();
        f.analyze(&pattern, &Ordering::Amd).expect("analysis");
        assert_eq!(f.border(), 3);
        assert!(f.bandwidth() <= 12, "bandwidth {}", f.bandwidth());
        assert!(f.factor_nnz() < 20 * dim, "nnz(L) {}", f.factor_nnz());
        // The border rows are the last three eliminated.
        let degree = |v: usize| {
            e.iter()
                .filter(|&&(i, j, _)| i != j && (i == v || j == v))
                .count()
        };
        assert!(f.permutation()[dim - 3..].iter().all(|&v| degree(v) > 1000));
        assert_eq!(f.factor(&values).expect("factor").positive, dim);
        assert!(residual(&mut f, &pattern, &values, 1) <= 1e-12);
    }

    #[test]
    fn natural_and_custom_orderings_are_honoured() {
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let (dim, e) = banded_plus_border(&mut rng, 30, 2, 1, true);
        let (pattern, values) = setup(dim, &e);
        let reversed: Vec<usize> = (0..dim).rev().collect();
        for ordering in [Ordering::Natural, Ordering::Custom(reversed.clone())] {
            let mut f = BandLdlt::new();
            f.analyze(&pattern, &ordering).expect("analysis");
            assert_eq!(f.border(), 0);
            assert_eq!(f.factor(&values).expect("factor").positive, dim);
            assert!(residual(&mut f, &pattern, &values, 2) <= 1e-12);
        }
        let mut f = BandLdlt::new();
        f.analyze(&pattern, &Ordering::Custom(reversed))
            .expect("analysis");
        assert_eq!(f.permutation()[0], dim - 1);
    }

    #[test]
    fn a_pattern_without_a_band_is_refused() {
        // A dense 40 x 40 block of ordinary-degree rows (no border) in a long diagonal: the
        // envelope from the block would cover most of the matrix.
        let mut e = Vec::new();
        let dim = 400;
        for i in 0..dim {
            e.push((i, i, 1.0));
        }
        for i in 0..40 {
            for j in 0..i {
                e.push((i * 10, j * 10, 0.01));
            }
        }
        let (pattern, _) = setup(dim, &e);
        let mut f = BandLdlt::new();
        let err = f.analyze(&pattern, &Ordering::Natural).unwrap_err();
        assert!(matches!(err, LinsolveError::NoBandStructure(_)), "{err}");
    }

    #[test]
    fn refactor_zero_pivot_and_bad_input() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (dim, e) = banded_plus_border(&mut rng, 50, 2, 2, true);
        let (pattern, mut values) = setup(dim, &e);
        let mut f = BandLdlt::new();
        assert_eq!(f.factor(&values), Err(LinsolveError::NotFactored));
        f.analyze(&pattern, &Ordering::Amd).expect("analysis");
        assert_eq!(f.factor(&values).expect("factor").positive, dim);
        values.iter_mut().for_each(|v| *v = -*v);
        assert_eq!(f.factor(&values).expect("factor").negative, dim);
        assert!(residual(&mut f, &pattern, &values, 4) <= 1e-12);
        values[0] = f64::NAN;
        assert!(matches!(
            f.factor(&values),
            Err(LinsolveError::NonFinite { index: 0, .. })
        ));
        assert!(f.solve_in_place(&mut vec![0.0; dim]).is_err());
        assert!(f.factor(&values[..3]).is_err());
        assert!(
            f.analyze(&pattern, &Ordering::Custom(vec![0; dim]))
                .is_err()
        );
        // [[0, 1], [1, 0]] in the natural order has a zero first pivot.
        let (pattern, values) = setup(2, &[(0, 1, 1.0), (0, 0, 0.0), (1, 1, 0.0)]);
        f.analyze(&pattern, &Ordering::Natural).expect("analysis");
        assert_eq!(f.factor(&values).expect("factor").zero, 1);
        assert!(f.solve_in_place(&mut [1.0, 1.0]).is_err());
        // A zero pivot in the border block.
        let (pattern, values) = setup(1, &[(0, 0, 0.0)]);
        f.analyze(&pattern, &Ordering::Natural).expect("analysis");
        assert_eq!(f.factor(&values).expect("factor").zero, 1);
    }
}
