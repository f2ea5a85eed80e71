//! A new robot in a few lines: `cargo run --profile ci -p robust-examples --example define_robot [N]`.
//!
//! The robot and its scenario are in `examples/src/define_robot.rs`; this prints how the solve
//! ended, the objective, the gain `W` and the largest `d_max,k`.

use robust_examples::{ExampleError, define_robot};

fn main() -> Result<(), ExampleError> {
    let horizon = match std::env::args().nth(1) {
        Some(arg) => arg
            .parse()
            .map_err(|_| ExampleError::Usage(format!("usage: define_robot [N], got `{arg}`")))?,
        None => 40,
    };
    let solution = define_robot::solve(horizon)?;
    println!("status     {:?}", solution.status);
    println!("iterations {}", solution.iterations);
    println!("objective  {:.8e}", solution.objective);
    for (i, row) in solution.gain.row_iter().enumerate() {
        let label = if i == 0 { "gain W" } else { "" };
        let entries: Vec<String> = row.iter().map(|v| format!("{v:9.4}")).collect();
        println!("{label:<10} [{}]", entries.join(", "));
    }
    let worst = solution
        .d_max
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    println!("max d_max  {worst:.6}");
    let last = solution.states.last().copied().unwrap_or_default();
    println!("x_N        {last:.4?}");
    Ok(())
}
