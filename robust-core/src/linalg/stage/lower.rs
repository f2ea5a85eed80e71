//! The lower segment of a split stage factorisation: stages `0..m` eliminated forward, from
//! `x_0` up to the separator state `x_m`, while the backward recursion takes stages `m..=N`
//! on the other thread.
//!
//! In: its stages' blocks (`Q`, `S`, `R`, `C`, `A`, `B`, the dynamics rows' diagonal, the
//! border coupling) and its stage rows' coefficients, written by the factorisation's gather;
//! the rows' pivots shifted by their condensed slacks. Out: the pivots' inertia and the
//! segment's Schur complement on `x_m` and the border (`pf`, `pwf`, `sww`), which join the
//! backward recursion's at the separator; then the forward and backward halves of a solve on
//! the segment's right-hand side, held in stage order (`x_k`, `u_k`, `lambda_{k+1}`, the rows
//! of stage `k`; then `x_m` and the border).
//!
//! At stage `k` the accumulated block of `x_k` joins the stage's Hessian block, the stage's
//! rows are eliminated (scalar pivots), then `z_k = (x_k, u_k)` (its `nz x nz` block `H` by
//! Bunch-Kaufman), leaving `Lambda = E - D H^-1 D^T` on the dynamics rows' multiplier
//! `lambda_{k+1}` (`D = [A_k B_k]`), which is eliminated next (`nx x nx`, Bunch-Kaufman) into
//! `x_{k+1}` through `C_k`: `P_{k+1} = -C^T Lambda^-1 C`. Every pivot block's signs count
//! into the inertia (Sylvester's law), as in the backward recursion.

use nalgebra::{SMatrix, SVector};

use super::{Halt, StageBlock, StageOffsets, StageRowAt, add, dense, eliminate_rows, symmetric};
use crate::linalg::factor::Inertia;

/// The lower segment's storage and factors (module documentation).
#[derive(Debug, Clone)]
pub(super) struct Lower<const NX: usize, const NU: usize> {
    /// The separator stage `m`: the segment eliminates stages `0..m`.
    m: usize,
    nw: usize,
    off: StageOffsets,
    /// Its stage blocks (stage `k` at `k * off.len`), then its rows' coefficients.
    pub(super) blocks: Vec<f64>,
    /// Its stage rows in stage order (`at` into `blocks`), those of stage `k` from
    /// `row_start[k]`.
    rows: Vec<StageRowAt>,
    row_start: Vec<usize>,
    /// Per row: on entry the condensed slacks' shift, then the row's pivot.
    pub(super) row_pivot: Vec<f64>,
    /// Per stage: `H`'s factors and exchanges, its border coupling, `Lambda`'s factors and
    /// exchanges, `lambda_{k+1}`'s border coupling.
    hz: Vec<f64>,
    hz_swap: Vec<usize>,
    zw: Vec<f64>,
    lam: Vec<SMatrix<f64, NX, NX>>,
    lam_swap: Vec<[usize; NX]>,
    lw: Vec<f64>,
    /// The segment's part of the separator's block, its border coupling, the border's block
    /// (its lower triangle).
    pub(super) pf: SMatrix<f64, NX, NX>,
    pub(super) pwf: Vec<f64>,
    pub(super) sww: Vec<f64>,
    /// Scratch: the current stage's border coupling, `H^-1 [D^T Zw]`.
    zw_cur: Vec<f64>,
    y: Vec<f64>,
    /// A solve's right-hand side in stage order, the KKT index of each entry, where stage `k`
    /// starts in it (`start[m]`: `x_m`, then the border).
    pub(super) b: Vec<f64>,
    pub(super) kkt: Vec<usize>,
    start: Vec<usize>,
}

