"""Serialized executables of the application's big programs: a warm process neither traces
nor lowers them.

JAX's persistent cache (:mod:`._cache`) keeps only the XLA compilation: every process still
traces the Python function to a jaxpr and lowers it to MLIR before it can look the program up,
and for the filter and smoother's nested scans that costs seconds on every run. Here the whole
compiled executable (``jax.experimental.serialize_executable``) is stored under a key computed
without tracing: the program's name, its static arguments, the tree structure, shapes and
dtypes of its arguments, the JAX/jaxlib versions, the device, ``XLA_FLAGS``, and a hash of
the source the program can depend on: the module that defines the jitted function and every
module of ``pdpas_jax`` / ``calibration`` it imports, directly or through others (import
statements read from the files, imports inside functions included), so an edit elsewhere (a
figure, the CLI, another method) keeps the program's entry; a function whose module is not
known hashes all the source. Old entries are not pruned. The stored executable is the one a
plain call would have compiled from the same lowering, so results are identical.

The entries live in ``executables/`` of the compilation cache's folder, are written
atomically, and are used only while the compilation cache is enabled (the ``pdpas`` command);
with the cache off, or for a library user who never enabled it, :func:`call` is the jitted
call. An entry that cannot be read, unpickled or loaded is deleted and compiled again (one
:class:`CacheWarning` per process).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import pickle
import re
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
_ahead: dict[str, threading.Thread] = {}  # key -> its background compilation or load (*_ahead)
_preloaded: dict[str, object] = {}  # key -> executable load_ahead loaded, not yet run by call
_used: dict[str, None] = {}  # entry file names call() ran in this process, in order (prefetch)
_source_hash: str | None = None
_module_hashes: dict[str, str] = {}
# Per module, computed once from its file's contents (kept with them: a cached value is
# used only while `_modules` holds the same contents object)
_imports: dict[str, tuple[bytes, set[str]]] = {}  # the package modules it imports
_file_digests: dict[str, tuple[bytes, bytes]] = {}  # SHA-256 of its file
_module_files: dict[str, tuple[Path, bytes]] | None = None
_kernels_ready = False
_counts = {"loaded": 0, "compiled": 0, "memory": 0, "ahead": 0}
#: wall seconds loading / compiling executables ("ahead": loads in background threads,
#: "wait": a caller's waits for them)
_seconds = {"load": 0.0, "compile": 0.0, "ahead": 0.0, "wait": 0.0}
#: CPU seconds of the same (the process, all threads; "ahead": the loading threads' own)
_cpu = {"load": 0.0, "compile": 0.0, "ahead": 0.0}
_per_program: dict[str, list] = {}  # name -> [loads, load s, compilations, compile s]


def source_hash() -> str:
    """SHA-256 of every ``.py`` file of the packages whose code the programs trace."""
    global _source_hash
    if _source_hash is None:
        h = hashlib.sha256()
        root = _root()
        for path, text in sorted(_modules().values()):
            h.update(str(path.relative_to(root)).encode())
            h.update(text)
        _source_hash = h.hexdigest()
    return _source_hash


def _root() -> Path:
    return Path(__file__).resolve().parents[2]


# ``import a.b, c`` and ``from .x import (y, z)`` statements, anywhere in a file (imports inside
# functions too), matched with a regular expression: ``ast`` would cost a warm process ~0.1 s
# per program, this costs milliseconds (the same modules as ``ast`` on every file, checked).
_IMPORT = re.compile(
    r"^[ \t]*(?:from[ \t]+(\.*)([\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#;]+)"
    r"|import[ \t]+([^\n#;]+))",
    re.MULTILINE,
)


def _import_statements(text: str) -> list[tuple[str, str, str, str]]:
    """``_IMPORT``'s groups of every import statement of ``text`` (what ``findall`` gives, 3x
    faster: the pattern is tried only at the starts of lines that contain "import", not at
    every character)."""
    found, last = [], -1
    i = text.find("import")
    while i >= 0:
        start = text.rfind("\n", 0, i) + 1
        if start != last:
            last = start
            m = _IMPORT.match(text, start)
            if m:
                found.append(tuple(g or "" for g in m.groups()))
        i = text.find("import", i + 6)
    return found


def _modules() -> dict[str, tuple[Path, bytes]]:
    """Every module of the packages: name -> (file, contents), read once per process."""
    global _module_files
    if _module_files is None:
        root = _root()
        files = {}
        for pkg in _PACKAGES:
            for path in sorted((root / pkg).rglob("*.py")):
                parts = path.relative_to(root).with_suffix("").parts
                name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
                files[name] = (path, path.read_bytes())
        _module_files = files
    return _module_files


def _imported_modules(name: str) -> set[str]:
    """The modules of the packages that module ``name`` imports (parsed once per process)."""
    return _of_file(_imports, name, lambda text: _parse_imports(name))


def _of_file(cache: dict, name: str, compute):
    """``compute(contents)`` of module ``name``'s file, once per contents."""
    text = _modules()[name][1]
    hit = cache.get(name)
    if hit is None or hit[0] is not text:
        hit = cache[name] = (text, compute(text))
    return hit[1]


