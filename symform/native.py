"""The compiled path: a CasADi function generated to C, built with gcc, loaded back (the *how*).

:func:`compile_function` turns any :class:`casadi.Function` into a native one:

1. CasADi generates its C source (deterministic: the same symbolic content gives the same
   bytes);
2. the source, the compiler's identity and the flags are hashed (SHA-256); the shared
   library is stored under that hash in the cache folder, so a second run - in this
   process, in another process, or tomorrow - loads it without compiling again;
3. otherwise gcc builds it with :data:`FLAGS` (``-O3``, never ``-ffast-math``, which lets the
   compiler delete NaN checks) in a temporary folder of the cache, under a lock on the entry
   (``<key>.lock``: two processes or Dask workers build it once, the other waits and loads
   it); the library is flushed to disk, its record ``<key>.so.json`` (SHA-256, size, key)
   written, then the library renamed into place;
4. before it is loaded, the library's SHA-256 and size are checked against that record: a
   truncated or overwritten entry (a partial copy, a full disk, a shared network cache)
   would otherwise crash the process with a Bus error inside ``dlopen``; it is removed and
   rebuilt instead, with one :class:`CacheWarning`;
5. the library is loaded with :func:`casadi.external` under the function's own name
   (``F.name()``: ``f.mapaccum('name', n)`` does not keep the name it is given in CasADi 3.8).

**The cache index.** Finding a library by the hash of its C means building the function
symbolically and generating its C first (~0.2-0.4 s for the paper's closed loop, per process).
:func:`compile_loop` with ``index=`` (a :func:`describe` text of everything the function is built
from) also writes ``index-<stem>.json``: the SHA-256 of that text, of symform's own source
(:func:`source_hash`), of the compiler, flags and CasADi version -> the library's key.
:func:`load_loop` follows it without building anything, and loads the library only after
:func:`check_entry` finds the library's own build record naming that key, with its SHA-256 and
size: an entry that does not match is removed and the caller builds as before. A change to
symform's code, to CasADi or to the compiler changes the index key, so an entry is never
followed by other code than wrote it. ``SYMFORM_CACHE_INDEX=0`` turns the index off.

Where no compiler is found, or compiling fails, :func:`compile_function` raises
:class:`NativeUnavailable` with a one-line reason; :func:`symform.simulate.simulate` then
falls back to CasADi's virtual machine and says so once.

The cache folder is ``$SYMFORM_CACHE`` if set, else ``$XDG_CACHE_HOME/symform``, else
``~/.cache/symform``; when it cannot be written (read-only, full, not a folder) a private
temporary folder is used for the rest of the process, with one :class:`CacheWarning`.
Deleting the cache is always safe. ``SYMFORM_CC`` names another compiler.
"""
from __future__ import annotations

import contextvars
import ctypes
import errno
import hashlib
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import casadi as ca
import numpy as np

from .errors import SymformError

try:
    import fcntl
except ImportError:  # pragma: no cover - Windows: no lock; the renames alone keep entries whole
    fcntl = None

__all__ = ["FLAGS", "NativeUnavailable", "BuildInfo", "NativeLoop", "cache_dir", "compiler", "available",
           "compile_function", "compile_source", "compile_loop", "compile_loop_source", "load_loop", "describe",
           "source_hash", "tree_digest", "clear_memory_cache", "CacheWarning", "check_entry"]

#: gcc flags of the compiled path. ``-fPIC`` is required for a shared library and slows
#: flat generated code (helpers stop inlining: ~1.4x measured on this project's closed
#: loop); ``-fno-semantic-interposition`` recovers most of it. No ``-ffast-math``: it deletes NaN checks. ``-ffp-contract=off``:
#: no fused multiply-adds the virtual machine would not do either (gcc contracts by default
#: where the target has FMA, e.g. aarch64), so both paths round alike on every platform.
FLAGS = ("-O3", "-ffp-contract=off", "-shared", "-fPIC", "-fno-semantic-interposition")

