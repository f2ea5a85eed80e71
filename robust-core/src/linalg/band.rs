//! A blocked band `L D L^T` with a dense border: the KKT factorisation that keeps the stage
//! structure of a trajectory problem and eliminates the shared gain `W` last.
//!
//! In: a [`SymmetricPattern`] and an [`Ordering`], then values in the pattern's order.
//! Out: the inertia from the signs of `D` (no pivoting, like
//! [`FaerLdlt`](super::faer::FaerLdlt), so the solver's inertia correction is unchanged) and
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
//!
//! **Two segments.** A band of 20,000 rows or more is eliminated from both ends at once, on
//! two threads (a twisted factorisation): the top segment takes band positions `0..p` forward
//! (`p = nb / 2`), the bottom segment positions `q..nb` backward, each with its own pieces as
//! above, and the `q - p` rows the top's last column reaches (the separator, about a bandwidth)
//! join the border. The separator and border block then receives both segments' Schur
//! complements and is factored last. The bottom segment is the band of the reversed order, so
//! it has no more fill than the top. Its first pivot is the single sweep's last row, taken
//! before its neighbours: on a KKT matrix whose order ends at a constraint of one variable (the
//! trajectory problems' initial state) that pivot is `-delta_c`, just as the single sweep's
//! first row at the other end (the terminal state's constraint) is: the reason the solver
//! regularises the constraints in every factorisation (`Settings::perturb_always_cd`). The
//! split depends only on the matrix, never on the number of threads: one thread gives the same
//! bits as two. Below 20,000 band rows one sweep eliminates the whole band.
//!
//! **Early stop.** Told which rows form a negative diagonal block (a KKT system's constraint
//! rows while `delta_c > 0`: [`BandLdlt::watch_negative_rows`]), each segment compares its
//! negative pivots with the constraint rows it has eliminated at every cut that closes a
//! stage, and stops both segments as soon as there are more: the matrix then has more
//! negative eigenvalues than constraints, which is all an inertia correction needs to know
//! to try a larger `delta_w`.

use std::sync::atomic::AtomicBool;
use std::sync::atomic::Ordering::Relaxed;

use super::factor::{Inertia, LinsolveError, SymmetricFactorization};
use super::ordering::{Ordering, band_ordering, check_permutation};
use super::pattern::{SymmetricPattern, non_finite};
use super::vector::all_finite;

/// More border rows than this and the dense border block costs more than it saves.
const MAX_BORDER: usize = 256;

/// The factor may hold at most this many times the entries of the matrix (plus its dimension);
/// beyond that the band is not a band and the general sparse path is the better choice.
const MAX_FILL: usize = 12;

/// Band rows from which the factorisation runs in two segments, one per thread (below, one
/// segment: the second thread would cost more than it saves).
pub const SPLIT_MIN_ROWS: usize = 20_000;

/// A separator wider than this and the two-segment split is not used.
const MAX_SEPARATOR: usize = 64;

/// Columns a segment loads from the values at a time, just ahead of their elimination, so
/// that a factorisation that stops early loads only what it reached (one that runs to the
/// end takes the time of a load of everything first).
const LOAD_COLUMNS: usize = 256;

/// Band `L D L^T` with a dense border, without pivoting.
#[derive(Debug, Clone)]
pub struct BandLdlt {
    n: usize,
    /// Rows in the band (the border is `n - nb` rows, eliminated last).
    nb: usize,
    /// Rows in the border.
    nbord: usize,
    /// `perm[k]`: the original index at band position `k` (the border at `nb..n`).
    perm: Vec<usize>,
    /// The pattern's column starts (to name the column of a bad value).
    col_ptr: Vec<usize>,
    /// The segment that starts at band position 0 and runs forward (the whole band when the
    /// factorisation is not split).
    top: Segment,
    /// The segment that starts at the last band position and runs backward (empty when not
    /// split): its local row `t` is band position `nb - 1 - t`.
    bottom: Segment,
    /// Rows between the two segments' eliminated rows: the last rows of both segments,
    /// eliminated with the border.
    sep: usize,
    /// Entries of the pattern (the values a factorisation takes).
    slots: usize,
    /// Both segments' pieces, the top's first.
    store: Vec<f64>,
    /// The separator and border block, `(sep + nbord)^2` row-major (lower triangle): the sum
    /// of both segments' Schur complements, factored last as a small dense matrix.
    schur: Vec<f64>,
    /// The right-hand side of each segment in its local order, the top's first.
    work: Vec<f64>,
    /// The right-hand side of the separator and border, then the bottom segment's
    /// contribution to the border.
    work_tail: Vec<f64>,
    /// Band rows from which the factorisation is split in two segments.
    split_min_rows: usize,
    /// Per segment, the cuts at which the count of negative pivots is checked (see
    /// [`BandLdlt::watch_negative_rows`]): `(columns eliminated, most negative pivots)`.
    checks: [Vec<(u32, u32)>; 2],
    /// Whether the next factorisations check them.
    watching: bool,
    factored: bool,
}

impl Default for BandLdlt {
    fn default() -> Self {
        Self {
            n: 0,
            nb: 0,
            nbord: 0,
            perm: Vec::new(),
            col_ptr: Vec::new(),
            top: Segment::default(),
            bottom: Segment::default(),
            sep: 0,
            slots: 0,
            store: Vec::new(),
            schur: Vec::new(),
            work: Vec::new(),
            work_tail: Vec::new(),
            split_min_rows: SPLIT_MIN_ROWS,
            checks: [Vec::new(), Vec::new()],
            watching: false,
            factored: false,
        }
    }
}

