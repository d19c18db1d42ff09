"""Bad input raises a Python exception that names the problem; nothing crashes."""

import numpy as np
import pytest

import tomocal
from conftest import HTC_TA


def test_arrays_of_the_wrong_kind(scan32):
    g, x, b = scan32
    with pytest.raises(TypeError, match="numpy.ndarray"):
        tomocal.project(x.tolist(), g)
    with pytest.raises(TypeError, match="float32"):
        tomocal.project(x.astype(np.float32), g)
    with pytest.raises(TypeError, match="int64"):
        tomocal.project(np.ones((32, 32), dtype=np.int64), g)
    with pytest.raises(ValueError, match="C-contiguous"):
        tomocal.project(np.asfortranarray(x[:, ::-1]), g)
    with pytest.raises(ValueError, match="C-contiguous"):
        tomocal.backproject(np.zeros((g.n_views, 2 * g.n_rays))[:, ::2], g, 32)
    with pytest.raises(ValueError, match=r"shape \(90, 71\), expected \(90, 72\)"):
        tomocal.reconstruct(b[:, 1:].copy(), g, 32)
    with pytest.raises(ValueError, match="expected \\(rows, cols\\)"):
        tomocal.project(x.ravel(), g)
    with pytest.raises(ValueError, match="expected \\(32, 32\\)"):
        tomocal.Projector(g, 32).forward(np.zeros((32, 31)))
    with pytest.raises(ValueError, match="entries"):
        tomocal.Projector(g, 32).matvec(np.zeros(5))


def test_non_finite_values_are_named(scan32):
    g, x, b = scan32
    bad = x.copy()
    bad[3, 4] = np.nan
    with pytest.raises(tomocal.TomocalError, match=r"non-finite value NaN in image at index 100"):
        tomocal.project(bad, g)
    sino = b.copy()
    sino[1, 2] = np.inf
    with pytest.raises(tomocal.TomocalError, match="non-finite value inf in sinogram"):
        tomocal.backproject(sino, g, 32)
    for method in ("hybrid-lsqr", "cgls", "fista", "irn", "fbp"):
        with pytest.raises(tomocal.TomocalError, match="non-finite"):
            tomocal.reconstruct(sino, g, 32, method)
    with pytest.raises(tomocal.TomocalError, match="non-finite"):
        tomocal.calibrate(sino, g, 32, 6)
    assert issubclass(tomocal.TomocalError, ValueError)


def test_impossible_geometry_and_grids(scan32):
    g, x, _ = scan32
    with pytest.raises(tomocal.TomocalError, match="det_count 0"):
        tomocal.Geometry.fanflat(1.0, 0, [0.0], 50.0, 10.0)
    with pytest.raises(tomocal.TomocalError, match="angle NaN is not finite"):
        tomocal.Geometry.fanflat(1.0, 8, [0.0, np.nan], 50.0, 10.0)
    with pytest.raises(OverflowError):
        tomocal.Geometry.fanflat(1.0, -3, [0.0], 50.0, 10.0)
    # a source inside the image's circumscribed circle: refused when the grid is known
    near = tomocal.Geometry.fanflat(1.0, 72, [0.1, 1.0], 10.0, 30.0)
    with pytest.raises(tomocal.TomocalError, match="not outside the image's circumscribed circle"):
        tomocal.project(x, near)
    v = g.vectors.copy()
    v[:, 4] += 0.1  # a tilted detector: vector rows, which need an iterative method
    tilted = tomocal.Geometry.fanflat_vec(v, g.n_rays)
    assert tilted.detector["kind"] == "vector"
    sino = np.ones(tilted.sinogram_shape)
    with pytest.raises(tomocal.TomocalError, match="filtered back-projection needs a geometry"):
        tomocal.reconstruct(sino, tilted, 32, "fbp")
    with pytest.raises(tomocal.TomocalError, match="calibration of .* needs a geometry"):
        tomocal.calibrate(sino, tilted, 32, 6)
    v[3, 0] = np.nan
    with pytest.raises(tomocal.TomocalError, match="view 3"):
        tomocal.Geometry.fanflat_vec(v, g.n_rays)
    with pytest.raises(ValueError, match=r"\(n_views, 6\)"):
        tomocal.Geometry.fanflat_vec(np.zeros((3, 5)), 8)
    with pytest.raises(tomocal.TomocalError, match='"parallel" is not a 2D fan-beam geometry'):
        tomocal.Geometry.from_astra({"type": "parallel", "DetectorCount": 3})
    with pytest.raises(tomocal.TomocalError, match="DistanceOriginSource"):
        tomocal.Geometry.from_astra({"type": "fanflat", "DetectorCount": 3, "DetectorWidth": 1,
                                     "ProjectionAngles": [0.0], "DistanceOriginDetector": 1})
    with pytest.raises(tomocal.TomocalError, match="pixel size -1"):
        tomocal.project(x, g, tomocal.Grid(32, 32, -1.0))
    with pytest.raises(tomocal.TomocalError, match="above the limit"):
        tomocal.Projector(g, tomocal.Grid(10**9, 10**9))
    with pytest.raises(TypeError, match="grid"):
        tomocal.backproject(np.zeros(g.sinogram_shape), g, "big")
    with pytest.raises(TypeError, match="tomocal.Geometry"):
        tomocal.project(x, {"type": "fanflat"})


def test_bad_solver_options(scan32):
    g, _, b = scan32
    with pytest.raises(ValueError, match="method 'art'"):
        tomocal.reconstruct(b, g, 32, "art")
    with pytest.raises(ValueError, match="option 'lam' is not an option of method 'cgls'"):
        tomocal.reconstruct(b, g, 32, "cgls", lam=1.0)
    with pytest.raises(tomocal.TomocalError, match="max_iter"):
        tomocal.reconstruct(b, g, 32, "lsqr", max_iter=0)
    with pytest.raises(TypeError):
        tomocal.reconstruct(b, g, 32, "lsqr", max_iter="many")
    with pytest.raises(ValueError, match="not both"):
        tomocal.reconstruct(b, g, 32, "fista", tikhonov=0.1, l1=0.1)
    with pytest.raises(ValueError, match="filter"):
        tomocal.reconstruct(b, g, 32, "fbp", filter="gauss")
    with pytest.raises(ValueError, match="threads"):
        tomocal.project(np.zeros((32, 32)), g, threads=-1)
    with pytest.raises(TypeError, match="callable"):
        tomocal.reconstruct(b, g, 32, "cgls", callback=3)


def test_measured_scans_load_or_say_why(tmp_path):
    with pytest.raises(OSError, match="geometry.json"):
        tomocal.load_measured(tmp_path)
    (tmp_path / "geometry.json").write_text("{not json")
    with pytest.raises(tomocal.TomocalError, match="JSON|malformed"):
        tomocal.load_measured(tmp_path)
    scan = tomocal.load_measured(HTC_TA, "sinogram_small.npy", view_step=4, pixel_bin=4,
                                 grid_bin=8)
    assert scan.sinogram.shape == (90, 70) == scan.geometry.sinogram_shape
    with pytest.raises(tomocal.TomocalError, match="pixel_bin"):
        tomocal.load_measured(HTC_TA, "sinogram_small.npy", pixel_bin=3)
