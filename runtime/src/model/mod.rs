//! The reduced-order model: everything the runtime needs to step the dynamics and warp rays,
//! and nothing about how it was computed (no Q-GMLS kernels, no eigen-solver).
//!
//! # Units and conventions
//! - Rest IP positions are in **scene units**; [`ReducedModel::scale`] gives metres per scene
//!   unit. Every other quantity is SI: volumes in m³, extents in m, μ and λ in Pa, ρ in kg/m³,
//!   eigenvalues in (rad/s)², mode data per unit modal coordinate with displacements in m and
//!   derivatives taken with respect to metres.
//! - Mode data is stored **IP-major** (all modes of one IP are contiguous), as `f32`, because
//!   the runtime's per-frame deformer streams it once per IP:
//!   - displacement `[ip][mode][c]`, index `(k·r + m)·3 + c`;
//!   - gradient `G[ip][mode][c][j] = ∂u_c/∂X_j`, index `(k·r + m)·9 + 3c + j`;
//!   - Hessian `H[ip][mode][c][j][l] = ∂²u_c/∂X_j∂X_l`, index `(k·r + m)·27 + 9c + 3j + l`.
//!
//!   With reduced coordinates z: `F = I + Σ_m z_m G_m` and `∇F[c][j][l] = Σ_m z_m H_m[c][j][l]`
//!   (the last index is the direction of the spatial derivative of `F[c][j]`).

pub mod capture;
pub mod state;

use std::ops::Range;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// The version of the model layout (HDF5 schema and `.pien` pack) that this build writes and reads.
pub const FORMAT_VERSION: u32 = 2;

/// Where a model came from.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// Name and version of the tool that wrote the model, e.g. `pienerf-precompute 0.1.0`.
    pub tool: String,
    /// The full command line that produced the model.
    pub command_line: String,
    /// The scene file the model was built from.
    pub input_file: String,
    /// Creation time, RFC 3339 in UTC.
    pub created_utc: String,
    /// Wall-clock seconds per precompute stage, in pipeline order (`import`, `sample`, …).
    pub stage_seconds: Vec<(String, f64)>,
}

/// Integration points (IPs): small cuboids of material that carry the energy and the mass.
///
/// The precompute builds its IPs in this type too (`pienerf_precompute::sampling`), with
/// positions in metres until the export converts them to scene units.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct IntegrationPointData {
    /// Rest positions, scene units (metres while the precompute holds them). `[N][3]`.
    pub position: Vec<[f64; 3]>,
    /// Volume, m³. `[N]`.
    pub volume: Vec<f64>,
    /// Cuboid edge lengths along x, y, z, m. `[N][3]`.
    pub extent: Vec<[f64; 3]>,
    /// Lamé shear modulus μ, Pa. `[N]`.
    pub mu: Vec<f64>,
    /// Lamé first parameter λ, Pa. `[N]`.
    pub lambda: Vec<f64>,
    /// Mass density ρ, kg/m³. `[N]`.
    pub density: Vec<f64>,
    /// Pinned IPs (held at their rest position). `[N]`.
    pub pinned: Vec<bool>,
}

impl IntegrationPointData {
    pub fn len(&self) -> usize {
        self.position.len()
    }
    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }
}

/// The modal basis, evaluated at every IP.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ModeData {
    /// Generalised eigenvalues λ = ω² in (rad/s)², ascending, rigid modes (λ = 0) first. `[r]`.
    pub eigenvalues: Vec<f64>,
    /// How many leading modes are rigid-body modes (6 for a free body, 0 when pinned).
    pub rigid_modes: usize,
    /// Per-IP displacement, m per unit modal coordinate. `[N][r][3]`, see module docs.
    pub displacement: Vec<f32>,
    /// Per-IP displacement gradient, 1 per unit modal coordinate. `[N][r][3][3]`.
    pub gradient: Vec<f32>,
    /// Per-IP displacement Hessian, 1/m per unit modal coordinate. `[N][r][3][3][3]`.
    pub hessian: Vec<f32>,
}

impl ModeData {
    /// Number of modes r.
    pub fn count(&self) -> usize {
        self.eigenvalues.len()
    }

    /// Mode m's displacement at IP k, `u[c]` (m per unit modal coordinate): values
    /// `(k·r + m)·3 ..` of [`ModeData::displacement`]. m counts all modes, rigid ones first.
    /// Panics if k or m is out of range.
    pub fn displacement(&self, k: usize, m: usize) -> &[f32; 3] {
        self.mode_block(&self.displacement, k, m)
    }

