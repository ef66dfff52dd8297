"""WGS84 Earth model: radii of curvature, normal gravity, Earth and transport rate, and the
geodetic / ECEF / local-tangent-plane conversions.

Everything here is a pure JAX function of float64 arrays: jit-, vmap- and grad-safe, with no
data-dependent control flow, broadcasting over leading axes (the last axis, where there is one,
holds the 3 components). Frames follow the package docstring: ``e`` is WGS84 ECEF, ``n`` the
local-level NED frame at a point, ``t`` the fixed NED tangent plane at a drop's origin.

Sources:
    NIMA TR8350.2, *Department of Defense World Geodetic System 1984*, 3rd ed. (2000): the
    defining constants and the Somigliana normal-gravity constants.
    P. D. Groves, *Principles of GNSS, Inertial, and Multisensor Integrated Navigation Systems*,
    2nd ed. (2013): radii (2.105-2.106), geodetic/ECEF (2.112), gravity (2.134, 2.139, 2.140),
    Earth and transport rate in the local-navigation-frame mechanization (section 5.4).
    B. R. Bowring, "Transformation from spatial to geographical coordinates", *Survey Review*
    23 (1976), 323-327: the ECEF -> geodetic iteration.
"""

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

__all__ = [
    "GAMMA_EQUATOR",
    "GAMMA_POLE",
    "OMEGA_IE",
    "WGS84_A",
    "WGS84_B",
    "WGS84_E2",
    "WGS84_F",
    "WGS84_GM",
    "dcm_en",
    "earth_rate_n",
    "ecef_to_geodetic",
    "geodetic_to_ecef",
    "geodetic_to_ned",
    "gravity_n",
    "ned_to_geodetic",
    "radii",
    "transport_rate_n",
]

# Defining parameters (NIMA TR8350.2, table 3.1) and derived geometry. Python floats, so they
# never pin a dtype or get traced.
WGS84_A = 6378137.0  # m, semi-major axis
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_B = WGS84_A * (1.0 - WGS84_F)  # m, semi-minor axis (6356752.3142...)
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared (6.69437999e-3)
OMEGA_IE = 7.292115e-5  # rad/s, Earth rotation rate (WGS84 value, not the sidereal 7.2921151467)
WGS84_GM = 3.986004418e14  # m^3/s^2, Earth's gravitational constant (with atmosphere)

# Somigliana normal gravity on the ellipsoid (NIMA TR8350.2, eq. 4-1 and table 3.4).
GAMMA_EQUATOR = 9.7803253359  # m/s^2
GAMMA_POLE = 9.8321849378  # m/s^2

_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared
_SOMIGLIANA_K = WGS84_B * GAMMA_POLE / (WGS84_A * GAMMA_EQUATOR) - 1.0
# Groves (2.139): m = omega^2 a^2 b / mu, the centrifugal-to-gravitational ratio at the equator.
_M_RATIO = OMEGA_IE**2 * WGS84_A**2 * WGS84_B / WGS84_GM
# Fixed Bowring iterations after the initial guess. Measured against the exact forward map over
# |lat| <= 90 deg, -500 m .. 30 km: one leaves 8e-6 m of latitude error, two reach the float64
# floor (2e-9 m; 2e-8 m out to 40,000 km), a third changes nothing. A fixed count, not a
# while_loop, keeps the map reverse-mode differentiable.
_BOWRING_ITERATIONS = 2


def radii(lat_rad: ArrayLike) -> tuple[jax.Array, jax.Array]:
    """Meridian and prime-vertical radii of curvature on the WGS84 ellipsoid.

    Groves (2.105)-(2.106): ``R_M = a (1 - e^2) / (1 - e^2 sin^2 L)^{3/2}``,
    ``R_N = a / sqrt(1 - e^2 sin^2 L)``. (Groves names these ``R_N`` and ``R_E``; here they follow
    Savage and Titterton-Weston: M for meridian, N for normal.)

    Args:
        lat_rad: (...) geodetic latitude, rad.

    Returns:
        ``(R_M, R_N)``, each (...) m: meridian (north-south) and prime-vertical (east-west)
        radius of curvature at the ellipsoid surface.

    >>> R_M, R_N = radii(0.0)
    >>> round(float(R_M), 3), float(R_N)
    (6335439.327, 6378137.0)
    """
    # NumPy for NumPy input (host-side use: no eager JAX programs), JAX otherwise
    xp = np if isinstance(lat_rad, (np.ndarray, np.generic)) else jnp
    sin_lat = xp.sin(lat_rad)
    w2 = 1.0 - WGS84_E2 * sin_lat**2
    R_N = WGS84_A / xp.sqrt(w2)
    R_M = R_N * (1.0 - WGS84_E2) / w2
    return R_M, R_N


