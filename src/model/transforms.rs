//! The built-in view transforms. Rows are `[srcX, srcY, dX, dY, uX, uY]`; `J` turns a vector by
//! +90 degrees.

use super::ViewTransform;
use crate::geometry::FanFlatVec;

type Row = [f64; 6];

fn rot(v: [f64; 2], (s, c): (f64, f64)) -> [f64; 2] {
    [c * v[0] - s * v[1], s * v[0] + c * v[1]]
}

fn perp(v: [f64; 2]) -> [f64; 2] {
    [-v[1], v[0]]
}

fn parts(r: &FanFlatVec) -> ([f64; 2], [f64; 2], [f64; 2]) {
    (r.source, r.detector_centre, r.detector_step)
}

fn row(s: [f64; 2], d: [f64; 2], u: [f64; 2]) -> FanFlatVec {
    FanFlatVec {
        source: s,
        detector_centre: d,
        detector_step: u,
    }
}

fn flat(s: [f64; 2], d: [f64; 2], u: [f64; 2]) -> Row {
    [s[0], s[1], d[0], d[1], u[0], u[1]]
}

/// Writes the 2x2 block `m` (row-major) at block position `(a, b)` of `out`.
fn block(out: &mut [Row; 6], a: usize, b: usize, m: [[f64; 2]; 2]) {
    for i in 0..2 {
        for j in 0..2 {
            out[2 * a + i][2 * b + j] = m[i][j];
        }
    }
}

fn rot_matrix((s, c): (f64, f64)) -> [[f64; 2]; 2] {
    [[c, -s], [s, c]]
}

fn scaled(m: [[f64; 2]; 2], k: f64) -> [[f64; 2]; 2] {
    [[k * m[0][0], k * m[0][1]], [k * m[1][0], k * m[1][1]]]
}

fn clear(d_row: &mut [Row; 6]) {
    *d_row = [[0.0; 6]; 6];
}

/// The paper's two unknowns: `dtheta` (radians) turns the whole view about the rotation centre,
/// then `dR` (length) slides source and detector together along the line from the centre to the
/// source. On a [`crate::geometry::FanBeam`] row this is exactly an angle offset and a distance
/// offset ([`crate::geometry::ParamLayout::apply`]).
///
/// # Example
/// ```
/// use tomocal::geometry::{Detector, FanFlatVec, ViewParams};
/// use tomocal::model::{check_transform, SourceAngleDistance, ViewTransform};
/// let det = Detector::flat(9, 1.0, 70.0)?;
/// let row = FanFlatVec::from_params(&ViewParams::new(0.0, 40.0), &det)?;
/// // the same row as the view with angle 0.1 and distance 45
/// let moved = SourceAngleDistance.apply(&[0.1, 5.0], &row).to_array();
/// let direct = FanFlatVec::from_params(&ViewParams::new(0.1, 45.0), &det)?.to_array();
/// assert!(moved.iter().zip(direct).all(|(a, b)| (a - b).abs() < 1e-12));
/// assert!(check_transform(&SourceAngleDistance, &[0.1, 5.0], &row) < 1e-6);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SourceAngleDistance;

impl ViewTransform for SourceAngleDistance {
    fn name(&self) -> &'static str {
        "source-angle-distance"
    }
    fn param_names(&self) -> &'static [&'static str] {
        &["dtheta", "dR"]
    }
    fn apply(&self, p: &[f64], r: &FanFlatVec) -> FanFlatVec {
        let sc = p[0].sin_cos();
        let (s, d, u) = parts(r);
        let (s1, d1, u1) = (rot(s, sc), rot(d, sc), rot(u, sc));
        let k = p[1] / s1[0].hypot(s1[1]);
        row(
            [s1[0] + k * s1[0], s1[1] + k * s1[1]],
            [d1[0] + k * s1[0], d1[1] + k * s1[1]],
            u1,
        )
    }
    fn derivatives(&self, p: &[f64], r: &FanFlatVec, d_params: &mut [Row], d_row: &mut [Row; 6]) {
        let out = self.apply(p, r);
        let (s2, d2, u2) = parts(&out);
        // a turn moves every point and the step by J v
        d_params[0] = flat(perp(s2), perp(d2), perp(u2));
        let sc = p[0].sin_cos();
        let s1 = rot(r.source, sc);
        let n1 = s1[0].hypot(s1[1]);
        let e = [s1[0] / n1, s1[1] / n1];
        d_params[1] = flat(e, e, [0.0, 0.0]);
        // input: S2 = R S (1 + dR/|S|), D2 = R D + dR R S/|S|, U2 = R U
        clear(d_row);
        let rm = rot_matrix(sc);
        // d(e)/dS = R (I - e0 e0^T) / |S|, with e0 = S/|S| (|R S| = |S|)
        let e0 = [r.source[0] / n1, r.source[1] / n1];
        let proj = [
            [1.0 - e0[0] * e0[0], -e0[0] * e0[1]],
            [-e0[1] * e0[0], 1.0 - e0[1] * e0[1]],
        ];
        let de = scaled(mul(rm, proj), 1.0 / n1);
        let ds = add(scaled(rm, 1.0), scaled(de, p[1]));
        block(d_row, 0, 0, ds);
        block(d_row, 1, 1, rm);
        block(d_row, 1, 0, scaled(de, p[1]));
        block(d_row, 2, 2, rm);
    }
}

