//! Sparse symmetric indefinite factorisation with inertia, behind a small trait.
//!
//! In: a symmetric matrix as the upper triangle of a CSC pattern ([`SymmetricPattern`], built
//! once) and its values (written in place each iteration). Out: the factorisation's
//! [`Inertia`] (positive, negative and zero pivots of `D` in `P A P^T = L D L^T`) and solutions
//! of `A x = b`. The ordering is a visible, swappable choice ([`Ordering`]); the factorisation is
//! behind [`SymmetricFactorization`]. The backend, [`FaerLdlt`], is faer's simplicial or
//! supernodal `L D L^T` without pivoting: by Sylvester's law its `D` has the inertia of `A`,
//! and the interior-point method's `delta_w` / `delta_c` regularisation keeps the pivots away
//! from zero.

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::ldlt::factor::LdltRegularization;
use faer::perm::PermRef;
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LdltRef, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
    factorize_symbolic_cholesky, supernodal::SupernodalLdltRef,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use crate::linalg::vector::{all_finite, max_abs};

/// Fill-reducing ordering of a symmetric matrix, computed once per pattern.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Ordering {
    /// Approximate minimum degree (faer's AMD).
    #[default]
    Amd,
    /// The matrix's own order.
    Natural,
    /// A given permutation: `perm[k]` is the original index eliminated `k`-th.
    Custom(Vec<usize>),
}

/// Errors of the linear solver.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum LinsolveError {
    /// The pattern is not a valid upper-triangular CSC structure.
    #[error("invalid pattern: {0}")]
    InvalidPattern(String),
    /// A custom ordering is not a permutation of `0..n`.
    #[error("invalid ordering: {0}")]
    InvalidOrdering(String),
    /// A matrix entry is NaN or infinite.
    #[error("matrix entry {index} (column {col}) is not finite")]
    NonFinite {
        /// Position in the values array.
        index: usize,
        /// Column of the entry.
        col: usize,
    },
    /// `values` or a right-hand side has the wrong length.
    #[error("length {got} does not match the expected {expected}")]
    WrongLength {
        /// Expected length.
        expected: usize,
        /// Given length.
        got: usize,
    },
    /// `factor` or `solve` was called before `analyze`, or `solve` after a failed `factor`.
    #[error("no valid factorisation available")]
    NotFactored,
    /// The backend could not allocate or analyse.
    #[error("factorisation backend failed: {0}")]
    Backend(String),
    /// The band factorisation refuses a pattern without a usable band structure.
    #[error("no usable band structure: {0}")]
    NoBandStructure(String),
}

/// KKT matrices from this dimension on go to the band factorisation under
/// [`LinearSolver::Auto`]. Below it a band saves little, and on small dense problems the
/// elimination order decides more than the band (docs/decisions/linear-solver.md): a
/// trajectory of 400 pendulum stages is about this size.
pub const AUTO_BAND_MIN_DIM: usize = 2000;

/// Which factorisation the KKT system uses (IPOPT's `linear_solver`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinearSolver {
    /// The band factorisation for long banded matrices (dimension at least
    /// [`AUTO_BAND_MIN_DIM`] and a pattern the band analysis accepts), faer's otherwise.
    #[default]
    Auto,
    /// faer's general sparse `L D L^T` ([`FaerLdlt`]) with the chosen ordering.
    Faer,
    /// The band `L D L^T` with a dense border
    /// ([`BandLdlt`](crate::band_ldlt::BandLdlt)); falls back to faer when the pattern has no
    /// usable band.
    Banded,
}

/// Signs of the pivots of `D`: equal to the inertia of the matrix when the factorisation exists.
///
/// A factorisation that stops early reports the pivots it took, fewer than the dimension, and
/// cannot be used to solve: at a zero pivot (`zero` is 1), or, for a KKT system on the band
/// path, as soon as its pivots show more negative eigenvalues than constraint rows
/// ([`BandLdlt::watch_negative_rows`](crate::band_ldlt::BandLdlt::watch_negative_rows)).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Inertia {
    /// Positive pivots.
    pub positive: usize,
    /// Negative pivots.
    pub negative: usize,
    /// Zero pivots; when nonzero the factorisation stopped there and cannot be used to solve.
    pub zero: usize,
}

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
    /// from), and `(max |r|, max |x|)` as [`max_abs`] gives them, in one pass over the rows.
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

