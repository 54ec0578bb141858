//! Picking a body out of a captured scene (a 3DGS `.ply` or a radiance grid with a
//! background): selection, ground plane, interior filling, connected components, and the
//! integration points of what is left.
//!
//! The steps, in order (positions in scene units; figures in [`CaptureReport`]):
//!
//! 1. [`select`]: `--crop` and `--opacity-min` on the splats (a grid's cells are cropped when
//!    sampled), then the screening of absurd splats ([`crate::import::splats`]) on the
//!    selected part only, so a far background outside the crop is never counted against the
//!    file.
//! 2. [`ground`]: `--ground auto` fits a plane near-perpendicular to `--up` (RANSAC and least
//!    squares) to the selected splat centres or occupied cells, with inlier tolerance
//!    [`GROUND_TOLERANCE`] × the selection's longest extent; cells less than one fine cell
//!    plus the tolerance plus the ground splats' median half-thickness above it, or below it,
//!    are ground, and so are the splats whose centre lies there.
//! 3. [`occupancy`] on a fine lattice of edge h/[`SUBCELLS`] (h the IP spacing), then
//!    [`fill`] (closing and outside flood fill) with the ground still in place, so an object
//!    standing on it is closed at its foot; then the ground cells are removed.
//! 4. [`components`]: `--keep largest` keeps the largest 6-connected piece (floaters and
//!    stray pieces are dropped and counted); `--keep all` refuses a selection of several
//!    pieces, naming each. A largest piece under [`MIN_BODY_IP_CELLS`] IP cells is refused
//!    (a crop holding only floaters).
//! 5. Integration points: each IP cell of edge h gathers its s³ fine cells; a fine cell on
//!    the body's boundary weighs ½ (the surface crosses it, on average, halfway), an interior
//!    one 1.
//!
//! The result is the [`Capture`] record stored in the model: `region` is the kept piece on
//! the fine lattice, `selected_splats` flags the splats whose centre lies in it (a splat in the
//! ground band counts when the body lies right above it: the object's foot, or the ground
//! hidden under it).

pub mod components;
pub mod fill;
pub mod ground;
pub mod occupancy;
pub mod preview;
pub mod select;

use std::path::Path;

use pienerf_runtime::field::RadianceField;
use pienerf_runtime::field::gaussians::{SUGGESTED_ALPHA_STEP, Splat};
use pienerf_runtime::model::capture::{Capture, GroundPlane, VoxelMask};
use serde_json::{Value, json};

use crate::error::{Error, Result};
use crate::import::scene::SampleSettings;
use crate::import::splats::{ScreenReport, screen_mask};
use crate::sampling::{self, CellSample, IntegrationPoints, SamplingOptions};
use components::Piece;
use occupancy::Lattice;
pub use select::{CropBox, Dropped};

/// Fine cells per IP cell edge (with 4, the Spot capture's body came out 3.5% above the solid
/// at 2,500 IPs; with 6, within 3%).
pub const SUBCELLS: usize = 6;
/// Fine cells per IP cell edge when [`SUBCELLS`] would exceed [`MAX_FINE_CELLS`].
pub const COARSE_SUBCELLS: usize = 3;
/// Most fine cells a capture may use.
pub const MAX_FINE_CELLS: f64 = 64.0e6;
/// Empty cells around the fine lattice (the flood fill starts there).
pub const MARGIN: usize = 2;
/// The smallest body accepted, in IP cells (h³ each): a largest piece below this is a crop
/// of floaters or noise, not an object.
pub const MIN_BODY_IP_CELLS: f64 = 8.0;
/// Ground inlier tolerance as a fraction of the selection's longest extent.
pub const GROUND_TOLERANCE: f64 = 0.005;
/// Fine cells along the longest extent of the pass that estimates the body volume for the
/// default spacing.
pub const ESTIMATE_CELLS_ALONG_LONGEST: f64 = 128.0;
/// Pieces listed in reports and errors.
pub const LISTED_PIECES: usize = 5;