fn mul(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    let mut m = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            m[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j];
        }
    }
    m
}

fn add(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [
        [a[0][0] + b[0][0], a[0][1] + b[0][1]],
        [a[1][0] + b[1][0], a[1][1] + b[1][1]],
    ]
}

const IDENTITY: [[f64; 2]; 2] = [[1.0, 0.0], [0.0, 1.0]];

/// The detector slid along its own axis by `shift` detector pixels (`detector_centre +=
/// shift * detector_step`). Shared by all views ([`super::Sharing::Global`]) it is the
/// centre-of-rotation offset; in the HTC files' terms `shift = -axis_offset_px`.
///
/// # Example
/// ```
/// use tomocal::geometry::FanFlatVec;
/// use tomocal::model::{check_transform, DetectorShift, ViewTransform};
/// // a view at theta = 0: source on +y, detector 70 below it, axis (-1, 0)
/// let row = FanFlatVec { source: [0.0, 40.0], detector_centre: [0.0, -30.0],
///                        detector_step: [-1.0, 0.0] };
/// let moved = DetectorShift.apply(&[2.0], &row);
/// // two pixels along the axis; the source stays
/// assert_eq!((moved.detector_centre, moved.source), ([-2.0, -30.0], row.source));
/// assert_eq!(DetectorShift.param_names(), ["shift_px"]);
/// assert!(check_transform(&DetectorShift, &[2.0], &row) < 1e-6);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DetectorShift;

impl ViewTransform for DetectorShift {
    fn name(&self) -> &'static str {
        "detector-shift"
    }
    fn param_names(&self) -> &'static [&'static str] {
        &["shift_px"]
    }
    fn apply(&self, p: &[f64], r: &FanFlatVec) -> FanFlatVec {
        let (s, d, u) = parts(r);
        row(s, [d[0] + p[0] * u[0], d[1] + p[0] * u[1]], u)
    }
    fn derivatives(&self, p: &[f64], r: &FanFlatVec, d_params: &mut [Row], d_row: &mut [Row; 6]) {
        let u = r.detector_step;
        d_params[0] = flat([0.0; 2], u, [0.0; 2]);
        clear(d_row);
        block(d_row, 0, 0, IDENTITY);
        block(d_row, 1, 1, IDENTITY);
        block(d_row, 1, 2, scaled(IDENTITY, p[0]));
        block(d_row, 2, 2, IDENTITY);
    }
}

/// The detector turned in the plane about its centre by `tilt` radians (counter-clockwise).
///
/// # Example
/// ```
/// use tomocal::geometry::FanFlatVec;
/// use tomocal::model::{check_transform, DetectorTilt, ViewTransform};
/// // a view at theta = 0: source on +y, detector 70 below it, axis (-1, 0)
/// let row = FanFlatVec { source: [0.0, 40.0], detector_centre: [0.0, -30.0],
///                        detector_step: [-1.0, 0.0] };
/// // a quarter turn: the axis (-1, 0) becomes (0, -1); the centre and the source stay
/// let moved = DetectorTilt.apply(&[std::f64::consts::FRAC_PI_2], &row);
/// assert!((moved.detector_step[0]).abs() < 1e-15 && (moved.detector_step[1] + 1.0).abs() < 1e-15);
/// assert_eq!((moved.detector_centre, moved.source), (row.detector_centre, row.source));
/// assert!(check_transform(&DetectorTilt, &[0.01], &row) < 1e-6);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DetectorTilt;

impl ViewTransform for DetectorTilt {
    fn name(&self) -> &'static str {
        "detector-tilt"
    }
    fn param_names(&self) -> &'static [&'static str] {
        &["tilt"]
    }
    fn apply(&self, p: &[f64], r: &FanFlatVec) -> FanFlatVec {
        let (s, d, u) = parts(r);
        row(s, d, rot(u, p[0].sin_cos()))
    }
    fn derivatives(&self, p: &[f64], r: &FanFlatVec, d_params: &mut [Row], d_row: &mut [Row; 6]) {
        let sc = p[0].sin_cos();
        d_params[0] = flat([0.0; 2], [0.0; 2], perp(rot(r.detector_step, sc)));
        clear(d_row);
        block(d_row, 0, 0, IDENTITY);
        block(d_row, 1, 1, IDENTITY);
        block(d_row, 2, 2, rot_matrix(sc));
    }
}