/// A symmetric factorisation: symbolic analysis once per pattern, numeric factorisation per
/// set of values, then any number of solves.
pub trait SymmetricFactorization {
    /// Orders the matrix and computes the symbolic factor.
    fn analyze(
        &mut self,
        pattern: &SymmetricPattern,
        ordering: &Ordering,
    ) -> Result<(), LinsolveError>;
    /// Factors the matrix with these values (in the pattern's order) and returns the inertia.
    /// A zero pivot is not an error: it shows in [`Inertia::zero`]; an early stop shows as
    /// fewer pivots than rows (see [`Inertia`]).
    fn factor(&mut self, values: &[f64]) -> Result<Inertia, LinsolveError>;
    /// Overwrites `rhs` with `A^-1 rhs`, using the last successful factorisation.
    fn solve_in_place(&mut self, rhs: &mut [f64]) -> Result<(), LinsolveError>;
    /// Entries of the factor `L` (with its diagonal), a measure of fill.
    fn factor_nnz(&self) -> usize;
}

/// Which of faer's two `L D L^T` variants to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// faer decides from the estimated flop count.
    #[default]
    Auto,
    /// Column by column (best for very sparse factors).
    Simplicial,
    /// Dense blocks of columns with the same pattern.
    Supernodal,
}

/// faer's sparse `L D L^T` (simplicial or supernodal) with a fill-reducing ordering.
#[derive(Default)]
pub struct FaerLdlt {
    variant: Variant,
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    symbolic: Option<SymbolicCholesky<usize>>,
    l_values: Vec<f64>,
    factor_mem: Option<MemBuffer>,
    solve_mem: Option<MemBuffer>,
    factored: bool,
}

impl std::fmt::Debug for FaerLdlt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FaerLdlt")
            .field("n", &self.n)
            .field("nnz", &self.row_idx.len())
            .field("factor_nnz", &self.l_values.len())
            .field("factored", &self.factored)
            .finish()
    }
}

impl FaerLdlt {
    /// An empty solver; call [`SymmetricFactorization::analyze`] first.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty solver using the given variant.
    pub fn with_variant(variant: Variant) -> Self {
        FaerLdlt {
            variant,
            ..Self::default()
        }
    }

    /// Whether faer chose the supernodal variant for this pattern.
    pub fn is_supernodal(&self) -> bool {
        matches!(
            self.symbolic.as_ref().map(|s| s.raw()),
            Some(SymbolicCholeskyRaw::Supernodal(_))
        )
    }

    /// Positive and negative pivots of `D`, counted in place (no allocation per factorisation).
    fn pivot_signs(&self, symbolic: &SymbolicCholesky<usize>) -> (usize, usize) {
        let (mut positive, mut negative) = (0, 0);
        let mut tally = |d: f64| {
            if d > 0.0 {
                positive += 1;
            } else if d < 0.0 {
                negative += 1;
            }
        };
        match symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(s) => {
                // The first entry of each column of L holds the pivot.
                let cp = s.col_ptr();
                for j in 0..self.n {
                    tally(self.l_values[cp[j]]);
                }
            }
            SymbolicCholeskyRaw::Supernodal(s) => {
                let l = SupernodalLdltRef::new(s, &self.l_values);
                for k in 0..s.n_supernodes() {
                    let block = l.supernode(k).val();
                    for c in 0..block.ncols() {
                        tally(block[(c, c)]);
                    }
                }
            }
        }
        (positive, negative)
    }
}

