//! Robots defined at run time by expressions against the same robots written with `model!`.
//!
//! In: the pendulum and the cart-pole as `robust_core::expr::ModelSpec`s, the `robust_models`
//! robots, seeded points. Out: their values, Jacobians and second and third derivatives agree to
//! rounding (Euler and RK4), parameter changes reach the compiled expressions, the dispatch
//! picks the sizes, and bad descriptions give their typed errors.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use robust_core::derivatives::{Discretization, Integrator, third_derivatives};
use robust_core::expr::{
    ExprError, ExprModel, ModelSpec, ModelSpecError, Parameter, RuntimeModel, Variable, visit,
};
use robust_core::{Model, ModelVisitor};
use robust_models::{CartPole, Pendulum};

fn pendulum_spec() -> ModelSpec {
    ModelSpec {
        name: "pendulum".into(),
        states: vec![Variable::free("theta"), Variable::free("omega")],
        controls: vec![Variable::free("torque")],
        params: ["m", "l", "b", "g"]
            .iter()
            .zip([1.0, 0.5, 0.1, 9.81])
            .map(|(n, v)| Parameter {
                name: n.to_string(),
                value: v,
            })
            .collect(),
        dynamics: vec![
            "omega".into(),
            "(torque - b*omega - m*g*l*sin(theta)) / (m*l^2)".into(),
        ],
    }
}

/// The cart-pole of `robust_models` written as expressions (same parameter names).
fn cart_pole_spec() -> ModelSpec {
    let info = <CartPole as Model<4, 1>>::info();
    ModelSpec {
        name: "cart-pole".into(),
        states: info.states.iter().map(|v| Variable::free(v.name)).collect(),
        controls: info
            .controls
            .iter()
            .map(|v| Variable::free(v.name))
            .collect(),
        params: info
            .params
            .iter()
            .map(|p| Parameter {
                name: p.name.to_string(),
                value: p.default,
            })
            .collect(),
        dynamics: cart_pole_dynamics(),
    }
}

/// The macro's `let` bindings inlined: `push`, then `thetaddot`, then `xddot`.
fn cart_pole_dynamics() -> Vec<String> {
    let total = "(m_cart + m_pole)";
    let push = format!("((force + m_pole*l*thetadot^2*sin(theta)) / {total})");
    let thetaddot =
        format!("((g*sin(theta) - cos(theta)*{push}) / (l*(4/3 - m_pole*cos(theta)^2/{total})))");
    let xddot = format!("{push} - m_pole*l*{thetaddot}*cos(theta)/{total}");
    vec!["xdot".into(), "thetadot".into(), xddot, thetaddot]
}

fn expr_model<const NX: usize, const NU: usize>(spec: &ModelSpec) -> ExprModel<NX, NU> {
    ExprModel::new(RuntimeModel::new(spec).expect("valid spec")).expect("sizes")
}

fn close(a: f64, b: f64) -> bool {
    (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
}

fn assert_all_close(what: &str, a: &[f64], b: &[f64]) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(close(*x, *y), "{what}[{i}]: {x} vs {y}");
    }
}

/// Every derivative of one step, flattened in a fixed order.
fn flatten<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    disc: &Discretization,
    x: &[f64; NX],
    u: &[f64; NU],
) -> Vec<(&'static str, Vec<f64>)> {
    let t = third_derivatives(model, disc, x, u);
    let s = &t.second;
    let mats = |ms: &[nalgebra::DMatrix<f64>]| ms.iter().flat_map(|m| m.iter().copied()).collect();
    let dyn_ = |m: &dyn Fn() -> Vec<nalgebra::DMatrix<f64>>| mats(&m());
    let to_d = |m: &[f64], r: usize, c: usize| nalgebra::DMatrix::from_column_slice(r, c, m);
    vec![
        ("f(x, u)", model.dynamics(x, u).to_vec()),
        ("F", s.first.f.iter().copied().collect()),
        ("A", s.first.a.iter().copied().collect()),
        ("B", s.first.b.iter().copied().collect()),
        (
            "fxx",
            dyn_(&|| s.fxx.iter().map(|m| to_d(m.as_slice(), NX, NX)).collect()),
        ),
        (
            "fxu",
            dyn_(&|| s.fxu.iter().map(|m| to_d(m.as_slice(), NX, NU)).collect()),
        ),
        (
            "fuu",
            dyn_(&|| s.fuu.iter().map(|m| to_d(m.as_slice(), NU, NU)).collect()),
        ),
        (
            "fxxx",
            dyn_(&|| {
                t.fxxx
                    .iter()
                    .flatten()
                    .map(|m| to_d(m.as_slice(), NX, NX))
                    .collect()
            }),
        ),
        (
            "fxxu",
            dyn_(&|| {
                t.fxxu
                    .iter()
                    .flatten()
                    .map(|m| to_d(m.as_slice(), NX, NX))
                    .collect()
            }),
        ),
        (
            "fxuu",
            dyn_(&|| {
                t.fxuu
                    .iter()
                    .flatten()
                    .map(|m| to_d(m.as_slice(), NX, NU))
                    .collect()
            }),
        ),
        (
            "fuuu",
            dyn_(&|| {
                t.fuuu
                    .iter()
                    .flatten()
                    .map(|m| to_d(m.as_slice(), NU, NU))
                    .collect()
            }),
        ),
    ]
}

