//! `firmware_profile.toml`: what `hvla commission` settled on each arm, item by item, and what the daemon reads from it.
//!
//! One file for the pair, one table per arm (`[left]`, `[right]`); commissioning one arm rewrites only its
//! table. Every item has the same shape, so a reader sees at once what was measured and how far to trust it:
//!
//! ```toml
//! format = "hvla-firmware-profile-1"
//! [left]
//! firmware = "S-V1.8-6"
//! bus = "socketcan:can_left"
//! [left.joint_max_speed_unit]
//! value = 0.001            # the item's value, in the unit its name says (here rad/s per raw count)
//! verified = true          # false: inferred (plausibility, the sources' majority) or not measured; see `reason`
//! method = "factory_defaults"
//! [left.joint_max_speed_unit.evidence]
//! factory_raw = [3000.0, 3000.0, 3000.0, 3000.0, 3000.0, 3000.0]   # the numbers the decision rests on
//! ```
//!
//! Items: `joint_max_speed_unit` (rad/s per raw, 0x473/0x474), `motor_max_accel_unit` (rad/s² per raw, 0x47C),
//! `feedback_rates` (Hz per group), `leader_emit_hz`, `move_j_lag` (the J6 step response, s),
//! `zero_variant` (`urdf_original` | `shifted2_deg`), `joint_minus_motor_rad` (0x2A5–0x2A7 − 0x251–0x256 per
//! joint), `link_feedback_on_code` (the 0x477 byte-2 value that switches 0x481–0x486 on) and `camera_latency_s`.
//! The supervisor's [`CommissioningProfile`] is the `joint_minus_motor_rad` value; the codec's units are
//! [`ArmProfile::codec_profile`].

use std::collections::BTreeMap;
use std::path::Path;

use hvla_drivers::protocol::{FirmwareProfile, FirmwareVersion};
use hvla_safety::kinematics::ZeroVariant;
use hvla_safety::supervisor::CommissioningProfile;
use serde::{Deserialize, Serialize};

/// The `format` line every file starts with; a file of another format is refused by name.
pub const FORMAT: &str = "hvla-firmware-profile-1";

/// How an item's value was obtained.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Factory limits restored (0x477 byte 1 = 0x02), read back and compared with the documented defaults.
    FactoryDefaults,
    /// A known value written (0x475) and read back (0x47C).
    WriteAndReadBack,
    /// Only the current replies, judged by which unit makes them plausible.
    Plausibility,
    /// Measured from the arm's feedback.
    Measured,
    /// FK of the flange at the measured joints against the arm's own end pose (0x2A2–0x2A4).
    FkVsEndPose,
    /// Switched with 0x477 byte 2 and watched on the bus.
    SwitchAndWatch,
    /// Not measured: the value is the protocol sources' majority.
    SourcesMajority,
    /// Not measured and no value.
    NotMeasured,
}

/// One commissioned item: its value, whether it was verified on this arm, how, why not, and the numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Item<T> {
    /// Absent when the item has no value (not measured and no majority to fall back on).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub value: Option<T>,
    pub verified: bool,
    pub method: Method,
    /// Why the item is not verified (or what else a reader must know); empty when there is nothing to add.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub reason: String,
    /// The measured numbers the value rests on, by name (units in the names).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub evidence: BTreeMap<String, Vec<f64>>,
}

impl<T> Item<T> {
    /// A verified value.
    pub fn verified(value: T, method: Method) -> Item<T> {
        Item { value: Some(value), verified: true, method, reason: String::new(), evidence: BTreeMap::new() }
    }

    /// A value that could not be verified here, and why.
    pub fn unverified(value: Option<T>, method: Method, reason: impl Into<String>) -> Item<T> {
        Item { value, verified: false, method, reason: reason.into(), evidence: BTreeMap::new() }
    }

    /// Adds one evidence entry.
    pub fn with(mut self, key: &str, values: impl IntoIterator<Item = f64>) -> Item<T> {
        self.evidence.insert(key.to_string(), values.into_iter().collect());
        self
    }
}

/// The feedback rates measured, Hz (the protocol's working assumption: 200 / 200 / 40).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FeedbackRates {
    /// 0x2A1–0x2A8 (status, end pose, joints, gripper), the slowest of the eight.
    pub arm_hz: f64,
    /// 0x251–0x256 (motor high-speed feedback), the slowest of the six.
    pub motor_high_speed_hz: f64,
    /// 0x261–0x266 (driver low-speed feedback), the slowest of the six.
    pub motor_low_speed_hz: f64,
}

/// The MOVE J response to a 0.05 rad step of J6 at 10 % speed.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MoveJLag {
    /// The step, rad (signed).
    pub step_rad: f64,
    /// 0x151 speed, %.
    pub speed_pct: u8,
    /// From the first target frame to the first feedback change, s.
    pub dead_time_s: f64,
    /// From the first target frame until 63 % / 95 % of the step is covered, s.
    pub t63_s: f64,
    pub t95_s: f64,
    /// Time constant of the approach within 0.1–1.5 mrad of the target, s: the position loop's lag where that
    /// approach is exponential (slower loops); with a fast loop the acceleration limit shapes it instead.
    pub tail_time_constant_s: f64,
    /// Largest excursion past the target, rad.
    pub overshoot_rad: f64,
}

