//! Q-GMLS kernel placement: centres and support radii, adapted to the integration points.
//!
//! # Algorithm (DESIGN §4 "Kernels")
//! 1. **IP spacing** h_k: median distance from IP k to its [`SPACING_NEIGHBOURS`] nearest IPs.
//! 2. **Boundary IPs**: those whose neighbourhood (IPs within [`BOUNDARY_RADIUS`]·h_k) is
//!    lopsided (centroid offset above [`BOUNDARY_OFFSET`]·h_k), flat (smallest/largest
//!    eigenvalue of its second moment below [`BOUNDARY_FLATNESS`], e.g. a one-IP-thick sheet)
//!    or sparse (fewer than [`BOUNDARY_MIN_NEIGHBOURS`]). No grid spacing is assumed.
//! 3. **Local thickness** T: at a boundary IP, the length of the chord through the IP cloud
//!    along the surface direction (centroid offset, or the flat axis of a one-IP-thick sheet or
//!    rod), found by marching a ray both ways ([`RAY_STEP`], [`OCCUPANCY_RADIUS`]); every other
//!    IP takes the thickness of its nearest boundary IP. Chords are measured up to
//!    [`THICKNESS_PROBE`]·κ·H₀ (H₀ = (V/n)^⅓ the uniform kernel spacing); longer is "thick".
//!    Unlike an inscribed-ball measure, block edges and corners (diagonal chords) are not thin,
//!    and a thin part attached to a thick one stays thin up to the junction.
//! 4. **Spacing field** h(x) = min(H, max(T/κ, [`MIN_SPACING_IPS`]·h_ip)) (thick IPs: H), κ =
//!    [`KernelOptions::kernels_across_thickness`], so that thin parts get κ kernels across.
//!    Farthest-point sampling in the metric |x − y|/h(y) picks exactly `target_count` kernels
//!    among the IPs; the thick-part spacing H is iterated (H ← H·δ, δ the final normalised
//!    covering distance) until δ ≈ 1, i.e. thin parts are refined as far as the budget allows
//!    and everything is coarsened uniformly when it does not. H stays below
//!    [`THICKNESS_PROBE`]·H₀, the coarsest spacing a measured thin part can ask for.
//! 5. **Radii**: `radius_factor` × distance to the `radius_neighbour`-th nearest kernel, then
//!    each IP covered by fewer than `min_coverage` kernels enlarges its nearest non-covering
//!    kernels to (1 + [`COVERAGE_MARGIN`]) × their distance.
//!
//! Deterministic: no randomness, ties broken by index, parallel reductions are exact (max).

use crate::meshless::kernel_index::KernelIndex;
use crate::meshless::point_grid::PointGrid;
use crate::{Error, Result};
use nalgebra::Matrix3;
use pienerf_runtime::math::cell_grid::distance_squared;
use rayon::prelude::*;
use std::f64::consts::FRAC_1_SQRT_2;

/// Q-GMLS kernels. Positions and radii in metres.
#[derive(Clone, Debug, Default)]
pub struct Kernels {
    pub position: Vec<[f64; 3]>,
    pub radius: Vec<f64>,
}

impl Kernels {
    pub fn len(&self) -> usize {
        self.position.len()
    }
    pub fn is_empty(&self) -> bool {
        self.position.is_empty()
    }
    /// The spatial index of the kernels' supports (fails on invalid kernels, see
    /// [`KernelIndex::new`]).
    pub fn index(&self) -> Result<KernelIndex> {
        KernelIndex::new(&self.position, &self.radius)
    }
}

/// Settings of [`place_kernels`].
#[derive(Clone, Debug, PartialEq)]
pub struct KernelOptions {
    /// Number of kernels (default 400: the paper's scenes use 78–343; 400 × 30 DOFs keeps the
    /// sparse modal solve at seconds). Placed exactly, at most one per IP.
    pub target_count: usize,
    /// Minimum number of kernels covering every IP (default 8: one kernel already makes the
    /// quadratic moment matrix invertible, eight keep it well conditioned and the fields smooth).
    /// The coverage rule enlarges almost every support, so this sets the mean coverage (≈ 2.3×)
    /// and K's non-zeros (∝ coverage): 4 halves them at the same kernel count with the moment
    /// matrix as well conditioned, but every frequency comes out stiffer (Spot's worst mode
    /// +2.87% against +1.88% at 8, 6: +2.10%; BENCHMARKS §31), so 8 stays the default.
    pub min_coverage: usize,
    /// κ: kernels wanted across the local thickness of thin parts (default 2).
    pub kernels_across_thickness: f64,
    /// k of the k-th nearest kernel that sets a kernel's initial radius (default 6).
    pub radius_neighbour: usize,
    /// Initial radius = this × distance to the `radius_neighbour`-th nearest kernel
    /// (default 1.1). Coverage enforcement usually enlarges most radii further; measured median
    /// coverage 15 (plate) to 20 (Spot); at 0.7 every radius is set by `min_coverage`.
    pub radius_factor: f64,
}

