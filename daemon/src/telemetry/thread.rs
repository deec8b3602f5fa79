//! The telemetry thread: drains the [`TickRecord`] ring and the extra-sample queue into a [`Telemetry`], publishes
//! snapshots, and survives nothing it should not: its loop runs inside `catch_unwind`, and a panic raises a flag
//! the supervisor acts on.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::Instant;

use hvla_safety::supervisor::Transition;

use crate::control::TickRecord;

use super::{Telemetry, TelemetrySettings, TelemetrySnapshot};

/// The newest published snapshot, shared between the telemetry thread (writer) and readers (the metrics endpoint,
/// the status line). The lock is held only to swap or clone an `Arc`.
#[derive(Debug, Clone, Default)]
pub struct SharedSnapshot(Arc<Mutex<Arc<TelemetrySnapshot>>>);

impl SharedSnapshot {
    /// An empty snapshot.
    pub fn new() -> Self {
        Self::default()
    }

    /// Replaces the snapshot.
    pub fn publish(&self, snapshot: TelemetrySnapshot) {
        let snapshot = Arc::new(snapshot);
        // A panic while holding this lock can only happen in `Arc` swapping, which leaves the value whole: ignore
        // poisoning rather than lose metrics.
        *self.0.lock().unwrap_or_else(PoisonError::into_inner) = snapshot;
    }

    /// The newest snapshot.
    pub fn get(&self) -> Arc<TelemetrySnapshot> {
        self.0.lock().unwrap_or_else(PoisonError::into_inner).clone()
    }
}

/// A sample or request from another thread for the telemetry thread.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum TelemetryEvent {
    /// One chunk's policy latency (trigger → hand-off, IK included), ns.
    PolicyLatencyNs(u64),
    /// One projection QP solve, ns.
    QpSolveNs(u64),
    /// One Ruckig update of both arms, ns.
    RuckigNs(u64),
    /// Write a flight recording with this reason (rate-limited like the supervisor's requests).
    FlightRecorder(String),
}

/// Sends [`TelemetryEvent`]s to the telemetry thread without ever waiting: a full queue drops the event and
/// counts it (`hvla_telemetry_samples_dropped_total`). Cheap to clone. Meant for the non-real-time threads (the
/// policy runner's side, the run script); the control thread's own data goes through the `TickRecord` ring.
#[derive(Debug, Clone)]
pub struct TelemetrySender {
    tx: SyncSender<TelemetryEvent>,
    dropped: Arc<AtomicU64>,
}