    /// Mode m's displacement gradient at IP k, `G[c][j] = ∂u_c/∂X_j` at `3c + j`: values
    /// `(k·r + m)·9 ..` of [`ModeData::gradient`]. Panics if k or m is out of range.
    pub fn gradient(&self, k: usize, m: usize) -> &[f32; 9] {
        self.mode_block(&self.gradient, k, m)
    }

    /// Mode m's displacement Hessian at IP k, `H[c][j][l] = ∂²u_c/∂X_j∂X_l` at
    /// `9c + 3j + l` (1/m): values `(k·r + m)·27 ..` of [`ModeData::hessian`]. Panics if k or
    /// m is out of range.
    pub fn hessian(&self, k: usize, m: usize) -> &[f32; 27] {
        self.mode_block(&self.hessian, k, m)
    }

    /// The displacements of the consecutive modes `modes` at IP k, contiguous: `[modes][3]`,
    /// mode `modes.start + i` at `3i + c`. Panics if k or the range is out of range.
    pub fn displacements(&self, k: usize, modes: Range<usize>) -> &[f32] {
        self.ip_block(&self.displacement, 3, k, modes)
    }

    /// The gradients of the modes `modes` at IP k, contiguous: `[modes][3][3]`, mode
    /// `modes.start + i` at `9i + 3c + j`. Panics if k or the range is out of range.
    pub fn gradients(&self, k: usize, modes: Range<usize>) -> &[f32] {
        self.ip_block(&self.gradient, 9, k, modes)
    }

    /// The Hessians of the modes `modes` at IP k, contiguous: `[modes][3][3][3]`, mode
    /// `modes.start + i` at `27i + 9c + 3j + l`. Panics if k or the range is out of range.
    pub fn hessians(&self, k: usize, modes: Range<usize>) -> &[f32] {
        self.ip_block(&self.hessian, 27, k, modes)
    }

    /// The `W` values of mode m at IP k in an IP-major array of `W` values per (IP, mode).
    fn mode_block<'a, const W: usize>(&self, data: &'a [f32], k: usize, m: usize) -> &'a [f32; W] {
        let i = self.ip_block(data, W, k, m..m + 1);
        i.try_into().expect("one block of W values")
    }

    /// The `width` values per mode of the modes `modes` at IP k, contiguous.
    fn ip_block<'a>(
        &self,
        data: &'a [f32],
        width: usize,
        k: usize,
        modes: Range<usize>,
    ) -> &'a [f32] {
        let r = self.count();
        assert!(
            modes.start <= modes.end && modes.end <= r,
            "modes {modes:?} of {r}"
        );
        &data[(k * r + modes.start) * width..(k * r + modes.end) * width]
    }

    /// Natural frequencies of the modes in Hz ([`frequencies_hz`]).
    pub fn frequencies_hz(&self) -> Vec<f64> {
        frequencies_hz(&self.eigenvalues)
    }
}

/// Natural frequency `f = √λ / 2π` in Hz of a generalised eigenvalue `λ = ω²` in (rad/s)²
/// (negative round-off clamped to 0).
pub fn frequency_hz(eigenvalue: f64) -> f64 {
    eigenvalue.max(0.0).sqrt() / (2.0 * std::f64::consts::PI)
}

/// [`frequency_hz`] of each eigenvalue, in order.
pub fn frequencies_hz(eigenvalues: &[f64]) -> Vec<f64> {
    eigenvalues.iter().map(|&l| frequency_hz(l)).collect()
}

/// Cubature: a subset of IPs with non-negative weights that reproduces the reduced forces.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Cubature {
    /// Indices into the IP arrays. `[c]`.
    pub ip_index: Vec<u32>,
    /// Weights (dimensionless multipliers of each IP's energy). `[c]`.
    pub weight: Vec<f64>,
    /// Relative training error of the fit, if a fit was made.
    pub training_error: Option<f64>,
}

/// Rigid-body properties of the rest shape.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct RigidProperties {
    /// Total mass, kg.
    pub mass: f64,
    /// Centre of mass, scene units.
    pub center_of_mass: [f64; 3],
    /// Inertia tensor about the centre of mass, kg·m², row-major 3×3.
    pub inertia: [[f64; 3]; 3],
}

/// A reduced elastodynamic model of one object.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct ReducedModel {
    /// Layout version, [`FORMAT_VERSION`] when written by this build.
    pub format_version: u32,
    pub provenance: Provenance,
    /// Metres per scene unit.
    pub scale: f64,
    pub ips: IntegrationPointData,
    pub modes: ModeData,
    pub cubature: Cubature,
    pub rigid: RigidProperties,
    /// How the body was picked out of a captured scene (`None` for a clean object).
    pub capture: Option<capture::Capture>,
}