/// One band segment: `len` rows in its own order, of which the first `elim` are eliminated;
/// the others (the separator) keep this segment's part of their Schur complement.
///
/// Its piece of the store holds the band columns (`1 + last[k] - k` values each, the pivot
/// first), the border (`nbord` values per column: `L_{nb+r,k}` at `band_len + k * nbord + r`)
/// and an `nbord x nbord` block (row-major lower triangle) that receives the border's Schur
/// complement.
#[derive(Debug, Clone, Default)]
struct Segment {
    len: usize,
    elim: usize,
    /// Start of local band column `k` in the band piece (its pivot), length `len + 1`.
    start: Vec<usize>,
    /// Where this segment's piece begins in the store.
    offset: usize,
    /// Entries of the band piece.
    band_len: usize,
    /// `(slot, index in the piece)` for every slot of the pattern that lands in this piece, by
    /// index: the band's columns, then their border values, then the border block. Each
    /// segment loads its own piece, on its own thread.
    scatter: Vec<(u32, u32)>,
    /// Per chunk of [`LOAD_COLUMNS`] columns, and one past the last: where the chunk's band
    /// entries begin in `scatter`, and where its border values do.
    band_cut: Vec<u32>,
    border_cut: Vec<u32>,
}

/// Where an entry of the matrix lands in its segment's piece.
#[derive(Debug, Clone, Copy)]
enum Place {
    /// In the band, at this local column.
    Band(usize),
    /// Among the border values of this local column.
    Border(usize),
    /// In the border block.
    Dense,
}

/// How a segment's elimination ended.
#[derive(Debug, Clone, Copy)]
enum SegmentEnd {
    /// All its columns eliminated, with the signs of their pivots.
    Done(Inertia),
    /// At a zero (or non-finite) pivot.
    ZeroPivot,
    /// At a value of the matrix that is not finite, found as its chunk was loaded.
    NonFinite,
    /// At a check that showed too many negative pivots, or on the other segment's signal;
    /// the signs of the pivots taken.
    Stopped(Inertia),
}

impl SegmentEnd {
    /// The signs of the pivots taken (none at a zero pivot or a value that is not finite).
    fn pivots(self) -> Inertia {
        match self {
            Self::Done(i) | Self::Stopped(i) => i,
            Self::ZeroPivot | Self::NonFinite => Inertia::default(),
        }
    }
}

impl Segment {
    /// A segment of `len` rows, the first `elim` eliminated, whose column `k` reaches down to
    /// local row `last[k]` (non-decreasing), with its piece at `offset`.
    fn new(last: &[usize], elim: usize, offset: usize) -> Self {
        let mut start = Vec::with_capacity(last.len() + 1);
        start.push(0usize);
        for (k, &l) in last.iter().enumerate() {
            start.push(start[k] + 1 + (l - k));
        }
        Self {
            len: last.len(),
            elim,
            band_len: start[last.len()],
            start,
            offset,
            ..Self::default()
        }
    }

    /// Chunks of [`LOAD_COLUMNS`] columns.
    fn chunks(&self) -> usize {
        self.len.div_ceil(LOAD_COLUMNS)
    }

    /// The load group of a slot of this piece: chunk `c` of the band columns is group `c`,
    /// chunk `c` of their border values group `chunks + c`, the border block group
    /// `2 chunks` (the order of the piece).
    fn group(&self, place: Place) -> u32 {
        let chunks = self.chunks();
        (match place {
            Place::Band(col) => col / LOAD_COLUMNS,
            Place::Border(col) => chunks + col / LOAD_COLUMNS,
            Place::Dense => 2 * chunks,
        }) as u32
    }

    /// Takes the slots of this segment's piece, `(slot, index in the piece)` in slot order,
    /// with the load group of each ([`Self::group`]), and orders them by group, slot order
    /// kept within each (a counting sort).
    fn attach(&mut self, scatter: Vec<(u32, u32)>, groups: &[u32]) {
        let chunks = self.chunks();
        let mut first = vec![0u32; 2 * chunks + 2];
        for &g in groups {
            first[g as usize + 1] += 1;
        }
        for g in 1..first.len() {
            first[g] += first[g - 1];
        }
        let mut next = first.clone();
        let mut ordered = vec![(0, 0); scatter.len()];
        for (&e, &g) in scatter.iter().zip(groups) {
            let at = &mut next[g as usize];
            ordered[*at as usize] = e;
            *at += 1;
        }
        self.band_cut = first[..=chunks].to_vec();
        self.border_cut = first[chunks..=2 * chunks].to_vec();
        self.scatter = ordered;
    }

    /// Writes chunk `j` of the columns from `values` into `band` and `border` (this segment's
    /// pieces of them), zeros where no slot lands; false if a value is not finite.
    fn load_columns(
        &self,
        band: &mut [f64],
        border: &mut [f64],
        nd: usize,
        values: &[f64],
        j: usize,
    ) -> bool {
        let (c0, c1) = (j * LOAD_COLUMNS, ((j + 1) * LOAD_COLUMNS).min(self.len));
        band[self.start[c0]..self.start[c1]].fill(0.0);
        border[c0 * nd..c1 * nd].fill(0.0);
        let slots = |cut: &[u32]| &self.scatter[cut[j] as usize..cut[j + 1] as usize];
        // Both loads run: a value that is not finite ends the factorisation either way.
        let band_finite = scatter_into(band, 0, slots(&self.band_cut), values);
        scatter_into(border, self.band_len, slots(&self.border_cut), values) && band_finite
    }

