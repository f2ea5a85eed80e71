//! Policy classes: the linearisation and its derivatives against central differences, the
//! contract `pi(0) = 0`, bad parameters, and solves and simulations with every class.

use nalgebra::{DMatrix, SMatrix};
use robust_core::policy::{
    Builtin, ConstantGain, Mlp, ParametricPolicy, PolicyClass, PolicyError, ScheduleFeatures,
    Scheduled, TimeVaryingGain, check_origin, gain, gain_hessian, gain_jacobian,
};

/// Deterministic "random" numbers in [-1, 1].
fn numbers(n: usize, seed: u64) -> Vec<f64> {
    let mut s = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    (0..n)
        .map(|_| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
        })
        .collect()
}

fn classes() -> Vec<Builtin> {
    vec![
        Builtin::Constant,
        Builtin::TimeVarying,
        Builtin::Mlp(Mlp::new(3).expect("mlp")),
        Builtin::Scheduled(Scheduled {
            features: ScheduleFeatures::Affine,
        }),
        Builtin::Scheduled(Scheduled {
            features: ScheduleFeatures::Trig,
        }),
    ]
}

/// `y = (x, theta_k, theta)` split back into its parts.
fn split(y: &[f64], ntk: usize) -> ([f64; 2], Vec<f64>, Vec<f64>) {
    ([y[0], y[1]], y[2..2 + ntk].to_vec(), y[2 + ntk..].to_vec())
}

fn point(class: &Builtin, seed: u64) -> Vec<f64> {
    let ny =
        2 + PolicyClass::<2, 1>::stage_params(class) + PolicyClass::<2, 1>::shared_params(class);
    numbers(ny, seed)
}

#[test]
fn gain_jacobian_matches_central_differences() {
    for class in classes() {
        let ntk = PolicyClass::<2, 1>::stage_params(&class);
        let y = point(&class, 3);
        let (x, tk, th) = split(&y, ntk);
        let (k, jac) = gain_jacobian::<_, 2, 1>(&class, &th, &tk, &x);
        assert!((k - gain::<_, 2, 1>(&class, &th, &tk, &x)).amax() < 1e-14);
        for j in 0..y.len() {
            let h = 1e-6;
            let (mut yp, mut ym) = (y.clone(), y.clone());
            yp[j] += h;
            ym[j] -= h;
            let (xp, tkp, thp) = split(&yp, ntk);
            let (xm, tkm, thm) = split(&ym, ntk);
            let fd = (gain::<_, 2, 1>(&class, &thp, &tkp, &xp)
                - gain::<_, 2, 1>(&class, &thm, &tkm, &xm))
                / (2.0 * h);
            for q in 0..2 {
                let err = (jac[(q, j)] - fd[q]).abs();
                assert!(
                    err < 1e-8 * (1.0 + fd[q].abs()),
                    "{}: dK_{q}/dy_{j} = {} vs {}",
                    PolicyClass::<2, 1>::name(&class),
                    jac[(q, j)],
                    fd[q]
                );
            }
        }
    }
}

#[test]
fn gain_hessian_matches_central_differences_of_the_jacobian() {
    for class in classes() {
        let ntk = PolicyClass::<2, 1>::stage_params(&class);
        let y = point(&class, 7);
        let (x, tk, th) = split(&y, ntk);
        let c = SMatrix::<f64, 1, 2>::new(0.7, -1.3);
        let hess = gain_hessian::<_, 2, 1>(&class, &th, &tk, &x, &c);
        let contracted = |y: &[f64]| -> DMatrix<f64> {
            let (x, tk, th) = split(y, ntk);
            let (_, j) = gain_jacobian::<_, 2, 1>(&class, &th, &tk, &x);
            // sum_q c_q dK_q/dy as a row.
            DMatrix::from_fn(1, y.len(), |_, col| c[0] * j[(0, col)] + c[1] * j[(1, col)])
        };
        for i in 0..y.len() {
            let h = 1e-6;
            let (mut yp, mut ym) = (y.clone(), y.clone());
            yp[i] += h;
            ym[i] -= h;
            let fd = (contracted(&yp) - contracted(&ym)) / (2.0 * h);
            for j in 0..y.len() {
                let err = (hess[(j, i)] - fd[(0, j)]).abs();
                assert!(
                    err < 1e-7 * (1.0 + fd[(0, j)].abs()),
                    "{}: H[{j},{i}] = {} vs {}",
                    PolicyClass::<2, 1>::name(&class),
                    hess[(j, i)],
                    fd[(0, j)]
                );
            }
        }
        assert!((&hess - hess.transpose()).amax() < 1e-12);
    }
}

