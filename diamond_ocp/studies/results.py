"""The results file of a sweep: one CSV row per finished task, appended and flushed as tasks
finish (floats written exactly), and sweep.json beside it, so that an interrupted sweep
resumes where it stopped and a different sweep into the same directory is refused."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any, Mapping

from ..errors import ConfigError
from ..io import write_json
from .sweep_file import Sweep
from .sweep_task import OUTPUT_COLUMNS

RESULTS = "results.csv"
MANIFEST = "sweep.json"


def columns(sweep: Sweep) -> list[str]:
    return ["task", *sweep.keys, *OUTPUT_COLUMNS]


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return repr(value)  # shortest exact repr: a float read back is the same float
    return str(value)


def format_row(row: Mapping[str, Any], cols) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([_cell(row[c]) for c in cols])
    return buf.getvalue()


def parse_value(column: str, text: str):
    if column in ("task", "iterations", "N"):
        return int(text) if text else None
    if column in ("method", "status", "message"):
        return text
    return float(text)


def read_results(path: str | Path) -> list[dict]:
    """The rows of a results.csv, typed (an unfinished last line is ignored)."""
    path = Path(path)
    with open(path, encoding="utf-8", newline="") as fh:
        text = fh.read()
    if not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    reader = csv.reader(io.StringIO(text))
    header = next(reader, None)
    if header is None:
        return []
    return [{c: parse_value(c, v) for c, v in zip(header, line)} for line in reader
            if len(line) == len(header)]


class ResultStore:
    """results.csv and sweep.json in one directory; rows are appended one complete line at
    a time and flushed, so an interrupted sweep keeps every finished task."""

    def __init__(self, out: Path, base: Mapping[str, Any], sweep: Sweep):
        self.out = Path(out)
        self.sweep = sweep
        self.cols = columns(sweep)
        self.manifest = {"config": base, "sweep": sweep.to_dict(), "columns": self.cols}
        self.done: set[int] = set()
        self._fh = None

    def check(self) -> None:
        """Raise ConfigError if the directory holds another sweep (writes nothing)."""
        man = self.out / MANIFEST
        if man.exists():
            old = json.loads(man.read_text(encoding="utf-8"))
            expected = json.loads(json.dumps(self.manifest))  # as it reads back from disk
            if old != expected:
                which = [k for k in expected if old.get(k) != expected[k]]
                raise ConfigError(
                    f"--out {self.out}: holds the results of a different sweep ({MANIFEST}: "
                    f"{', '.join(which)} differ); choose another --out or remove the directory")

    def open(self) -> int:
        """Create or resume; returns the number of tasks already done."""
        self.check()
        man = self.out / MANIFEST
        res = self.out / RESULTS
        self.out.mkdir(parents=True, exist_ok=True)
        if not man.exists():
            write_json(man, self.manifest)
        if res.exists():
            with open(res, "rb+") as fh:  # drop an unfinished last line (killed mid-write)
                data = fh.read()
                if data and not data.endswith(b"\n"):
                    fh.truncate(data.rfind(b"\n") + 1)
            self.done = {r["task"] for r in read_results(res)}
        new = not res.exists() or res.stat().st_size == 0
        self._fh = open(res, "a", encoding="utf-8", newline="")
        if new:
            self._fh.write(",".join(self.cols) + "\n")
            self._fh.flush()
        return len(self.done)

    def add(self, row: Mapping[str, Any]) -> None:
        if row["task"] in self.done:
            return
        self._fh.write(format_row(row, self.cols))
        self._fh.flush()
        self.done.add(row["task"])

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None

    def rows(self) -> list[dict]:
        return sorted(read_results(self.out / RESULTS), key=lambda r: r["task"])
