//! Integration-point sampling of a radiance field (or import of a PIE-NeRF point cloud).
//!
//! All positions here are in metres (scene units × scale): the physics runs in SI.

use std::time::Instant;

use nalgebra::Point3;
use pienerf_runtime::field::RadianceField;
use pienerf_runtime::model::IntegrationPointData;
use rayon::prelude::*;

use crate::error::{Error, Result};

mod pattern;
mod refine;
use pattern::CellPattern;

/// Integration points, the output of sampling: the runtime's [`IntegrationPointData`] (one
/// type from sampling to the exported model), holding rest positions in **metres** here; the
/// export divides them by the scene scale. All arrays have length N.
pub type IntegrationPoints = IntegrationPointData;

/// An isotropic elastic material in SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Material {
    /// Young's modulus E, Pa.
    pub young: f64,
    /// Poisson's ratio ν, in (−1, 0.5).
    pub poisson: f64,
    /// Mass density ρ, kg/m³.
    pub density: f64,
}

impl Default for Material {
    /// A soft rubber: E = 1 MPa, ν = 0.45, ρ = 1100 kg/m³.
    fn default() -> Self {
        Self {
            young: 1.0e6,
            poisson: 0.45,
            density: 1100.0,
        }
    }
}

impl Material {
    /// Lamé parameters (μ, λ) in Pa.
    pub fn lame(&self) -> (f64, f64) {
        let (e, nu) = (self.young, self.poisson);
        let mu = e / (2.0 * (1.0 + nu));
        let lambda = e * nu / ((1.0 + nu) * (1.0 - 2.0 * nu));
        (mu, lambda)
    }

    /// Checks that the values are physical.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.young.is_finite() && self.young > 0.0) {
            return Err(format!("Young's modulus {} must be positive", self.young));
        }
        if !(self.poisson > -1.0 && self.poisson < 0.5) {
            return Err(format!(
                "Poisson's ratio {} must lie in (-1, 0.5)",
                self.poisson
            ));
        }
        if !(self.density.is_finite() && self.density > 0.0) {
            return Err(format!("density {} must be positive", self.density));
        }
        Ok(())
    }
}

/// An axis-aligned box, in scene units, whose IPs are pinned (`--pin-box`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PinBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl PinBox {
    pub fn contains(&self, p: [f64; 3]) -> bool {
        (0..3).all(|i| p[i] >= self.min[i] && p[i] <= self.max[i])
    }
}

// ---------------------------------------------------------------------------------------------
// Sampling a radiance field.
//
// The field's bounding box is covered by a lattice of cubic cells of edge h (scene units),
// centred on the box. A cell is sampled at s³ stratified points (a rank-1 lattice,
// [`CellPattern`], whose axis projections resolve 1/s³ of the cell); a point is occupied when α = 1 − exp(−σδ) exceeds the threshold, i.e. when
// σ > −ln(1 − α)/δ. A cell with some but not all of its s³ points occupied is a boundary cell and
// is resampled at b³ points. Each cell with occupied points gives one IP at the centroid of its
// occupied points, with volume h³ × (occupied fraction). Its cuboid is the cell shrunk
// uniformly, edge h·∛fraction, so that the cuboid's volume is the IP's volume.
// ---------------------------------------------------------------------------------------------

/// Default lattice: this many cells along the longest edge of the field's box.
pub const DEFAULT_CELLS_ALONG_LONGEST: usize = 40;

/// Default opacity threshold α (REFERENCE §1: the original code's 0.05).
pub const DEFAULT_ALPHA_THRESHOLD: f64 = 0.05;

/// Default ray step δ in α = 1 − exp(−σδ), scene units: the original code's σ/128.
pub const DEFAULT_ALPHA_STEP: f64 = 1.0 / 128.0;

/// Default stratified samples per axis and cell for the occupied fraction.
pub const DEFAULT_SUBSAMPLES: usize = 4;

