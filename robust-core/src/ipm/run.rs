//! The interior-point iterations on an [`Inner`] problem, as IPOPT's algorithm reads:
//! measures and termination test, barrier update, Newton direction, line search, restoration
//! when the step fails.
//!
//! In: an internal problem, a [`Start`] (point, barrier parameter, a KKT system if one is
//! analysed already) and the [`Shared`] bookkeeping (iteration counter, records, observer,
//! clocks). Out: an [`Outcome`]: the final iterate and how the run ended. Every early end is a
//! [`Stop`], turned into the outcome in one place. The restoration phase
//! ([`super::restoration`]) runs this same loop on its own problem.

use std::convert::Infallible;
use std::time::Instant;

use super::barrier::BarrierUpdate;
use super::direction::{Direction, analyse_kkt};
use super::iterate::{Measures, Point, Solver, Unscale};
use super::kkt::KktSystem;
use super::line_search::{LineSearch, StepKind, StepNotes, StepOutcome, Trial, render_tag};
use super::log::Observer;
use super::problem::{EvalFail, Inner};
use super::restoration;
use super::settings::Settings;
use super::solution::IterationRecord;
use super::status::Status;
use super::termination::Termination;
use crate::linalg::vector::{norm_1, norm_inf};
use crate::linalg::{LinearSolver, LinsolveError};

/// At most this many iteration records and filter entries are reserved up front (more grow
/// the vectors as usual).
pub(super) const RESERVED_ITERATIONS: usize = 10_000;

/// Bookkeeping shared by the main run and the restoration runs.
pub(crate) struct Shared<'o> {
    pub iter: usize,
    pub records: Vec<IterationRecord>,
    pub start: Instant,
    pub observer: &'o mut dyn Observer,
    pub la_seconds: f64,
    pub factorizations: usize,
    pub linear_solves: usize,
    /// The backend of the main KKT matrix (the restoration's is not counted).
    pub linear_solver: LinearSolver,
}

/// Where a run starts.
#[derive(Debug)]
pub(crate) struct Start {
    pub point: Point,
    pub mu: f64,
    /// Compute `lambda` by least squares at the start.
    pub ls_lambda: bool,
    pub restoration: bool,
    /// A KKT system already analysed for this problem (the restoration's: the original one
    /// with the slack pairs condensed); `None`: analysed at the start.
    pub kkt: Option<KktSystem>,
}

/// How a run ended, beyond the public statuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum End {
    Status(Status),
    /// Restoration reached a point acceptable to the original problem.
    RestoReturned,
    /// The restoration problem converged (a stationary point of the infeasibility).
    RestoConverged,
}

/// The final state of a run.
#[derive(Debug)]
pub(crate) struct Outcome {
    pub end: End,
    pub w: Vec<f64>,
    pub lam: Vec<f64>,
    pub zl: Vec<f64>,
    pub zu: Vec<f64>,
    pub f: f64,
    pub g: Vec<f64>,
    pub grad_lag: Vec<f64>,
    pub nlp_error: f64,
    pub message: String,
    /// The run's KKT system (`None` when the run ended before its analysis was kept).
    pub kkt: Option<KktSystem>,
}

/// Why a run ends: how, and the message for the solution.
#[derive(Debug)]
pub(crate) struct Stop {
    pub end: End,
    pub message: String,
}

impl Stop {
    /// The run ends with `status` and no message.
    pub fn new(status: Status) -> Self {
        Self::end(End::Status(status))
    }

    /// The run ends this way, with no message.
    pub fn end(end: End) -> Self {
        Self {
            end,
            message: String::new(),
        }
    }

    /// The run ends with `status` and `message`.
    pub fn with(status: Status, message: impl Into<String>) -> Self {
        Self {
            end: End::Status(status),
            message: message.into(),
        }
    }
}

/// A callback's failure ends the run: an invalid number or a panic, with the callback's text.
impl From<EvalFail> for Stop {
    fn from(e: EvalFail) -> Self {
        let status = e.status();
        match e {
            EvalFail::Invalid(m) | EvalFail::Panic(m) => Stop::with(status, m),
        }
    }
}

/// What the last step did, for the log.
#[derive(Debug, Clone, Copy, Default)]
struct StepInfo {
    d_norm: f64,
    dw: f64,
    alpha_du: f64,
    alpha_pr: f64,
    ls: usize,
    kind: StepKind,
    notes: StepNotes,
}

