"""simulation.json, simulation.png and simulation.gif, written atomically.

Every file goes to a temporary name in the output directory and is renamed into place once
complete (os.replace), so a reader never sees half a file; simulation.json, the data, is
written last. The figures use pyplot, whose backend is the caller's (the CLI picks Agg).

The animation is drawn by MuJoCo's offscreen renderer when an OpenGL backend is selected
(MUJOCO_GL=egl or osmesa, or a display), else by matplotlib; both give a GIF.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..io import atomic_file

FPS = 20                 # frames per second of the animation
DURATION = 3.0           # s, length of the animation (the move in slow motion)


def _atomic(path: Path, write) -> Path:
    """Call write(tmp_path), then rename tmp_path to path; nothing is left on failure."""
    return atomic_file(path, write, suffix=path.suffix)


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


def write_json(path: Path, data: dict) -> Path:
    def write(tmp):
        with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
            json.dump(_jsonable(data), fh, indent=2, allow_nan=False)
            fh.write("\n")

    return _atomic(Path(path), write)


# --- figure -------------------------------------------------------------------------------

def plot_simulation(sim, others=()):
    """Planned vs simulated path, tracking error, torques, joint errors (2 × 2, units).

    others: more replays (e.g. ``sim.cases``) whose errors join the error panel.
    """
    import matplotlib.pyplot as plt

    others = tuple(others) or tuple(sim.cases)
    fig, axs = plt.subplots(2, 2, figsize=(11, 7.5), layout="constrained")
    ax = axs[0, 0]
    runs = (sim,) + others
    k = _magnification(sim.r_plan, max(float(np.max(c.error)) for c in runs))
    ax.plot(1e3 * sim.r_plan[:, 0], 1e3 * sim.r_plan[:, 1], "k-", lw=2.5, alpha=0.35,
            label="planned")
    for i, c in enumerate(runs):
        shown = c.r_plan + k * (c.r_sim - c.r_plan)
        ax.plot(1e3 * shown[:, 0], 1e3 * shown[:, 1], "-", lw=1.2 if i == 0 else 0.8,
                color=f"C{i}", label=c.label or "simulated")
    ax.set(xlabel="x [mm]", ylabel="y [mm]",
           title=f"platform path (deviation from the plan × {k:g})" if k != 1
           else "platform path")
    ax.legend(fontsize=8)

    ax = axs[0, 1]
    t_ms = 1e3 * sim.t
    ax.plot(t_ms, 1e3 * sim.error, "C0-", label=f"{sim.label or 'simulated'} "
            f"(max {sim.max_error_mm:.3g} mm)")
    for i, c in enumerate(others):
        ax.plot(1e3 * c.t, 1e3 * c.error, "-", lw=0.9, color=f"C{i + 1}",
                label=f"{c.label} (max {c.max_error_mm:.3g} mm)")
    ax.set(xlabel="t [ms]", ylabel="|r_sim − r_plan| [mm]", title="tracking error")
    if others:
        ax.set_yscale("log")
        top = max(float(np.max(c.error)) for c in runs)
        ax.set_ylim(bottom=max(1e-4, 1e-3 * 1e3 * top))  # from 1/1000 of the largest
    ax.legend(fontsize=8)

    ax = axs[1, 0]
    for i in range(2):
        ax.plot(t_ms, sim.tau_plan[:, i], "--", color=f"C{i}", lw=1.2, label=f"planned τ{i + 1}")
        ax.step(t_ms, sim.tau_applied[:, i], "-", where="post", color=f"C{i}", lw=0.8,
                alpha=0.8, label=f"applied τ{i + 1}")
    for sign in (1, -1):
        ax.axhline(sign * sim.tau_max, color="0.5", lw=0.8, ls=":")
    ax.set(xlabel="t [ms]", ylabel="τ [N m]",
           title=f"joint torques (peak {sim.torque_peak_ratio:.3f} τ_max)")
    ax.legend(fontsize=8, ncol=2)

    ax = axs[1, 1]
    for i in range(2):
        ax.plot(t_ms, 1e3 * (sim.q_sim[:, i] - sim.q_plan[:, i]), color=f"C{i}",
                label=f"θ{i + 1}")
    ax.set(xlabel="t [ms]", ylabel="θ_sim − θ_plan [mrad]", title="joint error")
    ax.legend(fontsize=8)
    s = sim.settings
    ctrl = (f"PD kp {s.kp or 0:.3g} N m/rad, kd {s.kd or 0:.3g} N m s/rad" if s.closed_loop
            else "open loop")
    fig.suptitle(f"MuJoCo replay{': ' + sim.label if sim.label else ''} — {ctrl}, "
                 f"{s.rate:g} Hz {s.hold}; end error {sim.end_error_mm:.3g} mm")
    return fig


def plot_tracking(runs, ax=None, title: str = "tracking error"):
    """Tracking error |r_sim − r_plan| [mm] over time [ms] of several replays (log scale)."""
    import matplotlib.pyplot as plt

    if ax is None:
        _, ax = plt.subplots(figsize=(8, 4.5), layout="constrained")
    for i, c in enumerate(runs):
        ax.plot(1e3 * c.t, 1e3 * c.error, "-", color=f"C{i}",
                label=f"{c.label} (max {c.max_error_mm:.3g} mm, end {c.end_error_mm:.3g} mm)")
    ax.set_yscale("log")
    top = max(float(np.max(c.error)) for c in runs)
    ax.set_ylim(max(1e-4, 1e-3 * 1e3 * top), 2e3 * top)
    ax.set(xlabel="t [ms]", ylabel="|r_sim − r_plan| [mm]", title=title)
    ax.grid(True, which="major", alpha=0.3)
    ax.legend(fontsize=8)
    return ax.figure


def plot_margins(studies, metric: str = "end_error_mm", ax=None):
    """Bars of one figure of merit (default the end error [mm]) per mismatch case.

    studies: {name: mismatch_study result}; one group of bars per case (no mismatch first),
    one bar per study.
    """
    import matplotlib.pyplot as plt

    units = {"max_error_mm": "max error [mm]", "end_error_mm": "end error [mm]",
             "joint_error_max": "max joint error [rad]",
             "torque_peak_ratio": "peak |τ| / τ_max"}
    if metric not in units:
        raise ValueError(f"metric = {metric!r}: one of {', '.join(units)}")
    if ax is None:
        _, ax = plt.subplots(figsize=(9, 4.5), layout="constrained")
    names = list(studies)
    cases = ["no mismatch"] + [c.label for c in next(iter(studies.values())).cases]
    width = 0.8 / len(names)
    for j, name in enumerate(names):
        st = studies[name]
        values = [st.metrics()[metric]] + [c.metrics()[metric] for c in st.cases]
        x = np.arange(len(values)) + (j - 0.5 * (len(names) - 1)) * width
        ax.bar(x, values, width, color=f"C{j}", label=name)
    ax.set_xticks(np.arange(len(cases)), cases)
    if metric != "torque_peak_ratio":
        ax.set_yscale("log")
    else:
        ax.axhline(1.0, color="0.4", lw=0.8, ls=":")
    ax.set(ylabel=units[metric], title="mismatch study: " + units[metric].split(" [")[0])
    ax.grid(True, axis="y", which="major", alpha=0.3)
    ax.legend(fontsize=8)
    return ax.figure


def _magnification(r_plan, deviation: float) -> float:
    """A round factor (1, 2, 5 × 10ⁿ, ≥ 1) that shows ``deviation`` [m] as ~5 % of the path's
    size."""
    size = float(np.max(np.ptp(r_plan, axis=0)))
    if deviation <= 0 or size <= 0:
        return 1.0
    want = 0.05 * size / deviation
    if want <= 1:
        return 1.0
    exp = 10.0 ** np.floor(np.log10(want))
    return float(max(f for f in (1, 2, 5) if f * exp <= want) * exp)


def _save_png(fig, path: Path) -> Path:
    import matplotlib.pyplot as plt

    try:
        return _atomic(Path(path), lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    finally:
        plt.close(fig)


# --- animation ----------------------------------------------------------------------------

def _frame_times(sim, fps: float, duration: float) -> np.ndarray:
    n = max(2, int(round(fps * duration)))
    return np.linspace(0.0, float(sim.t[-1]), n)


def _frame_rows(sim, times) -> np.ndarray:
    return np.clip(np.searchsorted(sim.t, times - 1e-12), 0, len(sim.t) - 1)


def _matplotlib_frames(sim, robot, times, fps: float = FPS) -> list[np.ndarray]:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    rb = robot
    fig = Figure(figsize=(3.6, 4.2), dpi=80)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.18, 0.1, 0.78, 0.8))
    xs = 1e3 * np.concatenate([sim.r_plan[:, 0], [-rb.e_base - rb.l1, rb.e_base + rb.l1]])
    ax.set_xlim(xs.min() - 40, xs.max() + 40)
    ax.set_ylim(1e3 * float(np.min(sim.r_plan[:, 1])) - 60, 60)
    ax.set_aspect("equal")
    ax.set(xlabel="x [mm]", ylabel="y [mm]")
    ax.plot(1e3 * sim.r_plan[:, 0], 1e3 * sim.r_plan[:, 1], "-", color="0.6", lw=1.5)
    ax.plot([-1e3 * rb.e_base, 1e3 * rb.e_base], [0, 0], "s", color="k", ms=5)
    arms = [ax.plot([], [], "-", color="C1", lw=3.5, solid_capstyle="round")[0] for _ in "12"]
    rods = [ax.plot([], [], "-", color="C0", lw=1.5)[0] for _ in "12"]
    platform = ax.plot([], [], "-", color="C2", lw=5)[0]
    trail = ax.plot([], [], "-", color="C3", lw=1)[0]
    text = ax.set_title("", fontsize=9)
    slow = (len(times) / fps) / max(float(times[-1]), 1e-9)
    frames = []
    for tf, k in zip(times, _frame_rows(sim, times), strict=True):
        r = 1e3 * sim.r_sim[k]
        for i, sigma in enumerate((1.0, -1.0)):
            A = np.array([sigma * rb.e_base, 0.0]) * 1e3
            B = A + 1e3 * rb.l1 * np.array([np.cos(sim.q_sim[k, i]), np.sin(sim.q_sim[k, i])])
            C = r + np.array([sigma * rb.e_platform * 1e3, 0.0])
            arms[i].set_data([A[0], B[0]], [A[1], B[1]])
            rods[i].set_data([B[0], C[0]], [B[1], C[1]])
        platform.set_data([r[0] - 1e3 * rb.e_platform, r[0] + 1e3 * rb.e_platform], [r[1], r[1]])
        trail.set_data(1e3 * sim.r_sim[:k + 1, 0], 1e3 * sim.r_sim[:k + 1, 1])
        text.set_text(f"MuJoCo replay, {slow:.0f}× slower\nt = {1e3 * tf:5.1f} ms, "
                      f"error {1e3 * sim.error[k]:.3f} mm")
        fig.canvas.draw()
        frames.append(np.asarray(fig.canvas.buffer_rgba())[..., :3].copy())
    return frames


def _mujoco_frames(sim, robot, times, width=288, height=336) -> list[np.ndarray]:
    import mujoco

    from .model import MujocoDiamond

    md = MujocoDiamond(robot)
    m, d = md.model, md.data
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    y_low = float(np.min(sim.r_plan[:, 1])) - 0.08      # the view: base to below the path
    y_high = 0.08
    half_w = max(robot.e_base + robot.l1, float(np.max(np.abs(sim.r_plan[:, 0])))) + 0.05
    tan = np.tan(np.radians(0.5 * m.vis.global_.fovy))
    cam.lookat[:] = (0.0, 0.5 * (y_low + y_high), 0.0)
    cam.distance = max((y_high - y_low) / (2 * tan), 2 * half_w * height / width / (2 * tan))
    cam.azimuth = 90.0     # looking down −z with x to the right, y up
    cam.elevation = -90.0
    every = max(1, len(sim.t) // 80)
    path = np.column_stack([sim.r_plan[::every], np.zeros(len(sim.r_plan[::every]))])
    frames = []
    with mujoco.Renderer(m, height, width) as renderer:
        for k in _frame_rows(sim, times):
            md.set_state(sim.qpos[k], np.zeros(6))
            mujoco.mj_kinematics(m, d)
            renderer.update_scene(d, camera=cam)
            scene = renderer.scene
            for a, b in zip(path[:-1], path[1:], strict=True):  # the planned path, thin lines
                if scene.ngeom >= scene.maxgeom:
                    break
                g = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_LINE, np.zeros(3), np.zeros(3),
                                    np.eye(3).ravel(), np.array([0.4, 0.4, 0.4, 1.0], "f4"))
                mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_LINE, 2.0, a, b)
                scene.ngeom += 1
            frames.append(renderer.render().copy())
    return frames


def gl_available() -> bool:
    """Whether MuJoCo's offscreen renderer is worth trying (an OpenGL backend is chosen)."""
    return bool(os.environ.get("MUJOCO_GL") or os.environ.get("DISPLAY")
                or os.environ.get("WAYLAND_DISPLAY"))


