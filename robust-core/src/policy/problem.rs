//! A policy class composed with a program written in terms of per-stage gains.
//!
//! In: an inner [`NlpProblem`] whose variables include one gain `K_k` (nu x nx, row-major) per
//! stage ([`StageGainLayout`]: the transcription with per-stage gains), and a
//! [`PolicyClass`]. Out: [`PolicyProblem`], the program in the policy's parameters: each `K_k`
//! is replaced by `K(x_k, theta_k, theta)`, `theta_k` taking the place of `K_k` in the stage's
//! block and `theta` appended last (the dense border), so the KKT matrix stays block-banded.
//!
//! With `phi(y) = v` the map from the outer variables `y` to the inner ones `v` (the identity
//! except on the gains), derivatives follow by the chain rule: gradient `J^T grad f`, Jacobian
//! `J_c J`, Lagrangian Hessian `J^T H J + sum_k sum_q (dL/dK_k,q) hess K_k,q` with
//! `J = d phi / d y`; `dK/dy` and the contracted `hess K` come from
//! [`PolicyClass::gain_jacobian_into`] and [`PolicyClass::gain_hessian_into`]. The Hessian's
//! structure lists each outer pair once; each stage's block is formed densely and summed in.

use super::sampled::WorstCaseTerm;
use super::{PolicyClass, PolicyError};
use crate::linalg::{LinsolveError, StageLdlt, StageRole, StructuredKkt};
use crate::nlp::{EvalError, NlpProblem};
use nalgebra::{DMatrix, SMatrix};
use rayon::prelude::*;
use std::collections::HashMap;

/// Stages per rayon task in the per-stage loops (a stage's gain derivatives take from a
/// microsecond for a constant gain to hundreds for a network).
const STAGES_PER_TASK: usize = 16;

/// Where an inner program keeps the per-stage gains and the states they depend on.
pub trait StageGainLayout<const NX: usize, const NU: usize>: NlpProblem {
    /// Number of stages `N`.
    fn stage_count(&self) -> usize;
    /// Index of the first entry of `x_k`.
    fn state_at(&self, k: usize) -> usize;
    /// Index of the first entry of `K_k` (row-major), `None` where stage `k` has no gain.
    fn stage_gain_at(&self, k: usize) -> Option<usize>;
    /// Index of the first entry of `u_k` (by default right after `x_k`).
    fn control_at(&self, k: usize) -> usize {
        self.state_at(k) + NX
    }
    /// The stage roles of the variables and constraint rows (the gains' entries
    /// [`StageRole::Other`]: the composed program replaces them), for the composed program's
    /// offer of a stage-structured KKT factorisation; or why the program has none (the
    /// default).
    fn stage_roles(&self) -> Result<(Vec<StageRole>, Vec<StageRole>), LinsolveError> {
        Err(LinsolveError::NoStageStructure(
            "the inner program offers no stage roles".into(),
        ))
    }
}

/// The sampled worst-case term of a [`PolicyProblem`] and where its stages' variables are.
struct WorstCase<const NX: usize, const NU: usize> {
    term: WorstCaseTerm<NX, NU>,
    /// Per stage entry of the term: the stage map and the outer indices of
    /// `z = (x_k, u_k, theta_k, theta)`.
    entries: Vec<(usize, Vec<usize>)>,
}

/// One stage with a gain.
#[derive(Debug, Clone)]
struct StageMap {
    stage: usize,
    /// First inner index of `K_k`.
    gain: usize,
    /// Inner index of `x_k`.
    state: usize,
    /// First outer index of `theta_k`.
    theta_k: usize,
    /// Outer indices of `y = (x_k, theta_k, theta)`.
    deps: Vec<usize>,
    /// Inner Hessian entries between two of the stage's gain entries: `(entry, q, r)`.
    gain_pairs: Vec<(usize, usize, usize)>,
    /// Inner Hessian entries between gain entry `q` and the outer variable at local index `l`
    /// of the stage's block (see [`block_index`]): `(entry, q, l)`.
    gain_mixed: Vec<(usize, usize, usize)>,
    /// The outer Hessian slot of each entry of the stage's block (empty: no block).
    block_slots: Vec<usize>,
}

/// The index in a stage's block of the pair of local variables `(i, j)`, `i >= j`, `j < ny`.
///
/// A stage's block is the outer Hessian over its local variables, `y = (x_k, theta_k,
/// theta)` (the first `ny`) and then the other outer variables its gain entries meet in the
/// inner Hessian (`u_k`, say): the rows of `y`'s lower triangle, then a full row over `y` per
/// other variable. Pairs of two other variables are the inner Hessian's own entries.
fn block_index(ny: usize, i: usize, j: usize) -> usize {
    if i < ny {
        i * (i + 1) / 2 + j
    } else {
        ny * (ny + 1) / 2 + (i - ny) * ny + j
    }
}

/// A factor of one expanded term: 1, or an entry `dK_q / dy_j` of stage `s`.
#[derive(Debug, Clone, Copy)]
enum Coef {
    One,
    Gain { s: usize, q: usize, j: usize },
}

/// One outer Jacobian entry: inner entry `inner` times `coef`.
#[derive(Debug, Clone, Copy)]
struct JacTerm {
    inner: usize,
    coef: Coef,
}

