"""Projection: analytic chords, adjointness, scipy's LinearOperator, threads, no copies."""

import pickle

import numpy as np
import pytest

import tomocal
from tomocal import _native


def test_central_ray_of_a_square_is_its_side():
    # 33 pixels: pixel 16 is the central ray, vertical at ASTRA angle 0
    g = tomocal.Geometry.fanflat(1.0, 33, np.array([0.0, np.pi / 2]), 100.0, 0.0)
    y = tomocal.project(np.ones((16, 16)), g)
    assert y.shape == (2, 33)
    assert y[0, 16] == pytest.approx(16.0, abs=1e-12)
    assert y[1, 16] == pytest.approx(16.0, abs=1e-12)
    # a pixel size of 0.25: the chord is 4 length units
    assert tomocal.project(np.ones((16, 16)), g, tomocal.Grid(16, 16, 0.25))[0, 16] == \
        pytest.approx(4.0, abs=1e-12)


def test_adjoint_and_linear_operator(scan32):
    g, _, _ = scan32
    p = tomocal.Projector(g, 32)
    rng = np.random.default_rng(1)
    x, y = rng.standard_normal(32 * 32), rng.standard_normal(g.n_views * g.n_rays)
    lhs, rhs = p.matvec(x) @ y, x @ p.rmatvec(y)
    assert abs(lhs - rhs) <= 1e-12 * abs(rhs)
    # 2D forms are the flat ones reshaped
    np.testing.assert_array_equal(p.forward(x.reshape(32, 32)).ravel(), p.matvec(x))
    np.testing.assert_array_equal(p.adjoint(y.reshape(g.sinogram_shape)).ravel(), p.rmatvec(y))
    sla = pytest.importorskip("scipy.sparse.linalg")
    for op in (p.as_linear_operator(), sla.aslinearoperator(p)):
        assert op.shape == (g.n_views * g.n_rays, 32 * 32)
        np.testing.assert_array_equal(op @ x, p.matvec(x))
        np.testing.assert_array_equal(op.T @ y, p.rmatvec(y))
        np.testing.assert_array_equal(op.matvec(x[:, None])[:, 0], p.matvec(x))


def test_scipy_lsqr_on_the_operator_agrees_with_tomocal_lsqr(scan32):
    sla = pytest.importorskip("scipy.sparse.linalg")
    g, _, b = scan32
    p = tomocal.Projector(g, 32)
    ours, info = tomocal.reconstruct(b, g, 32, "lsqr", max_iter=8)
    theirs = sla.lsqr(p.as_linear_operator(), b.ravel(), iter_lim=8, atol=0, btol=0)[0]
    assert info.iterations == 8
    # the same Krylov method: the iterates agree to rounding while the Lanczos vectors stay
    # orthogonal (measured 1e-13 at 5 iterations, 4e-9 at 10; at 15, 2e-4, where scipy, which
    # does not reorthogonalize, has drifted)
    assert np.linalg.norm(ours.ravel() - theirs) <= 1e-9 * np.linalg.norm(theirs)


def test_results_do_not_depend_on_the_thread_count(scan32):
    g, x, b = scan32
    one = tomocal.project(x, g, threads=1)
    two = tomocal.project(x, g, threads=2)
    assert np.abs(one - two).max() <= 1e-12 * np.abs(one).max()
    bp1 = tomocal.backproject(b, g, 32, threads=1)
    bp2 = tomocal.backproject(b, g, 32, threads=2)
    assert np.abs(bp1 - bp2).max() <= 1e-12 * np.abs(bp1).max()
    r1, _ = tomocal.reconstruct(b, g, 32, "cgls", max_iter=10, threads=1)
    r2, _ = tomocal.reconstruct(b, g, 32, "cgls", max_iter=10, threads=2)
    assert np.abs(r1 - r2).max() <= 1e-12 * np.abs(r1).max()


def test_c_contiguous_float64_inputs_are_not_copied(scan32):
    g, x, b = scan32
    for a in (x, b, np.zeros((5, 7)), np.arange(12.0)):
        # the address the Rust side reads from (the helper every entry point uses) is the
        # array's own buffer
        assert _native._data_address(a) == a.__array_interface__["data"][0]
    # and an array that needs a copy is refused rather than copied
    with pytest.raises(ValueError, match="C-contiguous"):
        _native._data_address(np.zeros((4, 4))[:, ::2])


def test_outputs_are_fresh_writable_arrays(scan32):
    g, x, _ = scan32
    y = tomocal.project(x, g)
    assert y.flags.c_contiguous and y.flags.writeable and y.dtype == np.float64
    assert y.shape == g.sinogram_shape


def test_geometry_pickles_for_dask_workers(scan32):
    g, x, _ = scan32
    again = pickle.loads(pickle.dumps(g))
    assert again == g
    np.testing.assert_array_equal(tomocal.project(x, again), tomocal.project(x, g))
    v = g.vectors.copy()
    v[:, 4:6] *= [[1.0, 1.02]]  # a slight tilt: vector rows
    rows = tomocal.Geometry.fanflat_vec(v, g.n_rays)
    assert rows.detector["kind"] == "vector"
    again = pickle.loads(pickle.dumps(rows))
    assert again == rows
    np.testing.assert_array_equal(again.vectors, v)
    np.testing.assert_array_equal(tomocal.project(x, again), tomocal.project(x, rows))
    arc = tomocal.Geometry.arc(np.arange(0, 360, 10.0), 60.0, 50, 40.0)
    assert pickle.loads(pickle.dumps(arc)) == arc
    # an arc detector has no ASTRA form: a clear error, not a wrong dict
    with pytest.raises(tomocal.TomocalError, match="arc"):
        arc.to_astra()
