//! Evaluation of the transcribed NLP: values, gradient, Jacobian and Hessian, stage by stage.
//!
//! In: a primal point (and for the Hessian the objective factor and the multipliers). Out: the
//! [`NlpProblem`] callbacks of [`TrajectoryProblem`]: the caches of dynamics and robust-term
//! derivatives at the point, then per stage the objective's and constraints' values, the
//! gradient, and the Jacobian and Hessian entries, each stage's written block by block into the
//! slice its [`Block`]s are given by the same walk as the structure (`blocks`).

use super::blocks::{Block, Entry, HessianBlock, JacobianBlock, Var};
use super::layout::GainAt;
use super::parallel::{for_each_block, for_each_stage, for_each_stage_pair, sum_parts};
use super::problem::{TrajectoryProblem, point};
use super::scenario::{HessianMode, RobustForm};
use super::user_terms::{
    CostAt, PathAt, PathConstraints, StageCost, scalar_gradient, scalar_hessian,
};
use crate::derivatives;
use crate::linsolve::all_finite;
use crate::model::Model;
use crate::nlp::{EvalError, NlpProblem};
use crate::robust::{self, StageHessian, propagated};
use nalgebra::{SMatrix, SVector};

impl<M, const NX: usize, const NU: usize, C, G> TrajectoryProblem<M, NX, NU, C, G>
where
    M: Model<NX, NU>,
    C: StageCost<NX, NU>,
    G: PathConstraints<NX, NU>,
{
    /// Forgets the caches when `x` is a new point.
    fn refresh(&mut self, x: &[f64]) {
        if self.at.as_slice() != x {
            self.at.copy_from_slice(x);
            self.values_ok = false;
            self.derivs_ok = false;
        }
    }

    /// `F`, `A`, `B` at every stage and `d_max` at every robust stage.
    pub(super) fn ensure_values(&mut self, x: &[f64]) -> Result<(), EvalError> {
        self.refresh(x);
        if self.values_ok {
            return Ok(());
        }
        let gains = GainAt::new(&self.lay, self.res.w_init);
        let (model, res, stride) = (&self.model, &self.res, self.lay.stride);
        for_each_stage(&mut self.jac, |k, slot| {
            let (xk, uk) = point::<NX, NU>(x, k, stride);
            let j = derivatives::jacobians(model, &res.disc, &xk, &uk);
            check(
                all_finite_in(j.f.iter().chain(j.a.iter()).chain(j.b.iter())),
                || format!("non-finite dynamics at stage {k}"),
            )?;
            *slot = j;
            Ok(())
        })?;
        let (jac, start) = (&self.jac, res.robust_stages.start);
        for_each_stage(&mut self.spec, |i, slot| {
            let j = &jac[start + i];
            let w = gains.at(x, start + i);
            *slot = robust::spectrum(&j.a, &j.b, &w, &res.weights[i], res.eigengap_tol)
                .map_err(|e| EvalError::new(format!("robust term at stage {}: {e}", start + i)))?
                .smoothed(res.smoothing);
            Ok(())
        })?;
        self.values_ok = true;
        Ok(())
    }

    /// Second derivatives of `F` at every stage and the robust derivatives.
    fn ensure_derivs(&mut self, x: &[f64]) -> Result<(), EvalError> {
        self.ensure_values(x)?;
        if self.derivs_ok {
            return Ok(());
        }
        let gains = GainAt::new(&self.lay, self.res.w_init);
        let (model, res, stride) = (&self.model, &self.res, self.lay.stride);
        let (jac, spec, start) = (&self.jac, &self.spec, res.robust_stages.start);
        // The exact Hessian's curvature comes from the second derivatives' own passes.
        let exact = self.lay.paper && res.hessian == HessianMode::Exact;
        for_each_stage_pair(&mut self.second, &mut self.curvature, |k, slot, curv| {
            let (xk, uk) = point::<NX, NU>(x, k, stride);
            let (s, c) = if exact && res.robust_stages.contains(&k) {
                let i = k - start;
                robust::second_derivatives_with_curvature(
                    model,
                    &res.disc,
                    &xk,
                    &uk,
                    &jac[k],
                    &gains.at(x, k),
                    &res.weights[i],
                    &spec[i],
                )
            } else {
                (
                    derivatives::second_derivatives(model, &res.disc, &xk, &uk),
                    None,
                )
            };
            let ok = s.fxx.iter().all(|m| all_finite_in(m.iter()))
                && s.fxu.iter().all(|m| all_finite_in(m.iter()))
                && s.fuu.iter().all(|m| all_finite_in(m.iter()));
            check(ok, || format!("non-finite second derivatives at stage {k}"))?;
            *slot = s;
            *curv = c;
            Ok(())
        })?;
        let (second, spec, start) = (&self.second, &self.spec, res.robust_stages.start);
        for_each_stage(&mut self.rob, |i, slot| {
            let w = gains.at(x, start + i);
            // The values pass's spectrum is at the same point and gain: no second eigensolve.
            *slot =
                robust::derivatives_with_spectrum(&second[start + i], &w, &res.weights[i], spec[i]);
            Ok(())
        })?;
        self.derivs_ok = true;
        Ok(())
    }

    /// `sum tr(P E_{k+1})` over the robust stages (propagated form).
    fn trace_sum(&self, x: &[f64]) -> f64 {
        self.res
            .robust_stages
            .clone()
            .filter_map(|k| self.ellipsoid(x, k + 1))
            .map(|e| (self.res.p * e).trace())
            .sum()
    }

    /// The propagation and margin rows of stage `k` into `rows`, the stage's rows (from
    /// `lay.row[k]`).
    fn extra_constraints(&self, x: &[f64], k: usize, rows: &mut [f64]) {
        let w = self.gain_at(x, k);
        let uk = self.control(x, k);
        let e = self.margin_ellipsoid(x, k);
        if let Some(next) = self.ellipsoid(x, k + 1) {
            let j = &self.jac[k];
            let res = next - propagated::propagate(&(j.a + j.b * w), &e, &self.res.sigma_w);
            let p0 = self.lay.propagation_row(k) - self.lay.row[k];
            propagated::pack(&res, &mut rows[p0..p0 + self.lay.ne]);
        }
        let m0 = self.lay.margin_row(k) - self.lay.row[k];
        for (i, mr) in self.lay.margin.iter().enumerate() {
            rows[m0 + i] = mr.value(self.res.margin, &uk, &w, &e);
        }
    }

    /// The Lagrangian Hessian blocks of the propagation and margin rows of stage `k`.
    fn extra_hessian(&self, x: &[f64], k: usize, lambda: &[f64]) -> propagated::StageHessian {
        let mut h = propagated::StageHessian::zeros(NX, NU);
        let w = self.gain_at(x, k);
        let e = self.margin_ellipsoid(x, k);
        if self.lay.ne > 0 {
            let p0 = self.lay.propagation_row(k);
            let td = (self.res.hessian == HessianMode::Exact).then(|| {
                let (xk, uk) = self.stage_point(x, k);
                derivatives::third_derivatives(&self.model, &self.res.disc, &xk, &uk)
            });
            propagated::add_propagation_hessian(
                &self.second[k],
                td.as_ref(),
                &w,
                &e,
                &lambda[p0..p0 + self.lay.ne],
                &mut h,
            );
        }
        let m0 = self.lay.margin_row(k);
        for (i, mr) in self.lay.margin.iter().enumerate() {
            mr.add_hessian(self.res.margin, lambda[m0 + i], &w, &e, &mut h);
        }
        h
    }

    /// The gradient entries of `(x_k, u_k)` (and zeros for `E_{k+1}`) into `out`, and stage
    /// `k`'s share of the `W` entries into `part`.
    fn gradient_stage(&self, x: &[f64], k: usize, out: &mut [f64], part: &mut [f64]) {
        let r = &self.res;
        let (xk, uk) = self.stage_point(x, k);
        let dx = SVector::<f64, NX>::from(xk) - r.goal;
        let u = SVector::<f64, NU>::from(uk);
        let mut gx = (r.q + r.q.transpose()) * dx;
        let mut gu = (r.r + r.r.transpose()) * u;
        if self.cost.is_active() {
            let (_, cx, cu) = scalar_gradient(&CostAt(&self.cost, k), &xk, &uk);
            gx += cx;
            gu += cu;
        }
        part.fill(0.0);
        if r.form == RobustForm::Objective
            && let Some(i) = self.lay.robust_index(k)
        {
            gx += self.rob[i].grad_x * r.alpha;
            gu += self.rob[i].grad_u * r.alpha;
            for a in 0..NU {
                for b in 0..NX {
                    part[a * NX + b] = r.alpha * self.rob[i].grad_w[(a, b)];
                }
            }
        }
        out.fill(0.0);
        out[..NX].copy_from_slice(gx.as_slice());
        out[NX..NX + NU].copy_from_slice(gu.as_slice());
        if self.lay.stage_gains {
            out[NX + NU..NX + NU + self.lay.nw].copy_from_slice(&part[..self.lay.nw]);
            part.fill(0.0);
        }
    }

    /// The Jacobian entries of stage `k`'s rows into `out`, block by block ([`JacobianBlock`]).
    fn jacobian_stage(&self, x: &[f64], k: usize, out: &mut [f64]) {
        let j = &self.jac[k];
        let (xk, uk) = self.stage_point(x, k);
        // The gain and the ellipsoid of the propagation and margin rows, once per stage.
        let mut gain_ellipsoid = None;
        let mut gain_ellipsoid = || {
            *gain_ellipsoid.get_or_insert_with(|| (self.gain_at(x, k), self.margin_ellipsoid(x, k)))
        };
        self.lay
            .for_each_jacobian_block(k, out, |what, block, out| match what {
                JacobianBlock::Defects => block.write(out, |e| match e.var {
                    Var::Stage if e.j < NX => -j.a[(e.i, e.j)],
                    Var::Stage => -j.b[(e.i, e.j - NX)],
                    _ => 1.0,
                }),
                JacobianBlock::Path => {
                    // One gradient per row, taken at the row's first entry.
                    let mut row = (usize::MAX, SVector::zeros(), SVector::zeros());
                    block.write(out, |e| {
                        if row.0 != e.i {
                            let (_, gx, gu) =
                                scalar_gradient(&PathAt(&self.path, e.i, k), &xk, &uk);
                            row = (e.i, gx, gu);
                        }
                        if e.j < NX {
                            row.1[e.j]
                        } else {
                            row.2[e.j - NX]
                        }
                    });
                }
                JacobianBlock::Robust(i) => {
                    let sign = if self.res.form == RobustForm::Epigraph {
                        -1.0
                    } else {
                        1.0
                    };
                    let rd = &self.rob[i];
                    block.write(out, |e| match e.var {
                        Var::Stage if e.j < NX => sign * rd.grad_x[e.j],
                        Var::Stage => sign * rd.grad_u[e.j - NX],
                        Var::Gain => sign * rd.grad_w[(e.j / NX, e.j % NX)],
                        _ => 1.0,
                    });
                }
                JacobianBlock::Propagation => {
                    let (w, em) = gain_ellipsoid();
                    let pj = propagated::propagation_jacobian(&self.second[k], &w, &em);
                    block.write(out, |e| match e.var {
                        Var::Ellipsoid => pj.de[(e.i, e.j)],
                        Var::Stage => pj.dz[(e.i, e.j)],
                        Var::NextEllipsoid => 1.0,
                        _ => pj.dw[(e.i, e.j)],
                    });
                }
                JacobianBlock::Margin(i) => {
                    let (w, em) = gain_ellipsoid();
                    let (du, dw, de) = self.lay.margin[i].gradient(self.res.margin, &uk, &w, &em);
                    block.write(out, |e| match e.var {
                        Var::Control => du,
                        Var::Gain => dw[e.j],
                        _ => de[e.j],
                    });
                }
            });
    }

    /// The Lagrangian Hessian entries of stage `k` into `out` (its blocks, [`HessianBlock`])
    /// and the stage's share of the gain-gain block into `ww`: the dynamics', costs' and path
    /// constraints' `(x_k, u_k)` blocks here, the robust term's and the propagation and margin
    /// rows' through [`Self::write_hessian_stage`].
    #[allow(clippy::too_many_arguments)]
    fn hessian_stage(
        &self,
        x: &[f64],
        k: usize,
        gain: &SMatrix<f64, NU, NX>,
        obj_factor: f64,
        lambda: &[f64],
        out: &mut [f64],
        ww: &mut [f64],
    ) -> Result<(), EvalError> {
        let lay = &self.lay;
        let r = &self.res;
        ww.fill(0.0);
        let (xk, uk) = self.stage_point(x, k);
        let r0 = lay.row[k];
        // Defects x_{k+1} - F: the Hessian of lambda^T c is -sum_i lambda_i hess F_i.
        let lam = SVector::<f64, NX>::from_fn(|i, _| -lambda[r0 + i]);
        let (mut hxx, mut hxu, mut huu) = self.second[k].lagrangian_hessian(&lam);
        hxx += (r.q + r.q.transpose()) * obj_factor;
        huu += (r.r + r.r.transpose()) * obj_factor;
        if self.cost.is_active() {
            let (cxx, cxu, cuu) = scalar_hessian(&CostAt(&self.cost, k), &xk, &uk);
            hxx += cxx * obj_factor;
            hxu += cxu * obj_factor;
            huu += cuu * obj_factor;
        }
        for g in 0..lay.ng {
            let mu = lambda[r0 + NX + g];
            if mu != 0.0 {
                let (gxx, gxu, guu) = scalar_hessian(&PathAt(&self.path, g, k), &xk, &uk);
                hxx += gxx * mu;
                hxu += gxu * mu;
                huu += guu * mu;
            }
        }
        let extra =
            (lay.ne > 0 || !lay.margin.is_empty()).then(|| self.extra_hessian(x, k, lambda));
        let sums = StageSums { hxx, hxu, huu };
        if let Some(i) = lay.robust_index(k) {
            let coef = self.robust_coef(k, obj_factor, lambda);
            let failed = |e: robust::RobustError| {
                EvalError::new(format!("robust Hessian at stage {k}: {e}"))
            };
            let (sd, weights, rd) = (&self.second[k], &r.weights[i], &self.rob[i]);
            if r.smoothing > 0.0 && r.hessian != HessianMode::ResidualGaussNewton {
                // The curvature is there in the exact mode only.
                let curvature = self.curvature[k].as_ref();
                let h =
                    robust::smoothed_hessian(sd, gain, weights, rd, curvature).map_err(failed)?;
                self.write_hessian_stage(k, Some((&h, coef)), sums, extra.as_ref(), out, ww);
            } else {
                let h = match r.hessian {
                    HessianMode::ResidualGaussNewton => {
                        robust::RobustHessian::gauss_newton(&rd.gauss_newton)
                    }
                    HessianMode::GaussNewton => {
                        robust::spectral_gauss_newton(sd, gain, weights, rd).map_err(failed)?
                    }
                    HessianMode::Exact => robust::exact_hessian_with_curvature(
                        sd,
                        gain,
                        weights,
                        rd,
                        self.curvature[k].as_ref(),
                    )
                    .map_err(failed)?,
                };
                self.write_hessian_stage(k, Some((&h, coef)), sums, extra.as_ref(), out, ww);
            }
        } else {
            let none: Option<(&robust::RobustHessian<NX, NU>, f64)> = None;
            self.write_hessian_stage(k, none, sums, extra.as_ref(), out, ww);
        }
        check(all_finite_in(out.iter().chain(ww.iter())), || {
            format!("non-finite Hessian at stage {k}")
        })
    }

    /// Writes stage `k`'s Hessian blocks into `out` from the `(x_k, u_k)` sums of the dynamics,
    /// costs and path constraints, adding (in this order) `coef` times the robust term's
    /// Hessian and the propagation and margin rows' `extra`; the gain-gain shares of both are
    /// summed into `ww` (copied into the stage's own gain block with per-stage gains).
    // Inlined into each branch of `hessian_stage`, so that the robust Hessian is read in place.
    #[inline(always)]
    fn write_hessian_stage<H: StageHessian<NX, NU>>(
        &self,
        k: usize,
        robust: Option<(&H, f64)>,
        mut sums: StageSums<NX, NU>,
        extra: Option<&propagated::StageHessian>,
        out: &mut [f64],
        ww: &mut [f64],
    ) {
        let gain_pairs = self.lay.gain_block(k);
        if let Some((h, coef)) = robust {
            sums.hxx += h.xx() * coef;
            sums.hxu += h.xu() * coef;
            sums.huu += h.uu() * coef;
            gain_pairs.accumulate(ww, |e| coef * h.ww(e.i, e.j));
        }
        if let Some(h) = extra {
            sums.hxx += h.zz.fixed_view::<NX, NX>(0, 0);
            sums.hxu += h.zz.fixed_view::<NX, NU>(0, NX);
            sums.huu += h.zz.fixed_view::<NU, NU>(NX, NX);
            gain_pairs.accumulate(ww, |e| h.ww[(e.i, e.j)]);
        }
        self.lay
            .for_each_hessian_block(k, out, |what, block, out| match what {
                HessianBlock::Stage => block.write(out, |e| sums.entry(e.i, e.j)),
                HessianBlock::GainStage => match robust {
                    Some((h, coef)) => block.write(out, |e| {
                        coef * if e.j < NX {
                            h.wx(e.i, e.j)
                        } else {
                            h.wu(e.i, e.j - NX)
                        }
                    }),
                    None => write_extra(block, out, extra, |h, e| h.wz[(e.i, e.j)]),
                },
                HessianBlock::StageEllipsoid => {
                    write_extra(block, out, extra, |h, e| h.ze[(e.i, e.j)])
                }
                HessianBlock::GainEllipsoid => {
                    write_extra(block, out, extra, |h, e| h.we[(e.i, e.j)])
                }
                HessianBlock::Ellipsoid => write_extra(block, out, extra, |h, e| h.ee[(e.i, e.j)]),
                HessianBlock::OwnGain => {
                    out.copy_from_slice(ww);
                    ww.fill(0.0);
                }
            });
    }

    /// Coefficient of the robust term's Hessian at stage `k` in the Lagrangian.
    fn robust_coef(&self, k: usize, obj_factor: f64, lambda: &[f64]) -> f64 {
        match self.res.form {
            RobustForm::Objective => obj_factor * self.res.alpha,
            RobustForm::Constraint => lambda[self.lay.row[k] + NX + self.lay.ng],
            RobustForm::Epigraph => -lambda[self.lay.row[k] + NX + self.lay.ng],
            RobustForm::Propagated | RobustForm::Off => 0.0,
        }
    }
}

