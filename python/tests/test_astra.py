"""tomocal against ASTRA's CPU line_fanflat on the same geometries (ASTRA is the oracle)."""

import numpy as np
import pytest

import tomocal

astra = pytest.importorskip("astra")

# ASTRA computes in float32 and is a few 1e-5 of the largest value away from the exact line
# integrals (on views along a grid axis it also breaks ties its own way: the angles here avoid
# multiples of 90 degrees). So the oracle is exact_matrix below, in float64: tomocal must equal it
# to 1e-12, and ASTRA's sinograms and back-projections must be as close to tomocal's as to it.


def exact_matrix(vectors, n_det, rows, cols, h):
    """System matrix by clipping each ray's line against each pixel square (float64; written
    here from the vector rows, independent of both projectors): row = view * n_det + pixel."""
    xs = (np.arange(cols) - cols / 2) * h          # left edges
    ys = (rows / 2 - np.arange(rows) - 1) * h       # bottom edges, row 0 on top
    x0, y0 = np.meshgrid(xs, ys)                    # (rows, cols)
    out = []
    for sx, sy, dx, dy, ux, uy in vectors:
        for j in range(n_det):
            c = (j - (n_det - 1) / 2)
            px, py = dx + c * ux - sx, dy + c * uy - sy
            n = np.hypot(px, py)
            px, py = px / n, py / n
            with np.errstate(divide="ignore", invalid="ignore"):
                ta, tb = (x0 - sx) / px, (x0 + h - sx) / px
                tc, td = (y0 - sy) / py, (y0 + h - sy) / py
            lo = np.maximum(np.minimum(ta, tb), np.minimum(tc, td))
            hi = np.minimum(np.maximum(ta, tb), np.maximum(tc, td))
            out.append(np.clip(hi - lo, 0, None).ravel())
    return np.array(out)


def as_close(ours, astra_out, exact):
    """tomocal equals the exact answer, and is no farther from ASTRA than the exact answer is."""
    top = np.abs(exact).max()
    assert np.abs(ours - exact).max() <= 1e-12 * top
    astra_err = np.abs(astra_out - exact).max() / top
    assert astra_err < 1e-4  # ASTRA's float32 error, measured: a few 1e-5
    assert np.abs(ours - astra_out).max() / top <= astra_err * (1 + 1e-6) + 1e-12


def cases():
    rng = np.random.default_rng(7)
    for rows, cols, n_det, w, so, od in [(24, 24, 40, 1.0, 60.0, 30.0),
                                        (20, 28, 57, 0.8, 45.0, 70.0)]:
        angles = np.sort(rng.uniform(0, 2 * np.pi, 13))
        yield rows, cols, astra.create_proj_geom("fanflat", w, n_det, angles, so, od), rng


def astra_fp_bp(proj_geom, vol_geom, image, sino):
    pid = astra.create_projector("line_fanflat", proj_geom, vol_geom)
    try:
        sid, fp = astra.create_sino(image, pid)
        astra.data2d.delete(sid)
        bid, bp = astra.create_backprojection(sino, pid)
        astra.data2d.delete(bid)
    finally:
        astra.projector.delete(pid)
    return fp.astype(np.float64), bp.astype(np.float64)


@pytest.mark.parametrize("form", ["fanflat", "fanflat_vec", "fanflat_vec_flipped",
                                  "fanflat_vec_tilted"])
