//! Where every variable, constraint row and derivative entry of the transcribed NLP sits.
//!
//! In: a [`Resolved`] scenario, the number of path constraints and whether the gains are per
//! stage. Out: a [`Layout`]: the variables of each stage (`x_k`, `u_k`, its own gain `K_k`,
//! `E_{k+1}`), the epigraph slacks and the border `W`, the first constraint row of each stage,
//! and where each stage's Jacobian and Hessian entries start. Those offsets are the lengths of
//! the stage blocks of [`super::blocks`], counted by the same walk that writes the structure
//! and the values.

use super::propagated::{self, MarginRow};
use super::scenario::{Resolved, RobustForm};
use nalgebra::SMatrix;
use std::ops::Range;

/// Index arithmetic of the variables and constraints.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Layout {
    pub(super) n: usize,
    pub(super) nx: usize,
    pub(super) nu: usize,
    pub(super) ng: usize,
    /// Stages `N`.
    pub(super) horizon: usize,
    /// The stages with a robust term.
    pub(super) robust_stages: Range<usize>,
    /// The robust form.
    pub(super) form: RobustForm,
    /// Whether `x_N - x_g = 0` is imposed.
    pub(super) terminal: bool,
    /// First variable of `x_N`.
    pub(super) x_last: usize,
    /// First epigraph slack.
    pub(super) slack0: usize,
    /// First entry of `W` (== n when `W` is left out or per stage).
    pub(super) w0: usize,
    /// Entries of a gain (`nu * nx`, zero with the robust term off).
    pub(super) nw: usize,
    /// Whether each stage has its own gain `K_k` (after `u_k`) instead of the border `W`.
    pub(super) stage_gains: bool,
    /// Variables per stage: `(x_k, u_k)`, `K_k` (per-stage gains), then `E_{k+1}` packed
    /// (propagated form).
    pub(super) stride: usize,
    /// Packed entries of each `E_k` (zero unless the form is propagated).
    pub(super) ne: usize,
    /// Whether the paper's term (objective, constraint or epigraph) is on.
    pub(super) paper: bool,
    /// The input-margin rows of each stage (empty without a margin).
    pub(super) margin: Vec<MarginRow>,
    /// First constraint row of each stage `k`, and of the terminal rows at index `N`.
    pub(super) row: Vec<usize>,
    pub(super) m: usize,
    /// First Jacobian entry of each stage, and of the terminal rows at index `N`.
    pub(super) jac: Vec<usize>,
    pub(super) jac_nnz: usize,
    /// First Hessian entry of each stage; index `N` is the `x_N` block, `N + 1` the `W` block.
    pub(super) hess: Vec<usize>,
    pub(super) hess_nnz: usize,
}

impl Layout {
    /// The layout of a resolved scenario with `ng` path constraints per stage.
    pub(super) fn new<const NX: usize, const NU: usize>(
        res: &Resolved<NX, NU>,
        ng: usize,
        stage_gains: bool,
    ) -> Self {
        let (nx, nu, n_st) = (NX, NU, res.horizon);
        let rs = &res.robust_stages;
        let robust_on = res.form != RobustForm::Off;
        let robust_row = matches!(res.form, RobustForm::Constraint | RobustForm::Epigraph);
        let paper = matches!(
            res.form,
            RobustForm::Objective | RobustForm::Constraint | RobustForm::Epigraph
        );
        let ne = if res.form == RobustForm::Propagated {
            propagated::packed_len(nx)
        } else {
            0
        };
        let margin = if res.margin > 0.0 {
            propagated::margin_rows(&res.u_lower, &res.u_upper)
        } else {
            Vec::new()
        };
        let nw = if robust_on { nu * nx } else { 0 };
        let stage_gains = stage_gains && nw > 0;
        // Gain entries in each stage block, and in the border.
        let (ngs, nwb) = if stage_gains { (nw, 0) } else { (0, nw) };
        let stride = nx + nu + ngs + ne;
        let x_last = n_st * stride;
        let slack0 = x_last + nx;
        let nslack = if res.form == RobustForm::Epigraph {
            rs.len()
        } else {
            0
        };
        let w0 = slack0 + nslack;
        let mut row = Vec::with_capacity(n_st + 1);
        let mut r = nx;
        for k in 0..n_st {
            row.push(r);
            let has_row = robust_row && rs.contains(&k);
            r += nx + ng + usize::from(has_row) + ne + margin.len();
        }
        row.push(r);
        if res.terminal_constraint {
            r += nx;
        }
        let mut lay = Layout {
            n: w0 + nwb,
            nx,
            nu,
            ng,
            horizon: n_st,
            robust_stages: rs.clone(),
            form: res.form,
            terminal: res.terminal_constraint,
            x_last,
            slack0,
            w0,
            nw,
            stage_gains,
            stride,
            ne,
            paper,
            margin,
            row,
            m: r,
            jac: Vec::new(),
            jac_nnz: 0,
            hess: Vec::new(),
            hess_nnz: 0,
        };
        let initial = lay.initial_block().len();
        (lay.jac, lay.jac_nnz) = lay.offsets(initial, |k| lay.jacobian_len(k), lay.jacobian_tail());
        (lay.hess, lay.hess_nnz) = lay.offsets(0, |k| lay.hessian_len(k), lay.hessian_tail());
        lay
    }

