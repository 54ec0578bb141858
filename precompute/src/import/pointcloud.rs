//! PIE-NeRF point-cloud PLYs as integration points, and telling the kinds of PLY apart.
//!
//! The original code writes a `vertex` element with `x y z vp` (double; `vp` = volume per
//! point, scene units³) and its simulator reads `x y z mass mu lam pin`; files in the wild mix
//! the two (e.g. `x y z vp pin lam mu mass`). Every combination is read, in any scalar type:
//!
//! - position: `x y z` × `scale` → metres;
//! - volume V: `vp`·scale³ (m³) when present, else `mass / ρ_default` (m³) — a file needs one
//!   of `vp` and `mass`;
//! - density ρ: `mass / V` (kg/m³) when both `mass` and `vp` are present, else the default
//!   material's; `mass` is in kg;
//! - μ, λ: `mu`, `lam` in Pa per point where present, else the default material's Lamé
//!   parameters (each independently); μ > 0 and the bulk modulus λ + 2μ/3 > 0 are required;
//! - pinned: `pin ≠ 0`, OR-ed with the pin boxes (scene units);
//! - cuboid: a cube of edge ∛V per axis.
//!
//! Points are taken as they are (no resampling).

use std::path::Path;

use pienerf_runtime::io::ply::header::{PlyHeader, read_header};
use pienerf_runtime::io::ply::read::read_ply_filtered;

use crate::error::{Error, Result};
use crate::import::mesh::ply::FACE_INDEX_PROPERTIES;
use crate::sampling::{IntegrationPoints, Material, PinBox};

/// The vertex properties a point cloud may carry.
const POINT_PROPERTIES: [&str; 8] = ["x", "y", "z", "vp", "mass", "mu", "lam", "pin"];

/// Vertex properties that mark a 3D Gaussian splatting file.
const GAUSSIAN_MARKERS: [&str; 4] = ["opacity", "scale_0", "rot_0", "f_dc_0"];

/// What a PLY file holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyKind {
    /// 3D Gaussian splats (read with `pienerf_runtime::field::gaussians`).
    Gaussians,
    /// A PIE-NeRF point cloud ([`read_point_cloud`]).
    PointCloud,
    /// A triangle/polygon mesh (`crate::import::mesh::ply::read_ply_mesh`).
    Mesh,
}

/// Classifies a PLY header: faces → mesh, 3DGS properties → Gaussians, `vp`/`mass` → point
/// cloud; `None` when it is none of these.
pub fn classify_header(header: &PlyHeader) -> Option<PlyKind> {
    let face_lists = header
        .element("face")
        .is_some_and(|f| f.count > 0 && FACE_INDEX_PROPERTIES.iter().any(|n| f.has_property(n)));
    let vertex = header.element("vertex")?;
    if face_lists {
        Some(PlyKind::Mesh)
    } else if GAUSSIAN_MARKERS.iter().all(|n| vertex.has_property(n)) {
        Some(PlyKind::Gaussians)
    } else if vertex.has_property("vp") || vertex.has_property("mass") {
        Some(PlyKind::PointCloud)
    } else {
        None
    }
}

/// Reads only the header of `path` and classifies it ([`classify_header`]).
pub fn classify_ply(path: &Path) -> Result<PlyKind> {
    let header = read_header(path)?;
    classify_header(&header).ok_or_else(|| {
        Error::input(
            path,
            "PLY is neither a mesh (face lists), 3D Gaussian splats (opacity, scale_*, rot_*, f_dc_*) \
             nor a point cloud (vertex vp or mass)",
        )
    })
}