    /// Writes the border block from `values` into `dense` (zeros where no slot lands); false
    /// if a value is not finite.
    fn load_dense(&self, dense: &mut [f64], nd: usize, values: &[f64]) -> bool {
        dense.fill(0.0);
        let first = self.border_cut.last().map_or(0, |&c| c as usize);
        let base = self.band_len + self.len * nd;
        scatter_into(dense, base, &self.scatter[first..], values)
    }

    /// Entries of this segment's piece of the store (none for an empty segment).
    fn store_len(&self, nd: usize) -> usize {
        if self.len == 0 {
            0
        } else {
            self.band_len + self.len * nd + nd * nd
        }
    }

    /// Index in the store of the band entry at local `(row, col)`, `row >= col`.
    fn band_at(&self, row: usize, col: usize) -> usize {
        self.offset + self.start[col] + (row - col)
    }

    /// Index in the store of border row `r` at local column `col`.
    fn border_at(&self, nd: usize, col: usize, r: usize) -> usize {
        self.offset + self.band_len + col * nd + r
    }

    /// The band entry at local `(row, col)` of `piece` (this segment's store), zero outside
    /// the envelope.
    fn band_value(&self, piece: &[f64], row: usize, col: usize) -> f64 {
        if row - col < self.start[col + 1] - self.start[col] {
            piece[self.start[col] + (row - col)]
        } else {
            0.0
        }
    }

    /// Loads `values` into `piece` (this segment's store) and eliminates its first `elim`
    /// columns in place: the right-looking band kernel, each chunk of columns loaded just
    /// before the elimination reaches it. After `checks[i].0` columns, more than
    /// `checks[i].1` negative pivots, or `stop` raised by the other segment, stop it (raising
    /// `stop`); the columns not reached are then not loaded.
    fn factor(
        &self,
        piece: &mut [f64],
        values: &[f64],
        nd: usize,
        checks: &[(u32, u32)],
        stop: &AtomicBool,
    ) -> SegmentEnd {
        let (band, tail) = piece.split_at_mut(self.band_len);
        let (border, dense) = tail.split_at_mut(self.len * nd);
        if !self.load_dense(dense, nd, values) {
            stop.store(true, Relaxed);
            return SegmentEnd::NonFinite;
        }
        // Columns loaded so far (whole chunks, the last one shorter).
        let mut loaded = 0;
        let mut load_through = |band: &mut [f64], border: &mut [f64], column: usize| {
            while loaded <= column.min(self.len - 1) {
                if !self.load_columns(band, border, nd, values, loaded / LOAD_COLUMNS) {
                    stop.store(true, Relaxed);
                    return false;
                }
                loaded = (loaded + LOAD_COLUMNS).min(self.len);
            }
            true
        };
        let mut inertia = Inertia::default();
        let mut checks = checks.iter().peekable();
        for k0 in (0..self.elim).step_by(LOAD_COLUMNS) {
            let k1 = (k0 + LOAD_COLUMNS).min(self.elim);
            // Each column updates the next few, as far as the chunk's last one reaches: they
            // must hold their values first.
            let reach = (k1 - 1) + (self.start[k1] - self.start[k1 - 1] - 1);
            if !load_through(band, border, reach) {
                return SegmentEnd::NonFinite;
            }
            for k in k0..k1 {
                let s = self.start[k];
                let e = self.start[k + 1];
                let w = e - s - 1;
                // Column k and everything after it, so the updates borrow both at once.
                let (head, rest) = band.split_at_mut(e);
                let col = &mut head[s..];
                let d = col[0];
                if d == 0.0 || !d.is_finite() {
                    // The factorisation stops at a zero pivot, as the faer path does.
                    stop.store(true, Relaxed);
                    return SegmentEnd::ZeroPivot;
                }
                count(&mut inertia, d);
                let inv = 1.0 / d;
                let (bhead, brest) = border.split_at_mut((k + 1) * nd);
                let bk = &mut bhead[k * nd..];
                let below = &self.start[k + 1..=k + w];
                // Each width of the few a band has gets its own unrolled copy of the update.
                match w {
                    1 => update_below(1, col, below, e, inv, rest, bk, brest),
                    2 => update_below(2, col, below, e, inv, rest, bk, brest),
                    3 => update_below(3, col, below, e, inv, rest, bk, brest),
                    4 => update_below(4, col, below, e, inv, rest, bk, brest),
                    5 => update_below(5, col, below, e, inv, rest, bk, brest),
                    6 => update_below(6, col, below, e, inv, rest, bk, brest),
                    7 => update_below(7, col, below, e, inv, rest, bk, brest),
                    8 => update_below(8, col, below, e, inv, rest, bk, brest),
                    _ => update_below(w, col, below, e, inv, rest, bk, brest),
                }
                for r in 0..nd {
                    let lr = bk[r] * inv;
                    sub_scaled(&mut dense[r * nd..r * nd + r + 1], lr, bk);
                }
                scale(&mut col[1..], inv);
                scale(bk, inv);
                if let Some(&&(cut, most)) = checks.peek()
                    && cut as usize == k + 1
                {
                    checks.next();
                    if inertia.negative > most as usize || stop.load(Relaxed) {
                        stop.store(true, Relaxed);
                        return SegmentEnd::Stopped(inertia);
                    }
                }
            }
        }
        // The separator's columns, which keep this segment's part of their Schur complement.
        if self.len > 0 && !load_through(band, border, self.len - 1) {
            return SegmentEnd::NonFinite;
        }
        SegmentEnd::Done(inertia)
    }

