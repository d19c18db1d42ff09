"""A measured scan (HTC 2022, CC BY 4.0; tests/data/htc2022/README.md) from Python, against the
shipped ASTRA reconstruction of the same data."""

import numpy as np

import tomocal
from conftest import HTC_TA


def test_htc_scan_reconstructs_as_astra_does():
    scan = tomocal.load_measured(HTC_TA, "sinogram_small.npy")
    assert scan.sinogram.shape == (360, 280) and scan.grid.shape == (256, 256)
    assert scan.geometry.detector["kind"] == "flat"
    # ASTRA 2.5's CGLS, 30 iterations from zero, float32 (tests/data/htc2022/README.md)
    reference = np.load(HTC_TA / "reference_cgls_small_256.npy").astype(np.float64)
    # ASTRA's image explains the data in tomocal's reading of the geometry
    y = tomocal.project(reference, scan.geometry, scan.grid)
    assert np.linalg.norm(y - scan.sinogram) < 0.01 * np.linalg.norm(scan.sinogram)
    img, info = tomocal.reconstruct(scan.sinogram, scan.geometry, scan.grid, "cgls",
                                    max_iter=30, ne_tol=0.0)
    assert info.iterations == 30
    # the same image to a few percent (ASTRA iterates in single precision)
    assert np.linalg.norm(img - reference) < 0.03 * np.linalg.norm(reference)