def animation_frames(sim, robot, backend: str = "auto", fps: float = FPS,
                     duration: float = DURATION) -> tuple[list[np.ndarray], str]:
    """The frames (RGB arrays) of the robot's replay, slowed to ``duration`` s; and the
    backend used ("mujoco" or "matplotlib")."""
    times = _frame_times(sim, fps, duration)
    if backend not in ("auto", "mujoco", "matplotlib"):
        raise ValueError(f"backend = {backend!r}: auto, mujoco or matplotlib")
    if backend == "mujoco" or (backend == "auto" and gl_available()):
        try:
            return _mujoco_frames(sim, robot, times), "mujoco"
        except Exception:  # no usable OpenGL context: mujoco.FatalError and kin
            if backend == "mujoco":
                raise
    return _matplotlib_frames(sim, robot, times, fps), "matplotlib"


def save_gif(frames, path: Path, fps: float = FPS) -> Path:
    """The frames as a looping GIF (adaptive palette, 64 colours)."""
    from PIL import Image

    images = [Image.fromarray(f).quantize(colors=64, method=Image.Quantize.MEDIANCUT)
              for f in frames]

    def write(tmp):
        images[0].save(tmp, format="GIF", save_all=True, append_images=images[1:],
                       duration=int(round(1000 / fps)), loop=0, optimize=True)

    return _atomic(Path(path), write)


def write_outputs(sim, out_dir, robot=None, animation: bool = True,
                  backend: str = "auto") -> list[Path]:
    """simulation.png, simulation.gif (animation=True) and simulation.json into out_dir.

    robot: the config's Robot (for the animation; default the one the replay carries).
    Returns the paths written. Without the animation, a simulation.gif of an earlier run is
    removed (it would show another replay).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    robot = robot or sim.robot
    written = [_save_png(plot_simulation(sim), out / "simulation.png")]
    summary = sim.summary()
    if animation:
        frames, used = animation_frames(sim, robot, backend=backend)
        written.append(save_gif(frames, out / "simulation.gif"))
        summary["animation"] = {"file": "simulation.gif", "renderer": used, "fps": FPS,
                                "frames": len(frames),
                                "slow_motion": DURATION / float(sim.t[-1])}
    elif (out / "simulation.gif").exists():
        (out / "simulation.gif").unlink()
    written.append(write_json(out / "simulation.json", summary))
    return written
