"""The persistent compilation cache of the application: compiled XLA programs kept between runs.

A fresh ``pdpas`` process otherwise spends nearly all of its time compiling the same programs
again. JAX's own persistent cache stores every compiled executable on disk under a key of the
program, its shapes, the devices and the JAX/jaxlib versions, so a second run on data of a seen
shape loads them instead (it still traces and lowers the Python functions: that part is not
cached; :mod:`._executables` stores the biggest programs whole, so that they are not traced
either). See https://docs.jax.dev/en/latest/persistent_compilation_cache.html.

Where: ``$PDPAS_CACHE_DIR`` if set (``off``, ``0``, ``none`` or ``false`` disable the cache),
else ``$XDG_CACHE_HOME/pdpas-jax``, else ``~/.cache/pdpas-jax``; inside it one folder per
JAX/jaxlib version and machine (``jax-0.10.2-jaxlib-0.10.2-x86_64``), so a cache written by
another JAX is never read (it is left in place for that JAX).

It is set up only at entry points: :func:`enable_compilation_cache` (called by the ``pdpas``
command, opt-in for library users); importing the package changes no JAX setting.

A broken cache never stops a run. A folder that cannot be created, read or written, or one
whose marker names another JAX, disables the cache for the process with one
:class:`CacheWarning`; an entry that cannot be read or does not decompress (a truncated or
corrupted file) is reported once per process, deleted and recompiled. Entries are written to a
temporary file and renamed into place, so concurrent runs never read half-written entries.
"""

import atexit
import json
import os
import platform
import tempfile
import threading
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import jax

ENV_VAR = "PDPAS_CACHE_DIR"
STATS_ENV_VAR = "PDPAS_COMPILE_STATS"  # a file to write cache_statistics() to at exit
_OFF = {"off", "0", "none", "false", "no", ""}
_MARKER = "pdpas-cache.json"
_SUFFIX = "-cache"


class CacheWarning(UserWarning):
    """The compilation cache was bypassed (unusable folder, corrupt entry): the run goes on,
    compiling what it could not load."""


@dataclass
class CacheStatistics:
    """Counts of this process's compilations, from ``jax.monitoring`` events.

    Attributes:
        requests: compilations that consulted the persistent cache.
        hits: of those, executables loaded from the cache.
        corrupt: entries found unreadable or corrupt (deleted, then recompiled).
        compile_s: seconds of XLA backend compilation (or cache loading), all programs.
        trace_s: seconds spent tracing Python functions to jaxprs (never cached).
        lower_s: seconds spent lowering jaxprs to MLIR modules (never cached).
        programs: number of backend compilations (cache hits included).
        traces: number of functions traced to jaxprs.
        per_program: ``{module name: [compilations, seconds]}``.
        per_trace: ``{function name: [traces, seconds]}`` (a count above 1 is a retrace:
            another shape, dtype or static argument).
        per_lower: ``{module name: [lowerings, seconds]}``.
    """

    requests: int = 0
    hits: int = 0
    corrupt: int = 0
    compile_s: float = 0.0
    trace_s: float = 0.0
    lower_s: float = 0.0
    programs: int = 0
    traces: int = 0
    per_program: dict = field(default_factory=dict)
    per_trace: dict = field(default_factory=dict)
    per_lower: dict = field(default_factory=dict)


_state_lock = threading.Lock()
_enabled_dir: Path | None = None
_reported: set[str] = set()
_stats = CacheStatistics()
_listening = False


def _report(kind: str, message: str) -> None:
    """Warn once per process and kind."""
    with _state_lock:
        if kind in _reported:
            return
        _reported.add(kind)
    warnings.warn(f"compilation cache: {message}", CacheWarning, stacklevel=3)


def version_tag() -> str:
    """The folder name keying the cache by JAX, jaxlib and machine architecture."""
    import jaxlib

    return f"jax-{jax.__version__}-jaxlib-{jaxlib.__version__}-{platform.machine() or 'cpu'}"


