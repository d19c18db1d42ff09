#!/usr/bin/env python3
"""ASTRA yardstick for tomocal's fan-beam FBP (not part of `cargo test` / `cargo bench`).

README: ASTRA's CPU `FBP` algorithm supports the `parallel` geometry only; fan-beam FBP exists
only as `FBP_CUDA` (GPU). So the closest CPU ASTRA route is used and named as such:

  A. "ASTRA rebinned": the exact fan-beam line integrals (flat detector) rebinned to parallel beam
     here (bilinear in angle and detector, both conjugate measurements averaged), then ASTRA's CPU
     `FBP` (parallel, `linear` projector).
  B. "ASTRA parallel": ASTRA's CPU `FBP` on exact *parallel-beam* line integrals of the same
     phantom (no rebinning): what ASTRA's FBP reaches at that sampling with ideal data.

(ASTRA's CPU fan-beam `BP` cannot finish an FBP: it is the transpose of the line projector, with
no fan-beam distance weight 1/U^2, so tomocal's filtered rows followed by ASTRA's BP are not an
FBP; that route is not built.)

Both are scored like tomocal's FBP of the same fan data: relative L2 error against the 8 x 8
supersampled phantom on the same 512 x 512 grid. The data come from tomocal's exact line
integrals (`tests/fbp.rs`, `write_peer_data`):

    TOMOCAL_FBP_PEER_DIR=/tmp/fbp_peer cargo test --release --test fbp -- --ignored write_peer_data
    python3 benches/peers/astra_fbp.py /tmp/fbp_peer

The script makes a venv (`python3 -m venv`, `pip install astra-toolbox numpy`) at
`$ASTRA_VENV` (default /tmp/tomocal-astra-venv) when astra is not importable, and re-runs itself
there. Conventions (docs/conventions.md, docs/fbp.md): tomocal's source sits at
R (-sin theta, cos theta), ASTRA fanflat's at R (sin phi, -cos phi), so phi = theta - pi. An
ASTRA `parallel` angle a has rays along (sin a, -cos a) through s (cos a, sin a); the fan ray of
tomocal view theta at angle gamma from the central ray (counter-clockwise; a flat pixel at t has
gamma = -atan(t / SDD)) is that line with a = theta + gamma, s = R sin(gamma). ASTRA works in
pixel units here (lengths / pixel size), so its image is divided by the pixel size to give
1/mm like tomocal's.
"""
import json
import os
import sys
import time


from astra_venv import ensure_astra  # noqa: E402 (the venv helper beside this script)

ensure_astra()
import astra  # noqa: E402
import numpy as np  # noqa: E402


def rel_err(x, t):
    return float(np.linalg.norm(x - t) / np.linalg.norm(t))


def rebin(fan, sod, sdd, w, theta0, dtheta, alphas, s):
    """Fan (flat detector, tomocal convention) -> parallel (ASTRA convention), bilinear."""
    n_views, n_det = fan.shape
    a = alphas[:, None]
    out = np.zeros((len(alphas), len(s)))
    gamma = np.arcsin(s / sod)[None, :]
    # the line (a, s) is measured at theta = a - gamma (ray gamma) and theta = a + pi + gamma
    # (ray -gamma)
    for theta, g in ((a - gamma, gamma), (a + np.pi + gamma, -gamma)):
        t = -sdd * np.tan(g)
        j = t / w + 0.5 * (n_det - 1)
        i = np.mod((theta - theta0) / dtheta, n_views)
        i0 = np.floor(i).astype(int)
        fi = i - i0
        i1 = (i0 + 1) % n_views
        j0 = np.floor(j).astype(int)
        fj = j - j0
        j = np.broadcast_to(j, i.shape)
        j0 = np.broadcast_to(j0, i.shape)
        fj = np.broadcast_to(fj, i.shape)

        def at(ii, jj):
            ok = (jj >= 0) & (jj < n_det)
            return np.where(ok, fan[ii, np.clip(jj, 0, n_det - 1)], 0.0)

        v = ((1 - fi) * ((1 - fj) * at(i0, j0) + fj * at(i0, j0 + 1))
             + fi * ((1 - fj) * at(i1, j0) + fj * at(i1, j0 + 1)))
        out += 0.5 * v
    return out


