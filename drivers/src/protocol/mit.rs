//! MIT joint commands (0x15A–0x15F) in both frame layouts: 8-bit torque + CRC up to S-V1.8-7, 12-bit torque without CRC from S-V1.8-8.
//!
//! Quantization is `floor((x − min)·(2^bits − 1)/(max − min) + 1e-7)` in f64. That is the SDK's
//! truncation except within 1e-7 of a code, and it maps a value that came from decode back to
//! exactly its code (decode's product can land a hair below the code). Unlike the official SDK,
//! values outside a field's range are refused instead of overflowing into neighbouring bits.

use super::fields::{Check, FieldError, FieldSink, FieldSource, SourceValue, ValueError, source_integer};
use super::messages::Payload;
use super::{EncodeError, FirmwareProfile, MitLayout};

/// One MIT field: its width and range.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MitField {
    pub name: &'static str,
    pub raw_name: &'static str,
    pub bits: u32,
    pub min: f64,
    pub max: f64,
}

impl MitField {
    /// Steps over the range.
    #[inline]
    fn steps(&self) -> f64 {
        ((1u32 << self.bits) - 1) as f64
    }

    /// Value → code, refusing values outside the range.
    #[inline]
    pub fn quantize(&self, x: f64) -> Result<u32, ValueError> {
        if !x.is_finite() {
            return Err(ValueError::NotFinite);
        }
        if x < self.min || x > self.max {
            return Err(ValueError::OutOfRange { value: x, min: self.min, max: self.max });
        }
        let code = ((x - self.min) * self.steps() / (self.max - self.min) + 1e-7).floor();
        Ok((code as u32).min((1u32 << self.bits) - 1))
    }

    /// Code → value, the SDK's arithmetic order.
    #[inline]
    pub fn dequantize(&self, code: u32) -> f64 {
        code as f64 * (self.max - self.min) / self.steps() + self.min
    }

    /// One quantization step.
    pub fn step(&self) -> f64 {
        (self.max - self.min) / self.steps()
    }
}

/// Position reference, 16 bits over ±12.5 rad.
pub const P_REF: MitField = MitField { name: "p_ref_rad", raw_name: "p_ref_raw", bits: 16, min: -12.5, max: 12.5 };
/// Velocity reference, 12 bits over ±45 rad/s.
pub const V_REF: MitField = MitField { name: "v_ref_rad_s", raw_name: "v_ref_raw", bits: 12, min: -45.0, max: 45.0 };
/// Stiffness, 12 bits over 0–500 N·m/rad.
pub const KP: MitField = MitField { name: "kp_n_m_per_rad", raw_name: "kp_raw", bits: 12, min: 0.0, max: 500.0 };
/// Damping, 12 bits over ±5 N·m·s/rad.
pub const KD: MitField = MitField { name: "kd_n_m_s_per_rad", raw_name: "kd_raw", bits: 12, min: -5.0, max: 5.0 };
/// Feed-forward torque up to S-V1.8-7: 8 bits over ±8 N·m (the SDK encoder's range since 0.3.3).
pub const T_REF_8BIT: MitField = MitField { name: "t_ref_n_m", raw_name: "t_ref_raw", bits: 8, min: -8.0, max: 8.0 };
/// Feed-forward torque from S-V1.8-8: 12 bits over ±16 N·m.
pub const T_REF_12BIT: MitField =
    MitField { name: "t_ref_n_m", raw_name: "t_ref_raw", bits: 12, min: -16.0, max: 16.0 };

/// The torque field of a layout.
pub fn torque_field(layout: MitLayout) -> MitField {
    match layout {
        MitLayout::Torque8Crc => T_REF_8BIT,
        MitLayout::Torque12NoCrc => T_REF_12BIT,
    }
}

/// The CRC nibble of the old layout: XOR of bytes 0–6, low nibble.
#[inline]
pub fn crc4(data: &[u8; 8]) -> u8 {
    (data[0] ^ data[1] ^ data[2] ^ data[3] ^ data[4] ^ data[5] ^ data[6]) & 0x0F
}

/// 0x15A–0x15F: an MIT command for one joint. T = Kp·(p_ref − θ) + Kd·(v_ref − ω) + t_ref.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MitJointCommand {
    pub p_ref_rad: f64,
    pub v_ref_rad_s: f64,
    pub kp_n_m_per_rad: f64,
    pub kd_n_m_s_per_rad: f64,
    pub t_ref_n_m: f64,
    /// The CRC nibble as received (old layout); `None` computes it when encoding. Ignored by the new layout.
    pub crc_raw: Option<u8>,
}