impl<const NX: usize, const NU: usize> Lower<NX, NU> {
    /// The segment of stages `0..m` with a border of `nw`: its rows `rows` (coefficients at
    /// `at` in its own storage after the stage blocks, KKT indices), `row_start` (`m + 1`
    /// entries), and the KKT indices of each stage's state, control and dynamics rows
    /// (`x_at` up to `x_m`), and of the border.
    pub(super) fn new(
        m: usize,
        off: StageOffsets,
        rows: Vec<StageRowAt>,
        row_start: Vec<usize>,
        (x_at, u_at, dyn_at, w_at): (&[usize], &[usize], &[usize], &[usize]),
    ) -> Self {
        let (nw, nz) = (w_at.len(), NX + NU);
        let row_len = nz + nw + 1;
        let mut kkt = Vec::new();
        let mut start = Vec::with_capacity(m + 1);
        for k in 0..m {
            start.push(kkt.len());
            kkt.extend_from_slice(&x_at[k * NX..(k + 1) * NX]);
            kkt.extend_from_slice(&u_at[k * NU..(k + 1) * NU]);
            kkt.extend_from_slice(&dyn_at[k * NX..(k + 1) * NX]);
            kkt.extend(rows[row_start[k]..row_start[k + 1]].iter().map(|r| r.index));
        }
        start.push(kkt.len());
        kkt.extend_from_slice(&x_at[m * NX..(m + 1) * NX]);
        kkt.extend_from_slice(w_at);
        Lower {
            m,
            nw,
            off,
            blocks: vec![0.0; m * off.len + rows.len() * row_len],
            row_pivot: vec![0.0; rows.len()],
            rows,
            row_start,
            hz: vec![0.0; m * nz * nz],
            hz_swap: vec![0; m * nz],
            zw: vec![0.0; m * nz * nw],
            lam: vec![SMatrix::zeros(); m],
            lam_swap: vec![[0; NX]; m],
            lw: vec![0.0; m * NX * nw],
            pf: SMatrix::zeros(),
            pwf: vec![0.0; NX * nw],
            sww: vec![0.0; nw * nw],
            zw_cur: vec![0.0; nz * nw],
            y: vec![0.0; nz * (NX + nw)],
            b: vec![0.0; kkt.len()],
            kkt,
            start,
        }
    }

    fn mat<const R: usize, const C: usize>(&self, at: usize) -> SMatrix<f64, R, C> {
        SMatrix::from_column_slice(&self.blocks[at..at + R * C])
    }

    /// Entry `(i, j)` of `D = [A B]`, the dynamics rows' coupling to `z_k`.
    #[inline(always)]
    fn d(a: &SMatrix<f64, NX, NX>, b: &SMatrix<f64, NX, NU>, i: usize, j: usize) -> f64 {
        if j < NX { a[(i, j)] } else { b[(i, j - NX)] }
    }

    /// The forward elimination of stages `0..m` (module documentation); with `stop_early`,
    /// it ends at the first stage whose pivots outnumber the constraint rows taken in
    /// negatives (the backward recursion's argument: every row with an entry in an
    /// eliminated variable is eliminated there too).
    pub(super) fn factor(&mut self, stop_early: bool) -> Result<Inertia, Halt> {
        let (nw, nz, o) = (self.nw, NX + NU, self.off);
        let mut inertia = Inertia::default();
        self.sww.fill(0.0);
        self.pwf.fill(0.0);
        let mut pf = SMatrix::<f64, NX, NX>::zeros();
        for k in 0..self.m {
            let base = k * o.len;
            let mut h: StageBlock<NX, NU> = (
                self.mat::<NX, NX>(base + o.q) + pf,
                self.mat(base + o.s),
                self.mat(base + o.r),
            );
            self.zw_cur
                .copy_from_slice(&self.blocks[base + o.zw..base + o.zw + nz * nw]);
            for g in 0..nw {
                for i in 0..NX {
                    self.zw_cur[i + g * nz] += self.pwf[i + g * NX];
                }
            }
            let rows = self.row_start[k]..self.row_start[k + 1];
            if !eliminate_rows(
                &self.blocks,
                &self.rows[rows.clone()],
                &mut self.row_pivot[rows],
                &mut h,
                (&mut self.zw_cur, &mut self.sww, nw),
                &mut inertia,
            ) {
                return Err(Halt::Singular(inertia));
            }
            let Some(taken) = self.eliminate_stage(k, &h, &mut pf) else {
                return Err(Halt::Singular(inertia));
            };
            add(&mut inertia, taken);
            let rows_taken = self.row_start[k + 1] + NX * (k + 1);
            if stop_early && inertia.negative > rows_taken {
                return Err(Halt::WrongInertia(inertia));
            }
        }
        self.pf = pf;
        Ok(inertia)
    }

