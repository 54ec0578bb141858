//! Small helpers over the pure-Rust `rust-hdf5` crate shared by every HDF5 file the project
//! writes or reads: a [`Group`] handle that reads and writes alike, typed datasets with shape
//! checks, unit/description attributes, string attributes, and atomic file creation
//! (temporary name + rename).
//!
//! Datasets are read with converting reads (`f32` widens to `f64`, integer widths convert with
//! range checks), so files written by h5py with its default dtypes read back as well as ours.

use std::path::Path;

use rust_hdf5::dataset::ReadNumeric;
use rust_hdf5::types::VarLenUnicode;
use rust_hdf5::{H5Attribute, H5Dataset, H5File, H5Group, H5Type, Hdf5Error};

use crate::error::{Error, Result};

/// The result type of the underlying HDF5 calls.
pub type H5Result<T> = std::result::Result<T, Hdf5Error>;

/// Arrays with at least this many elements are chunked and deflate-compressed.
pub const COMPRESS_MIN_ELEMENTS: usize = 4096;
/// Deflate level used for large datasets (1 = fastest, 9 = smallest).
pub const DEFLATE_LEVEL: u32 = 1;
/// Target elements per chunk along the first axis.
const CHUNK_TARGET_ELEMENTS: usize = 1 << 16;

/// The 8-byte signature at the start of every HDF5 file (we never write a user block).
const HDF5_SIGNATURE: &[u8; 8] = b"\x89HDF\r\n\x1a\n";

/// One line from an HDF5 error.
pub fn one_line(e: &Hdf5Error) -> String {
    let s = e.to_string();
    s.lines()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .unwrap_or("unknown HDF5 error")
        .to_string()
}

/// Wraps an HDF5 error with the file path.
pub fn h5err(path: &Path) -> impl Fn(Hdf5Error) -> Error + '_ {
    move |e| Error::invalid(path, one_line(&e))
}

/// A group of an open file (the root group included), for reading or writing.
pub struct Group<'f> {
    file: &'f H5File,
    handle: H5Group,
}

impl<'f> Group<'f> {
    /// The root group of `file`.
    pub fn root(file: &'f H5File) -> Self {
        Self {
            file,
            handle: file.root_group(),
        }
    }

    /// The group's absolute path (`/` for the root).
    pub fn path(&self) -> &str {
        self.handle.name()
    }

    /// The absolute path of a child called `name`.
    pub fn child_path(&self, name: &str) -> String {
        format!("{}/{}", self.path().trim_end_matches('/'), name)
    }

    /// Creates a child group (write mode).
    pub fn create_group(&self, name: &str) -> H5Result<Group<'f>> {
        Ok(Self {
            file: self.file,
            handle: self.handle.create_group(name)?,
        })
    }

    /// Opens a child group (read mode).
    pub fn group(&self, name: &str) -> H5Result<Group<'f>> {
        Ok(Self {
            file: self.file,
            handle: self.handle.group(name)?,
        })
    }

    /// Opens a child dataset (read mode).
    pub fn dataset(&self, name: &str) -> H5Result<H5Dataset> {
        self.file.dataset(&self.child_path(name))
    }

    /// Makes `name` a hard link to the object at the absolute path `target` (write mode).
    pub fn link_hard(&self, target: &str, name: &str) -> H5Result<()> {
        self.handle.link(name, target)
    }

    /// The underlying `rust-hdf5` group.
    pub fn handle(&self) -> &H5Group {
        &self.handle
    }
}

/// Objects that carry attributes: groups and datasets.
pub trait Attributes {
    /// Writes a scalar variable-length UTF-8 string attribute (h5py reads a `str`).
    fn set_str(&self, name: &str, value: &str) -> H5Result<()>;
    /// Writes a scalar numeric attribute.
    fn set_scalar<T: H5Type>(&self, name: &str, value: T) -> H5Result<()>;
    /// Writes a 1-D numeric attribute.
    fn set_vec<T: H5Type>(&self, name: &str, values: &[T]) -> H5Result<()>;
    /// Opens an attribute for reading.
    fn attr(&self, name: &str) -> H5Result<H5Attribute>;
}

