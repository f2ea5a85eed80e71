//! A stage-structured `L D L^T` of a trajectory program's KKT matrix, with the stage sizes
//! known at compile time.
//!
//! In: the role of every index of the KKT matrix ([`StageRole`]: a state or control entry of a
//! stage, an entry of the shared border `W`, a dynamics row, a row of one stage, a slack), then
//! the matrix as the usual [`SymmetricPattern`] and values. Out: the inertia and solves, behind
//! [`SymmetricFactorization`], by a backward Riccati-type recursion over the stages:
//!
//! 1. the slacks (one Jacobian entry, no Hessian coupling) are condensed into their rows;
//! 2. at stage `k`, from `N` down to 0, the stage's own rows (path constraints, robust rows,
//!    the initial rows at 0 and the terminal rows at `N`) are eliminated into the stage's
//!    Hessian block (scalar pivots, nonzero whenever `delta_c > 0` or the row has a slack);
//! 3. the pair `(x_{k+1}, lambda_{k+1})` (the state after the dynamics row and that row's
//!    multiplier, a `2 nx` block `[[P_{k+1}, C_k^T], [C_k, E_k]]`) is eliminated into
//!    `(x_k, u_k)` and the border: the cost-to-go `P` through the dynamics' Jacobians
//!    `A_k, B_k`;
//! 4. `u_k` is eliminated (its reduced Hessian `R~`), which leaves `P_k` on `x_k`;
//! 5. `x_0` and then the border's Schur complement (dense, `nw x nw`) are factored last.
//!
//! Every pivot block is factored by a Bunch-Kaufman `L D L^T` (`dense`), so the signs of
//! the pivots are the matrix's inertia (Sylvester's law for the block `L D L^T`). A singular
//! pivot block stops the factorisation with a zero pivot, as the band backend does; the
//! interior-point method then regularises. Stage blocks are `SMatrix` of the model's sizes;
//! the border's blocks, of `nu nx` columns, are slices of storage allocated once in
//! [`SymmetricFactorization::analyze`]: factorisation and solves do not allocate.

pub(crate) mod dense;
mod lower;

use std::fmt;

use nalgebra::{Const, Dyn, MatrixView, SMatrix, SVector};

use super::band::SPLIT_MIN_ROWS;
use super::factor::{Inertia, LinsolveError, SymmetricFactorization};
use super::ordering::Ordering;
use super::pattern::SymmetricPattern;
use super::vector::all_finite;
use lower::Lower;

/// What one index of the KKT matrix is, for the stage factorisation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageRole {
    /// Entry `i` of the state `x_k`, `k = 0..=N`.
    State {
        /// The stage `k`.
        stage: usize,
        /// The entry.
        i: usize,
    },
    /// Entry `i` of the control `u_k`, `k = 0..N-1`.
    Control {
        /// The stage `k`.
        stage: usize,
        /// The entry.
        i: usize,
    },
    /// Entry `i` of the border (the shared gain `W`), coupled to any stage.
    Border {
        /// The entry.
        i: usize,
    },
    /// Row `i` of the dynamics from stage `k` to `k + 1`: entries in `x_{k+1}`, `x_k`, `u_k`.
    Dynamics {
        /// The stage `k`.
        stage: usize,
        /// The row.
        i: usize,
    },
    /// A row with entries in stage `k`'s state and control and the border only (a path or
    /// robust row, the initial rows at stage 0, the terminal rows at `N`).
    StageRow {
        /// The stage `k`.
        stage: usize,
    },
    /// A variable with one Jacobian entry, in the row of KKT index `row`, and no Hessian
    /// entry off its diagonal (an inequality's slack), condensed into that row.
    Slack {
        /// The KKT index of its row (a [`StageRole::StageRow`]).
        row: usize,
    },
    /// Anything else: the stage factorisation refuses the matrix.
    Other,
}

/// A [`SymmetricFactorization`] that needs the roles of the KKT matrix's indices before its
/// analysis: the stage-structured backend a problem offers ([`StructuredKkt`]).
pub trait StageFactorization: SymmetricFactorization + Send + fmt::Debug {
    /// Sets the role of every index of the KKT matrix (variables, then constraint rows),
    /// before [`SymmetricFactorization::analyze`].
    fn set_roles(&mut self, roles: Vec<StageRole>);
    /// One line for the solver's log: what factors the KKT matrix.
    fn describe(&self) -> String;
    /// Whether the next factorisations may stop as soon as their pivots show more negative
    /// eigenvalues than constraint rows (the caller's promise: the rows' diagonal, `-delta_c`
    /// with the condensed slacks' shifts, is negative). The inertia is then short of the
    /// dimension, and the factor cannot solve. Off unless set; a factorisation that cannot
    /// stop early ignores it (the default).
    fn set_stop_early(&mut self, on: bool) {
        let _ = on;
    }
}

/// A problem's offer of a stage-structured KKT factorisation: the roles of its variables and
/// constraint rows (in the problem's own numbering) and the factorisation, built with the
/// problem's compile-time stage sizes. The solver maps the roles onto its KKT matrix (its
/// slacks become [`StageRole::Slack`]) and hands them to the factorisation.
#[derive(Debug)]
pub struct StructuredKkt {
    /// The role of each variable of the problem.
    pub variables: Vec<StageRole>,
    /// The role of each constraint row of the problem.
    pub rows: Vec<StageRole>,
    /// The factorisation.
    pub factorization: Box<dyn StageFactorization>,
}

/// The inverse of a pair block `[[P, C^T], [C, E]]` in closed form: its `x`-`x`,
/// `lambda`-`x` and `lambda`-`lambda` blocks (the `x`-`lambda` block is the transpose of the
/// second).
#[derive(Debug, Clone, Copy)]
struct PairInverse<const NX: usize> {
    xx: SMatrix<f64, NX, NX>,
    lx: SMatrix<f64, NX, NX>,
    ll: SMatrix<f64, NX, NX>,
}

/// `t = M^-1 t` for a pair block: by its closed-form inverse, or its Bunch-Kaufman factors
/// `m`, `swap`.
#[inline(always)]
fn pair_solve<const NX: usize>(
    fast: &Option<PairInverse<NX>>,
    m: &[f64],
    swap: &[usize],
    t: &mut [f64],
) {
    match fast {
        Some(inv) => {
            let vx = SVector::<f64, NX>::from_column_slice(&t[..NX]);
            let vl = SVector::<f64, NX>::from_column_slice(&t[NX..2 * NX]);
            let tx = inv.xx * vx + inv.lx.tr_mul(&vl);
            let tl = inv.lx * vx + inv.ll * vl;
            t[..NX].copy_from_slice(tx.as_slice());
            t[NX..2 * NX].copy_from_slice(tl.as_slice());
        }
        None => dense::solve(m, 2 * NX, swap, t),
    }
}

/// A stage's Hessian block `[[Q, S^T], [S, R]]` during the recursion, as `(Q, S, R)`.
type StageBlock<const NX: usize, const NU: usize> = (
    SMatrix<f64, NX, NX>,
    SMatrix<f64, NU, NX>,
    SMatrix<f64, NU, NU>,
);

/// No destination in the block storage.
const NONE: u32 = u32::MAX;

/// Marks a destination in the lower segment's storage (a split factorisation's stages
/// before the separator).
const LOW: usize = 1 << 31;

/// A row of one stage: its KKT index and where its coefficients start in the block storage
/// (`NX` state, `NU` control, `nw` border coefficients, then its diagonal).
#[derive(Debug, Clone, Copy)]
struct StageRowAt {
    index: usize,
    at: usize,
}

