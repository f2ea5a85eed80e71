//! The general sparse backend: faer's simplicial or supernodal `L D L^T` without pivoting.
//!
//! In: a [`SymmetricPattern`] and an [`Ordering`] (AMD, natural or given), then values in the
//! pattern's order. Out: the [`Inertia`] from the signs of `D` (by Sylvester's law the
//! inertia of `A`; the interior-point method's `delta_w` / `delta_c` regularisation keeps the
//! pivots away from zero) and solves with the factor, behind [`SymmetricFactorization`].

use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::cholesky::ldlt::factor::LdltRegularization;
use faer::perm::PermRef;
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LdltRef, SymbolicCholesky, SymbolicCholeskyRaw, SymmetricOrdering,
    factorize_symbolic_cholesky, supernodal::SupernodalLdltRef,
};
use faer::sparse::{SparseColMatRef, SymbolicSparseColMatRef};
use faer::{Conj, MatMut, Par, Side};
use serde::{Deserialize, Serialize};

use super::factor::{Inertia, LinsolveError, SymmetricFactorization};
use super::ordering::Ordering;
use super::pattern::{SymmetricPattern, non_finite};

/// Which of faer's two `L D L^T` variants to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// faer decides from the estimated flop count.
    #[default]
    Auto,
    /// Column by column (best for very sparse factors).
    Simplicial,
    /// Dense blocks of columns with the same pattern.
    Supernodal,
}

/// faer's sparse `L D L^T` (simplicial or supernodal) with a fill-reducing ordering.
#[derive(Default)]
pub struct FaerLdlt {
    variant: Variant,
    n: usize,
    col_ptr: Vec<usize>,
    row_idx: Vec<usize>,
    symbolic: Option<SymbolicCholesky<usize>>,
    l_values: Vec<f64>,
    factor_mem: Option<MemBuffer>,
    solve_mem: Option<MemBuffer>,
    factored: bool,
}

impl std::fmt::Debug for FaerLdlt {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FaerLdlt")
            .field("n", &self.n)
            .field("nnz", &self.row_idx.len())
            .field("factor_nnz", &self.l_values.len())
            .field("factored", &self.factored)
            .finish()
    }
}

impl FaerLdlt {
    /// An empty solver; call [`SymmetricFactorization::analyze`] first.
    pub fn new() -> Self {
        Self::default()
    }

    /// An empty solver using the given variant.
    pub fn with_variant(variant: Variant) -> Self {
        FaerLdlt {
            variant,
            ..Self::default()
        }
    }

    /// Whether faer chose the supernodal variant for this pattern.
    pub fn is_supernodal(&self) -> bool {
        matches!(
            self.symbolic.as_ref().map(|s| s.raw()),
            Some(SymbolicCholeskyRaw::Supernodal(_))
        )
    }

    /// Positive and negative pivots of `D`, counted in place (no allocation per factorisation).
    fn pivot_signs(&self, symbolic: &SymbolicCholesky<usize>) -> (usize, usize) {
        let (mut positive, mut negative) = (0, 0);
        let mut tally = |d: f64| {
            if d > 0.0 {
                positive += 1;
            } else if d < 0.0 {
                negative += 1;
            }
        };
        match symbolic.raw() {
            SymbolicCholeskyRaw::Simplicial(s) => {
                // The first entry of each column of L holds the pivot.
                let cp = s.col_ptr();
                for j in 0..self.n {
                    tally(self.l_values[cp[j]]);
                }
            }
            SymbolicCholeskyRaw::Supernodal(s) => {
                let l = SupernodalLdltRef::new(s, &self.l_values);
                for k in 0..s.n_supernodes() {
                    let block = l.supernode(k).val();
                    for c in 0..block.ncols() {
                        tally(block[(c, c)]);
                    }
                }
            }
        }
        (positive, negative)
    }
}

