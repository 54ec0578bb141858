//! The PLY header: format line, comments, element and property declarations.

use std::io::Read;
use std::path::Path;

use super::{PlyFormat, PropertyKind, ScalarType};
use crate::error::{Error, Result};

/// Largest header accepted, bytes. Real headers are far smaller (a 3DGS header is ~1.5 kB).
pub const MAX_HEADER_BYTES: usize = 1 << 20;

/// The line that ends a PLY header.
pub(super) const END_HEADER: &str = "end_header";

/// A property declared in the header.
#[derive(Clone, Debug, PartialEq)]
pub struct PropertyDef {
    pub name: String,
    pub kind: PropertyKind,
}

/// An element declared in the header: `count` rows of `properties`.
#[derive(Clone, Debug, PartialEq)]
pub struct ElementDef {
    pub name: String,
    pub count: usize,
    pub properties: Vec<PropertyDef>,
}

impl ElementDef {
    pub fn property(&self, name: &str) -> Option<&PropertyDef> {
        self.properties.iter().find(|p| p.name == name)
    }

    pub fn has_property(&self, name: &str) -> bool {
        self.property(name).is_some()
    }

    /// Fewest bytes one row takes in a binary body (every list empty).
    pub(super) fn min_row_bytes(&self) -> usize {
        self.properties
            .iter()
            .map(|p| p.kind.min_binary_size())
            .sum()
    }
}

/// A parsed PLY header.
#[derive(Clone, Debug, PartialEq)]
pub struct PlyHeader {
    pub format: PlyFormat,
    /// `comment` and `obj_info` lines, keyword removed.
    pub comments: Vec<String>,
    pub elements: Vec<ElementDef>,
}

impl PlyHeader {
    pub fn element(&self, name: &str) -> Option<&ElementDef> {
        self.elements.iter().find(|e| e.name == name)
    }
}

/// Reads the header of a PLY file (only the header bytes are read).
pub fn read_header(path: &Path) -> Result<PlyHeader> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::new();
    file.take(MAX_HEADER_BYTES as u64)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    Ok(parse_header(path, &bytes)?.0)
}

/// Parses the header; returns it and the byte offset where the body starts.
pub(super) fn parse_header(path: &Path, bytes: &[u8]) -> Result<(PlyHeader, usize)> {
    let fail = |reason: String| Error::format(path, reason);
    if !bytes.starts_with(b"ply") {
        return Err(fail("not a PLY file (no 'ply' magic line)".into()));
    }
    let mut format = None;
    let mut comments = Vec::new();
    let mut elements: Vec<ElementDef> = Vec::new();
    let mut pos = 0;
    let mut line_no = 0;
    loop {
        let Some(nl) = bytes[pos..].iter().position(|&b| b == b'\n') else {
            return Err(fail(format!("header has no '{END_HEADER}' line")));
        };
        let raw = &bytes[pos..pos + nl];
        pos += nl + 1;
        line_no += 1;
        if pos > MAX_HEADER_BYTES {
            return Err(fail(format!("header longer than {MAX_HEADER_BYTES} bytes")));
        }
        let line = std::str::from_utf8(raw)
            .map_err(|_| fail(format!("header line {line_no} is not text")))?
            .trim_end_matches('\r');
        let mut tok = line.split_ascii_whitespace();
        let keyword = tok.next().unwrap_or("");
        let at = |what: &str| format!("header line {line_no}: {what}: '{line}'");
        match keyword {
            _ if line_no == 1 => {
                if line.trim() != "ply" {
                    return Err(fail("not a PLY file (no 'ply' magic line)".into()));
                }
            }
            "" => {}
            "format" => {
                let f = tok.next().and_then(PlyFormat::parse);
                let version = tok.next();
                if f.is_none() || !version.is_some_and(|v| v.starts_with('1')) {
                    return Err(fail(at("unsupported format")));
                }
                format = f;
            }
            "comment" | "obj_info" => comments.push(line[keyword.len()..].trim().to_string()),
            "element" => {
                let (Some(name), Some(count), None) = (tok.next(), tok.next(), tok.next()) else {
                    return Err(fail(at("expected 'element NAME COUNT'")));
                };
                let count = count.parse().map_err(|_| fail(at("bad element count")))?;
                if elements.iter().any(|e| e.name == name) {
                    return Err(fail(at("duplicate element")));
                }
                elements.push(ElementDef {
                    name: name.to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            "property" => {
                let prop = parse_property(tok.collect()).ok_or_else(|| fail(at("bad property")))?;
                let element = elements
                    .last_mut()
                    .ok_or_else(|| fail(at("property before any element")))?;
                if element.has_property(&prop.name) {
                    return Err(fail(at("duplicate property")));
                }
                element.properties.push(prop);
            }
            END_HEADER => break,
            _ => return Err(fail(at("unknown keyword"))),
        }
    }
    let format = format.ok_or_else(|| fail("header has no 'format' line".into()))?;
    Ok((
        PlyHeader {
            format,
            comments,
            elements,
        },
        pos,
    ))
}

/// Parses the words after `property`: `TYPE NAME` or `list COUNT_TYPE ITEM_TYPE NAME`.
fn parse_property(words: Vec<&str>) -> Option<PropertyDef> {
    let (kind, name) = match words.as_slice() {
        ["list", count, item, name] => {
            let count = ScalarType::parse(count).filter(|t| t.is_integer())?;
            let item = ScalarType::parse(item)?;
            (PropertyKind::List { count, item }, name)
        }
        [ty, name] => (PropertyKind::Scalar(ScalarType::parse(ty)?), name),
        _ => return None,
    };
    Some(PropertyDef {
        name: name.to_string(),
        kind,
    })
}
