"""Figures (PNG) of a result, a sweep, a study. matplotlib is imported here only.

Where pyplot is already in use (a notebook, an interactive session) the figures are pyplot
figures, shown as usual; otherwise (the command line) plain Agg figures, without loading
pyplot. Curves are drawn from the verification samples of a result (Result.dense), not
from the export rate.
"""

from __future__ import annotations

import os
import pickle
import signal
import sys
from pathlib import Path

import numpy as np

from .config import unit
from .limits import active_limits
from .mpvc import mpvc
from .result import ACTIVE_TOL, Result

PLOT_FILES = ("path.png", "phase_plane.png", "joints.png", "path_derivatives.png",
              "limits.png", "active_constraints.png")


class _Figures:
    """subplots() and close() through pyplot where it is loaded, else without it."""

    @staticmethod
    def subplots(*args, **kwargs):
        if "matplotlib.pyplot" in sys.modules:
            return sys.modules["matplotlib.pyplot"].subplots(*args, **kwargs)
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        fig = Figure(figsize=kwargs.pop("figsize", None))
        FigureCanvasAgg(fig)
        axes = fig.subplots(*args, **kwargs)
        return fig, axes

    @staticmethod
    def close(fig):
        if "matplotlib.pyplot" in sys.modules:
            sys.modules["matplotlib.pyplot"].close(fig)


def _plt():
    return _Figures


def draw_robot(ax, model, r, color="0.3", alpha=1.0, label=None) -> None:
    """Draw the Diamond at platform position r: base, arms, distal rods, platform
    (``label``: a legend entry for this pose)."""
    rb = model.robot
    q = np.asarray(model.ik(r)).ravel()
    for i, sigma in enumerate((1.0, -1.0)):
        A = np.array([sigma * rb.e_base, 0.0])
        B = A + rb.l1 * np.array([np.cos(q[i]), np.sin(q[i])])
        C = np.asarray(r) + np.array([sigma * rb.e_platform, 0.0])
        ax.plot(*np.array([A, B]).T, "-", color=color, lw=3, alpha=alpha, solid_capstyle="round",
                label=label if i == 0 else None)
        ax.plot(*np.array([B, C]).T, "-", color=color, lw=1.2, alpha=alpha)
        ax.plot(*B, "o", color=color, ms=3, alpha=alpha)
    ax.plot([-rb.e_platform + r[0], rb.e_platform + r[0]], [r[1], r[1]], "-", color=color,
            lw=4, alpha=alpha)
    ax.plot([-rb.e_base, rb.e_base], [0, 0], "s", color="k", ms=5)


ZOOM_SHAPE = 3.5  # width : height of the path zoom at most
POSES = ((0.0, "C0", "at pick (s = 0)"), (0.5, "C2", "at the middle (s = L/2)"),
         (1.0, "C3", "at place (s = L)"))


