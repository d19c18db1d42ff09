"""tomocal: fan-beam CT reconstruction with self-calibration of per-view geometry.

numpy in and out (float64, C order; row 0 of an image at the top, sinograms view-major as
ASTRA's), ASTRA `proj_geom` / `vol_geom` dicts both ways, the GIL released in every heavy call.

>>> import numpy as np, tomocal
>>> angles = np.linspace(0, 2 * np.pi, 90, endpoint=False)
>>> geometry = tomocal.Geometry.fanflat(1.0, 64, angles, 96.0, 48.0)   # as astra.create_proj_geom
>>> sinogram = tomocal.shepp_logan_sinogram(geometry, 48)               # exact line integrals
>>> image, info = tomocal.reconstruct(sinogram, geometry, 48)          # hybrid LSQR, lambda by GCV
>>> image.shape, info.success
((48, 48), True)

See docs/python.md for the ASTRA mapping, calibration and stacks of slices on Dask.
"""

from ._native import TomocalError, __version__
from .core import (
    MeasuredScan,
    Interrupted,
    Projector,
    Result,
    backproject,
    calibrate,
    load_measured,
    project,
    reconstruct,
    shepp_logan,
    shepp_logan_sinogram,
)
from .geometry import Geometry, Grid

__all__ = [
    "Geometry",
    "Grid",
    "Interrupted",
    "MeasuredScan",
    "Projector",
    "Result",
    "TomocalError",
    "__version__",
    "backproject",
    "calibrate",
    "load_measured",
    "project",
    "reconstruct",
    "shepp_logan",
    "shepp_logan_sinogram",
]