/// Everything commissioned on one arm.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmProfile {
    /// The software version it reported (0x4AF).
    pub firmware: String,
    /// The bus it was reached on.
    pub bus: String,
    pub joint_max_speed_unit: Item<f64>,
    pub motor_max_accel_unit: Item<f64>,
    pub feedback_rates: Item<FeedbackRates>,
    pub leader_emit_hz: Item<f64>,
    pub move_j_lag: Item<MoveJLag>,
    pub zero_variant: Item<ZeroVariant>,
    pub joint_minus_motor_rad: Item<[f64; 6]>,
    pub link_feedback_on_code: Item<u8>,
    pub camera_latency_s: Item<f64>,
}

impl ArmProfile {
    /// What the supervisor reads: the joint-angle vs motor-position offsets, when they were measured.
    pub fn commissioning_profile(&self) -> Option<CommissioningProfile> {
        self.joint_minus_motor_rad.value.map(|joint_minus_motor_rad| CommissioningProfile { joint_minus_motor_rad })
    }

    /// The codec's units for this arm (the SDK's where an item has no value), with the MIT layout of `version`.
    pub fn codec_profile(&self, version: FirmwareVersion) -> FirmwareProfile {
        let sdk = FirmwareProfile::for_version(version);
        FirmwareProfile {
            joint_max_speed_rad_s_per_raw: self.joint_max_speed_unit.value.unwrap_or(sdk.joint_max_speed_rad_s_per_raw),
            motor_max_accel_rad_s2_per_raw: self
                .motor_max_accel_unit
                .value
                .unwrap_or(sdk.motor_max_accel_rad_s2_per_raw),
            ..sdk
        }
    }

    fn validate(&self, side: &str) -> Result<(), String> {
        let bad = |key: &str, v: f64| {
            format!(
                "{side}.{key} = {v} is not allowed: expected a finite number; re-run `hvla commission --arm {side}`"
            )
        };
        if let Some(o) = self.joint_minus_motor_rad.value {
            for v in o {
                if !v.is_finite() {
                    return Err(bad("joint_minus_motor_rad.value", v));
                }
            }
        }
        for (key, unit) in [
            ("joint_max_speed_unit.value", self.joint_max_speed_unit.value),
            ("motor_max_accel_unit.value", self.motor_max_accel_unit.value),
        ] {
            if let Some(u) = unit
                && !(u.is_finite() && u > 0.0)
            {
                return Err(bad(key, u));
            }
        }
        self.firmware
            .parse::<FirmwareVersion>()
            .map_err(|e| format!("{side}.firmware: {e}; re-run `hvla commission --arm {side}`"))?;
        Ok(())
    }
}

/// The whole file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FirmwareProfileFile {
    pub format: String,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub left: Option<ArmProfile>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub right: Option<ArmProfile>,
}

impl Default for FirmwareProfileFile {
    fn default() -> Self {
        FirmwareProfileFile { format: FORMAT.to_string(), left: None, right: None }
    }
}

impl FirmwareProfileFile {
    /// Parses and checks a file's text.
    pub fn parse(text: &str) -> Result<FirmwareProfileFile, String> {
        let file: FirmwareProfileFile = toml::from_str(text).map_err(|e| e.to_string())?;
        if file.format != FORMAT {
            return Err(format!(
                "format = \"{}\" is not allowed: expected \"{FORMAT}\" (written by another hvla version; re-run \
                 `hvla commission`)",
                file.format
            ));
        }
        for (side, arm) in [("left", &file.left), ("right", &file.right)] {
            if let Some(a) = arm {
                a.validate(side)?;
            }
        }
        Ok(file)
    }

    /// Reads and checks the file at `path`.
    pub fn load(path: &Path) -> Result<FirmwareProfileFile, String> {
        let text = std::fs::read_to_string(path).map_err(|e| {
            format!(
                "cannot read {}: {e}; `hvla commission --arm left --out {}` writes it",
                path.display(),
                path.display()
            )
        })?;
        FirmwareProfileFile::parse(&text).map_err(|e| format!("{}: {e}", path.display()))
    }

    /// The TOML text (with a header comment saying what wrote it).
    pub fn to_toml(&self) -> Result<String, String> {
        let body = toml::to_string(self).map_err(|e| format!("cannot write the firmware profile as TOML: {e}"))?;
        Ok(format!(
            "# Written by `hvla commission`: per arm, each item's value, whether it was verified on this arm, how, and\n\
             # the numbers it rests on. `firmware_profile = \"<this file>\"` in the daemon config makes the supervisor\n\
             # use the joint-angle vs motor-position offsets.\n{body}"
        ))
    }

    /// The arm's table.
    pub fn arm(&self, side: &str) -> Option<&ArmProfile> {
        match side {
            "left" => self.left.as_ref(),
            "right" => self.right.as_ref(),
            _ => None,
        }
    }

    /// Replaces one arm's table (`side` is `left` or `right`).
    pub fn set_arm(&mut self, side: &str, profile: ArmProfile) {
        if side == "right" {
            self.right = Some(profile);
        } else {
            self.left = Some(profile);
        }
    }

    /// Writes the file atomically (a temporary file beside it, then renamed), keeping the other arm's table of
    /// an existing file.
    pub fn write_merged(path: &Path, side: &str, profile: ArmProfile) -> Result<FirmwareProfileFile, String> {
        let mut file = if path.exists() { FirmwareProfileFile::load(path)? } else { FirmwareProfileFile::default() };
        file.set_arm(side, profile);
        let text = file.to_toml()?;
        let tmp = path.with_extension("toml.tmp");
        std::fs::write(&tmp, &text).map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
        std::fs::rename(&tmp, path)
            .map_err(|e| format!("cannot rename {} to {}: {e}", tmp.display(), path.display()))?;
        // What was written must load back, or the daemon would refuse it later.
        FirmwareProfileFile::load(path)
    }
}