impl Default for KernelOptions {
    fn default() -> Self {
        Self {
            target_count: 400,
            min_coverage: 8,
            kernels_across_thickness: 2.0,
            radius_neighbour: 6,
            radius_factor: 1.1,
        }
    }
}

/// What [`place_kernels_with_report`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct PlacementReport {
    /// Kernel spacing H in thick parts (farthest-point covering distance), metres.
    pub spacing: f64,
    /// Final normalised covering distance δ (1 when the budget matches the spacing field).
    pub normalised_cover: f64,
    /// Farthest-point passes run while iterating H.
    pub passes: usize,
    /// IPs classified as boundary.
    pub boundary_ips: usize,
    /// IPs where the thickness rule made the spacing smaller than H.
    pub thin_ips: usize,
    /// Kernels whose radius was enlarged to reach `min_coverage`.
    pub enlarged: usize,
    /// Fewest / median / most kernels covering an IP.
    pub coverage_min: usize,
    pub coverage_median: usize,
    pub coverage_max: usize,
}

/// Neighbours whose median distance defines the local IP spacing h_k.
pub const SPACING_NEIGHBOURS: usize = 6;
/// Neighbourhood radius, in units of h_k, of the boundary test (1.5 takes the 18 face and
/// edge neighbours of a regular grid, all at distance ≤ √2·h).
pub const BOUNDARY_RADIUS: f64 = 1.5;
/// An IP is on the boundary when its neighbours' centroid is off by more than this × h_k (a
/// regular grid's face IP: 5/13 ≈ 0.38; interior: 0).
pub const BOUNDARY_OFFSET: f64 = 0.2;
/// An IP is on the boundary when its neighbourhood is flatter than this eigenvalue ratio.
pub const BOUNDARY_FLATNESS: f64 = 0.2;
/// An IP with fewer neighbours than this is on the boundary.
pub const BOUNDARY_MIN_NEIGHBOURS: usize = 4;
/// Thickness measurement cap, in units of κ·H₀ (H₀ the uniform kernel spacing): parts thicker
/// than this are "thick" (spacing H), which is right while H < 2H₀.
pub const THICKNESS_PROBE: f64 = 2.0;
/// Step of the thickness ray march, in units of the local IP spacing.
pub const RAY_STEP: f64 = 0.5;
/// A ray sample is inside the shape when an IP lies within this × the local IP spacing (a
/// point inside a regular grid is at most √3/2 ≈ 0.87 spacings from an IP).
pub const OCCUPANCY_RADIUS: f64 = 0.9;
/// Smallest kernel spacing, in units of the local IP spacing h_k: with about one IP per kernel
/// across a thin part its stiffness is under-integrated (BENCHMARKS §21); sampling cuts the
/// cells of parts too thin for κ kernels at this floor ([`crate::sampling`]'s `refine_thin`).
pub const MIN_SPACING_IPS: f64 = 2.0;
/// Smallest kernel radius, in units of the IP spacing at the kernel's centre (so a support
/// always reaches the neighbouring IPs).
pub const MIN_RADIUS_SPACINGS: f64 = 1.5;
/// Most farthest-point passes while iterating the thick-part spacing H.
pub const MAX_SPACING_PASSES: usize = 8;
/// The H iteration stops when the normalised covering distance is within this of 1.
pub const SPACING_TOLERANCE: f64 = 0.02;
/// Radius enlargement for coverage: new radius = (1 + margin) × distance to the IP, so the
/// enlarged kernel's weight there is (1 − 1/1.15²)³ ≈ 0.012 rather than zero.
pub const COVERAGE_MARGIN: f64 = 0.15;
/// Cell edge of the IP neighbour grid in units of the mean IP spacing (ΣV/n)^⅓.
const GRID_CELL_SPACINGS: f64 = 2.0;
/// Elements per parallel task in the O(n) farthest-point update.
const FPS_CHUNK: usize = 4096;

