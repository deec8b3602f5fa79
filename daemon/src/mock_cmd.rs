//! `hvla mock [--listen ADDR] [CONFIG]`: the simulated arms (hil_mock) on the wall clock, served over socketcand.
//!
//! The world (two followers, two leaders, one bus each) steps on its own thread at `--step-hz`
//! (1 kHz) on CLOCK_MONOTONIC; `hil_mock::socketcand_server` serves its buses under the SocketCAN
//! interface names `can_left`, `can_right`, `can_left_ld`, `can_right_ld` (SPEC section 1), so the
//! official SDK, python-can, `hvla can dump` and hvla's configs (`socketcand://127.0.0.1:29536/can_left`)
//! reach it unchanged. stdout gets exactly one line, `listening on ADDR` (the bound address: with
//! port 0 the port the system chose), flushed at once so a script can read it; everything else goes
//! to stderr. Ctrl-C or SIGTERM (or `--duration-s`) ends it with exit 0.
//!
//! Loopback only unless `--allow-remote`: socketcand has no authentication, and the mock answers
//! exactly like real arms, so a mock reachable from the lab network could be driven by anyone
//! there, or mistaken for the robot by a daemon on another machine.
//!
//! CONFIG (optional) is a small TOML file, unknown keys are errors:
//!
//! ```toml
//! seed = 7                      # fault-injection random stream (default 0)
//! firmware = "S-V1.8-6"         # the version both followers report (0x4AF); default S-V1.8-6
//! [left]
//! initial_q_rad = [0.0, 0.5, -0.5, 0.0, 0.0, 0.0]   # firmware coordinates, within the firmware limits
//! [right]
//! initial_q_rad = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
//! [right.variant]               # optional: how this unit answers the protocol's VERIFY items (hil_mock's
//! speed_rad_s_per_raw = 0.01    # FirmwareVariant; for `hvla commission`): units, end_pose_zero = "old"|"new",
//! track_lag_s = 0.05            # end_pose_joint_bias_rad, joint_minus_motor_rad, link_feedback_on_code, rates
//! ```

use std::io::Write;
use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use clap::Args;
use hvla_drivers::protocol::FirmwareVersion;
use hvla_drivers::time::{Clock, MonotonicClock};
use hvla_hil_mock::faults::FaultSchedule;
use hvla_hil_mock::firmware::{FollowerConfig, PIPER_LIMITS_RAD};
use hvla_hil_mock::leader::{LeaderConfig, LeaderScript};
use hvla_hil_mock::socketcand_server::{CHANNELS, MockServer, ServerOptions};
use hvla_hil_mock::world::{World, WorldConfig};
use serde::Deserialize;

#[derive(Debug, Args)]
pub struct MockArgs {
    /// Address to serve socketcand on; port 0 picks a free port (printed on stdout).
    #[arg(long, value_name = "ADDR", default_value = "127.0.0.1:29536")]
    pub listen: SocketAddr,
    /// Allow a --listen address other than loopback (socketcand has no authentication: anyone who
    /// reaches the port can drive the simulated arms, and the mock answers like real ones).
    #[arg(long)]
    pub allow_remote: bool,
    /// World steps per second on the wall clock (feedback rates do not depend on it above 200).
    #[arg(long, value_name = "HZ", default_value_t = 1000.0, value_parser = step_hz)]
    pub step_hz: f64,
    /// Stop after this many seconds (default: until Ctrl-C or SIGTERM).
    #[arg(long, value_name = "S", value_parser = positive_seconds)]
    pub duration_s: Option<f64>,
    /// Optional TOML file, unknown keys are errors: `seed = 7`, `firmware = "S-V1.8-6"`, and
    /// `initial_q_rad = [6 angles, rad]` under `[left]` and `[right]`. Without it: hil_mock's defaults.
    #[arg(value_name = "CONFIG")]
    pub config: Option<PathBuf>,
}

fn positive_seconds(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(s) if s.is_finite() && s > 0.0 => Ok(s),
        _ => Err(format!("`{text}` is not a positive number of seconds")),
    }
}

fn step_hz(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(hz) if hz.is_finite() && (200.0..=10_000.0).contains(&hz) => Ok(hz),
        _ => Err(format!(
            "`{text}` is not a step rate of 200–10000 Hz (the feedback runs at 200 Hz; stepping slower would bunch it up)"
        )),
    }
}

