//! Reading PLY bodies (ASCII and binary) into [`Ply`] columns.

use std::path::Path;

use super::header::{ElementDef, PlyHeader, parse_header};
use super::{Column, Element, Ply, PlyFormat, Property, PropertyKind, ScalarType};
use crate::error::{Error, Result};

/// Reads a whole PLY file, keeping every property.
pub fn read_ply(path: &Path) -> Result<Ply> {
    read_ply_filtered(path, &|_, _| true)
}

/// Reads a PLY file, keeping only the properties for which `keep(element, property)` is true
/// (the others are parsed and validated but not stored).
pub fn read_ply_filtered(path: &Path, keep: &dyn Fn(&str, &str) -> bool) -> Result<Ply> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    parse_ply(path, &bytes, keep)
}

/// Parses PLY `bytes`; `path` is used in error messages only.
pub fn parse_ply(path: &Path, bytes: &[u8], keep: &dyn Fn(&str, &str) -> bool) -> Result<Ply> {
    let (header, body_start) = parse_header(path, bytes)?;
    let body = &bytes[body_start..];
    let elements = match header.format {
        PlyFormat::Ascii => read_ascii_body(path, &header, body, keep)?,
        PlyFormat::BinaryLittleEndian => read_binary_body(path, &header, body, false, keep)?,
        PlyFormat::BinaryBigEndian => read_binary_body(path, &header, body, true, keep)?,
    };
    Ok(Ply {
        path: path.to_path_buf(),
        header,
        elements,
    })
}

/// Where a value being read sits, for error messages.
struct Site<'a> {
    element: &'a str,
    row: usize,
    property: &'a str,
}

impl std::fmt::Display for Site<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} {}, property '{}'",
            self.element, self.row, self.property
        )
    }
}

/// A source of values: the binary or the ASCII body.
trait ValueSource {
    /// Reads one value of type `ty`.
    fn value(&mut self, ty: ScalarType, site: &Site) -> std::result::Result<f64, String>;
    /// Bytes left in the body.
    fn remaining(&self) -> usize;
    /// Fewest bytes one value of `ty` takes.
    fn min_value_bytes(&self, ty: ScalarType) -> usize;
}

struct BinarySource<'a> {
    bytes: &'a [u8],
    pos: usize,
    big: bool,
}

impl ValueSource for BinarySource<'_> {
    fn value(&mut self, ty: ScalarType, site: &Site) -> std::result::Result<f64, String> {
        let end = self.pos + ty.size();
        let b = self
            .bytes
            .get(self.pos..end)
            .ok_or_else(|| format!("truncated at {site}"))?;
        self.pos = end;
        Ok(ty.decode(b, self.big))
    }
    fn remaining(&self) -> usize {
        self.bytes.len() - self.pos
    }
    fn min_value_bytes(&self, ty: ScalarType) -> usize {
        ty.size()
    }
}

struct AsciiSource<'a> {
    text: &'a str,
    pos: usize,
}

impl ValueSource for AsciiSource<'_> {
    fn value(&mut self, ty: ScalarType, site: &Site) -> std::result::Result<f64, String> {
        let rest = &self.text[self.pos..];
        let start = rest.len() - rest.trim_start().len();
        let token_len = rest[start..]
            .find(|c: char| c.is_ascii_whitespace())
            .unwrap_or(rest.len() - start);
        if token_len == 0 {
            return Err(format!("truncated at {site}"));
        }
        let token = &rest[start..start + token_len];
        self.pos += start + token_len;
        ty.parse_ascii(token)
            .ok_or_else(|| format!("cannot parse '{token}' as {} at {site}", ty.name()))
    }
    fn remaining(&self) -> usize {
        self.text.len() - self.pos
    }
    /// A token and its separator: the last token of a file may lack the separator, hence
    /// the check `rows × values ≤ remaining + 1` is made with one byte per value plus slack.
    fn min_value_bytes(&self, _ty: ScalarType) -> usize {
        1
    }
}

fn read_binary_body(
    path: &Path,
    header: &PlyHeader,
    body: &[u8],
    big: bool,
    keep: &dyn Fn(&str, &str) -> bool,
) -> Result<Vec<Element>> {
    let mut src = BinarySource {
        bytes: body,
        pos: 0,
        big,
    };
    let min_row = |e: &ElementDef| e.min_row_bytes();
    read_body(path, header, &mut src, &min_row, keep)
}

