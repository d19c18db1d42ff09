"""Projection, reconstruction and self-calibration on numpy arrays."""

from __future__ import annotations

from typing import Callable, NamedTuple, Optional, Sequence, Union

import numpy as np

from . import _native
from ._checks import array, threads as _threads
from ._progress import Callback
from .geometry import Geometry, Grid, GridLike, as_grid

METHODS = ("hybrid-lsqr", "lsqr", "cgls", "fista", "irn", "fbp")
MODEL_TERMS = ("detector_shift", "detector_tilt", "rigid_motion")


class Result(dict):
    """A dict whose keys are also attributes (as scipy's `OptimizeResult`)."""

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None

    def __repr__(self) -> str:
        keys = ", ".join(k for k in self if not isinstance(self[k], np.ndarray))
        return f"Result({keys}; arrays: " + ", ".join(
            f"{k}{self[k].shape}" for k in self if isinstance(self[k], np.ndarray)) + ")"


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a run: the run stopped cleanly at its last accepted state, which is
    `.result` (the same kind of value the call returns). A script stops as on any Ctrl-C; a
    notebook can keep the result: `except tomocal.Interrupted as e: res = e.result`."""

    def __init__(self, result):
        super().__init__("interrupted; the last accepted state is in .result")
        self.result = result


def _geometry(g) -> Geometry:
    if not isinstance(g, Geometry):
        raise TypeError(f"geometry must be a tomocal.Geometry, got {type(g).__name__}")
    return g


class Projector:
    """The system matrix `A` of `geometry` on `grid`, matrix-free (exact line-intersection
    lengths, docs/conventions.md), built once and applied many times.

    `forward` and `adjoint` take and give 2D arrays; `matvec` and `rmatvec` flat ones, so the
    projector is a `scipy.sparse.linalg.LinearOperator` by `aslinearoperator(P)` or
    `P.as_linear_operator()`.

    >>> import numpy as np, tomocal
    >>> g = tomocal.Geometry.fanflat(1.0, 24, np.linspace(0, np.pi, 8, endpoint=False), 40, 20)
    >>> P = tomocal.Projector(g, 16)
    >>> x, y = np.random.rand(16 * 16), np.random.rand(8 * 24)
    >>> bool(abs(P.matvec(x) @ y - x @ P.rmatvec(y)) < 1e-9 * abs(x @ P.rmatvec(y)))
    True
    """

    def __init__(self, geometry: Geometry, grid: GridLike, threads: int = 0):
        self.geometry, self.grid = _geometry(geometry), as_grid(grid)
        self.threads = _threads(threads)
        self._p = _native.Projector(self.geometry._g, self.grid.rows, self.grid.cols,
                                    float(self.grid.pixel_size))
        self.shape = self._p.shape
        self.dtype = np.dtype(np.float64)

    def forward(self, image: np.ndarray) -> np.ndarray:
        """The sinogram `(n_views, n_rays)` of `image` `(rows, cols)`."""
        image = array("image", image, self.grid.shape)
        return self._p.forward(image, self.threads).reshape(self.geometry.sinogram_shape)

    def adjoint(self, sinogram: np.ndarray) -> np.ndarray:
        """The back-projection `A^T y` `(rows, cols)` of `sinogram` `(n_views, n_rays)`."""
        sinogram = array("sinogram", sinogram, self.geometry.sinogram_shape)
        return self._p.adjoint(sinogram, self.threads).reshape(self.grid.shape)

    def matvec(self, x: np.ndarray) -> np.ndarray:
        """`A x` for a flat image (or `(n, 1)` column, as scipy passes)."""
        x = array("x", x)
        if x.size != self.shape[1]:
            raise ValueError(f"x has {x.size} entries, expected {self.shape[1]}")
        y = self._p.forward(x.reshape(-1), self.threads)
        return y.reshape(-1, 1) if x.ndim == 2 else y

    def rmatvec(self, y: np.ndarray) -> np.ndarray:
        """`A^T y` for a flat sinogram (or `(m, 1)` column)."""
        y = array("y", y)
        if y.size != self.shape[0]:
            raise ValueError(f"y has {y.size} entries, expected {self.shape[0]}")
        x = self._p.adjoint(y.reshape(-1), self.threads)
        return x.reshape(-1, 1) if y.ndim == 2 else x

    def as_linear_operator(self):
        """This projector as a `scipy.sparse.linalg.LinearOperator` (needs scipy)."""
        from scipy.sparse.linalg import LinearOperator

        return LinearOperator(self.shape, matvec=self.matvec, rmatvec=self.rmatvec,
                              dtype=np.float64)

    def __repr__(self) -> str:
        return f"Projector({self.geometry!r} on {self.grid})"


def project(image: np.ndarray, geometry: Geometry, grid: Optional[GridLike] = None,
            threads: int = 0) -> np.ndarray:
    """Forward projection: the sinogram `(n_views, n_rays)` of `image` `(rows, cols)`.

    `grid` defaults to the image's shape with pixel size 1 (ASTRA's default volume).

    >>> import numpy as np, tomocal
    >>> g = tomocal.Geometry.fanflat(1.0, 33, np.array([0.0]), 100.0, 0.0)
    >>> y = tomocal.project(np.ones((16, 16)), g)
    >>> y.shape, float(y[0, 16])  # the central ray crosses 16 pixels of side 1
    ((1, 33), 16.0)
    """
    image = array("image", image)
    if image.ndim != 2:
        raise ValueError(f"image has shape {image.shape}, expected (rows, cols)")
    grid = as_grid(grid if grid is not None else image.shape)
    return Projector(geometry, grid, threads).forward(image)


def backproject(sinogram: np.ndarray, geometry: Geometry, grid: GridLike,
                threads: int = 0) -> np.ndarray:
    """The adjoint of `project`: `A^T y` as an image `(rows, cols)` of `grid`.

    >>> import numpy as np, tomocal
    >>> g = tomocal.Geometry.fanflat(1.0, 40, np.array([0.3, 1.9, 4.0]), 50.0, 25.0)
    >>> x, y = np.random.rand(16, 16), np.random.rand(3, 40)
    >>> lhs = float((tomocal.project(x, g) * y).sum())
    >>> rhs = float((x * tomocal.backproject(y, g, 16)).sum())
    >>> abs(lhs - rhs) < 1e-12 * abs(rhs)   # <A x, y> = <x, A^T y>
    True
    """
    return Projector(geometry, grid, threads).adjoint(sinogram)


def reconstruct(sinogram: np.ndarray, geometry: Geometry, grid: GridLike,
                method: str = "hybrid-lsqr", *, threads: int = 0,
                callback: Optional[Callable[[dict], object]] = None, progress: bool = False,
                filter: str = "ram-lak", **options):
    """Reconstructs the image from `sinogram` `(n_views, n_rays)` with the geometry known.

    `method`: 'hybrid-lsqr' (Tikhonov with lambda by weighted GCV; stops by itself), 'lsqr',
    'cgls' (regularized by stopping), 'fista' (nonnegativity; `tikhonov=` or `l1=` penalty,
    `x_min`, `x_max`), 'irn' (l1 by reweighted norms, `nonnegative=`), or 'fbp' (filtered
    back-projection, `filter=` 'ram-lak', 'shepp-logan', 'cosine', 'hamming', 'hann').
    `options`: `max_iter` for every iterative method, `reorth`, `noise_level`, `eta` where the
    method has them; an unknown option raises.

    `callback(record)` is called after each iteration with a dict (`iteration`,
    `relative_residual`, `lambda`); returning False stops the run. `progress=True` shows a bar
    (tqdm when installed). Ctrl-C stops cleanly and raises `Interrupted` with the result.

    Returns `(image, info)`: `info` has `solver`, `iterations`, `stop`, `success`, `lambda`,
    `relative_residuals`, `forward_products`, `adjoint_products`, `summary`, `seconds` (the
    time inside Rust).

    >>> import numpy as np, tomocal
    >>> g = tomocal.Geometry.fanflat(1.0, 72, np.linspace(0, 2 * np.pi, 90, endpoint=False), 64, 32)
    >>> x = tomocal.shepp_logan(32, 32)
    >>> b = tomocal.shepp_logan_sinogram(g, 32, 32)   # exact line integrals
    >>> img, info = tomocal.reconstruct(b, g, 32, "cgls", max_iter=20)
    >>> bool(np.linalg.norm(img - x) < 0.3 * np.linalg.norm(x)), info.iterations
    (True, 20)
    """
    geometry = _geometry(geometry)
    grid = as_grid(grid)
    sinogram = array("sinogram", sinogram, geometry.sinogram_shape)
    if method not in METHODS:
        raise ValueError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    total = options.get("max_iter")  # the bar's length; a bad value is refused by the solver
    total = total if isinstance(total, int) else (200 if method == "irn" else 100)
    cb = Callback(callback, progress, total, f"reconstruct ({method})", "iteration")
    try:
        x, info = _native.reconstruct(geometry._g, grid.rows, grid.cols, float(grid.pixel_size),
                                      sinogram, method, options, _threads(threads), cb.native,
                                      filter)
    finally:
        cb.close()
    out = (x.reshape(grid.shape), Result(info))
    if info["interrupted"]:
        raise Interrupted(out)
    return out


def _default_bounds(geometry: Geometry) -> tuple[float, float]:
    """Half the mean angular step (degrees) and 2% of the mean source distance (the CLI's)."""
    a = geometry.angles_deg
    step = float(np.mean(np.abs(np.diff(a)))) if a.size > 1 else 1.0
    return step / 2, 0.02 * float(np.mean(geometry.distances))


def calibrate(sinogram: np.ndarray, geometry: Geometry, grid: GridLike,
              unknowns: Union[int, str, Sequence] = 12, bounds=None, *,
              method: str = "hybrid-lsqr", max_records: int = 10, stop_tol: float = 1e-3,
              geometry_step: str = "auto", accel: str = "none",
              first_image: str = "image-step", refine: str = "auto", threads: int = 0,
              callback: Optional[Callable[[dict], object]] = None, progress: bool = False,
              **options) -> Result:
    """Reconstructs the image and calibrates the geometry together (block coordinate descent).

    `unknowns`:
      - an int `k`: each of `k` blocks of consecutive views gets a source-angle and a
        source-distance offset (the paper's model; `k` must divide the views);
      - 'per-view': one pair per view;
      - model terms, e.g. `["detector_shift"]`, `[("detector_shift", "global"),
        ("rigid_motion", "per-view")]` (terms: detector_shift, detector_tilt, rigid_motion;
        sharing 'global' or 'per-view', default 'global'), fitted with exact Jacobians.
    `bounds`: for (angle, distance) unknowns, `(angle_deg, distance)` half-widths (default:
    half the mean angular step, 2% of the mean distance); for model terms, one half-width for
    all or a dict `{term: half_width}` in the term's units (docs/geometry-models.md).

    The offsets are anchored as a scanner is: the common rotation and the common distance
    scale stay at the stated geometry's (the data cannot see them, docs/calibration.md).
    `refine`: 'auto' (per view, 5 last records on a finer pixel grid, 2x or from 128 pixels a
    side 1.5x, while it is at most 512 pixels a side, the angles held at the stated ones until
    then), 'off' or 'always'; the
    image is returned on `grid` either way.

    Returns a `Result` with `image`, `image_initial` (the stated geometry's reconstruction),
    `geometry` (the calibrated `Geometry`; `.vectors` and `.to_astra()` give ASTRA's form),
    `offsets` `(k, 2)` (degrees, length), `history` (one dict per record), `stop`, `success`,
    `kept_start`, `relative_residual_initial`, `relative_residual`, `seconds`. Model terms
    give `image`, `parameters`, `vectors`, `geometry` (vector rows when a tilt leaves the
    per-view form), `judged_misfit(_initial)`; they also take a vector-row geometry.

    `callback(record)` gets each record as a dict and stops the run by returning False;
    `progress=True` shows a bar; Ctrl-C stops at the last accepted record and raises
    `Interrupted` carrying the result.

    >>> import numpy as np, tomocal
    >>> g = tomocal.Geometry.fanflat(1.0, 72, np.radians(np.arange(0, 360, 4.0)) + 0.01, 64, 32)
    >>> b = tomocal.shepp_logan_sinogram(g, 32)
    >>> res = tomocal.calibrate(b, g, 32, 6, bounds=(0.5, 1.0), max_records=3)
    >>> res.offsets.shape, bool((abs(res.offsets) <= [0.5, 1.0]).all()), len(res.history) <= 3
    ((6, 2), True, True)
    >>> res.geometry.to_astra()["type"]   # per-block distances: a vector geometry
    'fanflat_vec'
    """
    geometry = _geometry(geometry)
    grid = as_grid(grid)
    sinogram = array("sinogram", sinogram, geometry.sinogram_shape)
    if method not in METHODS or method == "fbp":
        raise ValueError(
            f"method {method!r}: calibrate needs an iterative image solver "
            f"({', '.join(METHODS[:-1])}); start from FBP with first_image='fbp'")
    n = _threads(threads)
    if isinstance(unknowns, (list, tuple)):
        return _calibrate_model(sinogram, geometry, grid, unknowns, bounds, method, max_records,
                                n, callback, progress, options)
    if unknowns == "per-view":
        blocks = geometry.n_views
    elif isinstance(unknowns, (int, np.integer)) and not isinstance(unknowns, bool):
        blocks = int(unknowns)
    else:
        raise ValueError(f"unknowns = {unknowns!r}: expected an int (blocks), 'per-view' or "
                         f"a list of model terms ({', '.join(MODEL_TERMS)})")
    angle_bound, distance_bound = _default_bounds(geometry) if bounds is None else bounds
    cb = Callback(callback, progress, max_records, "calibrate", "record")
    try:
        out = _native.calibrate(geometry._g, grid.rows, grid.cols, float(grid.pixel_size),
                                sinogram, blocks, float(angle_bound), float(distance_bound),
                                method, options, max_records=max_records, stop_tol=stop_tol,
                                geometry_step=geometry_step, accel=accel,
                                first_image=first_image, refine=refine, threads=n,
                                callback=cb.native)
    finally:
        cb.close()
    out["image"] = out["image"].reshape(grid.shape)
    out["image_initial"] = out["image_initial"].reshape(grid.shape)
    out["geometry"] = Geometry(out["geometry"])
    return _finish(Result(out))


def _calibrate_model(sinogram, geometry, grid, unknowns, bounds, method, max_records, threads,
                     callback, progress, options) -> Result:
    terms = []
    for t in unknowns:
        name, sharing = (t, "global") if isinstance(t, str) else tuple(t)
        if name not in MODEL_TERMS:
            raise ValueError(f"model term {name!r}: expected one of {', '.join(MODEL_TERMS)}")
        if isinstance(bounds, dict):
            if name not in bounds:
                raise ValueError(f"bounds has no half-width for {name!r}")
            half = bounds[name]
        elif bounds is None:
            raise ValueError("model terms need bounds: one half-width or {term: half_width}")
        else:
            half = bounds
        terms.append((name, sharing, float(half)))
    cb = Callback(callback, progress, max(max_records, 12), "calibrate", "record")
    try:
        out = _native.calibrate_model(geometry._g, grid.rows, grid.cols, float(grid.pixel_size),
                                      sinogram, terms, method, options,
                                      records=max(max_records, 2), threads=threads,
                                      callback=cb.native)
    finally:
        cb.close()
    out["image"] = out["image"].reshape(grid.shape)
    out["geometry"] = Geometry(out["geometry"])
    return _finish(Result(out))


def _finish(result: Result) -> Result:
    if result["interrupted"]:
        raise Interrupted(result)
    return result


class MeasuredScan(NamedTuple):
    """A measured scan: the sinogram `(n_views, n_rays)`, its stated geometry and the grid its
    description suggests."""

    sinogram: np.ndarray
    geometry: Geometry
    grid: Grid


def load_measured(directory, file: str = "sinogram.npy", *, view_step: int = 1,
                  pixel_bin: int = 1, grid_bin: int = 1) -> MeasuredScan:
    """Reads `directory/geometry.json` and the sinogram `directory/file` (docs/real-data.md),
    optionally reduced: every `view_step`-th view, detector pixels summed in groups of
    `pixel_bin`, the grid coarsened by `grid_bin`."""
    sino, g, (rows, cols, h) = _native.load_measured(str(directory), file, view_step,
                                                     pixel_bin, grid_bin)
    return MeasuredScan(sino, Geometry(g), Grid(rows, cols, h))


def shepp_logan(rows: int, cols: Optional[int] = None, pixel_size: float = 1.0,
                supersampling: int = 4) -> np.ndarray:
    """The modified Shepp-Logan phantom `(rows, cols)` (`supersampling^2` samples a pixel),
    filling the image square."""
    return _native.shepp_logan(int(rows), int(cols if cols is not None else rows),
                               float(pixel_size), int(supersampling))


def shepp_logan_sinogram(geometry: Geometry, rows: int, cols: Optional[int] = None,
                         pixel_size: float = 1.0) -> np.ndarray:
    """Exact line integrals of the phantom `shepp_logan(rows, cols, pixel_size)` shows, along
    every ray of `geometry`: data that no pixel projector made (no inverse crime)."""
    return _native.shepp_logan_sinogram(_geometry(geometry)._g, int(rows),
                                        int(cols if cols is not None else rows),
                                        float(pixel_size))
