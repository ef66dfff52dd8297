"""Stored executables (pdpas_jax.app._executables): a second process runs the program without
tracing it, with the same result; a corrupt entry is reported once, deleted and recompiled."""

import json
import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# A scan (the kind of program whose tracing costs a warm process seconds) and a LAPACK call
# through call().
SCRIPT = """
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from pdpas_jax.app import enable_compilation_cache
from pdpas_jax.app._cache import cache_statistics
from pdpas_jax.app import _executables

enable_compilation_cache(sys.argv[1])

def walk(x0, steps, *, scale):
    def body(x, s):
        x = jnp.sin(x) * scale + s
        return x, x
    last, xs = jax.lax.scan(body, x0, steps)
    # an LU solve (a LAPACK custom call): a process that only loads the stored program must
    # bind jaxlib's LAPACK kernels first (it segfaulted in lapack_dgetrf otherwise)
    a = jnp.eye(3) * 2.0 + jnp.outer(xs[:3], xs[:3])
    return last + jnp.linalg.solve(a, xs[:3]).sum(), xs

walk_jit = jax.jit(walk, static_argnames=("scale",))
steps = jnp.linspace(0.0, 1.0, 257)
started = None
if sys.argv[2:] in (["plain-only"], ["plain-first"]):  # the program run without the runner
    walk_jit(jnp.float64(0.3), steps, scale=0.5)
    if sys.argv[2:] == ["plain-only"]:
        print(json.dumps({}))
        sys.exit(0)
if sys.argv[2:] == ["ahead"]:  # compiled in the background from stand-ins of the same shapes
    started = _executables.compile_ahead("walk", walk_jit, jnp.float64(0.0), steps * 0, scale=0.5)
if sys.argv[2:] == ["load"]:  # a stored program loaded in the background (a warm run)
    started = _executables.load_ahead("walk", walk_jit, jnp.float64(0.0), steps * 0, scale=0.5)
if sys.argv[2:] == ["prefetch"]:  # what the last run with this tag ran, loaded in the background
    started = _executables.prefetch("walk-tag")
last, xs = _executables.call("walk", walk_jit, jnp.float64(0.3), steps, scale=0.5)
again = _executables.call("walk", walk_jit, jnp.float64(0.3), steps, scale=0.5)
if sys.argv[2:] == ["prefetch"]:
    _executables.write_manifest("walk-tag")
traces = cache_statistics().per_trace.get("walk", [0])[0]
plain = walk_jit(jnp.float64(0.3), steps, scale=0.5)
print(json.dumps({
    "last": float(last), "sum": float(xs.sum()), "again": float(again[0]),
    "plain_equal": bool((plain[1] == xs).all()),
    "walk_traces": traces, "started": started,
    "counts": _executables.executable_counts(),
}))
"""


def run(root: Path, *extra: str, xla_flags: str | None = None) -> tuple[dict, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PDPAS_CACHE_DIR", "XLA_FLAGS")}
    env["PYTHONPATH"] = str(REPO)
    if xla_flags is not None:
        env["XLA_FLAGS"] = xla_flags
    p = subprocess.run(
        [sys.executable, "-c", SCRIPT, str(root), *extra],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1]), p.stderr


def test_second_process_loads_without_tracing_and_corruption_recompiles(tmp_path):
    root = tmp_path / "cache"
    first, err = run(root)
    assert "CacheWarning" not in err
    assert first["counts"] == {"loaded": 0, "compiled": 1, "memory": 1, "ahead": 0}
    assert first["plain_equal"] and first["again"] == first["last"]
    entries = sorted(root.glob("*/executables/walk-*-exe"))
    assert len(entries) == 1

    second, err = run(root)
    assert "CacheWarning" not in err
    assert second["counts"] == {"loaded": 1, "compiled": 0, "memory": 1, "ahead": 0}
    assert first["walk_traces"] == 1
    assert second["walk_traces"] == 0  # the stored program runs without being traced
    assert second["last"] == first["last"] and second["sum"] == first["sum"]
    assert second["plain_equal"]

    entries[0].write_bytes(entries[0].read_bytes()[:100])  # truncated
    third, err = run(root)
    assert err.count("CacheWarning") == 1 and "cannot load" in err
    assert third["counts"] == {"loaded": 0, "compiled": 1, "memory": 1, "ahead": 0}
    assert third["last"] == first["last"] and third["sum"] == first["sum"]

    fourth, err = run(root)  # repaired
    assert "CacheWarning" not in err and fourth["counts"]["loaded"] == 1