/// A condensed slack: its KKT index, its row's number among the stage rows, and where its
/// diagonal and its Jacobian entry are in the block storage.
#[derive(Debug, Clone, Copy)]
struct SlackAt {
    index: usize,
    row: usize,
    at: usize,
}

/// The offsets of one stage's blocks in the block storage (column-major each).
#[derive(Debug, Clone, Copy, Default)]
struct StageOffsets {
    q: usize,
    s: usize,
    r: usize,
    c: usize,
    a: usize,
    b: usize,
    e: usize,
    zw: usize,
    len: usize,
}

impl StageOffsets {
    fn new(nx: usize, nu: usize, nw: usize) -> Self {
        let q = 0;
        let s = q + nx * nx;
        let r = s + nu * nx;
        let c = r + nu * nu;
        let a = c + nx * nx;
        let b = a + nx * nx;
        let e = b + nx * nu;
        let zw = e + nx;
        let len = zw + (nx + nu) * nw;
        StageOffsets {
            q,
            s,
            r,
            c,
            a,
            b,
            e,
            zw,
            len,
        }
    }
}

/// The stage-structured `L D L^T` for `NX` states and `NU` controls per stage, `N` stages
/// and a border of `nw` entries (module documentation).
pub struct StageLdlt<const NX: usize, const NU: usize> {
    horizon: usize,
    nw: usize,
    roles: Vec<StageRole>,
    dim: usize,
    /// KKT indices of `x_k` (`(N + 1) NX`), `u_k` (`N NU`), the border, the dynamics rows.
    x_at: Vec<usize>,
    u_at: Vec<usize>,
    w_at: Vec<usize>,
    dyn_at: Vec<usize>,
    /// The stage rows in stage order; those of stage `k` are `rows[row_start[k]..row_start[k + 1]]`.
    rows: Vec<StageRowAt>,
    row_start: Vec<usize>,
    slacks: Vec<SlackAt>,
    /// The pattern's number of slots (the length of the values the factorisation takes).
    slots: usize,
    /// Per place of `blocks`, the slot of the pattern whose value it holds, or [`NONE`] (a
    /// place no entry reaches, always zero): the factorisation's copy of the values is one
    /// gather (with the lower segment's `low_source` for its storage).
    source: Vec<u32>,
    low_source: Vec<u32>,
    off: StageOffsets,
    /// The matrix's blocks: stage `k`'s at `(k - m) * off.len` (`k = m..=N`, `m` the
    /// separator stage), then those stages' rows, the slacks, the border's own block (the
    /// lower segment's stages and rows are in its own storage).
    blocks: Vec<f64>,
    ww_at: usize,
    /// The factors: per stage the pair block's factorisation and exchanges, the border
    /// coupling of `x_{k+1}` it used, `R~`'s factorisation and exchanges, `S~`, `R_w`.
    pair: Vec<f64>,
    pair_swap: Vec<usize>,
    /// Per stage, the pair block's inverse where it was eliminated in closed form (its
    /// dynamics rows share one `-delta_c` and `C_k` is invertible), else `None`.
    fast: Vec<Option<PairInverse<NX>>>,
    pw: Vec<f64>,
    ru: Vec<SMatrix<f64, NU, NU>>,
    ru_swap: Vec<[usize; NU]>,
    su: Vec<SMatrix<f64, NU, NX>>,
    rw: Vec<f64>,
    /// Each stage row's pivot (its diagonal with the slacks condensed).
    row_pivot: Vec<f64>,
    /// `x_0`'s pivot block, its border coupling, the border's Schur complement (the
    /// eliminations update its lower triangle only, mirrored before it is factored).
    p0: SMatrix<f64, NX, NX>,
    p0_swap: [usize; NX],
    pw0: Vec<f64>,
    sww: Vec<f64>,
    sww_swap: Vec<usize>,
    /// Scratch: the current border coupling of `x_{k+1}` and `(x_k, u_k)`, `M^-1 N`.
    pw_cur: Vec<f64>,
    zw_cur: Vec<f64>,
    y: Vec<f64>,
    t: Vec<f64>,
    /// Stop at a stage whose pivots show the inertia wrong ([`StageFactorization::set_stop_early`]).
    stop_early: bool,
    /// KKT rows from which the stages are split in two segments, and the separator stage
    /// `m` (0: one sweep). The lower segment, stages `0..m`, factored forward on a second
    /// thread while the backward recursion takes stages `m..=N`.
    split_min_rows: usize,
    split: usize,
    low: Option<Lower<NX, NU>>,
    analysed: bool,
    factored: bool,
}

/// Why the recursion ended before the border.
#[derive(Debug, Clone, Copy)]
enum Halt {
    /// A singular pivot block, with the pivots counted before it.
    Singular(Inertia),
    /// More negative pivots than constraint rows eliminated (the inertia is wrong whatever
    /// follows), with the pivots counted so far.
    WrongInertia(Inertia),
}

impl<const NX: usize, const NU: usize> fmt::Debug for StageLdlt<NX, NU> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("StageLdlt")
            .field("nx", &NX)
            .field("nu", &NU)
            .field("horizon", &self.horizon)
            .field("border", &self.nw)
            .field("analysed", &self.analysed)
            .field("factored", &self.factored)
            .finish_non_exhaustive()
    }
}

fn refuse<T>(why: impl Into<String>) -> Result<T, LinsolveError> {
    Err(LinsolveError::NoStageStructure(why.into()))
}

impl<const NX: usize, const NU: usize> StageLdlt<NX, NU> {
    /// The factorisation of a program with `horizon` stages and a border of `border` entries;
    /// the roles follow by [`StageFactorization::set_roles`].
    pub fn new(horizon: usize, border: usize) -> Self {
        StageLdlt {
            horizon,
            nw: border,
            roles: Vec::new(),
            dim: 0,
            x_at: Vec::new(),
            u_at: Vec::new(),
            w_at: Vec::new(),
            dyn_at: Vec::new(),
            rows: Vec::new(),
            row_start: Vec::new(),
            slacks: Vec::new(),
            slots: 0,
            source: Vec::new(),
            low_source: Vec::new(),
            off: StageOffsets::new(NX, NU, border),
            blocks: Vec::new(),
            ww_at: 0,
            pair: Vec::new(),
            pair_swap: Vec::new(),
            fast: Vec::new(),
            pw: Vec::new(),
            ru: Vec::new(),
            ru_swap: Vec::new(),
            su: Vec::new(),
            rw: Vec::new(),
            row_pivot: Vec::new(),
            p0: SMatrix::zeros(),
            p0_swap: [0; NX],
            pw0: Vec::new(),
            sww: Vec::new(),
            sww_swap: Vec::new(),
            pw_cur: Vec::new(),
            zw_cur: Vec::new(),
            y: Vec::new(),
            t: Vec::new(),
            stop_early: false,
            split_min_rows: SPLIT_MIN_ROWS,
            split: 0,
            low: None,
            analysed: false,
            factored: false,
        }
    }

    /// The factorisation that splits its stages in two segments from `rows` KKT rows on (the
    /// default is the band's [`SPLIT_MIN_ROWS`]): `0` always splits a horizon of two stages or
    /// more, `usize::MAX` never does. The split point, stage `N / 2`, depends on the horizon
    /// alone: one thread gives the same bits as two.
    pub fn with_split_min_rows(mut self, rows: usize) -> Self {
        self.split_min_rows = rows;
        self
    }

