//! The vector helpers of the solver and the linear algebra, in one place.
//!
//! In: slices of `f64`. Out: dot products, norms and a finiteness test. Each sums or folds in
//! index order, so a result has the same bits wherever it is called; [`max_abs`] and
//! [`all_finite`] split long slices over rayon's pool, which gives the same result because a
//! maximum and a conjunction do not depend on the order.

/// `a . b`, summed in index order over the common length.
pub fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// `max |a_i|` (0 for an empty slice), serially.
pub fn norm_inf(a: &[f64]) -> f64 {
    a.iter().fold(0.0_f64, |m, x| m.max(x.abs()))
}

/// `sum |a_i|`, in index order.
pub fn norm_1(a: &[f64]) -> f64 {
    a.iter().map(|x| x.abs()).sum()
}

/// Entries from which [`max_abs`] runs on the pool.
const MAX_ABS_PARALLEL: usize = 1 << 17;

/// `max |v_i|`, ignoring NaN as `f64::max` does (0 for an empty slice); the maximum does not
/// depend on the order, so long slices are split over threads with the same result.
pub fn max_abs(v: &[f64]) -> f64 {
    let serial = |v: &[f64]| v.iter().fold(0.0_f64, |a, x| a.max(x.abs()));
    if v.len() < MAX_ABS_PARALLEL {
        serial(v)
    } else {
        use rayon::prelude::*;
        v.par_chunks(MAX_ABS_PARALLEL / 2)
            .map(serial)
            .reduce(|| 0.0, f64::max)
    }
}

/// Values per parallel task of [`all_finite`].
const FINITE_CHUNK: usize = 65_536;

/// Whether every value is finite: a test of the exponent bits that vectorises (an early
/// exit would not), in parallel on long slices.
pub fn all_finite(values: &[f64]) -> bool {
    const EXPONENT: u64 = 0x7ff0_0000_0000_0000;
    let finite = |chunk: &[f64]| {
        let bad = chunk.iter().fold(0u64, |bad, v| {
            bad | u64::from(v.to_bits() & EXPONENT == EXPONENT)
        });
        bad == 0
    };
    if values.len() <= FINITE_CHUNK {
        return finite(values);
    }
    use rayon::prelude::*;
    values.par_chunks(FINITE_CHUNK).all(finite)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn norms() {
        assert_eq!(norm_inf(&[1.0, -3.0]), 3.0);
        assert_eq!(norm_1(&[1.0, -3.0]), 4.0);
        assert_eq!(dot(&[1.0, 2.0], &[3.0, 4.0]), 11.0);
        assert_eq!(max_abs(&[1.0, -3.0, f64::NAN]), 3.0);
        let long: Vec<f64> = (0..3 * MAX_ABS_PARALLEL).map(|i| -(i as f64)).collect();
        assert_eq!(max_abs(&long), norm_inf(&long));
    }

    #[test]
    fn all_finite_finds_every_kind_of_non_finite_value_anywhere() {
        for len in [0, 7, FINITE_CHUNK + 3, 5 * FINITE_CHUNK] {
            let mut v: Vec<f64> = (0..len).map(|i| (i as f64 - 3.0) * 1e300).collect();
            v.iter_mut()
                .take(3)
                .for_each(|x| *x = f64::MIN_POSITIVE / 8.0);
            assert!(all_finite(&v), "{len}");
            for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
                for at in [0, len / 2, len.saturating_sub(1)] {
                    if len == 0 {
                        continue;
                    }
                    let keep = v[at];
                    v[at] = bad;
                    assert!(!all_finite(&v), "{len} {at} {bad}");
                    v[at] = keep;
                }
            }
        }
    }
}