/// Default samples per axis in boundary cells.
pub const DEFAULT_BOUNDARY_SUBSAMPLES: usize = 8;

/// Most lattice cells a sampling may use.
pub const MAX_CELLS: usize = 20_000_000;

/// Most samples per axis and cell (64³ = 262 144 density queries per cell).
pub const MAX_SUBSAMPLES: usize = 64;

/// Everything that controls [`sample_field`]; see [`SamplingOptions::default`].
#[derive(Clone, Debug, PartialEq)]
pub struct SamplingOptions {
    /// Lattice cell edge h, scene units; `None`: longest box edge / [`DEFAULT_CELLS_ALONG_LONGEST`].
    pub spacing: Option<f64>,
    /// Metres per scene unit.
    pub scale: f64,
    /// Opacity threshold α in (0, 1).
    pub threshold: f64,
    /// Ray step δ (scene units) in α = 1 − exp(−σδ).
    pub delta: f64,
    /// Samples per axis per cell (s).
    pub subsamples: usize,
    /// Samples per axis in boundary cells (b ≥ s).
    pub boundary_subsamples: usize,
    /// Material of every IP.
    pub material: Material,
    /// IPs whose position (scene units) lies in one of these boxes are pinned.
    pub pins: Vec<PinBox>,
    /// Drop 6-connected components of occupied cells holding less than this fraction of the
    /// total volume (floaters); `None` keeps everything.
    pub min_speck_fraction: Option<f64>,
    /// κ of the kernel placement: cut the cells of parts too thin for κ kernels across at
    /// the kernels' IP-spacing floor into 2³ sub-cells ([`refine`]); `None`: no cuts.
    pub refine_thin: Option<f64>,
}

impl Default for SamplingOptions {
    fn default() -> Self {
        Self {
            spacing: None,
            scale: 1.0,
            threshold: DEFAULT_ALPHA_THRESHOLD,
            delta: DEFAULT_ALPHA_STEP,
            subsamples: DEFAULT_SUBSAMPLES,
            boundary_subsamples: DEFAULT_BOUNDARY_SUBSAMPLES,
            material: Material::default(),
            pins: Vec::new(),
            min_speck_fraction: None,
            refine_thin: None,
        }
    }
}

impl SamplingOptions {
    /// The density above which a point is occupied, −ln(1 − α)/δ, 1/scene unit.
    pub fn density_threshold(&self) -> f64 {
        -(1.0 - self.threshold).ln() / self.delta
    }

    fn validate(&self) -> Result<()> {
        let bad = |r: String| Err(Error::Invalid(r));
        if let Some(h) = self.spacing
            && !(h.is_finite() && h > 0.0)
        {
            return bad(format!("IP spacing {h} must be positive"));
        }
        if !(self.scale.is_finite() && self.scale > 0.0) {
            return bad(format!("scale {} must be positive", self.scale));
        }
        if !(self.threshold > 0.0 && self.threshold < 1.0) {
            return bad(format!(
                "opacity threshold {} must lie in (0, 1)",
                self.threshold
            ));
        }
        if !(self.delta.is_finite() && self.delta > 0.0) {
            return bad(format!("ray step {} must be positive", self.delta));
        }
        let (s, b) = (self.subsamples, self.boundary_subsamples);
        if !(1..=MAX_SUBSAMPLES).contains(&s) || !(s..=MAX_SUBSAMPLES).contains(&b) {
            return bad(format!(
                "subsamples {s}, boundary {b}: need 1 ≤ s ≤ b ≤ {MAX_SUBSAMPLES}"
            ));
        }
        if let Some(f) = self.min_speck_fraction
            && !(0.0..1.0).contains(&f)
        {
            return bad(format!("speck fraction {f} must lie in [0, 1)"));
        }
        if let Some(k) = self.refine_thin
            && !(k.is_finite() && k > 0.0)
        {
            return bad(format!("kernels across thickness {k} must be positive"));
        }
        for p in &self.pins {
            if !(0..3).all(|i| p.min[i].is_finite() && p.max[i].is_finite() && p.min[i] <= p.max[i])
            {
                return bad(format!(
                    "pin box {:?}..{:?} is not a finite box",
                    p.min, p.max
                ));
            }
        }
        self.material
            .validate()
            .map_err(|r| Error::Invalid(format!("material: {r}")))
    }
}

