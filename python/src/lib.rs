//! `tomocal._native`: the Rust half of the Python package. It takes float64, C-contiguous numpy
//! arrays without copying them, releases the GIL around every heavy call, and turns tomocal's
//! errors into Python exceptions carrying the Rust message. The friendly API (ASTRA dicts,
//! scipy operators, result classes, progress bars) is the Python half, `python/tomocal/`.

use numpy::{
    IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArrayDyn, PyUntypedArrayMethods,
};
use pyo3::create_exception;
use pyo3::exceptions::{PyKeyboardInterrupt, PyOSError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyList};
use tomocal::bcd::{
    calibrate_model_observed, BcdRecord, FinerGrid, FirstImage, GeometryStep, ModelOptions,
    ModelProblem, ModelRecord, Refine, VarProOptions,
};
use tomocal::data::MeasuredScan;
use tomocal::fbp::Filter;
use tomocal::geometry::astra::{import_vec_views, AstraGeometry, FanFlat, ProjGeom};
use tomocal::geometry::{
    Detector, FanBeam, FanFlatVec, ImageGrid, ParamLayout, Ray, VecScan, ViewParams,
};
use tomocal::linear::{
    Cgls, CglsOptions, Fista, FistaOptions, HybridLsqr, HybridLsqrOptions, Irn, IrnOptions,
    LinearRecord, Lsqr, LsqrOptions, Penalty,
};
use tomocal::model::{DetectorShift, DetectorTilt, GeometryModel, RigidMotion, Sharing};
use tomocal::observe::{Control, Observer, ProgressEvent};
use tomocal::phantom::{Frame, Phantom};
use tomocal::projector::{MatrixFreeProjector, VecProjector};
use tomocal::{
    Anderson, Bcd, BcdOptions, BcdProblem, Bounds, Fbp, FbpOptions, ImplicitFiltering,
    LinearMethod, LinearOperator, LinearProblem, LinearSolver, NoAcceleration, Par,
};

/// `(rows, cols, pixel_size)` of an image grid.
type GridShape = (usize, usize, f64);

create_exception!(
    _native,
    TomocalError,
    PyValueError,
    "An error reported by tomocal (bad input, impossible geometry, ...); the message names the offending value."
);

/// tomocal's error as a Python exception: I/O errors as `OSError`, the rest as `TomocalError`.
fn py_err(e: tomocal::Error) -> PyErr {
    match e {
        tomocal::Error::Io { .. } => PyOSError::new_err(e.to_string()),
        e => TomocalError::new_err(e.to_string()),
    }
}

trait OrPy<T> {
    fn py(self) -> PyResult<T>;
}

impl<T> OrPy<T> for tomocal::Result<T> {
    fn py(self) -> PyResult<T> {
        self.map_err(py_err)
    }
}

/// The data of a float64 array without a copy; the Python side has checked dtype, layout and
/// shape with messages of its own, so this only guards against a direct call of `_native`.
fn slice<'a>(a: &'a PyReadonlyArrayDyn<'_, f64>, name: &str) -> PyResult<&'a [f64]> {
    a.as_slice().map_err(|_| {
        PyValueError::new_err(format!(
            "{name} is not C-contiguous: pass numpy.ascontiguousarray({name})"
        ))
    })
}

/// The address `slice` reads from (a test checks it is the array's own buffer: no copy).
#[pyfunction]
fn _data_address(a: PyReadonlyArrayDyn<'_, f64>) -> PyResult<usize> {
    Ok(slice(&a, "array")?.as_ptr() as usize)
}

/// A flat float64 input of `len` finite values, borrowed (checked once, here, for every entry).
fn input<'a>(
    a: &'a PyReadonlyArrayDyn<'_, f64>,
    name: &'static str,
    len: usize,
) -> PyResult<&'a [f64]> {
    let v = slice(a, name)?;
    check_len(name, len, v.len())?;
    finite(name, v)?;
    Ok(v)
}

fn finite(name: &str, v: &[f64]) -> PyResult<()> {
    match v.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(i) => Err(py_err(tomocal::Error::NonFinite {
            what: name.to_string(),
            index: i,
            value: v[i],
        })),
    }
}

fn par(threads: usize) -> Par {
    if threads == 1 {
        Par::Seq
    } else {
        Par::rayon(threads)
    }
}

fn grid(rows: usize, cols: usize, pixel_size: f64) -> PyResult<ImageGrid> {
    ImageGrid::new(cols, rows, pixel_size).py()
}

fn array2<'py>(
    py: Python<'py>,
    v: Vec<f64>,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    v.into_pyarray(py).reshape([rows, cols])
}

// ---------------------------------------------------------------------------------------------
// Geometry

/// The scan behind a `Geometry`.
#[derive(Clone, PartialEq)]
enum Scan {
    /// tomocal's per-view (angle, distance) form; `reversed` when the user's detector pixels run
    /// in the opposite order (ASTRA rows whose axis points the other way).
    Fan { scan: FanBeam, reversed: bool },
    /// ASTRA rows with no such form (a detector tilted against the central ray, or one that
    /// changes from view to view), projected as they are.
    Rows(VecScan),
}

/// A fan-beam scan in the user's pixel order.
#[pyclass(frozen, module = "tomocal._native")]
#[derive(Clone)]
struct Geometry {
    scan: Scan,
}

impl Geometry {
    fn fan(scan: FanBeam) -> Self {
        Self {
            scan: Scan::Fan {
                scan,
                reversed: false,
            },
        }
    }

    /// The geometry of ASTRA rows: the per-view form when they have one, else the rows.
    fn from_rows(rows: Vec<FanFlatVec>, n_pixels: usize) -> tomocal::Result<Self> {
        let as_rows = VecScan::new(rows, n_pixels)?; // every row checked
        Ok(Self {
            scan: match import_vec_views(as_rows.rows(), n_pixels) {
                Ok(i) => Scan::Fan {
                    scan: i.geometry,
                    reversed: i.reversed,
                },
                Err(_) => Scan::Rows(as_rows),
            },
        })
    }

