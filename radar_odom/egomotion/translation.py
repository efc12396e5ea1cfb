"""Translation: radial velocities from phase differences between chirp groups (Eq. 25-27).

For a static scatterer in direction u the phase of a range-Doppler cell advances between
groups u0 and u1 by ``4 pi T (u1 - u0) (u . v) / lambda`` (Eq. 26), v the radar velocity.
Its wrapped value fixes ``u . v`` up to one ambiguity period ``lambda / (2 T (u1 - u0))``,
chosen from a coarse value (the cell's Doppler bin, or a first velocity fit).

Real apertures (docs/method.md section 4.11, Eq. (M29)-(M33)). Channel c pairs a transmitter at
``t_c`` with a receiver at ``r_c``; its path to a static scatterer at ``s`` (radar frame,
from the origin) is ``L_c = |s - t_c| + |s - r_c|``, and in the radar frame the scatterer
moves as ``ds/dt = -v - omega x s``. For any element p, ``d|s - p|/dt = -e_p . (v + omega x p)``
exactly, with ``e_p = (s - p) / |s - p|`` (``omega x s`` and ``omega x (s - p)`` differ by
``omega x p``, and ``e_p`` is normal to ``omega x (s - p)``). The summed phase of a cell
(:func:`combined_phase_difference`, every channel with the same weight) therefore measures

    -(1/2) mean_c dL_c/dt = a . v + b . omega,
    a = mean_c (e_tc + e_rc) / 2,    b = mean_c (t_c x e_tc + r_c x e_rc) / 2        (*)

(:func:`aperture_effective_directions`, :func:`rotation_arms_m`). To first order in
``|p| / R`` (s = R u), ``e_p = u - P p / R`` with ``P = I - u u^T``, so
``a = u - P p_c / (2 R)`` and ``b . omega = u . (omega x p_c) / 2``, p_c the mean of the
virtual positions ``t_c + r_c``: the velocity terms depend only on the virtual centroid.
Where TX and RX physically are enters through ``s``: the angle fit returns the gradient of
the phases over the virtual positions, ``-grad L = S u - S g``, S the projector on the
array's span and ``g`` the least-squares gradient of the curvature
``(|P t_c|^2 + |P r_c|^2) / (2 R)`` over ``t_c + r_c`` (for product arrays
``g = (Sigma_t + Sigma_r)^+ (Sigma_t P t_bar + Sigma_r P r_bar) / R``, the aperture
covariances weighting the transmit and receive centroids), and the range bin measures
``mean_c L_c / 2``. With every transmitter at the origin, ``g = P p_c / R`` and (*) becomes
the classical ``u_fit + P p_c / (2 R)`` of :func:`effective_directions`; a transmitter
aperture displaced from the receivers by d shifts the fitted direction by about
``P d / R`` relative to that formula (50 mm/s per cell at 2 m for d = 3 cm at 10 m/s).
:func:`locate_scatterers` inverts the fit and the range exactly (by fixed-point iteration),
so (*) is evaluated at the scatterer itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from radar_odom.radar import RadarConfig

__all__ = [
    "combined_phase_difference",
    "ambiguity_period_mps",
    "resolve_ambiguity",
    "effective_directions",
    "rotation_phase_term_mps",
    "locate_scatterers",
    "aperture_effective_directions",
    "rotation_arms_m",
    "pattern_search_velocity",
]


def combined_phase_difference(z0: NDArray[np.complexfloating], z1: NDArray[np.complexfloating]) -> NDArray[np.float64]:
    """Phase of ``sum_p q_p / |q_p|``, ``q_p = Z_p(u1) conj(Z_p(u0))``, per cell (Eq. 25
    combined over channels with equal weights, docs/method.md Eq. (M35)), (k,) [rad].

    Each channel's phase difference counts once, whatever its power: the velocity model (*)
    of the module docstring is the plain mean over the channels (``a = mean_c (e_tc + e_rc) /
    2``). Across a wide aperture the channels' Doppler frequencies differ slightly, so their
    values at the cell's common frequency differ in magnitude, and a power-weighted sum
    (``sum_p q_p``) leans towards some channels' lines of sight: on isolated far scatterers
    seen by the AWR2243 cascade, noiseless, 0.115 mm/s rms in ``u . v`` against 0.021 with
    equal weights (the 8 x 8 URA: 0.0007 either way). A channel whose product is exactly zero
    adds nothing; a non-finite value makes the cell's phase NaN. The price: a weak channel
    with a corrupted phase now counts as much as a strong one (a dead channel is left out
    before, :func:`~radar_odom.egomotion.cells._drop_dead_channels`).

    Parameters
    ----------
    z0, z1 : (k, n_virtual) complex arrays
        Cell values of every channel in the groups at u0 and u1 (same cells, same channels).

    Returns
    -------
    (k,) array
        Wrapped phase in (-pi, pi] [rad]: the argument of the channels' ``P = Z(u1) / Z(u0)``
        (Eq. 25), each reduced to its phase, summed.
    """
    q = np.asarray(z1) * np.conj(np.asarray(z0))
    q = q.astype(np.result_type(q.dtype, np.complex64), copy=False)
    size = np.abs(q)
    unit = np.divide(q, size, out=np.zeros_like(q), where=size > 0)
    unit[~np.isfinite(q)] = np.nan
    return np.angle(np.sum(unit, axis=1)).astype(np.float64)


def ambiguity_period_mps(
    radar: RadarConfig, separation: int, wavelength_m: float | NDArray[np.float64] | None = None
) -> float | NDArray[np.float64]:
    """Period of ``u . v`` over which the phase difference wraps, ``lambda / (2 T (u1 - u0))`` [m/s].

    ``wavelength_m`` (scalar or per cell) defaults to the radar's centre wavelength.

    Parameters
    ----------
    radar : RadarConfig
        Gives the PRI T and the default wavelength.
    separation : int
        u1 - u0 in chirps.
    wavelength_m : float or (k,) array, optional
        Wavelength(s) [m].

    Returns
    -------
    float or (k,) array
        ``lambda / (2 T (u1 - u0))`` [m/s] (Eq. 26: one cycle of the phase).
    """
    lam = radar.wavelength_m if wavelength_m is None else wavelength_m
    return lam / (2 * radar.pri_s * separation)


def resolve_ambiguity(
    phase_rad: NDArray[np.float64],
    coarse_mps: NDArray[np.float64],
    radar: RadarConfig,
    separation: int,
    wavelength_m: float | NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """``u . v`` per cell from its wrapped phase difference and a coarse value (Eq. 26 inverted).

    The integer number of cycles is the one that brings the fine value nearest the coarse one.
    ``wavelength_m`` (per cell) is the cell's effective wavelength, see
    :func:`~radar_odom.dsp.range_doppler.effective_carrier_hz`.

    Parameters
    ----------
    phase_rad : (k,) array
        Wrapped phase differences (Eq. 25) [rad], e.g. from :func:`combined_phase_difference`.
    coarse_mps : (k,) array
        Coarse ``u . v`` per cell [m/s] (its Doppler bin, or a first velocity fit); must be
        within half an ambiguity period of the truth.
    radar : RadarConfig
        Gives the PRI and the default wavelength.
    separation : int
        u1 - u0 in chirps.
    wavelength_m : float or (k,) array, optional
        Wavelength(s) [m]; default the radar's centre wavelength.

    Returns
    -------
    (k,) array
        ``u . v`` [m/s]: ``phase * period / (2 pi)`` plus the whole number of periods
        (:func:`ambiguity_period_mps`) nearest the coarse value.
    """
    period = ambiguity_period_mps(radar, separation, wavelength_m)
    fine = phase_rad * period / (2 * np.pi)  # Eq. 26: phase = 4 pi T du (u . v) / lambda
    return fine + np.round((coarse_mps - fine) / period) * period


def effective_directions(
    directions: NDArray[np.float64], ranges_m: NDArray[np.float64], phase_centre_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Directions whose projection of v is what the summed phase measures (docs/method.md, Eq. (M31)).

    The angles refer to the array's phase centre p_c, while the path runs from the origin
    (transmitter) to the scatterer and back to the receivers, whose mean sits at p_c. The
    summed phase rate is then the mean of the two one-way rates, i.e. the projection of v
    on ``u + P p_c / (2 R)`` with ``P = I - u u^T``.

    Parameters
    ----------
    directions : (k, 3) array
        Unit directions u of the cells.
    ranges_m : (k,) array
        Ranges R of the cells [m].
    phase_centre_m : (3,) array
        Phase centre p_c in the radar frame [m] (zeros: no correction).

    Returns
    -------
    (k, 3) array
        ``u + P p_c / (2 R)`` (not unit vectors).
    """
    u = directions
    perp = phase_centre_m[None, :] - np.sum(u * phase_centre_m, axis=1, keepdims=True) * u
    return u + perp / (2 * ranges_m[:, None])