struct Codes {
    p: u32,
    v: u32,
    kp: u32,
    kd: u32,
    t: u32,
}

fn unpack(data: &[u8; 8], layout: MitLayout) -> Codes {
    let b = |i: usize| data[i] as u32;
    let p = (b(0) << 8) | b(1);
    let v = (b(2) << 4) | (b(3) >> 4);
    let kp = ((b(3) & 0x0F) << 8) | b(4);
    let kd = (b(5) << 4) | (b(6) >> 4);
    let t = match layout {
        MitLayout::Torque8Crc => ((b(6) & 0x0F) << 4) | (b(7) >> 4),
        MitLayout::Torque12NoCrc => ((b(6) & 0x0F) << 8) | b(7),
    };
    Codes { p, v, kp, kd, t }
}

fn pack(c: &Codes, layout: MitLayout, crc_raw: Option<u8>) -> [u8; 8] {
    let mut d = [0u8; 8];
    d[0] = (c.p >> 8) as u8;
    d[1] = c.p as u8;
    d[2] = (c.v >> 4) as u8;
    d[3] = (((c.v & 0x0F) << 4) | (c.kp >> 8)) as u8;
    d[4] = c.kp as u8;
    d[5] = (c.kd >> 4) as u8;
    match layout {
        MitLayout::Torque8Crc => {
            d[6] = (((c.kd & 0x0F) << 4) | (c.t >> 4)) as u8;
            let crc = crc_raw.unwrap_or_else(|| crc4(&d)) & 0x0F;
            d[7] = (((c.t & 0x0F) << 4) as u8) | crc;
        }
        MitLayout::Torque12NoCrc => {
            d[6] = (((c.kd & 0x0F) << 4) | (c.t >> 8)) as u8;
            d[7] = c.t as u8;
        }
    }
    d
}

impl MitJointCommand {
    /// Whether the received CRC nibble matches the payload (always true for the new layout or a computed CRC).
    pub fn crc_valid(&self, profile: &FirmwareProfile) -> bool {
        match (profile.mit_layout, self.crc_raw) {
            (MitLayout::Torque8Crc, Some(crc)) => match self.encode_with(profile, None) {
                Ok(data) => crc4(&data) == crc & 0x0F,
                Err(_) => false,
            },
            _ => true,
        }
    }

    fn encode_with(&self, profile: &FirmwareProfile, crc_raw: Option<u8>) -> Result<[u8; 8], EncodeError> {
        let layout = profile.mit_layout;
        let q = |f: MitField, x: f64| {
            f.quantize(x).map_err(|error| EncodeError::Field { message: Self::NAME, field: f.name, error })
        };
        let codes = Codes {
            p: q(P_REF, self.p_ref_rad)?,
            v: q(V_REF, self.v_ref_rad_s)?,
            kp: q(KP, self.kp_n_m_per_rad)?,
            kd: q(KD, self.kd_n_m_s_per_rad)?,
            t: q(torque_field(layout), self.t_ref_n_m)?,
        };
        Ok(pack(&codes, layout, crc_raw))
    }
}

fn build_field(source: &dyn FieldSource, f: MitField) -> Result<u32, FieldError> {
    if let Some(raw) = source_integer(source, f.raw_name)? {
        if raw < 0 || raw >= (1i64 << f.bits) {
            return Err(FieldError::Invalid {
                key: f.raw_name.to_string(),
                reason: format!("raw value {raw} does not fit {} bits", f.bits),
            });
        }
        return Ok(raw as u32);
    }
    let x = match source.get(f.name) {
        Some(SourceValue::Number(x)) => x,
        Some(SourceValue::Integer(i)) => i as f64,
        Some(other) => {
            return Err(FieldError::Invalid {
                key: f.name.to_string(),
                reason: format!("expected a number, got {other:?}"),
            });
        }
        None => return Err(FieldError::Missing { key: f.name.to_string() }),
    };
    f.quantize(x).map_err(|e| FieldError::Invalid { key: f.name.to_string(), reason: e.to_string() })
}

