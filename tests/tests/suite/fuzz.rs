//! Fuzzing of scenario parsing and problem construction: whatever the text, no panic.
//!
//! In: arbitrary bytes, and text assembled from the scenario's own keys with hostile values
//! (NaN, infinities, negative, zero and huge numbers, arrays of every length, wrong types).
//! Out: `toml::from_str` into a [`Scenario`], then `validate` for every registered model's
//! sizes, then (for a registered model) `resolve`, [`TrajectoryProblem`] construction, every
//! NLP callback at the starting point and a few solver iterations: each step returns a value
//! or a typed error with a message, and nothing panics.

use proptest::prelude::*;
use proptest::test_runner::{Config, FileFailurePersistence, RngAlgorithm, RngSeed};
use robust_core::ipm::{self, Settings};
use robust_core::nlp::NlpProblem;
use robust_core::transcription::{Scenario, TrajectoryProblem};
use robust_core::{Model, ModelVisitor};

fn config(cases: u32) -> Config {
    Config {
        cases,
        rng_algorithm: RngAlgorithm::ChaCha,
        rng_seed: RngSeed::Fixed(2020),
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(
            "proptest-regressions/fuzz.txt",
        ))),
        ..Config::default()
    }
}

/// Builds the problem of a parsed scenario for one model and exercises it.
struct Exercise<'a>(&'a Scenario);

/// Horizons up to this are built and evaluated (longer ones are only validated and resolved,
/// which is where their sizes are checked).
const BUILD_HORIZON: usize = 40;

impl ModelVisitor for Exercise<'_> {
    type Output = Result<(), TestCaseError>;

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Self::Output {
        let resolved = match self.0.resolve::<NX, NU>(M::info()) {
            Ok(r) => r,
            Err(e) => {
                prop_assert!(!e.to_string().is_empty());
                return Ok(());
            }
        };
        if resolved.horizon > BUILD_HORIZON {
            return Ok(());
        }
        let mut p = TrajectoryProblem::new(model, resolved);
        let (n, m) = (p.num_variables(), p.num_constraints());
        let (mut xl, mut xu) = (vec![0.0; n], vec![0.0; n]);
        p.variable_bounds(&mut xl, &mut xu);
        prop_assert!(xl.iter().zip(&xu).all(|(l, u)| l <= u));
        let (mut cl, mut cu) = (vec![0.0; m], vec![0.0; m]);
        p.constraint_bounds(&mut cl, &mut cu);
        let mut x = vec![0.0; n];
        p.initial_point(&mut x);
        let jac = p.jacobian_structure();
        prop_assert!(jac.iter().all(|&(r, c)| r < m && c < n));
        let hess = p.hessian_structure();
        prop_assert!(hess.iter().all(|&(r, c)| c <= r && r < n));
        // Each callback returns a value or an evaluation error; neither may panic.
        let _ = p.objective(&x);
        let _ = p.gradient(&x, &mut vec![0.0; n]);
        let _ = p.constraints(&x, &mut vec![0.0; m]);
        let _ = p.jacobian_values(&x, &mut vec![0.0; jac.len()]);
        let _ = p.hessian_values(&x, 1.0, &vec![1.0; m], &mut vec![0.0; hess.len()]);
        // A few iterations: whatever the status, the iterate comes back with the right size.
        let settings = Settings {
            max_iter: 3,
            ..Settings::default()
        };
        match ipm::solve(&mut p, &settings) {
            Ok(s) => prop_assert_eq!(s.x.len(), n),
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
        Ok(())
    }
}

/// Parses `text`; a scenario that parses is validated for every registered model's sizes and
/// exercised on the model `model` of the registry.
fn exercise(text: &str, model: usize) -> Result<(), TestCaseError> {
    let scenario: Scenario = match toml::from_str(text) {
        Ok(s) => s,
        Err(e) => {
            prop_assert!(!e.message().is_empty());
            return Ok(());
        }
    };
    let all = robust_models::all();
    for entry in all {
        let _ = scenario.validate(entry.nx, entry.nu);
    }
    let entry = &all[model % all.len()];
    robust_models::visit(entry.name, Exercise(&scenario))
        .map_err(|e| TestCaseError::fail(e.to_string()))?
}

// ---------------------------------------------------------------- scenario-shaped text

/// Numbers that break naive code.
fn number() -> impl Strategy<Value = String> {
    prop_oneof![
        Just("nan".to_string()),
        Just("inf".to_string()),
        Just("-inf".to_string()),
        Just("0.0".to_string()),
        Just("-0.0".to_string()),
        Just("1e308".to_string()),
        Just("-1e-320".to_string()),
        (-5.0f64..5.0).prop_map(|v| format!("{v:?}")),
        (-3i64..60).prop_map(|v| v.to_string()),
        Just("1000000000000".to_string()),
        Just("18446744073709551615".to_string()),
    ]
}

fn vector() -> BoxedStrategy<String> {
    proptest::collection::vec(number(), 0..7)
        .prop_map(|v| format!("[{}]", v.join(", ")))
        .boxed()
}

fn matrix() -> BoxedStrategy<String> {
    proptest::collection::vec(vector(), 0..5)
        .prop_map(|rows| format!("[{}]", rows.join(", ")))
        .boxed()
}

fn word(words: &'static [&'static str]) -> BoxedStrategy<String> {
    prop::sample::select(words)
        .prop_map(|w| format!("\"{w}\""))
        .boxed()
}

