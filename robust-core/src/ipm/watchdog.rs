//! IPOPT's watchdog of the line search.
//!
//! In: the count of consecutive shortened steps, the iterate and its direction when the
//! watchdog starts. Out: whether full steps are being taken, and the reference point (the
//! iterate, its direction and its line-search values) to go back to when they fail.

use super::direction::Direction;
use super::iterate::{SavedIterate, Solver};
use super::line_search::Reference;
use super::settings::Settings;

/// IPOPT's watchdog (Chamberlain et al. 1982, as in IPOPT's backtracking line search): after
/// `watchdog_shortened_iter_trigger` consecutive iterations whose step the line search
/// shortened, the solver remembers the iterate and its direction, then takes up to
/// `watchdog_trial_iter_max` full steps without the acceptance test. As soon as one of them is
/// acceptable against the remembered point the watchdog ends ('W' in the log); otherwise the
/// solver goes back to that point and backtracks along its direction ('w'). It lets a long run
/// of short steps (a narrow valley, a kink) be crossed by full Newton steps.
pub(super) struct Watchdog {
    /// Consecutive iterations whose accepted step was shorter than the first trial.
    pub shortened: usize,
    /// mu at the last line search: a change resets the watchdog.
    last_mu: f64,
    /// Whether full steps are being taken from `saved`.
    pub active: bool,
    /// Full steps taken without the test since the watchdog started.
    pub trials: usize,
    /// The point where the watchdog started, and its direction.
    saved: SavedIterate,
    dir: Direction,
    /// That point's values for the acceptance test.
    pub reference: Reference,
}

impl Watchdog {
    /// Buffers for `n` variables, `m` constraints and `nnz_j` Jacobian entries (none when the
    /// watchdog is switched off).
    pub fn new(st: &Settings, n: usize, m: usize, nnz_j: usize) -> Self {
        let on = st.watchdog_shortened_iter_trigger > 0;
        let (n, m, nnz_j) = if on { (n, m, nnz_j) } else { (0, 0, 0) };
        Self {
            shortened: 0,
            last_mu: f64::NAN,
            active: false,
            trials: 0,
            saved: SavedIterate::new(n, m, nnz_j),
            dir: Direction::new(n, m),
            reference: Reference::default(),
        }
    }

    /// Forgets the count of shortened steps and leaves the watchdog.
    pub fn reset(&mut self) {
        self.shortened = 0;
        self.active = false;
    }

    /// Resets when `mu` differs from the one of the last check.
    pub fn follow_mu(&mut self, mu: f64) {
        if self.last_mu != mu {
            self.reset();
            self.last_mu = mu;
        }
    }

    /// Remembers the current iterate, its direction `dir` and its values `reference`.
    pub fn start(&mut self, s: &Solver<'_, '_>, dir: &Direction, reference: Reference) {
        s.save_iterate(&mut self.saved);
        self.dir.copy_from(dir);
        self.reference = reference;
        self.active = true;
        self.trials = 0;
    }

    /// Goes back to the remembered iterate and direction; the count of shortened steps starts
    /// again.
    pub fn stop(&mut self, s: &mut Solver<'_, '_>, dir: &mut Direction) {
        s.swap_iterate(&mut self.saved);
        std::mem::swap(dir, &mut self.dir);
        self.active = false;
        self.shortened = 0;
    }
}