impl SymmetricFactorization for FaerLdlt {
    fn analyze(
        &mut self,
        pattern: &SymmetricPattern,
        ordering: &Ordering,
    ) -> Result<(), LinsolveError> {
        pattern.validate()?;
        let n = pattern.n;
        self.n = n;
        self.col_ptr = pattern.col_ptr.clone();
        self.row_idx = pattern.row_idx.clone();
        self.factored = false;
        let inverse;
        let custom;
        let ord = match ordering {
            Ordering::Amd => SymmetricOrdering::Amd,
            Ordering::Natural => SymmetricOrdering::Identity,
            Ordering::Custom(perm) => {
                if perm.len() != n {
                    return Err(LinsolveError::InvalidOrdering(format!(
                        "length {} for a matrix of dimension {n}",
                        perm.len()
                    )));
                }
                let mut inv = vec![usize::MAX; n];
                for (k, &p) in perm.iter().enumerate() {
                    if p >= n || inv[p] != usize::MAX {
                        return Err(LinsolveError::InvalidOrdering(format!(
                            "entry {k} = {p} repeats or is out of range"
                        )));
                    }
                    inv[p] = k;
                }
                inverse = inv;
                custom = perm.clone();
                SymmetricOrdering::Custom(PermRef::new_checked(&custom, &inverse, n))
            }
        };
        let a = SymbolicSparseColMatRef::new_checked(n, n, &self.col_ptr, None, &self.row_idx);
        let params = CholeskySymbolicParams {
            supernodal_flop_ratio_threshold: match self.variant {
                Variant::Auto => SupernodalThreshold::AUTO,
                Variant::Simplicial => SupernodalThreshold::FORCE_SIMPLICIAL,
                Variant::Supernodal => SupernodalThreshold::FORCE_SUPERNODAL,
            },
            ..Default::default()
        };
        let symbolic = factorize_symbolic_cholesky(a, Side::Upper, ord, params)
            .map_err(|e| LinsolveError::Backend(format!("{e:?}")))?;
        let par = Par::Seq;
        let freq = symbolic.factorize_numeric_ldlt_scratch::<f64>(par, Default::default());
        let sreq = symbolic.solve_in_place_scratch::<f64>(1, par);
        self.factor_mem = Some(
            MemBuffer::try_new(freq).map_err(|_| LinsolveError::Backend("out of memory".into()))?,
        );
        self.solve_mem = Some(
            MemBuffer::try_new(sreq).map_err(|_| LinsolveError::Backend("out of memory".into()))?,
        );
        self.l_values = vec![0.0; symbolic.len_val()];
        self.symbolic = Some(symbolic);
        Ok(())
    }

    fn factor(&mut self, values: &[f64]) -> Result<Inertia, LinsolveError> {
        self.factored = false;
        let symbolic = self.symbolic.take().ok_or(LinsolveError::NotFactored)?;
        let result = (|| {
            if values.len() != self.row_idx.len() {
                return Err(LinsolveError::WrongLength {
                    expected: self.row_idx.len(),
                    got: values.len(),
                });
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(non_finite(values, &self.col_ptr));
            }
            let a = SymbolicSparseColMatRef::new_checked(
                self.n,
                self.n,
                &self.col_ptr,
                None,
                &self.row_idx,
            );
            let a = SparseColMatRef::new(a, values);
            let mem = self.factor_mem.as_mut().ok_or(LinsolveError::NotFactored)?;
            let stack = MemStack::new(mem);
            let res = symbolic.factorize_numeric_ldlt::<f64>(
                &mut self.l_values,
                a,
                Side::Upper,
                LdltRegularization::default(),
                Par::Seq,
                stack,
                Default::default(),
            );
            match res {
                Ok(_) => {
                    let (positive, negative) = self.pivot_signs(&symbolic);
                    Ok(Inertia {
                        positive,
                        negative,
                        zero: self.n - positive - negative,
                    })
                }
                // The factorisation stops at an exactly zero (or non-finite) pivot.
                Err(_) => Ok(Inertia {
                    positive: 0,
                    negative: 0,
                    zero: 1,
                }),
            }
        })();
        if let Ok(inertia) = &result {
            self.factored = inertia.zero == 0;
        }
        self.symbolic = Some(symbolic);
        result
    }

