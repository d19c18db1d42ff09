"""Scan geometry and image grids, and their ASTRA forms (`proj_geom`, `vol_geom` dicts)."""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any, Sequence, Union

import numpy as np

from . import _native
from ._checks import array


@dataclass(frozen=True)
class Grid:
    """An image grid: `rows x cols` square pixels of side `pixel_size`, centred on the rotation
    axis, row 0 at the top (ASTRA's volume layout; docs/conventions.md).

    >>> g = Grid(64, 48, pixel_size=0.5)
    >>> g.shape, g.width
    ((64, 48), 24.0)
    """

    rows: int
    cols: int
    pixel_size: float = 1.0

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    @property
    def width(self) -> float:
        return self.cols * self.pixel_size

    @staticmethod
    def from_astra(vol_geom: dict) -> "Grid":
        """The grid of an ASTRA `vol_geom` dict (`astra.create_vol_geom(...)`).

        >>> Grid.from_astra({"GridRowCount": 8, "GridColCount": 8,
        ...     "option": {"WindowMinX": -2, "WindowMaxX": 2, "WindowMinY": -2, "WindowMaxY": 2}})
        Grid(rows=8, cols=8, pixel_size=0.5)
        """
        proj = {"type": "fanflat", "DetectorWidth": 1.0, "DetectorCount": 1,
                "ProjectionAngles": [0.0], "DistanceOriginSource": 1e6,
                "DistanceOriginDetector": 0.0}
        _, g = _native.Geometry._from_astra_json(
            json.dumps({"proj_geom": proj, "vol_geom": _plain(vol_geom)}))
        return Grid(*g)

    def to_astra(self) -> dict:
        """ASTRA's `vol_geom` dict of this grid (centred window).

        >>> Grid(4, 2, 0.5).to_astra()["option"]["WindowMaxX"]
        0.5
        """
        hw, hh = self.cols * self.pixel_size / 2, self.rows * self.pixel_size / 2
        return {"GridRowCount": self.rows, "GridColCount": self.cols,
                "option": {"WindowMinX": -hw, "WindowMaxX": hw,
                           "WindowMinY": -hh, "WindowMaxY": hh}}


GridLike = Union[Grid, int, Sequence[int]]


def as_grid(grid: GridLike) -> Grid:
    """A `Grid` from a Grid, a side `n` (n x n, pixel 1) or `(rows, cols)` (pixel 1)."""
    if isinstance(grid, Grid):
        return grid
    if isinstance(grid, (int, np.integer)) and not isinstance(grid, bool):
        return Grid(int(grid), int(grid))
    if isinstance(grid, (tuple, list)) and len(grid) == 2:
        return Grid(int(grid[0]), int(grid[1]))
    raise TypeError(f"grid = {grid!r}: expected a tomocal.Grid, an int n or (rows, cols)")


def _plain(d: Any) -> Any:
    """A dict with numpy arrays and scalars turned into lists and numbers (for JSON)."""
    if isinstance(d, dict):
        return {k: _plain(v) for k, v in d.items()}
    if isinstance(d, np.ndarray):
        return d.tolist()
    if isinstance(d, (list, tuple)):
        return [_plain(v) for v in d]
    if isinstance(d, np.generic):
        return d.item()
    return d