    /// The per-view form, or an error naming `what` needs it.
    fn fan_beam(&self, what: &str) -> PyResult<&FanBeam> {
        match &self.scan {
            Scan::Fan { scan, .. } => Ok(scan),
            Scan::Rows(_) => Err(TomocalError::new_err(format!(
                "{what} needs a geometry with one (angle, distance) per view and a common \
                 detector; these vector rows have none (a tilted or varying detector): calibrate \
                 them with model terms, reconstruct them with an iterative method"
            ))),
        }
    }

    /// The scan as vector rows in tomocal's pixel order.
    fn vec_scan(&self) -> tomocal::Result<VecScan> {
        match &self.scan {
            Scan::Fan { scan, .. } => VecScan::from_fan_beam(scan),
            Scan::Rows(v) => Ok(v.clone()),
        }
    }

    /// The projector of this scan on `grid`.
    fn operator(&self, grid: ImageGrid) -> tomocal::Result<Box<dyn LinearOperator + Send>> {
        Ok(match &self.scan {
            Scan::Fan { scan, .. } => Box::new(MatrixFreeProjector::new(grid, scan.clone())?),
            Scan::Rows(v) => Box::new(VecProjector::new(grid, v.clone())?),
        })
    }

    fn n_views(&self) -> usize {
        match &self.scan {
            Scan::Fan { scan, .. } => scan.n_views(),
            Scan::Rows(v) => v.n_views(),
        }
    }

    fn n_rays(&self) -> usize {
        match &self.scan {
            Scan::Fan { scan, .. } => scan.n_rays(),
            Scan::Rows(v) => v.n_pixels(),
        }
    }

    fn data_len(&self) -> usize {
        self.n_views() * self.n_rays()
    }

    fn is_reversed(&self) -> bool {
        matches!(self.scan, Scan::Fan { reversed: true, .. })
    }

    /// A sinogram in the user's pixel order put into tomocal's (or back: the map is its own
    /// inverse).
    fn reorder(&self, mut sino: Vec<f64>) -> Vec<f64> {
        if self.is_reversed() {
            let n = self.n_rays();
            sino.chunks_mut(n).for_each(|r| r.reverse());
        }
        sino
    }

    /// The sinogram in tomocal's order: borrowed as it is, or reordered into a copy.
    fn sinogram_in<'a>(&self, b: &'a [f64]) -> std::borrow::Cow<'a, [f64]> {
        if self.is_reversed() {
            std::borrow::Cow::Owned(self.reorder(b.to_vec()))
        } else {
            std::borrow::Cow::Borrowed(b)
        }
    }

    /// The rays of view `v`, in the user's pixel order.
    fn view_rays(&self, v: usize) -> tomocal::Result<Vec<Ray>> {
        match &self.scan {
            Scan::Fan { scan, reversed } => {
                let mut rays = scan.rays(v)?;
                if *reversed {
                    rays.reverse();
                }
                Ok(rays)
            }
            Scan::Rows(r) => Ok(r.view_rays(v)),
        }
    }

    /// The vector rows in the user's pixel order.
    fn user_rows(&self) -> PyResult<Vec<FanFlatVec>> {
        Ok(self.in_user_order(self.vec_scan().py()?.rows().to_vec()))
    }

    /// Rows in tomocal's pixel order turned into the user's (the detector axis flipped when the
    /// user's pixels run the other way).
    fn in_user_order(&self, mut rows: Vec<FanFlatVec>) -> Vec<FanFlatVec> {
        if self.is_reversed() {
            for r in &mut rows {
                r.detector_step = [-r.detector_step[0], -r.detector_step[1]];
            }
        }
        rows
    }

    /// ASTRA's form: parametric when the scan has one, else the user's rows.
    fn proj_geom(&self) -> PyResult<ProjGeom> {
        if let Scan::Fan {
            scan,
            reversed: false,
        } = &self.scan
        {
            return ProjGeom::from_fan_beam(scan).py();
        }
        Ok(ProjGeom::FanFlatVec {
            det_count: self.n_rays(),
            vectors: self.user_rows()?,
        })
    }

    /// The calibrated geometry: `scan`'s views in this geometry's pixel order.
    fn with_fan_beam(&self, scan: FanBeam) -> Self {
        Self {
            scan: Scan::Fan {
                scan,
                reversed: self.is_reversed(),
            },
        }
    }
}

#[pymethods]
impl Geometry {
    /// ASTRA's parametric `fanflat` (angles in radians, lengths in ASTRA's world unit).
    #[staticmethod]
    fn fanflat(
        det_width: f64,
        det_count: usize,
        angles: Vec<f64>,
        source_origin: f64,
        origin_det: f64,
    ) -> PyResult<Self> {
        let ff = FanFlat::new(det_width, det_count, angles, source_origin, origin_det).py()?;
        Ok(Self::fan(ff.to_fan_beam().py()?))
    }

    /// ASTRA `fanflat_vec` rows `(n_views, 6)`: source, detector centre, detector pixel step.
    #[staticmethod]
    fn fanflat_vec(vectors: PyReadonlyArrayDyn<'_, f64>, det_count: usize) -> PyResult<Self> {
        let v = slice(&vectors, "vectors")?;
        if vectors.shape().len() != 2 || vectors.shape()[1] != 6 {
            return Err(PyValueError::new_err(format!(
                "vectors has shape {:?}, expected (n_views, 6)",
                vectors.shape()
            )));
        }
        Self::from_rows(rows_of(v), det_count).py()
    }

    /// The paper's arc detector: source angles (degrees), one source distance, `n_rays` rays
    /// spread evenly over `fan_angle_deg`.
    #[staticmethod]
    fn arc(
        angles_deg: Vec<f64>,
        distance: f64,
        n_rays: usize,
        fan_angle_deg: f64,
    ) -> PyResult<Self> {
        let det = Detector::arc(n_rays, fan_angle_deg.to_radians()).py()?;
        Ok(Self::fan(
            FanBeam::from_degrees(&angles_deg, distance, det).py()?,
        ))
    }

