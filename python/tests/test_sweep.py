"""Sweeps from Python: the Rust sweep on local threads and a Dask distributed cluster agree."""

import pickle

import pytest
from dask.distributed import Client, LocalCluster

import robust
from test_robust import PENDULUM

# The pendulum held near its bottom: 30 stages, short solves.
BASE = {
    "horizon": 30,
    "dt": 0.05,
    "x0": [0.5, 0.0],
    "goal": [0.0, 0.0],
    "terminal_constraint": True,
    "hessian": "exact",
    "cost": {"Q": [1.0, 0.1], "R": [0.1]},
    "robust": {"form": "objective", "alpha": 1.0, "S": [1.0, 5.5]},
    "noise": {"kind": "uniform", "half_width": [0.05, 0.02]},
}

GRID = {"robust.alpha": [0.0, 1.0, 10.0], "x0": [[0.5, 0.0], [-1.0, 0.5]]}


def untimed(results):
    return [{k: v for k, v in r.items() if k != "solve_seconds"} for r in results]


def test_a_local_sweep_solves_each_point_as_solve_does():
    model = robust.Model(**PENDULUM)
    results = robust.sweep(model, BASE, GRID)
    assert [r["index"] for r in results] == list(range(6))
    assert [r["point"] for r in results][:2] == [
        {"robust.alpha": 0.0, "x0": [0.5, 0.0]},
        {"robust.alpha": 0.0, "x0": [-1.0, 0.5]},
    ]
    for r in results:
        scenario = dict(BASE, x0=r["point"]["x0"])
        scenario["robust"] = dict(BASE["robust"], alpha=r["point"]["robust.alpha"])
        sol = robust.solve(model, scenario=scenario)
        assert r["status"] == sol.status == "optimal" and r["converged"]
        assert r["iterations"] == sol.iterations
        assert r["objective"] == sol.objective
        assert r["gain"] == sol.gain.tolist()
        assert r["max_d_max"] == max(sol.d_max)
        assert r["monte_carlo"] is None and r["error"] is None


def test_results_do_not_depend_on_the_threads_and_pickle():
    one = robust.sweep("pendulum", BASE, GRID, simulate={"samples": 4}, threads=1)
    two = robust.sweep("pendulum", BASE, GRID, simulate={"samples": 4}, threads=2)
    assert untimed(one) == untimed(two)
    assert one[3]["monte_carlo"]["samples"] == 4
    assert pickle.loads(pickle.dumps(one)) == one


def test_a_model_pickles_into_the_same_model():
    model = robust.Model(**dict(PENDULUM, states={"theta": (-10.0, 10.0), "omega": (-20.0, 20.0)}))
    copy = pickle.loads(pickle.dumps(model))
    assert isinstance(copy, robust.Model)
    assert (copy.name, copy.states, copy.controls, copy.params) == (
        model.name,
        model.states,
        model.controls,
        model.params,
    )
    assert copy.dynamics([0.3, 0.1], [0.5]) == model.dynamics([0.3, 0.1], [0.5])
    assert robust.solve(copy, BASE).objective == robust.solve(model, BASE).objective


def test_a_point_that_does_not_converge_is_a_result_with_its_status():
    results = robust.sweep("pendulum", grid={"robust.alpha": [1.0, 10.0]}, settings={"max_iter": 3})
    assert [r["status"] for r in results] == ["maximum_iterations_exceeded"] * 2
    assert [r["iterations"] for r in results] == [3, 3]
    assert not any(r["converged"] for r in results)


@pytest.mark.parametrize(
    "grid, simulate, message",
    [
        ({"robust.alfa": [1.0]}, None, "unknown sweep key `robust.alfa`; expected `seed`"),
        ({"robust.alpha": []}, None, "axis `robust.alpha` has no values"),
        ({"robust.alpha": ["ten"]}, None, 'point 0 (robust.alpha = "ten"): at `robust.alpha`'),
        ({"x0": [[0.0]]}, None, "point 0 (x0 = [0.0]): x0: expected 2 entries, got 1"),
        ({"params.mass": [1.0]}, None, "point 0 (params.mass = 1.0)"),
        ({"seed": [0, 1]}, None, "the sweep needs a simulation"),
        ({"seed": [0]}, {"samples": 0}, "the number of Monte Carlo samples must be positive"),
        ({"seed": [0]}, {"sample": 3}, "invalid simulate: at `sample`: unknown field"),
        ([1.0], None, "grid must be a dict"),
    ],
)
def test_bad_grids_raise_before_any_solve(grid, simulate, message):
    with pytest.raises(robust.RobustError) as info:
        robust.sweep("pendulum", BASE, grid, simulate=simulate)
    assert message in str(info.value)


@pytest.fixture(scope="module")
def client():
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster, Client(cluster) as client:
        yield client


def test_a_dask_sweep_equals_the_local_sweep(client):
    model = robust.Model(**PENDULUM)
    grid = dict(GRID, seed=[0, 7])
    simulate = {"samples": 4}
    local = robust.sweep(model, BASE, grid, simulate=simulate)
    distributed = robust.sweep(model, BASE, grid, simulate=simulate, client=client)
    assert len(distributed) == len(local) == 12
    assert [r["point"] for r in distributed] == [r["point"] for r in local]
    for d, r in zip(distributed, local):
        assert d["status"] == r["status"] == "optimal"
        assert d["objective"] == pytest.approx(r["objective"], rel=1e-12)
        assert d["monte_carlo"]["seed"] == r["point"]["seed"]
    # In fact every number is the same: the points ran the same code on other processes.
    assert untimed(distributed) == untimed(local)
    # The cluster has its two worker processes.
    assert len(client.scheduler_info()["workers"]) == 2


def test_a_dask_sweep_checks_every_point_before_submitting(client):
    with pytest.raises(robust.RobustError, match="point 1"):
        robust.sweep("pendulum", BASE, {"x0": [[0.0, 0.0], [1.0]]}, client=client)


def test_the_gil_is_released_during_a_local_sweep():
    import threading
    import time

    from test_robust import PAPER

    started = threading.Event()
    finished = []

    def work():
        started.set()
        robust.sweep("pendulum", dict(PAPER, horizon=300), {"robust.alpha": [10.0, 12.0]})
        finished.append(time.perf_counter())

    worker = threading.Thread(target=work)
    worker.start()
    started.wait()
    # This thread runs again while the sweep is still going only if it let go of the GIL.
    woke = time.perf_counter()
    worker.join()
    assert woke < finished[0]
