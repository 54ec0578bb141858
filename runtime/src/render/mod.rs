//! The reference renderer: emission-absorption volume rendering of any [`RadianceField`],
//! sampled in deformed (world) space and looked up at the rest point a [`RestMap`] gives.
//!
//! # Quadrature
//! Along the ray `o + t·d` (unit d, scene units) the samples sit at `t_i = (i + ½)·δ` for the
//! integers i whose sample falls inside the map's [`RestMap::bounds`]: a global lattice along
//! the ray, so two renders of the same camera with different maps sample the same points.
//! Each sample is a segment of length δ ([`RenderOptions::step`]) with
//! `α_i = 1 − exp(−s·σ(X_i)·δ)` (s = [`RenderOptions::density_scale`]) and colour `c(X_i)`,
//! composited front to back: `C = Σ T_i α_i c_i + T·background`, `T_{i+1} = T_i (1 − α_i)`.
//! A sample the map leaves unexplained (`None`) is empty. A map may name a second point
//! ([`RestMap::background_at`], a captured scene's static background): its density adds and
//! its colour mixes by density. The march stops early when
//! `T <` [`RenderOptions::min_transmittance`]. Colours are composited in the field's own
//! encoding (usually sRGB), as NeRF and 3DGS do.
//!
//! # Speed without changing the image
//! After an unexplained sample the renderer asks the map for an empty run
//! ([`RestMap::empty_run`]; the warp answers from its deformed-space occupancy blocks, cell
//! lists and IP balls) and steps over the lattice samples inside it, which the map would have
//! left unexplained anyway: the image is the same as marching every sample (tested). After a
//! probe that finds no run the next 1, 2, 4 or 8 unexplained samples are looked up without one
//! (back-off, reset by a run or an explained sample). [`OccupiedWarp`] also leaves unexplained
//! the samples whose rest point surely has zero density, before any Newton solve (tested: the
//! same image). Rays are traced in [`TILE`]² pixel tiles, one parallel task each, and a grid
//! answers σ and c from one trilinear stencil ([`RadianceField::density_then_rgb`]).
//!
//! Images are row-major from the top row, `rgb[(j·W + i)·3 + c]` in [0, 1].

pub mod background;
pub mod camera;
pub mod modes;
pub mod splat;

use nalgebra::{Point3, Vector3};
use rayon::prelude::*;

use crate::field::grid::GridOccupancy;
use crate::field::{Aabb, RadianceField};
use crate::render::camera::Camera;
use crate::warp::Warp;

/// Default step: the field's bounding-box diagonal divided by this.
pub const DEFAULT_STEPS_PER_DIAGONAL: f64 = 512.0;
/// Default early-termination threshold on the transmittance.
pub const DEFAULT_MIN_TRANSMITTANCE: f64 = 1e-4;
/// Default background colour (white, as the NeRF synthetic scenes).
pub const DEFAULT_BACKGROUND: [f64; 3] = [1.0, 1.0, 1.0];

/// Maps a deformed-space sample to the rest point where the field is looked up.
pub trait RestMap: Sync {
    /// The rest point of `x`, or `None` for empty space.
    fn to_rest(&self, x: &Point3<f64>) -> Option<Point3<f64>>;
    /// A box outside which every sample is empty.
    fn bounds(&self) -> Aabb;
    /// A distance s ≥ 0 such that every point `x + u·d`, `0 ≤ u < s`, is empty (`d` a unit
    /// vector), for empty-space skipping; 0 (the default) when the map cannot tell cheaply.
    fn empty_run(&self, x: &Point3<f64>, d: &Vector3<f64>) -> f64 {
        let _ = (x, d);
        0.0
    }
    /// A second point of the field seen at `x` besides [`RestMap::to_rest`]'s (a static
    /// background where a moving body passes): the renderer adds its density and mixes its
    /// colour by density. `None` (the default): none.
    fn background_at(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
        let _ = x;
        None
    }
}

/// The undeformed render: every point is its own rest point, inside `bounds`.
#[derive(Clone, Copy, Debug)]
pub struct Identity(pub Aabb);