/// Places Q-GMLS kernels on integration points (positions in metres, volumes in m³).
pub fn place_kernels(
    points: &[[f64; 3]],
    volumes: &[f64],
    opts: &KernelOptions,
) -> Result<Kernels> {
    place_kernels_with_report(points, volumes, opts).map(|(k, _)| k)
}

/// [`place_kernels`], also reporting spacing and coverage.
pub fn place_kernels_with_report(
    points: &[[f64; 3]],
    volumes: &[f64],
    opts: &KernelOptions,
) -> Result<(Kernels, PlacementReport)> {
    validate(points, volumes, opts)?;
    let n = points.len();
    let mean_spacing = (volumes.iter().sum::<f64>() / n as f64).cbrt();
    let grid = PointGrid::new(points, GRID_CELL_SPACINGS * mean_spacing);
    let spacing = ip_spacing(&grid, points, mean_spacing);
    let normals = boundary_normals(&grid, points, &spacing);
    let uniform = (volumes.iter().sum::<f64>() / opts.target_count as f64).cbrt();
    let cap = THICKNESS_PROBE * opts.kernels_across_thickness * uniform;
    let thickness = local_thickness(&grid, points, &normals, &spacing, mean_spacing, cap);
    let sampling = adaptive_sampling(points, volumes, &spacing, &thickness, opts, uniform);
    let position: Vec<[f64; 3]> = sampling.centres.iter().map(|&k| points[k]).collect();
    let floor: Vec<f64> = sampling
        .centres
        .iter()
        .map(|&k| MIN_RADIUS_SPACINGS * spacing[k])
        .collect();
    let mut radius = initial_radii(&position, &floor, opts);
    let enlarged = enforce_coverage(points, &position, &mut radius, opts.min_coverage);
    let kernels = Kernels { position, radius };
    let index = kernels.index()?;
    let mut coverage: Vec<usize> = points.par_iter().map(|&x| index.coverage(x)).collect();
    coverage.sort_unstable();
    let report = PlacementReport {
        spacing: sampling.spacing,
        normalised_cover: sampling.delta,
        passes: sampling.passes,
        boundary_ips: normals.iter().filter(|n| n.is_some()).count(),
        thin_ips: sampling.thin,
        enlarged,
        coverage_min: coverage[0],
        coverage_median: coverage[n / 2],
        coverage_max: coverage[n - 1],
    };
    Ok((kernels, report))
}

fn validate(points: &[[f64; 3]], volumes: &[f64], opts: &KernelOptions) -> Result<()> {
    let n = points.len();
    if n == 0 {
        return Err(Error::Invalid(
            "kernel placement: no integration points".into(),
        ));
    }
    if volumes.len() != n {
        return Err(Error::Invalid(format!(
            "kernel placement: {n} points but {} volumes",
            volumes.len()
        )));
    }
    if let Some(k) = points.iter().position(|p| !p.iter().all(|v| v.is_finite())) {
        return Err(Error::Invalid(format!(
            "kernel placement: point {k} has a non-finite position {:?}",
            points[k]
        )));
    }
    if let Some(k) = volumes.iter().position(|v| !(v.is_finite() && *v > 0.0)) {
        return Err(Error::Invalid(format!(
            "kernel placement: point {k} has volume {} (must be positive)",
            volumes[k]
        )));
    }
    if opts.target_count == 0 || opts.target_count > n {
        return Err(Error::Invalid(format!(
            "kernel placement: target count {} must lie in 1..={n} (the IP count)",
            opts.target_count
        )));
    }
    if opts.min_coverage == 0 || opts.min_coverage > opts.target_count {
        return Err(Error::Invalid(format!(
            "kernel placement: min coverage {} must lie in 1..={} (the kernel count)",
            opts.min_coverage, opts.target_count
        )));
    }
    if !(opts.kernels_across_thickness.is_finite() && opts.kernels_across_thickness > 0.0) {
        return Err(Error::Invalid(format!(
            "kernel placement: kernels across thickness {} must be positive",
            opts.kernels_across_thickness
        )));
    }
    if opts.radius_neighbour == 0 || !(opts.radius_factor.is_finite() && opts.radius_factor > 0.0) {
        return Err(Error::Invalid(format!(
            "kernel placement: radius neighbour {} and factor {} must be positive",
            opts.radius_neighbour, opts.radius_factor
        )));
    }
    Ok(())
}