impl Attributes for Group<'_> {
    fn set_str(&self, name: &str, value: &str) -> H5Result<()> {
        self.handle.set_attr_string(name, value)
    }
    fn set_scalar<T: H5Type>(&self, name: &str, value: T) -> H5Result<()> {
        self.handle.set_attr_numeric(name, &value)
    }
    fn set_vec<T: H5Type>(&self, name: &str, values: &[T]) -> H5Result<()> {
        self.handle.set_attr_array_numeric(name, values)
    }
    fn attr(&self, name: &str) -> H5Result<H5Attribute> {
        self.handle.attr(name)
    }
}

impl Attributes for H5Dataset {
    fn set_str(&self, name: &str, value: &str) -> H5Result<()> {
        self.new_attr::<VarLenUnicode>()
            .shape(())
            .create(name)?
            .write_string(value)
    }
    fn set_scalar<T: H5Type>(&self, name: &str, value: T) -> H5Result<()> {
        self.new_attr::<T>()
            .shape(())
            .create(name)?
            .write_numeric(&value)
    }
    fn set_vec<T: H5Type>(&self, name: &str, values: &[T]) -> H5Result<()> {
        self.new_attr::<T>()
            .shape([values.len()])
            .create(name)?
            .write_array(values)
    }
    fn attr(&self, name: &str) -> H5Result<H5Attribute> {
        H5Dataset::attr(self, name)
    }
}

/// Opens an existing HDF5 file for reading, with clear errors for missing paths, directories,
/// non-HDF5 files and truncated files.
pub fn open_file(path: &Path) -> Result<H5File> {
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    if meta.is_dir() {
        return Err(Error::format(path, "is a directory"));
    }
    let mut head = [0u8; 8];
    {
        use std::io::Read;
        let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let n = f.read(&mut head).map_err(|e| Error::io(path, e))?;
        if n < 8 || &head != HDF5_SIGNATURE {
            return Err(Error::format(path, "not an HDF5 file (signature missing)"));
        }
    }
    H5File::open(path)
        .map_err(|e| Error::format(path, format!("cannot open HDF5 file: {}", one_line(&e))))
}

