"""Small CasADi Functions evaluated on many columns at once by generated, compiled C.

A structure-exploiting solver evaluates the same small SX Function (the rows of one grid
interval, their Jacobian, the Hessian of their Lagrangian) on thousands of columns, tens of
times per solve. From Python a CasADi call costs ~20 us plus ~1 us per column in
``Function.map``, and its virtual machine ~4 ns per instruction. This module generates C code
for several Functions with ``casadi.CodeGenerator``, adds a C loop over the columns, compiles
it once into a shared library kept in a cache directory (keyed by a hash of the source, the
compiler and the CasADi version), and calls the loop through ctypes for a few microseconds.
Without a working C compiler (or with ``DIAMOND_OCP_NO_COMPILE=1``) the same API evaluates
with CasADi itself.

Array layout: column k of a call is row k of every array. Input i is an (n, nnz_in_i) float64
array, or a 1-D (nnz_in_i,) array shared by all columns; output j is an (n, nnz_out_j)
float64 array holding the nonzeros of output j in CasADi's column-major (CCS) order.
"""

from __future__ import annotations

import atexit
import ctypes
import hashlib
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

import casadi as ca
import numpy as np

__all__ = ["ColumnFunction", "CompiledLibrary", "address", "cache_dir", "compiler"]

# Flags of every compilation (the probe of compiler() included). Measured with gcc 12 on a
# 2000-instruction SX Function (rows, Jacobian, Lagrangian Hessian of one interval):
# -O0 0.16 s, 2.9 us/column; -O1 0.31 s, 0.74 us; -O2 0.41 s, 0.72 us; -O1 -fno-math-errno
# 0.29 s, 0.66 us; -O2 -fno-math-errno 0.38 s, 0.64 us. -O1 compiles 25 % faster than -O2 for
# 3 % slower code; -fno-math-errno inlines sqrt (errno is never read; results are unchanged).
# -ffp-contract=off: no fused multiply-add, so results equal CasADi's virtual machine.
OPT_FLAGS = ["-O1", "-fno-math-errno"]
BASE_FLAGS = ["-fPIC", "-shared", "-ffp-contract=off"]
# ELF: calls from the wrapper to the generated function bind inside the library, never to a
# libc symbol of the same name (a Function named "time" or "write").
LINK_FLAGS = ["-Wl,-Bsymbolic"] if sys.platform.startswith("linux") else []
LIBS = ["-lm"]

COMPILE_TIMEOUT = 900.0  # s, one library
PROBE_TIMEOUT = 60.0  # s, the trivial file of compiler()

_F64 = np.dtype(np.float64)
_UNSET = object()  # no array seen yet in an input slot
_addressof = ctypes.addressof
_from_buffer = ctypes.c_char.from_buffer
_IDENT = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")
_SO = ".dll" if sys.platform == "win32" else ".so"

# Process-wide state: compiler() answers by value of $CC, the temporary cache directory
# (with the pid that owns it), whether the fallback warning was printed.
_compilers: dict[str | None, tuple[str | None, str]] = {}
_temp_dir: tuple[int, Path] | None = None
_fallback_warned = False


def _flags(opt: list[str] | None = None) -> list[str]:
    return [*(OPT_FLAGS if opt is None else opt), *BASE_FLAGS, *LINK_FLAGS]


def _candidates() -> list[str]:
    """Compiler commands in order of preference, without checking that they work."""
    env = os.environ.get("CC", "").strip()
    if env:
        return [env]
    return [c for c in ("cc", "gcc", "clang") if shutil.which(c)]


def _run_compiler(cc: str, source: Path, target: Path, timeout: float,
                  opt: list[str] | None = None) -> str | None:
    """Compile source (C) into the shared library target; None on success, else why not.
    opt: the optimisation flags (default OPT_FLAGS)."""
    cmd = [*shlex.split(cc), *_flags(opt), "-o", str(target), str(source), *LIBS]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.SubprocessError) as exc:
        return f"{cc!r} could not be run ({exc})"
    if proc.returncode != 0:
        lines = [ln for ln in (proc.stderr + proc.stdout).splitlines() if ln.strip()]
        errors = [ln for ln in lines if "error" in ln.lower()] or lines or ["no output"]
        return f"{cc!r} failed (exit {proc.returncode}): {errors[0].strip()[:300]}"
    return None


