//! Helpers shared by the examples: error reporting, output folders and input images. Figures come
//! from `tomocal::plot` (see docs/figures.md).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use tomocal::{Error, Result};

/// Runs an example's body: an error is printed in its one-line Display form (not the Debug
/// form `fn main() -> Result` prints) and the process exits with status 1.
pub fn report(result: Result<()>) {
    if let Err(e) = result {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

/// The paper's spine image as the examples expect it, or an error saying in one line what to
/// pass and where the file comes from.
pub const SPINE_DEFAULT: &str = "../shared/data/spine_256.npy";

/// `Ok` when `path` exists; otherwise an [`Error::Io`] whose message says which flag takes
/// another path and where the file comes from.
pub fn require_file(path: &Path, flag: &str, what: &str, origin: &str) -> Result<()> {
    if path.is_file() {
        return Ok(());
    }
    Err(Error::Io {
        path: path.display().to_string(),
        message: format!("{what} is not there: pass {flag} PATH ({origin})"),
    })
}

/// Creates (if needed) and returns the output folder: the first command-line argument that is not
/// a flag, or `default`.
pub fn out_dir(default: &str) -> Result<PathBuf> {
    let dir = std::env::args()
        .skip(1)
        .find(|a| !a.starts_with('-'))
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(default));
    std::fs::create_dir_all(&dir).map_err(|e| Error::Io {
        path: dir.display().to_string(),
        message: e.to_string(),
    })?;
    Ok(dir)
}

/// One of the shipped natural images (`tests/data/images/<name>_512.pgm`, CC0), values in [0, 1].
pub fn load_image(name: &str) -> Result<Vec<f64>> {
    let path = PathBuf::from("tests/data/images").join(format!("{name}_512.pgm"));
    require_file(
        &path,
        "(run from the repository root)",
        &format!("the image `{name}`"),
        "camera, grass and retina ship in tests/data/images",
    )?;
    let img = tomocal::io::read_pgm(&path)?;
    Ok(img.data.iter().map(|v| v / 255.0).collect())
}

/// Reads the spine image and box-averages it to `n x n` (`n` must divide its size).
pub fn load_spine(path: &Path, n: usize) -> Result<Vec<f64>> {
    require_file(
        path,
        "--spine",
        "the paper's 256 x 256 spine image",
        "a float64 .npy of MATLAB's spine.tif resized to 256 x 256, as the paper did; it is \
         not redistributable, so it does not ship with tomocal",
    )?;
    let a = tomocal::io::read_npy(path)?;
    if a.shape.len() != 2 || a.shape[0] != a.shape[1] {
        return Err(Error::Format {
            path: path.display().to_string(),
            reason: format!("expected a square 2-D image, found shape {:?}", a.shape),
        });
    }
    let m = a.shape[0];
    if n == 0 || m % n != 0 {
        return Err(Error::InvalidOption {
            option: "spine size",
            value: n.to_string(),
            expected: "a divisor of the stored image size (256)",
        });
    }
    let f = m / n;
    let mut out = vec![0.0; n * n];
    for r in 0..n {
        for c in 0..n {
            let mut s = 0.0;
            for i in 0..f {
                for j in 0..f {
                    s += a.data[(r * f + i) * m + c * f + j];
                }
            }
            out[r * n + c] = s / (f * f) as f64;
        }
    }
    Ok(out)
}
