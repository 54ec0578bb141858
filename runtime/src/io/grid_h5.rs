//! The scene grid file (DESIGN §7): a [`RadianceGrid`] in HDF5.
//!
//! | path | shape | meaning |
//! |---|---|---|
//! | `/density` | [Z, Y, X] f32 | σ at the cell centres, 1/scene unit, ≥ 0 |
//! | `/rgb` | [Z, Y, X, 3] f32 | linear colour in [0, 1] |
//! | `/` attr `bbox_min`, `bbox_max` | [3] f64 | the box (x, y, z), scene units |
//! | `/` attr `format` | string | `"pienerf-radiance-grid"` |
//!
//! Reading accepts any numeric storage type that HDF5 converts to f32/f64. A file without the
//! `format` attribute is accepted when the datasets and box attributes are right, so that a few
//! lines of h5py make a valid scene; a `format` attribute with another value is rejected.

use std::io::Read;
use std::path::Path;

use hdf5::types::{FixedAscii, FixedUnicode, TypeDescriptor, VarLenAscii, VarLenUnicode};
use nalgebra::Point3;

use crate::error::{Error, Result};
use crate::field::{Aabb, RadianceGrid};

/// Value of the root `format` attribute.
pub const GRID_FORMAT: &str = "pienerf-radiance-grid";

/// The HDF5 superblock signature.
const HDF5_SIGNATURE: [u8; 8] = [0x89, b'H', b'D', b'F', b'\r', b'\n', 0x1a, b'\n'];

/// The signature sits at 0 or, after a user block, at 512·2ᵏ bytes; we look this far.
const MAX_SIGNATURE_OFFSET: u64 = 1 << 20;

/// Deflate (gzip) level for the datasets: 4 is near the size of 9 at a fraction of the time.
const DEFLATE_LEVEL: u8 = 4;

/// Chunk edge (cells) along each grid axis; 32³ f32 = 128 KiB chunks.
const CHUNK_EDGE: usize = 32;

/// Longest fixed-length string attribute read, bytes.
const MAX_FIXED_STRING: usize = 1024;

/// Reads and validates a scene grid file.
pub fn read_grid(path: &Path) -> Result<RadianceGrid> {
    check_signature(path)?;
    let h5 = |source| Error::Hdf5 {
        path: path.to_path_buf(),
        source,
    };
    let file = hdf5::File::open(path).map_err(h5)?;
    check_format_attr(path, &file)?;
    let bbox_min = read_vec3_attr(path, &file, "bbox_min")?;
    let bbox_max = read_vec3_attr(path, &file, "bbox_max")?;
    let density_ds = open_dataset(path, &file, "density")?;
    let rgb_ds = open_dataset(path, &file, "rgb")?;
    let shape = density_ds.shape();
    if shape.len() != 3 {
        return Err(Error::format(
            path,
            format!("/density has shape {shape:?}, expected [Z, Y, X]"),
        ));
    }
    let rgb_shape = rgb_ds.shape();
    if rgb_shape != [shape[0], shape[1], shape[2], 3] {
        return Err(Error::format(
            path,
            format!(
                "/rgb has shape {rgb_shape:?}, expected {:?}",
                [shape[0], shape[1], shape[2], 3]
            ),
        ));
    }
    let grid = RadianceGrid {
        dims: [shape[2], shape[1], shape[0]],
        bbox: Aabb::new(Point3::from(bbox_min), Point3::from(bbox_max)),
        density: density_ds.read_raw::<f32>().map_err(h5)?,
        rgb: rgb_ds.read_raw::<f32>().map_err(h5)?,
        surface_density: file
            .attr("surface_density")
            .and_then(|a| a.read_scalar::<f64>())
            .ok()
            .filter(|v| v.is_finite() && *v > 0.0),
    };
    grid.validate().map_err(|r| Error::invalid(path, r))?;
    Ok(grid)
}

