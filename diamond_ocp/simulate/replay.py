"""Replay a planned trajectory in MuJoCo: feed-forward torques, optional joint PD, mismatch.

The controller runs at ``rate`` Hz on the plan's rows t_k = k/rate (the last one at T): at
each tick it reads the joint angles and rates, computes the PD command on the planned q, q̇
of that row and holds it until the next tick (a drive's sample-and-hold). The feed-forward
torque of the plan is held over the tick too (``hold="zoh"``, as a drive applies a torque
setpoint) or interpolated linearly between the rows (``hold="linear"``). The motors deliver
``torque_scale`` times the command (a torque-constant error); the simulated robot carries
(1 + payload_error)·m_payload while the plan was made for m_payload.

Between ticks MuJoCo integrates with RK4 in equal steps of at most Numerics.timestep.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ConfigError
from .model import MujocoDiamond, Numerics, plan_states

HOLDS = ("zoh", "linear")
REQUIRED = ("t", "x", "y", "vx", "vy", "ax", "ay", "q1", "q2", "qd1", "qd2", "qdd1", "qdd2",
            "tau1", "tau2")
DEFAULT_BANDWIDTH = 8.0   # Hz, the "default PD" (see default_pd)
DEFAULT_DAMPING = 1.0     # damping ratio of the default PD (critically damped)


@dataclass(frozen=True)
class Settings:
    """How a replay is run: controller rate [Hz], hold, PD gains, mismatch."""

    rate: float = 1000.0
    hold: str = "zoh"
    kp: float | None = None          # N m/rad
    kd: float | None = None          # N m s/rad
    payload_error: float = 0.0       # fraction of m_payload added in the simulation
    torque_scale: float = 1.0        # delivered torque / commanded torque
    numerics: Numerics = field(default_factory=Numerics)

    @property
    def closed_loop(self) -> bool:
        return bool(self.kp) or bool(self.kd)

    def as_dict(self) -> dict:
        n = self.numerics
        return {"rate_hz": self.rate, "hold": self.hold, "kp": self.kp, "kd": self.kd,
                "payload_error": self.payload_error, "torque_scale": self.torque_scale,
                "timestep_s": n.timestep, "integrator": n.integrator,
                "solref": list(n.solref), "solimp": list(n.solimp)}


def check_settings(s: Settings) -> Settings:
    """The settings, or ConfigError naming the bad one."""
    def number(x, key):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ConfigError(f"{key} = {x!r}: must be a finite number")
        return float(x)

    rate = number(s.rate, "rate")
    if rate <= 0:
        raise ConfigError(f"rate = {s.rate!r}: must be positive [Hz]")
    if s.hold not in HOLDS:
        raise ConfigError(f"hold = {s.hold!r}: must be one of {', '.join(HOLDS)}")
    gains = {}
    for key in ("kp", "kd"):
        x = getattr(s, key)
        if x is not None:
            x = number(x, key)
            if x < 0:
                raise ConfigError(f"{key} = {x!r}: must be ≥ 0")
        gains[key] = x
    pe = number(s.payload_error, "payload_error")
    if pe < -1:
        raise ConfigError(f"payload_error = {pe!r}: must be ≥ −1 (−1 is no payload)")
    ts = number(s.torque_scale, "torque_scale")
    if ts <= 0:
        raise ConfigError(f"torque_scale = {ts!r}: must be positive")
    dt = number(s.numerics.timestep, "timestep")
    if dt <= 0 or dt > 1e-2:
        raise ConfigError(f"timestep = {dt!r}: must be in (0, 0.01] s")
    return replace(s, rate=rate, payload_error=pe, torque_scale=ts, **gains)


def check_columns(columns, source: str = "columns") -> dict[str, np.ndarray]:
    """The plan's columns as float arrays, or ConfigError saying what is wrong."""
    try:
        missing = [k for k in REQUIRED if k not in columns]
    except TypeError:
        raise ConfigError(f"{source}: not a table of columns") from None
    if missing:
        raise ConfigError(f"{source}: missing columns {', '.join(missing)}")
    try:
        c = {k: np.asarray(v, dtype=float).ravel() for k, v in columns.items()
             if k in REQUIRED or k in ("s", "sd", "sdd", "sddd")}
    except (TypeError, ValueError):
        raise ConfigError(f"{source}: columns must be numbers") from None
    n = len(c["t"])
    if n < 2:
        raise ConfigError(f"{source}: {n} rows, needs at least 2")
    if any(len(v) != n for v in c.values()):
        raise ConfigError(f"{source}: columns of different lengths")
    if not all(np.all(np.isfinite(v)) for v in c.values()):
        raise ConfigError(f"{source}: a value is not a finite number")
    t = c["t"]
    if abs(t[0]) > 1e-9 or np.any(np.diff(t) <= 0):
        raise ConfigError(f"{source}: t must start at 0 and increase")
    return c


