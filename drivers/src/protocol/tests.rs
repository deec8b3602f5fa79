//! Codec tests: property round trips over every message, hand-checked vectors and the error paths.

use proptest::prelude::*;

use super::*;

const PROFILES: [FirmwareProfile; 2] = [
    FirmwareProfile::SDK_DEFAULT,
    FirmwareProfile { mit_layout: MitLayout::Torque12NoCrc, ..FirmwareProfile::SDK_DEFAULT },
];

fn frame(id: u16, data: [u8; 8]) -> Frame {
    Frame::from_payload(id, data)
}

fn decode8(id: u16, data: [u8; 8]) -> Message {
    Message::decode(id as u32, &data, &FirmwareProfile::SDK_DEFAULT).expect("known 8-byte frame decodes")
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 4096, ..ProptestConfig::default() })]

    /// Random bytes → decode → encode → the same bytes, for every known ID and both MIT layouts.
    #[test]
    fn bytes_round_trip_for_every_known_id(index in 0usize..KNOWN_IDS.len(), data in any::<[u8; 8]>(), p in 0usize..2) {
        let id = KNOWN_IDS[index];
        let profile = &PROFILES[p];
        let message = Message::decode(id as u32, &data, profile).unwrap();
        prop_assert_ne!(message.name(), "unknown");
        let encoded = message.encode_verbatim(profile).unwrap();
        prop_assert_eq!(encoded, frame(id, data), "{} did not re-encode to its bytes", message.name());
    }

    /// Random field values → encode → decode → equal within the quantization step.
    #[test]
    fn values_round_trip_for_every_message(index in 0usize..KNOWN_IDS.len(), bits in prop::collection::vec(any::<u64>(), 16), p in 0usize..2) {
        let id = KNOWN_IDS[index];
        let profile = &PROFILES[p];
        let mut it = bits.into_iter().cycle();
        let Some(message) = Message::sample(id, &mut || it.next().unwrap_or(0), profile) else {
            // 0x4AF has no numeric fields; the bytes round trip covers it.
            prop_assert_eq!(id, 0x4AF);
            return Ok(());
        };
        let encoded = message.encode(profile).unwrap();
        prop_assert_eq!(encoded.id(), id);
        let decoded = Message::decode_frame(&encoded, profile).unwrap();
        prop_assert!(decoded.approx_eq(&message, profile), "{message:?} came back as {decoded:?}");
        // Encoding a decoded message is exact.
        prop_assert_eq!(decoded.encode(profile).unwrap(), encoded);
    }

    /// Any ID, any length: decode returns, never panics, and unknown IDs are values.
    #[test]
    fn decode_never_panics(id in 0u32..0x1000, data in prop::collection::vec(any::<u8>(), 0..12)) {
        for profile in &PROFILES {
            match Message::decode(id, &data, profile) {
                Ok(Message::Unknown(f)) => {
                    prop_assert!(Message::name_for_id(id as u16).is_none());
                    prop_assert_eq!(f.data(), &data[..]);
                }
                Ok(m) => prop_assert_eq!(m.id() as u32, id),
                Err(DecodeError::Frame(FrameError::NotStandardId { .. })) => prop_assert!(id > 0x7FF),
                Err(DecodeError::Frame(FrameError::TooLong { len })) => prop_assert!(len > 8),
                Err(DecodeError::WrongLength { len, .. }) => prop_assert_ne!(len, 8),
            }
        }
    }
}

#[test]
fn every_known_id_has_a_name_and_a_unique_message_name() {
    let mut names: Vec<&str> = MESSAGE_NAMES.iter().map(|(n, _, _)| *n).collect();
    let before = names.len();
    names.sort_unstable();
    names.dedup();
    assert_eq!(names.len(), before, "message names must be unique");
    for &id in KNOWN_IDS {
        assert!(Message::name_for_id(id).is_some(), "0x{id:03X}");
    }
    // The IDs issue 2 lists, all decoded as known messages.
    let required = [
        0x2A1, 0x2A2, 0x2A3, 0x2A4, 0x2A5, 0x2A6, 0x2A7, 0x2A8, 0x251, 0x256, 0x261, 0x266, 0x473, 0x476, 0x478, 0x47B,
        0x47C, 0x47E, 0x4AF, 0x150, 0x151, 0x152, 0x153, 0x154, 0x155, 0x156, 0x157, 0x158, 0x159, 0x15A, 0x15F, 0x470,
        0x471, 0x472, 0x474, 0x475, 0x477, 0x479, 0x47A, 0x47D, 0x191, 0x121,
    ];
    for id in required {
        assert!(KNOWN_IDS.contains(&id), "0x{id:03X} missing");
    }
}

