//! Sparsity patterns of symmetric matrices and the products with them.
//!
//! In: `(row, col)` entries of either triangle, or the upper triangle in compressed sparse
//! columns. Out: a [`SymmetricPattern`] (built once) with the map from each entry to its slot,
//! the symmetric product `A x` and the row-wise residual `b - A x` ([`RowMatvec`]) with the
//! same bits, and the stable counting sort the patterns are built with.

use super::factor::LinsolveError;

/// The upper triangle (`row <= col`) of a symmetric `n x n` matrix in compressed sparse columns,
/// rows sorted within each column, no duplicates.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SymmetricPattern {
    /// Dimension.
    pub n: usize,
    /// Column starts, length `n + 1`.
    pub col_ptr: Vec<usize>,
    /// Row indices, length `col_ptr[n]`.
    pub row_idx: Vec<usize>,
}

impl SymmetricPattern {
    /// Checks the invariants; every method of this module relies on them.
    pub fn validate(&self) -> Result<(), LinsolveError> {
        let bad = |s: String| Err(LinsolveError::InvalidPattern(s));
        if self.n.checked_add(1) != Some(self.col_ptr.len()) || self.col_ptr[0] != 0 {
            return bad(format!(
                "col_ptr must have length n + 1 (n = {}) and start at 0",
                self.n
            ));
        }
        if self.col_ptr[self.n] != self.row_idx.len() {
            return bad("col_ptr[n] must equal the number of row indices".into());
        }
        for j in 0..self.n {
            let (a, b) = (self.col_ptr[j], self.col_ptr[j + 1]);
            if a > b {
                return bad(format!("col_ptr decreases at column {j}"));
            }
            if b > self.row_idx.len() {
                return bad(format!("col_ptr[{}] is past the row indices", j + 1));
            }
            for k in a..b {
                let i = self.row_idx[k];
                if i > j {
                    return bad(format!("entry ({i}, {j}) lies below the diagonal"));
                }
                if k > a && self.row_idx[k - 1] >= i {
                    return bad(format!("rows of column {j} are not strictly increasing"));
                }
            }
        }
        Ok(())
    }

    /// Number of stored entries.
    pub fn nnz(&self) -> usize {
        self.row_idx.len()
    }

    /// `y = A x` for the symmetric matrix whose upper triangle holds `values`.
    pub fn sym_matvec(&self, values: &[f64], x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|v| *v = 0.0);
        for j in 0..self.n {
            let xj = x[j];
            let (above, diag) = self.column_split(j);
            // Column j's contributions to y[j], summed in a register and written once.
            let mut yj = 0.0;
            for (&i, &a) in self.row_idx[above.clone()].iter().zip(&values[above]) {
                y[i] += a * xj;
                yj += a * x[i];
            }
            if let Some(d) = diag {
                yj += values[d] * xj;
            }
            y[j] += yj;
        }
    }

    /// Column `j`'s entries above the diagonal (positions in the values) and the diagonal's
    /// position when it is stored: rows are sorted and at most `j`, so it is the last entry.
    fn column_split(&self, j: usize) -> (std::ops::Range<usize>, Option<usize>) {
        let (start, end) = (self.col_ptr[j], self.col_ptr[j + 1]);
        if end > start && self.row_idx[end - 1] == j {
            (start..end - 1, Some(end - 1))
        } else {
            (start..end, None)
        }
    }
}

/// The error for `values` (in the order of a pattern with column starts `col_ptr`) holding a
/// NaN or an infinity: the first one and its column.
pub(crate) fn non_finite(values: &[f64], col_ptr: &[usize]) -> LinsolveError {
    let index = values.iter().position(|v| !v.is_finite()).unwrap_or(0);
    let col = col_ptr.partition_point(|&p| p <= index).saturating_sub(1);
    LinsolveError::NonFinite { index, col }
}