/// Local thickness T of every IP (module doc, steps 1–3; units of `points`), `f64::INFINITY`
/// from `cap` on and where no IP is on the boundary. Volumes give the mean IP spacing only.
pub fn ip_thickness(points: &[[f64; 3]], volumes: &[f64], cap: f64) -> Vec<f64> {
    if points.is_empty() {
        return Vec::new();
    }
    let mean_spacing = (volumes.iter().sum::<f64>() / points.len() as f64).cbrt();
    let grid = PointGrid::new(points, GRID_CELL_SPACINGS * mean_spacing);
    let spacing = ip_spacing(&grid, points, mean_spacing);
    let normals = boundary_normals(&grid, points, &spacing);
    local_thickness(&grid, points, &normals, &spacing, mean_spacing, cap)
}

/// Local IP spacing: median distance to the [`SPACING_NEIGHBOURS`] nearest other IPs
/// (`fallback` where that is zero, e.g. for duplicated points).
fn ip_spacing(grid: &PointGrid, points: &[[f64; 3]], fallback: f64) -> Vec<f64> {
    points
        .par_iter()
        .enumerate()
        .map_init(Vec::new, |buf, (k, &x)| {
            grid.k_nearest(x, SPACING_NEIGHBOURS + 1, buf);
            let mut d: Vec<f64> = buf
                .iter()
                .filter(|&&(_, j)| j as usize != k)
                .map(|&(d2, _)| d2.sqrt())
                .collect();
            if d.is_empty() {
                return fallback;
            }
            d.sort_by(f64::total_cmp);
            let h = d[(d.len() - 1) / 2];
            if h > 0.0 { h } else { fallback }
        })
        .collect()
}

/// Boundary test (module doc, step 2): `Some(direction)` for a boundary IP, a unit vector
/// across the surface there (the neighbours' centroid offset, or the flat axis of the
/// neighbourhood where that offset is small), `None` for interior IPs.
fn boundary_normals(
    grid: &PointGrid,
    points: &[[f64; 3]],
    spacing: &[f64],
) -> Vec<Option<[f64; 3]>> {
    points
        .par_iter()
        .enumerate()
        .map(|(k, &x)| {
            let h = spacing[k];
            let mut count = 0usize;
            let mut sum = [0.0; 3];
            let mut moment = Matrix3::<f64>::zeros();
            grid.for_each_within(x, BOUNDARY_RADIUS * h, |j, _| {
                if j == k {
                    return;
                }
                let o = [0, 1, 2].map(|a| points[j][a] - x[a]);
                count += 1;
                for a in 0..3 {
                    sum[a] += o[a];
                    for b in 0..3 {
                        moment[(a, b)] += o[a] * o[b];
                    }
                }
            });
            let norm = (sum[0] * sum[0] + sum[1] * sum[1] + sum[2] * sum[2]).sqrt();
            if count > 0 && norm / count as f64 > BOUNDARY_OFFSET * h {
                return Some(sum.map(|v| v / norm));
            }
            let eig = moment.symmetric_eigen();
            let (lo, hi) = (eig.eigenvalues.imin(), eig.eigenvalues.imax());
            let ratio = eig.eigenvalues[lo] / eig.eigenvalues[hi];
            let flat = ratio.is_nan() || ratio < BOUNDARY_FLATNESS;
            if count < BOUNDARY_MIN_NEIGHBOURS || flat {
                let axis = eig.eigenvectors.column(lo);
                let n = axis.norm();
                return Some(if n > 0.0 {
                    [axis[0] / n, axis[1] / n, axis[2] / n]
                } else {
                    [0.0, 0.0, 1.0]
                });
            }
            None
        })
        .collect()
}