#[test]
fn protocol_document_sequences_encode_as_written() {
    let p = &FirmwareProfile::SDK_DEFAULT;
    // Section 3.1: enable all joints.
    let enable =
        Message::MotorEnable(MotorEnable { motor: MotorSelect::All, command: EnableCommand::Enable, reserved: [0; 6] });
    assert_eq!(enable.encode(p).unwrap(), frame(0x471, [0x07, 0x02, 0, 0, 0, 0, 0, 0]));
    // Section 1 of SPEC: streaming mode 01 01 <speed> 00.
    let mode = Message::ModeControl(ModeControl {
        control_mode: ControlMode::CanCommand,
        move_mode: MoveMode::MoveJ,
        speed_pct: 100,
        follow_mode: FollowMode::PositionVelocity,
        offline_dwell: 0,
        installation: InstallationPosition::Unchanged,
        reserved: [0; 2],
    });
    assert_eq!(mode.encode(p).unwrap(), frame(0x151, [0x01, 0x01, 100, 0, 0, 0, 0, 0]));
    // Firmware e-stop and the arm-dropping "resume".
    let mut stop = MotionControl { emergency_stop: EmergencyStopCommand::EmergencyStop, ..Default::default() };
    assert_eq!(Message::MotionControl(stop).encode(p).unwrap(), frame(0x150, [1, 0, 0, 0, 0, 0, 0, 0]));
    stop.emergency_stop = EmergencyStopCommand::ResumeResetDropsArm;
    assert_eq!(Message::MotionControl(stop).encode(p).unwrap(), frame(0x150, [2, 0, 0, 0, 0, 0, 0, 0]));
    // Firmware query.
    assert_eq!(Message::FirmwareQuery.encode(p).unwrap(), frame(0x4AF, FIRMWARE_QUERY_PAYLOAD));
    // 0x191 mode 1: leader goes home.
    let home = Message::LeaderHomeRequest(LeaderHomeRequest::new(LeaderHomeMode::LeaderHome));
    assert_eq!(home.encode(p).unwrap(), frame(0x191, [1, 1, 1, 0, 0, 0, 0, 0]));
    assert_eq!(LeaderHomeRequest::new(LeaderHomeMode::BothHome).mode(), Some(LeaderHomeMode::BothHome));
}

#[test]
fn joint_angles_are_signed_millidegrees_big_endian() {
    // J1 = 90°, J2 = −0.001°.
    let data = [0x00, 0x01, 0x5F, 0x90, 0xFF, 0xFF, 0xFF, 0xFF];
    let Message::JointFeedback12(j) = decode8(0x2A5, data) else { panic!("wrong message") };
    assert!((j.j1_rad - core::f64::consts::FRAC_PI_2).abs() < 1e-12);
    assert!((j.j2_rad + 1e-3_f64.to_radians()).abs() < 1e-15);
    let target = Message::JointTarget12(j).encode(&FirmwareProfile::SDK_DEFAULT).unwrap();
    assert_eq!(target, frame(0x155, data));
}

#[test]
fn status_bits_and_unknown_enums_are_kept() {
    let Message::ArmStatus(s) = decode8(0x2A1, [0x01, 0x07, 0x01, 0x00, 0x01, 0x05, 0b0010_0001, 0b1100_0010]) else {
        panic!()
    };
    assert_eq!(s.control_mode, ControlMode::CanCommand);
    assert_eq!(s.arm_status, ArmStatusCode::Collision);
    assert_eq!(s.move_mode, MoveMode::MoveJ);
    assert!(s.angle_limit_exceeded.j1() && s.angle_limit_exceeded.j6() && !s.angle_limit_exceeded.j2());
    assert!(s.communication_error.j2() && !s.communication_error.j1());
    // Reserved bits 6–7 survive.
    assert_eq!(s.communication_error.0, 0b1100_0010);
    let Message::ArmStatus(u) = decode8(0x2A1, [0x42, 0x99, 0, 0, 0, 0, 0, 0]) else { panic!() };
    assert_eq!(u.control_mode, ControlMode::Unknown(0x42));
    assert_eq!(u.arm_status, ArmStatusCode::Unknown(0x99));

    let Message::MotorLowSpeedFeedback(joint, low) = decode8(0x263, [0x01, 0xF4, 0xFF, 0xF6, 0xFE, 0x40, 0, 10]) else {
        panic!()
    };
    assert_eq!(joint.get(), 3);
    assert!((low.supply_voltage_v - 50.0).abs() < 1e-9);
    assert_eq!(low.driver_temperature_c, -10.0);
    assert_eq!(low.motor_temperature_c, -2.0);
    assert!(low.status.driver_enabled() && !low.status.collision_protection_triggered());
    assert!((low.bus_current_a - 0.010).abs() < 1e-12);
}