    fn solve_in_place(&mut self, rhs: &mut [f64]) -> Result<(), LinsolveError> {
        if !self.factored {
            return Err(LinsolveError::NotFactored);
        }
        if rhs.len() != self.n {
            return Err(LinsolveError::WrongLength {
                expected: self.n,
                got: rhs.len(),
            });
        }
        let symbolic = self.symbolic.as_ref().ok_or(LinsolveError::NotFactored)?;
        let mem = self.solve_mem.as_mut().ok_or(LinsolveError::NotFactored)?;
        let stack = MemStack::new(mem);
        let ldlt = LdltRef::new(symbolic, &self.l_values);
        let n = self.n;
        ldlt.solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, n, 1),
            Par::Seq,
            stack,
        );
        Ok(())
    }

    fn factor_nnz(&self) -> usize {
        self.l_values.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::linalg::pattern::pattern_from_entries;
    use crate::linalg::testing::dense_inertia;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    /// A random sparse symmetric matrix with a full diagonal: dense entries as (row, col, value).
    fn random_kkt(
        rng: &mut ChaCha8Rng,
        n: usize,
        m: usize,
        definite_h: bool,
    ) -> (usize, Vec<(usize, usize, f64)>) {
        let dim = n + m;
        let mut e = Vec::new();
        for i in 0..n {
            let d: f64 = rng.random_range(0.5..2.0);
            e.push((
                i,
                i,
                if definite_h {
                    d + 3.0
                } else if rng.random_bool(0.5) {
                    d
                } else {
                    -d
                },
            ));
            for j in 0..i {
                if rng.random_bool(0.2) {
                    e.push((i, j, rng.random_range(-0.5..0.5)));
                }
            }
        }
        for r in 0..m {
            // Full row rank: each constraint row has its own pivot column.
            e.push((n + r, r % n, 1.0 + rng.random_range(0.0..1.0)));
            for j in 0..n {
                if rng.random_bool(0.3) {
                    e.push((n + r, j, rng.random_range(-1.0..1.0)));
                }
            }
            e.push((n + r, n + r, -1e-3));
        }
        (dim, e)
    }

    fn factor_and_check(dim: usize, e: &[(usize, usize, f64)], ordering: Ordering) {
        let pairs: Vec<(usize, usize)> = e.iter().map(|&(i, j, _)| (i, j)).collect();
        let (pattern, slot) = pattern_from_entries(dim, &pairs).unwrap();
        let mut values = vec![0.0; pattern.nnz()];
        for (k, &(_, _, v)) in e.iter().enumerate() {
            values[slot[k]] += v;
        }
        let (pos, neg) = dense_inertia(dim, e);
        for variant in [Variant::Simplicial, Variant::Supernodal] {
            let mut f = FaerLdlt::with_variant(variant);
            f.analyze(&pattern, &ordering).unwrap();
            let inertia = f.factor(&values).unwrap();
            assert_eq!(
                (inertia.positive, inertia.negative, inertia.zero),
                (pos, neg, 0)
            );
            assert_eq!(f.is_supernodal(), variant == Variant::Supernodal);
        }
        let mut f = FaerLdlt::new();
        f.analyze(&pattern, &ordering).unwrap();
        let inertia = f.factor(&values).unwrap();
        assert_eq!(
            (inertia.positive, inertia.negative, inertia.zero),
            (pos, neg, 0)
        );
        let b: Vec<f64> = (0..dim).map(|i| (i as f64 * 0.37).sin()).collect();
        let mut x = b.clone();
        f.solve_in_place(&mut x).unwrap();
        let mut ax = vec![0.0; dim];
        pattern.sym_matvec(&values, &x, &mut ax);
        let res = ax
            .iter()
            .zip(&b)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        assert!(res < 1e-9, "residual {res}");
    }

    #[test]
    fn quasi_definite_inertia_and_residual() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for _ in 0..20 {
            let n = rng.random_range(3..40);
            let m = rng.random_range(0..n);
            let (dim, e) = random_kkt(&mut rng, n, m, true);
            factor_and_check(dim, &e, Ordering::Amd);
            factor_and_check(dim, &e, Ordering::Natural);
        }
    }

    #[test]
    fn indefinite_inertia_and_residual() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..20 {
            let n = rng.random_range(3..40);
            let m = rng.random_range(0..n / 2 + 1);
            let (dim, e) = random_kkt(&mut rng, n, m, false);
            factor_and_check(dim, &e, Ordering::Amd);
        }
    }

    #[test]
    fn refactor_on_fixed_pattern() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let (dim, e) = random_kkt(&mut rng, 30, 10, true);
        let pairs: Vec<(usize, usize)> = e.iter().map(|&(i, j, _)| (i, j)).collect();
        let (pattern, slot) = pattern_from_entries(dim, &pairs).unwrap();
        let mut f = FaerLdlt::new();
        f.analyze(&pattern, &Ordering::Amd).unwrap();
        for round in 0..5 {
            let scale = 1.0 + round as f64;
            let mut values = vec![0.0; pattern.nnz()];
            for (k, &(i, j, v)) in e.iter().enumerate() {
                values[slot[k]] += if i == j && i < 30 { v * scale } else { v };
            }
            let inertia = f.factor(&values).unwrap();
            assert_eq!((inertia.positive, inertia.negative), (30, 10));
            let b = vec![1.0; dim];
            let mut x = b.clone();
            f.solve_in_place(&mut x).unwrap();
            let mut ax = vec![0.0; dim];
            pattern.sym_matvec(&values, &x, &mut ax);
            assert!(ax.iter().zip(&b).all(|(a, b)| (a - b).abs() < 1e-9));
        }
    }

    #[test]
    fn nan_entry_is_an_error() {
        let (pattern, _) = pattern_from_entries(2, &[(0, 0), (1, 0), (1, 1)]).unwrap();
        let mut f = FaerLdlt::new();
        f.analyze(&pattern, &Ordering::Amd).unwrap();
        let err = f.factor(&[1.0, f64::NAN, 1.0]).unwrap_err();
        assert!(matches!(err, LinsolveError::NonFinite { index: 1, col: 1 }));
        assert_eq!(
            f.solve_in_place(&mut [1.0, 1.0]),
            Err(LinsolveError::NotFactored)
        );
    }

    #[test]
    fn singular_matrix_reports_zero_pivot() {
        let (pattern, _) = pattern_from_entries(2, &[(0, 0), (1, 1)]).unwrap();
        let mut f = FaerLdlt::new();
        f.analyze(&pattern, &Ordering::Natural).unwrap();
        let inertia = f.factor(&[1.0, 0.0]).unwrap();
        assert!(inertia.zero > 0);
    }

    #[test]
    fn bad_pattern_and_ordering_are_rejected() {
        let p = SymmetricPattern {
            n: 2,
            col_ptr: vec![0, 1, 2],
            row_idx: vec![1, 1],
        };
        assert!(p.validate().is_err());
        let (pattern, _) = pattern_from_entries(2, &[(0, 0), (1, 1)]).unwrap();
        let mut f = FaerLdlt::new();
        assert!(f.analyze(&pattern, &Ordering::Custom(vec![0, 0])).is_err());
        assert!(f.analyze(&pattern, &Ordering::Custom(vec![1, 0])).is_ok());
        assert!(pattern_from_entries(2, &[(2, 0)]).is_err());
    }
}