class Geometry:
    """A 2D fan-beam scan: per view, the source position and the detector.

    Build one from ASTRA (`Geometry.from_astra(proj_geom)`, `Geometry.fanflat(...)`,
    `Geometry.fanflat_vec(vectors, det_count)`) or in tomocal's own terms
    (`Geometry.flat(...)`, `Geometry.arc(...)`, the paper's arc detector). Sinograms are
    `(n_views, n_rays)` in the pixel order of the description they came from: for ASTRA rows whose
    detector axis runs opposite to tomocal's, tomocal reorders internally and gives results back
    in ASTRA's order. Vector rows with no per-view (angle, distance) form (a tilted detector, or
    one that changes from view to view; `detector["kind"] == "vector"`) are projected as they
    are; filtered back-projection and (angle, distance) calibration need the per-view form.

    >>> import numpy as np
    >>> g = Geometry.fanflat(1.5, 5, np.array([0.0, 0.3]), 100.0, 50.0)
    >>> g.n_views, g.n_rays
    (2, 5)
    >>> Geometry.from_astra(g.to_astra()) == g
    True
    """

    __slots__ = ("_g",)

    def __init__(self, native: "_native.Geometry"):
        if not isinstance(native, _native.Geometry):
            raise TypeError("use Geometry.fanflat, .fanflat_vec, .from_astra, .flat or .arc")
        self._g = native

    # -- constructors --------------------------------------------------------------------------
    @classmethod
    def fanflat(cls, det_width: float, det_count: int, angles, source_origin: float,
                origin_det: float) -> "Geometry":
        """`astra.create_proj_geom('fanflat', det_width, det_count, angles, source_origin,
        origin_det)`: angles in radians, lengths in ASTRA's world unit."""
        angles = np.asarray(angles, dtype=np.float64).ravel().tolist()
        return cls(_native.Geometry.fanflat(float(det_width), int(det_count), angles,
                                            float(source_origin), float(origin_det)))

    @classmethod
    def fanflat_vec(cls, vectors: np.ndarray, det_count: int) -> "Geometry":
        """`astra.create_proj_geom('fanflat_vec', det_count, vectors)`: one row
        `(srcX, srcY, dX, dY, uX, uY)` per view."""
        vectors = array("vectors", vectors)
        if vectors.ndim != 2 or vectors.shape[1] != 6:
            raise ValueError(f"vectors has shape {vectors.shape}, expected (n_views, 6)")
        return cls(_native.Geometry.fanflat_vec(vectors, int(det_count)))

    @classmethod
    def from_astra(cls, proj_geom: dict) -> "Geometry":
        """The scan of an ASTRA `proj_geom` dict of type `fanflat` or `fanflat_vec`."""
        if not isinstance(proj_geom, dict):
            raise TypeError(f"proj_geom must be a dict, got {type(proj_geom).__name__}")
        g, _ = _native.Geometry._from_astra_json(json.dumps({"proj_geom": _plain(proj_geom)}))
        return cls(g)

    @classmethod
    def flat(cls, angles_deg, distance: float, n_pixels: int, pixel_width: float,
             source_detector_distance: float, offset: float = 0.0) -> "Geometry":
        """tomocal's flat detector: source angles `theta` in degrees (docs/conventions.md), one
        source-to-centre distance, `n_pixels` of `pixel_width` at `source_detector_distance`
        from the source, the detector centre shifted by `offset` along its axis."""
        angles = np.asarray(angles_deg, dtype=np.float64).ravel().tolist()
        return cls(_native.Geometry.flat(angles, float(distance), int(n_pixels),
                                         float(pixel_width), float(source_detector_distance),
                                         float(offset)))

    @classmethod
    def arc(cls, angles_deg, distance: float, n_rays: int, fan_angle_deg: float) -> "Geometry":
        """The paper's arc detector: `n_rays` rays spread evenly over `fan_angle_deg`."""
        angles = np.asarray(angles_deg, dtype=np.float64).ravel().tolist()
        return cls(_native.Geometry.arc(angles, float(distance), int(n_rays),
                                        float(fan_angle_deg)))

    # -- ASTRA ---------------------------------------------------------------------------------
    def to_astra(self) -> dict:
        """ASTRA's `proj_geom` dict: `fanflat` when the scan is one (same distance for all
        views, centred detector), otherwise `fanflat_vec`. Arrays are numpy arrays, as
        `astra.create_proj_geom` makes them. An arc detector has no ASTRA 2D form (raises)."""
        d = json.loads(self._g._to_astra_json())["proj_geom"]
        if "ProjectionAngles" in d:
            d["ProjectionAngles"] = np.asarray(d["ProjectionAngles"], dtype=np.float64)
        if "Vectors" in d:
            d["Vectors"] = np.asarray(d["Vectors"], dtype=np.float64).reshape(-1, 6)
        return d

    @property
    def vectors(self) -> np.ndarray:
        """The `fanflat_vec` rows `(n_views, 6)`, in this geometry's pixel order."""
        return self._g.vectors

    # -- description ---------------------------------------------------------------------------
    @property
    def n_views(self) -> int:
        return self._g.n_views

    @property
    def n_rays(self) -> int:
        """Detector pixels (rays) per view."""
        return self._g.n_rays

    @property
    def sinogram_shape(self) -> tuple[int, int]:
        return (self._g.n_views, self._g.n_rays)

    @property
    def angles_deg(self) -> np.ndarray:
        """tomocal's source angle `theta` of each view, degrees (ASTRA's angle + 180)."""
        return self._g.angles_deg

    @property
    def distances(self) -> np.ndarray:
        """Source-to-centre distance of each view."""
        return self._g.distances

    @property
    def reversed(self) -> bool:
        """True when this geometry's pixel order is the reverse of tomocal's own."""
        return self._g.reversed

    @property
    def detector(self) -> dict:
        """The detector: `kind` ('flat', 'arc', or 'vector' for rows with no per-view form)
        and its parameters."""
        return self._g.detector_params()

    def __repr__(self) -> str:
        return repr(self._g)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Geometry) and self._g == other._g

    def __hash__(self) -> int:  # geometries are values; equal ones hash alike
        return hash((self.n_views, self.n_rays, self.angles_deg.tobytes()))

    def __reduce__(self):
        return (_from_state, self._g._state())


def _from_state(kind, numbers, n, reversed_):
    return Geometry(_native.Geometry._from_state(kind, numbers, n, reversed_))