def plot_path(result: Result, ax=None):
    """The robot at pick, middle and place (colours in the legend) and, below it, a zoom on
    the path: segment joints, pick and place, the platform at each pose. With ``ax`` the
    robot is drawn in it and the zoom in an inset below it."""
    plt = _plt()
    dyn = result.dynamics
    if ax is None:
        fig, (ax, zoom) = plt.subplots(2, 1, figsize=(8, 8.4),
                                       gridspec_kw={"height_ratios": [3.2, 1]})
        fig.set_layout_engine("constrained")
    else:
        zoom = ax.inset_axes([0.0, -0.5, 1.0, 0.32])
    rb = dyn.problem.robot
    s = np.linspace(0, dyn.length, 600)
    f = dyn.path.eval(s)
    poses = [(dyn.path.eval([frac * dyn.length])[0], color, text)
             for frac, color, text in POSES]
    for r, color, text in poses:
        draw_robot(ax, dyn.model, r, color=color, alpha=0.8, label=f"robot {text}")
    ax.plot(f[:, 0], f[:, 1], "k-", lw=1.5, label="path")
    pad = 0.1 * max(np.ptp(f[:, 0]), np.ptp(f[:, 1]))
    x0, x1 = f[:, 0].min() - rb.e_platform - pad / 2, f[:, 0].max() + rb.e_platform + pad / 2
    y0, y1 = f[:, 1].min() - pad, f[:, 1].max() + pad
    ax.add_patch(_rectangle((x0, y0), x1 - x0, y1 - y0))
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title("The robot at pick, middle and place (base joints: black squares)",
                 fontsize=10)
    ax.legend(loc="upper left", fontsize=8, bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    ax.grid(alpha=0.3)

    zoom.plot(f[:, 0], f[:, 1], "k-", lw=2, label="path")
    joints = dyn.path.eval(dyn.path.joints)
    zoom.plot(joints[1:-1, 0], joints[1:-1, 1], "k|", ms=12, mew=1.5,
              label="segment joints")
    for r, color, text in poses:
        zoom.plot([r[0] - rb.e_platform, r[0] + rb.e_platform], [r[1], r[1]], "-",
                  color=color, lw=4, alpha=0.35, solid_capstyle="butt")
        zoom.plot(*r, "o", color=color, ms=6)
    zoom.plot([], [], "-", color="0.5", lw=4, alpha=0.35, label="platform at each pose")
    for r, name, ha in ((joints[0], "pick", "right"), (joints[-1], "place", "left")):
        zoom.annotate(name, r, xytext=(-6 if ha == "right" else 6, -2),
                      textcoords="offset points", ha=ha, va="top", fontsize=9)
    zoom.set_xlim(x0, x1)
    zoom.set_ylim(y0, y1)
    # a flat path (a short lift under a long traverse) is stretched vertically to at most
    # ZOOM_SHAPE : 1, by a whole factor, and the title says so
    stretch = max(1, int(round((x1 - x0) / (y1 - y0) / ZOOM_SHAPE)))
    zoom.set_aspect(stretch, adjustable="box", anchor="N")
    zoom.set_xlabel("x [m]")
    zoom.set_ylabel("y [m]")
    scale = "to scale" if stretch == 1 else f"vertical scale ×{stretch}"
    zoom.set_title(f"Zoom on the path (dashed box above, {scale}): length "
                   f"{dyn.length * 1e3:.1f} mm", fontsize=10)
    zoom.grid(alpha=0.3)
    zoom.legend(loc="upper left", fontsize=8, ncol=1, bbox_to_anchor=(1.01, 1.0),
                borderaxespad=0)
    return ax.figure


def _rectangle(xy, w, h):
    from matplotlib.patches import Rectangle

    return Rectangle(xy, w, h, fill=False, ls="--", lw=0.8, color="0.3")


def plot_phase_plane(result: Result, ax=None, others=()):
    """MPVC (torque and joint-speed parts) and ṡ(s) of the result (and of ``others``).

    For a phase-plane result the forward and backward integration curves and the
    switching points are drawn too.
    """
    plt = _plt()
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(8, 4.5))
    dyn = result.dynamics
    limits = [lim for lim in active_limits(dyn.problem.limits) if lim.order <= 2]
    c = dyn.fine
    m = mpvc(c, limits)
    accel = ", ".join(lim.name.replace("_", " ") for lim in limits if lim.order == 2)
    ax.plot(c.s, np.minimum(m.sd_accel, 10 * np.nanmax(m.sd_max)), "C3-", lw=1,
            label=f"ṡ_max ({accel})")
    for k, (name, curve) in enumerate(m.sd_speed.items()):
        ax.plot(c.s, curve, f"C{[1, 8, 7][k % 3]}-", lw=1,
                label=f"ṡ_max ({name.replace('_', ' ')})")
    ax.plot(c.s, m.sd_max, "k--", lw=0.8, label="MPVC")
    curves = result.info.get("curves")
    if curves is not None:
        top = 1.25 * np.sqrt(np.max(curves.b))
        ax.plot(curves.s, np.minimum(np.sqrt(curves.b_forward), top), "C2:", lw=1,
                label="forward (max s̈)")
        ax.plot(curves.s, np.minimum(np.sqrt(curves.b_backward), top), "C4:", lw=1,
                label="backward (min s̈)")
        if result.info.get("jerk_limited"):  # its own switching points, s̈ = 0 there
            ax.plot(result.info["switches"], result.info["switch_speeds"], "kx", ms=7,
                    label="switching points (s̈ = 0)")
        elif len(curves.switches):
            sw = np.asarray(curves.switches)
            ax.plot(sw, np.sqrt(np.interp(sw, curves.s, curves.b)), "kx", ms=7,
                    label="switching points")
    sd_max = 0.0
    for k, r in enumerate((result,) + tuple(others)):
        t = np.linspace(0, r.traversal_time, 2000)
        s, sd, _, _ = r.profile.sample(t)
        sd_max = max(sd_max, np.max(sd))
        ax.plot(s, sd, f"C{[0, 9, 5, 6][k % 4]}-", lw=2 if k == 0 else 1.5,
                label=f"{r.method}, N={r.N}: T = {r.traversal_time * 1e3:.2f} ms")
    sd = np.array([sd_max])
    for sj in dyn.path.joints[1:-1]:
        ax.axvline(sj, color="0.8", lw=0.8, zorder=0)
    ax.set_ylim(0, 1.25 * max(np.max(sd), 1e-9))
    ax.set_xlim(0, dyn.length)
    ax.set_xlabel("path parameter s [m]")
    ax.set_ylabel("path velocity ṡ [m/s]")
    ax.set_title("Phase plane: maximum path velocity curve and path velocity")
    ax.legend(fontsize=8, loc="upper center", ncol=2)
    ax.grid(alpha=0.3)
    if own:
        ax.figure.tight_layout()
    return ax.figure