def compiler() -> str | None:
    """The C compiler command to use, or None if none works.

    $CC if set (it may contain flags, split like a shell would; if it does not work the
    answer is None), else the first of cc, gcc, clang found on PATH that compiles a trivial
    shared library with the flags of this module (~30 ms). The answer is cached in the
    process (per value of $CC).
    """
    key = os.environ.get("CC", "").strip() or None
    if key not in _compilers:
        found, why = None, "no C compiler found (set $CC, or install cc, gcc or clang)"
        with tempfile.TemporaryDirectory(prefix="diamond_ocp-probe-") as tmp:
            src = Path(tmp) / "probe.c"
            src.write_text("double dcol_probe(double x) { return 2.0 * x; }\n")
            for cc in _candidates():
                problem = _run_compiler(cc, src, Path(tmp) / f"probe{_SO}", PROBE_TIMEOUT)
                if problem is None:
                    found = cc
                    break
                why = problem
        _compilers[key] = (found, why)
    return _compilers[key][0]


def _compiler_problem() -> str:
    compiler()
    return _compilers[os.environ.get("CC", "").strip() or None][1]


def _configured_cache_dir() -> Path | None:
    env = os.environ.get("DIAMOND_OCP_CACHE", "").strip()
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME", "").strip()
    if xdg and os.path.isabs(xdg):
        return Path(xdg) / "diamond_ocp"
    try:
        return Path.home() / ".cache" / "diamond_ocp"
    except RuntimeError:  # no home directory
        return None


def _writable(d: Path) -> bool:
    """True if files can be created in d (created if missing); tried, not guessed."""
    try:
        d.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(dir=d, prefix=".probe-")
        os.close(fd)
        os.unlink(probe)
        return True
    except OSError:
        return False


def _remove_temp_dir(pid: int, d: Path) -> None:
    if os.getpid() == pid:  # a forked child must not delete its parent's directory
        shutil.rmtree(d, ignore_errors=True)


def _process_temp_dir() -> Path:
    global _temp_dir
    if _temp_dir is None or _temp_dir[0] != os.getpid():
        d = Path(tempfile.mkdtemp(prefix="diamond_ocp-"))
        _temp_dir = (os.getpid(), d)
        atexit.register(_remove_temp_dir, os.getpid(), d)
    return _temp_dir[1]


def cache_dir() -> Path:
    """The directory compiled libraries are written to (created if missing).

    $DIAMOND_OCP_CACHE if set, else $XDG_CACHE_HOME/diamond_ocp, else ~/.cache/diamond_ocp.
    If that directory cannot be written (read-only home or install), a temporary directory of
    this process, deleted at exit. Never the package directory.
    """
    d = _configured_cache_dir()
    if d is not None and _writable(d):
        return d
    return _process_temp_dir()


def _warn_fallback(name: str, why: str) -> None:
    global _fallback_warned
    if not _fallback_warned:
        _fallback_warned = True
        print(f"diamond_ocp: warning: {name} is evaluated by CasADi, not compiled C "
              f"(slower), and the fast NLP solver, which needs compiled C, leaves the NLPs "
              f"to Ipopt: {why}", file=sys.stderr, flush=True)


