//! The stage-structured KKT factorisation against faer and the band on the transcription's
//! own KKT matrices, and in whole solves.
//!
//! In: KKT matrices of real transcriptions (the pendulum's robust forms the stage
//! factorisation covers, with a path constraint and its slacks; the cart-pole) at random
//! points with barrier diagonals and regularisations of the sizes the solver uses, some with
//! indefinite Hessian blocks; every registered model's default scenario. Out: the same inertia
//! as faer's, refined solutions equal to faer's, and solves with the same status and optimum as
//! the band backend's; the forms it does not cover go to the band with the reason in the log.

use robust_core::ipm::kkt::{KktOptions, KktSystem, KktValues, Refinement};
use robust_core::ipm::{Observer, Settings, Status};
use robust_core::linalg::{
    AUTO_STRUCTURED_MAX_DIM, LinearSolver, LinsolveError, StageFactorization, StageLdlt, StageRole,
    StructuredKkt,
};
use robust_core::nlp::NlpProblem;
use robust_core::transcription::{RobustForm, solve_trajectory};
use robust_core::{Model, ModelVisitor};
use robust_tests::kkt::{Ellipse, RealKkt, real_kkt};

/// The roles of [`real_kkt`]'s layout: the variables, one slack per inequality row in row
/// order, the rows.
fn roles<P: NlpProblem>(nlp: &P, kkt: &RealKkt, s: &StructuredKkt) -> Vec<StageRole> {
    let (mut lo, mut hi) = (vec![0.0; kkt.m], vec![0.0; kkt.m]);
    nlp.constraint_bounds(&mut lo, &mut hi);
    let mut roles = s.variables.clone();
    for r in 0..kkt.m {
        if lo[r] != hi[r] {
            roles.push(StageRole::Slack { row: kkt.n + r });
        }
    }
    roles.extend(&s.rows);
    assert_eq!(roles.len(), kkt.n + kkt.m);
    roles
}

/// The stage factorisation `nlp` offers, with the roles of [`real_kkt`]'s layout.
fn offer<P: NlpProblem>(
    nlp: &P,
    kkt: &RealKkt,
) -> Result<Box<dyn StageFactorization>, LinsolveError> {
    let s = nlp.structured_kkt()?;
    let roles = roles(nlp, kkt, &s);
    let mut f = s.factorization;
    f.set_roles(roles);
    Ok(f)
}

/// [`offer`] with the stages in two segments joined at `N / 2` whatever the size (the
/// offered factorisation splits long horizons only).
fn offer_split<P: NlpProblem, const NX: usize, const NU: usize>(
    nlp: &P,
    kkt: &RealKkt,
    horizon: usize,
) -> Box<dyn StageFactorization> {
    let s = nlp.structured_kkt().expect("a covered form");
    let border = s
        .variables
        .iter()
        .filter(|r| matches!(r, StageRole::Border { .. }))
        .count();
    let mut f = StageLdlt::<NX, NU>::new(horizon, border).with_split_min_rows(0);
    f.set_roles(roles(nlp, kkt, &s));
    Box::new(f)
}

fn pendulum(
    form: RobustForm,
    horizon: usize,
) -> robust_core::transcription::TrajectoryProblem<
    robust_models::Pendulum,
    2,
    1,
    robust_core::transcription::NoCost,
    Ellipse,
> {
    let mut sc = robust_models::scenarios::default_scenario("pendulum").expect("registered");
    sc.horizon = horizon;
    sc.robust.form = form;
    sc.robust.eps = Some(robust_core::transcription::Eps::Constant(0.5));
    let res = sc
        .resolve::<2, 1>(robust_models::Pendulum::info())
        .expect("valid scenario");
    robust_core::transcription::TrajectoryProblem::with_extras(
        robust_models::Pendulum::default(),
        res,
        robust_core::transcription::NoCost,
        Ellipse,
    )
}

