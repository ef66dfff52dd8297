"""Detection of the drop's events from the payload's own sensors: exit, opening shock, impact,
and GPS acquisition.

The paper takes first motion from video and reads exit and impact off the plots; here they are
found from the IMU's specific-force magnitude ``|f|`` (smoothed over 50 ms), whose history has
a characteristic shape:

* in the aircraft, ``|f|`` stays near 1 g (the deck supports the load) while it rolls aft;
* at exit the support goes: ``|f|`` falls from ~1 g towards free fall (a cargo load tipping off
  the ramp), and the body rates rise as the load tips or tumbles; a jumper in a 70 m/s
  airstream keeps ~1 g of drag, so the rate rise is the signature there. Exit is the earlier
  of the two onsets;
* the opening shock is the largest ``|f|`` within 20 s after exit (3-6 g);
* under canopy ``|f|`` returns to ~1 g with oscillation;
* impact is the first ``|f|`` above 1.5 g more than 10 s after the opening shock, taken back to
  the onset of the rise.

GPS acquisition is the first payload fix after the post-exit gap.
"""

from typing import NamedTuple

import numpy as np

from .._core.errors import DropError

G0 = 9.80665  # m/s^2, standard gravity: the unit of "g"
# A jumper turning to the door reaches ~1.6 rad/s in the simulated missions; the tumble after
# a door exit or a ramp tip-off passes 2 rad/s within 0.2 s. The onset is then found by
# walking back down the rising edge.
EXIT_RATE_RAD_S = 1.8


class Events(NamedTuple):
    """Times on the drop's relative clock, s (``None`` when not found)."""

    first_motion: float
    exit: float | None
    opening_shock: float | None
    opening_peak_g: float | None
    gps_lost: float | None
    gps_acquired: float | None
    impact: float | None
    end: float

    def as_dict(self) -> dict:
        return self._asdict()


