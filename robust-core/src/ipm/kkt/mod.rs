//! The primal-dual KKT system of the interior-point method: pattern built once, values in place.
//!
//! In: the dimensions, the Hessian (lower triangle) and Jacobian patterns of an NLP, and an
//! optional low-rank block (the compact L-BFGS representation); then each iteration the
//! Hessian, Jacobian, barrier diagonal `Sigma` and regularisations `delta_w`, `delta_c`.
//! Out: the inertia of
//!
//! ```text
//! [ W + Sigma + delta_w I   J^T         -V ]
//! [ J                       -delta_c I   0 ]
//! [ -V^T                     0           K ]
//! ```
//!
//! and solutions of it with iterative refinement. The pattern, the ordering and the map from
//! every entry to its slot are computed once, in [`KktSystem::new`] from a [`KktShape`] and [`KktOptions`]; [`KktSystem::assemble`]
//! only writes values.
//!
//! Variables with one Jacobian entry and no Hessian entry (the restoration phase's slack
//! pairs) can be appended to an analysed system and condensed
//! ([`KktSystem::condense_appended`]): their diagonal block is eliminated before the
//! factorisation, so the matrix factored keeps the analysed pattern.

mod backend;

use self::backend::Backend;
#[cfg(doc)]
use crate::linalg::AUTO_BAND_MIN_DIM;
use crate::linalg::pattern::{Grouping, group_by_key, pattern_from_fn};
use crate::linalg::vector;
use crate::linalg::{
    Inertia, LinearSolver, LinsolveError, Ordering, RowMatvec, StageFactorization,
    SymmetricPattern, Variant,
};

/// The values of one KKT matrix, borrowed from the solver's state.
#[derive(Debug, Clone, Copy)]
pub struct KktValues<'a> {
    /// Hessian values in the pattern's order (empty with L-BFGS).
    pub hessian: &'a [f64],
    /// Diagonal added to the Hessian block (the barrier term `Sigma`, plus L-BFGS's `sigma I`).
    pub diagonal: &'a [f64],
    /// Jacobian values in the pattern's order.
    pub jacobian: &'a [f64],
    /// Hessian regularisation `delta_w`.
    pub delta_w: f64,
    /// Jacobian regularisation `delta_c`.
    pub delta_c: f64,
    /// The low-rank block: `V` (`n x r`, column-major) and the upper triangle of `K`
    /// (`r x r`, column-major, full storage), where `r` is the size given to [`KktSystem::new`].
    pub low_rank: Option<(&'a [f64], &'a [f64])>,
}

/// The shape of a KKT system: the NLP's dimensions and patterns.
#[derive(Debug, Clone, Copy)]
pub struct KktShape<'a> {
    /// Variables.
    pub n: usize,
    /// Equality constraints.
    pub m: usize,
    /// The Hessian pattern (lower triangle, `(row, col)` below `n`).
    pub hessian: &'a [(usize, usize)],
    /// The Jacobian pattern (`(row, col)`, rows below `m`, columns below `n`).
    pub jacobian: &'a [(usize, usize)],
    /// The size `r` of the optional low-rank block (0 for none).
    pub low_rank: usize,
}

/// How a KKT system is factored: the ordering, the backend, faer's variant.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct KktOptions {
    /// The elimination ordering.
    pub ordering: Ordering,
    /// Which factorisation ([`LinearSolver::Auto`]: decided by the matrix).
    pub linear_solver: LinearSolver,
    /// faer's variant, where faer factors.
    pub variant: Variant,
}

/// Result of a solve with iterative refinement.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SolveReport {
    /// Final relative residual `||A x - b|| / (||A|| ||x|| + ||b||)` (max norms).
    pub residual_ratio: f64,
    /// Refinement steps done.
    pub refinement_steps: usize,
}

/// The shape of a band factorisation of the KKT matrix.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BandShape {
    /// The largest number of subdiagonal entries of a band column.
    pub bandwidth: usize,
    /// Dense rows eliminated last (the shared gain's).
    pub border: usize,
    /// Band segments factored in parallel (2 on long bands, else 1).
    pub segments: usize,
}

/// The KKT matrix of an NLP with `n` variables and `m` equality constraints.
#[derive(Debug)]
pub struct KktSystem {
    n: usize,
    m: usize,
    r: usize,
    pattern: SymmetricPattern,
    /// The row index for the refinement's product on long matrices (`None`: the serial one).
    matvec: Option<RowMatvec>,
    /// Entries of the Hessian and of the Jacobian of the analysed pattern.
    nnz_h: usize,
    nnz_j: usize,
    /// Condensed variables appended after the `n` analysed ones (`None`: none).
    condensed: Option<Condensed>,
    /// Where the diagonal, Hessian and Jacobian values of each slot come from.
    gather: Gather,
    v_slot: Vec<usize>,
    k_slot: Vec<usize>,
    values: Vec<f64>,
    /// The largest magnitude of `values` (`None`: not known since a diagonal assembly, found
    /// when a residual needs it; a failed inertia test never does).
    max_abs: Option<f64>,
    /// Whether `values` hold an assembly that [`Self::assemble_diagonal`] can start from.
    assembled: bool,
    solver: Backend,
    fallback: Option<String>,
    rhs: Vec<f64>,
    residual: Vec<f64>,
    correction: Vec<f64>,
}

/// Slots per task of a parallel [`Gather::fill`] (fixed: the same bits on any number of
/// threads).
const GATHER_CHUNK: usize = 16_384;

/// Assembly as a gather: slot `p` of the matrix is the sum of the entries
/// `entry[start[p]..start[p + 1]]`, entries of the list the pattern was built from (diagonal,
/// Hessian, Jacobian), in increasing order. That is the order in which adding the entries one
/// by one into zeroed slots reaches each slot, so the gather gives the same bits as that
/// scatter, and its slots can be filled in parallel. Each entry is stored as its source (the
/// top two bits, [`Sources::value`]) and its index there, so a slot reads its values without
/// searching which part of the list they are in.
#[derive(Debug)]
struct Gather {
    start: Vec<u32>,
    entry: Vec<u32>,
    /// The slots of the diagonal entries (the first of the list): those a change of the
    /// diagonal alone changes.
    diagonal: Vec<u32>,
}

