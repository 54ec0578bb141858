//! Tests of the PLY reader and writer: round trips over every format and type, files on disk,
//! and the errors of malformed input.

use std::path::Path;

use super::header::read_header;
use super::read::{parse_ply, read_ply, read_ply_filtered};
use super::write::{encode_ply, write_ply};
use super::*;

const ALL_TYPES: [ScalarType; 8] = [
    ScalarType::I8,
    ScalarType::U8,
    ScalarType::I16,
    ScalarType::U16,
    ScalarType::I32,
    ScalarType::U32,
    ScalarType::F32,
    ScalarType::F64,
];
const FORMATS: [PlyFormat; 3] = [
    PlyFormat::Ascii,
    PlyFormat::BinaryLittleEndian,
    PlyFormat::BinaryBigEndian,
];

/// Values that each type holds exactly, including the extremes of the integer types.
fn sample_values(t: ScalarType) -> Vec<f64> {
    let (lo, hi) = t.int_range();
    if t.is_integer() {
        vec![lo, hi, 0.0, 1.0, (lo + hi).div_euclid(2.0)]
    } else {
        vec![-1.5, 0.25, 3.0e5, -7.0, 1.0e-3_f32 as f64]
    }
}

fn sample_elements() -> Vec<Element> {
    let mut vertex = Element::new("vertex", 5);
    for t in ALL_TYPES {
        vertex = vertex.with_scalar(&format!("p_{}", t.name()), t, sample_values(t));
    }
    let faces = vec![vec![0.0, 1.0, 2.0], vec![], vec![4.0, 3.0, 2.0, 1.0]];
    let face = Element::new("face", 3)
        .with_list("vertex_indices", ScalarType::U8, ScalarType::I32, &faces)
        .with_list(
            "weights",
            ScalarType::U16,
            ScalarType::F64,
            &[vec![0.5], vec![1.0, 2.0], vec![]],
        )
        .with_scalar("flag", ScalarType::U8, vec![1.0, 0.0, 255.0]);
    vec![vertex, face]
}

fn encode_parse(format: PlyFormat, elements: &[Element]) -> Result<Ply> {
    let bytes = encode_ply(format, &["made by test"], elements)?;
    parse_ply(Path::new("t.ply"), &bytes, &|_, _| true)
}

#[test]
fn round_trip_every_format_and_type() {
    let elements = sample_elements();
    for format in FORMATS {
        let ply = encode_parse(format, &elements).unwrap();
        assert_eq!(ply.header.format, format);
        assert_eq!(ply.header.comments, vec!["made by test".to_string()]);
        assert_eq!(ply.elements, elements, "{format:?}");
        let faces = ply.list("face", "vertex_indices").unwrap();
        assert_eq!(faces.len(), 3);
        assert_eq!(faces.get(2), &[4.0, 3.0, 2.0, 1.0]);
        assert!(faces.get(1).is_empty());
    }
}

#[test]
fn reads_files_from_disk_and_filters_properties() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("a.ply");
    write_ply(&path, PlyFormat::BinaryBigEndian, &[], &sample_elements()).unwrap();
    let header = read_header(&path).unwrap();
    assert_eq!(header.element("vertex").unwrap().count, 5);
    assert_eq!(header.element("face").unwrap().properties.len(), 3);
    let ply = read_ply_filtered(&path, &|e, p| e == "face" && p != "weights").unwrap();
    assert!(ply.element("vertex").unwrap().properties.is_empty());
    assert_eq!(ply.scalar("face", "flag").unwrap(), &[1.0, 0.0, 255.0]);
    assert!(ply.list("face", "weights").is_err());
    assert!(matches!(
        ply.scalar("vertex", "p_float"),
        Err(Error::Invalid { .. })
    ));
    assert!(matches!(
        ply.list("face", "flag"),
        Err(Error::Invalid { .. })
    ));
}

#[test]
fn alternative_type_names_and_crlf_header() {
    let text = "ply\r\nformat ascii 1.0\r\nelement vertex 2\r\nproperty float32 x\r\n\
                property uint8 c\r\nelement face 1\r\nproperty list uint8 uint32 vertex_index\r\n\
                end_header\r\n1.5 7\r\n-2 255\r\n3 0 1 1\r\n";
    let ply = parse_ply(Path::new("t.ply"), text.as_bytes(), &|_, _| true).unwrap();
    assert_eq!(ply.scalar("vertex", "x").unwrap(), &[1.5, -2.0]);
    assert_eq!(ply.scalar("vertex", "c").unwrap(), &[7.0, 255.0]);
    assert_eq!(
        ply.list("face", "vertex_index").unwrap().get(0),
        &[0.0, 1.0, 1.0]
    );
}

fn parse_err(bytes: &[u8]) -> Error {
    parse_ply(Path::new("bad.ply"), bytes, &|_, _| true).unwrap_err()
}

