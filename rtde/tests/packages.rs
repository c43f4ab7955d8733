//! Byte-exact encoding and decoding of every package type, against vectors
//! computed by hand (rtde.md's examples among them).

#![allow(clippy::field_reassign_with_default)] // tests set a few fields of big state structs

use s2s_rtde::codec::{
    ControllerVersion, Frame, FrameBuffer, FrameError, MessageLevel, NameList, PackageType,
    ProtocolError, Reply, Request, TextMessage, TypeEntry, TypeList, parse_frame,
};
use s2s_rtde::{DataType, InputRecipe, InputState, InputVar, OutputRecipe, OutputVar, RobotState};

fn hex(s: &str) -> Vec<u8> {
    let s: String = s.chars().filter(|c| !c.is_whitespace()).collect();
    (0..s.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
        .collect()
}

fn with_text(head: &str, text: &str) -> Vec<u8> {
    let mut v = hex(head);
    v.extend_from_slice(text.as_bytes());
    v
}

fn enc_req(r: &Request<'_>) -> Vec<u8> {
    let mut b = [0u8; 512];
    let n = r.encode(&mut b).unwrap();
    b[..n].to_vec()
}

fn enc_rep(r: &Reply<'_>) -> Vec<u8> {
    let mut b = [0u8; 512];
    let n = r.encode(&mut b).unwrap();
    b[..n].to_vec()
}

fn frame(bytes: &[u8]) -> Frame<'_> {
    let (f, n) = parse_frame(bytes).unwrap();
    assert_eq!(n, bytes.len());
    f
}

/// Encodes, compares with the vector, decodes the vector, compares back.
fn check_req(r: Request<'_>, bytes: &[u8]) {
    assert_eq!(enc_req(&r), bytes, "{r:?}");
    assert_eq!(Request::from_frame(frame(bytes)).unwrap(), r);
}

fn check_rep(r: Reply<'_>, bytes: &[u8]) {
    assert_eq!(enc_rep(&r), bytes, "{r:?}");
    assert_eq!(Reply::from_frame(frame(bytes)).unwrap(), r);
}

#[test]
fn package_codes_mirror_the_wire() {
    for (t, b) in [
        (PackageType::RequestProtocolVersion, 86),
        (PackageType::GetUrControlVersion, 118),
        (PackageType::TextMessage, 77),
        (PackageType::DataPackage, 85),
        (PackageType::ControlPackageSetupOutputs, 79),
        (PackageType::ControlPackageSetupInputs, 73),
        (PackageType::ControlPackageStart, 83),
        (PackageType::ControlPackagePause, 80),
    ] {
        assert_eq!(t as u8, b);
        assert_eq!(PackageType::from_u8(b), Some(t));
    }
    assert_eq!(PackageType::from_u8(b'X'), None);
}

#[test]
fn v_request_protocol_version() {
    check_req(Request::ProtocolVersion(2), &hex("00 05 56 00 02"));
    check_rep(
        Reply::ProtocolVersion { accepted: true },
        &hex("00 04 56 01"),
    );
    check_rep(
        Reply::ProtocolVersion { accepted: false },
        &hex("00 04 56 00"),
    );
}

#[test]
fn v_get_controller_version() {
    check_req(Request::ControllerVersion, &hex("00 03 76"));
    let v = ControllerVersion {
        major: 5,
        minor: 15,
        bugfix: 0,
        build: 12345,
    };
    check_rep(
        Reply::ControllerVersion(v),
        &hex("00 13 76 00000005 0000000f 00000000 00003039"),
    );
    assert_eq!(v.to_string(), "5.15.0.12345");
    assert_eq!(v.max_frequency(), 500.0);
    assert_eq!(ControllerVersion { major: 3, ..v }.max_frequency(), 125.0);
}

#[test]
fn o_setup_outputs() {
    // 125.0 = 0x405F400000000000; 3 + 8 + 18 = 29 = 0x1d
    let bytes = with_text("00 1d 4f 405f400000000000", "timestamp,actual_q");
    check_req(
        Request::SetupOutputs {
            frequency: 125.0,
            names: NameList("timestamp,actual_q"),
        },
        &bytes,
    );
    // reply: 3 + 1 + 15 = 19
    let bytes = with_text("00 13 4f 01", "DOUBLE,VECTOR6D");
    check_rep(
        Reply::SetupOutputs {
            recipe_id: 1,
            types: TypeList("DOUBLE,VECTOR6D"),
        },
        &bytes,
    );
    // 3 + 1 + 17 = 21 = 0x15 (a trailing comma, tolerated)
    let bytes = with_text("00 15 4f 00", "DOUBLE,NOT_FOUND,");
    let Reply::SetupOutputs { recipe_id, types } = Reply::from_frame(frame(&bytes)).unwrap() else {
        panic!()
    };
    assert_eq!(recipe_id, 0);
    assert_eq!(
        types.iter().collect::<Vec<_>>(),
        [TypeEntry::Type(DataType::Double), TypeEntry::NotFound]
    );
}

