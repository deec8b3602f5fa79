//! The PiPER firmware version as far as safety needs it: parsing "S-V1.6-3"-style strings and ordering them.
//!
//! The drivers crate has its own firmware type for the protocol; safety depends on none of our crates, so it
//! parses the version string itself. Only the kinematic zero variant depends on it here.

use std::fmt;
use std::str::FromStr;

/// A firmware version `major.minor-patch`, as the arm reports it in 0x4AF (e.g. `S-V1.6-3`).
///
/// Ordered by (major, minor, patch), so `version >= FirmwareVersion::new(1, 6, 3)` reads as in the docs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct FirmwareVersion {
    /// The number after `V`.
    pub major: u16,
    /// The number after the dot.
    pub minor: u16,
    /// The number after the dash.
    pub patch: u16,
}

impl FirmwareVersion {
    /// A version from its three numbers.
    pub const fn new(major: u16, minor: u16, patch: u16) -> Self {
        Self { major, minor, patch }
    }
}

impl fmt::Display for FirmwareVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "S-V{}.{}-{}", self.major, self.minor, self.patch)
    }
}

/// A firmware version string that is not of the form `S-V<major>.<minor>-<patch>`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FirmwareVersionError {
    /// The string as given.
    pub input: String,
}

impl fmt::Display for FirmwareVersionError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "cannot read firmware version {:?}: expected the form `S-V1.6-3` (as 0x4AF reports it); \
             `V1.6-3`, `1.6-3` and `1.6.3` are accepted too",
            self.input
        )
    }
}

impl std::error::Error for FirmwareVersionError {}

impl FromStr for FirmwareVersion {
    type Err = FirmwareVersionError;

    /// Accepts `S-V1.6-3`, `V1.6-3`, `1.6-3` and `1.6.3`, ignoring case, surrounding whitespace and the NUL
    /// padding of the CAN string.
    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let err = || FirmwareVersionError { input: input.to_owned() };
        let s = input.trim_matches(|c: char| c.is_whitespace() || c == '\0');
        let s = s.strip_prefix("S-").or_else(|| s.strip_prefix("s-")).unwrap_or(s);
        let s = s.strip_prefix('V').or_else(|| s.strip_prefix('v')).unwrap_or(s);
        let (major, rest) = s.split_once('.').ok_or_else(err)?;
        let (minor, patch) = rest.split_once('-').or_else(|| rest.split_once('.')).ok_or_else(err)?;
        let num = |t: &str| -> Result<u16, FirmwareVersionError> {
            if t.is_empty() || !t.bytes().all(|b| b.is_ascii_digit()) {
                return Err(err());
            }
            t.parse().map_err(|_| err())
        };
        Ok(Self::new(num(major)?, num(minor)?, num(patch)?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_forms_the_arm_and_docs_use() {
        let v = FirmwareVersion::new(1, 6, 3);
        for s in ["S-V1.6-3", "V1.6-3", "1.6-3", "1.6.3", " s-v1.6-3\0\0", "S-V1.06-3"] {
            assert_eq!(s.parse::<FirmwareVersion>().unwrap(), v, "{s}");
        }
        assert_eq!(v.to_string(), "S-V1.6-3");
        assert!("S-V1.8-10".parse::<FirmwareVersion>().unwrap() > "S-V1.8-9".parse().unwrap());
    }

    #[test]
    fn rejects_garbage_with_a_message_that_shows_the_form() {
        for s in ["", "S-V1", "S-V1.6", "S-V1.x-3", "S-V1.6-3b", "S-V-1.6-3"] {
            let e = s.parse::<FirmwareVersion>().unwrap_err();
            assert!(e.to_string().contains("S-V1.6-3"), "{e}");
        }
    }
}
