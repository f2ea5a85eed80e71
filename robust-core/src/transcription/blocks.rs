//! The blocks of the transcription's Jacobian and Hessian: one description of which rows and
//! columns each stage's entries cover, walked both by the structure and by the values.
//!
//! In: a [`Layout`]. Out: for each stage its Jacobian blocks ([`JacobianBlock`]: defects, path
//! rows, robust row, propagation rows, margin rows) and its Hessian blocks ([`HessianBlock`]),
//! plus the initial, terminal and border blocks; each is a [`Block`]: consecutive rows, each
//! with the same few segments of columns. The sparsity structure is the blocks' entries in
//! order ([`jacobian_structure`](Layout::jacobian_structure),
//! [`hessian_structure`](Layout::hessian_structure)); the evaluation hands each block the
//! slice of values the same walk assigns it and writes it with [`Block::write`], which visits
//! the entries in the structure's order and names each by its row and column in the block. The
//! stage offsets of [`Layout`] are the blocks' lengths. So structure and values cannot drift.

use super::layout::Layout;
use super::scenario::RobustForm;

/// What a segment of columns covers (the values tell the segments of a row apart by it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Var {
    /// `x_N` or `x_0` (the initial and terminal blocks).
    State,
    /// `(x_k, u_k)`.
    Stage,
    /// `x_{k+1}`, one entry per row (the defects' identity).
    NextState,
    /// The gain the stage uses (`W` or `K_k`), or one of its rows.
    Gain,
    /// The stage's epigraph slack.
    Slack,
    /// `E_k`, packed.
    Ellipsoid,
    /// `E_{k+1}`, one entry per row (the propagation rows' identity).
    NextEllipsoid,
    /// One control `u_{k,a}`.
    Control,
}

/// How many columns a segment has in row `i` of its block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cols {
    /// `start..start + len` in every row.
    Span,
    /// Column `start + i` alone.
    Diagonal,
    /// `start..=start + i`: with the rows, a lower triangle.
    Triangle,
}

/// A segment of columns, kept small: blocks are built for every stage at every evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Segment {
    start: usize,
    /// Columns of a span (unused otherwise).
    len: u32,
    var: Var,
    cols: Cols,
}

const BLANK: Segment = Segment {
    start: 0,
    len: 0,
    var: Var::State,
    cols: Cols::Diagonal,
};

/// One entry of a block as the values see it: row `i` of the block, column `j` of segment
/// `var` (for a diagonal segment `j = i`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Entry {
    pub(super) i: usize,
    pub(super) var: Var,
    pub(super) j: usize,
}

/// Segments a row can have (the propagation rows have the most: `E_k`, `(x_k, u_k)`,
/// `E_{k+1}`, the gain).
const MAX_SEGMENTS: usize = 4;

/// Rows `row0..row0 + rows` (constraint rows, or variables for the Hessian), each with the same
/// segments of columns, entries row by row and within a row segment by segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Block {
    row0: usize,
    rows: usize,
    segments: [Segment; MAX_SEGMENTS],
    count: usize,
}

impl Block {
    #[inline(always)]
    fn new(row0: usize, rows: usize) -> Self {
        Block {
            row0,
            rows,
            segments: [BLANK; MAX_SEGMENTS],
            count: 0,
        }
    }

    #[inline(always)]
    fn with(mut self, var: Var, start: usize, len: usize, cols: Cols) -> Self {
        // At most MAX_SEGMENTS per block, by construction of the stage blocks.
        self.segments[self.count] = Segment {
            start,
            len: len as u32,
            var,
            cols,
        };
        self.count += 1;
        self
    }

    /// Adds the columns `start..start + len` of `var` to every row.
    #[inline(always)]
    fn span(self, var: Var, start: usize, len: usize) -> Self {
        self.with(var, start, len, Cols::Span)
    }

