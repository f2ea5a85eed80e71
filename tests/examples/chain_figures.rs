//! Figures: the solver on long chains.
//!
//! In: [`robust_tests::chain::Chain`] at 1,000, 10,000 and 100,000 stages, with the cost on
//! every variable or on the controls only, `Settings::default()`. Out: a Markdown table on
//! stdout (size, status, iterations, factorisations, total, linear-algebra and function
//! seconds, time per iteration), the figures of docs/solver.md. Run it optimised:
//! `cargo run -p robust-tests --profile ci --example chain_figures`.

use robust_core::ipm::{Settings, solve};
use robust_core::nlp::NlpProblem;
use robust_tests::chain::Chain;

fn main() {
    println!(
        "| stages | cost | n | m | status | iterations | factorisations | total (s) | linear algebra (s) | functions (s) | per iteration (ms) |"
    );
    println!("|---:|---|---:|---:|---|---:|---:|---:|---:|---:|---:|");
    let cases = [1_000usize, 10_000, 100_000]
        .into_iter()
        .flat_map(|s| [(s, false), (s, true)]);
    for (stages, controls_only) in cases {
        let mut p = Chain {
            stages,
            controls_only,
        };
        let sol = solve(&mut p, &Settings::default()).unwrap();
        let s = &sol.stats;
        println!(
            "| {stages} | {} | {} | {} | {:?} | {} | {} | {:.2} | {:.2} | {:.3} | {:.1} |",
            if controls_only { "controls" } else { "all" },
            p.num_variables(),
            p.num_constraints(),
            sol.status,
            sol.iterations,
            s.factorizations,
            s.total_seconds,
            s.linear_algebra_seconds,
            s.function_seconds,
            1e3 * s.total_seconds / sol.iterations.max(1) as f64
        );
    }
}