def _parse_imports(name: str) -> set[str]:
    modules = _modules()
    path, text = modules[name]
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()
    for dots, module, names, plain in _import_statements(text.decode("utf-8")):
        if plain:
            found.update(a.split()[0] for a in plain.split(",") if a.strip())
            continue
        if dots:
            parts = package.split(".")
            base = ".".join(parts[: len(parts) - len(dots) + 1])
            base = f"{base}.{module}" if module else base
        else:
            base = module
        found.add(base)
        # ``from .pkg import module``: a name may be a module of its own
        for a in names.strip("()").split(","):
            if a.split():
                found.add(f"{base}.{a.split()[0]}")
    return found & modules.keys()


def module_source_hash(module: str) -> str:
    """SHA-256 of ``module``'s file and of every package module it imports, transitively (of
    their names and files' digests: each file is parsed and hashed once per process, however
    many programs' closures hold it: ~10 ms -> under 1 ms per further program module)."""
    if module not in _module_hashes:
        modules = _modules()
        seen: set[str] = set()
        todo = [module]
        while todo:
            name = todo.pop()
            if name in seen or name not in modules:
                continue
            seen.add(name)
            todo.extend(_imported_modules(name))
        h = hashlib.sha256()
        for name in sorted(seen):
            h.update(name.encode())
            h.update(_of_file(_file_digests, name, lambda text: hashlib.sha256(text).digest()))
        _module_hashes[module] = h.hexdigest()
    return _module_hashes[module]


def program_source_hash(jitted) -> str:
    """The source hash of the program ``jitted``: its function's module closure
    (:func:`module_source_hash`), or all of the packages' source (:func:`source_hash`)."""
    fn = getattr(jitted, "__wrapped__", jitted)
    module = getattr(fn, "__module__", None)
    if not isinstance(module, str) or module not in _modules():
        return source_hash()
    return module_source_hash(module)


def _describe(x) -> str:
    if isinstance(x, (jax.Array, np.ndarray, np.generic)):
        weak = getattr(x, "weak_type", False)
        return f"{x.dtype}{list(x.shape)}{'w' if weak else ''}"
    # Python scalars are weakly typed arguments of the program
    return f"py:{type(x).__name__}"


def program_key(name: str, args: tuple, static: dict, jitted=None) -> str:
    """The entry's key: everything the compiled program depends on, computed without tracing
    (the source part from ``jitted``'s module, :func:`program_source_hash`; all the source
    when ``jitted`` is not given)."""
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
        source_hash() if jitted is None else program_source_hash(jitted),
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
    entry = pickle.loads(path.read_bytes())
    payload, in_tree, out_tree = entry[:3]
    # The devices the program was compiled for, by id (entries before they were stored: the
    # first device). Without them JAX loads it onto every device of the process, and a process
    # with several CPU devices (a campaign's, ``request_cpu_devices``) then fails to run a
    # one-device program ("Expected args ... to have 2 shards, got: [1]").
    ids = entry[3] if len(entry) > 3 else [jax.devices()[0].id]
    by_id = {d.id: d for d in jax.devices()}
    devices = [by_id[i] for i in ids]
    return se.deserialize_and_load(payload, in_tree, out_tree, execution_devices=devices)


