"""The ``radar-odom`` command.

Subcommands import what they need when they run, so ``radar-odom --help`` is instant.
Known errors (:class:`~radar_odom.errors.RadarOdomError`) and failed file operations
(:class:`OSError`) become one line on stderr and exit status 2; a closed output pipe ends
the command quietly. Every file a subcommand writes is written to a temporary name and
renamed into place (:mod:`radar_odom.atomic`), so a failed write keeps the previous file.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

__all__ = ["main", "build_parser"]


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 1], got {text}")
    return value


def _non_negative_int(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a non-negative integer, got {text}")
    return value


def _output_file(text: str) -> str:
    from pathlib import Path

    parent = Path(text).expanduser().resolve().parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"folder {parent} does not exist")
    return text


_MONTE_CARLO_CASES = ("A", "B", "C", "D", "E")
"""Names of :data:`radar_odom.montecarlo.CASES`, repeated here so that ``--help`` needs no
import (a test checks that the two agree)."""


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return value


def _case_name(text: str) -> str:
    name = text.upper()
    if name not in _MONTE_CARLO_CASES:
        raise argparse.ArgumentTypeError(f"expected one of {', '.join(_MONTE_CARLO_CASES)}, got {text}")
    return name


def _name_list(text: str) -> list[str]:
    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {text!r}")
    return names


def _output_folder(text: str) -> str:
    from pathlib import Path

    path = Path(text).expanduser()
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{path} is a file, expected a folder")
    parent = path.resolve().parent
    if not parent.is_dir():
        raise argparse.ArgumentTypeError(f"folder {parent} does not exist")
    return text


RADAR_PRESET_NAMES = ("awr1642", "awr1843", "iwr6843", "awr2243-cascade")
"""Names of :data:`radar_odom.presets.PRESETS`, listed here so that ``--help`` imports nothing."""
CARRIER_MISMATCH = 0.1
"""`convert` refuses a configuration whose carrier differs from the preset's design carrier by more
than this fraction: its antenna spacings (in wavelengths) belong to another band."""


def _radar_preset(text: str) -> str:
    """argparse type: a radar preset name."""
    if text not in RADAR_PRESET_NAMES:
        raise argparse.ArgumentTypeError(f"unknown radar preset {text!r}; known: {', '.join(RADAR_PRESET_NAMES)}")
    return text


def _cmd_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from radar_odom.io import save_frame
    from radar_odom.scene import draw_case_a
    from radar_odom.simulate import SimulationConfig, simulate_frame

    radar = array = None
    if args.radar is not None:
        from radar_odom.presets import make_preset

        preset = make_preset(args.radar)
        radar, array = preset.radar, preset.array
    rng = np.random.default_rng(args.seed)
    draw = draw_case_a(rng, n_targets=args.targets, moving_fraction=args.moving_fraction)
    frame = simulate_frame(
        draw.scatterers,
        draw.motion,
        radar,
        array,
        config=SimulationConfig(snr_db=args.snr_db),
        rng=rng,
        progress=not args.quiet,
    )
    path = save_frame(args.out, frame)
    v = draw.motion.velocity_mps
    w = draw.motion.angular_velocity_radps
    print(
        f"wrote {path}: cube {frame.cube.shape}, {args.targets} scatterers, "
        f"truth v = [{v[0]:.4f}, {v[1]:.4f}, {v[2]:.4f}] m/s, "
        f"omega = [{w[0]:.4f}, {w[1]:.4f}, {w[2]:.4f}] rad/s"
    )
    return 0


def _cmd_estimate(args: argparse.Namespace) -> int:
    import json

    from radar_odom.egomotion.base import AXES, make_estimator
    from radar_odom.io import file_kind, load_frame

    estimator = make_estimator(args.method)  # an unknown method fails before any file is read
    if file_kind(args.file) == "recording":
        return _estimate_recording(args, estimator)
    frame = load_frame(args.file)
    result = estimator.process_frame(frame)
    truth = frame.truth
    if args.json or args.out is not None:
        if truth is None:
            payload = result.to_json()
        else:
            payload = result.to_json(truth.velocity_mps, truth.angular_velocity_radps)
        line = json.dumps(payload, allow_nan=False)
        if args.out is None:
            print(line)
            return 0
        from radar_odom.atomic import write_text_atomic

        write_text_atomic(args.out, line + "\n")
        print(f"wrote {args.out}: 1 estimate ({'valid' if result.valid else 'invalid'})")
        return 0
    status = "valid" if result.valid else f"invalid ({result.diagnostics.get('reason', 'no reason given')})"
    print(f"{args.file}: method {result.method or args.method}, {status}, {result.n_detections} detections")
    import numpy as np

    from radar_odom.egomotion.base import UNOBSERVED_VARIANCE

    std = result.std
    observed = np.diag(result.covariance) < UNOBSERVED_VARIANCE
    for label, unit, value, sd, names, obs in (
        ("velocity", "m/s", result.velocity_mps, std[:3], AXES[:3], observed[:3]),
        ("angular velocity", "rad/s", result.angular_velocity_radps, std[3:], AXES[3:], observed[3:]),
    ):
        parts = ", ".join(f"{n} = {x:+.4f} +- {s:.4f}" if o else f"{n} unobserved" for n, x, s, o in zip(names, value, sd, obs))
        print(f"  {label} [{unit}]: {parts}")
    if truth is not None:
        for label, unit, est, true, names, obs in (
            ("velocity error", "m/s", result.velocity_mps, truth.velocity_mps, AXES[:3], observed[:3]),
            ("angular velocity error", "rad/s", result.angular_velocity_radps, truth.angular_velocity_radps, AXES[3:],
             observed[3:]),
        ):
            parts = ", ".join(f"{n} = {e - t:+.4f}" if o else f"{n} unobserved" for n, e, t, o in zip(names, est, true, obs))
            print(f"  {label} [{unit}] (estimate - file truth): {parts}")
    return 0


def _estimate_recording(args: argparse.Namespace, estimator: object) -> int:
    """One JSON line per frame of a recording, read and estimated one frame at a time."""
    import json

    from radar_odom.io import open_recording

    def lines() -> Iterator[tuple[str, bool]]:
        with open_recording(args.file) as recording:
            for k, frame in enumerate(recording):
                result = estimator.process_frame(frame)  # type: ignore[attr-defined]
                truth = frame.truth
                payload = {"frame": k, "start_time_s": frame.start_time_s}
                if truth is None:
                    payload.update(result.to_json())
                else:
                    payload.update(result.to_json(truth.velocity_mps, truth.angular_velocity_radps))
                yield json.dumps(payload, allow_nan=False), result.valid

    if args.out is None:
        for line, _ in lines():
            print(line, flush=True)
        return 0
    from radar_odom.atomic import atomic_path

    n = n_valid = 0
    with atomic_path(args.out) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        for line, valid in lines():
            fh.write(line + "\n")
            n, n_valid = n + 1, n_valid + int(valid)
        fh.flush()
        os.fsync(fh.fileno())
    print(f"wrote {args.out}: {n} estimates (JSON lines), {n_valid} valid")
    return 0


def _cmd_convert(args: argparse.Namespace) -> int:
    from radar_odom.presets import make_preset
    from radar_odom.ti import convert_capture, load_ti_config

    from radar_odom.errors import ConfigError

    config = load_ti_config(args.config)
    preset = make_preset(args.array, tx_offset_m=tuple(args.tx_offset))
    if config.n_tx > preset.array.n_tx or config.n_rx > preset.array.n_rx:
        raise ConfigError(
            f"{args.config}: the configuration enables {config.n_tx} TX x {config.n_rx} RX, the {args.array} "
            f"preset has {preset.array.n_tx} TX x {preset.array.n_rx} RX"
        )
    band = config.carrier_at_sampling_centre_hz / preset.radar.sampled_carrier_hz - 1
    if abs(band) > CARRIER_MISMATCH:
        raise ConfigError(
            f"{args.config}: the chirps' carrier is {config.carrier_at_sampling_centre_hz / 1e9:.2f} GHz, the "
            f"{args.array} antennas are laid out for {preset.radar.sampled_carrier_hz / 1e9:.2f} GHz "
            f"(expected within {CARRIER_MISMATCH:.0%}): wrong preset for this configuration?"
        )
    done = convert_capture(
        args.input,
        config,
        preset.array.tx_positions_m,
        preset.array.rx_positions_m,
        args.out,
        args.layout,
        max_frames=args.frames,
        overwrite=args.overwrite,
    )
    cut = "" if done.n_frames == done.n_frames_in_capture else f" of {done.n_frames_in_capture}"
    print(
        f"wrote {done.path}: {done.n_frames}{cut} frames, {done.n_virtual} channels ({done.n_tx} TX x "
        f"{done.n_rx} RX, {args.array} antennas, TX order {config.tx_order}), {done.n_chirps} chirps, "
        f"{done.n_samples} samples, carrier {done.carrier_hz / 1e9:.4f} GHz at the sampled window's centre"
    )
    return 0


def _add_convert_parser(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    conv = sub.add_parser(
        "convert",
        help="convert a TI DCA1000 capture (.bin + .cfg/.lua) into one recording file",
        description="Read a TDM-MIMO DCA1000 capture with its chirp configuration (mmWave SDK .cfg or "
        "mmWave Studio .lua), take the antenna positions of a radar preset (TX k and RX r of the device, "
        "fired in the configuration's order) and write one format-v2 recording file, frame by frame. "
        "The capture's size is checked against the configuration first; the file is written atomically.",
    )
    conv.add_argument("input", metavar="INPUT.bin", help="DCA1000 capture (samples only)")
    conv.add_argument("--config", required=True, metavar="CFG", help="chirp configuration (.cfg or .lua)")
    conv.add_argument(
        "--array",
        type=_radar_preset,
        required=True,
        metavar="PRESET",
        help=f"antenna layout of a preset ({', '.join(RADAR_PRESET_NAMES[:3])}; single devices only)",
    )
    conv.add_argument("--out", type=_output_file, required=True, help="recording file to write (.h5)")
    conv.add_argument(
        "--layout", choices=("2lane", "4lane"), default="2lane",
        help="DCA1000 layout: 2lane (xWR16xx/18xx/68xx, default) or 4lane (xWR12xx/14xx/AWR2243)",
    )
    conv.add_argument(
        "--tx-offset", type=float, nargs=3, default=(0.0, 0.0, 0.0), metavar=("DX", "DY", "DZ"),
        help="where the board's transmit group sits relative to the preset's (radar frame, m; TI's documents "
        "give the spacing within each group, not the gap between them): measure it on your board",
    )
    conv.add_argument("--frames", type=_positive_int, default=None, metavar="N", help="convert the first N frames")
    conv.add_argument("--overwrite", action="store_true", help="replace an existing --out file")
    conv.set_defaults(handler=_cmd_convert)


def _cmd_montecarlo(args: argparse.Namespace) -> int:
    import time

    from radar_odom.executor import make_executor
    from radar_odom.montecarlo import run_case, write_outputs

    t0 = time.perf_counter()
    executor = make_executor(args.workers, args.dask_workers, args.scheduler)
    try:
        result = run_case(
            args.case,
            trials=args.trials,
            seed=args.seed,
            methods=args.methods,
            points=args.points,
            progress=not args.quiet,
            n_targets=args.targets,
            executor=executor,
        )
    finally:
        executor.close()
    paths = write_outputs(result, args.out)
    elapsed = time.perf_counter() - t0
    table = next(p for p in paths if p.name == "table.md")
    print(table.read_text().rstrip())
    print()
    for path in paths:
        print(f"wrote {path}")
    print(f"{len(result.rows)} method runs on {len(result.rows) // len(result.methods)} trials in {elapsed:.1f} s")
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    import logging

    from radar_odom.evaluate import DEFAULT_METHODS, EvaluationConfig, evaluate
    from radar_odom.executor import make_executor
    from radar_odom.report import format_tables, write_outputs

    _check_evaluate_out(args.out, args.overwrite)  # before the long run, not after it
    scenes = list(args.scene or []) + list(args.radarscenes or [])
    config = EvaluationConfig(
        scenes=tuple(scenes or ("scene1", "scene2")),
        frames=None if args.frames == 0 else args.frames,
        start_frame=args.start_frame,
        methods=tuple(args.methods or DEFAULT_METHODS),
        fusion=tuple(args.fusion) if args.fusion else EvaluationConfig().fusion,
        seed=args.seed,
        chunk_frames=args.chunk_frames,
    )
    executor = make_executor(args.workers, args.dask_workers, args.scheduler)
    # The cache's lines: "chunk cache DIR: reused N of M chunks" (INFO), unusable entries (WARNING).
    level = logging.WARNING if args.quiet or args.cache is None else logging.INFO
    try:
        with _log_lines_to_stderr("radar_odom.evaluate", level), _log_lines_to_stderr("radar_odom.cache", level):
            result = evaluate(config, executor, progress=not args.quiet, cache_dir=args.cache)
    finally:
        executor.close()
    paths = write_outputs(result, args.out, figures=not args.no_figures, overwrite=args.overwrite)
    print(format_tables(result).rstrip())
    print()
    n_frames = sum(s.stop - s.start for s in result.scenes)
    print(
        f"{len(result.rows)} rows ({len(config.scenes)} scenes x {len(config.methods)} methods x "
        f"{len(config.fusion)} fusion back ends), {n_frames} frames, {result.wall_s:.0f} s on {executor!r}"
    )
    figures = "" if args.no_figures else ", figures"
    print(f"wrote {len(paths)} files to {args.out}: results.json, report.md{figures}, trajectories (TUM)")
    return 0


def _check_evaluate_out(out: str, overwrite: bool) -> None:
    """Refuse an ``--out`` that cannot take the run before it starts (the one rule,
    :func:`radar_odom.report.check_output_folder`)."""
    from radar_odom.report import check_output_folder

    check_output_folder(out, overwrite, label=f"--out {out}", option="--overwrite")


@contextmanager
def _log_lines_to_stderr(name: str, level: int) -> Iterator[None]:
    """Show the log records of logger ``name`` from ``level`` up on stderr while the block runs."""
    import logging

    logger = logging.getLogger(name)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("radar-odom evaluate: %(message)s"))
    handler.setLevel(level)
    previous = logger.level
    logger.addHandler(handler)
    if logger.getEffectiveLevel() > level:
        logger.setLevel(level)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(previous)


def _png_file(text: str) -> str:
    if not text.lower().endswith(".png"):
        raise argparse.ArgumentTypeError(f"expected a .png file, got {text}")
    return _output_file(text)


def _positive_float(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def _cmd_scene_info(args: argparse.Namespace) -> int:
    from pathlib import Path

    from radar_odom.scenes import BUILTIN_SCENES, load_sequence, summarize_sequence

    sequence = load_sequence(args.path, args.cache_dir)
    for line in summarize_sequence(sequence).lines():
        print(line)
    if args.path in BUILTIN_SCENES and not Path(args.path).expanduser().exists():
        print(f"built-in        {BUILTIN_SCENES[args.path].description}")
    return 0


def _cmd_scene_plot(args: argparse.Namespace) -> int:
    from radar_odom.scenes import DriveConfig, ScattererConfig, load_sequence
    from radar_odom.scenes.plot import plot_birdseye

    sequence = load_sequence(args.path, args.cache_dir)
    config = DriveConfig(scatterers=ScattererConfig(voxel_m=args.voxel_m, moving=args.moving))
    path = plot_birdseye(sequence, args.out, config)
    print(f"wrote {path}")
    return 0


def _add_scene_parser(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    scene = sub.add_parser(
        "scene",
        help="inspect RadarScenes sequences and the built-in scenes (scene1, scene2)",
        description="Summaries and bird's-eye plots of a RadarScenes sequence folder (radar_data.h5, "
        "scenes.json; sensors.json in its parent folder) or of a built-in scene, scene1 (city street) or "
        "scene2 (campus road), generated deterministically into a cache folder on first use.",
    )
    scene_sub = scene.add_subparsers(dest="scene_command", metavar="SUBCOMMAND", required=True)
    cache_help = "where built-in scenes are generated (default $RADAR_ODOM_CACHE or ~/.cache/radar_odom)"

    info = scene_sub.add_parser(
        "info",
        help="print duration, frames, sensors, detections, speeds and virtual-radar frames",
        description="Print a summary of a sequence: duration, radar frames (per sensor), detections and "
        "their static share, speed, yaw rate, distance travelled and the number of 18.5 ms frames a "
        "virtual radar can synthesise along the drive.",
    )
    info.add_argument("path", metavar="PATH", help="sequence folder, or scene1 / scene2")
    info.add_argument("--cache-dir", default=None, help=cache_help)
    info.set_defaults(handler=_cmd_scene_info)

    plot = scene_sub.add_parser(
        "plot",
        help="bird's-eye view of the scatterers and the trajectory, as a PNG",
        description="Plot the thinned static scatterers (by rcs), the moving detections, the car's "
        "trajectory, the virtual side radar's path and its field of view.",
    )
    plot.add_argument("path", metavar="PATH", help="sequence folder, or scene1 / scene2")
    plot.add_argument("--out", type=_png_file, required=True, help="PNG file to write")
    plot.add_argument("--voxel-m", type=_positive_float, default=0.5, help="thinning voxel edge in m (default 0.5)")
    plot.add_argument(
        "--moving", choices=("moving", "drop"), default="moving", help="show or drop moving detections (default moving)"
    )
    plot.add_argument("--cache-dir", default=None, help=cache_help)
    plot.set_defaults(handler=_cmd_scene_plot)


def _sequence_folder(text: str) -> str:
    from pathlib import Path

    if not Path(text).expanduser().is_dir():
        raise argparse.ArgumentTypeError(f"expected a RadarScenes sequence folder, got {text!r} (not a folder)")
    return text


def _add_executor_options(parser: argparse.ArgumentParser) -> None:
    """--workers (local processes), --dask-workers (a Dask LocalCluster), --scheduler (a Dask cluster)."""
    parser.add_argument("--workers", type=_positive_int, default=None, help="local processes (default: all cores)")
    parser.add_argument(
        "--dask-workers", type=_positive_int, default=None, metavar="N", help="run on a local Dask cluster of N workers"
    )
    parser.add_argument(
        "--scheduler", default=None, metavar="ADDRESS", help="run on the Dask cluster at ADDRESS (tcp://host:8786)"
    )


def _add_evaluate_parser(sub: argparse._SubParsersAction) -> None:
    ev = sub.add_parser(
        "evaluate",
        help="the main job: scenes x estimators x fusion back ends, Tables IV/V, figures, report",
        description="Drive the virtual side-looking radar along each scene, simulate every raw frame, run "
        "every estimator on it and every fusion back end on each estimator's output; print tables in the "
        "layout of the paper's Tables IV and V and write results.json, TUM trajectories, figures and "
        "report.md into --out. With no options: scene1 and scene2, 400 frames each, yuan, modified-doa, "
        "kellner, ndt, and dead-reckoning, ekf, gtsam-batch, gtsam-isam2, gtsam-imu.",
    )
    ev.add_argument(
        "--scene",
        action="append",
        metavar="NAME|PATH",
        help="built-in scene (scene1, scene2) or sequence folder; repeatable (default scene1 and scene2)",
    )
    ev.add_argument(
        "--radarscenes",
        action="append",
        type=_sequence_folder,
        metavar="SEQUENCE_DIR",
        help="a real RadarScenes sequence folder (e.g. .../sequence_105); repeatable",
    )
    ev.add_argument(
        "--frames", type=_non_negative_int, default=400, help="frames per scene (default 400; 0: to the end)"
    )
    ev.add_argument("--start-frame", type=_non_negative_int, default=0, help="first frame of each scene (default 0)")
    ev.add_argument("--methods", type=_name_list, default=None, help="comma-separated estimators (default all four)")
    ev.add_argument("--fusion", type=_name_list, default=None, help="comma-separated fusion back ends (default all five)")
    ev.add_argument("--seed", type=_non_negative_int, default=0, help="random seed (default 0)")
    ev.add_argument(
        "--out",
        type=_output_folder,
        default="results",
        help="output folder (default results/); must be new or empty unless --overwrite",
    )
    ev.add_argument(
        "--overwrite",
        action="store_true",
        help="replace a non-empty --out folder whole (every file of the earlier run goes; the new set is "
        "written beside it and swapped in only when complete)",
    )
    _add_executor_options(ev)
    ev.add_argument(
        "--chunk-frames", type=_positive_int, default=40, help="frames per job (default 40; part of the experiment)"
    )
    ev.add_argument(
        "--cache",
        default=None,
        metavar="DIR",
        help="keep each chunk's estimates in DIR and reuse them on a rerun (resume, other fusion options)",
    )
    ev.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    ev.add_argument("--quiet", action="store_true", help="no progress bars")
    ev.set_defaults(handler=_cmd_evaluate)


def _finite_float(text: str) -> float:
    import math

    value = float(text)
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text}")
    return value


def _positive_float(text: str) -> float:
    value = _finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return value


def _add_odometry_parser(sub: argparse._SubParsersAction) -> None:
    od = sub.add_parser(
        "odometry",
        help="online odometry on a recording of radar detections (RadarScenes folder, ROS 1/2 bag)",
        description="Run the online Doppler odometry of every radar of a recording through one twist "
        "filter (docs/real_recordings.md) and write trajectory.tum (+ .cov), estimates.jsonl, "
        "results.json (run time, memory and, with a reference: APE, RPE, KITTI drift, yaw-rate error), "
        "ground_truth.tum (with a reference) and trajectory.png into --out. The reference is used for the "
        "metrics only (a bag: --reference-topic).",
    )
    od.add_argument(
        "input", metavar="INPUT",
        help="a RadarScenes sequence folder (scenes.json, radar_data.h5), a ROS 1 bag (*.bag) or a ROS 2 bag folder",
    )
    od.add_argument(
        "--mountings", default=None, metavar="FILE",
        help="RadarScenes: sensors.json to use (default: the data set's); a bag (required): "
        '{"<topic>": {"x": m, "y": m, "yaw": rad}, ...}, which names its radar topics',
    )
    od.add_argument(
        "--velocity-field", default=None, metavar="NAME",
        help="a bag's per-point radial-velocity field (default doppler)",
    )
    od.add_argument(
        "--reference", default=None, metavar="FILE.tum",
        help="a TUM trajectory of the vehicle to compare with (replaces the recording's own reference)",
    )
    od.add_argument(
        "--reference-topic", default=None, metavar="TOPIC",
        help="a bag's nav_msgs/Odometry topic of the vehicle's reference motion, for the metrics only",
    )
    od.add_argument(
        "--velocity-sign", type=int, choices=[1, -1], default=None,
        help="a bag's velocity sign: 1 if positive receding (default), -1 if positive approaching",
    )
    od.add_argument(
        "--method", default="doppler", choices=["doppler"],
        help="per-scan estimator: doppler (RANSAC on each scan's Doppler profile; the only one for detections)",
    )
    od.add_argument(
        "--fusion", default="ekf", choices=["ekf"], help="back end: ekf (the causal twist filter; default)"
    )
    od.add_argument("--start", type=_finite_float, default=None, metavar="S", help="first scan time [s]")
    od.add_argument("--duration", type=_positive_float, default=None, metavar="D", help="span [s] (default: to the end)")
    od.add_argument(
        "--cornering-compliance", type=float, default=None, metavar="D",
        help="the vehicle's rear-axle cornering compliance [rad per m/s^2] (default 0.0053, 3 deg/g, a "
        "passenger car; 0: no slip)",
    )
    od.add_argument(
        "--no-registration", action="store_true",
        help="the Doppler alone: do not register each radar's scan against its previous one for the yaw rate",
    )
    od.add_argument("--out", type=_output_folder, required=True, help="output folder (new or empty unless --overwrite)")
    od.add_argument("--overwrite", action="store_true", help="replace an earlier odometry run's folder whole")
    od.add_argument("--no-figures", action="store_true", help="skip trajectory.png")
    od.add_argument("--quiet", action="store_true", help="no progress bar")
    od.set_defaults(handler=_cmd_odometry)


def _cmd_odometry(args: argparse.Namespace) -> int:
    from radar_odom.datasets import open_dataset, read_tum_reference
    from radar_odom.fusion.base import VehicleModel
    from radar_odom.planar_odometry import FilterConfig
    from radar_odom.recording_odometry import OdometryJob, run_odometry
    from radar_odom.scan_registration import RegistrationConfig

    options = {
        k: v for k, v in (
            ("velocity_field", args.velocity_field), ("velocity_sign", args.velocity_sign),
            ("reference_topic", args.reference_topic),
        ) if v is not None
    }
    dataset = open_dataset(args.input, args.mountings, **options)
    job = OdometryJob(
        start_s=args.start, duration_s=args.duration,
        filter=FilterConfig() if args.cornering_compliance is None
        else FilterConfig(vehicle=VehicleModel(slip_compliance_rad_per_mps2=args.cornering_compliance)),
        registration=None if args.no_registration else RegistrationConfig(),
    )
    reference = None if args.reference is None else read_tum_reference(args.reference)
    res = run_odometry(dataset, args.out, job, overwrite=args.overwrite, progress=not args.quiet,
                       figures=not args.no_figures, label=f"--out {args.out}", option="--overwrite",
                       reference=reference)
    print(
        f"{res['scans']} scans over {res['span_s']:.1f} s ({res['scans_valid']} valid, {res['scans_accepted']} "
        f"accepted) in {res['wall_s']:.1f} s ({res['real_time_factor']:.0f}x real time), peak memory "
        f"{res['peak_memory_mib']:.0f} MiB"
    )
    if not args.no_registration:
        bias = res["calibration"]["doppler_yaw_rate_error_radps"]
        print(
            f"{res['registrations_accepted']} scan-to-scan registrations gave the yaw rate; the Doppler's "
            f"yaw-rate error at the end {bias['estimate']:+.4f} +- {bias['std']:.4f} rad/s"
        )
    yaws = res["calibration"]["mounting_yaw_error_rad"]
    if any(v["std"] > 0 for v in yaws.values()):
        print("mounting yaw relative to the radars' mean [mrad]: " + ", ".join(
            f"radar {k} {1e3 * v['estimate']:+.2f} +- {1e3 * v['std']:.2f}" for k, v in yaws.items()
        ))
    m = res.get("metrics")
    if m is None and res.get("metrics_reason"):
        print(f"no metrics: {res['metrics_reason']}")
    if m:
        print(
            f"vs {res['reference']} (time offset {res['evaluation_time_offset_s']:+.3f} s, metrics only): "
            f"distance {m['distance_m']:.0f} m, forward speed RMSE {m['forward_speed_rmse_mps']:.3f} m/s, "
            f"yaw rate RMSE {m['yaw_rate_rmse_radps']:.4f} rad/s (mean {m['yaw_rate_mean_error_radps']:+.4f}), "
            f"drift {m['drift_percent']:.2f} % (100-800 m), APE {m['ape_m']:.1f} m, RPE 100 m {m['rpe_100m_m']:.2f} m"
        )
    from pathlib import Path

    print(f"wrote {args.out}: {', '.join(sorted(p.name for p in Path(args.out).expanduser().iterdir()))}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``radar-odom`` with all its subcommands."""
    parser = argparse.ArgumentParser(
        prog="radar-odom",
        description="3-D radar ego-motion and odometry from raw multi-channel FMCW data.",
    )
    from radar_odom import __version__

    parser.add_argument("--version", action="version", version=f"radar-odom {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    sim = sub.add_parser(
        "simulate",
        help="simulate one raw frame of a random scene (paper case A) and write a frame file",
        description="Draw a scene and a motion as the paper's case A (ranges U(1, 35 m), azimuth "
        "U(-30, 30 deg), elevation U(0, 60 deg); v ~ U(-3,3), U(9,14), U(-3,3) m/s; rates "
        "U(-15, 15) deg/s), simulate the Table I radar (or a --radar preset) exactly and write a "
        "format-v2 frame file.",
    )
    sim.add_argument("--targets", type=_non_negative_int, default=50, help="number of scatterers (default 50)")
    sim.add_argument("--seed", type=_non_negative_int, default=0, help="random seed, a non-negative integer (default 0)")
    sim.add_argument("--snr-db", type=float, default=20.0, help="per-sample SNR in dB (default 20)")
    sim.add_argument(
        "--moving-fraction", type=_fraction, default=0.0, help="share of moving scatterers (default 0)"
    )
    sim.add_argument("--out", type=_output_file, required=True, help="frame file to write (.h5)")
    sim.add_argument(
        "--radar",
        type=_radar_preset,
        default=None,
        metavar="PRESET",
        help=f"a TI board's antennas and TDM chirp profile ({', '.join(RADAR_PRESET_NAMES)}; radar_odom.presets); "
        "default: the Table I radar with the 8 x 8 URA",
    )
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(handler=_cmd_simulate)

    est = sub.add_parser(
        "estimate",
        help="estimate the ego-motion of a frame file or of every frame of a recording",
        description="Load a frame file (format v1 or v2), estimate the radar's velocity and angular velocity "
        "and print them (with the error against the file's truth when it has one). A recording is read and "
        "estimated one frame at a time and gives one JSON line per frame: frame, start_time_s and the keys "
        "of --json (time_s, velocity_mps, angular_velocity_radps, covariance, valid, n_detections; error "
        "with truth). A component the array does not observe has the value 0 and a variance of at least 1e6.",
    )
    est.add_argument("file", metavar="FILE.h5", help="frame file (format v1 or v2) or recording")
    est.add_argument("--method", default="yuan", help="registered estimator name (default yuan)")
    est.add_argument(
        "--json",
        action="store_true",
        help="print exactly one JSON object: velocity_mps, angular_velocity_radps, covariance, valid, "
        "n_detections and, when the file has truth, error",
    )
    est.add_argument(
        "--out", type=_output_file, default=None, metavar="FILE",
        help="write the JSON line(s) to FILE (atomically) instead of printing them",
    )
    est.set_defaults(handler=_cmd_estimate)

    mc = sub.add_parser(
        "montecarlo",
        help="run one of the paper's Monte Carlo cases A-E and write results, a table and figures",
        description="Monte Carlo case A (50 static targets, Table II), B (moving share 10-60 %, Table III), "
        "C (array 4x4-16x16, Fig. 6), D (10-1000 targets, Fig. 7, plus the 10 000-target 'extreme' point) "
        "or E (SNR -5 to 20 dB). Writes results.json, trials.json, table.md and PNG figures into --out "
        "and prints the table.",
    )
    mc.add_argument("case", type=_case_name, metavar="CASE", help="A, B, C, D or E")
    mc.add_argument("--trials", type=_positive_int, default=100, help="trials per point (default 100)")
    mc.add_argument("--seed", type=_non_negative_int, default=0, help="random seed (default 0)")
    mc.add_argument("--out", type=_output_folder, required=True, help="output folder (created; its parent must exist)")
    mc.add_argument(
        "--methods", type=_name_list, default=["yuan"], help="comma-separated estimator names (default yuan)"
    )
    _add_executor_options(mc)
    mc.add_argument(
        "--points",
        type=_name_list,
        default=None,
        help="comma-separated point labels to run, e.g. 10%%,60%% (B), 4x4 (C), 50,extreme (D), "
        "--points=-5dB,0dB (E; use '=' for labels starting with '-'); default all",
    )
    mc.add_argument(
        "--targets", type=_positive_int, default=None, help="replace every point's number of targets (not case D)"
    )
    mc.add_argument("--quiet", action="store_true", help="no progress bar")
    mc.set_defaults(handler=_cmd_montecarlo)

    _add_convert_parser(sub)
    _add_evaluate_parser(sub)
    _add_odometry_parser(sub)
    _add_scene_parser(sub)
    return parser


