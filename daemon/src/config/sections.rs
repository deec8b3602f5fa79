//! The config sections the daemon defines itself (`[control]`, `[buses]`, `[enable]`, `[gripper]`, `[policy]`,
//! `[telemetry]`, `[kinematics]`): serde with unknown keys refused, SPEC defaults, and a `validate` that pushes
//! every problem it finds (key, value, what is allowed) instead of stopping at the first.

use std::path::PathBuf;
use std::time::Duration;

use hvla_drivers::bus::BusUrl;
use hvla_drivers::protocol::FirmwareVersion;
use hvla_safety::kinematics::{DEFAULT_TCP_OFFSET_M, KinematicsConfig};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use super::ConfigKeyError;

/// Collects the problems of one validation pass.
pub(crate) type Problems = Vec<ConfigKeyError>;

/// Pushes an error unless `value` is finite and `ok(value)` holds.
pub(crate) fn need(problems: &mut Problems, key: &str, value: f64, ok: bool, allowed: &str) {
    if !(ok && value.is_finite()) {
        problems.push(ConfigKeyError::new(key, value, allowed));
    }
}

fn duration_s(s: f64) -> Duration {
    // Validated: finite and ≥ 0; anything absurdly large saturates instead of panicking.
    Duration::try_from_secs_f64(s).unwrap_or(Duration::MAX)
}

// ---------------------------------------------------------------------------------------------------------------
// [control]
// ---------------------------------------------------------------------------------------------------------------

/// `[control]`: the 200 Hz control thread and its real-time setup (SPEC §5 "Real time").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ControlConfig {
    /// Control ticks per second; dt = 1/tick_hz everywhere (projection rows, Ruckig, watchdogs).
    pub tick_hz: u32,
    /// SCHED_FIFO + CPU affinity + mlockall for the control thread; `--no-rt` overrides it at run time.
    pub realtime: bool,
    /// SCHED_FIFO priority of the control thread; the bus RX threads run one below it.
    pub rt_priority: u8,
    /// Pin the control thread to this core (none: no affinity beyond the scheduler's).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cpu: Option<usize>,
    /// 0x151 speed while running [stream_speed_pct], % (start-up uses `enable.startup_speed_pct`).
    pub stream_speed_pct: u8,
}

impl Default for ControlConfig {
    fn default() -> Self {
        ControlConfig { tick_hz: 200, realtime: true, rt_priority: 80, cpu: None, stream_speed_pct: 100 }
    }
}

/// The highest control rate the buses carry: each tick sends 5 frames (0x151, 0x155–0x157, 0x159) beside the
/// arm's ~3040 feedback frames/s on a 1 Mbit/s bus (~8000 frames/s), so 500 Hz already loads it to ~70 %.
pub const MAX_TICK_HZ: u32 = 500;
/// The lowest: the feedback watchdog (25 ms) must see several ticks.
pub const MIN_TICK_HZ: u32 = 50;
/// Linux's CPU_SETSIZE: the largest core index `sched_setaffinity` can name, plus one.
const CPU_SETSIZE: usize = 1024;

impl ControlConfig {
    /// The tick period, s.
    pub fn tick_period_s(&self) -> f64 {
        1.0 / f64::from(self.tick_hz)
    }

    /// The tick period, ns (exact for the rates that divide 1e9; rounded otherwise).
    pub fn tick_period_ns(&self) -> u64 {
        (1e9 / f64::from(self.tick_hz.max(1))).round() as u64
    }

    /// The RX threads' SCHED_FIFO priority: one below the control thread.
    pub fn rx_priority(&self) -> u8 {
        self.rt_priority.saturating_sub(1)
    }