/// Factors `kkt` with faer and with the stage factorisation; checks the inertia (the stage
/// factorisation's in full unless it stopped early at a wrong one) and the refined solution.
/// Returns whether the inertia was the KKT's `(n, m, 0)`.
fn compare(
    name: &str,
    kkt: &RealKkt,
    stage: Box<dyn StageFactorization>,
    dw: f64,
    sigma: f64,
) -> bool {
    let refine = Refinement {
        min_steps: 0,
        max_steps: 10,
        residual_ratio_max: 1e-14,
    };
    let diag: Vec<f64> = (0..kkt.n).map(|i| sigma * (1.0 + (i % 7) as f64)).collect();
    let values = KktValues {
        hessian: &kkt.hv,
        diagonal: &diag,
        jacobian: &kkt.jv,
        delta_w: dw,
        delta_c: 1e-8,
        low_rank: None,
    };
    let shape = kkt.shape();
    let options = |linear_solver| KktOptions {
        linear_solver,
        ..KktOptions::default()
    };
    let mut stage = Some(stage);
    let mut results = Vec::new();
    for solver in [LinearSolver::Faer, LinearSolver::Structured] {
        let offered = || stage.take().ok_or(LinsolveError::NotFactored);
        let mut k = KktSystem::with_structure(&shape, &options(solver), offered).expect("analysis");
        assert_eq!(k.linear_solver(), solver, "{name}: {:?}", k.fallback());
        k.assemble(&values).expect("assembly");
        let inertia = k.factor().expect("factor");
        let complete = inertia.positive + inertia.negative + inertia.zero == k.dim();
        let mut rhs: Vec<f64> = (0..k.dim()).map(|i| (0.37 * i as f64).sin()).collect();
        let solves = complete && inertia.zero == 0;
        let report = solves.then(|| k.solve(&mut rhs, refine).expect("solve"));
        results.push((inertia, report, rhs, k.expected_inertia(), complete));
    }
    let (faer, stage) = (&results[0], &results[1]);
    if stage.4 {
        assert_eq!(
            faer.0, stage.0,
            "{name}, delta_w {dw}, sigma {sigma}: inertia"
        );
    } else {
        // Stopped early (delta_c > 0): only where faer counts more negative eigenvalues than
        // constraints.
        assert!(
            stage.0.zero == 0 && faer.0.negative > faer.3.negative,
            "{name}, delta_w {dw}, sigma {sigma}: stopped at {:?}, faer {:?}",
            stage.0,
            faer.0
        );
    }
    if let (Some(a), Some(b)) = (faer.1, stage.1) {
        assert!(
            b.residual_ratio <= 1e-14,
            "{name}: residual {:e}",
            b.residual_ratio
        );
        let scale = faer.2.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        for (p, q) in faer.2.iter().zip(&stage.2) {
            assert!(
                (p - q).abs() <= 1e-9 * scale,
                "{name}, delta_w {dw}: {p} against {q} (faer's residual {:e})",
                a.residual_ratio
            );
        }
    }
    stage.0 == stage.3
}

/// Inertia and solutions on the KKT matrices of the forms the stage factorisation covers,
/// including indefinite ones (no `delta_w`, small barrier diagonal, random multipliers).
#[test]
fn stage_backend_matches_faer_on_transcription_kkt_matrices() {
    let mut wrong_inertia = 0;
    let mut cases = 0;
    for form in [
        RobustForm::Objective,
        RobustForm::Constraint,
        RobustForm::Off,
    ] {
        for seed in 0..3 {
            let mut nlp = pendulum(form, 20);
            let kkt = real_kkt(&mut nlp, seed);
            for (dw, sigma) in [(0.0, 1e-3), (0.0, 1e-2), (1.0, 1.0), (1e-4, 1e2)] {
                let stage = offer(&nlp, &kkt).expect("a covered form");
                let name = format!("pendulum {form:?}, seed {seed}");
                wrong_inertia += usize::from(!compare(&name, &kkt, stage, dw, sigma));
                cases += 1;
            }
        }
    }
    let mut sc = robust_models::scenarios::default_scenario("cart-pole").expect("registered");
    sc.horizon = 12;
    let res = sc
        .resolve::<4, 1>(robust_models::CartPole::info())
        .expect("valid scenario");
    let mut nlp =
        robust_core::transcription::TrajectoryProblem::new(robust_models::CartPole::default(), res);
    for seed in 0..3 {
        let kkt = real_kkt(&mut nlp, seed);
        for (dw, sigma) in [(0.0, 1e-3), (1.0, 1.0)] {
            let stage = offer(&nlp, &kkt).expect("a covered form");
            wrong_inertia += usize::from(!compare("cart-pole", &kkt, stage, dw, sigma));
            cases += 1;
        }
    }
    // The random multipliers make some Hessians indefinite: the count must catch them.
    assert!(
        wrong_inertia > 0 && wrong_inertia < cases,
        "{wrong_inertia} of {cases} with the wrong inertia"
    );
}