/// Reads a PIE-NeRF point cloud as integration points (see the module documentation).
/// `scale` is metres per scene unit; `pins` are in scene units.
pub fn read_point_cloud(
    path: &Path,
    scale: f64,
    default_material: Material,
    pins: &[PinBox],
) -> Result<IntegrationPoints> {
    if !(scale.is_finite() && scale > 0.0) {
        return Err(Error::Invalid(format!("scale {scale} must be positive")));
    }
    default_material
        .validate()
        .map_err(|r| Error::Invalid(format!("material: {r}")))?;
    let ply = read_ply_filtered(path, &|e, p| e == "vertex" && POINT_PROPERTIES.contains(&p))?;
    let [x, y, z] = ["x", "y", "z"].map(|n| ply.finite_scalar("vertex", n));
    let (x, y, z) = (x?, y?, z?);
    let opt = |n: &str| ply.optional_finite_scalar("vertex", n);
    let (vp, mass, mu, lam, pin) = (
        opt("vp")?,
        opt("mass")?,
        opt("mu")?,
        opt("lam")?,
        opt("pin")?,
    );
    if vp.is_none() && mass.is_none() {
        return Err(Error::input(
            path,
            "point cloud needs a 'vp' (volume) or 'mass' vertex property",
        ));
    }
    if x.is_empty() {
        return Err(Error::input(path, "the point cloud is empty"));
    }
    let (mu0, lam0) = default_material.lame();
    let mut ips = IntegrationPoints::default();
    for i in 0..x.len() {
        let fail = |r: String| Error::input(path, format!("vertex {i}: {r}"));
        let volume = match (vp, mass) {
            (Some(vp), _) => vp[i] * scale.powi(3),
            (None, Some(m)) => m[i] / default_material.density,
            (None, None) => unreachable!("checked above"),
        };
        if !(volume > 0.0 && volume.is_finite()) {
            return Err(fail(format!("volume {volume} m³ must be positive")));
        }
        let density = match (vp, mass) {
            (Some(_), Some(m)) => m[i] / volume,
            _ => default_material.density,
        };
        if !(density > 0.0 && density.is_finite()) {
            return Err(fail(format!("density {density} kg/m³ must be positive")));
        }
        let (m, l) = (mu.map_or(mu0, |v| v[i]), lam.map_or(lam0, |v| v[i]));
        if !(m > 0.0 && l + 2.0 * m / 3.0 > 0.0) {
            return Err(fail(format!(
                "mu {m} Pa, lam {l} Pa: need mu > 0 and lam + 2mu/3 > 0"
            )));
        }
        let p = [x[i], y[i], z[i]];
        let pinned = pin.is_some_and(|v| v[i] != 0.0) || pins.iter().any(|b| b.contains(p));
        let edge = volume.cbrt();
        ips.position.push(p.map(|c| c * scale));
        ips.volume.push(volume);
        ips.extent.push([edge; 3]);
        ips.mu.push(m);
        ips.lambda.push(l);
        ips.density.push(density);
        ips.pinned.push(pinned);
    }
    Ok(ips)
}

#[cfg(test)]
mod tests {
    use super::*;
    use pienerf_runtime::io::ply::write::write_ply;
    use pienerf_runtime::io::ply::{Element, PlyFormat, ScalarType};

    const N: usize = 4;

    fn column(f: impl Fn(usize) -> f64) -> Vec<f64> {
        (0..N).map(f).collect()
    }

    /// A vertex element with x y z and the named extra properties (value = f(name, i)).
    fn cloud(extra: &[&str], f: impl Fn(&str, usize) -> f64) -> Element {
        let mut e = Element::new("vertex", N);
        for name in ["x", "y", "z"].iter().chain(extra) {
            e = e.with_scalar(name, ScalarType::F64, column(|i| f(name, i)));
        }
        e
    }

    fn value(name: &str, i: usize) -> f64 {
        let t = i as f64;
        match name {
            "x" => t,
            "y" => 2.0 * t,
            "z" => -t,
            "vp" => 0.001 * (t + 1.0),
            "mass" => 2.0 * (t + 1.0),
            "mu" => 1e5 * (t + 1.0),
            "lam" => 3e5,
            "pin" => (i % 2) as f64,
            _ => 0.0,
        }
    }

    fn write(dir: &Path, name: &str, e: Element) -> std::path::PathBuf {
        let path = dir.join(name);
        write_ply(&path, PlyFormat::BinaryLittleEndian, &[], &[e]).unwrap();
        path
    }