    /// A flat detector in tomocal's own terms: source angles (degrees), one source distance,
    /// `n_pixels` of `pixel_width` at `source_detector_distance`, centre shifted by `offset`.
    #[staticmethod]
    #[pyo3(signature = (angles_deg, distance, n_pixels, pixel_width, source_detector_distance, offset = 0.0))]
    fn flat(
        angles_deg: Vec<f64>,
        distance: f64,
        n_pixels: usize,
        pixel_width: f64,
        source_detector_distance: f64,
        offset: f64,
    ) -> PyResult<Self> {
        let det = Detector::Flat {
            n_pixels,
            pixel_width,
            source_detector_distance,
            offset,
        };
        det.validate().py()?;
        Ok(Self::fan(
            FanBeam::from_degrees(&angles_deg, distance, det).py()?,
        ))
    }

    /// Parses ASTRA's `proj_geom` (and optional `vol_geom`) written as JSON; returns the
    /// geometry and `(rows, cols, pixel_size)` of the volume, or None.
    #[staticmethod]
    fn _from_astra_json(text: &str) -> PyResult<(Self, Option<GridShape>)> {
        let g = AstraGeometry::from_json_str(text).py()?;
        let grid = g.grid.map(|g| (g.ny(), g.nx(), g.pixel_size()));
        let geometry = match g.proj {
            ProjGeom::FanFlat(f) => Self::fan(f.to_fan_beam().py()?),
            ProjGeom::FanFlatVec { det_count, vectors } => {
                Self::from_rows(vectors, det_count).py()?
            }
        };
        Ok((geometry, grid))
    }

    /// ASTRA's `proj_geom` as JSON: parametric `fanflat` when the scan is one, else
    /// `fanflat_vec` (an arc detector has no ASTRA 2D equivalent and raises).
    fn _to_astra_json(&self) -> PyResult<String> {
        let g = AstraGeometry {
            proj: self.proj_geom()?,
            grid: None,
        };
        Ok(g.to_json_string())
    }

    /// Everything the geometry is, for pickling: `(kind, numbers, n, reversed)`, where `kind`
    /// is "flat" (numbers: pixel width, SDD, offset, then angle (rad) and distance per view),
    /// "arc" (fan angle (rad), then the views) or "rows" (the vector rows), `n` the detector
    /// pixels.
    fn _state(&self) -> (&'static str, Vec<f64>, usize, bool) {
        let views = |scan: &FanBeam| -> Vec<f64> {
            scan.views()
                .iter()
                .flat_map(|v| [v.angle, v.distance])
                .collect()
        };
        match &self.scan {
            Scan::Fan { scan, reversed } => match *scan.detector() {
                Detector::Flat {
                    n_pixels,
                    pixel_width,
                    source_detector_distance,
                    offset,
                } => {
                    let mut d = vec![pixel_width, source_detector_distance, offset];
                    d.extend(views(scan));
                    ("flat", d, n_pixels, *reversed)
                }
                Detector::Arc { n_rays, fan_angle } => {
                    let mut d = vec![fan_angle];
                    d.extend(views(scan));
                    ("arc", d, n_rays, *reversed)
                }
            },
            Scan::Rows(v) => (
                "rows",
                v.rows().iter().flat_map(|r| r.to_array()).collect(),
                v.n_pixels(),
                false,
            ),
        }
    }

    /// The inverse of `_state`.
    #[staticmethod]
    fn _from_state(kind: &str, numbers: Vec<f64>, n: usize, reversed: bool) -> PyResult<Self> {
        let bad = || PyValueError::new_err(format!("not a geometry state: {kind}, {n}"));
        let fan = |detector: Detector, views: &[f64]| -> PyResult<Self> {
            if !views.len().is_multiple_of(2) {
                return Err(bad());
            }
            let views = views
                .chunks(2)
                .map(|v| ViewParams::new(v[0], v[1]))
                .collect();
            Ok(Self {
                scan: Scan::Fan {
                    scan: FanBeam::new(views, detector).py()?,
                    reversed,
                },
            })
        };
        match (kind, numbers.as_slice()) {
            ("flat", [w, sdd, offset, views @ ..]) => fan(
                Detector::Flat {
                    n_pixels: n,
                    pixel_width: *w,
                    source_detector_distance: *sdd,
                    offset: *offset,
                },
                views,
            ),
            ("arc", [fan_angle, views @ ..]) => fan(
                Detector::Arc {
                    n_rays: n,
                    fan_angle: *fan_angle,
                },
                views,
            ),
            ("rows", v) if v.len().is_multiple_of(6) => Ok(Self {
                scan: Scan::Rows(VecScan::new(rows_of(v), n).py()?),
            }),
            _ => Err(bad()),
        }
    }

