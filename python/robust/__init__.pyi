"""Type stubs of the ``robust`` package."""

from typing import Any, Mapping, Optional, Sequence, Tuple, TypedDict, Union

import numpy as np
import numpy.typing as npt

Bounds = Tuple[float, float]
Variables = Union[Sequence[str], Mapping[str, Bounds]]

class RobustError(ValueError):
    """A bad model, expression, scenario or setting, or a solve the library refused."""

class Model:
    """A robot defined by expressions, compiled once; derivatives are exact (dual numbers)."""

    def __init__(
        self,
        states: Variables,
        dynamics: Sequence[str],
        controls: Optional[Variables] = None,
        params: Optional[Mapping[str, float]] = None,
        name: Optional[str] = None,
    ) -> None: ...
    @property
    def name(self) -> str: ...
    @property
    def states(self) -> list[str]: ...
    @property
    def controls(self) -> list[str]: ...
    @property
    def params(self) -> dict[str, float]: ...
    def dynamics(self, x: Sequence[float], u: Sequence[float]) -> list[float]:
        """``xdot = f(x, u)`` at one point."""

class Solution:
    """The result of a solve."""

    status: str
    objective: float
    iterations: int
    gain: npt.NDArray[np.float64]
    states: npt.NDArray[np.float64]
    controls: npt.NDArray[np.float64]
    d_max: npt.NDArray[np.float64]
    solve_seconds: float

class Simulation:
    """The result of :func:`simulate`."""

    solution: Solution
    report: dict[str, Any]

def models() -> list[dict[str, Any]]:
    """The built-in robots: name, nx, nu, states, controls, params, doc."""

def supported_sizes() -> list[Tuple[int, int]]:
    """The ``(nx, nu)`` pairs a :class:`Model` may have."""

def solve(
    model: Union[str, Model],
    scenario: Optional[Mapping[str, Any]] = None,
    settings: Optional[Mapping[str, Any]] = None,
    params: Optional[Mapping[str, float]] = None,
    log: bool = False,
) -> Solution:
    """Solve the robust trajectory problem of ``model``."""

def simulate(
    model: Union[str, Model],
    scenario: Optional[Mapping[str, Any]] = None,
    settings: Optional[Mapping[str, Any]] = None,
    params: Optional[Mapping[str, float]] = None,
    samples: int = 12,
    seed: int = 0,
    saturate: bool = False,
    log: bool = False,
) -> Simulation:
    """Solve, then run the Monte Carlo of the closed loop against open loop and TVLQR."""

class ErrorSummary(TypedDict):
    """The tracking error of one policy in a point's Monte Carlo."""

    final_mean: float
    final_std: float
    mean: float
    diverged: int

class SweepMonteCarlo(TypedDict):
    """A point's Monte Carlo: the optimised policy, open loop and TVLQR on the same draws."""

    samples: int
    seed: int
    closed_loop: ErrorSummary
    open_loop: ErrorSummary
    tvlqr: ErrorSummary

class SweepResult(TypedDict):
    """One point of :func:`sweep` (a plain, picklable dict)."""

    index: int
    point: dict[str, Any]
    status: str
    converged: bool
    iterations: int
    objective: float
    gain: list[list[float]]
    max_d_max: Optional[float]
    solve_seconds: float
    monte_carlo: Optional[SweepMonteCarlo]
    error: Optional[str]

def sweep(
    model: Union[str, Model],
    scenario: Optional[Mapping[str, Any]] = None,
    grid: Optional[Mapping[str, Sequence[Any]]] = None,
    settings: Optional[Mapping[str, Any]] = None,
    simulate: Union[None, bool, Mapping[str, Any]] = None,
    client: Optional[Any] = None,
    threads: int = 0,
) -> list[SweepResult]:
    """Solve at every point of ``grid`` (the cartesian product of its values, first key
    outermost): on ``threads`` local threads (0: one per core), or as tasks of a
    ``dask.distributed.Client``; the results in grid order."""
