"""Figure workers (`pdpas_jax.app._figure_workers`): a drop's figures drawn in forked processes
are the same files as drawn here; a worker that fails or dies leaves its figures to the main
process (a warning, no figure lost); forking is refused once JAX has started; the variable's
bad values are named.

The forking runs in a fresh interpreter (this test process has started JAX long ago, so
`start` forks nothing here: which is itself checked)."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from pdpas_jax.app import _figure_workers

REPO = Path(__file__).resolve().parents[1]

# Draws the synthetic drop's figures (`_figures._synthetic_drop`, two methods) in OUT/here
# without workers, then in OUT/workers with them (MODE: "ok", "killed": the worker is killed
# before the figures are sent, "raises": each figure a worker draws raises), and prints the
# result as JSON.
_SCRIPT = textwrap.dedent(
    """
    import json, os, sys, warnings
    from pathlib import Path
    out, mode = Path(sys.argv[1]), sys.argv[2]
    from pdpas_jax.app import _figure_workers as fw, _figures as F
    parent = os.getpid()
    if mode == "raises":
        real = F._JOBS["uncertainty"]
        def uncertainty(*args):
            if os.getpid() != parent:
                raise RuntimeError("drawn in a worker")
            return real(*args)
        F._JOBS["uncertainty"] = uncertainty
    workers = fw.start(1)
    assert workers is not None and len(workers) == 1 and fw.active() is workers
    assert fw.start(1) is None  # one set of workers per process
    pid = workers._workers[0][0].pid
    if mode == "killed":
        workers._workers[0][0].kill()
        workers._workers[0][0].join()
    best, other, errors, events = F._synthetic_drop()
    sols = {"paper": other, "best": best}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        jobs = F.figure_jobs(out / "workers", sols, None, events, errors)
        shares = {}
        real_run = F.run_figure_jobs
        def run(batch):  # what this process draws itself
            shares["here"] = [str(args[-1] if name != "euler" else args[2]) for name, args in batch]
            return real_run(batch)
        F.run_figure_jobs = run
        paths, value = workers.draw(jobs, lambda: 42)
        F.run_figure_jobs = real_run
    fw.stop()
    assert fw.active() is None
    here = F.write_figures(out / "here", sols, None, events, errors)
    print(json.dumps({
        "paths": [str(p) for p in paths if p is not None],
        "here": [str(p) for p in here],
        "value": value,
        "drawn_here": shares.get("here", []),
        "warnings": [str(w.message) for w in caught if w.category is RuntimeWarning],
        "worker_alive": os.path.exists(f"/proc/{pid}") and
            open(f"/proc/{pid}/stat").read().split()[2] not in ("Z", "X"),
    }))
    """
)


def _draw(tmp_path: Path, mode: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(REPO), "PDPAS_CACHE_DIR": "off"}
    p = subprocess.run(
        [sys.executable, "-c", _SCRIPT, str(tmp_path), mode],
        capture_output=True, text=True, env=env, timeout=300, cwd=tmp_path,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork: Linux only")


def test_worker_figures_are_the_files_drawn_here(tmp_path):
    r = _draw(tmp_path, "ok")
    names = [Path(p).name for p in r["paths"]]
    assert names == [Path(p).name for p in r["here"]]  # the same figures, in reading order
    assert len(names) == 10 and "uncertainty_paper.png" in names
    for name in names:
        a = (tmp_path / "workers" / name).read_bytes()
        assert a[:8] == b"\x89PNG\r\n\x1a\n"
        assert a == (tmp_path / "here" / name).read_bytes(), name
    assert r["value"] == 42  # meanwhile's value comes back
    # the work was shared: this process drew some figures, the worker the others
    assert 0 < len(r["drawn_here"]) < len(names)
    assert r["warnings"] == []
    assert not r["worker_alive"]  # stop() ended it


@pytest.mark.parametrize("mode", ["killed", "raises"])
def test_a_failed_worker_leaves_its_figures_here(tmp_path, mode):
    r = _draw(tmp_path, mode)
    names = [Path(p).name for p in r["paths"]]
    assert names == [Path(p).name for p in r["here"]] and len(names) == 10
    for name in names:
        assert (tmp_path / "workers" / name).read_bytes() == (tmp_path / "here" / name).read_bytes()
    assert len(r["warnings"]) == 1 and "figure worker failed" in r["warnings"][0]
    if mode == "raises":
        assert "drawn in a worker" in r["warnings"][0]
    assert not r["worker_alive"]


def test_no_fork_once_jax_has_started():
    import jax.numpy as jnp

    jnp.zeros(1).block_until_ready()  # a backend is up in this process
    assert _figure_workers.start(1) is None and _figure_workers.active() is None


@pytest.mark.parametrize("value", ["x", "-1", "1.5"])
def test_bad_worker_count_is_named(monkeypatch, value):
    monkeypatch.setenv("PDPAS_FIGURE_WORKERS", value)
    with pytest.raises(ValueError, match="PDPAS_FIGURE_WORKERS"):
        _figure_workers.default_count()


def test_worker_count_from_the_variable(monkeypatch):
    monkeypatch.setenv("PDPAS_FIGURE_WORKERS", "0")
    assert _figure_workers.default_count() == 0
    monkeypatch.setenv("PDPAS_FIGURE_WORKERS", "3")
    assert _figure_workers.default_count() == 3
    monkeypatch.delenv("PDPAS_FIGURE_WORKERS")
    cores = len(os.sched_getaffinity(0))
    assert _figure_workers.default_count() == (1 if cores >= 2 else 0)
