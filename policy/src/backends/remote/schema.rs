//! SPEC section 4's remote schema on the wire: the observation map sent for each query and the reply map read back, both through openpi's msgpack-numpy ([`super::msgpack_numpy`]).
//!
//! Observation (top-level keys are msgpack str, arrays as openpi packs them):
//! `{obs_id: int, prompt: str, state_cam: <f4[14], joints: <f4[14], images: {cam_high,
//! cam_left_wrist, cam_right_wrist: |u1[480, 640, 3]}, wrist_mask: |u1[2]}`. A wrist view is sent
//! when its mask bit is set and its frame is there; otherwise the image is zeros and its bit 0
//! (the model supports missing views). `joints` is `[q_left(6), stroke_left, q_right(6),
//! stroke_right]` ([`crate::observation::JointState::to_remote_14`]).
//!
//! Reply: `{actions: <f4[16, 14], action_space: "cam_delta" | "joint_abs", action_hz: float,
//! key_action: <f4[14] (optional, nil = absent), server_timing: any}`; also an optional `obs_id`
//! (an int) which, when present, must be the request's (the runner refuses a mismatch). Other keys
//! are ignored (servers add their own). Everything else is checked here and named on failure:
//! a missing key, a wrong type, dtype or shape, a non-finite value, an unknown action space.

use core::fmt;

use rmpv::Value;

use super::msgpack_numpy::{self, NdArray, decode_ndarray, number_f64, number_u64};
use crate::chunk::{ActionSpace, RawChunk};
use crate::observation::{CameraFrame, CameraId, Observation};
use crate::{ACTION_DIM, CHUNK_STEPS};

/// Image size of the schema: rows.
pub const IMAGE_HEIGHT_PX: u32 = 480;
/// Image size of the schema: columns.
pub const IMAGE_WIDTH_PX: u32 = 640;

/// Why an observation cannot be put on the wire.
#[derive(Clone, Debug, PartialEq)]
pub enum ObservationEncodeError {
    /// A camera frame is not the size the schema (or the config) fixes.
    ImageSize { camera: CameraId, width_px: u32, height_px: u32, expected_width_px: u32, expected_height_px: u32 },
    /// `state_cam` or `joints` holds a non-finite value (the server would get garbage).
    NonFinite { what: &'static str, index: usize },
    /// Writing into memory failed (not expected: the buffer is a `Vec`).
    Write { detail: String },
}

impl fmt::Display for ObservationEncodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ObservationEncodeError::ImageSize {
                camera,
                width_px,
                height_px,
                expected_width_px,
                expected_height_px,
            } => write!(
                f,
                "{camera} frame is {width_px}×{height_px} px, the remote schema sends \
                 {expected_width_px}×{expected_height_px}; set the camera to that size"
            ),
            ObservationEncodeError::NonFinite { what, index } => {
                write!(f, "observation {what}[{index}] is not finite; not sent to the policy server")
            }
            ObservationEncodeError::Write { detail } => write!(f, "encoding the observation failed: {detail}"),
        }
    }
}

impl std::error::Error for ObservationEncodeError {}

fn write_err(e: std::io::Error) -> ObservationEncodeError {
    ObservationEncodeError::Write { detail: e.to_string() }
}

/// Encodes observations into the schema's msgpack, with a zero image kept for masked wrist views.
#[derive(Clone)]
pub struct ObservationEncoder {
    width_px: u32,
    height_px: u32,
    zeros: Vec<u8>,
}

impl fmt::Debug for ObservationEncoder {
    // Not the 900 KiB of zeros.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ObservationEncoder")
            .field("width_px", &self.width_px)
            .field("height_px", &self.height_px)
            .finish()
    }
}

impl ObservationEncoder {
    /// An encoder for images of `width_px × height_px` (the schema's 640 × 480 unless a server says
    /// otherwise).
    pub fn new(width_px: u32, height_px: u32) -> Self {
        let bytes = width_px as usize * height_px as usize * 3;
        ObservationEncoder { width_px, height_px, zeros: vec![0; bytes] }
    }