def _wrapper_c(fname: str, n_in: int, n_out: int) -> str:
    """C loop over the columns of one generated function (see ColumnFunction). Its local
    names end in _dc so that they cannot hide a generated function (one named "res")."""
    return f"""
/* dcol_{fname}: evaluates {fname} on n columns. Column k reads input i at
   in[i] + k*in_stride[i] (stride 0: the same values for every column; in[i] == 0: zeros)
   and writes the nonzeros of output j at out[j] + k*out_stride[j] (out[j] == 0: skipped).
   Returns 0, -1 if the work sizes are unknown, -2 if out of memory, k+1 if column k failed.
   Work arrays live on the stack (or the heap if large) of each call: no shared state. */
CASADI_SYMBOL_EXPORT int dcol_{fname}(long long n_dc, const double** in_dc,
                                      const long long* in_stride_dc, double** out_dc,
                                      const long long* out_stride_dc) {{
  static int ready_dc = 0;
  casadi_int sz_arg_dc, sz_res_dc, sz_iw_dc, sz_w_dc, i_dc;
  double stack_dc[DCOL_STACK_DOUBLES];
  void* heap_dc = 0;
  size_t bytes_dc;
  casadi_real* w_dc;
  casadi_int* iw_dc;
  const casadi_real** arg_dc;
  casadi_real** res_dc;
  long long k_dc;
  int mem_dc, flag_dc = 0;
  if (!ready_dc) {{
    {fname}_incref();
    ready_dc = 1;
  }}
  if ({fname}_work(&sz_arg_dc, &sz_res_dc, &sz_iw_dc, &sz_w_dc)) return -1;
  bytes_dc = sz_w_dc * sizeof(casadi_real) + sz_iw_dc * sizeof(casadi_int)
             + (sz_arg_dc + sz_res_dc) * sizeof(void*);
  if (bytes_dc <= sizeof(stack_dc)) {{
    w_dc = stack_dc;
  }} else {{
    heap_dc = malloc(bytes_dc);
    if (!heap_dc) return -2;
    w_dc = (casadi_real*) heap_dc;
  }}
  iw_dc = (casadi_int*) (w_dc + sz_w_dc);
  arg_dc = (const casadi_real**) (iw_dc + sz_iw_dc);
  res_dc = (casadi_real**) (arg_dc + sz_arg_dc);
  mem_dc = {fname}_checkout();
  for (k_dc = 0; k_dc < n_dc; ++k_dc) {{
    for (i_dc = 0; i_dc < {n_in}; ++i_dc)
      arg_dc[i_dc] = in_dc[i_dc] ? in_dc[i_dc] + k_dc * in_stride_dc[i_dc] : 0;
    for (i_dc = 0; i_dc < {n_out}; ++i_dc)
      res_dc[i_dc] = out_dc[i_dc] ? out_dc[i_dc] + k_dc * out_stride_dc[i_dc] : 0;
    if ({fname}(arg_dc, res_dc, iw_dc, w_dc, mem_dc)) {{
      flag_dc = k_dc < 2147483646 ? (int) (k_dc + 1) : 2147483647;
      break;
    }}
  }}
  {fname}_release(mem_dc);
  free(heap_dc);
  return flag_dc;
}}
"""


def _check_dense(f: ca.Function) -> None:
    for i in range(f.n_in()):
        if not f.sparsity_in(i).is_dense():
            raise ValueError(f"input {i} ({f.name_in(i)}) of {f.name()} is sparse; "
                             "only dense inputs are supported")


def address(a: np.ndarray) -> int:
    """Address of a[0, ...] (a C-contiguous array: the caller's to ensure); c_char.from_buffer
    takes 0.3 us, a.ctypes.data 1.3 us."""
    try:
        return _addressof(_from_buffer(a))
    except (TypeError, ValueError, BufferError):  # read-only, not contiguous or empty
        return a.ctypes.data