def normal_gravity(sin2_lat: ArrayLike, h_m: ArrayLike, inv_w: ArrayLike) -> jax.Array:
    """Magnitude of normal gravity from ``sin^2 L`` (see :func:`gravity_n`), m/s^2.

    ``inv_w = 1 / sqrt(1 - e^2 sin^2 L)`` is passed in because the radii of curvature share it;
    the mechanization evaluates both from one sine.
    """
    g0 = GAMMA_EQUATOR * (1.0 + _SOMIGLIANA_K * sin2_lat) * inv_w
    h_over_a = h_m / WGS84_A
    linear = 2.0 * (1.0 + WGS84_F + _M_RATIO - 2.0 * WGS84_F * sin2_lat) * h_over_a
    return g0 * (1.0 - linear + 3.0 * h_over_a**2)


def gravity_n(lat_rad: ArrayLike, h_m: ArrayLike) -> jax.Array:
    """Normal gravity (gravitation plus centrifugal) resolved in NED, down positive.

    On the ellipsoid the magnitude is Somigliana's closed form (Groves 2.134,
    NIMA TR8350.2 eq. 4-1)::

        g0(L) = gamma_e (1 + k sin^2 L) / sqrt(1 - e^2 sin^2 L),   k = b gamma_p / (a gamma_e) - 1

    and it is carried to height ``h`` with the second-order series of the normal potential
    (Heiskanen and Moritz 1967, eq. 2-124; NIMA TR8350.2 eq. 4-3; Groves (2.139) is the same
    series without its latitude term ``2 f sin^2 L``)::

        g(L, h) = g0(L) (1 - 2/a (1 + f + m - 2 f sin^2 L) h + 3 h^2 / a^2)
        m = omega^2 a^2 b / mu

    What this neglects (checked against an independent J2 gravity potential in
    ``tests/test_earth.py``): the north component of normal gravity off the ellipsoid
    (Groves 2.140, ``g_N ~ -8.08e-9 h sin 2L`` m/s^2, the curvature of the normal plumb line,
    0.17"/km): at most 8.1e-5 m/s^2 (8 micro-g, a 1.7" deflection of the vertical) at 10 km and
    2.4e-4 m/s^2 at 30 km. Unaided it integrates to ``0.5 g_N T^2`` of horizontal drift, about
    0.15 m after 60 s at 10 km; with GPS blending it is absorbed like a small accelerometer bias.

    Args:
        lat_rad: (...) geodetic latitude, rad.
        h_m: (...) ellipsoidal height, m (broadcasts with ``lat_rad``).

    Returns:
        (..., 3) ``[0, 0, g]`` in m/s^2, NED.

    >>> round(float(gravity_n(0.0, 0.0)[2]), 10)
    9.7803253359
    """
    lat_rad, h_m = jnp.broadcast_arrays(jnp.asarray(lat_rad), jnp.asarray(h_m))
    sin2 = jnp.sin(lat_rad) ** 2
    g = normal_gravity(sin2, h_m, jax.lax.rsqrt(1.0 - WGS84_E2 * sin2))
    zero = jnp.zeros_like(g)
    return jnp.stack([zero, zero, g], axis=-1)


def earth_rate_n(lat_rad: ArrayLike) -> jax.Array:
    """Earth's rotation rate with respect to inertial space, resolved in NED.

    Groves section 5.4: ``omega_ie_n = OMEGA_IE [cos L, 0, -sin L]``.

    Args:
        lat_rad: (...) geodetic latitude, rad.

    Returns:
        (..., 3) ``omega_ie_n`` in rad/s, NED.
    """
    lat_rad = jnp.asarray(lat_rad)
    return OMEGA_IE * jnp.stack(
        [jnp.cos(lat_rad), jnp.zeros_like(lat_rad), -jnp.sin(lat_rad)], axis=-1
    )


