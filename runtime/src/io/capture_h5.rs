//! The optional `/capture` group of the model file: the [`Capture`] record (docs/FORMAT.md).
//!
//! | path | shape, type | meaning |
//! |---|---|---|
//! | `/capture` attr `up` | `[3]` f64 | unit up vector, scene frame |
//! | `/capture` attr `ground_height`, `ground_normal` | f64, `[3]` f64 | ground plane `n·x = h` (scene units); absent without a ground |
//! | `/capture/region` attrs `origin` `[3]`, `cell`, `dims` `[3]` u64 | | the occupancy grid (scene units) |
//! | `/capture/region/inside` | `[nz, ny, nx]` u8 | 1 for cells of the body |
//! | `/capture/selected_splats` | `[S]` u8 | 1 for source splats that belong to the body (3DGS only) |
//! | `/capture` attrs `summary_names` (comma-separated), `summary_values` `[K]` f64 | | named figures of the selection |

use std::path::Path;

use crate::error::{Error, Result};
use crate::io::h5::{
    Group, H5Result, h5err, read_array, read_str_attr, read_vec_attr, write_array, write_str_attr,
    write_vec_attr,
};
use crate::model::capture::{Capture, GroundPlane, VoxelMask};

/// Writes `capture` as the group `/capture` under `file`.
pub fn write_capture(file: &Group<'_>, capture: &Capture) -> H5Result<()> {
    let g = file.create_group("capture")?;
    write_vec_attr(&g, "up", &capture.up)?;
    if let Some(ground) = &capture.ground {
        write_vec_attr(&g, "ground_height", &[ground.height])?;
        write_vec_attr(&g, "ground_normal", &ground.normal)?;
    }
    let names: Vec<&str> = capture.summary.iter().map(|(n, _)| n.as_str()).collect();
    let values: Vec<f64> = capture.summary.iter().map(|(_, v)| *v).collect();
    write_str_attr(&g, "summary_names", &names.join(","))?;
    write_vec_attr(&g, "summary_values", &values)?;
    let region = g.create_group("region")?;
    let m = &capture.region;
    write_vec_attr(&region, "origin", &m.origin)?;
    write_vec_attr(&region, "cell", &[m.cell])?;
    write_vec_attr(&region, "dims", &m.dims.map(|d| d as u64))?;
    let inside: Vec<u8> = m.inside.iter().map(|&b| b as u8).collect();
    let [nx, ny, nz] = m.dims;
    write_array(
        &region,
        "inside",
        &inside,
        &[nz, ny, nx],
        "1",
        "1 for the occupancy cells of the selected body",
    )?;
    if let Some(sel) = &capture.selected_splats {
        let flags: Vec<u8> = sel.iter().map(|&b| b as u8).collect();
        write_array(
            &g,
            "selected_splats",
            &flags,
            &[flags.len()],
            "1",
            "1 for the source file's splats that move with the body, file order",
        )?;
    }
    Ok(())
}

/// Reads `/capture` if the file has one.
pub fn read_capture(file: &Group<'_>, path: &Path) -> Result<Option<Capture>> {
    let Ok(g) = file.group("capture") else {
        return Ok(None);
    };
    let e = h5err(path);
    let up = vec3(&read_vec_attr::<f64>(&g, "up").map_err(&e)?, "up", path)?;
    let ground = match read_vec_attr::<f64>(&g, "ground_height") {
        Ok(h) if h.len() == 1 => Some(GroundPlane {
            height: h[0],
            normal: vec3(
                &read_vec_attr::<f64>(&g, "ground_normal").map_err(&e)?,
                "ground_normal",
                path,
            )?,
        }),
        Ok(_) => {
            return Err(Error::invalid(
                path,
                "/capture ground_height is not a scalar",
            ));
        }
        Err(_) => None,
    };
    let names = read_str_attr(&g, "summary_names").map_err(&e)?;
    let values = read_vec_attr::<f64>(&g, "summary_values").map_err(&e)?;
    let names: Vec<String> = names
        .split(',')
        .filter(|n| !n.is_empty())
        .map(String::from)
        .collect();
    if names.len() != values.len() {
        return Err(Error::invalid(
            path,
            "/capture summary_names and summary_values differ in length",
        ));
    }
    let region = read_region(&g, path)?;
    let selected_splats = match g.dataset("selected_splats") {
        Ok(_) => {
            let (flags, _) = read_array::<u8>(&g, "selected_splats", &[None], path)?;
            Some(flags.iter().map(|&b| b != 0).collect())
        }
        Err(_) => None,
    };
    Ok(Some(Capture {
        up,
        ground,
        region,
        selected_splats,
        summary: names.into_iter().zip(values).collect(),
    }))
}

fn read_region(g: &Group<'_>, path: &Path) -> Result<VoxelMask> {
    let region = g
        .group("region")
        .map_err(|_| Error::format(path, "missing group /capture/region"))?;
    let e = h5err(path);
    let origin = vec3(
        &read_vec_attr::<f64>(&region, "origin").map_err(&e)?,
        "region origin",
        path,
    )?;
    let cell = read_vec_attr::<f64>(&region, "cell").map_err(&e)?;
    let dims = read_vec_attr::<u64>(&region, "dims").map_err(&e)?;
    if cell.len() != 1 || dims.len() != 3 {
        return Err(Error::invalid(
            path,
            "/capture/region cell or dims malformed",
        ));
    }
    let dims = [dims[0] as usize, dims[1] as usize, dims[2] as usize];
    let [nx, ny, nz] = dims;
    let (inside, _) = read_array::<u8>(&region, "inside", &[Some(nz), Some(ny), Some(nx)], path)?;
    Ok(VoxelMask {
        origin,
        cell: cell[0],
        dims,
        inside: inside.iter().map(|&b| b != 0).collect(),
    })
}

fn vec3(v: &[f64], name: &str, path: &Path) -> Result<[f64; 3]> {
    <[f64; 3]>::try_from(v).map_err(|_| {
        Error::invalid(
            path,
            format!("/capture {name} has {} values, not 3", v.len()),
        )
    })
}
