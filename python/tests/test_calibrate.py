"""Calibration from Python on data the projector did not make (exact line integrals of the
analytic phantom along the true rays, 1% noise)."""

import numpy as np
import pytest

import tomocal
from conftest import rel

N, NDET = 64, 154
PHI = np.radians(np.arange(0, 360, 2.0)) + 0.01  # 180 views, none along a grid axis
R, SDD = 2.0 * N, 3.0 * N


def vectors(phi, r):
    """ASTRA fanflat_vec rows of views at ASTRA angles `phi`, source distances `r`."""
    s = np.stack([r * np.sin(phi), -r * np.cos(phi)], 1)
    d = np.stack([-(SDD - r) * np.sin(phi), (SDD - r) * np.cos(phi)], 1)
    u = np.stack([np.cos(phi), np.sin(phi)], 1)
    return np.hstack([s, d, u])


def noisy(b, seed=0):
    rng = np.random.default_rng(seed)
    return b + 0.01 * np.linalg.norm(b) / np.sqrt(b.size) * rng.standard_normal(b.shape)


@pytest.fixture(scope="module")
def blocks4():
    """4 blocks of 45 views, angle and distance offsets with zero mean (the anchored gauge)."""
    da = np.array([0.2, 0.0, -0.1, -0.1])
    dr = np.array([0.6, 1.9, -2.0, -0.5])
    true = tomocal.Geometry.fanflat_vec(
        vectors(PHI + np.repeat(np.radians(da), 45), R + np.repeat(dr, 45)), NDET)
    nominal = tomocal.Geometry.fanflat(1.0, NDET, PHI, R, SDD - R)
    b = noisy(tomocal.shepp_logan_sinogram(true, N))
    return nominal, true, b, da, dr


def test_block_calibration_reaches_the_true_geometry_floor(blocks4):
    nominal, true, b, da, dr = blocks4
    x = tomocal.shepp_logan(N)
    records = []
    res = tomocal.calibrate(b, nominal, N, 4, bounds=(0.5, 0.2 * N), callback=records.append)
    floor, _ = tomocal.reconstruct(b, true, N)
    # measured: nominal 0.394, calibrated 0.201, floor 0.197; distances within 0.13
    assert rel(res.image_initial, x) > 1.5 * rel(floor, x)
    assert rel(res.image, x) < 1.1 * rel(floor, x)
    assert res.relative_residual < 0.7 * res.relative_residual_initial
    assert res.offsets.shape == (4, 2)
    assert np.abs(res.offsets[:, 1] - dr).max() < 0.3
    assert (np.abs(res.offsets).max(axis=0) <= [0.5 + 1e-12, 0.2 * N + 1e-12]).all()
    # the callback saw every record; the history holds them
    assert [r["record"] for r in records] == [h["record"] for h in res.history]
    assert len(res.history) >= 2 and not res.kept_start
    # the calibrated geometry, as ASTRA vectors, is the nominal one moved by the offsets
    moved = vectors(PHI + np.repeat(np.radians(res.offsets[:, 0]), 45),
                    R + np.repeat(res.offsets[:, 1], 45))
    np.testing.assert_allclose(res.geometry.vectors, moved, atol=1e-9)
    again = tomocal.Geometry.from_astra(res.geometry.to_astra())
    np.testing.assert_allclose(again.vectors, res.geometry.vectors, atol=1e-9)


def test_callback_false_stops_after_that_record(blocks4):
    nominal, _, b, _, _ = blocks4
    res = tomocal.calibrate(b, nominal, N, 4, bounds=(0.5, 0.2 * N), first_image="fbp",
                            callback=lambda r: r["record"] < 2)
    assert len(res.history) == 2 and "cancel" in res.stop


def test_ctrl_c_keeps_the_last_accepted_record(blocks4):
    import _thread

    nominal, _, b, _, _ = blocks4

    def on_record(r):
        if r["record"] == 2:
            _thread.interrupt_main()

    with pytest.raises(tomocal.Interrupted) as e:
        tomocal.calibrate(b, nominal, N, 4, bounds=(0.5, 0.2 * N), callback=on_record)
    res = e.value.result
    assert res.interrupted and len(res.history) == 2
    assert res.image.shape == (N, N) and np.isfinite(res.image).all()


