//! The scenario file (SPEC section 9): TOML with `seed`, `duration_s`, `[world]`, `[policy]`, `[[fault]]`,
//! `[[operator]]`, and our `[expect]` — the written expectation the scenario library is checked against.
//!
//! Every table refuses unknown keys, so a typo is an error naming the key and its line (toml's message), not a
//! silently ignored line. Cross-field checks (times inside the run, chunk shapes that are not meant to be wrong,
//! operator command names) name the entry and the key too.

use std::path::{Path, PathBuf};

use hvla_hil_mock::faults::{FaultSchedule, FaultSpec};
use hvla_safety::supervisor::OperatorCommand;
use serde::Deserialize;

/// One scenario.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScenarioFile {
    /// Seeds the mock's random faults (frame drops, jitter).
    pub seed: u64,
    /// Simulated seconds to run (the run ends earlier when the daemon exits).
    pub duration_s: f64,
    /// One line on what the scenario is for (SAFETY.md's table).
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub world: WorldSection,
    #[serde(default)]
    pub policy: PolicySection,
    #[serde(default, rename = "fault")]
    pub faults: Vec<FaultSpec>,
    #[serde(default, rename = "operator")]
    pub operator: Vec<OperatorEntry>,
    /// What the run must show; `hvla scenario` reports, the library's test compares.
    #[serde(default)]
    pub expect: Option<Expectation>,
}

/// `[world]`: the daemon config (path, relative to the scenario file; default the compiled-in simulated workcell)
/// and the arms' initial joint angles.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldSection {
    pub config: Option<PathBuf>,
    /// Or the config inline, merged over the compiled-in default: `[world.inline.executor]` `speed_scale = 0.5`.
    #[serde(default)]
    pub inline: Option<toml::Table>,
    #[serde(default)]
    pub initial: Option<InitialPose>,
}

/// `[world.initial]`, firmware coordinates, rad.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialPose {
    pub left_q_rad: [f64; 6],
    pub right_q_rad: [f64; 6],
}

/// `[policy]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySection {
    /// `demo` (the scripted demo backend, answering every trigger after `latency_s`), `chunks` (the list below,
    /// triggers unanswered), or `none` (no policy: the arms hold).
    #[serde(default = "default_kind")]
    pub kind: PolicyKind,
    /// Simulated trigger → hand-off time of the demo backend, s.
    #[serde(default = "default_latency_s")]
    pub latency_s: f64,
    /// Enable at t = 0 and start the policy once Holding (as `hvla run` does); `false` leaves it to `[[operator]]`.
    #[serde(default = "yes")]
    pub autostart: bool,
    #[serde(default)]
    pub chunks: Vec<ScriptedChunk>,
}

impl Default for PolicySection {
    fn default() -> Self {
        PolicySection { kind: default_kind(), latency_s: default_latency_s(), autostart: true, chunks: Vec::new() }
    }
}

fn default_kind() -> PolicyKind {
    PolicyKind::Demo
}
fn default_latency_s() -> f64 {
    0.1
}
fn yes() -> bool {
    true
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    Demo,
    Chunks,
    None,
    /// No policy: the world's leaders drive the followers (`hvla teleop`), scripted by `[world.inline.mock]`'s
    /// `left_leader` / `right_leader`.
    Teleop,
}

/// One scripted chunk: observed at `t_obs_s`, handed to the runner's preparation step at `arrive_s`, so late,
/// early, future, stale and overlapping chunks are a matter of the two times.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScriptedChunk {
    pub t_obs_s: f64,
    pub arrive_s: f64,
    /// `cam_delta` (rows are camera-frame deltas with absolute grippers) or `joint_abs` (rows are
    /// `[q_left(6), g_left, q_right(6), g_right]`).
    #[serde(default = "default_space")]
    pub action_space: String,
    #[serde(default)]
    pub key_action: Option<Vec<f64>>,
    /// The rows. Exactly one row means "this row at every one of the 16 steps"; any other count is taken as it
    /// is (so a mis-shaped chunk stays mis-shaped and is rejected like a model's).
    pub deltas: Vec<Vec<f64>>,
    /// Default: the config's `policy.action_hz`.
    #[serde(default)]
    pub action_hz: Option<f64>,
}

