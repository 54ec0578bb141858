//! Ray warping (DESIGN §4): maps a point of deformed (world) space back to the rest space of
//! the radiance field, or reports that no integration point explains it (empty space).
//!
//! # Pipeline
//! 1. [`deformer::Deformer`]: from a [`State`](crate::model::state::State), every IP's
//!    deformed position `x_k`, deformation gradient `F_k` and its gradient `∇F_k`
//!    ([`DeformedIp`], compact `f32`).
//! 2. [`Warp::new`]: a uniform grid ("spatial hash", module `search`) over the deformed IPs,
//!    rebuilt per frame (in parallel over z-slabs); each cell lists the IPs that can explain
//!    its samples, sorted by a lower bound on their distance from the cell, so that a query
//!    stops reading once no later IP can be nearer (exact: the selection equals a full scan);
//!    and coarse occupancy blocks; [`Warp::empty_run`] tells a ray how far it may skip
//!    (empty blocks, empty cells, and up to its first entry into an IP's ball).
//!    [`Warp::timings`] reports the build's stages.
//! 3. [`Warp::warp`]: for a deformed sample `x`, the (up to) [`WarpOptions::neighbours`] IPs
//!    nearest to `x` **in deformed space**, among those within their radius `r_k`, each give a rest point
//!    `X_k + q_k` by solving their local map for `q_k`; the accepted ones are blended with
//!    weights of their **deformed-space** distance. A sample that no IP explains is `None`.
//!    [`Warp::warp_occupied`] also answers `None`, before any Newton solve, where a grid's
//!    occupancy shows that the rest point surely has zero density.
//!
//! # The ∇F index convention (the only one in the code base)
//! `F[c][j] = ∂x_c/∂X_j` is stored at `3c + j`, and
//! `∇F[c][j][l] = ∂F_cj/∂X_l = ∂²x_c/∂X_j∂X_l` at `9c + 3j + l`: the first index is the
//! deformed-space component, the last the direction of differentiation. This is the model's
//! Hessian layout (`crate::model`), and the local maps read it as
//! `(∇F·q)[c][j] = Σ_l ∇F[c][j][l] q_l`. Here X is in **scene units**, so `∇F` is per scene
//! unit (the model's per-metre Hessians times `scale`).
//!
//! # Local maps, with `d = x − x_k` (scene units)
//! - [`WarpKind::Nearest`]: `q = d` (translation only).
//! - [`WarpKind::Linear`]: `q = F_k⁻¹ d`.
//! - [`WarpKind::Quadratic`]: Newton on `g(q) = F_k q + ½ (∇F_k·q) q − d = 0` from the linear
//!   solution, Jacobian `J[c][m] = F[c][m] + Σ_l ½(∇F[c][m][l] + ∇F[c][l][m]) q_l`, until
//!   `|g| ≤ newton_tolerance · h` (h the rest IP spacing) within `max_newton_iterations`.
//!   **Fallback:** if Newton does not converge, or meets a singular or non-finite step, the IP
//!   uses its linear solution `F_k⁻¹ d`, under the same acceptance test.
//!
//! An IP's solution is accepted when `F_k` is invertible (`det F_k >` [`MIN_DETERMINANT`]) and
//! `|q_k| ≤ reach · h`: its Taylor expansion is trusted only that far from the IP. Blending
//! weights are `w_k = (1 − (|x − x_k|/r_k)²)²` with `r_k = reach · h · σ_max(F_k)` the IP's
//! deformed-space radius (σ_max the largest singular value of F_k).
//!
//! Files: [`deformer`] (step 1), `search` (the grid and nearest-IP selection), `local_map`
//! (each IP's map and its Newton solve), this module (options and [`Warp`]), [`testing`]
//! (analytic deformations for tests and benchmarks), `tests`.

pub mod deformer;
mod local_map;
mod search;
pub mod testing;
#[cfg(test)]
mod tests;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::field::Aabb;
use crate::field::grid::GridOccupancy;
use deformer::DeformedIp;
use local_map::{WarpIp, max_stretch, norm};
use search::SpatialHash;

