//! A dependency-free PLY reader and writer (Stanford polygon format).
//!
//! Supports the three encodings (`ascii`, `binary_little_endian`, `binary_big_endian`), all eight
//! scalar types under both their old and their sized names (`char`/`int8` … `double`/`float64`),
//! and list properties (e.g. `property list uchar int vertex_indices`).
//!
//! Every scalar is returned as `f64`, which holds every PLY scalar type exactly; each column keeps
//! its declared type in [`PropertyKind`]. A list column is stored flat: row `i` is
//! `values[offsets[i]..offsets[i + 1]]`.
//!
//! Malformed input gives [`Error::Format`] (bad header, truncated or unparsable body) or
//! [`Error::Invalid`] (missing element/property, non-finite value where the caller asks for
//! finite ones), always with the file path and one line of reason. Element counts are checked
//! against the bytes left in the file before anything is allocated for them.

use std::io::Read;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Largest header accepted, bytes. Real headers are far smaller (a 3DGS header is ~1.5 kB).
pub const MAX_HEADER_BYTES: usize = 1 << 20;

/// The line that ends a PLY header.
const END_HEADER: &str = "end_header";

/// The body encoding of a PLY file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyFormat {
    Ascii,
    BinaryLittleEndian,
    BinaryBigEndian,
}

impl PlyFormat {
    fn parse(name: &str) -> Option<Self> {
        match name {
            "ascii" => Some(Self::Ascii),
            "binary_little_endian" => Some(Self::BinaryLittleEndian),
            "binary_big_endian" => Some(Self::BinaryBigEndian),
            _ => None,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Self::Ascii => "ascii",
            Self::BinaryLittleEndian => "binary_little_endian",
            Self::BinaryBigEndian => "binary_big_endian",
        }
    }
}

/// A PLY scalar type.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScalarType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl ScalarType {
    /// Parses a type name: `char uchar short ushort int uint float double` or
    /// `int8 uint8 int16 uint16 int32 uint32 float32 float64`.
    pub fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    /// The classic type name, as written by [`encode_ply`].
    pub fn name(self) -> &'static str {
        match self {
            Self::I8 => "char",
            Self::U8 => "uchar",
            Self::I16 => "short",
            Self::U16 => "ushort",
            Self::I32 => "int",
            Self::U32 => "uint",
            Self::F32 => "float",
            Self::F64 => "double",
        }
    }

    /// Size in bytes in a binary body.
    pub fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    pub fn is_integer(self) -> bool {
        !matches!(self, Self::F32 | Self::F64)
    }

    /// Inclusive value range of an integer type.
    fn int_range(self) -> (f64, f64) {
        match self {
            Self::I8 => (i8::MIN as f64, i8::MAX as f64),
            Self::U8 => (0.0, u8::MAX as f64),
            Self::I16 => (i16::MIN as f64, i16::MAX as f64),
            Self::U16 => (0.0, u16::MAX as f64),
            Self::I32 => (i32::MIN as f64, i32::MAX as f64),
            Self::U32 => (0.0, u32::MAX as f64),
            Self::F32 | Self::F64 => (f64::NEG_INFINITY, f64::INFINITY),
        }
    }

    /// Decodes one value from exactly `self.size()` bytes.
    fn decode(self, b: &[u8], big: bool) -> f64 {
        macro_rules! num {
            ($t:ty, $n:literal) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(b);
                if big {
                    <$t>::from_be_bytes(a) as f64
                } else {
                    <$t>::from_le_bytes(a) as f64
                }
            }};
        }
        match self {
            Self::I8 => b[0] as i8 as f64,
            Self::U8 => b[0] as f64,
            Self::I16 => num!(i16, 2),
            Self::U16 => num!(u16, 2),
            Self::I32 => num!(i32, 4),
            Self::U32 => num!(u32, 4),
            Self::F32 => num!(f32, 4),
            Self::F64 => num!(f64, 8),
        }
    }

    /// Parses one ASCII token; integers must be integral and in range (`7`, `7.0` and `7e0`
    /// are all accepted); `float` tokens are rounded to f32, as a binary body would store them.
    fn parse_ascii(self, token: &str) -> Option<f64> {
        if self.is_integer() {
            let v = token.parse::<f64>().ok()?;
            self.check(v).ok().map(|_| v)
        } else if self == Self::F32 {
            token.parse::<f32>().ok().map(f64::from)
        } else {
            token.parse::<f64>().ok()
        }
    }

    /// Checks that `v` is representable (integral and in range for integer types).
    fn check(self, v: f64) -> std::result::Result<(), String> {
        if self.is_integer() {
            let (lo, hi) = self.int_range();
            if v.fract() != 0.0 || !(lo..=hi).contains(&v) {
                return Err(format!("{v} is not a valid {}", self.name()));
            }
        }
        Ok(())
    }

    /// Appends the encoding of `v` (already [`checked`](Self::check)).
    fn encode(self, v: f64, format: PlyFormat, out: &mut Vec<u8>) {
        macro_rules! num {
            ($t:ty) => {{
                let x = v as $t;
                match format {
                    PlyFormat::BinaryBigEndian => out.extend_from_slice(&x.to_be_bytes()),
                    PlyFormat::BinaryLittleEndian => out.extend_from_slice(&x.to_le_bytes()),
                    PlyFormat::Ascii => out.extend_from_slice(x.to_string().as_bytes()),
                }
            }};
        }
        match self {
            Self::I8 => num!(i8),
            Self::U8 => num!(u8),
            Self::I16 => num!(i16),
            Self::U16 => num!(u16),
            Self::I32 => num!(i32),
            Self::U32 => num!(u32),
            Self::F32 => num!(f32),
            Self::F64 => num!(f64),
        }
    }
}