    pub(crate) fn validate(&self, problems: &mut Problems) {
        if !(MIN_TICK_HZ..=MAX_TICK_HZ).contains(&self.tick_hz) {
            problems.push(ConfigKeyError::new(
                "control.tick_hz",
                self.tick_hz,
                format!(
                    "{MIN_TICK_HZ} to {MAX_TICK_HZ} ticks per second (SPEC: 200; each tick puts 5 command frames \
                     on a bus that already carries ~3040 feedback frames/s)"
                ),
            ));
        }
        if !(2..=99).contains(&self.rt_priority) {
            problems.push(ConfigKeyError::new(
                "control.rt_priority",
                self.rt_priority,
                "a SCHED_FIFO priority of 2 to 99 (default 80; the RX threads run one below it)",
            ));
        }
        if let Some(cpu) = self.cpu
            && cpu >= CPU_SETSIZE
        {
            problems.push(ConfigKeyError::new(
                "control.cpu",
                cpu,
                format!("a core index below {CPU_SETSIZE}, or leave the key out for no pinning"),
            ));
        }
        if !(1..=100).contains(&self.stream_speed_pct) {
            problems.push(ConfigKeyError::new(
                "control.stream_speed_pct",
                self.stream_speed_pct,
                "1 to 100 % (SPEC: 100)",
            ));
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// [buses]
// ---------------------------------------------------------------------------------------------------------------

fn parse_bus_url<'de, D: Deserializer<'de>>(d: D) -> Result<BusUrl, D::Error> {
    let text = String::deserialize(d)?;
    text.parse::<BusUrl>().map_err(serde::de::Error::custom)
}

fn parse_optional_bus_url<'de, D: Deserializer<'de>>(d: D) -> Result<Option<BusUrl>, D::Error> {
    parse_bus_url(d).map(Some)
}

fn write_bus_url<S: Serializer>(url: &BusUrl, s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(url)
}

fn write_optional_bus_url<S: Serializer>(url: &Option<BusUrl>, s: S) -> Result<S::Ok, S::Error> {
    match url {
        Some(url) => s.collect_str(url),
        None => s.serialize_none(),
    }
}

fn parse_optional_firmware<'de, D: Deserializer<'de>>(d: D) -> Result<Option<FirmwareVersion>, D::Error> {
    let text = String::deserialize(d)?;
    text.parse::<FirmwareVersion>().map(Some).map_err(serde::de::Error::custom)
}

fn write_optional_firmware<S: Serializer>(v: &Option<FirmwareVersion>, s: S) -> Result<S::Ok, S::Error> {
    match v {
        Some(v) => s.collect_str(v),
        None => s.serialize_none(),
    }
}

/// `[buses]`: each logical bus's URL (SPEC §1). The defaults are the in-process hil_mock world.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BusesConfig {
    /// The left follower's bus: `socketcan:can_left`, `socketcand://127.0.0.1:29536/can_left` or `mem:left`.
    #[serde(deserialize_with = "parse_bus_url", serialize_with = "write_bus_url")]
    pub left: BusUrl,
    /// The right follower's bus.
    #[serde(deserialize_with = "parse_bus_url", serialize_with = "write_bus_url")]
    pub right: BusUrl,
    /// The left leader's bus (teleop only).
    #[serde(
        deserialize_with = "parse_optional_bus_url",
        serialize_with = "write_optional_bus_url",
        skip_serializing_if = "Option::is_none"
    )]
    pub left_leader: Option<BusUrl>,
    /// The right leader's bus (teleop only).
    #[serde(
        deserialize_with = "parse_optional_bus_url",
        serialize_with = "write_optional_bus_url",
        skip_serializing_if = "Option::is_none"
    )]
    pub right_leader: Option<BusUrl>,
    /// Use this firmware version instead of the one the arms report (0x4AF), e.g. `S-V1.8-6`: it selects the
    /// MIT layout and the J2/J3 zero variant. For arms whose version reply is missing or known wrong.
    #[serde(
        deserialize_with = "parse_optional_firmware",
        serialize_with = "write_optional_firmware",
        skip_serializing_if = "Option::is_none"
    )]
    pub firmware: Option<FirmwareVersion>,
}

impl Default for BusesConfig {
    fn default() -> Self {
        BusesConfig {
            left: BusUrl::Mem { name: "left".into() },
            right: BusUrl::Mem { name: "right".into() },
            left_leader: None,
            right_leader: None,
            firmware: None,
        }
    }
}

impl BusesConfig {
    /// Every configured bus with its key, followers first.
    pub fn all(&self) -> Vec<(&'static str, &BusUrl)> {
        let mut out = vec![("buses.left", &self.left), ("buses.right", &self.right)];
        if let Some(url) = &self.left_leader {
            out.push(("buses.left_leader", url));
        }
        if let Some(url) = &self.right_leader {
            out.push(("buses.right_leader", url));
        }
        out
    }

    /// The leaders' buses for teleop: as configured, or the in-process world's `mem:left_leader` and
    /// `mem:right_leader` when the followers are in-process.
    pub fn leader_buses(&self) -> Result<[BusUrl; 2], String> {
        match (&self.left_leader, &self.right_leader) {
            (Some(l), Some(r)) => Ok([l.clone(), r.clone()]),
            (None, None) if self.in_process() => {
                Ok([BusUrl::Mem { name: "left_leader".into() }, BusUrl::Mem { name: "right_leader".into() }])
            }
            _ => Err("teleop needs both leaders' buses: set buses.left_leader and buses.right_leader (e.g.                       \"socketcan:can_left_ld\" and \"socketcan:can_right_ld\")"
                .into()),
        }
    }

    /// Both followers' buses are in-process (`mem:`).
    pub fn in_process(&self) -> bool {
        matches!(self.left, BusUrl::Mem { .. }) && matches!(self.right, BusUrl::Mem { .. })
    }

