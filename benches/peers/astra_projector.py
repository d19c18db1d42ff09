#!/usr/bin/env python3
"""tomocal's projectors side by side with ASTRA's CPU `line_fanflat` (issue 18; not part of
`cargo test` / `cargo bench`).

    python3 benches/peers/astra_projector.py [--sizes 64,128,256,512,1024] [--reps 5] [--skip-sparse-from N]

The geometry is ASTRA's `fanflat` built by `examples/projector_timing.rs` (the script checks that
both computed the same numbers): N x N image of pixel size 1 (ASTRA's default volume window),
180 angles 0:2:358 degrees, source at 2N, detector at 2N beyond the centre, round(sqrt(2) N)
pixels covering the image's circumscribed circle.

For each N the script ALTERNATES, so that a change of load hits both programs: ASTRA timings,
then one run of `target/release/examples/projector_timing --n N` (its JSON line is parsed), then
ASTRA again; the ASTRA figure is the median of both rounds' samples (both rounds are printed).

What is timed on the ASTRA side (float32, CPU, `line_fanflat`):
- forward / back projection: `astra.algorithm.run` of an `FP` / `BP` algorithm whose projector,
  volume and sinogram data objects were created beforehand (median of R runs after a warm-up).
  This leaves out the copies in and out of ASTRA's memory that `astra.create_sino` /
  `astra.create_backprojection` also pay, as tomocal's timings leave out allocating its vectors;
  `FP` and `BP` zero their output before projecting, as tomocal's `apply` overwrites its output.
- one view with a new geometry: a one-angle `fanflat` (a view not in the scan, at another source
  distance, detector rigid with the source) costs ASTRA a new proj_geom, projector, sinogram data
  object and `FP` algorithm, the run, and reading the row back; all of that is timed (median of
  20 R), the image already stored in ASTRA (tomocal's `forward_view` gets the image as a slice).
- ns per intersection divides by tomocal's count of ray-pixel intersections (the same rays).
The CPU time of ASTRA's runs (time.process_time) is printed next to the wall time: a ratio near
1 means ASTRA's CPU projector ran on one thread.

Agreement: tomocal's forward projection (f64) of a seeded image is compared with ASTRA's float32
sinogram of the same image: max |difference| / max |tomocal|, over all views and over the views
off the axes (on views at multiples of 90 degrees some rays run along grid lines, where ASTRA
breaks ties its own way). The new-geometry view of both is also compared with a float64 oracle
written here (`exact_view`), to say which of the two differs. Reported, never a failure.

The venv lives in $ASTRA_VENV (default /tmp/tomocal-astra-venv); `pip install astra-toolbox
numpy` needs PyPI. Checked with astra-toolbox 2.5.0. Machine load: /proc/loadavg is printed at
the start, for each N and at the end.
"""
import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", ".."))
EXE = os.path.join(ROOT, "target", "release", "examples", "projector_timing")


from astra_venv import ensure_astra  # noqa: E402 (the venv helper beside this script)

ensure_astra()
import astra  # noqa: E402
import numpy as np  # noqa: E402

# the new-geometry view: tomocal angle 33.3 degrees (ASTRA 33.3 - 180), source at 2.1 N
NEW_VIEW_DEG, NEW_VIEW_DISTANCE = 33.3, 2.1


def loadavg():
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def fanflat(n):
    """(det_width, det_count, angles, source_origin, origin_det), as projector_timing builds it."""
    rs, rd = 2.0 * n, 2.0 * n
    count = int(round(math.sqrt(2.0) * n))
    half = math.asin(n / math.sqrt(2.0) / rs)
    width = 2.0 * (rs + rd) * math.tan(half) / count
    angles = np.radians(np.arange(0, 360, 2, dtype=np.float64))
    return width, count, angles, rs, rd


def exact_view(image, width, count, sdd):
    """float64 line integrals of the new-geometry view (an oracle independent of both programs):
    every crossing of each ray with the grid lines, the pixel of each piece from its midpoint."""
    n = image.shape[0]
    theta, rs = math.radians(NEW_VIEW_DEG), NEW_VIEW_DISTANCE * n
    source = rs * np.array([-math.sin(theta), math.cos(theta)])
    centre = source + sdd * np.array([math.sin(theta), -math.cos(theta)])
    u = np.array([-math.cos(theta), -math.sin(theta)])
    lines = np.arange(n + 1) - n / 2.0
    row = np.zeros(count)
    for j in range(count):
        d = centre + (j - (count - 1) / 2.0) * width * u - source
        d /= np.linalg.norm(d)
        with np.errstate(divide="ignore"):
            tx, ty = (lines - source[0]) / d[0], (lines - source[1]) / d[1]
        t_in = max(min(tx[0], tx[-1]), min(ty[0], ty[-1]))
        t_out = min(max(tx[0], tx[-1]), max(ty[0], ty[-1]))
        if not t_in < t_out:
            continue
        t = np.concatenate(([t_in, t_out], tx[(tx > t_in) & (tx < t_out)], ty[(ty > t_in) & (ty < t_out)]))
        t.sort()
        mid = source + 0.5 * (t[1:] + t[:-1])[:, None] * d
        col = np.clip(np.floor(mid[:, 0] + n / 2.0).astype(int), 0, n - 1)
        r = np.clip(np.floor(n / 2.0 - mid[:, 1]).astype(int), 0, n - 1)
        row[j] = np.sum(image[r, col] * np.diff(t))
    return row


