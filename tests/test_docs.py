"""docs/reference.md against the code: these tests fail when the reference drifts.

Everything checked here is derived from the code, not from a hand-written list: the config
keys from the config dataclasses and the validator's own "allowed" messages, the commands
and options from the argparse parser, the summary.json keys from a real solve, the columns
and file names from the writers' constants, the JSON keys of compare/bench/simulate from
the dict literals of the functions that build them.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import re
import textwrap
import typing
from pathlib import Path

import pytest
import yaml

import diamond_ocp
from diamond_ocp import config as config_module
from diamond_ocp.config import Problem, load_config, problem_from_dict
from diamond_ocp.errors import ConfigError, DiamondError

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "reference.md"
BATTERY = ROOT / "configs" / "battery.yaml"


# --- reading the document ------------------------------------------------------------------

@pytest.fixture(scope="module")
def doc() -> str:
    return DOC.read_text(encoding="utf-8")


HEADING = re.compile(r"^(#{1,6})\s+(.*?)\s*$", re.MULTILINE)


def headings(text: str) -> list[tuple[int, str, int]]:
    """(level, title without backticks, offset) of every heading outside code blocks."""
    out = []
    for m in HEADING.finditer(_without_fences(text)):
        out.append((len(m.group(1)), m.group(2).replace("`", "").strip(), m.start()))
    return out


def _without_fences(text: str) -> str:
    """The text with fenced code blocks blanked (same length, so offsets hold)."""
    return re.sub(r"```.*?```", lambda m: re.sub(r"[^\n]", " ", m.group(0)), text, flags=re.DOTALL)


def section(text: str, title: str, level: int | None = None) -> str:
    """The text under the heading ``title`` (backticks ignored) up to the next heading of
    the same or a higher level."""
    hs = headings(text)
    found = [(lv, off) for lv, t, off in hs if t == title and (level is None or lv == level)]
    assert found, f"docs/reference.md has no heading {title!r}"
    lv, off = found[0]
    end = next((o for l2, _, o in hs if o > off and l2 <= lv), len(text))
    return text[off:end]


def preamble(text: str) -> str:
    """The text of a section before its first subheading."""
    hs = headings(text)
    return text[: hs[1][2]] if len(hs) > 1 else text


def rows(text: str) -> list[list[str]]:
    """The cells of every table row (header and separator rows included)."""
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("|") and line.endswith("|"):
            cells = re.split(r"(?<!\\)\|", line[1:-1])
            out.append([c.strip() for c in cells])
    return out


def tables(text: str) -> list[tuple[list[str], list[list[str]]]]:
    """(header, body rows) of every table in text."""
    out, header, body = [], None, []
    for line in text.splitlines() + [""]:
        r = rows(line)
        if r:
            if header is None:
                header = [c.lower() for c in r[0]]
            elif not set("".join(r[0])) <= set("-: "):
                body.append(r[0])
        elif header is not None:
            out.append((header, body))
            header, body = None, []
    return out


def code_spans(text: str) -> list[str]:
    return re.findall(r"`([^`\n]+)`", text)


def has_token(text: str, name: str) -> bool:
    """Whether ``name`` occurs as a whole token in a code span of text."""
    pat = re.compile(r"(?<![\w-])" + re.escape(name) + r"(?![\w-])")
    return any(pat.search(s) for s in code_spans(text))


def first_cell_tokens(body: list[list[str]]) -> set[str]:
    """The code spans of the first cell of each row."""
    out = set()
    for r in body:
        out.update(s.strip() for s in code_spans(r[0]))
    return out


def row_for(text: str, name: str) -> list[str] | None:
    """The first table row whose first cell holds the code span ``name`` (or one that
    starts with ``name `` / ``name``: an option with its metavar), with its table header."""
    for header, body in tables(text):
        for r in body:
            spans = [s.strip() for s in code_spans(r[0])]
            if any(s == name or s.startswith(name + " ") for s in spans):
                return header, r
    return None


def numbers(cell: str) -> list[float]:
    return [float(x) for x in re.findall(r"(?<![\w.])-?\d+(?:\.\d+)?(?:e-?\d+)?", cell)]


# --- the document itself -------------------------------------------------------------------

def test_self_contained(doc):
    assert "SPEC" not in doc
    assert "../" not in doc
    assert not re.search(r"\bissues? \d+", doc, re.IGNORECASE), "the reference cites issue numbers"


def test_sections_the_code_cites_exist(doc):
    """Every ``docs/reference.md, "X"`` in the package names a heading of the document."""
    titles = {t for _, t, _ in headings(doc)}
    cited = set()
    for py in (ROOT / "diamond_ocp").rglob("*.py"):
        cited.update(re.findall(r'docs/reference\.md, "([^"]+)"', py.read_text(encoding="utf-8")))
    assert cited, "no citation of the reference found in the package (pattern changed?)"
    missing = sorted(c for c in cited if c not in titles)
    assert not missing, f"cited in the code but no such heading: {missing}"


def _slug(title: str) -> str:
    s = title.strip().lower()
    s = re.sub(r"[^\w\- ]", "", s)
    return s.replace(" ", "-")


def test_internal_links_resolve(doc):
    slugs = {_slug(t) for _, t, _ in headings(doc)}
    links = set(re.findall(r"\]\(#([^)]+)\)", doc))
    assert links
    assert not sorted(links - slugs), f"links to no heading: {sorted(links - slugs)}"


# --- config --------------------------------------------------------------------------------

def _allowed(message: str) -> list[str]:
    m = re.search(r"allowed(?: in \w+)?: ([^)]*)\)", message)
    assert m, f"no 'allowed' list in {message!r}"
    return [x.strip() for x in m.group(1).split(",")]


@pytest.fixture(scope="module")
def full_config() -> dict:
    """The battery config resolved, with a cycle section: every key with a value."""
    return load_config(BATTERY).replace(cycle={}).to_dict()


def _section_classes() -> dict[str, type]:
    """Section name -> dataclass, from the annotations of Problem."""
    out = {}
    for name, hint in typing.get_type_hints(Problem).items():
        for t in (hint, *typing.get_args(hint)):
            if dataclasses.is_dataclass(t):
                out[name] = t
    return out


def _dataclass_keys() -> dict[str, dataclasses.Field]:
    out = {}
    for section, cls in _section_classes().items():
        for f in dataclasses.fields(cls):
            if f.repr:  # internal fields (SolverOptions.method_given) are no config keys
                out[f"{section}.{f.name}"] = f
    return out


def _validator_sections(full: dict) -> list[str]:
    with pytest.raises(ConfigError) as exc:
        problem_from_dict({**full, "no_such_section": 1})
    return _allowed(str(exc.value))


def _validator_keys(full: dict) -> set[str]:
    """section.key for every key the validator allows, read from its error messages."""
    keys = set()
    for section in _validator_sections(full):
        data = yaml.safe_load(yaml.safe_dump(full))
        data.setdefault(section, {})
        data[section]["no_such_key"] = 1
        with pytest.raises(ConfigError) as exc:
            problem_from_dict(data)
        keys.update(f"{section}.{k}" for k in _allowed(str(exc.value)))
    return keys


@pytest.fixture(scope="module")
def config_keys(full_config) -> set[str]:
    keys = _validator_keys(full_config) | set(_dataclass_keys())
    keys |= {f"{s}.{k}" for s, d in full_config.items() for k in d}
    assert {"limits.tau_max", "solver.tol", "output.sample_rate", "cycle.dwell_pick"} <= keys
    return keys


def test_every_config_section_has_a_heading(doc, full_config):
    cfg = section(doc, "Config", 2)
    titles = {t for _, t, _ in headings(cfg)}
    for name in _validator_sections(full_config):
        assert name in titles, f"Config: no subsection for the section {name!r}"


def test_every_config_key_has_a_row(doc, config_keys):
    cfg = section(doc, "Config", 2)
    missing = sorted(k for k in config_keys if row_for(cfg, k) is None)
    assert not missing, f"config keys without a row in Config: {missing}"


def test_no_row_for_a_key_the_config_rejects(doc, config_keys):
    cfg = section(doc, "Config", 2)
    documented = set()
    for header, body in tables(cfg):
        if header and header[0] == "key":
            documented |= {t for t in first_cell_tokens(body) if re.match(r"^\w+\.\w+$", t)}
    extra = sorted(documented - config_keys)
    assert not extra, f"documented but not accepted by config.py: {extra}"


def _is_required(full: dict, key: str) -> bool:
    section_name, name = key.split(".")
    data = yaml.safe_load(yaml.safe_dump(full))
    del data[section_name][name]
    try:
        problem_from_dict(data)
    except ConfigError as exc:
        return "missing (required)" in str(exc)
    return False


def test_config_rows_give_unit_default_and_required(doc, config_keys, full_config):
    cfg = section(doc, "Config", 2)
    fields = _dataclass_keys()
    bad = []
    for key in sorted(config_keys):
        header, r = row_for(cfg, key)
        cell = dict(zip(header, r))
        unit = config_module.unit(key)
        if cell.get("unit", "").strip() not in ({unit} | ({"-", "—"} if unit == "-" else set())):
            bad.append(f"{key}: unit {cell.get('unit')!r}, code says {unit!r}")
        default = cell.get("default", "")
        if _is_required(full_config, key):
            if "required" not in default:
                bad.append(f"{key}: required by config.py, the row says {default!r}")
            continue
        if "required" in default:
            bad.append(f"{key}: optional in config.py, the row says required")
        f = fields.get(key)
        if f is None or f.default is dataclasses.MISSING:
            continue  # a derived default (solver.method): described in words
        d = f.default
        if d is None:
            ok = "null" in default
        elif isinstance(d, str):
            ok = d in default
        else:
            ok = any(abs(x - float(d)) <= 1e-12 * max(1.0, abs(float(d))) for x in numbers(default))
        if not ok:
            bad.append(f"{key}: default {d!r} in the code, the row says {default!r}")
    assert not bad, "\n".join(bad)


def test_methods_and_solvers_named(doc):
    cfg = section(doc, "Config", 2)
    for m in config_module.METHODS:
        assert has_token(cfg, m), m
    for s in config_module.NLP_SOLVERS:
        assert has_token(cfg, s), s
    row = row_for(cfg, "solver.N")[1]
    assert str(config_module.MIN_N) in " ".join(row)
    row = row_for(cfg, "solver.tol")[1]
    assert any(abs(x - config_module.MAX_TOL) < 1e-12 for x in numbers(" ".join(row)))


def test_methods_table_matches_the_planners(doc):
    """Which method enforces which limit, as the planners decide it."""
    from diamond_ocp.limits import KINDS, active_limits
    from diamond_ocp.planners.convex import convex_limits
    from diamond_ocp.planners.phase_plane import plane_limits

    everything = load_config(BATTERY).replace(limits={k.key: 1.0 for k in KINDS})
    enforced = {
        "convex": {lim.key for lim in convex_limits(everything)},
        "jerk": {lim.key for lim in active_limits(everything.limits)},
        "phase_plane": {lim.key for lim in plane_limits(everything)},
    }
    enforced["phase_plane with jerk_max"] = enforced["phase_plane"] | {"jerk_max"}
    methods = section(doc, "Methods", 3)
    table = next(((h, b) for h, b in tables(methods) if h and h[0] == "limit"), None)
    assert table, "Methods: no table of limits per method"
    header, body = table
    columns = [c.replace("`", "") for c in header]
    seen = set()
    bad = []
    for r in body:
        for key in (s.strip() for s in code_spans(r[0])):
            seen.add(key)
            for col, cell in zip(columns[1:], r[1:]):
                says = cell.strip().startswith("enforced")
                if col not in enforced:
                    bad.append(f"unknown column {col!r}")
                    continue
                if says != (key in enforced[col]):
                    bad.append(f"{key} / {col}: table says {cell!r}")
    assert seen == {k.key for k in KINDS}, f"limits in the table: {sorted(seen)}"
    assert not bad, "\n".join(bad)


def test_limit_row_names_documented(doc):
    from diamond_ocp.limits import KINDS

    out = section(doc, "Output files", 2)
    for kind in KINDS:
        for label in kind.labels:
            assert has_token(out, label), f"active_constraints row name {label!r}"


# --- sweep file ----------------------------------------------------------------------------

def test_sweep_file_keys(doc):
    from diamond_ocp.studies.sweep_file import _check_key, sweep_from_dict

    sw = section(doc, "sweep", 3)
    with pytest.raises(ConfigError) as exc:
        sweep_from_dict({"vary": {"robot.l1": [0.25]}, "no_such_key": 1})
    for key in _allowed(str(exc.value)):
        assert row_for(sw, key) is not None, f"sweep file key {key!r} has no row"
        assert has_token(sw, key), f"sweep file key {key!r} not in the sweep section"
    for sec in ("robot", "limits", "path", "solver"):
        with pytest.raises(ConfigError) as exc:
            _check_key(f"{sec}.no_such_key")
        allowed = _allowed(str(exc.value))
        if sec in ("robot", "limits"):  # "any number of the robot or limits section"
            assert has_token(sw, sec)
            continue
        for key in allowed:
            for k in ([key.replace("[0|1]", "[0]"), key.replace("[0|1]", "[1]")]
                      if "[0|1]" in key else [key]):
                assert has_token(sw, k), f"sweepable key {k!r} not in the sweep section"


def test_sweep_example_is_the_example_file(doc):
    """The fenced sweep example parses and is accepted by the sweep validator."""
    from diamond_ocp.studies.sweep_file import sweep_from_dict

    sw = section(doc, "sweep", 3)
    blocks = re.findall(r"```yaml\n(.*?)```", sw, re.DOTALL)
    assert blocks
    sweep_from_dict(yaml.safe_load(blocks[0]))
    assert (ROOT / "configs" / "sweep_place.yaml").is_file()
    assert has_token(sw, "configs/sweep_place.yaml")


# --- command line --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def parser():
    from diamond_ocp.cli import build_parser

    return build_parser()


def _subparsers(parser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


def test_every_subcommand_has_a_section(doc, parser):
    cl = section(doc, "Command line", 2)
    titles = {t for _, t, _ in headings(cl)}
    subs = _subparsers(parser)
    assert {"solve", "validate", "compare", "bench", "sweep", "simulate"} <= set(subs)
    missing = sorted(set(subs) - titles)
    assert not missing, f"subcommands without a section: {missing}"


def test_global_options(doc, parser):
    top = preamble(section(doc, "Command line", 2))
    for action in parser._actions:
        for opt in action.option_strings:
            assert has_token(top, opt), f"global option {opt} not in the Command line table"


def test_every_option_has_a_row(doc, parser):
    """Each subcommand's section has a row for every argument and option, with its
    default and its choices."""
    cl = section(doc, "Command line", 2)
    bad = []
    for name, sub in _subparsers(parser).items():
        text = section(cl, name, 3)
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            if action.option_strings:
                names = action.option_strings
            else:
                names = [action.dest.upper()]
            found = next((row_for(text, n) for n in names if row_for(text, n)), None)
            if found is None:
                bad.append(f"{name}: no row for {names[0]}")
                continue
            header, r = found
            line = " ".join(r)
            for choice in action.choices or ():
                if choice not in line:
                    bad.append(f"{name} {names[0]}: choice {choice!r} not in its row")
            d = action.default
            if d in (None, False, argparse.SUPPRESS) or isinstance(d, bool):
                continue
            cell = dict(zip(header, r)).get("default", line)
            ok = (d in cell) if isinstance(d, str) else any(
                abs(x - float(d)) < 1e-12 for x in numbers(cell))
            if not ok:
                bad.append(f"{name} {names[0]}: default {d!r}, the row says {cell!r}")
    assert not bad, "\n".join(bad)


def test_every_option_string_appears(doc, parser):
    strings = {o for a in parser._actions for o in a.option_strings}
    for sub in _subparsers(parser).values():
        strings |= {o for a in sub._actions for o in a.option_strings}
    missing = sorted(s for s in strings if not has_token(doc, s))
    assert not missing, f"option strings not in the reference: {missing}"
    # and no option the parser does not have
    mentioned = set(re.findall(r"(?<![\w-])--[A-Za-z][\w-]*", doc))
    extra = sorted(mentioned - strings)
    assert not extra, f"options in the reference that no parser has: {extra}"


def _error_classes() -> list[type]:
    # the modules that define MissingMuJoCo and SweepError
    from diamond_ocp.simulate import _mujoco
    from diamond_ocp.studies import executors

    assert _mujoco.MissingMuJoCo and executors.SweepError

    out, todo = [], [DiamondError]
    while todo:
        cls = todo.pop()
        for sub in cls.__subclasses__():
            if sub.__module__.startswith("diamond_ocp") and sub not in out:
                out.append(sub)
                todo.append(sub)
    return out


def test_exit_statuses(doc):
    from diamond_ocp.cli import _PREFIX

    cl = preamble(section(doc, "Command line", 2))
    statuses = {r[0] for h, b in tables(cl) for r in b}
    assert {"0", "1", "2", "130"} <= statuses, statuses
    classes = _error_classes()
    assert len(classes) >= 6
    bad = []
    for cls in classes:
        found = row_for(cl, cls.__name__)
        if found is None:
            bad.append(f"{cls.__name__}: no row")
            continue
        _, r = found
        if r[-1] != str(cls.exit_status):
            bad.append(f"{cls.__name__}: exit status {cls.exit_status}, the row says {r[-1]}")
        prefix = _PREFIX.get(cls, "error")
        if f"`{prefix}:`" not in r[1]:
            bad.append(f"{cls.__name__}: stderr prefix {prefix!r}, the row says {r[1]!r}")
    assert not bad, "\n".join(bad)


# --- a real solve --------------------------------------------------------------------------

@pytest.fixture(scope="module")
def solved(tmp_path_factory, full_config):
    """solve on the battery config with method convex, solver.tol null, N = 40 and a cycle
    (the CLI's files), and the summary of a refined convex solve (tol set)."""
    import json

    from diamond_ocp import solve
    from diamond_ocp.cli import main

    tmp = tmp_path_factory.mktemp("docs")
    cfg = yaml.safe_load(yaml.safe_dump(full_config))
    cfg["solver"].update(method="convex", tol=None, N=40)
    path = tmp / "battery_fast.yaml"
    path.write_text(yaml.safe_dump(cfg, sort_keys=False), encoding="utf-8")
    out = tmp / "out"
    assert main(["solve", str(path), "--no-plots", "--out", str(out)]) == 0
    refined = solve(load_config(path).replace(solver={"tol": 1e-3})).summary()
    return {
        "summary": json.loads((out / "summary.json").read_text(encoding="utf-8")),
        "refined": refined,
        "joints": json.loads((out / "joints.json").read_text(encoding="utf-8")),
        "headers": {name: (out / name).read_text(encoding="utf-8").splitlines()[0]
                    for name in ("trajectory.csv", "joints.csv", "cycle.csv")},
        "files": sorted(p.name for p in out.iterdir()),
    }


def _summary_section(doc):
    return section(section(doc, "Output files", 2), "summary.json", 4)


def test_every_summary_key_has_a_row(doc, solved):
    text = _summary_section(doc)
    documented = set()
    for _, body in tables(text):
        for tok in first_cell_tokens(body):
            documented.add(tok)
    keys = set(solved["summary"]) | set(solved["refined"])
    assert {"error_estimate", "refinement_rounds", "backoff_rounds", "cycle", "provenance",
            "export", "active_constraints"} <= keys
    missing = sorted(k for k in keys if k not in documented)
    assert not missing, f"summary.json keys without a row: {missing}"
    extra = sorted(t for t in documented if "." not in t and t not in keys)
    assert not extra, f"rows for keys a summary.json does not have: {extra}"


def _paths(d: dict, prefix: str = ""):
    """Dotted paths of the nested dict keys; keys of objects inside lists as leaves."""
    for k, v in d.items():
        p = f"{prefix}{k}"
        if isinstance(v, dict):
            yield p, "dict"
            yield from _paths(v, p + ".")
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            yield p, "list"
            for x in v:
                for leaf in x:
                    yield leaf, "leaf"
        else:
            yield p, "value"


def test_every_nested_summary_key_appears(doc, solved):
    text = _summary_section(doc)
    bad = []
    summary = {k: v for k, v in solved["summary"].items() if k != "config"}
    for path, kind in _paths(summary):
        if path.startswith("active_constraints.fraction_of_time."):
            continue  # row names: test_limit_row_names_documented
        if not has_token(text, path):
            bad.append(path)
    assert not bad, f"summary.json keys not in the summary.json section: {sorted(set(bad))}"


def test_summary_config_is_the_config(doc, solved, config_keys):
    cfg = solved["summary"]["config"]
    assert {f"{s}.{k}" for s, d in cfg.items() for k in d} <= config_keys


def test_trajectory_columns(doc, solved):
    from diamond_ocp.export import UNITS
    from diamond_ocp.result import COLUMNS

    header = solved["headers"]["trajectory.csv"]
    assert header == ",".join(COLUMNS)
    assert header in doc, "the trajectory.csv header line is not in the reference"
    text = section(section(doc, "Output files", 2), "trajectory.csv", 4)
    bad = []
    for col in header.split(","):
        found = row_for(text, col)
        if found is None:
            bad.append(f"{col}: no row")
            continue
        h, r = found
        unit = UNITS[col].replace("^2", "²").replace("^3", "³")
        if dict(zip(h, r)).get("unit") != unit:
            bad.append(f"{col}: unit {dict(zip(h, r)).get('unit')!r}, code says {unit!r}")
    assert not bad, "\n".join(bad)


def test_joints_and_cycle_files(doc, solved):
    from diamond_ocp.export import PHASES

    out = section(doc, "Output files", 2)
    assert solved["headers"]["joints.csv"] in doc
    assert solved["headers"]["cycle.csv"] in doc
    joints = section(out, "joints.csv and joints.json", 4)
    documented = set()
    for _, body in tables(joints):
        documented |= first_cell_tokens(body)
    missing = sorted(k for k in solved["joints"] if k not in documented)
    assert not missing, f"joints.json keys without a row: {missing}"
    cyc = section(out, "cycle.csv (with --cycle or a cycle section)", 4)
    for phase in PHASES:
        assert row_for(cyc, phase) is not None, f"cycle.csv phase {phase!r}"


def test_files_written(doc, solved):
    from diamond_ocp.io import COMPARE_FILES, CYCLE_PLOT, DATA_FILES
    from diamond_ocp.plots import PLOT_FILES

    assert set(DATA_FILES) <= set(solved["files"])
    out = section(doc, "Output files", 2)
    for name in (*DATA_FILES, *COMPARE_FILES):
        assert has_token(out, name), name
    figures = section(out, "Figures", 4)
    for name in (*PLOT_FILES, CYCLE_PLOT):
        assert row_for(figures, name) is not None, f"figure {name} has no row"
    solve_sec = section(section(doc, "Command line", 2), "solve", 3)
    for name in (*DATA_FILES, *PLOT_FILES, CYCLE_PLOT):
        assert has_token(solve_sec, name), f"solve: {name} not listed"


def test_status_values(doc):
    from diamond_ocp.status import Status
    from diamond_ocp.studies.sweep_task import CRASHED, ERROR, INVALID, OUTPUT_COLUMNS

    api = section(doc, "Python API", 2)
    sweep_out = section(section(doc, "Output files", 2), "sweep", 3)
    for s in Status:
        assert has_token(api, s.value), f"Status {s.value!r} not in the Python API"
        assert has_token(sweep_out, s.value), f"status {s.value!r} not in results.csv"
    for s in (INVALID, CRASHED, ERROR):
        assert has_token(sweep_out, s), s
    for col in OUTPUT_COLUMNS:
        assert row_for(sweep_out, col) is not None, f"results.csv column {col!r}"


def test_sweep_files(doc, tmp_path, full_config):
    from diamond_ocp.studies.results import MANIFEST, RESULTS, ResultStore
    from diamond_ocp.studies.sweep_file import sweep_from_dict

    sweep = sweep_from_dict({"vary": {"robot.m_payload": [0.05]}})
    store = ResultStore(tmp_path, full_config, sweep)
    text = section(section(doc, "Output files", 2), "sweep", 3)
    for name in (RESULTS, MANIFEST, "sweep.png"):
        assert has_token(text, name), name
    for key in (*store.manifest, *sweep.to_dict()):
        assert has_token(text, key), f"sweep.json key {key!r}"


# --- JSON files built from dict literals ----------------------------------------------------

def _function_node(obj) -> ast.AST:
    return ast.parse(textwrap.dedent(inspect.getsource(obj)))


def _dict_keys(obj) -> set[str]:
    """The string keys of every dict literal in the source of obj, and of every
    ``name["key"] = ...`` assignment there."""
    keys = set()
    for node in ast.walk(_function_node(obj)):
        if isinstance(node, ast.Dict):
            keys |= {k.value for k in node.keys
                     if isinstance(k, ast.Constant) and isinstance(k.value, str)}
        if isinstance(node, ast.Assign):
            for target in node.targets:
                if (isinstance(target, ast.Subscript) and isinstance(target.slice, ast.Constant)
                        and isinstance(target.slice.value, str)):
                    keys.add(target.slice.value)
    return keys


def test_simulation_json_keys(doc):
    from diamond_ocp.simulate import outputs, replay

    text = section(section(doc, "Output files", 2), "simulate", 3)
    keys = (_dict_keys(replay.SimulationResult.summary)
            | _dict_keys(replay.SimulationResult.metrics)
            | set(replay.Settings().as_dict()) | _dict_keys(outputs.write_outputs))
    assert {"max_error_mm", "settings", "rate_hz", "animation", "mismatch"} <= keys
    missing = sorted(k for k in keys if not has_token(text, k))
    assert not missing, f"simulation.json keys not documented: {missing}"
    for name in ("simulation.json", "simulation.png", "simulation.gif"):
        assert has_token(text, name)


def test_compare_json_keys(doc):
    from diamond_ocp import cli
    from diamond_ocp.studies import analysis

    text = section(section(doc, "Output files", 2), "compare", 3)
    keys = (_dict_keys(analysis.comparison_row) | _dict_keys(analysis.failed_row)
            | _dict_keys(cli.cmd_compare))
    missing = sorted(k for k in keys if not has_token(text, k))
    assert not missing, f"compare.json keys not documented: {missing}"


def _bench_top_level_keys() -> set[str]:
    from diamond_ocp.studies import bench

    keys = set()
    tree = _function_node(bench.run)
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and len(node.targets) == 1:
            target = node.targets[0]
            if isinstance(target, ast.Name) and target.id == "report" and isinstance(
                    node.value, ast.Dict):
                keys |= {k.value for k in node.value.keys if isinstance(k, ast.Constant)}
            if (isinstance(target, ast.Subscript) and isinstance(target.value, ast.Name)
                    and target.value.id == "report" and isinstance(target.slice, ast.Constant)):
                keys.add(target.slice.value)
    for node in ast.walk(_function_node(bench.cold_start_rows)):
        if isinstance(node, ast.Return) and isinstance(node.value, ast.Dict):
            keys |= {k.value for k in node.value.keys if isinstance(k, ast.Constant)}
    return keys


def test_bench_json_keys(doc):
    keys = _bench_top_level_keys()
    assert {"machine", "targets", "cold_start", "bench_time"} <= keys, keys
    text = section(section(doc, "Output files", 2), "bench", 3)
    table = next((b for h, b in tables(text) if h and h[0] == "key"), None)
    assert table is not None
    documented = first_cell_tokens(table)
    assert not keys - documented, f"bench.json keys without a row: {sorted(keys - documented)}"
    assert not documented - keys, f"rows for no bench.json key: {sorted(documented - keys)}"
    for name in ("bench.json", "bench.md", "bench_accuracy.png"):
        assert has_token(text, name)


# --- Python API ----------------------------------------------------------------------------

def test_exports_documented(doc):
    api = section(doc, "Python API", 2)
    missing = sorted(n for n in (*diamond_ocp.__all__, "__version__") if not has_token(api, n))
    assert not missing, f"exports not in the Python API section: {missing}"


def _public_members(cls) -> set[str]:
    names = ({f.name for f in dataclasses.fields(cls) if not f.name.startswith("_")}
             if dataclasses.is_dataclass(cls) else set())
    for name, _ in inspect.getmembers(cls):
        if not name.startswith("_"):
            names.add(name)
    return names


def test_result_problem_planner_members(doc):
    from diamond_ocp.plan import Planner
    from diamond_ocp.result import Result

    api = section(doc, "Python API", 2)
    bad = []
    for cls in (Result, Problem, Planner):
        for name in sorted(_public_members(cls)):
            if not has_token(api, name):
                bad.append(f"{cls.__name__}.{name}")
    assert not bad, f"public members not in the Python API section: {bad}"


def test_error_attributes(doc):
    from diamond_ocp.errors import InfeasibleError, SolverError

    api = section(doc, "Python API", 2)
    for cls in (InfeasibleError, SolverError):
        params = [p for p in inspect.signature(cls.__init__).parameters
                  if p not in ("self", "message")]
        for p in params:
            assert has_token(api, f"exc.{p}"), f"{cls.__name__}.{p}"
    for cls in _error_classes():
        assert has_token(api, cls.__name__), cls.__name__


def test_api_example_runs_as_written(doc, monkeypatch):
    """The Planner loop of the Python API section, on a coarse fixed grid (fast)."""
    api = section(doc, "Python API", 2)
    blocks = re.findall(r"```python\n(.*?)```", api, re.DOTALL)
    assert blocks
    code = blocks[-1]
    assert "Planner(" in code
    code = code.replace('replace(solver={"method": "convex"})',
                        'replace(solver={"method": "convex", "tol": None, "N": 40})')
    assert '"tol": None' in code, "the example's template line changed: update this test"
    monkeypatch.chdir(ROOT)
    exec(compile(code, "reference.md", "exec"), {"__name__": "docs_example"})  # noqa: S102