    /// Forward substitution over the eliminated columns: `y` is the segment's right-hand side
    /// in local order, `yd` receives the border's part.
    ///
    /// Row by row (each row's entries sit in the few band columns to its left), so that every
    /// value is summed in registers and written once.
    fn forward(&self, piece: &[f64], nd: usize, y: &mut [f64], yd: &mut [f64]) {
        let (band, border) = piece.split_at(self.band_len);
        let start = &self.start;
        // The border's sums `sum_k L_{nb+r,k} y_k`, in the same pass: row k's `y` is final
        // once row k is done, and these independent sums fill the row chain's latency.
        let mut sums = [0.0; MAX_BORDER];
        let sums = &mut sums[..nd];
        let mut add_border = |k: usize, yk: f64| {
            for (s, l) in sums.iter_mut().zip(&border[k * nd..(k + 1) * nd]) {
                *s += l * yk;
            }
        };
        if self.elim > 0 {
            add_border(0, y[0]);
        }
        // The first column whose envelope reaches row k (non-decreasing in k).
        let mut first = 0;
        for k in 1..self.len {
            while start[first + 1] - start[first] <= k - first {
                first += 1;
            }
            let mut sum = 0.0;
            for j in first..k.min(self.elim) {
                sum += band[start[j] + (k - j)] * y[j];
            }
            y[k] -= sum;
            if k < self.elim {
                add_border(k, y[k]);
            }
        }
        for (v, s) in yd.iter_mut().zip(sums.iter()) {
            *v -= s;
        }
    }

    /// The diagonal and backward substitution over the eliminated columns, with the
    /// separator's rows of `y` and the border's solution `xd` known.
    ///
    /// Each row's division by its pivot depends on nothing the substitution computes, so in
    /// this pass it overlaps the chain of the substitution instead of costing one of its own.
    fn backward(&self, piece: &[f64], nd: usize, y: &mut [f64], xd: &[f64]) {
        let (band, border) = piece.split_at(self.band_len);
        let start = &self.start;
        for k in (0..self.elim).rev() {
            let (s, e) = (start[k], start[k + 1]);
            let below = dot(&y[k + 1..k + (e - s)], &band[s + 1..e]);
            let border = dot(xd, &border[k * nd..(k + 1) * nd]);
            y[k] = y[k] / band[s] - (below + border);
        }
    }
}

impl BandLdlt {
    /// An empty factorisation; call [`SymmetricFactorization::analyze`] first.
    pub fn new() -> Self {
        Self::default()
    }

    /// A factorisation that splits its band in two segments from `rows` band rows (the default
    /// is 20,000), for tests of the split on small matrices.
    #[cfg(test)]
    fn with_split_min_rows(rows: usize) -> Self {
        Self {
            split_min_rows: rows,
            ..Self::default()
        }
    }

    /// The elimination order of the last analysis: `perm[k]` is the row at band position `k`
    /// (the border rows last). With two segments the bottom one eliminates its positions from
    /// the last band position backwards.
    pub fn permutation(&self) -> &[usize] {
        &self.perm
    }

