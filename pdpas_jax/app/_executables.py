"""Serialized executables of the application's big programs: a warm process neither traces
nor lowers them.

JAX's persistent cache (:mod:`._cache`) keeps only the XLA compilation: every process still
traces the Python function to a jaxpr and lowers it to MLIR before it can look the program up,
and for the filter and smoother's nested scans that costs seconds on every run. Here the whole
compiled executable (``jax.experimental.serialize_executable``) is stored under a key computed
without tracing: the program's name, its static arguments, the tree structure, shapes and
dtypes of its arguments, the JAX/jaxlib versions, the device, ``XLA_FLAGS``, and a hash of
the package's source (any edit to ``pdpas_jax`` or ``calibration`` starts a new set of
entries; old ones are not pruned). The stored executable is the one a plain call would have
compiled from the same lowering, so results are identical.

The entries live in ``executables/`` of the compilation cache's folder, are written
atomically, and are used only while the compilation cache is enabled (the ``pdpas`` command);
with the cache off, or for a library user who never enabled it, :func:`call` is the jitted
call. An entry that cannot be read, unpickled or loaded is deleted and compiled again (one
:class:`CacheWarning` per process).
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import pickle
import threading
import time
from pathlib import Path

import jax
import numpy as np

from ._cache import CacheWarning, _atomic_write, _report, cache_folder

_PACKAGES = ("pdpas_jax", "calibration")
_SUFFIX = "-exe"

_lock = threading.Lock()
_loaded: dict[str, object] = {}  # key -> jax.stages.Compiled (this process)
_source_hash: str | None = None
_kernels_ready = False
_counts = {"loaded": 0, "compiled": 0, "memory": 0}
_seconds = {"load": 0.0, "compile": 0.0}  # wall seconds loading / compiling executables


def source_hash() -> str:
    """SHA-256 of every ``.py`` file of the packages whose code the programs trace."""
    global _source_hash
    if _source_hash is None:
        h = hashlib.sha256()
        root = Path(__file__).resolve().parents[2]
        for pkg in _PACKAGES:
            for path in sorted((root / pkg).rglob("*.py")):
                h.update(str(path.relative_to(root)).encode())
                h.update(path.read_bytes())
        _source_hash = h.hexdigest()
    return _source_hash


def _describe(x) -> str:
    if isinstance(x, (jax.Array, np.ndarray, np.generic)):
        weak = getattr(x, "weak_type", False)
        return f"{x.dtype}{list(x.shape)}{'w' if weak else ''}"
    # Python scalars are weakly typed arguments of the program
    return f"py:{type(x).__name__}"


def program_key(name: str, args: tuple, static: dict) -> str:
    """The entry's key: everything the compiled program depends on, computed without tracing."""
    leaves, tree = jax.tree.flatten(args)
    import jaxlib

    parts = [
        name,
        repr(sorted(static.items())),
        str(tree),
        ";".join(_describe(x) for x in leaves),
        jax.__version__,
        jaxlib.__version__,
        str(jax.config.jax_enable_x64),
        jax.devices()[0].platform,
        str(jax.devices()[0].device_kind),
        str(len(jax.devices())),
        os.environ.get("XLA_FLAGS", ""),
        source_hash(),
    ]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:40]


def _folder() -> Path | None:
    base = cache_folder()
    return None if base is None else base / "executables"


def _prepare_kernels() -> None:
    """Set up jaxlib's LAPACK kernels before a stored executable runs.

    jaxlib binds its LAPACK custom calls (``lapack_dgetrf_ffi``, ``potrf``, ...) to SciPy's
    LAPACK lazily, when a program using them is *lowered*. A process that only loads stored
    executables lowers nothing, and the first LU or Cholesky call then jumps through a null
    pointer (a segfault of XLA:CPU, seen with the rigging fit's Levenberg-Marquardt loop).
    Binding them is idempotent and costs one SciPy LAPACK import (~0.2 s) once per process.
    """
    global _kernels_ready
    if _kernels_ready:
        return
    try:
        from jax._src.lax import linalg

        linalg.initialize_lapack()
    except (ImportError, AttributeError):  # private API moved: lowering binds them anyway
        pass
    _kernels_ready = True