    /// The `fanflat_vec` rows `(n_views, 6)` in the user's pixel order.
    #[getter]
    fn vectors<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let rows = self.user_rows()?;
        let n = rows.len();
        let flat: Vec<f64> = rows.iter().flat_map(|r| r.to_array()).collect();
        array2(py, flat, n, 6)
    }

    #[getter(n_views)]
    fn py_n_views(&self) -> usize {
        self.n_views()
    }

    #[getter(n_rays)]
    fn py_n_rays(&self) -> usize {
        self.n_rays()
    }

    /// Whether the user's pixel order is the reverse of tomocal's.
    #[getter]
    fn reversed(&self) -> bool {
        self.is_reversed()
    }

    /// `"flat"`, `"arc"`, or `"vector"` (rows with no per-view form).
    #[getter]
    fn detector(&self) -> &'static str {
        match &self.scan {
            Scan::Fan { scan, .. } => match scan.detector() {
                Detector::Flat { .. } => "flat",
                Detector::Arc { .. } => "arc",
            },
            Scan::Rows(_) => "vector",
        }
    }

    /// The detector's parameters as a dict (lengths in the scan's unit, angles in degrees).
    fn detector_params<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        d.set_item("kind", self.detector())?;
        match &self.scan {
            Scan::Fan { scan, .. } => match *scan.detector() {
                Detector::Flat {
                    n_pixels,
                    pixel_width,
                    source_detector_distance,
                    offset,
                } => {
                    d.set_item("n_pixels", n_pixels)?;
                    d.set_item("pixel_width", pixel_width)?;
                    d.set_item("source_detector_distance", source_detector_distance)?;
                    d.set_item("offset", offset)?;
                }
                Detector::Arc { n_rays, fan_angle } => {
                    d.set_item("n_rays", n_rays)?;
                    d.set_item("fan_angle_deg", fan_angle.to_degrees())?;
                }
            },
            Scan::Rows(v) => d.set_item("n_pixels", v.n_pixels())?,
        }
        Ok(d)
    }

    /// tomocal's source angle of each view, degrees (`theta`, docs/conventions.md; for vector
    /// rows, the angle of the source position).
    #[getter]
    fn angles_deg<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        match &self.scan {
            Scan::Fan { scan, .. } => scan.angles_deg(),
            // the source sits at R (-sin theta, cos theta)
            Scan::Rows(v) => v
                .rows()
                .iter()
                .map(|r| (-r.source[0]).atan2(r.source[1]).to_degrees())
                .collect(),
        }
        .into_pyarray(py)
    }

    /// Source-to-centre distance of each view.
    #[getter]
    fn distances<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
        match &self.scan {
            Scan::Fan { scan, .. } => scan.views().iter().map(|v| v.distance).collect(),
            Scan::Rows(v) => v
                .rows()
                .iter()
                .map(|r| r.source[0].hypot(r.source[1]))
                .collect::<Vec<f64>>(),
        }
        .into_pyarray(py)
    }

    fn __repr__(&self) -> String {
        format!(
            "Geometry({} views, {} {} detector pixels{})",
            self.n_views(),
            self.n_rays(),
            self.detector(),
            if self.is_reversed() {
                ", reversed pixel order"
            } else {
                ""
            }
        )
    }

    fn __eq__(&self, other: &Self) -> bool {
        self.scan == other.scan
    }
}

/// Vector rows from a flat `(n, 6)` buffer.
fn rows_of(v: &[f64]) -> Vec<FanFlatVec> {
    v.chunks_exact(6)
        .map(|c| FanFlatVec::from_array([c[0], c[1], c[2], c[3], c[4], c[5]]))
        .collect()
}

// ---------------------------------------------------------------------------------------------
// Projection

/// A matrix-free projector for one geometry on one grid (built once, applied many times).
#[pyclass(frozen, module = "tomocal._native")]
struct Projector {
    op: Box<dyn LinearOperator + Send>,
    geometry: Geometry,
}

#[pymethods]
impl Projector {
    #[new]
    fn py_new(geometry: &Geometry, rows: usize, cols: usize, pixel_size: f64) -> PyResult<Self> {
        let op = geometry.operator(grid(rows, cols, pixel_size)?).py()?;
        Ok(Self {
            op,
            geometry: geometry.clone(),
        })
    }

    /// `(n_views * n_rays, rows * cols)`.
    #[getter]
    fn shape(&self) -> (usize, usize) {
        (self.op.nrows(), self.op.ncols())
    }

    /// `A x` for a flat image `x` (row-major); the sinogram, flat, in the user's pixel order.
    #[pyo3(signature = (x, threads = 0))]
    fn forward<'py>(
        &self,
        py: Python<'py>,
        x: PyReadonlyArrayDyn<'py, f64>,
        threads: usize,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let xs = input(&x, "image", self.op.ncols())?;
        let y = py.detach(|| {
            let mut y = vec![0.0; self.op.nrows()];
            self.op.apply(xs, &mut y, par(threads));
            self.geometry.reorder(y)
        });
        Ok(y.into_pyarray(py))
    }

    /// `A^T y` for a flat sinogram in the user's pixel order; the image, flat.
    #[pyo3(signature = (y, threads = 0))]
    fn adjoint<'py>(
        &self,
        py: Python<'py>,
        y: PyReadonlyArrayDyn<'py, f64>,
        threads: usize,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let ys = input(&y, "sinogram", self.op.nrows())?;
        let x = py.detach(|| {
            let ys = self.geometry.sinogram_in(ys);
            let mut x = vec![0.0; self.op.ncols()];
            self.op.apply_adjoint(&ys, &mut x, par(threads));
            x
        });
        Ok(x.into_pyarray(py))
    }

    /// Median seconds of `reps` forward projections timed inside Rust (the yardstick of the
    /// call-overhead measurement).
    fn _time_forward(
        &self,
        py: Python<'_>,
        x: PyReadonlyArrayDyn<'_, f64>,
        reps: usize,
        threads: usize,
    ) -> PyResult<f64> {
        let xs = input(&x, "image", self.op.ncols())?;
        Ok(py.detach(|| {
            median_seconds(reps, || {
                let mut y = vec![0.0; self.op.nrows()];
                self.op.apply(xs, &mut y, par(threads));
                std::hint::black_box(self.geometry.reorder(y));
            })
        }))
    }
}

fn median_seconds(reps: usize, mut f: impl FnMut()) -> f64 {
    let mut t: Vec<f64> = (0..reps.max(1))
        .map(|_| {
            let s = std::time::Instant::now();
            f();
            s.elapsed().as_secs_f64()
        })
        .collect();
    t.sort_by(f64::total_cmp);
    t[t.len() / 2]
}

fn check_len(name: &'static str, expected: usize, found: usize) -> PyResult<()> {
    if expected == found {
        Ok(())
    } else {
        Err(py_err(tomocal::Error::DimensionMismatch {
            what: name,
            expected,
            found,
        }))
    }
}

