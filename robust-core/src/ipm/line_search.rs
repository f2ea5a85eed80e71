//! The filter line search along a direction, with IPOPT's second-order correction, watchdog
//! and soft restoration.
//!
//! In: the [`Solver`] state and a [`Direction`]. Out: a [`StepOutcome`]: the step taken
//! ([`StepOutcome::Accepted`], with its [`StepKind`] and step sizes, the iterate updated) or
//! none acceptable ([`StepOutcome::Rejected`]: the restoration phase takes over), or a stop
//! when a callback panicked. A trial point whose functions do not evaluate is only rejected.

use super::direction::Direction;
use super::filter::le_tol;
use super::iterate::{Solver, zero};
use super::problem::EvalFail;
use super::run::{Shared, Stop};
use super::settings::Settings;
use super::solution::StepTag;
use super::watchdog::Watchdog;
use crate::linalg::vector::{norm_1, norm_inf};

/// Steps of soft restoration before the full restoration phase takes over (IPOPT's
/// `max_soft_resto_iters`).
const MAX_SOFT_RESTO_ITERS: usize = 10;

/// Reduction of the primal-dual error a soft-restoration step must achieve
/// (IPOPT's `soft_resto_pderror_reduction_factor`).
const SOFT_RESTO_REDUCTION: f64 = 0.9999;

/// A trial's evaluation: a panicking callback stops the run; a point that does not evaluate
/// (`None`) only rejects the trial.
pub(super) fn recoverable<T>(r: Result<T, EvalFail>) -> Result<Option<T>, Stop> {
    match r {
        Ok(v) => Ok(Some(v)),
        Err(e @ EvalFail::Panic(_)) => Err(e.into()),
        Err(EvalFail::Invalid(_)) => Ok(None),
    }
}

/// A trial point with its function values (a buffer reused by every line-search trial).
#[derive(Default)]
pub(super) struct Trial {
    pub w: Vec<f64>,
    pub f: f64,
    pub g: Vec<f64>,
    pub theta: f64,
    pub phi: f64,
}

impl Trial {
    /// Buffers for `n` variables and `m` constraints.
    pub fn new(n: usize, m: usize) -> Self {
        Self {
            w: vec![0.0; n],
            f: 0.0,
            g: vec![0.0; m],
            theta: 0.0,
            phi: 0.0,
        }
    }
}

/// What the acceptance test needs of the point a step starts from.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Reference {
    /// Constraint violation `theta`.
    pub theta: f64,
    /// Barrier function `phi`.
    pub phi: f64,
    /// Directional derivative of `phi` along the step.
    pub gd: f64,
    /// The full step size (fraction to the boundary).
    pub alpha: f64,
    /// The step size of the bound multipliers (their fraction to the boundary).
    pub alpha_z: f64,
}

impl Reference {
    /// The smallest step size the backtracking tries (IPOPT's `alpha_min`).
    fn alpha_min(&self, st: &Settings, theta_min: f64) -> f64 {
        let (theta, gd) = (self.theta, self.gd);
        let base = if gd < 0.0 {
            st.gamma_theta
                .min(st.gamma_phi * theta / (-gd))
                .min(if theta > theta_min {
                    f64::INFINITY
                } else {
                    st.delta * theta.powf(st.s_theta) / (-gd).powf(st.s_phi)
                })
        } else {
            st.gamma_theta
        };
        st.alpha_min_frac * base
    }
}

/// A trial point passed the filter test.
#[derive(Debug, Clone, Copy)]
pub(super) struct Acceptance {
    /// The switching condition held: an f-type step (else h-type).
    pub f_type: bool,
    /// The filter must be augmented (unless both the switching condition and Armijo held).
    pub augment: bool,
}

impl Acceptance {
    fn kind(self) -> StepKind {
        if self.f_type {
            StepKind::F
        } else {
            StepKind::H
        }
    }
}

/// The kind of an iteration's step: the first character of IPOPT's log tag.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(super) enum StepKind {
    /// The starting point (no step yet): no tag.
    #[default]
    None,
    /// An f-type step (the switching condition and Armijo): `f`.
    F,
    /// An h-type step (the filter's violation or barrier decrease): `h`.
    H,
    /// A negligible step, taken whole: `h`, and `mu` decreases.
    Tiny,
    /// A full step of the watchdog, taken without the test: `w`.
    WatchdogTrial,
    /// A soft-restoration step: `R`.
    SoftRestoration,
    /// The point the restoration phase returned: `r`.
    Restoration,
}