/// Two segments joined at `x_{N/2}` on the transcription's KKT matrices: faer's inertia
/// and solution, as one sweep gives them, right and wrong inertias alike.
#[test]
fn two_segments_match_faer_as_one_sweep_does() {
    let mut wrong_inertia = 0;
    for form in [
        RobustForm::Objective,
        RobustForm::Constraint,
        RobustForm::Off,
    ] {
        for seed in 0..3 {
            let mut nlp = pendulum(form, 20);
            let kkt = real_kkt(&mut nlp, seed);
            for (dw, sigma) in [(0.0, 1e-3), (0.0, 1e-2), (1.0, 1.0), (1e-4, 1e2)] {
                let name = format!("pendulum {form:?}, seed {seed}");
                let one = offer(&nlp, &kkt).expect("a covered form");
                let one_right = compare(&name, &kkt, one, dw, sigma);
                let two = offer_split::<_, 2, 1>(&nlp, &kkt, 20);
                let two_right = compare(&format!("{name}, split"), &kkt, two, dw, sigma);
                assert_eq!(one_right, two_right, "{name}");
                wrong_inertia += usize::from(!two_right);
            }
        }
    }
    assert!(wrong_inertia > 0, "no case with a wrong inertia");
}

/// The split point is fixed by the horizon, never by the threads: one thread gives the
/// bits of two, in the factorisation's inertia and in a refined solve.
#[test]
fn two_segments_give_the_same_bits_on_one_thread_and_on_two() {
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("a pool");
        pool.install(|| {
            let mut nlp = pendulum(RobustForm::Objective, 40);
            let kkt = real_kkt(&mut nlp, 1);
            let stage = offer_split::<_, 2, 1>(&nlp, &kkt, 40);
            let options = KktOptions {
                linear_solver: LinearSolver::Structured,
                ..KktOptions::default()
            };
            let mut k =
                KktSystem::with_structure(&kkt.shape(), &options, || Ok(stage)).expect("analysis");
            assert!(k.describe().contains("two segments"), "{}", k.describe());
            let diag: Vec<f64> = (0..kkt.n).map(|i| 1.0 + (i % 5) as f64).collect();
            k.assemble(&KktValues {
                hessian: &kkt.hv,
                diagonal: &diag,
                jacobian: &kkt.jv,
                delta_w: 1.0,
                delta_c: 1e-8,
                low_rank: None,
            })
            .expect("assembly");
            let inertia = k.factor().expect("factor");
            let mut rhs: Vec<f64> = (0..k.dim()).map(|i| (0.37 * i as f64).sin()).collect();
            let refine = Refinement {
                min_steps: 1,
                max_steps: 5,
                residual_ratio_max: 1e-14,
            };
            k.solve(&mut rhs, refine).expect("solve");
            let bits: Vec<u64> = rhs.iter().map(|v| v.to_bits()).collect();
            (inertia, k.expected_inertia(), bits)
        })
    };
    let (one, two) = (run(1), run(2));
    assert_eq!(one.0, one.1, "a right inertia");
    assert_eq!(one, two);
}