    #[test]
    fn sampler_form_uses_vp_and_the_default_material() {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), "vp.ply", cloud(&["vp"], value));
        assert_eq!(classify_ply(&path).unwrap(), PlyKind::PointCloud);
        let mat = Material::default();
        let pin = PinBox {
            min: [1.5, -10.0, -10.0],
            max: [10.0, 10.0, 10.0],
        };
        let ips = read_point_cloud(&path, 2.0, mat, &[pin]).unwrap();
        assert_eq!(ips.len(), N);
        let (mu, lam) = mat.lame();
        for i in 0..N {
            assert_eq!(
                ips.position[i],
                [2.0 * i as f64, 4.0 * i as f64, -2.0 * i as f64]
            );
            let v = value("vp", i) * 8.0;
            assert!((ips.volume[i] - v).abs() < 1e-15);
            assert!((ips.extent[i].iter().product::<f64>() - v).abs() < 1e-12 * v);
            assert_eq!(
                (ips.mu[i], ips.lambda[i], ips.density[i]),
                (mu, lam, mat.density)
            );
            assert_eq!(ips.pinned[i], i >= 2);
        }
    }

    #[test]
    fn simulator_and_mixed_forms_read_per_point_materials() {
        let dir = tempfile::tempdir().unwrap();
        let sim = write(
            dir.path(),
            "sim.ply",
            cloud(&["mass", "mu", "lam", "pin"], value),
        );
        let mixed = write(
            dir.path(),
            "mixed.ply",
            cloud(&["vp", "pin", "lam", "mu", "mass"], value),
        );
        let mat = Material::default();
        let a = read_point_cloud(&sim, 1.0, mat, &[]).unwrap();
        let b = read_point_cloud(&mixed, 1.0, mat, &[]).unwrap();
        for i in 0..N {
            // Without vp the volume follows from mass and the default density.
            assert!((a.volume[i] - value("mass", i) / mat.density).abs() < 1e-15);
            assert_eq!(a.density[i], mat.density);
            // With both, ρ = mass / vp.
            assert!((b.volume[i] - value("vp", i)).abs() < 1e-18);
            assert!((b.density[i] - value("mass", i) / value("vp", i)).abs() < 1e-9);
            for ips in [&a, &b] {
                assert_eq!(
                    (ips.mu[i], ips.lambda[i]),
                    (value("mu", i), value("lam", i))
                );
                assert_eq!(ips.pinned[i], i % 2 == 1);
            }
        }
    }

    #[test]
    fn bad_point_clouds_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let mat = Material::default();
        let err = |name: &str, extra: &[&str], f: &dyn Fn(&str, usize) -> f64| {
            let path = write(dir.path(), name, cloud(extra, f));
            read_point_cloud(&path, 1.0, mat, &[])
                .unwrap_err()
                .to_string()
        };
        assert!(
            err("neg.ply", &["vp"], &|n, i| if n == "vp" && i == 2 {
                -1.0
            } else {
                value(n, i)
            })
            .contains("vertex 2")
        );
        assert!(
            err("nan.ply", &["vp"], &|n, i| if n == "y" && i == 1 {
                f64::NAN
            } else {
                value(n, i)
            })
            .contains("vertex 1")
        );
        assert!(
            err("mu.ply", &["vp", "mu"], &|n, i| if n == "mu" {
                0.0
            } else {
                value(n, i)
            })
            .contains("mu > 0")
        );
        assert!(err("novol.ply", &["pin"], &value).contains("'vp' (volume) or 'mass'"));
        let ok = write(dir.path(), "ok.ply", cloud(&["vp"], value));
        assert!(read_point_cloud(&ok, 0.0, mat, &[]).is_err());
        let bad_mat = Material {
            poisson: 0.5,
            ..mat
        };
        assert!(read_point_cloud(&ok, 1.0, bad_mat, &[]).is_err());
    }

    #[test]
    fn classifies_the_three_kinds() {
        let dir = tempfile::tempdir().unwrap();
        let gs_names = [
            "x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1",
            "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
        ];
        let mut gs = Element::new("vertex", 1);
        for n in gs_names {
            gs = gs.with_scalar(n, ScalarType::F32, vec![1.0]);
        }
        assert_eq!(
            classify_ply(&write(dir.path(), "gs.ply", gs)).unwrap(),
            PlyKind::Gaussians
        );
        let vertex = cloud(&[], value);
        let face = Element::new("face", 1).with_list(
            "vertex_indices",
            ScalarType::U8,
            ScalarType::U32,
            &[vec![0.0, 1.0, 2.0]],
        );
        let mesh = dir.path().join("mesh.ply");
        write_ply(&mesh, PlyFormat::Ascii, &[], &[vertex.clone(), face]).unwrap();
        assert_eq!(classify_ply(&mesh).unwrap(), PlyKind::Mesh);
        let plain = write(dir.path(), "plain.ply", vertex);
        assert!(matches!(classify_ply(&plain), Err(Error::Input { .. })));
        let text = dir.path().join("text.ply");
        std::fs::write(&text, "hello").unwrap();
        assert!(classify_ply(&text).is_err());
    }
}
