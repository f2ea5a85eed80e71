//! The barrier update: how `mu` (and with it `tau`) changes from one iteration to the next.
//!
//! In: the [`Solver`] state and the optimality [`Measures`] at the iterate. Out: `mu` and `tau`
//! for this iteration, or the range the quality-function oracle must choose `mu` in once the
//! KKT matrix is factored ([`OracleRange`]; [`Solver::quality_function_mu`] does that), or a
//! stop when the step became too small at the smallest `mu`. The strategies are IPOPT's: the
//! monotone Fiacco-McCormick decrease, and the adaptive update (LOQO's or the quality-function
//! oracle in free mode, globalised by a filter or by the primal-dual error).

use std::collections::VecDeque;

use super::direction::StepFail;
use super::direction::{bound_step, ftb};
use super::filter::Filter;
use super::iterate::{Measures, Solver, Work};
use super::run::{RESERVED_ITERATIONS, Shared, Stop};
use super::settings::{AdaptiveMuGlobalization, MuOracle, MuStrategy, Settings};
use super::status::Status;
use crate::linalg::vector::{dot, norm_1};

/// Whether the quality-function oracle can set `mu` in a run (the adaptive strategy with that
/// oracle, outside restoration).
pub(super) fn oracle_can_run(st: &Settings, restoration: bool) -> bool {
    st.mu_strategy == MuStrategy::Adaptive
        && st.mu_oracle == MuOracle::QualityFunction
        && !restoration
}

/// The barrier update of a run: the monotone rule, and the adaptive update where it applies.
pub(super) struct BarrierUpdate {
    /// The adaptive update (on the original problem only; restoration is monotone).
    adaptive: Option<AdaptiveMu>,
    /// The smallest `mu`.
    mu_floor: f64,
    /// The last step was negligible: decrease `mu` (IPOPT's tiny-step flag).
    tiny_step: bool,
}

impl BarrierUpdate {
    /// The update of a run with these settings.
    pub fn new(st: &Settings, restoration: bool) -> Self {
        let mu_floor = st
            .mu_min
            .min(0.5 * st.tol.min(st.compl_inf_tol) / (st.barrier_tol_factor + 1.0));
        let adaptive = (st.mu_strategy == MuStrategy::Adaptive && !restoration)
            .then(|| AdaptiveMu::new(st.adaptive_mu_kkterror_red_iters));
        Self {
            adaptive,
            mu_floor,
            tiny_step: false,
        }
    }

    /// Records that the step just taken was negligible.
    pub fn tiny_step_taken(&mut self) {
        self.tiny_step = true;
    }

    /// Sets `mu` and `tau` for this iteration from the `measures` at the iterate (whose
    /// overall error at `mu = 0` is `nlp_error`); `Some`: the quality-function oracle sets `mu`
    /// once the matrix is factored. Stops when a tiny step was taken at the smallest `mu`.
    pub fn update(
        &mut self,
        s: &mut Solver<'_, '_>,
        measures: &Measures,
        nlp_error: f64,
    ) -> Result<Option<OracleRange>, Stop> {
        // The adaptive update sets mu in free mode; in its monotone mode, and always under
        // the monotone strategy, mu falls by the Fiacco-McCormick rule.
        let st = s.st;
        let update = match self.adaptive.as_mut() {
            Some(a) => a.update(s, st, nlp_error, self.mu_floor, &mut self.tiny_step),
            None => MuUpdate::Monotone,
        };
        match update {
            MuUpdate::Monotone => {
                self.monotone(s, measures)?;
                Ok(None)
            }
            MuUpdate::Set => Ok(None),
            MuUpdate::Oracle(range) => Ok(Some(range)),
        }
    }

    /// The monotone (Fiacco-McCormick) decrease; several decreases may happen at once.
    fn monotone(&mut self, s: &mut Solver<'_, '_>, measures: &Measures) -> Result<(), Stop> {
        let st = s.st;
        let mu_floor = self.mu_floor;
        loop {
            let emu = measures.errors(s.mu).overall;
            if (emu <= st.barrier_tol_factor * s.mu || self.tiny_step) && s.mu > mu_floor {
                let new_mu = mu_floor.max(
                    (st.mu_linear_decrease_factor * s.mu)
                        .min(s.mu.powf(st.mu_superlinear_decrease_power)),
                );
                s.mu = new_mu;
                s.tau = st.tau_min.max(1.0 - s.mu);
                s.filter.clear();
                if self.tiny_step {
                    self.tiny_step = false;
                    return Ok(());
                }
            } else {
                if self.tiny_step && s.mu <= mu_floor {
                    return Err(Stop::new(Status::SearchDirectionTooSmall));
                }
                return Ok(());
            }
        }
    }
}