    pub(crate) fn validate(&self, problems: &mut Problems) {
        let all = self.all();
        for (i, (key, url)) in all.iter().enumerate() {
            if let Some((other, _)) = all[..i].iter().find(|(_, u)| u == url) {
                // SPEC §1: one CAN interface per arm (a bus at ~50 % load cannot carry two).
                problems.push(ConfigKeyError::new(
                    *key,
                    format!("\"{url}\""),
                    format!("a different bus than {other} (one CAN interface per arm)"),
                ));
            }
        }
        for (key, url) in &all {
            let logical = key.trim_start_matches("buses.");
            if let BusUrl::Mem { name } = url
                && name != logical
            {
                // hil_mock's world offers its buses under the logical names; another name finds nothing, and a
                // swapped one would drive the other arm.
                problems.push(ConfigKeyError::new(
                    *key,
                    format!("\"{url}\""),
                    format!("\"mem:{logical}\" (the in-process world's buses are mem:left, mem:right, mem:left_leader, mem:right_leader)"),
                ));
            }
        }
        let mem = all.iter().filter(|(_, u)| matches!(u, BusUrl::Mem { .. })).count();
        if mem != 0 && mem != all.len() {
            // The in-process world serves every bus or none: a mix would pair a simulated arm with a real one.
            let (key, url) = all.iter().find(|(_, u)| !matches!(u, BusUrl::Mem { .. })).copied().unwrap_or(all[0]);
            problems.push(ConfigKeyError::new(
                key,
                format!("\"{url}\""),
                "mem: like the other buses (the in-process hil_mock world serves every bus or none)",
            ));
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// [enable]
// ---------------------------------------------------------------------------------------------------------------

/// `[enable]`: the driver's "Entering Holding" (SPEC §5), in seconds as the file writes them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnableSettings {
    /// Joint feedback must be younger than this to start, s (SPEC 0.02; the same value as
    /// `supervisor.startup.fresh_feedback_s`, which is filled from it).
    pub fresh_feedback_s: f64,
    /// Re-send the enable frame this often until all six drivers report enabled, s.
    pub enable_retry_s: f64,
    /// Give up enabling after this long, s.
    pub enable_timeout_s: f64,
    /// Enable frames to send at least (2 after a reset: "at least twice").
    pub min_enable_frames: u8,
    /// 0x151 speed during the start-up ramp [startup_speed_pct], %.
    pub startup_speed_pct: u8,
    /// [startup_ramp_s], s.
    pub startup_ramp_s: f64,
    /// Leave Enabling when |q_cmd − q_meas|∞ is below this, rad.
    pub settle_tolerance_rad: f64,
    /// The measured pose is moved into the hard limits by at most this, rad.
    pub max_clamp_rad: f64,
}

impl Default for EnableSettings {
    fn default() -> Self {
        let d = hvla_drivers::arm::EnableConfig::default();
        EnableSettings {
            fresh_feedback_s: d.fresh_feedback.as_secs_f64(),
            enable_retry_s: d.enable_retry.as_secs_f64(),
            enable_timeout_s: d.enable_timeout.as_secs_f64(),
            min_enable_frames: d.min_enable_frames,
            startup_speed_pct: d.startup_speed_pct,
            startup_ramp_s: d.startup_ramp.as_secs_f64(),
            settle_tolerance_rad: d.settle_tolerance_rad,
            max_clamp_rad: d.max_clamp_rad,
        }
    }
}

impl EnableSettings {
    /// The driver's settings; `gripper_effort_n_m` is the effort while holding the measured stroke
    /// (`gripper.close_effort_n_m`, as [`super::Config::enable_config`] passes it).
    pub fn to_driver(&self, gripper_effort_n_m: f64) -> hvla_drivers::arm::EnableConfig {
        hvla_drivers::arm::EnableConfig {
            fresh_feedback: duration_s(self.fresh_feedback_s),
            enable_retry: duration_s(self.enable_retry_s),
            enable_timeout: duration_s(self.enable_timeout_s),
            min_enable_frames: self.min_enable_frames,
            startup_speed_pct: self.startup_speed_pct,
            startup_ramp: duration_s(self.startup_ramp_s),
            settle_tolerance_rad: self.settle_tolerance_rad,
            max_clamp_rad: self.max_clamp_rad,
            gripper_effort_n_m,
        }
    }

    pub(crate) fn validate(&self, problems: &mut Problems) {
        let positive = "a positive number of seconds";
        need(problems, "enable.fresh_feedback_s", self.fresh_feedback_s, self.fresh_feedback_s > 0.0, positive);
        need(problems, "enable.enable_retry_s", self.enable_retry_s, self.enable_retry_s > 0.0, positive);
        need(
            problems,
            "enable.enable_timeout_s",
            self.enable_timeout_s,
            self.enable_timeout_s > self.enable_retry_s,
            "a number of seconds longer than enable.enable_retry_s (default 2)",
        );
        need(
            problems,
            "enable.startup_ramp_s",
            self.startup_ramp_s,
            self.startup_ramp_s >= 0.0,
            "a number of seconds ≥ 0 (SPEC 1.0)",
        );
        need(
            problems,
            "enable.settle_tolerance_rad",
            self.settle_tolerance_rad,
            self.settle_tolerance_rad > 0.0,
            "a positive angle in rad (SPEC 2e-3)",
        );
        need(
            problems,
            "enable.max_clamp_rad",
            self.max_clamp_rad,
            self.max_clamp_rad >= 0.0,
            "an angle ≥ 0 in rad (SPEC 0.01)",
        );
        if self.min_enable_frames == 0 {
            problems.push(ConfigKeyError::new("enable.min_enable_frames", 0, "at least 1 enable frame"));
        }
        if !(1..=100).contains(&self.startup_speed_pct) {
            problems.push(ConfigKeyError::new(
                "enable.startup_speed_pct",
                self.startup_speed_pct,
                "1 to 100 % (SPEC: 10)",
            ));
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// [gripper]
// ---------------------------------------------------------------------------------------------------------------

/// The largest gripper effort the protocol carries (0x159 bytes 4–5: 0–5000 × 0.001 N·m).
pub const GRIPPER_EFFORT_WIRE_MAX_N_M: f64 = 5.0;
/// The largest stroke of any PiPER gripper (0x47E: 70 mm small, 100 mm large).
pub const GRIPPER_STROKE_MAX_M: f64 = 0.1;

/// `[gripper]` (SPEC §5 "Gripper").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GripperConfig {
    /// g ≥ this → open [gripper_threshold].
    pub threshold: f64,
    /// The open stroke, m [gripper_open_m]; none: the max stroke the gripper reports (0x47E).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub open_m: Option<f64>,
    /// Effort when closing (and while holding at enable) [gripper_close_effort_n_m], N·m.
    pub close_effort_n_m: f64,
    /// Cap on any commanded effort [gripper_max_effort_n_m], N·m.
    pub max_effort_n_m: f64,
    /// A change of state needs this long in the new state [gripper_min_dwell_s], s.
    pub min_dwell_s: f64,
}

impl Default for GripperConfig {
    fn default() -> Self {
        GripperConfig { threshold: 0.5, open_m: None, close_effort_n_m: 1.0, max_effort_n_m: 2.0, min_dwell_s: 0.3 }
    }
}

impl GripperConfig {
    pub(crate) fn validate(&self, problems: &mut Problems) {
        need(
            problems,
            "gripper.threshold",
            self.threshold,
            self.threshold > 0.0 && self.threshold < 1.0,
            "a number strictly between 0 and 1 (SPEC 0.5)",
        );
        if let Some(open_m) = self.open_m {
            need(
                problems,
                "gripper.open_m",
                open_m,
                open_m > 0.0 && open_m <= GRIPPER_STROKE_MAX_M,
                "a stroke in m above 0 and at most 0.1 (the large gripper's 100 mm), or leave the key out for \
                 the max stroke the gripper reports",
            );
        }
        need(
            problems,
            "gripper.max_effort_n_m",
            self.max_effort_n_m,
            self.max_effort_n_m > 0.0 && self.max_effort_n_m <= GRIPPER_EFFORT_WIRE_MAX_N_M,
            "a positive effort in N·m, at most 5 (what 0x159 carries; SPEC 2.0)",
        );
        need(
            problems,
            "gripper.close_effort_n_m",
            self.close_effort_n_m,
            self.close_effort_n_m > 0.0 && self.close_effort_n_m <= self.max_effort_n_m,
            "a positive effort in N·m, at most gripper.max_effort_n_m (SPEC 1.0)",
        );
        need(
            problems,
            "gripper.min_dwell_s",
            self.min_dwell_s,
            self.min_dwell_s >= 0.0,
            "a number of seconds ≥ 0 (SPEC 0.3)",
        );
    }
}

// ---------------------------------------------------------------------------------------------------------------
// [policy]
// ---------------------------------------------------------------------------------------------------------------

/// Which policy backend `hvla run` uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackendKind {
    /// The scripted policy (real key-actions and chunks); refuses real buses unless allowed.
    Demo,
    /// Chunks from a JSON-lines file (`replay_path`).
    Replay,
    /// A policy server speaking openpi's websocket protocol (`[policy.remote]`).
    Remote,
}

/// `[policy]`: the backend, its rate and prompt, and what `hvla check` verifies about it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PolicyConfig {
    /// `demo`, `replay` or `remote`.
    pub backend: BackendKind,
    /// The replay file (JSON lines, one chunk per line); a relative path is relative to the config file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replay_path: Option<PathBuf>,
    /// Start the replay file over at its end.
    pub replay_loop: bool,
    /// The chunk rate, Hz: step j is due at t_obs + j/action_hz (the training data's rate; 30 for Cobot Magic).
    pub action_hz: f64,
    /// The task prompt sent with every observation.
    pub prompt: String,
    /// A backend call longer than this is `backend_timeout`, s.
    pub backend_timeout_s: f64,
    /// The checkpoint's `model_contract.json`; checked against this config and calibration when set.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model_contract: Option<PathBuf>,
    /// The policy's expected p95 latency (trigger to hand-off), s; when given, `hvla check` decides whether the
    /// execution mode is feasible (the daemon measures it again during warm-up).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub expected_latency_s: Option<f64>,
    /// Let the demo backend drive buses that are not in-process (`--allow-demo-on-hardware` also does).
    pub allow_demo_on_hardware: bool,
    /// Chunk validation: largest position step per arm [max_step_m], m.
    pub max_step_m: f64,
    /// Chunk validation: largest geodesic rotation step per arm [max_step_rot_rad], rad.
    pub max_step_rot_rad: f64,
    /// Anchors with |pitch| > π/2 − this are counted as near gimbal lock, rad.
    pub gimbal_margin_rad: f64,
    /// `[policy.demo]`: the demo backend's script.
    pub demo: DemoScript,
    /// `[policy.remote]`: the policy server (backend = "remote").
    pub remote: RemoteSection,
}

/// `[policy.remote]`: where the openpi policy server is and how long to wait for it
/// (`hvla_policy::backends::remote`). One query blocks at most connect + request timeout, which must stay
/// under `policy.backend_timeout_s` so that each failure is reported by name.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RemoteSection {
    /// `ws://host:port[/path]` (no TLS); loopback unless `allow_non_loopback`.
    pub url: String,
    /// Allow a policy server on another machine (observations carry camera images).
    pub allow_non_loopback: bool,
    /// TCP connect + handshake + the server's metadata, s.
    pub connect_timeout_s: f64,
    /// Sending one observation and receiving its chunk, s.
    pub request_timeout_s: f64,
    /// Largest message accepted from the server, bytes (a reply is about 1 KiB).
    pub max_message_bytes: usize,
    /// The wait after a failed connect, s; doubles per failure up to `backoff_max_s`.
    pub backoff_initial_s: f64,
    pub backoff_max_s: f64,
}

impl Default for RemoteSection {
    fn default() -> Self {
        let d = hvla_policy::backends::remote::RemoteConfig::default();
        RemoteSection {
            url: d.url,
            allow_non_loopback: d.allow_non_loopback,
            connect_timeout_s: d.connect_timeout.as_secs_f64(),
            request_timeout_s: d.request_timeout.as_secs_f64(),
            max_message_bytes: d.max_message_bytes,
            backoff_initial_s: d.backoff_initial.as_secs_f64(),
            backoff_max_s: d.backoff_max.as_secs_f64(),
        }
    }
}

impl RemoteSection {
    /// The remote backend's settings (the schema's image size).
    pub fn remote_config(&self) -> hvla_policy::backends::remote::RemoteConfig {
        hvla_policy::backends::remote::RemoteConfig {
            url: self.url.clone(),
            allow_non_loopback: self.allow_non_loopback,
            connect_timeout: duration_s(self.connect_timeout_s),
            request_timeout: duration_s(self.request_timeout_s),
            max_message_bytes: self.max_message_bytes,
            backoff_initial: duration_s(self.backoff_initial_s),
            backoff_max: duration_s(self.backoff_max_s),
            ..hvla_policy::backends::remote::RemoteConfig::default()
        }
    }