def transport_rate_n(lat_rad: ArrayLike, h_m: ArrayLike, v_n: ArrayLike) -> jax.Array:
    """Transport rate: angular rate of the NED frame with respect to ECEF, resolved in NED.

    Groves section 5.4: ``omega_en_n = [ve/(R_N+h), -vn/(R_M+h), -ve tan L/(R_N+h)]``, the rate at
    which the local-level frame turns as the vehicle moves over the curved Earth. The third
    component is singular at the poles, where the NED frame itself is undefined.

    Args:
        lat_rad: (...) geodetic latitude, rad.
        h_m: (...) ellipsoidal height, m.
        v_n: (..., 3) velocity with respect to the Earth, m/s, NED.

    Returns:
        (..., 3) ``omega_en_n`` in rad/s, NED.
    """
    v_n = jnp.asarray(v_n)
    R_M, R_N = radii(lat_rad)
    east_radius = R_N + h_m
    v_north, v_east = v_n[..., 0], v_n[..., 1]
    return jnp.stack(
        [
            v_east / east_radius,
            -v_north / (R_M + h_m),
            -v_east * jnp.tan(lat_rad) / east_radius,
        ],
        axis=-1,
    )


def geodetic_to_ecef(lat_rad: ArrayLike, lon_rad: ArrayLike, h_m: ArrayLike) -> jax.Array:
    """WGS84 geodetic coordinates to ECEF Cartesian position (Groves 2.112, exact).

    Args:
        lat_rad: (...) geodetic latitude, rad.
        lon_rad: (...) longitude, rad, east positive.
        h_m: (...) ellipsoidal height, m. The three broadcast together.

    Returns:
        (..., 3) ``r_e`` in m, ECEF.
    """
    lat_rad, lon_rad, h_m = jnp.broadcast_arrays(
        jnp.asarray(lat_rad), jnp.asarray(lon_rad), jnp.asarray(h_m)
    )
    sin_lat, cos_lat = jnp.sin(lat_rad), jnp.cos(lat_rad)
    R_N = WGS84_A / jnp.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    rho = (R_N + h_m) * cos_lat  # distance from the polar axis
    return jnp.stack(
        [
            rho * jnp.cos(lon_rad),
            rho * jnp.sin(lon_rad),
            ((1.0 - WGS84_E2) * R_N + h_m) * sin_lat,
        ],
        axis=-1,
    )


def ecef_to_geodetic(r_e: ArrayLike) -> tuple[jax.Array, jax.Array, jax.Array]:
    """ECEF Cartesian position to WGS84 geodetic coordinates.

    Bowring's (1976) iteration on the parametric (reduced) latitude ``u``, started from
    ``tan u = a z / (b p)`` and run a fixed ``_BOWRING_ITERATIONS`` times::

        tan L = (z + e'^2 b sin^3 u) / (p - e^2 a cos^3 u),   tan u = (1 - f) tan L

    followed by the height from the orthogonal projection onto the ellipsoid normal,
    ``h = p cos L + z sin L - a sqrt(1 - e^2 sin^2 L)``, which is first-order insensitive to the
    latitude error and well conditioned at every latitude. Atan2 forms keep both poles regular.
    The round-trip error against :func:`geodetic_to_ecef` is at the float64 floor (< 1e-8 m)
    for heights -500 m .. 30 km and far beyond.

    On the polar axis (``x = y = 0``) longitude is returned as 0, and the gradient with respect
    to ``x, y`` is finite (zero) there rather than NaN: the map has a cone point on the axis
    and no true derivative.

    Args:
        r_e: (..., 3) position in m, ECEF. Not valid within ~40 km of the Earth's centre (inside
            the evolute of the meridian ellipse).

    Returns:
        ``(lat_rad, lon_rad, h_m)``, each (...): geodetic latitude (rad), longitude in
        (-pi, pi] (rad) and ellipsoidal height (m).
    """
    r_e = jnp.asarray(r_e)
    x, y, z = r_e[..., 0], r_e[..., 1], r_e[..., 2]
    p2 = x**2 + y**2
    on_axis = p2 == 0.0
    # Double-where: sqrt and atan2 have infinite/NaN gradients at the axis, so they only ever
    # see safe operands and the axis value is substituted afterwards.
    p = jnp.where(on_axis, 0.0, jnp.sqrt(jnp.where(on_axis, 1.0, p2)))
    lon_rad = jnp.where(on_axis, 0.0, jnp.arctan2(y, jnp.where(on_axis, 1.0, x)))

    u = jnp.arctan2(WGS84_A * z, WGS84_B * p)
    lat_rad = u
    for _ in range(_BOWRING_ITERATIONS):
        lat_rad = jnp.arctan2(
            z + _EP2 * WGS84_B * jnp.sin(u) ** 3,
            p - WGS84_E2 * WGS84_A * jnp.cos(u) ** 3,
        )
        # tan u = (1 - f) tan L, written with sin/cos so it stays regular at the poles.
        u = jnp.arctan2((1.0 - WGS84_F) * jnp.sin(lat_rad), jnp.cos(lat_rad))

    sin_lat, cos_lat = jnp.sin(lat_rad), jnp.cos(lat_rad)
    h_m = p * cos_lat + z * sin_lat - WGS84_A * jnp.sqrt(1.0 - WGS84_E2 * sin_lat**2)
    return lat_rad, lon_rad, h_m


