//! Field kinds: how one field of a PiPER payload sits on the wire and what it means in SI units.
//!
//! Every payload in [`super::messages`] is a table of fields, each with a kind from this module. A kind
//! knows its byte length, how to read and write it (big-endian, as the whole protocol is), how to
//! describe it to a [`FieldSink`] (the `hvla can decode` JSON) and how to build it back from a
//! [`FieldSource`] (the `hvla can encode` JSON). Reading never fails: every bit pattern is a value.
//! Writing fails only for values the field cannot represent or the protocol forbids.

use core::fmt;

use super::FirmwareProfile;

/// Why a value could not be written into its field.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ValueError {
    /// NaN or infinite.
    NotFinite,
    /// Outside the range the field can represent or the protocol allows (bounds in the field's SI unit).
    OutOfRange { value: f64, min: f64, max: f64 },
    /// An enumeration byte the protocol does not define (`Unknown`): kept by decode, sent only verbatim.
    Undefined { raw: u8 },
}

impl fmt::Display for ValueError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ValueError::NotFinite => write!(f, "is not a finite number"),
            ValueError::OutOfRange { value, min, max } => {
                write!(f, "{value} is outside the allowed range [{min}, {max}]")
            }
            ValueError::Undefined { raw } => write!(f, "0x{raw:02X} is not a value the protocol defines"),
        }
    }
}

/// How strictly a value is checked when it is written.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Check {
    /// Refuse values the protocol forbids (a speed over 100 %, an effort over 5 N·m, an undefined
    /// enumeration byte): what hvla sends.
    #[default]
    Protocol,
    /// Refuse only values the field's bits cannot hold: re-encoding captured or decoded frames verbatim.
    WireOnly,
}

/// A value handed to [`FieldSource`] users when building a payload from text (JSON).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SourceValue<'a> {
    Integer(i64),
    Number(f64),
    Text(&'a str),
    Bool(bool),
    Null,
    /// A nested object (status bits); its members are read with [`FieldSource::get_flag`].
    Object,
    /// A list, which no field takes.
    List,
}

/// Why a payload could not be built from named fields.
#[derive(Debug, Clone, PartialEq)]
pub enum FieldError {
    /// Neither the field nor its `_raw` form was given.
    Missing { key: String },
    /// The field was given with the wrong JSON type or an unknown name.
    Invalid { key: String, reason: String },
}

impl fmt::Display for FieldError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FieldError::Missing { key } => write!(f, "missing field `{key}` (give it, or its `_raw` form)"),
            FieldError::Invalid { key, reason } => write!(f, "field `{key}`: {reason}"),
        }
    }
}

impl std::error::Error for FieldError {}