/// One term of an outer Hessian entry: `factor * h[inner] * u * v`, summed into entry `slot`
/// (for inner entries between the gains of two stages, which the stage blocks do not cover).
#[derive(Debug, Clone, Copy)]
struct HessTerm {
    inner: usize,
    u: Coef,
    v: Coef,
    factor: f64,
    slot: usize,
}

/// What the composed program knows of its cached point: whether its gains are finite, and
/// which inner derivatives it holds.
#[derive(Debug, Clone, Copy, Default)]
struct Current {
    /// The gains and their Jacobians are finite (checked once per point).
    finite_gains: bool,
    gradient: bool,
    jacobian: bool,
}

/// The outer Hessian's entries, one per pair `(row >= column)`, in the order first asked for.
#[derive(Default)]
struct PairSlots {
    pairs: Vec<(usize, usize)>,
    slot_of: HashMap<(usize, usize), usize>,
}

impl PairSlots {
    /// The slot of the pair of outer variables `a` and `b` (in either order).
    fn of(&mut self, a: usize, b: usize) -> usize {
        let pair = (a.max(b), a.min(b));
        *self.slot_of.entry(pair).or_insert_with(|| {
            self.pairs.push(pair);
            self.pairs.len() - 1
        })
    }
}

/// The program of a [`PolicyClass`] over an inner program with per-stage gains.
pub struct PolicyProblem<P, C, const NX: usize, const NU: usize> {
    inner: P,
    class: C,
    n: usize,
    /// Inner index to outer index (`None` for gain entries).
    outer_of: Vec<Option<usize>>,
    /// Inner index of a gain entry: `(stage map, q)`.
    gain_of: Vec<Option<(usize, usize)>>,
    stages: Vec<StageMap>,
    /// First outer index of `theta`.
    theta0: usize,
    jac_terms: Vec<JacTerm>,
    /// Inner Hessian entries between two outer variables: `(entry, slot)`.
    direct_terms: Vec<(usize, usize)>,
    /// Terms of the inner Hessian entries between the gains of two stages.
    cross_terms: Vec<HessTerm>,
    /// The number of distinct outer Hessian entries the inner Hessian and the curvature of
    /// `K` sum into (the first ones of `hess_struct`).
    term_slots: usize,
    /// Inner Jacobian entries in a gain column: `(entry, row, stage map, q)`.
    gain_columns: Vec<(usize, usize, usize, usize)>,
    jac_struct: Vec<(usize, usize)>,
    hess_struct: Vec<(usize, usize)>,
    /// Whether the stage blocks carry the curvature of `K` (with an exact Hessian only).
    gain_curvature: bool,
    // Caches at `at`.
    at: Vec<f64>,
    v: Vec<f64>,
    jk: Vec<DMatrix<f64>>,
    inner_jac: Vec<f64>,
    inner_hess: Vec<f64>,
    inner_grad: Vec<f64>,
    /// Which of `inner_grad` and `inner_jac` hold the values at `at`.
    current: Current,
    /// Scratch of `refresh`: every stage's `K_k`.
    gains: Vec<SMatrix<f64, NU, NX>>,
    // Scratch of `hessian_values`: `dL/dK_k`, the values of every stage's block and what
    // fills it.
    gain_multipliers: Vec<SMatrix<f64, NU, NX>>,
    block_values: Vec<Vec<f64>>,
    block_scratch: Vec<BlockScratch>,
    worst_case: Option<WorstCase<NX, NU>>,
    /// The weight `rho` of `rho / 2 |theta - centre|^2` in the objective (zero: none).
    param_weight: f64,
    /// The centre of the weight (empty without it).
    param_centre: Vec<f64>,
}