    /// Where every index is: fills the index maps and the stage rows from the roles.
    fn place(&mut self) -> Result<(), LinsolveError> {
        let (n_st, nw) = (self.horizon, self.nw);
        if n_st == 0 {
            return refuse("no stages");
        }
        let unset = usize::MAX;
        self.x_at = vec![unset; (n_st + 1) * NX];
        self.u_at = vec![unset; n_st * NU];
        self.w_at = vec![unset; nw];
        self.dyn_at = vec![unset; n_st * NX];
        let mut row_stage = Vec::new();
        let mut slack_rows = Vec::new();
        let once = |v: &mut Vec<usize>, at: usize, p: usize, what: &str| {
            if at >= v.len() || v[at] != unset {
                return refuse(format!("index {p}: {what} out of range or given twice"));
            }
            v[at] = p;
            Ok(())
        };
        for (p, role) in self.roles.iter().enumerate() {
            match *role {
                StageRole::State { stage, i } if i < NX => {
                    once(&mut self.x_at, stage * NX + i, p, "a state entry")?
                }
                StageRole::Control { stage, i } if i < NU => {
                    once(&mut self.u_at, stage * NU + i, p, "a control entry")?
                }
                StageRole::Border { i } => once(&mut self.w_at, i, p, "a border entry")?,
                StageRole::Dynamics { stage, i } if i < NX => {
                    once(&mut self.dyn_at, stage * NX + i, p, "a dynamics row")?
                }
                StageRole::StageRow { stage } if stage <= n_st => row_stage.push((stage, p)),
                StageRole::Slack { row } => slack_rows.push((p, row)),
                other => {
                    return refuse(format!("index {p} has no place in the stages ({other:?})"));
                }
            }
        }
        for (what, v) in [
            ("a state entry", &self.x_at),
            ("a control entry", &self.u_at),
            ("a border entry", &self.w_at),
            ("a dynamics row", &self.dyn_at),
        ] {
            if let Some(q) = v.iter().position(|&p| p == unset) {
                return refuse(format!("{what} is missing (number {q}; a fixed variable?)"));
            }
        }
        // The stage rows in stage order, then the slacks with their row's number.
        row_stage.sort_unstable();
        self.row_start = vec![0; n_st + 2];
        for &(k, _) in &row_stage {
            self.row_start[k + 1] += 1;
        }
        for k in 0..=n_st {
            self.row_start[k + 1] += self.row_start[k];
        }
        let stage_len = self.off.len;
        let row_len = NX + NU + nw + 1;
        let split = n_st >= 2 && self.dim >= self.split_min_rows;
        self.split = if split { n_st / 2 } else { 0 };
        // The backward recursion's stages from the separator's on, then its rows.
        let rows0 = (n_st + 1 - self.split) * stage_len;
        // The lower segment's rows go to its own storage, after its stage blocks.
        let low_rows = self.row_start[self.split];
        let low_rows0 = self.split * stage_len;
        self.rows = row_stage
            .iter()
            .enumerate()
            .map(|(r, &(_, index))| StageRowAt {
                index,
                at: if r < low_rows {
                    LOW | (low_rows0 + r * row_len)
                } else {
                    rows0 + (r - low_rows) * row_len
                },
            })
            .collect();
        let mut number = vec![unset; self.roles.len()];
        for (r, row) in self.rows.iter().enumerate() {
            number[row.index] = r;
        }
        let slacks0 = rows0 + (self.rows.len() - low_rows) * row_len;
        self.slacks = Vec::with_capacity(slack_rows.len());
        for (t, &(index, row)) in slack_rows.iter().enumerate() {
            let r = number.get(row).copied().unwrap_or(unset);
            if r == unset {
                return refuse(format!("slack {index}: its row {row} is not a stage row"));
            }
            self.slacks.push(SlackAt {
                index,
                row: r,
                at: slacks0 + 2 * t,
            });
        }
        self.ww_at = slacks0 + 2 * self.slacks.len();
        self.blocks = vec![0.0; self.ww_at + nw * nw];
        self.low = (self.split > 0).then(|| {
            let m = self.split;
            let rows = self.rows[..low_rows]
                .iter()
                .map(|r| StageRowAt {
                    index: r.index,
                    at: r.at & !LOW,
                })
                .collect();
            let maps = (
                &self.x_at[..],
                &self.u_at[..],
                &self.dyn_at[..],
                &self.w_at[..],
            );
            Lower::new(m, self.off, rows, self.row_start[..=m].to_vec(), maps)
        });
        Ok(())
    }

    /// The places in the block storage of the matrix entry at `(p, q)`, or why it has none.
    fn destination(&self, p: usize, q: usize, number: &[u32]) -> Result<[u32; 2], String> {
        use StageRole::*;
        let (nz, nw) = (NX + NU, self.nw);
        let o = self.off;
        let m = self.split;
        let stage = |k: usize| {
            if k < m {
                LOW | (k * o.len)
            } else {
                (k - m) * o.len
            }
        };
        let pair = |at: usize, i: usize, j: usize, rows: usize| {
            let (a, b) = (at + i + j * rows, at + j + i * rows);
            [a as u32, if a == b { NONE } else { b as u32 }]
        };
        let one = |at: usize| [at as u32, NONE];
        // The position of a state or control entry in the stage's (x, u), and its stage.
        let z = |role: StageRole| match role {
            State { stage, i } => Some((stage, i)),
            Control { stage, i } => Some((stage, NX + i)),
            _ => None,
        };
        let (rp, rq) = (self.roles[p], self.roles[q]);
        let bad = || Err(format!("entry ({p}, {q}) couples {rp:?} and {rq:?}"));
        for (ra, rb, a, b) in [(rp, rq, p, q), (rq, rp, q, p)] {
            match (ra, rb) {
                (State { stage: k, i }, State { stage: l, i: j }) if k == l => {
                    return Ok(pair(stage(k) + o.q, i, j, NX));
                }
                (Control { stage: k, i }, State { stage: l, i: j }) if k == l => {
                    return Ok(one(stage(k) + o.s + i + j * NU));
                }
                (Control { stage: k, i }, Control { stage: l, i: j }) if k == l => {
                    return Ok(pair(stage(k) + o.r, i, j, NU));
                }
                (Border { i }, Border { i: j }) => return Ok(pair(self.ww_at, i, j, nw)),
                (Border { i: g }, other) => {
                    if let Some((k, at)) = z(other) {
                        return Ok(one(stage(k) + o.zw + at + g * nz));
                    }
                }
                (Dynamics { stage: k, i }, State { stage: l, i: j }) if l == k + 1 => {
                    return Ok(one(stage(k) + o.c + i + j * NX));
                }
                (Dynamics { stage: k, i }, State { stage: l, i: j }) if l == k => {
                    return Ok(one(stage(k) + o.a + i + j * NX));
                }
                (Dynamics { stage: k, i }, Control { stage: l, i: j }) if l == k => {
                    return Ok(one(stage(k) + o.b + i + j * NX));
                }
                (Dynamics { stage: k, i }, Dynamics { .. }) if a == b => {
                    return Ok(one(stage(k) + o.e + i));
                }
                (StageRow { stage: k }, other) => {
                    let row = self.rows[number[a] as usize];
                    match other {
                        StageRow { .. } if a == b => return Ok(one(row.at + nz + nw)),
                        Border { i } => return Ok(one(row.at + nz + i)),
                        Slack { row: of } if of == a => {
                            let t = number[b] as usize;
                            return Ok(one(self.slacks[t].at + 1));
                        }
                        _ => {
                            if let Some((l, at)) = z(other)
                                && l == k
                            {
                                return Ok(one(row.at + at));
                            }
                        }
                    }
                }
                (Slack { .. }, Slack { .. }) if a == b => {
                    return Ok(one(self.slacks[number[a] as usize].at));
                }
                _ => {}
            }
        }
        bad()
    }

