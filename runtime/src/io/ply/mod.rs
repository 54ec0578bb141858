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
//!
//! Files: this module (the scalar types and the in-memory [`Ply`]), [`header`] (the header and
//! its parser), [`read`] (ASCII and binary bodies), [`write`](mod@write) (the encoder), `tests`.

pub mod header;
pub mod read;
#[cfg(test)]
mod tests;
pub mod write;

use std::path::PathBuf;

use crate::error::{Error, Result};
use header::PlyHeader;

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

    /// The classic type name, as written by [`write::encode_ply`].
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
    /// An element with `count` rows and no properties yet (for [`write::encode_ply`]).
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