impl<P, C, const NX: usize, const NU: usize> PolicyProblem<P, C, NX, NU>
where
    P: StageGainLayout<NX, NU>,
    C: PolicyClass<NX, NU>,
{
    /// The program of `class` over `inner`.
    pub fn new(inner: P, class: C) -> Self {
        let nw = NU * NX;
        let (ntk, nth) = (class.stage_params(), class.shared_params());
        let n_inner = inner.num_variables();
        let mut gain_start = vec![None; n_inner];
        let mut stage_list = Vec::new();
        for k in 0..inner.stage_count() {
            if let Some(g) = inner.stage_gain_at(k) {
                gain_start[g] = Some(stage_list.len());
                stage_list.push((k, g, inner.state_at(k)));
            }
        }
        let mut outer_of = vec![None; n_inner];
        let mut gain_of = vec![None; n_inner];
        let mut theta_k_at = vec![0; stage_list.len()];
        let mut next = 0;
        let mut i = 0;
        while i < n_inner {
            if let Some(s) = gain_start[i] {
                theta_k_at[s] = next;
                next += ntk;
                for q in 0..nw {
                    gain_of[i + q] = Some((s, q));
                }
                i += nw;
            } else {
                outer_of[i] = Some(next);
                next += 1;
                i += 1;
            }
        }
        let theta0 = next;
        let n = theta0 + nth;
        let stages: Vec<StageMap> = stage_list
            .iter()
            .zip(&theta_k_at)
            .map(|(&(stage, gain, state), &tk)| {
                let mut deps: Vec<usize> = (0..NX)
                    .map(|i| outer_of[state + i].unwrap_or(usize::MAX))
                    .collect();
                deps.extend(tk..tk + ntk);
                deps.extend(theta0..theta0 + nth);
                StageMap {
                    stage,
                    gain,
                    state,
                    theta_k: tk,
                    deps,
                    gain_pairs: Vec::new(),
                    gain_mixed: Vec::new(),
                    block_slots: Vec::new(),
                }
            })
            .collect();
        let mut p = PolicyProblem {
            inner,
            class,
            n,
            outer_of,
            gain_of,
            stages,
            theta0,
            jac_terms: Vec::new(),
            direct_terms: Vec::new(),
            cross_terms: Vec::new(),
            term_slots: 0,
            gain_columns: Vec::new(),
            jac_struct: Vec::new(),
            hess_struct: Vec::new(),
            gain_curvature: false,
            at: vec![f64::NAN; n],
            v: vec![0.0; n_inner],
            jk: Vec::new(),
            inner_jac: Vec::new(),
            inner_hess: Vec::new(),
            inner_grad: vec![0.0; n_inner],
            current: Current::default(),
            gains: Vec::new(),
            gain_multipliers: Vec::new(),
            block_values: Vec::new(),
            block_scratch: Vec::new(),
            worst_case: None,
            param_weight: 0.0,
            param_centre: Vec::new(),
        };
        p.jk = vec![DMatrix::zeros(nw, NX + ntk + nth); p.stages.len()];
        p.plan();
        p
    }

    /// The outer indices and factors an inner variable expands to.
    fn expand(&self, v: usize) -> Vec<(usize, Coef)> {
        match (self.outer_of[v], self.gain_of[v]) {
            (Some(o), _) => vec![(o, Coef::One)],
            (None, Some((s, q))) => self.stages[s]
                .deps
                .iter()
                .enumerate()
                .map(|(j, &d)| (d, Coef::Gain { s, q, j }))
                .collect(),
            (None, None) => Vec::new(),
        }
    }

    /// The expansion of both structures into lists of terms (and the outer structures).
    fn plan(&mut self) {
        let js = self.inner.jacobian_structure();
        let hs = self.inner.hessian_structure();
        self.inner_jac = vec![0.0; js.len()];
        self.inner_hess = vec![0.0; hs.len()];
        let mut jac_terms = Vec::new();
        let mut jac_struct = Vec::new();
        let mut gain_columns = Vec::new();
        for (e, &(r, c)) in js.iter().enumerate() {
            if let Some((s, q)) = self.gain_of[c] {
                gain_columns.push((e, r, s, q));
            }
            for (o, coef) in self.expand(c) {
                jac_terms.push(JacTerm { inner: e, coef });
                jac_struct.push((r, o));
            }
        }
        self.jac_terms = jac_terms;
        self.gain_columns = gain_columns;
        self.jac_struct = jac_struct;
        self.plan_hessian(&hs);
    }

    /// The outer Hessian's structure, one entry per outer pair, and how the inner Hessian's
    /// entries reach it: directly between two outer variables, into the blocks of the stages
    /// for a gain entry (`J^T H J`), as a list of terms between the gains of two stages.
    fn plan_hessian(&mut self, hs: &[(usize, usize)]) {
        let mut slots = PairSlots::default();
        let mut direct_terms = Vec::new();
        let mut cross_terms = Vec::new();
        // Per stage, its local variables: y, then the other ones its gain entries meet.
        let mut local: Vec<Vec<usize>> = self.stages.iter().map(|st| st.deps.clone()).collect();
        for (e, &(a, b)) in hs.iter().enumerate() {
            match (self.gain_of[a], self.gain_of[b]) {
                (None, None) => {
                    if let (Some(oa), Some(ob)) = (self.outer_of[a], self.outer_of[b]) {
                        direct_terms.push((e, slots.of(oa, ob)));
                    }
                }
                (Some((s, q)), Some((t, r))) if s == t => self.stages[s].gain_pairs.push((e, q, r)),
                (Some((s, q)), None) | (None, Some((s, q))) => {
                    let other = if self.gain_of[a].is_some() { b } else { a };
                    let Some(o) = self.outer_of[other] else {
                        continue;
                    };
                    let l = local[s].iter().position(|&v| v == o).unwrap_or_else(|| {
                        local[s].push(o);
                        local[s].len() - 1
                    });
                    self.stages[s].gain_mixed.push((e, q, l));
                }
                (Some(_), Some(_)) => {
                    let ua = self.expand(a);
                    for &(oi, ci) in &ua {
                        for (oj, cj) in self.expand(b) {
                            let factor = if oi == oj { 2.0 } else { 1.0 };
                            cross_terms.push(HessTerm {
                                inner: e,
                                u: ci,
                                v: cj,
                                factor,
                                slot: slots.of(oi, oj),
                            });
                        }
                    }
                }
            }
        }
        // The curvature of K, only with an exact Hessian (the structure is empty otherwise).
        self.gain_curvature = self.inner.has_exact_hessian();
        for (st, local) in self.stages.iter_mut().zip(&local) {
            let has_block =
                self.gain_curvature || !st.gain_pairs.is_empty() || !st.gain_mixed.is_empty();
            if !has_block {
                continue;
            }
            let ny = st.deps.len();
            for (i, &oi) in local.iter().enumerate() {
                for &oj in &local[..=i.min(ny - 1)] {
                    st.block_slots.push(slots.of(oi, oj));
                }
            }
        }
        self.block_values = self
            .stages
            .iter()
            .map(|st| vec![0.0; st.block_slots.len()])
            .collect();
        self.block_scratch = self
            .stages
            .iter()
            .map(BlockScratch::new::<NX, NU>)
            .collect();
        self.gains = vec![SMatrix::zeros(); self.stages.len()];
        self.gain_multipliers = vec![SMatrix::zeros(); self.stages.len()];
        self.direct_terms = direct_terms;
        self.cross_terms = cross_terms;
        self.hess_struct = slots.pairs;
        self.term_slots = self.hess_struct.len();
    }

    /// Adds the sampled worst case of the nonlinear closed loop to the objective
    /// (`alpha sum_k smax_j g_j`, see [`super::sampled`]) at the stages of `term` that carry a
    /// gain here; the others are left out. Its Hessian entries come with an exact Hessian only.
    /// A second call replaces the first term.
    pub fn with_worst_case(mut self, term: WorstCaseTerm<NX, NU>) -> Self {
        let (ntk, nth) = (self.class.stage_params(), self.class.shared_params());
        if let Some(old) = self.worst_case.take()
            && self.inner.has_exact_hessian()
        {
            let len: usize = old
                .entries
                .iter()
                .map(|(_, z)| z.len() * (z.len() + 1) / 2)
                .sum();
            self.hess_struct.truncate(self.hess_struct.len() - len);
        }
        let mut entries = Vec::new();
        for k in term.stages() {
            let Some(s) = self.stages.iter().position(|st| st.stage == k) else {
                continue;
            };
            let st = &self.stages[s];
            let xs = self.inner.state_at(k);
            let us = self.inner.control_at(k);
            let outer: Option<Vec<usize>> = (xs..xs + NX)
                .chain(us..us + NU)
                .map(|i| self.outer_of[i])
                .chain((st.theta_k..st.theta_k + ntk).map(Some))
                .chain((self.theta0..self.theta0 + nth).map(Some))
                .collect();
            if let Some(z) = outer {
                entries.push((s, z));
            }
        }
        if self.inner.has_exact_hessian() {
            for (_, z) in &entries {
                for a in 0..z.len() {
                    for b in 0..=a {
                        self.hess_struct.push((z[a].max(z[b]), z[a].min(z[b])));
                    }
                }
            }
        }
        self.worst_case = Some(WorstCase { term, entries });
        self
    }

    /// Adds `rho / 2 |theta - centre|^2` to the objective: a weight on the shared parameters
    /// `theta` (not the per-stage ones) around `centre` (the class's starting parameters, so
    /// that the weight pulls towards the nested constant gain, not towards no feedback). It
    /// gives curvature to the directions of `theta` that the robust terms hardly see (a
    /// network's hidden units trade scale between layers), on which the solver otherwise
    /// takes long steps for a tiny decrease. Its Hessian entries (the diagonal of `theta`)
    /// come with an exact Hessian only; `rho = 0` removes the term. An error when `centre`
    /// does not have one entry per shared parameter or is not finite, or `rho` is negative
    /// or not finite.
    pub fn with_param_weight(mut self, rho: f64, centre: &[f64]) -> Result<Self, PolicyError> {
        let nth = self.class.shared_params();
        super::check_vector("the weight's centre", nth, centre)?;
        if !(rho.is_finite() && rho >= 0.0) {
            return Err(PolicyError::InvalidWeight(rho));
        }
        let at = self.term_slots;
        let old = self.param_weight_entries();
        self.hess_struct.drain(at..at + old);
        self.param_weight = rho;
        self.param_centre = centre.to_vec();
        if self.param_weight_entries() > 0 {
            let diagonal = (self.theta0..self.theta0 + nth).map(|i| (i, i));
            self.hess_struct.splice(at..at, diagonal);
        }
        Ok(self)
    }

    /// The weight `rho` on the shared parameters ([`Self::with_param_weight`]; zero: none).
    pub fn param_weight(&self) -> f64 {
        self.param_weight
    }

    /// The number of Hessian entries of the weight on the parameters.
    fn param_weight_entries(&self) -> usize {
        if self.param_weight != 0.0 && self.inner.has_exact_hessian() {
            self.class.shared_params()
        } else {
            0
        }
    }

    /// `theta - centre` at an outer point (nothing before the first weight).
    fn param_offsets<'a>(&'a self, x: &'a [f64]) -> impl Iterator<Item = f64> + 'a {
        self.theta(x)
            .iter()
            .zip(&self.param_centre)
            .map(|(t, c)| t - c)
    }

    /// Whether the program carries the sampled worst case ([`Self::with_worst_case`]).
    pub fn has_worst_case(&self) -> bool {
        self.worst_case.is_some()
    }

    /// The smoothed sampled worst case `smax_j g_j` per stage of the term (stage `k`, value),
    /// at an outer point; empty without the term.
    pub fn worst_case_values(&self, x: &[f64]) -> Vec<(usize, f64)> {
        let Some(wc) = &self.worst_case else {
            return Vec::new();
        };
        wc.entries
            .iter()
            .enumerate()
            .map(|(i, (s, z))| {
                let zv: Vec<f64> = z.iter().map(|&o| x[o]).collect();
                (self.stages[*s].stage, wc.term.value(&self.class, i, &zv))
            })
            .collect()
    }

    /// `alpha sum_k smax_j g_j` at an outer point (zero without the term).
    fn worst_case_objective(&self, x: &[f64]) -> f64 {
        let Some(wc) = &self.worst_case else {
            return 0.0;
        };
        let class = &self.class;
        let sum: f64 = wc
            .entries
            .par_iter()
            .enumerate()
            .map(|(i, (_, z))| {
                let zv: Vec<f64> = z.iter().map(|&o| x[o]).collect();
                wc.term.value(class, i, &zv)
            })
            .sum();
        wc.term.alpha() * sum
    }

    /// Adds the term's gradient (times `factor`) to `grad`.
    fn worst_case_gradient(&self, x: &[f64], grad: &mut [f64]) {
        let Some(wc) = &self.worst_case else {
            return;
        };
        let class = &self.class;
        let per: Vec<Vec<f64>> = wc
            .entries
            .par_iter()
            .enumerate()
            .map(|(i, (_, z))| {
                let zv: Vec<f64> = z.iter().map(|&o| x[o]).collect();
                wc.term.gradient(class, i, &zv)
            })
            .collect();
        for ((_, z), g) in wc.entries.iter().zip(per) {
            for (&o, gi) in z.iter().zip(g) {
                grad[o] += wc.term.alpha() * gi;
            }
        }
    }

    /// Writes the term's Hessian (times `obj_factor alpha`) into its slice of the values.
    fn worst_case_hessian(&self, x: &[f64], obj_factor: f64, out: &mut [f64]) {
        let Some(wc) = &self.worst_case else {
            return;
        };
        out.fill(0.0);
        let class = &self.class;
        let scale = obj_factor * wc.term.alpha();
        let per: Vec<Vec<f64>> = wc
            .entries
            .par_iter()
            .enumerate()
            .map(|(i, (_, z))| {
                if scale == 0.0 {
                    return vec![0.0; z.len() * (z.len() + 1) / 2];
                }
                let zv: Vec<f64> = z.iter().map(|&o| x[o]).collect();
                wc.term.hessian(class, i, &zv)
            })
            .collect();
        for (o, h) in out.iter_mut().zip(per.into_iter().flatten()) {
            *o = scale * h;
        }
    }

    /// The inner program, taking the composition apart (to compose it with another class).
    pub fn into_inner(self) -> P {
        self.inner
    }

    /// The outer point at inner point `v` (its gain entries are not read), with the shared
    /// parameters `theta` and the same `theta_k` at every stage.
    pub fn outer_point(&self, v: &[f64], theta: &[f64], theta_k: &[f64]) -> Vec<f64> {
        let mut x = self.outer_values(v);
        x[self.theta0..].copy_from_slice(theta);
        for st in &self.stages {
            x[st.theta_k..st.theta_k + theta_k.len()].copy_from_slice(theta_k);
        }
        x
    }

    /// A value per outer variable from one per inner variable (e.g. bound multipliers): the
    /// inner value where the variable is an inner one, zero at the policy's parameters.
    pub fn outer_values(&self, v: &[f64]) -> Vec<f64> {
        let mut x = vec![0.0; self.n];
        for (i, o) in self.outer_of.iter().enumerate() {
            if let Some(o) = o {
                x[*o] = v[i];
            }
        }
        x
    }

    /// A value per inner variable from one per outer variable: the outer value where the
    /// variable is an outer one, zero at the gains `K_k`.
    pub fn inner_values(&self, x: &[f64]) -> Vec<f64> {
        self.outer_of
            .iter()
            .map(|o| o.map_or(0.0, |o| x[o]))
            .collect()
    }

    /// The inner program.
    pub fn inner(&self) -> &P {
        &self.inner
    }

    /// The inner program, mutably (to read its diagnostics at an inner point).
    pub fn inner_mut(&mut self) -> &mut P {
        // The caller may change what the inner program evaluates.
        self.current = Current {
            finite_gains: self.current.finite_gains,
            ..Current::default()
        };
        &mut self.inner
    }

    /// The outer index of inner variable `v` (`None` for an entry of a gain `K_k`).
    pub fn outer_index(&self, v: usize) -> Option<usize> {
        self.outer_of.get(v).copied().flatten()
    }

    /// The policy class.
    pub fn class(&self) -> &C {
        &self.class
    }

    /// The shared parameters `theta` of an outer point.
    pub fn theta<'a>(&self, x: &'a [f64]) -> &'a [f64] {
        &x[self.theta0..self.theta0 + self.class.shared_params()]
    }

    /// The parameters `theta_k` of every stage with a gain (empty sets when the class has none),
    /// with the stage index.
    pub fn theta_stages(&self, x: &[f64]) -> Vec<(usize, Vec<f64>)> {
        let ntk = self.class.stage_params();
        self.stages
            .iter()
            .map(|s| (s.stage, x[s.theta_k..s.theta_k + ntk].to_vec()))
            .collect()
    }

    /// The inner point (states, controls, gains `K_k = K(x_k, theta_k, theta)`, ...) of an
    /// outer point.
    pub fn inner_point(&self, x: &[f64]) -> Vec<f64> {
        let mut v = vec![0.0; self.outer_of.len()];
        let mut gains = vec![SMatrix::zeros(); self.stages.len()];
        let mut jk = self.jk.clone();
        self.map_point(x, &mut v, &mut gains, &mut jk);
        v
    }

    /// Writes `phi(x)` into `v` and `dK/dy` into `jk`, through `gains` (one per stage).
    fn map_point(
        &self,
        x: &[f64],
        v: &mut [f64],
        gains: &mut [SMatrix<f64, NU, NX>],
        jk: &mut [DMatrix<f64>],
    ) {
        for (i, o) in self.outer_of.iter().enumerate() {
            if let Some(o) = o {
                v[i] = x[*o];
            }
        }
        let theta = self.theta(x);
        let ntk = self.class.stage_params();
        // Stages are independent: their gains and Jacobians in parallel, then written in order.
        let (v_ro, class): (&[f64], &C) = (v, &self.class);
        gains
            .par_iter_mut()
            .zip(jk.par_iter_mut())
            .zip(self.stages.par_iter())
            .with_min_len(STAGES_PER_TASK)
            .for_each(|((k, j), st)| {
                let xk: [f64; NX] = std::array::from_fn(|i| v_ro[st.state + i]);
                let tk = &x[st.theta_k..st.theta_k + ntk];
                *k = class.gain_jacobian_into(theta, tk, &xk, j);
            });
        for (st, k) in self.stages.iter().zip(gains.iter()) {
            for q in 0..NU * NX {
                v[st.gain + q] = k[(q / NX, q % NX)];
            }
        }
    }

    fn refresh(&mut self, x: &[f64]) -> Result<(), EvalError> {
        if x.iter().any(|v| !v.is_finite()) {
            return Err(EvalError::new("non-finite variables"));
        }
        if self.at.as_slice() != x {
            let mut v = std::mem::take(&mut self.v);
            let mut jk = std::mem::take(&mut self.jk);
            let mut gains = std::mem::take(&mut self.gains);
            self.map_point(x, &mut v, &mut gains, &mut jk);
            self.v = v;
            self.jk = jk;
            self.gains = gains;
            self.at.copy_from_slice(x);
            self.current = Current {
                finite_gains: all(self.v.iter()) && self.jk.iter().all(|j| all(j.iter())),
                ..Current::default()
            };
        }
        if !self.current.finite_gains {
            return Err(EvalError::new("non-finite policy gain"));
        }
        Ok(())
    }

    /// The inner gradient at the current point into `inner_grad`, unless it is there.
    fn inner_gradient(&mut self) -> Result<(), EvalError> {
        if !self.current.gradient {
            self.inner.gradient(&self.v, &mut self.inner_grad)?;
            self.current.gradient = true;
        }
        Ok(())
    }

    /// The inner Jacobian at the current point into `inner_jac`, unless it is there.
    fn inner_jacobian(&mut self) -> Result<(), EvalError> {
        if !self.current.jacobian {
            self.inner.jacobian_values(&self.v, &mut self.inner_jac)?;
            self.current.jacobian = true;
        }
        Ok(())
    }

    fn coef(&self, c: Coef) -> f64 {
        match c {
            Coef::One => 1.0,
            Coef::Gain { s, q, j } => self.jk[s][(q, j)],
        }
    }

    /// `dL/dK_k` of every stage into `gain_multipliers`: the objective's part (times
    /// `obj_factor`) and the constraints' (times `lambda`), from the inner gradient and
    /// Jacobian last evaluated.
    fn gain_multipliers_into(&mut self, obj_factor: f64, lambda: &[f64]) {
        for (dl, st) in self.gain_multipliers.iter_mut().zip(&self.stages) {
            for q in 0..NU * NX {
                dl[(q / NX, q % NX)] = obj_factor * self.inner_grad[st.gain + q];
            }
        }
        for &(e, r, s, q) in &self.gain_columns {
            self.gain_multipliers[s][(q / NX, q % NX)] += lambda[r] * self.inner_jac[e];
        }
    }
}