def controller_grid(T: float, rate: float) -> np.ndarray:
    """Ticks k/rate for k/rate < T, then T (the rows of trajectory.csv)."""
    t = np.arange(int(np.ceil(T * rate)) + 1) / rate
    return np.concatenate([t[t < T - 1e-12], [T]])


def on_grid(columns, rate: float) -> dict[str, np.ndarray]:
    """The columns on the controller's ticks, linearly interpolated where they are not."""
    t = columns["t"]
    grid = controller_grid(float(t[-1]), rate)
    if len(grid) == len(t) and np.allclose(grid, t, rtol=0, atol=1e-9):
        return columns
    return {k: np.interp(grid, t, v) for k, v in columns.items()} | {"t": grid}


@dataclass(frozen=True, eq=False)
class SimulationResult:
    """One replay: the time series at the controller ticks and the figures of merit.

    Arrays (n = ticks): t [s]; r_plan, r_sim (n, 2) platform position [m]; q_plan, q_sim
    (n, 2) joint angles [rad]; tau_plan (n, 2) the plan's torques, tau_applied (n, 2) the
    torques the motors delivered at each tick [N m]; violation (n,) the largest loop-closure
    gap [m]; qpos (n, 6) the simulated state of all six joints. tau_mujoco (m, 2): MuJoCo's
    inverse dynamics of the planned motion [N m] on the plan's own rows, tau_rows (m, 2) the
    plan's torques there (m = n unless the plan was resampled to the controller's rate).
    The figures of merit are properties; ``summary()`` is what simulation.json holds.
    """

    label: str
    settings: Settings
    robot: object                    # the config's Robot the plan was made for
    tau_max: float
    t: np.ndarray
    r_plan: np.ndarray
    r_sim: np.ndarray
    q_plan: np.ndarray
    q_sim: np.ndarray
    tau_plan: np.ndarray
    tau_applied: np.ndarray
    tau_mujoco: np.ndarray           # (m, 2) on the plan's own rows (m = n unless resampled)
    tau_rows: np.ndarray             # (m, 2) the plan's torques on those rows
    violation: np.ndarray
    qpos: np.ndarray                 # (n, 6) MuJoCo's joints (model.JOINTS order) at the ticks
    peak_torque: float               # N m, largest |applied torque| over every physics step
    wall_time: float                 # s, the replay (model build, simulation, inverse dyn.)
    cases: tuple = ()                # mismatch replays (SimulationResult), see mismatch_study

    @property
    def error(self) -> np.ndarray:
        """|r_sim − r_plan| [m] at each tick."""
        return np.linalg.norm(self.r_sim - self.r_plan, axis=1)

    @property
    def max_error_mm(self) -> float:
        return 1e3 * float(np.max(self.error))

    @property
    def end_error_mm(self) -> float:
        return 1e3 * float(self.error[-1])

    @property
    def joint_error_max(self) -> float:
        return float(np.max(np.abs(self.q_sim - self.q_plan)))

    @property
    def torque_peak_ratio(self) -> float:
        return self.peak_torque / self.tau_max

    @property
    def inverse_dynamics_error(self) -> float:
        return float(np.max(np.abs(self.tau_mujoco - self.tau_rows))) / self.tau_max

    @property
    def constraint_violation_m(self) -> float:
        return float(np.max(self.violation))

    def metrics(self) -> dict:
        return {"max_error_mm": self.max_error_mm, "end_error_mm": self.end_error_mm,
                "joint_error_max": self.joint_error_max,
                "torque_peak_ratio": self.torque_peak_ratio,
                "inverse_dynamics_error": self.inverse_dynamics_error,
                "constraint_violation_m": self.constraint_violation_m}

    def summary(self) -> dict:
        """What simulation.json holds: metrics, settings, the mismatch cases."""
        out = {"label": self.label, **self.metrics(),
               "traversal_time": float(self.t[-1]), "ticks": len(self.t),
               "wall_time": self.wall_time, "settings": self.settings.as_dict()}
        if self.cases:
            out["mismatch"] = [{"case": c.label, "payload_error": c.settings.payload_error,
                                "torque_scale": c.settings.torque_scale, **c.metrics()}
                               for c in self.cases]
        return out


