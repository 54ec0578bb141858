//! Export: the reduced model (per-IP modal data, rigid properties, provenance) and the
//! full-space data, written as `model.h5` and `model.pien`.

use std::path::Path;

use pienerf_runtime::io::atomic::temporary_sibling;
use pienerf_runtime::io::model_h5::{self, FullSpace};
use pienerf_runtime::io::pack;
use pienerf_runtime::model::{
    Cubature, FORMAT_VERSION, IntegrationPointData, ModeData, Provenance, ReducedModel,
    RigidProperties,
};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::meshless::qgmls::ShapeFunctions;
use crate::sampling::IntegrationPoints;

/// Modes in kernel-DOF space: `vectors[m·dofs + d]` (column-major `dofs × r`).
pub struct Modes<'a> {
    pub eigenvalues: &'a [f64],
    pub rigid_modes: usize,
    pub vectors: &'a [f64],
    pub dofs: usize,
}

/// Evaluates every mode at every IP: displacement, gradient and Hessian (f32, IP-major, the
/// layout documented in [`pienerf_runtime::model`]).
pub fn mode_data(sf: &ShapeFunctions, modes: &Modes) -> ModeData {
    let r = modes.eigenvalues.len();
    let s = sf.basis.slots();
    let n = sf.ip_count();
    let per_ip: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = (0..n)
        .into_par_iter()
        .map(|k| {
            let mut u = vec![0.0f64; r * 3];
            let mut g = vec![0.0f64; r * 9];
            let mut h = vec![0.0f64; r * 27];
            for e in sf.entries(k) {
                let kernel = sf.kernel_index[e] as usize;
                for a in 0..s {
                    let idx = e * s + a;
                    let dof0 = (kernel * s + a) * 3;
                    for m in 0..r {
                        let q = &modes.vectors[m * modes.dofs + dof0..m * modes.dofs + dof0 + 3];
                        for c in 0..3 {
                            u[m * 3 + c] += sf.value[idx] * q[c];
                            for j in 0..3 {
                                g[m * 9 + 3 * c + j] += sf.gradient[idx * 3 + j] * q[c];
                                for l in 0..3 {
                                    h[m * 27 + 9 * c + 3 * j + l] +=
                                        sf.hessian[idx * 9 + 3 * j + l] * q[c];
                                }
                            }
                        }
                    }
                }
            }
            let f = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<f32>>();
            (f(u), f(g), f(h))
        })
        .collect();
    let mut data = ModeData {
        eigenvalues: modes.eigenvalues.to_vec(),
        rigid_modes: modes.rigid_modes,
        displacement: Vec::with_capacity(n * r * 3),
        gradient: Vec::with_capacity(n * r * 9),
        hessian: Vec::with_capacity(n * r * 27),
    };
    for (u, g, h) in per_ip {
        data.displacement.extend(u);
        data.gradient.extend(g);
        data.hessian.extend(h);
    }
    data
}

/// Mass, centre of mass (metres) and inertia about it (kg·m², including each cuboid's own
/// inertia `ρV/12 (h_b² + h_c²)`).
pub fn rigid_properties(ips: &IntegrationPoints) -> (f64, [f64; 3], [[f64; 3]; 3]) {
    let mut mass = 0.0;
    let mut first = [0.0; 3];
    for k in 0..ips.len() {
        let m = ips.density[k] * ips.volume[k];
        mass += m;
        (0..3).for_each(|i| first[i] += m * ips.position[k][i]);
    }
    let com = first.map(|f| f / mass.max(f64::MIN_POSITIVE));
    let mut inertia = [[0.0; 3]; 3];
    for k in 0..ips.len() {
        let m = ips.density[k] * ips.volume[k];
        let r: [f64; 3] = std::array::from_fn(|i| ips.position[k][i] - com[i]);
        let h = ips.extent[k];
        let r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2];
        for i in 0..3 {
            for j in 0..3 {
                inertia[i][j] += m * (if i == j { r2 } else { 0.0 } - r[i] * r[j]);
            }
            let (b, c) = ((i + 1) % 3, (i + 2) % 3);
            inertia[i][i] += m * (h[b] * h[b] + h[c] * h[c]) / 12.0;
        }
    }
    (mass, com, inertia)
}

/// Assembles the [`ReducedModel`] (positions converted back to scene units with `scale`).
pub fn reduced_model(
    ips: &IntegrationPoints,
    modes: ModeData,
    scale: f64,
    provenance: Provenance,
    cubature: Cubature,
) -> ReducedModel {
    let (mass, com, inertia) = rigid_properties(ips);
    ReducedModel {
        format_version: FORMAT_VERSION,
        provenance,
        scale,
        ips: IntegrationPointData {
            position: ips.position.iter().map(|p| p.map(|v| v / scale)).collect(),
            ..ips.clone()
        },
        modes,
        cubature,
        rigid: RigidProperties {
            mass,
            center_of_mass: com.map(|v| v / scale),
            inertia,
        },
        capture: None,
    }
}

/// Writes `MODEL.h5` and, next to it, `MODEL.pien` (same stem). Returns the pack path.
///
/// Both are written whole under temporary names in the output folder
/// ([`pienerf_runtime::io::atomic::temporary_sibling`]) and renamed only when both are
/// complete, pack first: a run killed at any point leaves each output name holding either its
/// older file or the new one, never a partial file, and the two can disagree only when the kill
/// falls between the two renames. A run killed before the renames leaves its temporary files
/// (`.NAME.tmp-PID`) behind; one that fails removes them.
pub fn write(path: &Path, model: &ReducedModel, full: &FullSpace) -> Result<std::path::PathBuf> {
    let pack_path = path.with_extension("pien");
    let tmp_h5 = temporary_sibling(path);
    let tmp_pack = temporary_sibling(&pack_path);
    let result = (|| {
        model_h5::write_model(&tmp_h5, model, Some(full))?;
        pack::write(&tmp_pack, model)?;
        std::fs::rename(&tmp_pack, &pack_path).map_err(|e| Error::io(&pack_path, e))?;
        std::fs::rename(&tmp_h5, path).map_err(|e| Error::io(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp_h5);
        let _ = std::fs::remove_file(&tmp_pack);
    }
    result.map(|()| pack_path)
}