// ---------------------------------------------------------------------------------------------
// Progress, cancellation and Ctrl-C

/// Calls the user's callback (when given) with each record as a dict, checks for Ctrl-C, and
/// stops the run when the callback returns `False`, raises, or a signal arrives.
struct PyObserver {
    callback: Option<Py<PyAny>>,
    /// The exception the callback raised (re-raised after the run).
    error: Option<PyErr>,
    /// A KeyboardInterrupt (or another signal handler's exception) arrived.
    interrupted: Option<PyErr>,
    /// Records the Rust loop may not have shown (cancellation is checked between them).
    pending_interrupt: bool,
}

impl PyObserver {
    fn new(callback: Option<Py<PyAny>>) -> Self {
        Self {
            callback,
            error: None,
            interrupted: None,
            pending_interrupt: false,
        }
    }

    fn signals(&mut self, py: Python<'_>) {
        if self.interrupted.is_none() {
            if let Err(e) = py.check_signals() {
                self.interrupted = Some(e);
                self.pending_interrupt = true;
            }
        }
    }

    fn step(&mut self, fill: impl FnOnce(&Bound<'_, PyDict>) -> PyResult<()>) -> Control {
        Python::attach(|py| {
            self.signals(py);
            if self.interrupted.is_some() || self.error.is_some() {
                return Control::Stop;
            }
            let Some(cb) = &self.callback else {
                return Control::Continue;
            };
            let out = (|| {
                let d = PyDict::new(py);
                fill(&d)?;
                cb.call1(py, (d,))
            })();
            match out {
                Ok(v)
                    if v.bind(py).is_instance_of::<PyBool>()
                        && !v.bind(py).is_truthy().unwrap_or(true) =>
                {
                    Control::Stop
                }
                Ok(_) => Control::Continue,
                // Ctrl-C while the callback ran is Ctrl-C, not the callback's failure
                Err(e) if e.is_instance_of::<PyKeyboardInterrupt>(py) => {
                    self.interrupted = Some(e);
                    Control::Stop
                }
                Err(e) => {
                    self.error = Some(e);
                    Control::Stop
                }
            }
        })
    }

    /// After the run: the callback's exception, if it raised.
    fn finish(&mut self) -> PyResult<bool> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        Ok(self.interrupted.take().is_some())
    }
}

impl Observer<LinearRecord> for PyObserver {
    fn on_iter(&mut self, r: &LinearRecord) -> Control {
        self.step(|d| {
            d.set_item("iteration", r.iter)?;
            d.set_item("relative_residual", r.rel_residual)?;
            d.set_item("lambda", r.reg_param)?;
            Ok(())
        })
    }
}

impl Observer<BcdRecord> for PyObserver {
    fn on_iter(&mut self, r: &BcdRecord) -> Control {
        self.step(|d| {
            d.set_item("record", r.iter)?;
            d.set_item("relative_residual", r.rel_residual)?;
            d.set_item("relative_change", r.rel_change)?;
            d.set_item("linear_iterations", r.linear_iterations)?;
            d.set_item("lambda", r.reg_param)?;
            d.set_item("seconds", r.elapsed.as_secs_f64())?;
            Ok(())
        })
    }

    fn on_progress(&mut self, _event: &ProgressEvent) {
        // a long record still notices Ctrl-C; the run stops at the next record boundary
        Python::attach(|py| self.signals(py));
    }
}

impl Observer<ModelRecord> for PyObserver {
    fn on_iter(&mut self, r: &ModelRecord) -> Control {
        self.step(|d| {
            d.set_item("record", r.record)?;
            d.set_item("judged_misfit", r.judged)?;
            Ok(())
        })
    }
}

// ---------------------------------------------------------------------------------------------
// Solvers

/// The linear solver named `method` with the options in `options` (unknown keys refused).
fn linear_method(method: &str, options: &Bound<'_, PyDict>) -> PyResult<LinearMethod> {
    let mut used: Vec<&str> = Vec::new();
    // `take!(field <- "key", ...)`: each key present in `options` sets its field; all are noted
    // as options of this method (for the message about an unknown one)
    macro_rules! take {
        ($($field:expr => $key:literal),* $(,)?) => {$(
            used.push($key);
            if let Some(v) = options.get_item($key)? {
                $field = v.extract()?;
            }
        )*};
    }
    let m = match method {
        "hybrid-lsqr" => {
            let mut o = HybridLsqrOptions::default();
            take!(o.max_iter => "max_iter", o.reorth => "reorth");
            LinearMethod::HybridLsqr(HybridLsqr { options: o })
        }
        "lsqr" | "cgls" => {
            // LSQR and CGLS take the same options with the same defaults
            let mut o = LsqrOptions::default();
            take!(o.max_iter => "max_iter", o.reorth => "reorth", o.res_tol => "res_tol",
                  o.ne_tol => "ne_tol", o.noise_level => "noise_level", o.eta => "eta");
            if method == "lsqr" {
                LinearMethod::Lsqr(Lsqr { options: o })
            } else {
                LinearMethod::Cgls(Cgls {
                    options: CglsOptions {
                        max_iter: o.max_iter,
                        reorth: o.reorth,
                        res_tol: o.res_tol,
                        ne_tol: o.ne_tol,
                        noise_level: o.noise_level,
                        eta: o.eta,
                    },
                })
            }
        }
        "fista" => {
            let mut o = FistaOptions::default();
            let (mut tikhonov, mut l1): (Option<f64>, Option<f64>) = (None, None);
            take!(o.max_iter => "max_iter", o.x_min => "x_min", o.x_max => "x_max",
                  tikhonov => "tikhonov", l1 => "l1");
            match (tikhonov, l1) {
                (Some(_), Some(_)) => {
                    return Err(PyValueError::new_err(
                        "fista takes one penalty: tikhonov= or l1=, not both",
                    ))
                }
                (Some(t), None) => o.penalty = Penalty::Tikhonov(t),
                (None, Some(l)) => o.penalty = Penalty::L1(l),
                (None, None) => {}
            }
            LinearMethod::Fista(Fista { options: o })
        }
        "irn" => {
            let mut o = IrnOptions::default();
            take!(o.max_total_iter => "max_iter", o.nonnegative => "nonnegative");
            LinearMethod::Irn(Irn { options: o })
        }
        other => {
            return Err(PyValueError::new_err(format!(
                "method '{other}': expected one of 'hybrid-lsqr', 'lsqr', 'cgls', 'fista', 'irn', 'fbp'"
            )))
        }
    };
    for key in options.keys() {
        let key: String = key.extract()?;
        if !used.iter().any(|u| *u == key) {
            return Err(PyValueError::new_err(format!(
                "option '{key}' is not an option of method '{method}' (it takes {})",
                used.join(", ")
            )));
        }
    }
    Ok(m)
}

