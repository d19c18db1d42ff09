"""The Python layer's cost over the Rust call it wraps, at N = 256 (issue 18's geometry: 180
views over 0:2:358 degrees, source at 2 image widths, flat detector), single-threaded:

- forward projection: `Projector.forward` (checks, the call, the reshape), and `tomocal.project`
  (which also builds the projector), against the same projection timed inside Rust
  (`_time_forward`), medians of alternating rounds;
- a 20-iteration CGLS reconstruction: `tomocal.reconstruct`'s wall time against the time its
  Rust solve reports (`info.seconds`), medians.

    python python/benches/overhead.py [--n 256] [--rounds 15]
"""
import argparse
import json
import os
import statistics
import time

import numpy as np

import tomocal


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=15)
    a = ap.parse_args()
    n = a.n
    angles = np.radians(np.arange(0, 360, 2.0))
    g = tomocal.Geometry.fanflat(1.0, int(2.4 * n), angles, 2.0 * n, 1.0 * n)
    x = tomocal.shepp_logan(n)
    p = tomocal.Projector(g, n, threads=1)
    b = p.forward(x)
    py_fwd, py_project, rust_fwd = [], [], []
    for _ in range(a.rounds):
        t = time.perf_counter()
        p.forward(x)
        py_fwd.append(time.perf_counter() - t)
        t = time.perf_counter()
        tomocal.project(x, g, threads=1)  # builds the projector too
        py_project.append(time.perf_counter() - t)
        rust_fwd.append(p._p._time_forward(x.reshape(-1), 1, 1))
    py_rec, rust_rec = [], []
    for _ in range(max(a.rounds // 3, 3)):
        t = time.perf_counter()
        _, info = tomocal.reconstruct(b, g, n, "cgls", max_iter=20, ne_tol=0.0, threads=1)
        py_rec.append(time.perf_counter() - t)
        rust_rec.append(info.seconds)
        assert info.iterations == 20
    med = statistics.median
    out = {"n": n, "loadavg": os.getloadavg(),
           "forward_python_s": med(py_fwd), "forward_rust_s": med(rust_fwd),
           "forward_overhead": med(py_fwd) / med(rust_fwd) - 1,
           "project_python_s": med(py_project),
           "project_overhead": med(py_project) / med(rust_fwd) - 1,
           "cgls20_python_s": med(py_rec), "cgls20_rust_s": med(rust_rec),
           "cgls20_overhead": med(py_rec) / med(rust_rec) - 1}
    print(json.dumps(out))


if __name__ == "__main__":
    main()
