"""Interrupted runs: a ``pdpas campaign`` killed (SIGINT, SIGTERM, SIGKILL) at several points of
writing leaves OUT with the previous complete outputs, or, when killed while publishing, with
what the next run completes; never a partial drop folder; temporary entries are removed.

The run is the real ``campaign_command`` (names, staging, report, publishing) in a subprocess,
with the processing replaced by a stand-in that writes small tagged files (the numbers are
tested elsewhere; here only what reaches the disk matters). The ``PDPAS_TEST_PAUSE`` hook stops
the writer at a named point; the test then sends the signal.
"""

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DROPS = ["d1", "d2", "d3"]

DRIVER = r'''
import json, sys
from argparse import Namespace
from pathlib import Path
import pdpas_jax.app._campaign as C
import pdpas_jax.app._campaign_report as R
from pdpas_jax._data.io import pause_point

out, tag, *drops = sys.argv[1:]

def process(part, *, names, **kw):
    return C.CampaignResult({names.claim(Path(f).name): tag for f in part}, {}, {"fake": 0.0})

def write_outputs(res, folder, primary, log, crs=None):
    folder.mkdir(parents=True, exist_ok=True)
    for k in range(3):
        (folder / f"f{k}.txt").write_text(res)
        if k == 1:
            pause_point("drop-half-written")
    (folder / "summary.json").write_text(json.dumps({"tag": res}))
    return folder / "report.html"

def table(result, method="best"):
    return REAL_TABLE(C.CampaignResult({}, {n: tag for n in result.results}))

REAL_TABLE = R.campaign_table
# the names campaign_command calls (imported into _campaign at its top)
C.process_campaign, C.write_outputs, C.campaign_table = process, write_outputs, table
C.check_memory = lambda *a, **k: None
sys.exit(C.campaign_command(Namespace(out=out, drops=drops, batch_size=2, repair=False)))
'''


def start(out: Path, tag: str, pause: str | None = None, pause_s: float = 120.0, marker=None):
    # The stand-in writer lives in this driver: the outputs are written in-process (a spawned
    # output worker would import the real writer; that path: test_campaign's worker tests).
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu", PDPAS_OUTPUT_WORKERS="0")
    env.pop("PDPAS_TEST_PAUSE", None)
    if pause:
        env.update(PDPAS_TEST_PAUSE=pause, PDPAS_TEST_PAUSE_S=str(pause_s))
        env["PDPAS_TEST_PAUSE_FILE"] = str(marker)
    return subprocess.Popen(
        [sys.executable, "-c", DRIVER, str(out), tag, *DROPS],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for(marker: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while not marker.exists():
        if proc.poll() is not None:
            raise AssertionError(f"run ended before the pause: {proc.communicate()}")
        if time.monotonic() - t0 > timeout:
            proc.kill()
            raise AssertionError("the run did not reach the pause point")
        time.sleep(0.05)


def tags(out: Path) -> dict[str, set[str]]:
    """Per drop folder in OUT, the set of tags in its files (one tag = one complete run)."""
    found = {}
    for d in DROPS:
        folder = out / d
        if folder.exists():
            files = sorted(p.name for p in folder.iterdir())
            assert files == ["f0.txt", "f1.txt", "f2.txt", "summary.json"], (d, files)
            found[d] = {(folder / f).read_text() for f in ("f0.txt", "f1.txt", "f2.txt")}
    return found


def temporaries(out: Path) -> list[str]:
    return [p.name for p in out.iterdir() if p.name.startswith(".pdpas-")]


@pytest.fixture(scope="module")
def previous(tmp_path_factory):
    """OUT after one complete run tagged 'old'."""
    out = tmp_path_factory.mktemp("prev") / "out"
    proc = start(out, "old")
    assert proc.wait(timeout=300) == 0, proc.communicate()
    assert tags(out) == {d: {"old"} for d in DROPS}
    return out


def _recover(out: Path) -> None:
    """What the next run on OUT does first (in this process: no processing needed)."""
    from pdpas_jax.app._paths import OutputSet

    with OutputSet(out, "next"):
        pass


CASES = [
    # point, signal, what OUT shows right after, after the next run
    ("drop-half-written", signal.SIGINT, "old", "old"),
    ("drop-half-written", signal.SIGTERM, "old", "old"),
    ("drop-half-written", signal.SIGKILL, "old", "old"),
    ("before-publish", signal.SIGKILL, "old", "old"),
    ("publish-mid", signal.SIGTERM, "new", "new"),  # signals wait for the publish to end
    ("publish-mid", signal.SIGKILL, "per-folder", "new"),  # the next run rolls forward
    ("swap-aside", signal.SIGKILL, "per-folder", "new"),
]


@pytest.mark.parametrize("point, sig, right_after, after_next", CASES)
def test_killed_run_leaves_previous_or_complete_outputs(
    previous, tmp_path, point, sig, right_after, after_next
):
    out = tmp_path / "out"
    shutil.copytree(previous, out)
    marker = tmp_path / "paused"
    pause_s = 3.0 if sig == signal.SIGTERM and point == "publish-mid" else 120.0
    proc = start(out, "new", pause=point, pause_s=pause_s, marker=marker)
    wait_for(marker, proc)
    proc.send_signal(sig)
    code = proc.wait(timeout=120)
    err = proc.stderr.read()
    assert "Traceback" not in err or sig == signal.SIGINT, err
    assert code != 0
    got = tags(out)
    if right_after in ("old", "new"):
        assert got == {d: {right_after} for d in DROPS}, got
        if sig != signal.SIGKILL:
            assert temporaries(out) == []  # removed by the run itself
            assert (out / "campaign.csv").read_text().count(right_after) == len(DROPS)
    else:  # killed while moving entries: every folder present is one run's, whole
        assert all(len(v) == 1 for v in got.values()), got
    _recover(out)
    assert tags(out) == {d: {after_next} for d in DROPS}
    assert (out / "campaign.csv").read_text().count(after_next) == len(DROPS)
    assert temporaries(out) == []


WRITE_DROP = r"""
import sys
sys.path.insert(0, sys.argv[2])
from test_paths import tiny_drop
from pdpas_jax import write_drop
write_drop(sys.argv[1], tiny_drop(name=sys.argv[3]), overwrite=True)
"""


@pytest.mark.parametrize("point", ["folder-written", "swap-aside"])
def test_killed_write_drop_leaves_old_folder_or_none(tmp_path, point):
    """``write_drop`` (``pdpas simulate`` and ``pdpas import``) killed while writing."""
    from test_paths import tiny_drop

    from pdpas_jax import load_drop, write_drop

    target = tmp_path / "drop"
    write_drop(target, tiny_drop(name="old"))
    marker = tmp_path / "paused"
    env = dict(os.environ, PYTHONPATH=str(ROOT), PDPAS_TEST_PAUSE=point)
    env["PDPAS_TEST_PAUSE_FILE"] = str(marker)
    args = [sys.executable, "-c", WRITE_DROP, str(target), str(ROOT / "tests"), "new"]
    proc = subprocess.Popen(args, env=env, stderr=subprocess.PIPE)
    wait_for(marker, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=60)
    if point == "folder-written":
        assert load_drop(target).settings.name == "old"
        assert len(temporaries(tmp_path)) == 1  # the new folder, being built
    else:  # between moving the old folder aside and the new one in: none (documented)
        assert not target.exists()
        assert len(temporaries(tmp_path)) == 2  # the old one moved aside, the new one
    write_drop(target, tiny_drop(name="again"), overwrite=True)  # the next write cleans up
    assert load_drop(target).settings.name == "again"
    assert temporaries(tmp_path) == []