/// Which connected pieces become the body (`--keep`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Keep {
    /// The largest by volume; the rest are dropped.
    #[default]
    Largest,
    /// All of them, which must be one.
    All,
}

/// Interior filling (`--fill`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FillMode {
    /// On for 3DGS, off for radiance grids.
    #[default]
    Auto,
    On,
    Off,
}

/// The ground plane (`--ground`).
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub enum GroundChoice {
    /// Fitted to the selection; none when no plane is found.
    #[default]
    Auto,
    None,
    /// The plane `up · x = HEIGHT`, scene units.
    Height(f64),
}

/// How to pick the body out of a capture.
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureOptions {
    pub crop: Option<CropBox>,
    /// Smallest splat opacity kept (3DGS).
    pub opacity_min: Option<f64>,
    /// Occupancy density threshold, 1/scene unit (radiance grids; default: the grid's surface
    /// density or the sampler's α threshold).
    pub density_min: Option<f64>,
    pub keep: Keep,
    pub fill: FillMode,
    /// Unit up vector, scene frame (`--up`, default +y).
    pub up: [f64; 3],
    /// The ground plane; on a radiance grid `Auto` fits one only when another capture option
    /// is given.
    pub ground: GroundChoice,
}

impl Default for CaptureOptions {
    fn default() -> Self {
        Self {
            crop: None,
            opacity_min: None,
            density_min: None,
            keep: Keep::Largest,
            fill: FillMode::Auto,
            up: [0.0, 1.0, 0.0],
            ground: GroundChoice::Auto,
        }
    }
}

impl CaptureOptions {
    /// Whether an option beyond the defaults was given (a radiance grid or a mesh then goes
    /// through the capture path, or is refused).
    pub fn requested(&self) -> bool {
        let d = Self::default();
        self.crop.is_some()
            || self.opacity_min.is_some()
            || self.density_min.is_some()
            || self.keep != d.keep
            || self.fill != d.fill
            || self.ground != d.ground
    }

    fn validate(&self) -> Result<()> {
        if let Some(c) = &self.crop {
            c.validate()?;
        }
        if let Some(a) = self.opacity_min
            && !(0.0..1.0).contains(&a)
        {
            return Err(Error::Invalid(format!(
                "--opacity-min {a} must lie in [0, 1)"
            )));
        }
        if let Some(s) = self.density_min
            && !(s.is_finite() && s > 0.0)
        {
            return Err(Error::Invalid(format!(
                "--density-min {s} must be positive"
            )));
        }
        if let GroundChoice::Height(h) = self.ground
            && !h.is_finite()
        {
            return Err(Error::Invalid(format!("--ground {h} must be finite")));
        }
        Ok(())
    }

    /// The option to name when a selection keeps too little.
    fn culprit(&self) -> &'static str {
        if self.crop.is_some() {
            "--crop"
        } else if self.opacity_min.is_some() {
            "--opacity-min"
        } else if self.density_min.is_some() {
            "--density-min"
        } else {
            "the scene"
        }
    }
}

/// A capture to pick the body from.
pub enum Input {
    /// The splats of a 3DGS file, in file order (already checked).
    Splats(Vec<Splat>),
    /// A radiance grid.
    Grid(Box<dyn RadianceField>),
}

/// Figures of a capture selection (`--json` `"capture"`, the model's summary).
#[derive(Clone, Debug, PartialEq)]
pub struct CaptureReport {
    /// `"3dgs"` or `"grid"`.
    pub kind: &'static str,
    /// Splats in the file, or occupied fine cells in the grid.
    pub total: usize,
    /// Splats (cells) in the body.
    pub kept: usize,
    /// Splats (cells) dropped, per reason, in [`Dropped::ALL`] order.
    pub dropped: Vec<(Dropped, usize)>,
    /// What the screening dropped, on the selected part.
    pub screening: ScreenReport,
    /// Connected pieces found (after the ground removal), largest first.
    pub pieces: Vec<Piece>,
    pub filled: bool,
    /// Volume the filling added to the body, m³.
    pub filled_volume: f64,
    /// The body's volume (sum of IP volumes), m³.
    pub body_volume: f64,
    /// Dropped pieces' volume, m³.
    pub dropped_volume: f64,
    pub ground: Option<GroundPlane>,
    pub up: [f64; 3],
    /// Fine cell edge and IP spacing, scene units.
    pub fine_cell: f64,
    pub ip_spacing: f64,
    /// Metres per scene unit.
    pub scale: f64,
}