def _load(path: Path):
    from jax.experimental import serialize_executable as se

    _prepare_kernels()
    payload, in_tree, out_tree = pickle.loads(path.read_bytes())
    return se.deserialize_and_load(payload, in_tree, out_tree)


def _store(path: Path, compiled) -> None:
    from jax.experimental import serialize_executable as se

    payload, in_tree, out_tree = se.serialize(compiled)
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, pickle.dumps((payload, in_tree, out_tree), protocol=5))


@contextlib.contextmanager
def _persistent_cache_bypassed():
    """Compile without JAX's persistent cache (its private switch; JAX decides once per process
    whether the cache is used, so the public config flag cannot turn it off for one call)."""
    try:
        from jax._src import compilation_cache as cc

        with cc._cache_initialized_mutex:
            saved = (cc._cache_checked, cc._cache_used)
            cc._cache_checked, cc._cache_used = True, False
    except (ImportError, AttributeError):
        yield
        return
    try:
        yield
    finally:
        with cc._cache_initialized_mutex:
            cc._cache_checked, cc._cache_used = saved


def call(name: str, jitted, *args, **static):
    """``jitted(*args, **static)``, from a stored executable when there is one.

    Args:
        name: the program's name (part of the key; one name per Python function).
        jitted: the ``jax.jit`` of the function, with ``static`` as its static arguments.
        args: the dynamic arguments (pytrees of arrays), positional.
        static: the static keyword arguments (hashable, with a stable ``repr``).
    """
    folder = _folder()
    if folder is None:
        return jitted(*args, **static)
    key = program_key(name, args, static)
    with _lock:
        compiled = _loaded.get(key)
    if compiled is not None:
        _counts["memory"] += 1
        return compiled(*args)
    path = folder / f"{name}-{key}{_SUFFIX}"
    if path.exists():
        try:
            t0 = time.perf_counter()
            compiled = _load(path)
            _seconds["load"] += time.perf_counter() - t0
            out = jax.block_until_ready(compiled(*args))  # errors surface here, not later
            _counts["loaded"] += 1
        except Exception as e:  # truncated, corrupt or foreign entry: compile instead
            _report("executable", f"cannot load {path.name} ({type(e).__name__}); compiling")
            path.unlink(missing_ok=True)
            compiled = None
        else:
            with _lock:
                _loaded[key] = compiled
            return out
    # Compiled afresh, not taken from the persistent compilation cache: an XLA:CPU executable
    # that was itself loaded from a serialized entry does not serialize completely (loading
    # it again fails with "Function ... not found"). This costs one full compilation after
    # an edit of the package, which a new set of entries needs anyway.
    t0 = time.perf_counter()
    with _persistent_cache_bypassed():
        compiled = jitted.lower(*args, **static).compile()
    _seconds["compile"] += time.perf_counter() - t0
    _counts["compiled"] += 1
    try:
        _store(path, compiled)
    except (OSError, ValueError, NotImplementedError, pickle.PicklingError) as e:
        _report("executable-store", f"cannot store {path.name} ({e}); not saved")
    with _lock:
        _loaded[key] = compiled
    return compiled(*args)


def executable_counts() -> dict:
    """This process's ``{"loaded", "compiled", "memory"}`` calls through :func:`call`."""
    return dict(_counts)


def executable_seconds() -> float:
    """Wall seconds this process spent loading stored executables and compiling new ones
    (a one-time cost per program and process, not a cost of the call)."""
    return _seconds["load"] + _seconds["compile"]


__all__ = [
    "CacheWarning",
    "call",
    "executable_counts",
    "executable_seconds",
    "program_key",
    "source_hash",
]