/// Receives the fields of a decoded payload, in wire order. Used by the CLI; not on the control path.
pub trait FieldSink {
    /// A physical quantity: `key` carries the SI unit suffix; `raw_key` is the `*_raw` name of the wire integer.
    /// `value` is `None` for the protocol's "do not change" sentinel.
    fn quantity(&mut self, key: &'static str, raw_key: &str, value: Option<f64>, raw: i64);
    /// A plain integer with no unit (an index, a level, a code): `raw_key` ends in `_raw`.
    fn integer(&mut self, raw_key: &str, raw: i64);
    /// A named value; `label` is `None` for a value the protocol does not define.
    fn enumeration(&mut self, key: &'static str, raw_key: &str, label: Option<&'static str>, raw: i64);
    /// A byte of named status bits.
    fn flags(&mut self, key: &'static str, raw_key: &str, bits: &[(&'static str, bool)], raw: i64);
    /// Bytes the protocol reserves; a payload's reserved bytes are reported together as `reserved_hex`.
    fn reserved(&mut self, bytes: &[u8]);
    /// Text bytes (firmware version fragments), shown as ASCII.
    fn text(&mut self, key: &'static str, bytes: &[u8]);
    /// A derived fact for the reader (a CRC check); ignored when building.
    fn derived_bool(&mut self, key: &'static str, value: bool);
}

/// Supplies named fields when building a payload from text.
pub trait FieldSource {
    /// The value under `key`, if present.
    fn get(&self, key: &str) -> Option<SourceValue<'_>>;
    /// A boolean in the object under `key` (for status bits), if present.
    fn get_flag(&self, key: &str, bit: &str) -> Option<bool>;
    /// The next `out.len()` reserved bytes from `reserved_hex` (zeros when absent).
    fn take_reserved(&mut self, out: &mut [u8]) -> Result<(), FieldError>;
}

/// The `_raw` key of a field: its name without the unit suffix, plus `_raw`.
pub fn raw_key(key: &str, unit_suffix: &str) -> String {
    let base = key.strip_suffix(unit_suffix).unwrap_or(key);
    format!("{base}_raw")
}

fn invalid(key: &str, reason: impl Into<String>) -> FieldError {
    FieldError::Invalid { key: key.to_string(), reason: reason.into() }
}

/// Reads an integer-valued field (`_raw` keys).
pub fn source_integer(source: &dyn FieldSource, key: &str) -> Result<Option<i64>, FieldError> {
    match source.get(key) {
        None => Ok(None),
        Some(SourceValue::Integer(i)) => Ok(Some(i)),
        Some(SourceValue::Number(x)) if x.fract() == 0.0 && x.abs() < 9.0e15 => Ok(Some(x as i64)),
        Some(other) => Err(invalid(key, format!("expected an integer, got {other:?}"))),
    }
}

fn check_raw_range(key: &str, raw: i64, min: i64, max: i64) -> Result<i64, FieldError> {
    if raw < min || raw > max {
        Err(invalid(key, format!("raw value {raw} does not fit the field ([{min}, {max}])")))
    } else {
        Ok(raw)
    }
}

/// One field kind: its wire width and its meaning.
pub trait FieldKind {
    /// What the field holds in Rust, in SI units where it is physical.
    type Value: Copy + PartialEq + fmt::Debug;
    /// Bytes on the wire.
    const LEN: usize;
    /// Reads the field from exactly `LEN` bytes. Never fails.
    fn read(bytes: &[u8], profile: &FirmwareProfile) -> Self::Value;
    /// Writes the field into exactly `LEN` bytes.
    fn write(value: Self::Value, out: &mut [u8], profile: &FirmwareProfile, check: Check) -> Result<(), ValueError>;
    /// Describes the field to a sink.
    fn describe(key: &'static str, value: Self::Value, profile: &FirmwareProfile, sink: &mut dyn FieldSink);
    /// Builds the field from a source; the `_raw` form wins when present and is taken as it is, while a
    /// value given in its unit is held to what the protocol allows (as [`Check::Protocol`] would).
    fn build(
        key: &'static str,
        source: &mut dyn FieldSource,
        profile: &FirmwareProfile,
    ) -> Result<Self::Value, FieldError>;
    /// Whether two values are equal within the field's quantization step (for round-trip checks).
    fn close(a: Self::Value, b: Self::Value, profile: &FirmwareProfile) -> bool;
    /// A valid value drawn from 64 random bits, spread over the whole allowed range (for property tests).
    fn sample(bits: u64, profile: &FirmwareProfile) -> Self::Value;
}

// ---------------------------------------------------------------------------------------------
// Wire integers.

/// A big-endian integer type that a field can sit in.
pub trait WireInt: Copy {
    const LEN: usize;
    const MIN: i64;
    const MAX: i64;
    fn read(bytes: &[u8]) -> i64;
    /// `raw` must be within `[MIN, MAX]`.
    fn write(raw: i64, out: &mut [u8]);
}

macro_rules! wire_int {
    ($($name:ident = $t:ty),* $(,)?) => {$(
        #[doc = concat!("A big-endian `", stringify!($t), "` on the wire.")]
        #[derive(Debug, Clone, Copy)]
        pub struct $name;
        impl WireInt for $name {
            const LEN: usize = core::mem::size_of::<$t>();
            const MIN: i64 = <$t>::MIN as i64;
            const MAX: i64 = <$t>::MAX as i64;
            #[inline]
            fn read(bytes: &[u8]) -> i64 {
                let mut buf = [0u8; core::mem::size_of::<$t>()];
                buf.copy_from_slice(&bytes[..core::mem::size_of::<$t>()]);
                <$t>::from_be_bytes(buf) as i64
            }
            #[inline]
            fn write(raw: i64, out: &mut [u8]) {
                out[..core::mem::size_of::<$t>()].copy_from_slice(&(raw as $t).to_be_bytes());
            }
        }
    )*};
}
wire_int!(I8 = i8, U8 = u8, I16 = i16, U16 = u16, I32 = i32);

// ---------------------------------------------------------------------------------------------
// Physical quantities.

/// The SI meaning of one raw step of a physical field.
pub trait Scale {
    /// Key suffix naming the SI unit (`_rad`, `_m_s`, ...).
    const SUFFIX: &'static str;
    /// SI units per raw step; may depend on the firmware profile (protocol section 2.8 conflicts).
    fn si_per_raw(profile: &FirmwareProfile) -> f64;
    /// The range the protocol allows, in raw steps (inclusive); `None` means the whole wire range.
    const ALLOWED_RAW: Option<(i64, i64)> = None;
}

/// A physical quantity stored as a scaled integer: value = raw · step.
#[derive(Debug, Clone, Copy)]
pub struct Quantity<W, S>(core::marker::PhantomData<(W, S)>);

fn raw_bounds<W: WireInt, S: Scale>(check: Check) -> (i64, i64) {
    match (S::ALLOWED_RAW, check) {
        (Some((lo, hi)), Check::Protocol) => (lo.max(W::MIN), hi.min(W::MAX)),
        _ => (W::MIN, W::MAX),
    }
}

fn si_to_raw<W: WireInt, S: Scale>(value: f64, profile: &FirmwareProfile, check: Check) -> Result<i64, ValueError> {
    if !value.is_finite() {
        return Err(ValueError::NotFinite);
    }
    let step = S::si_per_raw(profile);
    let (lo, hi) = raw_bounds::<W, S>(check);
    let raw = (value / step).round();
    if raw < lo as f64 || raw > hi as f64 {
        return Err(ValueError::OutOfRange { value, min: lo as f64 * step, max: hi as f64 * step });
    }
    Ok(raw as i64)
}

fn sample_raw(bits: u64, lo: i64, hi: i64) -> i64 {
    let span = (hi - lo) as u64 + 1;
    lo + (bits % span) as i64
}

fn sample_si(bits: u64, lo_raw: i64, hi_raw: i64, step: f64) -> f64 {
    // A value anywhere in [lo, hi], not only on the raw grid, so encode's rounding is exercised.
    let unit = (bits >> 11) as f64 / (1u64 << 53) as f64;
    let lo = lo_raw as f64 * step;
    let hi = hi_raw as f64 * step;
    (lo + unit * (hi - lo)).clamp(lo, hi)
}

fn build_quantity<W: WireInt, S: Scale>(
    key: &'static str,
    source: &mut dyn FieldSource,
    profile: &FirmwareProfile,
) -> Result<Option<i64>, FieldError> {
    let rk = raw_key(key, S::SUFFIX);
    if let Some(raw) = source_integer(source, &rk)? {
        return check_raw_range(&rk, raw, W::MIN, W::MAX).map(Some);
    }
    match source.get(key) {
        None => Err(FieldError::Missing { key: key.to_string() }),
        Some(SourceValue::Null) => Ok(None),
        Some(SourceValue::Integer(i)) => {
            si_to_raw::<W, S>(i as f64, profile, Check::Protocol).map(Some).map_err(|e| invalid(key, e.to_string()))
        }
        Some(SourceValue::Number(x)) => {
            si_to_raw::<W, S>(x, profile, Check::Protocol).map(Some).map_err(|e| invalid(key, e.to_string()))
        }
        Some(other) => Err(invalid(key, format!("expected a number, got {other:?}"))),
    }
}

impl<W: WireInt, S: Scale> FieldKind for Quantity<W, S> {
    type Value = f64;
    const LEN: usize = W::LEN;
    #[inline]
    fn read(bytes: &[u8], profile: &FirmwareProfile) -> f64 {
        W::read(bytes) as f64 * S::si_per_raw(profile)
    }
    #[inline]
    fn write(value: f64, out: &mut [u8], profile: &FirmwareProfile, check: Check) -> Result<(), ValueError> {
        W::write(si_to_raw::<W, S>(value, profile, check)?, out);
        Ok(())
    }
    fn describe(key: &'static str, value: f64, profile: &FirmwareProfile, sink: &mut dyn FieldSink) {
        let raw = (value / S::si_per_raw(profile)).round() as i64;
        sink.quantity(key, &raw_key(key, S::SUFFIX), Some(value), raw);
    }
    fn build(key: &'static str, source: &mut dyn FieldSource, profile: &FirmwareProfile) -> Result<f64, FieldError> {
        match build_quantity::<W, S>(key, source, profile)? {
            Some(raw) => Ok(raw as f64 * S::si_per_raw(profile)),
            None => Err(invalid(key, "null is only allowed for fields with a \"do not change\" value")),
        }
    }
    fn close(a: f64, b: f64, profile: &FirmwareProfile) -> bool {
        (a - b).abs() <= 0.5 * S::si_per_raw(profile) * (1.0 + 1e-9) + 1e-12
    }
    fn sample(bits: u64, profile: &FirmwareProfile) -> f64 {
        let (lo, hi) = raw_bounds::<W, S>(Check::Protocol);
        sample_si(bits, lo, hi, S::si_per_raw(profile))
    }
}

/// A physical quantity whose raw `0x7FFF` means "do not change" (firmware ≥ V1.5-2): `None` in Rust, `null` in JSON.
#[derive(Debug, Clone, Copy)]
pub struct OrUnchanged<W, S>(core::marker::PhantomData<(W, S)>);

/// The protocol's "do not change" raw value for 16-bit limit fields.
pub const UNCHANGED_RAW: i64 = 0x7FFF;

impl<W: WireInt, S: Scale> FieldKind for OrUnchanged<W, S> {
    type Value = Option<f64>;
    const LEN: usize = W::LEN;
    #[inline]
    fn read(bytes: &[u8], profile: &FirmwareProfile) -> Option<f64> {
        let raw = W::read(bytes);
        (raw != UNCHANGED_RAW).then(|| raw as f64 * S::si_per_raw(profile))
    }
    #[inline]
    fn write(value: Option<f64>, out: &mut [u8], profile: &FirmwareProfile, check: Check) -> Result<(), ValueError> {
        let raw = match value {
            None => UNCHANGED_RAW,
            Some(v) => {
                let raw = si_to_raw::<W, S>(v, profile, check)?;
                if raw == UNCHANGED_RAW {
                    // The sentinel is not a value; the largest value is one step below it.
                    let step = S::si_per_raw(profile);
                    let (lo, _) = raw_bounds::<W, S>(check);
                    return Err(ValueError::OutOfRange {
                        value: v,
                        min: lo as f64 * step,
                        max: (UNCHANGED_RAW - 1) as f64 * step,
                    });
                }
                raw
            }
        };
        W::write(raw, out);
        Ok(())
    }
    fn describe(key: &'static str, value: Option<f64>, profile: &FirmwareProfile, sink: &mut dyn FieldSink) {
        let raw = value.map_or(UNCHANGED_RAW, |v| (v / S::si_per_raw(profile)).round() as i64);
        sink.quantity(key, &raw_key(key, S::SUFFIX), value, raw);
    }
    fn build(
        key: &'static str,
        source: &mut dyn FieldSource,
        profile: &FirmwareProfile,
    ) -> Result<Option<f64>, FieldError> {
        Ok(build_quantity::<W, S>(key, source, profile)?
            .and_then(|raw| (raw != UNCHANGED_RAW).then(|| raw as f64 * S::si_per_raw(profile))))
    }
    fn close(a: Option<f64>, b: Option<f64>, profile: &FirmwareProfile) -> bool {
        match (a, b) {
            (None, None) => true,
            (Some(a), Some(b)) => Quantity::<W, S>::close(a, b, profile),
            _ => false,
        }
    }
    fn sample(bits: u64, profile: &FirmwareProfile) -> Option<f64> {
        if bits.is_multiple_of(8) {
            return None;
        }
        let (lo, hi) = raw_bounds::<W, S>(Check::Protocol);
        Some(sample_si(bits, lo, hi.min(UNCHANGED_RAW - 1), S::si_per_raw(profile)))
    }
}

macro_rules! scale {
    ($($(#[$doc:meta])* $name:ident: $suffix:literal, $step:expr $(, allowed = ($lo:expr, $hi:expr))?;)*) => {$(
        $(#[$doc])*
        #[derive(Debug, Clone, Copy)]
        pub struct $name;
        impl Scale for $name {
            const SUFFIX: &'static str = $suffix;
            #[inline]
            fn si_per_raw(_profile: &FirmwareProfile) -> f64 { $step }
            $(const ALLOWED_RAW: Option<(i64, i64)> = Some(($lo, $hi));)?
        }
    )*};
}

const RAD_PER_DEG: f64 = core::f64::consts::PI / 180.0;

scale! {
    /// 0.001° per step, as radians (joint angles, Euler angles).
    MilliDegree: "_rad", RAD_PER_DEG * 1e-3;
    /// 0.1° per step, as radians (firmware joint limits).
    DeciDegree: "_rad", RAD_PER_DEG * 0.1;
    /// 0.001 mm per step, as metres.
    Micrometre: "_m", 1e-6;
    /// 1 mm per step, as metres.
    Millimetre: "_m", 1e-3;
    /// 0.001 rad per step.
    MilliRadian: "_rad", 1e-3;
    /// 0.001 rad/s per step.
    MilliRadPerSecond: "_rad_s", 1e-3;
    /// 0.001 rad/s², per step.
    MilliRadPerSecond2: "_rad_s2", 1e-3;
    /// 0.001 m/s per step.
    MilliMetrePerSecond: "_m_s", 1e-3;
    /// 0.001 m/s² per step.
    MilliMetrePerSecond2: "_m_s2", 1e-3;
    /// 0.001 A per step.
    MilliAmpere: "_a", 1e-3;
    /// 0.1 V per step.
    DeciVolt: "_v", 0.1;
    /// 1 °C per step.
    DegreeCelsius: "_c", 1.0;
    /// 0.001 N·m per step (any sign the wire allows).
    MilliNewtonMetre: "_n_m", 1e-3;
    /// 0.001 N·m per step, 0–5 N·m (gripper effort of 0x159).
    GripperEffort: "_n_m", 1e-3, allowed = (0, 5000);
    /// 0.01 rad/s² per step, 0–5 rad/s² (0x475 max joint acceleration).
    JointConfigAccel: "_rad_s2", 1e-2, allowed = (0, 500);
}

/// Max joint speed of 0x473/0x474, whose unit the sources disagree on (protocol section 2.8).
#[derive(Debug, Clone, Copy)]
pub struct JointMaxSpeed;
impl Scale for JointMaxSpeed {
    const SUFFIX: &'static str = "_rad_s";
    #[inline]
    fn si_per_raw(profile: &FirmwareProfile) -> f64 {
        profile.joint_max_speed_rad_s_per_raw
    }
    /// 0–3000 raw, the settable range in every source (piper_sdk: 0–3 rad/s at 0.001 rad/s; section 6.2).
    const ALLOWED_RAW: Option<(i64, i64)> = Some((0, 3000));
}

/// Max joint acceleration of 0x47C, whose unit the sources disagree on (protocol section 2.8).
#[derive(Debug, Clone, Copy)]
pub struct MotorMaxAccel;
impl Scale for MotorMaxAccel {
    const SUFFIX: &'static str = "_rad_s2";
    #[inline]
    fn si_per_raw(profile: &FirmwareProfile) -> f64 {
        profile.motor_max_accel_rad_s2_per_raw
    }
}

// ---------------------------------------------------------------------------------------------
// Integers with no unit, bounded integers, percentages.

/// A unitless integer (index, level, code) within `[LO, HI]` as the protocol allows it.
#[derive(Debug, Clone, Copy)]
pub struct Int<W, const LO: i64, const HI: i64>(core::marker::PhantomData<W>);

/// Any value of a `u8`.
pub type RawU8 = Int<U8, 0, 255>;
/// Any value of a `u16`.
pub type RawU16 = Int<U16, 0, 65535>;

impl<W: WireInt, const LO: i64, const HI: i64> FieldKind for Int<W, LO, HI> {
    type Value = i64;
    const LEN: usize = W::LEN;
    #[inline]
    fn read(bytes: &[u8], _: &FirmwareProfile) -> i64 {
        W::read(bytes)
    }
    #[inline]
    fn write(value: i64, out: &mut [u8], _: &FirmwareProfile, check: Check) -> Result<(), ValueError> {
        let (lo, hi) = match check {
            Check::Protocol => (LO.max(W::MIN), HI.min(W::MAX)),
            Check::WireOnly => (W::MIN, W::MAX),
        };
        if value < lo || value > hi {
            return Err(ValueError::OutOfRange { value: value as f64, min: lo as f64, max: hi as f64 });
        }
        W::write(value, out);
        Ok(())
    }
    fn describe(key: &'static str, value: i64, _: &FirmwareProfile, sink: &mut dyn FieldSink) {
        sink.integer(&format!("{key}_raw"), value);
    }
    fn build(key: &'static str, source: &mut dyn FieldSource, _: &FirmwareProfile) -> Result<i64, FieldError> {
        let rk = format!("{key}_raw");
        let raw = source_integer(source, &rk)?.ok_or(FieldError::Missing { key: rk.clone() })?;
        check_raw_range(&rk, raw, W::MIN, W::MAX)
    }
    fn close(a: i64, b: i64, _: &FirmwareProfile) -> bool {
        a == b
    }
    fn sample(bits: u64, _: &FirmwareProfile) -> i64 {
        sample_raw(bits, LO.max(W::MIN), HI.min(W::MAX))
    }
}

/// A `u8` percentage within `[LO, HI]`.
#[derive(Debug, Clone, Copy)]
pub struct Percent<const LO: i64, const HI: i64>;

impl<const LO: i64, const HI: i64> FieldKind for Percent<LO, HI> {
    type Value = u8;
    const LEN: usize = 1;
    #[inline]
    fn read(bytes: &[u8], _: &FirmwareProfile) -> u8 {
        bytes[0]
    }
    #[inline]
    fn write(value: u8, out: &mut [u8], _: &FirmwareProfile, check: Check) -> Result<(), ValueError> {
        if check == Check::Protocol && ((value as i64) < LO || (value as i64) > HI) {
            return Err(ValueError::OutOfRange { value: value as f64, min: LO as f64, max: HI as f64 });
        }
        out[0] = value;
        Ok(())
    }
    fn describe(key: &'static str, value: u8, _: &FirmwareProfile, sink: &mut dyn FieldSink) {
        sink.quantity(key, &raw_key(key, "_pct"), Some(value as f64), value as i64);
    }
    fn build(key: &'static str, source: &mut dyn FieldSource, _: &FirmwareProfile) -> Result<u8, FieldError> {
        let rk = raw_key(key, "_pct");
        if let Some(raw) = source_integer(source, &rk)? {
            return check_raw_range(&rk, raw, 0, 255).map(|r| r as u8);
        }
        // A value given in its unit is held to what the protocol allows, like every physical field.
        let pct = source_integer(source, key)?.ok_or_else(|| FieldError::Missing { key: key.to_string() })?;
        if pct < LO || pct > HI {
            return Err(invalid(key, format!("{pct} is outside the allowed range [{LO}, {HI}]")));
        }
        Ok(pct as u8)
    }
    fn close(a: u8, b: u8, _: &FirmwareProfile) -> bool {
        a == b
    }
    fn sample(bits: u64, _: &FirmwareProfile) -> u8 {
        sample_raw(bits, LO, HI) as u8
    }
}

// ---------------------------------------------------------------------------------------------
// Enumerations and status bits.

/// A one-byte enumeration with an explicit `Unknown(u8)` for values the protocol does not define.
pub trait ProtocolEnum: Copy + PartialEq + fmt::Debug + Default + 'static {
    fn from_raw(raw: u8) -> Self;
    fn raw(self) -> u8;
    /// snake_case name, `None` for `Unknown`.
    fn label(self) -> Option<&'static str>;
    fn from_label(label: &str) -> Option<Self>;
    /// The defined values (for property tests and help text).
    const DEFINED: &'static [Self];
}

/// Declares a [`ProtocolEnum`].
macro_rules! protocol_enum {
    ($(#[$doc:meta])* $name:ident { $($(#[$vdoc:meta])* $variant:ident = $raw:literal => $label:literal),* $(,)? }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name {
            $($(#[$vdoc])* $variant,)*
            /// A value the protocol document does not define, kept as received.
            Unknown(u8),
        }
        impl Default for $name {
            fn default() -> Self {
                [$($name::$variant),*][0]
            }
        }
        impl $crate::protocol::fields::ProtocolEnum for $name {
            #[inline]
            fn from_raw(raw: u8) -> Self {
                match raw { $($raw => $name::$variant,)* other => $name::Unknown(other) }
            }
            #[inline]
            fn raw(self) -> u8 {
                match self {
                    $($name::$variant => $raw,)*
                    $name::Unknown(r) => r,
                }
            }
            fn label(self) -> Option<&'static str> {
                match self {
                    $($name::$variant => Some($label),)*
                    $name::Unknown(_) => None,
                }
            }
            fn from_label(label: &str) -> Option<Self> {
                match label { $($label => Some($name::$variant),)* _ => None }
            }
            const DEFINED: &'static [Self] = &[$($name::$variant),*];
        }
    };
}
pub(crate) use protocol_enum;

/// Field kind for a [`ProtocolEnum`].
#[derive(Debug, Clone, Copy)]
pub struct Enum<E>(core::marker::PhantomData<E>);

impl<E: ProtocolEnum> FieldKind for Enum<E> {
    type Value = E;
    const LEN: usize = 1;
    #[inline]
    fn read(bytes: &[u8], _: &FirmwareProfile) -> E {
        E::from_raw(bytes[0])
    }
    #[inline]
    fn write(value: E, out: &mut [u8], _: &FirmwareProfile, check: Check) -> Result<(), ValueError> {
        if check == Check::Protocol && value.label().is_none() {
            return Err(ValueError::Undefined { raw: value.raw() });
        }
        out[0] = value.raw();
        Ok(())
    }
    fn describe(key: &'static str, value: E, _: &FirmwareProfile, sink: &mut dyn FieldSink) {
        sink.enumeration(key, &format!("{key}_raw"), value.label(), value.raw() as i64);
    }
    fn build(key: &'static str, source: &mut dyn FieldSource, _: &FirmwareProfile) -> Result<E, FieldError> {
        let rk = format!("{key}_raw");
        if let Some(raw) = source_integer(source, &rk)? {
            return check_raw_range(&rk, raw, 0, 255).map(|r| E::from_raw(r as u8));
        }
        match source.get(key) {
            None => Err(FieldError::Missing { key: key.to_string() }),
            Some(SourceValue::Text(label)) => E::from_label(label).ok_or_else(|| {
                let names: Vec<&str> = E::DEFINED.iter().filter_map(|e| e.label()).collect();
                invalid(key, format!("unknown value \"{label}\"; expected one of {}", names.join(", ")))
            }),
            Some(other) => Err(invalid(key, format!("expected a name, got {other:?}"))),
        }
    }
    fn close(a: E, b: E, _: &FirmwareProfile) -> bool {
        a.raw() == b.raw()
    }
    fn sample(bits: u64, _: &FirmwareProfile) -> E {
        // Defined values only: strict encode refuses `Unknown`; the bytes round trip covers those.
        E::DEFINED[((bits >> 8) % E::DEFINED.len() as u64) as usize]
    }
}

/// A byte of named status bits; undefined bits are kept as received.
pub trait StatusBits: Copy + PartialEq + fmt::Debug + Default + 'static {
    const BITS: &'static [(&'static str, u8)];
    fn from_raw(raw: u8) -> Self;
    fn raw(self) -> u8;
}

/// Declares a [`StatusBits`] byte with one accessor per named bit.
macro_rules! status_bits {
    ($(#[$doc:meta])* $name:ident { $($(#[$bdoc:meta])* $bit:literal => $accessor:ident),* $(,)? }) => {
        $(#[$doc])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
        pub struct $name(pub u8);
        impl $name {
            $($(#[$bdoc])* #[inline] pub fn $accessor(self) -> bool { self.0 & (1 << $bit) != 0 })*
        }
        impl $crate::protocol::fields::StatusBits for $name {
            const BITS: &'static [(&'static str, u8)] = &[$((stringify!($accessor), 1 << $bit)),*];
            #[inline] fn from_raw(raw: u8) -> Self { $name(raw) }
            #[inline] fn raw(self) -> u8 { self.0 }
        }
    };
}
pub(crate) use status_bits;

/// Field kind for a [`StatusBits`] byte.
#[derive(Debug, Clone, Copy)]
pub struct Bits<B>(core::marker::PhantomData<B>);

impl<B: StatusBits> FieldKind for Bits<B> {
    type Value = B;
    const LEN: usize = 1;
    #[inline]
    fn read(bytes: &[u8], _: &FirmwareProfile) -> B {
        B::from_raw(bytes[0])
    }
    #[inline]
    fn write(value: B, out: &mut [u8], _: &FirmwareProfile, _: Check) -> Result<(), ValueError> {
        out[0] = value.raw();
        Ok(())
    }
    fn describe(key: &'static str, value: B, _: &FirmwareProfile, sink: &mut dyn FieldSink) {
        let mut bits = [("", false); 8];
        for (slot, (name, mask)) in bits.iter_mut().zip(B::BITS) {
            *slot = (name, value.raw() & mask != 0);
        }
        sink.flags(key, &format!("{key}_raw"), &bits[..B::BITS.len()], value.raw() as i64);
    }
    fn build(key: &'static str, source: &mut dyn FieldSource, _: &FirmwareProfile) -> Result<B, FieldError> {
        let rk = format!("{key}_raw");
        if let Some(raw) = source_integer(source, &rk)? {
            return check_raw_range(&rk, raw, 0, 255).map(|r| B::from_raw(r as u8));
        }
        if source.get(key).is_none() {
            return Err(FieldError::Missing { key: key.to_string() });
        }
        let mut raw = 0u8;
        for (name, mask) in B::BITS {
            if source.get_flag(key, name).unwrap_or(false) {
                raw |= mask;
            }
        }
        Ok(B::from_raw(raw))
    }
    fn close(a: B, b: B, _: &FirmwareProfile) -> bool {
        a == b
    }
    fn sample(bits: u64, _: &FirmwareProfile) -> B {
        B::from_raw(bits as u8)
    }
}

// ---------------------------------------------------------------------------------------------
// Reserved bytes and text.

/// `N` bytes the protocol reserves, kept as received so that re-encoding reproduces the frame.
#[derive(Debug, Clone, Copy)]
pub struct Reserved<const N: usize>;

impl<const N: usize> FieldKind for Reserved<N> {
    type Value = [u8; N];
    const LEN: usize = N;
    #[inline]
    fn read(bytes: &[u8], _: &FirmwareProfile) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&bytes[..N]);
        out
    }
    #[inline]
    fn write(value: [u8; N], out: &mut [u8], _: &FirmwareProfile, _: Check) -> Result<(), ValueError> {
        out[..N].copy_from_slice(&value);
        Ok(())
    }
    fn describe(_: &'static str, value: [u8; N], _: &FirmwareProfile, sink: &mut dyn FieldSink) {
        sink.reserved(&value);
    }
    fn build(_: &'static str, source: &mut dyn FieldSource, _: &FirmwareProfile) -> Result<[u8; N], FieldError> {
        let mut out = [0u8; N];
        source.take_reserved(&mut out)?;
        Ok(out)
    }
    fn close(a: [u8; N], b: [u8; N], _: &FirmwareProfile) -> bool {
        a == b
    }
    fn sample(bits: u64, _: &FirmwareProfile) -> [u8; N] {
        // Reserved bytes are zero when we send; random ones are covered by the bytes round trip.
        let _ = bits;
        [0u8; N]
    }
}

/// Eight bytes of ASCII text (firmware version fragments), any bytes allowed.
#[derive(Debug, Clone, Copy)]
pub struct Text8;

impl FieldKind for Text8 {
    type Value = [u8; 8];
    const LEN: usize = 8;
    #[inline]
    fn read(bytes: &[u8], _: &FirmwareProfile) -> [u8; 8] {
        let mut out = [0u8; 8];
        out.copy_from_slice(&bytes[..8]);
        out
    }
    #[inline]
    fn write(value: [u8; 8], out: &mut [u8], _: &FirmwareProfile, _: Check) -> Result<(), ValueError> {
        out[..8].copy_from_slice(&value);
        Ok(())
    }
    fn describe(key: &'static str, value: [u8; 8], _: &FirmwareProfile, sink: &mut dyn FieldSink) {
        sink.text(key, &value);
    }
    fn build(key: &'static str, source: &mut dyn FieldSource, _: &FirmwareProfile) -> Result<[u8; 8], FieldError> {
        let hex_key = format!("{key}_hex");
        let text = match source.get(&hex_key) {
            Some(SourceValue::Text(t)) => t,
            Some(other) => return Err(invalid(&hex_key, format!("expected a hex string, got {other:?}"))),
            None => return Err(FieldError::Missing { key: hex_key }),
        };
        let mut out = [0u8; 8];
        super::parse_hex_exact(text, &mut out).map_err(|reason| invalid(&hex_key, reason))?;
        Ok(out)
    }
    fn close(a: [u8; 8], b: [u8; 8], _: &FirmwareProfile) -> bool {
        a == b
    }
    fn sample(bits: u64, _: &FirmwareProfile) -> [u8; 8] {
        bits.to_be_bytes()
    }
}
