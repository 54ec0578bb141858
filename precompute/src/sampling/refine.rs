//! Thin-part IP refinement tied to the kernel density (issue 17, BENCHMARKS §27).
//!
//! # Why
//! Kernel placement puts κ kernels across a part of local thickness T (spacing T/κ) but never
//! closer than [`MIN_SPACING_IPS`] local IP spacings, because with about one IP per kernel the
//! stiffness is under-integrated (spurious softening, BENCHMARKS §21). Where T/κ is below that
//! floor, the kernels across a thin part are limited by the IPs, not by the budget.
//!
//! # Rule
//! Every occupied lattice cell of edge h whose local thickness T (the kernel placement's own
//! measure, [`crate::meshless::kernels::ip_thickness`], on the cell IPs) is below
//! [`MIN_SPACING_IPS`]·κ·h is cut into 2 × 2 × 2 sub-cells of edge h/2, each sampled like a
//! lattice cell. There the kernels may then sit T/κ apart while keeping at least the floor's
//! local IP spacings between them: more kernels across a thin part come *with* more IPs there.
//! The IP count may grow by at most [`MAX_GROWTH`]: when the thin cells do not all fit, the
//! thinnest are cut first and cells of equal thickness are cut together or not at all (a plate
//! thin everywhere stays as it is rather than being cut in a pattern of the cell order).

use rayon::prelude::*;

use super::{CellSample, Lattice, Patterns, Scratch, sample_cell};
use crate::meshless::kernels::{MIN_SPACING_IPS, ip_thickness};
use pienerf_runtime::field::RadianceField;

/// Sub-cells per axis of a cut cell.
pub const CUTS: usize = 2;

/// Most IPs after refinement, as a multiple of the IPs before it.
pub const MAX_GROWTH: f64 = 2.0;

/// The outcome of [`refine_thin`]: the uncut cells and the sub-cells (edge h/[`CUTS`]).
pub(crate) struct Refined {
    pub kept: Vec<CellSample>,
    pub sub_cells: Vec<CellSample>,
    /// Lattice cells that were cut.
    pub cut_cells: usize,
}

/// Cuts the thin cells among `samples` (see the module doc) for `kappa` kernels across.
pub(super) fn refine_thin(
    field: &dyn RadianceField,
    lat: &Lattice,
    samples: Vec<CellSample>,
    patterns: &Patterns,
    sigma_min: f64,
    kappa: f64,
) -> Refined {
    let cut = thin_cells(lat, &samples, kappa);
    let cut_cells = cut.iter().filter(|&&c| c).count();
    let sub_cells: Vec<CellSample> = samples
        .par_iter()
        .zip(&cut)
        .filter(|&(_, &c)| c)
        .map_init(Scratch::default, |scratch, (s, _)| {
            let (lo, _) = lat.bounds(s.cell);
            let sub = Lattice {
                origin: lo,
                h: lat.h / CUTS as f64,
                dims: [CUTS; 3],
            };
            (0..sub.count())
                .filter_map(|c| sample_cell(field, &sub, c, patterns, sigma_min, scratch).sample)
                .collect::<Vec<_>>()
        })
        .flatten()
        .collect();
    let kept = samples
        .into_iter()
        .zip(cut)
        .filter(|&(_, c)| !c)
        .map(|(s, _)| s)
        .collect();
    Refined {
        kept,
        sub_cells,
        cut_cells,
    }
}

/// Which samples to cut: thickness below [`MIN_SPACING_IPS`]·κ·h, thinnest first, within
/// [`MAX_GROWTH`], ties together.
fn thin_cells(lat: &Lattice, samples: &[CellSample], kappa: f64) -> Vec<bool> {
    let points: Vec<[f64; 3]> = samples.iter().map(|s| s.centroid).collect();
    let volumes: Vec<f64> = samples.iter().map(|s| s.fraction * lat.h.powi(3)).collect();
    let limit = MIN_SPACING_IPS * kappa * lat.h;
    let thickness = ip_thickness(&points, &volumes, limit);
    let mut thin: Vec<usize> = (0..samples.len())
        .filter(|&i| thickness[i] < limit)
        .collect();
    thin.sort_by(|&a, &b| thickness[a].total_cmp(&thickness[b]).then(a.cmp(&b)));
    let extra_per_cut = CUTS.pow(3) - 1;
    let room = ((MAX_GROWTH - 1.0) * samples.len() as f64) as usize / extra_per_cut;
    if thin.len() > room {
        let first_left_out = thickness[thin[room]];
        thin.truncate(room);
        while thin.last().is_some_and(|&i| thickness[i] >= first_left_out) {
            thin.pop();
        }
    }
    let mut cut = vec![false; samples.len()];
    for i in thin {
        cut[i] = true;
    }
    cut
}