    /// The bytes of one request (a fresh buffer: it is moved into the websocket message).
    pub fn encode(&self, observation: &Observation) -> Result<Vec<u8>, ObservationEncodeError> {
        let state: [f32; ACTION_DIM] = observation.state_cam.map(|v| v as f32);
        if let Some(index) = state.iter().position(|v| !v.is_finite()) {
            return Err(ObservationEncodeError::NonFinite { what: "state_cam", index });
        }
        let joints = observation.joints.to_remote_14();
        if let Some(index) = joints.iter().position(|v| !v.is_finite()) {
            return Err(ObservationEncodeError::NonFinite { what: "joints", index });
        }
        self.check_size(&observation.cam_high)?;
        let mut wrists: [Option<&CameraFrame>; 2] = [None, None];
        for (i, slot) in wrists.iter_mut().enumerate() {
            if let (true, Some(frame)) = (observation.wrist_mask[i], observation.wrist[i].as_ref()) {
                self.check_size(frame)?;
                *slot = Some(frame);
            }
        }
        let mask = [u8::from(wrists[0].is_some()), u8::from(wrists[1].is_some())];

        let image_shape = [self.height_px as usize, self.width_px as usize, 3];
        let mut buf = Vec::with_capacity(3 * self.zeros.len() + 1024);
        let w = &mut buf;
        rmp::encode::write_map_len(w, 6).map_err(|e| write_err(e.into()))?;
        rmp::encode::write_str(w, "obs_id").map_err(|e| write_err(e.into()))?;
        rmp::encode::write_uint(w, observation.obs_id).map_err(|e| write_err(e.into()))?;
        rmp::encode::write_str(w, "prompt").map_err(|e| write_err(e.into()))?;
        rmp::encode::write_str(w, &observation.prompt).map_err(|e| write_err(e.into()))?;
        rmp::encode::write_str(w, "state_cam").map_err(|e| write_err(e.into()))?;
        msgpack_numpy::write_f32_array(w, &[ACTION_DIM], &state).map_err(write_err)?;
        rmp::encode::write_str(w, "joints").map_err(|e| write_err(e.into()))?;
        msgpack_numpy::write_f32_array(w, &[ACTION_DIM], &joints).map_err(write_err)?;
        rmp::encode::write_str(w, "images").map_err(|e| write_err(e.into()))?;
        rmp::encode::write_map_len(w, 3).map_err(|e| write_err(e.into()))?;
        rmp::encode::write_str(w, CameraId::High.name()).map_err(|e| write_err(e.into()))?;
        msgpack_numpy::write_u8_array(w, &image_shape, observation.cam_high.rgb()).map_err(write_err)?;
        for (i, camera) in CameraId::WRISTS.iter().enumerate() {
            rmp::encode::write_str(w, camera.name()).map_err(|e| write_err(e.into()))?;
            let pixels = wrists[i].map_or(self.zeros.as_slice(), |f| f.rgb());
            msgpack_numpy::write_u8_array(w, &image_shape, pixels).map_err(write_err)?;
        }
        rmp::encode::write_str(w, "wrist_mask").map_err(|e| write_err(e.into()))?;
        msgpack_numpy::write_u8_array(w, &[2], &mask).map_err(write_err)?;
        Ok(buf)
    }

    fn check_size(&self, frame: &CameraFrame) -> Result<(), ObservationEncodeError> {
        if frame.width_px() != self.width_px || frame.height_px() != self.height_px {
            return Err(ObservationEncodeError::ImageSize {
                camera: frame.camera(),
                width_px: frame.width_px(),
                height_px: frame.height_px(),
                expected_width_px: self.width_px,
                expected_height_px: self.height_px,
            });
        }
        Ok(())
    }
}

/// A reply that does not follow the schema: what is wrong, in words that name the key.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReplyError {
    pub detail: String,
}

impl fmt::Display for ReplyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.detail)
    }
}

impl std::error::Error for ReplyError {}

fn bad(detail: impl Into<String>) -> ReplyError {
    ReplyError { detail: detail.into() }
}

/// A reply that follows the schema (values still in the server's f32).
#[derive(Clone, Debug, PartialEq)]
pub struct RemoteReply {
    pub actions: [[f32; ACTION_DIM]; CHUNK_STEPS],
    pub action_space: ActionSpace,
    pub action_hz: f64,
    pub key_action: Option<[f32; ACTION_DIM]>,
    /// The obs_id the server echoed, if it did.
    pub obs_id: Option<u64>,
}

impl RemoteReply {
    /// The raw chunk for the runner: for the request `obs_id` unless the server echoed another
    /// (then the runner's validation names the mismatch).
    pub fn into_raw_chunk(self, request_obs_id: u64) -> RawChunk {
        RawChunk {
            obs_id: self.obs_id.unwrap_or(request_obs_id),
            action_space: self.action_space,
            action_hz: self.action_hz,
            actions: self.actions.iter().map(|row| row.iter().map(|&v| f64::from(v)).collect()).collect(),
            key_action: self.key_action.map(|k| k.iter().map(|&v| f64::from(v)).collect()),
        }
    }
}

/// Decodes one msgpack value (exactly one: trailing bytes are an error).
pub fn read_msgpack(bytes: &[u8]) -> Result<Value, ReplyError> {
    let mut rest = bytes;
    let value = rmpv::decode::read_value(&mut rest).map_err(|e| bad(format!("not msgpack: {e}")))?;
    if !rest.is_empty() {
        return Err(bad(format!("{} bytes after the msgpack value", rest.len())));
    }
    Ok(value)
}