class Astra:
    """ASTRA's CPU line_fanflat FP and BP on one geometry, data objects created once."""

    def __init__(self, n):
        self.n = n
        self.width, self.count, angles, self.rs, self.rd = fanflat(n)
        self.vol = astra.create_vol_geom(n, n)
        proj = astra.create_proj_geom("fanflat", self.width, self.count, angles, self.rs, self.rd)
        self.pid = astra.create_projector("line_fanflat", proj, self.vol)
        img = np.random.default_rng(18).uniform(0.0, 1.0, (n, n)).astype(np.float32)
        self.vid = astra.data2d.create("-vol", self.vol, img)
        self.sid = astra.data2d.create("-sino", proj, 0.0)
        self.bid = astra.data2d.create("-vol", self.vol, 0.0)
        self.fp = self.algorithm("FP", VolumeDataId=self.vid, ProjectionDataId=self.sid)
        self.bp = self.algorithm("BP", ProjectionDataId=self.sid, ReconstructionDataId=self.bid)

    def algorithm(self, name, **ids):
        cfg = astra.astra_dict(name)
        cfg["ProjectorId"] = self.pid
        cfg.update(ids)
        return astra.algorithm.create(cfg)

    def one_view(self):
        """A new one-angle geometry, projected; returns the row."""
        rs = NEW_VIEW_DISTANCE * self.n
        phi = math.radians(NEW_VIEW_DEG - 180.0)
        rd = self.rs + self.rd - rs
        proj = astra.create_proj_geom("fanflat", self.width, self.count, np.array([phi]), rs, rd)
        pid = astra.create_projector("line_fanflat", proj, self.vol)
        sid = astra.data2d.create("-sino", proj, 0.0)
        cfg = astra.astra_dict("FP")
        cfg.update(ProjectorId=pid, VolumeDataId=self.vid, ProjectionDataId=sid)
        alg = astra.algorithm.create(cfg)
        astra.algorithm.run(alg)
        row = astra.data2d.get(sid)[0]
        astra.algorithm.delete(alg)
        astra.data2d.delete(sid)
        astra.projector.delete(pid)
        return row

    def times(self, reps):
        """Wall-time samples of FP, BP and one view, and the CPU / wall ratio of FP and BP."""
        out = {}
        cpu, wall = 0.0, 0.0
        for key, run, count in [("fp", lambda: astra.algorithm.run(self.fp), reps),
                                ("bp", lambda: astra.algorithm.run(self.bp), reps),
                                ("view", self.one_view, 20 * reps)]:
            run()
            samples = []
            for _ in range(count):
                c, t = time.process_time(), time.perf_counter()
                run()
                samples.append(time.perf_counter() - t)
                if key != "view":
                    cpu += time.process_time() - c
                    wall += samples[-1]
            out[key] = samples
        out["cpu_over_wall"] = cpu / wall
        return out

    def compare(self, folder):
        """Max relative differences to tomocal's dumped sinogram and new-geometry view."""
        image = np.load(os.path.join(folder, "image.npy"))
        tom = np.load(os.path.join(folder, "sinogram.npy"))
        astra.data2d.store(self.vid, image.astype(np.float32))
        astra.algorithm.run(self.fp)
        diff = np.abs(astra.data2d.get(self.sid).astype(np.float64) - tom) / np.abs(tom).max()
        off_axis = np.arange(tom.shape[0]) % 45 != 0  # views at 2k degrees: k % 45 on the axes
        view = np.load(os.path.join(folder, "view.npy"))
        exact = exact_view(image, self.width, self.count, self.rs + self.rd)
        rel = lambda v: float(np.abs(v - exact).max() / np.abs(exact).max())
        return {"max_rel": float(diff.max()), "max_rel_off_axis": float(diff[off_axis].max()),
                "worst_view_deg": 2 * int(np.argmax(diff.max(axis=1))),
                "one_view_tomocal_vs_exact": rel(view),
                "one_view_astra_vs_exact": rel(self.one_view().astype(np.float64))}

    def close(self):
        astra.algorithm.delete([self.fp, self.bp])
        astra.data2d.delete([self.vid, self.sid, self.bid])
        astra.projector.delete(self.pid)


def tomocal(n, reps, skip_sparse, folder):
    cmd = [EXE, "--n", str(n), "--reps", str(reps), "--dump", folder]
    if skip_sparse:
        cmd.append("--skip-sparse")
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def median(samples):
    return float(np.median(samples))


