//! The runner: deterministic proptest runs with case counts, a hang watchdog, and generators of
//! hostile numbers.

use proptest::prelude::*;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

/// Set by the long run: every count times 40 unless `TOMOCAL_FUZZ_SCALE` says otherwise.
pub static LONG: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Multiplier of every case count (`TOMOCAL_FUZZ_SCALE`, default 1, or 40 in the long run).
pub fn scale() -> u32 {
    let default = if LONG.load(Ordering::SeqCst) { 40 } else { 1 };
    std::env::var("TOMOCAL_FUZZ_SCALE")
        .ok()
        .and_then(|s| s.parse().ok())
        .filter(|&s| s >= 1)
        .unwrap_or(default)
}

/// Seed offset (`TOMOCAL_FUZZ_SEED`, default 0): the default draws are the same on every run.
fn seed_offset() -> u64 {
    std::env::var("TOMOCAL_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

/// Cases in progress per thread, for the watchdog.
fn in_flight() -> &'static Mutex<HashMap<std::thread::ThreadId, (String, Instant)>> {
    static MAP: OnceLock<Mutex<HashMap<std::thread::ThreadId, (String, Instant)>>> =
        OnceLock::new();
    MAP.get_or_init(|| {
        std::thread::spawn(|| loop {
            std::thread::sleep(Duration::from_secs(1));
            let map = in_flight().lock().unwrap_or_else(|e| e.into_inner());
            for (name, start) in map.values() {
                if start.elapsed() > Duration::from_secs(60) {
                    eprintln!("HANG: a case of `{name}` has run for more than 60 s");
                    std::process::abort();
                }
            }
        });
        Mutex::new(HashMap::new())
    })
}

/// A case in progress; dropped (also when the case panics) it leaves the watchdog's table.
struct InFlight(std::thread::ThreadId);

impl InFlight {
    fn start(id: std::thread::ThreadId, name: &str) -> Self {
        in_flight()
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(id, (name.to_string(), Instant::now()));
        InFlight(id)
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        in_flight()
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(&self.0);
    }
}

/// Silences the default panic message of panics a test provokes on purpose (their message
/// starts with `intended:`); every other panic is reported as usual.
pub fn quiet_intended_panics() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let default = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            let intended = info
                .payload()
                .downcast_ref::<String>()
                .is_some_and(|m| m.starts_with("intended:"));
            if !intended {
                default(info);
            }
        }));
    });
}

/// Total generated inputs run so far (all properties of this process).
pub static TOTAL: AtomicU64 = AtomicU64::new(0);

/// Runs `test` on `cases * scale()` values of `strategy`, deterministically seeded from `name`.
/// A failure (a violated property, a panic) is reported with the shrunk input.
pub fn check<S>(
    name: &str,
    cases: u32,
    strategy: S,
    test: impl Fn(S::Value) -> Result<(), TestCaseError>,
) where
    S: Strategy,
    S::Value: std::fmt::Debug,
{
    let cases = cases * scale();
    let config = Config {
        cases,
        failure_persistence: None,
        max_shrink_iters: 4096,
        // the hostile generators reject nothing; allow a few filters in strategies
        max_global_rejects: cases.saturating_mul(4),
        ..Config::default()
    };
    let mut seed = [0u8; 32];
    let h = name
        .bytes()
        .fold(0xcbf2_9ce4_8422_2325u64 ^ seed_offset(), |h, b| {
            (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
        });
    seed[..8].copy_from_slice(&h.to_le_bytes());
    let mut runner =
        TestRunner::new_with_rng(config, TestRng::from_seed(RngAlgorithm::ChaCha, &seed));
    let id = std::thread::current().id();
    let result = runner.run(&strategy, |value| {
        let _case = InFlight::start(id, name);
        test(value)
    });
    if let Err(e) = result {
        panic!("property `{name}` failed: {e}");
    }
    TOTAL.fetch_add(u64::from(cases), Ordering::Relaxed);
    println!("{name}: {cases} inputs");
}

/// Fails unless the error's message contains one of `needles` (the offending value, or the
/// option's name).
pub fn names(e: &tomocal::Error, needles: &[&str]) -> Result<(), TestCaseError> {
    let text = e.to_string();
    if needles.iter().any(|n| text.contains(n)) {
        Ok(())
    } else {
        Err(TestCaseError::fail(format!(
            "error `{text}` names none of {needles:?}"
        )))
    }
}

/// Sizes a careless caller passes: 0, 1, small, the limits and one past them, values whose
/// products wrap, and anything.
pub fn size() -> impl Strategy<Value = usize> {
    prop_oneof![
        3 => 0usize..8,
        3 => 8usize..80,
        1 => Just(1usize << 24),
        1 => Just((1usize << 24) + 1),
        1 => Just(1usize << 31),
        1 => Just(1usize << 32),
        1 => Just(1usize << 40),
        1 => Just((1usize << 63) + 1),
        1 => Just(usize::MAX),
        1 => any::<usize>(),
    ]
}

/// Floats a careless caller passes: zeros of both signs, negatives, NaN, the infinities, the
/// extremes of the range, subnormals, ordinary values, and any bit pattern.
pub fn float() -> impl Strategy<Value = f64> {
    prop_oneof![
        1 => Just(0.0),
        1 => Just(-0.0),
        1 => Just(-1.0),
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(f64::MAX),
        1 => Just(-f64::MAX),
        1 => Just(f64::MIN_POSITIVE),
        1 => Just(5e-324),
        1 => Just(1e-300),
        1 => Just(1e300),
        6 => 0.01f64..100.0,
        2 => -100.0f64..-0.01,
        2 => any::<f64>(),
    ]
}

/// Mostly ordinary floats in `range`, sometimes hostile ones.
pub fn mostly(range: std::ops::Range<f64>) -> impl Strategy<Value = f64> {
    prop_oneof![8 => range, 1 => float()]
}

/// True for a value that is finite and positive.
pub fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}