def _ignore_file_size_signal() -> None:
    """Make a write beyond the file-size limit (``ulimit -f``) fail with an OSError (EFBIG)
    that the writers report, instead of SIGXFSZ killing the process mid-write."""
    import signal

    if hasattr(signal, "SIGXFSZ"):
        try:
            signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        except (ValueError, OSError):  # not in the main thread, or not allowed
            pass


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``radar-odom`` with the given arguments; returns the exit status.

    Known errors (:class:`~radar_odom.errors.RadarOdomError`) and failed reads or writes of
    the operating system (:class:`OSError`: disk full, file-size limit, permissions) print
    one line on stderr and return 2. A closed output pipe (``radar-odom ... | head -1``)
    ends the command quietly with status 1, as Python's documentation recommends.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int] = args.handler
    from radar_odom.errors import RadarOdomError

    _ignore_file_size_signal()
    try:
        status = handler(args)
        sys.stdout.flush()  # a closed pipe shows here, not at interpreter exit
        return status
    except BrokenPipeError:
        # Python docs, "Note on SIGPIPE": point stdout at devnull so the final flush is silent.
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
        except (OSError, ValueError):  # stdout without a file descriptor (captured)
            pass
        return 1
    except RadarOdomError as exc:
        print(f"radar-odom {args.command}: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:
        where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
        reason = exc.strerror or str(exc)
        print(f"radar-odom {args.command}: error: {where}{_one_line(reason)}", file=sys.stderr)
        return 2


def _one_line(message: object) -> str:
    """A message on one line (newlines of nested errors become '; ')."""
    return "; ".join(part.strip() for part in str(message).splitlines() if part.strip())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
