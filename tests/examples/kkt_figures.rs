//! Figures: the KKT system on synthetic trajectory patterns, for each faer variant.
//!
//! In: the pattern of a trajectory problem with 4 states, 1 control and a 4-entry shared gain
//! at several lengths ([`robust_tests::kkt::trajectory_pattern`]), with deterministic values.
//! Out: a Markdown table on stdout (dimension, fill, analysis, assembly, factorisation, a
//! solve with one refinement step, residual), the numbers of docs/decisions/linear-solver.md.
//! Run it optimised: `cargo run -p robust-tests --profile ci --example kkt_figures`.

use robust_core::ipm::kkt::{KktOptions, KktShape, KktSystem, KktValues, Refinement};
use robust_core::linalg::Variant;
use robust_tests::kkt::trajectory_pattern;

fn main() {
    use std::time::Instant;
    println!(
        "| stages | variant | dim | nnz(KKT) | nnz(L) | fill | analyse (s) | assemble (ms) | factor (ms) | solve+1 refinement (ms) | residual |"
    );
    println!("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    let cases = [1_000usize, 10_000, 100_000]
        .into_iter()
        .flat_map(|s| [(s, Variant::Simplicial), (s, Variant::Supernodal)]);
    for (stages, variant) in cases {
        let (n, m, hess, jac) = trajectory_pattern(stages);
        let t = Instant::now();
        let mut k = KktSystem::new(
            &KktShape {
                n,
                m,
                hessian: &hess,
                jacobian: &jac,
                low_rank: 0,
            },
            &KktOptions {
                variant,
                ..KktOptions::default()
            },
        )
        .unwrap();
        let analyse = t.elapsed().as_secs_f64();
        // Deterministic values: a diagonally dominant Hessian, a unit-lower defect Jacobian.
        let hv: Vec<f64> = hess
            .iter()
            .map(|&(r, c)| {
                if r == c {
                    4.0
                } else {
                    0.01 * ((r + 3 * c) % 7) as f64 - 0.03
                }
            })
            .collect();
        let jv: Vec<f64> = jac
            .iter()
            .enumerate()
            .map(|(i, _)| 0.1 * ((i % 11) as f64 - 5.0))
            .collect();
        let diag = vec![1.0; n];
        let t = Instant::now();
        k.assemble(&KktValues {
            hessian: &hv,
            diagonal: &diag,
            jacobian: &jv,
            delta_w: 0.0,
            delta_c: 1e-8,
            low_rank: None,
        })
        .unwrap();
        let assemble = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let inertia = k.factor().unwrap();
        let factor = t.elapsed().as_secs_f64();
        assert_eq!(inertia, k.expected_inertia());
        let mut rhs: Vec<f64> = (0..n + m).map(|i| ((i % 13) as f64 - 6.0) / 6.0).collect();
        let t = Instant::now();
        let rep = k
            .solve(
                &mut rhs,
                Refinement {
                    min_steps: 1,
                    max_steps: 1,
                    residual_ratio_max: 1e-10,
                },
            )
            .unwrap();
        let solve = t.elapsed().as_secs_f64();
        let (nnz, lnz) = k.fill();
        println!(
            "| {stages} | {variant:?} | {} | {nnz} | {lnz} | {:.2} | {analyse:.3} | {:.1} | {:.1} | {:.1} | {:.1e} |",
            n + m,
            lnz as f64 / nnz as f64,
            assemble * 1e3,
            factor * 1e3,
            solve * 1e3,
            rep.residual_ratio
        );
    }
}