fn fbp_options(filter: &str) -> PyResult<FbpOptions> {
    let filter = match filter {
        "ram-lak" => Filter::RamLak,
        "shepp-logan" => Filter::SheppLogan,
        "cosine" => Filter::Cosine,
        "hamming" => Filter::Hamming,
        "hann" => Filter::Hann,
        other => {
            return Err(PyValueError::new_err(format!(
                "filter '{other}': expected 'ram-lak', 'shepp-logan', 'cosine', 'hamming' or 'hann'"
            )))
        }
    };
    Ok(FbpOptions {
        filter,
        ..Default::default()
    })
}

/// Reconstructs `sinogram` (flat, the user's pixel order) on the grid; returns the flat image
/// and the solver's info.
#[pyfunction]
#[pyo3(signature = (geometry, rows, cols, pixel_size, sinogram, method, options, threads = 0, callback = None, filter = "ram-lak"))]
#[allow(clippy::too_many_arguments)]
fn reconstruct<'py>(
    py: Python<'py>,
    geometry: &Geometry,
    rows: usize,
    cols: usize,
    pixel_size: f64,
    sinogram: PyReadonlyArrayDyn<'py, f64>,
    method: &str,
    options: &Bound<'py, PyDict>,
    threads: usize,
    callback: Option<Py<PyAny>>,
    filter: &str,
) -> PyResult<(Bound<'py, PyArray1<f64>>, Bound<'py, PyDict>)> {
    let g = grid(rows, cols, pixel_size)?;
    let b = input(&sinogram, "sinogram", geometry.data_len())?;
    let info = PyDict::new(py);
    if method == "fbp" {
        if !options.is_empty() {
            return Err(PyValueError::new_err(
                "method 'fbp' takes no options but filter",
            ));
        }
        let o = fbp_options(filter)?;
        let scan = geometry.fan_beam("filtered back-projection")?;
        let start = std::time::Instant::now();
        let x = py.detach(|| {
            let b = geometry.sinogram_in(b);
            Fbp::new(scan, &g, &o)?.reconstruct(&b, par(threads))
        });
        info.set_item("seconds", start.elapsed().as_secs_f64())?;
        info.set_item("solver", "FBP")?;
        info.set_item("iterations", 0)?;
        info.set_item("stop", "filtered back-projection")?;
        info.set_item("success", true)?;
        info.set_item("interrupted", false)?;
        return Ok((x.py()?.into_pyarray(py), info));
    }
    let m = linear_method(method, options)?;
    let mut obs = PyObserver::new(callback);
    let start = std::time::Instant::now();
    let res = py.detach(|| {
        let b = geometry.sinogram_in(b);
        let a = geometry.operator(g)?;
        let problem = LinearProblem::new(&*a, &b).with_par(par(threads));
        m.solve(&problem, &mut obs)
    });
    let seconds = start.elapsed().as_secs_f64();
    let interrupted = obs.finish()?;
    let res = res.py()?;
    info.set_item("seconds", seconds)?;
    let history: Vec<f64> = res.info.history.iter().map(|r| r.rel_residual).collect();
    info.set_item("solver", res.info.solver)?;
    info.set_item("iterations", res.info.iterations)?;
    info.set_item("returned_iteration", res.info.at_stop.iter)?;
    info.set_item("stop", res.info.stop.to_string())?;
    info.set_item("success", res.info.stop.is_success())?;
    info.set_item("lambda", res.info.at_stop.reg_param)?;
    info.set_item("relative_residuals", PyList::new(py, history)?)?;
    info.set_item("forward_products", res.info.counts.forward)?;
    info.set_item("adjoint_products", res.info.counts.adjoint)?;
    info.set_item("interrupted", interrupted)?;
    info.set_item("summary", res.info.to_string())?;
    Ok((res.x.into_pyarray(py), info))
}