/// IPOPT's adaptive barrier update (`Settings::mu_strategy = Adaptive`): the LOQO oracle in
/// free mode, and a globalisation that falls back to monotone decreases while free mode makes
/// no progress: a filter of objective and constraint violation, or the primal-dual error.
struct AdaptiveMu {
    /// Free mode (the oracle sets mu) or monotone mode.
    free: bool,
    /// Filter globalisation: `(theta, f)` of the accepted free-mode iterates.
    filter: Filter,
    /// KKT-error globalisation: the primal-dual error at the last accepted free-mode iterates,
    /// oldest first.
    refs: VecDeque<f64>,
    /// How many of them are kept (`adaptive_mu_kkterror_red_iters`).
    keep: usize,
    /// Upper bound on mu, fixed at the first update (NaN before).
    mu_max: f64,
}

impl AdaptiveMu {
    fn new(keep: usize) -> Self {
        let mut filter = Filter::default();
        filter.reserve(RESERVED_ITERATIONS);
        AdaptiveMu {
            free: true,
            filter,
            refs: VecDeque::with_capacity(keep + 1),
            keep,
            mu_max: f64::NAN,
        }
    }

    /// Sufficient progress at `(theta, f)` with optimality error `nlp_error` and primal-dual
    /// quality `quality`: acceptable to the filter with a margin, or (KKT error) fewer
    /// references than kept yet or the quality below the reduction factor times one of them.
    fn progress(&self, st: &Settings, theta: f64, f: f64, nlp_error: f64, quality: f64) -> bool {
        match st.adaptive_mu_globalization {
            AdaptiveMuGlobalization::ObjConstrFilter => {
                let margin = st.filter_margin_fact * st.filter_max_margin.min(nlp_error);
                self.filter.acceptable(theta + margin, f + margin)
            }
            AdaptiveMuGlobalization::KktError => {
                self.refs.len() < self.keep
                    || self
                        .refs
                        .iter()
                        .any(|&r| quality <= st.adaptive_mu_kkterror_red_fact * r)
            }
        }
    }

    fn remember(&mut self, st: &Settings, theta: f64, f: f64, quality: f64) {
        match st.adaptive_mu_globalization {
            AdaptiveMuGlobalization::ObjConstrFilter => self.filter.add(theta, f),
            AdaptiveMuGlobalization::KktError => {
                if self.refs.len() >= self.keep {
                    self.refs.pop_front();
                }
                self.refs.push_back(quality);
            }
        }
    }

    /// Sets mu and tau for this iteration, or leaves mu to the monotone rule (monotone mode
    /// without the progress to leave it) or to the quality-function oracle.
    fn update(
        &mut self,
        s: &mut Solver<'_, '_>,
        st: &Settings,
        nlp_error: f64,
        mu_floor: f64,
        tiny_step: &mut bool,
    ) -> MuUpdate {
        let Some((avg, min)) = s.complementarity().filter(|&(avg, _)| avg > 0.0) else {
            // No bounds: nothing for a barrier to do (IPOPT takes its smallest mu).
            s.mu = mu_floor;
            s.tau = st.tau_min;
            return MuUpdate::Set;
        };
        if self.mu_max.is_nan() {
            self.mu_max = st.mu_max_fact * avg;
        }
        let quality = match st.adaptive_mu_globalization {
            AdaptiveMuGlobalization::KktError => s.pd_quality(),
            AdaptiveMuGlobalization::ObjConstrFilter => 0.0,
        };
        let (theta, f) = (norm_1(&s.g), s.f);
        let progress = self.progress(st, theta, f, nlp_error, quality) && !*tiny_step;
        if self.free {
            if !progress {
                self.free = false;
                *tiny_step = false;
                s.mu = (st.adaptive_mu_monotone_init_factor * avg)
                    .min(self.mu_max)
                    .max(mu_floor);
                s.tau = st.tau_min.max(1.0 - s.mu);
                s.filter.clear();
                return MuUpdate::Set;
            }
            self.remember(st, theta, f, quality);
        } else if progress {
            self.free = true;
            self.remember(st, theta, f, quality);
        } else {
            return MuUpdate::Monotone;
        }
        s.tau = st.tau_min.max(1.0 - nlp_error);
        s.filter.clear();
        match st.mu_oracle {
            MuOracle::QualityFunction => MuUpdate::Oracle(OracleRange {
                avg,
                mu_min: mu_floor,
                mu_max: self.mu_max,
            }),
            MuOracle::Loqo => {
                // sigma from the centrality xi = min / average complementarity.
                let xi = min / avg;
                let sigma = 0.1 * (0.05 * (1.0 - xi) / xi).min(2.0).powi(3);
                s.mu = (sigma * avg).min(self.mu_max).max(mu_floor);
                MuUpdate::Set
            }
        }
    }
}

