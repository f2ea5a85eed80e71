"""Type stubs of the ``robust`` package."""

from typing import Any, Mapping, Optional, Sequence, Tuple, Union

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
