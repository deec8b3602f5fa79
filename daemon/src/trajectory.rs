//! Jerk-limited joint trajectories for the control thread: rsruckig per arm (SPEC section 5 "Per tick" step 1).

use serde::{Deserialize, Serialize};

use crate::config::ConfigKeyError;

/// `[ruckig]`: the limits Ruckig gets per joint (the projection's rows use the same values), SPEC defaults.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RuckigConfig {
    /// Velocity limit, rad/s (SPEC 1.5; hardware max 3).
    pub velocity_rad_s: f64,
    /// Acceleration limit a_max, rad/s² (SPEC 4; max 5).
    pub accel_rad_s2: f64,
    /// Jerk limit j_max, rad/s³ (SPEC 50).
    pub jerk_rad_s3: f64,
    /// The motors' velocity maximum, rad/s.
    pub hardware_velocity_max_rad_s: f64,
    /// The motors' acceleration maximum, rad/s².
    pub hardware_accel_max_rad_s2: f64,
    /// Protective stop deceleration [stop_accel_rad_s2]; `None` = a_max.
    pub stop_accel_rad_s2: Option<f64>,
    /// Protective stop jerk [stop_jerk_rad_s3]; `None` = 2·j_max.
    pub stop_jerk_rad_s3: Option<f64>,
}

impl Default for RuckigConfig {
    fn default() -> Self {
        RuckigConfig {
            velocity_rad_s: 1.5,
            accel_rad_s2: 4.0,
            jerk_rad_s3: 50.0,
            hardware_velocity_max_rad_s: 3.0,
            hardware_accel_max_rad_s2: 5.0,
            stop_accel_rad_s2: None,
            stop_jerk_rad_s3: None,
        }
    }
}

impl RuckigConfig {
    /// The protective stop's deceleration, rad/s².
    pub fn stop_accel(&self) -> f64 {
        self.stop_accel_rad_s2.unwrap_or(self.accel_rad_s2)
    }

    /// The protective stop's jerk, rad/s³.
    pub fn stop_jerk(&self) -> f64 {
        self.stop_jerk_rad_s3.unwrap_or(2.0 * self.jerk_rad_s3)
    }

    /// Checks every value; the error names the key (under `ruckig.`), the value and what is allowed.
    pub fn validate(&self) -> Result<(), ConfigKeyError> {
        let checks = [
            ("ruckig.hardware_velocity_max_rad_s", self.hardware_velocity_max_rad_s, f64::MAX),
            ("ruckig.hardware_accel_max_rad_s2", self.hardware_accel_max_rad_s2, f64::MAX),
            ("ruckig.velocity_rad_s", self.velocity_rad_s, self.hardware_velocity_max_rad_s),
            ("ruckig.accel_rad_s2", self.accel_rad_s2, self.hardware_accel_max_rad_s2),
            ("ruckig.jerk_rad_s3", self.jerk_rad_s3, f64::MAX),
            ("ruckig.stop_accel_rad_s2", self.stop_accel(), self.hardware_accel_max_rad_s2),
            ("ruckig.stop_jerk_rad_s3", self.stop_jerk(), f64::MAX),
        ];
        for (key, value, max) in checks {
            if !(value.is_finite() && value > 0.0 && value <= max) {
                let allowed =
                    if max == f64::MAX { "a finite number > 0".to_owned() } else { format!("> 0 and ≤ {max}") };
                return Err(ConfigKeyError::new(key, value, allowed));
            }
        }
        Ok(())
    }
}