impl CaptureReport {
    fn dropped_count(&self, reason: Dropped) -> usize {
        self.dropped
            .iter()
            .find(|(r, _)| *r == reason)
            .map_or(0, |(_, n)| *n)
    }

    fn piece_json(&self, p: &Piece) -> Value {
        json!({ "cells": p.cells, "volume_m3": p.volume * self.scale.powi(3),
                "centre": p.centre, "min": p.min, "max": p.max })
    }

    pub fn to_json(&self) -> Value {
        let unit = if self.kind == "3dgs" {
            "splats"
        } else {
            "cells"
        };
        let dropped: serde_json::Map<String, Value> = self
            .dropped
            .iter()
            .map(|(r, n)| (r.name().to_string(), json!(n)))
            .collect();
        json!({
            "kind": self.kind,
            unit: { "total": self.total, "kept": self.kept, "dropped": dropped },
            "screening": { "far": self.screening.far, "wide": self.screening.wide },
            "components": {
                "count": self.pieces.len(),
                "largest": self.pieces.iter().take(LISTED_PIECES)
                    .map(|p| self.piece_json(p)).collect::<Vec<_>>(),
            },
            "fill": self.filled,
            "filled_volume_m3": self.filled_volume,
            "body_volume_m3": self.body_volume,
            "dropped_volume_m3": self.dropped_volume,
            "ground": self.ground.map(|g| json!({ "height": g.height, "normal": g.normal })),
            "up": self.up,
            "fine_cell": self.fine_cell,
            "ip_spacing": self.ip_spacing,
        })
    }

    /// The named figures stored in the model's capture record (units in the names).
    pub fn summary(&self) -> Vec<(String, f64)> {
        let unit = if self.kind == "3dgs" {
            "splats"
        } else {
            "cells"
        };
        let mut s = vec![
            (format!("total_{unit}"), self.total as f64),
            (format!("kept_{unit}"), self.kept as f64),
        ];
        for r in Dropped::ALL {
            s.push((
                format!("dropped_{unit}_{}", r.name()),
                self.dropped_count(r) as f64,
            ));
        }
        s.extend([
            ("components".to_string(), self.pieces.len() as f64),
            ("fill".to_string(), self.filled as u8 as f64),
            ("filled_volume_m3".to_string(), self.filled_volume),
            ("body_volume_m3".to_string(), self.body_volume),
            ("dropped_volume_m3".to_string(), self.dropped_volume),
            ("ip_spacing".to_string(), self.ip_spacing),
        ]);
        if let Some(g) = self.ground {
            s.push(("ground_height".to_string(), g.height));
        }
        s
    }
}

/// The body picked out of a capture.
pub struct Selection {
    /// Its integration points (metres, as [`crate::sampling`] gives them).
    pub ips: IntegrationPoints,
    pub capture: Capture,
    pub report: CaptureReport,
    /// What `--preview` draws.
    pub preview: preview::Scene,
}

/// What the occupancy is built from.
enum Source<'a> {
    Splats {
        splats: Vec<&'a Splat>,
        sigma_min: f64,
    },
    Field {
        field: &'a dyn RadianceField,
        sigma_min: f64,
        crop: Option<CropBox>,
    },
}

impl Source<'_> {
    /// Volume weight of a boundary cell ([`fill::boundary_weights`]).
    fn boundary_weight(&self) -> f64 {
        match self {
            Source::Splats { .. } => 0.5,
            Source::Field { .. } => 1.0,
        }
    }

    fn occupancy(&self, lattice: &Lattice) -> Vec<bool> {
        match self {
            Source::Splats { splats, sigma_min } => {
                occupancy::rasterize_splats(lattice, splats, *sigma_min)
            }
            Source::Field {
                field,
                sigma_min,
                crop,
            } => occupancy::sample_field(lattice, *field, *sigma_min, crop.as_ref()),
        }
    }
}

