//! The transcription's offer of a stage-structured KKT factorisation.
//!
//! In: the [`Layout`] of a program with `NX` states and `NU` controls per stage. Out: a
//! [`StructuredKkt`]: the role of every variable and constraint row (which stage, which
//! entry, the dynamics rows, the rows of one stage, the border `W`) and a
//! [`StageLdlt<NX, NU>`](crate::linalg::StageLdlt) built with those compile-time sizes; or
//! why the layout has a form the stage factorisation does not cover yet (the solver's log
//! shows it, and the band backend factors).

use super::layout::Layout;
use super::scenario::RobustForm;
use crate::linalg::{LinsolveError, StageLdlt, StageRole, StructuredKkt};

/// The stage factorisation of `lay`'s KKT matrix, or why there is none.
pub(super) fn offer<const NX: usize, const NU: usize>(
    lay: &Layout,
) -> Result<StructuredKkt, LinsolveError> {
    if lay.stage_gains {
        return Err(refusal("a gain K_k per stage"));
    }
    let (variables, rows) = roles::<NX, NU>(lay)?;
    let factorization = Box::new(StageLdlt::<NX, NU>::new(lay.horizon, lay.n - lay.w0));
    Ok(StructuredKkt {
        variables,
        rows,
        factorization,
    })
}

fn refusal(why: &str) -> LinsolveError {
    LinsolveError::NoStageStructure(why.to_string())
}

/// The roles of `lay`'s variables and constraint rows (per-stage gains `K_k` are
/// [`StageRole::Other`], for a program that replaces them), or why the layout has none.
pub(super) fn roles<const NX: usize, const NU: usize>(
    lay: &Layout,
) -> Result<(Vec<StageRole>, Vec<StageRole>), LinsolveError> {
    match lay.form {
        RobustForm::Propagated => return Err(refusal("the propagated form's E_k blocks")),
        RobustForm::Epigraph => return Err(refusal("the epigraph slacks")),
        _ => {}
    }
    if !lay.margin.is_empty() {
        return Err(refusal("the input-margin rows"));
    }
    let n_st = lay.horizon;
    let mut variables = vec![StageRole::Other; lay.n];
    for k in 0..=n_st {
        let x = lay.state_index(k);
        for i in 0..NX {
            variables[x + i] = StageRole::State { stage: k, i };
        }
        if k < n_st {
            let u = lay.control_index(k);
            for i in 0..NU {
                variables[u + i] = StageRole::Control { stage: k, i };
            }
        }
    }
    for i in 0..lay.n - lay.w0 {
        variables[lay.w0 + i] = StageRole::Border { i };
    }
    // The initial rows (x_0 = x_init) belong to stage 0, the terminal ones to stage N; each
    // stage's rows are its dynamics first, then its path and robust rows.
    let mut rows = vec![StageRole::StageRow { stage: 0 }; lay.m];
    for k in 0..n_st {
        let end = lay.row[k + 1];
        for (q, role) in rows[lay.row[k]..end].iter_mut().enumerate() {
            *role = if q < NX {
                StageRole::Dynamics { stage: k, i: q }
            } else {
                StageRole::StageRow { stage: k }
            };
        }
    }
    for role in &mut rows[lay.row[n_st]..] {
        *role = StageRole::StageRow { stage: n_st };
    }
    Ok((variables, rows))
}
