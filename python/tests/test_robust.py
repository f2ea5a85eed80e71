"""The Python package against the Rust library: same optima, clean exceptions."""

import math

import numpy as np
import pytest

import robust

# `robust solve pendulum` (the paper's swing-up): objective and gain W.
RUST_OBJECTIVE = 2468.1723158
RUST_GAIN = [2.471370, -7.282142]

PENDULUM = dict(
    states=["theta", "omega"],
    controls={"torque": (-1.7, 1.7)},
    params={"m": 1.0, "l": 0.5, "b": 0.1, "g": 9.81},
    dynamics=["omega", "(torque - b*omega - m*g*l*sin(theta)) / (m*l^2)"],
)

# The default scenario of the registered pendulum, as a dict.
PAPER = {
    "horizon": 120,
    "dt": 1 / 30,
    "integrator": "euler",
    "x0": [0, 0],
    "goal": [math.pi, 0],
    "terminal_constraint": True,
    "hessian": "exact",
    "cost": {"Q": [1, 0.1], "R": [0.1]},
    "robust": {"form": "objective", "alpha": 10, "S": [1, 5.5], "P": [1, 1]},
    "noise": {"kind": "uniform", "half_width": [0.2, 0.05]},
}


def assert_paper_optimum(sol):
    assert sol.status == "optimal"
    assert sol.objective == pytest.approx(RUST_OBJECTIVE, rel=1e-9)
    np.testing.assert_allclose(sol.gain[0], RUST_GAIN, atol=1e-6)


def test_models_lists_the_registered_robots():
    names = [m["name"] for m in robust.models()]
    assert "pendulum" in names and "cart-pole" in names
    pendulum = next(m for m in robust.models() if m["name"] == "pendulum")
    assert (pendulum["nx"], pendulum["nu"]) == (2, 1)
    assert pendulum["params"]["g"] == 9.81
    assert (2, 1) in robust.supported_sizes()


def test_named_pendulum_reaches_the_rust_optimum():
    sol = robust.solve("pendulum")
    assert_paper_optimum(sol)
    assert sol.iterations == 24
    assert sol.states.shape == (121, 2) and sol.controls.shape == (120, 1)
    assert sol.gain.shape == (1, 2) and sol.d_max.shape == (120,)
    assert abs(sol.states[-1][0] - math.pi) < 1e-8


def test_expression_pendulum_reaches_the_same_optimum():
    model = robust.Model(**PENDULUM)
    assert model.states == ["theta", "omega"] and model.controls == ["torque"]
    assert model.params == {"m": 1.0, "l": 0.5, "b": 0.1, "g": 9.81}
    assert_paper_optimum(robust.solve(model, scenario=PAPER))
    # numpy arrays in the scenario are plain lists to the library.
    scenario = dict(PAPER, x0=np.zeros(2), goal=np.array([math.pi, 0.0]))
    assert_paper_optimum(robust.solve(model, scenario=scenario))


def test_dynamics_evaluates_the_compiled_expressions():
    model = robust.Model(**PENDULUM)
    xdot = model.dynamics([0.3, -0.2], [0.5])
    expected = (0.5 - 0.1 * -0.2 - 1.0 * 9.81 * 0.5 * math.sin(0.3)) / (1.0 * 0.5**2)
    assert xdot[0] == -0.2
    assert xdot[1] == pytest.approx(expected, rel=1e-15)


def test_the_issue_example_with_a_path_constraint():
    pend = robust.Model(**PENDULUM)
    sol = robust.solve(
        pend,
        scenario={
            "horizon": 120,
            "dt": 1 / 30,
            "x0": [0, 0],
            "goal": [3.14159, 0],
            "terminal_constraint": True,
            "cost": {"Q": [1, 0.1], "R": [0.1]},
            "robust": {"form": "objective", "alpha": 10, "S": [1, 5.5]},
            "path": ["omega + 8"],
        },
    )
    # With the default Gauss-Newton Hessian of the robust term this scenario ends at the
    # acceptable level (as from Rust); the exact Hessian of PAPER reaches "optimal".
    assert sol.status in ("optimal", "solved_to_acceptable_level")
    assert sol.gain.shape == (1, 2)
    assert sol.states[:-1, 1].min() >= -8 - 1e-6


def test_a_path_constraint_binds():
    pend = robust.Model(**PENDULUM)
    free = robust.solve(pend, scenario=PAPER)
    assert free.states[:, 1].min() < -5
    limited = robust.solve(pend, scenario=dict(PAPER, path=["omega + 3.5"]))
    assert limited.status == "optimal"
    low = limited.states[:-1, 1].min()
    assert -3.5 - 1e-6 <= low < -3.49


def test_params_override_the_defaults():
    heavier = robust.solve("pendulum", params={"m": 1.2})
    assert heavier.status == "optimal"
    assert heavier.objective != pytest.approx(RUST_OBJECTIVE, rel=1e-6)
    with pytest.raises(robust.RobustError, match="no parameter `mass`"):
        robust.solve("pendulum", params={"mass": 1.2})


