#![doc = include_str!("../README.md")]
#![warn(missing_docs)]
#![deny(rustdoc::broken_intra_doc_links)]

pub mod accel;
pub mod bcd;
pub mod bounds;
pub mod calibration;
pub mod data;
pub mod error;
pub mod fbp;
pub mod geometry;
pub mod io;
pub mod limits;
pub mod linear;
pub mod linop;
pub mod model;
pub mod nonlinear;
pub mod observe;
pub mod phantom;
#[cfg(feature = "plot")]
pub mod plot;
pub mod problem;
pub mod projector;
pub mod resample;

pub use accel::{
    AccelMethod, AccelStep, Anderson, AndersonOptions, CrossedSecant, FixedPointAccelerator,
    IronsTuck, NoAcceleration,
};
pub use bcd::{Bcd, BcdOptions, BcdProblem, BcdResult};
pub use bounds::Bounds;
pub use error::{Error, Result};
pub use faer::Par;
pub use fbp::{Fbp, FbpOptions};
pub use linear::{LinearMethod, LinearProblem, LinearResult, LinearSolver, LinearStop};
pub use linop::LinearOperator;
pub use nonlinear::{
    BoundedLeastSquares, ImplicitFiltering, NlsResult, NlsStop, Residuals, TrustRegionReflective,
};