/// Rows from which [`RowMatvec`] splits its product over threads.
const MATVEC_PARALLEL_ROWS: usize = 20_000;

/// Rows per parallel task of [`RowMatvec::residual`].
const MATVEC_CHUNK: usize = 4096;

/// The residual `b - A x` for a symmetric matrix in a [`SymmetricPattern`], row by row: each
/// row of `A x` is summed in the order [`SymmetricPattern::sym_matvec`] adds into it (its
/// column's entries and diagonal, then the entries to its right in column order), so the bits
/// are the same, and the rows are independent, so long matrices are split over threads (in
/// fixed chunks: the same bits on any number of threads).
#[derive(Debug, Clone)]
pub struct RowMatvec {
    /// Where row `r`'s entries to the right of the diagonal start in `right`.
    row_ptr: Vec<u32>,
    /// Their `(column, position in the pattern's values)`, columns increasing within a row.
    right: Vec<(u32, u32)>,
    /// Rows per task (`usize::MAX`: one task).
    chunk: usize,
}

impl RowMatvec {
    /// The row index of `pattern`; `None` below 20,000 rows, where threads do not pay and
    /// [`SymmetricPattern::sym_matvec`] gives the same bits without an index, or when its
    /// entries do not fit 32-bit positions.
    pub fn new(pattern: &SymmetricPattern) -> Option<Self> {
        if pattern.n < MATVEC_PARALLEL_ROWS {
            return None;
        }
        Self::with_chunk(pattern, MATVEC_CHUNK)
    }

    /// The row index of `pattern` with `chunk` rows per task.
    fn with_chunk(pattern: &SymmetricPattern, chunk: usize) -> Option<Self> {
        let n = pattern.n;
        u32::try_from(pattern.nnz().max(n)).ok()?;
        // Columns in increasing order, so each row's entries come out in column order.
        let above = |g: &mut Grouping<(u32, u32)>| {
            for j in 0..n {
                for pos in pattern.col_ptr[j]..pattern.col_ptr[j + 1] {
                    let i = pattern.row_idx[pos];
                    if i < j {
                        g.push(i, (j as u32, pos as u32));
                    }
                }
            }
        };
        let (row_ptr, right) = group_by_key(n, above)?;
        Some(Self {
            row_ptr,
            right,
            chunk,
        })
    }

    /// Row `r` of `A x` for the values of `pattern` (the one this index was built from).
    fn row(&self, pattern: &SymmetricPattern, values: &[f64], x: &[f64], r: usize) -> f64 {
        let (above, diag) = pattern.column_split(r);
        let mut col = 0.0;
        for (&i, &a) in pattern.row_idx[above.clone()].iter().zip(&values[above]) {
            col += a * x[i];
        }
        if let Some(d) = diag {
            col += values[d] * x[r];
        }
        // From zero, as the column-wise product's `y[r]` (a `-0.0` sum becomes `0.0`).
        let mut v = 0.0;
        v += col;
        let (a, b) = (self.row_ptr[r] as usize, self.row_ptr[r + 1] as usize);
        for &(j, pos) in &self.right[a..b] {
            v += values[pos as usize] * x[j as usize];
        }
        v
    }

    /// The residual `r = b - A x` for the values of `pattern` (the one this index was built
    /// from), and `(max |r|, max |x|)` as [`max_abs`](super::vector::max_abs) gives them, in one pass over the rows.
    pub fn residual(
        &self,
        pattern: &SymmetricPattern,
        values: &[f64],
        x: &[f64],
        b: &[f64],
        r: &mut [f64],
    ) -> (f64, f64) {
        let rows = |first: usize, out: &mut [f64]| {
            let (mut norm_r, mut norm_x) = (0.0_f64, 0.0_f64);
            for (t, v) in out.iter_mut().enumerate() {
                let i = first + t;
                *v = b[i] - self.row(pattern, values, x, i);
                norm_r = norm_r.max(v.abs());
                norm_x = norm_x.max(x[i].abs());
            }
            (norm_r, norm_x)
        };
        if self.chunk >= r.len() {
            rows(0, r)
        } else {
            use rayon::prelude::*;
            r.par_chunks_mut(self.chunk)
                .enumerate()
                .map(|(c, out)| rows(c * self.chunk, out))
                .reduce(|| (0.0, 0.0), |a, b| (a.0.max(b.0), a.1.max(b.1)))
        }
    }
}