#: ``notice(function name, source bytes)``, called just before gcc starts on a library that is not
#: in the cache (set by callers that tell the user, e.g. :func:`symform.study.run_protocols`).
COMPILE_NOTICE: contextvars.ContextVar = contextvars.ContextVar("symform_compile_notice", default=None)

#: Seconds a compile may take before it is abandoned (and the VM used instead).
COMPILE_TIMEOUT = 600


class NativeUnavailable(SymformError, RuntimeError):
    """The compiled path cannot be used here (no compiler, or the compile failed)."""


@dataclass(frozen=True)
class BuildInfo:
    """How a native function was obtained.

    ``key``: the SHA-256 of source, compiler and flags; ``library``: the shared library;
    ``cached``: loaded from the cache (no compile); ``generate_s`` / ``compile_s`` /
    ``load_s``: seconds spent generating C, compiling, loading; ``source_bytes``: size of the
    generated C.
    """

    key: str
    library: Path
    cached: bool
    generate_s: float
    compile_s: float
    load_s: float
    source_bytes: int


def cache_dir() -> Path:
    """The on-disk cache of compiled libraries (created on first use)."""
    env = os.environ.get("SYMFORM_CACHE")
    if env:
        return Path(env).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "symform"


_COMPILER: dict = {}


def compiler() -> tuple[str, str] | None:
    """``(path, version line)`` of the C compiler, or ``None`` when there is none."""
    name = os.environ.get("SYMFORM_CC", "gcc")
    if name in _COMPILER:
        return _COMPILER[name]
    path = shutil.which(name)
    found = None
    if path:
        try:
            out = subprocess.run([path, "--version"], capture_output=True, text=True, timeout=30)
            if out.returncode == 0:
                found = (path, (out.stdout.splitlines() or [""])[0].strip())
        except (OSError, subprocess.SubprocessError):
            found = None
    _COMPILER[name] = found
    return found


def available() -> bool:
    """True when a C compiler is there (the compiled path can be tried)."""
    return compiler() is not None


_MEMORY: dict[str, tuple[ca.Function, BuildInfo]] = {}
_LOCK = threading.Lock()


def clear_memory_cache() -> None:
    """Forget the libraries loaded in this process (the disk cache stays)."""
    with _LOCK:
        _MEMORY.clear()


def source_of(f: ca.Function) -> str:
    """The C source CasADi generates for ``f`` (with its helpers, no header, no main)."""
    cg = ca.CodeGenerator(f.name() + ".c")
    cg.add(f)
    return cg.dump()


def compile_function(f: ca.Function, *, flags=FLAGS, extra_source: str = "") -> tuple[ca.Function, BuildInfo]:
    """The native version of ``f``, from the cache or compiled now.

    A cached library is loaded only after its SHA-256 and size match the record written
    beside it when it was built (``<key>.so.json``); a damaged entry (truncated, overwritten,
    without its record) is removed and rebuilt, with one :class:`CacheWarning`. A cache
    folder that cannot be written is replaced, for the rest of the process, by a private
    temporary one (one :class:`CacheWarning`).

    Parameters
    ----------
    f : casadi.Function
        Any CasADi function that supports code generation.
    flags : sequence of str
        Compiler flags (part of the cache key).
    extra_source : str
        C code appended to the generated source (part of the cache key).

    Returns
    -------
    (casadi.Function, BuildInfo)
        The loaded external function (same inputs and outputs as ``f``) and how it was
        obtained.

    Raises
    ------
    NativeUnavailable
        No compiler, or the compile failed, or no cache folder can be written (the message
        is one line, with the reason).
    """
    t0 = time.perf_counter()
    src = source_of(f) + extra_source
    return compile_source(f.name(), src, flags=flags, generate_s=time.perf_counter() - t0)