def _store(path: Path, compiled) -> None:
    from jax.experimental import serialize_executable as se

    payload, in_tree, out_tree = se.serialize(compiled)
    try:
        ids = [d.id for d in compiled.runtime_executable().local_devices()]
    except AttributeError:  # a JAX without these accessors: the first device (one-device)
        ids = [jax.devices()[0].id]
    path.parent.mkdir(parents=True, exist_ok=True)
    _atomic_write(path, pickle.dumps((payload, in_tree, out_tree, ids), protocol=5))


_bypass = {"depth": 0, "saved": None}  # nested / concurrent bypasses (a background compile)


@contextlib.contextmanager
def _persistent_cache_bypassed():
    """Compile without JAX's persistent cache (its private switch; JAX decides once per process
    whether the cache is used, so the public config flag cannot turn it off for one call).
    Counted: with a background compilation (:func:`compile_ahead`) running, the first to enter
    saves the switch and the last to leave restores it."""
    try:
        from jax._src import compilation_cache as cc

        with cc._cache_initialized_mutex:
            if _bypass["depth"] == 0:
                _bypass["saved"] = (cc._cache_checked, cc._cache_used)
            _bypass["depth"] += 1
            cc._cache_checked, cc._cache_used = True, False
    except (ImportError, AttributeError):
        yield
        return
    try:
        yield
    finally:
        with cc._cache_initialized_mutex:
            _bypass["depth"] -= 1
            if _bypass["depth"] == 0:
                cc._cache_checked, cc._cache_used = _bypass["saved"]


def call(name: str, jitted, *args, **static):
    """``jitted(*args, **static)``, from a stored executable when there is one.

    Args:
        name: the program's name (part of the key; one name per Python function).
        jitted: the ``jax.jit`` of the function, with ``static`` as its static arguments.
        args: the dynamic arguments (pytrees of arrays), positional.
        static: the static keyword arguments (hashable, with a stable ``repr``).
    """
    folder = _folder()
    for seen in _recorders:
        seen.setdefault(name, (jitted, args, static))
    if folder is None:
        return jitted(*args, **static)
    key = program_key(name, args, static, jitted)
    with _lock:
        ahead = _ahead.pop(key, None)
    if ahead is not None:  # compiled or loaded in the background for these shapes: wait
        _wait(ahead)
    path = folder / f"{name}-{key}{_SUFFIX}"
    with _lock:
        compiled = _loaded.get(key)
        _used.setdefault(path.name, None)
    if compiled is not None:
        _counts["memory"] += 1
        return compiled(*args)
    with _lock:
        compiled = _preloaded.pop(key, None)  # loaded by load_ahead, not yet run
    if compiled is not None or path.exists():
        try:
            if compiled is None:
                compiled = _timed_load(name, path)
            out = jax.block_until_ready(compiled(*args))  # errors surface here, not later
            _counts["loaded"] += 1
        except Exception as e:  # truncated, corrupt or foreign entry: compile instead
            why = type(e).__name__ + (f": {str(e).splitlines()[0][:160]}" if str(e) else "")
            _report("executable", f"cannot load {path.name} ({why}); compiling")
            path.unlink(missing_ok=True)
        else:
            with _lock:
                _loaded[key] = compiled
            return out
    return _compile_and_store(name, key, path, jitted, args, static)(*args)