/// The body on one fine lattice.
struct Body {
    lattice: Lattice,
    /// Cells of the kept piece.
    body: Vec<bool>,
    /// Volume weight per cell (0 outside the body).
    weight: Vec<f64>,
    /// Cells occupied before the fill.
    occupied: Vec<bool>,
    /// Cells removed as ground.
    ground: Vec<bool>,
    pieces: Vec<Piece>,
}

/// The ground plane and how far above it the ground's own occupancy reaches (the inlier
/// tolerance plus the ground splats' half-thickness, scene units).
#[derive(Clone, Copy)]
struct Ground {
    plane: GroundPlane,
    margin: f64,
}

impl Ground {
    /// Whether `p` is ground on a lattice of edge `cell`: below the plane, or less than
    /// `cell + margin` above it.
    fn holds(&self, p: [f64; 3], cell: f64) -> bool {
        self.plane.distance(p) < cell + self.margin
    }
}

fn body_on(
    source: &Source,
    lattice: Lattice,
    fill: bool,
    ground: Option<Ground>,
    opts: &CaptureOptions,
    spacing: f64,
) -> Result<Body> {
    let occupied = source.occupancy(&lattice);
    let mut body = if fill {
        fill::fill(lattice.dims, &occupied)
    } else {
        occupied.clone()
    };
    let ground_cells: Vec<bool> = (0..body.len())
        .map(|i| body[i] && ground.is_some_and(|g| g.holds(lattice.centre(i), lattice.cell)))
        .collect();
    for (b, g) in body.iter_mut().zip(&ground_cells) {
        *b &= !g;
    }
    let weight = if fill {
        fill::boundary_weights(lattice.dims, &body, source.boundary_weight())
    } else {
        body.iter().map(|&b| b as u8 as f64).collect()
    };
    let (labels, count) = components::label(lattice.dims, &body);
    let pieces = components::pieces(
        lattice.dims,
        lattice.origin,
        lattice.cell,
        &labels,
        count,
        &weight,
    );
    let Some(largest) = pieces.first() else {
        return Err(Error::Invalid(format!(
            "{}: nothing is left of the selection once the ground is removed",
            opts.culprit()
        )));
    };
    let least = MIN_BODY_IP_CELLS * spacing.powi(3);
    if largest.volume < least {
        return Err(Error::Invalid(format!(
            "{}: the largest connected piece left ({} cells, {:.3e} units³ at {:?}) is smaller \
             than {MIN_BODY_IP_CELLS} IP cells ({least:.3e} units³): the selection holds only \
             floaters or noise, not an object",
            opts.culprit(),
            largest.cells,
            largest.volume,
            largest.centre
        )));
    }
    if opts.keep == Keep::All && pieces.len() > 1 {
        let listed: Vec<String> = pieces
            .iter()
            .take(LISTED_PIECES)
            .map(|p| format!("at {:.3?} {:.3e} units³", p.centre, p.volume))
            .collect();
        return Err(Error::Invalid(format!(
            "--keep all: {} disconnected pieces: {}{}; use --crop or --keep largest",
            pieces.len(),
            listed.join(", "),
            if pieces.len() > LISTED_PIECES {
                ", …"
            } else {
                ""
            }
        )));
    }
    let kept = largest.label;
    for (b, &l) in body.iter_mut().zip(&labels) {
        *b = l == kept;
    }
    let weight = weight
        .iter()
        .zip(&body)
        .map(|(&w, &b)| if b { w } else { 0.0 })
        .collect();
    Ok(Body {
        lattice,
        body,
        weight,
        occupied,
        ground: ground_cells,
        pieces,
    })
}

