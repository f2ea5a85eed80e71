//! The filter of the line search: pairs `(theta, phi)` a trial point must not be dominated by.
//!
//! In: margins-included entries added after h-type steps (and before restoration). Out: whether
//! a trial `(theta, phi)` is acceptable. Reset whenever the barrier parameter changes.

/// IPOPT's `Compare_le`: `a <= b` up to rounding relative to `base`.
pub(crate) fn le_tol(a: f64, b: f64, base: f64) -> bool {
    a - b <= 10.0 * f64::EPSILON * base.abs().max(1.0)
}

#[derive(Debug, Clone, Default)]
pub(crate) struct Filter {
    entries: Vec<(f64, f64)>,
}

impl Filter {
    /// Room for `n` entries, so that adding them does not allocate.
    pub fn reserve(&mut self, n: usize) {
        self.entries.reserve(n);
    }

    pub fn clear(&mut self) {
        self.entries.clear();
    }

    /// Whether `(theta, phi)` is acceptable: for every entry, smaller violation or smaller phi.
    pub fn acceptable(&self, theta: f64, phi: f64) -> bool {
        self.entries.iter().all(|&(t, p)| theta < t || phi < p)
    }

    /// Adds an entry, dropping the entries it dominates.
    pub fn add(&mut self, theta: f64, phi: f64) {
        self.entries.retain(|&(t, p)| !(t >= theta && p >= phi));
        self.entries.push((theta, phi));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dominated_points_are_rejected() {
        let mut f = Filter::default();
        f.add(1.0, 1.0);
        assert!(!f.acceptable(2.0, 2.0));
        assert!(f.acceptable(0.5, 2.0));
        assert!(f.acceptable(2.0, 0.5));
        f.add(0.5, 0.5);
        assert_eq!(f.entries.len(), 1);
    }
}