def compile_source(name: str, src: str, *, flags=FLAGS, generate_s: float = 0.0) -> tuple[ca.Function, BuildInfo]:
    """The external function ``name`` of the C source ``src``, from the cache or compiled now.

    :func:`compile_function` for a source written elsewhere (e.g. :mod:`symform.native_step`):
    ``src`` must define ``name`` with CasADi's external-function interface. The cache, its
    records and its errors are those of :func:`compile_function`.
    """
    found = compiler()
    if found is None:
        raise NativeUnavailable(f"no C compiler found ({os.environ.get('SYMFORM_CC', 'gcc')!r} is not on PATH)")
    cc, version = found
    t_gen = generate_s
    h = hashlib.sha256()
    for part in (version, " ".join(flags), ca.__version__, name, src):
        h.update(part.encode())
        h.update(b"\0")
    key = h.hexdigest()
    with _LOCK:
        if key in _MEMORY:
            fun, info = _MEMORY[key]
            return fun, BuildInfo(key, info.library, True, t_gen, 0.0, 0.0, len(src))
    configured = cache_dir()
    folder = _FALLBACK.get(configured, configured)
    stem = key[:32]
    t1 = time.perf_counter()
    lib, cached = _entry(folder, stem, key, cc, src, flags)
    t_comp = 0.0 if cached else time.perf_counter() - t1
    t2 = time.perf_counter()
    try:
        fun = ca.external(name, str(lib))
    except RuntimeError as exc:
        raise NativeUnavailable(f"cannot load {lib}: {str(exc).strip().splitlines()[-1][:200]}") from None
    info = BuildInfo(key, lib, cached, t_gen, t_comp, time.perf_counter() - t2, len(src))
    with _LOCK:
        _MEMORY[key] = (fun, info)
    return fun, info


# ---------------------------------------------------------------------- the cache entries
class CacheWarning(RuntimeWarning):
    """A damaged cache entry was rebuilt, or the cache folder could not be written and a temporary one is used.

    Always one line; the run goes on.
    """


#: The record written beside each library: ``<stem>.so`` and ``<stem>.so.json``.
RECORD_SUFFIX = ".json"

# configured cache folder -> the temporary folder used instead (it could not be written)
_FALLBACK: dict[Path, Path] = {}


def _record_path(lib: Path) -> Path:
    return lib.with_name(lib.name + RECORD_SUFFIX)


def _sha256_of(path: Path) -> tuple[str, int]:
    """(SHA-256, size) of a file, read in blocks (never mapped: a truncated mapping is a Bus error)."""
    h, n = hashlib.sha256(), 0
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
            n += len(block)
    return h.hexdigest(), n


def check_entry(lib: str | Path, key: str | None = None) -> str | None:
    """Why the cached library ``lib`` must not be loaded, or ``None`` when it is intact.

    Intact: ``lib`` exists, its record ``lib.json`` exists, names ``key`` (when given), and the
    SHA-256 and size of ``lib`` are those recorded when it was built. Reading is enough (no
    lock): entries are only ever renamed into place, never changed where they are.
    """
    lib = Path(lib)
    rec = _record_path(lib)
    try:
        doc = json.loads(rec.read_text())
        want_sha, want_size = str(doc["sha256"]), int(doc["bytes"])
        want_key = doc.get("key")
    except FileNotFoundError:
        return "missing" if not lib.exists() else ("has no build record (checksum) beside it "
                                                   "(written by an older symform, or damaged)")
    except (OSError, ValueError, KeyError, TypeError) as exc:
        return f"has an unreadable build record {rec.name} ({type(exc).__name__})"
    if key is not None and want_key != key:
        return f"has a build record of another key ({str(want_key)[:16]}…)"
    try:
        sha, size = _sha256_of(lib)
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"cannot be read ({exc.strerror})"
    if size != want_size:
        return f"is {size} bytes where {want_size} were recorded at build time (truncated or overwritten)"
    if sha != want_sha:
        return f"has SHA-256 {sha[:16]}… where {want_sha[:16]}… was recorded at build time (damaged)"
    return None