    fn validate(&self, backend_timeout_s: f64, problems: &mut Problems) {
        for (key, value) in [
            ("policy.remote.connect_timeout_s", self.connect_timeout_s),
            ("policy.remote.request_timeout_s", self.request_timeout_s),
            ("policy.remote.backoff_initial_s", self.backoff_initial_s),
        ] {
            need(problems, key, value, value > 0.0, "a positive number of seconds");
        }
        need(
            problems,
            "policy.remote.backoff_max_s",
            self.backoff_max_s,
            self.backoff_max_s >= self.backoff_initial_s,
            "a number of seconds ≥ policy.remote.backoff_initial_s",
        );
        need(
            problems,
            "policy.remote.max_message_bytes",
            self.max_message_bytes as f64,
            self.max_message_bytes >= 1024,
            "at least 1024 bytes (one reply is about 1 KiB; default 1048576)",
        );
        let worst_s = self.connect_timeout_s + self.request_timeout_s;
        need(
            problems,
            "policy.backend_timeout_s",
            backend_timeout_s,
            backend_timeout_s > worst_s,
            &format!(
                "more than policy.remote.connect_timeout_s + request_timeout_s = {worst_s} s, so a slow or absent \
                 server is reported by name"
            ),
        );
        if let Err(detail) = hvla_policy::backends::remote::WsUrl::parse(&self.url, self.allow_non_loopback) {
            problems.push(ConfigKeyError::new("policy.remote.url", format!("\"{}\"", self.url), detail));
        }
    }
}

/// `[policy.demo]`: where the demo script goes, in the third-person camera's frame (OpenCV axes: x right, y down,
/// z forward), relative to each arm's position at the first observation. The defaults suit a start at the rest
/// pose with hil_mock's camera: there J2 and J3 sit on their limits and the wrist is singular, so the script moves
/// straight up (camera −y·sin + −z·cos of the 36° downward view) and returns a little above the start, leaving the
/// last centimetres to parking.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DemoScript {
    /// Each arm's "object", `[left, right]`, m.
    pub reach_offset_cam_m: [[f64; 3]; 2],
    /// The lift after grasping, m.
    pub lift_cam_m: [f64; 3],
    /// Where "return" ends relative to the start, m.
    pub return_offset_cam_m: [f64; 3],
    /// Position step per chunk step, m (≤ policy.max_step_m).
    pub speed_m_per_step: f64,
}