/// The detector moved by `dsdd` (length) along the line from the source to its centre: a change
/// of the source-detector distance (and of the magnification).
///
/// # Example
/// ```
/// use tomocal::geometry::FanFlatVec;
/// use tomocal::model::{check_transform, SourceDetectorDistance, ViewTransform};
/// // a view at theta = 0: source on +y, detector 70 below it, axis (-1, 0)
/// let row = FanFlatVec { source: [0.0, 40.0], detector_centre: [0.0, -30.0],
///                        detector_step: [-1.0, 0.0] };
/// // 5 further from the source: the detector centre goes from y = -30 to y = -35
/// let moved = SourceDetectorDistance.apply(&[5.0], &row);
/// assert!((moved.detector_centre[1] + 35.0).abs() < 1e-12);
/// assert!(moved.detector_centre[0].abs() < 1e-12);
/// assert_eq!((moved.source, moved.detector_step), (row.source, row.detector_step));
/// assert!(check_transform(&SourceDetectorDistance, &[5.0], &row) < 1e-6);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct SourceDetectorDistance;

impl ViewTransform for SourceDetectorDistance {
    fn name(&self) -> &'static str {
        "source-detector-distance"
    }
    fn param_names(&self) -> &'static [&'static str] {
        &["dsdd"]
    }
    fn apply(&self, p: &[f64], r: &FanFlatVec) -> FanFlatVec {
        let (s, d, u) = parts(r);
        let v = [d[0] - s[0], d[1] - s[1]];
        let n = v[0].hypot(v[1]);
        row(s, [d[0] + p[0] * v[0] / n, d[1] + p[0] * v[1] / n], u)
    }
    fn derivatives(&self, p: &[f64], r: &FanFlatVec, d_params: &mut [Row], d_row: &mut [Row; 6]) {
        let (s, d, _) = parts(r);
        let v = [d[0] - s[0], d[1] - s[1]];
        let n = v[0].hypot(v[1]);
        let e = [v[0] / n, v[1] / n];
        d_params[0] = flat([0.0; 2], e, [0.0; 2]);
        // de/dD = (I - e e^T)/n = -de/dS
        let de = scaled(
            [
                [1.0 - e[0] * e[0], -e[0] * e[1]],
                [-e[1] * e[0], 1.0 - e[1] * e[1]],
            ],
            p[0] / n,
        );
        clear(d_row);
        block(d_row, 0, 0, IDENTITY);
        block(d_row, 1, 1, add(IDENTITY, de));
        block(d_row, 1, 0, scaled(de, -1.0));
        block(d_row, 2, 2, IDENTITY);
    }
}

/// Rigid motion of the object between views: the object turned by `phi` radians about the
/// rotation centre, then moved by `(tx, ty)` (length). The scanner sees the inverse motion, so
/// every point of the row maps to `R(-phi) (P - t)` and the step to `R(-phi) u`.
///
/// # Example
/// ```
/// use tomocal::geometry::FanFlatVec;
/// use tomocal::model::{check_transform, RigidMotion, ViewTransform};
/// // a view at theta = 0: source on +y, detector 70 below it, axis (-1, 0)
/// let row = FanFlatVec { source: [0.0, 40.0], detector_centre: [0.0, -30.0],
///                        detector_step: [-1.0, 0.0] };
/// // the object moved by +1 in x: the scanner, seen from the object, moved by -1
/// let moved = RigidMotion.apply(&[1.0, 0.0, 0.0], &row);
/// assert_eq!(moved.source, [-1.0, 40.0]);
/// assert_eq!(moved.detector_centre, [-1.0, -30.0]);
/// assert_eq!(moved.detector_step, row.detector_step);
/// assert_eq!(RigidMotion.param_names(), ["tx", "ty", "phi"]);
/// assert!(check_transform(&RigidMotion, &[0.5, -0.2, 0.03], &row) < 1e-6);
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RigidMotion;

impl ViewTransform for RigidMotion {
    fn name(&self) -> &'static str {
        "rigid-motion"
    }
    fn param_names(&self) -> &'static [&'static str] {
        &["tx", "ty", "phi"]
    }
    fn apply(&self, p: &[f64], r: &FanFlatVec) -> FanFlatVec {
        let sc = (-p[2]).sin_cos();
        let (s, d, u) = parts(r);
        let back = |v: [f64; 2]| rot([v[0] - p[0], v[1] - p[1]], sc);
        row(back(s), back(d), rot(u, sc))
    }
    fn derivatives(&self, p: &[f64], r: &FanFlatVec, d_params: &mut [Row], d_row: &mut [Row; 6]) {
        let sc = (-p[2]).sin_cos();
        let out = self.apply(p, r);
        let (s2, d2, u2) = parts(&out);
        let ex = rot([-1.0, 0.0], sc);
        let ey = rot([0.0, -1.0], sc);
        d_params[0] = flat(ex, ex, [0.0; 2]);
        d_params[1] = flat(ey, ey, [0.0; 2]);
        let minus = |v: [f64; 2]| [-v[0], -v[1]];
        d_params[2] = flat(minus(perp(s2)), minus(perp(d2)), minus(perp(u2)));
        clear(d_row);
        let rm = rot_matrix(sc);
        block(d_row, 0, 0, rm);
        block(d_row, 1, 1, rm);
        block(d_row, 2, 2, rm);
    }
}
