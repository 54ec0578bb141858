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

use nalgebra::Point3;
use rust_hdf5::H5Dataset;

use crate::error::{Error, Result};
use crate::field::{Aabb, RadianceGrid};
use crate::io::h5::{self, Attributes, Group, H5Result, h5err, one_line};

/// Value of the root `format` attribute.
pub const GRID_FORMAT: &str = "pienerf-radiance-grid";

/// The HDF5 superblock signature.
const HDF5_SIGNATURE: [u8; 8] = [0x89, b'H', b'D', b'F', b'\r', b'\n', 0x1a, b'\n'];

/// The signature sits at 0 or, after a user block, at 512·2ᵏ bytes; we look this far.
const MAX_SIGNATURE_OFFSET: u64 = 1 << 20;

/// Deflate (gzip) level for the datasets: 4 is near the size of 9 at a fraction of the time.
const DEFLATE_LEVEL: u32 = 4;

/// Chunk edge (cells) along each grid axis; 32³ f32 = 128 KiB chunks.
const CHUNK_EDGE: usize = 32;

/// Reads and validates a scene grid file.
pub fn read_grid(path: &Path) -> Result<RadianceGrid> {
    check_signature(path)?;
    let file = rust_hdf5::H5File::open(path).map_err(|source| Error::Hdf5 {
        path: path.to_path_buf(),
        source,
    })?;
    let root = Group::root(&file);
    check_format_attr(path, &root)?;
    let bbox_min = read_vec3_attr(path, &root, "bbox_min")?;
    let bbox_max = read_vec3_attr(path, &root, "bbox_max")?;
    let density_ds = open_dataset(path, &root, "density")?;
    let rgb_ds = open_dataset(path, &root, "rgb")?;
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
        density: read_as_f32(path, &density_ds, "density")?,
        rgb: read_as_f32(path, &rgb_ds, "rgb")?,
        surface_density: h5::read_scalar_attr::<f64>(&root, "surface_density")
            .ok()
            .filter(|v| v.is_finite() && *v > 0.0),
    };
    grid.validate().map_err(|r| Error::invalid(path, r))?;
    Ok(grid)
}

/// Reads any numeric dataset (f32, f64 as numpy writes by default, integers) as f32.
/// f32 data (what `write_grid` stores) is read directly; other types go through f64.
fn read_as_f32(path: &Path, ds: &H5Dataset, name: &str) -> Result<Vec<f32>> {
    if let Ok(values) = ds.read_numeric_as::<f32>() {
        return Ok(values);
    }
    let values = ds
        .read_numeric_as::<f64>()
        .map_err(|e| Error::format(path, format!("/{name}: {}", one_line(&e))))?;
    Ok(values.into_iter().map(|v| v as f32).collect())
}

/// Writes `grid` (validated first) to `path`, chunked and deflate-compressed, through a
/// temporary file in the same folder that is renamed at the end.
pub fn write_grid(path: &Path, grid: &RadianceGrid) -> Result<()> {
    grid.validate().map_err(|r| Error::invalid(path, r))?;
    h5::write_atomically(path, |root| {
        write_grid_contents(root, grid).map_err(h5err(path))
    })
}

fn write_grid_contents(root: &Group<'_>, grid: &RadianceGrid) -> H5Result<()> {
    let [nx, ny, nz] = grid.dims;
    let chunk = [nz.min(CHUNK_EDGE), ny.min(CHUNK_EDGE), nx.min(CHUNK_EDGE)];
    let g = root.handle();
    g.new_dataset::<f32>()
        .shape([nz, ny, nx])
        .chunk(&chunk)
        .deflate(DEFLATE_LEVEL)
        .create("density")?
        .write_raw(&grid.density)?;
    g.new_dataset::<f32>()
        .shape([nz, ny, nx, 3])
        .chunk(&[chunk[0], chunk[1], chunk[2], 3])
        .deflate(DEFLATE_LEVEL)
        .create("rgb")?
        .write_raw(&grid.rgb)?;
    let (lo, hi) = (grid.bbox.min, grid.bbox.max);
    root.set_vec("bbox_min", &[lo.x, lo.y, lo.z])?;
    root.set_vec("bbox_max", &[hi.x, hi.y, hi.z])?;
    root.set_str("format", GRID_FORMAT)?;
    if let Some(level) = grid.surface_density {
        root.set_scalar("surface_density", level)?;
    }
    Ok(())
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

fn check_format_attr(path: &Path, root: &Group<'_>) -> Result<()> {
    let Ok(attr) = root.attr("format") else {
        return Ok(());
    };
    let value = attr.read_string().map_err(|e| {
        Error::format(
            path,
            format!("root attribute 'format' is not a string: {}", one_line(&e)),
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

fn read_vec3_attr(path: &Path, root: &Group<'_>, name: &str) -> Result<[f64; 3]> {
    let attr = root
        .attr(name)
        .map_err(|_| Error::format(path, format!("missing root attribute '{name}'")))?;
    let v = attr.read_numeric_as::<f64>().map_err(|e| {
        Error::format(
            path,
            format!("root attribute '{name}' is not numeric: {}", one_line(&e)),
        )
    })?;
    <[f64; 3]>::try_from(v.as_slice()).map_err(|_| {
        Error::format(
            path,
            format!("root attribute '{name}' has {} values, expected 3", v.len()),
        )
    })
}

fn open_dataset(path: &Path, root: &Group<'_>, name: &str) -> Result<H5Dataset> {
    root.dataset(name)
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
        write_raw_file_with(path, density_shape, density, rgb_shape, attrs, None);
    }

    /// [`write_raw_file`] with an optional root `format` attribute.
    fn write_raw_file_with(
        path: &Path,
        density_shape: &[usize],
        density: &[f32],
        rgb_shape: &[usize],
        attrs: &[(&str, &[f64])],
        format: Option<&str>,
    ) {
        let file = rust_hdf5::H5File::create(path).unwrap();
        let root = Group::root(&file);
        if !density_shape.is_empty() {
            root.handle()
                .new_dataset::<f32>()
                .shape(density_shape)
                .create("density")
                .unwrap()
                .write_raw(density)
                .unwrap();
        }
        let rgb = vec![0.5f32; rgb_shape.iter().product()];
        root.handle()
            .new_dataset::<f32>()
            .shape(rgb_shape)
            .create("rgb")
            .unwrap()
            .write_raw(&rgb)
            .unwrap();
        for (name, v) in attrs {
            root.set_vec(name, v).unwrap();
        }
        if let Some(f) = format {
            root.set_str("format", f).unwrap();
        }
        file.close().unwrap();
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
        let file = rust_hdf5::H5File::open(&path).unwrap();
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
        write_raw_file_with(
            &path,
            &[2, 2, 2],
            &[1.0; 8],
            &[2, 2, 2, 3],
            &BOX,
            Some("pienerf-model"),
        );
        assert!(read_err(&path).contains("expected 'pienerf-radiance-grid'"));
        let path = dir.path().join("nodensity.h5");
        write_raw_file(&path, &[], &[], &[1, 1, 1, 3], &BOX);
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
