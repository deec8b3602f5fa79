//! Our CAN codec against golden vectors made by the official Python SDK (piper_sdk 0.6.2), without Python.
//!
//! `fixtures/piper_sdk_golden.json` is written by `tools/golden_can_vectors.py`; its schema, the SDK's field
//! names and the known SDK-vs-protocol differences are in `tools/README.md` ("README #n" below). Every vector
//! is checked by some assertion and the tests count them, so a new vector cannot be ignored silently: a
//! vector nothing knows how to check fails. Where the SDK knowingly differs from the protocol (or from us),
//! the difference itself is asserted, in a small per-case function with a comment, not skipped.
//!
//! SDK units are raw integers: joint and Euler angles 0.001°, positions and gripper stroke 0.001 mm (µm),
//! gripper effort 0.001 N·m; MIT arguments are floats in rad, rad/s, N·m/rad, N·m·s/rad, N·m. Ours are SI.

use std::cell::RefCell;
use std::collections::BTreeSet;
use std::f64::consts::PI;
use std::ops::RangeInclusive;
use std::sync::OnceLock;

use hvla_drivers::protocol::fields::ProtocolEnum;
use hvla_drivers::protocol::mit::{KD, KP, MitField, P_REF, T_REF_8BIT, V_REF};
use hvla_drivers::protocol::*;
use serde_json::{Map, Value};

/// The profile piper_sdk speaks: 8-bit MIT torque with CRC, 0.001 rad/s and 0.001 rad/s² limit units.
const P: &FirmwareProfile = &FirmwareProfile::SDK_DEFAULT;

/// 0.001° in radians (joint angles, Euler angles).
const MILLIDEGREE: f64 = PI / 180.0 / 1000.0;
/// 0.1° in radians (firmware angle limits of 0x473/0x474).
const DECIDEGREE: f64 = PI / 180.0 / 10.0;
/// 0.001 mm in metres (positions, gripper stroke).
const MICROMETRE: f64 = 1e-6;
/// 0.001 of the SI unit (N·m, A, rad/s, rad, m/s, …).
const MILLI: f64 = 1e-3;
/// The "do not change" raw value of the 16-bit limit fields.
const UNCHANGED: i64 = 0x7FFF;

fn fixture() -> &'static Value {
    static FIXTURE: OnceLock<Value> = OnceLock::new();
    FIXTURE.get_or_init(|| {
        serde_json::from_str(include_str!("fixtures/piper_sdk_golden.json")).expect("the golden fixture is JSON")
    })
}

fn vectors(section: &str) -> &'static [Value] {
    fixture()[section].as_array().unwrap_or_else(|| panic!("fixture has no `{section}` list"))
}

// ---------------------------------------------------------------------------------------------
// Conversions and small helpers.

/// An SI value back to its raw integer with the given step (round to nearest, as our encoder does).
fn raw(si: f64, step: f64) -> i64 {
    (si / step).round() as i64
}

/// A raw SDK integer into one of our enums (the SDK passes enum arguments as plain ints).
fn en<E: ProtocolEnum>(raw: i64) -> E {
    E::from_raw(u8::try_from(raw).unwrap_or_else(|_| panic!("enum argument {raw} does not fit a byte")))
}

fn byte(raw: i64) -> u8 {
    u8::try_from(raw).unwrap_or_else(|_| panic!("{raw} does not fit a byte"))
}

/// A 16-bit limit argument: 0x7FFF is "do not change" (`None`), anything else `raw · step`.
fn unchanged_or(raw: i64, step: f64) -> Option<f64> {
    (raw != UNCHANGED).then_some(raw as f64 * step)
}

fn hex(text: &str) -> Vec<u8> {
    assert!(text.len().is_multiple_of(2), "odd hex `{text}`");
    (0..text.len()).step_by(2).map(|i| u8::from_str_radix(&text[i..i + 2], 16).expect("hex")).collect()
}

/// A fixture frame `{id, dlc, data}` as our [`Frame`].
fn sdk_frame(value: &Value) -> Frame {
    let id = value["id"].as_u64().expect("frame id") as u32;
    let data = hex(value["data"].as_str().expect("frame data"));
    assert_eq!(value["dlc"].as_u64(), Some(data.len() as u64), "dlc matches the data in {value}");
    Frame::new(id, &data).expect("a standard frame")
}

fn field_of(error: EncodeError) -> &'static str {
    match error {
        EncodeError::Field { field, .. } => field,
    }
}

/// A JSON object whose keys must all be read: `finish` fails on any key no assertion looked at.
struct Tracked<'a> {
    map: &'a Map<String, Value>,
    used: RefCell<BTreeSet<String>>,
    what: String,
}

impl<'a> Tracked<'a> {
    fn new(value: &'a Value, what: String) -> Self {
        let map = value.as_object().unwrap_or_else(|| panic!("{what}: not an object"));
        Tracked { map, used: RefCell::new(BTreeSet::new()), what }
    }

    fn get(&self, key: &str) -> Option<&'a Value> {
        let value = self.map.get(key)?;
        self.used.borrow_mut().insert(key.to_string());
        Some(value)
    }

    fn require(&self, key: &str) -> &'a Value {
        self.get(key).unwrap_or_else(|| panic!("{}: no `{key}`", self.what))
    }

    fn int(&self, key: &str) -> i64 {
        self.require(key).as_i64().unwrap_or_else(|| panic!("{}: `{key}` is not an integer", self.what))
    }

    fn int_or(&self, key: &str, default: i64) -> i64 {
        self.get(key).map_or(default, |v| v.as_i64().unwrap_or_else(|| panic!("{}: `{key}` not an int", self.what)))
    }

    fn num(&self, key: &str) -> f64 {
        self.require(key).as_f64().unwrap_or_else(|| panic!("{}: `{key}` is not a number", self.what))
    }

    fn bool(&self, key: &str) -> bool {
        self.require(key).as_bool().unwrap_or_else(|| panic!("{}: `{key}` is not a bool", self.what))
    }

    /// An SDK IntEnum: `{"name": ..., "value": ...}`.
    fn enumeration(&self, key: &str) -> (&'a str, i64) {
        let v = self.require(key);
        (v["name"].as_str().expect("enum name"), v["value"].as_i64().expect("enum value"))
    }

    fn finish(&self) {
        let used = self.used.borrow();
        let unread: Vec<&String> = self.map.keys().filter(|k| !used.contains(*k)).collect();
        assert!(unread.is_empty(), "{}: no assertion checked {unread:?}", self.what);
    }
}

// ---------------------------------------------------------------------------------------------
// Encode vectors.

/// One SDK call and the frames it sent.
struct EncodeVector<'a> {
    /// The interface method (`JointCtrl`), or for `parser.EncodeMessage` the message class.
    method: &'a str,
    path: &'a str,
    tag: &'a str,
    args: Tracked<'a>,
    frames: Vec<Frame>,
    sdk_error: Option<&'a str>,
    sdk_quantized: Option<&'a Map<String, Value>>,
    grid_k: Option<&'a Map<String, Value>>,
    what: String,
}

impl<'a> EncodeVector<'a> {
    fn new(v: &'a Value) -> Self {
        let call = v["sdk_call"].as_str().expect("sdk_call");
        let path = v["path"].as_str().expect("path");
        let method = match path {
            "interface" => call.strip_prefix("C_PiperInterface_V2.").expect("an interface method"),
            // C_PiperParserV2.EncodeMessage(ArmMsgType.<T>, <Class>)
            "parser.EncodeMessage" => call.rsplit(", ").next().and_then(|c| c.strip_suffix(')')).expect("class"),
            other => panic!("unknown encode path {other}"),
        };
        let what = format!("{call} {} [{}]", v["args"], v["tag"]);
        EncodeVector {
            method,
            path,
            tag: v["tag"].as_str().expect("tag"),
            args: Tracked::new(&v["args"], what.clone()),
            frames: v["frames"].as_array().expect("frames").iter().map(sdk_frame).collect(),
            sdk_error: v.get("sdk_error").and_then(Value::as_str),
            sdk_quantized: v.get("sdk_quantized").and_then(Value::as_object),
            grid_k: v.get("grid_k").and_then(Value::as_object),
            what,
        }
    }