impl RestMap for Identity {
    fn to_rest(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
        Some(*x)
    }
    fn bounds(&self) -> Aabb {
        self.0
    }
}

impl RestMap for Warp {
    fn to_rest(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
        self.warp(x)
    }
    fn bounds(&self) -> Aabb {
        Warp::bounds(self)
    }
    fn empty_run(&self, x: &Point3<f64>, d: &Vector3<f64>) -> f64 {
        Warp::empty_run(self, x, d)
    }
}

/// A warp that also leaves unexplained the samples whose rest point surely has zero density
/// ([`Warp::warp_occupied`] with the field's [`GridOccupancy`], from
/// [`RadianceField::occupancy`]): the same image as the warp alone (no sample it drops has
/// σ > 0), without the Newton solves and field lookups of the samples in the IPs' empty
/// margin around the surface. Without an occupancy it is the warp.
#[derive(Clone, Copy, Debug)]
pub struct OccupiedWarp<'a> {
    pub warp: &'a Warp,
    /// The occupancy of the field that is rendered.
    pub occupancy: Option<&'a GridOccupancy>,
}

impl RestMap for OccupiedWarp<'_> {
    fn to_rest(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
        match self.occupancy {
            Some(o) => self.warp.warp_occupied(x, o),
            None => self.warp.warp(x),
        }
    }
    fn bounds(&self) -> Aabb {
        self.warp.bounds()
    }
    fn empty_run(&self, x: &Point3<f64>, d: &Vector3<f64>) -> f64 {
        self.warp.empty_run(x, d)
    }
}

/// Every knob of the renderer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RenderOptions {
    /// Ray step δ, scene units.
    pub step: f64,
    /// RGB in [0, 1] behind the object.
    pub background: [f64; 3],
    /// Stop marching once the transmittance is below this.
    pub min_transmittance: f64,
    /// Multiplier of the field's density (1 for grids; see [`gaussian_density_scale`]).
    pub density_scale: f64,
}

impl RenderOptions {
    /// Defaults for a field with bounding box `bbox`: δ = diagonal / [`DEFAULT_STEPS_PER_DIAGONAL`].
    pub fn for_bounds(bbox: &Aabb) -> Self {
        RenderOptions {
            step: bbox.extent().norm() / DEFAULT_STEPS_PER_DIAGONAL,
            background: DEFAULT_BACKGROUND,
            min_transmittance: DEFAULT_MIN_TRANSMITTANCE,
            density_scale: 1.0,
        }
    }
}

/// The density multiplier that makes a 3DGS field render about as opaque as its splats: a ray
/// through a splat's centre along an axis of standard deviation s gathers optical depth
/// `o·√(2π)·s·scale`, so `scale = 1/(√(2π) s̃)` with s̃ the median over splats of their
/// **smallest** standard deviation (scene units) gives a typical splat at least an optical
/// depth equal to its opacity from every direction (splats are mostly flat; 3DGS
/// alpha-compositing gives each splat α = opacity from every direction).
pub fn gaussian_density_scale(splats: &[crate::field::gaussians::Splat]) -> f64 {
    let mut s: Vec<f64> = splats
        .iter()
        .map(|sp| {
            sp.log_scale
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min)
                .exp()
        })
        .collect();
    if s.is_empty() {
        return 1.0;
    }
    let mid = s.len() / 2;
    let median = *s.select_nth_unstable_by(mid, f64::total_cmp).1;
    1.0 / ((2.0 * std::f64::consts::PI).sqrt() * median)
}

/// An RGB image, row-major from the top row, values in [0, 1].
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    pub width: usize,
    pub height: usize,
    /// `[H][W][3]`.
    pub rgb: Vec<f32>,
}

impl Image {
    /// 8-bit RGB, rounded and clamped.
    pub fn to_rgb8(&self) -> Vec<u8> {
        self.rgb
            .iter()
            .map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect()
    }

    /// Mean squared error over all channels against an image of the same size.
    pub fn mse(&self, other: &Image) -> f64 {
        assert_eq!((self.width, self.height), (other.width, other.height));
        let sum: f64 = self
            .rgb
            .iter()
            .zip(&other.rgb)
            .map(|(a, b)| (*a as f64 - *b as f64).powi(2))
            .sum();
        sum / self.rgb.len().max(1) as f64
    }