def test_the_log_goes_to_python_stdout(capsys):
    robust.solve("pendulum", settings={"max_iter": 3}, log=True)
    out = capsys.readouterr().out
    assert "iter" in out and "objective" in out


def test_settings_by_ipopt_name():
    sol = robust.solve("pendulum", settings={"max_iter": 3})
    assert sol.status != "optimal" and sol.iterations == 3
    with pytest.raises(robust.RobustError, match="no_such_option"):
        robust.solve("pendulum", settings={"no_such_option": 1})


def test_simulate_returns_the_monte_carlo_statistics():
    sim = robust.simulate("pendulum", samples=4, seed=1)
    assert_paper_optimum(sim.solution)
    report = sim.report
    for policy in ("closed_loop", "open_loop", "tvlqr"):
        assert report[policy]["diverged"] == 0
        assert len(report[policy]["statistics"]["norm"]["mean"]) == 121
    assert report["settings"]["samples"] == 4
    with pytest.raises(robust.RobustError):
        robust.simulate("pendulum", samples=0)


@pytest.mark.parametrize(
    "dynamics, message",
    [
        (["omega", "(torque - b*omega"], "dynamics[1] `(torque - b*omega`: column 18: unexpected end of expression"),
        (["omega", "torque * mass"], "column 10: unknown name `mass`"),
        (["omega", "sinh(theta)"], "unknown function `sinh`"),
        (["omega", "max(theta)"], "`max` takes 2 argument(s), got 1"),
        (["omega"], "expected one expression per state (2), got 1"),
        (["omega", "theta $ 2"], "column 7: unexpected `$`"),
    ],
)
def test_bad_expressions_raise_clean_exceptions(dynamics, message):
    with pytest.raises(robust.RobustError) as info:
        robust.Model(**dict(PENDULUM, dynamics=dynamics))
    assert message in str(info.value)
    assert isinstance(info.value, ValueError)


def test_bad_models_raise_clean_exceptions():
    with pytest.raises(robust.RobustError, match="wrong way round"):
        robust.Model(**dict(PENDULUM, controls={"torque": (1.7, -1.7)}))
    with pytest.raises(robust.RobustError, match="used twice"):
        robust.Model(**dict(PENDULUM, params={"omega": 1.0}))
    with pytest.raises(robust.RobustError, match="at `controls.torque`"):
        robust.Model(**dict(PENDULUM, controls={"torque": "big"}))
    wide = robust.Model(states=[f"x{i}" for i in range(9)], dynamics=["0"] * 9, controls=["u"])
    with pytest.raises(robust.RobustError, match=r"not supported \(supported"):
        robust.solve(wide, scenario=dict(PAPER, x0=[0] * 9, goal=[0] * 9))


@pytest.mark.parametrize(
    "change, message",
    [
        ({"robust": {"form": {}}}, "at `robust.form`: invalid type: map, expected the name"),
        (
            {"robust": {"form": [1.0, 2.0, 3.0]}},
            'at `robust.form`: invalid type: sequence, expected the name of a robust form, one of '
            '"objective", "constraint", "epigraph", "propagated" or "off"',
        ),
        ({"robust": {"form": "sideways"}}, "unknown variant `sideways`"),
        ({"horizon": -3}, "at `horizon`"),
        ({"cost": {"Qq": [1.0]}}, "at `cost.Qq`: unknown field `Qq`"),
        ({"x0": [0.0]}, "x0: expected 2 entries, got 1"),
        ({"path": ["omega + speed"]}, "path[0] `omega + speed`: column 9: unknown name `speed`"),
    ],
)
def test_bad_scenario_dicts_raise_clean_exceptions(change, message):
    model = robust.Model(**PENDULUM)
    with pytest.raises(robust.RobustError) as info:
        robust.solve(model, scenario=dict(PAPER, **change))
    assert message in str(info.value)


def test_a_model_needs_a_scenario_and_a_name_must_be_known():
    with pytest.raises(robust.RobustError, match="no default scenario"):
        robust.solve(robust.Model(**PENDULUM))
    with pytest.raises(robust.RobustError, match="unknown model `pendulun`"):
        robust.solve("pendulun")
    with pytest.raises(robust.RobustError, match="registered name"):
        robust.solve(42)


def test_the_gil_is_released_during_a_solve():
    import threading
    import time

    started = threading.Event()
    finished = []

    def work():
        started.set()
        robust.solve("pendulum", scenario=dict(PAPER, horizon=600))
        finished.append(time.perf_counter())

    worker = threading.Thread(target=work)
    worker.start()
    started.wait()
    # This thread runs again while the solve is still going only if the solve let go of the GIL.
    woke = time.perf_counter()
    worker.join()
    assert woke < finished[0]
