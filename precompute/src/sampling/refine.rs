//! Thickness-graded IP refinement: thin parts get more IPs across their thickness.
//!
//! # Why
//! An IP integrates the strain energy of its cell at one point (the centroid). Across a part
//! n cells thick, the bending strain varies linearly and the one-point rule under-integrates
//! ∫z² dz by the relative amount 1/n² (midpoint rule), so bending frequencies come out about
//! 1/(2n²) too low; the boundary cells' fractions also resolve the thickness only to a fraction
//! of a cell. A uniform lattice of ~12k IPs puts 2–4 cells across a 4% plate, a torus handle
//! or an ear (docs/BENCHMARKS.md §19), and kernels there cannot be denser than the IPs.
//!
//! # Rule
//! After the lattice sampling, the cells next to a change of occupancy that the coarse probe
//! called empty or full are probed again at the boundary resolution ([`resolve_slivers`]).
//! Then the occupied thickness of every occupied cell along each axis a
//! is the run t_a: the sum of the occupied fractions of the unbroken line of occupied cells
//! along a through it (cells). Along every axis with t_a < [`SamplingOptions::cells_across`]
//! (n_min) the cell is cut into r_a = ⌈n_min / t_a⌉ slabs (at most [`MAX_SPLIT`]), and each of
//! its r_x·r_y·r_z sub-cells is sampled like a lattice cell, at the boundary resolution
//! (b³ points). A plate is cut across its thickness only, a rod across its two short axes. Cells
//! clipped by a curved surface (short chords near the surface of a part of curvature radius
//! below (n_min/2)² cells) are cut too, which costs IPs but also samples the surface better.

use rayon::prelude::*;

use super::{CellSample, Lattice, SamplingOptions, Scratch, sample_cell};
use pienerf_runtime::field::RadianceField;

/// Most slabs a cell is cut into along one axis.
pub const MAX_SPLIT: usize = 3;

/// Refined samples: each with its cell edges along x, y, z (scene units).
pub(crate) struct Refined {
    pub samples: Vec<CellSample>,
    pub edges: Vec<[f64; 3]>,
    /// Lattice cells that were cut.
    pub cut_cells: usize,
}

/// Re-samples at the boundary resolution (b³ points) the lattice cells next to a change of
/// occupancy that the coarse s³ probe called empty or full: a sliver below 1/(2s) of a cell
/// (or a gap in a full cell) is invisible to it, and across a part a few cells thick those
/// slivers are a few percent of the volume. Returns the samples, slivers added.
fn resolve_slivers(
    field: &dyn RadianceField,
    lat: &Lattice,
    samples: Vec<CellSample>,
    fine: &SamplingOptions,
    sigma_min: f64,
) -> Vec<CellSample> {
    const EMPTY: u8 = 0;
    const PARTIAL: u8 = 1;
    const FULL: u8 = 2;
    let mut state = vec![EMPTY; lat.count()];
    let mut index = vec![usize::MAX; lat.count()];
    for (i, s) in samples.iter().enumerate() {
        state[s.cell] = if s.fraction >= 1.0 { FULL } else { PARTIAL };
        index[s.cell] = i;
    }
    let d = lat.dims;
    let neighbours = |cell: usize| {
        let ijk = lat.coords(cell);
        let stride = [1, d[0], d[0] * d[1]];
        (0..3).flat_map(move |a| {
            let lower = (ijk[a] > 0).then(|| cell - stride[a]);
            let upper = (ijk[a] + 1 < d[a]).then(|| cell + stride[a]);
            lower.into_iter().chain(upper)
        })
    };
    let candidates: Vec<usize> = (0..lat.count())
        .into_par_iter()
        .filter(|&c| match state[c] {
            EMPTY => neighbours(c).any(|n| state[n] != EMPTY),
            FULL => neighbours(c).any(|n| state[n] == EMPTY),
            _ => false,
        })
        .collect();
    let resampled: Vec<(usize, Option<CellSample>)> = candidates
        .par_iter()
        .map_init(Scratch::default, |scratch, &c| {
            (
                c,
                sample_cell(field, lat, c, fine, sigma_min, scratch).sample,
            )
        })
        .collect();
    let mut samples: Vec<Option<CellSample>> = samples.into_iter().map(Some).collect();
    for (c, s) in resampled {
        match index[c] {
            usize::MAX => samples.push(s),
            i => samples[i] = s,
        }
    }
    samples.into_iter().flatten().collect()
}

