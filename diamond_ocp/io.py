"""Output files (docs/reference.md, "Output files"), written atomically.

Every file is written to a temporary name in the output directory and renamed into place
once complete, so a reader never sees half a file; its mode follows the umask, as for any
file the user creates. ``discard_outputs`` removes what an earlier run left in a directory,
so that a failed run leaves no stale files behind; ``check_output_dir`` refuses an output
location that cannot be a directory before any work is done.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .result import COLUMNS, Result

# what a solve writes (plots.PLOT_FILES are the figures)
DATA_FILES = ("summary.json", "trajectory.csv")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_MODE = 0o666 & ~_umask()


def atomic_write(path: Path, write, binary: bool = False) -> Path:
    """Write a file by ``write(fh)`` to a temporary name beside it, then rename it."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        mode = "wb" if binary else "w"
        kw = {} if binary else {"encoding": "utf-8", "newline": "\n"}
        with os.fdopen(fd, mode, **kw) as fh:
            write(fh)
        os.chmod(tmp, _MODE)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_json(path: Path, data: dict) -> Path:
    return atomic_write(path, lambda fh: json.dump(jsonable(data), fh, indent=2,
                                                   allow_nan=False))


def write_trajectory(path: Path, columns: dict[str, np.ndarray]) -> Path:
    data = np.column_stack([columns[c] for c in COLUMNS])

    def write(fh):
        fh.write(",".join(COLUMNS) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.12g")

    return atomic_write(path, write)


def read_trajectory(path: str | Path) -> dict[str, np.ndarray]:
    """Read a trajectory.csv back into columns (checks the header)."""
    path = Path(path)
    with open(path, encoding="utf-8") as fh:
        header = fh.readline().strip().split(",")
    if tuple(header) != COLUMNS:
        raise ValueError(f"{path}: header {header} is not the trajectory.csv header "
                         f"{list(COLUMNS)}")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {c: data[:, i] for i, c in enumerate(COLUMNS)}


def check_output_dir(out_dir: str | Path) -> Path:
    """The output directory as a Path; ConfigError if it, or a parent, is not a directory
    or it cannot be written (checked before a solve, so no work is lost)."""
    out = Path(out_dir)
    for p in [out, *out.parents]:
        if p.exists():
            if not p.is_dir():
                what = "is a file" if p == out else f"lies under the file {p}"
                raise ConfigError(f"--out {out}: {what}, not a directory")
            if not os.access(p, os.W_OK | os.X_OK):
                raise ConfigError(f"--out {out}: cannot write in {p}")
            break
    return out


def write_outputs(result: Result, out_dir: str | Path, plots: bool = True,
                  columns=None) -> list[Path]:
    """summary.json, the figures (plots.save_all) and trajectory.csv, in that order, into
    out_dir; returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    columns = result.sample() if columns is None else columns
    written = [write_json(out / "summary.json", result.summary())]
    if plots:
        from .plots import save_all

        written += save_all(result, out)
    written.append(write_trajectory(out / "trajectory.csv", columns))
    return written


def discard_outputs(out_dir: str | Path, names=()) -> None:
    """Remove the files an earlier run left in out_dir (the data files and ``names``), so
    that a failed run leaves none behind."""
    out = Path(out_dir)
    for name in (*DATA_FILES, *names):
        p = out / name
        if p.is_file():
            p.unlink()


def jsonable(x):
    """x with numpy scalars as Python numbers and non-finite floats as None (JSON null)."""
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    return x