def test_forward_and_back_projection_equal_astra(form):
    for rows, cols, pg, rng in cases():
        if form != "fanflat":
            pg = astra.functions.geom_2vec(pg)
        if form == "fanflat_vec_flipped":  # the detector axis the other way: pixels reversed
            v = pg["Vectors"].copy()
            v[:, 4:6] *= -1
            pg = astra.create_proj_geom("fanflat_vec", pg["DetectorCount"], v)
        if form == "fanflat_vec_tilted":
            # each view's detector turned by its own angle about its centre, and slid along
            # the central ray: no per-view (angle, distance) form, projected as the rows are
            v = pg["Vectors"].copy()
            for k, a in enumerate(rng.uniform(-0.2, 0.2, len(v))):
                c, s = np.cos(a), np.sin(a)
                v[k, 4:6] = [c * v[k, 4] - s * v[k, 5], s * v[k, 4] + c * v[k, 5]]
                v[k, 2:4] += rng.uniform(-3, 3) * v[k, 0:2] / np.hypot(*v[k, 0:2])
            pg = astra.create_proj_geom("fanflat_vec", pg["DetectorCount"], v)
        vg = astra.create_vol_geom(rows, cols)
        g = tomocal.Geometry.from_astra(pg)
        assert g.reversed == (form == "fanflat_vec_flipped")
        assert (g.detector["kind"] == "vector") == (form == "fanflat_vec_tilted")
        image = rng.uniform(0, 1, (rows, cols))
        sino = rng.uniform(0, 1, g.sinogram_shape)
        fp, bp = astra_fp_bp(pg, vg, image, sino)
        grid = tomocal.Grid.from_astra(vg)
        vectors = astra.functions.geom_2vec(pg)["Vectors"] if form == "fanflat" else pg["Vectors"]
        a = exact_matrix(vectors, g.n_rays, rows, cols, 1.0)
        as_close(tomocal.project(image, g, grid), fp, (a @ image.ravel()).reshape(fp.shape))
        as_close(tomocal.backproject(sino, g, grid), bp, (a.T @ sino.ravel()).reshape(bp.shape))


def test_a_pixel_size_other_than_one_matches_astra_window():
    rows = cols = 16
    vg = astra.create_vol_geom(rows, cols, -4.0, 4.0, -4.0, 4.0)  # pixel 0.5
    pg = astra.create_proj_geom("fanflat", 0.3, 48, np.array([0.2, 1.3, 2.9]), 20.0, 10.0)
    image = np.random.default_rng(3).uniform(0, 1, (rows, cols))
    fp, _ = astra_fp_bp(pg, vg, image, np.zeros((3, 48), dtype=np.float32))
    grid = tomocal.Grid.from_astra(vg)
    assert grid == tomocal.Grid(16, 16, 0.5)
    a = exact_matrix(astra.functions.geom_2vec(pg)["Vectors"], 48, rows, cols, 0.5)
    ours = tomocal.project(image, tomocal.Geometry.from_astra(pg), grid)
    as_close(ours, fp, (a @ image.ravel()).reshape(fp.shape))


def test_geometry_round_trips_through_astra_dicts():
    angles = np.linspace(0, np.pi, 7)
    pg = astra.create_proj_geom("fanflat", 1.25, 33, angles, 80.0, 40.0)
    g = tomocal.Geometry.from_astra(pg)
    back = g.to_astra()
    assert back["type"] == "fanflat"
    for key in ("DetectorWidth", "DetectorCount", "DistanceOriginSource", "DistanceOriginDetector"):
        assert back[key] == pytest.approx(pg[key], rel=1e-14)
    np.testing.assert_allclose(back["ProjectionAngles"], angles, atol=1e-14)
    # ASTRA accepts what tomocal gives back, and the vector form is ASTRA's own geom_2vec
    astra.projector.delete(astra.create_projector("line_fanflat", back, astra.create_vol_geom(8, 8)))
    np.testing.assert_allclose(g.vectors, astra.functions.geom_2vec(pg)["Vectors"], atol=1e-12)
    # fanflat_vec rows (also flipped) come back as the same rows
    for flip in (1, -1):
        v = astra.functions.geom_2vec(pg)["Vectors"].copy()
        v[:, 4:6] *= flip
        # odd views slid 0.8 along their central ray (source and detector together): the source
        # distance varies, so there is no parametric form
        v[1::2, 0:4] += 0.8 * np.tile(v[1::2, 0:2] / np.hypot(v[1::2, 0], v[1::2, 1])[:, None], 2)
        gv = tomocal.Geometry.from_astra(astra.create_proj_geom("fanflat_vec", 33, v))
        out = gv.to_astra()
        assert out["type"] == "fanflat_vec"
        np.testing.assert_allclose(out["Vectors"], v, atol=1e-12)
        again = tomocal.Geometry.from_astra(out)
        assert again.reversed == (flip == -1)
        np.testing.assert_allclose(again.vectors, v, atol=1e-12)
    # the volume dict both ways
    vg = astra.create_vol_geom(12, 20, -5.0, 5.0, -3.0, 3.0)
    grid = tomocal.Grid.from_astra(vg)
    assert grid == tomocal.Grid(12, 20, 0.5)
    assert tomocal.Grid.from_astra(grid.to_astra()) == grid