/// The `hvla mock` config file.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MockConfig {
    #[serde(default)]
    pub seed: u64,
    /// The firmware version string both followers report, e.g. `S-V1.8-6`.
    pub firmware: Option<String>,
    #[serde(default)]
    pub left: ArmConfig,
    #[serde(default)]
    pub right: ArmConfig,
    /// The simulated left leader's script (default: held at the rest pose).
    pub left_leader: Option<MockLeaderConfig>,
    /// The simulated right leader's script.
    pub right_leader: Option<MockLeaderConfig>,
}

/// `[mock.left_leader]` / `[mock.right_leader]`: where the simulated person moves a leader. Exactly one of
/// `hold_q_rad`, the `sine_*` keys or `samples`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct MockLeaderConfig {
    /// Held still at these angles, rad.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hold_q_rad: Option<[f64; 6]>,
    /// Each joint swings around its centre with its amplitude, rad …
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sine_center_rad: Option<[f64; 6]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sine_amplitude_rad: Option<[f64; 6]>,
    /// … with this period, s (the handle opens and closes with it).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sine_period_s: Option<f64>,
    /// A recorded trajectory: rows `[t_s, q1, …, q6, stroke_m]`, t ascending, interpolated, held after the last.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub samples: Option<Vec<[f64; 8]>>,
    /// The handle's stroke when held, or its largest stroke in a sine, m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stroke_m: Option<f64>,
    /// [leader_emit_hz] (0 = a silent leader).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub emit_hz: Option<f64>,
}

impl MockLeaderConfig {
    /// hil_mock's leader settings, or what is wrong (`key` names the table).
    pub fn leader_config(&self, key: &str) -> Result<LeaderConfig, String> {
        let stroke_m = self.stroke_m.unwrap_or(0.0);
        if !(0.0..=0.1).contains(&stroke_m) {
            return Err(format!("{key}.stroke_m = {stroke_m} is not allowed: expected 0 to 0.1 m"));
        }
        let sine = self.sine_center_rad.is_some() || self.sine_amplitude_rad.is_some() || self.sine_period_s.is_some();
        let script = match (self.hold_q_rad, sine, &self.samples) {
            (Some(q_rad), false, None) => LeaderScript::Hold { q_rad, stroke_m },
            (None, true, None) => {
                let (Some(center_rad), Some(amplitude_rad), Some(period_s)) =
                    (self.sine_center_rad, self.sine_amplitude_rad, self.sine_period_s)
                else {
                    return Err(format!(
                        "{key}: a sine needs sine_center_rad, sine_amplitude_rad and sine_period_s together"
                    ));
                };
                if !(period_s.is_finite() && period_s > 0.0) {
                    return Err(format!("{key}.sine_period_s = {period_s} is not allowed: expected more than 0 s"));
                }
                LeaderScript::Sine { center_rad, amplitude_rad, period_s, stroke_max_m: stroke_m }
            }
            (None, false, Some(rows)) => {
                if rows.is_empty() {
                    return Err(format!("{key}.samples is empty: give at least one [t_s, q1..q6, stroke_m] row"));
                }
                for (i, w) in rows.windows(2).enumerate() {
                    if w[1][0] < w[0][0] || w[1][0].is_nan() {
                        return Err(format!("{key}.samples[{}]: t_s must not decrease", i + 1));
                    }
                }
                LeaderScript::Recorded {
                    samples: rows.iter().map(|r| (r[0], std::array::from_fn(|j| r[1 + j]), r[7])).collect(),
                }
            }
            (None, false, None) => LeaderScript::Hold { q_rad: [0.0; 6], stroke_m },
            _ => return Err(format!("{key}: give one of hold_q_rad, the sine_* keys or samples, not several")),
        };
        let emit_hz = self.emit_hz.unwrap_or(200.0);
        if !(emit_hz.is_finite() && (0.0..=1000.0).contains(&emit_hz)) {
            return Err(format!("{key}.emit_hz = {emit_hz} is not allowed: expected 0 (silent) to 1000 Hz"));
        }
        Ok(LeaderConfig { script, emit_hz, ..LeaderConfig::default() })
    }
}

/// One follower's settings in the `hvla mock` config.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// Initial joint angles, firmware coordinates, rad (default: the rest pose, all zero).
    pub initial_q_rad: Option<[f64; 6]>,
    /// `[left.variant]`: how this simulated unit answers the protocol's VERIFY items (default: hil_mock's).
    pub variant: Option<MockVariantConfig>,
}

