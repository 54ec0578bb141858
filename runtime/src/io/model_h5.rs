//! The self-describing model file `model.h5` (DESIGN §6; every path documented in
//! `docs/FORMAT.md`). The runtime reads the [`ReducedModel`] part; the precompute also writes
//! the full-space data ([`FullSpace`]: kernels, K, M, the mode basis in kernel-DOF space) for
//! outside tools and benchmarks.

use std::path::Path;

use rust_hdf5::H5Type;

use crate::error::{Error, Result};
use crate::io::h5::{
    self, Group, H5Result, Storage, h5err, read_array, read_scalar_attr, read_str_attr,
    read_vec_attr, write_array, write_array_stored, write_scalar_attr, write_str_attr,
    write_vec_attr,
};
use crate::math::sparse::CsrMatrix;
use crate::model::{
    Cubature, FORMAT_VERSION, IntegrationPointData, ModeData, Provenance, ReducedModel,
    RigidProperties,
};

/// Layout versions this build reads: version 1 is version 2 without the optional `/capture`
/// group, so a version-1 file reads as a model without a capture record.
pub const READABLE_VERSIONS: [u32; 2] = [1, FORMAT_VERSION];

/// Value of the root attribute `format`.
pub const FORMAT_NAME: &str = "pienerf-model";

/// `/modes` attribute `basis_kind` of a basis of linear elastic modes (eigenvectors of K, M).
pub const BASIS_KIND_LINEAR_MODES: &str = "linear-modes";
/// `/modes` attribute `basis_kind` of the mass-PCA basis of linear modes and modal derivatives
/// (M-orthonormal, K-orthogonal Ritz vectors; not eigenvectors of the full pencil).
pub const BASIS_KIND_MODAL_DERIVATIVES: &str = "modal-derivatives-pca";

/// Full-space data that only the precompute produces: the discretisation and its matrices.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FullSpace {
    /// Kernel centres, scene units. `[n][3]`.
    pub kernel_position: Vec<[f64; 3]>,
    /// Kernel support radii, scene units. `[n]`.
    pub kernel_radius: Vec<f64>,
    /// `"quadratic"` or `"linear"`.
    pub basis: String,
    /// DOFs per kernel (30 or 12).
    pub dofs_per_kernel: usize,
    /// Stiffness K, N/m, `[dofs × dofs]`.
    pub stiffness: CsrMatrix,
    /// Mass M, kg, `[dofs × dofs]`.
    pub mass: CsrMatrix,
    /// Modes in kernel-DOF space, M-orthonormal, row-major `[dofs][r]`.
    pub mode_basis: Vec<f64>,
    /// Relative residual ‖Kφ − λMφ‖/‖Kφ‖ per mode (rigid modes: ‖Kφ‖ relative to ‖K‖). `[r]`.
    pub residuals: Vec<f64>,
    /// The shift σ of the shift-invert eigen-solver, rad²/s².
    pub shift: f64,
    /// What the mode basis is: [`BASIS_KIND_LINEAR_MODES`] or [`BASIS_KIND_MODAL_DERIVATIVES`]
    /// (the `/modes` attribute `basis_kind`; files without it hold linear modes).
    pub basis_kind: String,
    /// Estimated relative discretisation error |f − f_∞| / f_∞ per mode, 0 for rigid modes
    /// (the optional `/modes` dataset `estimated_relative_error`, `[r]`; written by
    /// `build --error-estimate`, absent otherwise).
    pub estimated_relative_error: Option<Vec<f64>>,
}

/// Writes `model` (and, when given, the full-space data) to `path` atomically.
pub fn write_model(path: &Path, model: &ReducedModel, full: Option<&FullSpace>) -> Result<()> {
    model
        .check()
        .map_err(|reason| Error::invalid(path, reason))?;
    h5::write_atomically(path, |file| {
        write_contents(file, model, full).map_err(h5err(path))
    })
}