def _entry(folder: Path, stem: str, key: str, cc: str, src: str, flags) -> tuple[Path, bool]:
    """The verified library of ``key`` in ``folder`` (or the fallback folder): ``(path, loaded from cache)``."""
    lib = folder / f"{stem}.so"
    if check_entry(lib, key) is None:                  # the common case: no lock, no write
        if any(folder.glob(f"build-{stem}-*")):        # a build of it was killed after its rename
            try:
                with _FolderLock(folder / f"{stem}.lock"):
                    _remove_stale_builds(folder, stem)
            except OSError:
                pass                                   # a read-only cache: leave it
        return lib, True
    try:
        return _locked_build(folder, stem, key, cc, src, flags)
    except OSError as exc:
        if folder in _FALLBACK.values():
            raise NativeUnavailable(f"cannot write the compile cache {folder}: {_why(exc)}") from None
        configured = folder
        folder = _temporary_cache()
        _FALLBACK[configured] = folder
        warnings.warn(f"symform: the compile cache {configured} cannot be written ({_why(exc)}); "
                      f"using {folder} for this process", CacheWarning, stacklevel=4)
        return _entry(folder, stem, key, cc, src, flags)


def _why(exc: OSError) -> str:
    where = f": {exc.filename}" if getattr(exc, "filename", None) else ""
    return f"{exc.strerror or exc}{where}"


def _temporary_cache() -> Path:
    """A cache folder of this user under the temporary directory (created private; never another user's)."""
    uid = os.getuid() if hasattr(os, "getuid") else 0
    path = Path(tempfile.gettempdir()) / f"symform-cache-{uid}"
    try:
        path.mkdir(mode=0o700, exist_ok=True)
        st = path.lstat()
        if path.is_symlink() or (hasattr(os, "getuid") and st.st_uid != uid):
            raise PermissionError(f"{path} belongs to someone else")
        return path
    except OSError:
        return Path(tempfile.mkdtemp(prefix="symform-cache-"))


class _FolderLock:
    """An exclusive lock on ``<stem>.lock`` in the cache folder (``flock``: released when the process dies)."""

    def __init__(self, path: Path):
        self.path = path
        self.fd = None

    def __enter__(self):
        self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)
        if fcntl is not None:
            fcntl.flock(self.fd, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc):
        if fcntl is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)


def _locked_build(folder: Path, stem: str, key: str, cc: str, src: str, flags) -> tuple[Path, bool]:
    """Under the entry's lock: check again (another process may have built it), else clean up and build."""
    folder.mkdir(parents=True, exist_ok=True)
    lib = folder / f"{stem}.so"
    with _FolderLock(folder / f"{stem}.lock"):
        why = check_entry(lib, key)
        if why is None:
            return lib, True                           # built meanwhile by another process or worker
        _remove_stale_builds(folder, stem)
        if why != "missing":
            warnings.warn(f"symform: the cached library {lib} {why}; removed and rebuilt", CacheWarning,
                          stacklevel=5)
        for p in (lib, _record_path(lib)):
            try:
                p.unlink()
            except FileNotFoundError:
                pass
        notice = COMPILE_NOTICE.get()
        if notice is not None:                         # a caller that says so (symform.study): this can take a while
            notice(stem, len(src))
        _build(cc, src, lib, flags, folder, key)
        return lib, False


def _remove_stale_builds(folder: Path, stem: str) -> None:
    """Remove build folders of ``stem`` left by killed builds (the caller holds the entry's lock)."""
    for stale in folder.glob(f"build-{stem}-*"):
        shutil.rmtree(stale, ignore_errors=True)