def rotation_phase_term_mps(
    directions: NDArray[np.float64], angular_velocity: NDArray[np.float64], phase_centre_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Part of the measured ``u . v`` that rotation adds, ``u . (omega x p_c) / 2`` per cell (k,) [m/s].

    Parameters
    ----------
    directions : (k, 3) array
        Unit directions u of the cells.
    angular_velocity : (3,) array
        Angular velocity omega in the radar frame [rad/s].
    phase_centre_m : (3,) array
        Phase centre p_c in the radar frame [m].

    Returns
    -------
    (k,) array
        ``u . (omega x p_c) / 2`` [m/s] (docs/method.md, Eq. (M31)).
    """
    return directions @ np.cross(angular_velocity, phase_centre_m) / 2


def _unit_rows(x: NDArray[np.float64]) -> NDArray[np.float64]:
    return x / np.linalg.norm(x, axis=-1, keepdims=True)


def _channel_paths_m(
    points_m: NDArray[np.float64], tx_m: NDArray[np.float64], rx_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Two-way paths ``|s - t_c| + |s - r_c|`` (k, n) for points (k, 3) and channels (n, 3)."""
    return np.linalg.norm(points_m[:, None, :] - tx_m[None], axis=-1) + np.linalg.norm(
        points_m[:, None, :] - rx_m[None], axis=-1
    )


def locate_scatterers(
    directions: NDArray[np.float64],
    ranges_m: NDArray[np.float64],
    tx_m: NDArray[np.float64],
    rx_m: NDArray[np.float64],
    iterations: int = 4,
) -> NDArray[np.float64]:
    """Scatterer positions from the origin that reproduce a cell's fitted direction and range.

    The angle fit returns the plane wave that best fits the channel phases, i.e. (in the
    array's span, S the projector on it) the least-squares gradient of ``-L_c`` over the
    virtual positions ``t_c + r_c``, with ``L_c = |s - t_c| + |s - r_c|``; the range bin
    measures ``mean_c L_c / 2``. The point s is found by the fixed-point iteration

        u <- unit(S u + S u_fit - grad(-L(s)) + normal part),   R <- R + R_fit - mean_c L_c(s) / 2,

    starting from ``s = R_fit u_fit``; each step shrinks the error by about ``|p| / R``.

    Parameters
    ----------
    directions : (k, 3) array
        Fitted unit directions u_fit (corrected to each cell's carrier).
    ranges_m : (k,) array
        Fitted ranges R_fit [m] (half the mean two-way path).
    tx_m, rx_m : (n, 3) arrays
        Transmitter and receiver position of each channel used by the fit [m].
    iterations : int
        Fixed-point steps (4 reach 1e-9 relative at |p| / R = 0.05).

    Returns
    -------
    (k, 3) array
        Scatterer positions s in the radar frame [m], from the origin.
    """
    virtual = tx_m + rx_m
    centred = virtual - virtual.mean(axis=0)
    _, sv, vt = np.linalg.svd(centred, full_matrices=False)
    span = vt[sv > 1e-9 * max(float(sv.max()), 1e-30)] if sv.size else np.zeros((0, 3))
    gradient = np.linalg.pinv(centred)  # (3, n): least-squares gradient over the virtual positions
    target = (directions @ span.T) @ span  # S u_fit
    u = np.array(directions, dtype=np.float64)
    r = np.array(ranges_m, dtype=np.float64)
    for _ in range(iterations):
        paths = _channel_paths_m(r[:, None] * u, tx_m, rx_m)
        fitted = -paths @ gradient.T  # (k, 3), in the span
        inplane = (u @ span.T) @ span + target - fitted
        normal = u - (u @ span.T) @ span
        norm_normal = np.linalg.norm(normal, axis=1, keepdims=True)
        want = np.sqrt(np.clip(1 - np.sum(inplane**2, axis=1, keepdims=True), 0.0, None))
        with np.errstate(invalid="ignore", divide="ignore"):
            normal = np.where(norm_normal > 0, normal * want / norm_normal, normal)
        u = _unit_rows(inplane + normal)
        r = r + ranges_m - paths.mean(axis=1) / 2
    return r[:, None] * u


def aperture_effective_directions(
    points_m: NDArray[np.float64], tx_m: NDArray[np.float64], rx_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``a = mean_c (e_tc + e_rc) / 2`` per cell (k, 3): what the summed phase projects v on.

    Parameters
    ----------
    points_m : (k, 3) array
        Scatterer positions s from the origin [m] (e.g. :func:`locate_scatterers`).
    tx_m, rx_m : (n, 3) arrays
        Transmitter and receiver position of each channel [m].

    Returns
    -------
    (k, 3) array
        ``a`` of the module docstring's (*), ``e_p = (s - p) / |s - p|`` (not unit vectors).
    """
    e_t = _unit_rows(points_m[:, None, :] - tx_m[None])
    e_r = _unit_rows(points_m[:, None, :] - rx_m[None])
    return (e_t + e_r).mean(axis=1) / 2


def rotation_arms_m(
    points_m: NDArray[np.float64], tx_m: NDArray[np.float64], rx_m: NDArray[np.float64]
) -> NDArray[np.float64]:
    """``b = mean_c (t_c x e_tc + r_c x e_rc) / 2`` per cell (k, 3) [m]: rotation adds ``b . omega``.

    Parameters
    ----------
    points_m : (k, 3) array
        Scatterer positions s from the origin [m].
    tx_m, rx_m : (n, 3) arrays
        Transmitter and receiver position of each channel [m].

    Returns
    -------
    (k, 3) array
        ``b`` of the module docstring's (*); to first order ``p_c x u / 2``, so that
        ``b . omega = u . (omega x p_c) / 2`` (:func:`rotation_phase_term_mps`).
    """
    e_t = _unit_rows(points_m[:, None, :] - tx_m[None])
    e_r = _unit_rows(points_m[:, None, :] - rx_m[None])
    return (np.cross(tx_m[None], e_t) + np.cross(rx_m[None], e_r)).mean(axis=1) / 2


def pattern_search_velocity(
    ratios: NDArray[np.complexfloating],
    directions: NDArray[np.float64],
    radar: RadarConfig,
    separation: int,
    start: NDArray[np.float64],
    offsets_mps: NDArray[np.float64] | None = None,
    wavelength_m: float | NDArray[np.float64] | None = None,
    initial_mesh_mps: float = 0.05,
    min_mesh_mps: float = 1e-7,
    max_iterations: int = 400,
) -> tuple[NDArray[np.float64], dict[str, Any]]:
    """Minimise the Eq. 27 cost ``sum_k sum_p |Q_k(v) - P_kp|^2`` by generalized pattern search.

    Parameters
    ----------
    ratios : (k, n_virtual) complex array
        ``P_kp = Z_p(u1) / Z_p(u0)`` (Eq. 25), normalised to unit modulus.
    directions : (k, 3) array
        Directions used in the model Q (Eq. 26).
    radar : RadarConfig
        Gives the PRI T and the default wavelength.
    separation : int
        u1 - u0 in chirps.
    start : (3,) array
        Initial point [m/s], e.g. the Doppler-based fit, inside the right ambiguity basin.
    offsets_mps : (k,) array, optional
        Known additions to ``u . v`` per cell (the rotation term) [m/s], added to the
        model's ``u . v``.
    wavelength_m : float or (k,) array, optional
        Wavelength(s) [m]; default the radar's centre wavelength.
    initial_mesh_mps : float
        Initial mesh size [m/s].
    min_mesh_mps : float
        The search stops when the mesh falls below this [m/s].
    max_iterations : int
        Polls at most.

    Returns
    -------
    velocity : (3,) array
        (vx, vy, vz) [m/s].
    info : dict
        ``iterations`` and final ``cost`` (Eq. 27, dimensionless).

    Notes
    -----
    Poll the 6 points ``v +- mesh e_i``; move to the best improving one and double the
    mesh (at most 1 m/s), else halve it; stop below ``min_mesh_mps``. The model is
    ``Q_k = exp(j 4 pi T (u1 - u0) (u_k . v + offset_k) / lambda)`` (Eq. 26).
    """
    lam = radar.wavelength_m if wavelength_m is None else wavelength_m
    scale = 4 * np.pi * radar.pri_s * separation / lam  # Eq. 26
    offsets = np.zeros(directions.shape[0]) if offsets_mps is None else offsets_mps

    def cost(v: NDArray[np.float64]) -> NDArray[np.float64]:
        phase = scale * (np.atleast_2d(v) @ directions.T + offsets)  # (n, k)
        q = np.exp(1j * phase)[:, :, None]
        return np.sum(np.abs(q - ratios[None]) ** 2, axis=(1, 2))  # Eq. 27

    v = np.array(start, dtype=np.float64)
    best = float(cost(v)[0])
    mesh = initial_mesh_mps
    polls = np.vstack([np.eye(3), -np.eye(3)])
    it = 0
    for it in range(1, max_iterations + 1):
        candidates = v + mesh * polls
        values = cost(candidates)
        j = int(np.argmin(values))
        if values[j] < best:
            v, best = candidates[j], float(values[j])
            mesh = min(mesh * 2, 1.0)
        else:
            mesh /= 2
            if mesh < min_mesh_mps:
                break
    return v, {"iterations": it, "cost": best}
