//! A scalar function's Taylor polynomial of degree three or less at a point, and the derivatives
//! it gives there.
//!
//! A model that knows its step term's expansion ([`Model::step_term_taylor`], a learned
//! residual's mean) hands the derivative code these polynomials; their coefficients are the
//! term's derivatives at the point, added to the integration rule's without dual numbers.
//!
//! [`Model::step_term_taylor`]: crate::model::Model::step_term_taylor

use crate::model::Scalar;

/// `value + sum_i linear_i dz_i + sum_{i<=j} quadratic_ij dz_i dz_j + sum_{i<=j<=k}
/// cubic_ijk dz_i dz_j dz_k`, cut at the powers of `dz` up to its order: a function's Taylor
/// polynomial at a point, exact in every derivative up to that order there.
#[derive(Debug, Clone, PartialEq)]
pub struct TaylorPolynomial {
    /// The highest power of `dz` kept (the terms above it are zero).
    order: usize,
    /// The number of variables.
    dim: usize,
    /// The function at the point.
    value: f64,
    /// The coefficients of `dz_i`.
    linear: Vec<f64>,
    /// Of `dz_i dz_j`, `i <= j`, packed in that order ([`pairs`]).
    quadratic: Vec<f64>,
    /// Of `dz_i dz_j dz_k`, `i <= j <= k`, packed in that order ([`triples`]).
    cubic: Vec<f64>,
}

/// The number of pairs `i <= j < dim`: the packed length of quadratic coefficients.
pub fn pairs(dim: usize) -> usize {
    dim * (dim + 1) / 2
}

/// The number of triples `i <= j <= k < dim`: the packed length of cubic coefficients.
pub fn triples(dim: usize) -> usize {
    dim * (dim + 1) * (dim + 2) / 6
}

impl TaylorPolynomial {
    /// The polynomial of the given coefficients, cut at `order` (at most 3; coefficients above
    /// it are ignored). The quadratic ones are of `dz_i dz_j` for `i <= j`, in the order of `i`
    /// then `j`; the cubic ones of `dz_i dz_j dz_k` for `i <= j <= k`, in the order of `i`,
    /// `j`, then `k`.
    ///
    /// # Panics
    /// If the order takes a coefficient vector whose length is not [`pairs`] or [`triples`] of
    /// `linear.len()`.
    pub fn new(
        order: usize,
        value: f64,
        linear: Vec<f64>,
        quadratic: Vec<f64>,
        cubic: Vec<f64>,
    ) -> Self {
        let dim = linear.len();
        let order = order.min(3);
        assert!(
            order < 2 || quadratic.len() == pairs(dim),
            "quadratic coefficients"
        );
        assert!(
            order < 3 || cubic.len() == triples(dim),
            "cubic coefficients"
        );
        Self {
            order,
            dim,
            value,
            linear,
            quadratic,
            cubic,
        }
    }

    /// The highest derivative the polynomial has exact.
    pub fn order(&self) -> usize {
        self.order
    }

    /// The function at the point.
    pub fn value(&self) -> f64 {
        self.value
    }

    /// `d f / dz_i` at the point (0 for order 0).
    pub fn first(&self, i: usize) -> f64 {
        if self.order < 1 {
            return 0.0;
        }
        self.linear[i]
    }

    /// `d2 f / dz_i dz_j` at the point (0 below order 2).
    pub fn second(&self, i: usize, j: usize) -> f64 {
        if self.order < 2 {
            return 0.0;
        }
        let (a, b) = (i.min(j), i.max(j));
        let c = self.quadratic[pair_index(self.dim, a, b)];
        if a == b { 2.0 * c } else { c }
    }

    /// `d3 f / dz_i dz_j dz_k` at the point (0 below order 3).
    pub fn third(&self, i: usize, j: usize, k: usize) -> f64 {
        if self.order < 3 {
            return 0.0;
        }
        let mut s = [i, j, k];
        s.sort_unstable();
        let c = self.cubic[triple_index(self.dim, s[0], s[1], s[2])];
        // d3/dz_a^3 of dz_a^3 is 6, d3/dz_a^2 dz_b of dz_a^2 dz_b is 2.
        match (s[0] == s[1], s[1] == s[2]) {
            (true, true) => 6.0 * c,
            (false, false) => c,
            _ => 2.0 * c,
        }
    }

    /// `sum_l d3 f / dz_i dz_j dz_l v_l`: the derivative of the Hessian's entry `(i, j)` along
    /// `v` (0 below order 3).
    pub fn third_along(&self, i: usize, j: usize, v: &[f64]) -> f64 {
        v.iter()
            .enumerate()
            .map(|(l, vl)| self.third(i, j, l) * vl)
            .sum()
    }

