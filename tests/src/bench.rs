//! Shared helpers of the benchmark examples in `tests/examples/`.

use std::time::Instant;

/// The examples' arguments: the number of timed rounds (first, default 20) and the horizons
/// (second, comma-separated, default `1000,10000,100000`). A bad argument prints `usage` and
/// exits with status 2.
pub fn rounds_and_horizons(usage: &str) -> (usize, Vec<usize>) {
    let fail = || -> ! {
        eprintln!("usage: {usage}");
        std::process::exit(2);
    };
    let mut args = std::env::args().skip(1);
    let rounds = match args.next().map(|s| s.parse::<usize>()) {
        None => 20,
        Some(Ok(r)) if r > 0 => r,
        Some(_) => fail(),
    };
    let horizons = match args.next() {
        None => vec![1000, 10_000, 100_000],
        Some(list) => list
            .split(',')
            .map(|v| v.parse().unwrap_or_else(|_| fail()))
            .collect(),
    };
    (rounds, horizons)
}

/// Runs `f` and keeps its wall seconds in `best` if they are fewer.
pub fn time_min<T>(best: &mut f64, f: impl FnOnce() -> T) -> T {
    let t = Instant::now();
    let v = f();
    *best = best.min(t.elapsed().as_secs_f64());
    v
}
