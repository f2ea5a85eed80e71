//! The choice and the handle of the factorisation behind a KKT system.
//!
//! In: the KKT matrix's pattern and the [`KktOptions`]. Out: the analysed backend, faer's
//! `L D L^T` or the band `L D L^T` (the one place where the choice is made), and why a band
//! asked for by name was refused.

use super::KktOptions;
use crate::linalg::{
    AUTO_BAND_MIN_DIM, BandLdlt, FaerLdlt, LinearSolver, LinsolveError, SymmetricFactorization,
    SymmetricPattern,
};

/// The factorisation behind a [`KktSystem`].
#[derive(Debug)]
pub(super) enum Backend {
    Faer(Box<FaerLdlt>),
    Banded(Box<BandLdlt>),
}

impl Backend {
    pub(super) fn get(&mut self) -> &mut dyn SymmetricFactorization {
        match self {
            Backend::Faer(f) => f.as_mut(),
            Backend::Banded(b) => b.as_mut(),
        }
    }

    pub(super) fn factor_nnz(&self) -> usize {
        match self {
            Backend::Faer(f) => f.factor_nnz(),
            Backend::Banded(b) => b.factor_nnz(),
        }
    }
}

impl Backend {
    /// The backend for the KKT matrix of `pattern` (`n` variables, a low-rank block of size
    /// `low_rank`), analysed: the band factorisation where `options` ask for it (by name, or
    /// under [`LinearSolver::Auto`] from [`AUTO_BAND_MIN_DIM`] rows on) and the pattern has a
    /// usable band, faer's otherwise. The second value is why a band asked for by name was
    /// refused.
    pub(super) fn choose(
        pattern: &SymmetricPattern,
        n: usize,
        low_rank: usize,
        options: &KktOptions,
    ) -> Result<(Self, Option<String>), LinsolveError> {
        let (ordering, choice, variant) =
            (&options.ordering, options.linear_solver, options.variant);
        let dim = pattern.n;
        let mut fallback = None;
        let try_band = match choice {
            LinearSolver::Banded => true,
            LinearSolver::Auto => dim >= AUTO_BAND_MIN_DIM,
            LinearSolver::Faer => false,
        };
        let solver = if try_band {
            let mut band = BandLdlt::new();
            match band.analyze(pattern, ordering) {
                Ok(()) => {
                    // The constraint rows: a diagonal block, negative whenever delta_c is
                    // (see `assemble`). With a low-rank block the inertia expects more
                    // negative pivots than rows, and nothing is watched.
                    if low_rank == 0 {
                        band.watch_negative_rows(pattern, |i| i >= n);
                    }
                    Some(Backend::Banded(Box::new(band)))
                }
                // Asked for by name, the refusal is reported; under `Auto` it is the choice.
                Err(LinsolveError::NoBandStructure(why)) => {
                    if choice == LinearSolver::Banded {
                        fallback = Some(why);
                    }
                    None
                }
                Err(e) => return Err(e),
            }
        } else {
            None
        };
        let solver = match solver {
            Some(s) => s,
            None => {
                let mut faer = FaerLdlt::with_variant(variant);
                faer.analyze(pattern, ordering)?;
                Backend::Faer(Box::new(faer))
            }
        };
        Ok((solver, fallback))
    }
}
