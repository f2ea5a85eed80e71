"""Robust trajectory optimisation with a local feedback policy, from Python.

A trajectory and a time-invariant feedback gain ``W`` are optimised together as one nonlinear
program whose robust term bounds how far one step of the closed loop stretches an ellipsoid of
deviations (Kolaric et al., ICRA 2020). The solver is the library's own sparse interior-point
method, in Rust; this package calls it with the GIL released.

* :func:`models` lists the built-in robots; :class:`Model` defines one from expressions, with
  exact derivatives (dual numbers run the compiled expressions).
* :func:`solve` returns a :class:`Solution` (status, objective, gain and trajectory as numpy
  arrays); :func:`simulate` adds the Monte Carlo of the closed loop against open loop and TVLQR.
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

__all__ = [
    "Model",
    "RobustError",
    "Simulation",
    "Solution",
    "models",
    "simulate",
    "solve",
    "supported_sizes",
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
