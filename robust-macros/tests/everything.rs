//! Every feature of the macro in one model that compiles and runs (a plain test: the ui cases
//! of `compile_fail.rs` then only need `cargo check` of the dependencies).
// The bodies write `return` on purpose: the macro must leave a closure's own alone.
#![allow(clippy::needless_return)]

use robust_core::Model;

fn square<D: robust_core::Scalar>(v: D) -> D {
    v * v
}

robust_core::model! {
    /// A documented model.
    #[allow(missing_docs)]
    pub(crate) struct Everything {
        /// Position.
        state p "m" in [-1.0, 1.0],
        state v "m/s" in [f64::NEG_INFINITY, 3],
        control f "N" in [-2.5, -2.5],
        /// Mass.
        param m: f64 = 2 "kg",
        param c = -1e-2,
    }
    dynamics {
        let drag = if v > 0.0 { c * v } else { -c * v };
        let damping = match p > 0.5 {
            true => 1.0 / (1.0 + square(p)),
            false => 0.0 * p,
        };
        // A closure's `return` is the closure's, whatever its length.
        let triple = |s: f64| -> [f64; 3] {
            return [s, 2.0 * s, 1.0 - s];
        };
        let _ = triple(1.0);
        if p > 10.0 {
            return [v, 2.0 * f];
        }
        [v, (f - drag - damping) / m]
    }
}

robust_core::model! {
    /// Free fall: a derivative that is a parameter alone.
    #[allow(missing_docs)]
    pub(crate) struct Falling {
        state h "m",
        state v "m/s",
        param g = 9.81 "m/s^2",
    }
    dynamics {
        let half = g / 2.0;
        let (scale, drag) = (half * 0.0, v * 1e-3);
        if h < 0.0 {
            return [v, g * 0.0];
        }
        match h > 100.0 {
            true => [v, -half],
            false => [v + scale * h + drag, -g],
        }
    }
}

#[test]
fn every_feature_compiles_and_runs() {
    let model = Everything::default();
    let f = model.dynamics(&[0.0, 1.0], &[0.5]);
    assert_eq!(f[0], 1.0);
    assert_eq!(Everything::info().params.len(), 2);
    let falling = Falling::default();
    assert_eq!(falling.dynamics(&[1.0, 0.0], &[]), [0.0, -9.81]);
    assert_eq!(falling.dynamics(&[200.0, 0.0], &[]), [0.0, -4.905]);
    assert_eq!(falling.dynamics(&[-1.0, 0.0], &[]), [0.0, 0.0]);
}