def plot_joints(result: Result, columns=None, title: str | None = None):
    """τ_i(t) and θ̇_i(t) with their limits; ``title`` replaces the default title."""
    plt = _plt()
    d = columns or result.dense()
    lim = result.problem.limits
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    t = d["t"] * 1e3
    for i in (1, 2):
        ax1.plot(t, d[f"tau{i}"], label=f"τ{i} ({'right' if i == 1 else 'left'})")
        ax2.plot(t, d[f"qd{i}"], label=f"θ̇{i}")
    for sgn in (1, -1):
        ax1.axhline(sgn * lim.tau_max, color="k", ls="--", lw=0.8)
        if lim.qd_max is not None:
            ax2.axhline(sgn * lim.qd_max, color="k", ls="--", lw=0.8)
    ax1.set_ylabel("joint torque [N m]")
    ax2.set_ylabel("joint speed [rad/s]")
    ax2.set_xlabel("time [ms]")
    ax1.set_title(title or "Joint torques and speeds (dashed: limits)", fontsize=11)
    for ax in (ax1, ax2):
        ax.legend(fontsize=8, loc="upper right")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_path_derivatives(result: Result, columns=None, title: str | None = None):
    """s̈(t) and s⃛(t), with the jerk limit; ``title`` replaces the default title."""
    plt = _plt()
    d = columns or result.dense()
    lim = result.problem.limits
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 5), sharex=True)
    t = d["t"] * 1e3
    ax1.plot(t, d["sdd"], "C0-")
    ax2.plot(t, d["sddd"], "C2-")
    if lim.jerk_max is not None:
        for sgn in (1, -1):
            ax2.axhline(sgn * lim.jerk_max, color="k", ls="--", lw=0.8)
    ax1.set_ylabel("path acceleration s̈ [m/s²]")
    ax2.set_ylabel("path jerk s⃛ [m/s³]")
    ax2.set_xlabel("time [ms]")
    ax1.set_title(title or ("Path acceleration and jerk" +
                            (" (dashed: jerk limit)" if lim.jerk_max is not None else "")),
                  fontsize=11)
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_limits(result: Result):
    """Every configured limit's value over its bound against time (one line per row; the
    dotted ones the method does not enforce), from the verification samples."""
    plt = _plt()
    chk = result.verification
    order = np.argsort(chk.t, kind="stable")
    t = chk.t[order] * 1e3
    fig, ax = plt.subplots(figsize=(8, 4))
    k = 0
    for lim in result.limits:
        ratio = chk.ratio(lim)[order]
        style = "-" if lim.name in result.enforced else ":"
        for j, label in enumerate(lim.labels):
            row = f" {j + 1}" if len(set(lim.labels)) < lim.m else ""
            name = label if len(set(lim.labels)) == lim.m else f"{label}{row}"
            ax.plot(t, ratio[:, j], style, color=f"C{k % 10}", lw=1.2,
                    label=f"{name}: {lim.quantity} / {lim.bound:g} {lim.unit}")
            k += 1
    ax.axhline(1.0, color="k", ls="--", lw=0.8)
    ax.set_xlabel("time [ms]")
    ax.set_ylabel("value / limit [-]")
    ax.set_title("Limits used (dotted: not enforced by the method)")
    ax.legend(fontsize=7, loc="lower center", ncol=2)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def plot_active_constraints(result: Result, columns=None):
    """Where each enforced limit is active (within ACTIVE_TOL), over time, above ṡ(t)."""
    plt = _plt()
    d = columns or result.dense()
    active = result.active_constraints()
    names = list(active["fraction_of_time"])
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(8, 4.5), sharex=True,
                                   gridspec_kw={"height_ratios": [1, 1.3]})
    ax0.plot(d["t"] * 1e3, d["sd"], "C0-")
    ax0.set_ylabel("ṡ [m/s]")
    ax0.grid(alpha=0.3)
    for run in active["intervals"]:
        row = names.index(run["constraint"])
        t0, t1 = run["t_start"] * 1e3, run["t_end"] * 1e3
        ax1.broken_barh([(t0, max(t1 - t0, 1e-3))], (row - 0.4, 0.8), color=f"C{row % 10}")
    ax1.set_yticks(range(len(names)))
    ax1.set_yticklabels(names)
    ax1.set_ylim(-0.6, max(len(names) - 0.4, 0.6))
    ax1.set_xlabel("time [ms]")
    ax1.set_title(f"Active limits (within {100 * ACTIVE_TOL:g} %)", fontsize=10)
    ax1.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    return fig


