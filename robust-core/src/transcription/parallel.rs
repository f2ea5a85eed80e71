//! Stage loops over the pool: each stage writes only its own slots or slices, so the results do
//! not depend on the number of threads.
//!
//! In: per-stage slots (caches) or a slice of values with each stage's start, and a per-stage
//! evaluation. Out: the slots or slices filled, in parallel (rayon) on long horizons, with the
//! first failing stage's error; the gain entries that every stage adds to are left as per-stage
//! parts, summed in stage order by [`sum_parts`].

use crate::nlp::EvalError;
use rayon::prelude::*;

/// Horizons from which stage evaluations run in parallel (below, threads cost more than they
/// save: a stage takes about a microsecond).
const PARALLEL_MIN_STAGES: usize = 2048;

/// Runs `eval(k, &mut slots[k])` for every stage, in parallel (rayon) on long horizons; the
/// first error wins.
pub(super) fn for_each_stage<T: Send>(
    slots: &mut [T],
    eval: impl Fn(usize, &mut T) -> Result<(), EvalError> + Sync,
) -> Result<(), EvalError> {
    if slots.len() >= PARALLEL_MIN_STAGES {
        slots
            .par_iter_mut()
            .enumerate()
            .try_for_each(|(k, slot)| eval(k, slot))
    } else {
        slots
            .iter_mut()
            .enumerate()
            .try_for_each(|(k, slot)| eval(k, slot))
    }
}

/// [`for_each_stage`] over two slices of per-stage slots at once.
pub(super) fn for_each_stage_pair<A: Send, B: Send>(
    a: &mut [A],
    b: &mut [B],
    eval: impl Fn(usize, &mut A, &mut B) -> Result<(), EvalError> + Sync,
) -> Result<(), EvalError> {
    if a.len() >= PARALLEL_MIN_STAGES {
        a.par_iter_mut()
            .zip(b.par_iter_mut())
            .enumerate()
            .try_for_each(|(k, (sa, sb))| eval(k, sa, sb))
    } else {
        a.iter_mut()
            .zip(b.iter_mut())
            .enumerate()
            .try_for_each(|(k, (sa, sb))| eval(k, sa, sb))
    }
}

/// Stages per task when a stage loop is split over threads.
const PARALLEL_GRAIN: usize = 256;

/// Runs `eval(k, block, part)` for every stage `k` in `0..n`, where `out` begins at `start(0)`,
/// `block` is the stage's own slice of it (positions `start(k)..start(k + 1)`) and `part` its
/// `width` entries of `parts`.
///
/// On long horizons the stages are split in halves on rayon down to [`PARALLEL_GRAIN`]. Each
/// stage reads the same inputs and writes only its own slices, so the result does not depend on
/// the number of threads; sums over stages are left to the caller, in stage order. The error of
/// the first failing stage wins.
pub(super) fn for_each_block<S, E>(
    n: usize,
    start: &S,
    out: &mut [f64],
    parts: &mut [f64],
    width: usize,
    eval: &E,
) -> Result<(), EvalError>
where
    S: Fn(usize) -> usize + Sync,
    E: Fn(usize, &mut [f64], &mut [f64]) -> Result<(), EvalError> + Sync,
{
    let grain = if n >= PARALLEL_MIN_STAGES {
        PARALLEL_GRAIN
    } else {
        n.max(1)
    };
    let base = start(0);
    block_range(
        0..n,
        start,
        &mut out[..start(n) - base],
        &mut parts[..n * width],
        width,
        grain,
        eval,
    )
}

/// [`for_each_block`] on the stages `stages`; `out` and `parts` begin at the first of them.
fn block_range<S, E>(
    stages: std::ops::Range<usize>,
    start: &S,
    out: &mut [f64],
    parts: &mut [f64],
    width: usize,
    grain: usize,
    eval: &E,
) -> Result<(), EvalError>
where
    S: Fn(usize) -> usize + Sync,
    E: Fn(usize, &mut [f64], &mut [f64]) -> Result<(), EvalError> + Sync,
{
    let first = stages.start;
    if stages.len() <= grain {
        let base = start(first);
        for k in stages {
            let (a, b) = (start(k) - base, start(k + 1) - base);
            let j = (k - first) * width;
            eval(k, &mut out[a..b], &mut parts[j..j + width])?;
        }
        return Ok(());
    }
    let mid = first + stages.len() / 2;
    let (out_lo, out_hi) = out.split_at_mut(start(mid) - start(first));
    let (parts_lo, parts_hi) = parts.split_at_mut((mid - first) * width);
    let (lo, hi) = rayon::join(
        || block_range(first..mid, start, out_lo, parts_lo, width, grain, eval),
        || block_range(mid..stages.end, start, out_hi, parts_hi, width, grain, eval),
    );
    lo?;
    hi
}

/// `out[p] = sum_k parts[k * out.len() + p]`, summed in stage order.
pub(super) fn sum_parts(parts: &[f64], out: &mut [f64]) {
    let width = out.len();
    out.fill(0.0);
    if width == 0 {
        return;
    }
    for part in parts.chunks_exact(width) {
        for (o, v) in out.iter_mut().zip(part) {
            *o += v;
        }
    }
}
