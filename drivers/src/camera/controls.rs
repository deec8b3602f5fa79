//! Exposure and white balance: left to the camera, locked at what it chose, or set; as the V4L2 control writes that do it.
//!
//! For recording and for the policy the picture must not change its brightness or colour while
//! the scene does not (auto exposure "breathes" when an arm passes in front of a bright table). So
//! a camera can be **locked**: after [`ImageControls::lock_after_frames`] frames of auto exposure
//! (to converge; 30 = 1 s), the current values are read and written back as manual values. Reading
//! the manual control while auto is on returns the value auto chose on UVC cameras (uvcvideo reads
//! it from the device, the control is volatile under auto); the manual script
//! (`tools/camera_check.sh`) prints both so that a camera where this does not hold is seen.
//!
//! Whatever the exposure setting, `exposure_auto_priority` is turned off where the camera has it:
//! with it on, a UVC camera may lengthen its exposure past the frame period in dim light and drop
//! to 15 fps or less without saying so (only the sequence gaps and stamp deltas show it).

use core::fmt;

/// `V4L2_CID_EXPOSURE_AUTO` (menu; v4l2-controls.h): the exposure mode.
pub const V4L2_CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
/// `V4L2_CID_EXPOSURE_ABSOLUTE` (integer): exposure time in units of 100 µs.
pub const V4L2_CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
/// `V4L2_CID_EXPOSURE_AUTO_PRIORITY` (boolean): may auto exposure lower the frame rate.
pub const V4L2_CID_EXPOSURE_AUTO_PRIORITY: u32 = 0x009a_0903;
/// `V4L2_CID_AUTO_WHITE_BALANCE` (boolean).
pub const V4L2_CID_AUTO_WHITE_BALANCE: u32 = 0x0098_090c;
/// `V4L2_CID_WHITE_BALANCE_TEMPERATURE` (integer): kelvin.
pub const V4L2_CID_WHITE_BALANCE_TEMPERATURE: u32 = 0x0098_091a;
/// `V4L2_EXPOSURE_MANUAL`, a value of [`V4L2_CID_EXPOSURE_AUTO`].
pub const V4L2_EXPOSURE_MANUAL: i64 = 1;

/// The exposure setting of one camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Exposure {
    /// The camera's own setting, untouched.
    #[default]
    Auto,
    /// Auto until `lock_after_frames`, then held at what auto chose.
    Lock,
    /// Manual, this exposure time in units of 100 µs (V4L2's unit; 100 = 10 ms).
    Manual { exposure_100us: i64 },
}

/// The white-balance setting of one camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum WhiteBalance {
    /// The camera's own setting, untouched.
    #[default]
    Auto,
    /// Auto until `lock_after_frames`, then held at what auto chose.
    Lock,
    /// Manual, this colour temperature.
    Manual { temperature_k: i64 },
}

/// Exposure and white balance of one camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageControls {
    pub exposure: Exposure,
    pub white_balance: WhiteBalance,
    /// Frames streamed before a `Lock` is applied, so auto has converged [lock_after_frames].
    pub lock_after_frames: u32,
}

impl Default for ImageControls {
    fn default() -> ImageControls {
        ImageControls { exposure: Exposure::Auto, white_balance: WhiteBalance::Auto, lock_after_frames: 30 }
    }
}

impl ImageControls {
    /// Whether anything is to be locked once the stream has run `lock_after_frames`.
    pub fn wants_lock(&self) -> bool {
        self.exposure == Exposure::Lock || self.white_balance == WhiteBalance::Lock
    }
}

/// One control write.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ControlWrite {
    pub id: u32,
    pub value: i64,
    /// The v4l2-ctl name, for messages.
    pub name: &'static str,
    /// Whether a camera without this control is an error (`false`: skipped).
    pub required: bool,
}

/// When the controls are applied.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// At open, before streaming: manual values and `exposure_auto_priority`.
    Open,
    /// After `lock_after_frames`: the locks, from the values read then.
    Lock,
}

/// A control that cannot be set up, with what to do.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ControlError {
    pub control: &'static str,
    pub reason: String,
}

impl fmt::Display for ControlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "cannot set {}: {}; see `v4l2-ctl -d <device> --list-ctrls`, or give the camera a manual value or `auto`",
            self.control, self.reason
        )
    }
}

impl std::error::Error for ControlError {}

