//! `hvla can decode | encode`: PiPER frames to JSON lines and back, for people debugging a bus.
//!
//! JSON keys: `id` (hex string), `message` (snake_case), `joint` for per-joint messages, then the
//! payload's fields in wire order. Physical quantities carry their SI unit as the key suffix and
//! come with their wire integer as `*_raw`; enumerations give a name and `*_raw`; status bytes give
//! an object of named bits and `*_raw`; reserved bytes are `reserved_hex`. Encoding prefers the
//! `*_raw` fields and takes them as they are, so `encode(decode(frame)) == frame` for every frame;
//! a field given only in its unit is held to what the protocol allows (a speed of at most 100 %).

use std::cell::RefCell;
use std::collections::BTreeSet;
use std::io::{BufRead, Write};
use std::process::ExitCode;

use hvla_drivers::protocol::{
    FieldError, FieldSink, FieldSource, FirmwareProfile, Frame, JointIndex, Message, SourceValue, hex_upper,
    parse_hex_data,
};
use serde_json::{Map, Value, json};

/// Runs `per_line` over the given items, or over stdin's lines when there are none, printing one
/// output line per input line. Exit code 1 if any line failed, 2 if stdin or stdout failed.
pub fn run_lines(items: &[String], mut per_line: impl FnMut(&str) -> Result<String, String>) -> ExitCode {
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let mut failed = false;
    let mut emit = |line: &str, out: &mut dyn Write| -> std::io::Result<()> {
        match per_line(line) {
            Ok(text) => writeln!(out, "{text}"),
            Err(error) => {
                failed = true;
                writeln!(out, "{}", json!({ "error": error, "input": line }))
            }
        }
    };
    let result = if items.is_empty() {
        let stdin = std::io::stdin();
        let mut status = Ok(());
        for line in stdin.lock().lines() {
            match line {
                Ok(line) => {
                    if let Err(e) = emit(&line, &mut out) {
                        status = Err(e);
                        break;
                    }
                }
                Err(e) => {
                    status = Err(e);
                    break;
                }
            }
        }
        status
    } else {
        items.iter().try_for_each(|item| emit(item, &mut out))
    };
    let result = result.and_then(|()| out.flush());
    match result {
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("hvla can: I/O error: {e}");
            ExitCode::from(2)
        }
        Ok(()) if failed => ExitCode::from(1),
        Ok(()) => ExitCode::SUCCESS,
    }
}

/// Parses candump's compact form `ID#HEXDATA` (also the last token of a `candump -L` line).
pub fn parse_candump(line: &str) -> Result<(u32, [u8; 8], usize), String> {
    let token = line.split_whitespace().last().ok_or("empty line: expected a frame such as 2A5#00015F90FFFFFFFF")?;
    let (id_text, data_text) =
        token.split_once('#').ok_or_else(|| format!("`{token}` has no `#`: expected ID#HEXDATA, e.g. 2A5#0001"))?;
    if data_text.starts_with('#') {
        return Err("CAN FD frames (ID##FLAGS...) are not PiPER frames: PiPER speaks classic CAN".into());
    }
    if data_text.starts_with(['R', 'r']) {
        return Err("remote (RTR) frames carry no data and are not part of the PiPER protocol".into());
    }
    if id_text.is_empty() || id_text.len() > 8 || !id_text.bytes().all(|b| b.is_ascii_hexdigit()) {
        return Err(format!("`{id_text}` is not a hex CAN ID (3 digits for a standard ID, e.g. 2A5)"));
    }
    let id = u32::from_str_radix(id_text, 16).map_err(|e| format!("CAN ID `{id_text}`: {e}"))?;
    if id_text.len() == 8 {
        return Err(format!("`{id_text}` is an extended (29-bit) ID; PiPER uses 11-bit standard IDs"));
    }
    let data_clean: String = data_text.chars().filter(|c| *c != '.').collect();
    let (data, len) = parse_hex_data(&data_clean)?;
    Ok((id, data, len))
}

fn id_string(id: u16) -> String {
    format!("0x{id:03X}")
}

/// Decodes one candump line into one JSON line.
pub fn decode_line(line: &str, profile: &FirmwareProfile) -> Result<String, String> {
    let (id, data, len) = parse_candump(line)?;
    let message = Message::decode(id, &data[..len], profile).map_err(|e| e.to_string())?;
    Ok(Value::Object(to_json(&message, profile)).to_string())
}

/// The JSON object of a decoded message.
pub fn to_json(message: &Message, profile: &FirmwareProfile) -> Map<String, Value> {
    let mut sink = JsonSink { map: Map::new(), reserved: Vec::new() };
    sink.map.insert("id".into(), Value::String(id_string(message.id())));
    sink.map.insert("message".into(), Value::String(message.name().into()));
    if let Some(joint) = message.joint() {
        sink.map.insert("joint".into(), json!(joint.get()));
    }
    if let Message::Unknown(frame) = message {
        let mut buf = [0u8; 16];
        sink.map.insert("data_hex".into(), Value::String(hex_upper(frame.data(), &mut buf).into()));
    }
    message.describe(profile, &mut sink);
    if !sink.reserved.is_empty() {
        let mut buf = [0u8; 16];
        let hex = hex_upper(&sink.reserved, &mut buf).to_string();
        sink.map.insert("reserved_hex".into(), Value::String(hex));
    }
    sink.map
}

