"""The ``radar-odom`` command.

Subcommands import what they need when they run, so ``radar-odom --help`` is instant.
Known errors (:class:`~radar_odom.errors.RadarOdomError`) become one line on stderr and
exit status 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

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


def _cmd_simulate(args: argparse.Namespace) -> int:
    import numpy as np

    from radar_odom.io import save_frame
    from radar_odom.scene import draw_case_a
    from radar_odom.simulate import SimulationConfig, simulate_frame

    rng = np.random.default_rng(args.seed)
    draw = draw_case_a(rng, n_targets=args.targets, moving_fraction=args.moving_fraction)
    frame = simulate_frame(
        draw.scatterers,
        draw.motion,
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
        "U(-15, 15) deg/s), simulate the Table I radar exactly and write a format-v1 frame file.",
    )
    sim.add_argument("--targets", type=_non_negative_int, default=50, help="number of scatterers (default 50)")
    sim.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    sim.add_argument("--snr-db", type=float, default=20.0, help="per-sample SNR in dB (default 20)")
    sim.add_argument(
        "--moving-fraction", type=_fraction, default=0.0, help="share of moving scatterers (default 0)"
    )
    sim.add_argument("--out", type=_output_file, required=True, help="frame file to write (.h5)")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(handler=_cmd_simulate)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``radar-odom`` with the given arguments; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler: Callable[[argparse.Namespace], int] = args.handler
    from radar_odom.errors import RadarOdomError

    try:
        return handler(args)
    except RadarOdomError as exc:
        print(f"radar-odom {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