    /// Eliminates `z_k` (its block `h` with the rows taken) and then `lambda_{k+1}`, leaving
    /// `x_{k+1}`'s block in `pf` and its border coupling in `pwf`; the two pivot blocks'
    /// inertia, `None` when one is singular.
    fn eliminate_stage(
        &mut self,
        k: usize,
        h: &StageBlock<NX, NU>,
        pf: &mut SMatrix<f64, NX, NX>,
    ) -> Option<Inertia> {
        let (nw, nz, o) = (self.nw, NX + NU, self.off);
        let base = k * o.len;
        let a: SMatrix<f64, NX, NX> = self.mat(base + o.a);
        let b: SMatrix<f64, NX, NU> = self.mat(base + o.b);
        let c: SMatrix<f64, NX, NX> = self.mat(base + o.c);
        let e: SVector<f64, NX> = SVector::from_column_slice(&self.blocks[base + o.e..][..NX]);
        let hz = &mut self.hz[k * nz * nz..(k + 1) * nz * nz];
        let z = |i: usize, j: usize| match (i < NX, j < NX) {
            (true, true) => h.0[(i.max(j), i.min(j))],
            (false, true) => h.1[(i - NX, j)],
            (true, false) => h.1[(j - NX, i)],
            (false, false) => h.2[(i.max(j) - NX, i.min(j) - NX)],
        };
        for j in 0..nz {
            for i in 0..nz {
                hz[i + j * nz] = z(i, j);
            }
        }
        let swap = &mut self.hz_swap[k * nz..(k + 1) * nz];
        let mut inertia = dense::factor(hz, nz, swap)?;
        let (hz, swap) = (&*hz, &*swap);
        // Y = H^-1 [D^T Zw].
        for j in 0..NX + nw {
            let y = &mut self.y[j * nz..(j + 1) * nz];
            for r in 0..nz {
                y[r] = if j < NX {
                    Self::d(&a, &b, j, r)
                } else {
                    self.zw_cur[r + (j - NX) * nz]
                };
            }
            dense::solve(hz, nz, swap, y);
        }
        // Lambda = E - D Y_D, Lw = -D Y_W, Sww -= Zw^T Y_W.
        let dy = |i: usize, j: usize| -> f64 {
            (0..nz)
                .map(|r| Self::d(&a, &b, i, r) * self.y[r + j * nz])
                .sum()
        };
        let mut lam = SMatrix::<f64, NX, NX>::from_diagonal(&e);
        for j in 0..NX {
            for i in j..NX {
                lam[(i, j)] -= dy(i, j);
            }
        }
        let lw = &mut self.lw[k * NX * nw..(k + 1) * NX * nw];
        for g in 0..nw {
            for i in 0..NX {
                lw[i + g * NX] = -dy(i, NX + g);
            }
            for h2 in g..nw {
                let v: f64 = (0..nz)
                    .map(|r| self.zw_cur[r + h2 * nz] * self.y[r + (NX + g) * nz])
                    .sum();
                self.sww[h2 + g * nw] -= v;
            }
        }
        self.zw[k * nz * nw..(k + 1) * nz * nw].copy_from_slice(&self.zw_cur);
        // Lambda's pivots, then x_{k+1}'s block -C^T Lambda^-1 C and its border coupling.
        let mut lf = symmetric(lam);
        let mut lswap = [0; NX];
        add(
            &mut inertia,
            dense::factor(lf.as_mut_slice(), NX, &mut lswap)?,
        );
        self.lam[k] = lf;
        self.lam_swap[k] = lswap;
        let mut x = c;
        for j in 0..NX {
            dense::solve(
                lf.as_slice(),
                NX,
                &lswap,
                &mut x.as_mut_slice()[j * NX..(j + 1) * NX],
            );
        }
        *pf = symmetric(-(c.tr_mul(&x)));
        for g in 0..nw {
            let mut v = SVector::<f64, NX>::from_column_slice(&lw[g * NX..(g + 1) * NX]);
            dense::solve(lf.as_slice(), NX, &lswap, v.as_mut_slice());
            let pw = -(c.tr_mul(&v));
            self.pwf[g * NX..(g + 1) * NX].copy_from_slice(pw.as_slice());
            for h2 in g..nw {
                let l = SVector::<f64, NX>::from_column_slice(&lw[h2 * NX..(h2 + 1) * NX]);
                self.sww[h2 + g * nw] -= l.dot(&v);
            }
        }
        Some(inertia)
    }

    /// Where stage `k`'s `z_k`, `lambda_{k+1}` and rows are in the right-hand side, and the
    /// border.
    fn places(&self, k: usize) -> (usize, usize, usize, usize) {
        let p = self.start[k];
        (p, p + NX + NU, p + 2 * NX + NU, self.start[self.m] + NX)
    }