#[test]
fn encoding_refuses_what_the_field_cannot_carry() {
    let p = &FirmwareProfile::SDK_DEFAULT;
    let mit = |p_ref_rad: f64| {
        Message::MitJointCommand(
            JointIndex::new(1).unwrap(),
            MitJointCommand { p_ref_rad, kp_n_m_per_rad: 10.0, kd_n_m_s_per_rad: 0.8, ..Default::default() },
        )
    };
    let err = mit(12.6).encode(p).unwrap_err();
    assert_eq!(err.to_string(), "mit_joint_command.p_ref_rad: 12.6 is outside the allowed range [-12.5, 12.5]");
    assert!(mit(-12.5).encode(p).is_ok() && mit(12.5).encode(p).is_ok());
    assert!(matches!(
        mit(f64::NAN).encode(p),
        Err(EncodeError::Field { field: "p_ref_rad", error: ValueError::NotFinite, .. })
    ));

    let mut mode = ModeControl { speed_pct: 101, ..Default::default() };
    let err = Message::ModeControl(mode).encode(p).unwrap_err();
    assert!(matches!(err, EncodeError::Field { field: "speed_pct", .. }), "{err}");
    mode.speed_pct = 100;
    assert!(Message::ModeControl(mode).encode(p).is_ok());

    // An angle beyond the i32 range of 0.001° steps (±2147483.647° ≈ ±37480 rad).
    let far = Joints12 { j1_rad: 40_000.0, j2_rad: 0.0 };
    let err = Message::JointTarget12(far).encode(p).unwrap_err();
    assert!(matches!(err, EncodeError::Field { field: "j1_rad", .. }), "{err}");
    // Joint limits are not the codec's business: 10 rad is representable and encodes.
    assert!(Message::JointTarget12(Joints12 { j1_rad: 10.0, j2_rad: -10.0 }).encode(p).is_ok());

    let grip = GripperCommand { effort_n_m: 5.5, ..Default::default() };
    assert!(matches!(Message::GripperCommand(grip).encode(p), Err(EncodeError::Field { field: "effort_n_m", .. })));
    let limits = SetMotorLimits { max_angle_rad: Some(f64::INFINITY), ..Default::default() };
    assert!(matches!(
        Message::SetMotorLimits(limits).encode(p),
        Err(EncodeError::Field { field: "max_angle_rad", .. })
    ));
}

#[test]
fn frame_errors_are_named() {
    let p = &FirmwareProfile::SDK_DEFAULT;
    assert_eq!(
        Message::decode(0x2A5, &[0; 7], p).unwrap_err(),
        DecodeError::WrongLength { id: 0x2A5, message: "joint_feedback_12", len: 7 }
    );
    assert!(matches!(
        Message::decode(0x800, &[0; 8], p),
        Err(DecodeError::Frame(FrameError::NotStandardId { id: 0x800 }))
    ));
    assert!(matches!(Message::decode(0x2A5, &[0; 9], p), Err(DecodeError::Frame(FrameError::TooLong { len: 9 }))));
    // 0x422 (firmware upgrade, DLC 1) is not something hvla speaks: an unknown value, not an error.
    let m = Message::decode(0x422, &[0x01], p).unwrap();
    assert_eq!(m.name(), "unknown");
    assert_eq!(m.encode(p).unwrap().data(), &[0x01]);
}

#[test]
fn forbidden_values_decode_and_re_encode_verbatim_but_are_not_sent() {
    let p = &FirmwareProfile::SDK_DEFAULT;
    let data = [0x01, 0x01, 139, 0, 0, 0, 0, 0];
    let m = decode8(0x151, data);
    let Message::ModeControl(mode) = m else { panic!() };
    assert_eq!(mode.speed_pct, 139);
    assert!(m.encode(p).is_err(), "hvla never sends a speed over 100 %");
    assert_eq!(m.encode_verbatim(p).unwrap(), frame(0x151, data));
}

