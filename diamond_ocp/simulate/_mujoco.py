"""MuJoCo, the optional dependency: imported here on demand, with a one-line hint if absent."""

from __future__ import annotations

from ..errors import DiamondError

PIP = "pip install 'diamond_ocp[sim]'"


class MissingMuJoCo(DiamondError, ImportError):
    """MuJoCo is not installed (an optional dependency): exit status 2."""

    exit_status = 2


def require_mujoco():
    """The mujoco module, or MissingMuJoCo naming the pip command."""
    try:
        import mujoco
    except ImportError as exc:
        raise MissingMuJoCo(f"simulate needs MuJoCo, which is not installed: {PIP}") from exc
    return mujoco