/// What else happened in an iteration's line search (the info characters after the kind).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub(super) struct StepNotes {
    /// Accepted after a second-order correction: `s`.
    pub soc: bool,
    /// The watchdog's full step passed the test against its reference point: `W`.
    pub watchdog_passed: bool,
    /// The watchdog went back to its reference point: `w`.
    pub watchdog_back: bool,
    /// A trial point did not evaluate: `e`.
    pub eval_error: bool,
}

/// How an iteration's step is tagged in the log.
pub(super) fn render_tag(kind: StepKind, notes: StepNotes) -> StepTag {
    let mut tag = StepTag::default();
    let first = match kind {
        StepKind::None => None,
        StepKind::F => Some('f'),
        StepKind::H | StepKind::Tiny => Some('h'),
        StepKind::WatchdogTrial => Some('w'),
        // Soft restoration and restoration replace the notes.
        StepKind::SoftRestoration => return StepTag::from_str_lossy("R"),
        StepKind::Restoration => return StepTag::from_str_lossy("r"),
    };
    first.into_iter().for_each(|c| tag.push(c));
    for (on, c) in [
        (notes.soc, 's'),
        (notes.watchdog_passed, 'W'),
        (notes.watchdog_back, 'w'),
        (notes.eval_error, 'e'),
    ] {
        if on {
            tag.push(c);
        }
    }
    tag
}

/// The result of a line search.
#[derive(Debug, Clone, Copy)]
pub(super) enum StepOutcome {
    /// A step was taken (the iterate is the new point).
    Accepted {
        kind: StepKind,
        notes: StepNotes,
        /// The primal step size.
        alpha_pr: f64,
        /// The bound multipliers' step size.
        alpha_du: f64,
        /// Trial points evaluated.
        trials: usize,
    },
    /// No step was acceptable: the restoration phase must take over.
    Rejected,
}

/// A step accepted by one phase of the line search, before the notes are added.
struct Taken {
    kind: StepKind,
    alpha_pr: f64,
    alpha_du: f64,
    trials: usize,
}

/// The second-order correction's result: the step it took.
struct Corrected {
    acceptance: Acceptance,
    alpha: f64,
    alpha_z: f64,
}

/// Where soft restoration started: its steps so far and the point's `(theta, phi)`.
#[derive(Debug, Clone, Copy)]
struct SoftRestoration {
    steps: usize,
    theta: f64,
    phi: f64,
}

/// Buffers of the second-order correction, reused by every line search.
struct Soc {
    trial: Trial,
    dir: Direction,
    gp: Vec<f64>,
    jtl: Vec<f64>,
    /// The accumulated constraint values of the corrections.
    c_soc: Vec<f64>,
    rhs: Vec<f64>,
}

/// The line search of a run, with its buffers and the state it carries between iterations
/// (the watchdog, soft restoration).
pub(super) struct LineSearch {
    trial: Trial,
    soc: Soc,
    pub watchdog: Watchdog,
    soft: Option<SoftRestoration>,
}

impl Solver<'_, '_> {
    /// Evaluates the trial point `w + alpha d` into `t`.
    pub(super) fn trial(&mut self, t: &mut Trial, alpha: f64, d: &[f64]) -> Result<(), EvalFail> {
        t.w.clear();
        t.w.extend((0..self.n).map(|i| self.w[i] + alpha * d[i]));
        self.evaluate_trial(t)
    }

    /// Evaluates `f`, `g`, `theta` and `phi` at `t.w`.
    pub(super) fn evaluate_trial(&mut self, t: &mut Trial) -> Result<(), EvalFail> {
        t.f = self.inner.f(&t.w)?;
        zero(&mut t.g, self.m);
        self.inner.g(&t.w, &mut t.g)?;
        t.theta = norm_1(&t.g);
        let mut logs = std::mem::take(&mut self.work.logs);
        t.phi = self.barrier(&t.w, t.f, self.mu, &mut logs);
        self.work.logs = logs;
        if !t.phi.is_finite() {
            return Err(EvalFail::Invalid("barrier function is not finite".into()));
        }
        Ok(())
    }