impl TelemetrySender {
    /// Queues `event`; `false` when it was dropped (queue full, or the telemetry thread is gone).
    pub fn send(&self, event: TelemetryEvent) -> bool {
        match self.tx.try_send(event) {
            Ok(()) => true,
            Err(TrySendError::Full(_) | TrySendError::Disconnected(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
                false
            }
        }
    }

    /// One chunk's policy latency, ns.
    pub fn policy_latency_ns(&self, latency_ns: u64) -> bool {
        self.send(TelemetryEvent::PolicyLatencyNs(latency_ns))
    }

    /// One QP solve, ns.
    pub fn qp_solve_ns(&self, solve_ns: u64) -> bool {
        self.send(TelemetryEvent::QpSolveNs(solve_ns))
    }

    /// One Ruckig update, ns.
    pub fn ruckig_ns(&self, update_ns: u64) -> bool {
        self.send(TelemetryEvent::RuckigNs(update_ns))
    }

    /// Ask for a flight recording.
    pub fn flight_recorder(&self, reason: impl Into<String>) -> bool {
        self.send(TelemetryEvent::FlightRecorder(reason.into()))
    }
}

/// What the telemetry thread left behind.
#[derive(Debug, Clone)]
pub struct TelemetryEnd {
    /// The final state (after the last drain and a deferred flight recording written); after a panic, the last
    /// snapshot published before it.
    pub snapshot: TelemetrySnapshot,
    /// The panic's message, if the thread panicked.
    pub panic: Option<String>,
}

#[derive(Debug, Default)]
struct Shared {
    stop: AtomicBool,
    panicked: AtomicBool,
    panic_message: Mutex<Option<String>>,
    records_dropped: AtomicU64,
    transitions_dropped: AtomicU64,
}

/// The thread's ends of the queues.
struct Links {
    consumer: rtrb::Consumer<TickRecord>,
    events: Receiver<TelemetryEvent>,
    samples_dropped: Arc<AtomicU64>,
    transitions: SyncSender<Transition>,
}

/// Transitions queued for the integrator at most (it reads them every few ms; more are dropped and counted).
const TRANSITION_QUEUE: usize = 256;

/// The running telemetry thread.
#[derive(Debug)]
pub struct TelemetryHandle {
    shared: Arc<Shared>,
    snapshot: SharedSnapshot,
    sender: TelemetrySender,
    transitions: Receiver<Transition>,
    thread: Option<JoinHandle<TelemetrySnapshot>>,
}

/// Starts the telemetry thread on `consumer` (the control thread's `TickRecord` ring). It ends when
/// [`TelemetryHandle::shutdown`] is called, or by itself once the producer is gone and the ring is empty.
pub fn spawn_telemetry(
    consumer: rtrb::Consumer<TickRecord>,
    settings: TelemetrySettings,
) -> std::io::Result<TelemetryHandle> {
    let shared = Arc::new(Shared::default());
    let snapshot = SharedSnapshot::new();
    // Scrapes before the first publication see every family with its buckets, all zero.
    snapshot.publish(Telemetry::new(settings.clone()).snapshot());
    let (tx, rx) = std::sync::mpsc::sync_channel(settings.sample_queue.max(1));
    let sender = TelemetrySender { tx, dropped: Arc::new(AtomicU64::new(0)) };
    let (transitions_tx, transitions) = std::sync::mpsc::sync_channel(TRANSITION_QUEUE);
    let links = Links { consumer, events: rx, samples_dropped: sender.dropped.clone(), transitions: transitions_tx };
    let thread = {
        let shared = shared.clone();
        let snapshot = snapshot.clone();
        std::thread::Builder::new()
            .name("hvla-telemetry".into())
            .spawn(move || run(links, settings, &shared, &snapshot))?
    };
    Ok(TelemetryHandle { shared, snapshot, sender, transitions, thread: Some(thread) })
}

impl TelemetryHandle {
    /// Whether the telemetry thread panicked (pass it on as `SharedFlags::thread_panicked`).
    pub fn panicked(&self) -> bool {
        self.shared.panicked.load(Ordering::Acquire)
    }

    /// The panic's message, if it panicked.
    pub fn panic_message(&self) -> Option<String> {
        self.shared.panic_message.lock().unwrap_or_else(PoisonError::into_inner).clone()
    }

    /// Whether the thread has ended (shut down, producer gone, or panicked).
    pub fn is_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// The snapshots the thread publishes (give it to [`super::MetricsServer::bind`]).
    pub fn snapshots(&self) -> SharedSnapshot {
        self.snapshot.clone()
    }

    /// The newest published snapshot.
    pub fn snapshot(&self) -> Arc<TelemetrySnapshot> {
        self.snapshot.get()
    }

    /// A sender for extra samples from other threads.
    pub fn sender(&self) -> TelemetrySender {
        self.sender.clone()
    }

    /// The control thread's count of dropped records so far (`LoopCounters::telemetry_dropped`).
    pub fn set_records_dropped(&self, total: u64) {
        self.shared.records_dropped.fetch_max(total, Ordering::Relaxed);
    }

    /// The supervisor's transitions ingested since the last call, oldest first (for the run script and the log:
    /// the snapshot only counts them). At most 256 wait; further ones are dropped and counted in
    /// [`transitions_dropped`](Self::transitions_dropped).
    pub fn take_transitions(&self) -> Vec<Transition> {
        self.transitions.try_iter().collect()
    }

    /// Transitions that did not fit the queue of [`take_transitions`](Self::take_transitions).
    pub fn transitions_dropped(&self) -> u64 {
        self.shared.transitions_dropped.load(Ordering::Relaxed)
    }

    /// Stops the thread after a last drain of the ring and the queue (a deferred flight recording is written),
    /// and returns the final snapshot.
    pub fn shutdown(mut self) -> TelemetryEnd {
        self.stop_and_join()
    }