/// Writes `grid` (validated first) to `path`, chunked and deflate-compressed, through a
/// temporary file in the same folder that is renamed at the end.
pub fn write_grid(path: &Path, grid: &RadianceGrid) -> Result<()> {
    grid.validate().map_err(|r| Error::invalid(path, r))?;
    let tmp = crate::io::atomic::temporary_sibling(path);
    let result = write_grid_file(&tmp, grid).map_err(|source| Error::Hdf5 {
        path: path.to_path_buf(),
        source,
    });
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
}

fn write_grid_file(path: &Path, grid: &RadianceGrid) -> hdf5::Result<()> {
    let [nx, ny, nz] = grid.dims;
    let chunk = (nz.min(CHUNK_EDGE), ny.min(CHUNK_EDGE), nx.min(CHUNK_EDGE));
    let file = hdf5::File::create(path)?;
    let mut density = file.new_dataset::<f32>().shape((nz, ny, nx)).chunk(chunk);
    let mut rgb = file
        .new_dataset::<f32>()
        .shape((nz, ny, nx, 3))
        .chunk((chunk.0, chunk.1, chunk.2, 3));
    if hdf5::filters::deflate_available() {
        density = density.deflate(DEFLATE_LEVEL);
        rgb = rgb.deflate(DEFLATE_LEVEL);
    }
    density.create("density")?.write_raw(&grid.density)?;
    rgb.create("rgb")?.write_raw(&grid.rgb)?;
    let (lo, hi) = (grid.bbox.min, grid.bbox.max);
    for (name, v) in [
        ("bbox_min", [lo.x, lo.y, lo.z]),
        ("bbox_max", [hi.x, hi.y, hi.z]),
    ] {
        file.new_attr::<f64>()
            .shape(3)
            .create(name)?
            .write_raw(&v[..])?;
    }
    let format: VarLenUnicode = GRID_FORMAT
        .parse()
        .map_err(|e| hdf5::Error::from(format!("{e}")))?;
    file.new_attr::<VarLenUnicode>()
        .create("format")?
        .write_scalar(&format)?;
    if let Some(level) = grid.surface_density {
        file.new_attr::<f64>()
            .create("surface_density")?
            .write_scalar(&level)?;
    }
    file.close()
}

/// Fails with a one-line [`Error::Format`] unless the file carries the HDF5 signature.
fn check_signature(path: &Path) -> Result<()> {
    let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut bytes = Vec::new();
    (&mut file)
        .take(MAX_SIGNATURE_OFFSET + HDF5_SIGNATURE.len() as u64)
        .read_to_end(&mut bytes)
        .map_err(|e| Error::io(path, e))?;
    let at = |offset: usize| bytes.get(offset..offset + 8) == Some(&HDF5_SIGNATURE[..]);
    let found = at(0) || (9..=20).map(|k| 1usize << k).any(at);
    if found {
        Ok(())
    } else {
        Err(Error::format(path, "not an HDF5 file"))
    }
}

fn check_format_attr(path: &Path, file: &hdf5::File) -> Result<()> {
    let Ok(attr) = file.attr("format") else {
        return Ok(());
    };
    let value = read_string_attr(&attr).map_err(|e| {
        Error::format(
            path,
            format!("root attribute 'format' is not a string: {e}"),
        )
    })?;
    if value != GRID_FORMAT {
        return Err(Error::format(
            path,
            format!("root attribute format = '{value}', expected '{GRID_FORMAT}'"),
        ));
    }
    Ok(())
}

/// A scalar (or one-element) string attribute of any HDF5 string type.
fn read_string_attr(attr: &hdf5::Attribute) -> hdf5::Result<String> {
    if attr.size() != 1 {
        return Err(format!("{} elements", attr.size()).into());
    }
    Ok(match attr.dtype()?.to_descriptor()? {
        TypeDescriptor::VarLenUnicode => attr.read_raw::<VarLenUnicode>()?[0].as_str().to_string(),
        TypeDescriptor::VarLenAscii => attr.read_raw::<VarLenAscii>()?[0].as_str().to_string(),
        TypeDescriptor::FixedAscii(_) => attr.read_raw::<FixedAscii<MAX_FIXED_STRING>>()?[0]
            .as_str()
            .to_string(),
        TypeDescriptor::FixedUnicode(_) => attr.read_raw::<FixedUnicode<MAX_FIXED_STRING>>()?[0]
            .as_str()
            .to_string(),
        other => return Err(format!("type {other}").into()),
    })
}

