//! Limited-memory BFGS approximation of the Lagrangian Hessian, in compact form.
//!
//! In: pairs `s = w_{k+1} - w_k`, `y = grad L(w_{k+1}) - grad L(w_k)` (same multipliers).
//! Out: `B = sigma I - V K^-1 V^T` with `V = [sigma S, Y]` and
//! `K = [[sigma S^T S, L], [L^T, -D]]` (Byrd, Nocedal & Schnabel 1994), written as the
//! low-rank block of the KKT matrix. Unused slots carry `K = +-1` and `V = 0`, so the block's
//! inertia is always `(h, h)` and the KKT pattern never changes.

use std::collections::VecDeque;

use crate::linalg::vector::dot;

/// The history of the approximation.
#[derive(Debug, Clone)]
pub(crate) struct Lbfgs {
    h: usize,
    n: usize,
    pairs: VecDeque<(Vec<f64>, Vec<f64>)>,
    sigma: f64,
}

impl Lbfgs {
    pub fn new(n: usize, h: usize) -> Self {
        Lbfgs {
            h,
            n,
            pairs: VecDeque::new(),
            sigma: 1.0,
        }
    }

    /// Size of the KKT low-rank block.
    pub fn rank(&self) -> usize {
        2 * self.h
    }

    /// The scalar `sigma` of `B0 = sigma I`.
    pub fn sigma(&self) -> f64 {
        self.sigma
    }

    /// Forgets the history (after restoration).
    pub fn reset(&mut self) {
        self.pairs.clear();
        self.sigma = 1.0;
    }

    /// Adds a pair unless the curvature `s^T y` is not safely positive.
    pub fn update(&mut self, s: Vec<f64>, y: Vec<f64>) {
        let sy = dot(&s, &y);
        let ss = dot(&s, &s);
        let yy = dot(&y, &y);
        let curvature_ok = sy > f64::EPSILON.sqrt() * (ss * yy).sqrt();
        if !curvature_ok || ss == 0.0 {
            return;
        }
        self.sigma = (sy / ss).clamp(1e-8, 1e8);
        if self.pairs.len() == self.h {
            self.pairs.pop_front();
        }
        self.pairs.push_back((s, y));
    }

    /// Writes `V` (`n x 2h`, column-major) and `K` (`2h x 2h`, column-major).
    pub fn block(&self, v: &mut Vec<f64>, k: &mut Vec<f64>) {
        let (n, h, r) = (self.n, self.h, 2 * self.h);
        v.clear();
        v.resize(n * r, 0.0);
        k.clear();
        k.resize(r * r, 0.0);
        let p = self.pairs.len();
        for (a, (s, y)) in self.pairs.iter().enumerate() {
            for i in 0..n {
                v[i + a * n] = self.sigma * s[i];
                v[i + (h + a) * n] = y[i];
            }
        }
        for a in 0..h {
            for b in 0..h {
                let (sa, sb) = (a < p, b < p);
                // sigma S^T S
                k[a + b * r] = if sa && sb {
                    self.sigma * dot(&self.pairs[a].0, &self.pairs[b].0)
                } else if a == b {
                    1.0
                } else {
                    0.0
                };
                // L (strictly lower part of S^T Y) and its transpose.
                let l = if sa && sb && a > b {
                    dot(&self.pairs[a].0, &self.pairs[b].1)
                } else {
                    0.0
                };
                k[a + (h + b) * r] = l;
                k[(h + b) + a * r] = l;
                // -D
                k[(h + a) + (h + b) * r] = if a == b {
                    if sa {
                        -dot(&self.pairs[a].0, &self.pairs[a].1)
                    } else {
                        -1.0
                    }
                } else {
                    0.0
                };
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `B x` from the compact form, densely.
    fn apply(l: &Lbfgs, x: &[f64]) -> Vec<f64> {
        let (mut v, mut k) = (Vec::new(), Vec::new());
        l.block(&mut v, &mut k);
        let n = l.n;
        let r = l.rank();
        let km = nalgebra::DMatrix::from_column_slice(r, r, &k);
        let vm = nalgebra::DMatrix::from_column_slice(n, r, &v);
        let xv = nalgebra::DVector::from_column_slice(x);
        let t = km.lu().solve(&(vm.transpose() * &xv)).unwrap();
        (xv * l.sigma - vm * t).as_slice().to_vec()
    }

    #[test]
    fn secant_equation_holds_for_the_last_pair() {
        // Quadratic with Hessian diag(1, 4, 9): y = H s.
        let mut l = Lbfgs::new(3, 3);
        for s in [[1.0, 0.2, 0.0], [0.0, 1.0, 0.3], [0.5, 0.0, 1.0]] {
            let y = vec![s[0], 4.0 * s[1], 9.0 * s[2]];
            l.update(s.to_vec(), y);
        }
        let s = [0.5, 0.0, 1.0];
        let bs = apply(&l, &s);
        assert!((bs[0] - 0.5).abs() < 1e-10 && bs[1].abs() < 1e-10 && (bs[2] - 9.0).abs() < 1e-10);
    }

    #[test]
    fn negative_curvature_is_skipped() {
        let mut l = Lbfgs::new(2, 2);
        l.update(vec![1.0, 0.0], vec![-1.0, 0.0]);
        assert!(l.pairs.is_empty());
    }
}