def compiled(name: str, jitted, *args, **static):
    """The executable of ``jitted`` for ``args``' shapes and ``static`` (what ``jitted.lower(
    *args, **static).compile()`` gives), from a stored entry when there is one, else compiled
    and stored: for a caller that runs one program many times and times the runs itself (the
    Euler re-fits of ``pdpas refit``). Call it with the dynamic arguments only. Unlike
    :func:`call`, a loaded entry is not run here; the caller's first run is its check."""
    folder = _folder()
    if folder is None:
        return jitted.lower(*args, **static).compile()
    key = program_key(name, args, static, jitted)
    with _lock:
        ahead = _ahead.pop(key, None)
    if ahead is not None:
        _wait(ahead)
    path = folder / f"{name}-{key}{_SUFFIX}"
    with _lock:
        exe = _loaded.get(key) or _preloaded.pop(key, None)
        _used.setdefault(path.name, None)
    if exe is None and path.exists():
        try:
            exe = _timed_load(name, path)
            _counts["loaded"] += 1
        except Exception as e:
            _report("executable", f"cannot load {path.name} ({type(e).__name__}); compiling")
            path.unlink(missing_ok=True)
    if exe is None:
        return _compile_and_store(name, key, path, jitted, args, static)
    with _lock:
        _loaded[key] = exe
    return exe


def _wait(ahead) -> None:
    """Wait for a background compilation or load; the wait is the caller's loading time."""
    t0 = time.perf_counter()
    ahead.join()
    with _lock:
        # a background compilation's wall time is tallied as it runs (``_compile_and_store``)
        if not getattr(ahead, "compiles", False):
            _seconds["wait"] += time.perf_counter() - t0
        _counts["ahead"] += 1


def _timed_load(name: str, path: Path, background: bool = False):
    """``_load(path)``, tallied. A background load (:func:`load_ahead`) is kept out of
    :func:`executable_seconds`, which callers subtract from their own step's time: it ran
    beside them (its thread's CPU time in ``_cpu["ahead"]``; the wait, if any, is theirs)."""
    clock = time.thread_time if background else time.process_time
    t0, c0 = time.perf_counter(), clock()
    compiled = _load(path)
    seconds, cpu = time.perf_counter() - t0, clock() - c0
    if background:
        with _lock:
            _seconds["ahead"] += seconds
            _cpu["ahead"] += cpu
            entry = _per_program.setdefault(name, [0, 0.0, 0, 0.0])
            entry[0] += 1
            entry[1] += seconds
    else:
        _tally(name, 0, seconds, cpu)
    return compiled


#: a compiler option at its default value (fast math is off in XLA unless asked for): it
#: changes JAX's in-process compilation key, not the code (`_compile_and_store`)
_FRESH = {"xla_cpu_enable_fast_math": False}


def _compile_and_store(name: str, key: str, path: Path, jitted, args, static):
    # Compiled afresh, not taken from the persistent compilation cache: an XLA:CPU executable
    # that was itself loaded from a serialized entry does not serialize completely (loading
    # it again fails with "Function ... not found"). This costs one full compilation after
    # an edit of the package, which a new set of entries needs anyway. `_FRESH` makes it
    # afresh in this process too: without a compiler option of its own, ``.compile()``
    # returns the executable the process already holds for the program, which JAX loaded
    # from its persistent cache where the program ran before without the runner (a library
    # call before ``pdpas_jax.app.main`` in one process, with another process having filled
    # the cache: two test files side by side stored such an entry, and the next process to
    # load it failed).
    t0, c0 = time.perf_counter(), time.process_time()
    with _persistent_cache_bypassed():
        compiled = jitted.lower(*args, **static).compile(compiler_options=_FRESH)
    _tally(name, 2, time.perf_counter() - t0, time.process_time() - c0)
    _counts["compiled"] += 1
    try:
        _store(path, compiled)
    except (OSError, ValueError, NotImplementedError, pickle.PicklingError) as e:
        _report("executable-store", f"cannot store {path.name} ({e}); not saved")
    with _lock:
        _loaded[key] = compiled
    return compiled


def compile_ahead(name: str, jitted, *args, **static) -> bool:
    """Start compiling the program of :func:`call` for ``args``' shapes in a background
    thread, when no stored executable exists yet (a first run): the later :func:`call` with
    arguments of the same key waits for it instead of compiling. ``args`` may be any values
    of the right shapes and dtypes (only their shapes are traced). XLA compiles on the other
    core while the caller goes on (tracing holds the GIL, the compilation does not); a key
    that does not match the later call costs the wasted compilation, never a wrong result.

    Returns:
        Whether a compilation was started (False: cache off, already stored or loaded).
    """
    return _ahead_start(name, jitted, args, static, stored=False)


