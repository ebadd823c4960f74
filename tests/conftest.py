"""Shared fixtures: the battery problem and variants covering the acceptance cases."""

from pathlib import Path

import pytest

from diamond_ocp import load_config

ROOT = Path(__file__).resolve().parents[1]
BATTERY = ROOT / "configs" / "battery.yaml"


@pytest.fixture(scope="session")
def battery():
    return load_config(BATTERY)


def variants(problem):
    """Valid tasks beyond the battery config, by name (the planner's acceptance cases)."""
    return {
        "battery": problem,
        "right_to_left": problem.replace(path={"pick": [0.1525, -0.72], "place": [-0.1525, -0.72]}),
        "unequal_heights": problem.replace(path={"pick": [-0.20, -0.70], "place": [0.10, -0.76],
                                                 "lift": 0.03, "corner": 0.01}),
        "off_centre_big_corner": problem.replace(
            path={"pick": [0.05, -0.65], "place": [0.30, -0.62], "lift": 0.06, "corner": 0.02}),
        "heavy_payload_weak_motor": problem.replace(robot={"m_payload": 0.5},
                                                    limits={"tau_max": 12.0, "qd_max": 8.0}),
        "bigger_robot": problem.replace(
            robot={"l1": 0.35, "l2": 0.80, "e_base": 0.12, "e_platform": 0.04, "I_arm": 0.09,
                   "m_arm": 1.4, "l_c": 0.17},
            path={"pick": [-0.2, -0.95], "place": [0.25, -0.95], "lift": 0.04, "corner": 0.015}),
        # the left arm passes theta = -pi (pointing left) on the traverse
        "arm_through_pi": problem.replace(path={"pick": [-0.15, -0.56], "place": [0.15, -0.56],
                                                "lift": 0.05, "corner": 0.015}),
        "no_velocity_limit": problem.replace(limits={"qd_max": None}),
    }


def kinds(problem):
    """Tasks of different kinds for the accuracy claims: the variants above plus one whose
    joint-speed limit binds along most of a long traverse and a heavy payload (1 kg, twice
    the heavy variant's) on motors with little torque to spare over gravity."""
    return {**variants(problem),
            "velocity_bound": problem.replace(limits={"qd_max": 3.0},
                                              path={"pick": [-0.25, -0.72],
                                                    "place": [0.25, -0.72]}),
            "heavy": problem.replace(robot={"m_payload": 1.0}, limits={"tau_max": 14.0})}