/// What the adaptive update decided about mu for this iteration.
enum MuUpdate {
    /// Left to the monotone rule.
    Monotone,
    /// Set.
    Set,
    /// Left to the quality-function oracle, which needs the factorised matrix.
    Oracle(OracleRange),
}

/// What the quality-function oracle needs from the adaptive update: the average
/// complementarity and the range `mu` must stay in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct OracleRange {
    avg: f64,
    mu_min: f64,
    mu_max: f64,
}

/// Per bound of the iterate: the slack and multiplier, and their steps as `[affine, centring]`
/// (the step for centring parameter `sigma` is `affine + sigma centring`).
#[derive(Default)]
pub(super) struct BoundSteps {
    slack: Vec<f64>,
    z: Vec<f64>,
    ds: Vec<[f64; 2]>,
    dz: Vec<[f64; 2]>,
}

impl BoundSteps {
    pub(super) fn with_capacity(k: usize) -> Self {
        BoundSteps {
            slack: Vec::with_capacity(k),
            z: Vec::with_capacity(k),
            ds: Vec::with_capacity(k),
            dz: Vec::with_capacity(k),
        }
    }

    pub(super) fn clear(&mut self) {
        self.slack.clear();
        self.z.clear();
        self.ds.clear();
        self.dz.clear();
    }

    pub(super) fn push(&mut self, slack: f64, z: f64, ds: [f64; 2], dz: [f64; 2]) {
        self.slack.push(slack);
        self.z.push(z);
        self.ds.push(ds);
        self.dz.push(dz);
    }

    /// IPOPT's quality function (squared 2-norms, each over its dimension) of the step for
    /// `sigma`: the dual and primal infeasibility `dual`, `primal` shrink with the fraction of
    /// the step the boundary allows (`tau`), the complementarity is that of the new point.
    fn quality(&self, sigma: f64, tau: f64, dual: f64, primal: f64) -> f64 {
        let step = |d: &[f64; 2]| d[0] + sigma * d[1];
        let largest = |v: &[f64], d: &[[f64; 2]]| {
            v.iter()
                .zip(d)
                .fold(1.0_f64, |a, (&v, d)| ftb(a, tau, v, step(d)))
        };
        let alpha_p = largest(&self.slack, &self.ds);
        let alpha_d = largest(&self.z, &self.dz);
        let mut compl = 0.0;
        for j in 0..self.slack.len() {
            let c = (self.slack[j] + alpha_p * step(&self.ds[j]))
                * (self.z[j] + alpha_d * step(&self.dz[j]));
            compl += c * c;
        }
        (1.0 - alpha_d).powi(2) * dual
            + (1.0 - alpha_p).powi(2) * primal
            + compl / self.slack.len().max(1) as f64
    }
}

/// The centring parameter of IPOPT's quality-function oracle: the slope at `sigma = 1`
/// decides whether the minimiser of `quality` is sought above 1 (up to `sigma_max`) or below
/// (down to `sigma_min`), within the range that keeps `sigma avg` in `[mu_min, mu_max]`.
fn choose_sigma(
    st: &Settings,
    quality: &dyn Fn(f64) -> f64,
    avg: f64,
    mu_min: f64,
    mu_max: f64,
) -> f64 {
    let tol = st.quality_function_section_sigma_tol;
    let q_1 = quality(1.0);
    let sigma_1minus = 1.0 - tol.max(1e-4);
    let q_1minus = quality(sigma_1minus);
    if q_1minus > q_1 {
        let up = st.sigma_max.min(mu_max / avg);
        if 1.0 >= up {
            return up;
        }
        golden_section(quality, (up, None), (1.0, Some(q_1)), st)
    } else {
        let lo = st.sigma_min.max(mu_min / avg);
        let up = lo.max(sigma_1minus).min(mu_max / avg);
        if lo >= up {
            return lo;
        }
        golden_section(quality, (up, Some(q_1minus)), (lo, None), st)
    }
}

