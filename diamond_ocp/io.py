"""Output files of SPEC §7, written atomically.

Every file is written to a temporary name in the output directory and renamed into place
once complete, so a reader never sees half a file; trajectory.csv is written last of the
data files. ``discard_outputs`` removes a stale trajectory.csv after a failed run.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np

from .result import COLUMNS, Result


def _atomic_write(path: Path, write) -> None:
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_summary(path: Path, summary: dict) -> None:
    _atomic_write(path, lambda fh: json.dump(summary, fh, indent=2, allow_nan=False))


def write_trajectory(path: Path, columns: dict[str, np.ndarray]) -> None:
    data = np.column_stack([columns[c] for c in COLUMNS])

    def write(fh):
        fh.write(",".join(COLUMNS) + "\n")
        np.savetxt(fh, data, delimiter=",", fmt="%.12g")

    _atomic_write(path, write)


def read_trajectory(path: str | Path) -> dict[str, np.ndarray]:
    """Read a trajectory.csv back into columns (checks the header of SPEC §7)."""
    path = Path(path)
    with open(path, encoding="utf-8") as fh:
        header = fh.readline().strip().split(",")
    if tuple(header) != COLUMNS:
        raise ValueError(f"{path}: header {header} is not the SPEC §7 header {list(COLUMNS)}")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {c: data[:, i] for i, c in enumerate(COLUMNS)}


def write_outputs(result: Result, out_dir: str | Path, plots: bool = True) -> list[Path]:
    """summary.json, the plots and trajectory.csv into out_dir; returns the paths written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    columns = result.sample()
    written = []
    p = out / "summary.json"
    write_summary(p, _jsonable(result.summary()))
    written.append(p)
    if plots:
        from .plots import save_all

        written += save_all(result, out, columns)
    p = out / "trajectory.csv"
    write_trajectory(p, columns)
    written.append(p)
    return written


def discard_outputs(out_dir: str | Path) -> None:
    """Remove a trajectory.csv left by an earlier run, so a failed run leaves none behind."""
    p = Path(out_dir) / "trajectory.csv"
    if p.exists():
        p.unlink()


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if np.isfinite(x) else None
    if isinstance(x, np.integer):
        return int(x)
    return x