    /// Images of equal height placed left to right.
    pub fn side_by_side(images: &[&Image]) -> Image {
        let height = images.first().map_or(0, |i| i.height);
        let width = images.iter().map(|i| i.width).sum();
        let mut rgb = Vec::with_capacity(width * height * 3);
        for j in 0..height {
            for im in images {
                rgb.extend_from_slice(&im.rgb[j * im.width * 3..(j + 1) * im.width * 3]);
            }
        }
        Image { width, height, rgb }
    }
}

/// PSNR in dB of a mean squared error on [0, 1] values (infinite for 0).
pub fn psnr(mse: f64) -> f64 {
    -10.0 * mse.log10()
}

/// Counts and time of one render.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RenderStats {
    /// Samples inside the map's bounds that were looked up (each one [`RestMap::to_rest`] call).
    pub samples: usize,
    /// Samples the map explained.
    pub explained: usize,
    /// Explained samples of non-zero density (those that are composited).
    pub dense: usize,
    /// Lattice samples inside the bounds skipped as empty ([`RestMap::empty_run`]).
    pub skipped: usize,
    /// Wall-clock seconds of the render (the march: every ray, sampled and shaded).
    pub seconds: f64,
}

impl RenderStats {
    fn add(&mut self, other: &RenderStats) {
        self.samples += other.samples;
        self.explained += other.explained;
        self.dense += other.dense;
        self.skipped += other.skipped;
    }
}

/// Edge of the square pixel tiles that are the renderer's parallel tasks (rays of a tile stay
/// close in space, so their cell lists and field voxels stay in cache).
pub const TILE: usize = 8;

/// Most unexplained lookups between two empty-run probes of a ray after probes that found no
/// run (see [`march`]).
const MAX_PROBE_BACKOFF: u32 = 8;

/// Renders `field` through `map` from `camera` (parallel over [`TILE`]² pixel tiles).
pub fn render(
    field: &dyn RadianceField,
    map: &dyn RestMap,
    camera: &Camera,
    opts: &RenderOptions,
) -> (Image, RenderStats) {
    let start = std::time::Instant::now();
    let (w, h) = (camera.width, camera.height);
    let bounds = map.bounds();
    let (tiles_x, tiles_y) = (w.div_ceil(TILE), h.div_ceil(TILE));
    let tiles: Vec<(Vec<[f32; 3]>, RenderStats)> = (0..tiles_x * tiles_y)
        .into_par_iter()
        .map(|t| {
            let (i0, j0) = ((t % tiles_x) * TILE, (t / tiles_x) * TILE);
            let mut px = Vec::with_capacity(TILE * TILE);
            let mut stats = RenderStats::default();
            for j in j0..(j0 + TILE).min(h) {
                for i in i0..(i0 + TILE).min(w) {
                    let (o, d) = camera.ray(i, j);
                    let c = march(field, map, &bounds, o, d, opts, &mut stats);
                    px.push(c.map(|v| v as f32));
                }
            }
            (px, stats)
        })
        .collect();
    let mut stats = RenderStats::default();
    let mut rgb = vec![0.0f32; w * h * 3];
    for (t, (px, s)) in tiles.iter().enumerate() {
        let (i0, j0) = ((t % tiles_x) * TILE, (t / tiles_x) * TILE);
        let tw = (i0 + TILE).min(w) - i0;
        for (n, c) in px.iter().enumerate() {
            let (i, j) = (i0 + n % tw, j0 + n / tw);
            rgb[(j * w + i) * 3..(j * w + i) * 3 + 3].copy_from_slice(c);
        }
        stats.add(s);
    }
    stats.seconds = start.elapsed().as_secs_f64();
    (
        Image {
            width: w,
            height: h,
            rgb,
        },
        stats,
    )
}