impl Default for DemoScript {
    fn default() -> Self {
        DemoScript {
            reach_offset_cam_m: [[0.0, -0.059, -0.080], [0.0, -0.047, -0.064]],
            lift_cam_m: [0.0, -0.03, -0.04],
            return_offset_cam_m: [0.0, -0.024, -0.032],
            speed_m_per_step: 0.004,
        }
    }
}

impl DemoScript {
    /// The demo backend's settings at `action_hz`.
    pub fn demo_config(&self, action_hz: f64) -> hvla_policy::backends::demo::DemoConfig {
        hvla_policy::backends::demo::DemoConfig {
            action_hz,
            reach_offset_cam_m: self.reach_offset_cam_m,
            lift_cam_m: self.lift_cam_m,
            return_offset_cam_m: self.return_offset_cam_m,
            speed_m_per_step: self.speed_m_per_step,
            ..hvla_policy::backends::demo::DemoConfig::default()
        }
    }
}

impl Default for PolicyConfig {
    fn default() -> Self {
        let limits = hvla_policy::prepare::ValidationLimits::new(30.0);
        PolicyConfig {
            backend: BackendKind::Demo,
            replay_path: None,
            replay_loop: false,
            action_hz: 30.0,
            prompt: String::new(),
            backend_timeout_s: 5.0,
            model_contract: None,
            expected_latency_s: None,
            allow_demo_on_hardware: false,
            max_step_m: limits.max_step_m,
            max_step_rot_rad: limits.max_step_rot_rad,
            gimbal_margin_rad: limits.gimbal_margin_rad,
            demo: DemoScript::default(),
            remote: RemoteSection::default(),
        }
    }
}