/// Where an entry of a [`Gather`] comes from: its top two bits (one of the `FROM_*`), then
/// its index in that source.
const SOURCE_SHIFT: u32 = 30;
const FROM_VARIABLE: u32 = 0;
const FROM_ROW: u32 = 1;
const FROM_HESSIAN: u32 = 2;
const FROM_JACOBIAN: u32 = 3;

/// The values an assembly gathers from: the variables' diagonal (with `delta_w`), the
/// constraint rows' (`-delta_c`, less the condensed slacks' shifts), the Hessian and the
/// Jacobian entries.
struct Sources<'a> {
    diagonal: &'a [f64],
    delta_w: f64,
    delta_c: f64,
    shift: Option<&'a [f64]>,
    hessian: &'a [f64],
    jacobian: &'a [f64],
}

impl Sources<'_> {
    /// The value of the tagged entry `e` (see [`SOURCE_SHIFT`]).
    #[inline(always)]
    fn value(&self, e: u32) -> f64 {
        let i = (e & ((1 << SOURCE_SHIFT) - 1)) as usize;
        match e >> SOURCE_SHIFT {
            FROM_HESSIAN => self.hessian[i],
            FROM_JACOBIAN => self.jacobian[i],
            FROM_VARIABLE => self.diagonal[i] + self.delta_w,
            _ => match self.shift {
                Some(sh) => -self.delta_c - sh[i],
                None => -self.delta_c,
            },
        }
    }
}

impl Gather {
    /// The gather for `slot[k]`, the slot of entry `k`, over the entries `source` keeps
    /// (`Some` of the tagged entry, see [`SOURCE_SHIFT`]); the first `diagonal_entries` are
    /// the diagonal's, one per slot.
    fn new(
        nnz: usize,
        slot: &[usize],
        source: impl Fn(usize) -> Option<(u32, usize)>,
        diagonal_entries: usize,
    ) -> Result<Self, LinsolveError> {
        let too_many = || {
            LinsolveError::InvalidPattern(format!("{} entries exceed 30-bit indices", slot.len()))
        };
        if slot.len() >= 1 << SOURCE_SHIFT {
            return Err(too_many());
        }
        let kept = |g: &mut Grouping<u32>| {
            for (k, &s) in slot.iter().enumerate() {
                if let Some((from, i)) = source(k) {
                    g.push(s, (from << SOURCE_SHIFT) | i as u32);
                }
            }
        };
        let (start, entry) = group_by_key(nnz, kept).ok_or_else(too_many)?;
        // Slots fit in 32 bits: there are fewer than entries. Ascending, for the parallel
        // fill.
        let mut diagonal: Vec<u32> = slot[..diagonal_entries].iter().map(|&s| s as u32).collect();
        diagonal.sort_unstable();
        Ok(Self {
            start,
            entry,
            diagonal,
        })
    }

    /// Writes every slot of `values` from `src` and returns the largest magnitude written. In
    /// parallel on long matrices, with the same bits.
    fn fill(&self, values: &mut [f64], src: &Sources<'_>) -> f64 {
        let fill_from = |first: usize, out: &mut [f64]| {
            let mut max_abs = 0.0_f64;
            let bounds = &self.start[first..=first + out.len()];
            for (p, x) in out.iter_mut().enumerate() {
                let mut sum = 0.0;
                for &e in &self.entry[bounds[p] as usize..bounds[p + 1] as usize] {
                    sum += src.value(e);
                }
                *x = sum;
                // `f64::max` of a non-negative maximum, NaN ignored: a plain comparison.
                if sum.abs() > max_abs {
                    max_abs = sum.abs();
                }
            }
            max_abs
        };
        if values.len() <= GATHER_CHUNK {
            return fill_from(0, values);
        }
        use rayon::prelude::*;
        values
            .par_chunks_mut(GATHER_CHUNK)
            .enumerate()
            .map(|(c, out)| fill_from(c * GATHER_CHUNK, out))
            .reduce(|| 0.0, f64::max)
    }

    /// Writes the diagonal slots of `values` alone (the others keep what the last
    /// [`Self::fill`] wrote): the same bits as a full fill when only the diagonal entries
    /// changed.
    fn fill_diagonal(&self, values: &mut [f64], src: &Sources<'_>) {
        self.fill_slots(&self.diagonal, values, 0, src);
    }

    /// Writes `slots` (ascending) of the matrix whose values from slot `base` on are `values`:
    /// halves in parallel down to a chunk.
    fn fill_slots(&self, slots: &[u32], values: &mut [f64], base: usize, src: &Sources<'_>) {
        if slots.len() <= GATHER_CHUNK {
            for &p in slots {
                let p = p as usize;
                let mut sum = 0.0;
                for &e in &self.entry[self.start[p] as usize..self.start[p + 1] as usize] {
                    sum += src.value(e);
                }
                values[p - base] = sum;
            }
            return;
        }
        let (lo, hi) = slots.split_at(slots.len() / 2);
        let cut = hi[0] as usize;
        let (values_lo, values_hi) = values.split_at_mut(cut - base);
        rayon::join(
            || self.fill_slots(lo, values_lo, base, src),
            || self.fill_slots(hi, values_hi, cut, src),
        );
    }
}

/// Variables appended after the `n` of the analysed pattern and eliminated before the
/// factorisation. Variable `n + t` has the single Jacobian entry `a_t` in row `row[t]` and the
/// diagonal `d_t = Sigma + delta_w`, so its equation gives `dx = (r - a_t dlambda) / d_t`,
/// and the factored matrix is the analysed one with `a_t^2 / d_t` subtracted from that row's
/// diagonal. IPOPT condenses its restoration phase's slack pairs the same way.
#[derive(Debug)]
struct Condensed {
    /// Constraint row of each condensed variable.
    row: Vec<usize>,
    /// Index of its Jacobian entry, after the analysed pattern's own.
    entry: Vec<usize>,
    /// `d_t` and `a_t` of the values assembled last.
    pivot: Vec<f64>,
    coef: Vec<f64>,
    /// How many of those pivots are positive (the rest count as negative in the inertia).
    positive: usize,
    /// Per constraint row, `sum a_t^2 / d_t`.
    shift: Vec<f64>,
    /// Right-hand side and solution of the factored system.
    reduced: Vec<f64>,
}

