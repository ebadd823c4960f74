"""diamond_ocp.compiled: compiled column-wise evaluation equals CasADi's Function.map,
the library cache (reuse across processes, read-only directories) and the CasADi fallback.

Every test points DIAMOND_OCP_CACHE at a temporary directory: nothing is written to the
user's cache. Run alone with: python -m pytest tests/test_compiled.py
"""

import ctypes
import os
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from diamond_ocp import compiled
from diamond_ocp.compiled import CompiledLibrary, cache_dir, compiler

ROOT = Path(__file__).resolve().parents[1]

needs_cc = pytest.mark.skipif(compiler() is None, reason="no working C compiler")

DOT_C = """
double dot(const double* a, const double* b, long long n) {
  double s = 0;
  long long i;
  for (i = 0; i < n; ++i) s += a[i] * b[i];
  return s;
}
"""


def make_functions(scale=1.0):
    """rows: (x 3x2, p 2) -> (y 3, jac = dy/dvec(x), a sparse 3x6); scal: (t, z 2) -> (cos(t)
    z, scale t^2) with a scalar input and output; mxf: an MX Function (matrix product)."""
    x = ca.SX.sym("x", 3, 2)
    p = ca.SX.sym("p", 2)
    y = ca.vertcat(ca.sin(x[0, 0]) * p[0] + x[1, 1] * x[2, 0],
                   ca.exp(scale * x[2, 1]) - p[1] * x[0, 1],
                   ca.sqrt(1 + x[1, 0] ** 2) / (2 + ca.cos(p[0])))
    rows = ca.Function("rows", [x, p], [y, ca.jacobian(y, ca.vec(x))], ["x", "p"],
                       ["y", "jac"])
    t = ca.SX.sym("t")
    z = ca.SX.sym("z", 2)
    scal = ca.Function("scal", [t, z], [ca.cos(t) * z, scale * t * t], ["t", "z"],
                       ["cz", "tt"])
    a = ca.MX.sym("a", 2, 2)
    mxf = ca.Function("mxf", [a], [ca.mtimes(a, a.T) + ca.sin(a), ca.trace(a)], ["a"],
                      ["aat", "tr"])
    return [rows, scal, mxf]


def random_inputs(cf, n, broadcast=(), seed=0):
    """Inputs of a ColumnFunction: (n, nnz) arrays, 1-D for the indices in broadcast."""
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1, 1, m) if i in broadcast else rng.uniform(-1, 1, (n, m))
            for i, m in enumerate(cf.nnz_in)]


def map_reference(f, n, inputs):
    """Function.map(n) on the same inputs, its outputs as (n, nnz) nonzeros."""
    args = []
    for a, i in zip(inputs, range(f.n_in())):
        r, c = f.size1_in(i), f.size2_in(i)
        args.append(ca.DM(a.reshape(c, r).T) if a.ndim == 1 else ca.DM(a.reshape(n * c, r).T))
    return [np.array(v.nonzeros()).reshape(n, -1) for v in f.map(n).call(args)]