    /// The SDK argument its `ValueError` names (`'emergency_stop' Value 3 out of range`), if any.
    fn sdk_named_arg(&self) -> Option<&'a str> {
        self.sdk_error?.strip_prefix("ValueError: '")?.split('\'').next()
    }

    /// Our field for the argument the SDK's error names, from a family's `(SDK name, our field)` table.
    fn our_field_for_sdk_arg(&self, table: &[(&str, &'static str)]) -> &'static str {
        let arg = self.sdk_named_arg().unwrap_or_else(|| panic!("{}: SDK error names no argument", self.what));
        table.iter().find(|(sdk, _)| *sdk == arg).map(|(_, ours)| *ours).unwrap_or_else(|| {
            panic!("{}: no field of ours for the SDK's `{arg}`", self.what);
        })
    }

    /// The SDK accepted the call: our strict encoder produces exactly its frames, IDs included.
    fn assert_sends(&self, messages: &[Message]) {
        assert!(self.sdk_error.is_none() && self.tag != "rejected", "{}: the SDK refused this", self.what);
        let ours: Vec<Frame> = messages
            .iter()
            .map(|m| m.encode(P).unwrap_or_else(|e| panic!("{}: we refuse what the SDK sends: {e}", self.what)))
            .collect();
        assert_eq!(ours, self.frames, "{}", self.what);
    }

    /// Our strict encoder refuses the command, naming `field`. For an SDK rejection, the frames the SDK had
    /// already sent before it raised are exactly our encodings of the messages before the refused one.
    fn assert_refuses(&self, messages: &[Message], field: &str) {
        let refused = messages.iter().position(|m| m.encode(P).is_err());
        let refused = refused.unwrap_or_else(|| panic!("{}: we send what should be refused", self.what));
        let error = messages[refused].encode(P).unwrap_err();
        assert_eq!(field_of(error), field, "{}: {error}", self.what);
        if self.tag == "rejected" {
            let sent: Vec<Frame> = messages[..refused].iter().map(|m| m.encode(P).unwrap()).collect();
            assert_eq!(sent, self.frames, "{}: the frames the SDK sent before raising", self.what);
        }
    }

    /// A documented difference: the SDK refused a value the protocol defines, and we send it. `expected`
    /// is the payload written out from the protocol table.
    fn assert_sends_although_sdk_refused(&self, messages: &[Message], expected: &[(u16, [u8; 8])]) {
        assert_eq!(self.tag, "rejected", "{}", self.what);
        assert!(self.frames.is_empty(), "{}: the SDK sent nothing", self.what);
        let ours: Vec<Frame> = messages.iter().map(|m| m.encode(P).expect("we send this")).collect();
        let expected: Vec<Frame> = expected.iter().map(|(id, data)| Frame::from_payload(*id, *data)).collect();
        assert_eq!(ours, expected, "{}", self.what);
    }

    /// A documented difference: the SDK sent a value the protocol forbids; our strict encoder refuses it,
    /// naming `field`, while the verbatim encoder (captures, tests) writes the SDK's very bytes.
    fn assert_refuses_but_verbatim_matches(&self, messages: &[Message], field: &str) {
        assert!(self.sdk_error.is_none(), "{}", self.what);
        self.assert_refuses(messages, field);
        let verbatim: Vec<Frame> = messages.iter().map(|m| m.encode_verbatim(P).expect("the wire holds it")).collect();
        assert_eq!(verbatim, self.frames, "{}", self.what);
    }
}

#[test]
fn encode_vectors_match_the_sdk() {
    let all = vectors("encode");
    let mut checked = 0;
    let mut grid_codes_one_low = 0;
    for raw_vector in all {
        let v = EncodeVector::new(raw_vector);
        match v.method {
            "EmergencyStop" | "ResetPiper" | "MotionCtrl_1" => encode_motion_control(&v),
            "MotionCtrl_2" | "ModeCtrl" => encode_mode_control(&v),
            "EndPoseCtrl" => encode_cartesian_target(&v),
            "JointCtrl" => encode_joint_target(&v),
            "MoveCAxisUpdateCtrl" => encode_move_c_point(&v),
            "GripperCtrl" => encode_gripper_command(&v),
            "JointMitCtrl" | "ArmMsgJointMitCtrl" => grid_codes_one_low += encode_mit(&v),
            "MasterSlaveConfig" => encode_leader_follower_config(&v),
            "EnableArm" | "DisableArm" | "EnablePiper" | "DisablePiper" => encode_motor_enable(&v),
            "SearchMotorMaxAngleSpdAccLimit"
            | "SearchAllMotorMaxAngleSpd"
            | "SearchAllMotorMaxAccLimit"
            | "PiperInit"
            | "SearchPiperFirmwareVersion" => encode_queries(&v),
            "MotorAngleLimitMaxSpdSet" | "MotorMaxSpdSet" => encode_set_motor_limits(&v),
            "JointConfig" | "JointMaxAccConfig" => encode_joint_config(&v),
            "SetInstructionResponse" | "ArmMsgInstructionResponseConfig" => encode_instruction_response(&v),
            "ArmParamEnquiryAndConfig" => encode_param_query_set(&v),
            "EndSpdAndAccParamSet" => encode_end_velocity_accel(&v),
            "CrashProtectionConfig" => encode_collision_levels(&v),
            "GripperTeachingPendantParamConfig" => encode_gripper_params(&v),
            "ReqMasterArmMoveToHome" => encode_leader_home(&v),
            other => panic!("{}: no check for SDK call `{other}`; add one", v.what),
        }
        v.args.finish();
        checked += 1;
    }
    assert_eq!(checked, all.len());
    // README #7: on exact grid points the SDK's truncation lands one code low for 3 of the 12 grid vectors.
    assert_eq!(grid_codes_one_low, 3, "grid fields where the SDK's float error costs a code");
}

/// 0x150: `EmergencyStop(x)` = (x, 0, 0), `ResetPiper()` = (2, 0, 0), `MotionCtrl_1(e, track, teach)`.
fn encode_motion_control(v: &EncodeVector) {
    let a = &v.args;
    let (stop, track, teach) = match v.method {
        "EmergencyStop" => (a.int("emergency_stop"), 0, 0),
        "ResetPiper" => (2, 0, 0),
        _ => (a.int_or("emergency_stop", 0), a.int_or("track_ctrl", 0), a.int_or("grag_teach_ctrl", 0)),
    };
    let m = Message::MotionControl(MotionControl {
        emergency_stop: en(stop),
        trajectory: en(track),
        drag_teach: en(teach),
        ..Default::default()
    });
    if v.tag == "rejected" {
        let table =
            [("emergency_stop", "emergency_stop"), ("track_ctrl", "trajectory"), ("grag_teach_ctrl", "drag_teach")];
        v.assert_refuses(&[m], v.our_field_for_sdk_arg(&table));
    } else {
        v.assert_sends(&[m]);
    }
}

/// 0x151: `MotionCtrl_2(ctrl, move, speed, mit, dwell, installation)`, `ModeCtrl(ctrl, move, speed, mit)` (b4 = b5 = 0).
fn encode_mode_control(v: &EncodeVector) {
    let a = &v.args;
    let (ctrl, mv, speed, mit) =
        (a.int("ctrl_mode"), a.int("move_mode"), a.int("move_spd_rate_ctrl"), a.int("is_mit_mode"));
    let (dwell, installation) = (a.int_or("residence_time", 0), a.int_or("installation_pos", 0));
    let m = Message::ModeControl(ModeControl {
        control_mode: en(ctrl),
        move_mode: en(mv),
        speed_pct: byte(speed),
        follow_mode: en(mit),
        offline_dwell: dwell,
        installation: en(installation),
        reserved: [0; 2],
    });
    if v.tag != "rejected" {
        return v.assert_sends(&[m]);
    }
    match v.sdk_named_arg() {
        Some("move_spd_rate_ctrl") => v.assert_refuses(&[m], "speed_pct"),
        // README #4: the SDK encoder's sets are narrower than the protocol's. 0x02 (teach, R-proto), 0x06 (MIT
        // from S-V1.8-8, P-fw) and 0xFF (pyAgxArm's "MOVE mode unchanged") are values our codec defines.
        Some("ctrl_mode" | "move_mode") => {
            let bytes = [ctrl, mv, speed, mit, dwell, installation, 0, 0].map(byte);
            v.assert_sends_although_sdk_refused(&[m], &[(0x151, bytes)]);
        }
        other => panic!("{}: unexpected SDK refusal {other:?}", v.what),
    }
}

/// 0x152–0x154: `EndPoseCtrl(X, Y, Z, RX, RY, RZ)`, 0.001 mm and 0.001°.
fn encode_cartesian_target(v: &EncodeVector) {
    let a = &v.args;
    let args = [("X", "x_m"), ("Y", "y_m"), ("Z", "z_m"), ("RX", "roll_rad"), ("RY", "pitch_rad"), ("RZ", "yaw_rad")];
    let [x, y, z, rx, ry, rz] = args.map(|(name, _)| a.num(name));
    let messages = [
        Message::CartesianTargetXy(PoseXy { x_m: x * MICROMETRE, y_m: y * MICROMETRE }),
        Message::CartesianTargetZRoll(PoseZRoll { z_m: z * MICROMETRE, roll_rad: rx * MILLIDEGREE }),
        Message::CartesianTargetPitchYaw(PosePitchYaw { pitch_rad: ry * MILLIDEGREE, yaw_rad: rz * MILLIDEGREE }),
    ];
    if v.tag != "rejected" {
        return v.assert_sends(&messages);
    }
    if v.sdk_error.is_some() {
        // README #12: an i32 overflow raises after the earlier frames went out. We refuse the field, and
        // encoding the three messages before sending any refuses the whole command.
        let values = [x, y, z, rx, ry, rz];
        let (_, field) = args.iter().zip(values).find(|(_, x)| *x < i32::MIN as f64 || *x > i32::MAX as f64).unwrap().0;
        v.assert_refuses(&messages, field);
    } else {
        // The SDK logs an error for a non-integer and sends nothing. Our API takes metres as f64, so 1.5 µm is a
        // value like any other: it rounds to the nearest 0.001 mm step, half away from zero (raw 2).
        assert_eq!(x, 1.5, "{}", v.what);
        let expected = [(0x152, [0, 0, 0, 2, 0, 0, 0, 0]), (0x153, [0; 8]), (0x154, [0; 8])];
        v.assert_sends_although_sdk_refused(&messages, &expected);
    }
}

/// 0x155–0x157: `JointCtrl(joint_1 … joint_6)`, 0.001°.
fn encode_joint_target(v: &EncodeVector) {
    let j = [1, 2, 3, 4, 5, 6].map(|n| v.args.int(&format!("joint_{n}")));
    let rad = j.map(|raw| raw as f64 * MILLIDEGREE);
    let messages = [
        Message::JointTarget12(Joints12 { j1_rad: rad[0], j2_rad: rad[1] }),
        Message::JointTarget34(Joints34 { j3_rad: rad[2], j4_rad: rad[3] }),
        Message::JointTarget56(Joints56 { j5_rad: rad[4], j6_rad: rad[5] }),
    ];
    if v.tag == "rejected" {
        // README #12: the SDK raised on an i32 overflow after sending 0x155; we name the joint.
        let n = j.iter().position(|raw| i32::try_from(*raw).is_err()).expect("an i32 overflow") + 1;
        v.assert_refuses(&messages, &format!("j{n}_rad"));
    } else {
        v.assert_sends(&messages);
    }
}

/// 0x158: `MoveCAxisUpdateCtrl(instruction_num)`.
fn encode_move_c_point(v: &EncodeVector) {
    let m = Message::MoveCPoint(MoveCPoint { point: en(v.args.int("instruction_num")), reserved: [0; 7] });
    if v.tag == "rejected" {
        v.assert_refuses(&[m], v.our_field_for_sdk_arg(&[("instruction_num", "point")]));
    } else {
        v.assert_sends(&[m]);
    }
}

/// 0x159: `GripperCtrl(gripper_angle µm, gripper_effort 0.001 N·m, gripper_code, set_zero)`.
fn encode_gripper_command(v: &EncodeVector) {
    let a = &v.args;
    let (angle, effort, code, zero) =
        (a.int("gripper_angle"), a.int("gripper_effort"), a.int("gripper_code"), a.int("set_zero"));
    let m = Message::GripperCommand(GripperCommand {
        stroke_m: angle as f64 * MICROMETRE,
        effort_n_m: effort as f64 * MILLI,
        code: en(code),
        set_zero: en(zero),
    });
    if v.tag != "rejected" {
        return v.assert_sends(&[m]);
    }
    match v.sdk_named_arg() {
        Some("grippers_effort") => v.assert_refuses(&[m], "effort_n_m"),
        Some("set_zero") => v.assert_refuses(&[m], "set_zero"),
        // README #10: the SDK takes codes 0–3 only; 0x04–0x06 are pyAgxArm's angle-mode codes (protocol 2.3,
        // VERIFY on newer firmware), which our codec defines.
        Some("status_code") => {
            let [s0, s1, s2, s3] = (angle as i32).to_be_bytes();
            let [e0, e1] = (effort as u16).to_be_bytes();
            let bytes = [s0, s1, s2, s3, e0, e1, byte(code), byte(zero)];
            v.assert_sends_although_sdk_refused(&[m], &[(0x159, bytes)]);
        }
        other => panic!("{}: unexpected SDK refusal {other:?}", v.what),
    }
}

/// The MIT fields in wire order with the SDK's argument names.
const MIT_FIELDS: [(MitField, &str); 5] =
    [(P_REF, "pos_ref"), (V_REF, "vel_ref"), (KP, "kp"), (KD, "kd"), (T_REF_8BIT, "t_ref")];

/// Our codes for a command (`quantize` maps a decoded value back to exactly its code).
fn mit_codes(c: &MitJointCommand) -> [i64; 5] {
    let x = [c.p_ref_rad, c.v_ref_rad_s, c.kp_n_m_per_rad, c.kd_n_m_s_per_rad, c.t_ref_n_m];
    [0, 1, 2, 3, 4].map(|i| MIT_FIELDS[i].0.quantize(x[i]).expect("in range") as i64)
}

/// The command whose values are exactly these codes (CRC computed when encoding).
fn mit_from_codes(codes: [i64; 5]) -> MitJointCommand {
    let x = [0, 1, 2, 3, 4].map(|i| MIT_FIELDS[i].0.dequantize(codes[i] as u32));
    MitJointCommand {
        p_ref_rad: x[0],
        v_ref_rad_s: x[1],
        kp_n_m_per_rad: x[2],
        kd_n_m_s_per_rad: x[3],
        t_ref_n_m: x[4],
        crc_raw: None,
    }
}

/// 0x15A–0x15F: `JointMitCtrl(motor_num, pos_ref, vel_ref, kp, kd, t_ref)` (floats), or raw codes through
/// `EncodeMessage`. Returns how many grid fields the SDK put one code below the grid point.
fn encode_mit(v: &EncodeVector) -> usize {
    let motor = v.args.int("motor_num");
    let x = MIT_FIELDS.map(|(_, name)| v.args.num(name));
    let q = v.sdk_quantized.expect("MIT vectors carry sdk_quantized");
    let sdk_codes = MIT_FIELDS.map(|(_, name)| q[name].as_i64().expect("sdk code"));
    let Some(joint) = u8::try_from(motor).ok().and_then(JointIndex::new) else {
        // The SDK raises for motor_num outside 1–6. In our API the joint is a JointIndex, which 0 or 7 cannot
        // become, so no such message can even be built.
        assert_eq!((v.tag, v.sdk_named_arg()), ("rejected", Some("motor_num")), "{}", v.what);
        assert!(v.frames.is_empty() && Message::id_for_name("mit_joint_command", None).is_none());
        return 0;
    };
    if v.path == "parser.EncodeMessage" {
        mit_raw_codes(v, joint, x.map(|c| c as i64), sdk_codes);
        return 0;
    }
    let cmd = MitJointCommand {
        p_ref_rad: x[0],
        v_ref_rad_s: x[1],
        kp_n_m_per_rad: x[2],
        kd_n_m_s_per_rad: x[3],
        t_ref_n_m: x[4],
        crc_raw: None,
    };
    let m = Message::MitJointCommand(joint, cmd);

    if let Some(i) = (0..5).find(|&i| x[i] < MIT_FIELDS[i].0.min || x[i] > MIT_FIELDS[i].0.max) {
        // README #7: the SDK does not clamp. Its code overflows the field: masked into the frame
        // (`out_of_range`, sent!) or, for the 16-bit p_ref, an OverflowError (`rejected`). We refuse the field.
        let f = MIT_FIELDS[i].0;
        assert!(matches!(v.tag, "out_of_range" | "rejected"), "{}", v.what);
        assert!(sdk_codes[i] < 0 || sdk_codes[i] >= 1 << f.bits, "{}: the SDK's {} code overflows", v.what, f.name);
        v.assert_refuses(&[m], f.name);
        return 0;
    }

    let ours = mit_codes(&cmd);
    let sdk_frame = v.frames.first().copied().expect("the SDK sent one frame");
    // Our decoder reads the SDK's frame back to the SDK's codes and CRC.
    let Ok(Message::MitJointCommand(j, back)) = Message::decode_frame(&sdk_frame, P) else { panic!("{}", v.what) };
    assert_eq!((j, mit_codes(&back)), (joint, sdk_codes), "{}", v.what);
    assert_eq!(back.crc_raw.map(i64::from), q["crc"].as_i64(), "{}", v.what);
    assert!(back.crc_valid(P), "{}", v.what);

    let mut one_low = 0;
    if v.tag == "grid" {
        // x = min + k·span/(2^bits − 1) is exactly code k. Our quantization, floor(… + 1e-7), gives k. The SDK
        // truncates the float product, which float error can leave a hair below k: then it sends k − 1. This is
        // the documented, intended difference (mit.rs); everywhere else we are bit-exact with the SDK.
        let k = v.grid_k.expect("grid vectors carry grid_k");
        for (i, (f, name)) in MIT_FIELDS.iter().enumerate() {
            let k = k[*name].as_i64().expect("grid k");
            assert_eq!(ours[i], k, "{}: our {} code on its grid point", v.what, f.name);
            if sdk_codes[i] == k - 1 {
                one_low += 1;
            } else {
                assert_eq!(sdk_codes[i], k, "{}: SDK {} code", v.what, f.name);
            }
        }
    } else {
        assert_eq!(ours, sdk_codes, "{}: quantization", v.what);
    }
    if one_low == 0 {
        v.assert_sends(&[m]);
    } else {
        // The frames differ only by those codes: our packing of the SDK's codes is the SDK's frame.
        assert_ne!(m.encode(P).unwrap(), sdk_frame, "{}", v.what);
        assert_eq!(Message::MitJointCommand(joint, mit_from_codes(sdk_codes)).encode(P).unwrap(), sdk_frame);
    }
    one_low
}

/// Raw-code MIT vectors (`EncodeMessage` with quantized ints): bit packing and CRC only.
fn mit_raw_codes(v: &EncodeVector, joint: JointIndex, arg_codes: [i64; 5], sdk_codes: [i64; 5]) {
    assert_eq!(arg_codes, sdk_codes, "{}: the SDK packs the ints it is given", v.what);
    let frame = v.frames.first().copied().expect("one frame");
    // Our decoder unpacks the SDK's bits into the SDK's codes and its CRC nibble, which checks out.
    let Ok(Message::MitJointCommand(j, back)) = Message::decode_frame(&frame, P) else { panic!("{}", v.what) };
    assert_eq!((j, mit_codes(&back)), (joint, sdk_codes), "{}", v.what);
    assert_eq!(back.crc_raw.map(i64::from), v.sdk_quantized.unwrap()["crc"].as_i64(), "{}", v.what);
    assert!(back.crc_valid(P), "{}", v.what);
    // Independently of that frame: the values of those codes, packed by our encoder with our CRC, are its bytes.
    v.assert_sends(&[Message::MitJointCommand(joint, mit_from_codes(sdk_codes))]);
}

/// 0x470: `MasterSlaveConfig(linkage_config, feedback_offset, ctrl_offset, linkage_offset)`.
fn encode_leader_follower_config(v: &EncodeVector) {
    let a = &v.args;
    let m = Message::LeaderFollowerConfig(LeaderFollowerConfig {
        linkage: en(a.int("linkage_config")),
        feedback_id_offset: en(a.int("feedback_offset")),
        control_id_offset: en(a.int("ctrl_offset")),
        linkage_target_id_offset: en(a.int("linkage_offset")),
        reserved: [0; 4],
    });
    if v.tag == "rejected" {
        let table = [
            ("linkage_config", "linkage"),
            ("feedback_offset", "feedback_id_offset"),
            ("ctrl_offset", "control_id_offset"),
            ("linkage_offset", "linkage_target_id_offset"),
        ];
        v.assert_refuses(&[m], v.our_field_for_sdk_arg(&table));
    } else {
        v.assert_sends(&[m]);
    }
}

/// 0x471: `EnableArm(motor_num=7, enable_flag=2)`, `DisableArm(motor_num=7, enable_flag=1)`, `EnablePiper()`,
/// `DisablePiper()`. `enable_flag` is free in both (README #9): `EnableArm(7, 1)` disables.
fn encode_motor_enable(v: &EncodeVector) {
    let (default_flag, motor) = match v.method {
        "EnableArm" => (2, v.args.int_or("motor_num", 7)),
        "DisableArm" => (1, v.args.int_or("motor_num", 7)),
        "EnablePiper" => (2, 7),
        _ => (1, 7),
    };
    let flag = v.args.int_or("enable_flag", default_flag);
    let m = Message::MotorEnable(MotorEnable { motor: en(motor), command: en(flag), reserved: [0; 6] });
    if v.tag == "rejected" {
        v.assert_refuses(&[m], v.our_field_for_sdk_arg(&[("motor_num", "motor"), ("enable_flag", "command")]));
    } else if motor == 0xFF {
        // README #9 / protocol 2.4: 7 is "all joints" in every source but one docstring, which says 0xFF;
        // "use 7, treat 0xFF as untested". The SDK sends 0xFF; hvla does not (only verbatim re-encoding does).
        v.assert_refuses_but_verbatim_matches(&[m], "motor");
    } else {
        v.assert_sends(&[m]);
    }
}

/// 0x472 queries (`SearchMotorMaxAngleSpdAccLimit`, the two `SearchAll…`), `PiperInit` (12 × 0x472 + 0x4AF)
/// and `SearchPiperFirmwareVersion` (0x4AF query).
fn encode_queries(v: &EncodeVector) {
    let query =
        |motor: i64, kind: i64| Message::LimitQuery(LimitQuery { motor: en(motor), query: en(kind), reserved: [0; 6] });
    let all = |kind: i64| (1..=6).map(move |motor| query(motor, kind));
    let messages: Vec<Message> = match v.method {
        "SearchMotorMaxAngleSpdAccLimit" => vec![query(v.args.int("motor_num"), v.args.int("search_content"))],
        "SearchAllMotorMaxAngleSpd" => all(1).collect(),
        "SearchAllMotorMaxAccLimit" => all(2).collect(),
        "PiperInit" => all(1).chain(all(2)).chain([Message::FirmwareQuery]).collect(),
        _ => vec![Message::FirmwareQuery],
    };
    if v.tag == "rejected" {
        v.assert_refuses(&messages, v.our_field_for_sdk_arg(&[("motor_num", "motor"), ("search_content", "query")]));
    } else {
        v.assert_sends(&messages);
    }
}

/// 0x474: `MotorAngleLimitMaxSpdSet(motor_num, max_angle_limit, min_angle_limit, max_joint_spd)` (0.1°, 0.001
/// rad/s, 0x7FFF = unchanged) and `MotorMaxSpdSet(motor_num, max_joint_spd)` (angles unchanged).
fn encode_set_motor_limits(v: &EncodeVector) {
    let a = &v.args;
    let (motor, max, min, speed) = (
        a.int("motor_num"),
        a.int_or("max_angle_limit", UNCHANGED),
        a.int_or("min_angle_limit", UNCHANGED),
        a.int("max_joint_spd"),
    );
    let m = Message::SetMotorLimits(SetMotorLimits {
        motor: en(motor),
        max_angle_rad: unchanged_or(max, DECIDEGREE),
        min_angle_rad: unchanged_or(min, DECIDEGREE),
        max_speed_rad_s: unchanged_or(speed, P.joint_max_speed_rad_s_per_raw),
        reserved: [0; 1],
    });
    if v.tag != "rejected" {
        return v.assert_sends(&[m]);
    }
    match v.sdk_named_arg() {
        // 0–3000 (0–3 rad/s) or 0x7FFF, as in protocol sections 2.4 and 6.2.
        Some("max_joint_spd") => v.assert_refuses(&[m], "max_speed_rad_s"),
        // Documented difference: the SDK takes motors 1–6 for 0x474. Our MotorSelect, shared by 0x471–0x475,
        // has 7 = all joints, and we send it (protocol 2.4 lists 1–6 for 0x474: whether the firmware takes 7
        // there is unverified).
        Some("motor_num") => v.assert_sends_although_sdk_refused(&[m], &[(0x474, [7, 0, 0, 0, 0, 0, 0, 0])]),
        // OverflowError: an angle limit beyond i16.
        None => {
            let field = if i16::try_from(max).is_err() { "max_angle_rad" } else { "min_angle_rad" };
            v.assert_refuses(&[m], field);
        }
        other => panic!("{}: unexpected SDK refusal {other:?}", v.what),
    }
}

/// 0x475: `JointConfig(joint_num, set_zero, acc_param_is_effective, max_joint_acc, clear_err)` and
/// `JointMaxAccConfig(motor_num, max_joint_acc)` = (motor, 0, 0xAE, acc, 0). Acceleration 0.01 rad/s².
fn encode_joint_config(v: &EncodeVector) {
    let a = &v.args;
    let (motor, zero, valid, accel, clear) = match v.method {
        "JointMaxAccConfig" => (a.int("motor_num"), 0, 0xAE, a.int("max_joint_acc"), 0),
        _ => (
            a.int("joint_num"),
            a.int("set_zero"),
            a.int("acc_param_is_effective"),
            a.int("max_joint_acc"),
            a.int("clear_err"),
        ),
    };
    let m = Message::JointConfig(JointConfig {
        motor: en(motor),
        set_zero: en(zero),
        accel_valid: en(valid),
        max_accel_rad_s2: unchanged_or(accel, 0.01),
        clear_error: en(clear),
        reserved: [0; 2],
    });
    if v.tag == "rejected" {
        let table = [
            ("joint_motor_num Value", "motor"),
            ("set_motor_current_pos_as_zero", "set_zero"),
            ("max_joint_acc", "max_accel_rad_s2"),
        ];
        v.assert_refuses(&[m], v.our_field_for_sdk_arg(&table));
    } else {
        v.assert_sends(&[m]);
    }
}

/// 0x476 host → arm: `SetInstructionResponse(instruction_index, zero_config_success_flag)`, a deprecated no-op,
/// and the same message through `EncodeMessage`, which raises.
fn encode_instruction_response(v: &EncodeVector) {
    // README #5: the SDK cannot send this at all (config and ack share ID 0x476, its mapping loses the config).
    // Our 0x476 layout starts with the same two bytes (command index, zero flag), so we can write it.
    let (index, flag) = (v.args.int("instruction_index"), v.args.int("zero_config_success_flag"));
    let m = Message::SetAck(SetAck { acked_id_low_byte: index, zero_set_result: flag, ..Default::default() });
    v.assert_sends_although_sdk_refused(&[m], &[(0x476, [byte(index), byte(flag), 0, 0, 0, 0, 0, 0])]);
}

/// 0x477: `ArmParamEnquiryAndConfig(param_enquiry=0, param_setting=0, data_feedback_0x48x=0,
/// end_load_param_setting_effective=0, set_end_load=3)`; README #11: the default load byte is 0x03 ("invalid").
fn encode_param_query_set(v: &EncodeVector) {
    let a = &v.args;
    let bytes = [
        a.int_or("param_enquiry", 0),
        a.int_or("param_setting", 0),
        a.int_or("data_feedback_0x48x", 0),
        a.int_or("end_load_param_setting_effective", 0),
        a.int_or("set_end_load", 3),
    ];
    let m = Message::ParamQuerySet(ParamQuerySet {
        query: en(bytes[0]),
        set_defaults: en(bytes[1]),
        link_feedback: en(bytes[2]),
        load_valid: en(bytes[3]),
        load: en(bytes[4]),
        reserved: [0; 3],
    });
    if v.tag != "rejected" {
        return v.assert_sends(&[m]);
    }
    match v.sdk_named_arg() {
        Some("param_setting") => v.assert_refuses(&[m], "set_defaults"),
        // README #10: query 0x05 (joint assistance rating, reply 0x488) is pyAgxArm's; the SDK refuses it and
        // our codec defines it.
        Some("param_enquiry") => {
            let [b0, b1, b2, b3, b4] = bytes.map(byte);
            v.assert_sends_although_sdk_refused(&[m], &[(0x477, [b0, b1, b2, b3, b4, 0, 0, 0])]);
        }
        other => panic!("{}: unexpected SDK refusal {other:?}", v.what),
    }
}

/// 0x479: `EndSpdAndAccParamSet(end_max_linear_vel, end_max_angular_vel, end_max_linear_acc,
/// end_max_angular_acc)`, 4 × u16 of 0.001 (m/s, rad/s, m/s², rad/s²), 0x7FFF = unchanged.
fn encode_end_velocity_accel(v: &EncodeVector) {
    let args = [
        ("end_max_linear_vel", "max_linear_velocity_m_s"),
        ("end_max_angular_vel", "max_angular_velocity_rad_s"),
        ("end_max_linear_acc", "max_linear_accel_m_s2"),
        ("end_max_angular_acc", "max_angular_accel_rad_s2"),
    ];
    let raw = args.map(|(name, _)| v.args.int(name));
    let si = raw.map(|r| unchanged_or(r, MILLI));
    let m = Message::SetEndVelocityAccel(SetEndVelocityAccel {
        max_linear_velocity_m_s: si[0],
        max_angular_velocity_rad_s: si[1],
        max_linear_accel_m_s2: si[2],
        max_angular_accel_rad_s2: si[3],
    });
    if v.tag == "rejected" {
        // OverflowError: a value outside u16.
        let i = raw.iter().position(|r| u16::try_from(*r).is_err()).expect("a u16 overflow");
        v.assert_refuses(&[m], args[i].1);
    } else {
        v.assert_sends(&[m]);
    }
}

/// 0x47A: `CrashProtectionConfig(joint_1_protection_level … joint_6_protection_level)`.
fn encode_collision_levels(v: &EncodeVector) {
    let l = [1, 2, 3, 4, 5, 6].map(|n| v.args.int(&format!("joint_{n}_protection_level")));
    let m = Message::SetCollisionLevels(SetCollisionLevels {
        j1_level: l[0],
        j2_level: l[1],
        j3_level: l[2],
        j4_level: l[3],
        j5_level: l[4],
        j6_level: l[5],
        reserved: [0; 2],
    });
    let field = l.iter().position(|level| !(0..=8).contains(level)).map(|i| format!("j{}_level", i + 1));
    match (v.tag, field) {
        // README #9: the SDK sends levels 9–255; the protocol (2.4) allows 0–8.
        ("out_of_range", Some(field)) => v.assert_refuses_but_verbatim_matches(&[m], &field),
        // 256 does not fit the byte: the SDK raises, we refuse, even verbatim.
        ("rejected", Some(field)) => {
            v.assert_refuses(&[m], &field);
            assert!(m.encode_verbatim(P).is_err(), "{}", v.what);
        }
        (_, None) => v.assert_sends(&[m]),
        (tag, field) => panic!("{}: tag {tag} with field {field:?}", v.what),
    }
}

/// 0x47D: `GripperTeachingPendantParamConfig(teaching_range_per=100, max_range_config=70, teaching_friction=1)`.
fn encode_gripper_params(v: &EncodeVector) {
    let a = &v.args;
    let (pct, stroke_mm, friction) =
        (a.int_or("teaching_range_per", 100), a.int_or("max_range_config", 70), a.int_or("teaching_friction", 1));
    let m = Message::SetGripperParams(SetGripperParams {
        teach_stroke_coefficient_pct: byte(pct),
        max_stroke_m: stroke_mm as f64 * MILLI,
        teach_friction: friction,
        reserved: [0; 5],
    });
    if v.tag != "rejected" {
        return v.assert_sends(&[m]);
    }
    match v.sdk_named_arg() {
        Some("teaching_range_per") => v.assert_refuses(&[m], "teach_stroke_coefficient_pct"),
        Some("teaching_friction") => v.assert_refuses(&[m], "teach_friction"),
        // Documented difference: the SDK takes only the known grippers' 0, 70 and 100 mm. Our field is a length
        // in mm (any byte), so 50 mm goes out as 0x32 (protocol 2.4 lists 0/70/100 mm; a set check is not made).
        Some("max_range_config") => {
            v.assert_sends_although_sdk_refused(&[m], &[(0x47D, [byte(pct), 50, byte(friction), 0, 0, 0, 0, 0])]);
        }
        other => panic!("{}: unexpected SDK refusal {other:?}", v.what),
    }
}

/// 0x191: `ReqMasterArmMoveToHome(mode)`, three fixed payloads.
fn encode_leader_home(v: &EncodeVector) {
    let mode = match v.args.int("mode") {
        0 => LeaderHomeMode::RestoreDrag,
        1 => LeaderHomeMode::LeaderHome,
        2 => LeaderHomeMode::BothHome,
        other => panic!("{}: mode {other}", v.what),
    };
    let request = LeaderHomeRequest::new(mode);
    assert_eq!(request.mode(), Some(mode));
    v.assert_sends(&[Message::LeaderHomeRequest(request)]);
}

// ---------------------------------------------------------------------------------------------
// Decode vectors.

/// One frame and what the SDK read from it.
struct DecodeVector<'a> {
    id: u16,
    data: [u8; 8],
    fields: Tracked<'a>,
    /// 0x2A2–0x2A8: whether the SDK's default abnormal-data filter keeps the frame.
    filter_accepts: Option<bool>,
    what: String,
}

impl DecodeVector<'_> {
    fn i16_at(&self, at: usize) -> i64 {
        i16::from_be_bytes([self.data[at], self.data[at + 1]]) as i64
    }

    fn u16_at(&self, at: usize) -> i64 {
        u16::from_be_bytes([self.data[at], self.data[at + 1]]) as i64
    }

    /// README #8: the SDK's abnormal-data filter (on by default, not in the protocol) drops the whole frame
    /// when a value is beyond its threshold (equal is kept). Our codec decodes every frame and leaves
    /// plausibility to the safety layer; `sdk_filter_accepts` must be exactly this rule.
    fn assert_sdk_filter(&self, values: [i64; 2], thresholds: [i64; 2]) {
        let accepts = values.iter().zip(thresholds).all(|(v, t)| v.abs() <= t);
        assert_eq!(self.filter_accepts, Some(accepts), "{}: the SDK's filter rule", self.what);
    }
}