/// Default number of nearest IPs blended per sample.
pub const DEFAULT_NEIGHBOURS: usize = 3;
/// Most IPs that can be blended per sample.
pub const MAX_NEIGHBOURS: usize = 3;
/// Default trust radius of an IP's local map, in rest IP spacings: a sample whose rest offset
/// `|q|` from every nearby IP exceeds it is empty. It covers the farthest interior point of a
/// lattice cell (√3/2 ≈ 0.87) with margin, and the field's falloff just outside the outermost
/// IPs: on Spot's grid and 3DGS scenes a rest render through the warp equals the unwarped one
/// exactly. Smaller values shorten the candidate lists (∝ reach³).
pub const DEFAULT_REACH: f64 = 1.2;
/// Default Newton convergence tolerance on `|g(q)|`, in rest IP spacings.
pub const DEFAULT_NEWTON_TOLERANCE: f64 = 1e-6;
/// Default bound on Newton iterations of the quadratic warp (it converges quadratically from
/// the linear solution; 2–3 steps are typical).
pub const DEFAULT_MAX_NEWTON_ITERATIONS: usize = 8;
/// An IP whose `det F` is at or below this (inverted or crushed material) explains nothing.
pub const MIN_DETERMINANT: f64 = 1e-6;
/// Upper bound on the number of grid cells of the spatial hash (the cell edge grows past the
/// search radius when the deformed IPs are spread too far apart).
pub const MAX_HASH_CELLS: usize = 1 << 22;

/// Which local map each IP applies (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum WarpKind {
    /// Translation only: `X = X_k + (x − x_k)`.
    Nearest,
    /// `X = X_k + F_k⁻¹ (x − x_k)`.
    Linear,
    /// Newton on the second-order expansion with `∇F_k`.
    #[default]
    Quadratic,
}

impl WarpKind {
    pub const ALL: [WarpKind; 3] = [WarpKind::Nearest, WarpKind::Linear, WarpKind::Quadratic];

    pub fn name(self) -> &'static str {
        match self {
            WarpKind::Nearest => "nearest",
            WarpKind::Linear => "linear",
            WarpKind::Quadratic => "quadratic",
        }
    }
}

impl std::str::FromStr for WarpKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        WarpKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| format!("unknown warp {s:?} (nearest, linear or quadratic)"))
    }
}

/// Every numerical knob of the warp, with documented defaults.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpOptions {
    pub kind: WarpKind,
    /// IPs blended per sample, 1..=[`MAX_NEIGHBOURS`].
    pub neighbours: usize,
    /// Trust radius of each IP's local map, rest IP spacings ([`DEFAULT_REACH`]).
    pub reach: f64,
    /// Newton tolerance on the residual, rest IP spacings.
    pub newton_tolerance: f64,
    /// Newton iteration bound of the quadratic warp.
    pub max_newton_iterations: usize,
}

impl Default for WarpOptions {
    fn default() -> Self {
        WarpOptions {
            kind: WarpKind::Quadratic,
            neighbours: DEFAULT_NEIGHBOURS,
            reach: DEFAULT_REACH,
            newton_tolerance: DEFAULT_NEWTON_TOLERANCE,
            max_newton_iterations: DEFAULT_MAX_NEWTON_ITERATIONS,
        }
    }
}

impl WarpOptions {
    pub fn with_kind(kind: WarpKind) -> Self {
        WarpOptions {
            kind,
            ..Self::default()
        }
    }
}

/// The deformed-to-rest map of one frame (see the module documentation).
#[derive(Clone, Debug)]
pub struct Warp {
    options: WarpOptions,
    hash: SpatialHash,
    /// Largest deformed-space search radius `max_k r_k`, scene units.
    radius: f64,
    /// Rest-space trust radius `reach · h`, scene units.
    trust: f64,
    /// Newton tolerance, scene units.
    tolerance: f64,
    bounds: Aabb,
    timings: WarpTimings,
}

/// Wall-clock seconds of one [`Warp::new`], by stage (the per-frame "bin" cost of the grid
/// renderer).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct WarpTimings {
    /// The whole build.
    pub total: f64,
    /// The sorted candidate lists (count, fill, sort) and the per-IP local-map data.
    pub lists: f64,
    /// The coarse occupancy blocks in deformed space (part of `total`, not of `lists`).
    pub occupancy: f64,
}