#[test]
fn firmware_query_versus_reply_fragment() {
    assert_eq!(decode8(0x4AF, FIRMWARE_QUERY_PAYLOAD), Message::FirmwareQuery);
    let Message::FirmwareFragment(f) = decode8(0x4AF, *b"S-V1.8-6") else { panic!() };
    assert_eq!(&f.text, b"S-V1.8-6");
    // Almost the query, but not quite: a fragment.
    assert!(matches!(decode8(0x4AF, [0x01, 0, 0, 0, 0, 0, 0, 1]), Message::FirmwareFragment(_)));
}

#[test]
fn firmware_string_assembly_finds_the_software_version() {
    // pyAgxArm's layout: hardware version at 0, software version at 60–67, production date right after.
    let mut stream = [0u8; 88];
    stream[..8].copy_from_slice(b"H-V1.2-1");
    stream[32..38].copy_from_slice(b"ARM_MC");
    stream[60..74].copy_from_slice(b"S-V1.8-6250101");
    let mut asm = FirmwareStringAssembler::new();
    let mut first_seen_after = None;
    for (i, chunk) in stream.chunks(8).enumerate() {
        asm.push(chunk.try_into().unwrap());
        if first_seen_after.is_none() && asm.software_version().is_some() {
            first_seen_after = Some(i + 1);
        }
    }
    assert_eq!(asm.software_version(), Some(FirmwareVersion::S_V1_8_6));
    // Bytes 60–67 are complete after the 9th fragment.
    assert_eq!(first_seen_after, Some(9));

    let mut asm = FirmwareStringAssembler::new();
    asm.push(b"xxxS-V1.");
    assert_eq!(asm.software_version(), None, "incomplete");
    asm.push(b"6-3\0\0\0\0\0");
    assert_eq!(asm.software_version().unwrap().to_string(), "S-V1.6-3");
    asm.reset();
    asm.push(b"S-V1.x-3");
    assert_eq!(asm.software_version(), None, "malformed");
    for _ in 0..100 {
        asm.push(b"overflow");
    }
    assert!(asm.dropped_bytes() > 0);
}

#[test]
fn firmware_versions_select_layout_and_zero() {
    let v: FirmwareVersion = "S-V1.8-7".parse().unwrap();
    assert_eq!(v.mit_layout(), MitLayout::Torque8Crc);
    assert_eq!("S-V1.8-8".parse::<FirmwareVersion>().unwrap().mit_layout(), MitLayout::Torque12NoCrc);
    assert_eq!("S-V1.10-1".parse::<FirmwareVersion>().unwrap().mit_layout(), MitLayout::Torque12NoCrc);
    assert!(!"S-V1.6-2".parse::<FirmwareVersion>().unwrap().has_new_j2_j3_zero());
    assert!("S-V1.6-3".parse::<FirmwareVersion>().unwrap().has_new_j2_j3_zero());
    for bad in ["", "V1.8-6", "S-V1.8", "S-V1.8-", "S-Vx.8-6", "S-V1.8-6x"] {
        assert!(bad.parse::<FirmwareVersion>().is_err(), "{bad}");
    }
}

