//! The state of a BCD run between two records: what a checkpoint saves and a resumed run starts
//! from.
//!
//! A checkpoint is a folder: `x.npy`, `offsets.npy`, `x_initial.npy` (the image, the offsets and
//! the first image), `history.npy` (one row of numbers per record), `accel_<k>.npy` (the
//! accelerator's arrays) and `state.json` (the format version, the record count, fingerprints of
//! the problem and the method, the accelerator's name and the names of its arrays). Every number
//! is stored as an `f64` in `.npy`, so a saved state is read back bit for bit.

use super::record::{BcdRecord, TruthErrors};
use crate::accel::AccelMemory;
use crate::error::{Error, Result};
use crate::io::{read_npy, write_npy};
use serde_json::{json, Value};
use std::path::Path;
use std::time::Duration;

/// The version written to `state.json`; a checkpoint of another version is refused.
const FORMAT_VERSION: u64 = 1;

/// The state of a BCD run right after a record (and after the observer saw it): enough to resume
/// the run so that it ends bit for bit as an uninterrupted one would
/// ([`super::Bcd::resume`]).
///
/// Get it from [`super::BcdResult::state`], from [`Error::Interrupted`], or from a checkpoint
/// folder ([`BcdState::load`]).
///
/// # Example
/// ```
/// use tomocal::bcd::BcdState;
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let res = Bcd::default().with_options(BcdOptions { max_iter: 2, ..Default::default() })
///     .run(&BcdProblem::from_test(&p), &mut NoObserver)?;
/// let state = res.state();
/// assert_eq!(state.records(), res.history.len());
/// assert_eq!((state.x_initial.as_slice(), state.offsets.len()), (res.x_initial.as_slice(), 4));
/// // saved and loaded back bit for bit
/// let dir = std::env::temp_dir().join(format!("tomocal_doc_bcd_state_{}", std::process::id()));
/// state.save(&dir)?;
/// assert_eq!(BcdState::load(&dir)?, state);
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq)]
pub struct BcdState {
    /// The image after the last record.
    pub x: Vec<f64>,
    /// The offsets after the last record.
    pub offsets: Vec<f64>,
    /// The first image (record 1).
    pub x_initial: Vec<f64>,
    /// The records so far.
    pub history: Vec<BcdRecord>,
    /// The accelerator's memory, when it can save it.
    pub accel: Option<AccelMemory>,
    /// Whether the common-distance scan has run.
    pub(crate) scanned: bool,
    /// Fingerprints of the problem and the method the state belongs to.
    pub(crate) fingerprint: [u64; 2],
}

/// Where and how often [`super::Bcd`] saves its state (see [`super::Bcd::with_checkpoints`]).
///
/// # Example
/// ```
/// use tomocal::bcd::{BcdState, Checkpointing};
/// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem};
/// use tomocal::observe::NoObserver;
/// use tomocal::problem::TestProblemOptions;
/// let p = TestProblemOptions {
///     n: 8, angles_deg: (0..8).map(|k| 45.0 * k as f64).collect(), n_blocks: 2,
///     ..Default::default()
/// }.build()?;
/// let dir = std::env::temp_dir()
///     .join(format!("tomocal_doc_checkpointing_{}", std::process::id()));
/// let bcd = Bcd::default()
///     .with_options(BcdOptions { max_iter: 3, stop_tol: 0.0, ..Default::default() })
///     .with_checkpoints(&dir, 2);
/// assert_eq!(bcd.checkpoints, Some(Checkpointing { dir: dir.clone(), every: 2 }));
/// let res = bcd.run(&BcdProblem::from_test(&p), &mut NoObserver)?;
/// // the last save came after the last record
/// assert_eq!(BcdState::load(&dir)?.records(), res.history.len());
/// # Ok::<(), tomocal::Error>(())
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Checkpointing {
    /// The checkpoint folder; it is replaced as a whole at every save (written beside it, then
    /// renamed), so a crash leaves the previous checkpoint intact.
    pub dir: std::path::PathBuf,
    /// Save after every `every`-th record (and after the last one).
    pub every: usize,
}

/// FNV-1a, 64 bit: a stable fingerprint (the same on every platform and build).
#[derive(Clone, Copy)]
pub(crate) struct Fnv(u64);

impl Fnv {
    pub(crate) fn new() -> Self {
        Fnv(0xcbf2_9ce4_8422_2325)
    }

    pub(crate) fn bytes(mut self, bytes: &[u8]) -> Self {
        for &b in bytes {
            self.0 = (self.0 ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3);
        }
        self
    }