    /// The factor storage and the scratch, sized once.
    fn allocate(&mut self) {
        // The backward recursion's stages: from the separator's on.
        let (n_st, nw, nz) = (self.horizon - self.split, self.nw, NX + NU);
        self.pair = vec![0.0; n_st * 4 * NX * NX];
        self.pair_swap = vec![0; n_st * 2 * NX];
        self.fast = vec![None; n_st];
        self.pw = vec![0.0; n_st * NX * nw];
        self.ru = vec![SMatrix::zeros(); n_st];
        self.ru_swap = vec![[0; NU]; n_st];
        self.su = vec![SMatrix::zeros(); n_st];
        self.rw = vec![0.0; n_st * NU * nw];
        self.row_pivot = vec![0.0; self.rows.len()];
        self.pw0 = vec![0.0; NX * nw];
        self.sww = vec![0.0; nw * nw];
        self.sww_swap = vec![0; nw];
        self.pw_cur = vec![0.0; NX * nw];
        self.zw_cur = vec![0.0; nz * nw];
        self.y = vec![0.0; 2 * NX * (nz + nw)];
        self.t = vec![0.0; 2 * NX + nw + NU];
    }

    fn mat<const R: usize, const C: usize>(&self, at: usize) -> SMatrix<f64, R, C> {
        SMatrix::from_column_slice(&self.blocks[at..at + R * C])
    }

    fn vec_at<const R: usize>(&self, at: usize) -> SVector<f64, R> {
        SVector::from_column_slice(&self.blocks[at..at + R])
    }

    /// Eliminates the rows of stage `k` into the stage's Hessian block `(q, s, r)`, its border
    /// coupling `zw_cur` (`(NX + NU) x nw`) and the border's block `sww`; counts their pivots.
    /// `false` at a zero pivot.
    fn eliminate_rows(
        &mut self,
        k: usize,
        h: &mut StageBlock<NX, NU>,
        inertia: &mut Inertia,
    ) -> bool {
        let rows = self.row_start[k]..self.row_start[k + 1];
        eliminate_rows(
            &self.blocks,
            &self.rows[rows.clone()],
            &mut self.row_pivot[rows],
            h,
            (&mut self.zw_cur, &mut self.sww, self.nw),
            inertia,
        )
    }

    /// Whether the pivots taken down to stage `k` (its rows, `u_k`, and every later stage's
    /// variables and rows) show more negative eigenvalues than constraint rows: then the
    /// matrix needs a larger `delta_w`, whatever the rest gives. With the rows' diagonal `D`
    /// negative and `K = [H J^T; J D]`, `K` has `m + neg(H + J^T |D|^-1 J)` negative
    /// eigenvalues (Haynsworth); every row with an entry in an eliminated variable is
    /// eliminated here, so the eliminated block's pivots are `m_B + neg(M_B)` negative with
    /// `M_B` a principal submatrix of `H + J^T |D|^-1 J`, and more than `m_B` mean the
    /// whole has more than `m` (as the band's early stop, `BandLdlt::watch_negative_rows`).
    fn wrong_so_far(&self, k: usize, inertia: &Inertia) -> bool {
        let rows = self.row_start[self.horizon + 1] - self.row_start[k];
        inertia.negative > rows + NX * (self.horizon - k)
    }

    /// The numeric factorisation after the gather: the recursion of the module's
    /// documentation, with the lower segment `low` (a split factorisation's stages `0..m`)
    /// on a second thread; why it ended early, with the pivots counted so far.
    fn recursion(&mut self, low: Option<&mut Lower<NX, NU>>) -> Result<Inertia, Halt> {
        let nw = self.nw;
        let mut inertia = Inertia::default();
        self.sww
            .copy_from_slice(&self.blocks[self.ww_at..self.ww_at + nw * nw]);
        // 1. The slacks, condensed into their rows' pivots.
        self.row_pivot.fill(0.0);
        // The early stop's argument needs the slacks' pivots positive (see `wrong_so_far`).
        let mut watch = self.stop_early;
        for t in 0..self.slacks.len() {
            let s = self.slacks[t];
            let (d, a) = (self.blocks[s.at], self.blocks[s.at + 1]);
            if d == 0.0 || !d.is_finite() {
                return Err(Halt::Singular(inertia));
            }
            count(&mut inertia, d);
            watch &= d > 0.0;
            self.row_pivot[s.row] -= a * a / d;
        }
        // 2.-4. The stages, in one sweep or in two segments joined at x_m.
        let Some(low) = low else {
            let p = self.sweep(inertia, watch)?;
            return self.separator(p.0, p.1);
        };
        let shifts = low.row_pivot.len();
        low.row_pivot.copy_from_slice(&self.row_pivot[..shifts]);
        let (top, bottom) = rayon::join(|| self.sweep(inertia, watch), || low.factor(watch));
        let (p, inertia) = match (top, bottom) {
            (Ok((p, taken)), Ok(more)) => (p, plus(taken, more)),
            (top, bottom) => return Err(joined(top.map(|(_, i)| i), bottom)),
        };
        for (pw, more) in self.pw_cur.iter_mut().zip(&low.pwf) {
            *pw += more;
        }
        for (s, more) in self.sww.iter_mut().zip(&low.sww) {
            *s += more;
        }
        self.separator(symmetric(p + low.pf), inertia)
    }

    /// The backward recursion from stage `N` down to the separator stage `m` (0 for one
    /// sweep), after the slacks' pivots `inertia`: the separator state's block (its border
    /// coupling in `pw_cur`) and the pivots counted; with `watch`, it stops at the first stage
    /// whose pivots show the inertia wrong.
    fn sweep(
        &mut self,
        mut inertia: Inertia,
        watch: bool,
    ) -> Result<(SMatrix<f64, NX, NX>, Inertia), Halt> {
        let (n_st, nw, nz) = (self.horizon, self.nw, NX + NU);
        let o = self.off;
        // 2. Stage N: x_N's block and the terminal rows.
        let base = (n_st - self.split) * o.len;
        let mut h = (
            self.mat::<NX, NX>(base + o.q),
            SMatrix::<f64, NU, NX>::zeros(),
            SMatrix::<f64, NU, NU>::identity(),
        );
        self.zw_cur.fill(0.0);
        for g in 0..nw {
            for i in 0..NX {
                self.zw_cur[i + g * nz] = self.blocks[base + o.zw + i + g * nz];
            }
        }
        if !self.eliminate_rows(n_st, &mut h, &mut inertia) {
            return Err(Halt::Singular(inertia));
        }
        let mut p = symmetric(h.0);
        for g in 0..nw {
            for i in 0..NX {
                self.pw_cur[i + g * NX] = self.zw_cur[i + g * nz];
            }
        }
        for k in (self.split..n_st).rev() {
            let base = (k - self.split) * o.len;
            let mut h = (
                self.mat::<NX, NX>(base + o.q),
                self.mat::<NU, NX>(base + o.s),
                self.mat::<NU, NU>(base + o.r),
            );
            self.zw_cur
                .copy_from_slice(&self.blocks[base + o.zw..base + o.zw + nz * nw]);
            if !self.eliminate_rows(k, &mut h, &mut inertia) {
                return Err(Halt::Singular(inertia));
            }
            // 3. The pair (x_{k+1}, lambda_{k+1}).
            let Some(pair) = self.eliminate_pair(k, &p, &mut h) else {
                return Err(Halt::Singular(inertia));
            };
            add(&mut inertia, pair);
            // 4. u_k.
            let Some(ru) = self.eliminate_control(k, &mut h) else {
                return Err(Halt::Singular(inertia));
            };
            add(&mut inertia, ru);
            p = symmetric(h.0);
            if watch && self.wrong_so_far(k, &inertia) {
                return Err(Halt::WrongInertia(inertia));
            }
        }
        Ok((p, inertia))
    }