def _simulated_problem(problem, payload_error: float):
    if payload_error == 0.0:
        return problem
    m = problem.robot.m_payload * (1.0 + payload_error)
    return problem.replace(robot={"m_payload": m})


def simulate(problem, columns, rate: float = 1000.0, hold: str = "zoh", kp=None, kd=None,
             payload_error: float = 0.0, torque_scale: float = 1.0,
             numerics: Numerics | None = None, label: str = "") -> SimulationResult:
    """Replay the plan ``columns`` (trajectory.csv's, e.g. ``result.sample(rate)``) in MuJoCo.

    problem: the config the plan was made for (its robot and tau_max). kp [N m/rad], kd
    [N m s/rad]: joint PD on the planned q, q̇ (None: open loop). payload_error: the simulated
    payload is (1 + payload_error)·m_payload. torque_scale: delivered / commanded torque.
    """
    settings = check_settings(Settings(rate=rate, hold=hold, kp=kp, kd=kd,
                                       payload_error=payload_error, torque_scale=torque_scale,
                                       numerics=numerics or Numerics()))
    rows = check_columns(columns)
    check_fits(problem.robot, rows)
    return _replay(problem, rows, settings, label)


FIT_TOL = 1e-6  # m, |C_i − B_i| − l2 of a plan made for this robot is ~1e-12 m


def check_fits(robot, columns, source: str = "the plan") -> None:
    """ConfigError unless the plan's joint angles and platform positions fit ``robot``:
    each elbow B_i(θ_i) is l2 from its platform joint C_i(x, y)."""
    c = columns
    gaps = []
    for i, sigma in enumerate((1.0, -1.0)):
        th = c[f"q{i + 1}"]
        dx = c["x"] + sigma * robot.e_platform - (sigma * robot.e_base + robot.l1 * np.cos(th))
        dy = c["y"] - robot.l1 * np.sin(th)
        gaps.append(np.abs(np.hypot(dx, dy) - robot.l2))
    gap = np.maximum(*gaps)
    k = int(np.argmax(gap))
    if gap[k] > FIT_TOL:
        raise ConfigError(f"{source} does not fit the config's robot: its joint angles and "
                          f"platform positions miss the distal length l2 by {1e3 * gap[k]:.3g} "
                          f"mm at t = {c['t'][k]:.4g} s (planned for another robot?)")


def _replay(problem, rows, settings: Settings, label: str) -> SimulationResult:
    import mujoco

    start = time.perf_counter()
    c = on_grid(rows, settings.rate)
    sim_problem = _simulated_problem(problem, settings.payload_error)
    md = MujocoDiamond(sim_problem.robot, settings.numerics)
    m, d = md.model, md.data
    states = plan_states(problem.robot, c)
    t = c["t"]
    n = len(t)
    tau_plan = np.column_stack([c["tau1"], c["tau2"]])
    q_plan = np.column_stack([c["q1"], c["q2"]])
    qd_plan = np.column_stack([c["qd1"], c["qd2"]])
    kp = settings.kp or 0.0
    kd = settings.kd or 0.0
    scale = settings.torque_scale
    linear = settings.hold == "linear"
    dt_max = settings.numerics.timestep

    mujoco.mj_resetData(m, d)
    md.set_state(states.qpos[0], states.qvel[0])
    qi, vi = md.qpos_index, md.dof_index
    th_v = vi[[0, 2]]
    r_sim = np.empty((n, 2))
    q_sim = np.empty((n, 2))
    applied = np.empty((n, 2))
    violation = np.empty(n)
    qpos = np.empty((n, 6))
    peak = 0.0
    ctrl = d.ctrl
    step = mujoco.mj_step
    for k in range(n):
        mujoco.mj_kinematics(m, d)
        qpos[k] = d.qpos[qi]
        r_sim[k] = qpos[k, 4:]
        q_sim[k] = qpos[k, [0, 2]]
        violation[k] = np.max(np.linalg.norm(md.loop_residual(), axis=1))
        pd = kp * (q_plan[k] - q_sim[k]) + kd * (qd_plan[k] - d.qvel[th_v])
        applied[k] = scale * (tau_plan[k] + pd)
        if k == n - 1:
            break
        h_k = t[k + 1] - t[k]
        nsub = max(1, math.ceil(h_k / dt_max - 1e-9))
        m.opt.timestep = h_k / nsub
        for j in range(nsub):
            if linear:
                w = (j + 0.5) / nsub  # the ramp's mean over the step
                u = scale * ((1.0 - w) * tau_plan[k] + w * tau_plan[k + 1] + pd)
            else:
                u = applied[k]
            ctrl[:] = u
            peak = max(peak, float(np.max(np.abs(u))))
            step(m, d)
    m.opt.timestep = dt_max
    plan_rows = states if c is rows else plan_states(problem.robot, rows)
    tau_mujoco = md.inverse_dynamics(plan_rows)
    return SimulationResult(
        label=label, settings=settings, robot=problem.robot, tau_max=problem.limits.tau_max, t=t,
        r_plan=np.column_stack([c["x"], c["y"]]), r_sim=r_sim, q_plan=q_plan, q_sim=q_sim,
        tau_plan=tau_plan, tau_applied=applied, tau_mujoco=tau_mujoco,
        tau_rows=np.column_stack([rows["tau1"], rows["tau2"]]), violation=violation,
        qpos=qpos, peak_torque=peak, wall_time=time.perf_counter() - start)