/// What [`sample_field`] did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SamplingReport {
    /// Lattice cell edge used, scene units.
    pub spacing: f64,
    /// Lattice cells along x, y, z.
    pub dims: [usize; 3],
    /// Lattice cells in all.
    pub cells: usize,
    /// Cells that became IPs (after speck removal).
    pub occupied_cells: usize,
    /// Cells resampled as partly occupied.
    pub boundary_cells: usize,
    /// Cells of thin parts cut into 2³ sub-cells (`refine_thin`).
    pub cut_cells: usize,
    /// Sum of IP volumes, m³.
    pub total_volume: f64,
    /// Connected components dropped as specks.
    pub dropped_specks: usize,
    /// Cells in the dropped specks.
    pub dropped_cells: usize,
    /// Volume of the dropped specks, m³.
    pub dropped_volume: f64,
    /// Occupancy density threshold used, 1/scene unit.
    pub density_threshold: f64,
    /// Largest density seen at any sample, 1/scene unit.
    pub max_density: f64,
    /// Wall-clock time, s.
    pub seconds: f64,
}

/// The cell lattice: cell (i, j, k) spans `origin + [i, i+1]·h` etc., linear index
/// `(k·ny + j)·nx + i`.
#[derive(Clone, Copy, Debug)]
struct Lattice {
    origin: [f64; 3],
    h: f64,
    dims: [usize; 3],
}

impl Lattice {
    fn cover(field: &dyn RadianceField, spacing: Option<f64>) -> Result<Self> {
        let b = field.bbox();
        let ext = b.extent();
        if !(0..3).all(|a| b.min[a].is_finite() && b.max[a].is_finite() && ext[a] > 0.0) {
            return Err(Error::Invalid(format!(
                "field box {:?}..{:?} is degenerate",
                b.min, b.max
            )));
        }
        let h = spacing.unwrap_or(ext.max() / DEFAULT_CELLS_ALONG_LONGEST as f64);
        let per_axis = [0, 1, 2].map(|a| (ext[a] / h).ceil().max(1.0));
        let cells: f64 = per_axis.iter().product();
        if cells > MAX_CELLS as f64 {
            return Err(Error::Invalid(format!(
                "IP spacing {h} gives {cells:.3e} cells over the box {ext:?} (limit {MAX_CELLS}): \
                 raise --ip-spacing"
            )));
        }
        let dims = per_axis.map(|n| n as usize);
        let c = b.center();
        Ok(Self {
            origin: [0, 1, 2].map(|a| c[a] - 0.5 * dims[a] as f64 * h),
            h,
            dims,
        })
    }

    fn count(&self) -> usize {
        self.dims.iter().product()
    }

    fn coords(&self, cell: usize) -> [usize; 3] {
        let [nx, ny, _] = self.dims;
        [cell % nx, (cell / nx) % ny, cell / (nx * ny)]
    }

    /// Lower and upper corners of `cell`.
    fn bounds(&self, cell: usize) -> ([f64; 3], [f64; 3]) {
        let ijk = self.coords(cell);
        let lo = [0, 1, 2].map(|a| self.origin[a] + ijk[a] as f64 * self.h);
        (lo, lo.map(|v| v + self.h))
    }

    /// The points of `pattern` in `cell`.
    fn points(&self, cell: usize, pattern: &CellPattern, out: &mut Vec<Point3<f64>>) {
        let (lo, _) = self.bounds(cell);
        out.clear();
        out.extend((0..pattern.len()).map(|i| {
            let f = pattern.point(i);
            Point3::new(
                lo[0] + f[0] * self.h,
                lo[1] + f[1] * self.h,
                lo[2] + f[2] * self.h,
            )
        }));
    }
}