/// Thickness at a boundary IP: the chord through x along the surface direction n, or, if
/// shorter, along a pair of directions tilted by ±45° from n about a tangent axis when *both*
/// are short — so a plate's rim (n in the plate) sees the plate's thickness, while a face IP
/// near a block's edge (only the tilt toward the edge is short) does not look thin.
/// `f64::INFINITY` from `cap` on.
fn surface_thickness(grid: &PointGrid, x: [f64; 3], n: [f64; 3], h: f64, cap: f64) -> f64 {
    let (t1, t2) = tangents(n);
    let tilted = |t: [f64; 3], sign: f64| [0, 1, 2].map(|a| (n[a] + sign * t[a]) * FRAC_1_SQRT_2);
    let pair = |t: [f64; 3]| {
        chord(grid, x, tilted(t, 1.0), h, cap).max(chord(grid, x, tilted(t, -1.0), h, cap))
    };
    chord(grid, x, n, h, cap).min(pair(t1)).min(pair(t2))
}

/// Two unit vectors completing the unit vector n to an orthonormal frame.
fn tangents(n: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let least = (0..3)
        .min_by(|&a, &b| n[a].abs().total_cmp(&n[b].abs()))
        .unwrap_or(0);
    let mut e = [0.0; 3];
    e[least] = 1.0;
    let cross = |a: [f64; 3], b: [f64; 3]| {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    };
    let t1 = cross(n, e);
    let l = (t1[0] * t1[0] + t1[1] * t1[1] + t1[2] * t1[2]).sqrt();
    let t1 = t1.map(|v| v / l);
    (t1, cross(n, t1))
}

/// Length of the occupied stretch of the line through x along ±`dir`, marched in steps of
/// [`RAY_STEP`]·h until no IP lies within [`OCCUPANCY_RADIUS`]·h (each end thus stops about at
/// the surface); `f64::INFINITY` from `cap` on.
fn chord(grid: &PointGrid, x: [f64; 3], dir: [f64; 3], h: f64, cap: f64) -> f64 {
    let step = RAY_STEP * h;
    let mut total = 0.0;
    for sign in [1.0, -1.0] {
        let mut m = 1.0;
        while total + m * step < cap {
            let s = [0, 1, 2].map(|a| x[a] + sign * m * step * dir[a]);
            if !grid.any_within(s, OCCUPANCY_RADIUS * h) {
                break;
            }
            m += 1.0;
        }
        total += (m - 1.0) * step;
        if total + step >= cap {
            return f64::INFINITY;
        }
    }
    total
}

/// Local thickness of every IP (module doc, step 3): that of its nearest boundary IP;
/// `f64::INFINITY` for thick parts and when no IP is on the boundary.
fn local_thickness(
    grid: &PointGrid,
    points: &[[f64; 3]],
    normals: &[Option<[f64; 3]>],
    spacing: &[f64],
    mean_spacing: f64,
    cap: f64,
) -> Vec<f64> {
    let surface: Vec<usize> = (0..points.len())
        .filter(|&k| normals[k].is_some())
        .collect();
    if surface.is_empty() {
        return vec![f64::INFINITY; points.len()];
    }
    let at_surface: Vec<f64> = surface
        .par_iter()
        .map(|&k| {
            surface_thickness(
                grid,
                points[k],
                normals[k].unwrap_or_default(),
                spacing[k],
                cap,
            )
        })
        .collect();
    let surface_points: Vec<[f64; 3]> = surface.iter().map(|&k| points[k]).collect();
    let surface_grid = PointGrid::new(&surface_points, GRID_CELL_SPACINGS * mean_spacing);
    points
        .par_iter()
        .map_init(Vec::new, |buf, &x| {
            surface_grid.k_nearest(x, 1, buf);
            at_surface[buf[0].1 as usize]
        })
        .collect()
}

/// Chosen kernel centres (IP indices) and the spacing iteration's outcome.
struct Sampling {
    centres: Vec<usize>,
    spacing: f64,
    delta: f64,
    passes: usize,
    thin: usize,
}