impl Payload for MitJointCommand {
    const NAME: &'static str = "mit_joint_command";

    #[inline]
    fn decode(data: &[u8; 8], profile: &FirmwareProfile) -> Self {
        let layout = profile.mit_layout;
        let c = unpack(data, layout);
        Self {
            p_ref_rad: P_REF.dequantize(c.p),
            v_ref_rad_s: V_REF.dequantize(c.v),
            kp_n_m_per_rad: KP.dequantize(c.kp),
            kd_n_m_s_per_rad: KD.dequantize(c.kd),
            t_ref_n_m: torque_field(layout).dequantize(c.t),
            crc_raw: match layout {
                MitLayout::Torque8Crc => Some(data[7] & 0x0F),
                MitLayout::Torque12NoCrc => None,
            },
        }
    }

    /// Every value the MIT fields can hold is one the protocol allows, so `check` changes nothing.
    #[inline]
    fn encode_checked(&self, profile: &FirmwareProfile, _check: Check) -> Result<[u8; 8], EncodeError> {
        self.encode_with(profile, self.crc_raw)
    }

    fn describe(&self, profile: &FirmwareProfile, sink: &mut dyn FieldSink) {
        let layout = profile.mit_layout;
        let fields = [
            (P_REF, self.p_ref_rad),
            (V_REF, self.v_ref_rad_s),
            (KP, self.kp_n_m_per_rad),
            (KD, self.kd_n_m_s_per_rad),
            (torque_field(layout), self.t_ref_n_m),
        ];
        for (f, x) in fields {
            // Values come from decode (or a caller): quantize is exact for decoded values.
            let raw = f.quantize(x).map_or(-1, |c| c as i64);
            sink.quantity(f.name, f.raw_name, Some(x), raw);
        }
        if layout == MitLayout::Torque8Crc {
            let crc = self.crc_raw.unwrap_or_else(|| self.encode(profile).map_or(0, |d| d[7] & 0x0F));
            sink.integer("crc_raw", crc as i64);
            sink.derived_bool("crc_valid", self.crc_valid(profile));
        }
    }

    fn build(source: &mut dyn FieldSource, profile: &FirmwareProfile) -> Result<Self, FieldError> {
        let layout = profile.mit_layout;
        let t_field = torque_field(layout);
        let codes = Codes {
            p: build_field(source, P_REF)?,
            v: build_field(source, V_REF)?,
            kp: build_field(source, KP)?,
            kd: build_field(source, KD)?,
            t: build_field(source, t_field)?,
        };
        let crc_raw = match layout {
            MitLayout::Torque8Crc => match source_integer(source, "crc_raw")? {
                Some(c) if (0..16).contains(&c) => Some(c as u8),
                Some(c) => {
                    return Err(FieldError::Invalid {
                        key: "crc_raw".into(),
                        reason: format!("{c} is not a 4-bit value"),
                    });
                }
                None => None,
            },
            MitLayout::Torque12NoCrc => None,
        };
        Ok(Self::decode(&pack(&codes, layout, crc_raw), profile))
    }

    fn approx_eq(&self, other: &Self, profile: &FirmwareProfile) -> bool {
        let t = torque_field(profile.mit_layout);
        let close = |f: MitField, a: f64, b: f64| (a - b).abs() <= f.step() * (1.0 + 1e-9);
        close(P_REF, self.p_ref_rad, other.p_ref_rad)
            && close(V_REF, self.v_ref_rad_s, other.v_ref_rad_s)
            && close(KP, self.kp_n_m_per_rad, other.kp_n_m_per_rad)
            && close(KD, self.kd_n_m_s_per_rad, other.kd_n_m_s_per_rad)
            && close(t, self.t_ref_n_m, other.t_ref_n_m)
    }

    fn sample(next_bits: &mut dyn FnMut() -> u64, profile: &FirmwareProfile) -> Self {
        let mut draw = |f: MitField| {
            let unit = (next_bits() >> 11) as f64 / (1u64 << 53) as f64;
            f.min + unit * (f.max - f.min)
        };
        Self {
            p_ref_rad: draw(P_REF),
            v_ref_rad_s: draw(V_REF),
            kp_n_m_per_rad: draw(KP),
            kd_n_m_s_per_rad: draw(KD),
            t_ref_n_m: draw(torque_field(profile.mit_layout)),
            crc_raw: None,
        }
    }
}