/// A stage's working storage for its block of the outer Hessian: `H_KK` and `H_KK J`
/// (`nw (nw + ny)` numbers), and the curvature of `K` (`ny x ny`).
struct BlockScratch {
    products: Vec<f64>,
    curvature: DMatrix<f64>,
}

impl BlockScratch {
    fn new<const NX: usize, const NU: usize>(st: &StageMap) -> Self {
        let (nw, ny) = (NU * NX, st.deps.len());
        Self {
            products: vec![0.0; nw * (nw + ny)],
            curvature: DMatrix::zeros(ny, ny),
        }
    }
}

/// What the stages' blocks of the outer Hessian read, borrowed from the program for the
/// parallel pass over the stages.
struct BlockInputs<'a, C, const NX: usize, const NU: usize> {
    class: &'a C,
    inner_hess: &'a [f64],
    jk: &'a [DMatrix<f64>],
    gain_multipliers: &'a [SMatrix<f64, NU, NX>],
    /// The inner point.
    v: &'a [f64],
    /// The outer point.
    x: &'a [f64],
    theta: &'a [f64],
    gain_curvature: bool,
}

impl<C: PolicyClass<NX, NU>, const NX: usize, const NU: usize> BlockInputs<'_, C, NX, NU> {
    /// Stage `s`'s block of the outer Hessian (in the order of [`block_index`]): `J^T H J`
    /// over its gain entries, the inner entries between a gain entry and another variable
    /// times `J`, and the curvature of `K` contracted with `dL/dK`.
    fn stage_block(&self, s: usize, st: &StageMap, out: &mut [f64], scratch: &mut BlockScratch) {
        out.fill(0.0);
        if out.is_empty() {
            return;
        }
        let (h, ny, nw) = (self.inner_hess, st.deps.len(), NU * NX);
        // J = dK/dy is column-major: J[q, j] at j nw + q.
        let jk = self.jk[s].as_slice();
        let row_of_j = |q: usize| jk[q..].iter().step_by(nw);
        if !st.gain_pairs.is_empty() {
            // H_KK (nw x nw) and M = H_KK J (row q at q ny), then row i of J^T M.
            let (hkk, m) = scratch.products.split_at_mut(nw * nw);
            hkk.fill(0.0);
            for &(e, q, r) in &st.gain_pairs {
                hkk[q * nw + r] += h[e];
                if q != r {
                    hkk[r * nw + q] += h[e];
                }
            }
            m.fill(0.0);
            for (q, m_q) in m.chunks_exact_mut(ny).enumerate() {
                for r in 0..nw {
                    let c = hkk[q * nw + r];
                    if c != 0.0 {
                        for (o, &j) in m_q.iter_mut().zip(row_of_j(r)) {
                            *o += c * j;
                        }
                    }
                }
            }
            for i in 0..ny {
                let row = &mut out[block_index(ny, i, 0)..=block_index(ny, i, i)];
                for (q, m_q) in m.chunks_exact(ny).enumerate() {
                    let c = jk[i * nw + q];
                    for (o, &mq) in row.iter_mut().zip(m_q) {
                        *o += c * mq;
                    }
                }
            }
        }
        for &(e, q, l) in &st.gain_mixed {
            for (j, &jq) in row_of_j(q).enumerate() {
                let v = h[e] * jq;
                if j == l {
                    out[block_index(ny, j, j)] += 2.0 * v;
                } else {
                    out[block_index(ny, l.max(j), l.min(j))] += v;
                }
            }
        }
        let dl = &self.gain_multipliers[s];
        if !self.gain_curvature || dl.iter().all(|c| *c == 0.0) {
            return;
        }
        let xk: [f64; NX] = std::array::from_fn(|i| self.v[st.state + i]);
        let tk = &self.x[st.theta_k..st.theta_k + self.class.stage_params()];
        let hk = &mut scratch.curvature;
        self.class.gain_hessian_into(self.theta, tk, &xk, dl, hk);
        for i in 0..ny {
            let row = &mut out[block_index(ny, i, 0)..=block_index(ny, i, i)];
            for (o, &c) in row.iter_mut().zip(hk.row(i).iter()) {
                *o += c;
            }
        }
    }
}

