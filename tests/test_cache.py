"""The persistent compilation cache (pdpas_jax.app._cache): hits across processes, and a
corrupt, unusable or foreign cache reported once and bypassed, never a crash."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from pdpas_jax.app._cache import cache_root

REPO = Path(__file__).resolve().parents[1]

# Two tiny programs in a fresh process; prints the result and the cache statistics as JSON.
SCRIPT = """
import json, sys, warnings
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
from pdpas_jax.app import enable_compilation_cache
from pdpas_jax.app._cache import cache_statistics
import pdpas_jax  # importing changes no JAX setting:
before = [jax.config.jax_compilation_cache_dir,
          jax.config.jax_persistent_cache_min_compile_time_secs]
folder = enable_compilation_cache(sys.argv[1] if len(sys.argv) > 1 else None)
x = jnp.arange(5.0)
a = jax.jit(lambda x: jnp.sin(x) * 2.0 + 1.0)(x)
b = jax.jit(lambda x: jnp.cumsum(x**2))(x)
s = cache_statistics()
print(json.dumps({"before": before, "folder": None if folder is None else str(folder),
                  "a": float(a.sum()), "b": float(b[-1]), "requests": s.requests, "hits": s.hits,
                  "corrupt": s.corrupt, "programs": s.programs}))
"""


def run(*args: str, env: dict | None = None) -> tuple[dict, str]:
    full_env = {k: v for k, v in os.environ.items() if k != "PDPAS_CACHE_DIR"}
    full_env.update(PYTHONPATH=str(REPO), **(env or {}))
    p = subprocess.run(
        [sys.executable, "-c", SCRIPT, *args],
        capture_output=True,
        text=True,
        env=full_env,
        timeout=120,
    )
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1]), p.stderr


EXPECTED_A = float(sum(__import__("math").sin(i) * 2.0 + 1.0 for i in range(5)))


def entries(root: Path) -> list[Path]:
    return sorted(root.glob("*/*-cache"))


def test_second_process_loads_from_cache_and_corruption_is_survived(tmp_path):
    root = tmp_path / "cache"
    first, err = run(str(root))
    assert "CacheWarning" not in err
    folder = Path(first["folder"])
    assert folder.parent == root and folder.name.startswith("jax-")
    assert first["hits"] == 0 and first["requests"] >= 2
    assert abs(first["a"] - EXPECTED_A) < 1e-12 and first["b"] == 30.0
    files = entries(root)
    assert len(files) >= 2  # both programs written, however small

    second, err = run(str(root))
    assert "CacheWarning" not in err
    assert second["hits"] == second["requests"] >= 2  # nothing compiled again
    assert second["a"] == first["a"] and second["b"] == first["b"]

    # Corrupt every entry: one truncated, the others overwritten with garbage.
    files[0].write_bytes(files[0].read_bytes()[:20])
    for f in files[1:]:
        f.write_bytes(os.urandom(f.stat().st_size))
    third, err = run(str(root))
    assert third["a"] == first["a"] and third["b"] == first["b"]
    assert third["hits"] == 0 and third["corrupt"] >= 2
    assert err.count("CacheWarning") == 1, err  # reported once, not per entry
    assert "corrupt entry" in err

    fourth, err = run(str(root))  # repaired: loaded again, silently
    assert "CacheWarning" not in err
    assert fourth["hits"] == fourth["requests"] >= 2


def test_unusable_folder_warns_once_and_runs_without_cache(tmp_path):
    not_a_dir = tmp_path / "file"
    not_a_dir.write_text("x")
    out, err = run(str(not_a_dir))
    assert out["folder"] is None and out["hits"] == 0
    assert abs(out["a"] - EXPECTED_A) < 1e-12
    assert err.count("CacheWarning") == 1 and "not usable" in err


@pytest.mark.skipif(
    not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root reads any folder"
)
def test_unreadable_folder_warns_and_runs(tmp_path):
    root = tmp_path / "cache"
    root.mkdir()
    root.chmod(0)
    try:
        out, err = run(str(root))
    finally:
        root.chmod(0o700)
    assert out["folder"] is None and err.count("CacheWarning") == 1


def test_foreign_cache_is_bypassed_and_environment_moves_it(tmp_path):
    root = tmp_path / "moved"
    first, _ = run(env={"PDPAS_CACHE_DIR": str(root)})
    assert first["before"] == [None, 1.0]  # import alone set nothing
    folder = Path(first["folder"])
    assert folder.parent == root
    marker = folder / "pdpas-cache.json"
    marker.write_text(json.dumps({"written_by": "pdpas-jax", "jax": "0.0.1"}))
    out, err = run(str(root))
    assert out["folder"] is None and out["hits"] == 0
    assert abs(out["a"] - EXPECTED_A) < 1e-12
    assert err.count("CacheWarning") == 1 and "another JAX" in err


def test_off_disables_the_cache(monkeypatch):
    from pdpas_jax.app import _cache, enable_compilation_cache

    monkeypatch.setattr(_cache, "_enabled_dir", None)  # as in a new process (conftest enabled it)
    monkeypatch.setenv("PDPAS_CACHE_DIR", "off")
    assert enable_compilation_cache() is None


def test_cache_root_resolution():
    assert cache_root({"PDPAS_CACHE_DIR": "OFF"}) is None
    assert cache_root({"PDPAS_CACHE_DIR": "/x/y"}) == Path("/x/y")
    assert cache_root({"XDG_CACHE_HOME": "/xdg"}) == Path("/xdg/pdpas-jax")
    assert cache_root({}) == Path.home() / ".cache" / "pdpas-jax"
