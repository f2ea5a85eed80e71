//! Benchmark: the interior-point solver on the 30 Hock-Schittkowski problems of `tier1.tsv`.
//!
//! In: every problem of `robust_tests::hs` from its published start, `Settings::default()`;
//! optionally the number of timed repetitions per problem (first argument, default 20) and
//! `lbfgs` (second argument) to replace the exact Hessian by the L-BFGS approximation, then
//! any solver options as `NAME=VALUE` (e.g. `mu_strategy=adaptive`). Out: a
//! Markdown table on stdout (problem, n, m, status, iterations, objective, median wall time of
//! one solve, time per iteration in microseconds) and the median and mean iteration counts,
//! to set beside IPOPT's (median 10, mean 13.6 on the CUTEst HS problems). Run it optimised:
//! `cargo run -p robust-tests --release --example hs_bench`.

use std::time::Instant;

use robust_core::ipm::{self, HessianApproximation, Settings, Status};
use robust_tests::hs::{constraint_violation, problems};

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let k = values.len();
    if k == 0 {
        f64::NAN
    } else if k % 2 == 1 {
        values[k / 2]
    } else {
        0.5 * (values[k / 2 - 1] + values[k / 2])
    }
}

fn usage() -> ! {
    eprintln!("usage: hs_bench [repetitions > 0] [exact | lbfgs] [NAME=VALUE ...]");
    std::process::exit(2);
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let reps: usize = match args.first() {
        None => 20,
        Some(a) => match a.parse() {
            Ok(r) if r > 0 => r,
            _ => usage(),
        },
    };
    let hessian_approximation = match args.get(1).map(String::as_str) {
        None | Some("exact") => HessianApproximation::Exact,
        Some("lbfgs") => HessianApproximation::LimitedMemory,
        Some(_) => usage(),
    };
    let mut settings = Settings {
        hessian_approximation,
        ..Settings::default()
    };
    for option in args.iter().skip(2) {
        let Some((name, value)) = option.split_once('=') else {
            usage()
        };
        if let Err(e) = settings.set_option(name, value) {
            eprintln!("error: {e}");
            std::process::exit(2);
        }
    }
    println!("Hessian: {hessian_approximation:?}");
    if args.len() > 2 {
        println!("Options: {}", args[2..].join(" "));
    }
    println!();
    println!(
        "| problem | n | m | status | iterations | objective | f* reached | total time (ms) | time / iteration (us) |"
    );
    println!("|---|---:|---:|---|---:|---:|:---:|---:|---:|");
    let mut iterations = Vec::new();
    let mut per_iteration = Vec::new();
    let mut reached = 0;
    for case in problems() {
        let mut times = Vec::with_capacity(reps);
        let mut outcome = None;
        for _ in 0..reps {
            let mut problem = case.problem();
            let start = Instant::now();
            let result = ipm::solve(&mut *problem, &settings);
            times.push(start.elapsed().as_secs_f64());
            outcome = Some((result, problem));
        }
        let seconds = median(&mut times);
        let m = case.m_eq + case.m_ineq;
        match outcome {
            Some((Ok(s), mut problem)) => {
                let violation = constraint_violation(&mut *problem, &s.x).unwrap_or(f64::INFINITY);
                let ok = s.status == Status::Optimal
                    && (s.objective - case.f_star).abs() <= case.objective_tolerance()
                    && violation <= 1e-6;
                reached += usize::from(ok);
                iterations.push(s.iterations as f64);
                let per_iter = seconds * 1e6 / (s.iterations.max(1) as f64);
                per_iteration.push(per_iter);
                println!(
                    "| {} | {} | {} | {:?} | {} | {:.8e} | {} | {:.3} | {:.1} |",
                    case.name(),
                    case.n,
                    m,
                    s.status,
                    s.iterations,
                    s.objective,
                    if ok { "yes" } else { "no" },
                    seconds * 1e3,
                    per_iter
                );
            }
            Some((Err(e), _)) => {
                println!(
                    "| {} | {} | {} | error: {e} | - | - | no | - | - |",
                    case.name(),
                    case.n,
                    m
                );
            }
            None => {}
        }
    }
    let count = iterations.len();
    let mean = iterations.iter().sum::<f64>() / count.max(1) as f64;
    let med = median(&mut iterations);
    println!();
    println!(
        "{reached} of {} problems solved to f*; iterations over {count} finished solves: median {med}, mean {mean:.1} (IPOPT 3.14 on the CUTEst HS problems: median 10, mean 13.6)",
        problems().len()
    );
    println!(
        "times: median wall time of {reps} solves per problem; time per iteration: median {:.1} us over the problems",
        median(&mut per_iteration)
    );
}