impl Warp {
    /// Builds the frame's spatial hash. `spacing` is the rest IP spacing h (scene units, e.g.
    /// [`deformer::ip_spacing`]). IP k's deformed-space radius is `r_k = reach · h · σ_max(F_k)`, the
    /// image of its rest-space trust ball's radius under its stretch, so every IP whose trust
    /// region can contain a sample is found.
    pub fn new(ips: &[DeformedIp], spacing: f64, options: WarpOptions) -> Result<Self> {
        if ips.is_empty() {
            return Err(Error::Other("warp: no integration points".into()));
        }
        if !(spacing.is_finite() && spacing > 0.0) {
            return Err(Error::Other(format!(
                "warp: IP spacing {spacing} must be positive"
            )));
        }
        if !(1..=MAX_NEIGHBOURS).contains(&options.neighbours) {
            return Err(Error::Other(format!(
                "warp: {} neighbours, need 1..={MAX_NEIGHBOURS}",
                options.neighbours
            )));
        }
        let finite = ips.iter().all(|ip| {
            ip.position
                .iter()
                .chain(&ip.displacement)
                .chain(&ip.f)
                .chain(&ip.grad_f)
                .all(|v| v.is_finite())
        });
        if !finite {
            return Err(Error::Other("warp: non-finite deformed IP data".into()));
        }
        let start = std::time::Instant::now();
        let trust = options.reach * spacing;
        let radii: Vec<f64> = ips
            .par_iter()
            .map(|ip| trust * max_stretch(&ip.f).max(f64::MIN_POSITIVE))
            .collect();
        let hash = SpatialHash::build(ips, radii)?;
        let radius = hash.radius.iter().copied().fold(0.0, f64::max);
        let layout = &hash.layout;
        let bounds = Aabb::new(Point3::from(layout.origin()), Point3::from(layout.upper()));
        let total = start.elapsed().as_secs_f64();
        let timings = WarpTimings {
            total,
            lists: total - hash.occupancy_seconds,
            occupancy: hash.occupancy_seconds,
        };
        Ok(Warp {
            timings,
            options,
            hash,
            radius,
            trust,
            tolerance: options.newton_tolerance * spacing,
            bounds,
        })
    }

    pub fn options(&self) -> &WarpOptions {
        &self.options
    }

    /// How long [`Warp::new`] took, by stage.
    pub fn timings(&self) -> &WarpTimings {
        &self.timings
    }

    /// The largest deformed-space IP radius `max_k r_k`, scene units.
    pub fn search_radius(&self) -> f64 {
        self.radius
    }

    /// A box outside which every sample is empty (the deformed IPs' box grown by R).
    pub fn bounds(&self) -> Aabb {
        self.bounds
    }

    /// The rest point of deformed sample `x`, or `None` if no IP explains it.
    pub fn warp(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
        let p = [x.x, x.y, x.z];
        let mut near = [(0u32, 0.0f64); MAX_NEIGHBOURS];
        let found = self.hash.nearest(p, self.options.neighbours, &mut near);
        let mut local = [Local::default(); MAX_NEIGHBOURS];
        for (l, &(i, _)) in local.iter_mut().zip(&near[..found]) {
            *l = self.linear_solution(&self.hash.ips[i as usize], p);
        }
        self.blend(p, &near[..found], &local)
    }

    /// [`Warp::warp`], except that it also answers `None` where the field's density is surely
    /// zero at the rest point: before any Newton solve, the rest points the selected IPs could
    /// give are bounded by their linear solutions grown by a bound on the quadratic correction
    /// (`WarpIp::quadratic_deviation`; none for the nearest and linear maps), and when `occupancy` finds σ = 0 in the box
    /// around them (which holds their blend, a convex combination) the sample is dropped.
    /// IPs whose linear solution lies beyond the trust radius by more than that bound surely
    /// reject x and are left out of the box. Rendering with this instead of [`Warp::warp`]
    /// changes no pixel.
    pub fn warp_occupied(&self, x: &Point3<f64>, occupancy: &GridOccupancy) -> Option<Point3<f64>> {
        let p = [x.x, x.y, x.z];
        let mut near = [(0u32, 0.0f64); MAX_NEIGHBOURS];
        let found = self.hash.nearest(p, self.options.neighbours, &mut near);
        let mut local = [Local::default(); MAX_NEIGHBOURS];
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        // Far above the rounding of the blend (scene units).
        let margin = 1e-6 * self.trust;
        for (l, &(i, _)) in local.iter_mut().zip(&near[..found]) {
            let ip = &self.hash.ips[i as usize];
            *l = self.linear_solution(ip, p);
            let Some(q) = l.q else { continue };
            let len = norm(q);
            let deviation = match self.options.kind {
                WarpKind::Quadratic => {
                    ip.quadratic_deviation(norm(l.d), self.trust, self.tolerance)
                }
                WarpKind::Nearest | WarpKind::Linear => 0.0,
            };
            if len > self.trust + deviation {
                continue;
            }
            if !len.is_finite() {
                return self.blend(p, &near[..found], &local);
            }
            for a in 0..3 {
                let centre = p[a] + (q[a] - l.d[a]) - ip.displacement[a] as f64;
                lo[a] = lo[a].min(centre - deviation - margin);
                hi[a] = hi[a].max(centre + deviation + margin);
            }
        }
        if lo[0] > hi[0] || occupancy.is_zero_in(lo, hi) {
            return None;
        }
        self.blend(p, &near[..found], &local)
    }

