"""``radar-odom odometry``: a recording of detections in, a trajectory and its metrics out.

:func:`run_odometry` streams the scans of a :mod:`radar_odom.datasets` recording through
:func:`radar_odom.planar_odometry.run_planar_odometry` and writes into one output folder
(written beside the target and renamed into place only when complete, as the main job's)::

    trajectory.tum      vehicle poses (t x y z qx qy qz qw), one per scan, through the
                        reference's pose at the first scan it covers when there is one,
                        else from the origin
    trajectory.cov      each pose's (6, 6) covariance, row by row (x y z, rotations; the
                        planar filter's lower bound, see radar_odom.planar_odometry)
    estimates.jsonl     one line per scan: time, radar, the scan's own velocity fit with its
                        covariance and validity, and the filter's twist with its covariance
    ground_truth.tum    the reference poses at the scans' times (shifted by the evaluation's
                        time offset), when the recording has a reference
    results.json        metrics, the evaluation's time offset, run time and memory
    settings.json       the configuration of the run
    trajectory.png      bird's-eye view and yaw rate against time (unless figures are off)

Only the metrics look at the ground truth: the trajectory is computed from the radar data
alone. The recording's time stamps and its reference may be offset (RadarScenes: about
0.1 s); the offset that best aligns the estimated forward speed with the reference's is
estimated for the metrics only and reported beside them.
"""

from __future__ import annotations

import json
import math
import os
import resource
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from radar_odom.datasets.base import Dataset, GroundTruth
from radar_odom.errors import ConfigError, DataFormatError
from radar_odom.planar_odometry import FilterConfig, PlanarTwistFilter, ScanVelocityConfig, run_planar_odometry
from radar_odom.scan_registration import RegistrationConfig

__all__ = ["OdometryJob", "estimate_time_offset", "planar_metrics", "run_odometry"]

_OFFSET_SEARCH_S = 0.5
"""Largest |time offset| between the recording's stamps and its reference searched [s]."""
_OFFSET_STEP_S = 0.005


@dataclass(frozen=True)
class OdometryJob:
    """What :func:`run_odometry` runs: the time span and the two stages' settings."""

    start_s: float | None = None
    """First scan time [s] (default the recording's start)."""
    duration_s: float | None = None
    """Length of the span [s] (default to the end)."""
    scan: ScanVelocityConfig = field(default_factory=ScanVelocityConfig)
    filter: FilterConfig = field(default_factory=FilterConfig)
    registration: RegistrationConfig | None = field(default_factory=RegistrationConfig)
    """How consecutive scans of a radar are registered for a yaw rate; None: the Doppler alone."""

    def __post_init__(self) -> None:
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"OdometryJob.duration_s must be positive, got {self.duration_s!r}")
        if self.start_s is not None and not math.isfinite(self.start_s):
            raise ConfigError(f"OdometryJob.start_s must be finite, got {self.start_s!r}")


def estimate_time_offset(
    times_s: NDArray[np.float64], forward_speed_mps: NDArray[np.float64], truth: GroundTruth
) -> float:
    """The shift ``tau`` [s] minimising ``sum (v_est(t) - v_ref(t + tau))^2`` (grid of 5 ms in +-0.5 s).

    For the metrics only: it aligns the reference's clock with the recording's.
    """
    grid = np.arange(-_OFFSET_SEARCH_S, _OFFSET_SEARCH_S + _OFFSET_STEP_S / 2, _OFFSET_STEP_S)
    inside = (times_s > truth.times_s[0] + _OFFSET_SEARCH_S) & (times_s < truth.times_s[-1] - _OFFSET_SEARCH_S)
    if np.count_nonzero(inside) < 10:
        return 0.0
    t, v = times_s[inside], forward_speed_mps[inside]
    cost = [float(np.mean((v - np.interp(t + tau, truth.times_s, truth.forward_speed_mps)) ** 2)) for tau in grid]
    return float(grid[int(np.argmin(cost))])


