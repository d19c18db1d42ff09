#!/usr/bin/env python3
"""ASTRA Toolbox fixtures for tomocal's ASTRA import/export tests (`tests/astra.rs`).

Writes, into tests/data/astra/ (not part of `cargo test`, which only reads the files):

- vectors.json: ASTRA's own `geom_2vec` output for a few parametric `fanflat` geometries (odd and
  even detector counts, non-uniform and negative angles, a detector through the centre).
- projections.json: ASTRA's CPU `line_fanflat` sinograms (float32) of a small seeded image on a
  parametric geometry, on its `geom_2vec` rows, and on those rows with the detector axis flipped
  (u -> -u), with the volume geometry they used.

    python3 benches/peers/astra_vectors.py            # creates a venv, installs astra-toolbox

The venv lives in $ASTRA_VENV (default /tmp/tomocal-astra-venv); `pip install astra-toolbox numpy`
needs PyPI. Checked with astra-toolbox 2.5.0.
"""
import json
import os

HERE = os.path.dirname(os.path.abspath(__file__))
OUT = os.path.join(HERE, "..", "..", "tests", "data", "astra")

from astra_venv import ensure_astra  # noqa: E402 (the venv helper beside this script)

ensure_astra()
import astra  # noqa: E402
import numpy as np  # noqa: E402

# (name, det_width, det_count, angles, source_origin, origin_det)
CASES = [
    ("odd_uniform", 1.5, 5, np.linspace(0, 2 * np.pi, 8, endpoint=False), 100.0, 50.0),
    ("even_uniform", 0.75, 8, np.linspace(0, np.pi, 6, endpoint=False), 40.0, 25.0),
    (
        "odd_nonuniform",
        1.0,
        7,
        np.array([0.0, 0.1, 0.35, 1.2, 2.9, 4.0, 6.1, -0.7, 7.5]),
        30.0,
        12.5,
    ),
    ("detector_through_centre", 2.0, 4, np.array([0.2, 1.9, 3.3]), 25.0, 0.0),
]


def vectors():
    out = []
    for name, w, n, angles, rs, rd in CASES:
        pg = astra.create_proj_geom("fanflat", w, n, angles, rs, rd)
        vec = astra.geom_2vec(pg)
        out.append(
            {
                "name": name,
                "fanflat": {
                    "det_width": w,
                    "det_count": n,
                    "angles": [float(a) for a in angles],
                    "source_origin": rs,
                    "origin_det": rd,
                },
                "vectors": np.asarray(vec["Vectors"], dtype=float).tolist(),
            }
        )
    return out


def sino(proj_geom, vol_geom, img):
    pid = astra.create_projector("line_fanflat", proj_geom, vol_geom)
    sid, s = astra.create_sino(img, pid)
    astra.data2d.delete(sid)
    astra.projector.delete(pid)
    return np.asarray(s, dtype=float)


def projections():
    rng = np.random.default_rng(20261218)
    out = []
    # (name, image side, window half-width or None, det_width, det_count, angles, Rs, Rd)
    # Angles avoid multiples of 90 degrees, where ASTRA's two code paths break ties differently.
    setups = [
        ("default_window_odd", 16, None, 1.0, 23, np.array([0.1, 0.5, 1.3, 2.0, 2.8, 3.9, 5.2, 6.0]), 40.0, 20.0),
        ("half_pixel_window_even", 16, 4.0, 0.5, 24, np.array([0.3, 0.9, 1.7, 2.5, 3.5, 4.4, 5.5]), 20.0, 8.0),
    ]
    for name, n, half, w, nd, angles, rs, rd in setups:
        img = rng.uniform(0.0, 1.0, size=(n, n)).astype(np.float32)
        if half is None:
            vg = astra.create_vol_geom(n, n)
        else:
            vg = astra.create_vol_geom(n, n, -half, half, -half, half)
        pg = astra.create_proj_geom("fanflat", w, nd, angles, rs, rd)
        vec = np.asarray(astra.geom_2vec(pg)["Vectors"], dtype=float)
        flipped = vec.copy()
        flipped[:, 4:6] *= -1.0
        pg_vec = astra.create_proj_geom("fanflat_vec", nd, vec)
        pg_flip = astra.create_proj_geom("fanflat_vec", nd, flipped)
        out.append(
            {
                "name": name,
                "vol_geom": {
                    "GridRowCount": n,
                    "GridColCount": n,
                    "option": {k: float(v) for k, v in vg["option"].items()},
                },
                "fanflat": {
                    "det_width": w,
                    "det_count": nd,
                    "angles": [float(a) for a in angles],
                    "source_origin": rs,
                    "origin_det": rd,
                },
                "image": img.astype(float).tolist(),
                "sinogram_fanflat": sino(pg, vg, img).tolist(),
                "sinogram_vec": sino(pg_vec, vg, img).tolist(),
                "vectors_flipped": flipped.tolist(),
                "sinogram_vec_flipped": sino(pg_flip, vg, img).tolist(),
            }
        )
    return out


def main():
    os.makedirs(OUT, exist_ok=True)
    meta = {"astra_version": astra.__version__, "numpy_version": np.__version__}
    for fname, data in [("vectors.json", vectors()), ("projections.json", projections())]:
        with open(os.path.join(OUT, fname), "w") as f:
            json.dump({"generated_by": "benches/peers/astra_vectors.py", **meta, "cases": data}, f, indent=1)
            f.write("\n")
        print("wrote", os.path.join(OUT, fname))


if __name__ == "__main__":
    main()