fn default_space() -> String {
    "cam_delta".to_string()
}

/// `[[operator]]`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OperatorEntry {
    pub t_s: f64,
    /// start, stop, estop, reset, confirm, park, speed:<x>, signal:SIGINT, signal:SIGTERM.
    pub command: String,
}

/// What an operator entry does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum OperatorAction {
    Command(OperatorCommand),
    Speed(f64),
    /// `align`, `engage`, `disengage` (both arms), or with `:left` / `:right`.
    Teleop(crate::teleop::TeleopCommand, Option<usize>),
    /// `home_leaders`: 0x191 to both leaders.
    HomeLeaders,
}

impl OperatorEntry {
    pub fn action(&self) -> Result<OperatorAction, String> {
        let c = self.command.trim();
        if let Some(x) = c.strip_prefix("speed:") {
            return match x.parse::<f64>() {
                Ok(s) if (0.1..=1.0).contains(&s) => Ok(OperatorAction::Speed(s)),
                _ => Err(format!("speed:{x} is not allowed: expected speed:<0.1 to 1.0>")),
            };
        }
        if c == "home_leaders" {
            return Ok(OperatorAction::HomeLeaders);
        }
        let (name, arm) = match c.split_once(':') {
            Some((n, "left")) => (n, Some(0)),
            Some((n, "right")) => (n, Some(1)),
            _ => (c, None),
        };
        let teleop = match name {
            "align" => Some(crate::teleop::TeleopCommand::Align),
            "engage" => Some(crate::teleop::TeleopCommand::Engage),
            "disengage" => Some(crate::teleop::TeleopCommand::Disengage),
            _ => None,
        };
        if let Some(t) = teleop {
            return Ok(OperatorAction::Teleop(t, arm));
        }
        let cmd = match c {
            "start" => OperatorCommand::Start,
            "stop" => OperatorCommand::Stop,
            "estop" => OperatorCommand::Estop,
            "reset" => OperatorCommand::Reset,
            "confirm" => OperatorCommand::Confirm,
            "park" => OperatorCommand::Park,
            "signal:SIGINT" | "signal:SIGTERM" => OperatorCommand::Signal,
            other => {
                return Err(format!(
                    "{other:?} is not allowed: expected start, stop, estop, reset, confirm, park, speed:<x>, \
                     signal:SIGINT, signal:SIGTERM, or for teleop align, engage, disengage (each also :left or \
                     :right) and home_leaders"
                ));
            }
        };
        Ok(OperatorAction::Command(cmd))
    }
}

/// `[expect]`: the written expectation of a library scenario.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Expectation {
    /// The state the run ends in.
    pub final_state: String,
    /// Events that must appear (`reason`, and `action` / `arm` when given), in any order.
    #[serde(default)]
    pub events: Vec<ExpectedEvent>,
    /// Reasons that must not appear.
    #[serde(default)]
    pub absent: Vec<String>,
    /// 0 joint-limit violations, 0 collisions, 0 non-finite commands, and the commanded and measured minimum
    /// distances per class ≥ d_safe − the test tolerance. `false` only where the expectation says why
    /// (`why_not`).
    #[serde(default = "yes")]
    pub safe: bool,
    /// The measured distances too (`false` where physics moves the arm without a command: a dropped driver or
    /// an e-stop sags it).
    #[serde(default = "yes")]
    pub measured_distances: bool,
    /// The jerk of every command ≤ the limit outside counted relaxed ticks.
    #[serde(default = "yes")]
    pub jerk_within_limit: bool,
    /// Every stop latency ≤ one tick and every decel latency within its formula.
    #[serde(default = "yes")]
    pub stop_latencies: bool,
    /// Minimum and maximum of `chunks_received` / `chunks_rejected` / `starved_ticks`.
    #[serde(default)]
    pub chunks_received_min: Option<u64>,
    #[serde(default)]
    pub chunks_rejected_min: Option<u64>,
    #[serde(default)]
    pub chunks_rejected_max: Option<u64>,
    #[serde(default)]
    pub starved_ticks_min: Option<u64>,
    #[serde(default)]
    pub projected_ticks_min: Option<u64>,
    /// Teleop: arms that must have engaged at least once.
    #[serde(default)]
    pub teleop_engaged: Vec<String>,
    /// Teleop: no arm engages before this time, s (a large leader–follower offset waits).
    #[serde(default)]
    pub teleop_first_engaged_after_s: Option<f64>,
    /// Teleop: the commanded joint speed while aligning stays at or below this (with 1 % for sampling), rad/s.
    #[serde(default)]
    pub teleop_align_speed_max_rad_s: Option<f64>,
    /// Teleop: each arm's state at the end, `[left, right]` (`engaged`, `disengaged`, `waiting`, …).
    #[serde(default)]
    pub teleop_final_states: Option<[String; 2]>,
    /// Why an assert above is off (physics: an e-stop sags the arm; bus-off sends nothing).
    #[serde(default)]
    pub why_not: String,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExpectedEvent {
    pub reason: String,
    #[serde(default)]
    pub action: Option<String>,
    #[serde(default)]
    pub arm: Option<String>,
}