impl SymmetricFactorization for FaerLdlt {
    fn analyze(
        &mut self,
        pattern: &SymmetricPattern,
        ordering: &Ordering,
    ) -> Result<(), LinsolveError> {
        pattern.validate()?;
        let n = pattern.n;
        self.n = n;
        self.col_ptr = pattern.col_ptr.clone();
        self.row_idx = pattern.row_idx.clone();
        self.factored = false;
        let inverse;
        let custom;
        let ord = match ordering {
            Ordering::Amd => SymmetricOrdering::Amd,
            Ordering::Natural => SymmetricOrdering::Identity,
            Ordering::Custom(perm) => {
                if perm.len() != n {
                    return Err(LinsolveError::InvalidOrdering(format!(
                        "length {} for a matrix of dimension {n}",
                        perm.len()
                    )));
                }
                let mut inv = vec![usize::MAX; n];
                for (k, &p) in perm.iter().enumerate() {
                    if p >= n || inv[p] != usize::MAX {
                        return Err(LinsolveError::InvalidOrdering(format!(
                            "entry {k} = {p} repeats or is out of range"
                        )));
                    }
                    inv[p] = k;
                }
                inverse = inv;
                custom = perm.clone();
                SymmetricOrdering::Custom(PermRef::new_checked(&custom, &inverse, n))
            }
        };
        let a = SymbolicSparseColMatRef::new_checked(n, n, &self.col_ptr, None, &self.row_idx);
        let params = CholeskySymbolicParams {
            supernodal_flop_ratio_threshold: match self.variant {
                Variant::Auto => SupernodalThreshold::AUTO,
                Variant::Simplicial => SupernodalThreshold::FORCE_SIMPLICIAL,
                Variant::Supernodal => SupernodalThreshold::FORCE_SUPERNODAL,
            },
            ..Default::default()
        };
        let symbolic = factorize_symbolic_cholesky(a, Side::Upper, ord, params)
            .map_err(|e| LinsolveError::Backend(format!("{e:?}")))?;
        let par = Par::Seq;
        let freq = symbolic.factorize_numeric_ldlt_scratch::<f64>(par, Default::default());
        let sreq = symbolic.solve_in_place_scratch::<f64>(1, par);
        self.factor_mem = Some(
            MemBuffer::try_new(freq).map_err(|_| LinsolveError::Backend("out of memory".into()))?,
        );
        self.solve_mem = Some(
            MemBuffer::try_new(sreq).map_err(|_| LinsolveError::Backend("out of memory".into()))?,
        );
        self.l_values = vec![0.0; symbolic.len_val()];
        self.symbolic = Some(symbolic);
        Ok(())
    }