    /// The values the line search needs of the current point along `dir`.
    fn reference(&mut self, dir: &Direction) -> Reference {
        Reference {
            theta: norm_1(&self.g),
            phi: self.barrier_at_iterate(),
            gd: self.barrier_slope(&dir.dx),
            alpha: self.primal_ftb(&dir.dx),
            alpha_z: self.dual_ftb(&dir.dzl, &dir.dzu),
        }
    }

    /// The filter acceptance test of trial `t` for step size `alpha` from the point `at`.
    fn acceptable(&self, at: &Reference, alpha: f64, t: &Trial) -> Option<Acceptance> {
        let st = self.st;
        let (gd, theta, phi) = (at.gd, at.theta, at.phi);
        if t.theta > self.theta_max {
            return None;
        }
        if t.phi > phi && (t.phi - phi) > 10f64.powf(st.obj_max_inc) * phi.abs().max(1.0) {
            return None;
        }
        let switching =
            gd < 0.0 && alpha * (-gd).powf(st.s_phi) > st.delta * theta.powf(st.s_theta);
        let armijo = le_tol(t.phi - phi, st.eta_phi * alpha * gd, phi);
        let ok = if switching && theta <= self.theta_min {
            armijo
        } else {
            le_tol(t.theta, (1.0 - st.gamma_theta) * theta, theta)
                || le_tol(t.phi, phi - st.gamma_phi * theta, phi)
        };
        if !ok || !self.filter.acceptable(t.theta, t.phi) {
            return None;
        }
        Some(Acceptance {
            f_type: switching,
            augment: !(switching && armijo),
        })
    }

    /// Adds the filter entry of a point with violation `theta` and barrier function `phi`
    /// (with the margins `gamma_theta`, `gamma_phi`).
    pub(super) fn augment_filter(&mut self, theta: f64, phi: f64) {
        let st = self.st;
        self.filter
            .add((1.0 - st.gamma_theta) * theta, phi - st.gamma_phi * theta);
    }

    /// Takes trial `t` (accepted by `acceptance` from `at`): the filter entry if needed, then
    /// the step. `false`: the new point's derivatives do not evaluate.
    fn take(
        &mut self,
        t: &mut Trial,
        dir: &Direction,
        (alpha, alpha_z): (f64, f64),
        augment: Option<&Reference>,
    ) -> Result<bool, Stop> {
        let taken = recoverable(self.accept(t, dir, alpha, alpha_z))?.is_some();
        if taken && let Some(at) = augment {
            self.augment_filter(at.theta, at.phi);
        }
        Ok(taken)
    }

    /// Whether `dir` is negligible against the iterate (and the iterate nearly feasible).
    fn negligible(&self, dir: &Direction) -> bool {
        (0..self.n).all(|i| dir.dx[i].abs() / (1.0 + self.w[i].abs()) < 10.0 * f64::EPSILON)
            && norm_inf(&self.g) < 1e-4
    }
}

impl LineSearch {
    /// Buffers for `n` variables, `m` constraints, `nnz_j` Jacobian entries and right-hand
    /// sides of length `k`.
    pub fn new(st: &Settings, n: usize, m: usize, nnz_j: usize, k: usize) -> Self {
        Self {
            trial: Trial::new(n, m),
            soc: Soc {
                trial: Trial::new(n, m),
                dir: Direction::new(n, m),
                gp: vec![0.0; n],
                jtl: vec![0.0; n],
                c_soc: vec![0.0; m],
                rhs: vec![0.0; k],
            },
            watchdog: Watchdog::new(st, n, m, nnz_j),
            soft: None,
        }
    }