/// `[left.variant]` / `[mock.left.variant]`: hil_mock's `FirmwareVariant` and MOVE J lag, every key optional
/// (`hvla commission` against a unit with other units, zero, offsets, polarity or rates).
#[derive(Debug, Clone, Default, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct MockVariantConfig {
    /// 0x473/0x474 max speed unit, rad/s per raw (0.001 piper_sdk, 0.01 pyAgxArm).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub speed_rad_s_per_raw: Option<f64>,
    /// 0x47C max acceleration unit, rad/s² per raw.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub accel_rad_s2_per_raw: Option<f64>,
    /// The end pose's J2/J3 zero: "old" (< S-V1.6-3) or "new"; default: the firmware string's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub end_pose_zero: Option<String>,
    /// Added to the joints before the end pose is computed (a zero fitting neither), rad.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub end_pose_joint_bias_rad: Option<[f64; 6]>,
    /// Joint angle − motor position per joint, rad.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joint_minus_motor_rad: Option<[f64; 6]>,
    /// The 0x477 byte-2 value that switches 0x481–0x486 on: 1 or 2.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub link_feedback_on_code: Option<u8>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub link_feedback_initially_on: Option<bool>,
    /// 0x2A1–0x2A8 / 0x251–0x256 and 0x261–0x266 rates, Hz.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub high_rate_hz: Option<f64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub low_rate_hz: Option<f64>,
    /// The MOVE J position loop's lag, s.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub track_lag_s: Option<f64>,
}

impl MockVariantConfig {
    /// Applies the keys to `c`, or names the first bad one (`key` is the table's name).
    pub fn apply(&self, key: &str, c: &mut FollowerConfig) -> Result<(), String> {
        let positive = |name: &str, v: Option<f64>, max: f64| match v {
            Some(x) if !(x.is_finite() && x > 0.0 && x <= max) => {
                Err(format!("{key}.{name} = {x} is not allowed: expected more than 0, at most {max}"))
            }
            _ => Ok(v),
        };
        let v = &mut c.variant;
        if let Some(u) = positive("speed_rad_s_per_raw", self.speed_rad_s_per_raw, 1.0)? {
            v.speed_rad_s_per_raw = u;
        }
        if let Some(u) = positive("accel_rad_s2_per_raw", self.accel_rad_s2_per_raw, 1.0)? {
            v.accel_rad_s2_per_raw = u;
        }
        if let Some(hz) = positive("high_rate_hz", self.high_rate_hz, 1000.0)? {
            v.high_rate_hz = hz;
        }
        if let Some(hz) = positive("low_rate_hz", self.low_rate_hz, 1000.0)? {
            v.low_rate_hz = hz;
        }
        if let Some(lag) = positive("track_lag_s", self.track_lag_s, 1.0)? {
            c.track_lag_s = lag;
        }
        v.end_pose_zero = match self.end_pose_zero.as_deref() {
            None => None,
            Some("old") => Some(hvla_hil_mock::dh::DhOffsets::Old),
            Some("new") => Some(hvla_hil_mock::dh::DhOffsets::New),
            Some(other) => {
                return Err(format!("{key}.end_pose_zero = \"{other}\" is not allowed: expected \"old\" or \"new\""));
            }
        };
        for (name, value, slot) in [
            ("end_pose_joint_bias_rad", self.end_pose_joint_bias_rad, &mut v.end_pose_joint_bias_rad),
            ("joint_minus_motor_rad", self.joint_minus_motor_rad, &mut v.joint_minus_motor_rad),
        ] {
            if let Some(a) = value {
                if let Some(x) = a.iter().find(|x| !(x.is_finite() && x.abs() <= 0.5)) {
                    return Err(format!("{key}.{name} contains {x}: expected six angles within ±0.5 rad"));
                }
                *slot = a;
            }
        }
        match self.link_feedback_on_code {
            None => {}
            Some(code @ (1 | 2)) => v.link_feedback_on_code = code,
            Some(other) => {
                return Err(format!("{key}.link_feedback_on_code = {other} is not allowed: expected 1 or 2"));
            }
        }
        if let Some(on) = self.link_feedback_initially_on {
            v.link_feedback_initially_on = on;
        }
        Ok(())
    }
}

