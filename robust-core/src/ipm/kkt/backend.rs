//! The choice and the handle of the factorisation behind a KKT system.
//!
//! In: the KKT matrix's pattern, the [`KktOptions`] and the problem's offer of a stage
//! factorisation. Out: the analysed backend, faer's `L D L^T`, the band `L D L^T` or the
//! stage-structured one (the one place where the choice is made), and why a backend asked
//! for by name was refused.

use super::KktOptions;
use crate::linalg::{
    AUTO_BAND_MIN_DIM, AUTO_STRUCTURED_MAX_DIM, BandLdlt, FaerLdlt, LinearSolver, LinsolveError,
    StageFactorization, SymmetricFactorization, SymmetricPattern,
};

/// The factorisation behind a [`KktSystem`].
#[derive(Debug)]
pub(super) enum Backend {
    Faer(Box<FaerLdlt>),
    Banded(Box<BandLdlt>),
    Structured(Box<dyn StageFactorization>),
}

impl Backend {
    pub(super) fn get(&mut self) -> &mut dyn SymmetricFactorization {
        match self {
            Backend::Faer(f) => f.as_mut(),
            Backend::Banded(b) => b.as_mut(),
            Backend::Structured(s) => s.as_mut(),
        }
    }

    pub(super) fn factor_nnz(&self) -> usize {
        match self {
            Backend::Faer(f) => f.factor_nnz(),
            Backend::Banded(b) => b.factor_nnz(),
            Backend::Structured(s) => s.factor_nnz(),
        }
    }
}

impl Backend {
    /// The backend for the KKT matrix of `pattern` (`n` variables, a low-rank block of size
    /// `low_rank`), analysed: the stage factorisation `structured` (the problem's offer) when
    /// it accepts the matrix, under [`LinearSolver::Structured`] and under
    /// [`LinearSolver::Auto`] below [`AUTO_STRUCTURED_MAX_DIM`] rows; otherwise the band
    /// factorisation where `options` ask for it (by name, under `Structured`, or under `Auto`
    /// from [`AUTO_BAND_MIN_DIM`] rows on) and the pattern has a usable band, faer's otherwise.
    /// The second value is the log's line when a backend asked for by name was refused.
    pub(super) fn choose(
        pattern: &SymmetricPattern,
        n: usize,
        low_rank: usize,
        options: &KktOptions,
        structured: impl FnOnce() -> Result<Box<dyn StageFactorization>, LinsolveError>,
    ) -> Result<(Self, Option<String>), LinsolveError> {
        let (ordering, choice, variant) =
            (&options.ordering, options.linear_solver, options.variant);
        let dim = pattern.n;
        let mut fallback = None;
        let mut refused = None;
        let auto_structured = choice == LinearSolver::Auto && dim < AUTO_STRUCTURED_MAX_DIM;
        if choice == LinearSolver::Structured || auto_structured {
            let offer = if low_rank > 0 {
                Err(LinsolveError::NoStageStructure(
                    "the limited-memory Hessian's low-rank block".into(),
                ))
            } else {
                structured()
            };
            match offer.and_then(|mut s| s.analyze(pattern, ordering).map(|()| s)) {
                Ok(s) => return Ok((Backend::Structured(s), None)),
                // Under `Auto` a refusal is the choice of another backend, not news.
                Err(_) if auto_structured => {}
                Err(LinsolveError::NoStageStructure(why)) => refused = Some(why),
                Err(e) => return Err(e),
            }
        }
        let try_band = match choice {
            LinearSolver::Banded | LinearSolver::Structured => true,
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
                        fallback = Some(format!(
                            "linear_solver = banded: falling back to faer ({why})"
                        ));
                    } else if let Some(stage) = &refused {
                        fallback = Some(format!(
                            "linear_solver = structured: falling back to faer ({stage}; {why})"
                        ));
                        refused = None;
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
        if let Some(why) = refused {
            fallback = Some(format!(
                "linear_solver = structured: falling back to the band L D L^T ({why})"
            ));
        }
        Ok((solver, fallback))
    }
}