    /// Searches along `dir` (`back_to_reference`: no direction was computed, the watchdog
    /// goes back to its reference point) and takes the step found.
    pub fn search(
        &mut self,
        s: &mut Solver<'_, '_>,
        sh: &mut Shared<'_>,
        dir: &mut Direction,
        back_to_reference: bool,
    ) -> Result<StepOutcome, Stop> {
        let st = s.st;
        let mut notes = StepNotes::default();
        // A negligible step: take it whole and decrease mu.
        let mut tiny = !back_to_reference && s.negligible(dir);
        // The first trial step was tried already (by the watchdog, from its reference point).
        let mut skip_first = false;
        if self.watchdog.active && (back_to_reference || tiny) {
            self.watchdog.stop(s, dir);
            notes.watchdog_back = true;
            tiny = false;
            skip_first = true;
        }
        // The values the line search needs of the current point (the watchdog's reference
        // point holds them already).
        let current = if skip_first {
            self.watchdog.reference
        } else {
            s.reference(dir)
        };
        let trigger = st.watchdog_shortened_iter_trigger;
        if !self.watchdog.active
            && trigger > 0
            && self.watchdog.shortened >= trigger
            && !tiny
            && self.soft.is_none()
        {
            self.watchdog.start(s, dir, current);
        }
        let mut taken = None;
        if self.watchdog.active {
            taken = self.watchdog_step(s, dir, &current, &mut notes)?;
            if taken.is_none() {
                self.watchdog.stop(s, dir);
                notes.watchdog_back = true;
                skip_first = true;
            }
        }
        // After the watchdog went back to its reference point, the line search is the
        // reference point's, from half its full step.
        let at = if skip_first {
            self.watchdog.reference
        } else {
            current
        };
        if taken.is_none() && tiny {
            taken = self.tiny_step(s, dir, &at)?;
        }
        let mut trials = 0;
        if taken.is_none() {
            let alpha = if skip_first { 0.5 * at.alpha } else { at.alpha };
            let found = self.backtrack(s, sh, dir, &at, alpha, !skip_first, &mut notes)?;
            (taken, trials) = found;
        }
        let outcome = match taken {
            Some(t) => {
                self.soft = None;
                Some(t)
            }
            None if !s.restoration => self.soft_restoration(s, dir, &at, trials)?,
            None => None,
        };
        let Some(t) = outcome else {
            self.soft = None;
            return Ok(StepOutcome::Rejected);
        };
        if t.kind != StepKind::SoftRestoration {
            if t.trials == 1 {
                self.watchdog.shortened = 0;
            } else {
                self.watchdog.shortened += 1;
            }
        }
        Ok(StepOutcome::Accepted {
            kind: t.kind,
            notes,
            alpha_pr: t.alpha_pr,
            alpha_du: t.alpha_du,
            trials: t.trials,
        })
    }

    /// The watchdog's full step from the current point `at`: accepted without the test up to
    /// `watchdog_trial_iter_max` times, accepted for good once it passes the test against the
    /// reference point. `None`: not taken.
    fn watchdog_step(
        &mut self,
        s: &mut Solver<'_, '_>,
        dir: &Direction,
        at: &Reference,
        notes: &mut StepNotes,
    ) -> Result<Option<Taken>, Stop> {
        let (alpha, alpha_z) = (at.alpha, at.alpha_z);
        let trial = &mut self.trial;
        let evaluated = recoverable(s.trial(trial, alpha, &dir.dx))?.is_some();
        let reference = self.watchdog.reference;
        let passed = evaluated.then(|| s.acceptable(&reference, reference.alpha, trial));
        let take = match passed {
            Some(Some(_)) => true,
            Some(None) => self.watchdog.trials < s.st.watchdog_trial_iter_max,
            None => false,
        };
        if !take || !s.take(trial, dir, (alpha, alpha_z), None)? {
            return Ok(None);
        }
        let kind = if let Some(Some(acceptance)) = passed {
            if acceptance.augment {
                s.augment_filter(reference.theta, reference.phi);
            }
            notes.watchdog_passed = true;
            self.watchdog.active = false;
            acceptance.kind()
        } else {
            self.watchdog.trials += 1;
            StepKind::WatchdogTrial
        };
        Ok(Some(Taken {
            kind,
            alpha_pr: alpha,
            alpha_du: alpha_z,
            trials: 1,
        }))
    }

