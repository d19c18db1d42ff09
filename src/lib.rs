#![doc = include_str!("../README.md")]
#![warn(missing_docs)]
#![deny(rustdoc::broken_intra_doc_links)]

pub mod accel;
pub mod bcd;
pub mod bounds;
pub mod error;
pub mod geometry;
pub mod io;
pub mod linear;
pub mod linop;
pub mod nonlinear;
pub mod observe;
pub mod phantom;
pub mod problem;
pub mod projector;

pub use bounds::Bounds;
pub use error::{Error, Result};
pub use faer::Par;
pub use linop::LinearOperator;