/// A stable counting sort: the `(key, item)` pairs that `walk` gives to
/// [`Grouping::push`], grouped by key, every key below `keys`. `walk` runs twice (to count,
/// then to place) and must give the same pairs both times. Returns `start` and the items:
/// those of key `k` are at `start[k]..start[k + 1]`, in the order `walk` gave them. `None`
/// when there are more than `u32::MAX` items.
pub(crate) fn group_by_key<T: Copy + Default>(
    keys: usize,
    walk: impl Fn(&mut Grouping<T>),
) -> Option<(Vec<u32>, Vec<T>)> {
    let mut g = Grouping {
        next: vec![0u32; keys + 1],
        total: 0,
        grouped: Vec::new(),
        placing: false,
    };
    walk(&mut g);
    // No count wrapped when the total fits.
    let total = u32::try_from(g.total).ok()?;
    for k in 0..keys {
        g.next[k + 1] += g.next[k];
    }
    let start = g.next.clone();
    g.grouped = vec![T::default(); total as usize];
    g.placing = true;
    walk(&mut g);
    Some((start, g.grouped))
}

/// The pairs of a [`group_by_key`]: counted per key, then placed.
pub(crate) struct Grouping<T> {
    /// While counting, the count of key `k` at `k + 1`; while placing, the next free place
    /// of key `k`.
    next: Vec<u32>,
    /// Pairs counted.
    total: usize,
    grouped: Vec<T>,
    placing: bool,
}

impl<T: Copy> Grouping<T> {
    /// Adds `item` under `key`.
    #[inline(always)]
    pub(crate) fn push(&mut self, key: usize, item: T) {
        if self.placing {
            self.grouped[self.next[key] as usize] = item;
            self.next[key] += 1;
        } else {
            self.next[key + 1] = self.next[key + 1].wrapping_add(1);
            self.total += 1;
        }
    }
}

/// Builds a [`SymmetricPattern`] from `(row, col)` entries of either triangle, and the map from
/// each entry to its slot in the values array (duplicates share a slot and are summed).
pub fn pattern_from_entries(
    n: usize,
    entries: &[(usize, usize)],
) -> Result<(SymmetricPattern, Vec<usize>), LinsolveError> {
    for (k, &(r, c)) in entries.iter().enumerate() {
        if r >= n || c >= n {
            return Err(LinsolveError::InvalidPattern(format!(
                "entry {k} = ({r}, {c}) out of range for dimension {n}"
            )));
        }
    }
    pattern_from_fn(n, entries.len(), |k| entries[k])
}