    /// The polynomial at `dz`, over any scalar, cut at the powers up to `order` (and to its
    /// own): exact in value and in every derivative up to that order when `dz` carries the
    /// derivative parts (zero real part). Powers above `D`'s order are left out too, their
    /// derivatives up to it being zero.
    pub fn at<D: Scalar>(&self, dz: &[D], order: usize) -> D {
        let d = dz.len();
        let order = order.min(self.order).min(D::NDERIV);
        // Horner's scheme over the monomials: the products of two scalars with derivative
        // parts, the dear ones, are d (d + 3) / 2 at most; the rest scale by an `f64`.
        let mut sum = D::from(self.value);
        if order == 0 {
            return sum;
        }
        // The packed coefficients come in the loops' order.
        let (mut pair, mut triple) = (0, 0);
        for i in 0..d {
            let mut inner = D::from(self.linear[i]);
            if order >= 2 {
                for j in i..d {
                    let mut innermost = D::from(self.quadratic[pair]);
                    pair += 1;
                    if order >= 3 {
                        let row = &self.cubic[triple..triple + d - j];
                        triple += d - j;
                        for (dzk, c) in dz[j..].iter().zip(row) {
                            innermost += *dzk * *c;
                        }
                    }
                    inner += dz[j] * innermost;
                }
            }
            sum += dz[i] * inner;
        }
        sum
    }
}

/// The packed index of the pair `a <= b` ([`pairs`]' order).
pub fn pair_index(dim: usize, a: usize, b: usize) -> usize {
    // Rows 0..a hold dim, dim - 1, ... pairs.
    a * dim - a * a.saturating_sub(1) / 2 + (b - a)
}

/// The packed index of the triple `a <= b <= c` ([`triples`]' order).
pub fn triple_index(dim: usize, a: usize, b: usize, c: usize) -> usize {
    // The triples that start below a, then the pairs (b', c') of a's block that start below b.
    let before_a: usize = (0..a).map(|r| pairs(dim - r)).sum();
    let before_b: usize = (a..b).map(|s| dim - s).sum();
    before_a + before_b + (c - b)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::derivatives::seeding::{Nested, nested};

    /// A cubic with every coefficient distinct, in three variables.
    fn cubic() -> TaylorPolynomial {
        let d = 3;
        let (mut quadratic, mut cubic) = (Vec::new(), Vec::new());
        let mut next = 0.3;
        for _ in 0..pairs(d) {
            quadratic.push(next);
            next += 0.17;
        }
        for _ in 0..triples(d) {
            cubic.push(next);
            next -= 0.29;
        }
        TaylorPolynomial::new(3, 1.5, vec![0.2, -0.7, 1.1], quadratic, cubic)
    }

    #[test]
    fn packed_indices_count_in_order() {
        let d = 5;
        let mut n = 0;
        for a in 0..d {
            for b in a..d {
                assert_eq!(pair_index(d, a, b), n);
                n += 1;
            }
        }
        assert_eq!(n, pairs(d));
        n = 0;
        for a in 0..d {
            for b in a..d {
                for c in b..d {
                    assert_eq!(triple_index(d, a, b, c), n);
                    n += 1;
                }
            }
        }
        assert_eq!(n, triples(d));
    }

    #[test]
    fn derivatives_match_the_polynomial_over_nested_duals() {
        // Outer second-order duals and inner first-order duals, all over the three variables:
        // the parts are every derivative up to the third.
        let p = cubic();
        let dz: [Nested<3, 3>; 3] = std::array::from_fn(|i| nested(0.0, Some(i), Some(i)));
        let y = p.at(&dz, 3);
        assert_eq!(y.re.re, p.value());
        let (g, h) = (y.v1.0.unwrap(), y.v2.0.unwrap());
        for i in 0..3 {
            assert!((g[i].re - p.first(i)).abs() < 1e-14);
            for j in 0..3 {
                assert!((h[(i, j)].re - p.second(i, j)).abs() < 1e-14);
                let t = h[(i, j)].eps.0.unwrap();
                for k in 0..3 {
                    assert!((t[k] - p.third(i, j, k)).abs() < 1e-14, "{i} {j} {k}");
                }
                let v = [0.5, -1.0, 2.0];
                let along: f64 = (0..3).map(|k| t[k] * v[k]).sum();
                assert!((along - p.third_along(i, j, &v)).abs() < 1e-13);
            }
        }
    }

    #[test]
    fn a_lower_order_has_no_higher_derivatives() {
        let mut p = cubic();
        p.order = 1;
        assert_eq!(p.second(0, 1), 0.0);
        assert_eq!(p.third(0, 1, 2), 0.0);
        assert_eq!(p.first(2), 1.1);
    }
}