class ColumnFunction:
    """One CasADi Function evaluated column-wise.

    Input i is an (n, nnz_in[i]) float64 array, one column per row (column k of the CasADi
    call is row k), or a 1-D (nnz_in[i],) array used for every column. Inputs must be dense
    (checked when the library is built), so nnz_in[i] is the number of entries of input i, in
    column-major order. Output j is an (n, nnz_out[j]) float64 array holding, in row k, the
    nonzeros of output j of column k in CasADi's column-major (CCS) order; a sparse output
    (a Jacobian) stores only its nonzeros, placed by sparsity_out[j].

    Built by CompiledLibrary (cfun is its C loop); compiled is True if it runs generated C,
    False if it evaluates with CasADi (Function.map), as ColumnFunction(f) alone does.
    """

    def __init__(self, function: ca.Function, cfun=None):
        _check_dense(function)
        self.function = function
        self.name: str = function.name()
        self.sparsity_in: list[ca.Sparsity] = [function.sparsity_in(i)
                                               for i in range(function.n_in())]
        self.sparsity_out: list[ca.Sparsity] = [function.sparsity_out(j)
                                                for j in range(function.n_out())]
        self.nnz_in: list[int] = [sp.nnz() for sp in self.sparsity_in]
        self.nnz_out: list[int] = [sp.nnz() for sp in self.sparsity_out]
        self.n_in, self.n_out = len(self.nnz_in), len(self.nnz_out)
        self.compiled: bool = cfun is not None
        self._cfun = cfun
        # The array of the previous call in each slot (outputs, then inputs) and its row count
        # (-1: none), so that passing the same arrays again skips their checks and addresses.
        slots = self.n_out + self.n_in
        self._seen: list = [None] * self.n_out + [_UNSET] * self.n_in
        self._rows: list[int] = [-1] * slots
        self._out_ptr = (ctypes.c_void_p * max(self.n_out, 1))()
        self._out_stride = (ctypes.c_longlong * max(self.n_out, 1))()
        self._in_ptr = (ctypes.c_void_p * max(self.n_in, 1))()
        self._in_stride = (ctypes.c_longlong * max(self.n_in, 1))()
        self._n = ctypes.c_longlong(0)
        self._cargs = (self._n, self._in_ptr, self._in_stride, self._out_ptr, self._out_stride)
        self._maps: dict[tuple, tuple] = {}  # (n, broadcast inputs) -> map, its buffer
        self._flat: ca.Function | None = None
        # into() fills the argument arrays above and then calls: one thread at a time
        # (two Planners in two threads share the model's functions; unlocked, one
        # thread's pointers replaced the other's between the two and corrupted the heap)
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        kind = "compiled" if self.compiled else "CasADi fallback"
        return (f"ColumnFunction({self.name!r}, nnz_in={self.nnz_in}, "
                f"nnz_out={self.nnz_out}, {kind})")

    def __call__(self, *inputs, n: int | None = None) -> list[np.ndarray]:
        """Evaluate on n columns; returns the outputs as new (n, nnz_out[j]) arrays.

        inputs: one per Function input, each (n, nnz_in[i]) or (nnz_in[i],) (a scalar input
        also accepts a Python float); converted to C-contiguous float64 if needed.
        n: the number of columns; inferred from the 2-D inputs, required if all are 1-D.
        """
        if len(inputs) != self.n_in:
            raise TypeError(f"{self.name}: {self.n_in} inputs expected, got {len(inputs)}")
        arrays = []
        for i, x in enumerate(inputs):
            a = np.ascontiguousarray(x, dtype=_F64)
            if a.ndim == 0:
                a = a.reshape(1)
            if a.ndim == 2:
                if n is None:
                    n = a.shape[0]
                if a.shape != (n, self.nnz_in[i]):
                    raise ValueError(f"{self.name}: input {i} has shape {a.shape}, expected "
                                     f"({n}, {self.nnz_in[i]}) or ({self.nnz_in[i]},)")
            elif a.shape != (self.nnz_in[i],):
                raise ValueError(
                    f"{self.name}: input {i} has shape {a.shape}, expected (n, "
                    f"{self.nnz_in[i]}) or ({self.nnz_in[i]},) (one value per column: 2-D)")
            arrays.append(a)
        if n is None:
            raise ValueError(f"{self.name}: all inputs are 1-D; give the number of columns n")
        if n < 0:
            raise ValueError(f"{self.name}: n = {n} < 0")
        for i, a in enumerate(arrays):
            if a.ndim == 2 and a.shape[0] != n:
                raise ValueError(f"{self.name}: input {i} has {a.shape[0]} rows, n = {n}")
        outputs = [np.zeros((n, m)) for m in self.nnz_out]
        self.into(outputs, *arrays)
        return outputs

    def _check(self, slot: int, a) -> None:
        """Validate an array not seen last time in this slot (outputs first, then inputs);
        store its address, its row stride in doubles (0: the same row for every column) and
        its row count (-1: no constraint on n, for a 1-D input or a skipped output)."""
        output = slot < self.n_out
        index = slot if output else slot - self.n_out
        if output and a is None:
            self._out_ptr[index] = None
            self._seen[slot], self._rows[slot] = None, -1
            return
        width = self.nnz_out[index] if output else self.nnz_in[index]
        if not isinstance(a, np.ndarray) or (a.dtype is not _F64 and a.dtype != _F64):
            raise TypeError(f"{self._what(slot)} must be a float64 numpy array, got "
                            f"{type(a).__name__} {getattr(a, 'dtype', '')}")
        shape, st = a.shape, a.strides
        if len(shape) == 2 and shape[1] == width:
            rows = shape[0]
            stride = st[0] >> 3 if rows > 1 else 0
            # rows must be contiguous, row strides whole doubles, output rows disjoint;
            # the strides of an empty array do not matter
            if rows and width and ((width > 1 and st[1] != 8) or (rows > 1 and (
                    st[0] & 7 or (output and abs(stride) < width)))):
                raise ValueError(f"{self._what(slot)}: the entries of a row must be "
                                 f"contiguous (strides {st}); use np.ascontiguousarray")
        elif len(shape) == 1 and shape[0] == width and not output:
            rows, stride = -1, 0
            if width > 1 and st[0] != 8:
                raise ValueError(f"{self._what(slot)} must be contiguous (strides {st})")
        else:
            shapes = f"(n, {width})" + ("" if output else f" or ({width},)")
            raise ValueError(f"{self._what(slot)} has shape {shape}, expected {shapes}")
        if output:
            try:  # succeeds only for a writable array
                self._out_ptr[index] = _addressof(_from_buffer(a))
            except (TypeError, ValueError, BufferError):
                if not a.flags.writeable:
                    raise ValueError(f"{self._what(slot)} is read-only") from None
                self._out_ptr[index] = a.ctypes.data
            self._out_stride[index] = stride
        else:
            self._in_ptr[index] = address(a)
            self._in_stride[index] = stride
        self._seen[slot], self._rows[slot] = a, rows

    def _what(self, slot: int) -> str:
        if slot < self.n_out:
            return f"{self.name}: output {slot} ({self.function.name_out(slot)})"
        i = slot - self.n_out
        return f"{self.name}: input {i} ({self.function.name_in(i)})"

    def into(self, outputs: list, *inputs) -> None:
        """Evaluate on n columns, writing into preallocated outputs (the hot path).

        outputs: one per Function output, each a float64 (n, nnz_out[j]) array whose rows are
        contiguous (a C-contiguous array, or a block of columns of a wider one), or None to
        skip output j. n is their row count (that of the 2-D inputs if all outputs are None).
        inputs: as for __call__ but float64 numpy arrays with contiguous rows, not converted.
        An array is checked when it differs (by identity) from the one of the previous call
        in the same slot; the arrays of the last call stay referenced for that purpose.
        Outputs must not overlap the inputs.
        """
        with self._lock:
            self._into(outputs, inputs)

    def _into(self, outputs: list, inputs: tuple) -> None:
        if len(outputs) != self.n_out or len(inputs) != self.n_in:
            raise TypeError(f"{self.name}: {self.n_out} outputs and {self.n_in} inputs "
                            f"expected, got {len(outputs)} and {len(inputs)}")
        seen, rows, n, slot = self._seen, self._rows, -1, 0
        for a in (*outputs, *inputs):
            if a is not seen[slot]:
                self._check(slot, a)
            r = rows[slot]
            if r != n and r >= 0:
                if n >= 0:
                    raise ValueError(f"{self._what(slot)} has {r} rows, "
                                     f"the arrays before it {n}")
                n = r
            slot += 1
        if n < 0:
            raise ValueError(f"{self.name}: cannot tell n (no outputs and all inputs are 1-D)")
        if self._cfun is None:
            self._evaluate_casadi(n, outputs, inputs)
            return
        if n != self._n.value:
            self._n.value = n
        flag = self._cfun(*self._cargs)
        if flag:
            where = f"at column {flag - 1}" if flag > 0 else f"(code {flag})"
            raise RuntimeError(f"{self.name}: evaluation failed {where}")

    def _evaluate_casadi(self, n: int, outputs: list, inputs: tuple) -> None:
        """The fallback: Function.map over n columns of a copy of the Function that reads and
        returns nonzero vectors, so that an (n, nnz) C-contiguous array is exactly the memory
        of its (nnz, n) argument; evaluated through a FunctionBuffer, without conversions."""
        if n == 0:
            return
        shared = tuple(i for i, a in enumerate(inputs) if a.ndim == 1)
        entry = self._maps.get((n, shared))
        if entry is None:
            if len(self._maps) >= 8:
                self._maps.pop(next(iter(self._maps)))
            fmap = self._nonzero_function().map(f"{self.name}_map{n}", "serial", n,
                                                list(shared), [], {})
            entry = self._maps[(n, shared)] = (fmap, *fmap.buffer())
        _, buf, trigger = entry
        args = [np.ascontiguousarray(a) for a in inputs]
        res = [o if o is not None and o.flags.c_contiguous else np.empty((n, m))
               for o, m in zip(outputs, self.nnz_out)]
        for i, a in enumerate(args):
            buf.set_arg(i, memoryview(a))
        for j, r in enumerate(res):
            buf.set_res(j, memoryview(r))
        trigger()
        if buf.ret():
            raise RuntimeError(f"{self.name}: CasADi evaluation failed (code {buf.ret()})")
        for o, r in zip(outputs, res):
            if o is not None and o is not r:
                o[...] = r

    def _nonzero_function(self) -> ca.Function:
        """The Function with input i a dense (nnz_in[i], 1) vector and output j the nonzeros
        of output j as a dense (nnz_out[j], 1) vector."""
        if self._flat is None:
            f = self.function
            sym = ca.SX if f.is_a("SXFunction") else ca.MX
            xs = [sym.sym(f"i{i}", m) for i, m in enumerate(self.nnz_in)]
            ys = f.call([ca.reshape(x, sp.size1(), sp.size2())
                         for x, sp in zip(xs, self.sparsity_in)])
            self._flat = ca.Function(f"{self.name}_nz", xs, [y.nz[:] for y in ys])
        return self._flat