struct JsonSink {
    map: Map<String, Value>,
    reserved: Vec<u8>,
}

fn number(x: f64) -> Value {
    serde_json::Number::from_f64(x).map_or(Value::Null, Value::Number)
}

impl FieldSink for JsonSink {
    fn quantity(&mut self, key: &'static str, raw_key: &str, value: Option<f64>, raw: i64) {
        self.map.insert(key.into(), value.map_or(Value::Null, number));
        self.map.insert(raw_key.into(), json!(raw));
    }
    fn integer(&mut self, raw_key: &str, raw: i64) {
        self.map.insert(raw_key.into(), json!(raw));
    }
    fn enumeration(&mut self, key: &'static str, raw_key: &str, label: Option<&'static str>, raw: i64) {
        self.map.insert(key.into(), Value::String(label.unwrap_or("unknown").into()));
        self.map.insert(raw_key.into(), json!(raw));
    }
    fn flags(&mut self, key: &'static str, raw_key: &str, bits: &[(&'static str, bool)], raw: i64) {
        let object: Map<String, Value> = bits.iter().map(|(n, b)| (n.to_string(), Value::Bool(*b))).collect();
        self.map.insert(key.into(), Value::Object(object));
        self.map.insert(raw_key.into(), json!(raw));
    }
    fn reserved(&mut self, bytes: &[u8]) {
        self.reserved.extend_from_slice(bytes);
    }
    fn text(&mut self, key: &'static str, bytes: &[u8]) {
        let mut buf = [0u8; 16];
        self.map.insert(format!("{key}_hex"), Value::String(hex_upper(bytes, &mut buf).into()));
        let ascii: String =
            bytes.iter().map(|&b| if b.is_ascii_graphic() || b == b' ' { b as char } else { '.' }).collect();
        self.map.insert(key.into(), Value::String(ascii));
    }
    fn derived_bool(&mut self, key: &'static str, value: bool) {
        self.map.insert(key.into(), Value::Bool(value));
    }
}

/// Keys that describe the frame rather than a field, or that decode adds for the reader only.
const FRAME_KEYS: &[&str] = &["id", "message", "joint", "reserved_hex", "data_hex"];
const INFORMATIVE_KEYS: &[&str] = &["crc_valid", "text"];

struct JsonSource<'a> {
    object: &'a Map<String, Value>,
    used: RefCell<BTreeSet<String>>,
    reserved: Vec<u8>,
    reserved_taken: usize,
}

impl FieldSource for JsonSource<'_> {
    fn get(&self, key: &str) -> Option<SourceValue<'_>> {
        let value = self.object.get(key)?;
        self.used.borrow_mut().insert(key.to_string());
        Some(match value {
            Value::Null => SourceValue::Null,
            Value::Bool(b) => SourceValue::Bool(*b),
            Value::Number(n) => match n.as_i64() {
                Some(i) => SourceValue::Integer(i),
                None => SourceValue::Number(n.as_f64().unwrap_or(f64::NAN)),
            },
            Value::String(s) => SourceValue::Text(s),
            Value::Object(_) => SourceValue::Object,
            Value::Array(_) => SourceValue::List,
        })
    }
    fn get_flag(&self, key: &str, bit: &str) -> Option<bool> {
        self.object.get(key)?.as_object()?.get(bit)?.as_bool()
    }
    fn take_reserved(&mut self, out: &mut [u8]) -> Result<(), FieldError> {
        let end = self.reserved_taken + out.len();
        if !self.reserved.is_empty() {
            let Some(bytes) = self.reserved.get(self.reserved_taken..end) else {
                return Err(FieldError::Invalid {
                    key: "reserved_hex".into(),
                    reason: format!("has {} bytes; this message reserves more", self.reserved.len()),
                });
            };
            out.copy_from_slice(bytes);
        }
        self.reserved_taken = end;
        Ok(())
    }
}

fn parse_id(value: &Value) -> Result<u32, String> {
    match value {
        Value::Number(n) => n.as_u64().map(|v| v as u32).ok_or_else(|| format!("`id` {n} is not a CAN ID")),
        Value::String(s) => {
            let hex = s.trim().trim_start_matches("0x").trim_start_matches("0X");
            u32::from_str_radix(hex, 16).map_err(|_| format!("`id` \"{s}\" is not a hex CAN ID such as \"0x2A5\""))
        }
        other => Err(format!("`id` must be a hex string such as \"0x2A5\", got {other}")),
    }
}

