//! The occupancy of a capture on a fine lattice of cubic cells: which cells the selected
//! splats' occupied ellipsoids touch, or where a radiance grid's density exceeds the threshold.
//!
//! A splat of opacity o and standard deviations σ_k is occupied where its density
//! o·exp(−½m²) exceeds the threshold σ_min (m the Mahalanobis distance, truncated at
//! [`CUTOFF_SIGMAS`]): the ellipsoid m ≤ m_max, m_max = min(√(2 ln(o/σ_min)), CUTOFF_SIGMAS).
//! It is rasterized by points at most half a cell apart along each axis (an axis thinner than
//! a quarter cell, or the normal of a flat splat, gets one point, so a flat splat marks the
//! cells its mid-plane disk crosses), which is
//! what a thin surface needs: sampling the density at cell centres misses a sheet thinner than
//! a cell. The disks are drawn to [`RASTER_FRACTION`] of their radii. Positions are scene units; cells are indexed as in [`super::components`].

use nalgebra::{Quaternion, UnitQuaternion, Vector3};
use pienerf_runtime::field::RadianceField;
use pienerf_runtime::field::gaussians::{CUTOFF_SIGMAS, Splat};
use pienerf_runtime::model::capture::VoxelMask;
use rayon::prelude::*;

use super::components::coords;

/// A splat whose shortest axis is under this fraction of the next is flat: it stands for a
/// piece of surface, and only its mid-plane disk is rasterized (its thickness would put the
/// body's boundary half a thickness outside the surface).
pub const FLATNESS: f64 = 0.5;

/// Fraction of the occupied radii that is rasterized. A disk tangent to a convex surface stands
/// off it by r²/2R; drawn in full, the splats of the Spot capture gave a body 3.8% larger than
/// the solid, at 0.7 of the radii 2.3% (the torus within 0.5% either way); at 0.6 the torus's
/// shell had holes the closing could not seal (docs/BENCHMARKS.md, captured scenes).
pub const RASTER_FRACTION: f64 = 0.7;

/// Most points rasterized per splat (a larger splat gets a coarser step).
pub const MAX_POINTS_PER_SPLAT: usize = 32_768;

/// A lattice of cubic cells: cell `(i, j, k)` spans `origin + cell·[i, j, k]` to
/// `origin + cell·[i+1, j+1, k+1]`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lattice {
    pub origin: [f64; 3],
    pub cell: f64,
    pub dims: [usize; 3],
}

impl Lattice {
    /// The lattice of edge `cell` covering `[min, max]` with `margin` empty cells on each face.
    pub fn covering(min: [f64; 3], max: [f64; 3], cell: f64, margin: usize) -> Self {
        let dims =
            [0, 1, 2].map(|a| ((max[a] - min[a]) / cell).ceil().max(1.0) as usize + 2 * margin);
        let origin = [0, 1, 2].map(|a| min[a] - margin as f64 * cell);
        Self { origin, cell, dims }
    }

    /// Cells in the lattice, as `f64` (it may be astronomical before it is checked).
    pub fn cells(min: [f64; 3], max: [f64; 3], cell: f64, margin: usize) -> f64 {
        (0..3)
            .map(|a| ((max[a] - min[a]) / cell).ceil().max(1.0) + 2.0 * margin as f64)
            .product()
    }

    pub fn count(&self) -> usize {
        self.dims.iter().product()
    }

    /// Centre of cell `i` (linear index).
    pub fn centre(&self, i: usize) -> [f64; 3] {
        let c = coords(self.dims, i);
        [0, 1, 2].map(|a| self.origin[a] + (c[a] as f64 + 0.5) * self.cell)
    }

    /// The linear index of the cell holding `p`, or `None` outside the lattice.
    pub fn cell_of(&self, p: [f64; 3]) -> Option<usize> {
        let mut c = [0usize; 3];
        for a in 0..3 {
            let t = ((p[a] - self.origin[a]) / self.cell).floor();
            if !(t >= 0.0 && t < self.dims[a] as f64) {
                return None;
            }
            c[a] = t as usize;
        }
        Some((c[2] * self.dims[1] + c[1]) * self.dims[0] + c[0])
    }

    /// The mask of `inside` on this lattice.
    pub fn mask(&self, inside: Vec<bool>) -> VoxelMask {
        VoxelMask {
            origin: self.origin,
            cell: self.cell,
            dims: self.dims,
            inside,
        }
    }
}

/// A splat's occupied ellipsoid: centre, rotation columns (its axes), radii along them (scene
/// units).
pub type Footprint = ([f64; 3], [[f64; 3]; 3], [f64; 3]);

/// The occupied ellipsoid of a splat; `None` when the splat is nowhere above `sigma_min`.
pub fn footprint(s: &Splat, sigma_min: f64) -> Option<Footprint> {
    let opacity = 1.0 / (1.0 + (-s.opacity_logit).exp());
    if opacity <= sigma_min {
        return None;
    }
    let m = (2.0 * (opacity / sigma_min).ln()).sqrt().min(CUTOFF_SIGMAS);
    let [w, x, y, z] = s.rotation;
    let r = UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)).to_rotation_matrix();
    let axes = [0, 1, 2].map(|k| {
        let c: Vector3<f64> = r.matrix().column(k).into_owned();
        [c.x, c.y, c.z]
    });
    Some((s.position, axes, s.log_scale.map(|l| m * l.exp())))
}