/// The lattice of edge `cell` over `[min, max]`, refused above [`MAX_FINE_CELLS`].
fn lattice(min: [f64; 3], max: [f64; 3], cell: f64) -> Option<Lattice> {
    (Lattice::cells(min, max, cell, MARGIN) <= MAX_FINE_CELLS)
        .then(|| Lattice::covering(min, max, cell, MARGIN))
}

/// The IP spacing and fine cell: the given spacing, or one giving about
/// [`sampling::DEFAULT_TARGET_IPS`] IPs in the body found by a coarse pass.
#[allow(clippy::too_many_arguments)]
fn resolution(
    source: &Source,
    bounds: ([f64; 3], [f64; 3]),
    fill: bool,
    ground: Option<Ground>,
    opts: &CaptureOptions,
    spacing: Option<f64>,
) -> Result<(f64, Lattice)> {
    let (min, max) = bounds;
    let spacing = match spacing {
        Some(h) => h,
        None => {
            let longest = (0..3).map(|a| max[a] - min[a]).fold(0.0, f64::max);
            let cell = longest / ESTIMATE_CELLS_ALONG_LONGEST;
            let coarse = Lattice::covering(min, max, cell, MARGIN);
            let body = body_on(source, coarse, fill, ground, opts, cell)?;
            let volume = body.pieces[0].volume;
            (volume / sampling::DEFAULT_TARGET_IPS as f64).cbrt()
        }
    };
    for sub in [SUBCELLS, COARSE_SUBCELLS] {
        if let Some(l) = lattice(min, max, spacing / sub as f64) {
            return Ok((spacing, l));
        }
    }
    Err(Error::Invalid(format!(
        "--ip-spacing {spacing} gives {:.3e} cells over the selection {min:?}..{max:?} (limit \
         {MAX_FINE_CELLS:.0e}): raise --ip-spacing or use --crop",
        Lattice::cells(min, max, spacing / COARSE_SUBCELLS as f64, MARGIN)
    )))
}

/// The IP cells of `body`: each cell of edge `spacing` (aligned with the fine lattice) gathers
/// its fine cells' weights and weighted centres.
fn ip_cells(body: &Body, spacing: f64) -> Vec<CellSample> {
    let l = &body.lattice;
    let sub = (spacing / l.cell).round() as usize;
    let ip_dims = l.dims.map(|d| d.div_ceil(sub));
    let mut acc = vec![(0.0, [0.0; 3]); ip_dims.iter().product()];
    for (i, &w) in body.weight.iter().enumerate() {
        if w == 0.0 {
            continue;
        }
        let c = components::coords(l.dims, i).map(|v| v / sub);
        let a = &mut acc[components::index(ip_dims, c)];
        let p = l.centre(i);
        a.0 += w;
        for (sum, x) in a.1.iter_mut().zip(p) {
            *sum += w * x;
        }
    }
    let full = (sub * sub * sub) as f64;
    acc.into_iter()
        .enumerate()
        .filter(|(_, (w, _))| *w > 0.0)
        .map(|(cell, (w, c))| CellSample {
            cell,
            fraction: (w / full).min(1.0),
            centroid: c.map(|v| v / w),
        })
        .collect()
}

/// The kept piece's mask, cut to its box plus one cell.
fn region(body: &Body) -> VoxelMask {
    let l = &body.lattice;
    let mut lo = l.dims;
    let mut hi = [0usize; 3];
    for (i, _) in body.body.iter().enumerate().filter(|(_, b)| **b) {
        let c = components::coords(l.dims, i);
        for a in 0..3 {
            lo[a] = lo[a].min(c[a].saturating_sub(1));
            hi[a] = hi[a].max((c[a] + 2).min(l.dims[a]));
        }
    }
    let dims = [0, 1, 2].map(|a| hi[a] - lo[a]);
    let mut inside = Vec::with_capacity(dims.iter().product());
    for k in lo[2]..hi[2] {
        for j in lo[1]..hi[1] {
            for i in lo[0]..hi[0] {
                inside.push(body.body[components::index(l.dims, [i, j, k])]);
            }
        }
    }
    VoxelMask {
        origin: [0, 1, 2].map(|a| l.origin[a] + lo[a] as f64 * l.cell),
        cell: l.cell,
        dims,
        inside,
    }
}