def load_ahead(name: str, jitted, *args, **static) -> bool:
    """Start loading the stored executable of :func:`call`'s program for ``args``' shapes in a
    background thread (a warm run): the later :func:`call` with arguments of the same key
    waits for it, then runs it (the first run checks it, as a load in :func:`call` does: an
    entry that fails is deleted and compiled). Deserializing releases the GIL for most of its
    time, so a big program's load (the filter's ~0.4 s) overlaps the caller's work. ``args``
    as in :func:`compile_ahead`; a key that does not match costs the wasted load.

    Returns:
        Whether a load was started (False: cache off, nothing stored, or already loaded).
    """
    return _ahead_start(name, jitted, args, static, stored=True)


def _ahead_start(name: str, jitted, args: tuple, static: dict, stored: bool) -> bool:
    folder = _folder()
    if folder is None:
        return False
    key = program_key(name, args, static, jitted)
    path = folder / f"{name}-{key}{_SUFFIX}"
    with _lock:
        if key in _loaded or key in _ahead or key in _preloaded or path.exists() != stored:
            return False

        def compile_it():
            try:
                _compile_and_store(name, key, path, jitted, args, static)
            except Exception:  # the later call compiles it (and raises what is wrong)
                pass

        def load_it():
            try:
                compiled = _timed_load(name, path, background=True)
            except Exception:  # the later call loads it again and reports the failure
                return
            with _lock:
                _preloaded[key] = compiled

        thread = threading.Thread(
            target=load_it if stored else compile_it, name=f"pdpas-ahead-{name}", daemon=True
        )
        thread.compiles = not stored
        _ahead[key] = thread
    thread.start()
    return True


_prefetched = [0]  # executables this process's prefetch calls queued


def prefetched() -> int:
    """How many executables :func:`prefetch` queued in this process (0: none, no manifest):
    where it queued the last run's programs, guessing a program's arguments ahead of time
    (:func:`load_ahead`) is work done twice."""
    return _prefetched[0]


class _QueuedLoad(threading.Event):
    """A key's place in :func:`prefetch`'s queue: ``join`` (what :func:`call` does with an
    ahead thread) waits until the queue's thread has loaded it, or failed to."""

    def join(self) -> None:
        self.wait()


def _manifest_path(folder: Path, tag: str) -> Path:
    digest = hashlib.sha256(tag.encode()).hexdigest()[:32]
    return folder / "manifests" / f"{digest}.json"


def prefetch(tag: str) -> int:
    """Start loading, in one background thread and in their order, the stored executables that
    the last run with this ``tag`` ran (:func:`write_manifest`), before anything asks for them.

    A warm command spends most of its time loading executables (``pdpas process --compare``:
    ~2.5 s of 5); their keys need the arguments' shapes, known only step by step, but a tag
    (the command, its options and the input files' sizes) names the same programs as last
    time. Each :func:`call` whose key is queued waits for its load and runs it (checked on
    that first run, as a load in :func:`call` is); a queued program nothing asks for costs
    its load on the other core, never a result. A missing or unreadable manifest prefetches
    nothing.

    Returns:
        The number of executables queued.
    """
    folder = _folder()
    if folder is None:
        return 0
    try:
        names = json.loads(_manifest_path(folder, tag).read_text())["entries"]
    except (OSError, ValueError, KeyError, TypeError):
        return 0
    queue = []
    with _lock:
        for fname in names:
            if not (isinstance(fname, str) and fname.endswith(_SUFFIX)):
                continue
            name, _, key = fname[: -len(_SUFFIX)].rpartition("-")
            path = folder / fname
            if not name or key in _loaded or key in _ahead or key in _preloaded:
                continue
            if not path.exists():
                continue
            waiter = _QueuedLoad()
            _ahead[key] = waiter
            queue.append((name, key, path, waiter))
    if not queue:
        return 0
    _prefetched[0] += len(queue)

    def work():
        for name, key, path, waiter in queue:
            try:
                compiled = _timed_load(name, path, background=True)
            except Exception:  # the call loads it again and reports the failure
                pass
            else:
                with _lock:
                    _preloaded[key] = compiled
            finally:
                waiter.set()

    threading.Thread(target=work, name="pdpas-prefetch", daemon=True).start()
    return len(queue)


