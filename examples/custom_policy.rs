//! A policy class of your own: `cargo run --profile ci -p robust-examples --example custom_policy`.
//!
//! The feedback `pi(dx) = k1 dtheta + k2 domega + k3 tanh(domega / s)` on the paper's pendulum: a
//! gain with a saturating rate term. It is written once, generic over the scalar; num-dual
//! differentiates it for the solver and `f64` runs it in the Monte Carlo. The robust term (here
//! the propagated form) sees its linearisation `K = [k1, k2 + k3 / s]`; the simulation runs the
//! full nonlinear closed loop against open loop and TVLQR on the same noise draws.

use robust_core::Scalar;
use robust_core::derivatives::Discretization;
use robust_core::ipm::{Settings, Silent};
use robust_core::lqr::{self, LqrWeights};
use robust_core::nalgebra::SMatrix;
use robust_core::policy::PolicyClass;
use robust_core::sim::{self, MonteCarloSettings, Policy};
use robust_core::transcription::{NoConstraints, NoCost, RobustForm, solve_policy_with};
use robust_models::Pendulum;
use robust_models::scenarios::default_scenario;

/// `pi = k1 dtheta + k2 domega + k3 tanh(domega / s)`, `theta = (k1, k2, k3)`.
#[derive(Debug, Clone, Copy)]
struct RateLimited {
    /// The rate at which the extra term saturates, in rad/s.
    scale: f64,
}

impl PolicyClass<2, 1> for RateLimited {
    fn name(&self) -> String {
        "rate-limited".into()
    }

    fn shared_params(&self) -> usize {
        3
    }

    fn feedback<D: Scalar>(
        &self,
        theta: &[D],
        _theta_k: &[D],
        _nominal: &[D; 2],
        dx: &[D; 2],
    ) -> [D; 1] {
        // Constants on the right of products: `dx * (1 / s)`, not `(1 / s) * dx`.
        [theta[0] * dx[0] + theta[1] * dx[1] + theta[2] * (dx[1] * (1.0 / self.scale)).tanh()]
    }

    fn initial_params(&self, w: &SMatrix<f64, 1, 2>) -> (Vec<f64>, Vec<f64>) {
        (vec![w[(0, 0)], w[(0, 1)], 0.0], Vec::new())
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut scenario = default_scenario("pendulum").ok_or("no pendulum scenario")?;
    scenario.robust.form = RobustForm::Propagated;
    let model = Pendulum::default();
    let class = RateLimited { scale: 0.5 };
    let solution = solve_policy_with(
        &model,
        &scenario,
        class,
        NoCost,
        NoConstraints,
        &Settings::default(),
        &mut Silent,
    )?;
    let policy = solution
        .policy
        .clone()
        .ok_or("the solve returned no policy")?;
    println!(
        "status     {:?} after {} iterations",
        solution.status, solution.iterations
    );
    println!("objective  {:.8e}", solution.objective);
    println!("theta      {:.4?}", policy.theta());
    println!("K_0        {:.4?}", solution.gain.as_slice());

    let disc = Discretization::new(scenario.integrator, scenario.dt)?;
    // TVLQR with identity weights along the same trajectory.
    let weights = LqrWeights::default();
    let tvlqr = lqr::tvlqr(
        &model,
        &disc,
        &solution.states,
        &solution.controls,
        &weights,
    )?;
    let settings = MonteCarloSettings {
        samples: 100,
        noise: scenario.noise.clone(),
        ..MonteCarloSettings::default()
    };
    let runs = sim::monte_carlo(
        &model,
        &disc,
        &solution.states,
        &solution.controls,
        &[
            Policy::Parametric(policy),
            Policy::OpenLoop,
            Policy::TimeVarying(tvlqr.gains),
        ],
        &settings,
    )?;
    println!("mean final |dtheta_N| over {} draws:", settings.samples);
    for (name, run) in ["rate-limited", "open loop", "TVLQR"].iter().zip(&runs) {
        let theta = &run.statistics.states[0].mean;
        println!("  {name:<13} {:.4}", theta[theta.len() - 1]);
    }
    Ok(())
}
