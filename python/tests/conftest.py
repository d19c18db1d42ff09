"""Shared small problems. Data are exact line integrals of the analytic phantom (no pixel
projector made them), so no test leans on the inverse crime."""

import pathlib

import numpy as np
import pytest

import tomocal

REPO = pathlib.Path(__file__).resolve().parents[2]
HTC_TA = REPO / "tests" / "data" / "htc2022" / "ta"


def rel(a, b):
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


@pytest.fixture(scope="session")
def scan32():
    """32 x 32 grid, 90 views over the full circle, a flat detector that sees the whole image."""
    angles = np.linspace(0, 2 * np.pi, 90, endpoint=False) + 0.01  # no view along a grid axis
    g = tomocal.Geometry.fanflat(1.0, 72, angles, 64.0, 32.0)
    x = tomocal.shepp_logan(32, 32)
    b = tomocal.shepp_logan_sinogram(g, 32, 32)
    return g, x, b
