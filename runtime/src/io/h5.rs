//! Small helpers over hdf5-metno shared by every HDF5 file the project writes or reads:
//! typed datasets with shape checks, unit/description attributes, string attributes, and
//! atomic file creation (temporary name + rename).

use std::path::Path;

use hdf5::types::VarLenUnicode;
use hdf5::{Group, H5Type, Location};

use crate::error::{Error, Result};

/// Arrays with at least this many elements are chunked and deflate-compressed.
pub const COMPRESS_MIN_ELEMENTS: usize = 4096;
/// Deflate level used for large datasets (1 = fastest, 9 = smallest).
pub const DEFLATE_LEVEL: u8 = 1;
/// Target elements per chunk along the first axis.
const CHUNK_TARGET_ELEMENTS: usize = 1 << 16;

/// The 8-byte signature at the start of every HDF5 file (we never write a user block).
const HDF5_SIGNATURE: &[u8; 8] = b"\x89HDF\r\n\x1a\n";

/// One line from an HDF5 error (its stack descriptions can span lines).
pub fn one_line(e: &hdf5::Error) -> String {
    let s = e.to_string();
    s.lines()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .unwrap_or("unknown HDF5 error")
        .to_string()
}

/// Wraps an HDF5 error with the file path.
pub fn h5err(path: &Path) -> impl Fn(hdf5::Error) -> Error + '_ {
    move |e| Error::invalid(path, one_line(&e))
}

/// Opens an existing HDF5 file for reading, with clear errors for missing paths, directories,
/// non-HDF5 files and truncated files.
pub fn open_file(path: &Path) -> Result<hdf5::File> {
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
    hdf5::File::open(path)
        .map_err(|e| Error::format(path, format!("cannot open HDF5 file: {}", one_line(&e))))
}

/// Creates `path` atomically: `write` fills a file at a temporary name in the same folder,
/// which is renamed to `path` only when `write` succeeded and the file is closed.
pub fn write_atomically(path: &Path, write: impl FnOnce(&hdf5::File) -> Result<()>) -> Result<()> {
    let tmp = crate::io::atomic::temporary_sibling(path);
    let result = (|| {
        let file = hdf5::File::create(&tmp).map_err(h5err(path))?;
        write(&file)?;
        file.close().map_err(h5err(path))?;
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
    group: &Group,
    name: &str,
    data: &[T],
    shape: &[usize],
    unit: &str,
    description: &str,
) -> hdf5::Result<()> {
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
    group: &Group,
    name: &str,
    data: &[T],
    shape: &[usize],
    unit: &str,
    description: &str,
    storage: Storage,
) -> hdf5::Result<()> {
    assert_eq!(
        shape.iter().product::<usize>(),
        data.len(),
        "shape of {name}"
    );
    let mut builder = group.new_dataset::<T>().shape(shape);
    let large = data.len() >= COMPRESS_MIN_ELEMENTS && shape.iter().all(|&d| d > 0);
    if large && storage != Storage::Raw {
        let row: usize = shape[1..].iter().product();
        let rows = (CHUNK_TARGET_ELEMENTS / row.max(1)).clamp(1, shape[0]);
        let mut chunk = shape.to_vec();
        chunk[0] = rows;
        builder = builder.chunk(chunk);
        if storage == Storage::ShuffleDeflate {
            builder = builder.shuffle();
        }
        builder = builder.deflate(DEFLATE_LEVEL);
    }
    let ds = builder.create(name)?;
    ds.write_raw(data)?;
    write_str_attr(&ds, "unit", unit)?;
    write_str_attr(&ds, "description", description)?;
    Ok(())
}

/// Reads a dataset as a flat row-major vector and checks its shape. `None` in `expected`
/// accepts any extent along that axis. Returns the data and the actual shape.
pub fn read_array<T: H5Type>(
    group: &Group,
    name: &str,
    expected: &[Option<usize>],
    path: &Path,
) -> Result<(Vec<T>, Vec<usize>)> {
    let full = format!("{}/{}", group.name().trim_end_matches('/'), name);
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
        .read_raw::<T>()
        .map_err(|e| Error::invalid(path, format!("reading {full}: {}", one_line(&e))))?;
    Ok((data, shape))
}

/// Writes a scalar or 1-D string attribute.
pub fn write_str_attr(loc: &Location, name: &str, value: &str) -> hdf5::Result<()> {
    let v: VarLenUnicode = value
        .parse()
        .map_err(|_| hdf5::Error::from("string contains a NUL byte"))?;
    loc.new_attr::<VarLenUnicode>()
        .create(name)?
        .write_scalar(&v)
}

/// Reads a scalar string attribute.
pub fn read_str_attr(loc: &Location, name: &str) -> hdf5::Result<String> {
    Ok(loc.attr(name)?.read_scalar::<VarLenUnicode>()?.to_string())
}

/// Writes a scalar attribute.
pub fn write_scalar_attr<T: H5Type>(loc: &Location, name: &str, value: T) -> hdf5::Result<()> {
    loc.new_attr::<T>().create(name)?.write_scalar(&value)
}

/// Writes a 1-D attribute.
pub fn write_vec_attr<T: H5Type>(loc: &Location, name: &str, values: &[T]) -> hdf5::Result<()> {
    loc.new_attr::<T>()
        .shape(values.len())
        .create(name)?
        .write_raw(values)
}

/// Reads a scalar attribute.
pub fn read_scalar_attr<T: H5Type>(loc: &Location, name: &str) -> hdf5::Result<T> {
    loc.attr(name)?.read_scalar::<T>()
}

/// Reads a 1-D attribute.
pub fn read_vec_attr<T: H5Type>(loc: &Location, name: &str) -> hdf5::Result<Vec<T>> {
    loc.attr(name)?.read_raw::<T>()
}
