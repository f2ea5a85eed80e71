"""The paper's pendulum swing-up (Kolaric et al., ICRA 2020, section IV-A) from Python.

Run from the repository root after ``pip install ./python``:

    python python/examples/pendulum.py            # prints the figures of the solve
    python python/examples/pendulum.py --plot     # and draws them (needs matplotlib)

The robot is written as expressions, solved with the robust term in the objective, then
simulated under the paper's noise against open loop and TVLQR.
"""

import argparse
import math

import robust

# %% The robot: one expression per state derivative; derivatives are exact (dual numbers).
pendulum = robust.Model(
    states=["theta", "omega"],
    controls={"torque": (-1.7, 1.7)},
    params={"m": 1.0, "l": 0.5, "b": 0.1, "g": 9.81},
    dynamics=["omega", "(torque - b*omega - m*g*l*sin(theta)) / (m*l^2)"],
    name="pendulum",
)

# %% The paper's problem: N = 120, dt = 1/30, swing-up to the top, alpha = 10, S = diag(1, 5.5).
scenario = {
    "horizon": 120,
    "dt": 1 / 30,
    "integrator": "euler",
    "x0": [0.0, 0.0],
    "goal": [math.pi, 0.0],
    "terminal_constraint": True,
    "hessian": "exact",
    "cost": {"Q": [1.0, 0.1], "R": [0.1]},
    "robust": {"form": "objective", "alpha": 10.0, "S": [1.0, 5.5], "P": [1.0, 1.0]},
    "noise": {"kind": "uniform", "half_width": [0.2, 0.05]},
}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plot", action="store_true", help="draw the figures with matplotlib")
    parser.add_argument("--log", action="store_true", help="print the solver's iteration log")
    args = parser.parse_args()

    # %% Solve and simulate (the solve runs in Rust, without the GIL).
    sim = robust.simulate(pendulum, scenario=scenario, samples=12, seed=0, log=args.log)
    sol = sim.solution
    print(f"status     {sol.status}")
    print(f"objective  {sol.objective:.10g}")
    print(f"iterations {sol.iterations}")
    print(f"gain W     {sol.gain.tolist()}")
    print(f"max d_max  {sol.d_max.max():.6f}")
    for policy in ("closed_loop", "open_loop", "tvlqr"):
        final = sim.report[policy]["statistics"]["norm"]["mean"][-1]
        print(f"{policy:<11} final |dx| mean {final:.4f}")

    if args.plot:
        plot(sol, sim.report)


def plot(sol, report):
    """The trajectory, the control and the Monte Carlo error norms, as in the paper's figures."""
    try:
        import matplotlib.pyplot as plt
    except ImportError:
        raise SystemExit("--plot needs matplotlib: pip install matplotlib")
    t = [k * scenario["dt"] for k in range(len(sol.states))]
    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    axes[0].plot(t, sol.states[:, 0], label="theta [rad]")
    axes[0].plot(t, sol.states[:, 1], label="omega [rad/s]")
    axes[0].legend()
    axes[1].step(t[:-1], sol.controls[:, 0], where="post", label="torque [N m]")
    axes[1].axhline(1.7, color="grey", linestyle=":")
    axes[1].axhline(-1.7, color="grey", linestyle=":")
    axes[1].legend()
    for policy, label in (("closed_loop", "closed loop W"), ("open_loop", "open loop"), ("tvlqr", "TVLQR")):
        axes[2].plot(t, report[policy]["statistics"]["norm"]["mean"], label=label)
    axes[2].set_ylabel("mean |dx|")
    axes[2].set_xlabel("time [s]")
    axes[2].legend()
    fig.tight_layout()
    plt.show()


if __name__ == "__main__":
    main()