def write_manifest(tag: str) -> None:
    """Store the names of the executables this process ran, in order, under ``tag`` (for the
    next run's :func:`prefetch`); written only when they changed. Errors are ignored (it is a
    hint: a run without it loads each program when asked, as before)."""
    folder = _folder()
    with _lock:
        entries = list(_used)
    if folder is None or not entries:
        return
    path = _manifest_path(folder, tag)
    body = json.dumps({"tag": tag, "entries": entries}, indent=0)
    try:
        if path.exists() and path.read_text() == body:
            return
        path.parent.mkdir(parents=True, exist_ok=True)
        _atomic_write(path, body.encode())
    except OSError:
        pass


def drop_tag(command: str, drop_dir, options) -> str | None:
    """The tag under which a command on a drop folder remembers its executables
    (:func:`remembered`): the command, the options that choose its programs (``repr``-able),
    and the name and size of each file of the folder (the inputs' row counts set the programs'
    shapes; a drop of other sizes, or an edited one, gets its own tag). None: no folder."""
    try:
        files = sorted((e.name, e.stat().st_size) for e in os.scandir(drop_dir) if e.is_file())
    except OSError:
        return None
    return repr((command, options, files))


_recorders: list[dict] = []


@contextlib.contextmanager
def recorded_programs():
    """``with recorded_programs() as seen:`` every program :func:`call` is asked to run in the
    block, first call per name: ``seen[name] = (jitted, args, static)`` (benchmarks of the
    programs' compilation, ``experiments/bench_compile.py``)."""
    seen: dict = {}
    with _lock:
        _recorders.append(seen)
    try:
        yield seen
    finally:
        with _lock:
            _recorders.remove(seen)


@contextlib.contextmanager
def remembered(tag: str | None):
    """:func:`prefetch` what the last run with ``tag`` ran; on leaving without an error,
    :func:`write_manifest` what this one ran. ``tag`` None: neither."""
    if tag is not None:
        prefetch(tag)
    yield
    if tag is not None:
        write_manifest(tag)


def _tally(name: str, slot: int, seconds: float, cpu: float) -> None:
    _seconds["load" if slot == 0 else "compile"] += seconds
    _cpu["load" if slot == 0 else "compile"] += cpu
    entry = _per_program.setdefault(name, [0, 0.0, 0, 0.0])
    entry[slot] += 1
    entry[slot + 1] += seconds


def executable_timing() -> dict:
    """This process's ``{name: [loads, load s, compilations, compile s]}`` (wall seconds)."""
    return {k: list(v) for k, v in _per_program.items()}


def executable_counts() -> dict:
    """This process's ``{"loaded", "compiled", "memory", "ahead"}`` calls through :func:`call`
    (``ahead``: calls that found their program compiled by :func:`compile_ahead`)."""
    return dict(_counts)


def executable_seconds(cpu: bool = False) -> float:
    """Wall seconds (``cpu``: CPU seconds) this process spent loading stored executables and
    compiling new ones (a one-time cost per program and process, not a cost of the call).

    Wall: the loads and compilations of the calling threads and their waits for background
    ones (:func:`load_ahead`, :func:`prefetch`, :func:`compile_ahead`); CPU: those of every
    thread, the background loads' included (they run during the caller's steps)."""
    if cpu:
        return _cpu["load"] + _cpu["compile"] + _cpu["ahead"]
    return _seconds["load"] + _seconds["compile"] + _seconds["wait"]


__all__ = [
    "CacheWarning",
    "call",
    "compile_ahead",
    "compiled",
    "drop_tag",
    "load_ahead",
    "prefetch",
    "prefetched",
    "recorded_programs",
    "remembered",
    "write_manifest",
    "executable_counts",
    "executable_seconds",
    "executable_timing",
    "module_source_hash",
    "program_key",
    "program_source_hash",
    "source_hash",
]