/// BCD calibration of (angle, distance) per block of views; returns the image, the first
/// image, the calibrated geometry, the offsets `(n_blocks, 2)` (degrees, length) and a dict.
#[pyfunction]
#[pyo3(signature = (geometry, rows, cols, pixel_size, sinogram, blocks, angle_bound_deg, distance_bound, method, options, max_records = 10, stop_tol = 1e-3, geometry_step = "auto", accel = "none", first_image = "image-step", refine = "auto", threads = 0, callback = None))]
#[allow(clippy::too_many_arguments)]
fn calibrate<'py>(
    py: Python<'py>,
    geometry: &Geometry,
    rows: usize,
    cols: usize,
    pixel_size: f64,
    sinogram: PyReadonlyArrayDyn<'py, f64>,
    blocks: usize,
    angle_bound_deg: f64,
    distance_bound: f64,
    method: &str,
    options: &Bound<'py, PyDict>,
    max_records: usize,
    stop_tol: f64,
    geometry_step: &str,
    accel: &str,
    first_image: &str,
    refine: &str,
    threads: usize,
    callback: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let g = grid(rows, cols, pixel_size)?;
    let b = input(&sinogram, "sinogram", geometry.data_len())?;
    let m = linear_method(method, options)?;
    let nominal = geometry.fan_beam("calibration of (angle, distance) offsets")?;
    let layout = ParamLayout::blocks(nominal.n_views(), blocks).py()?;
    let bounds = Bounds::per_block(&layout, angle_bound_deg.to_radians(), distance_bound).py()?;
    let options = BcdOptions {
        max_iter: max_records,
        stop_tol,
        geometry_step: match geometry_step {
            "auto" => GeometryStep::default(),
            "per-block" => GeometryStep::PerBlock,
            "varpro" => GeometryStep::VariableProjection(VarProOptions::default()),
            other => {
                return Err(PyValueError::new_err(format!(
                    "geometry_step '{other}': expected 'auto', 'per-block' or 'varpro'"
                )))
            }
        },
        first_image: match first_image {
            "image-step" => FirstImage::ImageStep,
            "fbp" => FirstImage::Fbp(FbpOptions::default()),
            other => {
                return Err(PyValueError::new_err(format!(
                    "first_image '{other}': expected 'image-step' or 'fbp'"
                )))
            }
        },
        refine: match refine {
            "auto" => Refine::default(),
            "off" => Refine::Off,
            "always" => Refine::Always(FinerGrid::default()),
            other => {
                return Err(PyValueError::new_err(format!(
                    "refine '{other}': expected 'auto', 'off' or 'always'"
                )))
            }
        },
        par: par(threads),
        ..Default::default()
    };
    options.validate().py()?;
    if !matches!(accel, "none" | "anderson") {
        return Err(PyValueError::new_err(format!(
            "accel '{accel}': expected 'none' or 'anderson'"
        )));
    }
    let mut obs = PyObserver::new(callback);
    let res = py.detach(|| {
        let b = geometry.sinogram_in(b);
        let problem = BcdProblem {
            grid: g,
            nominal,
            layout,
            b: &b,
            bounds: &bounds,
            p0: None,
            x_true: None,
            p_true: None,
            gauge: Default::default(),
        };
        problem.validate()?;
        let res = if accel == "anderson" {
            Bcd::new(m, ImplicitFiltering::default(), Anderson::default())
                .with_options(options)
                .run(&problem, &mut obs)?
        } else {
            Bcd::new(m, ImplicitFiltering::default(), NoAcceleration::new())
                .with_options(options)
                .run(&problem, &mut obs)?
        };
        let calibrated = nominal.with_views(res.views.clone())?;
        let residual = |scan: &FanBeam, x: &[f64]| -> tomocal::Result<f64> {
            let a = MatrixFreeProjector::new(g, scan.clone())?;
            let mut r = vec![0.0; a.nrows()];
            a.apply(x, &mut r, par(threads));
            let num: f64 = r.iter().zip(b.iter()).map(|(p, q)| (p - q) * (p - q)).sum();
            let den: f64 = b.iter().map(|q| q * q).sum();
            Ok((num / den).sqrt())
        };
        let before = residual(nominal, &res.x_initial)?;
        let after = residual(&calibrated, &res.x)?;
        Ok::<_, tomocal::Error>((res, calibrated, before, after))
    });
    let interrupted = obs.finish()?;
    let (res, calibrated, before, after) = res.py()?;
    let out = PyDict::new(py);
    out.set_item("image", res.x.clone().into_pyarray(py))?;
    out.set_item("image_initial", res.x_initial.clone().into_pyarray(py))?;
    out.set_item("geometry", geometry.with_fan_beam(calibrated))?;
    let offsets = res.block_offsets(&layout).py()?;
    let flat: Vec<f64> = offsets
        .iter()
        .flat_map(|o| [o.angle_deg, o.distance])
        .collect();
    out.set_item("offsets", array2(py, flat, offsets.len(), 2)?)?;
    let history = PyList::empty(py);
    for r in &res.history {
        let d = PyDict::new(py);
        d.set_item("record", r.iter)?;
        d.set_item("relative_residual", r.rel_residual)?;
        d.set_item("relative_change", r.rel_change)?;
        d.set_item("linear_iterations", r.linear_iterations)?;
        d.set_item("lambda", r.reg_param)?;
        d.set_item("seconds", r.elapsed.as_secs_f64())?;
        history.append(d)?;
    }
    out.set_item("history", history)?;
    out.set_item("stop", res.stop.to_string())?;
    out.set_item("success", res.stop.is_success())?;
    out.set_item("kept_start", res.kept_start)?;
    out.set_item("relative_residual_initial", before)?;
    out.set_item("relative_residual", after)?;
    out.set_item("seconds", res.elapsed.as_secs_f64())?;
    out.set_item("interrupted", interrupted)?;
    Ok(out)
}