def _truth_planar(truth: GroundTruth, times_s: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n, 3) reference (x, y, yaw) interpolated at ``times_s`` (yaw unwrapped)."""
    yaw = np.unwrap(np.arctan2(truth.poses[:, 1, 0], truth.poses[:, 0, 0]))
    return np.column_stack([
        np.interp(times_s, truth.times_s, truth.poses[:, 0, 3]),
        np.interp(times_s, truth.times_s, truth.poses[:, 1, 3]),
        np.interp(times_s, truth.times_s, yaw),
    ])


def _compose(start: NDArray[np.float64], relative: NDArray[np.float64]) -> NDArray[np.float64]:
    """Planar poses ``start * relative`` ((3,) and (n, 3) -> (n, 3))."""
    c, s = math.cos(start[2]), math.sin(start[2])
    return np.column_stack([
        start[0] + c * relative[:, 0] - s * relative[:, 1],
        start[1] + s * relative[:, 0] + c * relative[:, 1],
        start[2] + relative[:, 2],
    ])


def _anchored(rel: NDArray[np.float64], times_s: NDArray[np.float64], truth: GroundTruth | None,
              offset_s: float) -> tuple[NDArray[np.float64], float]:
    """The trajectory placed in the reference's world: it passes through the reference's pose at
    the first scan the reference covers (the origin without a reference); returns the poses and
    the yaw of the rotation applied."""
    if truth is None:
        return rel.copy(), 0.0
    inside = np.flatnonzero(times_s + offset_s >= truth.times_s[0])
    k0 = int(inside[0]) if inside.size else 0
    anchor = _truth_planar(truth, times_s[k0 : k0 + 1] + offset_s)[0]
    c, s = math.cos(rel[k0, 2]), math.sin(rel[k0, 2])
    d = rel - rel[k0]
    local = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]])  # rel[k0]^-1 rel
    return _compose(anchor, local), float(anchor[2] - rel[k0, 2])


_YAW_WINDOWS_S = (1.0, 10.0)


def _window_rmse(t: NDArray[np.float64], err: NDArray[np.float64], window_s: float) -> float:
    """RMS over consecutive windows of ``window_s`` of the error's mean in each (NaN if fewer than 2)."""
    index = np.floor((t - t[0]) / window_s).astype(np.int64)
    counts = np.bincount(index)
    means = np.bincount(index, weights=err)[counts > 0] / counts[counts > 0]
    return float(np.sqrt(np.mean(means**2))) if means.size >= 2 else math.nan