/// One occupied cell.
#[derive(Clone, Copy, Debug)]
pub(crate) struct CellSample {
    /// Linear index of the cell in its lattice.
    pub cell: usize,
    /// Occupied fraction of the cell in (0, 1].
    pub fraction: f64,
    /// Centroid of the occupied samples, scene units.
    pub centroid: [f64; 3],
}

/// Per-thread buffers for sampling cells.
#[derive(Default)]
struct Scratch {
    points: Vec<Point3<f64>>,
    sigma: Vec<f64>,
}

/// What sampling one cell found.
#[derive(Default)]
struct CellOutcome {
    sample: Option<CellSample>,
    boundary: bool,
    max_density: f64,
}

/// The sample patterns of a sampling: `coarse` in every cell crossed by the surface, `fine`
/// where `coarse` finds the cell partly occupied.
struct Patterns {
    coarse: CellPattern,
    fine: CellPattern,
}

/// Occupied count, centroid and largest σ of the samples of `pattern` in `cell`.
fn probe(
    field: &dyn RadianceField,
    lat: &Lattice,
    cell: usize,
    pattern: &CellPattern,
    sigma_min: f64,
    s: &mut Scratch,
) -> (usize, [f64; 3], f64) {
    lat.points(cell, pattern, &mut s.points);
    s.sigma.resize(s.points.len(), 0.0);
    field.density_batch(&s.points, &mut s.sigma);
    let mut count = 0;
    let mut sum = [0.0; 3];
    let mut max = 0.0f64;
    for (p, &d) in s.points.iter().zip(&s.sigma) {
        max = max.max(d);
        if d > sigma_min {
            count += 1;
            sum = [sum[0] + p.x, sum[1] + p.y, sum[2] + p.z];
        }
    }
    (count, sum.map(|v| v / count.max(1) as f64), max)
}

fn sample_cell(
    field: &dyn RadianceField,
    lat: &Lattice,
    cell: usize,
    patterns: &Patterns,
    sigma_min: f64,
    s: &mut Scratch,
) -> CellOutcome {
    let (lo, hi) = lat.bounds(cell);
    if let Some(sigma) = field.uniform_density(lo, hi) {
        // Wholly inside or outside: the sub-samples would all agree, and their centroid is the
        // cell centre.
        return CellOutcome {
            sample: (sigma > sigma_min).then(|| CellSample {
                cell,
                fraction: 1.0,
                centroid: std::array::from_fn(|a| 0.5 * (lo[a] + hi[a])),
            }),
            boundary: false,
            max_density: sigma,
        };
    }
    let coarse = &patterns.coarse;
    let (mut count, mut centroid, mut max_density) = probe(field, lat, cell, coarse, sigma_min, s);
    let mut total = coarse.len();
    let boundary = count > 0 && count < total;
    if boundary && patterns.fine.per_axis > coarse.per_axis {
        let fine = probe(field, lat, cell, &patterns.fine, sigma_min, s);
        (count, centroid, total) = (fine.0, fine.1, patterns.fine.len());
        max_density = max_density.max(fine.2);
    }
    let sample = (count > 0).then(|| CellSample {
        cell,
        fraction: count as f64 / total as f64,
        centroid,
    });
    CellOutcome {
        sample,
        boundary,
        max_density,
    }
}

