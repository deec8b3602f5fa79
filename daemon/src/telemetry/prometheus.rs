//! The Prometheus text exposition format 0.0.4 of a [`TelemetrySnapshot`]: `# HELP` and `# TYPE` per family,
//! counters ending in `_total`, histograms as cumulative `_bucket{le=…}` plus `_sum` and `_count`, in seconds.

use std::fmt::Write;

use hvla_safety::supervisor::State;

use super::{HistogramSnapshot, TelemetrySnapshot};

/// The exposition's media type (what `GET /metrics` answers with).
pub const CONTENT_TYPE: &str = "text/plain; version=0.0.4; charset=utf-8";

/// A label value escaped for the text format: `\` → `\\`, `"` → `\"`, newline → `\n`.
pub fn escape_label_value(value: &str) -> String {
    let mut out = String::with_capacity(value.len());
    for c in value.chars() {
        match c {
            '\\' => out.push_str("\\\\"),
            '"' => out.push_str("\\\""),
            '\n' => out.push_str("\\n"),
            c => out.push(c),
        }
    }
    out
}

/// Seconds from nanoseconds, in the shortest form that reads back exactly (Rust's `f64` display never uses an
/// exponent, which the format allows but does not need).
fn seconds(ns: u64) -> f64 {
    ns as f64 / 1e9
}

struct Out(String);

impl Out {
    fn family(&mut self, name: &str, kind: &str, help: &str) {
        // HELP text escapes only `\` and newline.
        let help = help.replace('\\', "\\\\").replace('\n', "\\n");
        // Writing to a String cannot fail.
        let _ = writeln!(self.0, "# HELP {name} {help}");
        let _ = writeln!(self.0, "# TYPE {name} {kind}");
    }

    fn sample(&mut self, name: &str, labels: &[(&str, &str)], value: impl std::fmt::Display) {
        self.0.push_str(name);
        if !labels.is_empty() {
            self.0.push('{');
            for (i, (k, v)) in labels.iter().enumerate() {
                if i > 0 {
                    self.0.push(',');
                }
                let _ = write!(self.0, "{k}=\"{}\"", escape_label_value(v));
            }
            self.0.push('}');
        }
        let _ = writeln!(self.0, " {value}");
    }

    fn counter(&mut self, name: &str, help: &str, value: u64) {
        self.family(name, "counter", help);
        self.sample(name, &[], value);
    }

    fn histogram(&mut self, name: &str, help: &str, h: &HistogramSnapshot) {
        self.family(name, "histogram", help);
        let bucket = format!("{name}_bucket");
        for b in &h.buckets {
            self.sample(&bucket, &[("le", &seconds(b.le_ns).to_string())], b.count);
        }
        self.sample(&bucket, &[("le", "+Inf")], h.count);
        self.sample(&format!("{name}_sum"), &[], seconds(h.sum_ns));
        self.sample(&format!("{name}_count"), &[], h.count);
    }
}

/// The whole exposition.
pub(super) fn render(s: &TelemetrySnapshot) -> String {
    let mut o = Out(String::with_capacity(8 * 1024));
    o.counter("hvla_ticks_total", "Control ticks seen by telemetry.", s.ticks);

    o.family("hvla_state_ticks_total", "counter", "Control ticks spent in each supervisor state.");
    for st in &s.state_ticks {
        o.sample("hvla_state_ticks_total", &[("state", st.state.as_str())], st.ticks);
    }
    o.family("hvla_state", "gauge", "1 for the supervisor state of the newest tick, 0 for the others.");
    for &state in State::ALL {
        o.sample("hvla_state", &[("state", state.as_str())], u8::from(s.state == Some(state)));
    }

    o.counter("hvla_projected_ticks_total", "Ticks whose command the safety projection QP changed.", s.projected_ticks);
    o.counter("hvla_projection_failures_total", "Ticks whose projection QP failed.", s.projection_failures);
    o.counter(
        "hvla_accel_relaxed_ticks_total",
        "Projected ticks whose acceleration rows needed slack.",
        s.accel_relaxed_ticks,
    );
    o.counter("hvla_jerk_relaxed_ticks_total", "Projected ticks whose jerk rows needed slack.", s.jerk_relaxed_ticks);
    o.counter(
        "hvla_collision_rows_overflow_ticks_total",
        "Ticks with more collision candidates than dense QP rows.",
        s.collision_rows_overflow_ticks,
    );
    o.family("hvla_sanity_rejects_total", "counter", "Commands refused by command sanity, per arm.");
    for (arm, n) in ["left", "right"].iter().zip(s.sanity_rejects) {
        o.sample("hvla_sanity_rejects_total", &[("arm", arm)], n);
    }
    o.counter("hvla_starved_ticks_total", "Running ticks without an executor reference.", s.starved_ticks);
    o.counter("hvla_chunks_accepted_total", "Chunks the executor accepted.", s.chunks_accepted);
    o.family("hvla_chunks_rejected_total", "counter", "Chunks the executor rejected, by reason.");
    for r in &s.chunks_rejected {
        o.sample("hvla_chunks_rejected_total", &[("reason", &r.reason)], r.chunks);
    }
    o.family("hvla_transitions_total", "counter", "Supervisor state transitions, by from, to and reason.");
    for t in &s.transitions {
        o.sample(
            "hvla_transitions_total",
            &[("from", t.from.as_str()), ("to", t.to.as_str()), ("reason", t.reason.as_str())],
            t.count,
        );
    }

    o.counter("hvla_flight_recorder_writes_total", "Flight recordings written.", s.flight_recorder_writes);
    o.counter(
        "hvla_flight_recorder_write_errors_total",
        "Flight recordings that could not be written.",
        s.flight_recorder_write_errors,
    );
    o.counter(
        "hvla_flight_recorder_deferred_total",
        "Flight-recorder requests folded into a deferred write by the rate limit.",
        s.flight_recorder_deferred,
    );
    o.counter(
        "hvla_flight_recorder_suppressed_total",
        "Flight-recorder requests past the per-run write limit.",
        s.flight_recorder_suppressed,
    );
    o.counter(
        "hvla_telemetry_records_dropped_total",
        "Tick records the control thread dropped because the telemetry ring was full.",
        s.records_dropped,
    );
    o.counter(
        "hvla_telemetry_samples_dropped_total",
        "Extra telemetry samples dropped because the sample queue was full.",
        s.samples_dropped,
    );

    o.histogram(
        "hvla_loop_period_seconds",
        "Time between consecutive control ticks (a dropped record shows as a double period).",
        &s.loop_period,
    );
    o.histogram("hvla_tick_compute_seconds", "Computation time of one control tick.", &s.tick_compute);
    o.histogram(
        "hvla_policy_latency_seconds",
        "Policy latency per chunk, inference trigger to hand-off, IK included.",
        &s.policy_latency,
    );
    o.histogram(
        "hvla_chunk_age_seconds",
        "Age of the executed chunk's observation (tick time minus t_obs), sampled at every tick that executes one.",
        &s.chunk_age,
    );
    o.histogram("hvla_qp_solve_seconds", "Solve time of the safety projection QP.", &s.qp_solve);
    o.histogram("hvla_ruckig_update_seconds", "Time of one Ruckig update of both arms.", &s.ruckig_update);
    o.0
}