def cache_root(environ: dict | None = None) -> Path | None:
    """The cache's root folder from the environment, or ``None`` when disabled.

    ``PDPAS_CACHE_DIR`` (a path, or ``off``) wins over ``XDG_CACHE_HOME/pdpas-jax`` and
    ``~/.cache/pdpas-jax``.
    """
    env = os.environ if environ is None else environ
    if ENV_VAR in env:
        value = env[ENV_VAR].strip()
        if value.lower() in _OFF:
            return None
        return Path(value).expanduser()
    xdg = env.get("XDG_CACHE_HOME", "").strip()
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "pdpas-jax"


def _marker_content() -> dict:
    import jaxlib

    return {
        "written_by": "pdpas-jax",
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "machine": platform.machine(),
    }


def _check_folder(path: Path) -> str | None:
    """Create the folder and prove it readable and writable; the problem, or ``None``."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        marker = path / _MARKER
        expected = _marker_content()
        if marker.exists():
            try:
                found = json.loads(marker.read_text())
            except (ValueError, UnicodeDecodeError):
                found = None
            if found != expected:
                return (
                    f"{path} was written by another JAX or tool ({marker} says {found!r}, "
                    f"this is {expected!r})"
                )
        fd, probe = tempfile.mkstemp(prefix=".probe-", dir=path)
        try:
            os.write(fd, b"pdpas")
            os.close(fd)
            if Path(probe).read_bytes() != b"pdpas":
                return f"{path} does not read back what was written"
            os.listdir(path)
        finally:
            Path(probe).unlink(missing_ok=True)
        if not marker.exists():
            _atomic_write(marker, json.dumps(expected).encode())
    except OSError as e:
        return f"{path} is not usable ({type(e).__name__}: {e})"
    return None


def _atomic_write(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _decompresses(value: bytes) -> bool:
    """Whether an entry decompresses (zlib's Adler-32 or zstd's frame checks catch truncated
    and corrupted files before XLA tries to deserialize them)."""
    from jax._src import compilation_cache as cc

    try:
        cc.decompress_executable(value)
    except Exception:  # zlib.error, zstd errors: any failure means a broken entry
        return False
    return True


def _make_checked_cache(path: Path):
    """A JAX ``CacheInterface`` on ``path`` that checks entries before handing them to XLA and
    writes atomically. ``None`` when this JAX lacks the private interface."""
    try:
        from jax._src.compilation_cache_interface import CacheInterface
    except ImportError:
        return None

    class CheckedFileCache(CacheInterface):
        def __init__(self, root: Path):
            self._path = root

        def get(self, key: str) -> bytes | None:
            entry = self._path / f"{key}{_SUFFIX}"
            try:
                value = entry.read_bytes()
            except FileNotFoundError:
                return None
            except OSError as e:
                _count_corrupt()
                _report("unreadable-entry", f"cannot read {entry} ({e}); compiling instead")
                return None
            if not _decompresses(value):
                _count_corrupt()
                _report(
                    "corrupt-entry",
                    f"corrupt entry {entry.name} in {self._path} (deleted and recompiled; "
                    "further corrupt entries are repaired silently)",
                )
                try:
                    entry.unlink()
                except OSError:
                    pass
                return None
            return value

        def put(self, key: str, value: bytes) -> None:
            try:
                _atomic_write(self._path / f"{key}{_SUFFIX}", value)
            except OSError as e:
                _report("write", f"cannot write to {self._path} ({e}); entries not saved")

        def clear(self) -> None:
            for p in self._path.glob(f"*{_SUFFIX}"):
                p.unlink(missing_ok=True)

    return CheckedFileCache(path)


def _count_corrupt() -> None:
    with _state_lock:
        _stats.corrupt += 1


def _install(path: Path) -> bool:
    """Point JAX's persistent cache at ``path`` with the checked file cache."""
    jax.config.update("jax_enable_compilation_cache", True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    # Cache every program: the many small ones add up to most of a short run's compile time.
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    checked = _make_checked_cache(path)
    if checked is None:
        return True  # JAX's own file cache (it warns per unreadable entry)
    try:
        from jax._src import compilation_cache as cc

        with cc._cache_initialized_mutex:
            cc._cache = checked
            cc._cache_initialized = True
            cc._cache_checked = False  # re-evaluated on the next compilation
    except (ImportError, AttributeError):
        pass  # private API moved: JAX's own cache on the same folder still works
    return True


def _listen() -> None:
    global _listening
    if _listening:
        return
    _listening = True

    def on_event(event: str, **kwargs) -> None:
        with _state_lock:
            if event == "/jax/compilation_cache/compile_requests_use_cache":
                _stats.requests += 1
            elif event == "/jax/compilation_cache/cache_hits":
                _stats.hits += 1

    def on_duration(event: str, duration: float, **kwargs) -> None:
        with _state_lock:
            if event == "/jax/core/compile/backend_compile_duration":
                _stats.compile_s += duration
                _stats.programs += 1
                name = str(kwargs.get("fun_name", "?"))
                entry = _stats.per_program.setdefault(name, [0, 0.0])
                entry[0] += 1
                entry[1] += duration
            elif event == "/jax/core/compile/jaxpr_trace_duration":
                _stats.trace_s += duration
                _stats.traces += 1
                name = str(kwargs.get("fun_name", "?"))
                entry = _stats.per_trace.setdefault(name, [0, 0.0])
                entry[0] += 1
                entry[1] += duration
            elif event == "/jax/core/compile/jaxpr_to_mlir_module_duration":
                _stats.lower_s += duration
                name = str(kwargs.get("fun_name", "?"))
                entry = _stats.per_lower.setdefault(name, [0, 0.0])
                entry[0] += 1
                entry[1] += duration

    jax.monitoring.register_event_listener(on_event)
    jax.monitoring.register_event_duration_secs_listener(on_duration)
    if os.environ.get(STATS_ENV_VAR):  # for benchmarks: the counts, as JSON, at exit
        atexit.register(_dump_statistics, Path(os.environ[STATS_ENV_VAR]))


def _dump_statistics(path: Path) -> None:
    from ._executables import executable_counts, executable_timing

    try:
        stats = asdict(cache_statistics())
        stats["executables"] = executable_counts()  # whole programs loaded without tracing
        stats["per_executable"] = executable_timing()  # [loads, s, compilations, s] per name
        path.write_text(json.dumps(stats, indent=1))
    except OSError:
        pass


def cache_statistics() -> CacheStatistics:
    """A copy of this process's compilation counts (complete once the cache was enabled, or
    :func:`track_compilations` called, before the first compilation)."""
    with _state_lock:
        return CacheStatistics(
            _stats.requests,
            _stats.hits,
            _stats.corrupt,
            _stats.compile_s,
            _stats.trace_s,
            _stats.lower_s,
            _stats.programs,
            _stats.traces,
            {k: list(v) for k, v in _stats.per_program.items()},
            {k: list(v) for k, v in _stats.per_trace.items()},
            {k: list(v) for k, v in _stats.per_lower.items()},
        )


def track_compilations() -> None:
    """Start counting compilations (:func:`cache_statistics`) without enabling the cache."""
    _listen()


def cache_folder() -> Path | None:
    """The folder :func:`enable_compilation_cache` put the cache in (``None``: not enabled)."""
    return _enabled_dir


def enable_compilation_cache(path: str | os.PathLike | None = None) -> Path | None:
    """Turn on JAX's persistent compilation cache for this process (an entry point's call).

    Args:
        path: the cache's root folder; ``None`` reads the environment (``PDPAS_CACHE_DIR``,
            ``XDG_CACHE_HOME``; see the module docstring). Entries go into a subfolder named by
            :func:`version_tag`.

    Returns:
        The folder in use, or ``None`` when the cache is disabled (``PDPAS_CACHE_DIR=off``) or
        unusable (then one :class:`CacheWarning` says why and the run compiles as usual).
        Calling it again returns the folder already in use.
    """
    global _enabled_dir
    _listen()
    if _enabled_dir is not None:
        return _enabled_dir
    root = Path(path).expanduser() if path is not None else cache_root()
    if root is None:
        return None
    folder = root / version_tag()
    problem = _check_folder(folder)
    if problem is not None:
        _report("folder", f"{problem}; running without it")
        return None
    _install(folder)
    _enabled_dir = folder
    return folder


__all__ = [
    "CacheStatistics",
    "CacheWarning",
    "cache_folder",
    "cache_root",
    "cache_statistics",
    "enable_compilation_cache",
    "track_compilations",
    "version_tag",
]