#[test]
fn i_setup_inputs() {
    // 3 + 21 = 24 = 0x18
    let bytes = with_text("00 18 49", "input_int_register_24");
    check_req(
        Request::SetupInputs {
            names: NameList("input_int_register_24"),
        },
        &bytes,
    );
    check_rep(
        Reply::SetupInputs {
            recipe_id: 1,
            types: TypeList("INT32"),
        },
        &with_text("00 09 49 01", "INT32"),
    );
    let r = Reply::SetupInputs {
        recipe_id: 0,
        types: TypeList("IN_USE,NOT_FOUND"),
    };
    check_rep(r, &with_text("00 14 49 00", "IN_USE,NOT_FOUND"));
}

#[test]
fn trailing_comma_and_spaces_in_name_lists() {
    let n = NameList("timestamp, actual_q,,");
    assert_eq!(n.iter().collect::<Vec<_>>(), ["timestamp", "actual_q"]);
}

#[test]
fn s_and_p() {
    check_req(Request::Start, &hex("00 03 53"));
    check_rep(Reply::Start { accepted: true }, &hex("00 04 53 01"));
    check_req(Request::Pause, &hex("00 03 50"));
    check_rep(Reply::Pause { accepted: true }, &hex("00 04 50 01"));
}

#[test]
fn m_text_message() {
    let m = TextMessage {
        message: b"hi",
        source: b"s2s",
        level: MessageLevel::Warning,
    };
    let bytes = hex("00 0b 4d 02 6869 03 733273 02");
    check_rep(Reply::Message(m), &bytes);
    check_req(Request::Message(m), &bytes);
    // a length byte pointing past the end is malformed, not a panic
    assert!(matches!(
        Reply::from_frame(frame(&hex("00 06 4d 09 6869"))),
        Err(ProtocolError::PayloadLength { .. })
    ));
}

#[test]
fn u_input_package_from_the_doc() {
    // rtde.md: 00 10 55 01 3ff8000000000000 00000007 = recipe 1, 1.5, 7
    let bytes = hex("00 10 55 01 3ff8000000000000 00000007");
    let recipe = InputRecipe::new(
        1,
        vec![
            InputVar::from_name("input_double_register_24").unwrap(),
            InputVar::from_name("input_int_register_24").unwrap(),
        ],
    );
    let mut inputs = InputState::default();
    inputs.input_double_registers[24] = 1.5;
    inputs.input_int_registers[24] = 7;
    let mut b = [0u8; 64];
    let n = recipe.encode(&inputs, &mut b).unwrap();
    assert_eq!(&b[..n], &bytes[..]);
    let n = recipe
        .encode_values(
            &[s2s_rtde::Value::Double(1.5), s2s_rtde::Value::Int32(7)],
            &mut b,
        )
        .unwrap();
    assert_eq!(&b[..n], &bytes[..]);
    // the server side
    let Request::Data { recipe_id, payload } = Request::from_frame(frame(&bytes)).unwrap() else {
        panic!()
    };
    assert_eq!(recipe_id, 1);
    let mut got = InputState::default();
    recipe.apply(payload, &mut got).unwrap();
    assert_eq!(got, inputs);
}

#[test]
fn u_output_package_every_type() {
    let names = [
        "timestamp",                  // DOUBLE
        "robot_mode",                 // INT32
        "runtime_state",              // UINT32
        "actual_digital_output_bits", // UINT64
        "output_bit_register_64",     // BOOL
        "tool_output_mode",           // UINT8
        "elbow_position",             // VECTOR3D
        "actual_q",                   // VECTOR6D
        "joint_mode",                 // VECTOR6INT32
    ];
    let vars: Vec<OutputVar> = names
        .iter()
        .map(|n| OutputVar::from_name(n).unwrap())
        .collect();
    let recipe = OutputRecipe::new(3, 500.0, vars);
    assert_eq!(
        recipe.types_string(),
        "DOUBLE,INT32,UINT32,UINT64,BOOL,UINT8,VECTOR3D,VECTOR6D,VECTOR6INT32"
    );
    let mut s = RobotState::default();
    s.timestamp = 2.0;
    s.robot_mode = -1;
    s.runtime_state = 2;
    s.actual_digital_output_bits = 0x0102_0304_0506_0708;
    s.output_bit_registers = 1 << 64;
    s.tool_output_mode = 9;
    s.elbow_position = [1.0, -1.0, 0.5];
    s.actual_q = [0.0, 1.0, 2.0, -2.0, 0.25, 1e-3];
    s.joint_mode = [253, 253, 253, 253, 253, -1];
    let expected = hex(concat!(
        "00 7e 55 03",
        "4000000000000000",
        "ffffffff",
        "00000002",
        "0102030405060708",
        "01",
        "09",
        "3ff0000000000000 bff0000000000000 3fe0000000000000",
        "0000000000000000 3ff0000000000000 4000000000000000 c000000000000000 3fd0000000000000 3f50624dd2f1a9fc",
        "000000fd 000000fd 000000fd 000000fd 000000fd ffffffff",
    ));
    // 3 + 1 + 8 + 4 + 4 + 8 + 1 + 1 + 24 + 48 + 24 = 126 = 0x7e
    assert_eq!(expected.len(), 0x7e);
    let mut b = [0u8; 256];
    let n = recipe.encode(&s, &InputState::default(), &mut b).unwrap();
    assert_eq!(&b[..n], &expected[..]);
    let Reply::Data { recipe_id, payload } = Reply::from_frame(frame(&expected)).unwrap() else {
        panic!()
    };
    assert_eq!(recipe_id, 3);
    let mut got = RobotState::default();
    recipe.decode_into(payload, &mut got).unwrap();
    assert_eq!(got, s);
}