/// The `(x_k, u_k)` blocks of a stage's Lagrangian Hessian, summed over its terms.
#[derive(Debug, Clone, Copy)]
struct StageSums<const NX: usize, const NU: usize> {
    hxx: SMatrix<f64, NX, NX>,
    hxu: SMatrix<f64, NX, NU>,
    huu: SMatrix<f64, NU, NU>,
}

impl<const NX: usize, const NU: usize> StageSums<NX, NU> {
    /// Entry `(i, j)` of the lower triangle over `(x_k, u_k)` (`j <= i`).
    #[inline(always)]
    fn entry(&self, i: usize, j: usize) -> f64 {
        match (i < NX, j < NX) {
            (true, true) => self.hxx[(i, j)],
            (false, true) => self.hxu[(j, i - NX)],
            (false, false) => self.huu[(i - NX, j - NX)],
            (true, false) => 0.0,
        }
    }
}

/// Writes `value(h, entry)` of the propagation and margin rows' Hessian `h` into a block's
/// values, or zeros without it.
#[inline(always)]
fn write_extra(
    block: &Block,
    out: &mut [f64],
    extra: Option<&propagated::StageHessian>,
    value: impl Fn(&propagated::StageHessian, Entry) -> f64,
) {
    match extra {
        Some(h) => block.write(out, |e| value(h, e)),
        None => out.fill(0.0),
    }
}