def planar_metrics(
    times_s: NDArray[np.float64],
    poses: NDArray[np.float64],
    twists: NDArray[np.float64],
    twist_covariances: NDArray[np.float64],
    truth: GroundTruth,
    offset_s: float,
    pose_covariances: NDArray[np.float64] | None = None,
) -> dict[str, Any]:
    """Metrics of a planar trajectory against the reference at ``times_s + offset_s``.

    ``poses`` (n, 3) start at the reference's pose at the first time. Returns a dict of
    floats (NaN where undefined): forward-speed and yaw-rate RMSE, the yaw rate's mean error,
    the twist's NEES (v_x, omega), with ``pose_covariances`` (n, 3, 3) the planar pose's NEES
    (x, y, yaw), APE (unaligned and SE(3)-aligned, by evo), RPE over 100 m
    and over 1 s, and the KITTI-style drift over 100-800 m (by evo). The yaw rate's error is
    also given averaged over consecutive windows of 1 and 10 s (``yaw_rate_window_rmse_radps``):
    the part of it that turns the heading, apart from the scan-to-scan jitter.
    """
    from radar_odom.fusion.trajectory import Trajectory
    from radar_odom.metrics import KITTI_SEGMENTS_M, drift_percent, evo_ape, evo_rpe, evo_rpe_by_distance
    from radar_odom.scenes.radarscenes import planar_pose_matrices

    t_ref = times_s + offset_s
    inside = (t_ref >= truth.times_s[0]) & (t_ref <= truth.times_s[-1])
    if np.count_nonzero(inside) < 3:
        raise DataFormatError(
            f"metrics: {np.count_nonzero(inside)} scan(s) at {times_s[0]:.3f}-{times_s[-1]:.3f} s lie within the "
            f"reference's {truth.times_s[0]:.3f}-{truth.times_s[-1]:.3f} s; the metrics need 3"
        )
    keep = inside & np.r_[True, np.diff(times_s) > 0]  # TUM needs strictly increasing times
    t, est, tw, cov = times_s[keep], poses[keep], twists[keep], twist_covariances[keep]
    ref = _truth_planar(truth, t + offset_s)
    pose_nees = math.nan
    if pose_covariances is not None:
        d = est - ref
        pc = pose_covariances[keep]
        ok = np.linalg.eigvalsh(pc)[:, 0] > 1e-15  # the first pose has none
        if np.any(ok):
            pose_nees = float(np.mean(np.einsum("ki,kij,kj->k", d[ok], np.linalg.inv(pc[ok]), d[ok])))
    speed, yaw_rate = truth.interpolate(t + offset_s)
    e_speed, e_yaw = tw[:, 0] - speed, tw[:, 2] - yaw_rate
    err = np.column_stack([e_speed, e_yaw])
    block = cov[:, [0, 2]][:, :, [0, 2]]
    nees = np.einsum("ki,kij,kj->k", err, np.linalg.inv(block), err)
    est_traj = Trajectory(t, planar_pose_matrices(est[:, 0], est[:, 1], est[:, 2]))
    ref_traj = Trajectory(t, planar_pose_matrices(ref[:, 0], ref[:, 1], ref[:, 2]))
    distance = float(np.sum(np.hypot(np.diff(ref[:, 0]), np.diff(ref[:, 1]))))
    drift, per_length = drift_percent(est_traj, ref_traj, KITTI_SEGMENTS_M)
    per_second = int(np.clip(round(1.0 / max(float(np.median(np.diff(t))), 1e-6)), 1, len(t) - 1))
    try:
        ape_aligned = evo_ape(est_traj, ref_traj, align=True)
    except DataFormatError:  # a straight reference: the alignment is undefined
        ape_aligned = math.nan
    return {
        "scans_evaluated": int(len(t)),
        "distance_m": distance,
        "forward_speed_rmse_mps": float(np.sqrt(np.mean(e_speed**2))),
        "yaw_rate_rmse_radps": float(np.sqrt(np.mean(e_yaw**2))),
        "yaw_rate_mean_error_radps": float(np.mean(e_yaw)),
        "yaw_rate_window_rmse_radps": {f"{w:g}": _window_rmse(t, e_yaw, w) for w in _YAW_WINDOWS_S},
        "lateral_speed_mean_mps": float(np.mean(tw[:, 1])),
        "twist_nees_mean": float(np.mean(nees)),
        "twist_nees_dof": 2,
        "pose_nees_mean": pose_nees,
        "pose_nees_dof": 3,
        "ape_m": evo_ape(est_traj, ref_traj, align=False),
        "ape_aligned_m": ape_aligned,
        "final_position_error_m": float(np.hypot(*(est[-1, :2] - ref[-1, :2]))),
        "final_yaw_error_rad": float(est[-1, 2] - ref[-1, 2]),
        "rpe_100m_m": evo_rpe_by_distance(est_traj, ref_traj, 100.0),
        "rpe_1s_m": evo_rpe(est_traj, ref_traj, delta_frames=per_second),
        "drift_percent": drift,
        "drift_percent_by_length": {f"{k:g}": v for k, v in per_length.items()},
    }


def _settings(dataset: Dataset, job: OdometryJob) -> dict[str, Any]:
    return {
        "input": str(getattr(dataset, "name", "")),
        "loader": type(dataset).__name__,
        "mountings": {str(k): asdict(m) for k, m in dataset.mountings.items()},
        "start_s": job.start_s,
        "duration_s": job.duration_s,
        "scan": asdict(job.scan),
        "filter": asdict(job.filter),
        "registration": None if job.registration is None else asdict(job.registration),
    }