def default_pd(problem, columns=None, bandwidth: float = DEFAULT_BANDWIDTH,
               damping: float = DEFAULT_DAMPING) -> tuple[float, float]:
    """(kp [N m/rad], kd [N m s/rad]) of a joint PD with the given bandwidth [Hz].

    Each joint is treated as the inertia J it sees at the start of the motion (the larger
    diagonal entry of the closed chain's joint-space inertia, MuJoCo's): kp = J ω²,
    kd = 2 ζ J ω, ω = 2π·bandwidth. The default, 8 Hz critically damped (battery robot:
    kp ≈ 395 N m/rad, kd ≈ 15.7 N m s/rad), is weak: slower than a servo's position loop
    (tens of Hz), a few hundredths of τ_max on top of the feed-forward for the battery
    plans; it takes out the drift of the open loop (the ZOH's half-period delay, a small
    payload error) without fighting the feed-forward.
    """
    if not (isinstance(bandwidth, (int, float)) and math.isfinite(bandwidth) and bandwidth > 0):
        raise ConfigError(f"bandwidth = {bandwidth!r}: must be a positive number [Hz]")
    if not (isinstance(damping, (int, float)) and math.isfinite(damping) and damping >= 0):
        raise ConfigError(f"damping = {damping!r}: must be a number ≥ 0")
    if columns is None:
        from .. import solve

        columns = solve(problem).sample(problem.output.sample_rate)
    c = check_columns(columns)
    md = MujocoDiamond(problem.robot)
    row = {k: v[:1] for k, v in c.items()}
    J = float(np.max(np.diag(md.joint_inertia(plan_states(problem.robot, row).qpos[0]))))
    w = 2 * np.pi * bandwidth
    return J * w * w, 2 * damping * J * w


def check_mismatch(payload_error, torque_error) -> None:
    """ConfigError unless 0 ≤ payload_error ≤ 1 and 0 ≤ torque_error < 1."""
    for key, x, rule in (("payload_error", payload_error, lambda v: 0 <= v <= 1),
                         ("torque_error", torque_error, lambda v: 0 <= v < 1)):
        if (isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x)
                or not rule(x)):
            raise ConfigError(f"{key} = {x!r}: must be a fraction in "
                              f"[0, 1{']' if key == 'payload_error' else ')'}")


def mismatch_study(problem, columns, payload_error: float = 0.5, torque_error: float = 0.05,
                   on_nominal=None, **settings) -> SimulationResult:
    """The zero-mismatch replay with the mismatch cases in ``.cases``.

    Cases: payload (1 ± payload_error)·m_payload, torque scaled by 1 ± torque_error; each
    with the same controller (``settings``: rate, hold, kp, kd, numerics) as the nominal.
    on_nominal: None, or called with the nominal replay before the cases are run (a check
    that may raise).
    """
    check_mismatch(payload_error, torque_error)
    if any(k in settings for k in ("payload_error", "torque_scale")):
        raise ConfigError("mismatch_study sets payload_error and torque_scale itself")
    nominal = simulate(problem, columns, label=settings.pop("label", "nominal"), **settings)
    if on_nominal is not None:
        on_nominal(nominal)
    cases = []
    if payload_error > 0 and problem.robot.m_payload > 0:
        for sign in (1, -1):
            pe = sign * payload_error
            cases.append(simulate(problem, columns, payload_error=pe,
                                  label=f"payload {100 * pe:+.0f} %", **settings))
    if torque_error > 0:
        for sign in (1, -1):
            ts = 1 + sign * torque_error
            cases.append(simulate(problem, columns, torque_scale=ts,
                                  label=f"torque x{ts:.3g}", **settings))
    return replace(nominal, cases=tuple(cases),
                   wall_time=nominal.wall_time + sum(c.wall_time for c in cases))