def measure(n, reps, skip_sparse):
    load_before = loadavg()
    a = Astra(n)
    first = a.times(reps)
    with tempfile.TemporaryDirectory() as folder:
        t = tomocal(n, reps, skip_sparse, folder)
        second = a.times(reps)
        agreement = a.compare(folder)
    a.close()
    ff = t["fanflat"]
    if ff["det_count"] != a.count or abs(ff["det_width"] - a.width) > 1e-12 * a.width:
        sys.exit(f"N = {n}: tomocal's geometry {ff} is not ASTRA's ({a.width}, {a.count})")
    astra_s = {k: median(first[k] + second[k]) for k in ("fp", "bp", "view")}
    rounds = {k: [median(first[k]), median(second[k])] for k in ("fp", "bp", "view")}
    cpu = [first["cpu_over_wall"], second["cpu_over_wall"]]
    return {"n": n, "load": [load_before, loadavg()], "astra_s": astra_s, "astra_rounds_s": rounds,
            "astra_cpu_over_wall": cpu, "tomocal": t, "agreement": agreement}


def ratio(r, key, astra_key):
    value = r["tomocal"].get(key)
    return "-" if value is None else f"{value / r['astra_s'][astra_key]:.2f}"


def tables(results):
    lines = ["| N | matrix-free forward | matrix-free adjoint | sparse forward | "
             "sparse adjoint (transposed) | one view, new geometry |",
             "|---|---|---|---|---|---|"]
    for r in results:
        cells = [ratio(r, "mf_forward_s", "fp"), ratio(r, "mf_adjoint_s", "bp"),
                 ratio(r, "sparse_forward_s", "fp"), ratio(r, "sparse_adjoint_transposed_s", "bp"),
                 ratio(r, "one_view_s", "view")]
        lines.append(f"| {r['n']} | " + " | ".join(cells) + " |")
    lines += ["", "| N | ASTRA FP / BP / view | tomocal mf fwd / adj / view | sparse fwd / adj | "
              "ns per intersection: tomocal mf fwd, sparse fwd, ASTRA FP | 2-thread speed-up fwd / adj | "
              "LSQR per iteration / (fwd + adj): mf, sparse | peak MiB mf, all | max rel. diff (off axis) | "
              "one view vs exact: tomocal, ASTRA | load |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        t, s = r["tomocal"], r["astra_s"]
        ms = lambda v: "-" if v is None else f"{1e3 * v:.3g}"
        ns = lambda v: "-" if v is None else f"{1e9 * v / t['intersections']:.1f}"
        mf2 = t["mf_forward_s"] + t["mf_adjoint_s"]
        sp2 = t.get("sparse_forward_s", 0.0) + t.get("sparse_adjoint_transposed_s", 0.0)
        lsqr = f"{t['mf_lsqr_per_iter_s'] / mf2:.2f}" if "mf_lsqr_per_iter_s" in t else "-"
        lsqr += f", {t['sparse_lsqr_per_iter_s'] / sp2:.2f}" if "sparse_lsqr_per_iter_s" in t else ", -"
        speed = "-"
        if "mf_forward_2t_s" in t:
            speed = (f"{t['mf_forward_s'] / t['mf_forward_2t_s']:.2f} / "
                     f"{t['mf_adjoint_s'] / t['mf_adjoint_2t_s']:.2f}")
        ag = r["agreement"]
        lines.append(
            f"| {r['n']} | {ms(s['fp'])} / {ms(s['bp'])} / {ms(s['view'])} ms | "
            f"{ms(t['mf_forward_s'])} / {ms(t['mf_adjoint_s'])} / {ms(t['one_view_s'])} ms | "
            f"{ms(t.get('sparse_forward_s'))} / {ms(t.get('sparse_adjoint_transposed_s'))} ms | "
            f"{ns(t['mf_forward_s'])}, {ns(t.get('sparse_forward_s'))}, {ns(s['fp'])} | {speed} | "
            f"{lsqr} | {t['peak_mib_matrix_free']:.0f}, {t['peak_mib']:.0f} | "
            f"{ag['max_rel']:.1e} ({ag['max_rel_off_axis']:.1e}) | {ag['one_view_tomocal_vs_exact']:.1e}, "
            f"{ag['one_view_astra_vs_exact']:.1e} | {' to '.join(r['load'])} |")
    return "\n".join(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="64,128,256,512,1024")
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--skip-sparse-from", type=int, default=2048,
                        help="sizes from this N on run tomocal without the sparse matrix")
    args = parser.parse_args()
    try:
        sizes = [int(s) for s in args.sizes.split(",")]
    except ValueError:
        sys.exit(f"--sizes must be a comma-separated list of whole numbers, not {args.sizes!r}")
    if args.reps < 1 or any(n < 1 for n in sizes):
        sys.exit("--reps and every size must be at least 1")
    subprocess.check_call(["cargo", "build", "--release", "-q", "--example", "projector_timing"],
                          cwd=ROOT)
    print(f"ASTRA {astra.__version__}, numpy {np.__version__}; load average at the start: {loadavg()}",
          flush=True)
    results = []
    for n in sizes:
        r = measure(n, args.reps, n >= args.skip_sparse_from)
        results.append(r)
        print(json.dumps(r), flush=True)
    print(f"load average at the end: {loadavg()}\n")
    print(tables(results))


if __name__ == "__main__":
    main()