/// Calibration of a geometry model (detector shift, tilt, rigid motion; global or per view),
/// exact Jacobians; returns the image, the parameters and a dict.
#[pyfunction]
#[pyo3(signature = (geometry, rows, cols, pixel_size, sinogram, terms, method, options, records = 12, threads = 0, callback = None))]
#[allow(clippy::too_many_arguments)]
fn calibrate_model<'py>(
    py: Python<'py>,
    geometry: &Geometry,
    rows: usize,
    cols: usize,
    pixel_size: f64,
    sinogram: PyReadonlyArrayDyn<'py, f64>,
    terms: Vec<(String, String, f64)>,
    method: &str,
    options: &Bound<'py, PyDict>,
    records: usize,
    threads: usize,
    callback: Option<Py<PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let g = grid(rows, cols, pixel_size)?;
    let b = input(&sinogram, "sinogram", geometry.data_len())?;
    let m = linear_method(method, options)?;
    let mut model = GeometryModel::new(geometry.vec_scan().py()?);
    let mut half = Vec::new();
    for (name, sharing, bound) in &terms {
        let sharing = match sharing.as_str() {
            "global" => Sharing::Global,
            "per-view" => Sharing::PerView,
            other => {
                return Err(PyValueError::new_err(format!(
                    "sharing '{other}' of '{name}': expected 'global' or 'per-view'"
                )))
            }
        };
        let before = model.n_params();
        model = match name.as_str() {
            "detector_shift" => model.with(DetectorShift, sharing),
            "detector_tilt" => model.with(DetectorTilt, sharing),
            "rigid_motion" => model.with(RigidMotion, sharing),
            other => {
                return Err(PyValueError::new_err(format!(
                    "model term '{other}': expected 'detector_shift', 'detector_tilt' or 'rigid_motion'"
                )))
            }
        }
        .py()?;
        half.extend(std::iter::repeat_n(*bound, model.n_params() - before));
    }
    let bounds = Bounds::around(&vec![0.0; half.len()], &half).py()?;
    let o = ModelOptions {
        records,
        par: par(threads),
        ..Default::default()
    };
    let mut obs = PyObserver::new(callback);
    let res = py.detach(|| {
        let b = geometry.sinogram_in(b);
        let problem = ModelProblem {
            grid: g,
            model: &model,
            b: &b,
            bounds,
            p0: None,
        };
        let res = calibrate_model_observed(&m, &problem, &o, &mut obs)?;
        // the calibrated rows, in the user's pixel order
        let rows = geometry.in_user_order(model.scan(&res.p)?.rows().to_vec());
        let calibrated = Geometry::from_rows(rows, geometry.n_rays())?;
        Ok::<_, tomocal::Error>((res, calibrated))
    });
    let interrupted = obs.finish()?;
    let (res, calibrated) = res.py()?;
    let out = PyDict::new(py);
    out.set_item("image", res.x.clone().into_pyarray(py))?;
    out.set_item("parameters", res.p.clone().into_pyarray(py))?;
    out.set_item("vectors", calibrated.vectors(py)?)?;
    // a per-view form when the rows have one (a tilt makes them vector rows)
    out.set_item("geometry", calibrated)?;
    out.set_item("judged_misfit", res.judged)?;
    out.set_item("judged_misfit_initial", res.history[0].judged)?;
    out.set_item("records", res.history.len())?;
    out.set_item("stop", format!("{:?}", res.stop))?;
    out.set_item("interrupted", interrupted)?;
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Data

/// The modified Shepp-Logan phantom rasterized on the grid (`supersampling^2` samples a pixel).
#[pyfunction]
#[pyo3(signature = (rows, cols, pixel_size = 1.0, supersampling = 4))]
fn shepp_logan<'py>(
    py: Python<'py>,
    rows: usize,
    cols: usize,
    pixel_size: f64,
    supersampling: usize,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let g = grid(rows, cols, pixel_size)?;
    let x = py.detach(|| {
        Phantom::modified_shepp_logan().rasterize(&g, Frame::ImageSquare, supersampling)
    });
    array2(py, x.py()?, rows, cols)
}

/// Exact line integrals of the modified Shepp-Logan phantom (placed as `shepp_logan` places it)
/// along every ray of the geometry: data no pixel projector made.
#[pyfunction]
#[pyo3(signature = (geometry, rows, cols, pixel_size = 1.0))]
fn shepp_logan_sinogram<'py>(
    py: Python<'py>,
    geometry: &Geometry,
    rows: usize,
    cols: usize,
    pixel_size: f64,
) -> PyResult<Bound<'py, PyArray2<f64>>> {
    let g = grid(rows, cols, pixel_size)?;
    let phantom = Phantom::modified_shepp_logan();
    let y = py.detach(|| {
        let mut y = Vec::with_capacity(geometry.data_len());
        for v in 0..geometry.n_views() {
            for ray in geometry.view_rays(v)? {
                y.push(phantom.line_integral(&ray, &g, Frame::ImageSquare));
            }
        }
        Ok::<_, tomocal::Error>(y) // view_rays are in the user's order already
    });
    array2(py, y.py()?, geometry.n_views(), geometry.n_rays())
}

/// A measured scan (`geometry.json` + sinogram `.npy`, docs/real-data.md): the sinogram
/// `(views, pixels)`, its geometry, `(rows, cols, pixel_size)` of the suggested grid, and the
/// description as JSON.
#[pyfunction]
#[pyo3(signature = (dir, file = "sinogram.npy", view_step = 1, pixel_bin = 1, grid_bin = 1))]
fn load_measured<'py>(
    py: Python<'py>,
    dir: std::path::PathBuf,
    file: &str,
    view_step: usize,
    pixel_bin: usize,
    grid_bin: usize,
) -> PyResult<(Bound<'py, PyArray2<f64>>, Geometry, GridShape)> {
    let scan = py.detach(|| {
        let s = MeasuredScan::load(&dir, file)?;
        if (view_step, pixel_bin, grid_bin) == (1, 1, 1) {
            Ok(s)
        } else {
            s.reduced(&tomocal::data::Reduction {
                view_step,
                pixel_bin,
                grid_bin,
            })
        }
    });
    let scan = scan.py()?;
    let (nv, nr) = (scan.n_views(), scan.n_pixels());
    let g = (scan.grid.ny(), scan.grid.nx(), scan.grid.pixel_size());
    Ok((
        array2(py, scan.sinogram, nv, nr)?,
        Geometry::fan(scan.geometry),
        g,
    ))
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("TomocalError", m.py().get_type::<TomocalError>())?;
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<Geometry>()?;
    m.add_class::<Projector>()?;
    m.add_function(wrap_pyfunction!(_data_address, m)?)?;
    m.add_function(wrap_pyfunction!(reconstruct, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate, m)?)?;
    m.add_function(wrap_pyfunction!(calibrate_model, m)?)?;
    m.add_function(wrap_pyfunction!(shepp_logan, m)?)?;
    m.add_function(wrap_pyfunction!(shepp_logan_sinogram, m)?)?;
    m.add_function(wrap_pyfunction!(load_measured, m)?)?;
    Ok(())
}