/// `auto` takes the offered stage factorisation below `AUTO_STRUCTURED_MAX_DIM` rows and the
/// band from there on, silently either way.
#[test]
fn auto_takes_the_stage_factorisation_below_its_limit_and_the_band_above() {
    for (horizon, expected) in [
        (2000, LinearSolver::Structured),
        (5000, LinearSolver::Banded),
    ] {
        let mut nlp = pendulum(RobustForm::Objective, horizon);
        let kkt = real_kkt(&mut nlp, 0);
        let stage = offer(&nlp, &kkt).expect("a covered form");
        let below = kkt.n + kkt.m < AUTO_STRUCTURED_MAX_DIM;
        assert_eq!(
            below,
            expected == LinearSolver::Structured,
            "{horizon} stages"
        );
        let options = KktOptions {
            linear_solver: LinearSolver::Auto,
            ..KktOptions::default()
        };
        let k = KktSystem::with_structure(&kkt.shape(), &options, || Ok(stage)).expect("analysis");
        assert_eq!(k.linear_solver(), expected, "{horizon} stages");
        assert_eq!(k.fallback(), None, "{horizon} stages");
    }
}

/// The forms the stage factorisation does not cover are refused, with the reason.
#[test]
fn uncovered_forms_are_refused_with_the_reason() {
    for (form, why) in [
        (RobustForm::Propagated, "E_k"),
        (RobustForm::Epigraph, "epigraph"),
    ] {
        let nlp = pendulum(form, 5);
        match nlp.structured_kkt() {
            Err(LinsolveError::NoStageStructure(reason)) => {
                assert!(reason.contains(why), "{form:?}: {reason}")
            }
            other => panic!("{form:?}: {:?}", other.map(|_| ())),
        }
    }
}

/// Collects the solver's messages.
#[derive(Default)]
struct Messages(Vec<String>);

impl Observer for Messages {
    fn message(&mut self, text: &str) {
        self.0.push(text.to_string());
    }
}

/// `(status, objective, iterations, backend that ran, messages)` of one solve.
type Outcome = (Status, f64, usize, LinearSolver, Vec<String>);

struct Solve(robust_core::transcription::Scenario, LinearSolver);

impl ModelVisitor for Solve {
    type Output = Outcome;

    fn visit<M: Model<NX, NU>, const NX: usize, const NU: usize>(self, model: M) -> Outcome {
        let settings = Settings {
            linear_solver: self.1,
            ..Settings::default()
        };
        let mut log = Messages::default();
        let sol = solve_trajectory(&model, &self.0, &settings, &mut log).expect("a valid scenario");
        let ran = sol.ipm.stats.linear_solver;
        (sol.status, sol.objective, sol.iterations, ran, log.0)
    }
}

/// Every default scenario solved with the stage factorisation reaches the band backend's
/// status and optimum; the paper's pendulum in the same iterations as faer's (the same
/// arithmetic to rounding there).
#[test]
fn whole_solves_match_the_band_backend() {
    for entry in robust_models::all() {
        let sc = robust_models::scenarios::default_scenario(entry.name).expect("a scenario");
        let band = robust_models::visit(entry.name, Solve(sc.clone(), LinearSolver::Banded))
            .expect("registered");
        let stage = robust_models::visit(entry.name, Solve(sc, LinearSolver::Structured))
            .expect("registered");
        assert_eq!(
            stage.3,
            LinearSolver::Structured,
            "{}: {:?}",
            entry.name,
            stage.4
        );
        assert_eq!(stage.0, band.0, "{}", entry.name);
        assert_eq!(stage.0, Status::Optimal, "{}", entry.name);
        let rel = (stage.1 - band.1).abs() / band.1.abs();
        assert!(
            rel <= 1e-8,
            "{}: objectives {} and {}",
            entry.name,
            stage.1,
            band.1
        );
        let line = stage.4.iter().find(|l| l.contains("stage-structured"));
        assert!(line.is_some(), "{}: {:?}", entry.name, stage.4);
    }
    let sc = robust_models::scenarios::default_scenario("pendulum").expect("a scenario");
    let faer = robust_models::visit("pendulum", Solve(sc.clone(), LinearSolver::Faer)).unwrap();
    let stage = robust_models::visit("pendulum", Solve(sc, LinearSolver::Structured)).unwrap();
    assert_eq!(stage.2, faer.2);
}