/// The S-V1.8-8 MIT layout is derived by hand from the protocol document's bit table (section 2.3):
/// 12-bit T_ff over ±16 N·m in byte 6 low nibble (bits 11..8) and byte 7 (bits 7..0), no CRC.
/// UNVERIFIED against a real arm; the daemon refuses MIT on this firmware until commissioning checks it.
#[test]
fn mit_new_layout_hand_derived_vector_unverified() {
    let profile = FirmwareProfile { mit_layout: MitLayout::Torque12NoCrc, ..FirmwareProfile::SDK_DEFAULT };
    let cmd = MitJointCommand {
        p_ref_rad: 1.0,
        v_ref_rad_s: -2.0,
        kp_n_m_per_rad: 10.0,
        kd_n_m_s_per_rad: 0.8,
        t_ref_n_m: 3.0,
        crc_raw: None,
    };
    // The arithmetic, written out: code = floor((x − min)·(2^bits − 1)/(max − min) + 1e-7).
    let p = ((1.0 + 12.5) * 65535.0 / 25.0 + 1e-7_f64).floor() as u32; // 35388.9 → 35388
    let v = ((-2.0 + 45.0) * 4095.0 / 90.0 + 1e-7_f64).floor() as u32; // 1956
    let kp = ((10.0 - 0.0) * 4095.0 / 500.0 + 1e-7_f64).floor() as u32; // 81
    let kd = ((0.8 + 5.0) * 4095.0 / 10.0 + 1e-7_f64).floor() as u32; // 2375
    let t = ((3.0 + 16.0) * 4095.0 / 32.0 + 1e-7_f64).floor() as u32; // 2431
    assert_eq!((p, v, kp, kd, t), (35388, 1956, 81, 2375, 2431));
    let expected = [
        (p >> 8) as u8,
        p as u8,
        (v >> 4) as u8,
        (((v & 0xF) << 4) | (kp >> 8)) as u8,
        kp as u8,
        (kd >> 4) as u8,
        (((kd & 0xF) << 4) | (t >> 8)) as u8,
        t as u8,
    ];
    assert_eq!(expected, [0x8A, 0x3C, 0x7A, 0x40, 0x51, 0x94, 0x79, 0x7F]);
    let m = Message::MitJointCommand(JointIndex::new(4).unwrap(), cmd);
    assert_eq!(m.encode(&profile).unwrap(), frame(0x15D, expected));
    // The same command in the old layout: T_ref 8 bits over ±8, CRC nibble = XOR of bytes 0–6.
    let old = m.encode(&FirmwareProfile::SDK_DEFAULT).unwrap();
    let t8 = ((3.0 + 8.0) * 255.0 / 16.0 + 1e-7_f64).floor() as u8; // 175 = 0xAF
    assert_eq!(old.data()[6], ((kd & 0xF) << 4) as u8 | (t8 >> 4));
    let crc = old.data()[..7].iter().fold(0u8, |a, b| a ^ b) & 0x0F;
    assert_eq!(old.data()[7], ((t8 & 0xF) << 4) | crc);
    // 16 N·m fits the new layout and not the old.
    let strong = MitJointCommand { t_ref_n_m: 16.0, ..cmd };
    assert!(Message::MitJointCommand(JointIndex::new(1).unwrap(), strong).encode(&profile).is_ok());
    assert!(
        Message::MitJointCommand(JointIndex::new(1).unwrap(), strong).encode(&FirmwareProfile::SDK_DEFAULT).is_err()
    );
}

#[test]
fn mit_crc_is_checked_and_kept() {
    let p = &FirmwareProfile::SDK_DEFAULT;
    let good = MitJointCommand { p_ref_rad: 0.5, kp_n_m_per_rad: 10.0, kd_n_m_s_per_rad: 0.8, ..Default::default() };
    let f = Message::MitJointCommand(JointIndex::new(2).unwrap(), good).encode(p).unwrap();
    let Message::MitJointCommand(_, back) = Message::decode_frame(&f, p).unwrap() else { panic!() };
    assert!(back.crc_valid(p));
    let mut bad = *f.data().first_chunk::<8>().unwrap();
    bad[7] ^= 0x01;
    let Message::MitJointCommand(_, broken) = Message::decode(0x15B, &bad, p).unwrap() else { panic!() };
    assert!(!broken.crc_valid(p));
    assert_eq!(Message::MitJointCommand(JointIndex::new(2).unwrap(), broken).encode(p).unwrap().data(), &bad);
}

#[test]
fn unchanged_sentinel_reads_as_none() {
    let Message::SetMotorLimits(l) = decode8(0x474, [3, 0x7F, 0xFF, 0xF9, 0x5A, 0x7F, 0xFF, 0]) else { panic!() };
    assert_eq!(l.motor, MotorSelect::J3);
    assert_eq!(l.max_angle_rad, None);
    assert!((l.min_angle_rad.unwrap() - (-170.2f64).to_radians()).abs() < 1e-9);
    assert_eq!(l.max_speed_rad_s, None);
}

#[test]
fn profile_units_apply_to_disputed_fields() {
    let data = [1, 0x05, 0xDC, 0xFA, 0x24, 0x0B, 0xB8, 0];
    let Message::MotorLimitsFeedback(sdk) = decode8(0x473, data) else { panic!() };
    assert!((sdk.max_angle_rad - 150f64.to_radians()).abs() < 1e-9);
    assert!((sdk.min_angle_rad + 150f64.to_radians()).abs() < 1e-9);
    assert!((sdk.max_speed_rad_s - 3.0).abs() < 1e-12);
    let centi = FirmwareProfile { joint_max_speed_rad_s_per_raw: 1e-2, ..FirmwareProfile::SDK_DEFAULT };
    let Ok(Message::MotorLimitsFeedback(alt)) = Message::decode(0x473, &data, &centi) else { panic!() };
    assert!((alt.max_speed_rad_s - 30.0).abs() < 1e-9);
}