/// The declared type of a property.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PropertyKind {
    Scalar(ScalarType),
    /// A list: an integer `count` followed by that many `item` values.
    List {
        count: ScalarType,
        item: ScalarType,
    },
}

impl PropertyKind {
    /// Fewest bytes one value of this property takes in a binary body.
    fn min_binary_size(self) -> usize {
        match self {
            Self::Scalar(t) => t.size(),
            Self::List { count, .. } => count.size(),
        }
    }
}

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
    fn min_row_bytes(&self) -> usize {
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

/// The values of one property over all rows of its element.
#[derive(Clone, Debug, PartialEq)]
pub enum Column {
    /// One value per row.
    Scalar(Vec<f64>),
    /// Row `i` is `values[offsets[i]..offsets[i + 1]]`; `offsets.len() == rows + 1`.
    List {
        offsets: Vec<usize>,
        values: Vec<f64>,
    },
}

impl Column {
    fn rows(&self) -> usize {
        match self {
            Column::Scalar(v) => v.len(),
            Column::List { offsets, .. } => offsets.len().saturating_sub(1),
        }
    }
}

/// A borrowed list column: row `i` is [`ListColumn::get`]`(i)`.
#[derive(Clone, Copy, Debug)]
pub struct ListColumn<'a> {
    offsets: &'a [usize],
    values: &'a [f64],
}

impl<'a> ListColumn<'a> {
    pub fn len(&self) -> usize {
        self.offsets.len().saturating_sub(1)
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The items of row `i` (`i < len()`).
    pub fn get(&self, i: usize) -> &'a [f64] {
        &self.values[self.offsets[i]..self.offsets[i + 1]]
    }

    pub fn iter(&self) -> impl Iterator<Item = &'a [f64]> + '_ {
        (0..self.len()).map(|i| self.get(i))
    }
}

/// One property with its data.
#[derive(Clone, Debug, PartialEq)]
pub struct Property {
    pub name: String,
    pub kind: PropertyKind,
    pub data: Column,
}

/// One element with the data of its (kept) properties.
#[derive(Clone, Debug, PartialEq)]
pub struct Element {
    pub name: String,
    pub count: usize,
    pub properties: Vec<Property>,
}

