//! Solve, simulate and plot the paper's pendulum:
//! `cargo run --profile ci -p robust-examples --example simulate_and_plot -- [DIR] [--samples N]
//! [--horizon N] [--seed S] [--saturate]`.
//!
//! Writes `solve.json`, `simulation.json` and the three figures into `DIR` (by default
//! `target/example-output/simulate_and_plot`) and prints the mean final tracking error of the
//! optimised gain `W`, open loop and TVLQR on the same noise draws.

use robust_examples::ExampleError;
use robust_examples::simulate_and_plot::{self, Options};
use std::path::{Path, PathBuf};

fn main() -> Result<(), ExampleError> {
    let mut options = Options::default();
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut dir = root
        .parent()
        .unwrap_or(root)
        .join("target/example-output/simulate_and_plot");
    let mut args = std::env::args().skip(1);
    let number = |flag: &str, value: Option<String>| -> Result<u64, ExampleError> {
        value
            .as_deref()
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| ExampleError::Usage(format!("{flag} needs a non-negative integer")))
    };
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--samples" => options.samples = number("--samples", args.next())? as usize,
            "--horizon" => options.horizon = number("--horizon", args.next())? as usize,
            "--seed" => options.seed = number("--seed", args.next())?,
            "--saturate" => options.saturate = true,
            flag if flag.starts_with("--") => {
                return Err(ExampleError::Usage(format!("unknown option {flag}")));
            }
            path => dir = PathBuf::from(path),
        }
    }
    let outcome = simulate_and_plot::run(&dir, &options)?;
    println!("status       {}", outcome.status);
    println!("objective    {:.10e}", outcome.objective);
    println!(
        "gain W       [{:.6}, {:.6}]",
        outcome.gain[0], outcome.gain[1]
    );
    println!("mean final |dx| over {} samples:", options.samples);
    for (name, e) in ["closed loop W", "open loop", "TVLQR"]
        .iter()
        .zip(outcome.final_error)
    {
        println!("  {name:<14} {e:.4}");
    }
    for file in &outcome.files {
        println!("wrote        {}", file.display());
    }
    Ok(())
}