/// Runs the interior-point iterations from `start`.
pub(crate) fn run(
    inner: &mut dyn Inner,
    st: &Settings,
    sh: &mut Shared<'_>,
    start: Start,
    unscale: Option<Unscale>,
) -> Outcome {
    let Start {
        point,
        mu,
        ls_lambda,
        restoration,
        kkt,
    } = start;
    let mut s = Solver::new(inner, st, point, mu, restoration, unscale);
    let kkt = match kkt {
        Some(k) => Ok(k),
        None => analyse_kkt(&*s.inner, st, s.low_rank(), restoration, sh),
    };
    let (n, m) = (s.n, s.m);
    // The loop's buffers, allocated once.
    let mut dir = Direction::new(n, m);
    let mut search = LineSearch::new(st, n, m, s.jac.len(), s.rhs_len());
    // Reserved so that logging an iteration and adding a filter entry do not allocate.
    let expected_iters = st.max_iter.min(RESERVED_ITERATIONS) + 1;
    sh.records.reserve(expected_iters);
    s.filter.reserve(expected_iters);
    let stop = match prepare(&mut s, sh, kkt, ls_lambda) {
        Ok(()) => {
            let Err(stop) = iterations(&mut s, sh, &mut dir, &mut search);
            stop
        }
        Err(stop) => stop,
    };
    s.outcome(stop)
}

/// Evaluates the starting point, installs the KKT system and computes the first multipliers
/// and the filter's bounds on the violation.
fn prepare(
    s: &mut Solver<'_, '_>,
    sh: &mut Shared<'_>,
    kkt: Result<KktSystem, LinsolveError>,
    ls_lambda: bool,
) -> Result<(), Stop> {
    if let Some(l) = &s.lbfgs {
        l.block(&mut s.lr_v, &mut s.lr_k);
    }
    if let Err(e) = s.evaluate_start() {
        let at = format!("at the starting point: {}", e.message());
        return Err(Stop {
            message: at,
            ..e.into()
        });
    }
    match kkt {
        Ok(k) => {
            if let Some(line) = k.fallback() {
                sh.observer.message(line);
            }
            if !s.restoration {
                sh.linear_solver = k.linear_solver();
                sh.observer.message(&k.describe());
            }
            s.kkt = Some(k)
        }
        Err(e) => {
            let status = match e {
                LinsolveError::InvalidOrdering(_) => Status::InvalidOption,
                _ => Status::ErrorInStepComputation,
            };
            return Err(Stop::with(status, format!("KKT analysis failed: {e}")));
        }
    }
    if ls_lambda {
        s.least_squares_lambda(sh);
    }
    let theta0 = norm_1(&s.g);
    s.theta_max = s.st.theta_max_fact * theta0.max(1.0);
    s.theta_min = s.st.theta_min_fact * theta0.max(1.0);
    Ok(())
}

/// The iterations until a stop.
fn iterations(
    s: &mut Solver<'_, '_>,
    sh: &mut Shared<'_>,
    dir: &mut Direction,
    search: &mut LineSearch,
) -> Result<Infallible, Stop> {
    let st = s.st;
    let mut termination = Termination::new();
    let mut barrier = BarrierUpdate::new(st, s.restoration);
    let mut info = StepInfo::default();
    // The restoration's starting point is the original iterate, already logged; the point
    // restoration returned was logged by it.
    let mut logged = s.restoration;
    let mut first_pass = true;
    loop {
        // The iterate does not change until the step: one set of measures serves the tests,
        // the log and the barrier update.
        let measures = s.measures();
        let inf_pr = if s.restoration && !first_pass {
            s.check_return(sh, &info, &measures)?
        } else {
            measures.unscaled.primal
        };
        first_pass = false;
        if !std::mem::take(&mut logged) && s.record(sh, &info, inf_pr, measures.dual).is_break() {
            return Err(Stop::new(Status::UserRequestedStop));
        }
        termination.check(s, sh, &measures)?;
        let oracle = barrier.update(s, &measures, measures.errors(0.0).overall)?;
        s.eval_hessian()?;
        // IPOPT's watchdog forgets everything when mu changed since the last line search
        // (checked again once the quality-function oracle has set it).
        search.watchdog.follow_mu(s.mu);
        let step = s.direction(sh, dir, oracle);
        search.watchdog.follow_mu(s.mu);
        // Without a step the watchdog goes back to its reference point and backtracks.
        let back_to_reference = step.is_err() && search.watchdog.active;
        let dw = match step {
            Ok(dw) => dw,
            Err(_) if back_to_reference => 0.0,
            Err(fail) if s.restoration => {
                return Err(Stop::with(Status::ErrorInStepComputation, fail.message()));
            }
            Err(_) => {
                info = enter_restoration(s, sh)?;
                search.watchdog.reset();
                logged = true;
                continue;
            }
        };
        let d_norm = norm_inf(&dir.dx);
        match search.search(s, sh, dir, back_to_reference)? {
            StepOutcome::Accepted {
                kind,
                notes,
                alpha_pr,
                alpha_du,
                trials,
            } => {
                if kind == StepKind::Tiny {
                    barrier.tiny_step_taken();
                }
                info = StepInfo {
                    d_norm,
                    dw,
                    alpha_du,
                    alpha_pr,
                    ls: trials,
                    kind,
                    notes,
                };
            }
            StepOutcome::Rejected if s.restoration => {
                return Err(Stop::with(
                    Status::RestorationFailed,
                    "line search failed in the restoration phase",
                ));
            }
            StepOutcome::Rejected => {
                info = enter_restoration(s, sh)?;
                search.watchdog.reset();
                logged = true;
                continue;
            }
        }
        sh.iter += 1;
    }
}