impl PolicyConfig {
    /// The runner's chunk validation limits (`gripper_threshold` from `[gripper]`).
    pub fn validation_limits(&self, gripper_threshold: f64) -> hvla_policy::prepare::ValidationLimits {
        hvla_policy::prepare::ValidationLimits {
            action_hz: self.action_hz,
            gripper_threshold,
            max_step_m: self.max_step_m,
            max_step_rot_rad: self.max_step_rot_rad,
            gimbal_margin_rad: self.gimbal_margin_rad,
        }
    }

    /// The backend timeout as a duration.
    pub fn backend_timeout(&self) -> Duration {
        duration_s(self.backend_timeout_s)
    }

    pub(crate) fn validate(&self, problems: &mut Problems) {
        need(
            problems,
            "policy.action_hz",
            self.action_hz,
            self.action_hz > 0.0 && self.action_hz <= 1000.0,
            "a positive rate in Hz, at most 1000 (the training data's rate; 30 for Cobot Magic)",
        );
        need(
            problems,
            "policy.backend_timeout_s",
            self.backend_timeout_s,
            self.backend_timeout_s > 0.0,
            "a positive number of seconds (default 5)",
        );
        if let Some(l) = self.expected_latency_s {
            need(problems, "policy.expected_latency_s", l, l >= 0.0, "a number of seconds ≥ 0");
        }
        need(
            problems,
            "policy.max_step_m",
            self.max_step_m,
            self.max_step_m > 0.0,
            "a positive distance in m (SPEC 0.03)",
        );
        need(
            problems,
            "policy.max_step_rot_rad",
            self.max_step_rot_rad,
            self.max_step_rot_rad > 0.0,
            "a positive angle in rad (SPEC 0.1)",
        );
        need(
            problems,
            "policy.gimbal_margin_rad",
            self.gimbal_margin_rad,
            self.gimbal_margin_rad >= 0.0 && self.gimbal_margin_rad < std::f64::consts::FRAC_PI_2,
            "an angle in rad from 0 to below π/2 (default 0.1)",
        );
        if self.backend == BackendKind::Remote {
            self.remote.validate(self.backend_timeout_s, problems);
        }
        if self.backend == BackendKind::Replay && self.replay_path.is_none() {
            problems.push(ConfigKeyError::new(
                "policy.replay_path",
                "(not set)",
                "the replay file (JSON lines, one chunk per line) when policy.backend = \"replay\"",
            ));
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// [telemetry]
// ---------------------------------------------------------------------------------------------------------------

/// `[telemetry]`: status lines, metrics and the flight recorder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TelemetryConfig {
    /// A status line every this many seconds, s.
    pub status_interval_s: f64,
    /// Where flight recordings are written; a relative path is relative to the daemon's working directory.
    pub flight_recorder_dir: PathBuf,
    /// How much history a flight recording holds, s (SPEC: the last 2 s).
    pub flight_recorder_s: f64,
    /// Metrics are served on 127.0.0.1 at this port [metrics_port].
    pub metrics_port: u16,
}

impl Default for TelemetryConfig {
    fn default() -> Self {
        TelemetryConfig {
            status_interval_s: 1.0,
            flight_recorder_dir: PathBuf::from("flight_recorder"),
            flight_recorder_s: 2.0,
            metrics_port: 9464,
        }
    }
}

impl TelemetryConfig {
    pub(crate) fn validate(&self, problems: &mut Problems) {
        need(
            problems,
            "telemetry.status_interval_s",
            self.status_interval_s,
            self.status_interval_s > 0.0,
            "a positive number of seconds (default 1.0)",
        );
        need(
            problems,
            "telemetry.flight_recorder_s",
            self.flight_recorder_s,
            self.flight_recorder_s > 0.0 && self.flight_recorder_s <= 60.0,
            "a positive number of seconds up to 60 (SPEC: 2; the recorder's ring is preallocated)",
        );
        if self.flight_recorder_dir.as_os_str().is_empty() {
            problems.push(ConfigKeyError::new(
                "telemetry.flight_recorder_dir",
                "\"\"",
                "a directory path (default \"flight_recorder\")",
            ));
        }
        if self.metrics_port == 0 {
            problems.push(ConfigKeyError::new("telemetry.metrics_port", 0, "a TCP port 1–65535 (SPEC 9464)"));
        }
    }
}

// ---------------------------------------------------------------------------------------------------------------
// [kinematics]
// ---------------------------------------------------------------------------------------------------------------

/// `[kinematics]`: the arm description the safety layer loads.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KinematicsSettings {
    /// The URDF; none: the project's asset compiled into the binary (`assets/piper_description.urdf`). A
    /// relative path is relative to the config file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub urdf_path: Option<PathBuf>,
    /// The TCP distance along the flange z, m (SPEC §1: 0.145; a model contract fixes it too).
    pub tcp_offset_m: f64,
}

impl Default for KinematicsSettings {
    fn default() -> Self {
        KinematicsSettings { urdf_path: None, tcp_offset_m: DEFAULT_TCP_OFFSET_M }
    }
}

impl KinematicsSettings {
    /// The safety crate's kinematics settings.
    pub fn kinematics_config(&self) -> KinematicsConfig {
        KinematicsConfig { tcp_offset_m: self.tcp_offset_m }
    }

