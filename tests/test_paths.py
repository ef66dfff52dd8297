"""Output names from data: the slug, uniqueness across batches, confinement to OUT (symbolic
links included), the staging transaction and the clean-up of what killed runs left."""

import os
import subprocess
import sys

import pytest

from pdpas_jax import DropError
from pdpas_jax._data.io import clean_stale, replace_files, stale_entries, temp_name
from pdpas_jax.app._paths import (
    COMPLETE_MARKER,
    SLUG_MAX,
    OutputNames,
    OutputSet,
    confine,
    slug,
)


def tiny_drop(name="tiny", seconds=5.0, rate_hz=100.0):
    """A valid 5 s rates drop (pyins import of synthetic tables)."""
    import numpy as np
    import pandas as pd

    from pdpas_jax._data.importers import import_pyins

    rng = np.random.default_rng(1)
    t = 1000.0 + np.arange(int(seconds * rate_hz) + 1) / rate_hz
    imu = pd.DataFrame(
        np.hstack([rng.normal(0, 0.01, (t.size, 3)), [0.1, -0.2, -9.8] + np.zeros((t.size, 3))]),
        index=t,
        columns=["gyro_x", "gyro_y", "gyro_z", "accel_x", "accel_y", "accel_z"],
    )
    tg = 1000.1 + np.arange(40) / 10.0
    gnss = pd.DataFrame(
        {"lat": 35.0, "lon": -117.0, "alt": 900.0 - tg + tg[0], "VN": 0.0, "VE": 0.0, "VD": 1.0},
        index=tg,
    )
    kw = {"pos_sigma_m": 2.0, "vel_sigma_m_s": 0.2, "first_motion": 1001.0, "name": name}
    return import_pyins(imu, gnss, **kw)


SAFE = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.")


@pytest.mark.parametrize(
    "name, expected",
    [
        ("drop-a", "drop-a"),
        ("CDS_2024.03.01", "CDS_2024.03.01"),
        ("../victim", "victim"),
        ("/etc/passwd", "etc_passwd"),
        ("a/b\\c", "a_b_c"),
        (".hidden", "hidden"),
        ("...", "drop"),
        ("", "drop"),
        ("x\x00y", "x_y"),
        ("line\nbreak", "line_break"),
        ("Übung Müller", "Ubung_Muller"),
        ("-rf", "rf"),
        ("campaign.csv", "campaign.csv_"),
        ("NUL", "NUL_"),
        ("trailing.", "trailing"),
    ],
)
def test_slug(name, expected):
    assert slug(name) == expected


def test_slug_is_bounded_and_falls_back_to_the_folder():
    long = slug("x" * 10_000)
    assert len(long) == SLUG_MAX and set(long) <= SAFE
    assert slug("///", fallback="../Folder 7") == "Folder_7"
    assert slug(None, fallback=None) == "drop"


def test_names_unique_across_batches_and_case():
    said = []
    names = OutputNames(say=said.append)
    got = [names.claim(n) for n in ["a", "a", "A", "../a", "b"]]
    assert got == ["a", "a-2", "A-3", "a-4", "b"]
    assert names.renamed == {"a-2": "a", "A-3": "A", "a-4": "../a"}
    assert len(said) == 3 and "'../a'" in said[2]
    tail = [names.claim("y" * 200) for _ in range(3)]
    assert len(set(tail)) == 3 and all(len(t) <= SLUG_MAX for t in tail)