    /// Marks the rows `negative(i)` of the last analysed `pattern` as a block whose only
    /// entries among themselves are its diagonal, and prepares the factorisations to stop as
    /// soon as their pivots show that the matrix has more negative eigenvalues than marked
    /// rows, whenever [`Self::set_watching`] says the marked diagonal values are negative.
    /// Prepares nothing when two marked rows share an entry (the argument needs a diagonal).
    ///
    /// Why that is sound: with `K = [H J^T; J D]`, `D` the marked rows' negative diagonal,
    /// `K` has `m + neg(M)` negative eigenvalues, `M = H + J^T |D|^-1 J` (Haynsworth). At a
    /// cut where every marked row with an entry in an eliminated unmarked column is itself
    /// eliminated, the eliminated block `B` has `m_B + neg(M_B)` negative pivots, and `M_B` is
    /// a principal submatrix of `M` (the rows left out have no entry in its columns). More
    /// than `m_B` negative pivots there mean `neg(M) >= neg(M_B) > 0`: the inertia of a KKT
    /// matrix that needs a larger `delta_w`, known before the rest is factored.
    pub fn watch_negative_rows(
        &mut self,
        pattern: &SymmetricPattern,
        negative: impl Fn(usize) -> bool,
    ) {
        self.checks = [Vec::new(), Vec::new()];
        self.watching = false;
        let (n, nb) = (self.n, self.nb);
        if pattern.n != n {
            return;
        }
        let mut position = vec![0usize; n];
        for (k, &i) in self.perm.iter().enumerate() {
            position[i] = k;
        }
        let (top_elim, bottom_elim) = (self.top.elim, self.bottom.elim);
        // The local column of band position `b` in a segment, if that segment eliminates it.
        let local = |side: usize, b: usize| {
            if side == 0 {
                (b < top_elim).then_some(b)
            } else {
                (b < nb && b >= nb - bottom_elim).then(|| nb - 1 - b)
            }
        };
        // Per segment and unmarked column, the last column at which the marked rows it
        // touches are all eliminated (`usize::MAX`: never, one is elsewhere).
        let mut reach = [vec![0usize; top_elim], vec![0usize; bottom_elim]];
        for j in 0..n {
            for &i in &pattern.row_idx[pattern.col_ptr[j]..pattern.col_ptr[j + 1]] {
                let (mi, mj) = (negative(i), negative(j));
                if i == j || mi == mj {
                    if i != j && mi {
                        return;
                    }
                    continue;
                }
                let (var, row) = if mi { (j, i) } else { (i, j) };
                let (bv, br) = (position[var], position[row]);
                for (side, reach) in reach.iter_mut().enumerate() {
                    if let Some(t) = local(side, bv) {
                        let r = local(side, br).unwrap_or(usize::MAX);
                        reach[t] = reach[t].max(r);
                    }
                }
            }
        }
        for (side, reach) in reach.iter().enumerate() {
            let (mut furthest, mut marked) = (0usize, 0u32);
            let checks = &mut self.checks[side];
            for (t, &r) in reach.iter().enumerate() {
                let b = if side == 0 { t } else { nb - 1 - t };
                if negative(self.perm[b]) {
                    marked += 1;
                } else {
                    furthest = furthest.max(r);
                }
                // The cut after t + 1 columns: every marked row they touch is among them.
                // None after the last column (a stop there would save nothing, and a
                // stopped factorisation always shows fewer pivots than rows).
                if furthest <= t && t + 1 < reach.len() {
                    // Both fit in 32 bits (a band of at most u32::MAX entries).
                    checks.push(((t + 1) as u32, marked));
                }
            }
        }
    }

    /// Whether the next factorisations stop early at the cuts of
    /// [`Self::watch_negative_rows`]: only while the marked rows' diagonal values are
    /// negative, which the caller knows and the argument needs.
    pub fn set_watching(&mut self, on: bool) {
        self.watching = on;
    }

    /// Number of dense rows eliminated last.
    pub fn border(&self) -> usize {
        self.nbord
    }

    /// Number of band segments factored in parallel: 2 on long bands, else 1.
    pub fn segments(&self) -> usize {
        1 + usize::from(self.bottom.len > 0)
    }

    /// The largest number of subdiagonal entries of a band column.
    pub fn bandwidth(&self) -> usize {
        [&self.top, &self.bottom]
            .iter()
            .flat_map(|s| s.start.windows(2).map(|w| w[1] - w[0] - 1))
            .max()
            .unwrap_or(0)
    }
}

/// Writes `values[slot]` to `dst[at - base]` for every `(slot, at)` of `slots`; false if a
/// value is not finite.
fn scatter_into(dst: &mut [f64], base: usize, slots: &[(u32, u32)], values: &[f64]) -> bool {
    let mut finite = true;
    for &(slot, at) in slots {
        let v = values[slot as usize];
        finite &= v.is_finite();
        dst[at as usize - base] = v;
    }
    finite
}

/// Runs `top` and `bottom`, one per segment, on two threads when the band is split, else in
/// turn (the bottom segment is then empty and its work nothing).
fn per_segment<A: Send, B: Send>(
    split: bool,
    top: impl FnOnce() -> A + Send,
    bottom: impl FnOnce() -> B + Send,
) -> (A, B) {
    if split {
        rayon::join(top, bottom)
    } else {
        (top(), bottom())
    }
}