impl Condensed {
    /// The factored system's right-hand side from the full one `b` (`n` analysed variables).
    fn reduce(&mut self, n: usize, b: &[f64]) {
        let (m, count) = (self.shift.len(), self.row.len());
        self.reduced[..n].copy_from_slice(&b[..n]);
        self.reduced[n..].copy_from_slice(&b[n + count..n + count + m]);
        for t in 0..count {
            self.reduced[n + self.row[t]] -= self.coef[t] * b[n + t] / self.pivot[t];
        }
    }

    /// The full solution into `x` from the factored system's one, where `x`'s condensed
    /// entries hold the full right-hand side's.
    fn expand(&self, n: usize, x: &mut [f64]) {
        let (m, count) = (self.shift.len(), self.row.len());
        x[..n].copy_from_slice(&self.reduced[..n]);
        x[n + count..n + count + m].copy_from_slice(&self.reduced[n..]);
        for t in 0..count {
            let dl = self.reduced[n + self.row[t]];
            x[n + t] = (x[n + t] - self.coef[t] * dl) / self.pivot[t];
        }
    }
}

/// Refinement controls (IPOPT's `min_refinement_steps`, `max_refinement_steps`, `residual_ratio_max`).
#[derive(Debug, Clone, Copy)]
pub struct Refinement {
    /// Steps always done.
    pub min_steps: usize,
    /// Steps at most.
    pub max_steps: usize,
    /// Target relative residual.
    pub residual_ratio_max: f64,
}

impl KktSystem {
    /// Builds the pattern of `shape` (with every diagonal entry), chooses the backend by
    /// `options`, orders the pattern and analyses it symbolically. [`LinearSolver::Banded`]
    /// falls back to faer (with the ordering) when the pattern has no usable band;
    /// [`KktSystem::fallback`] then says why. [`LinearSolver::Auto`] takes the problem's stage
    /// factorisation below [`AUTO_STRUCTURED_MAX_DIM`](crate::linalg::AUTO_STRUCTURED_MAX_DIM)
    /// rows where it accepts the matrix, else tries the band from [`AUTO_BAND_MIN_DIM`] rows on
    /// and takes faer otherwise, silently.
    pub fn new(shape: &KktShape<'_>, options: &KktOptions) -> Result<Self, LinsolveError> {
        let none = || {
            Err(LinsolveError::NoStageStructure(
                "no stage factorisation was given".into(),
            ))
        };
        Self::with_structure(shape, options, none)
    }

    /// [`KktSystem::new`] with the problem's offer of a stage factorisation, which
    /// [`LinearSolver::Structured`] takes (asked for only then); where the offer is refused,
    /// the band backend factors and [`KktSystem::fallback`] says why.
    pub fn with_structure(
        shape: &KktShape<'_>,
        options: &KktOptions,
        structured: impl FnOnce() -> Result<Box<dyn StageFactorization>, LinsolveError>,
    ) -> Result<Self, LinsolveError> {
        let KktShape {
            n,
            m,
            hessian,
            jacobian,
            low_rank,
        } = *shape;
        let dim = n + m + low_rank;
        for &(r, c) in hessian {
            if r >= n || c >= n {
                return Err(LinsolveError::InvalidPattern(format!(
                    "Hessian entry ({r}, {c}) out of range"
                )));
            }
        }
        for &(r, c) in jacobian {
            if r >= m || c >= n {
                return Err(LinsolveError::InvalidPattern(format!(
                    "Jacobian entry ({r}, {c}) out of range"
                )));
            }
        }
        // The entries in order: the diagonal, the Hessian, the Jacobian below it, then the
        // low-rank block's border (row by row) and its upper triangle (column by column).
        let (h_end, j_end) = (dim + hessian.len(), dim + hessian.len() + jacobian.len());
        let v_end = j_end + n * low_rank;
        let triangle: Vec<(usize, usize)> = (0..low_rank)
            .flat_map(|b| (0..=b).map(move |a| (n + m + a, n + m + b)))
            .collect();
        let len = v_end + triangle.len();
        let entry = |k: usize| {
            if k < dim {
                (k, k)
            } else if k < h_end {
                hessian[k - dim]
            } else if k < j_end {
                let (r, c) = jacobian[k - h_end];
                (n + r, c)
            } else if k < v_end {
                let t = k - j_end;
                (n + m + t / n, t % n)
            } else {
                triangle[k - v_end]
            }
        };
        let (pattern, slot) = pattern_from_fn(dim, len, entry)?;
        // The low-rank block's diagonal entries only place its slots (K's values fill them).
        let source = |k: usize| match k {
            _ if k < n => Some((FROM_VARIABLE, k)),
            _ if k < n + m => Some((FROM_ROW, k - n)),
            _ if k < dim => None,
            _ if k < h_end => Some((FROM_HESSIAN, k - dim)),
            _ if k < j_end => Some((FROM_JACOBIAN, k - h_end)),
            _ => None,
        };
        let gather = Gather::new(pattern.nnz(), &slot, source, n + m)?;
        let v_slot = slot[j_end..v_end].to_vec();
        let k_slot = slot[v_end..].to_vec();
        let (solver, fallback) = Backend::choose(&pattern, n, low_rank, options, structured)?;
        let nnz = pattern.nnz();
        Ok(KktSystem {
            n,
            m,
            r: low_rank,
            matvec: RowMatvec::new(&pattern),
            pattern,
            nnz_h: hessian.len(),
            nnz_j: jacobian.len(),
            condensed: None,
            gather,
            v_slot,
            k_slot,
            values: vec![0.0; nnz],
            max_abs: None,
            assembled: false,
            solver,
            fallback,
            rhs: vec![0.0; dim],
            residual: vec![0.0; dim],
            correction: vec![0.0; dim],
        })
    }