/// [`pattern_from_entries`] for the `len` entries `entry(k)`, without a list of them. The
/// caller has checked that every entry is below `n` (the KKT system checks its blocks with
/// their own names).
pub(crate) fn pattern_from_fn(
    n: usize,
    len: usize,
    entry: impl Fn(usize) -> (usize, usize),
) -> Result<(SymmetricPattern, Vec<usize>), LinsolveError> {
    let too_many = || {
        LinsolveError::InvalidPattern(format!(
            "{len} entries of dimension {n} exceed 32-bit indices"
        ))
    };
    u32::try_from(len.max(n)).map_err(|_| too_many())?;
    // Each column's (row, entry) pairs, then sorted by row.
    let by_column = |g: &mut Grouping<(u32, u32)>| {
        for k in 0..len {
            let (r, c) = entry(k);
            g.push(r.max(c), (r.min(c) as u32, k as u32));
        }
    };
    let (start, mut bucket) = group_by_key(n, by_column).ok_or_else(too_many)?;
    let mut col_ptr = Vec::with_capacity(n + 1);
    let mut row_idx = Vec::with_capacity(len);
    let mut slot = vec![0; len];
    col_ptr.push(0);
    for j in 0..n {
        let col = &mut bucket[start[j] as usize..start[j + 1] as usize];
        col.sort_unstable();
        let mut last = u32::MAX;
        for &(i, k) in col.iter() {
            if i != last {
                row_idx.push(i as usize);
                last = i;
            }
            slot[k as usize] = row_idx.len() - 1;
        }
        col_ptr.push(row_idx.len());
    }
    Ok((
        SymmetricPattern {
            n,
            col_ptr,
            row_idx,
        },
        slot,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// The counting sort groups by key and keeps each key's items in their order: the result
    /// of a stable sort by key, with `start` bounding each key's run (empty keys included).
    #[test]
    fn group_by_key_is_a_stable_sort_by_key() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for keys in [1usize, 2, 7, 100] {
            let pairs: Vec<(usize, u32)> =
                (0..500).map(|i| (rng.random_range(0..keys), i)).collect();
            let (start, grouped) = group_by_key(keys, |g: &mut Grouping<u32>| {
                for &(key, item) in &pairs {
                    g.push(key, item);
                }
            })
            .unwrap();
            let mut sorted = pairs.clone();
            sorted.sort_by_key(|&(key, _)| key);
            let items: Vec<u32> = sorted.iter().map(|&(_, item)| item).collect();
            assert_eq!(grouped, items);
            assert_eq!(start.len(), keys + 1);
            for key in 0..keys {
                let run = &sorted[start[key] as usize..start[key + 1] as usize];
                assert!(run.iter().all(|&(k, _)| k == key));
                assert_eq!(run.len(), pairs.iter().filter(|&&(k, _)| k == key).count());
            }
        }
        let (start, grouped) = group_by_key(3, |_: &mut Grouping<u32>| {}).unwrap();
        assert_eq!((start, grouped), (vec![0; 4], Vec::new()));
    }

    /// The row-wise residual gives the bits of `b - sym_matvec` and the maxima of a serial
    /// fold, serial and in parallel chunks, on random patterns with and without diagonal
    /// entries and with empty columns.
    #[test]
    fn row_residual_gives_the_bits_of_sym_matvec() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for case in 0..30 {
            let n = rng.random_range(1..300);
            let density = rng.random_range(0.0..0.2);
            let mut entries = Vec::new();
            for j in 0..n {
                if rng.random_bool(0.7) {
                    entries.push((j, j));
                }
                for i in 0..j {
                    if rng.random_bool(density) {
                        entries.push((i, j));
                    }
                }
            }
            let (pattern, _) = pattern_from_entries(n, &entries).unwrap();
            let values: Vec<f64> = (0..pattern.nnz())
                .map(|_| rng.random_range(-1.0..1.0) * 10f64.powi(rng.random_range(-8..8)))
                .collect();
            let x: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let b: Vec<f64> = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut expected = vec![0.0; n];
            pattern.sym_matvec(&values, &x, &mut expected);
            for (e, bi) in expected.iter_mut().zip(&b) {
                *e = bi - *e;
            }
            let fold = |v: &[f64]| v.iter().fold(0.0_f64, |a, x| a.max(x.abs()));
            for chunk in [usize::MAX, 1, 7, 64] {
                let mv = RowMatvec::with_chunk(&pattern, chunk).unwrap();
                let mut r = vec![f64::NAN; n];
                let norms = mv.residual(&pattern, &values, &x, &b, &mut r);
                let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&r), bits(&expected), "case {case}, chunk {chunk}");
                assert_eq!(
                    norms,
                    (fold(&expected), fold(&x)),
                    "case {case}, chunk {chunk}"
                );
            }
        }
    }
}