    pub(crate) fn floats(self, values: &[f64]) -> Self {
        values
            .iter()
            .fold(self, |h, v| h.bytes(&v.to_bits().to_le_bytes()))
    }

    pub(crate) fn word(self, v: u64) -> Self {
        self.bytes(&v.to_le_bytes())
    }

    pub(crate) fn finish(self) -> u64 {
        self.0
    }
}

/// Columns of `history.npy`. An optional value takes two columns: a presence flag and the value.
const HISTORY_COLUMNS: usize = 24;

fn encode(r: &BcdRecord) -> [f64; HISTORY_COLUMNS] {
    let opt = |v: Option<f64>| match v {
        Some(v) => (1.0, v),
        None => (0.0, 0.0),
    };
    let (c0, c1) = opt(r.rel_change);
    let (g0, g1) = opt(r.reg_param);
    let (s0, s1) = opt(r.common_shift);
    let e = r.errors;
    let nanos = |d: Duration| d.as_nanos() as f64;
    [
        r.iter as f64,
        c0,
        c1,
        r.rel_residual,
        f64::from(u8::from(e.is_some())),
        e.map_or(0.0, |e| e.image),
        e.map_or(0.0, |e| e.angle),
        e.map_or(0.0, |e| e.distance),
        e.map_or(0.0, |e| e.combined),
        r.linear_iterations as f64,
        g0,
        g1,
        r.nls_evals as f64,
        r.g_evals as f64,
        f64::from(u8::from(r.accel_safeguard)),
        f64::from(u8::from(r.rejected)),
        s0,
        s1,
        r.reseeded as f64,
        nanos(r.geometry_time),
        nanos(r.image_time),
        nanos(r.elapsed),
        0.0,
        0.0,
    ]
}

fn decode(row: &[f64], path: &str, index: usize) -> Result<BcdRecord> {
    let bad = |what: &str| Error::Format {
        path: path.to_string(),
        reason: format!("record {index}: {what} is not valid"),
    };
    let count = |v: f64, what: &str| -> Result<usize> {
        if (0.0..9.007_199_254_740_992e15).contains(&v) && v.fract() == 0.0 {
            Ok(v as usize)
        } else {
            Err(bad(what))
        }
    };
    let flag = |v: f64, what: &str| -> Result<bool> {
        match count(v, what)? {
            0 => Ok(false),
            1 => Ok(true),
            _ => Err(bad(what)),
        }
    };
    let opt = |present: f64, v: f64, what: &str| -> Result<Option<f64>> {
        Ok(flag(present, what)?.then_some(v))
    };
    let nanos = |v: f64, what: &str| -> Result<Duration> {
        Ok(Duration::from_nanos(count(v, what)? as u64))
    };
    let errors = flag(row[4], "errors flag")?.then_some(TruthErrors {
        image: row[5],
        angle: row[6],
        distance: row[7],
        combined: row[8],
    });
    Ok(BcdRecord {
        iter: count(row[0], "iter")?,
        rel_change: opt(row[1], row[2], "rel_change")?,
        rel_residual: row[3],
        errors,
        linear_iterations: count(row[9], "linear_iterations")?,
        reg_param: opt(row[10], row[11], "reg_param")?,
        nls_evals: count(row[12], "nls_evals")?,
        g_evals: count(row[13], "g_evals")?,
        accel_safeguard: flag(row[14], "accel_safeguard")?,
        rejected: flag(row[15], "rejected")?,
        common_shift: opt(row[16], row[17], "common_shift")?,
        reseeded: count(row[18], "reseeded")?,
        geometry_time: nanos(row[19], "geometry_time")?,
        image_time: nanos(row[20], "image_time")?,
        elapsed: nanos(row[21], "elapsed")?,
    })
}