    /// Adds column `start + i` of `var` to row `i`.
    #[inline(always)]
    fn diagonal(self, var: Var, start: usize) -> Self {
        self.with(var, start, 1, Cols::Diagonal)
    }

    /// A lower triangle over `len` variables of `var` from `start`: rows and columns alike.
    #[inline(always)]
    fn triangle(var: Var, start: usize, len: usize) -> Self {
        Block::new(start, len).with(var, start, len, Cols::Triangle)
    }

    /// Rows `row0..` against the columns `start..start + len` of `var`.
    #[inline(always)]
    fn dense(row0: usize, rows: usize, var: Var, start: usize, len: usize) -> Self {
        Block::new(row0, rows).span(var, start, len)
    }

    #[inline(always)]
    fn segments(&self) -> &[Segment] {
        &self.segments[..self.count]
    }

    /// Number of entries.
    #[inline(always)]
    pub(super) fn len(&self) -> usize {
        let r = self.rows;
        self.segments()
            .iter()
            .map(|s| match s.cols {
                Cols::Span => r * s.len as usize,
                Cols::Diagonal => r,
                Cols::Triangle => r * (r + 1) / 2,
            })
            .sum()
    }

    /// Calls `f(row, column, entry)` for every entry, in order.
    #[inline(always)]
    fn walk(&self, mut f: impl FnMut(usize, usize, Entry)) {
        for i in 0..self.rows {
            for s in self.segments() {
                // Columns `first + j` for `j < n`, named `j0 + j` within the segment.
                let (first, n, j0) = match s.cols {
                    Cols::Span => (s.start, s.len as usize, 0),
                    Cols::Diagonal => (s.start + i, 1, i),
                    Cols::Triangle => (s.start, i + 1, 0),
                };
                for j in 0..n {
                    let e = Entry {
                        i,
                        var: s.var,
                        j: j0 + j,
                    };
                    f(self.row0 + i, first + j, e);
                }
            }
        }
    }

    /// Appends the `(row, column)` of every entry, in order.
    #[inline(always)]
    fn push_structure(&self, s: &mut Vec<(usize, usize)>) {
        self.walk(|r, c, _| s.push((r, c)));
    }

    /// Sets every entry of `out` (the block's slice of values) to `value(entry)`.
    #[inline(always)]
    pub(super) fn write(&self, out: &mut [f64], mut value: impl FnMut(Entry) -> f64) {
        debug_assert_eq!(out.len(), self.len());
        let mut p = 0;
        self.walk(|_, _, e| {
            out[p] = value(e);
            p += 1;
        });
    }

    /// Adds `value(entry)` to every entry of `out`.
    #[inline(always)]
    pub(super) fn accumulate(&self, out: &mut [f64], mut value: impl FnMut(Entry) -> f64) {
        debug_assert_eq!(out.len(), self.len());
        let mut p = 0;
        self.walk(|_, _, e| {
            out[p] += value(e);
            p += 1;
        });
    }
}

/// What one block of a stage's Jacobian rows holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum JacobianBlock {
    /// `x_{k+1} - F(x_k, u_k) = 0`: `(x_k, u_k)`, then `x_{k+1}`'s identity.
    Defects,
    /// The path constraints over `(x_k, u_k)`.
    Path,
    /// The paper's row over `(x_k, u_k)`, the gain and (epigraph) the slack, of the `i`-th
    /// robust stage.
    Robust(usize),
    /// The propagation rows: `E_k` (from `k = 1`), `(x_k, u_k)`, `E_{k+1}`'s identity, the gain.
    Propagation,
    /// Margin row `i`: its control, that control's row of the gain, `E_k` (from `k = 1`).
    Margin(usize),
}

/// What one block of a stage's Hessian entries holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum HessianBlock {
    /// The lower triangle of `(x_k, u_k)`.
    Stage,
    /// The gain's rows against `(x_k, u_k)`.
    GainStage,
    /// `(x_k, u_k)` against `E_k`.
    StageEllipsoid,
    /// The gain against `E_k`.
    GainEllipsoid,
    /// The lower triangle of `E_k` (with margins).
    Ellipsoid,
    /// The lower triangle of the stage's own gain `K_k` (per-stage gains).
    OwnGain,
}

