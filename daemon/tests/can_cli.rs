//! `hvla can decode | encode` as a user runs it: the built binary over every frame of the SDK golden fixture.
//!
//! Every frame the official SDK produced or read (`drivers/tests/fixtures/piper_sdk_golden.json`) goes in as a
//! candump `ID#HEX` line; each output line must be a JSON object for that ID, and piping the output into
//! `hvla can encode` must give the input frames back exactly. The rest checks line alignment on errors, the
//! exit code, `--firmware`, and encoding hand-written objects.

use std::io::Write;
use std::process::{Command, Stdio};

use serde_json::{Map, Value};

/// The golden fixture, shared with the codec's own golden test.
const FIXTURE: &str = include_str!("../../drivers/tests/fixtures/piper_sdk_golden.json");

struct Run {
    code: i32,
    lines: Vec<String>,
    stderr: String,
}

/// Runs `hvla <args>` with `stdin` and returns its exit code and stdout lines.
fn hvla(args: &[&str], stdin: &str) -> Run {
    let mut child = Command::new(env!("CARGO_BIN_EXE_hvla"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("hvla starts");
    // Write from a thread: the output can fill the pipe before the input is consumed.
    let mut pipe = child.stdin.take().expect("stdin");
    let input = stdin.to_string();
    let writer = std::thread::spawn(move || pipe.write_all(input.as_bytes()).expect("write stdin"));
    let out = child.wait_with_output().expect("hvla finishes");
    writer.join().expect("stdin writer");
    Run {
        code: out.status.code().expect("exit code"),
        lines: String::from_utf8(out.stdout).expect("UTF-8 output").lines().map(str::to_string).collect(),
        stderr: String::from_utf8_lossy(&out.stderr).into_owned(),
    }
}

fn object(line: &str) -> Map<String, Value> {
    match serde_json::from_str(line) {
        Ok(Value::Object(map)) => map,
        other => panic!("`{line}` is not a JSON object: {other:?}"),
    }
}

/// Every 8-byte frame in the fixture (decode vectors, the frames the SDK sent, firmware replies) as
/// `(id, "ID#HEX")`, upper-case hex as `hvla can encode` writes it.
fn golden_frames() -> Vec<(u64, String)> {
    let fixture: Value = serde_json::from_str(FIXTURE).expect("fixture is JSON");
    let mut frames: Vec<&Value> = fixture["decode"].as_array().expect("decode").iter().collect();
    let decode_count = frames.len();
    for section in ["encode", "firmware_string"] {
        for vector in fixture[section].as_array().expect(section) {
            frames.extend(vector["frames"].as_array().expect("frames"));
        }
    }
    let frames: Vec<(u64, String)> = frames
        .into_iter()
        .filter(|f| f["dlc"] == 8)
        .map(|f| {
            let id = f["id"].as_u64().expect("id");
            (id, format!("{id:03X}#{}", f["data"].as_str().expect("data").to_uppercase()))
        })
        .collect();
    assert!(frames.len() > decode_count, "the SDK's frames are included");
    frames
}

#[test]
fn decode_then_encode_reproduces_every_golden_frame() {
    let frames = golden_frames();
    let input: String = frames.iter().map(|(_, line)| format!("{line}\n")).collect();
    // The SDK's MIT layout (the default) and the S-V1.8-8 one: the bytes round trip either way.
    for firmware in [&[][..], &["--firmware", "S-V1.8-8"][..]] {
        let decoded = hvla(&[&["can", "decode"][..], firmware].concat(), &input);
        assert_eq!(decoded.code, 0, "decode {firmware:?} failed: {}", decoded.stderr);
        assert_eq!(decoded.lines.len(), frames.len(), "one output line per input line");
        for ((id, frame), line) in frames.iter().zip(&decoded.lines) {
            let o = object(line);
            assert!(!o.contains_key("error"), "{frame}: {line}");
            assert_eq!(o["id"], format!("0x{id:03X}"), "{frame}: {line}");
            assert_ne!(o["message"], "unknown", "{frame}: every golden ID is one we know");
        }
        let encoded = hvla(&[&["can", "encode"][..], firmware].concat(), &(decoded.lines.join("\n") + "\n"));
        assert_eq!(encoded.code, 0, "encode {firmware:?} failed: {}", encoded.stderr);
        let expected: Vec<&String> = frames.iter().map(|(_, line)| line).collect();
        assert_eq!(encoded.lines.iter().collect::<Vec<_>>(), expected, "encode(decode(f)) == f, {firmware:?}");
    }
}

#[test]
fn a_bad_line_keeps_the_others_aligned_and_fails_the_run() {
    let run = hvla(&["can", "decode"], "2A5#00015F90FFFFFFFF\nnot a frame\n2A1#0100010000000000\n");
    assert_eq!(run.code, 1);
    assert_eq!(run.lines.len(), 3);
    assert_eq!(object(&run.lines[0])["message"], "joint_feedback_12");
    let error = object(&run.lines[1]);
    assert!(error["error"].as_str().is_some_and(|e| !e.is_empty()), "{error:?}");
    assert_eq!(error["input"], "not a frame");
    assert_eq!(object(&run.lines[2])["message"], "arm_status");

    // The same for encode: a line of garbage JSON answers at its position.
    let run = hvla(&["can", "encode"], &format!("{}\n{{not json\n{}\n", JOINT_TARGET, JOINT_TARGET));
    assert_eq!(run.code, 1);
    assert_eq!(run.lines.len(), 3);
    assert_eq!(run.lines[0], run.lines[2]);
    let error = object(&run.lines[1]);
    assert!(error["error"].as_str().is_some_and(|e| e.starts_with("not JSON")), "{error:?}");
    assert_eq!(error["input"], "{not json");
}

#[test]
fn firmware_option_selects_the_12_bit_mit_frame() {
    // J4: p = 1 rad, v = −2 rad/s, Kp 10, Kd 0.8, T = 3 N·m in the S-V1.8-8 layout (12-bit torque, no CRC).
    let frame = "15D#8A3C7A405194797F";
    let old = object(&hvla(&["can", "decode", frame], "").lines[0]);
    let new = object(&hvla(&["can", "decode", "--firmware", "S-V1.8-8", frame], "").lines[0]);
    for o in [&old, &new] {
        let fields = ["joint", "p_ref_raw", "v_ref_raw", "kp_raw", "kd_raw"].map(|k| o[k].as_i64());
        assert_eq!(fields, [4, 35388, 1956, 81, 2375].map(Some));
    }
    // Old layout: T_ref is bits 7..0 over ±8 N·m across bytes 6–7, then a CRC nibble (which this frame fails).
    assert_eq!(old["t_ref_raw"], 0x97);
    assert_eq!(old["crc_raw"], 0x0F);
    assert_eq!(old["crc_valid"], false);
    // New layout: 12 bits over ±16 N·m, no CRC.
    assert_eq!(new["t_ref_raw"], 2431);
    assert!((new["t_ref_n_m"].as_f64().unwrap() - 3.0).abs() < 32.0 / 4095.0);
    assert!(!new.contains_key("crc_raw") && !new.contains_key("crc_valid"));
    // And back, each under its own firmware.
    let line = serde_json::to_string(&new).unwrap();
    assert_eq!(hvla(&["can", "encode", "--firmware", "S-V1.8-8", &line], "").lines, [frame]);
    let line = serde_json::to_string(&old).unwrap();
    assert_eq!(hvla(&["can", "encode", &line], "").lines, [frame]);
}

const JOINT_TARGET: &str = r#"{"message":"joint_target_12","j1_rad":0.5,"j2_rad":-0.25}"#;

#[test]
fn encode_takes_physical_values_and_names_what_is_wrong() {
    // 0.5 rad = 28647.889…° ·1000 → 28648 = 0x6FE8; −0.25 rad → −14324 = 0xFFFFC80C.
    let run = hvla(&["can", "encode", JOINT_TARGET], "");
    assert_eq!((run.code, run.lines.as_slice()), (0, ["155#00006FE8FFFFC80C".to_string()].as_slice()));
    assert_eq!((0.5f64.to_degrees() * 1000.0).round(), 28648.0);
    assert_eq!((-0.25f64.to_degrees() * 1000.0).round() as i32 as u32, 0xFFFF_C80C);

    let error = |input: &str| {
        let run = hvla(&["can", "encode", input], "");
        assert_eq!(run.code, 1, "{input}");
        assert_eq!(run.lines.len(), 1, "{input}");
        let o = object(&run.lines[0]);
        assert_eq!(o["input"], input);
        o["error"].as_str().expect("an error message").to_string()
    };
    // Out of range, given in its unit: the error names the field.
    let e = error(r#"{"message":"gripper_command","stroke_m":0.05,"effort_n_m":6.0,"code":"enable","set_zero":"no"}"#);
    assert!(e.contains("effort_n_m") && e.contains("outside"), "{e}");
    let e = error(r#"{"message":"joint_target_12","j1_rad":40000.0,"j2_rad":0.0}"#);
    assert!(e.contains("j1_rad"), "{e}");
    let e = error(
        r#"{"message":"mit_joint_command","joint":1,"p_ref_rad":13.0,"v_ref_rad_s":0.0,"kp_n_m_per_rad":10.0,"kd_n_m_s_per_rad":0.8,"t_ref_n_m":0.0}"#,
    );
    assert!(e.contains("p_ref_rad"), "{e}");
    // A key no field has, next to the right ones.
    let e = error(r#"{"message":"joint_target_12","j1_rad":0.5,"j2_rad":-0.25,"j3_rad":0.1}"#);
    assert!(e.contains("j3_rad"), "{e}");
    // A typo that leaves a field out.
    let e = error(r#"{"message":"joint_target_12","j1_rad":0.5,"j2_rd":-0.25}"#);
    assert!(e.contains("j2_rad"), "{e}");
    // Not JSON, or not an object.
    assert!(error("{not json").starts_with("not JSON"));
    assert!(error("[1, 2]").contains("JSON object"));
    let e = error(r#"{"message":"no_such_message"}"#);
    assert!(e.contains("no_such_message"), "{e}");
}

#[test]
fn a_misspelt_key_is_named_with_the_missing_one() {
    let run = hvla(&["can", "encode"], "{\"message\":\"joint_target_12\",\"j1_rad\":0.5,\"j2_rd\":-0.25}\n");
    assert_eq!(run.code, 1);
    let line = object(&run.lines[0]);
    let error = line["error"].as_str().expect("an error");
    assert!(error.contains("missing field `j2_rad`") && error.contains("unknown key(s): j2_rd"), "{error}");
}