    /// Appends `count` variables after the `n` of the analysed pattern, each with exactly one
    /// Jacobian entry and no Hessian entry, and condenses them: `appended` are their Jacobian
    /// entries (one per variable, in any order), which follow the analysed pattern's own in
    /// the values given to [`Self::assemble`], whose diagonal then has `n + count` entries.
    /// Solves, [`Self::dim`] and the inertia are the full matrix's; the matrix factored keeps
    /// the analysed pattern, so nothing is analysed again. Without a low-rank block only.
    /// Replaces the variables condensed before; [`Self::drop_condensed`] removes them.
    pub fn condense_appended(
        &mut self,
        appended: &[(usize, usize)],
        count: usize,
    ) -> Result<(), LinsolveError> {
        let invalid = |what: String| Err(LinsolveError::InvalidPattern(what));
        if self.r > 0 {
            return invalid("condensed variables with a low-rank block".into());
        }
        if appended.len() != count {
            let k = appended.len();
            return invalid(format!(
                "{k} Jacobian entries for {count} condensed variables"
            ));
        }
        let (n, m) = (self.n, self.m);
        let mut row = vec![usize::MAX; count];
        let mut entry = vec![0; count];
        for (k, &(r, c)) in appended.iter().enumerate() {
            if r >= m || c < n || c >= n + count {
                return invalid(format!("condensed Jacobian entry ({r}, {c}) out of range"));
            }
            if row[c - n] != usize::MAX {
                return invalid(format!("condensed variable {c} has two Jacobian entries"));
            }
            row[c - n] = r;
            entry[c - n] = self.nnz_j + k;
        }
        self.assembled = false;
        self.condensed = Some(Condensed {
            row,
            entry,
            pivot: vec![0.0; count],
            coef: vec![0.0; count],
            positive: 0,
            shift: vec![0.0; m],
            reduced: vec![0.0; n + m],
        });
        Ok(())
    }

    /// Removes the variables [`Self::condense_appended`] added: the analysed system again.
    pub fn drop_condensed(&mut self) {
        self.assembled = false;
        self.condensed = None;
    }

    /// Number of condensed variables.
    fn condensed_count(&self) -> usize {
        self.condensed.as_ref().map_or(0, |c| c.row.len())
    }

    /// Dimension of the matrix, `n + m + r` (condensed variables included).
    pub fn dim(&self) -> usize {
        self.n + self.condensed_count() + self.m + self.r
    }

    /// The inertia a matrix with a descent direction has: `n + r/2` positive, `m + r/2` negative.
    pub fn expected_inertia(&self) -> Inertia {
        Inertia {
            positive: self.n + self.condensed_count() + self.r / 2,
            negative: self.m + self.r / 2,
            zero: 0,
        }
    }

    /// The factorisation in use ([`LinearSolver::Banded`] or [`LinearSolver::Faer`], never
    /// `Auto`): the band only when its analysis succeeded.
    pub fn linear_solver(&self) -> LinearSolver {
        match self.solver {
            Backend::Faer(_) => LinearSolver::Faer,
            Backend::Banded(_) => LinearSolver::Banded,
            Backend::Structured(_) => LinearSolver::Structured,
        }
    }

    /// The log's line saying which backend factors instead of the one asked for by name, and
    /// why (the band refused the pattern, the stage factorisation the problem or its form).
    pub fn fallback(&self) -> Option<&str> {
        self.fallback.as_deref()
    }

    /// The shape of the band factorisation (`None` on the faer path).
    pub fn band_shape(&self) -> Option<BandShape> {
        match &self.solver {
            Backend::Banded(b) => Some(BandShape {
                bandwidth: b.bandwidth(),
                border: b.border(),
                segments: b.segments(),
            }),
            Backend::Faer(_) | Backend::Structured(_) => None,
        }
    }

    /// One line for the solver's log: the backend, its shape and the entries of its factor.
    pub fn describe(&self) -> String {
        if let Backend::Structured(s) = &self.solver {
            return s.describe();
        }
        let (_, lnz) = self.fill();
        match self.band_shape() {
            Some(shape) => format!(
                "KKT factorisation.................: band L D L^T (half-bandwidth {}, \
                 {} border rows{}), {lnz} entries in L",
                shape.bandwidth,
                shape.border,
                if shape.segments > 1 {
                    ", two segments in parallel"
                } else {
                    ""
                }
            ),
            None => format!(
                "KKT factorisation.................: faer sparse L D L^T, {lnz} entries in L"
            ),
        }
    }

    /// The assembled matrix: its pattern (upper triangle) and values (without the condensed
    /// variables).
    pub fn matrix(&self) -> (&SymmetricPattern, &[f64]) {
        (&self.pattern, &self.values)
    }

    /// Entries of the matrix pattern (upper triangle) and of its factor.
    pub fn fill(&self) -> (usize, usize) {
        (self.pattern.nnz(), self.solver.factor_nnz())
    }

    /// Writes the values of the matrix in place.
    pub fn assemble(&mut self, v: &KktValues<'_>) -> Result<(), LinsolveError> {
        self.assemble_slots(v, false)
    }

    /// [`Self::assemble`] for values that differ from the last assembly's in the diagonal,
    /// `delta_w` and `delta_c` alone (the Hessian, the Jacobian and the low-rank block are
    /// taken as those assembled last): only the diagonal slots are computed again, with the
    /// bits of a full assembly. What an inertia correction changes between its attempts. In
    /// full when nothing has been assembled since the pattern changed, or with a low-rank
    /// block.
    pub fn assemble_diagonal(&mut self, v: &KktValues<'_>) -> Result<(), LinsolveError> {
        self.assemble_slots(v, self.assembled && self.r == 0)
    }