def test_stored_program_loads_in_a_process_with_two_cpu_devices(tmp_path):
    # a campaign's process has one CPU device per core (request_cpu_devices): the stored
    # one-device program is loaded onto the device it was compiled for, not onto all of them
    # (it failed with "Expected args ... to have 2 shards, got: [1]" and was compiled again)
    flags = "--xla_force_host_platform_device_count=2"
    first, _ = run(tmp_path / "cache", xla_flags=flags)
    second, err = run(tmp_path / "cache", xla_flags=flags)
    assert "CacheWarning" not in err
    assert second["counts"] == {"loaded": 1, "compiled": 0, "memory": 1, "ahead": 0}
    assert second["last"] == first["last"] and second["plain_equal"]


def test_program_compiled_ahead_is_the_one_the_call_runs(tmp_path):
    # compile_ahead (a first run's background compilation) from stand-in values of the same
    # shapes: the call waits for it, compiles nothing itself, and gives the plain result
    first, err = run(tmp_path / "cache", "ahead")
    assert "CacheWarning" not in err
    assert first["counts"] == {"loaded": 0, "compiled": 1, "memory": 2, "ahead": 1}
    assert first["started"] and first["walk_traces"] == 1 and first["plain_equal"]
    assert first["again"] == first["last"]


def test_program_loaded_ahead_is_run_by_the_call_and_a_bad_entry_recompiles(tmp_path):
    # load_ahead (a warm run's background load): nothing to load on a first run; on a warm
    # one the call waits for the load, runs it (traced nothing) with the plain result; a
    # truncated entry fails in the background, and the call reports it once and compiles
    root = tmp_path / "cache"
    first, _ = run(root, "load")
    assert first["started"] is False
    assert first["counts"] == {"loaded": 0, "compiled": 1, "memory": 1, "ahead": 0}
    second, err = run(root, "load")
    assert "CacheWarning" not in err
    assert second["started"] is True and second["walk_traces"] == 0
    assert second["counts"] == {"loaded": 1, "compiled": 0, "memory": 1, "ahead": 1}
    assert second["last"] == first["last"] and second["plain_equal"]
    (entry,) = root.glob("*/executables/walk-*-exe")
    entry.write_bytes(entry.read_bytes()[:100])
    third, err = run(root, "load")
    assert third["started"] is True
    assert err.count("CacheWarning") == 1 and "cannot load" in err
    assert third["counts"] == {"loaded": 0, "compiled": 1, "memory": 1, "ahead": 1}
    assert third["last"] == first["last"] and third["plain_equal"]


def test_prefetch_loads_what_the_last_run_of_the_tag_ran(tmp_path):
    # prefetch: nothing on a first run (no manifest; the run writes one); on the next the
    # program is queued, loaded in the background and run by the call (traced nothing); an
    # unreadable manifest, or one naming an entry that is gone, prefetches nothing
    root = tmp_path / "cache"
    first, _ = run(root, "prefetch")
    assert first["started"] == 0
    assert first["counts"] == {"loaded": 0, "compiled": 1, "memory": 1, "ahead": 0}
    (manifest,) = root.glob("*/executables/manifests/*.json")
    (entry,) = root.glob("*/executables/walk-*-exe")
    assert json.loads(manifest.read_text())["entries"] == [entry.name]
    second, err = run(root, "prefetch")
    assert "CacheWarning" not in err
    assert second["started"] == 1 and second["walk_traces"] == 0
    assert second["counts"] == {"loaded": 1, "compiled": 0, "memory": 1, "ahead": 1}
    assert second["last"] == first["last"] and second["plain_equal"]
    manifest.write_text("{not json")
    third, err = run(root, "prefetch")
    assert third["started"] == 0 and "CacheWarning" not in err
    assert third["counts"] == {"loaded": 1, "compiled": 0, "memory": 1, "ahead": 0}
    assert json.loads(manifest.read_text())["entries"] == [entry.name]  # written again
    entry.unlink()
    fourth, _ = run(root, "prefetch")
    assert fourth["started"] == 0
    assert fourth["counts"] == {"loaded": 0, "compiled": 1, "memory": 1, "ahead": 0}
    assert fourth["last"] == first["last"]