def assert_equal_rel(got, ref):
    """Equal to 1e-14 relative (per output, relative to its largest entry)."""
    assert len(got) == len(ref)
    for g, r in zip(got, ref):
        assert g.shape == r.shape
        np.testing.assert_allclose(g, r, rtol=1e-14, atol=1e-14 * max(1.0, np.abs(r).max()))


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    """The library of make_functions(), compiled once into a temporary cache."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("DIAMOND_OCP_CACHE", str(tmp_path_factory.mktemp("cache")))
        mp.delenv("DIAMOND_OCP_NO_COMPILE", raising=False)
        return CompiledLibrary("test_main", make_functions(), extra_c=DOT_C, verbose=False)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cache"
    monkeypatch.setenv("DIAMOND_OCP_CACHE", str(d))
    monkeypatch.delenv("DIAMOND_OCP_NO_COMPILE", raising=False)
    return d


# --- results equal Function.map -------------------------------------------------------------

@needs_cc
@pytest.mark.parametrize("n", [1, 1000])
@pytest.mark.parametrize("fname, broadcast", [("rows", {1}), ("rows", set()), ("scal", {0}),
                                              ("scal", {1}), ("mxf", set())])
def test_compiled_equals_map(lib, fname, broadcast, n):
    cf = lib[fname]
    assert cf.compiled and lib.compiled and lib.path.is_file()
    inputs = random_inputs(cf, n, broadcast)
    got = cf(*inputs)
    assert [g.shape for g in got] == [(n, m) for m in cf.nnz_out]
    assert_equal_rel(got, map_reference(lib.functions[fname], n, inputs))


@needs_cc
def test_sparse_output_holds_the_nonzeros(lib):
    cf = lib["rows"]
    assert cf.sparsity_out[1].nnz() < cf.sparsity_out[1].numel()  # the Jacobian is sparse
    assert cf.nnz_out == [3, cf.sparsity_out[1].nnz()]
    x, p = random_inputs(cf, 4, seed=3)
    jac = cf(x, p)[1]
    for k in range(4):
        dense = lib.functions["rows"](x[k].reshape(2, 3).T, p[k])[1]
        np.testing.assert_array_equal(jac[k], np.array(dense.nonzeros()))


@needs_cc
def test_into_preallocated_strided_and_skipped_outputs(lib):
    cf, n = lib["rows"], 50
    x, p = random_inputs(cf, n, {1})
    ref = map_reference(lib.functions["rows"], n, [x, p])
    out = [np.full((n, m), np.nan) for m in cf.nnz_out]
    cf.into(out, x, p)
    assert_equal_rel(out, ref)
    # the same arrays again (the cached addresses), then other arrays of the same shape
    x[:] = x[::-1].copy()
    cf.into(out, x, p)
    assert_equal_rel(out, [r[::-1] for r in ref])
    x2 = x[::-1].copy()
    cf.into(out, x2, p)
    assert_equal_rel(out, ref)
    # outputs as column blocks of one wide array; a row-reversed input view; a skipped output
    wide = np.zeros((n, sum(cf.nnz_out) + 1))
    blocks = [wide[:, :3], wide[:, 3:3 + cf.nnz_out[1]]]
    cf.into(blocks, x2[::-1], p)
    assert_equal_rel(blocks, [r[::-1] for r in ref])
    assert not wide[:, -1].any()
    jac = np.zeros((n, cf.nnz_out[1]))
    cf.into([None, jac], x2, p)
    assert_equal_rel([jac], ref[1:])


@needs_cc
def test_input_checks(lib):
    cf = lib["scal"]
    with pytest.raises(ValueError, match="give the number of columns"):
        cf(0.5, np.ones(2))
    assert [a.shape for a in cf(0.5, np.ones(2), n=7)] == [(7, 2), (7, 1)]
    assert [a.shape for a in cf(np.ones((0, 1)), np.ones(2))] == [(0, 2), (0, 1)]
    with pytest.raises(ValueError, match="shape"):
        cf(np.ones(5), np.ones(2))  # a scalar input with one value per column must be (n, 1)
    with pytest.raises(ValueError, match=r"expected \(5, 2\)"):
        cf(np.ones((5, 1)), np.ones((4, 2)))
    out = [np.zeros((3, 2)), np.zeros((3, 1))]
    with pytest.raises(TypeError, match="float64"):
        cf.into(out, np.ones((3, 1), dtype=np.float32), np.ones(2))
    with pytest.raises(ValueError, match="contiguous"):
        cf.into(out, np.ones((3, 1)), np.ones((3, 4))[:, ::2])
    frozen = np.zeros((3, 2))
    frozen.setflags(write=False)
    with pytest.raises(ValueError, match="read-only"):
        cf.into([frozen, out[1]], np.ones((3, 1)), np.ones(2))
    with pytest.raises(ValueError, match="rows"):
        cf.into(out, np.ones((4, 1)), np.ones(2))
    with pytest.raises(TypeError, match="inputs"):
        cf.into(out, np.ones((3, 1)))
    with pytest.raises(ValueError, match="sparse"):
        CompiledLibrary("sparse_in", [ca.Function("g", [ca.SX.sym("s", ca.Sparsity.diag(2))],
                                                  [ca.SX(1)])])


@needs_cc
def test_extra_c_symbol(lib):
    dot = lib.symbol("dot")
    dot.argtypes = [ctypes.POINTER(ctypes.c_double)] * 2 + [ctypes.c_longlong]
    dot.restype = ctypes.c_double
    a, b = np.arange(5.0), np.linspace(1.0, 2.0, 5)
    ptr = ctypes.POINTER(ctypes.c_double)
    assert dot(a.ctypes.data_as(ptr), b.ctypes.data_as(ptr), 5) == pytest.approx(a @ b, 1e-15)
    with pytest.raises(AttributeError, match="no C symbol"):
        lib.symbol("no_such_function")


# --- the cache --------------------------------------------------------------------------------

@needs_cc
def test_cache_reused_by_a_new_process_and_keyed_by_the_source(cache, capsys):
    first = CompiledLibrary("cachetest", make_functions())
    assert first.compiled and first.path.parent == cache
    assert "diamond_ocp: compiling cachetest (once; cached in" in capsys.readouterr().err
    assert first.path.name.startswith("cachetest-") and len(first.path.stem) == 10 + 16
    script = ("from tests.test_compiled import make_functions\n"
              "from diamond_ocp.compiled import CompiledLibrary\n"
              "lib = CompiledLibrary('cachetest', make_functions())\n"
              "print(lib.compiled, lib.path)\n")
    env = {**os.environ, "DIAMOND_OCP_CACHE": str(cache)}
    env.pop("DIAMOND_OCP_NO_COMPILE", None)
    proc = subprocess.run([sys.executable, "-c", script], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert "compiling" not in proc.stderr
    assert proc.stdout.split() == ["True", str(first.path)]
    changed = CompiledLibrary("cachetest", make_functions(scale=2.0), verbose=False)
    assert changed.compiled and changed.path != first.path
    assert sorted(p.name for p in cache.iterdir()) == sorted([first.path.name,
                                                              changed.path.name])
    assert changed["scal"](2.0, np.ones(2), n=1)[1][0, 0] == 8.0


@needs_cc
def test_read_only_cache_dir(tmp_path, monkeypatch):
    readonly = tmp_path / "readonly"
    readonly.mkdir()
    readonly.chmod(0o555)
    monkeypatch.setenv("DIAMOND_OCP_CACHE", str(readonly))
    monkeypatch.delenv("DIAMOND_OCP_NO_COMPILE", raising=False)
    try:
        lib = CompiledLibrary("readonly", make_functions()[:1], verbose=False)
        assert lib.compiled
        x, p = random_inputs(lib["rows"], 10, {1})
        assert_equal_rel(lib["rows"](x, p), map_reference(lib.functions["rows"], 10, [x, p]))
        if os.geteuid() != 0:  # root writes through the permissions
            assert cache_dir() != readonly and lib.path.parent == cache_dir()
            assert not any(readonly.iterdir())
    finally:
        readonly.chmod(0o755)
    # a directory that cannot be created (under a file), even by root
    blocker = tmp_path / "file"
    blocker.write_text("")
    monkeypatch.setenv("DIAMOND_OCP_CACHE", str(blocker / "cache"))
    tmp = cache_dir()
    assert tmp.is_dir() and tmp != blocker / "cache" and os.access(tmp, os.W_OK)
    lib = CompiledLibrary("readonly", make_functions()[:1], verbose=False)
    assert lib.compiled and lib.path.parent == tmp


@needs_cc
def test_library_in_a_read_only_cache_is_loaded(cache, capsys):
    first = CompiledLibrary("prebuilt", make_functions()[1:2])
    assert "compiling" in capsys.readouterr().err
    cache.chmod(0o555)
    try:
        again = CompiledLibrary("prebuilt", make_functions()[1:2])
        assert again.path == first.path
        assert "compiling" not in capsys.readouterr().err
    finally:
        cache.chmod(0o755)


# --- the CasADi fallback ----------------------------------------------------------------------

@pytest.mark.parametrize("n", [1, 1000])
def test_no_compile_fallback(lib, cache, monkeypatch, capsys, n):
    monkeypatch.setenv("DIAMOND_OCP_NO_COMPILE", "1")
    monkeypatch.setattr(compiled, "_fallback_warned", False)
    fb = CompiledLibrary("fallback", make_functions(), extra_c=DOT_C)
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "DIAMOND_OCP_NO_COMPILE" in err
    assert fb.compiled is False and fb.path is None and not cache.exists()
    for fname, broadcast in [("rows", {1}), ("scal", {0}), ("mxf", set())]:
        cf = fb[fname]
        assert cf.compiled is False
        inputs = random_inputs(cf, n, broadcast)
        got = cf(*inputs)
        assert_equal_rel(got, map_reference(fb.functions[fname], n, inputs))
        if lib.compiled:
            assert_equal_rel(got, lib[fname](*inputs))
    with pytest.raises(RuntimeError, match="not compiled"):
        fb.symbol("dot")
    # strided outputs, skipped outputs and reversed inputs as in the compiled case
    cf = fb["rows"]
    x, p = random_inputs(cf, n, {1})
    ref = map_reference(fb.functions["rows"], n, [x, p])
    wide = np.zeros((n, sum(cf.nnz_out)))
    cf.into([None, wide[:, 3:]], x[::-1], p)
    assert_equal_rel([wide[:, 3:]], [ref[1][::-1]])
    CompiledLibrary("fallback2", make_functions()[:1])
    assert capsys.readouterr().err == ""  # the warning is printed once per process


def test_no_compiler_or_failed_compilation_falls_back(cache, monkeypatch):
    monkeypatch.setattr(compiled, "_compilers", {})
    monkeypatch.setenv("CC", str(cache / "no_such_cc"))
    assert compiler() is None
    fb = CompiledLibrary("nocc", make_functions()[1:2], verbose=False)
    assert not fb.compiled and "no_such_cc" in fb.reason
    t, z = np.array([[0.3], [0.4]]), np.ones(2)
    np.testing.assert_array_equal(fb["scal"](t, z)[1], t * t)
    monkeypatch.delenv("CC")
    if compiler() is None:
        pytest.skip("no working C compiler")
    bad = CompiledLibrary("badc", make_functions()[1:2], extra_c="int broken( {", verbose=False)
    assert not bad.compiled and "failed" in bad.reason
    assert_equal_rel(bad["scal"](t, z), map_reference(bad.functions["scal"], 2, [t, z]))
    assert [p.name for p in cache.iterdir()] == []  # no partial file left


def test_without_compiled_code_ipopt_solves_and_says_why(tmp_path):
    """Without a compiler (here DIAMOND_OCP_NO_COMPILE) the fast solver, whose iteration is
    C only, leaves every NLP to Ipopt: the solve succeeds, says so on stderr, and
    summary.json names Ipopt (it used to fail with a traceback)."""
    import json

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "DIAMOND_OCP_NO_COMPILE": "1"}
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "diamond_ocp", "solve", str(root / "configs" / "battery.yaml"),
         "--method", "convex", "--no-plots", "--out", str(out)],
        capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr and "Ipopt" in proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "optimal" and summary["nlp_solver"] == "ipopt"