/// IPOPT's golden-section search for the minimiser of `quality` between `up` and `lo`, each
/// with its value if known: at most `quality_function_max_section_steps` sections, until the
/// interval is shorter than `quality_function_section_sigma_tol` times its upper end. An end
/// of the original interval is taken when it is better than the inner points.
fn golden_section(
    quality: &dyn Fn(f64) -> f64,
    (up0, q_up0): (f64, Option<f64>),
    (lo0, q_lo0): (f64, Option<f64>),
    st: &Settings,
) -> f64 {
    let g = (3.0 - 5f64.sqrt()) / 2.0;
    let (mut lo, mut up) = (lo0, up0);
    let (mut q_lo, mut q_up) = (q_lo0, q_up0);
    let mut mid1 = lo + g * (up - lo);
    let mut mid2 = lo + (1.0 - g) * (up - lo);
    let mut q1 = quality(mid1);
    let mut q2 = quality(mid2);
    let mut sections = 0;
    while up - lo >= st.quality_function_section_sigma_tol * up
        && sections < st.quality_function_max_section_steps
    {
        sections += 1;
        if q1 > q2 {
            (lo, q_lo) = (mid1, Some(q1));
            (mid1, q1) = (mid2, q2);
            mid2 = lo + (1.0 - g) * (up - lo);
            q2 = quality(mid2);
        } else {
            (up, q_up) = (mid2, Some(q2));
            (mid2, q2) = (mid1, q1);
            mid1 = lo + g * (up - lo);
            q1 = quality(mid1);
        }
    }
    let (mut sigma, q) = if q1 < q2 { (mid1, q1) } else { (mid2, q2) };
    // Only an end that is still the original one can beat the inner points.
    let end = if up == up0 {
        Some((up, q_up))
    } else if lo == lo0 {
        Some((lo, q_lo))
    } else {
        None
    };
    if let Some((e, q_e)) = end
        && q_e.unwrap_or_else(|| quality(e)) < q
    {
        sigma = e;
    }
    sigma
}

impl Solver<'_, '_> {
    /// IPOPT's primal-dual quality measure of the adaptive update (squared 2-norms of the dual
    /// and primal infeasibility and of the complementarity, each over its dimension).
    pub(super) fn pd_quality(&mut self) -> f64 {
        let mut gl = std::mem::take(&mut self.work.gl);
        self.grad_lag_into(&mut gl);
        let dual = dot(&gl, &gl) / self.n.max(1) as f64;
        self.work.gl = gl;
        let primal = dot(&self.g, &self.g) / self.m.max(1) as f64;
        let (compl, count) = self
            .bound_products()
            .fold((0.0, 0usize), |(s, k), c| (s + c * c, k + 1));
        dual + primal + compl / count.max(1) as f64
    }

