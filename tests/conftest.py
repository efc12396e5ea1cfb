"""Shared fixtures: small radar configurations that keep the physics but run fast."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from radar_odom import ArrayGeometry, RadarConfig

SHARED_RADARSCENES = Path(
    os.environ.get("RADARSCENES_DIR", Path(__file__).resolve().parents[2] / "shared" / "data" / "radarscenes")
)
"""The one setting of the tests that use real RadarScenes data: the folder holding
``sequence_N`` folders, from the ``RADARSCENES_DIR`` environment variable (default: a
``shared/data/radarscenes`` folder beside the repository). The tests skip without it."""


@pytest.fixture
def small_radar() -> RadarConfig:
    """Table I chirp, 128 samples and 64 chirps (range bin 0.6 m, frame 1.28 ms)."""
    return RadarConfig(n_samples=128, n_chirps=64, frame_period_s=2e-3)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20231)


def lone_scatterer_direction(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    return np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)])


@pytest.fixture
def ura() -> ArrayGeometry:
    return ArrayGeometry.ura()


def case_a_frames(seed: int, n: int, noise_seed_stride: int = 1000, **draw):
    """n frames of the paper's case-A draw (Table I radar) with their true motions.

    Scene and motion from ``default_rng(seed)``; frame k's noise from seed
    ``noise_seed_stride * seed + k``; ``draw`` goes to :func:`radar_odom.draw_case_a`.
    """
    from radar_odom import RadarConfig, draw_case_a, simulate_frame

    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        d = draw_case_a(rng, **draw)
        out.append((simulate_frame(d.scatterers, d.motion, RadarConfig(), rng=noise_seed_stride * seed + k), d.motion))
    return out