fn assert_format_error(bytes: &[u8], needle: &str) {
    let err = parse_err(bytes);
    let msg = err.to_string();
    assert!(matches!(err, Error::Format { .. }), "{msg}");
    assert!(msg.contains("bad.ply") && msg.contains(needle), "{msg}");
    assert!(!msg.contains('\n'), "{msg}");
}

#[test]
fn huge_counts_are_rejected_before_allocation() {
    for format in FORMATS {
        let header = format!(
            "ply\nformat {} 1.0\nelement vertex 1000000000000\nproperty double x\nend_header\n",
            format.name()
        );
        let mut bytes = header.into_bytes();
        bytes.extend_from_slice(&[b'1'; 64]);
        assert_format_error(&bytes, "declares 1000000000000 rows");
    }
    let overflow = "ply\nformat binary_little_endian 1.0\nelement vertex 18446744073709551615\n\
                    property double x\nend_header\n";
    assert_format_error(overflow.as_bytes(), "declares");
    let mut long_list = b"ply\nformat binary_little_endian 1.0\nelement face 1\n\
                          property list uint int vertex_indices\nend_header\n"
        .to_vec();
    long_list.extend_from_slice(&u32::MAX.to_le_bytes());
    long_list.extend_from_slice(&[0; 16]);
    assert_format_error(&long_list, "runs past the end");
}

#[test]
fn truncated_bodies_are_errors() {
    let elements = sample_elements();
    for format in FORMATS {
        let bytes = encode_ply(format, &[], &elements).unwrap();
        let header_len = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .unwrap()
            + 11;
        // Cut in the middle of the body, and before the last value ("255\n" in ASCII).
        for cut in [header_len + (bytes.len() - header_len) / 2, bytes.len() - 5] {
            let err = parse_err(&bytes[..cut]);
            assert!(
                matches!(err, Error::Format { .. }),
                "{format:?} {cut}: {err}"
            );
        }
    }
}

#[test]
fn malformed_headers_and_values_are_errors() {
    let cases: [(&str, &str); 10] = [
        ("PLY?\n", "no 'ply' magic"),
        (
            "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\n",
            "no 'end_header'",
        ),
        ("ply\nformat ebcdic 1.0\nend_header\n", "unsupported format"),
        ("ply\nelement vertex 1\nend_header\n", "no 'format'"),
        (
            "ply\nformat ascii 1.0\nproperty float x\nend_header\n",
            "before any element",
        ),
        (
            "ply\nformat ascii 1.0\nelement vertex -3\nend_header\n",
            "bad element count",
        ),
        (
            "ply\nformat ascii 1.0\nelement v 1\nproperty quad x\nend_header\n0\n",
            "bad property",
        ),
        (
            "ply\nformat ascii 1.0\nelement v 1\nproperty float x\nproperty int x\nend_header\n",
            "duplicate",
        ),
        (
            "ply\nformat ascii 1.0\nelement v 2\nproperty float x\nend_header\n1.0 abc\n",
            "cannot parse 'abc'",
        ),
        (
            "ply\nformat ascii 1.0\nelement v 1\nproperty uchar x\nend_header\n256\n",
            "cannot parse '256'",
        ),
    ];
    for (text, needle) in cases {
        assert_format_error(text.as_bytes(), needle);
    }
    let list_float_count =
        "ply\nformat ascii 1.0\nelement f 1\nproperty list float int i\nend_header\n";
    assert_format_error(list_float_count.as_bytes(), "bad property");
}

#[test]
fn non_finite_values_are_rejected_on_request() {
    let text = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
                end_header\n1 2\nnan 3\n4 inf\n";
    let ply = parse_ply(Path::new("nan.ply"), text.as_bytes(), &|_, _| true).unwrap();
    assert!(ply.scalar("vertex", "x").unwrap()[1].is_nan());
    let err = ply.finite_scalar("vertex", "x").unwrap_err().to_string();
    assert!(
        err.contains("nan.ply") && err.contains("vertex 1") && err.contains("'x'"),
        "{err}"
    );
    let err = ply.finite_scalar("vertex", "y").unwrap_err().to_string();
    assert!(err.contains("vertex 2") && err.contains("inf"), "{err}");
    assert!(ply.optional_finite_scalar("vertex", "z").unwrap().is_none());
}

#[test]
fn encoder_rejects_unrepresentable_values() {
    let bad = Element::new("v", 1).with_scalar("x", ScalarType::U8, vec![300.0]);
    assert!(encode_ply(PlyFormat::Ascii, &[], &[bad]).is_err());
    let short = Element::new("v", 2).with_scalar("x", ScalarType::F32, vec![1.0]);
    assert!(encode_ply(PlyFormat::Ascii, &[], &[short]).is_err());
}

#[test]
fn missing_file_is_an_io_error() {
    let err = read_ply(Path::new("/nonexistent/x.ply")).unwrap_err();
    assert!(matches!(err, Error::Io { .. }), "{err}");
}
