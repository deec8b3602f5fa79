//! A long random-input run of the decoder, kept out of CI (`#[ignore]`): no panic on any ID, length or bytes.
//!
//! Run: `HVLA_FUZZ_CASES=50000000 cargo test -p hvla-drivers --release --test decode_fuzz -- --ignored --nocapture`
//! (default 20 million cases). cargo-fuzz needs a nightly toolchain, which this project's machines do not
//! have; this is the multi-million-case alternative. It also exercises the describe path that
//! `hvla can decode` uses and checks that every decoded 8-byte frame re-encodes to its own bytes.

use hvla_drivers::protocol::{DecodeError, FieldSink, FirmwareProfile, FrameError, KNOWN_IDS, Message, MitLayout};

struct NullSink(u64);

impl FieldSink for NullSink {
    fn quantity(&mut self, _: &'static str, raw_key: &str, value: Option<f64>, raw: i64) {
        self.0 = self.0.wrapping_add(raw as u64 ^ value.map_or(0, f64::to_bits) ^ raw_key.len() as u64);
    }
    fn integer(&mut self, _: &str, raw: i64) {
        self.0 = self.0.wrapping_add(raw as u64);
    }
    fn enumeration(&mut self, _: &'static str, _: &str, label: Option<&'static str>, raw: i64) {
        self.0 = self.0.wrapping_add(raw as u64 + label.map_or(0, str::len) as u64);
    }
    fn flags(&mut self, _: &'static str, _: &str, bits: &[(&'static str, bool)], raw: i64) {
        self.0 = self.0.wrapping_add(raw as u64 + bits.len() as u64);
    }
    fn reserved(&mut self, bytes: &[u8]) {
        self.0 = self.0.wrapping_add(bytes.len() as u64);
    }
    fn text(&mut self, _: &'static str, bytes: &[u8]) {
        self.0 = self.0.wrapping_add(bytes.len() as u64);
    }
    fn derived_bool(&mut self, _: &'static str, value: bool) {
        self.0 = self.0.wrapping_add(value as u64);
    }
}

#[test]
#[ignore = "long run; see the module comment for the command"]
fn decoder_survives_random_frames() {
    let cases: u64 = std::env::var("HVLA_FUZZ_CASES").ok().and_then(|s| s.parse().ok()).unwrap_or(20_000_000);
    let profiles = [
        FirmwareProfile::SDK_DEFAULT,
        FirmwareProfile { mit_layout: MitLayout::Torque12NoCrc, ..FirmwareProfile::SDK_DEFAULT },
    ];
    let mut state = 0x9E37_79B9_7F4A_7C15u64;
    let mut next = move || {
        // xorshift64*: deterministic, fast, good enough to spread bits.
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        state.wrapping_mul(0x2545_F491_4F6C_DD1D)
    };
    let mut sink = NullSink(0);
    let (mut known, mut unknown, mut errors) = (0u64, 0u64, 0u64);
    let started = std::time::Instant::now();
    for _ in 0..cases {
        let r = next();
        let id =
            if r % 4 == 0 { (r >> 8) as u32 % 0x1000 } else { KNOWN_IDS[(r >> 8) as usize % KNOWN_IDS.len()] as u32 };
        // Mostly 8 bytes, sometimes any length up to 10 (two too many).
        let len = if (r >> 40) % 8 == 0 { ((r >> 44) % 11) as usize } else { 8 };
        let bytes = next().to_be_bytes();
        let extra = [(r >> 48) as u8, (r >> 56) as u8];
        let data: Vec<u8> = bytes.iter().chain(extra.iter()).copied().take(len).collect();
        let profile = &profiles[((r >> 3) & 1) as usize];
        match Message::decode(id, &data, profile) {
            Ok(Message::Unknown(f)) => {
                unknown += 1;
                assert_eq!(f.data(), &data[..]);
            }
            Ok(m) => {
                known += 1;
                m.describe(profile, &mut sink);
                let f = m.encode_verbatim(profile).expect("a decoded frame re-encodes");
                assert_eq!((f.id() as u32, f.data()), (id, &data[..]), "{m:?}");
            }
            Err(DecodeError::Frame(FrameError::NotStandardId { .. } | FrameError::TooLong { .. }))
            | Err(DecodeError::WrongLength { .. }) => errors += 1,
        }
    }
    let secs = started.elapsed().as_secs_f64();
    println!("{cases} cases in {secs:.1} s: {known} known, {unknown} unknown, {errors} refused (checksum {})", sink.0);
    assert_eq!(known + unknown + errors, cases);
}