/// A form without a stage structure is solved by the band backend, and the log says why.
#[test]
fn the_propagated_form_falls_back_to_the_band_with_the_reason() {
    let mut sc = robust_models::scenarios::default_scenario("pendulum").expect("a scenario");
    sc.robust.form = RobustForm::Propagated;
    let out = robust_models::visit("pendulum", Solve(sc, LinearSolver::Structured)).unwrap();
    assert_eq!(out.3, LinearSolver::Banded);
    assert!(
        out.4
            .iter()
            .any(|l| l.contains("linear_solver = structured: falling back") && l.contains("E_k")),
        "{:?}",
        out.4
    );
}

/// The composed program of a policy class without per-stage parameters, on the pendulum's
/// stage-gain transcription: its `theta` is the stage factorisation's border.
fn composed<C: robust_core::policy::PolicyClass<2, 1>>(
    form: RobustForm,
    class: C,
) -> robust_core::policy::PolicyProblem<
    robust_core::transcription::TrajectoryProblem<robust_models::Pendulum, 2, 1>,
    C,
    2,
    1,
> {
    let mut sc = robust_models::scenarios::default_scenario("pendulum").expect("registered");
    sc.horizon = 20;
    sc.robust.form = form;
    sc.robust.eps = Some(robust_core::transcription::Eps::Constant(0.5));
    let res = sc
        .resolve::<2, 1>(robust_models::Pendulum::info())
        .expect("valid scenario");
    let inner = robust_core::transcription::TrajectoryProblem::with_stage_gains(
        robust_models::Pendulum::default(),
        res,
        robust_core::transcription::NoCost,
        robust_core::transcription::NoConstraints,
    );
    robust_core::policy::PolicyProblem::new(inner, class)
}

/// The composed policy programs' KKT matrices (a network and a gain schedule, whose 12 and 6
/// shared parameters are the border), in one sweep and in two segments: faer's inertia and
/// solution. A class with per-stage parameters is refused with the reason.
#[test]
fn stage_backend_matches_faer_on_composed_policy_programs() {
    use robust_core::policy::{Builtin, Mlp, ScheduleFeatures, Scheduled};
    let classes = [
        Builtin::Mlp(Mlp::new(2).expect("two units")),
        Builtin::Scheduled(Scheduled {
            features: ScheduleFeatures::Affine,
        }),
    ];
    let mut wrong_inertia = 0;
    let mut cases = 0;
    for form in [RobustForm::Objective, RobustForm::Constraint] {
        for class in classes {
            for seed in 0..2 {
                let mut nlp = composed(form, class);
                let kkt = real_kkt(&mut nlp, seed);
                for (dw, sigma) in [(0.0, 1e-3), (1.0, 1.0), (1e-4, 1e2)] {
                    let name = format!("{form:?}, {class:?}, seed {seed}");
                    let one = offer(&nlp, &kkt).expect("a class without per-stage parameters");
                    let one_right = compare(&name, &kkt, one, dw, sigma);
                    let two = offer_split::<_, 2, 1>(&nlp, &kkt, 20);
                    let two_right = compare(&format!("{name}, split"), &kkt, two, dw, sigma);
                    assert_eq!(one_right, two_right, "{name}");
                    wrong_inertia += usize::from(!one_right);
                    cases += 1;
                }
            }
        }
    }
    assert!(
        wrong_inertia > 0 && wrong_inertia < cases,
        "{wrong_inertia} of {cases} with the wrong inertia"
    );
    let per_stage = composed(RobustForm::Objective, Builtin::TimeVarying);
    assert!(matches!(
        per_stage.structured_kkt(),
        Err(LinsolveError::NoStageStructure(why)) if why.contains("per-stage")
    ));
}