/// Farthest-point sampling with the adaptive spacing field (module doc, step 4).
fn adaptive_sampling(
    points: &[[f64; 3]],
    volumes: &[f64],
    spacing: &[f64],
    thickness: &[f64],
    opts: &KernelOptions,
    uniform: f64,
) -> Sampling {
    let start = farthest_from_centroid(points, volumes);
    let kappa = opts.kernels_across_thickness;
    let thin_spacing: Vec<f64> = thickness
        .iter()
        .zip(spacing)
        .map(|(&t, &h)| (t / kappa).max(MIN_SPACING_IPS * h))
        .collect();
    let max_spacing = THICKNESS_PROBE * uniform;
    let mut h = uniform;
    let mut passes = 0;
    loop {
        let field: Vec<f64> = thin_spacing.iter().map(|&t| t.min(h)).collect();
        let (centres, delta) = farthest_points(points, &field, opts.target_count, start);
        passes += 1;
        let limited = thin_spacing.iter().any(|&t| t > h);
        let clamped = h >= max_spacing && delta > 1.0;
        let done = (delta - 1.0).abs() < SPACING_TOLERANCE || !limited || clamped || delta <= 0.0;
        if done || passes == MAX_SPACING_PASSES {
            let thin = thin_spacing.iter().filter(|&&t| t < h).count();
            return Sampling {
                centres,
                spacing: h * delta,
                delta,
                passes,
                thin,
            };
        }
        h = (h * delta).min(max_spacing);
    }
}

/// The IP farthest from the volume-weighted centroid (lowest index on ties).
fn farthest_from_centroid(points: &[[f64; 3]], volumes: &[f64]) -> usize {
    let total: f64 = volumes.iter().sum();
    let mut c = [0.0; 3];
    for (p, &v) in points.iter().zip(volumes) {
        for a in 0..3 {
            c[a] += p[a] * v / total;
        }
    }
    let mut best = (f64::NEG_INFINITY, 0);
    for (k, p) in points.iter().enumerate() {
        let d = distance_squared(*p, c);
        if d > best.0 {
            best = (d, k);
        }
    }
    best.1
}

/// Greedy farthest-point sampling of `count` IPs in the metric |x_k − y|/field_k, from `start`.
/// Returns the chosen indices and δ, the largest normalised distance of any IP to the chosen
/// set (the covering distance).
fn farthest_points(
    points: &[[f64; 3]],
    field: &[f64],
    count: usize,
    start: usize,
) -> (Vec<usize>, f64) {
    let inv: Vec<f64> = field.iter().map(|&h| 1.0 / (h * h)).collect();
    let mut dist = vec![f64::INFINITY; points.len()];
    let mut chosen = Vec::with_capacity(count);
    let mut next = start;
    loop {
        chosen.push(next);
        let c = points[next];
        let (far, k) = dist
            .par_chunks_mut(FPS_CHUNK)
            .enumerate()
            .map(|(ci, chunk)| {
                let mut best = (f64::NEG_INFINITY, usize::MAX);
                for (o, d) in chunk.iter_mut().enumerate() {
                    let k = ci * FPS_CHUNK + o;
                    *d = d.min(distance_squared(points[k], c) * inv[k]);
                    if *d > best.0 {
                        best = (*d, k);
                    }
                }
                best
            })
            .reduce(
                || (f64::NEG_INFINITY, usize::MAX),
                |a, b| {
                    if b.0 > a.0 || (b.0 == a.0 && b.1 < a.1) {
                        b
                    } else {
                        a
                    }
                },
            );
        if chosen.len() == count {
            return (chosen, far.max(0.0).sqrt());
        }
        next = k;
    }
}

/// Initial radii: `radius_factor` × distance to the `radius_neighbour`-th nearest other
/// kernel, at least `floor` (per kernel; the only bound for a lone kernel).
fn initial_radii(position: &[[f64; 3]], floor: &[f64], opts: &KernelOptions) -> Vec<f64> {
    let n = position.len();
    let k = opts.radius_neighbour.min(n - 1);
    position
        .par_iter()
        .enumerate()
        .map(|(i, &x)| {
            if k == 0 {
                return floor[i];
            }
            let mut d: Vec<f64> = (0..n)
                .filter(|&j| j != i)
                .map(|j| distance_squared(x, position[j]))
                .collect();
            d.select_nth_unstable_by(k - 1, f64::total_cmp);
            (opts.radius_factor * d[k - 1].sqrt()).max(floor[i])
        })
        .collect()
}

