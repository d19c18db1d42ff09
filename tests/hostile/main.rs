//! Hostile input: every public constructor, solver entry point and file loader, fed generated
//! input as a careless or malicious caller would (sizes that wrap, NaN and infinity, inverted or
//! overflowing bounds, damaged files, options out of range, components that misbehave mid-run).
//!
//! Each property states what must happen: a valid input gives `Ok` with a result that passes an
//! oracle (exact sizes, values inside their bounds, agreement with an independent computation),
//! an invalid one gives an `Err` that names the offending value. Any panic, abort or hang fails
//! the suite (a watchdog aborts a case that runs for more than a minute).
//!
//! `cargo test --release --test hostile` runs about 125,000 generated inputs in well under a
//! minute on 2 cores (the count is printed per property). The long run multiplies every count:
//! `TOMOCAL_FUZZ_SCALE=40 cargo test --release --test hostile -- --ignored --nocapture`
//! (`TOMOCAL_FUZZ_SEED=<n>` draws other inputs). See `docs/error-policy.md`.

mod driver;
mod files;
mod geometry;
mod runner;
mod solvers;