def test_confine(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    assert confine(out, "a", "b.csv") == out / "a" / "b.csv"
    for bad in ("../victim", "/abs", "x\x00"):
        with pytest.raises(DropError, match="output folder"):
            confine(out, bad)
    (tmp_path / "elsewhere").mkdir()
    (out / "link").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(DropError, match="outside the output folder"):
        confine(out, "link", "trajectory.csv")


def test_output_set_publishes_all_at_once(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("user file")
    (out / "d").mkdir()
    (out / "d" / "old.csv").write_text("old")
    with OutputSet(out, "t") as outs:
        (outs.path("d")).mkdir()
        outs.path("d", "new.csv").write_text("new")
        outs.path("table.csv").write_text("t")
        assert not (out / "table.csv").exists()  # nothing visible before publish
        outs.publish(last=("table.csv",))
    assert sorted(p.name for p in (out / "d").iterdir()) == ["new.csv"]
    assert (out / "table.csv").read_text() == "t" and (out / "keep.txt").read_text() == "user file"
    assert [p.name for p in out.iterdir() if p.name.startswith(".pdpas-")] == []


def test_output_set_error_leaves_out_unchanged(tmp_path):
    out = tmp_path / "out"
    (out / "d").mkdir(parents=True)
    (out / "d" / "a.csv").write_text("old")
    with pytest.raises(RuntimeError), OutputSet(out) as outs:
        outs.path("d").mkdir()
        outs.path("d", "a.csv").write_text("new")
        raise RuntimeError("crash while writing")
    assert (out / "d" / "a.csv").read_text() == "old"
    assert sorted(p.name for p in out.iterdir()) == ["d"]
    with pytest.raises(DropError), OutputSet(out) as outs:
        outs.path("../escape")


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _as_dead(name: str, pid: int) -> str:
    """``temp_name``'s result with the pid of a process that has exited."""
    parts = name.split("-", 4)  # .pdpas, tmp, host, pid, hex-name
    parts[3] = str(pid)
    return "-".join(parts)


def test_stale_entries_of_killed_runs_are_removed_live_ones_kept(tmp_path):
    dead = _dead_pid()
    stale = tmp_path / _as_dead(temp_name("tmp", "drop-a"), dead)
    stale.mkdir()
    (stale / "x.csv").write_text("partial")
    live = tmp_path / temp_name("tmp", "mine")  # this process: alive
    live.mkdir()
    other = tmp_path / ".pdpas-tmp-not-a-pid"  # not the pattern: never touched
    other.mkdir()
    assert stale_entries(tmp_path) == [stale]
    assert clean_stale(tmp_path) == [stale]
    assert not stale.exists() and live.exists() and other.exists()


def test_entry_of_a_reused_process_id_is_stale(tmp_path):
    """An entry named with this process's id but another start time was written by an earlier
    process whose id was reused (ids wrap at pid_max): it is stale, this process's own is not."""
    try:
        stat = open(f"/proc/{os.getpid()}/stat").read()
    except OSError:
        pytest.skip("this system states no process start time")
    start = int(stat[stat.rindex(")") + 2 :].split()[19])
    host = temp_name("tmp", "x").split("-")[2]
    earlier = tmp_path / f".pdpas-tmp-{host}-{os.getpid()}.{start - 1}-0123abcd-drop-a"
    earlier.mkdir()
    (tmp_path / temp_name("tmp", "mine")).mkdir()
    assert stale_entries(tmp_path) == [earlier]


def test_killed_publish_is_rolled_forward(tmp_path):
    """A staging folder with the complete marker (killed while publishing) is completed by the
    next run on OUT; one without it is removed."""
    out = tmp_path / "out"
    (out / "b").mkdir(parents=True)
    (out / "b" / "f").write_text("old b")
    dead = _dead_pid()
    done = out / _as_dead(temp_name("tmp", "campaign"), dead)
    (done / "b").mkdir(parents=True)
    (done / "b" / "f").write_text("new b")
    (done / COMPLETE_MARKER).write_text("1")
    (out / "a").mkdir()
    (out / "a" / "f").write_text("new a")  # already moved before the kill
    half = out / _as_dead(temp_name("tmp", "campaign"), dead)
    (half / "a").mkdir(parents=True)
    (half / "a" / "f").write_text("never published")
    with OutputSet(out):
        pass
    assert (out / "a" / "f").read_text() == "new a" and (out / "b" / "f").read_text() == "new b"
    assert not done.exists() and not half.exists()


def test_interrupted_publish_of_a_process_still_exiting_is_rolled_forward(tmp_path):
    """A killed run frees the lock on OUT before its process is gone (SIGKILL closes its files
    first): the run that takes the lock next completes the publish even though the writer's
    id still names a live process (here: this one)."""
    out = tmp_path / "out"
    (out / "a").mkdir(parents=True)
    (out / "a" / "f").write_text("new a")  # moved before the kill
    alive = out / temp_name("tmp", "campaign")  # this process: alive
    (alive / "b").mkdir(parents=True)
    (alive / "b" / "f").write_text("new b")
    (alive / COMPLETE_MARKER).write_text("1")
    with OutputSet(out) as outs:
        outs.path("c").mkdir()
        outs.publish()
    assert (out / "b" / "f").read_text() == "new b" and (out / "c").is_dir()
    assert not alive.exists()
    assert [p for p in os.listdir(out) if p.startswith(".pdpas-")] == []


def test_replace_files_refuses_names_leaving_the_folder(tmp_path):
    with pytest.raises(DropError, match="leaves the output folder"):
        replace_files(tmp_path, {"../x.csv": lambda p: p.write_text("x")})
    assert not (tmp_path.parent / "x.csv").exists()
    assert [p for p in os.listdir(tmp_path) if p.startswith(".pdpas-")] == []


def test_write_drop_refuses_table_names_leaving_the_folder(tmp_path):
    import dataclasses

    from pdpas_jax import write_drop

    drop = tiny_drop()
    settings = dataclasses.replace(drop.settings, gps_file="../g.csv")
    bad = dataclasses.replace(drop, settings=settings)
    with pytest.raises(DropError, match="leaves the output folder"):
        write_drop(tmp_path / "d", bad, validate=False)
    assert not (tmp_path / "d").exists() and not (tmp_path / "g.csv").exists()
    assert [p for p in os.listdir(tmp_path) if p.startswith(".pdpas-")] == []