    /// A negligible step from `at`, taken whole without the test. `None`: it does not
    /// evaluate.
    fn tiny_step(
        &mut self,
        s: &mut Solver<'_, '_>,
        dir: &Direction,
        at: &Reference,
    ) -> Result<Option<Taken>, Stop> {
        let (alpha, alpha_z) = (at.alpha, at.alpha_z);
        let trial = &mut self.trial;
        if recoverable(s.trial(trial, alpha, &dir.dx))?.is_none()
            || !s.take(trial, dir, (alpha, alpha_z), None)?
        {
            return Ok(None);
        }
        Ok(Some(Taken {
            kind: StepKind::Tiny,
            alpha_pr: alpha,
            alpha_du: alpha_z,
            trials: 1,
        }))
    }

    /// Backtracking from step size `alpha` along `dir` from `at` until a trial passes the
    /// filter test or the step falls below `alpha_min`; a rejected first trial that increased
    /// the violation gets second-order corrections (`first_is_full`: the first trial is the
    /// full step). Returns the step taken and the number of trials.
    #[allow(clippy::too_many_arguments)]
    fn backtrack(
        &mut self,
        s: &mut Solver<'_, '_>,
        sh: &mut Shared<'_>,
        dir: &Direction,
        at: &Reference,
        mut alpha: f64,
        first_is_full: bool,
        notes: &mut StepNotes,
    ) -> Result<(Option<Taken>, usize), Stop> {
        let st = s.st;
        let alpha_min = at.alpha_min(st, s.theta_min);
        let mut trials = 0;
        let mut taken = None;
        loop {
            trials += 1;
            let trial = &mut self.trial;
            if recoverable(s.trial(trial, alpha, &dir.dx))?.is_none() {
                notes.eval_error = true;
            } else if let Some(acceptance) = s.acceptable(at, alpha, trial) {
                let augment = acceptance.augment.then_some(at);
                if s.take(trial, dir, (alpha, at.alpha_z), augment)? {
                    taken = Some(Taken {
                        kind: acceptance.kind(),
                        alpha_pr: alpha,
                        alpha_du: at.alpha_z,
                        trials,
                    });
                    break;
                }
                notes.eval_error = true;
            } else if trials == 1
                && first_is_full
                && trial.theta >= at.theta
                && st.max_soc > 0
                && let Some(c) =
                    second_order_correction(s, sh, &self.trial, &mut self.soc, at, alpha)?
            {
                if c.acceptance.augment {
                    s.augment_filter(at.theta, at.phi);
                }
                notes.soc = true;
                taken = Some(Taken {
                    kind: c.acceptance.kind(),
                    alpha_pr: c.alpha,
                    alpha_du: c.alpha_z,
                    trials,
                });
                break;
            }
            alpha *= 0.5;
            if alpha < alpha_min {
                break;
            }
        }
        Ok((taken, trials))
    }

    /// Soft restoration (IPOPT's first resort when the line search fails): a full
    /// primal-dual step is taken as long as it reduces the barrier problem's optimality error.
    fn soft_restoration(
        &mut self,
        s: &mut Solver<'_, '_>,
        dir: &Direction,
        at: &Reference,
        trials: usize,
    ) -> Result<Option<Taken>, Stop> {
        let reference = match self.soft {
            Some(r) => (r.theta, r.phi),
            None => (at.theta, at.phi),
        };
        let count = self.soft.map_or(0, |r| r.steps);
        if count >= MAX_SOFT_RESTO_ITERS {
            return Ok(None);
        }
        let step = at.alpha.min(at.alpha_z);
        let Some(back) = soft_restoration_step(s, dir, &mut self.trial, step, reference)? else {
            return Ok(None);
        };
        self.soft = (!back).then_some(SoftRestoration {
            steps: count + 1,
            theta: reference.0,
            phi: reference.1,
        });
        Ok(Some(Taken {
            kind: StepKind::SoftRestoration,
            alpha_pr: step,
            alpha_du: step,
            trials,
        }))
    }
}