    /// The last step: the separator state `x_m` (`x_0` for one sweep) with its block `p`,
    /// then the border's Schur complement; the inertia with theirs added.
    fn separator(
        &mut self,
        p: SMatrix<f64, NX, NX>,
        mut inertia: Inertia,
    ) -> Result<Inertia, Halt> {
        let nw = self.nw;
        self.p0 = p;
        let Some(p0) = dense::factor(self.p0.as_mut_slice(), NX, &mut self.p0_swap) else {
            return Err(Halt::Singular(inertia));
        };
        add(&mut inertia, p0);
        self.pw0.copy_from_slice(&self.pw_cur);
        for g in 0..nw {
            let col = &mut self.t[..NX];
            col.copy_from_slice(&self.pw0[g * NX..(g + 1) * NX]);
            dense::solve(self.p0.as_slice(), NX, &self.p0_swap, col);
            for h2 in g..nw {
                let d: f64 = (0..NX).map(|i| self.pw0[i + h2 * NX] * col[i]).sum();
                self.sww[h2 + g * nw] -= d;
            }
        }
        if nw > 0 {
            symmetrise(&mut self.sww, nw);
            let Some(s) = dense::factor(&mut self.sww, nw, &mut self.sww_swap) else {
                return Err(Halt::Singular(inertia));
            };
            add(&mut inertia, s);
        }
        Ok(inertia)
    }

    /// Eliminates the pair `(x_{k+1}, lambda_{k+1})` with `x_{k+1}`'s block `p` and border
    /// coupling `pw_cur` into stage `k`'s block `h`, `zw_cur` and `sww`; the pair block's
    /// inertia, `None` when it is singular.
    fn eliminate_pair(
        &mut self,
        k: usize,
        p: &SMatrix<f64, NX, NX>,
        h: &mut StageBlock<NX, NU>,
    ) -> Option<Inertia> {
        let j = k - self.split;
        let (nw, nz, n2) = (self.nw, NX + NU, 2 * NX);
        let o = self.off;
        let base = (k - self.split) * o.len;
        let c: SMatrix<f64, NX, NX> = self.mat(base + o.c);
        let a: SMatrix<f64, NX, NX> = self.mat(base + o.a);
        let b: SMatrix<f64, NX, NU> = self.mat(base + o.b);
        let e: SVector<f64, NX> = self.vec_at(base + o.e);
        self.fast[j] = None;
        let delta = -e[0];
        if delta >= 0.0
            && e.iter().all(|&v| v == e[0])
            && let Some(g) = c.try_inverse()
        {
            return self.eliminate_pair_fast(k, p, h, (a, b, g), delta);
        }
        let m = &mut self.pair[j * n2 * n2..(j + 1) * n2 * n2];
        for j in 0..NX {
            for i in 0..NX {
                m[i + j * n2] = p[(i, j)];
                m[NX + i + j * n2] = c[(i, j)];
                m[j + (NX + i) * n2] = c[(i, j)];
                m[NX + i + (NX + j) * n2] = if i == j { e[i] } else { 0.0 };
            }
        }
        let swap = &mut self.pair_swap[j * n2..(j + 1) * n2];
        let inertia = dense::factor(m, n2, swap)?;
        let (m, swap) = (&self.pair[j * n2 * n2..(j + 1) * n2 * n2], &*swap);
        self.pw[j * NX * nw..(j + 1) * NX * nw].copy_from_slice(&self.pw_cur);
        // Y = M^-1 N, N = [[0, Pw], [D, 0]] with D = [A B]: one column per (x_k, u_k) entry,
        // then per border entry.
        let d = |i: usize, j: usize| if j < NX { a[(i, j)] } else { b[(i, j - NX)] };
        for j in 0..nz + nw {
            let y = &mut self.y[j * n2..(j + 1) * n2];
            for i in 0..NX {
                y[i] = if j < nz {
                    0.0
                } else {
                    self.pw_cur[i + (j - nz) * NX]
                };
                y[NX + i] = if j < nz { d(i, j) } else { 0.0 };
            }
            dense::solve(m, n2, swap, y);
        }
        // [H Zw; Zw^T Sww] -= N^T Y.
        let lam = |y: &[f64], i: usize| (0..NX).map(|r| d(r, i) * y[NX + r]).sum::<f64>();
        for j in 0..nz {
            let y = &self.y[j * n2..(j + 1) * n2];
            for i in j..nz {
                let v = lam(y, i);
                sub_z(h, i, j, v);
                if i != j {
                    sub_z(h, j, i, v);
                }
            }
        }
        for g in 0..nw {
            let y = &self.y[(nz + g) * n2..(nz + g + 1) * n2];
            for i in 0..nz {
                self.zw_cur[i + g * nz] -= lam(y, i);
            }
            for h2 in g..nw {
                let v: f64 = (0..NX).map(|r| self.pw_cur[r + h2 * NX] * y[r]).sum();
                self.sww[h2 + g * nw] -= v;
            }
        }
        Some(inertia)
    }

    /// [`Self::eliminate_pair`] where the dynamics rows' diagonal is `-delta I` and `C_k` has
    /// the inverse `G`: with `y = C_k x_{k+1}` the pair block is congruent to
    /// `[[P~, I], [I, -delta I]]`, `P~ = G^T P G`, whose inverse has the blocks `delta F^-1`,
    /// `F^-1`, `-F^-1 P~` with `F = I + delta P~`, and whose inertia is `nx` negative pivots
    /// and `F`'s (Schur complement on `-delta I`, scaled by `delta`; at `delta = 0` `F = I`).
    /// Static `nx x nx` blocks only, and no `1 / delta`.
    fn eliminate_pair_fast(
        &mut self,
        k: usize,
        p: &SMatrix<f64, NX, NX>,
        h: &mut StageBlock<NX, NU>,
        (a, b, g): (
            SMatrix<f64, NX, NX>,
            SMatrix<f64, NX, NU>,
            SMatrix<f64, NX, NX>,
        ),
        delta: f64,
    ) -> Option<Inertia> {
        let j = k - self.split;
        let (nw, nz) = (self.nw, NX + NU);
        let pt = symmetric(g.tr_mul(&(p * g)));
        let f = SMatrix::<f64, NX, NX>::identity() + pt * delta;
        let (fi, finv) = invert(f)?;
        let inertia = Inertia {
            positive: fi.positive,
            negative: fi.negative + NX,
            zero: 0,
        };
        let inv = PairInverse {
            xx: symmetric(g * (finv * delta) * g.transpose()),
            lx: finv * g.transpose(),
            ll: symmetric(-(finv * pt)),
        };
        self.fast[j] = Some(inv);
        self.pw[j * NX * nw..(j + 1) * NX * nw].copy_from_slice(&self.pw_cur);
        // [H Zw; Zw^T Sww] -= N^T M^-1 N, N = [[0, Pw], [D, 0]] with D = [A B].
        let (lla, llb) = (inv.ll * a, inv.ll * b);
        h.0 -= a.tr_mul(&lla);
        h.1 -= b.tr_mul(&lla);
        h.2 -= b.tr_mul(&llb);
        let pw = MatrixView::from_slice_generic(&self.pw_cur[..], Const::<NX>, Dyn(nw));
        for gi in 0..nw {
            let pwg = pw.column(gi);
            let lam = inv.lx * pwg;
            let (dx, du) = (a.tr_mul(&lam), b.tr_mul(&lam));
            for i in 0..NX {
                self.zw_cur[i + gi * nz] -= dx[i];
            }
            for i in 0..NU {
                self.zw_cur[NX + i + gi * nz] -= du[i];
            }
            let v = inv.xx * pwg;
            for h2 in gi..nw {
                self.sww[h2 + gi * nw] -= pw.column(h2).dot(&v);
            }
        }
        Some(inertia)
    }

