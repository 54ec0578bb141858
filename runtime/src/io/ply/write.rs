//! Encoding and writing PLY files.

use std::path::Path;

use super::header::END_HEADER;
use super::{Column, Element, PlyFormat, PropertyKind};
use crate::error::{Error, Result};

/// Encodes `elements` as a PLY file. Column lengths must equal the element counts, and values
/// of integer properties must be integral and in range.
pub fn encode_ply(format: PlyFormat, comments: &[&str], elements: &[Element]) -> Result<Vec<u8>> {
    let mut out = format!("ply\nformat {} 1.0\n", format.name()).into_bytes();
    for c in comments {
        out.extend_from_slice(format!("comment {c}\n").as_bytes());
    }
    for e in elements {
        check_element(e)
            .map_err(|r| Error::Other(format!("PLY encode: element '{}': {r}", e.name)))?;
        out.extend_from_slice(format!("element {} {}\n", e.name, e.count).as_bytes());
        for p in &e.properties {
            let decl = match p.kind {
                PropertyKind::Scalar(t) => t.name().to_string(),
                PropertyKind::List { count, item } => {
                    format!("list {} {}", count.name(), item.name())
                }
            };
            out.extend_from_slice(format!("property {decl} {}\n", p.name).as_bytes());
        }
    }
    out.extend_from_slice(format!("{END_HEADER}\n").as_bytes());
    for e in elements {
        encode_rows(e, format, &mut out);
    }
    Ok(out)
}

/// Writes `elements` to `path` (a temporary file in the same folder, renamed at the end).
pub fn write_ply(
    path: &Path,
    format: PlyFormat,
    comments: &[&str],
    elements: &[Element],
) -> Result<()> {
    let bytes = encode_ply(format, comments, elements)?;
    crate::io::atomic::write_bytes(path, &bytes).map_err(|e| Error::io(path, e))
}

fn check_element(e: &Element) -> std::result::Result<(), String> {
    for p in &e.properties {
        if p.data.rows() != e.count {
            return Err(format!(
                "property '{}' has {} rows, expected {}",
                p.name,
                p.data.rows(),
                e.count
            ));
        }
        let (count_ty, item_ty, values) = match (&p.kind, &p.data) {
            (PropertyKind::Scalar(t), Column::Scalar(v)) => (None, *t, v),
            (PropertyKind::List { count, item }, Column::List { values, .. }) => {
                (Some(*count), *item, values)
            }
            _ => {
                return Err(format!(
                    "property '{}': data does not match its kind",
                    p.name
                ));
            }
        };
        if let (Some(ct), Column::List { offsets, .. }) = (count_ty, &p.data) {
            for w in offsets.windows(2) {
                ct.check((w[1] - w[0]) as f64)
                    .map_err(|r| format!("'{}' list length: {r}", p.name))?;
            }
        }
        for &v in values {
            item_ty.check(v).map_err(|r| format!("'{}': {r}", p.name))?;
        }
    }
    Ok(())
}

fn encode_rows(e: &Element, format: PlyFormat, out: &mut Vec<u8>) {
    let ascii = format == PlyFormat::Ascii;
    for row in 0..e.count {
        for (j, p) in e.properties.iter().enumerate() {
            if ascii && j > 0 {
                out.push(b' ');
            }
            match (&p.kind, &p.data) {
                (PropertyKind::Scalar(t), Column::Scalar(v)) => t.encode(v[row], format, out),
                (PropertyKind::List { count, item }, Column::List { offsets, values }) => {
                    let items = &values[offsets[row]..offsets[row + 1]];
                    count.encode(items.len() as f64, format, out);
                    for &v in items {
                        if ascii {
                            out.push(b' ');
                        }
                        item.encode(v, format, out);
                    }
                }
                _ => unreachable!("checked by check_element"),
            }
        }
        if ascii {
            out.push(b'\n');
        }
    }
}