/// The integration points of the body (positions in metres), checked against the budget.
fn body_ips(body: &Body, spacing: f64, settings: &SampleSettings) -> Result<IntegrationPoints> {
    let cells = ip_cells(body, spacing);
    if let Some(budget) = &settings.budget {
        budget.check(cells.len(), &format!("{} integration points", cells.len()))?;
    }
    let options = SamplingOptions {
        scale: settings.scale,
        material: settings.material,
        pins: settings.pins.clone(),
        ..SamplingOptions::default()
    };
    Ok(sampling::to_integration_points(&cells, spacing, &options))
}

/// The ground plane chosen by `opts.ground` for the `points` (scene units).
fn choose_ground(
    points: &[[f64; 3]],
    opts: &CaptureOptions,
    tolerance: f64,
) -> Option<GroundPlane> {
    match opts.ground {
        GroundChoice::None => None,
        GroundChoice::Height(height) => Some(GroundPlane {
            height,
            normal: opts.up,
        }),
        GroundChoice::Auto => ground::fit(points, opts.up, tolerance, 0x6a09_e667).map(|f| f.plane),
    }
}

/// The median half-extent, along the plane's normal, of the footprints of the splats whose
/// centre lies within `tolerance` of the plane (scene units; 0 without such splats).
fn ground_thickness(splats: &[&Splat], plane: &GroundPlane, tolerance: f64, sigma_min: f64) -> f64 {
    let n = plane.normal;
    let mut half: Vec<f64> = splats
        .iter()
        .filter(|s| plane.distance(s.position).abs() <= tolerance)
        .filter_map(|s| occupancy::footprint(s, sigma_min))
        .map(|(_, axes, radii)| {
            (0..3)
                .map(|k| {
                    let along = axes[k][0] * n[0] + axes[k][1] * n[1] + axes[k][2] * n[2];
                    (along * radii[k]).powi(2)
                })
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    if half.is_empty() {
        return 0.0;
    }
    let mid = half.len() / 2;
    *half.select_nth_unstable_by(mid, f64::total_cmp).1
}

fn longest(bounds: ([f64; 3], [f64; 3])) -> f64 {
    (0..3)
        .map(|a| bounds.1[a] - bounds.0[a])
        .fold(0.0, f64::max)
}

/// Picks the body out of a 3DGS capture (see the module documentation).
pub fn select_splats(
    path: &Path,
    splats: &[Splat],
    opts: &CaptureOptions,
    settings: &SampleSettings,
) -> Result<Selection> {
    opts.validate()?;
    let mut reasons = select::crop_and_opacity(splats, opts.crop.as_ref(), opts.opacity_min)?;
    let screened = screen_selected(path, splats, &mut reasons)?;
    let sigma_min = SamplingOptions {
        delta: SUGGESTED_ALPHA_STEP,
        ..SamplingOptions::default()
    }
    .density_threshold();
    let mut candidates = Vec::new();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for (i, s) in splats.iter().enumerate() {
        if reasons[i].is_some() {
            continue;
        }
        let Some((centre, axes, radii)) = occupancy::footprint(s, sigma_min) else {
            reasons[i] = Some(Dropped::Opacity);
            continue;
        };
        let half = occupancy::footprint_half_box(&axes, radii);
        for a in 0..3 {
            lo[a] = lo[a].min(centre[a] - half[a]);
            hi[a] = hi[a].max(centre[a] + half[a]);
        }
        candidates.push(s);
    }
    if candidates.is_empty() {
        return Err(Error::Invalid(format!(
            "{}: no selected splat is opaque enough to occupy space (opacity above {sigma_min:.3})",
            if opts.opacity_min.is_some() {
                "--opacity-min"
            } else {
                opts.culprit()
            }
        )));
    }
    if let Some(c) = &opts.crop {
        lo = [0, 1, 2].map(|a| lo[a].max(c.min[a]));
        hi = [0, 1, 2].map(|a| hi[a].min(c.max[a]));
    }
    let bounds = (lo, hi);
    let tolerance = GROUND_TOLERANCE * longest(bounds);
    let centres: Vec<[f64; 3]> = candidates.iter().map(|s| s.position).collect();
    let plane = choose_ground(&centres, opts, tolerance);
    let ground = plane.map(|plane| Ground {
        plane,
        margin: tolerance + ground_thickness(&candidates, &plane, tolerance, sigma_min),
    });
    let fill = opts.fill != FillMode::Off;
    let source = Source::Splats {
        splats: candidates,
        sigma_min,
    };
    let (spacing, lattice) = resolution(&source, bounds, fill, ground, opts, settings.spacing)?;
    let body = body_on(&source, lattice, fill, ground, opts, spacing)?;
    let mut selected = vec![false; splats.len()];
    for (i, s) in splats.iter().enumerate() {
        if reasons[i].is_some() {
            continue;
        }
        let in_body = |p: [f64; 3]| lattice.cell_of(p).is_some_and(|c| body.body[c]);
        if let Some(g) = ground.filter(|g| g.holds(s.position, lattice.cell)) {
            // In the ground band: the object's own foot when the body lies right above.
            let lift = lattice.cell + g.margin - g.plane.distance(s.position) + 0.5 * lattice.cell;
            let above = [0, 1, 2].map(|a| s.position[a] + lift * g.plane.normal[a]);
            if in_body(above) {
                selected[i] = true;
            } else {
                reasons[i] = Some(Dropped::Ground);
            }
        } else if in_body(s.position) {
            selected[i] = true;
        } else {
            reasons[i] = Some(Dropped::Component);
        }
    }
    let ips = body_ips(&body, spacing, settings)?;
    let report = report(
        "3dgs",
        splats.len(),
        &reasons,
        screened,
        &body,
        &ips,
        plane,
        opts,
        spacing,
        settings.scale,
    );
    let preview = preview::Scene::of_splats(splats, &selected, plane, opts.up);
    Ok(Selection {
        capture: Capture {
            up: opts.up,
            ground: plane,
            region: region(&body),
            selected_splats: Some(selected),
            summary: report.summary(),
        },
        ips,
        report,
        preview,
    })
}

/// Screens the splats still selected, marking the absurd ones; refuses a selection of mostly
/// absurd splats (suggesting `--crop` when there is none).
fn screen_selected(
    path: &Path,
    splats: &[Splat],
    reasons: &mut [Option<Dropped>],
) -> Result<ScreenReport> {
    let index: Vec<usize> = (0..splats.len())
        .filter(|&i| reasons[i].is_none())
        .collect();
    let chosen: Vec<Splat> = index.iter().map(|&i| splats[i]).collect();
    let (keep, report) = screen_mask(&chosen);
    report.check(chosen.len()).map_err(|r| {
        Error::input(
            path,
            format!("{r}; a capture with a background needs --crop around the object"),
        )
    })?;
    for (&i, k) in index.iter().zip(keep) {
        if !k {
            reasons[i] = Some(Dropped::Screening);
        }
    }
    Ok(report)
}

/// Picks the body out of a radiance grid capture (see the module documentation).
pub fn select_grid(
    field: &dyn RadianceField,
    opts: &CaptureOptions,
    settings: &SampleSettings,
) -> Result<Selection> {
    opts.validate()?;
    let b = field.bbox();
    let (mut lo, mut hi): ([f64; 3], [f64; 3]) = (b.min.into(), b.max.into());
    if let Some(c) = &opts.crop {
        lo = [0, 1, 2].map(|a| lo[a].max(c.min[a]));
        hi = [0, 1, 2].map(|a| hi[a].min(c.max[a]));
        if (0..3).any(|a| hi[a] <= lo[a]) {
            return Err(Error::Invalid(format!(
                "--crop {} keeps no cell: it does not meet the grid's box {:?}..{:?}",
                c.describe(),
                b.min,
                b.max
            )));
        }
    }
    let sigma_min = opts.density_min.unwrap_or_else(|| {
        field
            .surface_density()
            .unwrap_or_else(|| SamplingOptions::default().density_threshold())
    });
    let source = Source::Field {
        field,
        sigma_min,
        crop: opts.crop,
    };
    let bounds = (lo, hi);
    let tolerance = GROUND_TOLERANCE * longest(bounds);
    let probe = Lattice::covering(
        lo,
        hi,
        longest(bounds) / ESTIMATE_CELLS_ALONG_LONGEST,
        MARGIN,
    );
    let probe_cells = source.occupancy(&probe);
    let points: Vec<[f64; 3]> = (0..probe_cells.len())
        .filter(|&i| probe_cells[i])
        .map(|i| probe.centre(i))
        .collect();
    if points.is_empty() {
        return Err(Error::Invalid(format!(
            "{} keeps no cell: no density above {sigma_min:.4} in {lo:?}..{hi:?}",
            if opts.density_min.is_some() {
                format!("--density-min {sigma_min}")
            } else {
                opts.culprit().to_string()
            }
        )));
    }
    let plane = choose_ground(&points, opts, tolerance);
    let ground = plane.map(|plane| Ground {
        plane,
        margin: tolerance,
    });
    let fill = opts.fill == FillMode::On;
    let (spacing, lattice) = resolution(&source, bounds, fill, ground, opts, settings.spacing)?;
    let body = body_on(&source, lattice, fill, ground, opts, spacing)?;
    let reasons: Vec<Option<Dropped>> = (0..body.occupied.len())
        .filter(|&i| body.occupied[i])
        .map(|i| {
            if body.body[i] {
                None
            } else if body.ground[i] {
                Some(Dropped::Ground)
            } else {
                Some(Dropped::Component)
            }
        })
        .collect();
    let ips = body_ips(&body, spacing, settings)?;
    let report = report(
        "grid",
        reasons.len(),
        &reasons,
        ScreenReport::default(),
        &body,
        &ips,
        plane,
        opts,
        spacing,
        settings.scale,
    );
    let preview =
        preview::Scene::of_cells(&body.lattice, &body.occupied, &body.body, plane, opts.up);
    Ok(Selection {
        capture: Capture {
            up: opts.up,
            ground: plane,
            region: region(&body),
            selected_splats: None,
            summary: report.summary(),
        },
        ips,
        report,
        preview,
    })
}

#[allow(clippy::too_many_arguments)]
fn report(
    kind: &'static str,
    total: usize,
    reasons: &[Option<Dropped>],
    screening: ScreenReport,
    body: &Body,
    ips: &IntegrationPoints,
    ground: Option<GroundPlane>,
    opts: &CaptureOptions,
    spacing: f64,
    scale: f64,
) -> CaptureReport {
    let dropped = Dropped::ALL
        .map(|r| (r, reasons.iter().filter(|x| **x == Some(r)).count()))
        .to_vec();
    let cell_m3 = (body.lattice.cell * scale).powi(3);
    let filled_cells = body
        .body
        .iter()
        .zip(&body.occupied)
        .filter(|(b, o)| **b && !**o)
        .count();
    let body_volume: f64 = ips.volume.iter().sum();
    let all: f64 = body.pieces.iter().map(|p| p.volume).sum::<f64>() * scale.powi(3);
    CaptureReport {
        kind,
        total,
        kept: reasons.iter().filter(|r| r.is_none()).count(),
        dropped,
        screening,
        pieces: body.pieces.clone(),
        filled: opts.fill == FillMode::On || (kind == "3dgs" && opts.fill == FillMode::Auto),
        filled_volume: filled_cells as f64 * cell_m3,
        body_volume,
        dropped_volume: (all - body_volume).max(0.0),
        ground,
        up: opts.up,
        fine_cell: body.lattice.cell,
        ip_spacing: spacing,
        scale,
    }
}

#[cfg(test)]
mod tests;
