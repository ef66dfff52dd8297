"""Monte Carlo runs: two short tactical CDS drops simulated, processed as one campaign, summarised.

What the numbers show (and these tests hold): the best method's smoothed solution carries the
GPS information back through the outage, so its error does not grow from exit to reacquisition
the way a forward INS's does; its reported uncertainty is largest at exit (anchored only by the
aircraft's initial conditions) and shrinks towards reacquisition.
"""

import argparse
import json
import math

import numpy as np
import pandas as pd
import pytest

from pdpas_jax.app._campaign_report import ERROR_PHASES, TABLE_QUANTITIES, error_column
from pdpas_jax.app._montecarlo import (
    BIN_S,
    MonteCarloError,
    montecarlo_command,
    run_montecarlo,
    write_montecarlo,
)

N, SEED0 = 2, 0


@pytest.fixture(scope="module")
def mc():
    return run_montecarlo("cds", "tactical", N, seed0=SEED0, duration="short", progress=None)


def test_drops_table(mc):
    t = mc.table
    assert len(t) == N and list(t["seed"]) == [SEED0, SEED0 + 1]
    assert list(t["status"]) == ["ok"] * N and list(t["reference"]) == ["truth"] * N
    assert list(t["name"]) == [f"cds-short-{s:04d}" for s in mc.seeds]
    # the detected exit is within 0.3 s of the true one
    assert np.all(np.abs(t["exit_s"] - t["true_exit_s"]) < 0.3)
    assert np.all(t["true_gps_outage_s"] > 20.0)
    assert not t["gate_lifted"].any()


def test_phase_stats_match_the_per_drop_values(mc):
    for p in ERROR_PHASES:
        for q in TABLE_QUANTITIES:
            v = mc.table[error_column(p, q, "rms")].to_numpy(np.float64)
            st = mc.phase_stats[p][q]
            assert st["n"] == N
            assert st["rms"] == pytest.approx(np.sqrt(np.mean(v**2)), rel=1e-12)
            assert st["mean"] == pytest.approx(np.mean(v), rel=1e-12)
            assert st["std"] == pytest.approx(np.std(v, ddof=1), rel=1e-12)
            assert st["p50"] == pytest.approx(np.median(v), rel=1e-12)
            assert st["p95"] == pytest.approx(np.percentile(v, 95), rel=1e-12)
            assert st["max"] == pytest.approx(np.max(v), rel=1e-12)
    # tactical IMU and GPS: the span without GPS stays within a few metres
    assert mc.phase_stats["exit_to_gps"]["pos_horiz_m"]["max"] < 5.0
    assert mc.phase_stats["exit_to_gps"]["pos_vert_m"]["max"] < 5.0


def test_growth_bins_match_the_series(mc):
    g = mc.growth
    assert np.allclose(np.diff(g["t_since_exit_s"]), BIN_S)
    assert (g["n_drops"] <= N).all() and (g["n_drops"] == N).sum() > 60 / BIN_S
    k = int(np.argmin(np.abs(g["t_since_exit_s"] - 10.25)))
    a = g["t_since_exit_s"].iloc[k] - BIN_S / 2
    per_drop = []
    for name, res in mc.campaign.results.items():
        s = res.errors["best"]["truth"]["series"]
        seed = int(mc.table.set_index("name").loc[name, "seed"])
        sim_exit = mc.table.set_index("name").loc[name, "true_exit_s"]
        ts = s["t"].to_numpy() - (res.drop.settings.first_motion + sim_exit)
        m = (ts >= a) & (ts < a + BIN_S)
        assert m.sum() > 50  # 200 Hz truth
        per_drop.append(np.sqrt(np.mean(s["pos_horiz_m"].to_numpy()[m] ** 2)))
        i = mc.seeds.index(seed)
        assert mc.per_drop_growth["pos_horiz_m"][i, k] == pytest.approx(per_drop[-1], rel=1e-9)
        sig = np.hypot(s["sigma_n"].to_numpy()[m], s["sigma_e"].to_numpy()[m]).mean()
        per_drop[-1] = (per_drop[-1], sig)
    e, sg = np.array(per_drop).T
    assert g["pos_horiz_m_rms"].iloc[k] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-9)
    assert g["pos_horiz_m_p95"].iloc[k] == pytest.approx(np.percentile(e, 95), rel=1e-9)
    assert g["pos_horiz_m_sigma"].iloc[k] == pytest.approx(np.mean(sg), rel=1e-9)


def _at(g: pd.DataFrame, t: float, col: str) -> float:
    return float(g[col].iloc[int(np.argmin(np.abs(g["t_since_exit_s"] - t)))])