    /// How many IPs a warp of `x` reads from the candidate list of its cell, which it leaves
    /// early once no later IP can be nearer (0 outside the grid): the scan's cost measure for
    /// profiling. [`Warp::list_length`] is the whole list.
    pub fn candidate_count(&self, x: &Point3<f64>) -> usize {
        self.hash
            .candidate_count([x.x, x.y, x.z], self.options.neighbours)
            .0
    }

    /// The length of the candidate list of `x`'s cell (0 outside the grid).
    pub fn list_length(&self, x: &Point3<f64>) -> usize {
        self.hash
            .candidate_count([x.x, x.y, x.z], self.options.neighbours)
            .1
    }

    /// A distance s ≥ 0 such that every point `x + u·d`, `0 ≤ u < s`, is empty (`d` a unit
    /// vector): the run (module `search`) through empty occupancy blocks and cells and up to
    /// the ray's first entry into an IP's ball; 0 when x is inside a ball (or outside the
    /// grid), infinite when the run leaves the grid.
    pub fn empty_run(&self, x: &Point3<f64>, d: &Vector3<f64>) -> f64 {
        self.hash.empty_run([x.x, x.y, x.z], [d.x, d.y, d.z])
    }

    /// Warps many points (sequentially; parallelise over batches).
    pub fn warp_batch(&self, xs: &[Point3<f64>], out: &mut [Option<Point3<f64>>]) {
        for (x, o) in xs.iter().zip(out.iter_mut()) {
            *o = self.warp(x);
        }
    }

    /// IP `ip`'s offset `d = x − x_k` and the start of its local map: `q = d` (nearest), the
    /// linear solution `F⁻¹d` (linear and quadratic), or none for a non-invertible F.
    #[inline]
    fn linear_solution(&self, ip: &WarpIp, p: [f64; 3]) -> Local {
        let d: [f64; 3] = std::array::from_fn(|a| p[a] - ip.position[a] as f64);
        let q = match self.options.kind {
            WarpKind::Nearest => Some(d),
            _ if ip.invertible => Some(ip.linear(d)),
            _ => None,
        };
        Local { d, q }
    }

    /// The blend of the accepted rest points of the selected IPs `near` (index, squared
    /// distance) from their [`Local`] starts, `None` when none accepts.
    #[inline]
    fn blend(&self, p: [f64; 3], near: &[(u32, f64)], local: &[Local]) -> Option<Point3<f64>> {
        let mut sum_w = 0.0;
        let mut sum = [0.0; 3];
        for (&(i, d2), l) in near.iter().zip(local) {
            let ip = &self.hash.ips[i as usize];
            let Some(delta) = self.rest_offset(ip, l) else {
                continue;
            };
            let r = self.hash.radius[i as usize];
            let w = (1.0 - d2 / (r * r)).max(0.0).powi(2);
            sum_w += w;
            (0..3).for_each(|a| sum[a] += w * delta[a]);
        }
        (sum_w > 0.0).then(|| {
            Point3::new(
                p[0] + sum[0] / sum_w,
                p[1] + sum[1] / sum_w,
                p[2] + sum[2] / sum_w,
            )
        })
    }

    /// `X_k + q − x` for IP `ip`, i.e. `q − d − u_k`, or `None` when the IP rejects x.
    fn rest_offset(&self, ip: &WarpIp, l: &Local) -> Option<[f64; 3]> {
        let (d, q_lin) = (l.d, l.q?);
        let q = match self.options.kind {
            WarpKind::Quadratic => ip
                .quadratic(q_lin, d, self.tolerance, self.options.max_newton_iterations)
                .unwrap_or(q_lin),
            WarpKind::Nearest | WarpKind::Linear => q_lin,
        };
        let len = norm(q);
        if len.is_nan() || len > self.trust {
            return None;
        }
        Some(std::array::from_fn(|a| {
            (q[a] - d[a]) - ip.displacement[a] as f64
        }))
    }
}

/// One selected IP's offset `d = x − x_k` and the start of its local map (`None`: it explains
/// nothing).
#[derive(Clone, Copy, Debug, Default)]
struct Local {
    d: [f64; 3],
    q: Option<[f64; 3]>,
}