/// Half-widths of the footprint's axis-aligned box, scene units.
pub fn footprint_half_box(axes: &[[f64; 3]; 3], radii: [f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|a| {
        (0..3)
            .map(|k| (axes[k][a] * radii[k]).powi(2))
            .sum::<f64>()
            .sqrt()
    })
}

/// The axis of a flat splat's normal: the shortest, when under [`FLATNESS`] × the next one.
fn flat_axis(radii: [f64; 3]) -> Option<usize> {
    let mut order = [0, 1, 2];
    order.sort_by(|&a, &b| radii[a].total_cmp(&radii[b]));
    (radii[order[0]] < FLATNESS * radii[order[1]]).then_some(order[0])
}

/// Marks the cells of `lattice` touched by the footprints of `splats` above `sigma_min`.
pub fn rasterize_splats(lattice: &Lattice, splats: &[&Splat], sigma_min: f64) -> Vec<bool> {
    let mut inside = vec![false; lattice.count()];
    for s in splats {
        let Some((centre, axes, radii)) = footprint(s, sigma_min) else {
            continue;
        };
        let radii = radii.map(|r| RASTER_FRACTION * r);
        let mut step = 0.5 * lattice.cell;
        let thin = flat_axis(radii);
        let per_axis = |step: f64| {
            [0, 1, 2].map(|k| {
                let r = radii[k];
                if r < 0.25 * lattice.cell || Some(k) == thin {
                    1
                } else {
                    (2.0 * r / step).ceil() as usize + 1
                }
            })
        };
        let mut n = per_axis(step);
        while n.iter().product::<usize>() > MAX_POINTS_PER_SPLAT {
            step *= 2.0;
            n = per_axis(step);
        }
        let offsets = n.map(|count| {
            (0..count)
                .map(|i| {
                    if count == 1 {
                        0.0
                    } else {
                        -1.0 + 2.0 * i as f64 / (count - 1) as f64
                    }
                })
                .collect::<Vec<f64>>()
        });
        for &u in &offsets[0] {
            for &v in &offsets[1] {
                for &w in &offsets[2] {
                    if u * u + v * v + w * w > 1.0 + 1e-9 {
                        continue;
                    }
                    let t = [u * radii[0], v * radii[1], w * radii[2]];
                    let p = [0, 1, 2]
                        .map(|a| centre[a] + (0..3).map(|k| axes[k][a] * t[k]).sum::<f64>());
                    if let Some(i) = lattice.cell_of(p) {
                        inside[i] = true;
                    }
                }
            }
        }
    }
    inside
}

/// Marks the cells of `lattice` whose centre has a density above `sigma_min` (cells whose
/// centre lies outside `crop`, when given, stay empty).
pub fn sample_field(
    lattice: &Lattice,
    field: &dyn RadianceField,
    sigma_min: f64,
    crop: Option<&super::select::CropBox>,
) -> Vec<bool> {
    let plane = lattice.dims[0] * lattice.dims[1];
    (0..lattice.dims[2])
        .into_par_iter()
        .flat_map_iter(|k| {
            let points: Vec<nalgebra::Point3<f64>> = (k * plane..(k + 1) * plane)
                .map(|i| lattice.centre(i).into())
                .collect();
            let mut sigma = vec![0.0; points.len()];
            field.density_batch(&points, &mut sigma);
            points
                .into_iter()
                .zip(sigma)
                .map(|(p, d)| d > sigma_min && crop.is_none_or(|c| c.contains(p.into())))
                .collect::<Vec<bool>>()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flat_splat(position: [f64; 3], sigma: f64) -> Splat {
        Splat {
            position,
            log_scale: [sigma.ln(), sigma.ln(), (1e-3 * sigma).ln()],
            rotation: [1.0, 0.0, 0.0, 0.0],
            opacity_logit: 3.0,
            f_dc: [0.0; 3],
            sh_degree: 0,
            sh_rest: [[0.0; 3]; pienerf_runtime::field::gaussians::SH_REST],
        }
    }

    #[test]
    fn a_flat_splat_marks_one_layer_of_cells_across_its_disk() {
        let lattice = Lattice::covering([-1.0; 3], [1.0; 3], 0.1, 0);
        let s = flat_splat([0.0, 0.0, 0.05], 0.1);
        let (_, _, radii) = footprint(&s, 0.05).unwrap();
        let inside = rasterize_splats(&lattice, &[&s], 0.05);
        let marked: Vec<[f64; 3]> = (0..inside.len())
            .filter(|&i| inside[i])
            .map(|i| lattice.centre(i))
            .collect();
        assert!(
            marked.iter().all(|c| (c[2] - 0.05).abs() < 1e-9),
            "one layer"
        );
        // The disk of radius r covers about πr²/h² cells.
        let expected = std::f64::consts::PI * (RASTER_FRACTION * radii[0]).powi(2) / 0.01;
        let n = marked.len() as f64;
        assert!(
            n > 0.8 * expected && n < 1.6 * expected,
            "{n} vs {expected}"
        );
        let transparent = Splat {
            opacity_logit: -4.0,
            ..s
        };
        assert!(footprint(&transparent, 0.05).is_none());
    }
}