    pub(crate) fn validate(&self, problems: &mut Problems) {
        need(
            problems,
            "kinematics.tcp_offset_m",
            self.tcp_offset_m,
            self.tcp_offset_m >= 0.0 && self.tcp_offset_m <= 0.5,
            "a distance along the flange z from 0 to 0.5 m (the PiPER gripper's is 0.145)",
        );
    }
}

// [teleop]

/// How the leaders reach the followers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TeleopTopology {
    /// Four buses: hvla reads the leaders and drives the followers through its safety layer.
    #[default]
    BusPerArm,
    /// Each leader shares its follower's bus and the firmware drives the follower: hvla only listens (and
    /// records); its limits, collision avoidance and stops do not apply.
    SharedBus,
}

/// `[teleop.left]` / `[teleop.right]`: a leader's joints in its follower's coordinates, q_f = sign·q_l + offset.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeleopArmMapping {
    /// +1 or −1 per joint (a mirrored leader flips some).
    pub sign: [f64; 6],
    /// Added after the sign, rad (a leader whose zero differs from its follower's).
    pub offset_rad: [f64; 6],
    /// The follower's stroke per metre of the leader handle's stroke (the leader's 0x47D already scales it).
    pub gripper_stroke_scale: f64,
}

impl Default for TeleopArmMapping {
    fn default() -> Self {
        TeleopArmMapping { sign: [1.0; 6], offset_rad: [0.0; 6], gripper_stroke_scale: 1.0 }
    }
}

/// `[teleop]` (SPEC section 6): when a leader may drive its follower.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TeleopConfig {
    pub topology: TeleopTopology,
    /// A follower engages only when |q_leader − q_follower|∞ is below this [teleop_engage_tol_rad], rad.
    pub engage_tol_rad: f64,
    /// `align` moves the follower to its leader at most this fast, rad/s.
    pub align_speed_rad_s: f64,
    /// A leader with no state for longer than this is stale: its follower stops and disengages [leader_stale_s].
    pub leader_stale_s: f64,
    /// A leader frame moving any joint more than this is a jump: stop and disengage [leader_jump_rad], rad.
    pub leader_jump_rad: f64,
    /// Cut-off of the low-pass on the leader's finite-difference velocity, Hz.
    pub velocity_filter_hz: f64,
    /// The leader's reference saturates this far inside the follower's hard limits, rad: more than the
    /// projection's `joint_margin_rad`, so a hand pushing past a limit stops the follower on Ruckig's own
    /// trajectory and the projection's band stays the backstop.
    pub limit_margin_rad: f64,
    /// After 0x191 "go home", "restore drag" is sent once both leaders are within this of q = 0, rad …
    pub home_tol_rad: f64,
    /// … or after this long, s.
    pub home_timeout_s: f64,
    pub left: TeleopArmMapping,
    pub right: TeleopArmMapping,
}

impl Default for TeleopConfig {
    fn default() -> Self {
        TeleopConfig {
            topology: TeleopTopology::BusPerArm,
            engage_tol_rad: 0.1,
            align_speed_rad_s: 0.3,
            leader_stale_s: 0.05,
            leader_jump_rad: 0.2,
            velocity_filter_hz: 10.0,
            limit_margin_rad: 0.1,
            home_tol_rad: 0.02,
            home_timeout_s: 15.0,
            left: TeleopArmMapping::default(),
            right: TeleopArmMapping::default(),
        }
    }
}

