"""`radar-odom odometry` on a RadarScenes sequence with its defaults and with each model term changed.

    RADARSCENES_DIR=... python evaluation/recording_odometry_variants.py [--sequence DIR]

Rows: the defaults; the Doppler alone (no scan-to-scan registration); registrations with a
wider azimuth-sweep limit, with twice their model error, and solving the translation too; the
yaw rate a random walk instead of the yaw acceleration an Ornstein-Uhlenbeck process, with and
without registrations; without the relative mounting yaws; without the azimuth-scale term of the
scans' covariance; without (and with another value of) the slip uncertainty in the lateral
speed's process noise; without the slip's mean, and without both; with the cornering
compliance learned by the filter; with the compliance given (0.0045 rad per m/s^2,
what ``evaluation/side_slip_fit.py`` fits on the drive's reference poses, so not an
independent result); the side-looking radars only; the front radars only. Writes
``evaluation/results/recording_odometry_variants.md`` and, for the defaults, the run's
``results.json``, ``settings.json`` and ``trajectory.png`` under
``evaluation/results/odometry/<sequence>/`` (the trajectories, derived from the data set,
are not kept).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _bench import RESULTS, machine, write_result  # noqa: E402
from _scenes import scene_source  # noqa: E402

from radar_odom.datasets import RadarScenesDataset  # noqa: E402
from radar_odom.fusion.base import VehicleModel  # noqa: E402
from radar_odom.recording_odometry import OdometryJob, run_odometry  # noqa: E402


class _OnlySensors:
    """A dataset restricted to some radars (for the variant rows)."""

    def __init__(self, inner: RadarScenesDataset, sensors: set[int]) -> None:
        self._inner, self._sensors, self.name = inner, sensors, inner.name

    @property
    def mountings(self):
        return {k: v for k, v in self._inner.mountings.items() if k in self._sensors}

    @property
    def start_s(self):
        return self._inner.start_s

    @property
    def stop_s(self):
        return self._inner.stop_s

    def scans(self, start_s=None, stop_s=None):
        return (s for s in self._inner.scans(start_s, stop_s) if s.sensor_id in self._sensors)

    def ground_truth(self):
        return self._inner.ground_truth()


def _vehicle(job: OdometryJob, **vehicle: float) -> OdometryJob:
    """The job with its filter's vehicle statement changed."""
    return replace(job, filter=replace(job.filter, vehicle=VehicleModel(**vehicle)))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.strip().splitlines()[0])
    p.add_argument("--sequence", default=None, help="a sequence folder (default: RADARSCENES_DIR/sequence_105)")
    a = p.parse_args()
    sequence = Path(a.sequence or scene_source("sequence_105"))
    base = OdometryJob()
    variants = [
        ("defaults", base, None),
        ("Doppler alone, no registration (`--no-registration`)", replace(base, registration=None), None),
        ("registrations up to an azimuth sweep of 0.08 rad (`max_azimuth_sweep_rad=0.08`)",
         replace(base, registration=replace(base.registration, max_azimuth_sweep_rad=0.08)), None),
        ("registrations' model error doubled (`yaw_model_error_rad=0.004`)",
         replace(base, registration=replace(base.registration, yaw_model_error_rad=0.004)), None),
        ("registrations solving the translation too (`translation_from_doppler=False`)",
         replace(base, registration=replace(base.registration, translation_from_doppler=False)), None),
        ("yaw rate a random walk, 0.02 (rad/s)^2/s (`yaw_acceleration_std_radps2=0`)",
         replace(base, filter=replace(base.filter, yaw_acceleration_std_radps2=0.0)), None),
        ("Doppler alone, yaw rate a random walk (the defaults before registration)",
         replace(base, registration=None, filter=replace(base.filter, yaw_acceleration_std_radps2=0.0)), None),
        ("mounting yaws not estimated (`mounting_yaw_std_rad=0`)",
         replace(base, filter=replace(base.filter, mounting_yaw_std_rad=0.0)), None),
        ("no azimuth-scale term (`azimuth_scale_std=0`)", replace(base, scan=replace(base.scan, azimuth_scale_std=0.0)), None),
        ("no compliance uncertainty (`VehicleModel(slip_compliance_std_rad_per_mps2=1e-9)`)", _vehicle(base, slip_compliance_std_rad_per_mps2=1e-9), None),
        ("compliance uncertainty 0.0045", _vehicle(base, slip_compliance_std_rad_per_mps2=0.0045), None),
        ("compliance learned (`compliance_std_rad_per_mps2=0.005`)",
         replace(base, filter=replace(base.filter, compliance_std_rad_per_mps2=0.005)), None),
        ("no slip mean (`--cornering-compliance 0`)", _vehicle(base, slip_compliance_rad_per_mps2=0.0), None),
        ("no slip mean nor uncertainty", _vehicle(base, slip_compliance_rad_per_mps2=0.0, slip_compliance_std_rad_per_mps2=1e-9), None),
        ("compliance given, 0.0045 (*)", _vehicle(base, slip_compliance_rad_per_mps2=0.0045), None),
        ("side radars only (1, 4)", base, {1, 4}),
        ("front radars only (2, 3)", base, {2, 3}),
    ]
    rows = []
    keep = RESULTS / "odometry" / sequence.name
    for k, (name, job, sensors) in enumerate(variants):
        data = RadarScenesDataset(sequence)
        if sensors is not None:
            data = _OnlySensors(data, sensors)
        with tempfile.TemporaryDirectory() as tmp:
            res = run_odometry(data, Path(tmp) / "run", job, figures=k == 0)
            if k == 0:
                keep.mkdir(parents=True, exist_ok=True)
                for f in ("results.json", "settings.json", "trajectory.png"):
                    shutil.copyfile(Path(tmp) / "run" / f, keep / f)
        m = res["metrics"]
        if k == 0:
            yaws = res["calibration"]["mounting_yaw_error_rad"]
            registrations, scans = res["registrations_accepted"], res["scans"]
            calibration = ", ".join(f"radar {s}: {1e3 * v['estimate']:+.2f} +- {1e3 * v['std']:.2f}" for s, v in yaws.items())
        rows.append(
            f"| {name} | {m['yaw_rate_rmse_radps']:.4f} | {m['yaw_rate_window_rmse_radps']['1']:.4f} / "
            f"{m['yaw_rate_window_rmse_radps']['10']:.4f} | {m['yaw_rate_mean_error_radps']:+.4f} | "
            f"{m['forward_speed_rmse_mps']:.3f} | {m['drift_percent']:.2f} | {m['rpe_100m_m']:.2f} | "
            f"{m['twist_nees_mean']:.2f} | {m['pose_nees_mean']:.1f} | {res['evaluation_time_offset_s']:+.3f} | "
            f"{res['metrics_at_zero_offset']['forward_speed_rmse_mps']:.3f} / {res['metrics_at_zero_offset']['drift_percent']:.2f} |"
        )
        print(rows[-1], flush=True)
    text = (
        f"# `radar-odom odometry` on {sequence.name}: defaults and variants\n\n"
        f"Machine: {machine()}. Command: `RADARSCENES_DIR=... python evaluation/recording_odometry_variants.py`. "
        f"Deterministic (the RANSAC is seeded per scan). The reference is the recorded odometry, used for the "
        f"metrics only.\n\n"
        "| variant | yaw-rate RMSE [rad/s] | over 1 s / 10 s windows [rad/s] | mean yaw-rate error [rad/s] | "
        "forward speed RMSE [m/s] | drift 100-800 m [%] | RPE 100 m [m] | twist NEES (2 dof) | pose NEES (3 dof) | "
        "time offset [s] | at offset 0: speed RMSE [m/s] / drift [%] |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n" + "\n".join(rows) + "\n\n"
        "(*) the value `evaluation/side_slip_fit.py` fits on this drive's reference poses: not an independent result.\n\n"
        f"Mounting yaws relative to the radars' mean, estimated by the defaults run [mrad]: {calibration}. "
        f"Registrations accepted by the defaults run: {registrations} of {scans} scans.\n"
    )
    write_result("recording_odometry_variants.md", text)


if __name__ == "__main__":
    main()