# The figures a second process draws while this one draws the others (about half of the
# drawing time each; the command line's plots took ~1.4 s of a ~2.7 s cold solve). Drawn
# and saved one after the other (battery task): path 0.38 s (its constrained layout),
# joints 0.20, path_derivatives 0.16, limits 0.16, phase_plane 0.15, active_constraints
# 0.14: the child's 0.58 s against 0.62 s here, where path, path_derivatives and limits
# took 0.70 against 0.49; the cold `solve` 0.95x, paired (farm-bench, ten pairs), the
# same files to the byte. A Drawer splits them the same way between its two processes.
FORKED = ("path.png", "joints.png")


def _makers() -> dict:
    return {
        "path.png": plot_path,
        "phase_plane.png": plot_phase_plane,
        "joints.png": plot_joints,
        "path_derivatives.png": plot_path_derivatives,
        "limits.png": plot_limits,
        "active_constraints.png": plot_active_constraints,
    }


def _save(result: Result, out_dir, name: str) -> Path:
    return save_figure(_makers()[name](result), Path(out_dir) / name, crop=False)


def save_all(result: Result, out_dir: Path, drawer: Drawer | None = None) -> list[Path]:
    """Write the figures of PLOT_FILES into out_dir. With a ``drawer`` (Drawer.start,
    the command line) its processes draw them all; otherwise, without pyplot loaded on a
    POSIX system, a forked child draws the FORKED figures meanwhile. A figure a drawing
    process did not write is drawn here (so that its errors are this process's)."""
    result.dense()  # computed once, before the fork: every process draws from it
    if drawer is not None:
        drawn = drawer.draw(result, out_dir)
        return [Path(out_dir) / n if n in drawn else _save(result, out_dir, n)
                for n in PLOT_FILES]
    child = _fork_drawing(lambda: [_save(result, out_dir, n) for n in FORKED])
    mine = [n for n in PLOT_FILES if child is None or n not in FORKED]
    try:
        written = {n: _save(result, out_dir, n) for n in mine}
    except BaseException:  # the child stops too, before the caller removes the files
        if child is not None:
            os.kill(child, signal.SIGTERM)
            os.waitpid(child, 0)
        raise
    if child is not None:
        _, status = os.waitpid(child, 0)
        for n in FORKED:
            written[n] = (Path(out_dir) / n if status == 0 and (Path(out_dir) / n).exists()
                          else _save(result, out_dir, n))
    return [written[n] for n in PLOT_FILES]


def _fork_drawing(draw):
    """The pid of a child process that runs draw() and exits (0 on success), or None where
    no child is used: pyplot loaded (a notebook or session: its GUI state is not forked),
    no fork, or the fork failed."""
    if not _may_fork():
        return None
    _import_drawing()
    return _fork(draw)


def _may_fork() -> bool:
    """Drawing in a forked process is possible: fork exists and pyplot is not loaded (a
    notebook or session: its GUI state is not forked)."""
    return "matplotlib.pyplot" not in sys.modules and hasattr(os, "fork")