impl Layout {
    /// `x_0 - x_init = 0`: the identity on `x_0`.
    pub(super) fn initial_block(&self) -> Block {
        Block::new(0, self.nx).diagonal(Var::State, 0)
    }

    /// `x_N - x_g = 0` when imposed: the identity on `x_N`.
    pub(super) fn terminal_block(&self) -> Option<Block> {
        self.terminal
            .then(|| Block::new(self.row[self.horizon], self.nx).diagonal(Var::State, self.x_last))
    }

    /// Lengths of the Jacobian blocks after the stages'.
    pub(super) fn jacobian_tail(&self) -> [usize; 1] {
        [self.terminal_block().map_or(0, |b| b.len())]
    }

    /// Calls `f(what, block)` for each block of stage `k`'s Jacobian rows, in the order of
    /// their entries: the one description of them that the structure, the offsets and the
    /// values walk.
    #[inline(always)]
    pub(super) fn visit_jacobian_blocks(&self, k: usize, mut f: impl FnMut(JacobianBlock, &Block)) {
        let (nx, ns) = (self.nx, self.nx + self.nu);
        let (z, r0, gain) = (self.state_index(k), self.row[k], self.gain_col(k));
        let ek = self.ellipsoid_index(k);
        let defects = Block::new(r0, nx)
            .span(Var::Stage, z, ns)
            .diagonal(Var::NextState, self.state_index(k + 1));
        f(JacobianBlock::Defects, &defects);
        if self.ng > 0 {
            f(
                JacobianBlock::Path,
                &Block::dense(r0 + nx, self.ng, Var::Stage, z, ns),
            );
        }
        if let Some(i) = self.robust_index(k)
            && self.has_robust_row(k)
        {
            let row = Block::new(r0 + nx + self.ng, 1)
                .span(Var::Stage, z, ns)
                .span(Var::Gain, gain, self.nw);
            let row = if self.form == RobustForm::Epigraph {
                row.span(Var::Slack, self.slack0 + i, 1)
            } else {
                row
            };
            f(JacobianBlock::Robust(i), &row);
        }
        if self.ne > 0 {
            let mut rows = Block::new(self.propagation_row(k), self.ne);
            if let Some(e) = ek {
                rows = rows.span(Var::Ellipsoid, e, self.ne);
            }
            rows = rows.span(Var::Stage, z, ns);
            if let Some(e) = self.ellipsoid_index(k + 1) {
                rows = rows.diagonal(Var::NextEllipsoid, e);
            }
            f(
                JacobianBlock::Propagation,
                &rows.span(Var::Gain, gain, self.nw),
            );
        }
        let m0 = self.margin_row(k);
        for (i, mr) in self.margin.iter().enumerate() {
            let row = Block::new(m0 + i, 1)
                .span(Var::Control, z + nx + mr.control, 1)
                .span(Var::Gain, gain + mr.control * nx, nx);
            let row = match ek {
                Some(e) => row.span(Var::Ellipsoid, e, self.ne),
                None => row,
            };
            f(JacobianBlock::Margin(i), &row);
        }
    }

    /// Number of Jacobian entries of stage `k`.
    pub(super) fn jacobian_len(&self, k: usize) -> usize {
        let mut n = 0;
        self.visit_jacobian_blocks(k, |_, b| n += b.len());
        n
    }

    /// Calls `f(what, block, values)` for each block of stage `k`'s Jacobian rows, with
    /// `values` the block's slice of `out` (the stage's Jacobian values).
    #[inline(always)]
    pub(super) fn for_each_jacobian_block(
        &self,
        k: usize,
        out: &mut [f64],
        mut f: impl FnMut(JacobianBlock, &Block, &mut [f64]),
    ) {
        let mut p = 0;
        self.visit_jacobian_blocks(k, |what, block| {
            let n = block.len();
            f(what, block, &mut out[p..p + n]);
            p += n;
        });
        debug_assert_eq!(p, out.len());
    }

