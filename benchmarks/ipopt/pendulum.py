"""The `robust bench` program solved by IPOPT through CasADi, for a side-by-side
comparison in the same hour on the same machine.

Optional: nothing of the workspace depends on it, and CasADi is not a dependency of the project.
Set-up and run (outside the project's environments):

    python3 -m venv /tmp/casadi-venv && /tmp/casadi-venv/bin/pip install casadi numpy
    /tmp/casadi-venv/bin/python benchmarks/ipopt/pendulum.py --horizons 120,1000,10000

The program is `robust bench --robust on`'s (docs/benchmarks.md): the default pendulum scenario
(explicit Euler, dt = 1/30, swing-up from [0, 0] with the terminal constraint x_N = [pi, 0],
stage cost (x - x_g)^T diag(1, 0.1) (x - x_g) + 0.1 u^2, |u| <= 1.7, alpha = 10,
S = diag(1, 5.5), P = I) at a longer horizon, the gain W free, the exact Hessian, every variable
starting at zero:

    min  sum_k [cost(x_k, u_k) + alpha lambda_max(S^-1/2 M_k^T P M_k S^-1/2)],
    M_k = A_k + B_k W,  s.t.  x_0 = [0, 0],  x_{k+1} = F(x_k, u_k),  x_N = [pi, 0].

For two states the largest eigenvalue of the symmetric [[a, b], [b, c]] is
(a + c) / 2 + sqrt(((a - c) / 2)^2 + b^2), so CasADi differentiates it exactly (away from a
repeated eigenvalue, as the program's own `d_max`). Each row prints IPOPT's iterations, its
objective (compare with `robust bench`'s to the printed digits), the wall clock of the solver
call (`solver_seconds`, callbacks included), the seconds in the callbacks, and the time to build
the model, as one JSON line per horizon (the fastest of `--repeat` solves).
"""

import argparse
import json
import math
import time

import casadi as ca

DT = 1.0 / 30.0
M, L, B, G = 1.0, 0.5, 0.1, 9.81
ALPHA = 10.0
Q = (1.0, 0.1)
R = 0.1
U_MAX = 1.7
S_INV_SQRT = (1.0, 1.0 / math.sqrt(5.5))
GOAL = (math.pi, 0.0)


def stage_functions():
    """The Euler step F(x, u) and the stage's objective (cost plus alpha d_max) as functions."""
    x = ca.SX.sym("x", 2)
    u = ca.SX.sym("u", 1)
    w = ca.SX.sym("w", 1, 2)
    f = ca.vertcat(x[1], (u - B * x[1] - M * G * L * ca.sin(x[0])) / (M * L * L))
    step = x + DT * f
    a = ca.jacobian(step, x)
    b = ca.jacobian(step, u)
    m = a + b @ w
    s = ca.diag(ca.DM(S_INV_SQRT))
    h = s @ m.T @ m @ s  # P = I
    half_trace = (h[0, 0] + h[1, 1]) / 2
    half_gap = (h[0, 0] - h[1, 1]) / 2
    d_max = half_trace + ca.sqrt(half_gap**2 + h[0, 1] ** 2)
    dx = x - ca.DM(GOAL)
    cost = Q[0] * dx[0] ** 2 + Q[1] * dx[1] ** 2 + R * u[0] ** 2
    return (
        ca.Function("step", [x, u], [step]),
        ca.Function("stage", [x, u, w], [cost + ALPHA * d_max]),
    )


def ipopt_program(n):
    """The NLP over z = [x_0, u_0, x_1, u_1, ..., x_N, W] and its bounds."""
    step, stage = stage_functions()
    xs = [ca.MX.sym(f"x{k}", 2) for k in range(n + 1)]
    us = [ca.MX.sym(f"u{k}", 1) for k in range(n)]
    w = ca.MX.sym("w", 1, 2)
    z = []
    for k in range(n):
        z += [xs[k], us[k]]
    z += [xs[n], ca.reshape(w, 2, 1)]
    x_all = ca.horzcat(*xs[:n])
    u_all = ca.horzcat(*us)
    objective = ca.sum2(stage.map(n)(x_all, u_all, ca.repmat(w, 1, n)))
    defects = ca.horzcat(*xs[1:]) - step.map(n)(x_all, u_all)
    g = ca.vertcat(xs[0], ca.vec(defects), xs[n] - ca.DM(GOAL))
    lbz, ubz = [], []
    for _ in range(n):
        lbz += [-ca.inf, -ca.inf, -U_MAX]
        ubz += [ca.inf, ca.inf, U_MAX]
    lbz += [-ca.inf] * 4
    ubz += [ca.inf] * 4
    nlp = {"x": ca.vertcat(*z), "f": objective, "g": g}
    return nlp, lbz, ubz


def solve_ipopt(n):
    """One IPOPT solve at horizon `n` from the all-zero start: its figures as a dict."""
    t0 = time.perf_counter()
    nlp, lbz, ubz = ipopt_program(n)
    opts = {"expand": True, "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes"}
    solver = ca.nlpsol("solver", "ipopt", nlp, opts)
    built = time.perf_counter() - t0
    t1 = time.perf_counter()
    sol = solver(x0=0.0, lbx=lbz, ubx=ubz, lbg=0.0, ubg=0.0)
    wall = time.perf_counter() - t1
    st = solver.stats()
    callbacks = sum(v for k, v in st.items() if k.startswith("t_wall_nlp_"))
    return {
        "solver": "ipopt",
        "horizon": n,
        "status": st["return_status"],
        "iterations": st["iter_count"],
        "objective": float(sol["f"]),
        "solver_seconds": wall,
        "callback_seconds": callbacks,
        "build_seconds": built,
    }


def main():
    """Solves each horizon `--repeat` times and prints the fastest solve's figures."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--horizons", default="120,1000,10000")
    ap.add_argument("--repeat", type=int, default=3, help="solves per horizon; the fastest kept")
    args = ap.parse_args()
    for n in (int(h) for h in args.horizons.split(",")):
        runs = [solve_ipopt(n) for _ in range(args.repeat)]
        best = min(runs, key=lambda r: r["solver_seconds"])
        print(json.dumps(best))


if __name__ == "__main__":
    main()