def _smoothed(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x
    # A centred moving average that averages only the samples present at the record's ends
    # (zero padding would fake a drop of |f| there, and with it an exit).
    kernel = np.ones(n)
    return np.convolve(x, kernel, mode="same") / np.convolve(np.ones_like(x), kernel, mode="same")


def specific_force_g(t: np.ndarray, dv_b: np.ndarray, window_s: float = 0.05) -> np.ndarray:
    """Smoothed ``|f|`` in g from velocity increments (row k covers (t[k-1], t[k]])."""
    dt = np.diff(t, prepend=t[0] - (t[1] - t[0]))
    f = np.linalg.norm(dv_b, axis=1) / dt / G0
    n = max(1, int(round(window_s / np.median(dt))))
    return _smoothed(f, n)


def _onset(x: np.ndarray, k: int, lo: int, rising: bool) -> int:
    """Walk back from ``k`` to the start of the edge (the last local extremum)."""
    while k > lo and ((x[k - 1] <= x[k]) if rising else (x[k - 1] >= x[k])):
        k -= 1
    return k


def body_rate(t: np.ndarray, dtheta_b: np.ndarray, window_s: float = 0.05) -> np.ndarray:
    """Smoothed ``|omega|`` in rad/s from angle increments."""
    dt = np.diff(t, prepend=t[0] - (t[1] - t[0]))
    w = np.linalg.norm(dtheta_b, axis=1) / dt
    return _smoothed(w, max(1, int(round(window_s / np.median(dt)))))


def detect_exit(
    t: np.ndarray, f_g: np.ndarray, first_motion: float, rate: np.ndarray | None = None
) -> float | None:
    """Time the load leaves the aircraft: the earlier onset of ``|f|`` falling below 0.85 of
    its supported level and of the body rate rising above ``EXIT_RATE_RAD_S`` (smoothed).

    Searched from 1 s before the stated first motion (video timing is uncertain by a few
    tenths of a second) to 60 s after it.
    """
    window = (t > first_motion - 1.0) & (t < first_motion + 60.0)
    idx = np.flatnonzero(window)
    if idx.size == 0:
        return None
    before = (t > first_motion - 3.0) & (t < first_motion - 1.0)
    if not before.any():
        # A record that starts at first motion (an imported flight, say) shows no supported
        # level to leave: no exit is reported rather than a guess.
        return None
    level = np.median(f_g[before])
    onsets = []
    low = idx[f_g[idx] < 0.85 * level]
    if low.size:
        # The aircraft's own manoeuvres move the supported level by several per cent, so the
        # onset is the start of the falling edge rather than a fixed level.
        onsets.append(_onset(f_g, low[0], idx[0], rising=False))
    if rate is not None:
        fast = idx[rate[idx] > EXIT_RATE_RAD_S]
        if fast.size:
            onsets.append(_onset(rate, fast[0], idx[0], rising=True))
    return float(t[min(onsets)]) if onsets else None


def detect_opening(t: np.ndarray, f_g: np.ndarray, exit_t: float) -> tuple[float, float] | None:
    window = np.flatnonzero((t > exit_t) & (t < exit_t + 20.0))
    if window.size == 0:
        return None
    k = window[np.argmax(f_g[window])]
    return float(t[k]), float(f_g[k])


def detect_impact(t: np.ndarray, f_g: np.ndarray, after: float) -> float | None:
    """First ``|f| > 1.5 g`` more than 10 s after ``after`` (the opening), back to its onset."""
    idx = np.flatnonzero((t > after + 10.0) & (f_g > 1.5))
    if idx.size == 0:
        return None
    k = idx[0]
    while k > 0 and f_g[k - 1] > 1.1:
        k -= 1
    return float(t[k])


def detect_gps_acquisition(
    gps_t: np.ndarray, exit_t: float | None
) -> tuple[float | None, float | None]:
    """(last fix before the post-exit outage, first fix after it).

    The outage is the first gap longer than three fix intervals that starts no earlier than
    3 s before the detected exit; with no such gap the receiver never lost lock.
    """
    if exit_t is None or gps_t.size < 2:
        return None, None
    dt = np.diff(gps_t)
    gaps = np.flatnonzero((dt > 3.0 * np.median(dt)) & (gps_t[:-1] >= exit_t - 3.0))
    if gaps.size == 0:
        return None, None
    k = gaps[0]
    return float(gps_t[k]), float(gps_t[k + 1])


def clipped_samples(x: np.ndarray, min_run: int = 2) -> np.ndarray:
    """Rows of an (N, C) increment record where a channel sits at its range: the samples
    equal (to 1e-12, relative) to the channel's largest magnitude, where at least ``min_run``
    do. A sensor's output is clipped at its full scale, so a true peak beyond it repeats the
    same value; a true peak within range is reached once (noise makes repeats of a float
    measure zero). Over such samples the increment is a lower bound: the rate or specific
    force beyond the range is lost, and the strapdown integration with it.

    Returns:
        (N,) bool.
    """
    x = np.abs(np.asarray(x, np.float64))
    top = np.max(x, axis=0)
    at = (x >= top * (1.0 - 1e-12)) & (top > 0.0)
    at &= at.sum(axis=0) >= min_run
    return at.any(axis=1)


def detect_events(
    t: np.ndarray,
    dv_b: np.ndarray,
    gps_t: np.ndarray,
    first_motion: float,
    source: str = "imu",
    dtheta_b: np.ndarray | None = None,
) -> Events:
    """All events of a drop from its IMU increments and GPS fix times.

    Raises:
        DropError: if the IMU record ends before the load could have left the aircraft.
    """
    if t[-1] < first_motion:
        raise DropError(
            f"the IMU log ends at t = {t[-1]:.3f} s, before first motion at {first_motion:.3f} s",
            file=source,
            column="t",
        )
    f_g = specific_force_g(t, dv_b)
    rate = body_rate(t, dtheta_b) if dtheta_b is not None else None
    exit_t = detect_exit(t, f_g, first_motion, rate)
    opening = detect_opening(t, f_g, exit_t) if exit_t is not None else None
    impact = detect_impact(t, f_g, opening[0]) if opening is not None else None
    lost, acquired = detect_gps_acquisition(np.asarray(gps_t), exit_t)
    return Events(
        first_motion=float(first_motion),
        exit=exit_t,
        opening_shock=None if opening is None else opening[0],
        opening_peak_g=None if opening is None else opening[1],
        gps_lost=lost,
        gps_acquired=acquired,
        impact=impact,
        end=float(t[-1]),
    )