fn f32_array(name: &str, value: &Value, shape: &[usize]) -> Result<Vec<f32>, ReplyError> {
    let array: NdArray = match decode_ndarray(value) {
        Ok(Some(a)) => a,
        Ok(None) => return Err(bad(format!("`{name}` is not a numpy array (msgpack-numpy map)"))),
        Err(e) => return Err(bad(format!("`{name}`: {e}"))),
    };
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let wanted = format!("<f4[{}]", dims.join(", "));
    if array.shape != shape {
        return Err(bad(format!("`{name}` is {}, the schema says {wanted}", array.describe())));
    }
    let values = array.f32_values().ok_or_else(|| {
        bad(format!("`{name}` is {}, the schema says {wanted}: send float32 (`.astype(np.float32)`)", array.describe()))
    })?;
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        let (r, c) = (i / shape[shape.len() - 1], i % shape[shape.len() - 1]);
        let at = if shape.len() == 2 { format!("[{r}][{c}]") } else { format!("[{i}]") };
        return Err(bad(format!("`{name}`{at} is {}", values[i])));
    }
    Ok(values)
}

/// Decodes and checks a reply.
pub fn decode_reply(bytes: &[u8]) -> Result<RemoteReply, ReplyError> {
    let value = read_msgpack(bytes)?;
    let Value::Map(map) = &value else {
        return Err(bad("the reply is not a map (a Python dict with str keys)"));
    };
    let mut actions = None;
    let mut action_space = None;
    let mut action_hz = None;
    let mut key_action = None;
    let mut obs_id = None;
    let mut seen: Vec<&str> = Vec::new();
    for (k, v) in map {
        let Some(key) = k.as_str() else {
            return Err(bad(format!("reply key {k} is not a str")));
        };
        if seen.contains(&key) {
            return Err(bad(format!("reply key `{key}` appears twice")));
        }
        seen.push(key);
        match key {
            "actions" => actions = Some(v),
            "action_space" => action_space = Some(v),
            "action_hz" => action_hz = Some(v),
            "key_action" => key_action = Some(v),
            "obs_id" => obs_id = Some(v),
            _ => {} // server_timing and whatever else a server adds
        }
    }
    let actions = actions.ok_or_else(|| bad("the reply has no `actions`"))?;
    let values = f32_array("actions", actions, &[CHUNK_STEPS, ACTION_DIM])?;
    let mut rows = [[0.0f32; ACTION_DIM]; CHUNK_STEPS];
    for (row, chunk) in rows.iter_mut().zip(values.chunks_exact(ACTION_DIM)) {
        row.copy_from_slice(chunk);
    }
    let action_space = match action_space.ok_or_else(|| bad("the reply has no `action_space`"))? {
        Value::String(s) => match s.as_str() {
            Some("cam_delta") => ActionSpace::CamDelta,
            Some("joint_abs") => ActionSpace::JointAbs,
            Some(other) => {
                return Err(bad(format!("`action_space` is {other:?}, expected \"cam_delta\" or \"joint_abs\"")));
            }
            None => return Err(bad("`action_space` is not UTF-8")),
        },
        other => {
            return Err(bad(format!("`action_space` is {other}, expected the str \"cam_delta\" or \"joint_abs\"")));
        }
    };
    let action_hz_value = action_hz.ok_or_else(|| bad("the reply has no `action_hz`"))?;
    let action_hz = number_f64(action_hz_value)
        .ok_or_else(|| bad(format!("`action_hz` is {action_hz_value}, expected a number")))?;
    if !(action_hz.is_finite() && action_hz > 0.0) {
        return Err(bad(format!("`action_hz` is {action_hz}, expected a positive rate")));
    }
    let key_action = match key_action {
        None | Some(Value::Nil) => None,
        Some(v) => {
            let k = f32_array("key_action", v, &[ACTION_DIM])?;
            let mut out = [0.0f32; ACTION_DIM];
            out.copy_from_slice(&k);
            Some(out)
        }
    };
    let obs_id = match obs_id {
        None | Some(Value::Nil) => None,
        Some(v) => Some(number_u64(v).ok_or_else(|| bad(format!("`obs_id` is {v}, expected a non-negative int")))?),
    };
    Ok(RemoteReply { actions: rows, action_space, action_hz, key_action, obs_id })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reply_bytes(edit: impl FnOnce(&mut Vec<(Value, Value)>)) -> Vec<u8> {
        let mut actions = Vec::new();
        msgpack_numpy::write_f32_array(&mut actions, &[16, 14], &[0.25; 224]).unwrap();
        let mut key = Vec::new();
        msgpack_numpy::write_f32_array(&mut key, &[14], &[1.0; 14]).unwrap();
        let mut map = vec![
            (Value::from("actions"), read_msgpack(&actions).unwrap()),
            (Value::from("action_space"), Value::from("cam_delta")),
            (Value::from("action_hz"), Value::F64(30.0)),
            (Value::from("key_action"), read_msgpack(&key).unwrap()),
            (Value::from("server_timing"), Value::Map(vec![(Value::from("infer_ms"), Value::F64(1.0))])),
        ];
        edit(&mut map);
        let mut out = Vec::new();
        rmpv::encode::write_value(&mut out, &Value::Map(map)).unwrap();
        out
    }

    fn set(map: &mut [(Value, Value)], key: &str, value: Value) {
        for (k, v) in map.iter_mut() {
            if k.as_str() == Some(key) {
                *v = value;
                return;
            }
        }
        panic!("no key {key}");
    }

    #[test]
    fn a_good_reply_decodes() {
        let r = decode_reply(&reply_bytes(|_| {})).unwrap();
        assert_eq!(r.action_space, ActionSpace::CamDelta);
        assert_eq!(r.action_hz, 30.0);
        assert_eq!(r.actions[15][13], 0.25);
        assert_eq!(r.key_action, Some([1.0; 14]));
        let raw = r.into_raw_chunk(9);
        assert_eq!((raw.obs_id, raw.actions.len(), raw.actions[0].len()), (9, 16, 14));
    }

    /// An edit of a good reply's map.
    type Edit = Box<dyn FnOnce(&mut Vec<(Value, Value)>)>;

    #[test]
    fn each_schema_violation_is_named() {
        let cases: Vec<(Edit, &str)> = vec![
            (Box::new(|m| m.retain(|(k, _)| k.as_str() != Some("actions"))), "no `actions`"),
            (Box::new(|m| m.retain(|(k, _)| k.as_str() != Some("action_hz"))), "no `action_hz`"),
            (Box::new(|m| set(m, "action_space", Value::from("joint_delta"))), "\"joint_delta\""),
            (Box::new(|m| set(m, "action_hz", Value::from("fast"))), "expected a number"),
            (Box::new(|m| set(m, "action_hz", Value::F64(-1.0))), "positive rate"),
            (Box::new(|m| set(m, "actions", Value::from(1))), "not a numpy array"),
            (
                Box::new(|m| {
                    let mut b = Vec::new();
                    msgpack_numpy::write_ndarray(&mut b, msgpack_numpy::Dtype::F64, &[16, 14], &[0; 224 * 8]).unwrap();
                    set(m, "actions", read_msgpack(&b).unwrap());
                }),
                "<f8[16, 14]",
            ),
            (
                Box::new(|m| {
                    let mut b = Vec::new();
                    msgpack_numpy::write_f32_array(&mut b, &[15, 14], &[0.0; 210]).unwrap();
                    set(m, "actions", read_msgpack(&b).unwrap());
                }),
                "<f4[15, 14], the schema says <f4[16, 14]",
            ),
            (
                Box::new(|m| {
                    let mut v = [0.0f32; 224];
                    v[3 * 14 + 5] = f32::NAN;
                    let mut b = Vec::new();
                    msgpack_numpy::write_f32_array(&mut b, &[16, 14], &v).unwrap();
                    set(m, "actions", read_msgpack(&b).unwrap());
                }),
                "`actions`[3][5] is NaN",
            ),
            (
                Box::new(|m| {
                    let mut b = Vec::new();
                    msgpack_numpy::write_f32_array(&mut b, &[7], &[0.0; 7]).unwrap();
                    set(m, "key_action", read_msgpack(&b).unwrap());
                }),
                "`key_action` is <f4[7]",
            ),
            (Box::new(|m| m.push((Value::from("actions"), Value::Nil))), "appears twice"),
            (Box::new(|m| m.push((Value::Binary(b"x".to_vec()), Value::Nil))), "is not a str"),
        ];
        for (edit, needle) in cases {
            let e = decode_reply(&reply_bytes(edit)).unwrap_err();
            assert!(e.detail.contains(needle), "{e} should contain {needle}");
        }
        assert!(decode_reply(&[0x92, 0x01]).unwrap_err().detail.contains("not msgpack"));
        let mut two = reply_bytes(|_| {});
        two.push(0xc0);
        assert!(decode_reply(&two).unwrap_err().detail.contains("1 bytes after"));
        let mut list = Vec::new();
        rmpv::encode::write_value(&mut list, &Value::Array(vec![])).unwrap();
        assert!(decode_reply(&list).unwrap_err().detail.contains("not a map"));
    }

    #[test]
    fn key_action_nil_is_absent_and_obs_id_is_kept() {
        let r = decode_reply(&reply_bytes(|m| {
            set(m, "key_action", Value::Nil);
            m.push((Value::from("obs_id"), Value::from(41u64)));
        }))
        .unwrap();
        assert_eq!(r.key_action, None);
        assert_eq!(r.into_raw_chunk(40).obs_id, 41);
    }
}