def test_where_the_error_lives(mc):
    g, ev = mc.growth, mc.events
    assert ev["n_exit"] == N and ev["n_gps_acquired"] == N and ev["n_impact"] == N
    assert abs(ev["exit"]) < 0.3 and ev["exit"] < ev["opening_shock"] < ev["gps_acquired"]
    assert ev["gps_acquired"] < ev["impact"]
    # The smoothed solution's reported horizontal uncertainty is largest at exit and shrinks
    # through the outage as the GPS information flows back.
    mid = 0.5 * ev["gps_acquired"]
    s0, s_mid, s_acq = (_at(g, t, "pos_horiz_m_sigma") for t in (0.75, mid, ev["gps_acquired"]))
    assert s0 > s_mid > s_acq
    assert s0 > 1.15 * s_acq
    # and it is honest over the outage: the RMS error over drops stays below 2 sigma
    inside = (g["t_since_exit_s"] > 0.5) & (g["t_since_exit_s"] < ev["gps_acquired"])
    assert (g.loc[inside, "pos_horiz_m_rms"] < 2.0 * g.loc[inside, "pos_horiz_m_sigma"]).all()
    # p50 <= p95 <= the worst drop in every bin
    have = g["n_drops"] > 0
    assert (g.loc[have, "pos_vert_m_p50"] <= g.loc[have, "pos_vert_m_p95"] + 1e-12).all()
    worst = np.nanmax(mc.per_drop_growth["pos_vert_m"], axis=0)[have.to_numpy()]
    assert (g.loc[have, "pos_vert_m_p95"].to_numpy() <= worst + 1e-12).all()


def test_impact_statistics_against_truth(mc):
    # every drop's impact point is scored, and the same drops' true points give the truth's
    # statistics about the same kind of centre; the percentiles of radial distances move by at
    # most twice the largest point error (point + mean-point shift), so a few metres at most
    imp = mc.impact
    assert imp["estimated"]["n_drops"] == imp["truth"]["n_drops"] == N
    assert imp["estimated"]["cep_centre"] == imp["truth"]["cep_centre"]
    assert imp["mpi_offset_m"] < 2.0
    assert abs(imp["estimated"]["cep_m"] - imp["truth"]["cep_m"]) < 3.0
    assert abs(imp["estimated"]["r95_m"] - imp["truth"]["r95_m"]) < 3.0
    assert imp["truth"]["cep_m"] > 0.0


def test_files_written(tmp_path, mc):
    out = write_montecarlo(tmp_path / "mc", mc)
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "montecarlo.json",
        "montecarlo.png",
        "montecarlo_drops.csv",
        "montecarlo_impact.png",
    ]
    doc = json.loads((out / "montecarlo.json").read_text())
    assert doc["impact"]["estimated"]["cep_m"] == pytest.approx(mc.impact["estimated"]["cep_m"])
    assert doc["impact"]["truth"]["n_drops"] == N
    assert doc["n"] == N and doc["seeds"] == mc.seeds and doc["imu"] == "tactical"
    h = doc["phase_stats"]["exit_to_gps"]["pos_horiz_m"]
    assert h["rms"] == pytest.approx(mc.phase_stats["exit_to_gps"]["pos_horiz_m"]["rms"])
    cols = doc["growth"]["columns"]
    assert len(cols["t_since_exit_s"]) == len(mc.growth)
    drops = pd.read_csv(out / "montecarlo_drops.csv")
    assert list(drops["seed"]) == mc.seeds
    col = error_column("exit_to_gps", "pos_vert_m", "rms")
    np.testing.assert_allclose(drops[col], mc.table[col], rtol=1e-12)
    assert (out / "montecarlo.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _args(**kw):
    base = dict(
        scenario="cds", imu="tactical", n=2, out="x", seed0=0, duration="short", jamming=False
    )
    return argparse.Namespace(**(base | kw))


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"n": 0}, "integer >= 1"),
        ({"scenario": "halo"}, "unknown scenario 'halo'"),
        ({"imu": "navigation"}, "unknown IMU preset 'navigation'"),
        ({"duration": "medium"}, "duration"),
    ],
)
def test_command_rejects_bad_requests(kw, match):
    with pytest.raises(MonteCarloError, match=match):
        montecarlo_command(_args(**kw))
    assert issubclass(MonteCarloError, ValueError)
    with pytest.raises(ValueError, match=match):
        run_montecarlo(**{"scenario": "cds", "preset": "tactical", "n": 2} | _rename(kw))


def _rename(kw):
    return {("preset" if k == "imu" else k): v for k, v in kw.items()}


def test_command_prints_and_writes(tmp_path, mc, monkeypatch, capsys):
    import pdpas_jax.app._montecarlo as m

    monkeypatch.setattr(m, "run_montecarlo", lambda *a, **k: mc)
    rc = montecarlo_command(_args(out=str(tmp_path / "cmd")))
    text = capsys.readouterr().out
    assert rc == 0
    assert "exit_to_gps" in text and "pos_horiz_m" in text
    assert str(tmp_path / "cmd" / "montecarlo.json") in text
    rms = mc.phase_stats["exit_to_gps"]["pos_horiz_m"]["rms"]
    assert f"{rms:9.3f}" in text
    assert (tmp_path / "cmd" / "montecarlo.png").exists()
    assert not math.isnan(rms)