fn write_contents(
    file: &Group<'_>,
    model: &ReducedModel,
    full: Option<&FullSpace>,
) -> H5Result<()> {
    write_str_attr(file, "format", FORMAT_NAME)?;
    write_scalar_attr(file, "format_version", model.format_version)?;
    let p = &model.provenance;
    write_str_attr(file, "tool", &p.tool)?;
    write_str_attr(file, "command_line", &p.command_line)?;
    write_str_attr(file, "input_file", &p.input_file)?;
    write_str_attr(file, "created_utc", &p.created_utc)?;
    let names: Vec<&str> = p.stage_seconds.iter().map(|(n, _)| n.as_str()).collect();
    let secs: Vec<f64> = p.stage_seconds.iter().map(|(_, s)| *s).collect();
    write_str_attr(file, "stage_names", &names.join(","))?;
    write_vec_attr(file, "stage_seconds", &secs)?;

    let scene = file.create_group("scene")?;
    write_scalar_attr(&scene, "scale", model.scale)?;
    write_str_attr(&scene, "scale_unit", "m per scene unit")?;

    write_ips(&file.create_group("ips")?, &model.ips)?;
    write_modes(&file.create_group("modes")?, &model.modes, full)?;
    write_cubature(&file.create_group("cubature")?, &model.cubature)?;
    write_rigid(&file.create_group("rigid")?, &model.rigid)?;
    if let Some(capture) = &model.capture {
        crate::io::capture_h5::write_capture(file, capture)?;
    }
    if let Some(full) = full {
        write_full(file, full, model.scale)?;
    }
    Ok(())
}

fn flat3(v: &[[f64; 3]]) -> Vec<f64> {
    v.iter().flatten().copied().collect()
}

fn unflat3(v: &[f64]) -> Vec<[f64; 3]> {
    v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect()
}

fn write_ips(g: &Group<'_>, ips: &IntegrationPointData) -> H5Result<()> {
    let n = ips.len();
    write_array(
        g,
        "position",
        &flat3(&ips.position),
        &[n, 3],
        "scene unit",
        "rest position of each integration point",
    )?;
    write_array(
        g,
        "volume",
        &ips.volume,
        &[n],
        "m^3",
        "volume of each integration point",
    )?;
    write_array(
        g,
        "extent",
        &flat3(&ips.extent),
        &[n, 3],
        "m",
        "cuboid edge lengths along x, y, z",
    )?;
    write_array(g, "mu", &ips.mu, &[n], "Pa", "Lame shear modulus")?;
    write_array(g, "lambda", &ips.lambda, &[n], "Pa", "Lame first parameter")?;
    write_array(g, "density", &ips.density, &[n], "kg/m^3", "mass density")?;
    let pinned: Vec<u8> = ips.pinned.iter().map(|&p| p as u8).collect();
    write_array(
        g,
        "pinned",
        &pinned,
        &[n],
        "1",
        "1 where the integration point is pinned",
    )
}

fn write_modes(g: &Group<'_>, modes: &ModeData, full: Option<&FullSpace>) -> H5Result<()> {
    let r = modes.count();
    let n = modes.displacement.len() / (3 * r.max(1));
    write_scalar_attr(g, "rigid_modes", modes.rigid_modes as u64)?;
    write_array(
        g,
        "eigenvalues",
        &modes.eigenvalues,
        &[r],
        "rad^2/s^2",
        "generalised eigenvalues of K phi = lambda M phi, ascending, rigid first",
    )?;
    write_array(
        g,
        "frequencies_hz",
        &modes.frequencies_hz(),
        &[r],
        "Hz",
        "sqrt(lambda)/(2 pi)",
    )?;
    write_array(
        g,
        "ip_displacement",
        &modes.displacement,
        &[n, r, 3],
        "m",
        "[ip][mode][component] displacement per unit modal coordinate",
    )?;
    write_array(
        g,
        "ip_gradient",
        &modes.gradient,
        &[n, r, 3, 3],
        "1",
        "[ip][mode][c][j] = d u_c / d X_j (X in metres)",
    )?;
    write_array(
        g,
        "ip_hessian",
        &modes.hessian,
        &[n, r, 3, 3, 3],
        "1/m",
        "[ip][mode][c][j][l] = d2 u_c / dX_j dX_l",
    )?;
    if let Some(full) = full {
        let dofs = full.stiffness.nrows;
        write_array(
            g,
            "basis",
            &full.mode_basis,
            &[dofs, r],
            "m",
            "modes in kernel-DOF space, M-orthonormal, [dof][mode]",
        )?;
        write_array(
            g,
            "residuals",
            &full.residuals,
            &[r],
            "1",
            "relative residual per mode",
        )?;
        write_scalar_attr(g, "shift", full.shift)?;
        write_str_attr(g, "basis_kind", &full.basis_kind)?;
        if let Some(estimate) = &full.estimated_relative_error {
            write_array(
                g,
                "estimated_relative_error",
                estimate,
                &[r],
                "1",
                "estimated relative frequency error per mode, |f - f_inf| / f_inf, 0 for rigid",
            )?;
        }
    }
    Ok(())
}