fn compare<A, B, const NX: usize, const NU: usize>(expr: &A, reference: &B, seed: u64)
where
    A: Model<NX, NU>,
    B: Model<NX, NU>,
{
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    for integrator in [Integrator::Euler, Integrator::Rk4] {
        let disc = Discretization::new(integrator, 0.05).expect("dt");
        for _ in 0..8 {
            let x: [f64; NX] = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
            let u: [f64; NU] = std::array::from_fn(|_| rng.random_range(-2.0..2.0));
            let a = flatten(expr, &disc, &x, &u);
            let b = flatten(reference, &disc, &x, &u);
            for ((what, va), (_, vb)) in a.iter().zip(&b) {
                assert!(!va.is_empty() || NU == 0, "{what}");
                assert_all_close(&format!("{integrator:?} {what} at {x:?}, {u:?}"), va, vb);
            }
        }
    }
}

#[test]
fn pendulum_derivatives_match_the_macro_robot() {
    compare(
        &expr_model::<2, 1>(&pendulum_spec()),
        &Pendulum::default(),
        1,
    );
}

#[test]
fn cart_pole_derivatives_match_the_macro_robot() {
    compare(
        &expr_model::<4, 1>(&cart_pole_spec()),
        &CartPole::default(),
        2,
    );
}

#[test]
fn parameters_reach_the_compiled_expressions() {
    let mut expr = expr_model::<2, 1>(&pendulum_spec());
    let mut reference = Pendulum::default();
    expr.set_param("m", 1.3).expect("known");
    reference.set_param("m", 1.3).expect("known");
    assert_eq!(expr.params(), reference.params());
    compare(&expr, &reference, 3);
    assert!(expr.set_param("mass", 1.0).is_err());
    assert!(expr.set_param("m", f64::NAN).is_err());
    let info = expr.model_info();
    assert_eq!(info.states[1].name, "omega");
    assert_eq!(info.params[3].default, 9.81);
}

struct Sizes;

impl ModelVisitor for Sizes {
    type Output = (usize, usize, &'static str);
    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Self::Output {
        (NX, NU, model.model_info().name)
    }
}

#[test]
fn dispatch_picks_the_sizes_or_names_the_supported_ones() {
    let model = RuntimeModel::new(&cart_pole_spec()).expect("valid");
    assert_eq!(visit(model, Sizes), Ok((4, 1, "cart-pole")));
    let mut spec = pendulum_spec();
    spec.states = (0..9).map(|i| Variable::free(&format!("x{i}"))).collect();
    spec.dynamics = (0..9).map(|i| format!("x{i}")).collect();
    let e = visit(RuntimeModel::new(&spec).expect("valid"), Sizes).unwrap_err();
    assert!(matches!(
        e,
        ModelSpecError::UnsupportedSize { nx: 9, nu: 1 }
    ));
    assert!(e.to_string().contains("(2, 1)"), "{e}");
}

#[test]
fn bad_descriptions_give_typed_errors() {
    let err = |f: &dyn Fn(&mut ModelSpec)| {
        let mut spec = pendulum_spec();
        f(&mut spec);
        RuntimeModel::new(&spec).unwrap_err()
    };
    assert_eq!(
        err(&|s| s.dynamics.pop().map(drop).unwrap_or(())),
        ModelSpecError::DynamicsCount {
            expected: 2,
            found: 1
        }
    );
    assert_eq!(
        err(&|s| s.controls[0] = Variable::bounded("torque", 1.0, -1.0)),
        ModelSpecError::CrossedBounds {
            name: "torque".into(),
            lower: 1.0,
            upper: -1.0
        }
    );
    assert_eq!(
        err(&|s| s.params[0].name = "omega".into()),
        ModelSpecError::DuplicateName("omega".into())
    );
    assert_eq!(
        err(&|s| s.states[0].name = "sin".into()),
        ModelSpecError::InvalidName("sin".into())
    );
    assert_eq!(
        err(&|s| s.params[1].value = f64::INFINITY),
        ModelSpecError::NonFiniteParameter {
            name: "l".into(),
            value: f64::INFINITY
        }
    );
    assert_eq!(err(&|s| s.states.clear()), ModelSpecError::NoStates);
    let ModelSpecError::Expression(e) = err(&|s| s.dynamics[1] = "omega * mass".into()) else {
        panic!("an expression error");
    };
    assert_eq!(e.what, "dynamics[1]");
    assert!(
        matches!(e.source, ExprError::UnknownName { column: 9, .. }),
        "{e}"
    );
    let ModelSpecError::Expression(e) = err(&|s| s.dynamics[0] = "omega )".into()) else {
        panic!("an expression error");
    };
    assert_eq!(
        e.to_string(),
        "dynamics[0] `omega )`: column 7: unexpected `)`, expected an operator or the end of the expression"
    );
}