#[test]
fn framing_separates_incomplete_from_malformed() {
    let mut fb = FrameBuffer::new();
    let v = hex("00 13 76 00000005 0000000f 00000000 00003039 00 04 56 01");
    // byte by byte: Incomplete until the whole first frame is there
    for (i, b) in v.iter().enumerate() {
        fb.extend_from_slice(&[*b]);
        match fb.next_frame() {
            Err(FrameError::Incomplete { .. }) => assert!(i != 18, "frame complete at 19 bytes"),
            Ok(f) => {
                assert!(i == 18 || i == 22);
                assert!(Reply::from_frame(f).is_ok());
            }
            Err(e) => panic!("{e}"),
        }
    }
    assert!(matches!(
        fb.next_frame(),
        Err(FrameError::Incomplete { needed: 3 })
    ));
    // size smaller than the header
    let mut fb = FrameBuffer::new();
    fb.extend_from_slice(&hex("00 02 56"));
    assert_eq!(
        fb.next_frame(),
        Err(FrameError::Protocol(ProtocolError::SizeTooSmall(2)))
    );
    // unknown type byte: malformed as soon as the header is there
    let mut fb = FrameBuffer::new();
    fb.extend_from_slice(&hex("ff ff 58"));
    assert_eq!(
        fb.next_frame(),
        Err(FrameError::Protocol(ProtocolError::UnknownPackageType(
            0x58
        )))
    );
    // wrong payload length for the type
    assert!(matches!(
        Request::from_frame(frame(&hex("00 06 56 00 02 00"))),
        Err(ProtocolError::PayloadLength { .. })
    ));
    assert!(matches!(
        Reply::from_frame(frame(&hex("00 05 53 01 01"))),
        Err(ProtocolError::PayloadLength { .. })
    ));
    // names that are not text
    assert_eq!(
        Request::from_frame(frame(&hex("00 05 49 ff fe"))),
        Err(ProtocolError::NotText)
    );
}

#[test]
fn data_package_length_and_bool_checks() {
    let recipe = OutputRecipe::new(
        1,
        500.0,
        vec![OutputVar::from_name("output_bit_register_70").unwrap()],
    );
    let mut s = RobotState::default();
    assert!(matches!(
        recipe.decode_into(&[1, 0], &mut s),
        Err(ProtocolError::RecipeLength {
            expected: 1,
            got: 2,
            ..
        })
    ));
    assert!(matches!(
        recipe.decode_into(&[2], &mut s),
        Err(ProtocolError::BadValue(_))
    ));
    recipe.decode_into(&[1], &mut s).unwrap();
    assert_eq!(s.output_bit_registers, 1 << 70);
    let input = InputRecipe::new(
        1,
        vec![
            InputVar::from_name("input_int_register_30").unwrap(),
            InputVar::from_name("input_bit_register_64").unwrap(),
        ],
    );
    let mut i = InputState::default();
    // a bad BOOL changes nothing
    assert!(input.apply(&[0, 0, 0, 5, 7], &mut i).is_err());
    assert_eq!(i, InputState::default());
}

#[test]
fn buffer_too_small_is_an_error_not_a_panic() {
    let mut b = [0u8; 4];
    assert!(
        Request::SetupInputs {
            names: NameList("input_int_register_24")
        }
        .encode(&mut b)
        .is_err()
    );
    assert!(Request::Start.encode(&mut b[..2]).is_err());
    assert_eq!(Request::Start.encode(&mut b), Ok(3));
}