impl MockConfig {
    /// Reads and checks the file at `path`.
    pub fn load(path: &Path) -> Result<MockConfig, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("cannot read {}: {e}", path.display()))?;
        MockConfig::parse(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// Parses and checks a config text.
    pub fn parse(text: &str) -> Result<MockConfig, String> {
        let config: MockConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        config.firmware_version()?;
        config.world_config()?;
        for (name, arm) in [("left", &config.left), ("right", &config.right)] {
            let Some(q) = arm.initial_q_rad else { continue };
            for (i, (&v, &(lo, hi))) in q.iter().zip(PIPER_LIMITS_RAD.iter()).enumerate() {
                // A start outside the limits would report status 0x04 at once and refuse every target.
                if !(v.is_finite() && v >= lo && v <= hi) {
                    return Err(format!(
                        "{name}.initial_q_rad[{i}] = {v} is outside joint {}'s firmware limits [{lo}, {hi}] rad",
                        i + 1
                    ));
                }
            }
        }
        Ok(config)
    }

    pub(crate) fn firmware_version(&self) -> Result<FirmwareVersion, String> {
        match &self.firmware {
            None => Ok(FollowerConfig::default().firmware),
            Some(text) => text.parse::<FirmwareVersion>().map_err(|e| format!("firmware: {e}")),
        }
    }

    /// The world these settings describe (everything not in the file at hil_mock's defaults).
    pub fn world_config(&self) -> Result<WorldConfig, String> {
        let firmware = self.firmware_version()?;
        let follower = |arm: &ArmConfig, key: &str| -> Result<FollowerConfig, String> {
            let mut c = FollowerConfig { firmware, ..FollowerConfig::default() };
            if let Some(q) = arm.initial_q_rad {
                c.initial_q_rad = q;
            }
            if let Some(v) = &arm.variant {
                v.apply(key, &mut c)?;
            }
            Ok(c)
        };
        let leader = |c: &Option<MockLeaderConfig>, key: &str| -> Result<LeaderConfig, String> {
            c.as_ref().map_or(Ok(LeaderConfig::default()), |c| c.leader_config(key))
        };
        Ok(WorldConfig {
            seed: self.seed,
            left: follower(&self.left, "left.variant")?,
            right: follower(&self.right, "right.variant")?,
            left_leader: Some(leader(&self.left_leader, "mock.left_leader")?),
            right_leader: Some(leader(&self.right_leader, "mock.right_leader")?),
            ..Default::default()
        })
    }
}

/// Why `--listen` is refused, if it is.
pub fn check_listen(addr: &SocketAddr, allow_remote: bool) -> Result<(), String> {
    if addr.ip().is_loopback() || allow_remote {
        return Ok(());
    }
    Err(format!(
        "refusing to listen on {addr}: it is not a loopback address. socketcand has no authentication, so anyone \
         who can reach {addr} could drive the simulated arms, and the mock answers exactly like real arms, so a \
         daemon on another machine pointed at this host would believe it talks to the robot. Use 127.0.0.1, or \
         pass --allow-remote if that is what you want"
    ))
}

