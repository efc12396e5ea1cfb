"""Shared fixtures: small radar configurations that keep the physics but run fast."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from radar_odom import ArrayGeometry, RadarConfig

SHARED_RADARSCENES = Path(__file__).resolve().parents[2] / "shared" / "data" / "radarscenes"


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