/// Builds the message a JSON object describes.
///
/// Fields given in their unit were checked against what the protocol allows while building; `*_raw`
/// fields are taken as they are. So the message is then encoded verbatim.
pub fn from_json(object: &Map<String, Value>, profile: &FirmwareProfile) -> Result<Message, String> {
    let name = match object.get("message") {
        None => None,
        Some(Value::String(s)) => Some(s.as_str()),
        Some(other) => return Err(format!("`message` must be a string, got {other}")),
    };
    let joint = match object.get("joint") {
        None => None,
        Some(v) => Some(
            v.as_u64()
                .and_then(|j| JointIndex::new(j as u8).filter(|_| j <= 6))
                .ok_or_else(|| format!("`joint` must be 1–6, got {v}"))?,
        ),
    };
    let id = match (object.get("id"), name) {
        (Some(v), _) => parse_id(v)?,
        (None, Some("unknown")) => return Err("an unknown message needs its `id`".into()),
        (None, Some(n)) => Message::id_for_name(n, joint).map(u32::from).ok_or_else(|| {
            if Message::id_for_name(n, JointIndex::new(1)).is_some() {
                format!("`{n}` exists once per joint: give `joint` (1–6) or `id`")
            } else {
                format!("unknown message `{n}`; `hvla can decode` prints the names")
            }
        })?,
        (None, None) => return Err("give `id` (e.g. \"0x2A5\") or `message`".into()),
    };
    let reserved = match object.get("reserved_hex") {
        None => Vec::new(),
        Some(Value::String(s)) => {
            let (bytes, len) = parse_hex_data(s).map_err(|e| format!("`reserved_hex`: {e}"))?;
            bytes[..len].to_vec()
        }
        Some(other) => return Err(format!("`reserved_hex` must be a hex string, got {other}")),
    };
    let known = id <= 0x7FF && Message::name_for_id(id as u16).is_some();
    if !known || name == Some("unknown") {
        let Some(Value::String(hex)) = object.get("data_hex") else {
            return Err(format!("0x{id:03X} is not a PiPER message hvla knows: give its bytes as `data_hex`"));
        };
        let (data, len) = parse_hex_data(hex).map_err(|e| format!("`data_hex`: {e}"))?;
        let frame = Frame::new(id, &data[..len]).map_err(|e| e.to_string())?;
        return Ok(Message::Unknown(frame));
    }
    let mut source = JsonSource { object, used: RefCell::new(BTreeSet::new()), reserved, reserved_taken: 0 };
    let message = match Message::build(id as u16, &mut source, profile) {
        Ok(m) => m,
        Err(e) => {
            // A missing field is often a misspelt one: name the keys nothing asked for.
            let used = source.used.borrow();
            let strays: Vec<&str> = object
                .keys()
                .map(String::as_str)
                .filter(|k| !used.contains(*k) && !FRAME_KEYS.contains(k) && !INFORMATIVE_KEYS.contains(k))
                .collect();
            return Err(match (&e, strays.is_empty()) {
                (FieldError::Missing { .. }, false) => format!("{e}; unknown key(s): {}", strays.join(", ")),
                _ => e.to_string(),
            });
        }
    };
    if let Some(n) = name
        && n != message.name()
    {
        return Err(format!("`message` \"{n}\" does not match id 0x{id:03X} ({})", message.name()));
    }
    if let Some(j) = joint
        && message.joint() != Some(j)
    {
        return Err(format!("`joint` {} does not match id 0x{id:03X}", j.get()));
    }
    if !source.reserved.is_empty() && source.reserved_taken != source.reserved.len() {
        return Err(format!(
            "`reserved_hex` has {} bytes; {} reserves {}",
            source.reserved.len(),
            message.name(),
            source.reserved_taken
        ));
    }
    let used = source.used.into_inner();
    let unused: Vec<&str> = object
        .keys()
        .map(String::as_str)
        .filter(|k| !used.contains(*k) && !FRAME_KEYS.contains(k) && !INFORMATIVE_KEYS.contains(k))
        .filter(|k| {
            // A physical key whose `_raw` twin was used is fine: raw wins.
            !object.keys().any(|r| r.ends_with("_raw") && used.contains(r.as_str()) && raw_twin(k, r))
        })
        .collect();
    if !unused.is_empty() {
        return Err(format!("{} has no field {}", message.name(), unused.join(", ")));
    }
    Ok(message)
}

/// Whether `key` (e.g. `j1_rad`, `control_mode`, `kp_n_m_per_rad`) is the physical twin of `raw` (e.g. `j1_raw`).
fn raw_twin(key: &str, raw: &str) -> bool {
    let base = &raw[..raw.len() - "_raw".len()];
    key == base || key.strip_prefix(base).is_some_and(|rest| rest.starts_with('_'))
}

/// Encodes one JSON line into one `ID#HEXDATA` line.
pub fn encode_line(line: &str, profile: &FirmwareProfile) -> Result<String, String> {
    let value: Value = serde_json::from_str(line).map_err(|e| format!("not JSON: {e}"))?;
    let Value::Object(object) = value else {
        return Err("expected a JSON object as `hvla can decode` prints it".into());
    };
    let message = from_json(&object, profile)?;
    let frame = message.encode_verbatim(profile).map_err(|e| e.to_string())?;
    let mut buf = [0u8; 16];
    Ok(format!("{:03X}#{}", frame.id(), hex_upper(frame.data(), &mut buf)))
}