    /// Eliminates `u_k` from stage `k`'s block `h` (then `h.0` is `P_k`) and the border
    /// coupling `zw_cur` (then `pw_cur` is `x_k`'s); `R~`'s inertia, `None` when singular.
    fn eliminate_control(&mut self, k: usize, h: &mut StageBlock<NX, NU>) -> Option<Inertia> {
        let j = k - self.split;
        let (nw, nz) = (self.nw, NX + NU);
        let mut ru = symmetric(h.2);
        let mut swap = [0; NU];
        let inertia = dense::factor(ru.as_mut_slice(), NU, &mut swap)?;
        self.ru[j] = ru;
        self.ru_swap[j] = swap;
        self.su[j] = h.1;
        // X1 = R~^-1 S~, P = Q~ - S~^T X1.
        let mut x1 = h.1;
        for j in 0..NX {
            let col = &mut x1.as_mut_slice()[j * NU..(j + 1) * NU];
            dense::solve(ru.as_slice(), NU, &swap, col);
        }
        h.0 -= h.1.transpose() * x1;
        let rw = &mut self.rw[j * NU * nw..(j + 1) * NU * nw];
        for g in 0..nw {
            for i in 0..NU {
                rw[i + g * NU] = self.zw_cur[NX + i + g * nz];
            }
        }
        for g in 0..nw {
            let x2 = &mut self.t[..NU];
            x2.copy_from_slice(&rw[g * NU..(g + 1) * NU]);
            dense::solve(ru.as_slice(), NU, &swap, x2);
            // Pw = Zw_x - S~^T X2, Sww -= Rw^T X2.
            for i in 0..NX {
                let v: f64 = (0..NU).map(|r| h.1[(r, i)] * x2[r]).sum();
                self.pw_cur[i + g * NX] = self.zw_cur[i + g * nz] - v;
            }
            for h2 in g..nw {
                let v: f64 = (0..NU).map(|r| rw[r + h2 * NU] * x2[r]).sum();
                self.sww[h2 + g * nw] -= v;
            }
        }
        Some(inertia)
    }

    /// The entries of `b` at `at`.
    fn gather<const R: usize>(b: &[f64], at: &[usize]) -> SVector<f64, R> {
        SVector::from_fn(|i, _| b[at[i]])
    }

    /// The forward half of a solve: `b` (KKT order) becomes `L^-1 P b` blockwise, the
    /// border's entries solved.
    fn forward(&mut self, b: &mut [f64]) {
        let (nw, m) = (self.nw, self.split);
        for s in &self.slacks {
            let (d, a) = (self.blocks[s.at], self.blocks[s.at + 1]);
            b[self.rows[s.row].index] -= a * b[s.index] / d;
        }
        match self.low.take() {
            Some(mut low) => {
                // The lower segment on its own copy: its contributions to x_m and the border
                // are collected from zero and added once it is done.
                let own = low.own();
                for (v, &i) in low.b[..own].iter_mut().zip(&low.kkt) {
                    *v = b[i];
                }
                low.b[own..].fill(0.0);
                rayon::join(|| self.forward_stages(b), || low.forward());
                for (v, &i) in low.b[own..].iter().zip(&low.kkt[own..]) {
                    b[i] += v;
                }
                self.low = Some(low);
            }
            None => self.forward_stages(b),
        }
        let mut t0: SVector<f64, NX> = Self::gather(b, &self.x_at[m * NX..(m + 1) * NX]);
        dense::solve(self.p0.as_slice(), NX, &self.p0_swap, t0.as_mut_slice());
        for g in 0..nw {
            let v: f64 = (0..NX).map(|i| self.pw0[i + g * NX] * t0[i]).sum();
            b[self.w_at[g]] -= v;
        }
        if nw > 0 {
            let tw = &mut self.t[..nw];
            for g in 0..nw {
                tw[g] = b[self.w_at[g]];
            }
            dense::solve(&self.sww, nw, &self.sww_swap, tw);
            for g in 0..nw {
                b[self.w_at[g]] = tw[g];
            }
        }
    }

    /// The forward half's backward recursion: stages `N` down to the separator's.
    fn forward_stages(&mut self, b: &mut [f64]) {
        let (n_st, nw, n2) = (self.horizon, self.nw, 2 * NX);
        let o = self.off;
        self.rows_forward(n_st, b);
        for k in (self.split..n_st).rev() {
            let j = k - self.split;
            self.rows_forward(k, b);
            // The pair: t = M^-1 [b_x(k+1); b_lambda(k+1)].
            let t = &mut self.t[..n2];
            for i in 0..NX {
                t[i] = b[self.x_at[(k + 1) * NX + i]];
                t[NX + i] = b[self.dyn_at[k * NX + i]];
            }
            let m = &self.pair[j * n2 * n2..(j + 1) * n2 * n2];
            pair_solve(&self.fast[j], m, &self.pair_swap[j * n2..(j + 1) * n2], t);
            let base = (k - self.split) * o.len;
            let a: SMatrix<f64, NX, NX> = self.mat(base + o.a);
            let bm: SMatrix<f64, NX, NU> = self.mat(base + o.b);
            let tl = SVector::<f64, NX>::from_column_slice(&self.t[NX..n2]);
            let (dx, du) = (a.transpose() * tl, bm.transpose() * tl);
            for i in 0..NX {
                b[self.x_at[k * NX + i]] -= dx[i];
            }
            for i in 0..NU {
                b[self.u_at[k * NU + i]] -= du[i];
            }
            let pw = &self.pw[j * NX * nw..(j + 1) * NX * nw];
            for g in 0..nw {
                let v: f64 = (0..NX).map(|i| pw[i + g * NX] * self.t[i]).sum();
                b[self.w_at[g]] -= v;
            }
            // u_k: t = R~^-1 b_u.
            let mut tu: SVector<f64, NU> = Self::gather(b, &self.u_at[k * NU..(k + 1) * NU]);
            dense::solve(
                self.ru[j].as_slice(),
                NU,
                &self.ru_swap[j],
                tu.as_mut_slice(),
            );
            let dx = self.su[j].transpose() * tu;
            for i in 0..NX {
                b[self.x_at[k * NX + i]] -= dx[i];
            }
            let rw = &self.rw[j * NU * nw..(j + 1) * NU * nw];
            for g in 0..nw {
                let v: f64 = (0..NU).map(|i| rw[i + g * NU] * tu[i]).sum();
                b[self.w_at[g]] -= v;
            }
        }
    }