/// Colour of one ray (see the module documentation). Runs of samples that the map reports
/// empty ([`RestMap::empty_run`]) are stepped over; the others are composited in order.
fn march(
    field: &dyn RadianceField,
    map: &dyn RestMap,
    bounds: &Aabb,
    o: Point3<f64>,
    d: Vector3<f64>,
    opts: &RenderOptions,
    stats: &mut RenderStats,
) -> [f64; 3] {
    let mut colour = [0.0; 3];
    let mut t_rem = 1.0;
    if let Some((t0, t1)) = slab(bounds, &o, &d) {
        let first = (t0 / opts.step - 0.5).ceil().max(0.0) as u64;
        let last = (t1 / opts.step - 0.5).floor();
        let mut i = first;
        // Only after an unexplained sample can an empty run begin. A probe that finds none
        // (the sample is inside an IP's ball, e.g. in the empty margin around the surface)
        // lets the next `backoff` unexplained samples be looked up without a probe, `backoff`
        // doubling up to MAX_PROBE_BACKOFF; a run found or an explained sample resets it.
        let (mut probe, mut wait, mut backoff) = (true, 0u32, 1u32);
        loop {
            let t = (i as f64 + 0.5) * opts.step;
            if t > t1 || t_rem < opts.min_transmittance {
                break;
            }
            let x = o + t * d;
            if probe && wait > 0 {
                wait -= 1;
            } else if probe {
                let run = map.empty_run(&x, &d);
                if run > 0.0 {
                    // The first lattice sample at or beyond t + run.
                    let next = ((t + run) / opts.step - 0.5)
                        .ceil()
                        .min(last + 1.0)
                        .max(i as f64 + 1.0);
                    stats.skipped += (next as u64 - i) as usize;
                    i = next as u64;
                    backoff = 1;
                    continue;
                }
                wait = backoff;
                backoff = (2 * backoff).min(MAX_PROBE_BACKOFF);
            }
            i += 1;
            stats.samples += 1;
            let rest = map.to_rest(&x);
            let also = map.background_at(&x);
            probe = rest.is_none() && also.is_none();
            if !probe {
                (wait, backoff) = (0, 1);
            }
            let Some((sigma, c)) = sample(field, rest, also) else {
                continue;
            };
            stats.explained += 1;
            let sigma = sigma * opts.density_scale;
            if sigma <= 0.0 {
                continue;
            }
            stats.dense += 1;
            let alpha = 1.0 - (-sigma * opts.step).exp();
            let c = c.unwrap_or_else(|| field.rgb(&rest.or(also).expect("a point")));
            let weight = t_rem * alpha;
            (0..3).for_each(|k| colour[k] += weight * c[k]);
            t_rem *= 1.0 - alpha;
        }
    }
    std::array::from_fn(|k| colour[k] + t_rem * opts.background[k])
}

/// σ and (when σ > 0, or when the field gives it) the colour of a sample looked up at `rest`
/// and at `also` (a static background): with both, densities add and colours mix by density.
/// `None` when neither is given.
fn sample(
    field: &dyn RadianceField,
    rest: Option<Point3<f64>>,
    also: Option<Point3<f64>>,
) -> Option<(f64, Option<[f64; 3]>)> {
    match (rest, also) {
        (None, None) => None,
        (Some(p), None) | (None, Some(p)) => Some(field.density_then_rgb(&p)),
        (Some(a), Some(b)) => {
            let (sa, ca) = field.density_then_rgb(&a);
            let (sb, cb) = field.density_then_rgb(&b);
            let sigma = sa + sb;
            if sigma <= 0.0 {
                return Some((0.0, None));
            }
            let ca = if sa > 0.0 {
                ca.unwrap_or_else(|| field.rgb(&a))
            } else {
                [0.0; 3]
            };
            let cb = if sb > 0.0 {
                cb.unwrap_or_else(|| field.rgb(&b))
            } else {
                [0.0; 3]
            };
            Some((
                sigma,
                Some(std::array::from_fn(|k| (sa * ca[k] + sb * cb[k]) / sigma)),
            ))
        }
    }
}