fn all<'a>(mut v: impl Iterator<Item = &'a f64>) -> bool {
    v.all(|x| x.is_finite())
}

impl<P, C, const NX: usize, const NU: usize> NlpProblem for PolicyProblem<P, C, NX, NU>
where
    P: StageGainLayout<NX, NU>,
    C: PolicyClass<NX, NU>,
{
    fn num_variables(&self) -> usize {
        self.n
    }

    fn num_constraints(&self) -> usize {
        self.inner.num_constraints()
    }

    fn variable_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        let ni = self.outer_of.len();
        let (mut lo, mut up) = (vec![0.0; ni], vec![0.0; ni]);
        self.inner.variable_bounds(&mut lo, &mut up);
        lower.fill(f64::NEG_INFINITY);
        upper.fill(f64::INFINITY);
        for (i, o) in self.outer_of.iter().enumerate() {
            if let Some(o) = o {
                lower[*o] = lo[i];
                upper[*o] = up[i];
            }
        }
    }

    fn constraint_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        self.inner.constraint_bounds(lower, upper);
    }

    fn initial_point(&self, x: &mut [f64]) {
        let mut v = vec![0.0; self.outer_of.len()];
        self.inner.initial_point(&mut v);
        x.fill(0.0);
        for (i, o) in self.outer_of.iter().enumerate() {
            if let Some(o) = o {
                x[*o] = v[i];
            }
        }
        let Some(first) = self.stages.first() else {
            return;
        };
        // The inner start's gain (the scenario's initial W) as the class's starting point.
        let w = SMatrix::<f64, NU, NX>::from_fn(|a, b| v[first.gain + a * NX + b]);
        let (theta, theta_k) = self.class.initial_params(&w);
        let nth = self.class.shared_params();
        let ntk = self.class.stage_params();
        if theta.len() == nth {
            x[self.theta0..self.theta0 + nth].copy_from_slice(&theta);
        }
        if theta_k.len() == ntk {
            for st in &self.stages {
                x[st.theta_k..st.theta_k + ntk].copy_from_slice(&theta_k);
            }
        }
    }

    fn jacobian_structure(&self) -> Vec<(usize, usize)> {
        self.jac_struct.clone()
    }

    fn hessian_structure(&self) -> Vec<(usize, usize)> {
        self.hess_struct.clone()
    }

    fn objective(&mut self, x: &[f64]) -> Result<f64, EvalError> {
        self.refresh(x)?;
        let v = std::mem::take(&mut self.v);
        let f = self.inner.objective(&v);
        self.v = v;
        let weight = 0.5 * self.param_weight * self.param_offsets(x).map(|d| d * d).sum::<f64>();
        let f = f? + self.worst_case_objective(x) + weight;
        if f.is_finite() {
            Ok(f)
        } else {
            Err(EvalError::new("non-finite objective"))
        }
    }

    fn gradient(&mut self, x: &[f64], grad: &mut [f64]) -> Result<(), EvalError> {
        self.refresh(x)?;
        self.inner_gradient()?;
        grad.fill(0.0);
        for (i, o) in self.outer_of.iter().enumerate() {
            if let Some(o) = o {
                grad[*o] += self.inner_grad[i];
            }
        }
        for (s, st) in self.stages.iter().enumerate() {
            for q in 0..NU * NX {
                let gq = self.inner_grad[st.gain + q];
                if gq != 0.0 {
                    for (j, &d) in st.deps.iter().enumerate() {
                        grad[d] += gq * self.jk[s][(q, j)];
                    }
                }
            }
        }
        self.worst_case_gradient(x, grad);
        let rho = self.param_weight;
        for (g, d) in grad[self.theta0..].iter_mut().zip(self.param_offsets(x)) {
            *g += rho * d;
        }
        Ok(())
    }

    fn constraints(&mut self, x: &[f64], c: &mut [f64]) -> Result<(), EvalError> {
        self.refresh(x)?;
        let v = std::mem::take(&mut self.v);
        let r = self.inner.constraints(&v, c);
        self.v = v;
        r
    }

    fn jacobian_values(&mut self, x: &[f64], values: &mut [f64]) -> Result<(), EvalError> {
        self.refresh(x)?;
        self.inner_jacobian()?;
        for (out, t) in values.iter_mut().zip(&self.jac_terms) {
            *out = self.inner_jac[t.inner] * self.coef(t.coef);
        }
        Ok(())
    }

    fn hessian_values(
        &mut self,
        x: &[f64],
        obj_factor: f64,
        lambda: &[f64],
        values: &mut [f64],
    ) -> Result<(), EvalError> {
        self.refresh(x)?;
        self.inner
            .hessian_values(&self.v, obj_factor, lambda, &mut self.inner_hess)?;
        // dL/dK needs the inner gradient and Jacobian here (usually current already).
        self.inner_jacobian()?;
        self.inner_gradient()?;
        let nt = self.term_slots;
        values[..nt].fill(0.0);
        for &(e, slot) in &self.direct_terms {
            values[slot] += self.inner_hess[e];
        }
        for t in &self.cross_terms {
            values[t.slot] += t.factor * self.inner_hess[t.inner] * self.coef(t.u) * self.coef(t.v);
        }
        self.gain_multipliers_into(obj_factor, lambda);
        // The stages' blocks in parallel, then summed into the slots in stage order (the same
        // bits on any number of threads).
        let mut blocks = std::mem::take(&mut self.block_values);
        let mut scratch = std::mem::take(&mut self.block_scratch);
        let inputs = BlockInputs {
            class: &self.class,
            inner_hess: &self.inner_hess,
            jk: &self.jk,
            gain_multipliers: &self.gain_multipliers,
            v: &self.v,
            x,
            theta: self.theta(x),
            gain_curvature: self.gain_curvature,
        };
        blocks
            .par_iter_mut()
            .zip(scratch.par_iter_mut())
            .with_min_len(STAGES_PER_TASK)
            .zip(self.stages.par_iter().enumerate())
            .for_each(|((out, scratch), (s, st))| inputs.stage_block(s, st, out, scratch));
        for (st, block) in self.stages.iter().zip(&blocks) {
            for (&slot, &b) in st.block_slots.iter().zip(block) {
                values[slot] += b;
            }
        }
        self.block_values = blocks;
        self.block_scratch = scratch;
        let n_weight = self.param_weight_entries();
        values[nt..nt + n_weight].fill(obj_factor * self.param_weight);
        if self.inner.has_exact_hessian() {
            self.worst_case_hessian(x, obj_factor, &mut values[nt + n_weight..]);
        }
        if values.iter().any(|v| !v.is_finite()) {
            return Err(EvalError::new("non-finite Hessian of the policy"));
        }
        Ok(())
    }

    /// The inner program's stage roles with `theta` as the border, for a class without
    /// per-stage parameters (the stage factorisation has no place for `theta_k`).
    fn structured_kkt(&self) -> Result<StructuredKkt, LinsolveError> {
        if self.class.stage_params() > 0 {
            return Err(LinsolveError::NoStageStructure(
                "per-stage policy parameters".into(),
            ));
        }
        let (inner_variables, rows) = self.inner.stage_roles()?;
        let mut variables = vec![StageRole::Other; self.num_variables()];
        for (role, o) in inner_variables.into_iter().zip(&self.outer_of) {
            if let Some(o) = o {
                variables[*o] = role;
            }
        }
        let border = self.class.shared_params();
        for (i, role) in variables[self.theta0..].iter_mut().enumerate() {
            *role = StageRole::Border { i };
        }
        Ok(StructuredKkt {
            variables,
            rows,
            factorization: Box::new(StageLdlt::<NX, NU>::new(self.inner.stage_count(), border)),
        })
    }

    fn has_exact_hessian(&self) -> bool {
        self.inner.has_exact_hessian()
    }
}