    /// [`Self::assemble`] of every slot, or of the diagonal slots alone.
    fn assemble_slots(
        &mut self,
        v: &KktValues<'_>,
        diagonal_only: bool,
    ) -> Result<(), LinsolveError> {
        let check = |expected: usize, got: usize| {
            if expected == got {
                Ok(())
            } else {
                Err(LinsolveError::WrongLength { expected, got })
            }
        };
        let count = self.condensed_count();
        check(self.nnz_h, v.hessian.len())?;
        check(self.nnz_j + count, v.jacobian.len())?;
        check(self.n + count, v.diagonal.len())?;
        self.assembled = false;
        let n = self.n;
        if let Some(c) = &mut self.condensed {
            c.shift.fill(0.0);
            c.positive = 0;
            for t in 0..count {
                let (d, a) = (v.diagonal[n + t] + v.delta_w, v.jacobian[c.entry[t]]);
                c.pivot[t] = d;
                c.coef[t] = a;
                c.positive += usize::from(d > 0.0);
                // A zero pivot leaves a non-finite shift, which the factorisation reports.
                c.shift[c.row[t]] += a * a / d;
            }
        }
        let src = Sources {
            diagonal: v.diagonal,
            delta_w: v.delta_w,
            delta_c: v.delta_c,
            shift: self.condensed.as_ref().map(|c| &c.shift[..]),
            hessian: v.hessian,
            jacobian: v.jacobian,
        };
        self.max_abs = if diagonal_only {
            self.gather.fill_diagonal(&mut self.values, &src);
            None
        } else {
            Some(self.gather.fill(&mut self.values, &src))
        };
        // The constraint rows' diagonal is `-delta_c - shift`, and every shift `a^2 / d` is at
        // least zero while the condensed pivots `d` are positive.
        let pivots_positive = self
            .condensed
            .as_ref()
            .is_none_or(|c| c.positive == c.pivot.len());
        let rows_negative = self.r == 0 && v.delta_c > 0.0 && pivots_positive;
        match &mut self.solver {
            Backend::Banded(band) => band.set_watching(rows_negative),
            Backend::Structured(stage) => stage.set_stop_early(rows_negative),
            Backend::Faer(_) => {}
        }
        if self.r > 0 {
            let (vm, km) = v.low_rank.ok_or(LinsolveError::WrongLength {
                expected: self.r,
                got: 0,
            })?;
            check(self.n * self.r, vm.len())?;
            check(self.r * self.r, km.len())?;
            for (k, &s) in self.v_slot.iter().enumerate() {
                self.values[s] -= vm[k];
            }
            let mut k = 0;
            for b in 0..self.r {
                for a in 0..=b {
                    self.values[self.k_slot[k]] += km[a + b * self.r];
                    k += 1;
                }
            }
            self.max_abs = None;
        }
        self.assembled = true;
        Ok(())
    }

    /// Factors the assembled matrix; the inertia counts the condensed pivots. On the band and
    /// the stage paths with `delta_c > 0` (the constraint rows' diagonal then negative) and no
    /// low-rank block, the factorisation stops at the first stage boundary where its pivots
    /// show more negative eigenvalues than constraints: the inertia is then that of the pivots taken (short of
    /// [`Self::dim`], never [`Self::expected_inertia`]), the matrix needs a larger `delta_w`,
    /// and the factor cannot solve. An inertia correction's failed attempts cost little so.
    pub fn factor(&mut self) -> Result<Inertia, LinsolveError> {
        let mut inertia = self.solver.get().factor(&self.values)?;
        if let Some(c) = &self.condensed {
            inertia.positive += c.positive;
            inertia.negative += c.pivot.len() - c.positive;
        }
        Ok(inertia)
    }

    /// Solves `A x = rhs` in place with iterative refinement.
    pub fn solve(
        &mut self,
        rhs: &mut [f64],
        refine: Refinement,
    ) -> Result<SolveReport, LinsolveError> {
        self.check_len(rhs.len())?;
        let Some(mut c) = self.condensed.take() else {
            return self.solve_analysed(rhs, refine);
        };
        c.reduce(self.n, rhs);
        let r = self.solve_analysed(&mut c.reduced, refine);
        c.expand(self.n, rhs);
        self.condensed = Some(c);
        r
    }

    /// [`Self::solve`] on the analysed matrix.
    fn solve_analysed(
        &mut self,
        rhs: &mut [f64],
        refine: Refinement,
    ) -> Result<SolveReport, LinsolveError> {
        // The right-hand side is kept for the residuals (a buffer of the analysis: no allocation).
        self.rhs.copy_from_slice(rhs);
        self.solver.get().solve_in_place(rhs)?;
        self.refine_in_place(rhs, refine)
    }

    /// Solves `A x = rhs` in place with the factor alone: no residual, no refinement (an
    /// inexact solution, e.g. one of several that [`Self::improve`] refines once combined).
    pub fn solve_unrefined(&mut self, rhs: &mut [f64]) -> Result<(), LinsolveError> {
        self.check_len(rhs.len())?;
        let Some(mut c) = self.condensed.take() else {
            return self.solver.get().solve_in_place(rhs);
        };
        c.reduce(self.n, rhs);
        let r = self.solver.get().solve_in_place(&mut c.reduced);
        c.expand(self.n, rhs);
        self.condensed = Some(c);
        r
    }

    /// Iterative refinement of `x` as a solution of `A x = b`, from `x` as it is.
    pub fn improve(
        &mut self,
        b: &[f64],
        x: &mut [f64],
        refine: Refinement,
    ) -> Result<SolveReport, LinsolveError> {
        self.check_len(b.len())?;
        self.check_len(x.len())?;
        let Some(mut c) = self.condensed.take() else {
            self.rhs.copy_from_slice(b);
            return self.refine_in_place(x, refine);
        };
        // The analysed system's right-hand side, then its part of `x` in `reduced`.
        c.reduce(self.n, b);
        self.rhs.copy_from_slice(&c.reduced);
        let (n, count) = (self.n, c.row.len());
        c.reduced[..n].copy_from_slice(&x[..n]);
        c.reduced[n..].copy_from_slice(&x[n + count..n + count + self.m]);
        let r = self.refine_in_place(&mut c.reduced, refine);
        x[n..n + count].copy_from_slice(&b[n..n + count]);
        c.expand(n, x);
        self.condensed = Some(c);
        r
    }