/// `Ok` when `ok`, else the evaluation error `what()`.
fn check(ok: bool, what: impl FnOnce() -> String) -> Result<(), EvalError> {
    if ok {
        Ok(())
    } else {
        Err(EvalError::new(what()))
    }
}

fn all_finite_in<'a>(v: impl IntoIterator<Item = &'a f64>) -> bool {
    v.into_iter().all(|x| x.is_finite())
}

impl<M, const NX: usize, const NU: usize, C, G> NlpProblem for TrajectoryProblem<M, NX, NU, C, G>
where
    M: Model<NX, NU>,
    C: StageCost<NX, NU>,
    G: PathConstraints<NX, NU>,
{
    fn num_variables(&self) -> usize {
        self.lay.n
    }

    fn num_constraints(&self) -> usize {
        self.lay.m
    }

    fn structured_kkt(&self) -> Result<crate::linalg::StructuredKkt, crate::linalg::LinsolveError> {
        super::stage_kkt::offer::<NX, NU>(&self.lay)
    }

    fn variable_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        lower.fill(f64::NEG_INFINITY);
        upper.fill(f64::INFINITY);
        let r = &self.res;
        for k in 0..=r.horizon {
            let i = self.state_index(k);
            lower[i..i + NX].copy_from_slice(&r.x_lower);
            upper[i..i + NX].copy_from_slice(&r.x_upper);
            if k < r.horizon {
                let i = self.control_index(k);
                lower[i..i + NU].copy_from_slice(&r.u_lower);
                upper[i..i + NU].copy_from_slice(&r.u_upper);
            }
        }
        // Slacks bound d_max >= 0 from above, so they are non-negative too.
        lower[self.lay.slack0..self.lay.w0].fill(0.0);
        // The diagonal of every E_k is non-negative (E_k is positive semidefinite): without this
        // bound the linear trace cost is unbounded below along the linearised propagation.
        for k in 1..=r.horizon {
            if let Some(e) = self.ellipsoid_index(k) {
                for p in propagated::packed_diagonal(NX) {
                    lower[e + p] = 0.0;
                }
            }
        }
    }

    fn constraint_bounds(&self, lower: &mut [f64], upper: &mut [f64]) {
        lower.fill(0.0);
        upper.fill(0.0);
        let lay = &self.lay;
        for k in 0..self.res.horizon {
            let r0 = lay.row[k] + NX;
            for i in 0..lay.ng {
                upper[r0 + i] = f64::INFINITY;
            }
            if let Some(i) = self.lay.robust_index(k) {
                let r = r0 + lay.ng;
                match self.res.form {
                    RobustForm::Constraint => {
                        lower[r] = f64::NEG_INFINITY;
                        upper[r] = self.res.eps[i];
                    }
                    RobustForm::Epigraph => upper[r] = f64::INFINITY,
                    RobustForm::Objective | RobustForm::Propagated | RobustForm::Off => {}
                }
            }
            let m0 = self.lay.margin_row(k);
            upper[m0..m0 + lay.margin.len()].fill(f64::INFINITY);
        }
    }

    fn initial_point(&self, x: &mut [f64]) {
        x.fill(0.0);
        let r = &self.res;
        for k in 0..=r.horizon {
            let i = self.state_index(k);
            x[i..i + NX].copy_from_slice(&r.x_init[k]);
            if k < r.horizon {
                let i = self.control_index(k);
                x[i..i + NU].copy_from_slice(&r.u_init[k]);
            }
        }
        let starts: Vec<usize> = match self.gain_index() {
            Some(w0) => vec![w0],
            None => (0..r.horizon)
                .filter_map(|k| self.stage_gain_index(k))
                .collect(),
        };
        for w0 in starts {
            for a in 0..NU {
                for b in 0..NX {
                    x[w0 + a * NX + b] = r.w_init[(a, b)];
                }
            }
        }
        // Every ellipsoid starts at Sigma_w, the least any E_k can be (E_k >= Sigma_w for k >= 1).
        // Propagating E_0 along the starting trajectory instead satisfies the propagation rows
        // but grows along an open-loop (W = 0) start, to traces ~100 times the optimal ones.
        for k in 1..=r.horizon {
            if let Some(i) = self.ellipsoid_index(k) {
                propagated::pack(&r.sigma_w, &mut x[i..i + self.lay.ne]);
            }
        }
    }

    fn jacobian_structure(&self) -> Vec<(usize, usize)> {
        self.lay.jacobian_structure()
    }

    fn hessian_structure(&self) -> Vec<(usize, usize)> {
        self.lay.hessian_structure()
    }

    fn objective(&mut self, x: &[f64]) -> Result<f64, EvalError> {
        check(all_finite(x), || "non-finite variables".into())?;
        let robust_value = self.res.form == RobustForm::Objective;
        if robust_value {
            self.ensure_values(x)?;
        }
        // The stages' costs on the pool, summed here in stage order: the bits of one loop.
        let (r, cost, stride) = (&self.res, &self.cost, self.lay.stride);
        let active = cost.is_active();
        for_each_stage(&mut self.stage_costs, |k, slot| {
            let (xk, uk) = point::<NX, NU>(x, k, stride);
            let dx = SVector::<f64, NX>::from(xk) - r.goal;
            let u = SVector::<f64, NU>::from(uk);
            slot[0] = dx.dot(&(r.q * dx)) + u.dot(&(r.r * u));
            if active {
                slot[1] = cost.cost(k, &xk, &uk);
            }
            Ok(())
        })?;
        let mut f = 0.0;
        for &[quadratic, user] in &self.stage_costs {
            f += quadratic;
            if active {
                f += user;
            }
        }
        let dx = SVector::<f64, NX>::from(self.state(x, r.horizon)) - r.goal;
        f += dx.dot(&(r.qn * dx));
        match r.form {
            RobustForm::Objective => {
                f += r.alpha * self.spec.iter().map(|s| s.value()).sum::<f64>()
            }
            RobustForm::Epigraph => {
                f += r.alpha * x[self.lay.slack0..self.lay.w0].iter().sum::<f64>()
            }
            RobustForm::Propagated => f += r.alpha * self.trace_sum(x),
            RobustForm::Constraint | RobustForm::Off => {}
        }
        check(f.is_finite(), || "non-finite objective".into())?;
        Ok(f)
    }

    fn gradient(&mut self, x: &[f64], grad: &mut [f64]) -> Result<(), EvalError> {
        check(all_finite(x), || "non-finite variables".into())?;
        if self.res.form == RobustForm::Objective {
            self.ensure_derivs(x)?;
        }
        let (n_st, stride, nw) = (self.res.horizon, self.lay.stride, self.lay.nw);
        let mut parts = std::mem::take(&mut self.parts);
        let this = &*self;
        let result = for_each_block(
            n_st,
            &|k| k * stride,
            &mut grad[..this.lay.x_last],
            &mut parts,
            nw,
            &|k, out, part| {
                this.gradient_stage(x, k, out, part);
                Ok(())
            },
        );
        sum_parts(&parts[..n_st * nw], &mut grad[self.lay.w0..]);
        self.parts = parts;
        result?;
        let r = &self.res;
        let dx = SVector::<f64, NX>::from(self.state(x, r.horizon)) - r.goal;
        let gn = (r.qn + r.qn.transpose()) * dx;
        grad[self.lay.x_last..self.lay.w0].fill(0.0);
        grad[self.lay.x_last..self.lay.x_last + NX].copy_from_slice(gn.as_slice());
        if r.form == RobustForm::Epigraph {
            grad[self.lay.slack0..self.lay.w0].fill(r.alpha);
        }
        if r.form == RobustForm::Propagated {
            let g = propagated::trace_gradient(&r.p);
            for k in r.robust_stages.clone() {
                if let Some(e) = self.ellipsoid_index(k + 1) {
                    for (q, gq) in g.iter().enumerate() {
                        grad[e + q] += r.alpha * gq;
                    }
                }
            }
        }
        check(all_finite(grad), || "non-finite gradient".into())
    }

    fn constraints(&mut self, x: &[f64], c: &mut [f64]) -> Result<(), EvalError> {
        check(all_finite(x), || "non-finite variables".into())?;
        self.ensure_values(x)?;
        let lay = &self.lay;
        let r = &self.res;
        let x0 = self.state(x, 0);
        for i in 0..NX {
            c[i] = x0[i] - r.x0[i];
        }
        // Each stage's rows from `lay.row[k]`, in parallel on long horizons.
        for_each_block(
            r.horizon,
            &|k| lay.row[k],
            &mut c[lay.row[0]..],
            &mut [],
            0,
            &|k, rows, _| {
                let next = self.state(x, k + 1);
                let f = &self.jac[k].f;
                for i in 0..NX {
                    rows[i] = next[i] - f[i];
                }
                if lay.ng > 0 {
                    let (xk, uk) = self.stage_point(x, k);
                    for g in 0..lay.ng {
                        rows[NX + g] = self.path.value(g, k, &xk, &uk);
                    }
                }
                if let Some(i) = self.lay.robust_index(k) {
                    let row = NX + lay.ng;
                    match r.form {
                        RobustForm::Constraint => rows[row] = self.spec[i].value(),
                        RobustForm::Epigraph => {
                            rows[row] = x[lay.slack0 + i] - self.spec[i].value()
                        }
                        RobustForm::Objective | RobustForm::Propagated | RobustForm::Off => {}
                    }
                }
                if lay.ne > 0 || !lay.margin.is_empty() {
                    self.extra_constraints(x, k, rows);
                }
                Ok(())
            },
        )?;
        if r.terminal_constraint {
            let r0 = lay.row[r.horizon];
            let xn = self.state(x, r.horizon);
            for i in 0..NX {
                c[r0 + i] = xn[i] - r.goal[i];
            }
        }
        check(all_finite(c), || "non-finite constraints".into())
    }

    fn jacobian_values(&mut self, x: &[f64], values: &mut [f64]) -> Result<(), EvalError> {
        check(all_finite(x), || "non-finite variables".into())?;
        let robust_rows = matches!(self.res.form, RobustForm::Constraint | RobustForm::Epigraph);
        if robust_rows || self.lay.ne > 0 {
            self.ensure_derivs(x)?;
        } else {
            self.ensure_values(x)?;
        }
        let lay = &self.lay;
        let n_st = self.res.horizon;
        let initial = lay.initial_block();
        initial.write(&mut values[..initial.len()], |_| 1.0);
        for_each_block(
            n_st,
            &|k| lay.jac[k],
            &mut values[lay.jac[0]..],
            &mut [],
            0,
            &|k, out, _| {
                self.jacobian_stage(x, k, out);
                check(all_finite(out), || {
                    format!("non-finite Jacobian at stage {k}")
                })
            },
        )?;
        if let Some(terminal) = lay.terminal_block() {
            terminal.write(&mut values[lay.jac[n_st]..], |_| 1.0);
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
        check(all_finite(x), || "non-finite variables".into())?;
        self.ensure_derivs(x)?;
        let n_st = self.res.horizon;
        let nww = self.lay.nw * (self.lay.nw + 1) / 2;
        let ww_start = self.lay.hess[n_st + 1];
        let gains = GainAt::new(&self.lay, self.res.w_init);
        let mut parts = std::mem::take(&mut self.parts);
        let this = &*self;
        let result = for_each_block(
            n_st,
            &|k| this.lay.hess[k],
            &mut values[..this.lay.hess[n_st]],
            &mut parts,
            nww,
            &|k, out, ww| this.hessian_stage(x, k, &gains.at(x, k), obj_factor, lambda, out, ww),
        );
        // With per-stage gains the border is empty (the stage blocks hold K_k-K_k).
        sum_parts(&parts[..n_st * nww], &mut values[ww_start..]);
        self.parts = parts;
        result?;
        let r = &self.res;
        let qn = (r.qn + r.qn.transpose()) * obj_factor;
        let out = &mut values[self.lay.hess[n_st]..ww_start];
        self.lay
            .terminal_hessian_block()
            .write(out, |e| qn[(e.i, e.j)]);
        check(all_finite(&values[self.lay.hess[n_st]..]), || {
            "non-finite Hessian".into()
        })
    }
}