/// Entry and exit distances of the ray in the box, if it meets it in front of the origin.
fn slab(b: &Aabb, o: &Point3<f64>, d: &Vector3<f64>) -> Option<(f64, f64)> {
    let mut t0: f64 = 0.0;
    let mut t1 = f64::INFINITY;
    for a in 0..3 {
        let inv = 1.0 / d[a];
        let (mut near, mut far) = ((b.min[a] - o[a]) * inv, (b.max[a] - o[a]) * inv);
        if near > far {
            std::mem::swap(&mut near, &mut far);
        }
        if near.is_nan() || far.is_nan() {
            // d[a] = 0 and o on a face: treat as inside along this axis if within the slab.
            if o[a] < b.min[a] || o[a] > b.max[a] {
                return None;
            }
            continue;
        }
        t0 = t0.max(near);
        t1 = t1.min(far);
    }
    (t0 <= t1).then_some((t0, t1))
}

/// PNG and GIF output (atomic: temporary sibling, then rename).
#[cfg(feature = "image")]
pub mod output {
    use std::path::Path;

    use super::Image;
    use crate::error::{Error, Result};
    use crate::io::atomic;

    /// Delay between GIF frames, hundredths of a second (25 fps).
    pub const GIF_FRAME_DELAY_CS: u16 = 4;
    /// NeuQuant sampling factor for GIF palettes (1 best … 30 fastest; 10 is the usual default).
    pub const GIF_QUANTIZER_SPEED: i32 = 10;

    /// Encodes an 8-bit RGB PNG in memory.
    pub fn encode_png(image: &Image) -> std::result::Result<Vec<u8>, String> {
        let mut bytes = Vec::new();
        {
            let mut enc = png::Encoder::new(&mut bytes, image.width as u32, image.height as u32);
            enc.set_color(png::ColorType::Rgb);
            enc.set_depth(png::BitDepth::Eight);
            let mut w = enc.write_header().map_err(|e| e.to_string())?;
            w.write_image_data(&image.to_rgb8())
                .map_err(|e| e.to_string())?;
        }
        Ok(bytes)
    }

    /// Writes `image` as a PNG at `path`.
    pub fn write_png(path: &Path, image: &Image) -> Result<()> {
        let bytes =
            encode_png(image).map_err(|r| Error::Other(format!("{}: PNG: {r}", path.display())))?;
        atomic::write_bytes(path, &bytes).map_err(|e| Error::io(path, e))
    }

    /// Writes `frames` (all of one size) as a looping animated GIF at `path`.
    pub fn write_gif(path: &Path, frames: &[Image]) -> Result<()> {
        let fail = |r: String| Error::Other(format!("{}: GIF: {r}", path.display()));
        let first = frames.first().ok_or_else(|| fail("no frames".into()))?;
        let (w, h) = (first.width as u16, first.height as u16);
        if first.width > u16::MAX as usize || first.height > u16::MAX as usize {
            return Err(fail("frames larger than 65535 pixels".into()));
        }
        let mut bytes = Vec::new();
        {
            let mut enc =
                gif::Encoder::new(&mut bytes, w, h, &[]).map_err(|e| fail(e.to_string()))?;
            enc.set_repeat(gif::Repeat::Infinite)
                .map_err(|e| fail(e.to_string()))?;
            for im in frames {
                if (im.width, im.height) != (first.width, first.height) {
                    return Err(fail("frames differ in size".into()));
                }
                let mut frame =
                    gif::Frame::from_rgb_speed(w, h, &im.to_rgb8(), GIF_QUANTIZER_SPEED);
                frame.delay = GIF_FRAME_DELAY_CS;
                enc.write_frame(&frame).map_err(|e| fail(e.to_string()))?;
            }
        }
        atomic::write_bytes(path, &bytes).map_err(|e| Error::io(path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::RadianceGrid;
    use crate::render::camera::{Camera, orbit};
    use crate::warp::deformer::DeformedIp;
    use crate::warp::{Warp, WarpKind, WarpOptions};

    /// A 24³ grid holding a ball of radius 0.6 (σ = 200) with a colour gradient.
    fn ball_grid() -> RadianceGrid {
        let n = 24;
        let b = Aabb::new(Point3::new(-1.0, -1.0, -1.0), Point3::new(1.0, 1.0, 1.0));
        let mut g =
            RadianceGrid::new([n; 3], b, vec![0.0; n * n * n], vec![0.0; 3 * n * n * n]).unwrap();
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let p = g.cell_center(x, y, z);
                    let i = g.index(x, y, z);
                    g.density[i] = if p.coords.norm() < 0.6 { 200.0 } else { 0.0 };
                    g.rgb[3 * i] = (0.5 + 0.5 * p.x) as f32;
                    g.rgb[3 * i + 1] = (0.5 + 0.5 * p.y) as f32;
                    g.rgb[3 * i + 2] = 0.3;
                }
            }
        }
        g
    }