def test_key_depends_only_on_the_programs_source_closure(monkeypatch):
    # a program's entry is keyed by its module and the package modules it imports (inside
    # functions too, relative or absolute, multi-line): an edit elsewhere keeps the entry
    from pdpas_jax.app import _executables as ex

    def files(edits: dict) -> dict:
        base = {
            "pdpas_jax": ("pdpas_jax/__init__.py", b"from ._core import rot\n"),
            "pdpas_jax._core": ("pdpas_jax/_core/__init__.py", b""),
            "pdpas_jax._core.rot": ("pdpas_jax/_core/rot.py", b"import numpy as np\n"),
            "pdpas_jax.app": ("pdpas_jax/app/__init__.py", b""),
            "pdpas_jax.app._prog": (
                "pdpas_jax/app/_prog.py",
                b"import jax\nfrom .. import _core\n\ndef f():\n    from ._util import (\n"
                b"        helper,\n    )\n",
            ),
            "pdpas_jax.app._util": ("pdpas_jax/app/_util.py", b"import pdpas_jax.app._deep\n"),
            "pdpas_jax.app._deep": ("pdpas_jax/app/_deep.py", b"X = 1\n"),
            "pdpas_jax.app._figures": ("pdpas_jax/app/_figures.py", b"Y = 2\n"),
        }
        base.update(edits)
        return {k: (Path(p), t) for k, (p, t) in base.items()}

    def key(edits: dict) -> str:
        monkeypatch.setattr(ex, "_module_files", files(edits))
        monkeypatch.setattr(ex, "_module_hashes", {})
        return ex.module_source_hash("pdpas_jax.app._prog")

    k0 = key({})
    assert key({"pdpas_jax.app._figures": ("pdpas_jax/app/_figures.py", b"Y = 3\n")}) == k0
    assert key({"pdpas_jax.app._deep": ("pdpas_jax/app/_deep.py", b"X = 2\n")}) != k0
    assert key({"pdpas_jax._core.rot": ("pdpas_jax/_core/rot.py", b"Z = 0\n")}) != k0


def test_recorded_programs_sees_each_programs_first_call():
    import jax
    import jax.numpy as jnp

    from pdpas_jax.app import recorded_programs
    from pdpas_jax.app._executables import call

    double = jax.jit(lambda x, *, k: x * k, static_argnames=("k",))
    with recorded_programs() as seen:
        call("double", double, jnp.arange(3.0), k=2)
        call("double", double, jnp.arange(5.0), k=3)
    call("double", double, jnp.arange(4.0), k=4)  # outside the block: not recorded
    (jitted, args, static), = seen.values()
    assert list(seen) == ["double"] and jitted is double
    assert args[0].shape == (3,) and static == {"k": 2}


def test_entry_stored_after_a_plain_run_from_jaxs_cache_loads(tmp_path):
    """A process that ran the program without the runner got JAX's executable from JAX's own
    persistent cache (filled by another process); the entry it then stores must be compiled
    afresh: an executable loaded from a serialized entry serializes incompletely, and the next
    process failed to run it ("Function ... not found")."""
    root = tmp_path / "cache"
    assert run(root, "plain-only")[0] == {}  # JAX's persistent cache filled, no stored entry
    second, err = run(root, "plain-first")
    assert "CacheWarning" not in err
    assert second["counts"]["compiled"] == 1 and second["counts"]["loaded"] == 0
    third, err = run(root)
    assert "CacheWarning" not in err, err
    assert third["counts"]["loaded"] == 1 and third["counts"]["compiled"] == 0
    assert third["last"] == second["last"]


def test_import_statements_are_the_patterns_matches_on_every_module():
    # the line-start scan (_import_statements) finds what findall of the pattern finds
    from pdpas_jax.app import _executables as ex

    texts = [t.decode() for _, t in ex._modules().values()]
    texts.append("from .a import (\n    important,\n    b)\nimport x.y, z  # c\n  import w\n")
    for text in texts:
        assert ex._import_statements(text) == ex._IMPORT.findall(text)
    assert len(ex._import_statements(texts[-1])) == 3
