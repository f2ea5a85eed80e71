//! IPOPT's watchdog in the line search: after `watchdog_shortened_iter_trigger` consecutive
//! shortened steps the solver takes full steps without the acceptance test, and goes back to
//! where it started if none of them becomes acceptable.
//!
//! In: the acrobot's default scenario (its swing-up crawls through runs of short steps), solved
//! with the default settings and with the watchdog switched off. Out: the watchdog starts only
//! after ten shortened steps in a row, takes at most `watchdog_trial_iter_max` unchecked steps
//! before it succeeds or goes back, and the solve ends at the same optimum as without it.

use std::ops::ControlFlow;

use robust_core::Model;
use robust_core::ipm::{self, IterationRecord, Observer, Settings, Status};
use robust_core::transcription::TrajectoryProblem;
use robust_models::Acrobot;
use robust_models::scenarios::default_scenario;

/// Keeps every iteration record.
#[derive(Default)]
struct Records(Vec<IterationRecord>);

impl Observer for Records {
    fn iteration(&mut self, record: &IterationRecord) -> ControlFlow<()> {
        self.0.push(record.clone());
        ControlFlow::Continue(())
    }
}

/// Solves the acrobot's default scenario with `settings`; returns the objective and the log.
fn acrobot(settings: &Settings) -> (f64, Vec<IterationRecord>) {
    let scenario = default_scenario("acrobot").expect("acrobot scenario");
    let resolved = scenario
        .resolve::<4, 1>(Acrobot::info())
        .expect("valid scenario");
    let mut nlp = TrajectoryProblem::new(Acrobot::default(), resolved);
    let mut records = Records::default();
    let sol = ipm::solve_with(&mut nlp, settings, &mut records).expect("solve");
    assert_eq!(sol.status, Status::Optimal);
    (sol.objective, records.0)
}

/// Whether the step that led to this record was one of the watchdog's.
fn watchdog_step(r: &IterationRecord) -> bool {
    r.tag.contains('w') || r.tag.contains('W')
}

#[test]
fn the_watchdog_follows_ten_shortened_steps_and_keeps_the_optimum() {
    let settings = Settings::default();
    assert_eq!(settings.watchdog_shortened_iter_trigger, 10);
    let (objective, log) = acrobot(&settings);

    // The first watchdog step follows ten accepted steps that were all shortened.
    let first = log
        .iter()
        .position(watchdog_step)
        .expect("the acrobot's swing-up starts the watchdog");
    assert!(first >= 10, "watchdog at record {first}");
    for r in &log[first - 10..first] {
        assert!(
            r.ls > 1 && !r.restoration,
            "iteration {} before the watchdog: ls = {}, tag {:?}",
            r.iter,
            r.ls,
            &*r.tag
        );
    }
    // Each run of unchecked full steps ('w' with one trial) is at most watchdog_trial_iter_max
    // long, and every run ends: with success ('W') or with the return to its start (a later
    // 'w' with backtracking).
    let mut unchecked = 0;
    for r in &log {
        if r.tag.starts_with('w') {
            assert_eq!(r.ls, 1, "an unchecked watchdog step is the full step");
            unchecked += 1;
            assert!(
                unchecked <= settings.watchdog_trial_iter_max,
                "iteration {}: {unchecked} unchecked steps in a row",
                r.iter
            );
        } else {
            unchecked = 0;
        }
    }

    let off = Settings {
        watchdog_shortened_iter_trigger: 0,
        ..Settings::default()
    };
    let (objective_off, log_off) = acrobot(&off);
    assert!(
        !log_off.iter().any(watchdog_step),
        "no watchdog steps when it is off"
    );
    let rel = (objective - objective_off).abs() / objective_off.abs();
    assert!(
        rel < 1e-8,
        "objectives {objective} and {objective_off} (relative difference {rel:e})"
    );
}

#[test]
fn watchdog_options_are_checked() {
    let mut settings = Settings::default();
    settings
        .set_option("watchdog_shortened_iter_trigger", "0")
        .expect("0 switches the watchdog off");
    assert_eq!(settings.watchdog_shortened_iter_trigger, 0);
    settings
        .set_option("watchdog_trial_iter_max", "5")
        .expect("a positive count");
    assert_eq!(settings.watchdog_trial_iter_max, 5);
    let err = settings
        .set_option("watchdog_trial_iter_max", "0")
        .expect_err("at least one trial step");
    assert!(err.to_string().contains("watchdog_trial_iter_max"), "{err}");
    assert_eq!(settings.watchdog_trial_iter_max, 5, "unchanged on error");
}