impl ReducedModel {
    /// Reads a model by the file's extension: `.pien` (the compact pack, always available) or
    /// `.h5` (needs the `hdf5` feature). Errors name the path.
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<ReducedModel> {
        let path = path.as_ref();
        match path.extension().and_then(|e| e.to_str()) {
            Some("pien") => crate::io::pack::read(path),
            #[cfg(feature = "hdf5")]
            Some("h5") => crate::io::model_h5::read_model(path),
            #[cfg(not(feature = "hdf5"))]
            Some("h5") => Err(Error::invalid(
                path,
                "this build reads no HDF5 (built without the `hdf5` feature): use the .pien pack",
            )),
            _ => Err(Error::invalid(
                path,
                "unknown model file: expected a .pien pack or a model .h5",
            )),
        }
    }

    /// Checks that every array has the length its counts imply and that values are finite
    /// ([`Error::InvalidModel`] naming the first problem).
    pub fn validate(&self) -> Result<()> {
        self.check().map_err(Error::InvalidModel)
    }

    /// [`ReducedModel::validate`]'s check, with the bare reason (readers prefix the path).
    pub(crate) fn check(&self) -> std::result::Result<(), String> {
        let n = self.ips.len();
        let r = self.modes.count();
        let ips = &self.ips;
        let checks = [
            ("ips/volume", ips.volume.len(), n),
            ("ips/extent", ips.extent.len(), n),
            ("ips/mu", ips.mu.len(), n),
            ("ips/lambda", ips.lambda.len(), n),
            ("ips/density", ips.density.len(), n),
            ("ips/pinned", ips.pinned.len(), n),
            (
                "modes/ip_displacement",
                self.modes.displacement.len(),
                n * r * 3,
            ),
            ("modes/ip_gradient", self.modes.gradient.len(), n * r * 9),
            ("modes/ip_hessian", self.modes.hessian.len(), n * r * 27),
            (
                "cubature/weight",
                self.cubature.weight.len(),
                self.cubature.ip_index.len(),
            ),
        ];
        for (name, got, want) in checks {
            if got != want {
                return Err(format!("{name} has {got} values, expected {want}"));
            }
        }
        if self.modes.rigid_modes > r {
            return Err(format!("{} rigid modes of {r}", self.modes.rigid_modes));
        }
        if let Some(&bad) = self.cubature.ip_index.iter().find(|&&i| i as usize >= n) {
            return Err(format!("cubature index {bad} out of range ({n} IPs)"));
        }
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return Err(format!("scale {} is not a positive number", self.scale));
        }
        let finite64 = ips
            .position
            .iter()
            .flatten()
            .chain(ips.extent.iter().flatten())
            .chain(&ips.volume)
            .chain(&ips.mu)
            .chain(&ips.lambda)
            .chain(&ips.density)
            .chain(&self.modes.eigenvalues)
            .chain(&self.cubature.weight)
            .all(|v| v.is_finite());
        let finite32 = self
            .modes
            .displacement
            .iter()
            .chain(&self.modes.gradient)
            .chain(&self.modes.hessian)
            .all(|v| v.is_finite());
        if !(finite64 && finite32) {
            return Err("non-finite value in model data".into());
        }
        self.capture
            .as_ref()
            .map_or(Ok(()), capture::Capture::check)
    }
}

/// Deterministic synthetic models for tests and examples (no physics: arbitrary but valid
/// values, so that I/O round trips and tools can be exercised without running a precompute).
pub mod testing {
    use super::*;
    use crate::math::rng::SplitMix64;