/// Occupied run length t_a (cells) through every sample along each axis (module doc).
fn runs(lat: &Lattice, samples: &[CellSample]) -> Vec<[f64; 3]> {
    let mut fraction = vec![0.0f64; lat.count()];
    for s in samples {
        fraction[s.cell] = s.fraction;
    }
    let d = lat.dims;
    let stride = [1, d[0], d[0] * d[1]];
    let per_axis: Vec<Vec<f64>> = (0..3)
        .into_par_iter()
        .map(|a| {
            let (b, c) = ((a + 1) % 3, (a + 2) % 3);
            let mut run = vec![0.0f64; lat.count()];
            for j in 0..d[b] {
                for k in 0..d[c] {
                    let base = j * stride[b] + k * stride[c];
                    let mut i = 0;
                    while i < d[a] {
                        if fraction[base + i * stride[a]] <= 0.0 {
                            i += 1;
                            continue;
                        }
                        let start = i;
                        let mut sum = 0.0;
                        while i < d[a] && fraction[base + i * stride[a]] > 0.0 {
                            sum += fraction[base + i * stride[a]];
                            i += 1;
                        }
                        for m in start..i {
                            run[base + m * stride[a]] = sum;
                        }
                    }
                }
            }
            run
        })
        .collect();
    samples
        .iter()
        .map(|s| [0, 1, 2].map(|a| per_axis[a][s.cell]))
        .collect()
}

/// Slabs per axis for a cell with runs `t` (cells) and `cells_across` = n_min.
fn split(t: [f64; 3], cells_across: f64) -> [usize; 3] {
    t.map(|t| {
        if t >= cells_across {
            1
        } else {
            ((cells_across / t).ceil() as usize).clamp(1, MAX_SPLIT)
        }
    })
}

/// Cuts the samples of thin parts (module doc); unrefined samples keep the lattice edge.
pub(crate) fn refine_thin(
    field: &dyn RadianceField,
    lat: &Lattice,
    samples: Vec<CellSample>,
    opts: &SamplingOptions,
    sigma_min: f64,
) -> Refined {
    let Some(cells_across) = opts.cells_across else {
        let edges = vec![[lat.h; 3]; samples.len()];
        return Refined {
            samples,
            edges,
            cut_cells: 0,
        };
    };
    // Slivers and sub-cells are probed at the boundary resolution straight away: the coarse
    // probe misses a cell occupied below 1/(2s) of its edge.
    let fine = SamplingOptions {
        subsamples: opts.boundary_subsamples,
        ..opts.clone()
    };
    let samples = resolve_slivers(field, lat, samples, &fine, sigma_min);
    let t = runs(lat, &samples);
    let parts: Vec<(Vec<CellSample>, Vec<[f64; 3]>, bool)> = samples
        .par_iter()
        .zip(&t)
        .map_init(Scratch::default, |scratch, (s, &t)| {
            let r = split(t, cells_across);
            if r == [1, 1, 1] {
                return (vec![*s], vec![[lat.h; 3]], false);
            }
            let (lo, _) = lat.bounds(s.cell);
            let edge = [0, 1, 2].map(|a| lat.h / r[a] as f64);
            let mut out = Vec::with_capacity(r[0] * r[1] * r[2]);
            for k in 0..r[2] {
                for j in 0..r[1] {
                    for i in 0..r[0] {
                        let origin = [
                            lo[0] + i as f64 * edge[0],
                            lo[1] + j as f64 * edge[1],
                            lo[2] + k as f64 * edge[2],
                        ];
                        let sub = Lattice::cuboid(origin, edge);
                        if let Some(mut c) =
                            sample_cell(field, &sub, 0, &fine, sigma_min, scratch).sample
                        {
                            c.cell = s.cell;
                            out.push(c);
                        }
                    }
                }
            }
            let n = out.len();
            (out, vec![edge; n], true)
        })
        .collect();
    let cut_cells = parts.iter().filter(|p| p.2).count();
    let mut refined = Refined {
        samples: Vec::with_capacity(parts.len()),
        edges: Vec::with_capacity(parts.len()),
        cut_cells,
    };
    for (s, e, _) in parts {
        refined.samples.extend(s);
        refined.edges.extend(e);
    }
    refined
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn thin_axes_are_split_up_to_the_cap() {
        assert_eq!(split([3.4, 80.0, 50.0], 6.0), [2, 1, 1]);
        assert_eq!(split([2.4, 2.4, 40.0], 6.0), [3, 3, 1]);
        assert_eq!(split([0.2, 6.0, 7.0], 6.0), [MAX_SPLIT, 1, 1]);
    }
}
