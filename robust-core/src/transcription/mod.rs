//! Transcription: a model and a [`Scenario`] turned into a nonlinear program, and its solution.
//!
//! In: a [`Model`], a [`Scenario`] (horizon, integrator, costs, bounds, robust term, start),
//! optionally user stage costs and path constraints, and solver [`Settings`]. Out: the NLP
//! ([`TrajectoryProblem`], for the interior-point solver) and, through [`solve_trajectory`], a
//! [`TrajectorySolution`]: states, controls, the gain `W`, `d_max` and the eigengap per stage,
//! and the solver's own [`Solution`]. A policy class other than the constant gain (the
//! scenario's `policy`, or [`solve_policy_with`]) is solved over per-stage gains composed with
//! the class ([`crate::policy::PolicyProblem`]); the solution then carries the policy.

mod blocks;
mod evaluation;
mod layout;
mod nested;
mod parallel;
mod problem;
mod scenario;
mod stage_kkt;
mod user_terms;

/// The propagated form and the input margins, now part of the robust term.
pub use crate::robust::propagated;

pub use nested::{ConstantOptimum, warm_mu, warm_settings};
pub use problem::TrajectoryProblem;
pub use scenario::{
    Bounds, Costs, Eps, HessianMode, InitialGuess, MAX_HORIZON, Resolved, RobustForm, RobustSpec,
    Scenario, ScenarioError, TrajectoryGuess, Weight,
};
pub use user_terms::{NoConstraints, NoCost, PathConstraints, StageCost};

use crate::ipm::{self, Observer, Settings, Solution, SolveError, Status};
use crate::linalg::{LinsolveError, StageRole};
use crate::model::Model;
use crate::nlp::EvalError;
use crate::policy::{
    ConstantGain, ParametricPolicy, PolicyClass, PolicyError, PolicyProblem, StageGainLayout,
    WorstCaseTerm,
};
use nalgebra::SMatrix;
use std::time::Instant;
use thiserror::Error;