fn write_cubature(g: &Group<'_>, c: &Cubature) -> H5Result<()> {
    let m = c.ip_index.len();
    write_array(
        g,
        "ip_index",
        &c.ip_index,
        &[m],
        "1",
        "indices of cubature integration points",
    )?;
    write_array(
        g,
        "weight",
        &c.weight,
        &[m],
        "1",
        "non-negative weight multiplying each point's energy",
    )?;
    if let Some(e) = c.training_error {
        write_scalar_attr(g, "training_error", e)?;
    }
    Ok(())
}

fn write_rigid(g: &Group<'_>, r: &RigidProperties) -> H5Result<()> {
    write_scalar_attr(g, "mass", r.mass)?;
    write_vec_attr(g, "center_of_mass", &r.center_of_mass)?;
    write_vec_attr(
        g,
        "inertia",
        &r.inertia.iter().flatten().copied().collect::<Vec<_>>(),
    )?;
    write_str_attr(
        g,
        "units",
        "mass kg; center_of_mass scene units; inertia kg m^2 about the centre of mass, row-major 3x3",
    )
}

fn write_full(file: &Group<'_>, full: &FullSpace, scale: f64) -> H5Result<()> {
    let k = file.create_group("kernels")?;
    let n = full.kernel_radius.len();
    write_str_attr(&k, "basis", &full.basis)?;
    write_scalar_attr(&k, "dofs_per_kernel", full.dofs_per_kernel as u64)?;
    let pos: Vec<f64> = flat3(&full.kernel_position);
    write_array(
        &k,
        "position",
        &pos,
        &[n, 3],
        "scene unit",
        "kernel centres",
    )?;
    write_array(
        &k,
        "radius",
        &full.kernel_radius,
        &[n],
        "scene unit",
        "kernel support radii",
    )?;
    write_scalar_attr(&k, "scale", scale)?;
    let m = file.create_group("matrices")?;
    let k = m.create_group("stiffness")?;
    write_csr(&k, &full.stiffness, "N/m", Storage::Raw, None)?;
    // M keeps K's block pattern (its off-diagonal component entries are structural zeros, which
    // deflate removes); when the patterns agree, M's indices and indptr are hard links to K's.
    let shared = (full.mass.indptr == full.stiffness.indptr
        && full.mass.indices == full.stiffness.indices)
        .then_some("/matrices/stiffness");
    write_csr(
        &m.create_group("mass")?,
        &full.mass,
        "kg",
        Storage::Deflate,
        shared,
    )
}