/// An SDK status-bit name and our accessor for that bit.
type NamedBit<B> = (&'static str, fn(B) -> bool);

/// An SDK IntEnum against ours. We keep every byte; the SDK keeps the ones it defines (`sdk_defines`) and
/// collapses every other byte to UNKNOWN (255), losing it (README #2). `we_also_define` are values our
/// enum names beyond the SDK's.
fn assert_sdk_enum<E: ProtocolEnum>(
    v: &DecodeVector,
    key: &str,
    ours: E,
    at: usize,
    sdk_defines: RangeInclusive<u8>,
    we_also_define: &[u8],
) {
    let byte = v.data[at];
    let sdk = v.fields.enumeration(key);
    assert_eq!(ours.raw(), byte, "{}: we keep byte {at}", v.what);
    assert_eq!(ours.label().is_some(), sdk_defines.contains(&byte) || we_also_define.contains(&byte), "{}", v.what);
    if sdk_defines.contains(&byte) {
        assert_eq!(sdk.1, byte as i64, "{}: {key}", v.what);
        assert_ne!(sdk.0, "UNKNOWN", "{}: {key}", v.what);
    } else {
        assert_eq!(sdk, ("UNKNOWN", 255), "{}: {key} collapses to UNKNOWN", v.what);
    }
}

#[test]
fn decode_vectors_match_the_sdk() {
    let all = vectors("decode");
    let mut checked = 0;
    for raw_vector in all {
        let id = raw_vector["id"].as_u64().expect("id") as u16;
        let frame = sdk_frame(raw_vector);
        assert_eq!(frame.id(), id);
        let what = format!("0x{id:03X}#{} [{}] {}", raw_vector["data"], raw_vector["tag"], raw_vector["note"]);
        let data: [u8; 8] = frame.data().try_into().unwrap_or_else(|_| panic!("{what}: not 8 bytes"));
        assert_eq!(raw_vector["path"], "bus", "{what}: fields come from the SDK's reader thread");
        assert!(raw_vector.get("sdk_error").is_none(), "{what}: the SDK raised; decide what to check");
        let v = DecodeVector {
            id,
            data,
            fields: Tracked::new(&raw_vector["fields"], what.clone()),
            filter_accepts: raw_vector.get("sdk_filter_accepts").and_then(Value::as_bool),
            what,
        };
        assert_eq!(v.filter_accepts.is_some(), (0x2A2..=0x2A8).contains(&id), "{}: sdk_filter_accepts", v.what);
        let m = Message::decode(id as u32, &data, P).unwrap_or_else(|e| panic!("{}: {e}", v.what));
        assert_eq!(m.id(), id);
        // Re-encoding what we decoded gives the frame back.
        assert_eq!(m.encode_verbatim(P), Ok(frame), "{}", v.what);
        match id {
            0x2A1 => decode_arm_status(&v, &m),
            0x2A2..=0x2A4 => decode_end_pose(&v, &m),
            0x2A5..=0x2A7 => decode_joint_angles(&v, &m),
            0x2A8 => decode_gripper_feedback(&v, &m),
            0x251..=0x256 => decode_motor_high_speed(&v, &m),
            0x261..=0x266 => decode_motor_low_speed(&v, &m),
            0x473 => decode_motor_limits(&v, &m),
            0x476 => decode_set_ack(&v, &m),
            0x478 => decode_end_velocity_accel(&v, &m),
            0x47B => decode_collision_levels(&v, &m),
            0x47C => decode_motor_max_accel(&v, &m),
            0x47E => decode_gripper_params(&v, &m),
            0x151 => decode_leader_mode_control(&v, &m),
            0x155..=0x157 => decode_leader_joint_targets(&v, &m),
            0x159 => decode_leader_gripper_command(&v, &m),
            _ => panic!("{}: no check for this ID; add one", v.what),
        }
        v.fields.finish();
        checked += 1;
    }
    assert_eq!(checked, all.len());
}

/// 0x2A1 (`GetArmStatus().arm_status`).
fn decode_arm_status(v: &DecodeVector, m: &Message) {
    let Message::ArmStatus(s) = m else { panic!("{}: {m:?}", v.what) };
    assert_sdk_enum(v, "ctrl_mode", s.control_mode, 0, 0x00..=0x07, &[]);
    assert_sdk_enum(v, "arm_status", s.arm_status, 1, 0x00..=0x0F, &[]);
    // README #2: the SDK knows MOVE P…MOVE CPV only; we also name 0x06 (MIT from S-V1.8-8) and 0xFF.
    assert_sdk_enum(v, "mode_feed", s.move_mode, 2, 0x00..=0x05, &[0x06, 0xFF]);
    assert_sdk_enum(v, "teach_status", s.teach_status, 3, 0x00..=0x07, &[]);
    assert_sdk_enum(v, "motion_status", s.motion_status, 4, 0x00..=0x01, &[]);
    let f = &v.fields;
    assert_eq!(f.int("trajectory_num"), s.trajectory_point_index, "{}", v.what);
    // README #1: one big-endian u16, byte 6 = angle-limit bits, byte 7 = communication bits (bits 6–7 kept).
    let (limit, comm) = (s.angle_limit_exceeded, s.communication_error);
    assert_eq!(f.int("err_code"), ((limit.0 as i64) << 8) | comm.0 as i64, "{}", v.what);
    let joints: [fn(JointBits) -> bool; 6] =
        [JointBits::j1, JointBits::j2, JointBits::j3, JointBits::j4, JointBits::j5, JointBits::j6];
    for (n, bit) in (1..).zip(joints) {
        assert_eq!(f.bool(&format!("err_status.joint_{n}_angle_limit")), bit(limit), "{}", v.what);
        assert_eq!(f.bool(&format!("err_status.communication_status_joint_{n}")), bit(comm), "{}", v.what);
    }
}

/// 0x2A2–0x2A4 (`GetArmEndPoseMsgs().end_pose`): 0.001 mm and 0.001°.
fn decode_end_pose(v: &DecodeVector, m: &Message) {
    let ((a, a_step, a_key, a_max), (b, b_step, b_key, b_max)) = match m {
        Message::EndPoseXy(p) => ((p.x_m, MICROMETRE, "X_axis", 1_000_000), (p.y_m, MICROMETRE, "Y_axis", 1_000_000)),
        Message::EndPoseZRoll(p) => {
            ((p.z_m, MICROMETRE, "Z_axis", 1_000_000), (p.roll_rad, MILLIDEGREE, "RX_axis", 361_000))
        }
        Message::EndPosePitchYaw(p) => {
            ((p.pitch_rad, MILLIDEGREE, "RY_axis", 361_000), (p.yaw_rad, MILLIDEGREE, "RZ_axis", 361_000))
        }
        other => panic!("{}: {other:?}", v.what),
    };
    let (a, b) = (raw(a, a_step), raw(b, b_step));
    assert_eq!((v.fields.int(a_key), v.fields.int(b_key)), (a, b), "{}", v.what);
    v.assert_sdk_filter([a, b], [a_max, b_max]);
}

/// 0x2A5–0x2A7 (`GetArmJointMsgs().joint_state`): 0.001°.
fn decode_joint_angles(v: &DecodeVector, m: &Message) {
    let (n, a, b) = match m {
        Message::JointFeedback12(j) => (1, j.j1_rad, j.j2_rad),
        Message::JointFeedback34(j) => (3, j.j3_rad, j.j4_rad),
        Message::JointFeedback56(j) => (5, j.j5_rad, j.j6_rad),
        other => panic!("{}: {other:?}", v.what),
    };
    let (a, b) = (raw(a, MILLIDEGREE), raw(b, MILLIDEGREE));
    let sdk = (v.fields.int(&format!("joint_{n}")), v.fields.int(&format!("joint_{}", n + 1)));
    assert_eq!(sdk, (a, b), "{}", v.what);
    v.assert_sdk_filter([a, b], [3_000_000, 3_000_000]);
}

/// 0x2A8 (`GetArmGripperMsgs().gripper_state`).
fn decode_gripper_feedback(v: &DecodeVector, m: &Message) {
    let Message::GripperFeedback(g) = m else { panic!("{}: {m:?}", v.what) };
    let f = &v.fields;
    let stroke = raw(g.stroke_m, MICROMETRE);
    assert_eq!(f.int("grippers_angle"), stroke, "{}", v.what);
    assert_eq!(f.int("grippers_effort"), raw(g.torque_n_m, MILLI), "{}", v.what);
    assert_eq!(f.int("status_code"), g.status.0 as i64, "{}", v.what);
    let bits: [NamedBit<GripperStatus>; 8] = [
        ("voltage_too_low", GripperStatus::supply_under_voltage),
        ("motor_overheating", GripperStatus::motor_over_temperature),
        ("driver_overcurrent", GripperStatus::driver_over_current),
        ("driver_overheating", GripperStatus::driver_over_temperature),
        ("sensor_status", GripperStatus::sensor_fault),
        ("driver_error_status", GripperStatus::driver_error),
        ("driver_enable_status", GripperStatus::driver_enabled),
        ("homing_status", GripperStatus::homed),
    ];
    for (name, bit) in bits {
        assert_eq!(f.bool(&format!("foc_status.{name}")), bit(g.status), "{}: {name}", v.what);
    }
    // README #6: the SDK ignores byte 7 (pyAgxArm's gripper mode); we keep it.
    assert_eq!(g.gripper_mode, v.data[7] as i64, "{}", v.what);
    v.assert_sdk_filter([stroke, 0], [150_000, 0]);
}

/// 0x251–0x256 (`GetArmHighSpdInfoMsgs().motor_N`).
fn decode_motor_high_speed(v: &DecodeVector, m: &Message) {
    let Message::MotorHighSpeedFeedback(joint, h) = m else { panic!("{}: {m:?}", v.what) };
    let f = &v.fields;
    assert_eq!(f.int("can_id"), v.id as i64);
    assert_eq!(joint.get() as u16, v.id - 0x250);
    assert_eq!(f.int("motor_speed"), raw(h.speed_rad_s, MILLI), "{}", v.what);
    let current = raw(h.current_a, MILLI);
    assert_eq!(f.int("current"), current, "{}", v.what);
    assert_eq!(f.int("pos"), raw(h.position_rad, MILLI), "{}", v.what);
    // `effort` is not on the wire: the SDK computes current × 1.18125 (J1–J3) or × 0.95844 (J4–J6), a torque
    // estimate (protocol 2.2) our codec does not make. Asserted so that a change in the SDK shows.
    let k = if joint.get() <= 3 { 1.18125 } else { 0.95844 };
    let effort = f.num("effort");
    assert!((effort - current as f64 * k).abs() <= 1e-9 * effort.abs().max(1.0), "{}: effort {effort}", v.what);
}

/// 0x261–0x266 (`GetArmLowSpdInfoMsgs().motor_N`).
fn decode_motor_low_speed(v: &DecodeVector, m: &Message) {
    let Message::MotorLowSpeedFeedback(joint, l) = m else { panic!("{}: {m:?}", v.what) };
    let f = &v.fields;
    assert_eq!(f.int("can_id"), v.id as i64);
    assert_eq!(joint.get() as u16, v.id - 0x260);
    assert_eq!(f.int("vol"), raw(l.supply_voltage_v, 0.1), "{}", v.what);
    assert_eq!(f.int("foc_temp"), raw(l.driver_temperature_c, 1.0), "{}", v.what);
    assert_eq!(f.int("motor_temp"), raw(l.motor_temperature_c, 1.0), "{}", v.what);
    assert_eq!(f.int("foc_status_code"), l.status.0 as i64, "{}", v.what);
    assert_eq!(f.int("bus_current"), raw(l.bus_current_a, MILLI), "{}", v.what);
    let bits: [NamedBit<DriverStatus>; 8] = [
        ("voltage_too_low", DriverStatus::supply_under_voltage),
        ("motor_overheating", DriverStatus::motor_over_temperature),
        ("driver_overcurrent", DriverStatus::driver_over_current),
        ("driver_overheating", DriverStatus::driver_over_temperature),
        ("collision_status", DriverStatus::collision_protection_triggered),
        ("driver_error_status", DriverStatus::driver_error),
        ("driver_enable_status", DriverStatus::driver_enabled),
        ("stall_status", DriverStatus::stall_protection_triggered),
    ];
    for (name, bit) in bits {
        assert_eq!(f.bool(&format!("foc_status.{name}")), bit(l.status), "{}: {name}", v.what);
    }
}

/// 0x473 (`GetCurrentMotorAngleLimitMaxVel()`): limits i16 0.1°, speed u16 (0.001 rad/s per the SDK).
fn decode_motor_limits(v: &DecodeVector, m: &Message) {
    let Message::MotorLimitsFeedback(l) = m else { panic!("{}: {m:?}", v.what) };
    let f = &v.fields;
    assert_eq!(f.int("motor_num"), l.motor.raw() as i64, "{}", v.what);
    assert_eq!(f.int("max_angle_limit"), raw(l.max_angle_rad, DECIDEGREE), "{}", v.what);
    assert_eq!(f.int("min_angle_limit"), raw(l.min_angle_rad, DECIDEGREE), "{}", v.what);
    assert_eq!(f.int("max_joint_spd"), raw(l.max_speed_rad_s, P.joint_max_speed_rad_s_per_raw), "{}", v.what);
    // README #6: the SDK ignores byte 7; we keep it.
    assert_eq!(l.reserved, [v.data[7]], "{}", v.what);
}

/// 0x476 (`GetRespInstruction().instruction_response`).
fn decode_set_ack(v: &DecodeVector, m: &Message) {
    let Message::SetAck(a) = m else { panic!("{}: {m:?}", v.what) };
    let f = &v.fields;
    assert_eq!(f.int("instruction_index"), a.acked_id_low_byte, "{}", v.what);
    assert_eq!(f.int("is_set_zero_successfully"), a.zero_set_result, "{}", v.what);
    // README #5: the SDK reads bytes 0–1 only; the trajectory index, package result (0xAE/0xEE), name index
    // and CRC16 in bytes 2–7 are ours alone.
    assert_eq!(a.trajectory_point_index, v.data[2] as i64, "{}", v.what);
    assert_eq!(a.package_result.raw(), v.data[3], "{}", v.what);
    assert_eq!((a.package_name_index, a.package_crc16), (v.u16_at(4), v.u16_at(6)), "{}", v.what);
}

/// 0x478 (`GetCurrentEndVelAndAccParam()`): 4 × u16 of 0.001.
fn decode_end_velocity_accel(v: &DecodeVector, m: &Message) {
    let Message::EndVelocityAccelFeedback(e) = m else { panic!("{}: {m:?}", v.what) };
    let f = &v.fields;
    assert_eq!(f.int("end_max_linear_vel"), raw(e.max_linear_velocity_m_s, MILLI), "{}", v.what);
    assert_eq!(f.int("end_max_angular_vel"), raw(e.max_angular_velocity_rad_s, MILLI), "{}", v.what);
    assert_eq!(f.int("end_max_linear_acc"), raw(e.max_linear_accel_m_s2, MILLI), "{}", v.what);
    assert_eq!(f.int("end_max_angular_acc"), raw(e.max_angular_accel_rad_s2, MILLI), "{}", v.what);
}

/// 0x47B (`GetCrashProtectionLevelFeedback()`).
fn decode_collision_levels(v: &DecodeVector, m: &Message) {
    let Message::CollisionLevelsFeedback(c) = m else { panic!("{}: {m:?}", v.what) };
    let ours = [c.j1_level, c.j2_level, c.j3_level, c.j4_level, c.j5_level, c.j6_level];
    for (n, level) in (1..).zip(ours) {
        assert_eq!(v.fields.int(&format!("joint_{n}_protection_level")), level, "{}", v.what);
    }
    // README #6: the SDK ignores bytes 6–7; we keep them.
    assert_eq!(c.reserved, [v.data[6], v.data[7]], "{}", v.what);
}

/// 0x47C (`GetCurrentMotorMaxAccLimit()`): u16, 0.001 rad/s² per the SDK.
fn decode_motor_max_accel(v: &DecodeVector, m: &Message) {
    let Message::MotorMaxAccelFeedback(a) = m else { panic!("{}: {m:?}", v.what) };
    let f = &v.fields;
    assert_eq!(f.int("joint_motor_num"), a.motor.raw() as i64, "{}", v.what);
    assert_eq!(f.int("max_joint_acc"), raw(a.max_accel_rad_s2, P.motor_max_accel_rad_s2_per_raw), "{}", v.what);
    // README #6: the SDK ignores bytes 3–7; we keep them.
    assert_eq!(a.reserved[..], v.data[3..], "{}", v.what);
}

/// 0x47E (`GetGripperTeachingPendantParamFeedback()`).
fn decode_gripper_params(v: &DecodeVector, m: &Message) {
    let Message::GripperParamsFeedback(g) = m else { panic!("{}: {m:?}", v.what) };
    let f = &v.fields;
    assert_eq!(f.int("teaching_range_per"), g.teach_stroke_coefficient_pct as i64, "{}", v.what);
    assert_eq!(f.int("max_range_config"), raw(g.max_stroke_m, MILLI), "{}", v.what);
    assert_eq!(f.int("teaching_friction"), g.teach_friction, "{}", v.what);
    // README #6: the SDK ignores bytes 3–7; we keep them.
    assert_eq!(g.reserved[..], v.data[3..], "{}", v.what);
}

/// 0x151 from a leader (`GetArmCtrlCode151().ctrl_151`): plain ints, no enums, no validation.
fn decode_leader_mode_control(v: &DecodeVector, m: &Message) {
    let Message::ModeControl(c) = m else { panic!("{}: {m:?}", v.what) };
    let f = &v.fields;
    assert_eq!(f.int("ctrl_mode"), c.control_mode.raw() as i64, "{}", v.what);
    assert_eq!(f.int("move_mode"), c.move_mode.raw() as i64, "{}", v.what);
    assert_eq!(f.int("move_spd_rate_ctrl"), c.speed_pct as i64, "{}", v.what);
    assert_eq!(f.int("mit_mode"), c.follow_mode.raw() as i64, "{}", v.what);
    assert_eq!(f.int("residence_time"), c.offline_dwell, "{}", v.what);
    // README #4: the SDK drops byte 5 (installation position); we keep it, and bytes 6–7.
    assert_eq!(c.installation.raw(), v.data[5], "{}", v.what);
    assert_eq!(c.reserved, [v.data[6], v.data[7]], "{}", v.what);
}

/// 0x155–0x157 from a leader (`GetArmJointCtrl().joint_ctrl`): 0.001°. No SDK filter on leader frames.
fn decode_leader_joint_targets(v: &DecodeVector, m: &Message) {
    let (n, a, b) = match m {
        Message::JointTarget12(j) => (1, j.j1_rad, j.j2_rad),
        Message::JointTarget34(j) => (3, j.j3_rad, j.j4_rad),
        Message::JointTarget56(j) => (5, j.j5_rad, j.j6_rad),
        other => panic!("{}: {other:?}", v.what),
    };
    let sdk = (v.fields.int(&format!("joint_{n}")), v.fields.int(&format!("joint_{}", n + 1)));
    assert_eq!(sdk, (raw(a, MILLIDEGREE), raw(b, MILLIDEGREE)), "{}", v.what);
}

/// 0x159 from a leader (`GetArmGripperCtrl().gripper_ctrl`).
fn decode_leader_gripper_command(v: &DecodeVector, m: &Message) {
    let Message::GripperCommand(g) = m else { panic!("{}: {m:?}", v.what) };
    let f = &v.fields;
    assert_eq!(f.int("grippers_angle"), raw(g.stroke_m, MICROMETRE), "{}", v.what);
    assert_eq!(f.int("status_code"), g.code.raw() as i64, "{}", v.what);
    assert_eq!(f.int("set_zero"), g.set_zero.raw() as i64, "{}", v.what);
    // README #3: the protocol (and the SDK's own encoder) make the effort a u16; the SDK's leader decoder
    // reads it as i16, so 0x9C40 is −25536 there and 40.0 N·m here.
    let effort = raw(g.effort_n_m, MILLI);
    assert_eq!(effort, v.u16_at(4), "{}: we read a u16", v.what);
    assert_eq!(f.int("grippers_effort"), v.i16_at(4), "{}: the SDK reads an i16", v.what);
}

// ---------------------------------------------------------------------------------------------
// Firmware version strings (0x4AF).

#[test]
fn firmware_strings_match_the_sdk_where_it_is_right() {
    let cases = vectors("firmware_string");
    // What the SDK's buffer holds: cleared only by `SearchPiperFirmwareVersion()` (README #13).
    let mut sdk_like = FirmwareStringAssembler::new();
    let mut checked = 0;
    for case in cases {
        let name = case["case"].as_str().expect("case name");
        let cleared = case["cleared_by_SearchPiperFirmwareVersion"].as_bool().expect("cleared flag");
        let sdk = case["result"].as_str();
        if sdk.is_none() {
            assert_eq!(case["result"].as_i64(), Some(-0x4AF), "{name}: the SDK's \"no version\"");
        }
        // Ours: the assembler is reset when the query goes out, and is fed what our decoder accepts.
        let mut ours = FirmwareStringAssembler::new();
        if cleared {
            sdk_like.reset();
        }
        let mut wrong_length = 0;
        for frame in case["frames"].as_array().expect("frames").iter().map(sdk_frame) {
            assert_eq!(frame.id(), 0x4AF, "{name}");
            match Message::decode_frame(&frame, P) {
                Ok(Message::FirmwareFragment(fragment)) => {
                    ours.push(&fragment.text);
                    sdk_like.push(&fragment.text);
                }
                Err(DecodeError::WrongLength { id: 0x4AF, .. }) => wrong_length += 1,
                other => panic!("{name}: {other:?}"),
            }
        }
        let ours = ours.software_version().map(|v| v.to_string());
        match name {
            "short_last_frame" => firmware_short_frames(sdk, ours, wrong_length),
            "stale_then_new_without_clear_part2" => {
                firmware_stale_buffer(cleared, sdk, ours, sdk_like.software_version().map(|v| v.to_string()))
            }
            _ => {
                assert!(cleared && wrong_length == 0, "{name}");
                match sdk {
                    Some(version) if version.parse::<FirmwareVersion>().is_ok() => {
                        assert_eq!(ours.as_deref(), Some(version), "{name}");
                    }
                    // The SDK returns what follows "S-V" when the buffer ends early ("S-V1"), or −0x4AF: neither is
                    // a version, and we say so with `None`.
                    _ => assert_eq!(ours, None, "{name}: SDK {}", case["result"]),
                }
            }
        }
        checked += 1;
    }
    assert_eq!(checked, cases.len());
}

/// DLC 7 then DLC 1 (synthetic): the SDK appends the bytes as received and finds "S-V1.8-6" across them. PiPER
/// frames are always 8 bytes (protocol section 1); our decoder refuses a 0x4AF frame of another length as
/// `WrongLength`, so those bytes never reach the assembler and there is no version. We do not guess how
/// fragments of odd lengths join up.
fn firmware_short_frames(sdk: Option<&str>, ours: Option<String>, wrong_length: usize) {
    assert_eq!(sdk, Some("S-V1.8-6"));
    assert_eq!(wrong_length, 2);
    assert_eq!(ours, None);
}

/// A second reply with no new query: the SDK's buffer still holds the first reply and its first "S-V" wins,
/// so it returns the old version (README #13). We reset the assembler at each query, so the reply that
/// answers the new query gives the new version. An assembler that is not reset (`sdk_like`) shows the SDK's
/// bug: same first-match rule, stale answer.
fn firmware_stale_buffer(cleared: bool, sdk: Option<&str>, ours: Option<String>, sdk_like: Option<String>) {
    assert!(!cleared);
    assert_eq!(sdk, Some("S-V1.7-4"));
    assert_eq!(sdk_like.as_deref(), sdk);
    assert_eq!(ours.as_deref(), Some("S-V1.8-6"));
}

// ---------------------------------------------------------------------------------------------
// What the SDK does not implement.

#[test]
fn ids_the_sdk_does_not_implement() {
    let listed: Vec<u64> = vectors("unsupported").iter().map(|u| u["id"].as_u64().expect("id")).collect();
    assert_eq!(listed, [0x121, 0x422, 0x481, 0x181]);
    // 0x121 LED control is ours; 0x422 (firmware-upgrade mode, never sent), 0x481–0x486 and the CPV channel are
    // not: they decode as `Unknown`, kept as they came.
    assert_eq!(Message::name_for_id(0x121), Some("led_control"));
    for id in [0x422, 0x481, 0x486, 0x181, 0x187] {
        let m = Message::decode(id, &[1, 2, 3, 4, 5, 6, 7, 8], P).expect("any frame decodes");
        assert!(matches!(m, Message::Unknown(_)), "0x{id:03X}");
    }
}