def _import_drawing() -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: F401 (loaded once,
    from matplotlib.figure import Figure  # noqa: F401             shared with the child)


def _fork(run):
    """The pid of a child that runs run() and leaves with its value as exit status where
    that is an int, else 0 (1 where it raises), without running this process's exit code;
    None where the fork failed."""
    sys.stdout.flush()
    sys.stderr.flush()
    try:
        pid = os.fork()
    except OSError:
        return None
    if pid == 0:
        code = 1
        try:
            value = run()
            code = value if isinstance(value, int) else 0
        finally:
            os._exit(code)
    return pid


class Drawer:
    """A process forked before the solve (the command line) that imports matplotlib
    (~0.4 s) while this one solves, then draws save_all's figures from the Result sent to
    it (pickled through a pipe): itself the FORKED ones, a child of its own the others
    (the two cores). Without it the import came after the solve, on the way to the
    first figure. They stay in the caller's process group (a group of their own would be
    stopped by a terminal with ``tostop`` as soon as matplotlib writes a warning, and this
    process would wait for ever): cancel()'s SIGTERM makes the drawer stop its child and
    wait for it, each removing its unfinished file (save_figure), before it exits; Ctrl-C
    reaches all three."""

    def __init__(self, pid: int, fd: int):
        self.pid, self._fd = pid, fd

    @classmethod
    def start(cls) -> Drawer | None:
        """The drawing process, or None where there is none: pyplot loaded (its GUI state
        is not forked), no fork, or the fork failed."""
        if not _may_fork():
            return None
        r, w = os.pipe()
        pid = _fork(lambda: _serve(r, w))
        os.close(r)
        if pid is None:
            os.close(w)
            return None
        return cls(pid, w)

    def draw(self, result: Result, out_dir) -> set:
        """Send the job, wait for both processes; the names of the figures they wrote
        (none where either failed: the caller draws those again)."""
        try:
            data = pickle.dumps((result, str(out_dir)), protocol=pickle.HIGHEST_PROTOCOL)
            with os.fdopen(self._fd, "wb") as pipe:
                self._fd = None
                pipe.write(data)
        except (pickle.PicklingError, TypeError, AttributeError, OSError):
            # a result that does not pickle, a drawer gone: the figures are drawn here
            self.cancel()
            return set()
        except BaseException:
            self.cancel()
            raise
        try:
            _, status = os.waitpid(self.pid, 0)
        except BaseException:
            self.cancel()
            raise
        self.pid = None
        if status != 0:
            return set()
        return {n for n in PLOT_FILES if (Path(out_dir) / n).exists()}

    def cancel(self) -> None:
        """Stop the drawing processes: once this returns, neither writes a file (the
        drawer stops its child and waits for it: _serve). Nothing to do after a draw."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if self.pid is not None:
            try:
                os.kill(self.pid, signal.SIGTERM)
            except OSError:
                pass
            os.waitpid(self.pid, 0)
            self.pid = None


def _serve(r: int, w: int) -> int:
    """The Drawer's process: import, read the job (nothing: a solve that failed, leave),
    fork the second drawer, draw FORKED, wait for it; 0 where both wrote every figure. On
    SIGTERM (Drawer.cancel) each process leaves through SystemExit, so that save_figure
    removes its unfinished file, this one after stopping the other and waiting for it."""
    os.close(w)
    others: list = []

    def stop(signum, frame):
        for pid in others:
            try:
                os.kill(pid, signal.SIGTERM)
                os.waitpid(pid, 0)
            except OSError:
                pass
        raise SystemExit(1)

    signal.signal(signal.SIGTERM, stop)   # the other inherits it, with no others
    _import_drawing()
    with os.fdopen(r, "rb") as pipe:
        data = pipe.read()
    if not data:
        return 0
    result, out = pickle.loads(data)
    # SIGTERM held until the other is in the list (it starts with none pending)
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
    other = _fork(lambda: (signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM}),
                           [_save(result, out, n) for n in PLOT_FILES if n not in FORKED]))
    if other is not None:
        others.append(other)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})
    if other is None:
        return 1
    try:
        for n in FORKED:
            _save(result, out, n)
    finally:   # never leave the other drawing behind
        _, status = os.waitpid(other, 0)
        others.clear()
    return 0 if status == 0 else 1


def _plain_log_ticks(axis, values) -> None:
    """Major ticks of a log axis at ``values``, as plain numbers; no minor tick labels."""
    from matplotlib.ticker import FixedLocator, NullFormatter, NullLocator

    axis.set_major_locator(FixedLocator(values))
    axis.set_major_formatter(_plain_formatter())
    axis.set_minor_locator(NullLocator())
    axis.set_minor_formatter(NullFormatter())


def _plain_formatter():
    from matplotlib.ticker import FuncFormatter

    return FuncFormatter(lambda v, _: f"{v:g}")


def plot_convergence(conv: dict, ax=None):
    """|T_N / T_ref − 1| and solve time against N (analysis.convergence)."""
    plt = _plt()
    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 4.6))
    n = conv["N"].astype(float)
    err = np.abs(conv["error"]) + 1e-16
    h1, = ax.loglog(n, err, "o-", color="C0", label=r"relative error $|T_N / T_{ref} - 1|$")
    h2, = ax.loglog(n, err[0] * (n[0] / n) ** 2, "k:", lw=0.8, label="slope −2 (for scale)")
    ax.set_xlabel("grid intervals N")
    ax.set_ylabel("relative error of T [-]", color="C0")
    ax.grid(alpha=0.3, which="major")
    ax2 = ax.twinx()
    h3, = ax2.loglog(n, conv["solve_time"] * 1e3, "s--", color="C1", label="solve time")
    ax2.set_ylabel("solve time [ms]", color="C1")
    _plain_log_ticks(ax.xaxis, n)
    lo, hi = np.min(conv["solve_time"]) * 1e3 / 1.6, np.max(conv["solve_time"]) * 1e3 * 1.6
    ax2.set_ylim(lo, hi)
    _plain_log_ticks(ax2.yaxis, _nice_log_values(lo, hi))
    ax.set_xlim(n[0] / 1.25, n[-1] * 1.25)
    ax.legend(handles=[h1, h2, h3], fontsize=8, loc="upper center", ncol=3,
              bbox_to_anchor=(0.5, -0.16))
    ax.set_title(f"Convergence in N (T_ref = {conv['reference']:.6f} s)", fontsize=11)
    return ax.figure


def _nice_log_values(lo: float, hi: float) -> list[float]:
    """1, 2, 5 × 10^k between lo and hi (> 0); the decades alone where those are many."""
    values = [m * 10.0**k for k in range(int(np.floor(np.log10(lo))),
                                         int(np.ceil(np.log10(hi))) + 1) for m in (1, 2, 5)]
    values = [v for v in values if lo <= v <= hi]
    if len(values) > 7:
        values = [v for v in values if np.isclose(np.log10(v) % 1, 0)]
    return values


def plot_jerk_sweep(sweep: dict, ax=None):
    """Traversal time against jerk_max (log scale), with the convex time (analysis.jerk_sweep)."""
    plt = _plt()
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 4))
    ax.semilogx(sweep["jerk_max"], sweep["T"] * 1e3, "o-", label="jerk-limited optimum")
    ax.axhline(sweep["convex"].traversal_time * 1e3, color="k", ls="--", lw=0.8,
               label="no jerk limit (convex)")
    ax.set_xlabel("path jerk limit jerk_max [m/s³]")
    ax.set_ylabel("traversal time [ms]")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title("Cost of the jerk limit")
    return ax.figure


def plot_cycle(cycle, rated_torque: float | None = None):
    """Joint torques over a sorting cycle (loaded move, dwell, empty move, dwell)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4))
    t0 = 0.0
    for r, dwell, label, hold in ((cycle.loaded, cycle.dwell_place, "loaded", cycle.hold_place),
                                  (cycle.empty, cycle.dwell_pick, "empty", cycle.hold_pick)):
        d = r.dense()
        for i in (1, 2):  # during the dwell the motors hold the robot against gravity
            tt = np.concatenate([d["t"], [d["t"][-1], d["t"][-1] + dwell]]) + t0
            tau = np.concatenate([d[f"tau{i}"], [hold[i - 1], hold[i - 1]]])
            ax.plot(tt * 1e3, tau, f"C{i - 1}-",
                    label=rf"$\tau_{i}$" if label == "loaded" else None)
        ax.axvspan((t0 + r.traversal_time) * 1e3, (t0 + r.traversal_time + dwell) * 1e3,
                   color="0.9", zorder=0)
        t0 += r.traversal_time + dwell
    lim = cycle.loaded.problem.limits.tau_max
    for sgn in (1, -1):
        ax.axhline(sgn * lim, color="k", ls="--", lw=0.8)
    for i, rms in enumerate(cycle.rms_torque):
        ax.axhline(rms, color=f"C{i}", ls=":", lw=1, label=rf"RMS $\tau_{i + 1}$ = {rms:.2f} N m")
    if rated_torque is not None:
        ax.axhline(rated_torque, color="C3", ls="-.", lw=1, label=f"rated {rated_torque:g} N m")
    ax.set_xlabel("time [ms] (grey: dwell)")
    ax.set_ylabel("joint torque [N m]")
    ax.set_title(f"Sorting cycle: {cycle.cycle_time * 1e3:.1f} ms, "
                 f"{cycle.cycles_per_minute:.1f} cycles/min")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=5)
    ax.grid(alpha=0.3)
    return fig