/// Writes `a` as a SciPy-style CSR group: `data` stored as `values`, `indices` as i32 when
/// they fit (else i64), `indptr` as i64. With `pattern_of`, the group holding an identical
/// pattern, `indices` and `indptr` become hard links to its datasets.
fn write_csr(
    g: &Group<'_>,
    a: &CsrMatrix,
    unit: &str,
    values: Storage,
    pattern_of: Option<&str>,
) -> H5Result<()> {
    write_array_stored(g, "data", &a.data, &[a.nnz()], unit, "CSR values", values)?;
    if let Some(src) = pattern_of {
        g.link_hard(&format!("{src}/indices"), "indices")?;
        g.link_hard(&format!("{src}/indptr"), "indptr")?;
    } else {
        write_indices(g, "indices", &a.indices, a.ncols, "CSR column indices")?;
        let indptr: Vec<i64> = a.indptr.iter().map(|&x| x as i64).collect();
        write_array_stored(
            g,
            "indptr",
            &indptr,
            &[a.nrows + 1],
            "1",
            "CSR row pointers",
            Storage::ShuffleDeflate,
        )?;
    }
    write_vec_attr(g, "shape", &[a.nrows as i64, a.ncols as i64])?;
    write_str_attr(g, "unit", unit)?;
    write_str_attr(
        g,
        "layout",
        "scipy.sparse.csr_matrix((data, indices, indptr), shape)",
    )
}

/// Writes index values below `bound` as i32 when `bound` fits, else as i64 (shuffled, deflated).
fn write_indices(
    g: &Group<'_>,
    name: &str,
    values: &[usize],
    bound: usize,
    description: &str,
) -> H5Result<()> {
    if i32::try_from(bound).is_ok() {
        write_index_array::<i32>(g, name, values, description)
    } else {
        write_index_array::<i64>(g, name, values, description)
    }
}

fn write_index_array<T: H5Type + TryFrom<usize>>(
    g: &Group<'_>,
    name: &str,
    values: &[usize],
    description: &str,
) -> H5Result<()> {
    let v: Vec<T> = values
        .iter()
        .map(|&x| T::try_from(x).unwrap_or_else(|_| unreachable!("index below its bound")))
        .collect();
    let shape = [values.len()];
    write_array_stored(
        g,
        name,
        &v,
        &shape,
        "1",
        description,
        Storage::ShuffleDeflate,
    )
}

/// Reads the reduced model from `path`, checking the format identity, version and shapes.
pub fn read_model(path: &Path) -> Result<ReducedModel> {
    let file = open_model(path)?;
    let root = Group::root(&file);
    let file = &root;
    let e = h5err(path);
    let provenance = Provenance {
        tool: read_str_attr(file, "tool").map_err(&e)?,
        command_line: read_str_attr(file, "command_line").map_err(&e)?,
        input_file: read_str_attr(file, "input_file").map_err(&e)?,
        created_utc: read_str_attr(file, "created_utc").map_err(&e)?,
        stage_seconds: read_stage_seconds(file, path)?,
    };
    let group = |name: &str| {
        file.group(name)
            .map_err(|_| Error::format(path, format!("missing group /{name}")))
    };
    let scene = group("scene")?;
    let scale = read_scalar_attr::<f64>(&scene, "scale").map_err(&e)?;
    let ips = read_ips(&group("ips")?, path)?;
    let modes = read_modes(&group("modes")?, ips.len(), path)?;
    let cubature = read_cubature(&group("cubature")?, path)?;
    let rigid = read_rigid(&group("rigid")?, path)?;
    let capture = crate::io::capture_h5::read_capture(file, path)?;
    // A version-1 file (no /capture) is upgraded in memory to the current layout.
    let model = ReducedModel {
        format_version: FORMAT_VERSION,
        provenance,
        scale,
        ips,
        modes,
        cubature,
        rigid,
        capture,
    };
    model
        .check()
        .map_err(|reason| Error::invalid(path, reason))?;
    Ok(model)
}

fn read_stage_seconds(file: &Group<'_>, path: &Path) -> Result<Vec<(String, f64)>> {
    let names = read_str_attr(file, "stage_names").map_err(h5err(path))?;
    let secs = read_vec_attr::<f64>(file, "stage_seconds").map_err(h5err(path))?;
    let names: Vec<String> = names
        .split(',')
        .filter(|n| !n.is_empty())
        .map(String::from)
        .collect();
    if names.len() != secs.len() {
        return Err(Error::invalid(
            path,
            "stage_names and stage_seconds differ in length",
        ));
    }
    Ok(names.into_iter().zip(secs).collect())
}