/// Runs `hvla mock`.
pub fn run(args: &MockArgs) -> ExitCode {
    crate::logging::init("mock");
    let fail = |message: String| {
        tracing::error!("{message}");
        ExitCode::from(1)
    };
    if let Err(e) = check_listen(&args.listen, args.allow_remote) {
        return fail(e);
    }
    let config = match &args.config {
        Some(path) => match MockConfig::load(path) {
            Ok(c) => c,
            Err(e) => return fail(e),
        },
        None => MockConfig::default(),
    };
    let world_config = match config.world_config() {
        Ok(c) => c,
        Err(e) => return fail(e),
    };

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = stop.clone();
        // As in `hvla can dump`: the `ctrlc` crate with its `termination` feature, so SIGTERM ends the
        // mock as cleanly as Ctrl-C. The handler only sets a flag.
        if let Err(e) = ctrlc::set_handler(move || stop.store(true, Ordering::Release)) {
            tracing::warn!("Ctrl-C will not end the mock cleanly ({e})");
        }
    }
    let listener = match TcpListener::bind(args.listen) {
        Ok(l) => l,
        Err(e) => {
            return fail(format!(
                "cannot listen on {}: {e}; is another `hvla mock` or socketcand using the port? \
                 pick another with --listen 127.0.0.1:PORT (port 0 picks a free one)",
                args.listen
            ));
        }
    };
    let clock: Arc<dyn Clock> = Arc::new(MonotonicClock);
    let world = World::new(world_config, clock.clone(), FaultSchedule::default());
    let step = Duration::from_secs_f64(1.0 / args.step_hz);
    let server = match MockServer::start(world, clock, listener, step, ServerOptions::default()) {
        Ok(s) => s,
        Err(e) => return fail(e.to_string()),
    };
    let addr = server.local_addr();
    let mut stdout = std::io::stdout().lock();
    // A script waits for this line: it must be the first on stdout and reach the pipe now.
    if writeln!(stdout, "listening on {addr}").and_then(|()| stdout.flush()).is_err() {
        return fail("cannot write to stdout".into());
    }
    drop(stdout);
    let served: Vec<String> = server
        .server()
        .map(|s| s.channels())
        .unwrap_or_default()
        .into_iter()
        .map(|ch| {
            let bus = CHANNELS.iter().find(|(c, _)| *c == ch).map_or("?", |(_, b)| *b);
            format!("{ch} ({bus})")
        })
        .collect();
    tracing::info!(%addr, "serving {}", served.join(", "));
    tracing::info!(
        "hvla configs use socketcand://{addr}/can_left; python-can and the SDK use bustype \"socketcand\" \
         with CAN_CONFIG='{{\"host\": \"{}\", \"port\": {}}}'",
        addr.ip(),
        addr.port()
    );

    let started = Instant::now();
    let deadline = args.duration_s.map(|s| started + Duration::from_secs_f64(s));
    let mut world_died = false;
    while !stop.load(Ordering::Acquire) && deadline.is_none_or(|d| Instant::now() < d) {
        if !server.world_running() {
            // A panicked step: the buses would go quiet while clients stay connected. Say so and end.
            world_died = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let stats = server.server().map(|s| s.stats()).unwrap_or_default();
    server.shutdown();
    if world_died {
        return fail(format!(
            "the simulated world stopped stepping (its thread panicked; see above) after {:.1} s; {stats}",
            started.elapsed().as_secs_f64()
        ));
    }
    tracing::info!("stopped after {:.1} s; {stats}", started.elapsed().as_secs_f64());
    ExitCode::SUCCESS
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_sets_seed_firmware_and_initial_poses() {
        let c = MockConfig::parse(
            "seed = 7\nfirmware = \"S-V1.6-2\"\n[left]\ninitial_q_rad = [0.1, 0.5, -0.5, 0.0, 0.0, 0.0]\n",
        )
        .unwrap();
        let w = c.world_config().unwrap();
        assert_eq!(w.seed, 7);
        assert_eq!(w.left.firmware, "S-V1.6-2".parse::<FirmwareVersion>().unwrap());
        assert_eq!(w.right.firmware, "S-V1.6-2".parse::<FirmwareVersion>().unwrap());
        assert_eq!(w.left.initial_q_rad, [0.1, 0.5, -0.5, 0.0, 0.0, 0.0]);
        assert_eq!(w.right.initial_q_rad, [0.0; 6]);
        // No file: hil_mock's defaults.
        let w = MockConfig::default().world_config().unwrap();
        assert_eq!((w.seed, w.left.firmware), (0, FirmwareVersion::S_V1_8_6));
    }

    #[test]
    fn bad_configs_name_the_key() {
        for (text, needle) in [
            ("sed = 1", "unknown field `sed`"),
            ("[left]\ninitial_q = [0,0,0,0,0,0]", "unknown field `initial_q`"),
            ("firmware = \"1.8\"", "firmware: `1.8` is not a PiPER firmware version"),
            ("[right]\ninitial_q_rad = [0.0, -0.5, 0.0, 0.0, 0.0, 0.0]", "right.initial_q_rad[1] = -0.5"),
            ("[left]\ninitial_q_rad = [0.0, 0.0]", "expected an array of length 6"),
        ] {
            let e = MockConfig::parse(text).unwrap_err();
            assert!(e.contains(needle), "{text:?}: {e}");
        }
    }

    #[test]
    fn only_loopback_unless_allowed() {
        let local: SocketAddr = "127.0.0.1:29536".parse().unwrap();
        let v6: SocketAddr = "[::1]:0".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:29536".parse().unwrap();
        assert!(check_listen(&local, false).is_ok() && check_listen(&v6, false).is_ok());
        let e = check_listen(&any, false).unwrap_err();
        assert!(e.contains("not a loopback address") && e.contains("--allow-remote"), "{e}");
        assert!(check_listen(&any, true).is_ok());
    }
}
