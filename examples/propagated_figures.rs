//! The figures of `docs/propagated.md` from six `robust simulate --json` reports:
//! `cargo run --profile ci -p robust-examples --example propagated_figures -- REPORTS [OUT]`.
//!
//! `REPORTS` holds `objective.json`, `propagated.json`, `margin.json` and their `-saturated`
//! twins (docs/propagated.md gives the commands); the figures go to `OUT` (default `REPORTS`).
//! Prints the final mean `|dtheta_N|` of each policy.

use robust_examples::ExampleError;
use robust_examples::propagated_figures::Comparison;
use std::path::PathBuf;

fn main() -> Result<(), ExampleError> {
    let mut args = std::env::args().skip(1);
    let reports = args.next().map(PathBuf::from).ok_or_else(|| {
        ExampleError::Usage("usage: propagated_figures REPORTS_DIR [OUT_DIR]".into())
    })?;
    let out = args
        .next()
        .map(PathBuf::from)
        .unwrap_or_else(|| reports.clone());
    let comparison = Comparison::read(&reports)?;
    let (free, saturated) = comparison.final_errors();
    println!("{:<18} {:>12} {:>12}", "policy", "free", "saturated");
    for ((label, f), s) in comparison.labels.iter().zip(free).zip(saturated) {
        println!("{label:<18} {f:>12.3} {s:>12.3}");
    }
    for file in comparison.write_figures(&out)? {
        println!("wrote {}", file.display());
    }
    Ok(())
}