/// A scenario file that cannot be run, naming the key.
#[derive(Debug, Clone, PartialEq)]
pub struct ScenarioError(pub String);

impl std::fmt::Display for ScenarioError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ScenarioError {}

impl ScenarioFile {
    /// The daemon config the scenario runs with: `world.config` (relative to `base_dir`), `world.inline` over the
    /// compiled-in default, or the default.
    pub fn config(&self, base_dir: &Path) -> Result<crate::config::Config, ScenarioError> {
        let config = match (&self.world.config, &self.world.inline) {
            (Some(p), _) => crate::config::Config::load(&base_dir.join(p)),
            (None, Some(t)) => crate::config::Config::default_in_process_with(t),
            (None, None) => Ok(crate::config::Config::default_in_process()),
        };
        config.map_err(|e| ScenarioError(format!("[world]: {e}")))
    }

    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<ScenarioFile, ScenarioError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| ScenarioError(format!("cannot read the scenario {}: {e}", path.display())))?;
        let file = Self::parse(&text).map_err(|e| ScenarioError(format!("{}: {}", path.display(), e.0)))?;
        Ok(file)
    }

    /// Parses and checks a scenario's text.
    pub fn parse(text: &str) -> Result<ScenarioFile, ScenarioError> {
        let file: ScenarioFile = toml::from_str(text).map_err(|e| ScenarioError(e.to_string()))?;
        file.validate()?;
        Ok(file)
    }

    fn validate(&self) -> Result<(), ScenarioError> {
        let bad = |key: String, why: String| Err(ScenarioError(format!("{key} is not allowed: {why}")));
        if self.world.config.is_some() && self.world.inline.is_some() {
            return bad("world.inline".into(), "give world.config (a file) or world.inline (tables), not both".into());
        }
        if !(self.duration_s.is_finite() && self.duration_s > 0.0 && self.duration_s <= 600.0) {
            return bad(format!("duration_s = {}", self.duration_s), "expected 0 < duration_s ≤ 600".into());
        }
        if !(self.policy.latency_s.is_finite() && (0.0..=10.0).contains(&self.policy.latency_s)) {
            return bad(format!("policy.latency_s = {}", self.policy.latency_s), "expected 0 to 10 s".into());
        }
        if self.policy.kind != PolicyKind::Chunks && !self.policy.chunks.is_empty() {
            return bad(
                "policy.chunks".into(),
                "chunks are only played with policy.kind = \"chunks\" (the demo writes its own)".into(),
            );
        }
        for (i, c) in self.policy.chunks.iter().enumerate() {
            let at = |k: &str| format!("policy.chunks[{i}].{k}");
            for (k, v) in [("t_obs_s", c.t_obs_s), ("arrive_s", c.arrive_s)] {
                if !v.is_finite() || v < 0.0 {
                    return bad(format!("{} = {v}", at(k)), "expected a time ≥ 0 s".into());
                }
            }
            if c.action_space != "cam_delta" && c.action_space != "joint_abs" {
                return bad(
                    format!("{} = {:?}", at("action_space"), c.action_space),
                    "expected cam_delta or joint_abs".into(),
                );
            }
            if c.deltas.is_empty() {
                return bad(at("deltas"), "expected at least one row".into());
            }
        }
        for (i, o) in self.operator.iter().enumerate() {
            if !o.t_s.is_finite() || o.t_s < 0.0 {
                return bad(format!("operator[{i}].t_s = {}", o.t_s), "expected a time ≥ 0 s".into());
            }
            if let Err(e) = o.action() {
                return bad(format!("operator[{i}].command"), e);
            }
        }
        FaultSchedule::new(self.faults.clone()).map_err(|e| ScenarioError(e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MIN: &str = "seed = 1\nduration_s = 2.0\n";

    #[test]
    fn a_minimal_file_gets_the_defaults() {
        let f = ScenarioFile::parse(MIN).unwrap();
        assert_eq!((f.policy.kind, f.policy.autostart, f.policy.latency_s), (PolicyKind::Demo, true, 0.1));
        assert!(f.faults.is_empty() && f.operator.is_empty() && f.expect.is_none());
    }

    #[test]
    fn an_inline_world_config_merges_over_the_default_and_names_a_bad_key() {
        let ok = ScenarioFile::parse(&format!("{MIN}[world.inline.executor]\nspeed_scale = 0.5\n")).unwrap();
        let config = ok.config(Path::new(".")).unwrap();
        assert_eq!(config.executor.speed_scale, 0.5);
        assert_eq!(config.control.tick_hz, 200, "every other key keeps its default");
        let bad = ScenarioFile::parse(&format!("{MIN}[world.inline.executor]\nwobble = 1\n")).unwrap();
        let e = bad.config(Path::new(".")).unwrap_err();
        assert!(e.0.contains("wobble"), "{e}");
        let both = format!("{MIN}[world]\nconfig = \"x.toml\"\n[world.inline.executor]\nspeed_scale = 0.5\n");
        assert!(ScenarioFile::parse(&both).unwrap_err().0.contains("world.inline"));
    }

    #[test]
    fn every_bad_key_is_named() {
        let cases = [
            ("seed = 1\nduration_s = 2.0\nwobble = 3\n", "wobble"),
            ("seed = 1\nduration_s = -1.0\n", "duration_s = -1"),
            ("seed = 1\nduration_s = 2.0\n[policy]\nlatency = 0.1\n", "latency"),
            ("seed = 1\nduration_s = 2.0\n[policy]\nkind = \"oracle\"\n", "oracle"),
            ("seed = 1\nduration_s = 2.0\n[[operator]]\nt_s = 1.0\ncommand = \"jump\"\n", "operator[0].command"),
            ("seed = 1\nduration_s = 2.0\n[[operator]]\nt_s = 1.0\ncommand = \"speed:3\"\n", "speed:3"),
            ("seed = 1\nduration_s = 2.0\n[[fault]]\nt_s = 1.0\nkind = \"motor_disable\"\narm = \"left\"\n", "joint"),
            ("seed = 1\nduration_s = 2.0\n[[fault]]\nt_s = 1.0\nkind = \"meteor\"\n", "meteor"),
            (
                "seed = 1\nduration_s = 2.0\n[policy]\nkind = \"chunks\"\n[[policy.chunks]]\nt_obs_s = 1.0\n\
                 arrive_s = 1.1\naction_space = \"joint_rel\"\ndeltas = [[0.0]]\n",
                "policy.chunks[0].action_space",
            ),
            ("seed = 1\nduration_s = 2.0\n[expect]\nfinal_state = \"Disabled\"\nsafe_ish = true\n", "safe_ish"),
        ];
        for (text, key) in cases {
            let e = ScenarioFile::parse(text).expect_err(text);
            assert!(e.0.contains(key), "{key:?} not named in {:?}", e.0);
        }
    }
}