    fn camera(n: usize) -> Camera {
        let b = Aabb::new(Point3::new(-1.0, -1.0, -1.0), Point3::new(1.0, 1.0, 1.0));
        orbit(&b, 1, n, n)[0]
    }

    #[test]
    fn ball_renders_opaque_centre_and_background_corners() {
        let g = ball_grid();
        let opts = RenderOptions::for_bounds(&g.bbox);
        let cam = camera(32);
        let (img, stats) = render(&g, &Identity(g.bbox), &cam, &opts);
        assert!(stats.samples > 0 && stats.explained == stats.samples);
        let px = |i: usize, j: usize| &img.rgb[(j * 32 + i) * 3..(j * 32 + i) * 3 + 3];
        // Corners see only the background.
        assert_eq!(px(0, 0), &[1.0, 1.0, 1.0]);
        // The centre sees the ball's surface colour (blue channel 0.3), fully opaque.
        assert!((px(16, 16)[2] - 0.3).abs() < 0.02, "{:?}", px(16, 16));
    }

    #[test]
    fn at_rest_every_warp_reproduces_the_unwarped_render() {
        let g = ball_grid();
        let h = 0.1;
        let mut ips = Vec::new();
        let eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        for i in -8..=8 {
            for j in -8..=8 {
                for k in -8..=8 {
                    let p = [i as f64 * h, j as f64 * h, k as f64 * h];
                    if p.iter().map(|v| v * v).sum::<f64>() <= 0.7 * 0.7 {
                        ips.push(DeformedIp::new(p, p, &eye, &[[[0.0; 3]; 3]; 3]));
                    }
                }
            }
        }
        let opts = RenderOptions::for_bounds(&g.bbox);
        let cam = camera(24);
        let (plain, _) = render(&g, &Identity(g.bbox), &cam, &opts);
        for kind in WarpKind::ALL {
            let warp = Warp::new(&ips, h, WarpOptions::with_kind(kind)).unwrap();
            let (warped, stats) = render(&g, &warp, &cam, &opts);
            assert!(stats.explained < stats.samples, "far samples are empty");
            let worst = plain
                .rgb
                .iter()
                .zip(&warped.rgb)
                .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
            assert!(worst <= 1e-6, "{kind:?}: {worst}");
        }
    }

    #[test]
    fn mse_psnr_and_side_by_side() {
        let a = Image {
            width: 2,
            height: 1,
            rgb: vec![0.0; 6],
        };
        let mut b = a.clone();
        b.rgb[0] = 0.6;
        assert!((a.mse(&b) - 0.06).abs() < 1e-6);
        assert!((psnr(0.01) - 20.0).abs() < 1e-12);
        let s = Image::side_by_side(&[&a, &b]);
        assert_eq!((s.width, s.height), (4, 1));
        assert_eq!(s.rgb[6], 0.6);
    }

    #[test]
    fn rays_missing_the_box_see_the_background() {
        let b = Aabb::new(Point3::new(-1.0, -1.0, -1.0), Point3::new(1.0, 1.0, 1.0));
        assert!(
            slab(
                &b,
                &Point3::new(0.0, 5.0, 0.0),
                &Vector3::new(0.0, 1.0, 0.0)
            )
            .is_none()
        );
        let (t0, t1) = slab(
            &b,
            &Point3::new(0.0, 0.0, 5.0),
            &Vector3::new(0.0, 0.0, -1.0),
        )
        .unwrap();
        assert!((t0 - 4.0).abs() < 1e-12 && (t1 - 6.0).abs() < 1e-12);
    }
}