/// Opens a model file and checks `format` and `format_version`.
pub fn open_model(path: &Path) -> Result<rust_hdf5::H5File> {
    let file = h5::open_file(path)?;
    let root = Group::root(&file);
    let format = read_str_attr(&root, "format")
        .map_err(|_| Error::format(path, "root attribute 'format' missing"))?;
    if format != FORMAT_NAME {
        return Err(Error::format(
            path,
            format!("format is '{format}', expected '{FORMAT_NAME}'"),
        ));
    }
    let version = read_scalar_attr::<u32>(&root, "format_version")
        .map_err(|_| Error::format(path, "root attribute 'format_version' missing"))?;
    if !READABLE_VERSIONS.contains(&version) {
        return Err(Error::Version {
            path: path.into(),
            found: version,
            supported: FORMAT_VERSION,
        });
    }
    Ok(file)
}

fn read_ips(g: &Group<'_>, path: &Path) -> Result<IntegrationPointData> {
    let (position, shape) = read_array::<f64>(g, "position", &[None, Some(3)], path)?;
    let n = Some(shape[0]);
    let vec1 = |name: &str| read_array::<f64>(g, name, &[n], path).map(|(v, _)| v);
    let (extent, _) = read_array::<f64>(g, "extent", &[n, Some(3)], path)?;
    let (pinned, _) = read_array::<u8>(g, "pinned", &[n], path)?;
    Ok(IntegrationPointData {
        position: unflat3(&position),
        volume: vec1("volume")?,
        extent: unflat3(&extent),
        mu: vec1("mu")?,
        lambda: vec1("lambda")?,
        density: vec1("density")?,
        pinned: pinned.iter().map(|&p| p != 0).collect(),
    })
}

fn read_modes(g: &Group<'_>, n_ips: usize, path: &Path) -> Result<ModeData> {
    let (eigenvalues, shape) = read_array::<f64>(g, "eigenvalues", &[None], path)?;
    let (n, r) = (Some(n_ips), Some(shape[0]));
    let rigid_modes = read_scalar_attr::<u64>(g, "rigid_modes").map_err(h5err(path))? as usize;
    let (displacement, _) = read_array::<f32>(g, "ip_displacement", &[n, r, Some(3)], path)?;
    let (gradient, _) = read_array::<f32>(g, "ip_gradient", &[n, r, Some(3), Some(3)], path)?;
    let three = Some(3);
    let (hessian, _) = read_array::<f32>(g, "ip_hessian", &[n, r, three, three, three], path)?;
    Ok(ModeData {
        eigenvalues,
        rigid_modes,
        displacement,
        gradient,
        hessian,
    })
}

fn read_cubature(g: &Group<'_>, path: &Path) -> Result<Cubature> {
    let (ip_index, shape) = read_array::<u32>(g, "ip_index", &[None], path)?;
    let (weight, _) = read_array::<f64>(g, "weight", &[Some(shape[0])], path)?;
    let training_error = read_scalar_attr::<f64>(g, "training_error").ok();
    Ok(Cubature {
        ip_index,
        weight,
        training_error,
    })
}

fn read_rigid(g: &Group<'_>, path: &Path) -> Result<RigidProperties> {
    let e = h5err(path);
    let com = read_vec_attr::<f64>(g, "center_of_mass").map_err(&e)?;
    let inertia = read_vec_attr::<f64>(g, "inertia").map_err(&e)?;
    if com.len() != 3 || inertia.len() != 9 {
        return Err(Error::invalid(path, "/rigid attributes have wrong lengths"));
    }
    let mut tensor = [[0.0; 3]; 3];
    for (i, v) in inertia.iter().enumerate() {
        tensor[i / 3][i % 3] = *v;
    }
    Ok(RigidProperties {
        mass: read_scalar_attr::<f64>(g, "mass").map_err(&e)?,
        center_of_mass: [com[0], com[1], com[2]],
        inertia: tensor,
    })
}

