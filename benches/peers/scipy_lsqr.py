#!/usr/bin/env python3
"""scipy yardstick for tomocal's LSQR benchmark (not part of `cargo test` / `cargo bench`).

Loads the CSR projection matrix written by `examples/export_matrix.rs`, runs
`scipy.sparse.linalg.lsqr` for 50 iterations (tolerances 0, so it cannot stop early) and one
forward + adjoint product, and prints the median time per LSQR iteration next to the floor.

    cargo run --release --example export_matrix -- 128 /tmp/tomocal_n128
    /tmp/venv/bin/python benches/peers/scipy_lsqr.py /tmp/tomocal_n128 [repeats]

Set OMP_NUM_THREADS / OPENBLAS_NUM_THREADS to compare thread counts; scipy's sparse
matrix-vector products are single-threaded.
"""
import os
import sys
import time

import numpy as np
import scipy
import scipy.sparse as sps
from scipy.sparse.linalg import lsqr

ITERS = 50


def load(folder):
    ld = lambda name: np.load(os.path.join(folder, name + ".npy"))
    rows, cols = (int(v) for v in ld("shape"))
    a = sps.csr_matrix(
        (ld("data"), ld("indices").astype(np.int32), ld("indptr").astype(np.int64)),
        shape=(rows, cols),
    )
    return a, ld("b"), ld("x_true")


def median_time(f, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def main():
    folder = sys.argv[1]
    repeats = int(sys.argv[2]) if len(sys.argv) > 2 else 10
    a, b, x_true = load(folder)
    def floor():
        y = a @ x_true
        a.T @ y

    def run():
        r = lsqr(a, b, atol=0.0, btol=0.0, conlim=0.0, iter_lim=ITERS)
        assert r[2] == ITERS, r[2]
        return r

    r = run()
    err = np.linalg.norm(r[0] - x_true) / np.linalg.norm(x_true)
    t_floor = median_time(floor, 5 * repeats)
    t_lsqr = median_time(run, repeats)
    n = int(round(np.sqrt(a.shape[1])))
    print(f"scipy {scipy.__version__}, numpy {np.__version__}; N = {n}: "
          f"{a.shape[0]} x {a.shape[1]}, nnz {a.nnz}")
    print(f"  fwd+adj (floor)      : {t_floor * 1e3:9.3f} ms")
    print(f"  lsqr, {ITERS} iterations : {t_lsqr * 1e3:9.3f} ms "
          f"= {t_lsqr / ITERS * 1e3:.3f} ms/iter "
          f"({t_lsqr / ITERS / t_floor:.2f} x floor); rel. error {err:.4f}")


if __name__ == "__main__":
    main()