/// One soft-restoration step of size `alpha` for primal and dual variables. `Some(true)`: taken
/// and acceptable to the filter (soft restoration ends); `Some(false)`: taken; `None`: refused
/// (the error did not decrease, or the point does not evaluate), the iterate is unchanged.
fn soft_restoration_step(
    s: &mut Solver<'_, '_>,
    dir: &Direction,
    t: &mut Trial,
    alpha: f64,
    reference: (f64, f64),
) -> Result<Option<bool>, Stop> {
    let st = s.st;
    let before = s.errors(s.mu).overall;
    let mut saved = std::mem::take(&mut s.work.saved);
    s.save_iterate(&mut saved);
    s.work.saved = saved;
    if recoverable(s.trial(t, alpha, &dir.dx))?.is_none() {
        return Ok(None);
    }
    let (theta_t, phi_t) = (t.theta, t.phi);
    if recoverable(s.accept(t, dir, alpha, alpha))?.is_none() {
        return Ok(None);
    }
    let after = s.errors(s.mu).overall;
    if after > SOFT_RESTO_REDUCTION * before {
        let mut saved = std::mem::take(&mut s.work.saved);
        s.swap_iterate(&mut saved);
        s.work.saved = saved;
        return Ok(None);
    }
    let (theta_r, phi_r) = reference;
    let decrease = le_tol(theta_t, (1.0 - st.gamma_theta) * theta_r, theta_r)
        || le_tol(phi_t, phi_r - st.gamma_phi * theta_r, phi_r);
    Ok(Some(
        decrease && theta_t <= s.theta_max && s.filter.acceptable(theta_t, phi_t),
    ))
}

/// Up to `max_soc` second-order corrections after the rejected full step `first` (step size
/// `alpha` from `at`). On acceptance the iterate is updated.
fn second_order_correction(
    s: &mut Solver<'_, '_>,
    sh: &mut Shared<'_>,
    first: &Trial,
    soc: &mut Soc,
    at: &Reference,
    alpha: f64,
) -> Result<Option<Corrected>, Stop> {
    let st = s.st;
    let Soc {
        trial: t,
        dir: d,
        gp,
        jtl,
        c_soc,
        rhs,
    } = soc;
    s.grad_barrier_into(s.mu, gp);
    s.refresh_jtl();
    jtl.clone_from(&s.jtl);
    c_soc.clear();
    c_soc.extend((0..s.m).map(|i| alpha * s.g[i] + first.g[i]));
    let mut theta_old = first.theta;
    for _ in 0..st.max_soc {
        zero(rhs, s.rhs_len());
        for i in 0..s.n {
            rhs[i] = -(gp[i] + jtl[i]);
        }
        for i in 0..s.m {
            rhs[s.n + i] = -c_soc[i];
        }
        if s.kkt_solve(sh, rhs).is_err() {
            return Ok(None);
        }
        s.split_step(rhs, d);
        let a_soc = s.primal_ftb(&d.dx);
        if recoverable(s.trial(t, a_soc, &d.dx))?.is_none() {
            return Ok(None);
        }
        if let Some(acceptance) = s.acceptable(at, alpha, t) {
            let az = s.dual_ftb(&d.dzl, &d.dzu);
            let taken = recoverable(s.accept(t, d, a_soc, az))?.is_some();
            return Ok(taken.then_some(Corrected {
                acceptance,
                alpha: a_soc,
                alpha_z: az,
            }));
        }
        if t.theta > st.kappa_soc * theta_old {
            return Ok(None);
        }
        theta_old = t.theta;
        for i in 0..s.m {
            c_soc[i] = a_soc * c_soc[i] + t.g[i];
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tags of every reachable combination read as IPOPT's log has them.
    #[test]
    fn step_tags_render_as_in_the_log() {
        let notes = |soc, watchdog_passed, watchdog_back, eval_error| StepNotes {
            soc,
            watchdog_passed,
            watchdog_back,
            eval_error,
        };
        let none = StepNotes::default();
        let cases = [
            (StepKind::None, none, ""),
            (StepKind::F, none, "f"),
            (StepKind::H, none, "h"),
            (StepKind::Tiny, none, "h"),
            (StepKind::F, notes(true, false, false, false), "fs"),
            (StepKind::H, notes(false, true, false, false), "hW"),
            (StepKind::F, notes(false, false, true, true), "fwe"),
            (StepKind::H, notes(false, false, false, true), "he"),
            (StepKind::WatchdogTrial, none, "w"),
            (
                StepKind::SoftRestoration,
                notes(false, false, true, true),
                "R",
            ),
            (StepKind::Restoration, none, "r"),
        ];
        for (kind, notes, tag) in cases {
            assert_eq!(render_tag(kind, notes).as_str(), tag, "{kind:?} {notes:?}");
        }
    }
}
