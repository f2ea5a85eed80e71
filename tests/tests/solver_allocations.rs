//! No allocation inside the interior-point iteration loop: after the first iteration, every
//! iteration (barrier update, Newton step with inertia correction, line search with
//! second-order corrections, acceptance, log record) reuses the solver's buffers.
//!
//! In: problems whose callbacks do not allocate (the paper's robust pendulum at a short horizon,
//! with the exact and the Gauss-Newton Hessian; the acrobot's swing-up, whose line search runs
//! the watchdog; Hock-Schittkowski 71; the pendulum at 4,200 stages, where the stage loops and
//! the band factorisation's two segments run on rayon; the composed program of a network
//! policy over per-stage gains). Out: the number of heap allocations
//! between consecutive iteration records, counted by dhat's global allocator, must be zero from
//! iteration 1 to iteration 2 onwards, at 4,200 stages as well.

use std::ops::ControlFlow;

use robust_core::Model;
use robust_core::ipm::{self, IterationRecord, Observer, Settings, Status};
use robust_core::nlp::NlpProblem;
use robust_core::policy::{Builtin, Mlp, PolicyProblem, ScheduleFeatures, Scheduled};
use robust_core::transcription::{HessianMode, NoConstraints, NoCost, TrajectoryProblem};
use robust_models::scenarios::default_scenario;
use robust_models::{Acrobot, Pendulum};

// dhat's allocator counts every heap block of every thread, so this binary runs without the
// test harness (`harness = false`): libtest's main thread allocates while a test runs (its
// timeout queue, its channel's waker), and on a busy machine that lands inside a count.
#[global_allocator]
static ALLOC: dhat::Alloc = dhat::Alloc;

fn allocations() -> u64 {
    dhat::HeapStats::get().total_blocks
}

/// Snapshots the allocation counter at every iteration record, into room reserved up front.
struct Counter {
    at: Vec<(usize, bool, u64)>,
    /// Whether a step of the watchdog was logged.
    watchdog: bool,
}

impl Counter {
    fn new() -> Self {
        Self {
            at: Vec::with_capacity(1000),
            watchdog: false,
        }
    }

    /// Allocations made by each iteration `k >= 2` (from the record of `k - 1` to that of `k`)
    /// outside restoration, as `(k, blocks)` for the ones that allocated, and how many were
    /// checked.
    fn allocating_iterations(&self) -> (Vec<(usize, u64)>, usize) {
        let mut bad = Vec::new();
        let mut checked = 0;
        for pair in self.at.windows(2) {
            let ((_, resto_a, a), (k, resto_b, b)) = (pair[0], pair[1]);
            if k >= 2 && !resto_a && !resto_b {
                checked += 1;
                if b > a {
                    bad.push((k, b - a));
                }
            }
        }
        (bad, checked)
    }
}

impl Observer for Counter {
    fn iteration(&mut self, record: &IterationRecord) -> ControlFlow<()> {
        let blocks = allocations();
        self.watchdog |= record.tag.contains('w') || record.tag.contains('W');
        if self.at.len() < self.at.capacity() {
            self.at.push((record.iter, record.restoration, blocks));
        }
        ControlFlow::Continue(())
    }
}

/// Solves `nlp` with the default settings, counting the allocations of each iteration.
fn solve_counting<P: NlpProblem + ?Sized>(nlp: &mut P) -> (ipm::Solution, Counter) {
    let mut counter = Counter::new();
    let sol = ipm::solve_with(nlp, &Settings::default(), &mut counter).expect("solve");
    (sol, counter)
}

fn main() {
    // Rayon's workers register themselves when they first run (a block each); have them all
    // started before anything is counted.
    rayon::broadcast(|_| ());
    iterations_after_the_first_do_not_allocate();
    println!("iterations_after_the_first_do_not_allocate ... ok");
}

