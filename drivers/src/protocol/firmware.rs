//! Firmware versions (0x4AF), the per-firmware protocol profile, and the assembly of the version string.

use core::fmt;

use super::MitLayout;

/// A PiPER main-controller software version such as `S-V1.8-6` (major 1, minor 8, build 6).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct FirmwareVersion {
    pub major: u16,
    pub minor: u16,
    pub build: u16,
}

/// Why a firmware version string could not be read.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FirmwareVersionError(pub String);

impl fmt::Display for FirmwareVersionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "`{}` is not a PiPER firmware version; expected the form S-V1.8-6", self.0)
    }
}

impl std::error::Error for FirmwareVersionError {}

fn parse_u16_prefix(s: &[u8]) -> Option<(u16, usize)> {
    let digits = s.iter().take_while(|b| b.is_ascii_digit()).count();
    if digits == 0 || digits > 4 {
        return None;
    }
    let mut v = 0u16;
    for &d in &s[..digits] {
        v = v * 10 + (d - b'0') as u16;
    }
    Some((v, digits))
}

impl FirmwareVersion {
    /// The first firmware with the shifted J2/J3 zero (protocol section 5.4).
    pub const NEW_J2_J3_ZERO: FirmwareVersion = FirmwareVersion { major: 1, minor: 6, build: 3 };
    /// The first firmware with the 12-bit-torque, CRC-less MIT frame and MIT mode code 0x06.
    pub const MIT_12BIT: FirmwareVersion = FirmwareVersion { major: 1, minor: 8, build: 8 };
    /// The version hil_mock reports by default, and the layout the official SDK speaks.
    pub const S_V1_8_6: FirmwareVersion = FirmwareVersion { major: 1, minor: 8, build: 6 };

    /// Parses `S-V1.8-6` at the start of `bytes`; returns the version and the bytes consumed.
    pub fn parse_prefix(bytes: &[u8]) -> Option<(FirmwareVersion, usize)> {
        let rest = bytes.strip_prefix(b"S-V")?;
        let (major, n1) = parse_u16_prefix(rest)?;
        let rest2 = rest[n1..].strip_prefix(b".")?;
        let (minor, n2) = parse_u16_prefix(rest2)?;
        let rest3 = rest2[n2..].strip_prefix(b"-")?;
        let (build, n3) = parse_u16_prefix(rest3)?;
        Some((FirmwareVersion { major, minor, build }, 3 + n1 + 1 + n2 + 1 + n3))
    }

    /// Whether the J2/J3 zero is the one of firmware ≥ S-V1.6-3.
    pub fn has_new_j2_j3_zero(self) -> bool {
        self >= Self::NEW_J2_J3_ZERO
    }

    /// The MIT frame layout this firmware speaks.
    pub fn mit_layout(self) -> MitLayout {
        if self >= Self::MIT_12BIT { MitLayout::Torque12NoCrc } else { MitLayout::Torque8Crc }
    }
}

impl core::str::FromStr for FirmwareVersion {
    type Err = FirmwareVersionError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match FirmwareVersion::parse_prefix(s.trim().as_bytes()) {
            Some((v, n)) if n == s.trim().len() => Ok(v),
            _ => Err(FirmwareVersionError(s.to_string())),
        }
    }
}

impl fmt::Display for FirmwareVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "S-V{}.{}-{}", self.major, self.minor, self.build)
    }
}

/// The protocol details that differ between firmware versions or that the sources disagree on
/// (protocol document section 2.8). The codec takes one with every call; `hvla commission` settles
/// the disputed units on a real arm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FirmwareProfile {
    /// The MIT frame layout (0x15A–0x15F).
    pub mit_layout: MitLayout,
    /// Unit of the max joint speed in 0x473/0x474: 0.001 rad/s per piper_sdk, 0.01 rad/s per the
    /// protocol transcription and pyAgxArm. Default: piper_sdk's.
    pub joint_max_speed_rad_s_per_raw: f64,
    /// Unit of the max acceleration in 0x47C: 0.001 rad/s² per piper_sdk, 0.01 per pyAgxArm.
    /// Default: piper_sdk's. (0x475 is 0.01 rad/s² by consensus and is not configurable.)
    pub motor_max_accel_rad_s2_per_raw: f64,
}

impl FirmwareProfile {
    /// What the official SDK (piper_sdk 0.6.2) speaks: the 8-bit-torque MIT frame and its units.
    pub const SDK_DEFAULT: FirmwareProfile = FirmwareProfile {
        mit_layout: MitLayout::Torque8Crc,
        joint_max_speed_rad_s_per_raw: 1e-3,
        motor_max_accel_rad_s2_per_raw: 1e-3,
    };

    /// The SDK's units with the MIT layout that `version` speaks.
    pub fn for_version(version: FirmwareVersion) -> FirmwareProfile {
        FirmwareProfile { mit_layout: version.mit_layout(), ..Self::SDK_DEFAULT }
    }
}

impl Default for FirmwareProfile {
    fn default() -> Self {
        Self::SDK_DEFAULT
    }
}

/// Collects 0x4AF reply fragments into the firmware's ASCII stream and finds the software version in it.
///
/// Fixed capacity, no allocation: the stream is about 88 bytes (11 frames); later bytes are dropped and counted.
#[derive(Debug, Clone)]
pub struct FirmwareStringAssembler {
    buf: [u8; Self::CAPACITY],
    len: usize,
    dropped_bytes: usize,
}

impl Default for FirmwareStringAssembler {
    fn default() -> Self {
        Self::new()
    }
}

impl FirmwareStringAssembler {
    pub const CAPACITY: usize = 256;

    pub fn new() -> Self {
        Self { buf: [0; Self::CAPACITY], len: 0, dropped_bytes: 0 }
    }

    /// Forgets what was collected; call when sending a new query.
    pub fn reset(&mut self) {
        self.len = 0;
        self.dropped_bytes = 0;
    }

    /// Appends one reply fragment.
    pub fn push(&mut self, fragment: &[u8; 8]) {
        let room = Self::CAPACITY - self.len;
        let n = room.min(8);
        self.buf[self.len..self.len + n].copy_from_slice(&fragment[..n]);
        self.len += n;
        self.dropped_bytes += 8 - n;
    }

    /// The bytes collected so far.
    pub fn bytes(&self) -> &[u8] {
        &self.buf[..self.len]
    }

    /// Bytes that did not fit.
    pub fn dropped_bytes(&self) -> usize {
        self.dropped_bytes
    }

    /// The software version in the stream: the 8 characters from "S-V" on (`S-V1.8-6`), as piper_sdk
    /// reads them. The field is 8 bytes wide in the reply (pyAgxArm: bytes 60–67) and the production
    /// date follows it directly, so the characters are cut, not scanned for digits.
    pub fn software_version(&self) -> Option<FirmwareVersion> {
        let bytes = self.bytes();
        let start = bytes.windows(3).position(|w| w == b"S-V")?;
        let field = bytes.get(start..start + 8)?;
        match FirmwareVersion::parse_prefix(field) {
            Some((version, 8)) => Some(version),
            _ => None,
        }
    }
}
