"""Translation: radial velocities from phase differences between chirp groups (Eq. 25-27).

For a static scatterer in direction u the phase of a range-Doppler cell advances between
groups u0 and u1 by ``4 pi T (u1 - u0) (u . v) / lambda`` (Eq. 26), v the radar velocity.
Its wrapped value fixes ``u . v`` up to one ambiguity period ``lambda / (2 T (u1 - u0))``,
chosen from a coarse value (the cell's Doppler bin, or a first velocity fit).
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
    "pattern_search_velocity",
]


def combined_phase_difference(z0: NDArray[np.complexfloating], z1: NDArray[np.complexfloating]) -> NDArray[np.float64]:
    """Phase of ``sum_p Z_p(u1) conj(Z_p(u0))`` per cell (Eq. 25 combined over channels), (k,) [rad].

    Parameters
    ----------
    z0, z1 : (k, n_virtual) complex arrays
        Cell values of every channel in the groups at u0 and u1 (same cells, same channels).

    Returns
    -------
    (k,) array
        Wrapped phase in (-pi, pi] [rad]: the argument of ``P = Z(u1) / Z(u0)`` (Eq. 25)
        combined over the channels with weights ``|Z(u0)|^2``.
    """
    return np.angle(np.sum(z1 * np.conj(z0), axis=1)).astype(np.float64)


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
    """Directions whose projection of v is what the summed phase measures (METHOD.md section 6).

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
        ``u . (omega x p_c) / 2`` [m/s] (METHOD.md section 6, phase centre).
    """
    return directions @ np.cross(angular_velocity, phase_centre_m) / 2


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
