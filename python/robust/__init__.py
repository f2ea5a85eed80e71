"""Robust trajectory optimisation with a local feedback policy, from Python.

A trajectory and a time-invariant feedback gain ``W`` are optimised together as one nonlinear
program whose robust term bounds how far one step of the closed loop stretches an ellipsoid of
deviations (Kolaric et al., ICRA 2020). The solver is the library's own sparse interior-point
method, in Rust; this package calls it with the GIL released.

* :func:`models` lists the built-in robots; :class:`Model` defines one from expressions, with
  exact derivatives (dual numbers run the compiled expressions).
* :func:`solve` returns a :class:`Solution` (status, objective, gain and trajectory as numpy
  arrays); :func:`simulate` adds the Monte Carlo of the closed loop against open loop and TVLQR.
* :func:`sweep` solves at every point of a grid of scenario values (``robust.alpha``,
  ``robust.S``, ``x0``, ``seed``, ``params.m``, ...): on this machine's cores through the Rust
  sweep, or over a Dask distributed cluster when given its ``Client``.
* Scenario dicts have the fields of a TOML scenario file (``horizon``, ``dt``, ``x0``, ``goal``,
  ``cost``, ``robust``, ``bounds``, ``path``, ...). Mistakes raise :class:`RobustError` (a
  ``ValueError``) with the library's message, naming the key (``robust.form``).
"""

from ._robust import (
    Model,
    RobustError,
    Simulation,
    Solution,
    models,
    supported_sizes,
)
from ._robust import simulate as _simulate
from ._robust import solve as _solve
from ._robust import sweep as _sweep
from ._robust import sweep_point as _sweep_point
from ._robust import sweep_points as _sweep_points

__all__ = [
    "Model",
    "RobustError",
    "Simulation",
    "Solution",
    "models",
    "simulate",
    "solve",
    "supported_sizes",
    "sweep",
]


def _plain(value):
    """``value`` with numpy arrays and scalars turned into lists and floats, tuples into lists."""
    if hasattr(value, "tolist") and callable(value.tolist):
        return value.tolist()
    if isinstance(value, dict):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(item) for item in value]
    return value


def solve(model, scenario=None, settings=None, params=None, log=False):
    """Solve the robust trajectory problem of ``model``.

    ``model`` is a registered name (see :func:`models`) or a :class:`Model`. ``scenario`` is a
    dict with a TOML scenario's fields (a registered model's default scenario when omitted);
    ``settings`` maps solver options, by their IPOPT names, to values (``{"max_iter": 200}``);
    ``params`` overrides model parameters. With ``log=True`` the solver's iteration log goes to
    ``sys.stdout``. Raises :class:`RobustError` on bad input.
    """
    return _solve(model, _plain(scenario), settings, _plain(params), log)


def simulate(
    model,
    scenario=None,
    settings=None,
    params=None,
    samples=12,
    seed=0,
    saturate=False,
    log=False,
):
    """Solve, then run the seeded Monte Carlo of the closed loop against open loop and TVLQR.

    The arguments are those of :func:`solve`, plus the number of noisy rollouts, the seed of the
    noise (the scenario's ``noise``) and whether the applied controls are clipped to the control
    bounds. Returns a :class:`Simulation`: ``.solution`` and ``.report``, a dict with the
    per-step error statistics of ``closed_loop``, ``open_loop`` and ``tvlqr``.
    """
    return _simulate(
        model, _plain(scenario), settings, _plain(params), samples, seed, saturate, log
    )


def _solve_point(point, model, scenario, settings, simulate):
    """One point of a distributed sweep (what a Dask worker runs); a plain dict."""
    return _sweep_point(model, point, scenario, settings, simulate)


def sweep(
    model,
    scenario=None,
    grid=None,
    settings=None,
    simulate=None,
    client=None,
    threads=0,
):
    """Solve ``model`` at every point of ``grid``; a list of result dicts in grid order.

    ``grid`` maps sweep keys to lists of values; the points are their cartesian product, the
    first key outermost. A key is a scenario field as a scenario file names it
    (``"robust.alpha"``, ``"robust.S"``, ``"x0"``, ``"goal"``, ``"horizon"``, ``"dt"``,
    ``"robust.form"``, ``"cost.Q"``, ...), ``"seed"`` (the Monte Carlo's seed) or
    ``"params.NAME"`` (a model parameter). ``scenario`` is the base scenario (a registered
    model's default when omitted) and ``settings`` the solver options, as for :func:`solve`.
    ``simulate`` asks for a Monte Carlo at each point: ``True`` or a dict of ``samples``
    (default 12), ``seed`` (default 0) and ``saturate`` (default ``False``).

    Every point is checked before the first solve (a value that does not fit its key or the
    model raises :class:`RobustError`); a point that does not converge is a result with its
    status. Without ``client`` the points are solved on ``threads`` threads of the Rust sweep
    (0: one per core) with the GIL released. With a ``dask.distributed.Client`` each point is
    a task of ``client.map`` (``model`` and the results pickle); the results are the same as
    the local ones.

    Each result has ``index``, ``point`` (key to value), ``status``, ``converged``,
    ``iterations``,
    ``objective``, ``gain`` (``nu`` rows of ``nx``), ``max_d_max``, ``solve_seconds``,
    ``monte_carlo`` (``None``, or ``samples``, ``seed`` and the ``closed_loop``, ``open_loop``
    and ``tvlqr`` tracking errors: ``final_mean``, ``final_std``, ``mean``, ``diverged``) and
    ``error`` (why a point with status ``"error"`` has no solution).
    """
    scenario = _plain(scenario)
    grid = _plain(grid)
    settings = _plain(settings)
    simulate = _plain(simulate)
    if client is None:
        return _sweep(model, scenario, grid, settings, simulate, threads)
    points = _sweep_points(model, scenario, grid, settings, simulate)
    futures = client.map(
        _solve_point,
        points,
        model=model,
        scenario=scenario,
        settings=settings,
        simulate=simulate,
        pure=False,
    )
    return client.gather(futures)
