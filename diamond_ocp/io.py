"""Output files (docs/reference.md, "Output files"), written atomically.

Every file is written to a temporary name in the output directory and renamed into place
once complete, so a reader never sees half a file; its mode follows the umask in force when
it is written, as for any file the user creates. ``discard_outputs`` removes what an earlier
run left in a directory, so that a failed run leaves no stale files behind; ``write_outputs``
removes the files of an earlier run that this one does not write (e.g. cycle.csv of a run
with --cycle), and on failure every file it wrote; ``check_output_dir`` refuses an output
location that cannot be a directory before any work is done.
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import warnings
from pathlib import Path

import numpy as np

from .errors import ConfigError
from .result import COLUMNS, Result

# what a solve writes (plots.PLOT_FILES are the figures; cycle.png with a cycle)
DATA_FILES = ("summary.json", "trajectory.csv", "joints.csv", "joints.json", "cycle.csv")
CYCLE_PLOT = "cycle.png"


def _umask() -> int:
    """The process's umask, read from /proc without changing it where Linux offers it."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode of a new file under the current umask (0644 with umask 022)."""
    return 0o666 & ~_umask()


def atomic_file(path: Path, write, suffix: str = ".tmp") -> Path:
    """Write a file by ``write(tmp_path)`` to a temporary name beside it (ending in
    ``suffix``), give it the mode the umask gives and rename it; nothing is left on
    failure."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix="." + path.name + ".", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.chmod(tmp, file_mode())  # mkstemp's 0600 → the usual mode of a new file
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write(path: Path, write, binary: bool = False) -> Path:
    """Write a file by ``write(fh)`` (an open text or binary file) atomically."""
    mode = "wb" if binary else "w"
    kw = {} if binary else {"encoding": "utf-8", "newline": "\n"}

    def to(tmp):
        with open(tmp, mode, **kw) as fh:
            write(fh)
    return atomic_file(path, to)


def write_json(path: Path, data: dict) -> Path:
    return atomic_write(path, lambda fh: json.dump(jsonable(data), fh, indent=2,
                                                   allow_nan=False))


def write_csv(path: Path, columns: dict[str, np.ndarray], names=COLUMNS,
              text_column: str | None = None) -> Path:
    """A CSV of the numeric columns ``names`` (12 significant digits), and ``text_column``
    (strings) last if given."""
    data = np.column_stack([np.asarray(columns[c], dtype=float) for c in names])
    header = [*names, *([text_column] if text_column else [])]

    def write(fh):
        fh.write(",".join(header) + "\n")
        if text_column is None:
            np.savetxt(fh, data, delimiter=",", fmt="%.12g")
            return
        buf = io.StringIO()
        np.savetxt(buf, data, delimiter=",", fmt="%.12g")
        for line, text in zip(buf.getvalue().splitlines(), columns[text_column]):
            fh.write(f"{line},{text}\n")

    return atomic_write(path, write)


def write_trajectory(path: Path, columns: dict[str, np.ndarray]) -> Path:
    return write_csv(path, columns, COLUMNS)


def read_trajectory(path: str | Path) -> dict[str, np.ndarray]:
    """Read a trajectory.csv back into columns (checks the header)."""
    path = Path(path)
    with open(path, encoding="utf-8") as fh:
        header = fh.readline().strip().split(",")
    if tuple(header) != COLUMNS:
        raise ValueError(f"{path}: header {header} is not the trajectory.csv header "
                         f"{list(COLUMNS)}")
    with warnings.catch_warnings():   # no rows: numpy's warning, then the error below
        warnings.simplefilter("ignore", UserWarning)
        data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if data.shape[1] != len(COLUMNS):   # (a header alone loads as an empty (0, 1) array)
        if not data.size:
            raise ValueError(f"{path}: no rows after the header")
        raise ValueError(f"{path}: rows of {data.shape[1]} values, the header has "
                         f"{len(COLUMNS)}")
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
                  columns=None, *, rate: float | None = None, hold_last: bool = False,
                  joints: bool = True, cycle=None, provenance: dict | None = None,
                  extra_names=(), drawer=None) -> list[Path]:
    """Write a solve's files into out_dir; returns the paths written.

    summary.json (with ``provenance``, default provenance.provenance(result), and a
    ``cycle`` object when ``cycle`` is given), the figures (plots.save_all; cycle.png
    with a cycle),
    trajectory.csv (``columns``, default sampled at ``rate`` Hz, default
    output.sample_rate; ``hold_last``: a uniform grid, see export.py), joints.csv and
    joints.json (its joint columns) and cycle.csv (the analysis.Cycle ``cycle`` on the
    uniform grid at ``rate``). ``drawer``: a plots.Drawer to draw the figures. Files of an
    earlier run that this one does not write (of DATA_FILES, plots.PLOT_FILES and
    ``extra_names``) are removed; if writing fails, so is every file of the run, and the
    exception propagates."""
    from . import export
    from .plots import PLOT_FILES
    from .provenance import provenance as make_provenance

    out = Path(out_dir)
    rate = export.check_rate(rate or result.problem.output.sample_rate)
    ours = (*PLOT_FILES, CYCLE_PLOT, *extra_names)
    try:
        out.mkdir(parents=True, exist_ok=True)
        if columns is None:
            columns = export.trajectory_columns(result, rate, hold_last)
        summary = result.summary()
        summary["export"] = {"sample_rate": rate, "hold_last": bool(hold_last)}
        if cycle is not None:
            summary["cycle"] = export.cycle_summary(cycle)
        summary["provenance"] = (make_provenance(result) if provenance is None
                                 else provenance)
        written = [write_json(out / "summary.json", summary)]
        # the data files before the figures (a drawer may still be importing: the time is
        # not lost), listed after them
        data = [write_trajectory(out / "trajectory.csv", columns)]
        if joints:
            data.append(write_csv(out / "joints.csv", columns, export.JOINT_COLUMNS))
            data.append(write_json(out / "joints.json",
                                   export.joints_document(columns, rate, hold_last)))
        if cycle is not None:
            data.append(write_csv(out / "cycle.csv", export.cycle_columns(cycle, rate),
                                  COLUMNS, text_column="phase"))
        if plots:
            from .plots import plot_cycle, save_all, save_figure

            written += save_all(result, out, drawer)
            if cycle is not None:
                written.append(save_figure(plot_cycle(cycle), out / CYCLE_PLOT))
        written += data
    except BaseException:
        discard_outputs(out, ours)
        raise
    discard_outputs(out, ours, keep={p.name for p in written})
    return written


COMPARE_FILES = ("compare.json", "compare.md", "compare.png")


def write_compare(out_dir: str | Path, results, report: dict, table: str) -> list[Path]:
    """compare.json (``report``), compare.md (``table``) and compare.png (plots.plot_compare
    of ``results``) into out_dir; on failure none of them is left."""
    from .plots import plot_compare, save_figure

    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
        return [write_json(out / "compare.json", report),
                atomic_write(out / "compare.md", lambda fh: fh.write(table)),
                save_figure(plot_compare(results), out / "compare.png")]
    except BaseException:
        discard_outputs(out, COMPARE_FILES, data=False)
        raise


def discard_outputs(out_dir: str | Path, names=(), keep=(), data: bool = True) -> None:
    """Remove the files an earlier run left in out_dir (the data files of a solve unless
    ``data`` is false, and ``names``; not those in ``keep``), so that a failed run leaves
    none behind."""
    out = Path(out_dir)
    for name in (*(DATA_FILES if data else ()), *names):
        p = out / name
        if name not in keep and p.is_file():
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