def plot_place_map(pmap: dict, ax=None):
    """Cycle time over the place position x (analysis.place_map)."""
    plt = _plt()
    if ax is None:
        fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(np.asarray(pmap["place_x"]) * 1e3, pmap["cycle_time"] * 1e3, "o-")
    ax.set_xlabel("place position x [mm]")
    ax.set_ylabel("cycle time [ms]")
    ax.set_title("Cycle time over the conveyor")
    ax.grid(alpha=0.3)
    return ax.figure


def plot_sweep(rows: list, keys, values, ax=None):
    """Traversal time over the swept keys (sweep.run_sweep rows): a line for one key, a heat
    map for two (cells without an optimal/acceptable solve are hatched grey and named in
    the legend), and T against each key for more."""
    plt = _plt()
    ok = {"optimal", "acceptable"}
    by_task = {r["task"]: r for r in rows}

    def label(k):
        return f"{k} [{unit(k)}]"

    if len(keys) == 1:
        if ax is None:
            fig, ax = plt.subplots(figsize=(6, 4))
        x = np.asarray(values[0])
        T = np.array([by_task[i]["traversal_time"] if i in by_task and
                      by_task[i]["status"] in ok else np.nan for i in range(len(x))])
        ax.plot(x, T * 1e3, "o-")
        bad = [i for i in range(len(x)) if i in by_task and by_task[i]["status"] not in ok]
        if bad:
            floor = np.nanmin(T * 1e3) if np.isfinite(T).any() else 0.0
            ax.plot(x[bad], np.full(len(bad), floor), "rx",
                    label="invalid or failed (status in results.csv)")
            ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.01), fontsize=8)
        _value_ticks(ax.xaxis, x)
        ax.set_xlabel(label(keys[0]))
        ax.set_ylabel("traversal time [ms]")
        ax.grid(alpha=0.3)
        return ax.figure
    if len(keys) == 2:
        if ax is None:
            fig, ax = plt.subplots(figsize=(7, 5))
        nx, ny = len(values[0]), len(values[1])
        T = np.full((nx, ny), np.nan)
        failed = np.zeros((nx, ny), bool)
        for i in range(nx):
            for j in range(ny):
                r = by_task.get(i * ny + j)
                if r is None:
                    continue
                if r["status"] in ok:
                    T[i, j] = r["traversal_time"]
                else:
                    failed[i, j] = True

        def edges(v):
            v = np.asarray(v, float)
            if len(v) == 1:
                return np.array([v[0] - 0.5, v[0] + 0.5])
            mid = (v[1:] + v[:-1]) / 2
            return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])

        X, Y = edges(values[0]), edges(values[1])
        mesh = ax.pcolormesh(X, Y, T.T * 1e3, shading="flat", cmap="viridis")
        ax.figure.colorbar(mesh, ax=ax, label="traversal time [ms]")
        if failed.any():  # the legend above the axes, clear of the top row
            ax.pcolormesh(X, Y, np.where(failed, 1.0, np.nan).T, shading="flat",
                          cmap="Greys", vmin=0, vmax=2, hatch="//")
            ax.plot([], [], "s", color="0.6", label="invalid or failed (status in results.csv)")
            ax.legend(loc="lower center", bbox_to_anchor=(0.5, 1.01), fontsize=8)
        _value_ticks(ax.xaxis, values[0])
        _value_ticks(ax.yaxis, values[1])
        if nx * ny <= 80:
            for i in range(nx):
                for j in range(ny):
                    if np.isfinite(T[i, j]):  # dark text on the bright end of viridis
                        bright = mesh.norm(T[i, j] * 1e3) > 0.6
                        ax.text(values[0][i], values[1][j], f"{T[i, j] * 1e3:.0f}",
                                ha="center", va="center", fontsize=7,
                                color="k" if bright else "w")
        ax.set_xlabel(label(keys[0]))
        ax.set_ylabel(label(keys[1]))
        return ax.figure
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 3.2), sharey=True)
    for k, key in enumerate(keys):
        x = [r[key] for r in rows if r["status"] in ok]
        T = [r["traversal_time"] * 1e3 for r in rows if r["status"] in ok]
        axes[k].plot(x, T, ".", alpha=0.6)
        axes[k].set_xlabel(label(key))
        axes[k].grid(alpha=0.3)
    axes[0].set_ylabel("traversal time [ms]")
    fig.suptitle("traversal time (every other key varied)")
    return fig


