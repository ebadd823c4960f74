"""Where a result came from: the ``provenance`` object of summary.json and the text of
``python -m diamond_ocp --version``.

Every field that cannot be found is null, never an error: the git commit outside a git
checkout or without git, a solver version CasADi does not report, the config's hash when
the result did not come from a file.
"""

from __future__ import annotations

import datetime
import hashlib
import platform
import re
import subprocess
from functools import lru_cache
from pathlib import Path

import casadi
import numpy

PACKAGE_DIR = Path(__file__).resolve().parent
GIT_TIMEOUT = 2.0  # s, for each git call


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(PACKAGE_DIR), *args], capture_output=True,
                             text=True, timeout=GIT_TIMEOUT, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


@lru_cache(maxsize=1)
def git_info() -> dict | None:
    """{"commit": sha, "dirty": bool} of the checkout the package is imported from; None
    when it is not in a git work tree whose top level holds this package (an installed
    copy), or git is missing."""
    top = _git("rev-parse", "--show-toplevel")
    if not top:
        return None
    try:
        PACKAGE_DIR.relative_to(Path(top).resolve())
    except ValueError:
        return None
    commit = _git("rev-parse", "HEAD")
    if not commit:
        return None
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": None if status is None else bool(status)}


@lru_cache(maxsize=1)
def solver_versions() -> dict:
    """The versions of CasADi and of the Ipopt it was built with, as far as CasADi reports
    them (its feature list names the Ipopt release it built)."""
    out = {"casadi": casadi.__version__, "ipopt": None}
    try:
        features = casadi.CasadiMeta.feature_list()
    except Exception:  # an older CasADi without it: the versions stay unknown
        return out
    m = re.search(r"BUILD_IPOPT_VERSION=([^)\s]+)", features)
    if m:
        out["ipopt"] = m.group(1)
    return out


def config_record(path) -> dict | None:
    """{"path": the config file as given, "sha256": of its bytes}; None without a path,
    the hash null when the file cannot be read."""
    if path is None:
        return None
    try:
        digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError:
        digest = None
    return {"path": str(path), "sha256": digest}


def provenance(result=None, config=None) -> dict:
    """The provenance object of summary.json.

    result: the Result (its NLP solver); config: config_record(...) taken when the config
    was read (default: the record of the result's source file, read now)."""
    from . import __version__

    if config is None and result is not None:
        config = config_record(result.problem.source)
    git = git_info()
    versions = solver_versions()
    nlp = (result.nlp_solver or None) if result is not None else None
    return {
        "package": "diamond_ocp",
        "version": __version__,
        "git_commit": git["commit"] if git else None,
        "git_dirty": git["dirty"] if git else None,
        "python": platform.python_version(),
        "numpy": _numpy_version(),
        "casadi": versions["casadi"],
        "nlp_solver": nlp,
        # "fast" is the package's own solver: its version is the package's
        "solver_versions": {"fast": __version__, "ipopt": versions["ipopt"]},
        "timestamp": datetime.datetime.now(datetime.timezone.utc).isoformat(
            timespec="seconds").replace("+00:00", "Z"),
        "config": config,
    }


def _numpy_version() -> str:

    return numpy.__version__


def version_text() -> str:
    """One line: the package version, its git commit when known, CasADi's and Ipopt's."""
    from . import __version__

    git = git_info()
    commit = f" (git {git['commit'][:12]}{', modified' if git['dirty'] else ''})" if git else ""
    v = solver_versions()
    solvers = ", ".join(f"{k} {v[k]}" for k in ("casadi", "ipopt") if v[k])
    return f"diamond_ocp {__version__}{commit}; {solvers}; Python {platform.python_version()}"
