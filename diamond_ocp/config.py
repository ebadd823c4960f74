"""Config: YAML → validated, frozen dataclasses (docs/reference.md, "Config").

One validation pass checks every key before anything is built: unknown keys, missing keys,
types, signs and the geometric rules of the path. Every error names the key path, the value
and the rule, e.g. ``path.corner = 0.03: must not exceed path.lift (0.025 m)``. The schema
below holds each key's rule and unit (``unit(key)``).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping

import yaml

from .errors import ConfigError

Method = Literal["convex", "jerk", "phase_plane"]
METHODS: tuple[str, ...] = ("convex", "jerk", "phase_plane")
NLP_SOLVERS: tuple[str, ...] = ("fast", "ipopt")


@dataclass(frozen=True)
class Robot:
    """Geometry [m] and lumped mass model [kg, kg m^2] (docs/reference.md, "Model")."""

    l1: float
    l2: float
    e_base: float
    e_platform: float
    I_arm: float
    m_arm: float
    l_c: float
    m_dist: float
    m_platform: float
    m_payload: float
    g: float = 9.81

    @property
    def e(self) -> float:
        """Half-span of the equivalent five-bar, e = e_base - e_platform [m]."""
        return self.e_base - self.e_platform


@dataclass(frozen=True)
class Limits:
    """|tau_i| <= tau_max [N m], |qd_i| <= qd_max [rad/s], |sddd| <= jerk_max [m/s^3].

    Beyond the paper: ||platform velocity|| <= speed_max [m/s], ||platform acceleration||
    <= accel_max [m/s^2] (every method); |qddd_i| <= joint_jerk_max [rad/s^3] and
    |d tau_i/dt| <= tau_rate_max [N m/s] (method "jerk" only). limits.py holds each as
    an object.
    """

    tau_max: float
    qd_max: float | None = None
    jerk_max: float | None = None
    joint_jerk_max: float | None = None
    tau_rate_max: float | None = None
    speed_max: float | None = None
    accel_max: float | None = None


@dataclass(frozen=True)
class PathSpec:
    """Pick-and-place path: points [m], lift [m], corner size [m]."""

    pick: tuple[float, float]
    place: tuple[float, float]
    lift: float
    corner: float

    @property
    def y_top(self) -> float:
        """Height of the horizontal segment [m]."""
        return self.pick[1] + self.lift


@dataclass(frozen=True)
class SolverOptions:
    """method; N the starting grid intervals; tol the relative error of the traversal time
    the user accepts (the grid is refined until the estimate is below it; None: no
    refinement, N is the grid); max_iter of the NLP solver; nlp_solver "fast" or "ipopt".
    ``method_given``: False where the method is the default derived from the limits (a
    changed config derives it again)."""

    method: Method
    N: int = 200
    max_iter: int = 3000
    nlp_solver: str = "fast"
    tol: float | None = 1e-4
    method_given: bool = field(default=True, compare=False, repr=False)


@dataclass(frozen=True)
class OutputOptions:
    sample_rate: float = 1000.0


DEFAULT_DWELL = 0.05  # s, at each end of a sorting cycle


@dataclass(frozen=True)
class CycleOptions:
    """A sorting cycle: pick → place (loaded), dwell_place [s] at rest, place → pick with
    payload 0 (empty), dwell_pick [s] at rest (solve writes it as cycle.csv)."""

    dwell_pick: float = DEFAULT_DWELL
    dwell_place: float = DEFAULT_DWELL


@dataclass(frozen=True)
class Problem:
    """A validated planning problem; ``source`` is the config file it came from, if any."""

    robot: Robot
    limits: Limits
    path: PathSpec
    solver: SolverOptions
    output: OutputOptions
    source: str | None = None
    cycle: CycleOptions | None = None  # the config's cycle section, None without one

    def to_dict(self) -> dict[str, Any]:
        """The resolved config (defaults filled in), as plain YAML/JSON data."""
        d = {
            "robot": dataclasses.asdict(self.robot),
            "limits": dataclasses.asdict(self.limits),
            "path": {
                "pick": list(self.path.pick),
                "place": list(self.path.place),
                "lift": self.path.lift,
                "corner": self.path.corner,
            },
            "solver": {k: v for k, v in dataclasses.asdict(self.solver).items()
                       if k != "method_given"},
            "output": dataclasses.asdict(self.output),
        }
        if self.cycle is not None:
            d["cycle"] = dataclasses.asdict(self.cycle)
        return d

    def replace(self, **sections: Mapping[str, Any]) -> "Problem":
        """A new validated problem with some keys changed, e.g. ``replace(limits={"qd_max": 8})``.

        A method that was the default (not in the config) is derived again from the new
        limits."""
        d = self.to_dict()
        if not self.solver.method_given:
            del d["solver"]["method"]
        for name, changes in sections.items():
            if name == "cycle" and name not in d:
                d[name] = {}
            if name not in d:
                raise ConfigError(f"{name}: unknown section (allowed: {', '.join(_SECTIONS)})")
            d[name].update(changes)
        return problem_from_dict(d, source=self.source)


# --- validation -------------------------------------------------------------------------

_REQUIRED, _OPTIONAL = True, False

ROBOT_KEYS = {
    # key: (required, rule, unit) with rule one of "positive", "nonnegative"
    "l1": (_REQUIRED, "positive", "m"),
    "l2": (_REQUIRED, "positive", "m"),
    "e_base": (_REQUIRED, "positive", "m"),
    "e_platform": (_REQUIRED, "nonnegative", "m"),
    "I_arm": (_REQUIRED, "positive", "kg m²"),
    "m_arm": (_REQUIRED, "nonnegative", "kg"),
    "l_c": (_REQUIRED, "nonnegative", "m"),
    "m_dist": (_REQUIRED, "nonnegative", "kg"),
    "m_platform": (_REQUIRED, "nonnegative", "kg"),
    "m_payload": (_REQUIRED, "nonnegative", "kg"),
    "g": (_OPTIONAL, "nonnegative", "m/s²"),
}
LIMIT_KEYS = {
    "tau_max": (_REQUIRED, "positive", "N m"),
    "qd_max": (_OPTIONAL, "positive", "rad/s"),
    "jerk_max": (_OPTIONAL, "positive", "m/s³"),
    "joint_jerk_max": (_OPTIONAL, "positive", "rad/s³"),
    "tau_rate_max": (_OPTIONAL, "positive", "N m/s"),
    "speed_max": (_OPTIONAL, "positive", "m/s"),
    "accel_max": (_OPTIONAL, "positive", "m/s²"),
}
CYCLE_KEYS = {
    "dwell_pick": (_OPTIONAL, "nonnegative", "s"),
    "dwell_place": (_OPTIONAL, "nonnegative", "s"),
}
_SECTIONS = ("robot", "limits", "path", "solver", "output", "cycle")
# units of the other numbers, for sweeps and plots
_UNITS = {"path.pick": "m", "path.place": "m", "path.lift": "m", "path.corner": "m",
          "solver.N": "-", "solver.max_iter": "-", "output.sample_rate": "Hz"}


def unit(key: str) -> str:
    """The unit of a config key ("robot.l1" -> "m"; a point coordinate "path.place[0]" too)."""
    key = re.sub(r"\[\d\]$", "", key)
    section, _, name = key.partition(".")
    schema = {"robot": ROBOT_KEYS, "limits": LIMIT_KEYS, "cycle": CYCLE_KEYS}.get(section, {})
    if name in schema:
        return schema[name][2]
    return _UNITS.get(key, "-")


def _number(value: Any, key: str, rule: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{key} = {value!r}: must be a number")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(f"{key} = {value!r}: must be a finite number")
    if rule == "positive" and not x > 0:
        raise ConfigError(f"{key} = {value!r}: must be positive")
    if rule == "nonnegative" and not x >= 0:
        raise ConfigError(f"{key} = {value!r}: must not be negative")
    return x


def _mapping(value: Any, key: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"{key} = {value!r}: must be a mapping of keys to values")
    return value


def _check_keys(section: Mapping[str, Any], name: str, allowed, required=()) -> None:
    for k in section:
        if k not in allowed:
            raise ConfigError(
                f"{name}.{k}: unknown key (allowed: {', '.join(allowed)})"
            )
    for k in required:
        if k not in section:
            raise ConfigError(f"{name}.{k}: missing (required)")


def _numbers(section: Mapping[str, Any], name: str, schema) -> dict[str, float | None]:
    _check_keys(section, name, schema, [k for k, (req, _, _) in schema.items() if req])
    out: dict[str, float | None] = {}
    for k, (req, rule, _) in schema.items():
        if k in section and not (not req and section[k] is None):
            out[k] = _number(section[k], f"{name}.{k}", rule)
    return out


def _point(value: Any, key: str) -> tuple[float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ConfigError(f"{key} = {value!r}: must be a point [x, y] in metres")
    return (_number(value[0], f"{key}[0]", "any"), _number(value[1], f"{key}[1]", "any"))


def _integer(value: Any, key: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{key} = {value!r}: must be a whole number")
    if value < minimum:
        raise ConfigError(f"{key} = {value!r}: must be at least {minimum}")
    return value


def _path(section: Mapping[str, Any]) -> PathSpec:
    _check_keys(section, "path", ("pick", "place", "lift", "corner"),
                ("pick", "place", "lift", "corner"))
    pick = _point(section["pick"], "path.pick")
    place = _point(section["place"], "path.place")
    lift = _number(section["lift"], "path.lift", "positive")
    corner = _number(section["corner"], "path.corner", "positive")
    if pick == place:
        raise ConfigError(f"path.place = {list(place)}: must differ from path.pick")
    # Every straight length of the path must be >= 0.
    if lift < corner:
        raise ConfigError(
            f"path.corner = {corner:g}: must not exceed path.lift ({lift:g} m), "
            "the first straight segment would have negative length")
    span = abs(place[0] - pick[0])
    if span < 2 * corner:
        raise ConfigError(
            f"path.corner = {corner:g}: two corners need 2*corner <= |place.x - pick.x| "
            f"= {span:g} m")
    drop = pick[1] + lift - corner - place[1]
    if drop < 0:
        raise ConfigError(
            f"path.place[1] = {place[1]:g}: the place point must lie at least path.corner "
            f"({corner:g} m) below the horizontal segment at y = {pick[1] + lift:g} m")
    return PathSpec(pick=pick, place=place, lift=lift, corner=corner)


def problem_from_dict(data: Any, source: str | None = None) -> Problem:
    """Validate a config given as nested mappings (as parsed from YAML) into a Problem."""
    data = _mapping(data, "config")
    _check_keys(data, "config", _SECTIONS, ("robot", "limits", "path"))
    rb = _numbers(_mapping(data["robot"], "robot"), "robot", ROBOT_KEYS)
    robot = Robot(**{k: v for k, v in rb.items() if v is not None})
    if not robot.e_platform < robot.e_base:
        raise ConfigError(
            f"robot.e_platform = {robot.e_platform:g}: must be smaller than robot.e_base "
            f"({robot.e_base:g} m), the five-bar half-span e_base - e_platform must be positive")
    limits = Limits(**_numbers(_mapping(data["limits"], "limits"), "limits", LIMIT_KEYS))
    path = _path(_mapping(data["path"], "path"))

    sv = _mapping(data.get("solver") or {}, "solver")
    _check_keys(sv, "solver", ("method", "N", "max_iter", "nlp_solver", "tol"))
    default_method = "jerk" if limits.jerk_max is not None else "convex"
    given = sv.get("method") is not None
    method = check_method(sv["method"] if given else default_method, "solver.method")
    if method == "jerk" and limits.jerk_max is None:
        raise ConfigError("solver.method = 'jerk': needs limits.jerk_max (without a jerk "
                          "limit: method convex or phase_plane, or null for the default)")
    nlp_solver = sv.get("nlp_solver", "fast")
    if nlp_solver not in NLP_SOLVERS:
        raise ConfigError(f"solver.nlp_solver = {nlp_solver!r}: unknown NLP solver (allowed: "
                          f"{', '.join(NLP_SOLVERS)})")
    tol = sv.get("tol", DEFAULT_TOL)
    if tol is not None:
        tol = _number(tol, "solver.tol", "positive")
        if not tol < MAX_TOL:
            raise ConfigError(f"solver.tol = {tol:g}: must be below {MAX_TOL:g} (a relative "
                              "error of the traversal time; null: no grid refinement)")
    solver = SolverOptions(
        method=method,
        N=check_N(sv.get("N", 200), "solver.N"),
        max_iter=_integer(sv.get("max_iter", 3000), "solver.max_iter", 1),
        nlp_solver=nlp_solver,
        tol=tol,
        method_given=given,
    )
    ov = _mapping(data.get("output") or {}, "output")
    _check_keys(ov, "output", ("sample_rate",))
    output = OutputOptions(
        sample_rate=_number(ov.get("sample_rate", 1000.0), "output.sample_rate", "positive"))
    cycle = None
    if "cycle" in data:  # present, even empty: a cycle with the default dwells
        cv = _numbers(_mapping(data["cycle"] or {}, "cycle"), "cycle", CYCLE_KEYS)
        cycle = CycleOptions(**{k: v for k, v in cv.items() if v is not None})
    return Problem(robot=robot, limits=limits, path=path, solver=solver, output=output,
                   source=source, cycle=cycle)


def check_method(method: Any, key: str = "method") -> str:
    if method not in METHODS:
        raise ConfigError(f"{key} = {method!r}: unknown method (allowed: {', '.join(METHODS)})")
    return method


MIN_N = 10  # two grid intervals per path segment at least
DEFAULT_TOL = 1e-4  # relative error of the traversal time accepted by default
MAX_TOL = 0.1       # a larger "tolerance" would not be one


def check_N(N: Any, key: str = "N") -> int:
    """Grid intervals: a whole number ≥ MIN_N (two per path segment)."""
    if isinstance(N, bool) or not isinstance(N, int):
        raise ConfigError(f"{key} = {N!r}: must be a whole number")
    if N < MIN_N:
        raise ConfigError(f"{key} = {N!r}: must be at least {MIN_N} (two grid intervals per "
                          "path segment)")
    return N


def read_yaml(path: str | Path, what: str = "config file"):
    """The parsed content of a YAML file; ConfigError (naming the file) if it is missing,
    unreadable, not UTF-8 text, does not parse or is empty."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{p}: {what} not found") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not a text (UTF-8) {what}: byte {exc.start} cannot be "
                          "decoded") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the {what} ({exc.strerror})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or "invalid YAML"
        raise ConfigError(f"{p}: YAML does not parse{where}: {problem}") from None
    if data is None:
        raise ConfigError(f"{p}: the {what} is empty")
    return data


def load_config(path: str | Path) -> Problem:
    """Read and validate a YAML config file. Raises ConfigError on bad input."""
    return problem_from_dict(read_yaml(path), source=str(path))