impl BcdState {
    /// Writes the state to the folder `dir`, replacing it as a whole: the files go to a sibling
    /// folder first, which is then renamed, so an interrupted save leaves the old checkpoint.
    ///
    /// # Errors
    /// [`Error::Io`] when the folder cannot be written.
    ///
    /// # Example
    /// ```
    /// use tomocal::bcd::{Bcd, BcdOptions, BcdProblem, BcdState};
    /// use tomocal::{Anderson, ImplicitFiltering};
    /// use tomocal::linear::HybridLsqr;
    /// use tomocal::problem::TestProblemOptions;
    /// let p = TestProblemOptions { n: 16, ..TestProblemOptions::appendix(1) }.build()?;
    /// let bcd = Bcd::new(HybridLsqr::default(), ImplicitFiltering::default(), Anderson::default())
    ///     .with_options(BcdOptions { max_iter: 2, ..Default::default() });
    /// let res = bcd.run(&BcdProblem::from_test(&p), &mut tomocal::observe::NoObserver)?;
    /// let dir = std::env::temp_dir().join(format!("tomocal_doc_state_{}", std::process::id()));
    /// res.state().save(&dir)?;
    /// assert_eq!(BcdState::load(&dir)?, res.state());
    /// # std::fs::remove_dir_all(&dir).ok();
    /// # Ok::<(), tomocal::Error>(())
    /// ```
    pub fn save(&self, dir: impl AsRef<Path>) -> Result<()> {
        let dir = dir.as_ref();
        let io = |path: &Path, e: std::io::Error| Error::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        };
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "checkpoint".into());
        let parent = dir.parent().unwrap_or_else(|| Path::new("."));
        let tmp = parent.join(format!(".{name}.writing"));
        let old = parent.join(format!(".{name}.old"));
        for stale in [&tmp, &old] {
            if stale.exists() {
                std::fs::remove_dir_all(stale).map_err(|e| io(stale, e))?;
            }
        }
        std::fs::create_dir_all(&tmp).map_err(|e| io(&tmp, e))?;
        write_npy(tmp.join("x.npy"), &[self.x.len()], &self.x)?;
        write_npy(
            tmp.join("offsets.npy"),
            &[self.offsets.len()],
            &self.offsets,
        )?;
        write_npy(
            tmp.join("x_initial.npy"),
            &[self.x_initial.len()],
            &self.x_initial,
        )?;
        let rows: Vec<f64> = self.history.iter().flat_map(encode).collect();
        write_npy(
            tmp.join("history.npy"),
            &[self.history.len(), HISTORY_COLUMNS],
            &rows,
        )?;
        let mut arrays = Vec::new();
        if let Some(m) = &self.accel {
            for (k, (key, values)) in m.arrays.iter().enumerate() {
                write_npy(tmp.join(format!("accel_{k}.npy")), &[values.len()], values)?;
                arrays.push(Value::from(key.as_str()));
            }
        }
        let meta = json!({
            "format": "tomocal BCD checkpoint",
            "version": FORMAT_VERSION,
            "records": self.history.len(),
            "scanned": self.scanned,
            "problem_fingerprint": format!("{:016x}", self.fingerprint[0]),
            "method_fingerprint": format!("{:016x}", self.fingerprint[1]),
            "accelerator": self.accel.as_ref().map(|m| m.name.clone()),
            "accelerator_arrays": arrays,
        });
        let text = serde_json::to_string_pretty(&meta).expect("a JSON value always serializes");
        let json_path = tmp.join("state.json");
        std::fs::write(&json_path, text).map_err(|e| io(&json_path, e))?;
        if dir.exists() {
            std::fs::rename(dir, &old).map_err(|e| io(dir, e))?;
        }
        std::fs::rename(&tmp, dir).map_err(|e| io(dir, e))?;
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| io(&old, e))?;
        }
        Ok(())
    }

    /// Reads a checkpoint folder written by [`BcdState::save`].
    ///
    /// # Errors
    /// [`Error::Io`] for a missing file, [`Error::Format`] for a damaged one (not a checkpoint,
    /// another format version, arrays of the wrong shape, records that do not decode, lengths
    /// that disagree), [`Error::NonFinite`] for NaN or infinity in the image or the offsets.
    pub fn load(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let json_path = dir.join("state.json");
        let label = json_path.display().to_string();
        let text = std::fs::read_to_string(&json_path).map_err(|e| Error::Io {
            path: label.clone(),
            message: e.to_string(),
        })?;
        let bad = |reason: String| Error::Format {
            path: label.clone(),
            reason,
        };
        let meta: Value =
            serde_json::from_str(&text).map_err(|e| bad(format!("not valid JSON: {e}")))?;
        if meta["format"] != "tomocal BCD checkpoint" {
            return Err(bad("not a tomocal BCD checkpoint (`format` field)".into()));
        }
        if meta["version"].as_u64() != Some(FORMAT_VERSION) {
            return Err(bad(format!(
                "checkpoint version {} (this build reads version {FORMAT_VERSION})",
                meta["version"]
            )));
        }
        let records = meta["records"]
            .as_u64()
            .ok_or_else(|| bad("`records` is not a count".into()))? as usize;
        let scanned = meta["scanned"]
            .as_bool()
            .ok_or_else(|| bad("`scanned` is not a boolean".into()))?;
        let hex = |key: &str| -> Result<u64> {
            meta[key]
                .as_str()
                .and_then(|s| u64::from_str_radix(s, 16).ok())
                .ok_or_else(|| bad(format!("`{key}` is not a hexadecimal fingerprint")))
        };
        let fingerprint = [hex("problem_fingerprint")?, hex("method_fingerprint")?];
        let vector = |file: &str| -> Result<Vec<f64>> {
            let path = dir.join(file);
            let a = read_npy(&path)?;
            if a.shape.len() != 1 {
                return Err(Error::Format {
                    path: path.display().to_string(),
                    reason: format!("expected a 1D array, found shape {:?}", a.shape),
                });
            }
            Ok(a.data)
        };
        let x = vector("x.npy")?;
        let offsets = vector("offsets.npy")?;
        let x_initial = vector("x_initial.npy")?;
        if x_initial.len() != x.len() {
            return Err(bad(format!(
                "x_initial has {} pixels, x has {}",
                x_initial.len(),
                x.len()
            )));
        }
        let history_path = dir.join("history.npy");
        let h = read_npy(&history_path)?;
        let hp = history_path.display().to_string();
        if h.shape != [records, HISTORY_COLUMNS] {
            return Err(Error::Format {
                path: hp,
                reason: format!(
                    "shape {:?}, expected [{records}, {HISTORY_COLUMNS}] (`records` in state.json)",
                    h.shape
                ),
            });
        }
        if records == 0 {
            return Err(bad("a checkpoint has at least one record".into()));
        }
        let history = h
            .data
            .chunks(HISTORY_COLUMNS)
            .enumerate()
            .map(|(i, row)| decode(row, &hp, i + 1))
            .collect::<Result<Vec<_>>>()?;
        if let Some(i) = history
            .iter()
            .enumerate()
            .position(|(i, r)| r.iter != i + 1)
        {
            return Err(Error::Format {
                path: hp,
                reason: format!("record {} is numbered {}", i + 1, history[i].iter),
            });
        }
        let accel = match &meta["accelerator"] {
            Value::Null => None,
            Value::String(name) => {
                let keys = meta["accelerator_arrays"]
                    .as_array()
                    .ok_or_else(|| bad("`accelerator_arrays` is not a list".into()))?;
                let mut m = AccelMemory::new(name);
                for (k, key) in keys.iter().enumerate() {
                    let key = key
                        .as_str()
                        .ok_or_else(|| bad(format!("accelerator array name {k} is not text")))?;
                    m.push(key, read_npy(dir.join(format!("accel_{k}.npy")))?.data);
                }
                Some(m)
            }
            other => return Err(bad(format!("`accelerator` = {other} is not a name"))),
        };
        Ok(Self {
            x,
            offsets,
            x_initial,
            history,
            accel,
            scanned,
            fingerprint,
        })
    }

    /// Number of records made.
    pub fn records(&self) -> usize {
        self.history.len()
    }

    /// Checks that the state belongs to `problem` and to the method with `fingerprint`.
    pub(crate) fn check_against(
        &self,
        problem: &super::BcdProblem,
        fingerprint: [u64; 2],
    ) -> Result<()> {
        let bad = |value: String, expected: &'static str| {
            Err(Error::InvalidOption {
                option: "resume state",
                value,
                expected,
            })
        };
        if self.fingerprint[0] != fingerprint[0] {
            return bad(
                format!(
                    "made for another problem (fingerprint {:016x}, this problem {:016x})",
                    self.fingerprint[0], fingerprint[0]
                ),
                "the state of a run on the same grid, scan, layout, data and bounds",
            );
        }
        if self.fingerprint[1] != fingerprint[1] {
            return bad(
                format!(
                    "made by another method (fingerprint {:016x}, this driver {:016x})",
                    self.fingerprint[1], fingerprint[1]
                ),
                "the state of a run with the same components and options (max_iter and \
                 stop_tol may differ)",
            );
        }
        let (n, m) = (problem.grid.len(), problem.layout.n_params());
        if self.x.len() != n || self.x_initial.len() != n || self.offsets.len() != m {
            return bad(
                format!(
                    "image of {} pixels and {} offsets (the problem has {n} and {m})",
                    self.x.len(),
                    self.offsets.len()
                ),
                "lengths that fit the problem",
            );
        }
        if self.history.is_empty() {
            return bad("no records".into(), "at least one record");
        }
        crate::error::ensure_finite("resume state image", &self.x)?;
        crate::error::ensure_finite("resume state offsets", &self.offsets)?;
        if !problem.bounds.contains(&self.offsets) {
            return bad(
                "offsets outside the problem's bounds".into(),
                "offsets inside the bounds",
            );
        }
        Ok(())
    }
}