fn read_ascii_body(
    path: &Path,
    header: &PlyHeader,
    body: &[u8],
    keep: &dyn Fn(&str, &str) -> bool,
) -> Result<Vec<Element>> {
    let text =
        std::str::from_utf8(body).map_err(|_| Error::format(path, "ascii body is not text"))?;
    let mut src = AsciiSource { text, pos: 0 };
    // Each value is at least one character followed by one separator.
    let min_row = |e: &ElementDef| 2 * e.properties.len();
    read_body(path, header, &mut src, &min_row, keep)
}

/// Reads all elements from `src`; `min_row` is the fewest bytes a row of an element takes.
fn read_body(
    path: &Path,
    header: &PlyHeader,
    src: &mut dyn ValueSource,
    min_row: &dyn Fn(&ElementDef) -> usize,
    keep: &dyn Fn(&str, &str) -> bool,
) -> Result<Vec<Element>> {
    let mut out = Vec::with_capacity(header.elements.len());
    for def in &header.elements {
        // +1: the final value of an ASCII file may have no trailing separator.
        let needed = def.count.checked_mul(min_row(def));
        if needed.is_none_or(|n| n > src.remaining() + 1) {
            return Err(Error::format(
                path,
                format!(
                    "element '{}' declares {} rows but only {} bytes remain",
                    def.name,
                    def.count,
                    src.remaining()
                ),
            ));
        }
        out.push(read_element(def, src, keep).map_err(|r| Error::format(path, r))?);
    }
    Ok(out)
}

/// Reads the rows of one element (its count has been checked against the bytes left).
fn read_element(
    def: &ElementDef,
    src: &mut dyn ValueSource,
    keep: &dyn Fn(&str, &str) -> bool,
) -> std::result::Result<Element, String> {
    if def.properties.is_empty() {
        return Ok(Element::new(&def.name, def.count));
    }
    let kept: Vec<bool> = def
        .properties
        .iter()
        .map(|p| keep(&def.name, &p.name))
        .collect();
    let mut columns: Vec<Column> = def
        .properties
        .iter()
        .zip(&kept)
        .map(|(p, &k)| new_column(p.kind, if k { def.count } else { 0 }))
        .collect();
    for row in 0..def.count {
        for ((p, col), &k) in def.properties.iter().zip(columns.iter_mut()).zip(&kept) {
            let site = Site {
                element: &def.name,
                row,
                property: &p.name,
            };
            read_value(p.kind, src, &site, k.then_some(col))?;
        }
    }
    let properties = def
        .properties
        .iter()
        .zip(columns)
        .zip(&kept)
        .filter(|(_, k)| **k)
        .map(|((p, data), _)| Property {
            name: p.name.clone(),
            kind: p.kind,
            data,
        })
        .collect();
    Ok(Element {
        name: def.name.clone(),
        count: def.count,
        properties,
    })
}

fn new_column(kind: PropertyKind, rows: usize) -> Column {
    match kind {
        PropertyKind::Scalar(_) => Column::Scalar(Vec::with_capacity(rows)),
        PropertyKind::List { .. } => {
            let mut offsets = Vec::with_capacity(rows + 1);
            offsets.push(0);
            Column::List {
                offsets,
                values: Vec::new(),
            }
        }
    }
}

/// Reads one property value (scalar or whole list) into `col`, or skips it when `col` is `None`.
fn read_value(
    kind: PropertyKind,
    src: &mut dyn ValueSource,
    site: &Site,
    col: Option<&mut Column>,
) -> std::result::Result<(), String> {
    match kind {
        PropertyKind::Scalar(ty) => {
            let v = src.value(ty, site)?;
            if let Some(Column::Scalar(values)) = col {
                values.push(v);
            }
        }
        PropertyKind::List { count, item } => {
            let n = src.value(count, site)?;
            if n < 0.0 {
                return Err(format!("negative list length {n} at {site}"));
            }
            let n = n as usize;
            if n.saturating_mul(src.min_value_bytes(item)) > src.remaining() + 1 {
                return Err(format!(
                    "list of {n} items at {site} runs past the end of the file"
                ));
            }
            match col {
                Some(Column::List { offsets, values }) => {
                    for _ in 0..n {
                        values.push(src.value(item, site)?);
                    }
                    offsets.push(values.len());
                }
                _ => {
                    for _ in 0..n {
                        src.value(item, site)?;
                    }
                }
            }
        }
    }
    Ok(())
}
