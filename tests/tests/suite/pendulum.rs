//! The acceptance oracle: the paper's pendulum (the built-in `pendulum` scenario) reaches the
//! optimum an established interior-point solver finds on exactly this NLP (IPOPT 3.14, exact
//! Hessian, tol 1e-8): objective 2468.1723, W = [2.4714, -7.2821].

use robust_core::ipm::{Settings, Silent, Status};
use robust_core::transcription::{HessianMode, solve_trajectory};
use robust_models::Pendulum;
use robust_models::scenarios::default_scenario;

const IPOPT_OBJECTIVE: f64 = 2468.1723;
const IPOPT_GAIN: [f64; 2] = [2.4714, -7.2821];

fn solve(hessian: HessianMode) -> robust_core::transcription::TrajectorySolution<2, 1> {
    let mut scenario = default_scenario("pendulum").expect("pendulum scenario");
    scenario.hessian = hessian;
    let settings = Settings {
        tol: 1e-8,
        ..Settings::default()
    };
    solve_trajectory(&Pendulum::default(), &scenario, &settings, &mut Silent).expect("solve")
}

fn check(sol: &robust_core::transcription::TrajectorySolution<2, 1>, label: &str) {
    let rel = (sol.objective - IPOPT_OBJECTIVE).abs() / IPOPT_OBJECTIVE;
    // The reference is given to 8 significant digits: 1e-6 relative is 2.5e-3 absolute.
    assert!(
        rel <= 1e-6,
        "{label}: objective {} vs {IPOPT_OBJECTIVE} (rel {rel:e})",
        sol.objective
    );
    for j in 0..2 {
        assert!(
            (sol.gain[(0, j)] - IPOPT_GAIN[j]).abs() <= 1e-4,
            "{label}: W = {:?} vs {IPOPT_GAIN:?}",
            sol.gain
        );
    }
    // The trajectory reaches the goal, respects the torque limit, and d_max is reported.
    let last = sol.states[120];
    assert!((last[0] - std::f64::consts::PI).abs() < 1e-6 && last[1].abs() < 1e-6);
    assert!(sol.controls.iter().all(|u| u[0].abs() <= 1.7 + 1e-7));
    assert_eq!(sol.d_max.len(), 120);
    assert!(sol.d_max.iter().all(|d| d.is_finite() && *d > 0.0));
}

#[test]
fn pendulum_gauss_newton_reaches_the_ipopt_optimum() {
    let sol = solve(HessianMode::GaussNewton);
    // Gauss-Newton converges linearly: it meets IPOPT's acceptable tolerances (1e-6) before
    // tol = 1e-8, at the same optimum.
    assert!(
        matches!(
            sol.status,
            Status::Optimal | Status::SolvedToAcceptableLevel
        ),
        "Gauss-Newton: {:?} {}",
        sol.status,
        sol.ipm.message
    );
    check(&sol, "Gauss-Newton");
}

#[test]
fn pendulum_exact_hessian_reaches_the_ipopt_optimum() {
    let sol = solve(HessianMode::Exact);
    assert_eq!(sol.status, Status::Optimal, "exact: {}", sol.ipm.message);
    check(&sol, "exact");
    // The default scenario is this solve.
    let default = default_scenario("pendulum").expect("pendulum scenario");
    assert_eq!(default.hessian, HessianMode::Exact);
}