/// Samples every cell of the lattice in parallel (one task per x-row of cells).
fn sample_cells(
    field: &dyn RadianceField,
    lat: &Lattice,
    patterns: &Patterns,
    sigma_min: f64,
) -> (Vec<CellSample>, usize, f64) {
    let nx = lat.dims[0];
    let rows: Vec<(Vec<CellSample>, usize, f64)> = (0..lat.count() / nx)
        .into_par_iter()
        .map_init(Scratch::default, |scratch, row| {
            let mut out = (Vec::new(), 0, 0.0f64);
            for cell in row * nx..(row + 1) * nx {
                let o = sample_cell(field, lat, cell, patterns, sigma_min, scratch);
                out.0.extend(o.sample);
                out.1 += o.boundary as usize;
                out.2 = out.2.max(o.max_density);
            }
            out
        })
        .collect();
    let boundary = rows.iter().map(|r| r.1).sum();
    let max = rows.iter().map(|r| r.2).fold(0.0, f64::max);
    (rows.into_iter().flat_map(|r| r.0).collect(), boundary, max)
}

/// Labels the 6-connected components of the occupied cells
/// ([`crate::capture::components::label`]); returns the component of each sample.
fn components(lat: &Lattice, samples: &[CellSample]) -> (Vec<usize>, usize) {
    let mut inside = vec![false; lat.count()];
    for s in samples {
        inside[s.cell] = true;
    }
    let (labels, n) = crate::capture::components::label(lat.dims, &inside);
    (samples.iter().map(|s| labels[s.cell] as usize).collect(), n)
}

/// Drops components below `fraction` of the total occupied volume; fills the report's speck fields.
fn remove_specks(
    lat: &Lattice,
    samples: Vec<CellSample>,
    fraction: f64,
    scale: f64,
    report: &mut SamplingReport,
) -> Vec<CellSample> {
    let (label, n) = components(lat, &samples);
    let mut volume = vec![0.0; n];
    for (s, &l) in samples.iter().zip(&label) {
        volume[l] += s.fraction;
    }
    let total: f64 = volume.iter().sum();
    let keep: Vec<bool> = volume.iter().map(|&v| v >= fraction * total).collect();
    report.dropped_specks = keep.iter().filter(|k| !**k).count();
    let cell_volume = (lat.h * scale).powi(3);
    let mut kept = Vec::with_capacity(samples.len());
    for (s, &l) in samples.into_iter().zip(&label) {
        if keep[l] {
            kept.push(s);
        } else {
            report.dropped_cells += 1;
            report.dropped_volume += s.fraction * cell_volume;
        }
    }
    kept
}

/// IPs wanted by the default spacing (about 12k: enough quadrature for the default 400 kernels
/// — 30 IPs per kernel — while keeping the Spot build within seconds).
pub const DEFAULT_TARGET_IPS: usize = 12_000;

/// Cells along the longest box edge of the cheap occupancy pass behind [`default_spacing`].
pub const ESTIMATE_CELLS_ALONG_LONGEST: usize = 48;

/// The default IP spacing (scene units): a cheap coarse pass (no boundary refinement) estimates
/// the occupied volume V, and the spacing is `(V / DEFAULT_TARGET_IPS)^⅓`, so thin and compact
/// shapes alike get about [`DEFAULT_TARGET_IPS`] IPs.
pub fn default_spacing(field: &dyn RadianceField, opts: &SamplingOptions) -> Result<f64> {
    Ok((occupied_volume(field, opts)? / DEFAULT_TARGET_IPS as f64).cbrt())
}

/// The occupied volume of `field` (scene units³) by the cheap coarse pass of
/// [`default_spacing`]: [`ESTIMATE_CELLS_ALONG_LONGEST`] cells along the longest edge, 2³
/// samples per cell, no boundary refinement.
pub fn occupied_volume(field: &dyn RadianceField, opts: &SamplingOptions) -> Result<f64> {
    let bbox = field.bbox();
    let longest = bbox.extent().max();
    let coarse = SamplingOptions {
        spacing: Some(longest / ESTIMATE_CELLS_ALONG_LONGEST as f64),
        subsamples: 2,
        boundary_subsamples: 2,
        scale: 1.0,
        pins: Vec::new(),
        min_speck_fraction: None,
        refine_thin: None,
        ..opts.clone()
    };
    let (_, report) = sample_field(field, &coarse)?;
    Ok(report.total_volume)
}