def _figure(path: Path, t: NDArray[np.float64], poses: NDArray[np.float64], yaw_rate: NDArray[np.float64],
            ref: NDArray[np.float64] | None, ref_rate: NDArray[np.float64] | None) -> Path:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from radar_odom.atomic import atomic_path

    fig = Figure(figsize=(11, 5))
    FigureCanvasAgg(fig)
    ax, bx = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    if ref is not None:
        ax.plot(ref[:, 0], ref[:, 1], "k-", lw=1.5, label="reference")
    ax.plot(poses[:, 0], poses[:, 1], "C0-", lw=1.0, label="radar odometry (online)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="best")
    if ref_rate is not None:
        bx.plot(t, ref_rate, "k-", lw=1.2, label="reference")
    bx.plot(t, yaw_rate, "C0-", lw=0.6, label="radar odometry")
    bx.set_xlabel("time [s]")
    bx.set_ylabel("yaw rate [rad/s]")
    bx.legend(loc="best")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    return path


def _peak_memory_mib() -> float:
    """Peak resident memory of this process so far [MiB] (``ru_maxrss`` is in KiB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_odometry(
    dataset: Dataset,
    out: str | os.PathLike[str],
    job: OdometryJob | None = None,
    overwrite: bool = False,
    progress: bool = False,
    figures: bool = True,
    label: str | None = None,
    option: str = "overwrite=True",
    reference: GroundTruth | None = None,
) -> dict[str, Any]:
    """Run the online odometry over a recording and write the output folder (module docstring).

    ``wall_s`` and ``peak_memory_mib`` in the results cover the whole call up to writing
    ``results.json`` (the scans, the metrics, the files and the figure); ``label`` and
    ``option`` name the folder and the overwrite switch in the errors (the CLI: ``--out DIR``,
    ``--overwrite``). ``reference`` replaces the recording's own reference (e.g.
    :func:`radar_odom.datasets.read_tum_reference`). A span that the reference covers with fewer than 3 scans still writes
    its trajectory; its ``metrics`` are None with the reason in ``metrics_reason``.

    Returns
    -------
    dict
        The contents of ``results.json``.

    Raises
    ------
    ConfigError
        ``out`` cannot take the run (see :func:`radar_odom.report.check_output_folder`), or the
        span holds no scan.
    """
    from radar_odom.report import _staged_folder, check_output_folder

    job = job or OdometryJob()
    out_path = Path(out).expanduser()
    clock = time.perf_counter()
    check_output_folder(out_path, overwrite, label, option)
    start = dataset.start_s if job.start_s is None else job.start_s
    stop = None if job.duration_s is None else start + job.duration_s
    truth = reference if reference is not None else dataset.ground_truth()
    times, poses, twists, covs, pose_covs = [], [], [], [], []
    compliance = (job.filter.vehicle.slip_compliance_rad_per_mps2, job.filter.compliance_std_rad_per_mps2)
    n_valid = n_accepted = n_registered = 0
    with _staged_folder(out_path, overwrite) as stage:
        scans = dataset.scans(start, stop)
        if progress:
            from tqdm.auto import tqdm

            scans = tqdm(scans, desc="scans", unit="scan")
        twist_filter = PlanarTwistFilter(dataset.mountings, job.filter, registrations=job.registration is not None)
        with open(stage / "estimates.jsonl", "w", encoding="utf-8") as lines:
            for rec in run_planar_odometry(
                scans, dataset.mountings, job.scan, twist_filter=twist_filter, registration=job.registration
            ):
                u = rec.update
                times.append(u.time_s)
                poses.append(rec.pose)
                twists.append(u.twist)
                covs.append(u.covariance)
                pose_covs.append(rec.pose_covariance)
                compliance = u.compliance
                n_valid += u.scan.valid
                n_accepted += u.accepted
                n_registered += u.registration_accepted
                reg = u.registration
                lines.write(json.dumps({
                    "time_s": u.time_s,
                    "sensor_id": u.scan.sensor_id,
                    "scan_valid": u.scan.valid,
                    "scan_reason": u.scan.reason,
                    "scan_velocity_mps": u.scan.velocity_mps.tolist(),
                    "scan_covariance": u.scan.covariance.tolist(),
                    "scan_inliers": u.scan.n_inliers,
                    "scan_detections": u.scan.n_detections,
                    "accepted": u.accepted,
                    "nis": None if math.isnan(u.nis) else u.nis,
                    "twist": u.twist.tolist(),
                    "twist_covariance": u.covariance.tolist(),
                    "cornering_compliance": list(u.compliance),
                    "registration": None if reg is None else {
                        "yaw_rate_radps": reg.yaw_rate_radps, "std_radps": reg.std_radps,
                        "interval_s": reg.interval_s, "pairs": reg.n_pairs,
                        "azimuth_sweep_rad": reg.azimuth_sweep_rad, "accepted": u.registration_accepted,
                    },
                }) + "\n")
        if not times:
            raise ConfigError(
                f"odometry: no scan between {start:.3f} s and {'the end' if stop is None else f'{stop:.3f} s'}; "
                f"the recording's scans run from {dataset.start_s:.3f} to {dataset.stop_s:.3f} s"
            )
        t = np.asarray(times)
        rel, tw, cv = np.asarray(poses), np.asarray(twists), np.asarray(covs)
        offset = estimate_time_offset(t, tw[:, 0], truth) if truth is not None else 0.0
        absolute, turn_yaw = _anchored(rel, t, truth, offset)
        results: dict[str, Any] = {
            "scans": int(t.size),
            "scans_valid": int(n_valid),
            "scans_accepted": int(n_accepted),
            "registrations_accepted": int(n_registered),
            "span_s": float(t[-1] - t[0]),
            "cornering_compliance": {"estimate": compliance[0], "std": compliance[1]},
            "calibration": {
                "mounting_yaw_error_rad": {
                    str(sid): {"estimate": e, "std": sd} for sid, (e, sd) in twist_filter.mounting_yaw_errors.items()
                },
                "doppler_yaw_rate_error_radps": dict(zip(("estimate", "std"), twist_filter.doppler_yaw_rate_bias))
                if job.registration is not None else None,
                "note": "mounting_yaw_error_rad: each radar's yaw error relative to the radars' mean (the mean "
                "is not observable), add it to the mounting's yaw; doppler_yaw_rate_error_radps: the Doppler's "
                "slowly varying yaw-rate error at the last scan, from the registrations",
            },
            "evaluation_time_offset_s": offset if truth is not None else None,
            "reference": None if truth is None else truth.source,
        }
        c, s_ = math.cos(turn_yaw), math.sin(turn_yaw)
        turn = np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])
        pose_world = turn @ np.asarray(pose_covs) @ turn.T
        _write_trajectory(stage, t, absolute, pose_world)
        ref = ref_rate = None
        if truth is not None:
            try:
                results["metrics"] = planar_metrics(t, absolute, tw, cv, truth, offset, pose_world)
                # The same at no time offset: what the recording's own stamps give.
                zero = planar_metrics(t, _anchored(rel, t, truth, 0.0)[0], tw, cv, truth, 0.0)
                results["metrics_at_zero_offset"] = {
                    k: zero[k] for k in ("forward_speed_rmse_mps", "yaw_rate_rmse_radps", "yaw_rate_mean_error_radps",
                                         "drift_percent", "ape_m", "rpe_100m_m")
                }
            except DataFormatError as exc:
                results["metrics"], results["metrics_reason"] = None, str(exc)
            inside = (t + offset >= truth.times_s[0]) & (t + offset <= truth.times_s[-1])
            if np.any(inside):
                ref = _truth_planar(truth, t + offset)
                ref_rate = truth.interpolate(t + offset)[1]
                _write_tum(stage / "ground_truth.tum", t[inside], ref[inside])
        if figures:
            _figure(stage / "trajectory.png", t, absolute, tw[:, 2], ref, ref_rate)
        wall = time.perf_counter() - clock
        results["wall_s"] = wall
        results["real_time_factor"] = float((t[-1] - t[0]) / wall) if wall > 0 else math.inf
        results["peak_memory_mib"] = _peak_memory_mib()
        (stage / "results.json").write_text(json.dumps(_jsonable(results), indent=2) + "\n", encoding="utf-8")
        (stage / "settings.json").write_text(json.dumps(_jsonable(_settings(dataset, job)), indent=2) + "\n", encoding="utf-8")
    return results


def _jsonable(value: Any) -> Any:
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _write_tum(path: Path, t: NDArray[np.float64], planar: NDArray[np.float64]) -> None:
    yaw = planar[:, 2]
    table = np.column_stack([t, planar[:, 0], planar[:, 1], np.zeros_like(t), np.zeros_like(t),
                             np.zeros_like(t), np.sin(yaw / 2), np.cos(yaw / 2)])
    np.savetxt(path, table, fmt="%.9f", header="t x y z qx qy qz qw")


def _write_trajectory(stage: Path, t: NDArray[np.float64], planar: NDArray[np.float64], pose_cov: NDArray[np.float64]) -> None:
    """trajectory.tum and trajectory.cov: the planar (x, y, yaw) covariance in the 6 x 6 of
    (x, y, z, rotations about x, y, z); z, roll and pitch are not estimated (held at 0, variance 0).
    The planar covariance is in the world frame's x, y and the yaw."""
    _write_tum(stage / "trajectory.tum", t, planar)
    full = np.zeros((t.size, 6, 6))
    idx = np.array([0, 1, 5])
    full[:, idx[:, None], idx[None, :]] = pose_cov
    np.savetxt(stage / "trajectory.cov", np.column_stack([t, full.reshape(t.size, 36)]), fmt="%.9g",
               header="t_s then the 6x6 pose covariance row by row (x y z [m], rx ry rz [rad]); planar: z, rx, ry unestimated")