fn iterations_after_the_first_do_not_allocate() {
    let _profiler = dhat::Profiler::builder().testing().build();

    for hessian in [HessianMode::Exact, HessianMode::GaussNewton] {
        let mut scenario = default_scenario("pendulum").expect("pendulum scenario");
        scenario.hessian = hessian;
        let resolved = scenario
            .resolve::<2, 1>(Pendulum::info())
            .expect("valid scenario");
        let mut nlp = TrajectoryProblem::new(Pendulum::default(), resolved);
        let (sol, counter) = solve_counting(&mut nlp);
        // Gauss-Newton converges linearly and may stop at the acceptable level.
        assert!(
            matches!(
                sol.status,
                Status::Optimal | Status::SolvedToAcceptableLevel
            ),
            "{hessian:?}: {:?}",
            sol.status
        );
        let (bad, checked) = counter.allocating_iterations();
        assert!(
            checked >= 10,
            "{hessian:?}: only {checked} iterations checked"
        );
        assert!(bad.is_empty(), "{hessian:?}: (iteration, blocks) {bad:?}");
    }

    // A horizon long enough for the band factorisation in two segments on rayon's threads.
    let mut scenario = default_scenario("pendulum").expect("pendulum scenario");
    scenario.horizon = 4200;
    let resolved = scenario
        .resolve::<2, 1>(Pendulum::info())
        .expect("valid scenario");
    let mut nlp = TrajectoryProblem::new(Pendulum::default(), resolved);
    let (sol, counter) = solve_counting(&mut nlp);
    assert_eq!(sol.status, Status::Optimal);
    assert_eq!(
        sol.stats.linear_solver,
        robust_core::linsolve::LinearSolver::Banded
    );
    let (bad, checked) = counter.allocating_iterations();
    assert!(
        checked >= 10,
        "4200 stages: only {checked} iterations checked"
    );
    // The solve runs on a thread of rayon's pool, so its splits go to that worker's own queue:
    // none of rayon's shared-queue blocks either (from outside the pool they came in one
    // iteration in 4 to 9).
    assert!(
        bad.is_empty(),
        "4200 stages: (iteration, blocks) {bad:?} of {checked} iterations"
    );

    let resolved = default_scenario("acrobot")
        .expect("acrobot scenario")
        .resolve::<4, 1>(Acrobot::info())
        .expect("valid scenario");
    let mut nlp = TrajectoryProblem::new(Acrobot::default(), resolved);
    let (sol, counter) = solve_counting(&mut nlp);
    assert_eq!(sol.status, Status::Optimal);
    assert!(
        counter.watchdog,
        "the acrobot's line search runs the watchdog"
    );
    let (bad, checked) = counter.allocating_iterations();
    assert!(checked >= 50, "acrobot: only {checked} iterations checked");
    assert!(bad.is_empty(), "acrobot: (iteration, blocks) {bad:?}");

    // The composed programs of a network and a schedule (closed-form gain derivatives),
    // linearised term.
    let network = Builtin::Mlp(Mlp::new(2).expect("two units"));
    let schedule = Builtin::Scheduled(Scheduled {
        features: ScheduleFeatures::Trig,
    });
    for class in [network, schedule] {
        let resolved = default_scenario("pendulum")
            .expect("pendulum scenario")
            .resolve::<2, 1>(Pendulum::info())
            .expect("valid scenario");
        let inner = TrajectoryProblem::with_stage_gains(
            Pendulum::default(),
            resolved,
            NoCost,
            NoConstraints,
        );
        let name = class.name();
        let mut nlp = PolicyProblem::new(inner, class);
        let (_, counter) = solve_counting(&mut nlp);
        let (bad, checked) = counter.allocating_iterations();
        assert!(checked >= 10, "{name}: only {checked} iterations checked");
        assert!(bad.is_empty(), "{name}: (iteration, blocks) {bad:?}");
    }

    let mut hs71 = robust_tests::hs::find(71).expect("HS 71").problem();
    let (sol, counter) = solve_counting(&mut *hs71);
    assert_eq!(sol.status, Status::Optimal);
    let (bad, checked) = counter.allocating_iterations();
    assert!(checked >= 4, "HS 71: only {checked} iterations checked");
    assert!(bad.is_empty(), "HS 71: (iteration, blocks) {bad:?}");
}