def astra_fbp(sino, spacing_px, alphas, n, filt):
    vol = astra.create_vol_geom(n, n)
    proj = astra.create_proj_geom("parallel", spacing_px, sino.shape[1], alphas)
    pid = astra.create_projector("linear", proj, vol)
    sid = astra.data2d.create("-sino", proj, sino.astype(np.float32))
    rid = astra.data2d.create("-vol", vol, 0)
    cfg = astra.astra_dict("FBP")
    cfg["ProjectorId"] = pid
    cfg["ProjectionDataId"] = sid
    cfg["ReconstructionDataId"] = rid
    cfg["FilterType"] = filt
    alg = astra.algorithm.create(cfg)
    t = time.perf_counter()
    astra.algorithm.run(alg)
    secs = time.perf_counter() - t
    x = astra.data2d.get(rid).astype(np.float64)
    astra.algorithm.delete(alg)
    astra.data2d.delete([sid, rid])
    astra.projector.delete(pid)
    return x, secs


def main():
    folder = sys.argv[1] if len(sys.argv) > 1 else "/tmp/fbp_peer"
    ld = lambda name: np.load(os.path.join(folder, name + ".npy"))
    sod, sdd, w, n_det, n_views, h, n, ds, par_span_deg, step_deg = ld("meta")
    n_det, n_views, n = int(n_det), int(n_views), int(n)
    fan, par, truth = ld("fan"), ld("parallel"), ld("truth")
    theta0, dtheta = np.pi, np.radians(step_deg)  # tomocal views at 180 + 0.5 i degrees
    alphas = np.pi * np.arange(n_views) / n_views
    s = (np.arange(n_det) - 0.5 * (n_det - 1)) * ds
    t = time.perf_counter()
    rebinned = rebin(fan, sod, sdd, w, theta0, dtheta, alphas, s)
    t_rebin = time.perf_counter() - t
    # check the rebinning against the exact parallel data
    rebin_err = rel_err(rebinned, par)
    results = {"astra": astra.__version__, "rebinning_error_vs_exact_parallel": rebin_err,
               "rebinning_seconds": t_rebin}
    print(f"ASTRA {astra.__version__}; rebinning fan -> parallel: {t_rebin:.2f} s, "
          f"relative difference to exact parallel data {rebin_err:.2e}")
    for filt in ("ram-lak", "hann"):
        row = {}
        tom = ld(f"tomocal_{filt}")
        row["tomocal_fan_fbp"] = rel_err(tom, truth)
        x, secs = astra_fbp(rebinned, ds / h, alphas, n, filt)
        row["astra_rebinned_fbp"] = rel_err(x / h, truth)
        row["astra_rebinned_seconds"] = secs
        x, secs = astra_fbp(par, ds / h, alphas, n, filt)
        row["astra_parallel_fbp"] = rel_err(x / h, truth)
        row["astra_parallel_seconds"] = secs
        row["tomocal_over_astra_rebinned"] = row["tomocal_fan_fbp"] / row["astra_rebinned_fbp"]
        row["tomocal_over_astra_parallel"] = row["tomocal_fan_fbp"] / row["astra_parallel_fbp"]
        results[filt] = row
        print(f"{filt:8}: tomocal fan FBP {row['tomocal_fan_fbp']:.4f} | ASTRA rebinned + CPU FBP "
              f"{row['astra_rebinned_fbp']:.4f} ({row['astra_rebinned_seconds']:.2f} s) | ASTRA "
              f"CPU FBP on exact parallel data {row['astra_parallel_fbp']:.4f} "
              f"({row['astra_parallel_seconds']:.2f} s) | ratios "
              f"{row['tomocal_over_astra_rebinned']:.3f}, {row['tomocal_over_astra_parallel']:.3f}")
    with open(os.path.join(folder, "astra_results.json"), "w") as f:
        json.dump(results, f, indent=1)


if __name__ == "__main__":
    main()