def dcm_en(lat_rad: ArrayLike, lon_rad: ArrayLike) -> jax.Array:
    """Direction cosine matrix from the local NED frame to ECEF.

    The columns are the north, east and down unit vectors at ``(lat, lon)`` resolved in ECEF, so
    ``v_e = C_en @ v_n``.

    Args:
        lat_rad: (...) geodetic latitude, rad.
        lon_rad: (...) longitude, rad (broadcasts with ``lat_rad``).

    Returns:
        (..., 3, 3) ``C_en``.
    """
    lat_rad, lon_rad = jnp.broadcast_arrays(jnp.asarray(lat_rad), jnp.asarray(lon_rad))
    sin_lat, cos_lat = jnp.sin(lat_rad), jnp.cos(lat_rad)
    sin_lon, cos_lon = jnp.sin(lon_rad), jnp.cos(lon_rad)
    zero = jnp.zeros_like(lat_rad)
    north = jnp.stack([-sin_lat * cos_lon, -sin_lat * sin_lon, cos_lat], axis=-1)
    east = jnp.stack([-sin_lon, cos_lon, zero], axis=-1)
    down = jnp.stack([-cos_lat * cos_lon, -cos_lat * sin_lon, -sin_lat], axis=-1)
    return jnp.stack([north, east, down], axis=-1)


def geodetic_to_ned(
    lat_rad: ArrayLike,
    lon_rad: ArrayLike,
    h_m: ArrayLike,
    origin: tuple[ArrayLike, ArrayLike, ArrayLike],
) -> jax.Array:
    """Geodetic position to the fixed local tangent plane ``t`` at ``origin``.

    ``r_t = C_en(origin)^T (r_e - r_e(origin))``: the axes are the origin's north, east and down
    directions, fixed to the Earth, so ``d`` is positive below the origin's tangent plane (not
    below the origin's height: the plane departs from the ellipsoid by ~r^2 / (2 R), 7.8 cm at
    1 km). Exact (no flat-Earth approximation).

    Args:
        lat_rad: (...) geodetic latitude, rad.
        lon_rad: (...) longitude, rad.
        h_m: (...) ellipsoidal height, m.
        origin: ``(lat0_rad, lon0_rad, h0_m)``, scalars or arrays broadcasting with the point.

    Returns:
        (..., 3) ``r_t`` in m, tangent-plane NED.
    """
    lat0_rad, lon0_rad, h0_m = origin
    d_e = geodetic_to_ecef(lat_rad, lon_rad, h_m) - geodetic_to_ecef(lat0_rad, lon0_rad, h0_m)
    return jnp.einsum("...ji,...j->...i", dcm_en(lat0_rad, lon0_rad), d_e)


def ned_to_geodetic(
    r_t: ArrayLike, origin: tuple[ArrayLike, ArrayLike, ArrayLike]
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Tangent-plane position at ``origin`` to geodetic coordinates; inverse of
    :func:`geodetic_to_ned`.

    Args:
        r_t: (..., 3) position in m, tangent-plane NED at ``origin``.
        origin: ``(lat0_rad, lon0_rad, h0_m)``, scalars or arrays broadcasting with ``r_t``.

    Returns:
        ``(lat_rad, lon_rad, h_m)``, each (...), as :func:`ecef_to_geodetic`.
    """
    lat0_rad, lon0_rad, h0_m = origin
    r_t = jnp.asarray(r_t)
    r_e = geodetic_to_ecef(lat0_rad, lon0_rad, h0_m) + jnp.einsum(
        "...ij,...j->...i", dcm_en(lat0_rad, lon0_rad), r_t
    )
    return ecef_to_geodetic(r_e)