/// Enlarges radii so that every IP is covered (|x − x_i| < r_i) by at least `min_coverage`
/// kernels: an IP short of that grows its nearest non-covering kernels to (1 + margin) × their
/// distance. Returns how many kernels grew.
fn enforce_coverage(
    points: &[[f64; 3]],
    position: &[[f64; 3]],
    radius: &mut [f64],
    min_coverage: usize,
) -> usize {
    let n = position.len();
    let current: &[f64] = radius;
    let grown = points
        .par_chunks(FPS_CHUNK)
        .map(|chunk| {
            let mut grow = vec![0.0f64; n];
            let mut short: Vec<(f64, usize)> = Vec::with_capacity(n);
            for &x in chunk {
                short.clear();
                let mut covered = 0;
                for (i, &p) in position.iter().enumerate() {
                    let d2 = distance_squared(x, p);
                    if d2 < current[i] * current[i] {
                        covered += 1;
                    } else {
                        short.push((d2, i));
                    }
                }
                if covered >= min_coverage {
                    continue;
                }
                let need = min_coverage - covered;
                short.select_nth_unstable_by(need - 1, |a, b| {
                    a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))
                });
                for &(d2, i) in &short[..need] {
                    grow[i] = grow[i].max((1.0 + COVERAGE_MARGIN) * d2.sqrt());
                }
            }
            grow
        })
        .reduce(
            || vec![0.0; n],
            |mut a, b| {
                for (x, y) in a.iter_mut().zip(b) {
                    *x = x.max(y);
                }
                a
            },
        );
    let mut enlarged = 0;
    for (r, g) in radius.iter_mut().zip(grown) {
        if g > *r {
            *r = g;
            enlarged += 1;
        }
    }
    enlarged
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::meshless::point_grid::test_shapes::grid_in_boxes;

    fn options(target_count: usize) -> KernelOptions {
        KernelOptions {
            target_count,
            ..KernelOptions::default()
        }
    }

    fn coverage(kernels: &Kernels, points: &[[f64; 3]]) -> Vec<usize> {
        let index = kernels.index().unwrap();
        points.iter().map(|&x| index.coverage(x)).collect()
    }

    /// Distinct kernel heights (z), to the nearest 0.1 mm.
    fn heights(position: &[[f64; 3]]) -> Vec<i64> {
        let mut z: Vec<i64> = position
            .iter()
            .map(|p| (p[2] * 1e4).round() as i64)
            .collect();
        z.sort_unstable();
        z.dedup();
        z
    }

    #[test]
    fn hits_target_count_and_min_coverage_deterministically() {
        let shapes: [&[([f64; 3], [f64; 3])]; 2] = [
            &[([0.0; 3], [0.4, 0.3, 0.2])],
            &[([0.0; 3], [0.6, 0.1, 0.1]), ([0.0; 3], [0.1, 0.5, 0.1])],
        ];
        for boxes in shapes {
            let (points, volumes) = grid_in_boxes(boxes, 0.02);
            let opts = options(70);
            let (kernels, report) = place_kernels_with_report(&points, &volumes, &opts).unwrap();
            let n = kernels.len() as f64;
            assert!((n - 70.0).abs() <= 7.0, "{n} kernels");
            let cov = coverage(&kernels, &points);
            assert!(cov.iter().all(|&c| c >= opts.min_coverage), "{report:?}");
            assert_eq!(report.coverage_min, *cov.iter().min().unwrap());
            let again = place_kernels(&points, &volumes, &opts).unwrap();
            assert_eq!(again.position, kernels.position);
            assert_eq!(again.radius, kernels.radius);
        }
    }

    #[test]
    fn a_lower_minimum_coverage_shrinks_the_supports_and_still_holds() {
        let (points, volumes) = grid_in_boxes(&[([0.0; 3], [0.4, 0.3, 0.2])], 0.02);
        let dense = options(70);
        let sparse = KernelOptions {
            min_coverage: 4,
            radius_factor: 0.7,
            ..dense.clone()
        };
        let (a, _) = place_kernels_with_report(&points, &volumes, &dense).unwrap();
        let (b, report) = place_kernels_with_report(&points, &volumes, &sparse).unwrap();
        assert_eq!(
            a.position, b.position,
            "the centres do not depend on the radii"
        );
        let (ca, cb) = (coverage(&a, &points), coverage(&b, &points));
        assert!(cb.iter().all(|&c| c >= 4), "{report:?}");
        let total = |c: &[usize]| c.iter().sum::<usize>() as f64;
        assert!(
            total(&cb) < 0.75 * total(&ca),
            "{} vs {}",
            total(&cb),
            total(&ca)
        );
    }

    #[test]
    fn boundary_ips_of_a_grid_box_are_its_surface_cells() {
        let (points, volumes) = grid_in_boxes(&[([0.0; 3], [1.0, 0.8, 0.6])], 0.1);
        let mean = (volumes.iter().sum::<f64>() / points.len() as f64).cbrt();
        let grid = PointGrid::new(&points, GRID_CELL_SPACINGS * mean);
        let spacing = ip_spacing(&grid, &points, mean);
        assert!(spacing.iter().all(|&h| (h - 0.1).abs() < 1e-9));
        let boundary: Vec<bool> = boundary_normals(&grid, &points, &spacing)
            .iter()
            .map(Option::is_some)
            .collect();
        let on_surface = |p: &[f64; 3]| {
            p[0] < 0.1 || p[0] > 0.9 || p[1] < 0.1 || p[1] > 0.7 || p[2] < 0.1 || p[2] > 0.5
        };
        for (p, &b) in points.iter().zip(&boundary) {
            assert_eq!(b, on_surface(p), "at {p:?}");
        }
        let (sheet, _) = grid_in_boxes(&[([0.0; 3], [1.0, 1.0, 0.1])], 0.1);
        let grid = PointGrid::new(&sheet, 0.2);
        let spacing = ip_spacing(&grid, &sheet, 0.1);
        assert!(
            boundary_normals(&grid, &sheet, &spacing)
                .iter()
                .all(Option::is_some)
        );
    }

    #[test]
    fn thin_plate_gets_kernels_through_its_thickness() {
        let (points, volumes) = grid_in_boxes(&[([0.0; 3], [1.0, 1.0, 0.05])], 0.0125);
        let opts = options(400);
        let (kernels, report) = place_kernels_with_report(&points, &volumes, &opts).unwrap();
        assert!((kernels.len() as f64 - 400.0).abs() <= 40.0);
        let z = heights(&kernels.position);
        assert!(z.len() >= 2, "kernel heights {z:?}");
        assert!(
            coverage(&kernels, &points)
                .iter()
                .all(|&c| c >= opts.min_coverage)
        );
        assert_eq!(report.thin_ips, points.len(), "{report:?}");
    }

    #[test]
    fn thin_fin_is_refined_relative_to_the_block() {
        let block = ([0.0; 3], [0.4, 0.4, 0.4]);
        let fin = ([0.4, 0.0, 0.16], [0.8, 0.4, 0.24]);
        let (points, volumes) = grid_in_boxes(&[block, fin], 0.02);
        let (kernels, report) =
            place_kernels_with_report(&points, &volumes, &options(150)).unwrap();
        let in_fin: Vec<[f64; 3]> = kernels
            .position
            .iter()
            .filter(|p| p[0] > 0.4)
            .copied()
            .collect();
        let fin_density = in_fin.len() as f64 / (0.4 * 0.4 * 0.08);
        let block_density = (kernels.len() - in_fin.len()) as f64 / 0.4f64.powi(3);
        assert!(
            fin_density > 3.0 * block_density,
            "fin {fin_density}, block {block_density}, {report:?}"
        );
        assert!(
            heights(&in_fin).len() >= 2,
            "fin heights {:?}",
            heights(&in_fin)
        );
        assert!((report.normalised_cover - 1.0).abs() < 0.1, "{report:?}");
    }

    #[test]
    fn bad_input_is_an_error() {
        let (points, volumes) = grid_in_boxes(&[([0.0; 3], [0.2, 0.2, 0.2])], 0.05);
        type Case<'a> = (&'a [[f64; 3]], &'a [f64], KernelOptions);
        let cases: [Case; 5] = [
            (&[], &[], options(1)),
            (&points, &volumes[1..], options(4)),
            (&points, &volumes, options(points.len() + 1)),
            (&points, &vec![-1.0; points.len()], options(4)),
            (&[[f64::NAN, 0.0, 0.0]], &[1.0], options(1)),
        ];
        for (p, v, o) in cases {
            assert!(matches!(place_kernels(p, v, &o), Err(Error::Invalid(_))));
        }
        let too_few = KernelOptions {
            target_count: 4,
            min_coverage: 5,
            ..KernelOptions::default()
        };
        assert!(matches!(
            place_kernels(&points, &volumes, &too_few),
            Err(Error::Invalid(_))
        ));
    }
}
