"""Figure workers (`pdpas_jax.app._figure_workers`): a drop's figures drawn in forked processes
are the same files as drawn here; a worker that fails, stalls or dies leaves its figures to
the main process (a warning where it had claimed some; no figure lost); forking is refused
once JAX has started; the variable's bad values are named.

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
    import json, os, sys, time, warnings
    from pathlib import Path
    out, mode = Path(sys.argv[1]), sys.argv[2]
    from pdpas_jax.app import _figure_workers as fw, _figures as F
    parent = os.getpid()
    if mode in ("raises", "stalls"):
        real = F._JOBS["uncertainty"]
        def uncertainty(*args):  # in a worker, for the test's drop (not its warm-up)
            if os.getpid() != parent and str(out) in str(args[-1]):
                if mode == "stalls":
                    time.sleep(60.0)
                raise RuntimeError("drawn in a worker")
            return real(*args)
        F._JOBS["uncertainty"] = uncertainty
    if mode == "ok":
        # Sharing, not the straggler policy ("stalls"), is checked here: on a loaded machine
        # the niced worker, still drawing the figure it claimed after this process had drawn
        # the rest, was ended as a straggler and its figure drawn here (10 of 10 here, a
        # warning). At nice 0, with time to finish, it answers.
        fw.WORKER_NICE, fw.STRAGGLER_WAIT_S = 0, 60.0
    workers = fw.start(1)
    assert workers is not None and len(workers) == 1 and fw.active() is workers
    assert fw.start(1) is None  # one set of workers per process
    pid = workers._workers[0][0].pid
    if mode == "killed":
        workers._workers[0][0].kill()
        workers._workers[0][0].join()
    if mode == "lost":  # the claims' lock held by a process that never releases it
        fw.LOCK_TIMEOUT_S = 0.5
        workers._claims.lock.acquire()
    best, other, errors, events = F._synthetic_drop()
    sols = {"paper": other, "best": best}
    jobs = F.figure_jobs(out / "workers", sols, None, events, errors)

    def meanwhile():  # until the worker has claimed a figure (not when it was killed)
        t0 = time.perf_counter()
        while mode not in ("killed", "lost") and time.perf_counter() - t0 < 240.0:
            if workers._claims.owned(1, len(jobs)):
                break
            time.sleep(0.01)
        return 42

    here = []
    real_run = F.run_claimed
    def run(batch, claim):  # what this process draws itself
        def claimed():
            i = claim()
            if i is not None and os.getpid() == parent:
                here.append(i)
            return i
        return real_run(batch, claimed)
    F.run_claimed = run
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        paths, value = workers.draw(jobs, meanwhile)
    seconds = time.perf_counter() - t0
    F.run_claimed = real_run
    fw.stop()
    assert fw.active() is None
    reference = F.write_figures(out / "here", sols, None, events, errors)
    print(json.dumps({
        "paths": [str(p) for p in paths if p is not None],
        "here": [str(p) for p in reference],
        "value": value,
        "drawn_here": len(set(here)),
        "seconds": seconds,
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
        capture_output=True, text=True, env=env, timeout=420, cwd=tmp_path,
    )  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads(p.stdout.strip().splitlines()[-1])


pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork: Linux only")


def _same_files(tmp_path: Path, r: dict) -> list[str]:
    names = [Path(p).name for p in r["paths"]]
    assert names == [Path(p).name for p in r["here"]]  # the same figures, in reading order
    assert len(names) == 10 and "uncertainty_paper.png" in names
    for name in names:
        a = (tmp_path / "workers" / name).read_bytes()
        assert a[:8] == b"\x89PNG\r\n\x1a\n"
        assert a == (tmp_path / "here" / name).read_bytes(), name
    return names


def test_worker_figures_are_the_files_drawn_here(tmp_path):
    r = _draw(tmp_path, "ok")
    names = _same_files(tmp_path, r)
    assert r["value"] == 42  # meanwhile's value comes back
    # the work was shared: this process drew some figures, the worker the others
    assert 0 < r["drawn_here"] < len(names)
    assert r["warnings"] == []
    assert not r["worker_alive"]  # stop() ended it


def test_a_dead_worker_leaves_every_figure_here(tmp_path):
    r = _draw(tmp_path, "killed")
    names = _same_files(tmp_path, r)
    assert r["drawn_here"] == len(names)  # it claimed none: nothing to warn about
    assert r["warnings"] == []


def test_a_lost_claim_table_leaves_every_figure_here(tmp_path):
    r = _draw(tmp_path, "lost")
    names = _same_files(tmp_path, r)
    assert r["drawn_here"] == len(names)
    assert len(r["warnings"]) == 1 and "claim table was lost" in r["warnings"][0]
    assert not r["worker_alive"]


@pytest.mark.parametrize("mode", ["raises", "stalls"])
def test_a_failed_or_stalled_worker_leaves_its_figures_here(tmp_path, mode):
    r = _draw(tmp_path, mode)
    _same_files(tmp_path, r)
    assert len(r["warnings"]) == 1 and "figures are drawn here" in r["warnings"][0]
    if mode == "raises":
        assert "figure worker failed" in r["warnings"][0]
        assert "drawn in a worker" in r["warnings"][0]
    else:  # ended after the straggler wait, not after its 60 s figure: slow, not failed
        assert "figure worker was too slow (still drawing" in r["warnings"][0]
        assert r["seconds"] < 20.0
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
