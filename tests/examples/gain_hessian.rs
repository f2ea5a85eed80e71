//! Benchmark: the curvature of a policy class's gain, `robust_core::policy::gain_hessian`.
//!
//! In: the `mlp:4` network on the pendulum's sizes (2 states, 1 control, 24 parameters) at 100
//! nominal states, fixed weights `c`. Out: for the network's closed form and for the
//! dual-number path every class has (`gain_hessian_by_duals`), the fastest of 30 rounds in
//! microseconds per call (one call per stage and Hessian evaluation of a policy solve) and a
//! checksum of the Hessians that changes with any change of their bits beyond rounding. Run it
//! optimised: `cargo run -p robust-tests --release --example gain_hessian`.
use robust_core::nalgebra::{DMatrix, SMatrix};
use robust_core::policy::{Mlp, PolicyClass, gain_hessian, gain_hessian_by_duals};
use std::time::Instant;

type Hessian = fn(&Mlp, &[f64], &[f64], &[f64; 2], &SMatrix<f64, 1, 2>) -> DMatrix<f64>;

fn main() {
    let class = Mlp::new(4).unwrap();
    let n = <Mlp as PolicyClass<2, 1>>::shared_params(&class);
    let theta: Vec<f64> = (0..n).map(|i| 0.3 * ((i as f64) * 0.7).sin()).collect();
    let c = SMatrix::<f64, 1, 2>::new(0.7, -1.3);
    let paths: [(&str, Hessian); 2] = [
        ("closed form", gain_hessian::<Mlp, 2, 1>),
        ("dual numbers", gain_hessian_by_duals::<Mlp, 2, 1>),
    ];
    for (name, hessian) in paths {
        let mut best = f64::INFINITY;
        let mut sum = 0.0;
        for r in 0..30 {
            let t = Instant::now();
            for k in 0..100 {
                let x = [0.01 * k as f64 + 0.001 * r as f64, -0.3];
                let h = hessian(&class, &theta, &[], &x, &c);
                sum += h[(3, 2)];
            }
            best = best.min(t.elapsed().as_secs_f64() / 100.0);
        }
        println!(
            "gain_hessian mlp:4, {name}: {:.2} us per call (checksum {sum:.12e})",
            best * 1e6
        );
    }
}