    fn stop_and_join(&mut self) -> TelemetryEnd {
        self.shared.stop.store(true, Ordering::Release);
        let joined = self.thread.take().map(JoinHandle::join);
        let panic = self.panic_message();
        let snapshot = match joined {
            Some(Ok(s)) => s,
            // The loop catches its panics and returns; a join error can only come from a panic in the code around
            // it, which the last published snapshot outlives.
            _ => (*self.snapshot.get()).clone(),
        };
        TelemetryEnd { snapshot, panic }
    }
}

impl Drop for TelemetryHandle {
    fn drop(&mut self) {
        if self.thread.is_some() {
            let _ = self.stop_and_join();
        }
    }
}

fn panic_text(payload: &(dyn std::any::Any + Send)) -> String {
    payload
        .downcast_ref::<&str>()
        .map(|s| (*s).to_owned())
        .or_else(|| payload.downcast_ref::<String>().cloned())
        .unwrap_or_else(|| "a panic without a message".to_owned())
}

fn run(mut links: Links, settings: TelemetrySettings, shared: &Shared, snapshot: &SharedSnapshot) -> TelemetrySnapshot {
    let raise = settings.raise_on_panic.clone();
    let mut telemetry = Telemetry::new(settings);
    let result = catch_unwind(AssertUnwindSafe(|| {
        ingest_loop(&mut telemetry, &mut links, shared, snapshot);
    }));
    match result {
        Ok(()) => {
            let s = telemetry.snapshot();
            snapshot.publish(s.clone());
            s
        }
        Err(payload) => {
            let text = panic_text(payload.as_ref());
            *shared.panic_message.lock().unwrap_or_else(PoisonError::into_inner) = Some(text);
            shared.panicked.store(true, Ordering::Release);
            if let Some(flags) = raise {
                flags.thread_panicked.store(true, Ordering::Release);
            }
            // The supervisor will ask for a recording on its next tick, but nobody drains the ring any more: write
            // the window now, best effort (the state may be mid-update; a second panic is swallowed).
            let _ = catch_unwind(AssertUnwindSafe(|| {
                telemetry.request_flight_recording("thread_panic");
                telemetry.flush();
                snapshot.publish(telemetry.snapshot());
            }));
            (*snapshot.get()).clone()
        }
    }
}

fn ingest_loop(telemetry: &mut Telemetry, links: &mut Links, shared: &Shared, snapshot: &SharedSnapshot) {
    let poll = telemetry.settings().poll_interval;
    let publish_every = telemetry.settings().publish_interval;
    let mut last_publish = Instant::now();
    let mut samples_seen = 0;
    loop {
        // Read the flags before draining, so everything pushed before `shutdown` (or before the producer went
        // away) is ingested by the last pass.
        let stopping = shared.stop.load(Ordering::Acquire) || links.consumer.is_abandoned();
        let mut any = false;
        while let Ok(rec) = links.consumer.pop() {
            telemetry.ingest(&rec);
            if let Some(t) = rec.transition
                && links.transitions.try_send(t).is_err()
            {
                // Full (nobody reads them) or the handle is gone: the counters still have it.
                shared.transitions_dropped.fetch_add(1, Ordering::Relaxed);
            }
            any = true;
        }
        // Empty or disconnected alike end the pass (senders may all be gone; the ring still matters).
        while let Ok(event) = links.events.try_recv() {
            any = true;
            match event {
                TelemetryEvent::PolicyLatencyNs(ns) => telemetry.observe_policy_latency_ns(ns),
                TelemetryEvent::QpSolveNs(ns) => telemetry.observe_qp_solve_ns(ns),
                TelemetryEvent::RuckigNs(ns) => telemetry.observe_ruckig_ns(ns),
                TelemetryEvent::FlightRecorder(reason) => telemetry.request_flight_recording(&reason),
            }
        }
        telemetry.set_records_dropped(shared.records_dropped.load(Ordering::Relaxed));
        let dropped_now = links.samples_dropped.load(Ordering::Relaxed);
        telemetry.add_samples_dropped(dropped_now.saturating_sub(samples_seen));
        samples_seen = dropped_now;
        if stopping {
            telemetry.flush();
            return;
        }
        if last_publish.elapsed() >= publish_every {
            snapshot.publish(telemetry.snapshot());
            last_publish = Instant::now();
        }
        if !any {
            std::thread::sleep(poll);
        }
    }
}
