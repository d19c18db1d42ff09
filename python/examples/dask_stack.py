"""A stack of slices, each calibrated and reconstructed by one Dask task.

A drifting scanner: every slice of the stack was measured with its own unknown per-block source
angle and distance offsets. The client makes each slice's data (exact line integrals of the
analytic phantom along the true rays, 1% noise: no pixel projector made them), ships the
sinogram and the stated geometry to a worker, and gets the calibrated image and offsets back.
The same stack is then done in this one process, single-threaded and with all cores, and the
speed-ups are printed with the data moved per slice and each worker's peak memory.

    python python/examples/dask_stack.py                 # 8 slices, N = 128, 2 workers
    python python/examples/dask_stack.py --scheduler tcp://host:8786   # any Dask cluster

The same `calibrate_slice` runs unchanged on any cluster: point `--scheduler` at it.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

import numpy as np

import tomocal


def stated_geometry(n: int) -> tomocal.Geometry:
    """180 views over the full circle, source at 2 image widths, a flat detector that sees the
    whole image (ASTRA `fanflat` terms)."""
    angles = np.radians(np.arange(0, 360, 2.0)) + 0.01
    n_det = int(np.ceil(2.4 * n))
    return tomocal.Geometry.fanflat(1.0, n_det, angles, 2.0 * n, 1.0 * n)


def make_slice(seed: int, n: int, blocks: int):
    """The slice's sinogram and its true block offsets (degrees, length), zero mean (the
    anchored gauge)."""
    stated = stated_geometry(n)
    rng = np.random.default_rng(seed)
    da = rng.uniform(-0.25, 0.25, blocks)
    dr = rng.uniform(-0.03, 0.03, blocks) * n
    da, dr = da - da.mean(), dr - dr.mean()
    per = stated.n_views // blocks
    phi = np.radians(stated.angles_deg - 180.0) + np.repeat(np.radians(da), per)
    r = stated.distances + np.repeat(dr, per)
    sdd = stated.detector["source_detector_distance"]
    s = np.stack([r * np.sin(phi), -r * np.cos(phi)], 1)
    d = np.stack([-(sdd - r) * np.sin(phi), (sdd - r) * np.cos(phi)], 1)
    u = np.stack([np.cos(phi), np.sin(phi)], 1)
    true = tomocal.Geometry.fanflat_vec(np.hstack([s, d, u]), stated.n_rays)
    b = tomocal.shepp_logan_sinogram(true, n)
    b += 0.01 * np.linalg.norm(b) / np.sqrt(b.size) * rng.standard_normal(b.shape)
    return b, np.stack([da, dr], 1)


def calibrate_slice(sinogram: np.ndarray, stated: tomocal.Geometry, n: int, blocks: int,
                    threads: int = 1) -> dict:
    """One task: calibrate and reconstruct one slice (what a worker runs)."""
    t = time.perf_counter()
    res = tomocal.calibrate(sinogram, stated, n, blocks, bounds=(0.5, 0.05 * n),
                            threads=threads)
    return {"image": res.image, "offsets": res.offsets, "seconds": time.perf_counter() - t,
            "records": len(res.history),
            "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def run_dask(stack, stated, n, blocks, workers, scheduler, timeout=None):
    """The stack on Dask, one task per slice; the results and the wall time."""
    from dask.distributed import Client, LocalCluster, wait

    cluster = None
    if scheduler is None:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(scheduler)
    try:
        client.wait_for_workers(workers)
        if __name__ != "__main__":
            # imported as a module (a test, another script): the workers import it too, so
            # send them the file (run as a script, its functions travel by value)
            client.upload_file(__file__)
        # warm each worker (import tomocal, page in the library) outside the timing
        client.run(lambda: tomocal.__version__)
        t = time.perf_counter()
        futures = [client.submit(calibrate_slice, b, stated, n, blocks, 1, pure=False)
                   for b in stack]
        wait(futures, timeout=timeout)  # a worker that cannot run the task ends the wait
        out = client.gather(futures)
        return out, time.perf_counter() - t
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slices", type=int, default=8)
    ap.add_argument("--n", type=int, default=128)
    ap.add_argument("--blocks", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--scheduler", default=None, help="address of a running Dask scheduler")
    ap.add_argument("--skip-local", action="store_true", help="no one-process runs")
    a = ap.parse_args(argv)

    stated = stated_geometry(a.n)
    made = [make_slice(seed, a.n, a.blocks) for seed in range(a.slices)]
    stack = [b for b, _ in made]
    truth = [t for _, t in made]

    out, t_dask = run_dask(stack, stated, a.n, a.blocks, a.workers, a.scheduler)
    report = {"slices": a.slices, "n": a.n, "blocks": a.blocks, "workers": a.workers,
              "cores": os.cpu_count(), "loadavg": os.getloadavg(),
              "dask_seconds": t_dask,
              "bytes_in_per_slice": stack[0].nbytes,
              "bytes_out_per_slice": out[0]["image"].nbytes + out[0]["offsets"].nbytes,
              "worker_peak_rss_mib": max(o["peak_rss_mib"] for o in out),
              "task_seconds": [round(o["seconds"], 3) for o in out]}
    x = tomocal.shepp_logan(a.n)
    err = [float(np.linalg.norm(o["image"] - x) / np.linalg.norm(x)) for o in out]
    dist = [float(np.abs(o["offsets"][:, 1] - t[:, 1]).max()) for o, t in zip(out, truth)]
    report.update(image_error_median=float(np.median(err)), distance_error_max=max(dist))
    if not a.skip_local:
        for threads in (1, 0):
            t = time.perf_counter()
            local = [calibrate_slice(b, stated, a.n, a.blocks, threads) for b in stack]
            dt = time.perf_counter() - t
            key = "one_process_1_thread" if threads == 1 else "one_process_all_cores"
            report[key + "_seconds"] = dt
            report["speedup_over_" + key] = dt / t_dask
            # the same answer wherever a slice ran (and with any thread count)
            report[key + "_max_image_difference"] = max(
                float(np.abs(lo["image"] - o["image"]).max()) for lo, o in zip(local, out))
    print(json.dumps(report))
    return report


if __name__ == "__main__":
    main()