/// Why a trajectory could not be solved at all (a finished solve, whatever its status, is a
/// [`TrajectorySolution`]).
#[derive(Debug, Clone, PartialEq, Error)]
pub enum TrajectoryError {
    /// The scenario does not fit the model or has invalid values.
    #[error("invalid scenario: {0}")]
    Scenario(#[from] ScenarioError),
    /// The solver refused the settings or the problem.
    #[error(transparent)]
    Solve(#[from] SolveError),
    /// The robust term could not be evaluated at the solver's final point.
    #[error("at the final point: {0}")]
    Eval(#[from] EvalError),
    /// The policy class or its parameters are invalid.
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

/// The solved trajectory, gain and robust-term diagnostics.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectorySolution<const NX: usize, const NU: usize> {
    /// How the solve ended.
    pub status: Status,
    /// The objective at the final point.
    pub objective: f64,
    /// Solver iterations.
    pub iterations: usize,
    /// `x_0..x_N`.
    pub states: Vec<[f64; NX]>,
    /// `u_0..u_{N-1}`.
    pub controls: Vec<[f64; NU]>,
    /// The feedback gain `W` of `u_hat = u_k + W (x_hat_k - x_k)`; with a policy class other
    /// than the constant gain, its linearisation `K_0` at the first stage.
    pub gain: SMatrix<f64, NU, NX>,
    /// The optimised policy of a class other than the constant gain (its parameters and the
    /// closed loop for simulation; the linearisations `K_k` from
    /// [`ParametricPolicy::gains`]); `None` for the paper's constant gain.
    pub policy: Option<ParametricPolicy<NX, NU>>,
    /// The stages carrying a robust term.
    pub robust_stages: std::ops::Range<usize>,
    /// `d_max,k` for every stage `k = 0..N-1` (evaluated at the final point also where the robust
    /// term is off, with the scenario's `S` and `P`). NaN at a stage where it cannot be evaluated,
    /// which only a solve that did not succeed can leave (its status says so).
    pub d_max: Vec<f64>,
    /// The relative eigengap `(lambda_1 - lambda_2) / lambda_1` per stage (NaN where `d_max` is).
    pub eigengap: Vec<f64>,
    /// The size of the top eigenvalue cluster per stage (1 where the top eigenvalue is simple).
    pub cluster: Vec<usize>,
    /// `tr(P E_k)` for `k = 1..N` (propagated form only).
    pub traces: Option<Vec<f64>>,
    /// `kappa * sqrt((W E_k W^T)_aa)` per stage `k = 0..N-1` and control (with a margin only).
    pub margins: Option<Vec<[f64; NU]>>,
    /// Wall-clock seconds of the solve (transcription included; with a policy class, the
    /// constant gain's solve that starts it too).
    pub solve_seconds: f64,
    /// Iterations of the constant gain's solve that started a policy class's (the
    /// continuation of [`solve_policy_with`]); zero without one. `iterations` are the class's.
    pub start_iterations: usize,
    /// The solver's full result (final iterate, multipliers, per-iteration records).
    pub ipm: Solution,
}

/// Solves `scenario` for `model` with the interior-point solver, reporting to `observer`.
pub fn solve_trajectory<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    scenario: &Scenario,
    settings: &Settings,
    observer: &mut dyn Observer,
) -> Result<TrajectorySolution<NX, NU>, TrajectoryError> {
    if scenario.path.is_empty() && scenario.stage_cost.is_none() {
        return solve_trajectory_with(model, scenario, NoCost, NoConstraints, settings, observer);
    }
    let cost = crate::expr::ExprCost::new(model, scenario.stage_cost.as_deref())
        .map_err(ScenarioError::from)?;
    let path = crate::expr::ExprPath::new(model, &scenario.path).map_err(ScenarioError::from)?;
    let mut plain = scenario.clone();
    plain.path.clear();
    plain.stage_cost = None;
    solve_trajectory_with(model, &plain, cost, path, settings, observer)
}

/// [`solve_trajectory`] with a user stage cost and path constraints `g(x_k, u_k) >= 0`.
pub fn solve_trajectory_with<M, C, G, const NX: usize, const NU: usize>(
    model: &M,
    scenario: &Scenario,
    cost: C,
    path: G,
    settings: &Settings,
    observer: &mut dyn Observer,
) -> Result<TrajectorySolution<NX, NU>, TrajectoryError>
where
    M: Model<NX, NU>,
    C: StageCost<NX, NU>,
    G: PathConstraints<NX, NU>,
{
    if !scenario.path.is_empty() || scenario.stage_cost.is_some() {
        return Err(ScenarioError::ExpressionsWithExplicitExtras.into());
    }
    if let Some(class) = scenario.policy.filter(|_| scenario.has_policy_class()) {
        return solve_policy_with(model, scenario, class, cost, path, settings, observer);
    }
    if scenario.worst_case_samples.is_some() {
        // The sampled worst case sees the policy's feedback: the composed program.
        let class = crate::policy::Builtin::Constant;
        return solve_policy_with(model, scenario, class, cost, path, settings, observer);
    }
    let start = Instant::now();
    let resolved = scenario.resolve::<NX, NU>(model.model_info())?;
    let mut problem = TrajectoryProblem::with_extras(model.clone(), resolved, cost, path);
    let ipm = ipm::solve_with(&mut problem, settings, observer)?;
    let x = ipm.x.clone();
    finish(&mut problem, scenario, &x, ipm, start, None)
}

/// [`solve_trajectory_with`] with the policy class `class` in place of the constant gain
/// (whatever the scenario's `policy` says): the robust terms see its linearisation
/// `K(x_k, theta_k, theta)` at every stage, and its parameters are optimised with the
/// trajectory ([`crate::policy::PolicyProblem`]).
pub fn solve_policy_with<M, P, C, G, const NX: usize, const NU: usize>(
    model: &M,
    scenario: &Scenario,
    class: P,
    cost: C,
    path: G,
    settings: &Settings,
    observer: &mut dyn Observer,
) -> Result<TrajectorySolution<NX, NU>, TrajectoryError>
where
    M: Model<NX, NU>,
    P: PolicyClass<NX, NU> + Clone + 'static,
    C: StageCost<NX, NU>,
    G: PathConstraints<NX, NU>,
{
    if !scenario.path.is_empty() || scenario.stage_cost.is_some() {
        return Err(ScenarioError::ExpressionsWithExplicitExtras.into());
    }
    let start = Instant::now();
    let resolved = scenario.resolve::<NX, NU>(model.model_info())?;
    if resolved.form == RobustForm::Off {
        return Err(ScenarioError::InvalidPolicy(
            "a policy class needs a robust form (the policy is fixed when it is off)".into(),
        )
        .into());
    }
    // The class's starting parameters must fit it and keep the contract pi(0) = 0.
    let (theta0, theta_k0) = class.initial_params(&resolved.w_init);
    crate::policy::check_params(&class, &theta0, std::slice::from_ref(&theta_k0))?;
    crate::policy::check_origin(&class, &theta0, &theta_k0, &resolved.x_init[0], 0)?;
    let n = resolved.horizon;
    let alpha = resolved.alpha;
    let worst_case = || worst_case_term(model, scenario, alpha);
    let mut inner = TrajectoryProblem::with_stage_gains(model.clone(), resolved, cost, path);
    let mut optimum = None;
    let mut start_iterations = 0;
    if !class.is_constant_gain() && settings.warm_start.is_none() {
        // Continuation: the constant gain first, then the class from its optimum.
        let mut constant = PolicyProblem::new(inner, ConstantGain);
        if let Some(term) = worst_case()? {
            constant = constant.with_worst_case(term);
        }
        let first = ipm::solve_with(&mut constant, settings, observer)?;
        start_iterations = first.iterations;
        if first.x.iter().all(|v| v.is_finite()) {
            optimum = Some(ConstantOptimum::new(&constant, &first));
        }
        inner = constant.into_inner();
    }
    let mut problem = PolicyProblem::new(inner, class.clone());
    if let Some(term) = worst_case()? {
        problem = problem.with_worst_case(term);
    }
    if let Some(rho) = scenario.policy_weight.filter(|&rho| rho > 0.0) {
        // Centred on the class's start: the nested constant gain's optimum where there is one.
        let centre = match &optimum {
            Some(o) => class.initial_params(o.gain()).0,
            None => theta0.clone(),
        };
        problem = problem.with_param_weight(rho, &centre)?;
    }
    let warm_settings = match &optimum {
        Some(o) => Some(o.warm_settings(&problem, settings)?),
        None => None,
    };
    let settings = warm_settings.as_ref().unwrap_or(settings);
    let ipm = ipm::solve_with(&mut problem, settings, observer)?;
    let v = problem.inner_point(&ipm.x);
    let theta = problem.theta(&ipm.x).to_vec();
    let ntk = class.stage_params();
    let mut theta_stages = if ntk > 0 {
        vec![vec![0.0; ntk]; n]
    } else {
        Vec::new()
    };
    for (k, t) in problem.theta_stages(&ipm.x) {
        if ntk > 0 {
            theta_stages[k] = t;
        }
    }
    let states: Vec<[f64; NX]> = (0..=n).map(|k| problem.inner().state(&v, k)).collect();
    let policy = if all_finite_rows(&states) && theta.iter().all(|t| t.is_finite()) {
        ParametricPolicy::new(class, theta, theta_stages, states)
            .map(Some)
            .or_else(|e| {
                if ipm.status.is_success() {
                    Err(e)
                } else {
                    Ok(None)
                }
            })?
    } else {
        None
    };
    let solution = finish(problem.inner_mut(), scenario, &v, ipm, start, policy)?;
    Ok(TrajectorySolution {
        start_iterations,
        ..solution
    })
}

/// The sampled worst-case term of `scenario` (`None` without `worst_case_samples`): the
/// scenario's `S_k` and `P` at the robust stages (also for the propagated form), weight `alpha`.
fn worst_case_term<M: Model<NX, NU>, const NX: usize, const NU: usize>(
    model: &M,
    scenario: &Scenario,
    alpha: f64,
) -> Result<Option<WorstCaseTerm<NX, NU>>, TrajectoryError> {
    let Some(m) = scenario.worst_case_samples else {
        return Ok(None);
    };
    let mut paper = scenario.clone();
    paper.robust.form = RobustForm::Objective;
    paper.robust.eps = None;
    let w = paper.resolve::<NX, NU>(model.model_info())?;
    let stages = w
        .robust_stages
        .clone()
        .zip(&w.weights)
        .map(|(k, sw)| (k, *sw.s_inv_sqrt()))
        .collect();
    Ok(Some(WorstCaseTerm::new(
        model.clone(),
        w.disc,
        alpha,
        w.p,
        stages,
        m,
    )))
}

fn all_finite_rows<const NX: usize>(rows: &[[f64; NX]]) -> bool {
    rows.iter().all(|r| r.iter().all(|v| v.is_finite()))
}

/// Reads the trajectory, gain and per-stage diagnostics out of the final point `x` of the
/// transcription (the solver's, or the inner point of a policy class's program).
fn finish<M, C, G, const NX: usize, const NU: usize>(
    problem: &mut TrajectoryProblem<M, NX, NU, C, G>,
    scenario: &Scenario,
    x: &[f64],
    ipm: Solution,
    start: Instant,
    policy: Option<ParametricPolicy<NX, NU>>,
) -> Result<TrajectorySolution<NX, NU>, TrajectoryError>
where
    M: Model<NX, NU>,
    C: StageCost<NX, NU>,
    G: PathConstraints<NX, NU>,
{
    let res = problem.resolved();
    let n = res.horizon;
    let states: Vec<[f64; NX]> = (0..=n).map(|k| problem.state(x, k)).collect();
    let controls: Vec<[f64; NU]> = (0..n).map(|k| problem.control(x, k)).collect();
    let gain = problem.gain_at(x, 0);
    let robust_stages = res.robust_stages.clone();
    // Diagnostics for every stage, with the robust stages' weights (or the scenario's S and P
    // where the term is off).
    let mut everywhere = scenario.clone();
    everywhere.robust.stages = None;
    everywhere.robust.form = RobustForm::Objective;
    everywhere.robust.eps = None;
    let all = everywhere.resolve::<NX, NU>(problem.model().model_info())?;
    let mut d_max = Vec::with_capacity(n);
    let mut eigengap = Vec::with_capacity(n);
    let mut cluster = Vec::with_capacity(n);
    for k in 0..n {
        // A failed solve can end where the dynamics are NaN or panic: its status and iterate
        // are still returned, with NaN diagnostics at such stages.
        let stage = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let j =
                crate::derivatives::jacobians(problem.model(), &all.disc, &states[k], &controls[k]);
            let gain = problem.gain_at(x, k);
            crate::robust::spectrum(&j.a, &j.b, &gain, &all.weights[k], all.eigengap_tol)
                .map_err(|e| e.to_string())
        }))
        .unwrap_or_else(|_| Err("the dynamics panicked".to_string()));
        match stage {
            Ok(s) => {
                d_max.push(s.d_max);
                eigengap.push(s.eigengap);
                cluster.push(s.cluster);
            }
            Err(e) if ipm.status.is_success() => {
                return Err(EvalError::new(format!("robust term at stage {k}: {e}")).into());
            }
            Err(_) => {
                d_max.push(f64::NAN);
                eigengap.push(f64::NAN);
                cluster.push(0);
            }
        }
    }
    let traces = problem.ellipsoid_traces(x);
    let margins = problem.margins(x);
    Ok(TrajectorySolution {
        policy,
        traces,
        margins,
        status: ipm.status,
        objective: ipm.objective,
        iterations: ipm.iterations,
        states,
        controls,
        gain,
        robust_stages,
        d_max,
        eigengap,
        cluster,
        solve_seconds: start.elapsed().as_secs_f64(),
        start_iterations: 0,
        ipm,
    })
}

impl<M, C, G, const NX: usize, const NU: usize> StageGainLayout<NX, NU>
    for TrajectoryProblem<M, NX, NU, C, G>
where
    M: Model<NX, NU>,
    C: StageCost<NX, NU>,
    G: PathConstraints<NX, NU>,
{
    fn stage_count(&self) -> usize {
        self.resolved().horizon
    }

    fn state_at(&self, k: usize) -> usize {
        self.state_index(k)
    }

    fn stage_gain_at(&self, k: usize) -> Option<usize> {
        self.stage_gain_index(k)
    }

    fn stage_roles(&self) -> Result<(Vec<StageRole>, Vec<StageRole>), LinsolveError> {
        stage_kkt::roles::<NX, NU>(&self.lay)
    }
}