impl Element {
    /// An element with `count` rows and no properties yet (for [`encode_ply`]).
    pub fn new(name: &str, count: usize) -> Self {
        Self {
            name: name.to_string(),
            count,
            properties: Vec::new(),
        }
    }

    /// Adds a scalar property (builder style).
    pub fn with_scalar(mut self, name: &str, ty: ScalarType, values: Vec<f64>) -> Self {
        self.properties.push(Property {
            name: name.to_string(),
            kind: PropertyKind::Scalar(ty),
            data: Column::Scalar(values),
        });
        self
    }

    /// Adds a list property (builder style), one `Vec` per row.
    pub fn with_list(
        mut self,
        name: &str,
        count: ScalarType,
        item: ScalarType,
        rows: &[Vec<f64>],
    ) -> Self {
        let mut offsets = Vec::with_capacity(rows.len() + 1);
        offsets.push(0);
        let mut values = Vec::new();
        for row in rows {
            values.extend_from_slice(row);
            offsets.push(values.len());
        }
        self.properties.push(Property {
            name: name.to_string(),
            kind: PropertyKind::List { count, item },
            data: Column::List { offsets, values },
        });
        self
    }

    pub fn property(&self, name: &str) -> Option<&Property> {
        self.properties.iter().find(|p| p.name == name)
    }
}

/// A PLY file read into memory.
#[derive(Clone, Debug)]
pub struct Ply {
    /// The file it came from (used in error messages).
    pub path: PathBuf,
    pub header: PlyHeader,
    /// The elements in file order, with the properties the reader was asked to keep.
    pub elements: Vec<Element>,
}

impl Ply {
    /// The element called `name`, or an [`Error::Invalid`].
    pub fn element(&self, name: &str) -> Result<&Element> {
        self.elements
            .iter()
            .find(|e| e.name == name)
            .ok_or_else(|| Error::invalid(&self.path, format!("no '{name}' element")))
    }

    fn property(&self, element: &str, name: &str) -> Result<&Property> {
        self.element(element)?.property(name).ok_or_else(|| {
            Error::invalid(
                &self.path,
                format!("element '{element}' has no property '{name}'"),
            )
        })
    }

    /// Values of the scalar property `element.name`.
    pub fn scalar(&self, element: &str, name: &str) -> Result<&[f64]> {
        match &self.property(element, name)?.data {
            Column::Scalar(v) => Ok(v),
            Column::List { .. } => Err(Error::invalid(
                &self.path,
                format!("property '{element}.{name}' is a list, expected a scalar"),
            )),
        }
    }

    /// Like [`Ply::scalar`], and every value must be finite.
    pub fn finite_scalar(&self, element: &str, name: &str) -> Result<&[f64]> {
        let v = self.scalar(element, name)?;
        match v.iter().position(|x| !x.is_finite()) {
            None => Ok(v),
            Some(i) => Err(Error::invalid(
                &self.path,
                format!(
                    "{element} {i}: property '{name}' is {} (must be finite)",
                    v[i]
                ),
            )),
        }
    }

    /// The scalar property if the element has it (values must be finite), `None` otherwise.
    pub fn optional_finite_scalar(&self, element: &str, name: &str) -> Result<Option<&[f64]>> {
        if self.element(element)?.property(name).is_none() {
            return Ok(None);
        }
        self.finite_scalar(element, name).map(Some)
    }

    /// The list property `element.name`.
    pub fn list(&self, element: &str, name: &str) -> Result<ListColumn<'_>> {
        match &self.property(element, name)?.data {
            Column::List { offsets, values } => Ok(ListColumn { offsets, values }),
            Column::Scalar(_) => Err(Error::invalid(
                &self.path,
                format!("property '{element}.{name}' is a scalar, expected a list"),
            )),
        }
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

/// Parses the header; returns it and the byte offset where the body starts.
fn parse_header(path: &Path, bytes: &[u8]) -> Result<(PlyHeader, usize)> {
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

#[cfg(test)]
mod tests {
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
}
