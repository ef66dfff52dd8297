"""Event detection on simulated drops: exit, opening shock, impact and GPS acquisition found
from the payload's own sensors, against the simulator's true event times."""

import numpy as np
import pytest

from pdpas_jax._estimation.events import clipped_samples, detect_events
from pdpas_jax._sim import simulate_drop


@pytest.fixture(
    scope="module",
    params=[
        ("cds", "tactical", 1),
        ("personnel", "consumer", 2),
        ("guided", "paper", 3),
        ("personnel", "tactical", 1005),  # a jumper whose drag keeps |f| near 1 g at exit
    ],
)
def drop_and_truth(request):
    scenario, imu, seed = request.param
    r = simulate_drop(scenario, imu, seed=seed, duration="short")
    return r.drop, r.truth


def test_events_match_the_simulated_truth(drop_and_truth):
    drop, truth = drop_and_truth
    t, dtheta, dv = drop.imu_arrays()
    ev = detect_events(t, dv, drop.gps["t"].to_numpy(), drop.settings.first_motion, dtheta_b=dtheta)
    # Exit: the onset of the fall of |f|, to within 0.1 s (20 samples at 200 Hz).
    assert ev.exit == pytest.approx(truth["t_exit"], abs=0.1)
    # Impact: the onset of the ground reaction, to within 0.1 s.
    assert ev.impact == pytest.approx(truth["t_impact"], abs=0.1)
    # The opening shock's peak is the simulated one (3-6 g) and comes after exit.
    assert ev.opening_peak_g == pytest.approx(truth["opening_peak_g"], rel=0.1)
    assert ev.exit < ev.opening_shock < ev.impact
    # GPS acquisition: the first fix after the post-exit outage.
    assert ev.gps_acquired == pytest.approx(truth["t_gps_reacquired"], abs=0.25)
    assert ev.gps_lost <= truth["t_exit"] + 0.25


def test_log_ending_before_first_motion_is_a_clear_error():
    from pdpas_jax import DropError

    t = np.arange(100) / 200.0
    dv = np.tile([0.0, 0.0, -9.8 / 200.0], (100, 1))
    with pytest.raises(DropError, match="before first motion"):
        detect_events(t, dv, np.array([0.0, 0.2]), first_motion=10.0, source="imu.csv")


def test_a_record_at_rest_has_no_exit():
    """Regression: the moving average's zero padding faked a fall of |f| at the end of the
    record and reported an exit in the last samples."""
    t = np.arange(0, 60.0, 0.001)
    dv = np.tile([0.0, 0.0, -9.8 * 0.001], (t.size, 1))
    ev = detect_events(t, dv, np.arange(0.2, 60.0, 0.2), first_motion=10.0, dtheta_b=0 * dv)
    assert ev.exit is None and ev.impact is None and ev.gps_acquired is None


def test_clipped_samples_flat_top_at_range_only():
    """A channel held at its full scale (repeated extreme value) is clipped; a single peak
    within range, and a channel whose repeats are below its maximum, are not."""
    rng = np.random.default_rng(0)
    x = rng.normal(0.0, 0.01, (200, 3))
    x[50:54, 0] = -0.0392699  # held at the range, negative side
    x[120, 1] = 0.05  # one peak: within range
    x[10:13, 2] = 0.001  # repeated, but below the channel's maximum
    k = clipped_samples(x)
    assert np.flatnonzero(k).tolist() == [50, 51, 52, 53]
    assert not clipped_samples(x[:, 1:]).any()