    /// The Jacobian's `(row, column)` pairs.
    pub(super) fn jacobian_structure(&self) -> Vec<(usize, usize)> {
        let mut s = Vec::with_capacity(self.jac_nnz);
        self.initial_block().push_structure(&mut s);
        for k in 0..self.horizon {
            self.visit_jacobian_blocks(k, |_, block| block.push_structure(&mut s));
        }
        if let Some(block) = self.terminal_block() {
            block.push_structure(&mut s);
        }
        debug_assert_eq!(s.len(), self.jac_nnz);
        s
    }

    /// The lower triangle of `x_N` (the terminal cost).
    pub(super) fn terminal_hessian_block(&self) -> Block {
        Block::triangle(Var::State, self.x_last, self.nx)
    }

    /// The lower triangle of the border `W` (empty with per-stage gains).
    pub(super) fn border_block(&self) -> Block {
        let nwb = if self.stage_gains { 0 } else { self.nw };
        Block::triangle(Var::Gain, self.w0, nwb)
    }

    /// The lower triangle of the gain stage `k` uses (its own `K_k` or the border `W`), which
    /// its share of the gain-gain entries is summed in.
    pub(super) fn gain_block(&self, k: usize) -> Block {
        Block::triangle(Var::Gain, self.gain_col(k), self.nw)
    }

    /// Lengths of the Hessian blocks after the stages'.
    pub(super) fn hessian_tail(&self) -> [usize; 2] {
        [
            self.terminal_hessian_block().len(),
            self.border_block().len(),
        ]
    }

    /// Calls `f(what, block)` for each block of stage `k`'s Hessian entries, in order: the one
    /// description of them.
    #[inline(always)]
    pub(super) fn visit_hessian_blocks(&self, k: usize, mut f: impl FnMut(HessianBlock, &Block)) {
        let (ns, ne, nw) = (self.nx + self.nu, self.ne, self.nw);
        let (z, g) = (self.state_index(k), self.gain_col(k));
        f(HessianBlock::Stage, &Block::triangle(Var::Stage, z, ns));
        if self.has_wz(k) {
            f(
                HessianBlock::GainStage,
                &Block::dense(g, nw, Var::Stage, z, ns),
            );
        }
        if let Some(e) = self.ellipsoid_index(k) {
            f(
                HessianBlock::StageEllipsoid,
                &Block::dense(z, ns, Var::Ellipsoid, e, ne),
            );
            f(
                HessianBlock::GainEllipsoid,
                &Block::dense(g, nw, Var::Ellipsoid, e, ne),
            );
            if !self.margin.is_empty() {
                f(
                    HessianBlock::Ellipsoid,
                    &Block::triangle(Var::Ellipsoid, e, ne),
                );
            }
        }
        if self.has_kk(k) {
            f(HessianBlock::OwnGain, &self.gain_block(k));
        }
    }

    /// Number of Hessian entries of stage `k`.
    pub(super) fn hessian_len(&self, k: usize) -> usize {
        let mut n = 0;
        self.visit_hessian_blocks(k, |_, b| n += b.len());
        n
    }

    /// Calls `f(what, block, values)` for each block of stage `k`'s Hessian entries, with
    /// `values` the block's slice of `out` (the stage's Hessian values).
    #[inline(always)]
    pub(super) fn for_each_hessian_block(
        &self,
        k: usize,
        out: &mut [f64],
        mut f: impl FnMut(HessianBlock, &Block, &mut [f64]),
    ) {
        let mut p = 0;
        self.visit_hessian_blocks(k, |what, block| {
            let n = block.len();
            f(what, block, &mut out[p..p + n]);
            p += n;
        });
        debug_assert_eq!(p, out.len());
    }