    /// A valid model with `n` IPs and `r` modes (6 of them rigid when `r ≥ 6`).
    pub fn synthetic(n: usize, r: usize, seed: u64) -> ReducedModel {
        let mut g = SplitMix64::new(seed ^ 0x9E37_79B9_7F4A_7C15);
        let mut v3 = |s: f64| [g.uniform() * s, g.uniform() * s, g.uniform() * s];
        let position: Vec<[f64; 3]> = (0..n).map(|_| v3(1.0)).collect();
        let extent: Vec<[f64; 3]> = (0..n).map(|_| v3(0.1)).collect();
        let mut g = SplitMix64::new(seed);
        let mut f =
            |len: usize, s: f64| -> Vec<f64> { (0..len).map(|_| g.uniform() * s).collect() };
        let rigid_modes = if r >= 6 { 6 } else { 0 };
        let mut eigenvalues = f(r, 1e6);
        eigenvalues.sort_by(f64::total_cmp);
        eigenvalues[..rigid_modes].iter_mut().for_each(|e| *e = 0.0);
        let to32 = |v: Vec<f64>| v.into_iter().map(|x| x as f32 - 0.5).collect::<Vec<f32>>();
        ReducedModel {
            format_version: FORMAT_VERSION,
            provenance: Provenance {
                tool: format!("pienerf-runtime {} (synthetic)", env!("CARGO_PKG_VERSION")),
                command_line: "synthetic".into(),
                input_file: "none".into(),
                created_utc: "2026-01-01T00:00:00Z".into(),
                stage_seconds: vec![("import".into(), 0.25), ("modal".into(), 1.5)],
            },
            scale: 1.0,
            ips: IntegrationPointData {
                position,
                volume: f(n, 1e-3),
                extent,
                mu: f(n, 1e6),
                lambda: f(n, 1e6),
                density: f(n, 1e3),
                pinned: (0..n).map(|k| k % 7 == 0).collect(),
            },
            modes: ModeData {
                eigenvalues,
                rigid_modes,
                displacement: to32(f(n * r * 3, 1.0)),
                gradient: to32(f(n * r * 9, 1.0)),
                hessian: to32(f(n * r * 27, 1.0)),
            },
            cubature: Cubature {
                ip_index: (0..n as u32).step_by(3).collect(),
                weight: f(n.div_ceil(3), 10.0),
                training_error: Some(0.01),
            },
            rigid: RigidProperties {
                mass: 12.5,
                center_of_mass: [0.5, 0.5, 0.5],
                inertia: [[1.0, 0.1, 0.0], [0.1, 2.0, 0.0], [0.0, 0.0, 3.0]],
            },
            capture: None,
        }
    }

    /// [`synthetic`] with a capture record: a ground plane, a 4×3×2 region with a few cells
    /// inside, a flag for each of 9 source splats and two summary figures.
    pub fn synthetic_captured(n: usize, r: usize, seed: u64) -> ReducedModel {
        use super::capture::{Capture, GroundPlane, VoxelMask};
        let mut m = synthetic(n, r, seed);
        m.capture = Some(Capture {
            up: [0.0, 0.0, 1.0],
            ground: Some(GroundPlane {
                height: -0.25,
                normal: [0.0, 0.6, 0.8],
            }),
            region: VoxelMask {
                origin: [-0.5, 0.0, 0.5],
                cell: 0.125,
                dims: [4, 3, 2],
                inside: (0..24).map(|i| i % 5 == 0).collect(),
            },
            selected_splats: Some((0..9).map(|i| i % 2 == 1).collect()),
            summary: vec![
                ("kept_splats".into(), 4.0),
                ("dropped_volume_m3".into(), 0.5),
            ],
        });
        m
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_model_is_valid_and_validation_catches_bad_lengths() {
        let mut m = testing::synthetic(20, 8, 1);
        m.validate().unwrap();
        m.ips.volume.pop();
        assert!(m.validate().unwrap_err().to_string().contains("ips/volume"));
        let mut m = testing::synthetic(20, 8, 1);
        m.modes.gradient[3] = f32::NAN;
        assert!(m.validate().is_err());
    }

    #[test]
    fn mode_accessors_follow_the_ip_major_layout() {
        let (n, r) = (5, 8);
        let modes = testing::synthetic(n, r, 3).modes;
        for k in 0..n {
            for m in 0..r {
                let row = k * r + m;
                assert_eq!(
                    modes.displacement(k, m)[..],
                    modes.displacement[row * 3..][..3]
                );
                assert_eq!(modes.gradient(k, m)[..], modes.gradient[row * 9..][..9]);
                assert_eq!(modes.hessian(k, m)[..], modes.hessian[row * 27..][..27]);
            }
            let elastic = modes.rigid_modes..r;
            let u = modes.displacements(k, elastic.clone());
            let g = modes.gradients(k, elastic.clone());
            let h = modes.hessians(k, elastic.clone());
            assert_eq!((u.len(), g.len(), h.len()), (6, 18, 54));
            for (i, m) in elastic.enumerate() {
                assert_eq!(u[3 * i..][..3], modes.displacement(k, m)[..]);
                assert_eq!(g[9 * i..][..9], modes.gradient(k, m)[..]);
                assert_eq!(h[27 * i..][..27], modes.hessian(k, m)[..]);
            }
        }
        assert!(std::panic::catch_unwind(|| modes.displacement(0, r)[0]).is_err());
    }
}