#[test]
fn every_builtin_vanishes_at_the_origin() {
    for class in classes() {
        for seed in 0..5 {
            let ntk = PolicyClass::<2, 1>::stage_params(&class);
            let y = point(&class, 11 + seed);
            let (x, tk, th) = split(&y, ntk);
            let du: [f64; 1] = class.feedback(&th, &tk, &x, &[0.0; 2]);
            assert_eq!(du, [0.0], "{}", PolicyClass::<2, 1>::name(&class));
            check_origin::<_, 2, 1>(&class, &th, &tk, &x, 0).expect("contract");
            // ... and is not identically zero away from it.
            let du: [f64; 1] = class.feedback(&th, &tk, &x, &[0.3, -0.2]);
            assert!(du[0] != 0.0);
        }
    }
}

#[test]
fn initial_parameters_reproduce_the_starting_gain() {
    let w = SMatrix::<f64, 1, 2>::new(-2.0, -0.5);
    for class in classes() {
        let (th, tk) = class.initial_params(&w);
        let k = gain::<_, 2, 1>(&class, &th, &tk, &[0.0, 0.0]);
        assert!(
            (k - w).amax() < 1e-12,
            "{}: {k} vs {w}",
            PolicyClass::<2, 1>::name(&class)
        );
    }
}

#[test]
fn names_round_trip_and_bad_names_are_typed_errors() {
    for class in classes() {
        let name = PolicyClass::<2, 1>::name(&class);
        assert_eq!(name.parse::<Builtin>().expect("parse"), class);
    }
    for bad in ["", "mlp", "mlp:0", "mlp:x", "linear", "scheduled:poly"] {
        assert!(
            matches!(bad.parse::<Builtin>(), Err(PolicyError::InvalidClass(_))),
            "{bad}"
        );
    }
}

type Pol = ParametricPolicy<2, 1>;

/// A user class that breaks the contract: `pi = theta + W dx`.
struct Offset;

impl PolicyClass<2, 1> for Offset {
    fn name(&self) -> String {
        "offset".into()
    }
    fn shared_params(&self) -> usize {
        3
    }
    fn feedback<D: robust_core::Scalar>(
        &self,
        theta: &[D],
        _theta_k: &[D],
        _nominal: &[D; 2],
        dx: &[D; 2],
    ) -> [D; 1] {
        [theta[0] + theta[1] * dx[0] + theta[2] * dx[1]]
    }
    fn initial_params(&self, w: &SMatrix<f64, 1, 2>) -> (Vec<f64>, Vec<f64>) {
        (vec![0.0, w[0], w[1]], Vec::new())
    }
}

#[test]
fn bad_parameters_are_typed_errors() {
    let nominal = vec![[0.0, 0.0]; 4];
    // Wrong shared count.
    let e = Pol::new(ConstantGain, vec![1.0], Vec::new(), nominal.clone());
    assert!(matches!(
        e,
        Err(PolicyError::ParamCount {
            expected: 2,
            got: 1,
            ..
        })
    ));
    // NaN parameter.
    let e = Pol::new(
        ConstantGain,
        vec![1.0, f64::NAN],
        Vec::new(),
        nominal.clone(),
    );
    assert!(matches!(e, Err(PolicyError::NonFinite { index: 1, .. })));
    // Time-varying with the wrong number of stages, and with a short stage set.
    let e = Pol::new(
        TimeVaryingGain,
        Vec::new(),
        vec![vec![0.0, 0.0]; 2],
        nominal.clone(),
    );
    assert!(matches!(
        e,
        Err(PolicyError::ParamCount {
            expected: 3,
            got: 2,
            ..
        })
    ));
    let e = Pol::new(
        TimeVaryingGain,
        Vec::new(),
        vec![vec![0.0, 0.0], vec![0.0], vec![0.0, 0.0]],
        nominal.clone(),
    );
    assert!(matches!(e, Err(PolicyError::ParamCount { got: 1, .. })));
    // A feedback that does not vanish at dx = 0.
    let e = Pol::new(Offset, vec![0.5, 1.0, 1.0], Vec::new(), nominal.clone());
    assert!(matches!(
        e,
        Err(PolicyError::NonZeroAtOrigin { stage: 0, .. })
    ));
    // NaN nominal state.
    let mut bad = nominal;
    bad[2][1] = f64::NAN;
    let e = Pol::new(ConstantGain, vec![1.0, 2.0], Vec::new(), bad);
    assert!(matches!(e, Err(PolicyError::NonFinite { index: 2, .. })));
}