    /// The rows of stage `k` in the forward half.
    fn rows_forward(&self, k: usize, b: &mut [f64]) {
        let (nz, nw) = (NX + NU, self.nw);
        for r in self.row_start[k]..self.row_start[k + 1] {
            let row = self.rows[r];
            let t = b[row.index] / self.row_pivot[r];
            let c = &self.blocks[row.at..row.at + nz + nw];
            for i in 0..NX {
                b[self.x_at[k * NX + i]] -= c[i] * t;
            }
            if k < self.horizon {
                for i in 0..NU {
                    b[self.u_at[k * NU + i]] -= c[NX + i] * t;
                }
            }
            for g in 0..nw {
                b[self.w_at[g]] -= c[nz + g] * t;
            }
        }
    }

    /// The rows of stage `k` in the backward half.
    fn rows_backward(&self, k: usize, b: &mut [f64]) {
        let (nz, nw) = (NX + NU, self.nw);
        for r in self.row_start[k]..self.row_start[k + 1] {
            let row = self.rows[r];
            let c = &self.blocks[row.at..row.at + nz + nw];
            let mut v = b[row.index];
            for i in 0..NX {
                v -= c[i] * b[self.x_at[k * NX + i]];
            }
            if k < self.horizon {
                for i in 0..NU {
                    v -= c[NX + i] * b[self.u_at[k * NU + i]];
                }
            }
            for g in 0..nw {
                v -= c[nz + g] * b[self.w_at[g]];
            }
            b[row.index] = v / self.row_pivot[r];
        }
    }

    /// The backward half: from the border's solution back to the slacks.
    fn backward(&mut self, b: &mut [f64]) {
        let (nw, m) = (self.nw, self.split);
        let w = |b: &[f64], g: usize| b[self.w_at[g]];
        let sep = &self.x_at[m * NX..(m + 1) * NX];
        let mut v0: SVector<f64, NX> = Self::gather(b, sep);
        for i in 0..NX {
            for g in 0..nw {
                v0[i] -= self.pw0[i + g * NX] * w(b, g);
            }
        }
        dense::solve(self.p0.as_slice(), NX, &self.p0_swap, v0.as_mut_slice());
        for i in 0..NX {
            b[sep[i]] = v0[i];
        }
        match self.low.take() {
            Some(mut low) => {
                let own = low.own();
                for (v, &i) in low.b[own..].iter_mut().zip(&low.kkt[own..]) {
                    *v = b[i];
                }
                rayon::join(|| self.backward_stages(b), || low.backward());
                for (v, &i) in low.b[..own].iter().zip(&low.kkt) {
                    b[i] = *v;
                }
                self.low = Some(low);
            }
            None => self.backward_stages(b),
        }
        for s in &self.slacks {
            let (d, a) = (self.blocks[s.at], self.blocks[s.at + 1]);
            b[s.index] = (b[s.index] - a * b[self.rows[s.row].index]) / d;
        }
    }

    /// The backward half's forward pass: the separator's stage up to `N`.
    fn backward_stages(&mut self, b: &mut [f64]) {
        let (n_st, nw, n2) = (self.horizon, self.nw, 2 * NX);
        let o = self.off;
        let w = |b: &[f64], g: usize| b[self.w_at[g]];
        for k in self.split..n_st {
            let j = k - self.split;
            let x: SVector<f64, NX> = Self::gather(b, &self.x_at[k * NX..(k + 1) * NX]);
            let mut vu: SVector<f64, NU> = Self::gather(b, &self.u_at[k * NU..(k + 1) * NU]);
            vu -= self.su[j] * x;
            let rw = &self.rw[j * NU * nw..(j + 1) * NU * nw];
            for i in 0..NU {
                for g in 0..nw {
                    vu[i] -= rw[i + g * NU] * w(b, g);
                }
            }
            dense::solve(
                self.ru[j].as_slice(),
                NU,
                &self.ru_swap[j],
                vu.as_mut_slice(),
            );
            for i in 0..NU {
                b[self.u_at[k * NU + i]] = vu[i];
            }
            // The pair: [b_x(k+1) - Pw y_w; b_lambda - D y_z].
            let base = (k - self.split) * o.len;
            let a: SMatrix<f64, NX, NX> = self.mat(base + o.a);
            let bm: SMatrix<f64, NX, NU> = self.mat(base + o.b);
            let dz = a * x + bm * vu;
            let pw = &self.pw[j * NX * nw..(j + 1) * NX * nw];
            let t = &mut self.t[..n2];
            for i in 0..NX {
                let mut v = b[self.x_at[(k + 1) * NX + i]];
                for g in 0..nw {
                    v -= pw[i + g * NX] * b[self.w_at[g]];
                }
                t[i] = v;
                t[NX + i] = b[self.dyn_at[k * NX + i]] - dz[i];
            }
            let m = &self.pair[j * n2 * n2..(j + 1) * n2 * n2];
            pair_solve(&self.fast[j], m, &self.pair_swap[j * n2..(j + 1) * n2], t);
            for i in 0..NX {
                b[self.x_at[(k + 1) * NX + i]] = t[i];
                b[self.dyn_at[k * NX + i]] = t[NX + i];
            }
            self.rows_backward(k, b);
        }
        self.rows_backward(n_st, b);
    }
}

/// Eliminates the stage rows `rows` (coefficients in `blocks`; `row_pivot` holds their
/// condensed slacks' shifts and receives their pivots) into a stage's Hessian block `h`, its
/// border coupling `zw` (`(NX + NU) x nw`) and the border's block `sww`; counts their pivots.
/// `false` at a zero pivot.
fn eliminate_rows<const NX: usize, const NU: usize>(
    blocks: &[f64],
    rows: &[StageRowAt],
    row_pivot: &mut [f64],
    h: &mut StageBlock<NX, NU>,
    (zw, sww, nw): (&mut [f64], &mut [f64], usize),
    inertia: &mut Inertia,
) -> bool {
    let nz = NX + NU;
    for (row, pivot) in rows.iter().zip(row_pivot) {
        let at = row.at;
        let e = blocks[at + nz + nw] + *pivot;
        if e == 0.0 || !e.is_finite() {
            return false;
        }
        *pivot = e;
        count(inertia, e);
        let inv = 1.0 / e;
        let cx = SVector::<f64, NX>::from_column_slice(&blocks[at..at + NX]);
        let cu = SVector::<f64, NU>::from_column_slice(&blocks[at + NX..at + nz]);
        let (sx, su) = (cx * inv, cu * inv);
        h.0 -= sx * cx.transpose();
        h.1 -= su * cx.transpose();
        h.2 -= su * cu.transpose();
        let cz = &blocks[at..at + nz];
        let cw = &blocks[at + nz..at + nz + nw];
        for g in 0..nw {
            let sg = cw[g] * inv;
            for i in 0..nz {
                zw[i + g * nz] -= cz[i] * sg;
            }
            for h2 in g..nw {
                sww[h2 + g * nw] -= cw[h2] * sg;
            }
        }
    }
    true
}

/// Every place of `blocks` from its slot of `values` (`source`), zero where no slot reaches:
/// `0.0 + value`, the bits of adding each value into zeroed storage.
fn gather(blocks: &mut [f64], source: &[u32], values: &[f64]) {
    for (b, &p) in blocks.iter_mut().zip(source) {
        *b = if p == NONE {
            0.0
        } else {
            0.0 + values[p as usize]
        };
    }
}

