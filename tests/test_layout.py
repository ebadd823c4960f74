"""The package's layout: imports run one way (config → model → path → coefficients → limits
→ transcription → solve → result → io/plots/cli), no circle, imports at module top where
the dependency is not optional."""

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "diamond_ocp"

# Lower layers never import higher ones (module names relative to the package).
LAYERS = [
    {"errors", "status", "config", "compiled"},
    {"path_kernel", "profile_kernel", "mpvc_kernel"},
    {"model", "path", "limits", "profile"},
    {"evaluate"},
    {"coefficients"},
    {"mpvc", "result"},
    {"nlp.rows", "nlp.structured", "nlp.band", "nlp.ipopt"},
    {"nlp.kernel", "nlp.convex", "nlp.jerk"},
    {"nlp.fast"},
    {"nlp.solvers"},
    {"planners.convex", "planners.phase_plane"},
    {"planners.jerk", "planners.phase_plane_jerk"},
    {"plan"},
    {"plots"},
    {"io"},
]
# Function-level imports are for optional or heavy dependencies, and for the command line
# and the package's front door, which load a command's modules only when it runs.
OPTIONAL = {"matplotlib", "mujoco", "toppra", "distributed", "PIL", "multiprocessing",
            "concurrent"}
LAZY_ALLOWED_IN = {"__init__", "cli", "io"}  # io -> plots: matplotlib only when plotting


def _modules():
    out = {}
    for p in sorted(PACKAGE.rglob("*.py")):
        rel = p.relative_to(PACKAGE).with_suffix("")
        name = ".".join(rel.parts)
        if name.endswith(".__init__"):
            name = name[: -len(".__init__")]
        out[name] = p
    return out


def _imports(name, path):
    """(target module, at top level?) for every import of the package's own modules and
    the names of the third-party modules imported inside functions."""
    tree = ast.parse(path.read_text())
    top = {id(n) for n in tree.body}
    pkg = name.split(".")[:-1] if path.name != "__init__.py" else name.split(".")
    own, lazy_external = [], []
    for node in ast.walk(tree):
        at_top = id(node) in top
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - (node.level - 1)] if node.level > 1 else pkg
                mod = ".".join([*base, *(node.module.split(".") if node.module else [])])
                targets = [mod] if node.module else [
                    ".".join([*base, a.name]) for a in node.names]
                # "from . import x" may name a submodule
                for t in targets:
                    own.append((t, at_top))
                if node.module:
                    for a in node.names:
                        own.append((f"{mod}.{a.name}", at_top))
            elif node.module.split(".")[0] == "diamond_ocp":
                own.append((node.module[len("diamond_ocp."):], at_top))
            elif not at_top:
                lazy_external.append(node.module.split(".")[0])
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] == "diamond_ocp":
                    own.append((a.name[len("diamond_ocp."):], at_top))
                elif not at_top:
                    lazy_external.append(a.name.split(".")[0])
    return own, lazy_external


@pytest.fixture(scope="module")
def graph():
    mods = _modules()
    edges = {}
    lazy = {}
    for name, path in mods.items():
        own, ext = _imports(name, path)
        edges[name] = {(t, top) for t, top in own if t in mods and t != name}
        lazy[name] = ext
    return mods, edges, lazy


def find_circle(adj):
    """A list of modules forming an import circle in the graph adj (module -> imported
    modules), or None. A package importing its own submodules (its __init__) is not one."""
    state = {}

    def visit(m, stack):
        state[m] = 1
        for t in sorted(adj.get(m, ())):
            if t not in state:
                found = visit(t, stack + [t])
                if found:
                    return found
            elif state[t] == 1 and not m.startswith(t + "."):
                return stack + [t]
        state[m] = 2
        return None

    for m in sorted(adj):
        if m not in state:
            found = visit(m, [m])
            if found:
                return found
    return None


def test_no_import_circle(graph):
    _, edges, _ = graph
    circle = find_circle({m: {t for t, _ in e} for m, e in edges.items()})
    assert circle is None, " -> ".join(circle)


def test_imports_run_one_way(graph):
    _, edges, _ = graph
    rank = {m: i for i, layer in enumerate(LAYERS) for m in layer}
    bad = []
    for src, targets in edges.items():
        for t, _ in targets:
            if src in rank and t in rank and rank[t] > rank[src]:
                bad.append(f"{src} imports {t}")
            core = src in rank and rank[src] < rank["plots"]
            if core and (t in ("cli", "io", "plots") or t.startswith(("studies", "simulate"))):
                bad.append(f"{src} (core) imports {t}")
    assert not bad, bad


def test_imports_at_module_top(graph):
    """Inside functions only optional third-party modules, and the package's own modules
    only in the command line and the package's __init__ (they load per command)."""
    _, edges, lazy = graph
    bad = []
    for src, targets in edges.items():
        for t, top in targets:
            if not top and src.split(".")[-1] not in LAZY_ALLOWED_IN \
                    and not src.startswith("simulate"):
                bad.append(f"{src}: import of {t} inside a function")
    for src, ext in lazy.items():
        for m in ext:
            if m not in OPTIONAL and not src.startswith(("studies.bench", "simulate")):
                bad.append(f"{src}: import of {m} inside a function")
    assert not bad, bad


def test_the_checks_see_what_they_look_for(tmp_path):
    """The circle detection and the import reading work (they can fail)."""
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("from .b import x\n")
    b.write_text("def f():\n    from .a import y\n    import mujoco\n")
    own_a, _ = _imports("a", a)
    own_b, ext_b = _imports("b", b)
    assert ("b", True) in own_a and ("a", False) in own_b and ext_b == ["mujoco"]
    assert find_circle({"a": {"b"}, "b": {"a"}}) == ["a", "b", "a"]
    assert find_circle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