fn read_vec3_attr(path: &Path, file: &hdf5::File, name: &str) -> Result<[f64; 3]> {
    let attr = file
        .attr(name)
        .map_err(|_| Error::format(path, format!("missing root attribute '{name}'")))?;
    let v = attr
        .read_raw::<f64>()
        .map_err(|e| Error::format(path, format!("root attribute '{name}' is not numeric: {e}")))?;
    <[f64; 3]>::try_from(v.as_slice()).map_err(|_| {
        Error::format(
            path,
            format!("root attribute '{name}' has {} values, expected 3", v.len()),
        )
    })
}

fn open_dataset(path: &Path, file: &hdf5::File, name: &str) -> Result<hdf5::Dataset> {
    file.dataset(name)
        .map_err(|_| Error::format(path, format!("missing dataset '/{name}'")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::RadianceField;

    fn sample_grid() -> RadianceGrid {
        let dims = [5, 3, 2];
        let n = 30;
        let density = (0..n).map(|i| i as f32 * 0.5).collect();
        let rgb = (0..3 * n).map(|i| (i % 7) as f32 / 7.0).collect();
        let bbox = Aabb::new(Point3::new(-1.0, -0.5, 0.0), Point3::new(1.0, 0.5, 0.25));
        RadianceGrid::new(dims, bbox, density, rgb).unwrap()
    }

    /// Writes a grid file by hand, as an outside tool would, with the given parts.
    fn write_raw_file(
        path: &Path,
        density_shape: &[usize],
        density: &[f32],
        rgb_shape: &[usize],
        attrs: &[(&str, &[f64])],
    ) {
        let file = hdf5::File::create(path).unwrap();
        file.new_dataset::<f32>()
            .shape(density_shape)
            .create("density")
            .unwrap()
            .write_raw(density)
            .unwrap();
        let rgb = vec![0.5f32; rgb_shape.iter().product()];
        file.new_dataset::<f32>()
            .shape(rgb_shape)
            .create("rgb")
            .unwrap()
            .write_raw(&rgb)
            .unwrap();
        for (name, v) in attrs {
            file.new_attr::<f64>()
                .shape(v.len())
                .create(*name)
                .unwrap()
                .write_raw(*v)
                .unwrap();
        }
    }

    const BOX: [(&str, &[f64]); 2] = [
        ("bbox_min", &[0.0, 0.0, 0.0]),
        ("bbox_max", &[1.0, 1.0, 1.0]),
    ];

    #[test]
    fn round_trip_preserves_everything() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("scene.h5");
        let g = sample_grid();
        write_grid(&path, &g).unwrap();
        assert!(!crate::io::atomic::temporary_sibling(&path).exists());
        let r = read_grid(&path).unwrap();
        assert_eq!(r.dims, g.dims);
        assert_eq!(r.bbox, g.bbox);
        assert_eq!(r.density, g.density);
        assert_eq!(r.rgb, g.rgb);
        let p = Point3::new(0.1, 0.05, 0.1);
        assert_eq!(r.density(&p), g.density(&p));
        let file = hdf5::File::open(&path).unwrap();
        assert_eq!(file.dataset("density").unwrap().shape(), vec![2, 3, 5]);
        assert_eq!(file.dataset("rgb").unwrap().shape(), vec![2, 3, 5, 3]);
        assert!(file.dataset("density").unwrap().is_chunked());
    }

    #[test]
    fn minimal_file_without_format_attribute_is_accepted() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("h5py.h5");
        write_raw_file(&path, &[2, 2, 2], &[1.0; 8], &[2, 2, 2, 3], &BOX);
        let g = read_grid(&path).unwrap();
        assert_eq!(g.dims, [2, 2, 2]);
        assert_eq!(g.bbox.max, Point3::new(1.0, 1.0, 1.0));
    }

    fn read_err(path: &Path) -> String {
        let msg = read_grid(path).unwrap_err().to_string();
        assert!(!msg.contains('\n'), "multi-line error: {msg}");
        assert!(msg.contains(&path.display().to_string()), "{msg}");
        msg
    }

    #[test]
    fn malformed_files_give_one_line_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = |name: &str| dir.path().join(name);
        write_raw_file(&p("shape.h5"), &[2, 2, 2], &[1.0; 8], &[2, 2, 3, 3], &BOX);
        assert!(read_err(&p("shape.h5")).contains("/rgb has shape"));
        write_raw_file(&p("flat.h5"), &[8], &[1.0; 8], &[8, 3], &BOX);
        assert!(read_err(&p("flat.h5")).contains("/density has shape"));
        let mut nan = [1.0f32; 8];
        nan[3] = f32::NAN;
        write_raw_file(&p("nan.h5"), &[2, 2, 2], &nan, &[2, 2, 2, 3], &BOX);
        assert!(read_err(&p("nan.h5")).contains("density[3]"));
        write_raw_file(
            &p("noattr.h5"),
            &[2, 2, 2],
            &[1.0; 8],
            &[2, 2, 2, 3],
            &BOX[..1],
        );
        assert!(read_err(&p("noattr.h5")).contains("missing root attribute 'bbox_max'"));
        let short = [("bbox_min", &[0.0, 0.0][..]), BOX[1]];
        write_raw_file(&p("short.h5"), &[2, 2, 2], &[1.0; 8], &[2, 2, 2, 3], &short);
        assert!(read_err(&p("short.h5")).contains("2 values"));
        let flipped = [
            ("bbox_min", &[1.0, 0.0, 0.0][..]),
            ("bbox_max", &[0.0, 1.0, 1.0][..]),
        ];
        write_raw_file(
            &p("flip.h5"),
            &[2, 2, 2],
            &[1.0; 8],
            &[2, 2, 2, 3],
            &flipped,
        );
        assert!(read_err(&p("flip.h5")).contains("bounding box"));
        std::fs::write(p("text.h5"), "density = 1\n").unwrap();
        assert!(read_err(&p("text.h5")).contains("not an HDF5 file"));
        assert!(read_err(&p("absent.h5")).contains("No such file"));
    }

    #[test]
    fn wrong_format_attribute_and_missing_dataset_are_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.h5");
        write_raw_file(&path, &[2, 2, 2], &[1.0; 8], &[2, 2, 2, 3], &BOX);
        {
            let file = hdf5::File::open_rw(&path).unwrap();
            let v: VarLenUnicode = "pienerf-model".parse().unwrap();
            file.new_attr::<VarLenUnicode>()
                .create("format")
                .unwrap()
                .write_scalar(&v)
                .unwrap();
        }
        assert!(read_err(&path).contains("expected 'pienerf-radiance-grid'"));
        let path = dir.path().join("nodensity.h5");
        {
            let file = hdf5::File::create(&path).unwrap();
            file.new_dataset::<f32>()
                .shape([1, 1, 1, 3])
                .create("rgb")
                .unwrap();
            for (name, v) in BOX {
                file.new_attr::<f64>()
                    .shape(3)
                    .create(name)
                    .unwrap()
                    .write_raw(v)
                    .unwrap();
            }
        }
        assert!(read_err(&path).contains("missing dataset '/density'"));
    }

    #[test]
    fn writing_an_invalid_grid_fails_without_leaving_files() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bad.h5");
        let mut g = sample_grid();
        g.density[0] = -1.0;
        assert!(matches!(write_grid(&path, &g), Err(Error::Invalid { .. })));
        assert!(!path.exists() && !crate::io::atomic::temporary_sibling(&path).exists());
    }
}