/// Places integration points in the occupied part of `field` (see the comment above
/// [`DEFAULT_CELLS_ALONG_LONGEST`] for the method). Positions, volumes and extents are returned
/// in metres (`opts.scale` metres per scene unit); pin boxes are tested in scene units.
pub fn sample_field(
    field: &dyn RadianceField,
    opts: &SamplingOptions,
) -> Result<(IntegrationPoints, SamplingReport)> {
    let start = Instant::now();
    opts.validate()?;
    let lat = Lattice::cover(field, opts.spacing)?;
    let sigma_min = field
        .surface_density()
        .unwrap_or_else(|| opts.density_threshold());
    let patterns = Patterns {
        coarse: CellPattern::new(opts.subsamples),
        fine: CellPattern::new(opts.boundary_subsamples),
    };
    let (mut samples, boundary_cells, max_density) =
        sample_cells(field, &lat, &patterns, sigma_min);
    let mut report = SamplingReport {
        spacing: lat.h,
        dims: lat.dims,
        cells: lat.count(),
        boundary_cells,
        density_threshold: sigma_min,
        max_density,
        ..Default::default()
    };
    if samples.is_empty() {
        return Err(Error::Invalid(format!(
            "no occupied cells: the largest sampled density {max_density:.4} is below the threshold \
             {sigma_min:.4} (α {}, step {}); lower the threshold or raise the step",
            opts.threshold, opts.delta
        )));
    }
    if let Some(f) = opts.min_speck_fraction {
        samples = remove_specks(&lat, samples, f, opts.scale, &mut report);
        if samples.is_empty() {
            return Err(Error::Invalid(format!(
                "speck removal at fraction {f} dropped every cell"
            )));
        }
    }
    let ips = match opts.refine_thin {
        Some(kappa) => {
            let refined = refine::refine_thin(field, &lat, samples, &patterns, sigma_min, kappa);
            report.cut_cells = refined.cut_cells;
            let mut ips = to_integration_points(&refined.kept, lat.h, opts);
            let sub_edge = lat.h / refine::CUTS as f64;
            append(
                &mut ips,
                to_integration_points(&refined.sub_cells, sub_edge, opts),
            );
            ips
        }
        None => to_integration_points(&samples, lat.h, opts),
    };
    report.occupied_cells = ips.len();
    report.total_volume = ips.volume.iter().sum();
    report.seconds = start.elapsed().as_secs_f64();
    Ok((ips, report))
}

/// The IPs of occupied cells of edge `h` (scene units): positions, volumes and extents in
/// metres (`opts.scale`), material and pins from `opts`.
pub(crate) fn to_integration_points(
    samples: &[CellSample],
    h: f64,
    opts: &SamplingOptions,
) -> IntegrationPoints {
    let (mu, lambda) = opts.material.lame();
    let s = opts.scale;
    let n = samples.len();
    let mut ips = IntegrationPoints {
        mu: vec![mu; n],
        lambda: vec![lambda; n],
        density: vec![opts.material.density; n],
        ..Default::default()
    };
    for c in samples {
        ips.position.push(c.centroid.map(|v| v * s));
        ips.volume.push(c.fraction * (h * s).powi(3));
        ips.extent.push([h * s * c.fraction.cbrt(); 3]);
        ips.pinned
            .push(opts.pins.iter().any(|b| b.contains(c.centroid)));
    }
    ips
}

/// Appends the IPs `more` to `ips`.
fn append(ips: &mut IntegrationPoints, more: IntegrationPoints) {
    ips.position.extend(more.position);
    ips.volume.extend(more.volume);
    ips.extent.extend(more.extent);
    ips.mu.extend(more.mu);
    ips.lambda.extend(more.lambda);
    ips.density.extend(more.density);
    ips.pinned.extend(more.pinned);
}

#[cfg(test)]
mod tests;