    fn factor(&mut self, values: &[f64]) -> Result<Inertia, LinsolveError> {
        self.factored = false;
        let symbolic = self.symbolic.take().ok_or(LinsolveError::NotFactored)?;
        let result = (|| {
            if values.len() != self.row_idx.len() {
                return Err(LinsolveError::WrongLength {
                    expected: self.row_idx.len(),
                    got: values.len(),
                });
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(non_finite(values, &self.col_ptr));
            }
            let a = SymbolicSparseColMatRef::new_checked(
                self.n,
                self.n,
                &self.col_ptr,
                None,
                &self.row_idx,
            );
            let a = SparseColMatRef::new(a, values);
            let mem = self.factor_mem.as_mut().ok_or(LinsolveError::NotFactored)?;
            let stack = MemStack::new(mem);
            let res = symbolic.factorize_numeric_ldlt::<f64>(
                &mut self.l_values,
                a,
                Side::Upper,
                LdltRegularization::default(),
                Par::Seq,
                stack,
                Default::default(),
            );
            match res {
                Ok(_) => {
                    let (positive, negative) = self.pivot_signs(&symbolic);
                    Ok(Inertia {
                        positive,
                        negative,
                        zero: self.n - positive - negative,
                    })
                }
                // The factorisation stops at an exactly zero (or non-finite) pivot.
                Err(_) => Ok(Inertia {
                    positive: 0,
                    negative: 0,
                    zero: 1,
                }),
            }
        })();
        if let Ok(inertia) = &result {
            self.factored = inertia.zero == 0;
        }
        self.symbolic = Some(symbolic);
        result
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
        let symbolic = self.symbolic.as_ref().ok_or(LinsolveError::NotFactored)?;
        let mem = self.solve_mem.as_mut().ok_or(LinsolveError::NotFactored)?;
        let stack = MemStack::new(mem);
        let ldlt = LdltRef::new(symbolic, &self.l_values);
        let n = self.n;
        ldlt.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            Par::Seq,
            stack,
        );
        Ok(())
    }

    fn factor_nnz(&self) -> usize {
        self.l_values.len()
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

    /// A random sparse symmetric matrix with a full diagonal: dense entries as (row, col, value).
    fn random_kkt(
        rng: &mut ChaCha8Rng,
        n: usize,
        m: usize,
        definite_h: bool,
    ) -> (usize, Vec<(usize, usize, f64)>) {
        let dim = n + m;
        let mut e = Vec::new();
        for i in 0..n {
            let d: f64 = rng.random_range(0.5..2.0);
            e.push((
                i,
                i,
                if definite_h {
                    d + 3.0
                } else if rng.random_bool(0.5) {
                    d
                } else {
                    -d
                },
            ));
            for j in 0..i {
                if rng.random_bool(0.2) {
                    e.push((i, j, rng.random_range(-0.5..0.5)));
                }
            }
        }
        for r in 0..m {
            // Full row rank: each constraint row has its own pivot column.
            e.push((n + r, r % n, 1.0 + rng.random_range(0.0..1.0)));
            for j in 0..n {
                if rng.random_bool(0.3) {
                    e.push((n + r, j, rng.random_range(-1.0..1.0)));
                }
            }
            e.push((n + r, n + r, -1e-3));
        }
        (dim, e)
    }

    fn dense(dim: usize, e: &[(usize, usize, f64)]) -> Vec<Vec<f64>> {
        let mut a = vec![vec![0.0; dim]; dim];
        for &(i, j, v) in e {
            a[i][j] += v;
            if i != j {
                a[j][i] += v;
            }
        }
        a
    }

    /// Inertia of a dense symmetric matrix from its eigenvalues (the oracle).
    fn dense_inertia(a: Vec<Vec<f64>>) -> (usize, usize) {
        use nalgebra::DMatrix;
        let n = a.len();
        let m = DMatrix::from_fn(n, n, |i, j| a[i][j]);
        let eig = m.symmetric_eigen();
        let pos = eig.eigenvalues.iter().filter(|&&v| v > 0.0).count();
        (pos, n - pos)
    }

    fn factor_and_check(dim: usize, e: &[(usize, usize, f64)], ordering: Ordering) {
        let pairs: Vec<(usize, usize)> = e.iter().map(|&(i, j, _)| (i, j)).collect();
        let (pattern, slot) = pattern_from_entries(dim, &pairs).unwrap();
        let mut values = vec![0.0; pattern.nnz()];
        for (k, &(_, _, v)) in e.iter().enumerate() {
            values[slot[k]] += v;
        }
        let (pos, neg) = dense_inertia(dense(dim, e));
        for variant in [Variant::Simplicial, Variant::Supernodal] {
            let mut f = FaerLdlt::with_variant(variant);
            f.analyze(&pattern, &ordering).unwrap();
            let inertia = f.factor(&values).unwrap();
            assert_eq!(
                (inertia.positive, inertia.negative, inertia.zero),
                (pos, neg, 0)
            );
            assert_eq!(f.is_supernodal(), variant == Variant::Supernodal);
        }
        let mut f = FaerLdlt::new();
        f.analyze(&pattern, &ordering).unwrap();
        let inertia = f.factor(&values).unwrap();
        assert_eq!(
            (inertia.positive, inertia.negative, inertia.zero),
            (pos, neg, 0)
        );
        let b: Vec<f64> = (0..dim).map(|i| (i as f64 * 0.37).sin()).collect();
        let mut x = b.clone();
        f.solve_in_place(&mut x).unwrap();
        let mut ax = vec![0.0; dim];
        pattern.sym_matvec(&values, &x, &mut ax);
        let res = ax
            .iter()
            .zip(&b)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(res < 1e-9, "residual {res}");
    }

    #[test]
    fn quasi_definite_inertia_and_residual() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let n = rng.random_range(3..40);
            let m = rng.random_range(0..n);
            let (dim, e) = random_kkt(&mut rng, n, m, true);
            factor_and_check(dim, &e, Ordering::Amd);
            factor_and_check(dim, &e, Ordering::Natural);
        }
    }

    #[test]
    fn indefinite_inertia_and_residual() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20 {
            let n = rng.random_range(3..40);
            let m = rng.random_range(0..n / 2 + 1);
            let (dim, e) = random_kkt(&mut rng, n, m, false);
            factor_and_check(dim, &e, Ordering::Amd);
        }
    }

    #[test]
    fn refactor_on_fixed_pattern() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (dim, e) = random_kkt(&mut rng, 30, 10, true);
        let pairs: Vec<(usize, usize)> = e.iter().map(|&(i, j, _)| (i, j)).collect();
        let (pattern, slot) = pattern_from_entries(dim, &pairs).unwrap();
        let mut f = FaerLdlt::new();
        f.analyze(&pattern, &Ordering::Amd).unwrap();
        for round in 0..5 {
            let scale = 1.0 + round as f64;
            let mut values = vec![0.0; pattern.nnz()];
            for (k, &(i, j, v)) in e.iter().enumerate() {
                values[slot[k]] += if i == j && i < 30 { v * scale } else { v };
            }
            let inertia = f.factor(&values).unwrap();
            assert_eq!((inertia.positive, inertia.negative), (30, 10));
            let b = vec![1.0; dim];
            let mut x = b.clone();
            f.solve_in_place(&mut x).unwrap();
            let mut ax = vec![0.0; dim];
            pattern.sym_matvec(&values, &x, &mut ax);
            assert!(ax.iter().zip(&b).all(|(a, b)| (a - b).abs() < 1e-9));
        }
    }

    #[test]
    fn nan_entry_is_an_error() {
        let (pattern, _) = pattern_from_entries(2, &[(0, 0), (1, 0), (1, 1)]).unwrap();
        let mut f = FaerLdlt::new();
        f.analyze(&pattern, &Ordering::Amd).unwrap();
        let err = f.factor(&[1.0, f64::NAN, 1.0]).unwrap_err();
        assert!(matches!(err, LinsolveError::NonFinite { index: 1, col: 1 }));
        assert_eq!(
            f.solve_in_place(&mut [1.0, 1.0]),
            Err(LinsolveError::NotFactored)
        );
    }

    #[test]
    fn singular_matrix_reports_zero_pivot() {
        let (pattern, _) = pattern_from_entries(2, &[(0, 0), (1, 1)]).unwrap();
        let mut f = FaerLdlt::new();
        f.analyze(&pattern, &Ordering::Natural).unwrap();
        let inertia = f.factor(&[1.0, 0.0]).unwrap();
        assert!(inertia.zero > 0);
    }

    #[test]
    fn bad_pattern_and_ordering_are_rejected() {
        let p = SymmetricPattern {
            n: 2,
            col_ptr: vec![0, 1, 2],
            row_idx: vec![1, 1],
        };
        assert!(p.validate().is_err());
        let (pattern, _) = pattern_from_entries(2, &[(0, 0), (1, 1)]).unwrap();
        let mut f = FaerLdlt::new();
        assert!(f.analyze(&pattern, &Ordering::Custom(vec![0, 0])).is_err());
        assert!(f.analyze(&pattern, &Ordering::Custom(vec![1, 0])).is_ok());
        assert!(pattern_from_entries(2, &[(2, 0)]).is_err());
    }
}
