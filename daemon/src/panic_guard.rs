//! Panics off the hot path: non-real-time threads run their work under `catch_unwind`, and every panic in the
//! process is counted so the main thread can turn it into a protective stop (SPEC section 5).
//!
//! Two layers, because either alone leaves a gap:
//! - [`guarded`] wraps a unit of work (an operator connection, a metrics request, the main loop, a camera frame):
//!   the thread survives its panic, so one bad request does not take the operator API or the metrics down with it.
//! - [`install_hook`] chains a panic hook that counts every panic, in threads of ours and in code we call (a
//!   backend, a histogram); [`PanicWatch`] lets the main thread see new ones and raise
//!   `SharedFlags::thread_panicked`, which the supervisor answers with a protective stop (reason `thread_panic`)
//!   and telemetry with a flight-recorder file.
//!
//! The control thread does not use this: a panic there ends the loop (`run_ticks` returns), the firmware's own
//! timeout then stops the arms, and `hvla run` exits 3 saying so.

use std::any::Any;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Once;
use std::sync::atomic::{AtomicU64, Ordering};

/// Panics in this process since [`install_hook`] (and only those: before it, nothing counts).
static PANICS: AtomicU64 = AtomicU64::new(0);
static INSTALL: Once = Once::new();

/// Installs the counting hook once per process, in front of the one already there (the default prints the message
/// and location, which stays the operator's first clue).
pub fn install_hook() {
    INSTALL.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            PANICS.fetch_add(1, Ordering::AcqRel);
            previous(info);
        }));
    });
}

/// How many panics the hook has counted.
pub fn panics_so_far() -> u64 {
    PANICS.load(Ordering::Acquire)
}

/// The main thread's view of the counter: which panics it has already acted on.
#[derive(Debug)]
pub struct PanicWatch {
    seen: u64,
}

impl PanicWatch {
    /// Starts from the panics counted so far (an earlier command in the same process is not this run's fault).
    pub fn new() -> PanicWatch {
        PanicWatch { seen: panics_so_far() }
    }

    /// Panics since the last call.
    pub fn new_panics(&mut self) -> u64 {
        let now = panics_so_far();
        let new = now.saturating_sub(self.seen);
        self.seen = now;
        new
    }
}

impl Default for PanicWatch {
    fn default() -> Self {
        PanicWatch::new()
    }
}

/// Runs `work`; a panic in it is logged with `what` and the payload's text and turned into `None`.
///
/// `AssertUnwindSafe` is sound here in the type-system sense (no UB either way); what it asserts is that callers
/// drop or reset whatever `work` was mutating when it panicked, which each call site says how it does.
pub fn guarded<R>(what: &'static str, work: impl FnOnce() -> R) -> Option<R> {
    match catch_unwind(AssertUnwindSafe(work)) {
        Ok(r) => Some(r),
        Err(payload) => {
            tracing::error!(thread = what, "{what} panicked ({}); protective stop", payload_text(&*payload));
            None
        }
    }
}

/// The text of a panic payload (`panic!("…")` gives a `&str` or a `String`).
pub fn payload_text(payload: &(dyn Any + Send)) -> &str {
    payload
        .downcast_ref::<&str>()
        .copied()
        .or_else(|| payload.downcast_ref::<String>().map(String::as_str))
        .unwrap_or("a non-text payload")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_guarded_panic_is_caught_counted_and_seen_once() {
        install_hook();
        let mut watch = PanicWatch::new();
        assert_eq!(guarded("test", || 7), Some(7));
        assert_eq!(watch.new_panics(), 0);
        let caught: Option<()> = guarded("test", || panic!("boom"));
        assert_eq!(caught, None);
        // Other tests in this binary may panic on purpose meanwhile; at least ours was counted, then reset.
        assert!(watch.new_panics() >= 1);
        let in_thread = std::thread::spawn(|| guarded("thread", || panic!("{}", String::from("owned")))).join();
        assert_eq!(in_thread.expect("the thread itself survives"), None);
        assert!(watch.new_panics() >= 1);
    }

    #[test]
    fn payload_texts() {
        let s: Box<dyn Any + Send> = Box::new("static");
        let o: Box<dyn Any + Send> = Box::new(String::from("owned"));
        let n: Box<dyn Any + Send> = Box::new(42_u8);
        assert_eq!(payload_text(&*s), "static");
        assert_eq!(payload_text(&*o), "owned");
        assert_eq!(payload_text(&*n), "a non-text payload");
    }
}