/// A value for `key`: mostly of the right type (so that validation is reached) with hostile
/// contents, sometimes of any type.
fn value_for(key: &'static str) -> BoxedStrategy<String> {
    let typed = match key {
        "horizon" => prop_oneof![
            (0usize..60).prop_map(|v| v.to_string()),
            Just("1000000000000".to_string()),
            Just("-1".to_string()),
        ]
        .boxed(),
        "dt" | "alpha" | "eigengap_tol" | "margin" | "smoothing" => number().boxed(),
        "integrator" => word(&["euler", "rk4", "midpoint"]),
        "hessian" => word(&["exact", "gauss_newton", "residual_gauss_newton", "newton"]),
        "form" => word(&["objective", "constraint", "epigraph", "off", "both"]),
        "trajectory" => word(&["zeros", "linear", "random"]),
        "kind" => word(&["uniform", "gaussian", "none", "cauchy"]),
        "terminal_constraint" => any::<bool>().prop_map(|b| b.to_string()).boxed(),
        "stages" => (0usize..30, 0usize..40)
            .prop_map(|(a, b)| format!("[{a}, {b}]"))
            .boxed(),
        "eps" => prop_oneof![number(), vector()].boxed(),
        "S" | "P" | "Q" | "R" | "Q_N" => prop_oneof![vector(), matrix()].boxed(),
        "S_stages" => proptest::collection::vec(vector(), 0..30)
            .prop_map(|rows| format!("[{}]", rows.join(", ")))
            .boxed(),
        "gain" | "states" | "controls" => matrix(),
        _ => vector(),
    };
    prop_oneof![
        9 => typed,
        1 => prop_oneof![number(), vector(), matrix(), Just("\"x\"".to_string())],
    ]
    .boxed()
}

/// Keys the base file does not set, then the ones it does.
const TOP: &[&str] = &[
    "integrator",
    "terminal_constraint",
    "hessian",
    "horizon",
    "dt",
    "x0",
    "goal",
];
const SECTIONS: &[(&str, &[&str])] = &[
    ("cost", &["Q", "R", "Q_N"]),
    (
        "bounds",
        &[
            "control_lower",
            "control_upper",
            "state_lower",
            "state_upper",
        ],
    ),
    (
        "robust",
        &[
            "form",
            "alpha",
            "S",
            "S_stages",
            "P",
            "eps",
            "stages",
            "eigengap_tol",
            "margin",
            "smoothing",
        ],
    ),
    ("initial_guess", &["trajectory", "gain"]),
    ("initial_guess.trajectory.given", &["states", "controls"]),
    ("noise", &["kind", "half_width", "variance"]),
];

/// `key = value` for a key drawn from `keys`.
fn line(keys: &'static [&'static str]) -> BoxedStrategy<String> {
    prop::sample::select(keys)
        .prop_flat_map(|k| value_for(k).prop_map(move |v| format!("{k} = {v}\n")))
        .boxed()
}

/// A scenario file: usually the required keys with sane values (so that validation, not
/// parsing, is reached), then keys of the scenario's sections with hostile values.
fn scenario_text() -> impl Strategy<Value = String> {
    let sections = proptest::collection::vec(
        (0..SECTIONS.len()).prop_flat_map(|s| {
            proptest::collection::vec(line(SECTIONS[s].1), 1..4).prop_map(move |l| (s, l))
        }),
        0..4,
    );
    (
        prop::bool::weighted(0.9),
        1usize..25,
        prop::sample::select(vec![1usize, 2, 4, 6]),
        proptest::collection::vec(line(&TOP[..3]), 0..2),
        proptest::collection::vec(line(TOP), 0..4),
        sections,
    )
        .prop_map(|(base, n, nx, extra, top, sections)| {
            let mut text = String::new();
            if base {
                let zeros = vec!["0.0"; nx].join(", ");
                let ones = vec!["1.0"; nx].join(", ");
                text += &format!("horizon = {n}\ndt = 0.05\nx0 = [{zeros}]\ngoal = [{ones}]\n");
                // Only keys the base does not set, so that most files parse.
                extra.iter().for_each(|l| text += l);
            } else {
                top.iter().for_each(|l| text += l);
            }
            let mut seen = Vec::new();
            for (s, lines) in sections {
                if seen.contains(&s) {
                    continue;
                }
                seen.push(s);
                text += &format!("[{}]\n", SECTIONS[s].0);
                lines.iter().for_each(|l| text += l);
            }
            text
        })
}

proptest! {
    #![proptest_config(config(2048))]

    #[test]
    fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..400), model in 0usize..6) {
        exercise(&String::from_utf8_lossy(&bytes), model)?;
    }

    #[test]
    fn scenario_shaped_text_never_panics(text in scenario_text(), model in 0usize..6) {
        exercise(&text, model)?;
    }
}

/// The generator reaches past parsing: a share of its files parse, and some of those pass
/// validation and are built and solved (a harness that only ever hit parse errors would test
/// nothing).
#[test]
fn scenario_shaped_text_reaches_validation_and_construction() {
    use proptest::strategy::ValueTree;
    use proptest::test_runner::TestRunner;
    let mut runner = TestRunner::new(config(1));
    let strategy = scenario_text();
    let (mut parsed, mut valid) = (0, 0);
    for _ in 0..400 {
        let text = strategy.new_tree(&mut runner).unwrap().current();
        if let Ok(s) = toml::from_str::<Scenario>(&text) {
            parsed += 1;
            if robust_models::all()
                .iter()
                .any(|e| s.validate(e.nx, e.nu).is_ok())
            {
                valid += 1;
            }
        }
    }
    eprintln!("{parsed} of 400 parsed, {valid} valid for some model");
    assert!(parsed >= 100, "only {parsed} of 400 parsed");
    assert!(valid >= 20, "only {valid} of 400 were valid for some model");
}