/// Reads the full-space data, if the file has it (`/kernels` and `/matrices`).
pub fn read_full_space(path: &Path) -> Result<Option<FullSpace>> {
    let file = open_model(path)?;
    let file = Group::root(&file);
    let (Ok(k), Ok(m), Ok(modes)) = (
        file.group("kernels"),
        file.group("matrices"),
        file.group("modes"),
    ) else {
        return Ok(None);
    };
    let e = h5err(path);
    let (pos, shape) = read_array::<f64>(&k, "position", &[None, Some(3)], path)?;
    let (kernel_radius, _) = read_array::<f64>(&k, "radius", &[Some(shape[0])], path)?;
    let stiffness = read_csr(&m.group("stiffness").map_err(&e)?, path)?;
    let mass = read_csr(&m.group("mass").map_err(&e)?, path)?;
    let (mode_basis, _) = read_array::<f64>(&modes, "basis", &[Some(stiffness.nrows), None], path)?;
    let (residuals, _) = read_array::<f64>(&modes, "residuals", &[None], path)?;
    let residuals_len = residuals.len();
    Ok(Some(FullSpace {
        kernel_position: unflat3(&pos),
        kernel_radius,
        basis: read_str_attr(&k, "basis").map_err(&e)?,
        dofs_per_kernel: read_scalar_attr::<u64>(&k, "dofs_per_kernel").map_err(&e)? as usize,
        stiffness,
        mass,
        mode_basis,
        residuals,
        shift: read_scalar_attr::<f64>(&modes, "shift").map_err(&e)?,
        basis_kind: read_str_attr(&modes, "basis_kind")
            .unwrap_or_else(|_| BASIS_KIND_LINEAR_MODES.to_string()),
        estimated_relative_error: read_optional_estimate(&modes, residuals_len, path)?,
    }))
}

/// The optional `/modes/estimated_relative_error` dataset, one entry per mode.
fn read_optional_estimate(modes: &Group<'_>, r: usize, path: &Path) -> Result<Option<Vec<f64>>> {
    if modes.dataset("estimated_relative_error").is_err() {
        return Ok(None);
    }
    let (estimate, _) = read_array::<f64>(modes, "estimated_relative_error", &[Some(r)], path)?;
    Ok(Some(estimate))
}