impl TeleopConfig {
    pub(crate) fn validate(&self, problems: &mut Problems) {
        need(
            problems,
            "teleop.engage_tol_rad",
            self.engage_tol_rad,
            self.engage_tol_rad > 0.0 && self.engage_tol_rad <= 0.3,
            "more than 0 and at most 0.3 rad (SPEC: 0.1; a larger step at engage is a jump the follower must make)",
        );
        need(
            problems,
            "teleop.align_speed_rad_s",
            self.align_speed_rad_s,
            self.align_speed_rad_s > 0.0 && self.align_speed_rad_s <= 0.3,
            "more than 0 and at most 0.3 rad/s (SPEC's align speed)",
        );
        need(
            problems,
            "teleop.leader_stale_s",
            self.leader_stale_s,
            self.leader_stale_s >= 0.01 && self.leader_stale_s <= 0.5,
            "0.01 to 0.5 s (SPEC: 0.05; a leader emits at 200 Hz)",
        );
        need(
            problems,
            "teleop.leader_jump_rad",
            self.leader_jump_rad,
            self.leader_jump_rad > 0.0 && self.leader_jump_rad <= 0.5,
            "more than 0 and at most 0.5 rad per frame (SPEC: 0.2)",
        );
        need(
            problems,
            "teleop.velocity_filter_hz",
            self.velocity_filter_hz,
            self.velocity_filter_hz > 0.0 && self.velocity_filter_hz <= 100.0,
            "more than 0 and at most 100 Hz (half the leader's emission rate)",
        );
        need(
            problems,
            "teleop.limit_margin_rad",
            self.limit_margin_rad,
            self.limit_margin_rad >= 0.0 && self.limit_margin_rad <= 0.5,
            "0 to 0.5 rad (and at least projection.joint_margin_rad)",
        );
        need(problems, "teleop.home_tol_rad", self.home_tol_rad, self.home_tol_rad > 0.0, "more than 0 rad");
        need(problems, "teleop.home_timeout_s", self.home_timeout_s, self.home_timeout_s > 0.0, "more than 0 s");
        for (side, m) in [("left", &self.left), ("right", &self.right)] {
            for j in 0..6 {
                if m.sign[j] != 1.0 && m.sign[j] != -1.0 {
                    problems.push(ConfigKeyError::new(format!("teleop.{side}.sign[{j}]"), m.sign[j], "1 or -1"));
                }
                need(
                    problems,
                    &format!("teleop.{side}.offset_rad[{j}]"),
                    m.offset_rad[j],
                    m.offset_rad[j].abs() <= std::f64::consts::PI,
                    "-π to π rad",
                );
            }
            need(
                problems,
                &format!("teleop.{side}.gripper_stroke_scale"),
                m.gripper_stroke_scale,
                m.gripper_stroke_scale > 0.0 && m.gripper_stroke_scale <= 4.0,
                "more than 0 and at most 4",
            );
        }
    }

    /// The mapping of arm `i` (0 left, 1 right).
    pub fn mapping(&self, i: usize) -> TeleopArmMapping {
        if i == 0 { self.left } else { self.right }
    }
}

// [cameras]

/// Where the camera frames come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraBackend {
    /// hil_mock's renderer of the simulated workcell (in-process buses only).
    #[default]
    Synthetic,
    /// UVC cameras through V4L2 (a build with `--features camera-v4l`).
    V4l2,
}

/// `[cameras]`: the three cameras (SPEC §1: 640×480 at 30 fps). Device selectors as `drivers::camera::select`
/// takes them: `serial:SERIAL`, `port:PCI-PATH`, or a `/dev/v4l/...` path.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CamerasConfig {
    pub backend: CameraBackend,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cam_high: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cam_left_wrist: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cam_right_wrist: Option<String>,
    pub width_px: u32,
    pub height_px: u32,
    pub fps: u32,
    /// Exposure and white balance are locked after this many frames of auto (0: never locked).
    pub lock_after_frames: u32,
}

impl Default for CamerasConfig {
    fn default() -> Self {
        CamerasConfig {
            backend: CameraBackend::Synthetic,
            cam_high: None,
            cam_left_wrist: None,
            cam_right_wrist: None,
            width_px: 640,
            height_px: 480,
            fps: 30,
            lock_after_frames: 30,
        }
    }
}

impl CamerasConfig {
    /// The device selector configured for `camera`.
    pub fn device(&self, camera: hvla_drivers::camera::CameraName) -> Option<&str> {
        use hvla_drivers::camera::CameraName;
        match camera {
            CameraName::High => self.cam_high.as_deref(),
            CameraName::LeftWrist => self.cam_left_wrist.as_deref(),
            CameraName::RightWrist => self.cam_right_wrist.as_deref(),
        }
    }

    pub(crate) fn validate(&self, problems: &mut Problems) {
        if self.width_px == 0 || self.height_px == 0 || self.width_px > 4096 || self.height_px > 4096 {
            problems.push(ConfigKeyError::new(
                "cameras.width_px",
                format!("{}×{}", self.width_px, self.height_px),
                "1 to 4096 pixels each way (SPEC: 640×480)",
            ));
        }
        if !(1..=120).contains(&self.fps) {
            problems.push(ConfigKeyError::new("cameras.fps", self.fps, "1 to 120 (SPEC: 30)"));
        }
        for (key, device) in [
            ("cameras.cam_high", &self.cam_high),
            ("cameras.cam_left_wrist", &self.cam_left_wrist),
            ("cameras.cam_right_wrist", &self.cam_right_wrist),
        ] {
            if let Some(d) = device
                && let Err(e) = hvla_drivers::camera::select::DeviceSelector::parse(d)
            {
                problems.push(ConfigKeyError::new(key, format!("\"{d}\""), e));
            }
        }
    }
}