    /// IPOPT's quality-function oracle. `wk.rhs` holds the affine-scaling step (the Newton
    /// step for `mu = 0`) of the factorised matrix; one more solve gives the step for
    /// `mu = avg(s z)`, and the step for `mu = sigma avg(s z)` is affine in `sigma`. The
    /// `sigma` that minimises the quality function of that step (a golden-section search)
    /// sets `mu`, and `wk.rhs` becomes its step. As in IPOPT, the second solve is not refined;
    /// the combined step is, against the right-hand side of the chosen `mu`.
    pub(super) fn quality_function_mu(
        &mut self,
        sh: &mut Shared<'_>,
        wk: &mut Work,
        range: OracleRange,
    ) -> Result<(), StepFail> {
        let avg = range.avg;
        self.newton_rhs(avg, wk);
        wk.rhs_cen.clone_from(&wk.rhs0);
        self.kkt_solve_unrefined(sh, &mut wk.rhs_cen)
            .map_err(|e| StepFail::Linear(e.to_string()))?;
        // The centring step: the change of the step per unit of sigma.
        for (c, a) in wk.rhs_cen.iter_mut().zip(&wk.rhs) {
            *c -= a;
        }
        let (aff, cen) = (&wk.rhs[..self.n], &wk.rhs_cen[..self.n]);
        let q = &mut wk.qf;
        q.clear();
        // The slack's step is dx at a lower bound and -dx at an upper one; the multiplier's
        // step `bound_step(sigma avg, s, z, ds)` is affine in sigma as well.
        let mut push = |s: f64, z: f64, ds_a: f64, ds_c: f64| {
            let dz_a = bound_step(0.0, s, z, ds_a);
            q.push(s, z, [ds_a, ds_c], [dz_a, avg / s - z / s * ds_c]);
        };
        for i in 0..self.n {
            if self.has_lo[i] {
                push(self.slack_lo(&self.w, i), self.zl[i], aff[i], cen[i]);
            }
            if self.has_hi[i] {
                push(self.slack_hi(&self.w, i), self.zu[i], -aff[i], -cen[i]);
            }
        }
        let mut gl = std::mem::take(&mut wk.gl);
        self.grad_lag_into(&mut gl);
        let dual = dot(&gl, &gl) / self.n.max(1) as f64;
        wk.gl = gl;
        let primal = if self.m > 0 {
            dot(&self.g, &self.g) / self.m as f64
        } else {
            0.0
        };
        let quality = |sigma: f64| q.quality(sigma, self.tau, dual, primal);
        let sigma = choose_sigma(self.st, &quality, avg, range.mu_min, range.mu_max);
        self.mu = (sigma * avg).max(range.mu_min).min(range.mu_max);
        let sigma = self.mu / avg;
        for (r, c) in wk.rhs.iter_mut().zip(&wk.rhs_cen) {
            *r += sigma * c;
        }
        let mu = self.mu;
        self.newton_rhs(mu, wk);
        let ratio = self
            .kkt_improve(sh, &wk.rhs0, &mut wk.rhs)
            .map_err(|e| StepFail::Linear(e.to_string()))?;
        if ratio > self.st.residual_ratio_singular {
            return Err(StepFail::Linear(format!(
                "the step of the quality-function oracle has a relative residual of {ratio:.1e}"
            )));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quality_function_search_finds_the_minimiser_below_and_above_one() {
        let st = Settings::default();
        // Eight sections shrink the interval to 0.618^8 = 2.1% of its length.
        let below = |s: f64| (s - 0.3) * (s - 0.3);
        let sigma = choose_sigma(&st, &below, 1.0, 1e-11, 1e3);
        assert!((sigma - 0.3).abs() < 0.03, "{sigma}");
        let above = |s: f64| (s - 5.0) * (s - 5.0);
        let sigma = choose_sigma(&st, &above, 1.0, 1e-11, 1e3);
        assert!((sigma - 5.0).abs() < 0.021 * 99.0, "{sigma}");
    }

    #[test]
    fn quality_function_search_stays_in_the_range_of_mu() {
        let st = Settings::default();
        // Falling everywhere: the upper end, sigma_max or mu_max / avg.
        let falling = |s: f64| -s;
        assert_eq!(choose_sigma(&st, &falling, 1.0, 1e-11, 1e3), 100.0);
        assert_eq!(choose_sigma(&st, &falling, 2.0, 1e-11, 6.0), 3.0);
        // Rising everywhere: the lower end, sigma_min or mu_min / avg.
        let rising = |s: f64| s;
        assert_eq!(choose_sigma(&st, &rising, 1.0, 1e-11, 1e3), 1e-6);
        assert_eq!(choose_sigma(&st, &rising, 1e-3, 1e-6, 1e3), 1e-3);
    }

    #[test]
    fn quality_function_of_a_step_cut_by_the_boundary() {
        let mut q = BoundSteps::default();
        // The slack would go from 1 to -1: the fraction to the boundary (tau = 0.99) takes
        // 0.495 of the step, leaving the slack at 0.01 and the multiplier at 1.
        q.push(1.0, 1.0, [-2.0, 0.0], [0.0, 0.0]);
        let value = q.quality(0.7, 0.99, 2.0, 3.0);
        let expected = 0.0 * 2.0 + 0.505f64.powi(2) * 3.0 + 0.01f64.powi(2);
        assert!((value - expected).abs() < 1e-15, "{value} {expected}");
        // The centring part moves with sigma: at sigma = 1 the slack's step is zero.
        q.clear();
        q.push(1.0, 1.0, [-2.0, 2.0], [0.0, 0.0]);
        assert!((q.quality(1.0, 0.99, 2.0, 3.0) - 1.0).abs() < 1e-15);
    }
}