/// Creates `path` atomically: `write` fills the root group of a file at a temporary name in the
/// same folder, which is renamed to `path` only when `write` succeeded and the file is closed.
///
/// The file is closed without an fsync (as libhdf5's `H5Fclose` does): the rename makes a kill
/// at any point leave either the old file or the complete new one.
pub fn write_atomically(path: &Path, write: impl FnOnce(&Group<'_>) -> Result<()>) -> Result<()> {
    let tmp = crate::io::atomic::temporary_sibling(path);
    let result = (|| {
        let file = H5File::create(&tmp).map_err(h5err(path))?;
        write(&Group::root(&file))?;
        file.close_no_sync().map_err(h5err(path))?;
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// How [`write_array_stored`] lays out a large dataset (small ones are always contiguous).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Storage {
    /// Chunked, deflate level [`DEFLATE_LEVEL`]: data with redundancy (zeros, repeated values).
    Deflate,
    /// Chunked, byte shuffle then deflate: slowly varying integers such as CSR indices
    /// (Spot's K indices: 472 MB → 3.4 MB in 0.7 s).
    ShuffleDeflate,
    /// Contiguous, uncompressed: dense floating-point values, which deflate shrinks by 3% at
    /// about 30× the write time (Spot's K values: 472 → 460 MB, 0.5 s → 14.7 s).
    Raw,
}

/// Writes a dataset of shape `shape` from row-major `data`, with `unit` and `description`
/// attributes. Large arrays are chunked along the first axis and deflate-compressed.
pub fn write_array<T: H5Type>(
    group: &Group<'_>,
    name: &str,
    data: &[T],
    shape: &[usize],
    unit: &str,
    description: &str,
) -> H5Result<()> {
    write_array_stored(
        group,
        name,
        data,
        shape,
        unit,
        description,
        Storage::Deflate,
    )
}

/// [`write_array`] with an explicit [`Storage`] for large arrays.
pub fn write_array_stored<T: H5Type>(
    group: &Group<'_>,
    name: &str,
    data: &[T],
    shape: &[usize],
    unit: &str,
    description: &str,
    storage: Storage,
) -> H5Result<()> {
    if shape.iter().product::<usize>() != data.len() {
        return Err(Hdf5Error::InvalidState(format!(
            "{name}: {} values for shape {shape:?}",
            data.len()
        )));
    }
    let mut builder = group.handle.new_dataset::<T>().shape(shape);
    let large = data.len() >= COMPRESS_MIN_ELEMENTS && shape.iter().all(|&d| d > 0);
    if large && storage != Storage::Raw {
        builder = builder.chunk(&chunk_shape(shape));
        builder = match storage {
            Storage::ShuffleDeflate => builder.shuffle_deflate(DEFLATE_LEVEL),
            _ => builder.deflate(DEFLATE_LEVEL),
        };
    }
    let ds = builder.create(name)?;
    // An empty dataset has no storage to write into (rust-hdf5 refuses the empty write).
    if !data.is_empty() {
        ds.write_raw(data)?;
    }
    ds.set_str("unit", unit)?;
    ds.set_str("description", description)?;
    Ok(())
}

/// Chunks of about [`CHUNK_TARGET_ELEMENTS`] elements: whole rows along the first axis.
fn chunk_shape(shape: &[usize]) -> Vec<usize> {
    let row: usize = shape[1..].iter().product();
    let rows = (CHUNK_TARGET_ELEMENTS / row.max(1)).clamp(1, shape[0]);
    let mut chunk = shape.to_vec();
    chunk[0] = rows;
    chunk
}

/// Reads a dataset as a flat row-major vector and checks its shape. `None` in `expected`
/// accepts any extent along that axis. Returns the data and the actual shape.
pub fn read_array<T: ReadNumeric>(
    group: &Group<'_>,
    name: &str,
    expected: &[Option<usize>],
    path: &Path,
) -> Result<(Vec<T>, Vec<usize>)> {
    let full = group.child_path(name);
    let ds = group
        .dataset(name)
        .map_err(|_| Error::format(path, format!("missing dataset {full}")))?;
    let shape = ds.shape();
    let matches = shape.len() == expected.len()
        && shape
            .iter()
            .zip(expected)
            .all(|(&s, e)| e.is_none_or(|e| e == s));
    if !matches {
        let want: Vec<String> = expected
            .iter()
            .map(|e| e.map_or("*".into(), |v| v.to_string()))
            .collect();
        return Err(Error::invalid(
            path,
            format!("{full} has shape {shape:?}, expected [{}]", want.join(", ")),
        ));
    }
    let data = ds
        .read_numeric_as::<T>()
        .map_err(|e| Error::invalid(path, format!("reading {full}: {}", one_line(&e))))?;
    if data.len() != shape.iter().product::<usize>() {
        return Err(Error::invalid(
            path,
            format!("{full}: {} values for shape {shape:?}", data.len()),
        ));
    }
    Ok((data, shape))
}

/// Writes a scalar string attribute.
pub fn write_str_attr(loc: &impl Attributes, name: &str, value: &str) -> H5Result<()> {
    loc.set_str(name, value)
}

/// Reads a scalar string attribute.
pub fn read_str_attr(loc: &impl Attributes, name: &str) -> H5Result<String> {
    loc.attr(name)?.read_string()
}

/// Writes a scalar attribute.
pub fn write_scalar_attr<T: H5Type>(loc: &impl Attributes, name: &str, value: T) -> H5Result<()> {
    loc.set_scalar(name, value)
}

/// Writes a 1-D attribute.
pub fn write_vec_attr<T: H5Type>(loc: &impl Attributes, name: &str, values: &[T]) -> H5Result<()> {
    loc.set_vec(name, values)
}

/// Reads a scalar numeric attribute, converting from the stored type (e.g. an h5py `int64`
/// read as `u32`, with a range check).
pub fn read_scalar_attr<T: ReadNumeric>(loc: &impl Attributes, name: &str) -> H5Result<T> {
    let mut values = loc.attr(name)?.read_numeric_as::<T>()?;
    if values.len() != 1 {
        return Err(Hdf5Error::TypeMismatch(format!(
            "attribute {name} holds {} values, expected one",
            values.len()
        )));
    }
    Ok(values.remove(0))
}

/// Reads a 1-D numeric attribute, converting from the stored type.
pub fn read_vec_attr<T: ReadNumeric>(loc: &impl Attributes, name: &str) -> H5Result<Vec<T>> {
    loc.attr(name)?.read_numeric_as::<T>()
}