def _source_hash(source: str, cc: str, opt: list[str] | None = None) -> str:
    h = hashlib.sha256()
    for part in (source, cc, " ".join([*_flags(opt), *LIBS]), ca.__version__,
                 sys.platform, platform.machine()):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:16]


class CompiledLibrary:
    """Several CasADi Functions generated into one C file, compiled into one shared library
    (cached, see cache_dir()) and loaded with ctypes; lib[fname] is a ColumnFunction.

    name: the library's name, a C identifier (it prefixes the file name and C symbols).
    functions: CasADi Functions with distinct names and dense inputs; SX Functions give the
    fastest code. Their names become C symbols and must not be C library names (sin, exp).
    extra_c: C code appended to the generated file (it may use casadi_real, casadi_int and
    the generated functions); its functions are reached with symbol().
    verbose: print one line to stderr when compiling.
    opt_flags: the optimisation flags of this library (default OPT_FLAGS).
    warn: print the once-per-process warning where it is not compiled (False: a library
    whose caller falls back to numpy and says nothing: the model's warning is the one).

    The file is <cache_dir>/<name>-<hash16>.so, hash16 the start of the SHA-256 of the C
    source, the compiler command and flags, the CasADi version and the platform. If it
    exists (in the configured cache directory, even a read-only one) it is loaded without
    running the compiler; building the library then costs the code generation (~1 ms for
    500 instructions, ~5 ms for 2000) and dlopen (~0.2 ms).

    If no compiler works, code generation or compilation fails, or DIAMOND_OCP_NO_COMPILE=1,
    the functions are evaluated with CasADi, and a warning line is printed once per process.

    Attributes: path (the .so in use, None for the fallback), compiled (bool), reason (why
    not compiled, else None), source (the C file, None if not generated), functions (the
    CasADi Functions by name).
    """

    def __init__(self, name: str, functions: list[ca.Function], extra_c: str = "",
                 verbose: bool = True, opt_flags: list[str] | None = None,
                 warn: bool = True):
        if not _IDENT.match(name):
            raise ValueError(f"library name {name!r} is not a C identifier")
        self.name = name
        self.opt_flags = None if opt_flags is None else list(opt_flags)
        self.functions: dict[str, ca.Function] = {}
        for f in functions:
            fname = f.name()
            if fname in self.functions:
                raise ValueError(f"{name}: two functions named {fname!r}")
            if not _IDENT.match(fname):
                raise ValueError(f"{name}: function name {fname!r} is not a C identifier")
            _check_dense(f)
            self.functions[fname] = f
        self.path: Path | None = None
        self.reason: str | None = None
        self._lib = None
        self.source: str | None = None  # the C file (None if not generated)
        if os.environ.get("DIAMOND_OCP_NO_COMPILE", "").strip() not in ("", "0"):
            self.reason = "DIAMOND_OCP_NO_COMPILE is set"
        else:
            try:
                self.source = self._source(extra_c)
            except Exception as exc:  # a Function CasADi cannot generate code for
                self.reason = f"code generation failed: {str(exc).strip()[:300]}"
            else:
                self._load_or_compile(verbose)
        if self._lib is None and warn:
            _warn_fallback(name, self.reason or "unknown")
            self._columns = {k: ColumnFunction(f) for k, f in self.functions.items()}
        else:
            self._columns = {k: ColumnFunction(f, self._wrapper(k))
                             for k, f in self.functions.items()}

    @property
    def compiled(self) -> bool:
        """True if the functions run compiled C."""
        return self._lib is not None

    def __repr__(self) -> str:
        where = self.path if self.compiled else f"CasADi fallback: {self.reason}"
        return f"CompiledLibrary({self.name!r}, {list(self.functions)}, {where})"

    def __getitem__(self, fname: str) -> ColumnFunction:
        """The ColumnFunction of the CasADi Function named fname."""
        try:
            return self._columns[fname]
        except KeyError:
            raise KeyError(f"{self.name}: no function {fname!r} "
                           f"(has {list(self._columns)})") from None

    def __contains__(self, fname: str) -> bool:
        return fname in self._columns

    def symbol(self, cname: str):
        """The C function cname of the library (from extra_c, or a generated one) as a new
        ctypes function object; the caller sets its argtypes and restype."""
        if self._lib is None:
            raise RuntimeError(f"{self.name}: C symbol {cname!r} is unavailable, the library "
                               f"is not compiled ({self.reason})")
        try:
            return self._lib[cname]
        except AttributeError:
            raise AttributeError(f"{self.name}: no C symbol {cname!r} in {self.path}") from None

    def c_functions(self, signatures) -> dict | None:
        """The C functions of ``signatures`` ((name, argtypes, restype), …) by name, their
        ctypes signatures set; None where the library is not compiled (the callers' numpy
        code then runs instead)."""
        if not self.compiled:
            return None
        out = {}
        for name, args, res in signatures:
            f = self.symbol(name)
            f.argtypes, f.restype = args, res
            out[name] = f
        return out

    def _source(self, extra_c: str) -> str:
        cg = ca.CodeGenerator(self.name, {"with_header": False, "casadi_real": "double",
                                          "casadi_int": "long long"})
        for f in self.functions.values():
            cg.add(f)
        parts = [cg.dump(), "\n/* Column loops (diamond_ocp.nlp.compiled) */\n",
                 "#include <stdlib.h>\n#define DCOL_STACK_DOUBLES 512\n"]
        parts += [_wrapper_c(k, f.n_in(), f.n_out()) for k, f in self.functions.items()]
        if extra_c:
            parts += ["\n/* extra_c */\n", extra_c, "\n"]
        return "".join(parts)

    def _file(self, d: Path, cc: str) -> Path:
        return d / f"{self.name}-{_source_hash(self.source, cc, self.opt_flags)}{_SO}"

    def _try_load(self, path: Path) -> bool:
        try:
            self._lib = ctypes.CDLL(str(path))
        except OSError as exc:
            self.reason = f"could not load {path}: {exc}"
            return False
        self.path = path
        return True

    def _load_or_compile(self, verbose: bool) -> None:
        candidates = _candidates()
        if not candidates:
            self.reason = _compiler_problem()
            return
        # A library compiled earlier is loaded without running (or probing) the compiler.
        dirs = [d for d in (_configured_cache_dir(),) if d is not None]
        if _temp_dir is not None and _temp_dir[0] == os.getpid():
            dirs.append(_temp_dir[1])
        for d in dirs:
            path = self._file(d, candidates[0])
            if path.is_file() and self._try_load(path):
                return
        cc = compiler()
        if cc is None:
            self.reason = _compiler_problem()
            return
        d = cache_dir()
        path = self._file(d, cc)
        if path.is_file() and self._try_load(path):
            return
        if verbose:
            print(f"diamond_ocp: compiling {self.name} (once; cached in {d})",
                  file=sys.stderr, flush=True)
        # Compile in a private directory next to the target, then rename: another process
        # loads either nothing or the complete file.
        build = None
        try:
            build = Path(tempfile.mkdtemp(dir=d, prefix=f".build-{path.stem}-"))
            src = build / f"{self.name}.c"
            src.write_text(self.source)
            problem = _run_compiler(cc, src, build / path.name, COMPILE_TIMEOUT,
                                    self.opt_flags)
            if problem is not None:
                self.reason = f"compiling {self.name} failed: {problem}"
                return
            os.replace(build / path.name, path)
        except OSError as exc:  # the cache directory became unwritable or full
            self.reason = f"could not write the library to {d}: {exc}"
            return
        finally:
            if build is not None:
                shutil.rmtree(build, ignore_errors=True)
        self._try_load(path)

    def _wrapper(self, fname: str):
        # Called with ctypes objects of the right C types (ColumnFunction._cargs) and no
        # argtypes: converting arguments would triple the cost of a call (0.5 -> 1.4 us).
        cfun = self._lib[f"dcol_{fname}"]
        cfun.restype = ctypes.c_int
        return cfun