/// The inertia and the inverse of the symmetric block `m` (its lower triangle), by the
/// Bunch-Kaufman factorisation; `None` when it is singular.
#[inline(always)]
fn invert<const R: usize>(m: SMatrix<f64, R, R>) -> Option<(Inertia, SMatrix<f64, R, R>)> {
    let mut f = symmetric(m);
    let mut swap = [0; R];
    let inertia = dense::factor(f.as_mut_slice(), R, &mut swap)?;
    let mut inv = SMatrix::<f64, R, R>::identity();
    for j in 0..R {
        dense::solve(
            f.as_slice(),
            R,
            &swap,
            &mut inv.as_mut_slice()[j * R..(j + 1) * R],
        );
    }
    Some((inertia, symmetric(inv)))
}

/// Adds the sign of the pivot `d` (nonzero) to `inertia`.
fn count(inertia: &mut Inertia, d: f64) {
    if d > 0.0 {
        inertia.positive += 1;
    } else {
        inertia.negative += 1;
    }
}

/// Why a split factorisation ended when one segment or both did: the pivots of both, and
/// a wrong inertia if either showed one.
fn joined(a: Result<Inertia, Halt>, b: Result<Inertia, Halt>) -> Halt {
    let part = |r| match r {
        Ok(i) | Err(Halt::Singular(i)) => (i, false),
        Err(Halt::WrongInertia(i)) => (i, true),
    };
    let ((a, wrong_a), (b, wrong_b)) = (part(a), part(b));
    if wrong_a || wrong_b {
        Halt::WrongInertia(plus(a, b))
    } else {
        Halt::Singular(plus(a, b))
    }
}

/// The sum of two pivot counts.
fn plus(mut a: Inertia, b: Inertia) -> Inertia {
    add(&mut a, b);
    a
}

fn add(inertia: &mut Inertia, more: Inertia) {
    inertia.positive += more.positive;
    inertia.negative += more.negative;
    inertia.zero += more.zero;
}

/// The matrix with its upper triangle replaced by its lower one: the recursion's updates
/// are symmetric only up to rounding, the pivot blocks must be exactly so.
fn symmetric<const R: usize>(mut m: SMatrix<f64, R, R>) -> SMatrix<f64, R, R> {
    for j in 0..R {
        for i in j + 1..R {
            m[(j, i)] = m[(i, j)];
        }
    }
    m
}

/// [`symmetric`] for a column-major `n x n` slice.
fn symmetrise(m: &mut [f64], n: usize) {
    for j in 0..n {
        for i in j + 1..n {
            m[j + i * n] = m[i + j * n];
        }
    }
}

/// Subtracts `v` from entry `(i, j)` of the stage block `[[Q, S^T], [S, R]]`.
fn sub_z<const NX: usize, const NU: usize>(h: &mut StageBlock<NX, NU>, i: usize, j: usize, v: f64) {
    match (i < NX, j < NX) {
        (true, true) => h.0[(i, j)] -= v,
        (false, true) => h.1[(i - NX, j)] -= v,
        (true, false) => {}
        (false, false) => h.2[(i - NX, j - NX)] -= v,
    }
}

impl<const NX: usize, const NU: usize> SymmetricFactorization for StageLdlt<NX, NU> {
    fn analyze(
        &mut self,
        pattern: &SymmetricPattern,
        _ordering: &Ordering,
    ) -> Result<(), LinsolveError> {
        self.analysed = false;
        self.factored = false;
        if pattern.n != self.roles.len() {
            return refuse(format!(
                "{} roles for a matrix of dimension {}",
                self.roles.len(),
                pattern.n
            ));
        }
        self.dim = pattern.n;
        self.place()?;
        // The number of each stage row and slack among its kind, for the destinations.
        let mut number = vec![u32::MAX; self.dim];
        for (r, row) in self.rows.iter().enumerate() {
            number[row.index] = r as u32;
        }
        for (t, s) in self.slacks.iter().enumerate() {
            number[s.index] = t as u32;
        }
        let low_len = self.low.as_ref().map_or(0, |l| l.blocks.len());
        if self.blocks.len().max(low_len) >= LOW {
            return refuse("the block storage exceeds 31-bit offsets");
        }
        self.slots = pattern.nnz();
        let mut source = vec![NONE; self.blocks.len()];
        let mut low_source = vec![NONE; low_len];
        for j in 0..pattern.n {
            for (p, &i) in pattern.row_idx[pattern.col_ptr[j]..pattern.col_ptr[j + 1]]
                .iter()
                .enumerate()
            {
                let slot = (pattern.col_ptr[j] + p) as u32;
                let d = self
                    .destination(i, j, &number)
                    .map_err(LinsolveError::NoStageStructure)?;
                for at in d.into_iter().filter(|&at| at != NONE) {
                    let at = at as usize;
                    let place = if at & LOW != 0 {
                        &mut low_source[at & !LOW]
                    } else {
                        &mut source[at]
                    };
                    if *place != NONE {
                        return refuse(format!("two entries at one place ({i}, {j})"));
                    }
                    *place = slot;
                }
            }
        }
        self.source = source;
        self.low_source = low_source;
        self.allocate();
        self.analysed = true;
        Ok(())
    }

    fn factor(&mut self, values: &[f64]) -> Result<Inertia, LinsolveError> {
        self.factored = false;
        if !self.analysed {
            return Err(LinsolveError::NotFactored);
        }
        if values.len() != self.slots {
            return Err(LinsolveError::WrongLength {
                expected: self.slots,
                got: values.len(),
            });
        }
        if !all_finite(values) {
            let index = values.iter().position(|v| !v.is_finite()).unwrap_or(0);
            return Err(LinsolveError::NonFinite { index, col: 0 });
        }
        let mut low = self.low.take();
        gather(&mut self.blocks, &self.source, values);
        if let Some(l) = &mut low {
            gather(&mut l.blocks, &self.low_source, values);
        }
        let outcome = self.recursion(low.as_mut());
        self.low = low;
        match outcome {
            Ok(inertia) => {
                self.factored = true;
                Ok(inertia)
            }
            Err(Halt::Singular(mut taken)) => {
                taken.zero = 1;
                Ok(taken)
            }
            Err(Halt::WrongInertia(taken)) => Ok(taken),
        }
    }

    fn solve_in_place(&mut self, rhs: &mut [f64]) -> Result<(), LinsolveError> {
        if !self.factored {
            return Err(LinsolveError::NotFactored);
        }
        if rhs.len() != self.dim {
            return Err(LinsolveError::WrongLength {
                expected: self.dim,
                got: rhs.len(),
            });
        }
        self.forward(rhs);
        self.backward(rhs);
        Ok(())
    }

    fn factor_nnz(&self) -> usize {
        let (n_st, nw) = (self.horizon, self.nw);
        n_st * (4 * NX * NX + NU * NU + NU * NX + (NX + NU) * nw)
            + self.rows.len() * (NX + NU + nw + 1)
            + NX * NX
            + nw * nw
    }
}

impl<const NX: usize, const NU: usize> StageFactorization for StageLdlt<NX, NU> {
    fn set_roles(&mut self, roles: Vec<StageRole>) {
        self.roles = roles;
        self.analysed = false;
        self.factored = false;
    }

    fn set_stop_early(&mut self, on: bool) {
        self.stop_early = on;
    }

    fn describe(&self) -> String {
        let split = if self.split > 0 {
            format!(", two segments joined at stage {}", self.split)
        } else {
            String::new()
        };
        format!(
            "KKT factorisation.................: stage-structured L D L^T ({} stages, nx = {NX}, \
             nu = {NU}, {} stage rows, {} condensed slacks, border {}{split}), {} entries in L",
            self.horizon,
            self.rows.len(),
            self.slacks.len(),
            self.nw,
            self.factor_nnz()
        )
    }
}

#[cfg(test)]
mod tests;