    /// From entry `first` on, where each stage's entries start (`len(k)` of them), then each
    /// of the tail blocks' (of the given lengths), and the total.
    fn offsets(
        &self,
        first: usize,
        len: impl Fn(usize) -> usize,
        tail: impl IntoIterator<Item = usize>,
    ) -> (Vec<usize>, usize) {
        let mut starts = Vec::with_capacity(self.horizon + 2);
        let mut p = first;
        for k in 0..self.horizon {
            starts.push(p);
            p += len(k);
        }
        for t in tail {
            starts.push(p);
            p += t;
        }
        (starts, p)
    }

    /// Index of the first entry of `x_k` (`k = 0..=N`).
    pub(super) fn state_index(&self, k: usize) -> usize {
        if k == self.horizon {
            self.x_last
        } else {
            k * self.stride
        }
    }

    /// Index of the first entry of `u_k` (`k = 0..N-1`).
    pub(super) fn control_index(&self, k: usize) -> usize {
        k * self.stride + self.nx
    }

    /// Index of the first packed entry of `E_k` (`k = 1..=N`, propagated form only).
    pub(super) fn ellipsoid_index(&self, k: usize) -> Option<usize> {
        let ngs = if self.stage_gains { self.nw } else { 0 };
        (self.ne > 0 && k >= 1 && k <= self.horizon)
            .then(|| (k - 1) * self.stride + self.nx + self.nu + ngs)
    }

    /// First column of the gain stage `k` uses: `W` in the border, or its own `K_k`.
    pub(super) fn gain_col(&self, k: usize) -> usize {
        if self.stage_gains {
            k * self.stride + self.nx + self.nu
        } else {
            self.w0
        }
    }

    /// Index of stage `k` among the stages with the paper's term (`None` for the propagated
    /// form).
    pub(super) fn robust_index(&self, k: usize) -> Option<usize> {
        let rs = &self.robust_stages;
        (self.paper && rs.contains(&k)).then(|| k - rs.start)
    }

    /// Whether stage `k` has the paper's row (`d_max,k <= eps_k`, or `s_k - d_max,k >= 0`).
    pub(super) fn has_robust_row(&self, k: usize) -> bool {
        matches!(self.form, RobustForm::Constraint | RobustForm::Epigraph)
            && self.robust_index(k).is_some()
    }

    /// Whether stage `k` has Hessian entries between the gain and `(x_k, u_k)`.
    pub(super) fn has_wz(&self, k: usize) -> bool {
        self.nw > 0 && (self.ne > 0 || self.robust_index(k).is_some())
    }

    /// Whether stage `k` has its own `K_k`-`K_k` Hessian block (per-stage gains).
    pub(super) fn has_kk(&self, k: usize) -> bool {
        self.stage_gains && (self.has_wz(k) || !self.margin.is_empty())
    }

    /// First propagation row of stage `k` (after the defects, path rows and paper row).
    pub(super) fn propagation_row(&self, k: usize) -> usize {
        self.row[k] + self.nx + self.ng + usize::from(self.has_robust_row(k))
    }

    /// First margin row of stage `k`.
    pub(super) fn margin_row(&self, k: usize) -> usize {
        self.propagation_row(k) + self.ne
    }
}

/// Where the gain of each stage is: the border `W` or each stage's own `K_k` (copyable, so
/// that parallel stage loops can read gains while the caches are written).
#[derive(Debug, Clone, Copy)]
pub(super) struct GainAt<'a, const NU: usize, const NX: usize> {
    lay: &'a Layout,
    /// The gain when there is none among the variables (robust term off).
    init: SMatrix<f64, NU, NX>,
}

impl<'a, const NU: usize, const NX: usize> GainAt<'a, NU, NX> {
    /// The gains of `lay`, `init` when the robust term is off.
    pub(super) fn new(lay: &'a Layout, init: SMatrix<f64, NU, NX>) -> Self {
        GainAt { lay, init }
    }

    /// The gain stage `k` uses at the primal point `x`.
    pub(super) fn at(&self, x: &[f64], k: usize) -> SMatrix<f64, NU, NX> {
        if self.lay.nw == 0 {
            return self.init;
        }
        let c = self.lay.gain_col(k);
        SMatrix::from_fn(|a, b| x[c + a * NX + b])
    }
}