def method_label(result: Result) -> str:
    """The method's name, and "(jerk-limited)" for the phase plane with a jerk limit."""
    return result.method + (" (jerk-limited)" if result.info.get("jerk_limited") else "")


def plot_compare(results):
    """Several results of one task (compare): ṡ(s) under the MPVC, s̈(t) and the two joint
    torques τ_i(t) with their limit, one colour per method."""
    plt = _plt()
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.2))
    fig.subplots_adjust(left=0.07, right=0.98, bottom=0.08, top=0.86, hspace=0.38,
                        wspace=0.22)
    ax_sd, ax_sdd, ax_t1, ax_t2 = axes.ravel()
    dyn = results[0].dynamics
    lims = [lim for lim in active_limits(dyn.problem.limits) if lim.order <= 2]
    c = dyn.fine
    m = mpvc(c, lims)
    handles = [ax_sd.plot(c.s, m.sd_max, "k--", lw=0.8, label="MPVC (torque, joint speed)")[0]]
    top = 0.0
    for k, r in enumerate(results):
        d = r.dense()
        color = f"C{k}"
        label = f"{method_label(r)}: T = {r.traversal_time * 1e3:.2f} ms"
        handles.append(ax_sd.plot(d["s"], d["sd"], "-", color=color, lw=1.6, label=label)[0])
        t = d["t"] * 1e3
        ax_sdd.plot(t, d["sdd"], "-", color=color, lw=1.2)
        ax_t1.plot(t, d["tau1"], "-", color=color, lw=1.2)
        ax_t2.plot(t, d["tau2"], "-", color=color, lw=1.2)
        top = max(top, float(np.max(d["sd"])))
    tau_max = dyn.problem.limits.tau_max
    for ax in (ax_t1, ax_t2):
        for sgn in (1, -1):
            ax.axhline(sgn * tau_max, color="0.35", ls="-.", lw=0.9)
    handles.append(ax_t1.plot([], [], color="0.35", ls="-.", lw=0.9,
                              label=f"±tau_max = {tau_max:g} N m")[0])
    ax_sd.set_ylim(0, 1.25 * max(top, 1e-9))
    ax_sd.set_xlim(0, dyn.length)
    ax_sd.set_xlabel("path parameter s [m]")
    ax_sd.set_ylabel(r"path velocity $\dot s$ [m/s]")
    ax_sd.set_title(r"Phase plane $\dot s(s)$", fontsize=10)
    ax_sdd.set_xlabel("time [ms]")
    ax_sdd.set_ylabel(r"path acceleration $\ddot s$ [m/s²]")
    ax_sdd.set_title(r"Path acceleration $\ddot s(t)$", fontsize=10)
    for i, ax in ((1, ax_t1), (2, ax_t2)):
        ax.set_xlabel("time [ms]")
        ax.set_ylabel(rf"joint torque $\tau_{i}$ [N m]")
        ax.set_title(rf"Torque of joint {i} ({'right' if i == 1 else 'left'} chain)",
                     fontsize=10)
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.995),
               ncol=min(len(handles), 3), fontsize=9)
    return fig


def _value_ticks(axis, values, most: int = 12) -> None:
    """Ticks on the swept values (every k-th where there are more than ``most``)."""
    values = np.asarray(values, float)
    step = int(np.ceil(len(values) / most))
    axis.set_ticks(values[::step])
    axis.set_major_formatter(_plain_formatter())


def save_figure(fig, path: Path, crop: bool = True) -> Path:
    """Write a figure atomically (temporary name, then rename; the mode the umask gives)
    and close it; on failure no temporary file is left. crop: cut the margins to the drawn
    content (bbox_inches="tight", one more layout pass); False for a figure laid out by
    its own layout engine (save_all's)."""
    plt = _plt()
    path = Path(path)
    tmp = path.with_name("." + path.name + ".tmp.png")
    try:
        fig.savefig(tmp, dpi=110, bbox_inches="tight" if crop else None)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)
    return path