impl Solver<'_, '_> {
    /// The final outcome of the run that `stop` ends. The run ends here, so the iterate's
    /// vectors move into it: copies, made while the KKT system is still held, were the peak
    /// of a long solve's memory (10 MiB above the iterations' at 100,000 stages).
    pub fn outcome(mut self, stop: Stop) -> Outcome {
        let e = self.errors(0.0).overall;
        let mut grad_lag = std::mem::take(&mut self.work.gl);
        self.grad_lag_into(&mut grad_lag);
        Outcome {
            end: stop.end,
            w: std::mem::take(&mut self.w),
            lam: std::mem::take(&mut self.lam),
            zl: std::mem::take(&mut self.zl),
            zu: std::mem::take(&mut self.zu),
            f: self.f,
            g: std::mem::take(&mut self.g),
            grad_lag,
            nlp_error: e,
            message: stop.message,
            kkt: self.kkt.take(),
        }
    }

    /// In restoration: ends the run as soon as the iterate is acceptable to the original
    /// problem; returns the original problem's violation there (the log's `inf_pr`).
    fn check_return(
        &mut self,
        sh: &mut Shared<'_>,
        info: &StepInfo,
        measures: &Measures,
    ) -> Result<f64, Stop> {
        let (done, orig_inf) = self.inner.resto_check(&self.w)?;
        if done {
            // Logged here, as the last restoration iteration; the original run does not log
            // this point again.
            let _ = self.record(sh, info, orig_inf, measures.dual);
            return Err(Stop::end(End::RestoReturned));
        }
        Ok(orig_inf)
    }

    /// Logs the iterate with its infeasibilities (`inf_du`: `||grad L||_inf` of the internal
    /// problem, IPOPT's column).
    fn record(
        &mut self,
        sh: &mut Shared<'_>,
        info: &StepInfo,
        inf_pr: f64,
        inf_du: f64,
    ) -> std::ops::ControlFlow<()> {
        let rec = IterationRecord {
            iter: sh.iter,
            objective: self.objective_unscaled(),
            inf_pr,
            inf_du,
            lg_mu: self.mu.log10(),
            d_norm: info.d_norm,
            lg_rg: if info.dw > 0.0 {
                Some(info.dw.log10())
            } else {
                None
            },
            alpha_du: info.alpha_du,
            alpha_pr: info.alpha_pr,
            ls: info.ls,
            tag: render_tag(info.kind, info.notes),
            restoration: self.restoration,
        };
        let flow = sh.observer.iteration(&rec);
        sh.records.push(rec);
        flow
    }
}

/// Runs the restoration phase from the current iterate and installs its result; returns what
/// the log shows for the point it returned.
fn enter_restoration(s: &mut Solver<'_, '_>, sh: &mut Shared<'_>) -> Result<StepInfo, Stop> {
    let theta = norm_1(&s.g);
    let phi = s.barrier_at_iterate();
    s.augment_filter(theta, phi);
    // The restoration factors this KKT system with its slack pairs condensed and gives it
    // back; where it cannot (L-BFGS), it analyses its own and this one is released meanwhile
    // and analysed again on the return, so that two analyses are never held at once.
    let res = restoration::restore(s, sh);
    match res.end {
        End::RestoReturned => {
            if s.kkt.is_none() {
                let kkt = analyse_kkt(&*s.inner, s.st, s.low_rank(), s.restoration, sh);
                s.kkt = Some(kkt.map_err(|e| {
                    let msg = format!("KKT analysis after restoration failed: {e}");
                    Stop::with(Status::ErrorInStepComputation, msg)
                })?);
            }
            let w = res.w[..s.n].to_vec();
            s.after_restoration(sh, w)?;
            Ok(StepInfo {
                d_norm: 0.0,
                dw: 0.0,
                alpha_du: 1.0,
                alpha_pr: 1.0,
                ls: 1,
                kind: StepKind::Restoration,
                notes: StepNotes::default(),
            })
        }
        End::RestoConverged => {
            // Report the restoration's final point.
            let mut t = Trial {
                w: res.w[..s.n].to_vec(),
                ..Trial::default()
            };
            if s.evaluate_trial(&mut t).is_ok() {
                s.w = t.w;
                s.f = t.f;
                s.g = t.g;
            }
            let status = if s.unscaled().primal > s.st.constr_viol_tol {
                Status::InfeasibleProblemDetected
            } else {
                Status::RestorationFailed
            };
            Err(Stop::with(status, res.message))
        }
        End::Status(st) => {
            let st = match st {
                Status::ErrorInStepComputation | Status::RestorationFailed => {
                    Status::RestorationFailed
                }
                other => other,
            };
            Err(Stop::with(st, res.message))
        }
    }
}