def test_global_detector_shift_is_found_from_the_data():
    nominal = tomocal.Geometry.fanflat(1.0, NDET, PHI, R, SDD - R)
    v = nominal.vectors.copy()
    v[:, 2:4] += 1.5 * v[:, 4:6]  # the detector 1.5 pixels along its axis
    b = noisy(tomocal.shepp_logan_sinogram(tomocal.Geometry.fanflat_vec(v, NDET), N))
    res = tomocal.calibrate(b, nominal, N, ["detector_shift"], bounds=4.0)
    # measured: 1.4967
    assert res.parameters.shape == (1,)
    assert abs(res.parameters[0] - 1.5) < 0.02
    assert res.judged_misfit < res.judged_misfit_initial
    np.testing.assert_allclose(res.vectors[:, 2:4], nominal.vectors[:, 2:4]
                               + res.parameters[0] * nominal.vectors[:, 4:6], atol=1e-9)


def test_per_view_unknowns_and_bad_calibration_options(scan32):
    g, _, b = scan32
    res = tomocal.calibrate(b, g, 32, "per-view", max_records=2, first_image="fbp")
    assert res.offsets.shape == (g.n_views, 2)
    # per view the run ends with records on a 2x finer grid; the image stays on the user's grid
    assert 2 < len(res.history) <= 2 + 8 and res.image.shape == (32, 32)
    plain = tomocal.calibrate(b, g, 32, "per-view", max_records=2, first_image="fbp",
                              refine="off")
    assert len(plain.history) <= 2
    with pytest.raises(ValueError, match="refine"):
        tomocal.calibrate(b, g, 32, 6, refine="sometimes")
    with pytest.raises(tomocal.TomocalError, match="n_blocks"):
        tomocal.calibrate(b, g, 32, 7)  # 7 does not divide 90 views
    with pytest.raises(ValueError, match="iterative"):
        tomocal.calibrate(b, g, 32, 6, method="fbp")
    with pytest.raises(ValueError, match="unknowns"):
        tomocal.calibrate(b, g, 32, "everything")
    with pytest.raises(ValueError, match="model term"):
        tomocal.calibrate(b, g, 32, ["wobble"], bounds=1.0)
    with pytest.raises(ValueError, match="need bounds"):
        tomocal.calibrate(b, g, 32, ["detector_shift"])
    with pytest.raises(tomocal.TomocalError, match="bounds"):
        tomocal.calibrate(b, g, 32, 6, bounds=(-1.0, 1.0))
    with pytest.raises(ValueError, match="geometry_step"):
        tomocal.calibrate(b, g, 32, 6, geometry_step="magic")


def test_model_terms_calibrate_a_vector_row_geometry():
    # a detector tilted by 0.3 degrees (vector rows), and the data's detector 1.5 pixels along it
    flat = tomocal.Geometry.fanflat(1.0, NDET, PHI, R, SDD - R)
    v = flat.vectors.copy()
    c, s = np.cos(np.radians(0.3)), np.sin(np.radians(0.3))
    v[:, 4:6] = np.stack([c * v[:, 4] - s * v[:, 5], s * v[:, 4] + c * v[:, 5]], 1)
    stated = tomocal.Geometry.fanflat_vec(v, NDET)
    assert stated.detector["kind"] == "vector"
    shifted = v.copy()
    shifted[:, 2:4] += 1.5 * v[:, 4:6]
    b = noisy(tomocal.shepp_logan_sinogram(tomocal.Geometry.fanflat_vec(shifted, NDET), N))
    res = tomocal.calibrate(b, stated, N, ["detector_shift"], bounds=4.0)
    assert abs(res.parameters[0] - 1.5) < 0.02, res.parameters
    assert res.geometry.detector["kind"] == "vector"
    np.testing.assert_allclose(res.geometry.vectors, res.vectors)
    np.testing.assert_allclose(res.vectors[:, 2:4], v[:, 2:4] + res.parameters[0] * v[:, 4:6],
                               atol=1e-9)
