"""Replay a planned trajectory in MuJoCo before it goes to the robot.

    from diamond_ocp import load_config, solve
    from diamond_ocp import simulate as sim
    problem = load_config("configs/battery.yaml")
    columns = solve(problem, method="jerk").sample(1000)
    kp, kd = sim.default_pd(problem, columns)             # weak joint PD, 8 Hz
    run = sim.mismatch_study(problem, columns, kp=kp, kd=kd)
    run.max_error_mm, run.end_error_mm, [c.label for c in run.cases]
    sim.write_outputs(run, "out/battery/simulate")

MuJoCo is an optional dependency (``pip install 'diamond_ocp[sim]'``): it is imported inside
the functions that run it, never by ``import diamond_ocp`` nor by importing this package;
without it they raise MissingMuJoCo (an ImportError and a DiamondError, exit status 2).

Modules: model (the MJCF of the Diamond, plan states, MuJoCo's inverse dynamics), replay
(the controller loop, mismatch study, default PD), outputs (simulation.json/.png/.gif),
cli (the ``simulate`` subcommand: ``add_parser``, ``run``).
"""

from __future__ import annotations

from ._mujoco import PIP, MissingMuJoCo, require_mujoco
from .cli import add_parser, run
from .model import MujocoDiamond, Numerics, mjcf
from .outputs import plot_margins, plot_simulation, plot_tracking, write_outputs
from .replay import (DEFAULT_BANDWIDTH, DEFAULT_DAMPING, HOLDS, Settings, SimulationResult,
                     default_pd, mismatch_study, simulate)

__all__ = ["DEFAULT_BANDWIDTH", "DEFAULT_DAMPING", "HOLDS", "MissingMuJoCo", "MujocoDiamond",
           "Numerics", "PIP", "Settings", "SimulationResult", "add_parser", "default_pd",
           "mismatch_study", "mjcf", "plot_margins", "plot_simulation", "plot_tracking",
           "require_mujoco", "run", "simulate", "write_outputs"]