/// The writes for `phase`, in order (the mode before its value: a manual value is ignored while auto is on).
/// `read` returns a control's current value, `None` if the camera has no such control.
pub fn control_plan(
    controls: &ImageControls,
    phase: Phase,
    read: impl Fn(u32) -> Option<i64>,
) -> Result<Vec<ControlWrite>, ControlError> {
    let w = |id, value, name, required| ControlWrite { id, value, name, required };
    let mut plan = Vec::new();
    let exposure_value = match (phase, controls.exposure) {
        (Phase::Open, Exposure::Manual { exposure_100us }) => Some(exposure_100us),
        (Phase::Lock, Exposure::Lock) => Some(read(V4L2_CID_EXPOSURE_ABSOLUTE).ok_or_else(|| ControlError {
            control: "exposure_time_absolute",
            reason: "the camera does not report it, so there is nothing to lock at".into(),
        })?),
        _ => None,
    };
    if phase == Phase::Open {
        plan.push(w(V4L2_CID_EXPOSURE_AUTO_PRIORITY, 0, "exposure_dynamic_framerate", false));
    }
    if let Some(v) = exposure_value {
        if v <= 0 {
            return Err(ControlError {
                control: "exposure_time_absolute",
                reason: format!("{v} × 100 µs is not positive"),
            });
        }
        plan.push(w(V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL, "auto_exposure", true));
        plan.push(w(V4L2_CID_EXPOSURE_ABSOLUTE, v, "exposure_time_absolute", true));
    }
    let wb_value = match (phase, controls.white_balance) {
        (Phase::Open, WhiteBalance::Manual { temperature_k }) => Some(temperature_k),
        (Phase::Lock, WhiteBalance::Lock) => {
            Some(read(V4L2_CID_WHITE_BALANCE_TEMPERATURE).ok_or_else(|| ControlError {
                control: "white_balance_temperature",
                reason: "the camera does not report it, so there is nothing to lock at".into(),
            })?)
        }
        _ => None,
    };
    if let Some(k) = wb_value {
        if !(1000..=15000).contains(&k) {
            return Err(ControlError {
                control: "white_balance_temperature",
                reason: format!("{k} K is outside 1000–15000 K"),
            });
        }
        plan.push(w(V4L2_CID_AUTO_WHITE_BALANCE, 0, "white_balance_automatic", true));
        plan.push(w(V4L2_CID_WHITE_BALANCE_TEMPERATURE, k, "white_balance_temperature", true));
    }
    Ok(plan)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ids(plan: &[ControlWrite]) -> Vec<(u32, i64)> {
        plan.iter().map(|w| (w.id, w.value)).collect()
    }

    #[test]
    fn auto_touches_nothing_but_the_frame_rate_priority() {
        let plan = control_plan(&ImageControls::default(), Phase::Open, |_| None).unwrap();
        assert_eq!(ids(&plan), [(V4L2_CID_EXPOSURE_AUTO_PRIORITY, 0)]);
        assert!(!plan[0].required, "a camera without it is fine");
        assert!(control_plan(&ImageControls::default(), Phase::Lock, |_| None).unwrap().is_empty());
        assert!(!ImageControls::default().wants_lock());
    }

    #[test]
    fn manual_values_are_set_at_open_mode_first() {
        let c = ImageControls {
            exposure: Exposure::Manual { exposure_100us: 156 },
            white_balance: WhiteBalance::Manual { temperature_k: 4600 },
            ..ImageControls::default()
        };
        let plan = control_plan(&c, Phase::Open, |_| None).unwrap();
        assert_eq!(
            ids(&plan),
            [
                (V4L2_CID_EXPOSURE_AUTO_PRIORITY, 0),
                (V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL),
                (V4L2_CID_EXPOSURE_ABSOLUTE, 156),
                (V4L2_CID_AUTO_WHITE_BALANCE, 0),
                (V4L2_CID_WHITE_BALANCE_TEMPERATURE, 4600),
            ]
        );
        assert!(control_plan(&c, Phase::Lock, |_| None).unwrap().is_empty(), "nothing left to lock");
    }

    #[test]
    fn a_lock_writes_back_what_auto_chose() {
        let c = ImageControls { exposure: Exposure::Lock, white_balance: WhiteBalance::Lock, lock_after_frames: 30 };
        assert!(c.wants_lock());
        let current = |id| match id {
            V4L2_CID_EXPOSURE_ABSOLUTE => Some(312),
            V4L2_CID_WHITE_BALANCE_TEMPERATURE => Some(5100),
            _ => None,
        };
        assert_eq!(ids(&control_plan(&c, Phase::Open, current).unwrap()), [(V4L2_CID_EXPOSURE_AUTO_PRIORITY, 0)]);
        let plan = control_plan(&c, Phase::Lock, current).unwrap();
        assert_eq!(
            ids(&plan),
            [
                (V4L2_CID_EXPOSURE_AUTO, V4L2_EXPOSURE_MANUAL),
                (V4L2_CID_EXPOSURE_ABSOLUTE, 312),
                (V4L2_CID_AUTO_WHITE_BALANCE, 0),
                (V4L2_CID_WHITE_BALANCE_TEMPERATURE, 5100),
            ]
        );
    }

    #[test]
    fn missing_controls_and_bad_values_are_named() {
        let c = ImageControls { white_balance: WhiteBalance::Lock, ..ImageControls::default() };
        let e = control_plan(&c, Phase::Lock, |_| None).unwrap_err();
        assert_eq!(e.control, "white_balance_temperature");
        assert!(e.to_string().contains("--list-ctrls"), "{e}");
        let c = ImageControls { exposure: Exposure::Manual { exposure_100us: 0 }, ..ImageControls::default() };
        assert!(control_plan(&c, Phase::Open, |_| None).unwrap_err().reason.contains("not positive"));
        let c =
            ImageControls { white_balance: WhiteBalance::Manual { temperature_k: 100 }, ..ImageControls::default() };
        assert!(control_plan(&c, Phase::Open, |_| None).unwrap_err().reason.contains("1000–15000"));
    }
}