    /// The forward half of a solve on `self.b`: the separator's and the border's entries
    /// collect the segment's contributions (they are zero on entry).
    pub(super) fn forward(&mut self) {
        let (nw, nz, o) = (self.nw, NX + NU, self.off);
        for k in 0..self.m {
            let (zp, lp, rp, wp) = self.places(k);
            let b = &mut self.b;
            for (q, r) in (self.row_start[k]..self.row_start[k + 1]).enumerate() {
                let t = b[rp + q] / self.row_pivot[r];
                let c = &self.blocks[self.rows[r].at..][..nz + nw];
                for i in 0..nz {
                    b[zp + i] -= c[i] * t;
                }
                for g in 0..nw {
                    b[wp + g] -= c[nz + g] * t;
                }
            }
            let base = k * o.len;
            let a: SMatrix<f64, NX, NX> = self.mat(base + o.a);
            let bm: SMatrix<f64, NX, NU> = self.mat(base + o.b);
            let c: SMatrix<f64, NX, NX> = self.mat(base + o.c);
            let b = &mut self.b;
            let tz = &mut self.y[..nz];
            tz.copy_from_slice(&b[zp..zp + nz]);
            let hz = &self.hz[k * nz * nz..(k + 1) * nz * nz];
            dense::solve(hz, nz, &self.hz_swap[k * nz..(k + 1) * nz], tz);
            for i in 0..NX {
                let v: f64 = (0..nz).map(|r| Self::d(&a, &bm, i, r) * tz[r]).sum();
                b[lp + i] -= v;
            }
            let zw = &self.zw[k * nz * nw..(k + 1) * nz * nw];
            for g in 0..nw {
                let v: f64 = (0..nz).map(|r| zw[r + g * nz] * tz[r]).sum();
                b[wp + g] -= v;
            }
            let mut s = SVector::<f64, NX>::from_column_slice(&b[lp..lp + NX]);
            dense::solve(
                self.lam[k].as_slice(),
                NX,
                &self.lam_swap[k],
                s.as_mut_slice(),
            );
            let dx = c.tr_mul(&s);
            let next = self.start[k + 1];
            for i in 0..NX {
                b[next + i] -= dx[i];
            }
            let lw = &self.lw[k * NX * nw..(k + 1) * NX * nw];
            for g in 0..nw {
                let v: f64 = (0..NX).map(|i| lw[i + g * NX] * s[i]).sum();
                b[wp + g] -= v;
            }
        }
    }

    /// The backward half on `self.b`, with the separator's and the border's solution in place.
    pub(super) fn backward(&mut self) {
        let (nw, nz, o) = (self.nw, NX + NU, self.off);
        for k in (0..self.m).rev() {
            let (zp, lp, rp, wp) = self.places(k);
            let base = k * o.len;
            let a: SMatrix<f64, NX, NX> = self.mat(base + o.a);
            let bm: SMatrix<f64, NX, NU> = self.mat(base + o.b);
            let c: SMatrix<f64, NX, NX> = self.mat(base + o.c);
            let b = &mut self.b;
            let next = self.start[k + 1];
            let x1 = SVector::<f64, NX>::from_column_slice(&b[next..next + NX]);
            let mut v = SVector::<f64, NX>::from_column_slice(&b[lp..lp + NX]) - c * x1;
            let lw = &self.lw[k * NX * nw..(k + 1) * NX * nw];
            for g in 0..nw {
                for i in 0..NX {
                    v[i] -= lw[i + g * NX] * b[wp + g];
                }
            }
            dense::solve(
                self.lam[k].as_slice(),
                NX,
                &self.lam_swap[k],
                v.as_mut_slice(),
            );
            b[lp..lp + NX].copy_from_slice(v.as_slice());
            let vz = &mut self.y[..nz];
            let zw = &self.zw[k * nz * nw..(k + 1) * nz * nw];
            for r in 0..nz {
                let mut t = b[zp + r];
                for i in 0..NX {
                    t -= Self::d(&a, &bm, i, r) * v[i];
                }
                for g in 0..nw {
                    t -= zw[r + g * nz] * b[wp + g];
                }
                vz[r] = t;
            }
            let hz = &self.hz[k * nz * nz..(k + 1) * nz * nz];
            dense::solve(hz, nz, &self.hz_swap[k * nz..(k + 1) * nz], vz);
            b[zp..zp + nz].copy_from_slice(vz);
            for (q, r) in (self.row_start[k]..self.row_start[k + 1]).enumerate() {
                let c = &self.blocks[self.rows[r].at..][..nz + nw];
                let mut t = b[rp + q];
                for i in 0..nz {
                    t -= c[i] * b[zp + i];
                }
                for g in 0..nw {
                    t -= c[nz + g] * b[wp + g];
                }
                b[rp + q] = t / self.row_pivot[r];
            }
        }
    }

    /// The entries of the segment's right-hand side: `m`'s `x` and the border excluded.
    pub(super) fn own(&self) -> usize {
        self.start[self.m]
    }
}
