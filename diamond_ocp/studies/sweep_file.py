"""The sweep file: which config numbers vary over which values (validated like a config).

    method: convex        # optional, default: the config's solver.method
    N: 200                # optional, default: the config's solver.N
    vary:                 # combined as a grid; the first key varies slowest
      path.place[0]: {start: 0.05, stop: 0.35, num: 7}   # inclusive, evenly spaced
      robot.m_payload: [0.05, 0.10, 0.20]                # or a list of values

A swept key is any number of the config (``robot.l1``, ``limits.tau_max``, ``path.lift``,
``solver.N`` …) or a point coordinate (``path.pick[1]``, ``path.place[0]``). Unknown keys are
errors; every error names the key and the rule.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from ..config import LIMIT_KEYS, ROBOT_KEYS, check_method, check_N, read_yaml
from ..errors import ConfigError

KEY = re.compile(r"^(robot|limits|path|solver)\.([A-Za-z_0-9]+)(?:\[(\d+)\])?$")
_SCALARS = {
    "robot": set(ROBOT_KEYS),
    "limits": set(LIMIT_KEYS),
    "path": {"lift", "corner"},
    "solver": {"N"},
}
_POINTS = {"path": {"pick", "place"}}


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: swept keys with their values, the method and N (None: config's)."""

    keys: tuple[str, ...]
    values: tuple[tuple[float, ...], ...]
    method: str | None = None
    N: int | None = None

    @property
    def n_tasks(self) -> int:
        return math.prod(len(v) for v in self.values)

    def tasks(self):
        """(index, {key: value}) for every grid point, the first key varying slowest."""
        for i, combo in enumerate(itertools.product(*self.values)):
            yield i, dict(zip(self.keys, combo))

    def to_dict(self) -> dict:
        return {"method": self.method, "N": self.N,
                "vary": {k: list(v) for k, v in zip(self.keys, self.values)}}


def _check_key(key: Any) -> str:
    m = KEY.match(key) if isinstance(key, str) else None
    if not m:
        raise ConfigError(f"sweep.vary: {key!r}: not a config key (write section.key, e.g. "
                          "robot.m_payload, or section.point[i], e.g. path.place[0])")
    section, name, index = m.group(1), m.group(2), m.group(3)
    if index is None:
        if name in _SCALARS[section]:
            return key
        if name in _POINTS.get(section, ()):
            raise ConfigError(f"sweep.vary.{key}: a point; vary one coordinate, "
                              f"{key}[0] (x) or {key}[1] (y)")
    elif name in _POINTS.get(section, ()):
        if index in ("0", "1"):
            return key
        raise ConfigError(f"sweep.vary.{key}: a point has coordinates [0] (x) and [1] (y)")
    allowed = sorted(f"{section}.{k}" for k in _SCALARS[section]) + sorted(
        f"{section}.{k}[0|1]" for k in _POINTS.get(section, ()))
    raise ConfigError(f"sweep.vary.{key}: not a number of the config (allowed in {section}: "
                      f"{', '.join(allowed)})")


def _finite(value: Any, key: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{key} = {value!r}: must be a finite number")
    return float(value)


def _values(spec: Any, key: str) -> tuple[float, ...]:
    where = f"sweep.vary.{key}"
    if isinstance(spec, (list, tuple)):
        if not spec:
            raise ConfigError(f"{where} = []: needs at least one value")
        values = tuple(_finite(v, f"{where}[{i}]") for i, v in enumerate(spec))
    elif isinstance(spec, Mapping):
        extra = set(spec) - {"start", "stop", "num"}
        missing = {"start", "stop", "num"} - set(spec)
        if extra or missing:
            raise ConfigError(f"{where}: a range is {{start, stop, num}}"
                              + (f"; unknown: {', '.join(sorted(map(str, extra)))}" if extra
                                 else "")
                              + (f"; missing: {', '.join(sorted(missing))}" if missing else ""))
        start = _finite(spec["start"], f"{where}.start")
        stop = _finite(spec["stop"], f"{where}.stop")
        num = spec["num"]
        if isinstance(num, bool) or not isinstance(num, int) or num < 1:
            raise ConfigError(f"{where}.num = {num!r}: must be a whole number ≥ 1")
        if num == 1:
            values = (start,)
        else:
            # 12 significant digits: 0.3, not 0.30000000000000004, in the results file
            values = tuple(float(f"{start + (stop - start) * i / (num - 1):.12g}")
                           for i in range(num))
    else:
        raise ConfigError(f"{where} = {spec!r}: must be a list of values or a range "
                          "{start, stop, num}")
    if len(set(values)) != len(values):
        raise ConfigError(f"{where}: values repeat ({list(values)})")
    if key == "solver.N":
        for v in values:
            check_N(int(v) if float(v).is_integer() else v, where)
    return values


def sweep_from_dict(data: Any) -> Sweep:
    if not isinstance(data, Mapping):
        raise ConfigError(f"sweep: must be a mapping with keys vary, method, N (got {data!r})")
    unknown = set(data) - {"vary", "method", "N"}
    if unknown:
        raise ConfigError(f"sweep.{sorted(map(str, unknown))[0]}: unknown key "
                          "(allowed: vary, method, N)")
    vary = data.get("vary")
    if not isinstance(vary, Mapping) or not vary:
        raise ConfigError("sweep.vary: needs at least one key to vary, e.g. "
                          "'path.place[0]: {start: 0.05, stop: 0.35, num: 7}'")
    keys = tuple(_check_key(k) for k in vary)
    values = tuple(_values(vary[k], k) for k in keys)
    method = data.get("method")
    if method is not None:
        method = check_method(method, "sweep.method")
    N = data.get("N")
    if N is not None:
        N = check_N(N, "sweep.N")
        if "solver.N" in keys:
            raise ConfigError("sweep.N: give N either here or in sweep.vary.solver.N, not both")
    return Sweep(keys=keys, values=values, method=method, N=N)


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file (ConfigError on bad input)."""
    return sweep_from_dict(read_yaml(path, "sweep file"))