/// The lowest row of each of the `len` columns, from `(row, col)` pairs in local order
/// (`row >= col`), made non-decreasing: the envelope of the fill.
fn envelope(len: usize, entries: impl Iterator<Item = (usize, usize)>) -> Vec<usize> {
    let mut last: Vec<usize> = (0..len).collect();
    for (row, col) in entries {
        last[col] = last[col].max(row);
    }
    for k in 1..len {
        last[k] = last[k].max(last[k - 1]);
    }
    last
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

/// The update of the band below pivot column `col` (width `w`, `col[0]` the pivot, `1 / pivot`
/// in `inv`) and of the border values of those columns: column `k + j` loses
/// `l_j * col[j..=w]` in its first `w - j + 1` rows (`l_j = col[j] * inv`), its border values
/// `l_j * bk`. `below[j - 1]` is where column `k + j` starts, `e` where `rest` does.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn update_below(
    w: usize,
    col: &[f64],
    below: &[usize],
    e: usize,
    inv: f64,
    rest: &mut [f64],
    bk: &[f64],
    brest: &mut [f64],
) {
    let nd = bk.len();
    for j in 1..=w {
        let cj = col[j];
        // Structural zeros inside the envelope are common in a KKT band.
        if cj == 0.0 {
            continue;
        }
        let lj = cj * inv;
        let t = below[j - 1] - e;
        sub_scaled(&mut rest[t..t + (w - j + 1)], lj, &col[j..=w]);
        sub_scaled(&mut brest[(j - 1) * nd..j * nd], lj, bk);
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
        // Every entry as (row, col) band positions, row >= col.
        let inverse = &inverse;
        let entries = || {
            (0..n).flat_map(|j| {
                pattern.row_idx[pattern.col_ptr[j]..pattern.col_ptr[j + 1]]
                    .iter()
                    .map(move |&i| {
                        let (a, b) = (inverse[i], inverse[j]);
                        (a.max(b), a.min(b))
                    })
            })
        };
        let band = || entries().filter(move |&(row, _)| row < nb);
        let last = envelope(nb, band());
        // Two segments meeting in the middle: the top eliminates positions 0..p forward, the
        // bottom positions q..nb backward, and the rows p..q that the top's last column reaches
        // (the separator) go with the border.
        let p = nb / 2;
        let q = if nb >= self.split_min_rows.max(2) {
            last[p - 1] + 1
        } else {
            nb
        };
        let (top, bottom, sep) = if q < nb && q - p <= MAX_SEPARATOR {
            // The top's columns before p reach no further than q - 1, and from p on the
            // running maximum is q - 1: the whole band's envelope, clipped.
            let top_last: Vec<usize> = last[..q].iter().map(|&l| l.min(q - 1)).collect();
            let bottom_last = envelope(
                nb - p,
                band()
                    .filter(|&(_, col)| col >= p)
                    .map(|(row, col)| (nb - 1 - col, nb - 1 - row)),
            );
            let top = Segment::new(&top_last, p, 0);
            let bottom = Segment::new(&bottom_last, nb - q, top.store_len(nbord));
            (top, bottom, q - p)
        } else {
            (Segment::new(&last, nb, 0), Segment::default(), 0)
        };
        let tail = sep + nbord;
        let total = top.store_len(nbord) + bottom.store_len(nbord);
        let limit = MAX_FILL.saturating_mul(pattern.nnz() + n);
        if total + tail * tail > limit {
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
        if pattern.nnz() > u32::MAX as usize || total > u32::MAX as usize {
            return Err(LinsolveError::NoBandStructure(format!(
                "{} entries and a factor of {total}: more than 32-bit indices hold",
                pattern.nnz()
            )));
        }
        // Each entry's segment, index in the store and place in its segment's piece.
        let place = entries().map(|(row, col)| {
            if row < nb {
                if row < top.len {
                    (0, top.band_at(row, col), Place::Band(col))
                } else {
                    let (r, c) = (nb - 1 - col, nb - 1 - row);
                    (1, bottom.band_at(r, c), Place::Band(c))
                }
            } else if col < nb {
                if col < top.len {
                    (0, top.border_at(nbord, col, row - nb), Place::Border(col))
                } else {
                    let c = nb - 1 - col;
                    (1, bottom.border_at(nbord, c, row - nb), Place::Border(c))
                }
            } else {
                let at =
                    top.offset + top.band_len + top.len * nbord + (row - nb) * nbord + (col - nb);
                (0, at, Place::Dense)
            }
        });
        let segments = [&top, &bottom];
        // Room for every slot on either side: pages are only touched as they fill.
        let mut scatter = [0, 1].map(|_| Vec::with_capacity(pattern.nnz()));
        let mut groups = [0, 1].map(|_| Vec::with_capacity(pattern.nnz()));
        for (slot, (side, p, at)) in place.enumerate() {
            let seg = segments[side];
            // Both fit in 32 bits (checked above).
            scatter[side].push((slot as u32, (p - seg.offset) as u32));
            groups[side].push(seg.group(at));
        }
        let [top_scatter, bottom_scatter] = scatter;
        let (mut top, mut bottom) = (top, bottom);
        top.attach(top_scatter, &groups[0]);
        bottom.attach(bottom_scatter, &groups[1]);
        drop(groups);
        self.n = n;
        self.nb = nb;
        self.nbord = nbord;
        self.perm = perm;
        self.col_ptr = pattern.col_ptr.clone();
        self.work = vec![0.0; top.len + bottom.len];
        self.top = top;
        self.bottom = bottom;
        self.sep = sep;
        self.slots = pattern.nnz();
        self.store = vec![0.0; total];
        self.schur = vec![0.0; tail * tail];
        self.work_tail = vec![0.0; tail + nbord];
        self.checks = [Vec::new(), Vec::new()];
        self.watching = false;
        Ok(())
    }

    fn factor(&mut self, values: &[f64]) -> Result<Inertia, LinsolveError> {
        self.factored = false;
        if self.top.start.len() != self.top.len + 1 || self.perm.len() != self.n {
            return Err(LinsolveError::NotFactored);
        }
        if values.len() != self.slots {
            return Err(LinsolveError::WrongLength {
                expected: self.slots,
                got: values.len(),
            });
        }
        let nd = self.nbord;
        let (top, bottom) = (&self.top, &self.bottom);
        let (top_piece, bottom_piece) = self.store.split_at_mut(top.store_len(nd));
        let checks = |side: usize| {
            if self.watching {
                &self.checks[side][..]
            } else {
                &[]
            }
        };
        let (top_checks, bottom_checks) = (checks(0), checks(1));
        let stop = AtomicBool::new(false);
        let stop = &stop;
        let (a, b) = per_segment(
            bottom.len > 0,
            || top.factor(top_piece, values, nd, top_checks, stop),
            || bottom.factor(bottom_piece, values, nd, bottom_checks, stop),
        );
        let mut inertia = Inertia {
            positive: a.pivots().positive + b.pivots().positive,
            negative: a.pivots().negative + b.pivots().negative,
            zero: 0,
        };
        if !matches!((a, b), (SegmentEnd::Done(_), SegmentEnd::Done(_))) {
            // All values were loaded, and checked, only if both segments are done: a value
            // that is not finite is the error, as if all had been loaded first.
            if !all_finite(values) {
                return Err(non_finite(values, &self.col_ptr));
            }
            if matches!(a, SegmentEnd::ZeroPivot) || matches!(b, SegmentEnd::ZeroPivot) {
                return Ok(ZERO_PIVOT);
            }
            // Stopped: the pivots taken, fewer than the dimension, and more negative ones
            // than a matrix of the watched form with the expected inertia can have.
            return Ok(inertia);
        }
        // The separator and border block: the sum of both segments' Schur complements.
        let (ns, m) = (self.sep, self.sep + nd);
        let s = &mut self.schur;
        let dense = |seg: &Segment, piece: &[f64], r: usize, c: usize| {
            piece[seg.band_len + seg.len * nd + r * nd + c]
        };
        for i in 0..ns {
            for j in 0..=i {
                s[i * m + j] = top.band_value(top_piece, top.elim + i, top.elim + j)
                    + bottom.band_value(
                        bottom_piece,
                        bottom.elim + ns - 1 - j,
                        bottom.elim + ns - 1 - i,
                    );
            }
        }
        for r in 0..nd {
            for i in 0..ns {
                s[(ns + r) * m + i] = top_piece[top.band_len + (top.elim + i) * nd + r]
                    + bottom_piece[bottom.band_len + (bottom.elim + ns - 1 - i) * nd + r];
            }
            for c in 0..=r {
                let v = dense(top, top_piece, r, c);
                s[(ns + r) * m + ns + c] = if bottom.len > 0 {
                    v + dense(bottom, bottom_piece, r, c)
                } else {
                    v
                };
            }
        }
        if !factor_dense(s, m, &mut inertia) {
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
        let (nb, nd, ns) = (self.nb, self.nbord, self.sep);
        let m = ns + nd;
        let (top, bottom, perm) = (&self.top, &self.bottom, &self.perm);
        let (top_piece, bottom_piece) = self.store.split_at(top.store_len(nd));
        let (yt, yb) = self.work.split_at_mut(top.len);
        let (z, zb) = self.work_tail.split_at_mut(m);
        // The right-hand side in each segment's order; the separator's rows are the top's, and
        // the bottom collects its contributions to the separator and the border from zero.
        for (i, v) in yt.iter_mut().enumerate() {
            *v = rhs[perm[i]];
        }
        for (t, v) in yb.iter_mut().enumerate() {
            *v = if t < bottom.elim {
                rhs[perm[nb - 1 - t]]
            } else {
                0.0
            };
        }
        for r in 0..nd {
            z[ns + r] = rhs[perm[nb + r]];
        }
        zb.fill(0.0);
        // Forward: L z = P b, and D, in the segments.
        let (z_head, z_border) = z.split_at_mut(ns);
        per_segment(
            bottom.len > 0,
            || top.forward(top_piece, nd, yt, z_border),
            || bottom.forward(bottom_piece, nd, yb, zb),
        );
        for i in 0..ns {
            z_head[i] = yt[top.elim + i] + yb[bottom.elim + ns - 1 - i];
        }
        if bottom.len > 0 {
            for (v, b) in z_border.iter_mut().zip(zb.iter()) {
                *v += b;
            }
        }
        // The separator and border block: forward, D, backward.
        let s = &self.schur;
        for j in 0..m {
            let zj = z[j];
            for i in j + 1..m {
                z[i] -= s[i * m + j] * zj;
            }
        }
        for (j, v) in z.iter_mut().enumerate() {
            *v /= s[j * m + j];
        }
        for j in (0..m).rev() {
            let mut v = z[j];
            for i in j + 1..m {
                v -= s[i * m + j] * z[i];
            }
            z[j] = v;
        }
        // Backward: L^T x = z, in the segments, from the separator's and border's solution.
        for i in 0..ns {
            yt[top.elim + i] = z[i];
            yb[bottom.elim + ns - 1 - i] = z[i];
        }
        let xd = &z[ns..];
        per_segment(
            bottom.len > 0,
            || top.backward(top_piece, nd, yt, xd),
            || bottom.backward(bottom_piece, nd, yb, xd),
        );
        for (i, &v) in yt.iter().enumerate() {
            rhs[perm[i]] = v;
        }
        for (t, &v) in yb[..bottom.elim].iter().enumerate() {
            rhs[perm[nb - 1 - t]] = v;
        }
        for r in 0..nd {
            rhs[perm[nb + r]] = z[ns + r];
        }
        Ok(())
    }

    fn factor_nnz(&self) -> usize {
        let m = self.sep + self.nbord;
        [&self.top, &self.bottom]
            .iter()
            .map(|s| s.start.get(s.elim).copied().unwrap_or(0) + s.elim * self.nbord)
            .sum::<usize>()
            + m * (m + 1) / 2
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::faer::FaerLdlt;
    use crate::linalg::testing::{banded_plus_border, dense_inertia, setup};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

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
        let mut split_cases = 0;
        for case in 0..40 {
            let n = rng.random_range(5..120);
            let b = rng.random_range(1..6);
            let border = rng.random_range(0..5);
            let definite = case % 3 == 0;
            let (dim, e) = banded_plus_border(&mut rng, n, b, border, definite, true);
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
            let (pos, neg) = dense_inertia(dim, &e);
            assert_eq!(
                (inertia.positive, inertia.negative),
                (pos, neg),
                "case {case}"
            );
            assert_eq!(inertia, faer_inertia, "case {case}");
            let res = residual(&mut f, &pattern, &values, case);
            assert!(res <= 1e-10, "case {case}: residual {res:e}");
            // The same matrix in two segments.
            let mut split = BandLdlt::with_split_min_rows(2);
            split.analyze(&pattern, &Ordering::Amd).expect("analysis");
            if split.segments() == 2 {
                assert_eq!(split.factor(&values), Ok(inertia), "case {case}");
                let res = residual(&mut split, &pattern, &values, case);
                assert!(res <= 1e-10, "case {case}: split residual {res:e}");
                assert_eq!(split.permutation(), f.permutation());
                split_cases += 1;
            }
            compared += 1;
        }
        assert!(compared >= 30, "only {compared} cases without a zero pivot");
        assert!(split_cases >= 20, "only {split_cases} cases split");
    }

    /// A band long enough to be split by default: the two segments give the inertia of the
    /// single sweep and a residual as small, and the same bits on one thread as on four.
    #[test]
    fn long_bands_split_in_two_segments_whatever_the_threads() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        for definite in [true, false] {
            let (dim, e) = banded_plus_border(&mut rng, 30_000, 4, 2, definite, true);
            let (pattern, values) = setup(dim, &e);
            let mut single = BandLdlt::with_split_min_rows(usize::MAX);
            single.analyze(&pattern, &Ordering::Amd).expect("analysis");
            assert_eq!(single.segments(), 1);
            let expected = single.factor(&values).expect("factor");
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .expect("a thread pool");
                pool.install(|| {
                    let mut f = BandLdlt::new();
                    f.analyze(&pattern, &Ordering::Amd).expect("analysis");
                    assert_eq!(f.segments(), 2);
                    assert!(f.bandwidth() <= 16, "bandwidth {}", f.bandwidth());
                    let inertia = f.factor(&values).expect("factor");
                    let mut x: Vec<f64> = (0..dim).map(|i| (i as f64 * 0.37).sin()).collect();
                    f.solve_in_place(&mut x).expect("factored");
                    let res = residual(&mut f, &pattern, &values, 7);
                    (inertia, x, res, f.factor_nnz())
                })
            };
            let (inertia, x1, res, nnz) = run(1);
            assert_eq!(inertia, expected, "definite {definite}");
            if inertia.zero == 0 {
                let single_res = residual(&mut single, &pattern, &values, 7);
                assert!(
                    res <= 1e-9 && res <= 100.0 * single_res.max(1e-14),
                    "residual {res:e} (single sweep {single_res:e})"
                );
            }
            let diff = nnz.abs_diff(single.factor_nnz());
            assert!(diff <= 200, "nnz(L) {nnz} against {}", single.factor_nnz());
            let (_, x4, _, _) = run(4);
            assert!(
                x1.iter().zip(&x4).all(|(a, b)| a.to_bits() == b.to_bits()),
                "the solution depends on the threads"
            );
        }
    }

    #[test]
    fn the_border_goes_last_and_the_band_stays_narrow() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let (dim, e) = banded_plus_border(&mut rng, 2000, 3, 3, true, true);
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
        let (dim, e) = banded_plus_border(&mut rng, 30, 2, 1, true, true);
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
        let (dim, e) = banded_plus_border(&mut rng, 50, 2, 2, true, true);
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
        // Found in either segment of a split factorisation, with its column.
        let last = values.len() - 1;
        values[0] = 1.0;
        values[last] = f64::INFINITY;
        for mut g in [BandLdlt::with_split_min_rows(2), BandLdlt::new()] {
            g.analyze(&pattern, &Ordering::Amd).expect("analysis");
            assert_eq!(
                g.factor(&values),
                Err(LinsolveError::NonFinite {
                    index: last,
                    col: dim - 1
                })
            );
        }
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
        // A zero first pivot ends the elimination before most chunks are loaded: a value
        // past it that is not finite is still the error.
        let n = 3 * LOAD_COLUMNS;
        let mut e: Vec<_> = (0..n)
            .map(|i| (i, i, if i == 0 { 0.0 } else { 4.0 }))
            .collect();
        e.extend((1..n).map(|i| (i - 1, i, 1.0)));
        let (pattern, mut values) = setup(n, &e);
        f.analyze(&pattern, &Ordering::Natural).expect("analysis");
        assert_eq!(f.factor(&values).expect("factor").zero, 1);
        let last = values.len() - 1;
        values[last] = f64::NAN;
        assert_eq!(
            f.factor(&values),
            Err(LinsolveError::NonFinite {
                index: last,
                col: n - 1
            })
        );
        // A zero pivot in the border block.
        let (pattern, values) = setup(1, &[(0, 0, 0.0)]);
        f.analyze(&pattern, &Ordering::Natural).expect("analysis");
        assert_eq!(f.factor(&values).expect("factor").zero, 1);
    }
}