    /// The Hessian's `(row, column)` pairs.
    pub(super) fn hessian_structure(&self) -> Vec<(usize, usize)> {
        let mut s = Vec::with_capacity(self.hess_nnz);
        for k in 0..self.horizon {
            self.visit_hessian_blocks(k, |_, block| block.push_structure(&mut s));
        }
        self.terminal_hessian_block().push_structure(&mut s);
        self.border_block().push_structure(&mut s);
        debug_assert_eq!(s.len(), self.hess_nnz);
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Model;
    use crate::transcription::{Eps, Scenario};
    use std::collections::HashSet;

    crate::model! {
        /// A cart with a quadratic drag, pushed by two forces (`nx = 3`, `nu = 2`).
        pub struct Cart3 {
            state p "m",
            state v "m/s",
            state c "1",
            control f "N" in [-2.0, 2.0],
            control g "N" in [-1.0, 3.0],
        }
        dynamics {
            [v, f - v * v * 0.1 + g, c * g]
        }
    }

    /// Layouts of every robust form, with and without margins, path rows, a terminal
    /// constraint, robust stages that leave some out, and per-stage gains.
    fn layouts() -> Vec<(String, Layout)> {
        let mut out = Vec::new();
        for form in [
            RobustForm::Off,
            RobustForm::Objective,
            RobustForm::Constraint,
            RobustForm::Epigraph,
            RobustForm::Propagated,
        ] {
            for margin in [0.0, 0.5] {
                if form == RobustForm::Off && margin > 0.0 {
                    continue;
                }
                for (ng, terminal, stage_gains) in [(0, false, false), (2, true, true)] {
                    let mut sc = Scenario::new(6, 0.1, vec![0.0; 3], vec![1.0, 0.0, 0.5]);
                    sc.terminal_constraint = terminal;
                    sc.robust.form = form;
                    sc.robust.alpha = 1.0;
                    sc.robust.margin = margin;
                    sc.robust.eps = Some(Eps::Constant(1.0));
                    if form != RobustForm::Propagated {
                        sc.robust.stages = Some([1, 4]);
                    }
                    let res = match sc.resolve::<3, 2>(Cart3::info()) {
                        Ok(res) => res,
                        Err(e) => panic!("{form:?}, margin {margin}: {e}"),
                    };
                    let name =
                        format!("{form:?} margin {margin} ng {ng} stage gains {stage_gains}");
                    out.push((name, Layout::new(&res, ng, stage_gains)));
                }
            }
        }
        out
    }

    /// The stage counts written out by hand, an oracle independent of the blocks.
    fn stage_counts(lay: &Layout, k: usize) -> (usize, usize) {
        let (nx, nu, ng, ne, nw, nm) = (lay.nx, lay.nu, lay.ng, lay.ne, lay.nw, lay.margin.len());
        let ns = nx + nu;
        let ek = if k > 0 { ne } else { 0 };
        let mut jac = nx * (ns + 1) + ng * ns + ne * (ek + ns + 1 + nw) + nm * (1 + nx + ek);
        if lay.has_robust_row(k) {
            jac += ns + nw + usize::from(lay.form == RobustForm::Epigraph);
        }
        let robust_stage = lay.form != RobustForm::Off && lay.robust_stages.contains(&k);
        let mut hess = ns * (ns + 1) / 2 + ek * (ns + nw);
        if robust_stage || ne > 0 {
            hess += nw * ns;
        }
        if nm > 0 {
            hess += ek * (ek + 1) / 2;
        }
        if lay.stage_gains && (robust_stage || ne > 0 || nm > 0) {
            hess += nw * (nw + 1) / 2;
        }
        (jac, hess)
    }

    #[test]
    fn stage_offsets_match_the_hand_counts() {
        for (name, lay) in layouts() {
            for k in 0..lay.horizon {
                let (jac, hess) = stage_counts(&lay, k);
                assert_eq!(
                    lay.jac[k + 1] - lay.jac[k],
                    jac,
                    "{name}: Jacobian of stage {k}"
                );
                assert_eq!(
                    lay.hess[k + 1] - lay.hess[k],
                    hess,
                    "{name}: Hessian of stage {k}"
                );
            }
            assert_eq!(lay.jac[0], lay.nx, "{name}");
            let terminal = if lay.terminal { lay.nx } else { 0 };
            assert_eq!(lay.jac_nnz - lay.jac[lay.horizon], terminal, "{name}");
        }
    }

    #[test]
    fn structures_cover_distinct_entries_inside_the_program() {
        for (name, lay) in layouts() {
            let jac = lay.jacobian_structure();
            assert_eq!(jac.len(), lay.jac_nnz, "{name}");
            assert!(jac.iter().all(|&(r, c)| r < lay.m && c < lay.n), "{name}");
            assert_eq!(
                jac.iter().collect::<HashSet<_>>().len(),
                jac.len(),
                "{name}"
            );
            // Every row has an entry.
            let rows: HashSet<usize> = jac.iter().map(|&(r, _)| r).collect();
            assert_eq!(rows.len(), lay.m, "{name}");
            let hess = lay.hessian_structure();
            assert_eq!(hess.len(), lay.hess_nnz, "{name}");
            assert!(hess.iter().all(|&(r, c)| r < lay.n && c < lay.n), "{name}");
            // No entry twice, nor once in each triangle.
            let sym: HashSet<(usize, usize)> =
                hess.iter().map(|&(r, c)| (r.max(c), r.min(c))).collect();
            assert_eq!(sym.len(), hess.len(), "{name}");
        }
    }

    #[test]
    fn each_stage_block_starts_where_the_walk_puts_it() {
        for (name, lay) in layouts() {
            let jac = lay.jacobian_structure();
            let hess = lay.hessian_structure();
            for k in 0..lay.horizon {
                let mut p = lay.jac[k];
                lay.visit_jacobian_blocks(k, |what, block| {
                    let mut s = Vec::new();
                    block.push_structure(&mut s);
                    assert_eq!(s.len(), block.len(), "{name}: {what:?} at stage {k}");
                    assert_eq!(&jac[p..p + s.len()], &s[..], "{name}: {what:?} at {k}");
                    p += s.len();
                });
                let mut p = lay.hess[k];
                lay.visit_hessian_blocks(k, |what, block| {
                    let mut s = Vec::new();
                    block.push_structure(&mut s);
                    assert_eq!(s.len(), block.len(), "{name}: {what:?} at stage {k}");
                    assert_eq!(&hess[p..p + s.len()], &s[..], "{name}: {what:?} at {k}");
                    p += s.len();
                });
            }
        }
    }

    #[test]
    fn a_block_writes_its_entries_in_the_order_of_its_structure() {
        let block = Block::new(10, 3)
            .span(Var::Stage, 0, 2)
            .diagonal(Var::NextState, 5)
            .with(Var::Gain, 20, 3, Cols::Triangle);
        let mut s = Vec::new();
        block.push_structure(&mut s);
        let mut values = vec![0.0; block.len()];
        block.write(&mut values, |e| match e.var {
            Var::Stage => (10 + e.i) as f64 * 100.0 + e.j as f64,
            Var::NextState => (10 + e.i) as f64 * 100.0 + (5 + e.j) as f64,
            _ => (10 + e.i) as f64 * 100.0 + (20 + e.j) as f64,
        });
        let want: Vec<f64> = s
            .iter()
            .map(|&(r, c)| r as f64 * 100.0 + c as f64)
            .collect();
        assert_eq!(values, want);
        assert_eq!(block.len(), 3 * 2 + 3 + 6);
        block.accumulate(&mut values, |_| 1.0);
        assert!(values.iter().zip(&want).all(|(v, w)| *v == w + 1.0));
    }
}