    fn check_len(&self, got: usize) -> Result<(), LinsolveError> {
        let expected = self.dim();
        if got == expected {
            Ok(())
        } else {
            Err(LinsolveError::WrongLength { expected, got })
        }
    }

    /// The largest magnitude of the assembled values.
    fn max_abs(&mut self) -> f64 {
        *self
            .max_abs
            .get_or_insert_with(|| vector::max_abs(&self.values))
    }

    /// Refinement of `x` against the right-hand side held in `self.rhs`.
    fn refine_in_place(
        &mut self,
        x: &mut [f64],
        refine: Refinement,
    ) -> Result<SolveReport, LinsolveError> {
        let max_abs = self.max_abs();
        let solver = self.solver.get();
        let norm_b = vector::max_abs(&self.rhs);
        let mut steps = 0;
        let mut ratio;
        loop {
            let (norm_r, norm_x) = match &self.matvec {
                Some(mv) => mv.residual(
                    &self.pattern,
                    &self.values,
                    x,
                    &self.rhs,
                    &mut self.residual,
                ),
                None => {
                    self.pattern.sym_matvec(&self.values, x, &mut self.residual);
                    for (r, b) in self.residual.iter_mut().zip(&self.rhs) {
                        *r = b - *r;
                    }
                    (vector::max_abs(&self.residual), vector::max_abs(x))
                }
            };
            let denom = max_abs * norm_x + norm_b;
            ratio = if denom > 0.0 { norm_r / denom } else { norm_r };
            if !ratio.is_finite() {
                return Err(LinsolveError::NonFinite { index: 0, col: 0 });
            }
            if steps >= refine.max_steps
                || (steps >= refine.min_steps && ratio <= refine.residual_ratio_max)
            {
                break;
            }
            self.correction.copy_from_slice(&self.residual);
            solver.solve_in_place(&mut self.correction)?;
            for (xi, c) in x.iter_mut().zip(&self.correction) {
                *xi += c;
            }
            steps += 1;
        }
        Ok(SolveReport {
            residual_ratio: ratio,
            refinement_steps: steps,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn assembles_and_solves_a_small_kkt() {
        // min (x0^2 + x1^2)/2 s.t. x0 + x1 = 1: KKT [[1,0,1],[0,1,1],[1,1,0]].
        let mut k = KktSystem::new(
            &KktShape {
                n: 2,
                m: 1,
                hessian: &[(0, 0), (1, 1)],
                jacobian: &[(0, 0), (0, 1)],
                low_rank: 0,
            },
            &KktOptions::default(),
        )
        .unwrap();
        k.assemble(&KktValues {
            hessian: &[1.0, 1.0],
            diagonal: &[0.0, 0.0],
            jacobian: &[1.0, 1.0],
            delta_w: 0.0,
            delta_c: 0.0,
            low_rank: None,
        })
        .unwrap();
        let inertia = k.factor().unwrap();
        assert_eq!(inertia, k.expected_inertia());
        let mut rhs = vec![0.0, 0.0, 1.0];
        let rep = k
            .solve(
                &mut rhs,
                Refinement {
                    min_steps: 1,
                    max_steps: 5,
                    residual_ratio_max: 1e-14,
                },
            )
            .unwrap();
        assert!(rep.residual_ratio < 1e-14);
        assert!(
            (rhs[0] - 0.5).abs() < 1e-14
                && (rhs[1] - 0.5).abs() < 1e-14
                && (rhs[2] + 0.5).abs() < 1e-14
        );
    }

    #[test]
    fn assembly_gives_the_bits_of_adding_the_entries_one_by_one() {
        // A chain long enough for the parallel gather, with repeated Hessian entries (summed
        // in a slot) and values of mixed signs and magnitudes, so that the order of the sums
        // shows in the last bits.
        let n = 20_000;
        let m = n - 1;
        let mut hessian = Vec::new();
        for i in 0..n {
            hessian.push((i, i));
            if i > 0 {
                hessian.push((i, i - 1));
                hessian.push((i - 1, i));
            }
            hessian.push((i, i));
        }
        let jacobian: Vec<_> = (0..m).flat_map(|r| [(r, r), (r, r + 1)]).collect();
        let value =
            |k: usize, salt: f64| ((k as f64 + salt) * 0.7).sin() * 10f64.powi(k as i32 % 7 - 3);
        let hess: Vec<f64> = (0..hessian.len()).map(|k| value(k, 0.1)).collect();
        let jac: Vec<f64> = (0..jacobian.len()).map(|k| value(k, 0.2)).collect();
        let diag: Vec<f64> = (0..n).map(|k| value(k, 0.3)).collect();
        let (delta_w, delta_c) = (1.0 / 3.0, 1e-8 / 7.0);
        let values_with = |diagonal, delta_w, delta_c| KktValues {
            hessian: &hess,
            diagonal,
            jacobian: &jac,
            delta_w,
            delta_c,
            low_rank: None,
        };
        let mut k = KktSystem::new(
            &KktShape {
                n,
                m,
                hessian: &hessian,
                jacobian: &jacobian,
                low_rank: 0,
            },
            &KktOptions::default(),
        )
        .unwrap();
        assert!(k.pattern.nnz() > GATHER_CHUNK);
        k.assemble(&values_with(&diag, delta_w, delta_c)).unwrap();
        // The reference: each entry added into its slot, in the order they are listed.
        let (pattern, values) = k.matrix();
        let (pattern, values) = (pattern.clone(), values.to_vec());
        let slot = |r: usize, c: usize| {
            let (i, j) = (r.min(c), r.max(c));
            let col = &pattern.row_idx[pattern.col_ptr[j]..pattern.col_ptr[j + 1]];
            pattern.col_ptr[j] + col.binary_search(&i).unwrap()
        };
        let reference = |diag: &[f64], delta_w: f64, delta_c: f64| {
            let mut expected = vec![0.0; pattern.nnz()];
            for i in 0..n {
                expected[slot(i, i)] += diag[i] + delta_w;
            }
            for i in 0..m {
                expected[slot(n + i, n + i)] -= delta_c;
            }
            for (&(r, c), &v) in hessian.iter().zip(&hess) {
                expected[slot(r, c)] += v;
            }
            for (&(r, c), &v) in jacobian.iter().zip(&jac) {
                expected[slot(n + r, c)] += v;
            }
            expected
        };
        let expected = reference(&diag, delta_w, delta_c);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&values), bits(&expected));
        let max_abs = expected.iter().fold(0.0_f64, |a, x| a.max(x.abs()));
        assert_eq!(k.max_abs, Some(max_abs));
        // An inertia correction's next attempt: the diagonal slots alone, the same bits, and
        // the largest magnitude found again (here on the diagonal) when a residual needs it.
        let diag: Vec<f64> = diag.iter().map(|d| d * 1e3).collect();
        let (delta_w, delta_c) = (7.0 / 3.0, 1e-6 / 3.0);
        k.assemble_diagonal(&values_with(&diag, delta_w, delta_c))
            .unwrap();
        assert_eq!(k.max_abs, None);
        let expected = reference(&diag, delta_w, delta_c);
        assert_eq!(bits(&k.values), bits(&expected));
        let max_abs = expected.iter().fold(0.0_f64, |a, x| a.max(x.abs()));
        assert!(max_abs > 1e3);
        assert_eq!(k.max_abs(), max_abs);
    }

    /// Two variables, two constraints and their slack pairs `p, n` (restoration's form): the
    /// analysed two-variable system with the pairs condensed gives the inertia and the
    /// solutions (refined or not) of the full six-variable system.
    #[test]
    fn condensed_slack_pairs_give_the_full_systems_solution_and_inertia() {
        let hessian = [(0, 0), (1, 0), (1, 1)];
        let own = [(0, 0), (0, 1), (1, 1)];
        let appended = [(0, 2), (0, 3), (1, 5), (1, 4)];
        let jacobian: Vec<_> = own.iter().chain(&appended).copied().collect();
        let refine = Refinement {
            min_steps: 0,
            max_steps: 5,
            residual_ratio_max: 1e-15,
        };
        let (amd, faer) = (&Ordering::Amd, LinearSolver::Faer);
        // A convex Hessian (the right inertia) and an indefinite one.
        for h in [[2.0, 0.5, 1.0], [-3.0, 0.5, 1.0]] {
            let values = KktValues {
                hessian: &h,
                diagonal: &[0.1, 0.2, 3.0, 0.5, 2.0, 0.25],
                jacobian: &[1.0, 2.0, -0.5, -1.0, 1.0, 1.0, -1.0],
                delta_w: 0.01,
                delta_c: 0.0,
                low_rank: None,
            };
            let rhs: Vec<f64> = (0..8).map(|i| (0.7 * i as f64 + 0.3).sin()).collect();
            let full = KktSystem::new(
                &KktShape {
                    n: 6,
                    m: 2,
                    hessian: &hessian,
                    jacobian: &jacobian,
                    low_rank: 0,
                },
                &KktOptions {
                    ordering: amd.clone(),
                    linear_solver: faer,
                    ..KktOptions::default()
                },
            )
            .unwrap();
            let mut cond = KktSystem::new(
                &KktShape {
                    n: 2,
                    m: 2,
                    hessian: &hessian,
                    jacobian: &own,
                    low_rank: 0,
                },
                &KktOptions {
                    ordering: amd.clone(),
                    linear_solver: faer,
                    ..KktOptions::default()
                },
            )
            .unwrap();
            cond.condense_appended(&appended, 4).unwrap();
            assert_eq!((cond.dim(), cond.matrix().0.n), (8, 4));
            assert_eq!(cond.expected_inertia(), full.expected_inertia());
            let mut out = Vec::new();
            for mut k in [full, cond] {
                k.assemble(&values).unwrap();
                let inertia = k.factor().unwrap();
                let mut x = rhs.clone();
                k.solve(&mut x, refine).unwrap();
                let mut y = rhs.clone();
                k.solve_unrefined(&mut y).unwrap();
                // Refining the unrefined solution from a perturbed start.
                let mut z: Vec<f64> = y.iter().map(|v| v * (1.0 + 1e-6)).collect();
                k.improve(&rhs, &mut z, refine).unwrap();
                out.push((inertia == k.expected_inertia(), inertia, x, y, z));
            }
            let (a, b) = (&out[0], &out[1]);
            assert_eq!(a.0, h[0] > 0.0);
            assert_eq!(a.1, b.1);
            for (u, v) in [(&a.2, &b.2), (&a.3, &b.3), (&a.4, &b.4)] {
                for (p, q) in u.iter().zip(v.iter()) {
                    assert!(
                        (p - q).abs() <= 1e-12 * (1.0 + p.abs()),
                        "{u:?} against {v:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn condensing_needs_one_jacobian_entry_per_appended_variable() {
        let (amd, faer) = (&Ordering::Amd, LinearSolver::Faer);
        let mut k = KktSystem::new(
            &KktShape {
                n: 2,
                m: 2,
                hessian: &[(0, 0)],
                jacobian: &[(0, 0), (1, 1)],
                low_rank: 0,
            },
            &KktOptions {
                ordering: amd.clone(),
                linear_solver: faer,
                ..KktOptions::default()
            },
        )
        .unwrap();
        assert!(k.condense_appended(&[(0, 2), (1, 3)], 2).is_ok());
        for appended in [
            &[(0, 2)][..],
            &[(0, 2), (1, 2)][..],
            &[(0, 1), (1, 3)][..],
            &[(2, 2), (1, 3)][..],
        ] {
            let err = k.condense_appended(appended, 2).unwrap_err();
            assert!(matches!(err, LinsolveError::InvalidPattern(_)), "{err}");
        }
        k.drop_condensed();
        assert_eq!(k.dim(), 4);
    }

    #[test]
    fn low_rank_block_has_the_schur_inertia() {
        // n = 2, no constraints, r = 2: V = I, K = diag(1, -1) gives B = sigma I - V K^-1 V^T.
        let mut k = KktSystem::new(
            &KktShape {
                n: 2,
                m: 0,
                hessian: &[],
                jacobian: &[],
                low_rank: 2,
            },
            &KktOptions::default(),
        )
        .unwrap();
        let v = [1.0, 0.0, 0.0, 1.0];
        let km = [2.0, 0.0, 0.0, -1.0];
        k.assemble(&KktValues {
            hessian: &[],
            diagonal: &[3.0, 3.0],
            jacobian: &[],
            delta_w: 0.0,
            delta_c: 0.0,
            low_rank: Some((&v, &km)),
        })
        .unwrap();
        assert_eq!(k.factor().unwrap(), k.expected_inertia());
        // B = diag(3 - 1/2, 3 + 1): B x = (2.5, 4) gives x = (1, 1).
        let mut rhs = vec![2.5, 4.0, 0.0, 0.0];
        k.solve(
            &mut rhs,
            Refinement {
                min_steps: 1,
                max_steps: 5,
                residual_ratio_max: 1e-14,
            },
        )
        .unwrap();
        assert!((rhs[0] - 1.0).abs() < 1e-12 && (rhs[1] - 1.0).abs() < 1e-12);
    }

    /// The band's early stop: only with `delta_c > 0`, only on a matrix with more negative
    /// eigenvalues than constraints, and never solving after it.
    #[test]
    fn the_band_stops_early_only_on_more_negative_eigenvalues_than_constraints() {
        // A scalar trajectory: variables x_k (2k), u_k (2k + 1) and x_N (2N), the defects
        // x_{k+1} - x_k - u_k / 2 = 0 and x_0 = 0. With the barrier diagonal 0.1 and a Hessian
        // of 1 on every u_k the matrix has the KKT inertia; a curvature of -1e6 on u_j gives
        // the reduced Hessian a negative eigenvalue, one negative eigenvalue too many.
        // The initial state's curvature -1 leaves the inertia alone (x_0 is fixed), but its
        // pivot is negative: no cut before its constraints may count it.
        let chain = |stages: usize, bad: &[usize]| {
            let n = 2 * stages + 1;
            let mut hess: Vec<_> = (0..stages).map(|k| (2 * k + 1, 2 * k + 1)).collect();
            let mut hv: Vec<f64> = (0..stages)
                .map(|k| if bad.contains(&k) { -1e6 } else { 1.0 })
                .collect();
            hess.push((0, 0));
            hv.push(-1.0);
            let mut jac = vec![(stages, 0)];
            let mut jv = vec![1.0];
            for k in 0..stages {
                jac.extend([(k, 2 * k), (k, 2 * k + 1), (k, 2 * k + 2)]);
                jv.extend([-1.0, -0.5, 1.0]);
            }
            (n, stages + 1, hess, hv, jac, jv)
        };
        let mut stops = 0;
        for (stages, bad) in [
            (40, vec![]),
            (40, vec![3]),
            (40, vec![20]),
            (40, vec![36]),
            (12_000, vec![]),
            (12_000, vec![0, 11_999]),
        ] {
            let (n, m, hess, hv, jac, jv) = chain(stages, &bad);
            let diag = vec![0.1; n];
            for delta_c in [1e-8, 0.0] {
                let values = KktValues {
                    hessian: &hv,
                    diagonal: &diag,
                    jacobian: &jv,
                    delta_w: 0.0,
                    delta_c,
                    low_rank: None,
                };
                let mut inertia = [Inertia::default(); 2];
                for (t, solver) in [LinearSolver::Faer, LinearSolver::Banded]
                    .into_iter()
                    .enumerate()
                {
                    let mut k = KktSystem::new(
                        &KktShape {
                            n,
                            m,
                            hessian: &hess,
                            jacobian: &jac,
                            low_rank: 0,
                        },
                        &KktOptions {
                            linear_solver: solver,
                            ..KktOptions::default()
                        },
                    )
                    .expect("analysis");
                    assert_eq!(k.linear_solver(), solver);
                    k.assemble(&values).expect("assembly");
                    inertia[t] = k.factor().expect("factor");
                    let i = inertia[t];
                    let complete = i.zero == 0 && i.positive + i.negative == n + m;
                    // Only a complete factorisation solves.
                    let mut rhs = vec![1.0; n + m];
                    assert_eq!(k.solve_unrefined(&mut rhs).is_ok(), complete, "{i:?}");
                }
                let [faer, band] = inertia;
                let early = band.zero == 0 && band.positive + band.negative < n + m;
                if delta_c == 0.0 {
                    // Nothing is watched: the band runs to its end or to a zero pivot (the
                    // constraint rows' zero diagonal, as faer's without pivoting).
                    assert!(!early, "{stages} {bad:?}: {band:?}");
                    continue;
                }
                let expected = Inertia {
                    positive: n,
                    negative: m,
                    zero: 0,
                };
                assert_eq!(
                    faer == expected,
                    bad.is_empty(),
                    "{stages} {bad:?}: {faer:?}"
                );
                if early {
                    // Only on a matrix with more negative eigenvalues than constraints.
                    assert!(faer.negative > m, "{band:?} {faer:?}");
                    stops += 1;
                    if stages == 12_000 {
                        // Each segment meets a bad stage at its start.
                        assert!(band.positive + band.negative < (n + m) / 4, "{band:?}");
                        // A value the stopped elimination never loaded is still found.
                        let mut hv = hv.clone();
                        hv[stages / 2] = f64::NAN;
                        let mut k = KktSystem::new(
                            &KktShape {
                                n,
                                m,
                                hessian: &hess,
                                jacobian: &jac,
                                low_rank: 0,
                            },
                            &KktOptions {
                                linear_solver: LinearSolver::Banded,
                                ..KktOptions::default()
                            },
                        )
                        .expect("analysis");
                        k.assemble(&KktValues {
                            hessian: &hv,
                            ..values
                        })
                        .expect("assembly");
                        assert!(matches!(k.factor(), Err(LinsolveError::NonFinite { .. })));
                    }
                } else {
                    assert_eq!(band, faer, "{stages} {bad:?}");
                }
            }
        }
        // The two-segment case and at least two of the three short ones.
        assert!(stops >= 3, "{stops} early stops");
    }
}