def _build(cc: str, src: str, lib: Path, flags, folder: Path, key: str) -> None:
    """Compile ``src`` into ``lib`` (caller holds the entry's lock).

    In a temporary folder of the cache; the library is flushed to disk, its record
    (SHA-256, size, key) written atomically, then the library renamed into place and the
    folder flushed: a kill at any point leaves no entry, or one that :func:`check_entry`
    rejects, never one that loads damaged.
    """
    with tempfile.TemporaryDirectory(prefix=f"build-{lib.stem}-", dir=folder) as tmp:
        c_file = Path(tmp) / "fun.c"
        c_file.write_text(src)
        out = Path(tmp) / "fun.so"
        try:
            proc = subprocess.run([cc, *flags, str(c_file), "-o", str(out), "-lm"],
                                  capture_output=True, text=True, timeout=COMPILE_TIMEOUT)
        except subprocess.TimeoutExpired:
            raise NativeUnavailable(f"the compile took more than {COMPILE_TIMEOUT} s and was abandoned") from None
        except OSError as exc:
            raise NativeUnavailable(f"cannot run the compiler {cc}: {exc.strerror}") from None
        if proc.returncode != 0:
            if "No space left on device" in proc.stderr:
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), tmp)
            first = next((ln for ln in proc.stderr.splitlines() if "error" in ln), proc.stderr.strip()[:200])
            raise NativeUnavailable(f"the compiler failed on the generated C: {first.strip()[:200]}")
        fd = os.open(out, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        sha, size = _sha256_of(out)
        from .fileio import fsync_dir, write_text

        write_text(_record_path(lib), json.dumps({"format": "symform-cache-entry", "key": key, "sha256": sha,
                                                  "bytes": size, "compiler": cc, "flags": list(flags)}) + "\n")
        os.replace(out, lib)
        fsync_dir(folder)


# ---------------------------------------------------------------------- the loop in C
_LOOP_C = r"""
/* ---- symform: the chunk repeated n times (a mapaccum in C, the count given at run time) ---- */
#include <stdlib.h>
#include <math.h>
CASADI_SYMBOL_EXPORT long long symform_loop_n_out(void) { return (long long) @NAME@_n_out(); }
/* y0: the first input; out[k]: n rows of stride[k] (k = 0: the fed-back output); returns the
   number of repetitions done (n, or fewer when output 0 became non-finite, or when stop >= 0 and
   entry stop of output 0 became nonzero: a run that left its envelope), -1 on failure. */
CASADI_SYMBOL_EXPORT long long symform_loop(const casadi_real* y0, long long n, casadi_real** out,
                                            const long long* stride, long long stop) {
  casadi_int sz_arg, sz_res, sz_iw, sz_w, k, nout = @NAME@_n_out();
  long long c, q;
  const casadi_real** arg; casadi_real** res; casadi_int* iw; casadi_real* w;
  if (@NAME@_work(&sz_arg, &sz_res, &sz_iw, &sz_w)) return -1;
  arg = (const casadi_real**) malloc(sizeof(casadi_real*) * (sz_arg > 1 ? sz_arg : 1));
  res = (casadi_real**) malloc(sizeof(casadi_real*) * (sz_res > nout ? sz_res : nout));
  iw = (casadi_int*) malloc(sizeof(casadi_int) * (sz_iw > 1 ? sz_iw : 1));
  w = (casadi_real*) malloc(sizeof(casadi_real) * (sz_w > 1 ? sz_w : 1));
  if (!arg || !res || !iw || !w) { free(arg); free(res); free(iw); free(w); return -1; }
  for (c = 0; c < n; ++c) {
    arg[0] = c == 0 ? y0 : out[0] + (c - 1) * stride[0];
    for (k = 0; k < nout; ++k) res[k] = out[k] + c * stride[k];
    if (@NAME@(arg, res, iw, w, 0)) { c = -1; break; }
    for (q = 0; q < stride[0]; ++q) if (!isfinite(res[0][q])) break;
    if (q < stride[0]) { ++c; break; }
    if (stop >= 0 && res[0][stop] != 0) { ++c; break; }
  }
  free(arg); free(res); free(iw); free(w);
  return c;
}
"""


class NativeLoop:
    """A compiled function ``y -> (y_next, out_1, ...)`` and a C loop that repeats it.

    The loop is the compiled counterpart of ``f.mapaccum(n)`` with the repetition count a
    run-time argument, so one library serves every horizon. It writes straight into the
    caller's arrays and releases the GIL while it runs (a ctypes call), so threads can run
    simulations side by side.

    Attributes
    ----------
    function : casadi.Function
        ``f`` itself, compiled (a :func:`casadi.external`), usable in CasADi graphs.
    info : BuildInfo
    """

    def __init__(self, function: ca.Function, info: BuildInfo, sizes: tuple[int, ...], stop: int = -1):
        self.function = function
        self.info = info
        self.sizes = sizes
        self.stop = int(stop)
        lib = ctypes.CDLL(str(info.library))
        self._loop = lib.symform_loop
        self._loop.restype = ctypes.c_longlong
        self._loop.argtypes = [ctypes.c_void_p, ctypes.c_longlong, ctypes.POINTER(ctypes.c_void_p),
                               ctypes.POINTER(ctypes.c_longlong), ctypes.c_longlong]
        self._lib = lib

    def run(self, y0: np.ndarray, n: int, outs: list[np.ndarray] | None = None) -> tuple[int, list[np.ndarray]]:
        """Repeat ``n`` times from ``y0``; returns ``(repetitions done, [array (n, size_k) per output])``.

        Fewer than ``n`` repetitions are done when output 0 (the fed-back state) stops being
        finite, or when its entry :attr:`stop` (if >= 0) becomes nonzero: the rows after that
        are left as they were (zeros when allocated here).
        """
        y0 = np.ascontiguousarray(y0, dtype=float)
        if y0.shape != (self.sizes[0],):
            raise ValueError(f"y0: expected shape ({self.sizes[0]},), received {y0.shape}")
        if outs is None:
            outs = [np.zeros((n, s)) for s in self.sizes]
        for a, s in zip(outs, self.sizes):
            if a.shape != (n, s) or a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError(f"outputs: expected C-contiguous float64 arrays of shape ({n}, {s})")
        ptrs = (ctypes.c_void_p * len(outs))(*[a.ctypes.data for a in outs])
        strides = (ctypes.c_longlong * len(outs))(*self.sizes)
        done = self._loop(y0.ctypes.data, int(n), ptrs, strides, self.stop)
        if done < 0:
            raise NativeUnavailable(f"the compiled function {self.function.name()!r} failed to evaluate")
        return int(done), outs


def compile_loop(f: ca.Function, *, flags=FLAGS, stop: int = -1, index: str | None = None) -> NativeLoop:
    """Compile ``f: (y) -> (y_next, ...)`` (dense outputs, ``y_next`` the size of ``y``) with its C loop.

    ``stop``: an index of ``y``; when >= 0 the loop ends after the first repetition whose
    ``y_next[stop]`` is nonzero (a flag the function raises, e.g. a state outside its envelope).
    ``index``: a description of everything ``f`` is built from (:func:`describe`); the library
    is then also found from it alone by :func:`load_loop`, without building ``f`` again.

    Raises
    ------
    NativeUnavailable
        As :func:`compile_function`; also when ``f`` does not have that form.
    """
    if f.n_in() != 1 or f.n_out() < 1 or f.nnz_in(0) != f.nnz_out(0):
        raise NativeUnavailable(f"compile_loop: expected a function (y) -> (y_next, ...) with y_next like y, "
                                f"received {f}")
    for k in range(f.n_out()):
        if not f.sparsity_out(k).is_dense():
            raise NativeUnavailable(f"compile_loop: output {f.name_out(k)!r} of {f.name()!r} must be dense")
    if not -1 <= int(stop) < f.nnz_in(0):
        raise NativeUnavailable(f"compile_loop: stop must be -1 or an index of y (< {f.nnz_in(0)}), received {stop}")
    t0 = time.perf_counter()
    src = source_of(f)
    sizes = tuple(int(f.nnz_out(k)) for k in range(f.n_out()))
    return compile_loop_source(f.name(), src, sizes, flags=flags, stop=stop, index=index,
                               generate_s=time.perf_counter() - t0)


def compile_loop_source(name: str, src: str, sizes: tuple, *, flags=FLAGS, stop: int = -1, index: str | None = None,
                        generate_s: float = 0.0) -> NativeLoop:
    """:func:`compile_loop` for a C source written elsewhere (:func:`compile_source`): ``name`` is
    ``(y) -> (y_next, ...)`` with outputs of ``sizes`` (dense), ``y_next`` the size of ``y``."""
    if not -1 <= int(stop) < sizes[0]:
        raise NativeUnavailable(f"compile_loop: stop must be -1 or an index of y (< {sizes[0]}), received {stop}")
    fun, info = compile_source(name, src + _LOOP_C.replace("@NAME@", name), flags=flags, generate_s=generate_s)
    got = tuple(int(fun.nnz_out(k)) for k in range(fun.n_out()))
    if fun.n_in() != 1 or got != tuple(sizes) or fun.nnz_in(0) != sizes[0]:
        raise NativeUnavailable(f"compile_loop: {name!r} compiled with outputs {got} and input {fun.nnz_in(0)}, "
                                f"expected outputs {tuple(sizes)} and input {sizes[0]}")
    if index is not None:
        _write_index(index, flags, info, name, tuple(sizes))
    return NativeLoop(fun, info, tuple(sizes), stop=stop)


# ---------------------------------------------------------------------- the index: a cheap key
#: Cache-index entries: ``index-<stem>.json`` beside the libraries.
INDEX_PREFIX = "index-"


class _NotDescribable(TypeError):
    pass


def _canonical(obj):
    """A JSON-able, exact form of ``obj`` (floats by ``repr``); raises :class:`_NotDescribable` otherwise."""
    import dataclasses
    import enum

    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return ["f", repr(float(obj))]
    if isinstance(obj, enum.Enum):
        return ["enum", type(obj).__qualname__, _canonical(obj.value)]
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in "biuf":
            raise _NotDescribable(f"array of dtype {obj.dtype}")
        a = np.ascontiguousarray(obj)
        return ["array", a.dtype.str, list(a.shape), hashlib.sha256(a.tobytes()).hexdigest()]
    if isinstance(obj, (tuple, list)):
        return ["seq", [_canonical(v) for v in obj]]
    if isinstance(obj, dict):
        return ["dict", sorted([str(k), _canonical(v)] for k, v in obj.items())]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return ["dc", f"{type(obj).__module__}.{type(obj).__qualname__}",
                [[f.name, _canonical(getattr(obj, f.name))] for f in dataclasses.fields(obj) if f.compare]]
    if callable(obj) and _symform_function(obj):
        return ["fn", obj.__module__, obj.__qualname__]          # its code is in source_hash()
    raise _NotDescribable(type(obj).__name__)


def _symform_function(fn) -> bool:
    """A module-level function or class of symform (no closure, no lambda: what it computes is its source)."""
    mod, qual = getattr(fn, "__module__", None) or "", getattr(fn, "__qualname__", None) or ""
    return ((mod == "symform" or mod.startswith("symform.")) and bool(qual) and "<" not in qual
            and not getattr(fn, "__closure__", None))


def describe(*parts) -> str | None:
    """A text that determines a function built from ``parts`` (with this symform's code), or ``None``.

    ``parts``: what the function is built from - the formation's resolved inputs (topology,
    drones, gains, leader, disturbance, law options, ...) and the run's settings; numbers,
    strings, arrays, enums, tuples, dicts and dataclasses of those (the fields their equality
    compares: ``compare=False`` marks the caches, e.g. parsed text), and module-level functions
    of symform itself (the paper's law terms: named, their code is in :func:`source_hash`). ``None`` when a part is
    anything else - a user's Python function, a closure: then there is no index, and the
    function is built and hashed as always.
    """
    try:
        return json.dumps(_canonical(parts), separators=(",", ":"))
    except _NotDescribable:
        return None


_SOURCE_HASH: list = []


def source_hash() -> str | None:
    """SHA-256 of every ``.py`` file of the symform package (path and content), once per process.

    ``None`` when the sources cannot be read (then there is no index). Any change to symform's
    code - the graph it builds, the C it appends - changes it, so an index entry written by
    other code is never found.
    """
    if not _SOURCE_HASH:
        try:
            _SOURCE_HASH.append(tree_digest(Path(__file__).resolve().parent))
        except OSError:
            _SOURCE_HASH.append(None)
    return _SOURCE_HASH[0]


def tree_digest(folder: Path) -> str:
    """SHA-256 of the relative paths and the bytes of every ``.py`` file under ``folder`` (sorted).

    The one digest of symform's source: the compile-cache index (:func:`source_hash`) and the
    results cache (:func:`symform.cache.code_digest`) both key on it.
    """
    h = hashlib.sha256()
    for path in sorted(folder.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        h.update(path.relative_to(folder).as_posix().encode() + b"\0")
        h.update(path.read_bytes() + b"\0")
    return h.hexdigest()


def _index_key(index: str, flags) -> str | None:
    found, code = compiler(), source_hash()
    if found is None or code is None:
        return None
    h = hashlib.sha256()
    for part in ("symform-loop-index", code, found[1], " ".join(flags), ca.__version__, index):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()


def _index_path(folder: Path, ikey: str) -> Path:
    return folder / f"{INDEX_PREFIX}{ikey[:32]}.json"


def _write_index(index: str, flags, info: BuildInfo, name: str, sizes) -> None:
    """Record ``index -> library`` (best effort: a cache that cannot be written just has no index)."""
    ikey = _index_key(index, flags)
    if ikey is None:
        return
    from .fileio import write_text

    configured = cache_dir()
    folder = _FALLBACK.get(configured, configured)
    lib = folder / f"{info.key[:32]}.so"        # in this cache (the process may hold it from another one)
    if not lib.exists() or (not info.cached and info.library != lib) or check_entry(lib, info.key) is not None:
        return
    doc = {"format": "symform-cache-index", "index": ikey, "key": info.key, "library": lib.name,
           "name": name, "sizes": list(sizes)}
    try:
        write_text(_index_path(folder, ikey), json.dumps(doc) + "\n")
    except OSError:
        pass


def _read_index(path: Path, ikey: str) -> dict | None:
    try:
        doc = json.loads(path.read_text())
        ok = (doc.get("format") == "symform-cache-index" and doc.get("index") == ikey
              and isinstance(doc.get("key"), str) and isinstance(doc.get("name"), str)
              and doc.get("library") == f"{doc['key'][:32]}.so" and all(int(v) > 0 for v in doc["sizes"]))
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return doc if ok else None


def load_loop(index: str | None, *, flags=FLAGS, stop: int = -1) -> NativeLoop | None:
    """The :class:`NativeLoop` that :func:`compile_loop` recorded under ``index``, or ``None``.

    No symbolic build and no C generation: the index entry names the library and its key, and
    the library is loaded only after :func:`check_entry` finds its own build record naming
    that key, with the SHA-256 and size it had when built. An entry that fails any check is
    removed (``None``: the caller builds and compiles as usual, which writes it again).
    """
    if index is None or os.environ.get("SYMFORM_CACHE_INDEX", "1") == "0":
        return None
    ikey = _index_key(index, flags)
    if ikey is None:
        return None
    configured = cache_dir()
    folder = _FALLBACK.get(configured, configured)
    path = _index_path(folder, ikey)
    if not path.exists():
        return None
    t0 = time.perf_counter()
    doc = _read_index(path, ikey)
    lib = folder / doc["library"] if doc else None
    if doc is None or not -1 <= int(stop) < doc["sizes"][0] or check_entry(lib, doc["key"]) is not None:
        try:
            path.unlink()                               # stale or damaged: forget it, build as usual
        except OSError:
            pass
        return None
    with _LOCK:
        known = _MEMORY.get(doc["key"])
    if known is not None:
        fun, info = known
    else:
        try:
            fun = ca.external(doc["name"], str(lib))
        except RuntimeError:
            return None
        if fun.n_in() != 1 or [int(fun.nnz_out(k)) for k in range(fun.n_out())] != [int(v) for v in doc["sizes"]]:
            return None                                 # not the function the entry describes
        info = BuildInfo(doc["key"], lib, True, 0.0, 0.0, time.perf_counter() - t0, 0)
        with _LOCK:
            _MEMORY[doc["key"]] = (fun, info)
    return NativeLoop(fun, info, tuple(int(v) for v in doc["sizes"]), stop=stop)