/// Reads a SciPy-layout CSR group (`data`, `indices`, `indptr`, attribute `shape`) and checks
/// its structure.
pub fn read_csr(g: &Group<'_>, path: &Path) -> Result<CsrMatrix> {
    let shape = read_vec_attr::<i64>(g, "shape").map_err(h5err(path))?;
    if shape.len() != 2 || shape.iter().any(|&s| s < 0) {
        return Err(Error::invalid(
            path,
            format!("{}: bad shape attribute", g.path()),
        ));
    }
    let (data, s) = read_array::<f64>(g, "data", &[None], path)?;
    let (indices, _) = read_array::<i64>(g, "indices", &[Some(s[0])], path)?;
    let (indptr, _) = read_array::<i64>(g, "indptr", &[Some(shape[0] as usize + 1)], path)?;
    let to_usize = |v: Vec<i64>| -> Result<Vec<usize>> {
        v.into_iter()
            .map(|x| usize::try_from(x).map_err(|_| Error::invalid(path, "negative CSR index")))
            .collect()
    };
    let a = CsrMatrix {
        nrows: shape[0] as usize,
        ncols: shape[1] as usize,
        indptr: to_usize(indptr)?,
        indices: to_usize(indices)?,
        data,
    };
    a.validate()
        .map_err(|r| Error::invalid(path, format!("{}: {r}", g.path())))?;
    Ok(a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::testing::synthetic;

    fn full_space(n_kernels: usize, r: usize) -> FullSpace {
        let dofs = 30 * n_kernels;
        let mut k = CsrMatrix {
            nrows: dofs,
            ncols: dofs,
            ..Default::default()
        };
        k.indptr.push(0);
        for i in 0..dofs {
            for j in [i.saturating_sub(1), i, (i + 1).min(dofs - 1)] {
                if k.indices.last() != Some(&j) || k.indptr.last() == Some(&k.indices.len()) {
                    k.indices.push(j);
                    k.data.push(if i == j { 2.0 } else { -1.0 });
                }
            }
            k.indptr.push(k.indices.len());
        }
        FullSpace {
            kernel_position: (0..n_kernels).map(|i| [i as f64, 0.5, 0.25]).collect(),
            kernel_radius: vec![0.3; n_kernels],
            basis: "quadratic".into(),
            dofs_per_kernel: 30,
            mass: k.clone(),
            stiffness: k,
            mode_basis: (0..dofs * r).map(|i| i as f64 * 1e-3).collect(),
            residuals: vec![1e-12; r],
            shift: -12.5,
            basis_kind: BASIS_KIND_MODAL_DERIVATIVES.into(),
            estimated_relative_error: Some((0..r).map(|i| i as f64 * 1e-3).collect()),
        }
    }

    #[test]
    fn hdf5_round_trip_is_exact() {
        let m = synthetic(5000, 12, 5);
        let full = full_space(7, 12);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.h5");
        write_model(&p, &m, Some(&full)).unwrap();
        assert_eq!(read_model(&p).unwrap(), m);
        assert_eq!(read_full_space(&p).unwrap().unwrap(), full);
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temporary left"
        );
        // K and M share their pattern here: M's indices and indptr are hard links to K's
        // datasets (the h5py interop test checks that both names reach one object).
        // A mass with its own (diagonal) pattern is written in full.
        let mut lumped = full.clone();
        let n = lumped.stiffness.nrows;
        lumped.mass = CsrMatrix {
            nrows: n,
            ncols: n,
            indptr: (0..=n).collect(),
            indices: (0..n).collect(),
            data: vec![0.5; n],
        };
        write_model(&p, &m, Some(&lumped)).unwrap();
        assert_eq!(read_full_space(&p).unwrap().unwrap(), lumped);
    }

    #[test]
    fn a_capture_record_round_trips_and_a_version_1_file_reads_without_one() {
        let m = crate::model::testing::synthetic_captured(40, 8, 2);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.h5");
        write_model(&p, &m, None).unwrap();
        assert_eq!(read_model(&p).unwrap(), m);
        let mut plain = m.clone();
        plain.capture = None;
        write_model(&p, &plain, None).unwrap();
        let file = rust_hdf5::H5File::open_rw(&p).unwrap();
        write_scalar_attr(&Group::root(&file), "format_version", 1u32).unwrap();
        drop(file);
        let file = h5::open_file(&p).unwrap();
        let version: u32 = read_scalar_attr(&Group::root(&file), "format_version").unwrap();
        assert_eq!(version, 1);
        drop(file);
        assert_eq!(read_model(&p).unwrap(), plain);
    }

    #[test]
    fn wrong_identity_truncation_and_foreign_files_are_one_line_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.h5");
        write_model(&p, &synthetic(30, 7, 6), None).unwrap();
        assert!(read_full_space(&p).unwrap().is_none());

        let bytes = std::fs::read(&p).unwrap();
        let t = dir.path().join("t.h5");
        std::fs::write(&t, &bytes[..bytes.len() / 2]).unwrap();
        let not_h5 = dir.path().join("n.h5");
        std::fs::write(&not_h5, b"this is not hdf5 at all").unwrap();
        let other = dir.path().join("o.h5");
        h5::write_atomically(&other, |f| {
            write_str_attr(f, "format", "something-else").map_err(h5err(&other))
        })
        .unwrap();
        let old = dir.path().join("v.h5");
        h5::write_atomically(&old, |f| {
            write_str_attr(f, "format", FORMAT_NAME).map_err(h5err(&old))?;
            write_scalar_attr(f, "format_version", 999u32).map_err(h5err(&old))
        })
        .unwrap();
        for (path, needle) in [
            (&t, ""),
            (&not_h5, "not an HDF5 file"),
            (&other, "something-else"),
            (&old, "version 999"),
            (&dir.path().to_path_buf(), "directory"),
            (&dir.path().join("missing.h5"), "No such file"),
        ] {
            let msg = read_model(path).unwrap_err().to_string();
            assert!(!msg.contains('\n'), "multi-line error: {msg}");
            assert!(msg.contains(needle), "{msg} lacks {needle}");
        }
    }
}
