//! Tile binning, per-tile depth sort and front-to-back compositing (the conventions are in the
//! module documentation of [`super`]).

use rayon::prelude::*;

use super::{CUTOFF_SIGMAS, MAX_ALPHA, MIN_ALPHA, MIN_TRANSMITTANCE, Projected, TILE};
use crate::render::Image;

/// Tiles sorted sequentially below this many per task.
const SORT_GRAIN: usize = 8;

/// Per tile, its splats sorted front to back: the entries of tile `ty·tiles_x + tx` are
/// `keys[offsets[t]..offsets[t + 1]]`, each `depth_bits << 32 | splat` (a positive f32's bits
/// order as the float, so sorting the keys sorts by depth, then by splat index).
#[derive(Clone, Debug, Default)]
pub struct TileLists {
    tiles_x: usize,
    tiles_y: usize,
    /// `[tiles + 1]`.
    offsets: Vec<u32>,
    keys: Vec<u64>,
    /// Fill cursor per tile (scratch).
    cursor: Vec<u32>,
}

/// The tiles a projected splat overlaps, as inclusive tile ranges.
fn tile_range(p: &Projected) -> (usize, usize, usize, usize) {
    let t = TILE as i32;
    (
        (p.x0 / t) as usize,
        (p.x1 / t) as usize,
        (p.y0 / t) as usize,
        (p.y1 / t) as usize,
    )
}

impl TileLists {
    /// Lists the visible splats of `projected` in the tiles of a `width × height` image and
    /// sorts each tile's list (reusing the buffers).
    pub fn build(&mut self, projected: &[Projected], width: usize, height: usize) {
        self.tiles_x = width.div_ceil(TILE);
        self.tiles_y = height.div_ceil(TILE);
        let tiles = self.tiles_x * self.tiles_y;
        self.cursor.clear();
        self.cursor.resize(tiles, 0);
        for p in projected.iter().filter(|p| p.is_visible()) {
            let (tx0, tx1, ty0, ty1) = tile_range(p);
            for ty in ty0..=ty1 {
                for c in &mut self.cursor[ty * self.tiles_x + tx0..=ty * self.tiles_x + tx1] {
                    *c += 1;
                }
            }
        }
        self.offsets.clear();
        self.offsets.push(0);
        let mut total = 0u32;
        for c in self.cursor.iter_mut() {
            let n = *c;
            *c = total;
            total += n;
            self.offsets.push(total);
        }
        self.keys.resize(total as usize, 0);
        for (i, p) in projected.iter().enumerate().filter(|(_, p)| p.is_visible()) {
            let key = (u64::from(p.depth.to_bits()) << 32) | i as u64;
            let (tx0, tx1, ty0, ty1) = tile_range(p);
            for ty in ty0..=ty1 {
                for c in &mut self.cursor[ty * self.tiles_x + tx0..=ty * self.tiles_x + tx1] {
                    self.keys[*c as usize] = key;
                    *c += 1;
                }
            }
        }
        sort_tiles(&mut self.keys, &self.offsets, 0);
    }

    /// Number of (tile, splat) entries.
    pub fn entries(&self) -> usize {
        self.keys.len()
    }

    /// The sorted keys of tile t.
    fn tile(&self, t: usize) -> &[u64] {
        &self.keys[self.offsets[t] as usize..self.offsets[t + 1] as usize]
    }
}

/// Sorts each tile's keys; `keys` holds the entries of the tiles `offsets[0]..offsets[n]`
/// (`offsets` is a window of the full table, `base` = its first entry's global index).
fn sort_tiles(keys: &mut [u64], offsets: &[u32], base: u32) {
    let tiles = offsets.len().saturating_sub(1);
    if tiles <= SORT_GRAIN {
        for w in offsets.windows(2) {
            keys[(w[0] - base) as usize..(w[1] - base) as usize].sort_unstable();
        }
        return;
    }
    let mid = tiles / 2;
    let split = offsets[mid];
    let (left, right) = keys.split_at_mut((split - base) as usize);
    rayon::join(
        || sort_tiles(left, &offsets[..=mid], base),
        || sort_tiles(right, &offsets[mid..], split),
    );
}

/// Composites every tile into `image` (resized to `width × height`), one row of tiles per
/// parallel task, and adds `T·background`.
pub fn shade(
    projected: &[Projected],
    tiles: &TileLists,
    background: [f32; 3],
    image: &mut Image,
    width: usize,
    height: usize,
) {
    image.width = width;
    image.height = height;
    image.rgb.resize(width * height * 3, 0.0);
    image
        .rgb
        .par_chunks_mut(width * TILE * 3)
        .enumerate()
        .for_each(|(ty, rows)| {
            for tx in 0..tiles.tiles_x {
                shade_tile(
                    projected,
                    tiles.tile(ty * tiles.tiles_x + tx),
                    tx,
                    ty,
                    width,
                    height,
                    background,
                    rows,
                );
            }
        });
}

/// One tile: `rows` is the image's band of tile row `ty` (`[TILE or fewer][width][3]`).
#[allow(clippy::too_many_arguments)]
fn shade_tile(
    projected: &[Projected],
    keys: &[u64],
    tx: usize,
    ty: usize,
    width: usize,
    height: usize,
    background: [f32; 3],
    rows: &mut [f32],
) {
    let (px0, py0) = (tx * TILE, ty * TILE);
    let (tw, th) = (TILE.min(width - px0), TILE.min(height - py0));
    let mut trans = [1.0f32; TILE * TILE];
    let mut rgb = [[0.0f32; 3]; TILE * TILE];
    // Bit lx of `done[ly]`: that pixel has stopped (T < MIN_TRANSMITTANCE); a row span whose
    // pixels have all stopped is skipped with one test (occluded splats cost almost nothing).
    let mut done = [0u32; TILE];
    let full_row = (1u32 << tw) - 1;
    let mut rows_left = th;
    let cut = CUTOFF_SIGMAS * CUTOFF_SIGMAS;
    for &key in keys {
        let p = &projected[(key & 0xffff_ffff) as usize];
        let xa = (p.x0 as usize).max(px0) - px0;
        let xb = (p.x1 as usize).min(px0 + tw - 1) - px0;
        let ya = (p.y0 as usize).max(py0) - py0;
        let yb = (p.y1 as usize).min(py0 + th - 1) - py0;
        let [a, b, c] = p.conic;
        let box_span = span_bits(xa, xb);
        let (inv_a, b_over_a) = (1.0 / a, b / a);
        let (disc_y, disc_0) = (b * b - a * c, a * cut);
        let centre_0 = p.mean[0] - 0.5 - px0 as f32;
        for (ly, row_done) in done.iter_mut().enumerate().take(yb + 1).skip(ya) {
            if *row_done & box_span == box_span {
                continue;
            }
            let dy = (py0 + ly) as f32 + 0.5 - p.mean[1];
            // The row's chord of the ellipse q ≤ cut, widened by a pixel against rounding;
            // the exact test below decides.
            let disc = disc_y * dy * dy + disc_0;
            if disc < 0.0 {
                continue;
            }
            let half = disc.sqrt() * inv_a;
            let centre = centre_0 - b_over_a * dy;
            // Truncation toward zero, widened by one pixel each side.
            let lo = (((centre - half) as isize) - 1).max(xa as isize) as usize;
            let hi = (((centre + half) as isize) + 1).min(xb as isize);
            if hi < lo as isize {
                continue;
            }
            let hi = hi as usize;
            let span = span_bits(lo, hi);
            if *row_done & span == span {
                continue;
            }
            let (qy, by) = (c * dy * dy, 2.0 * b * dy);
            for lx in lo..=hi {
                let k = ly * TILE + lx;
                let t = trans[k];
                if t < MIN_TRANSMITTANCE {
                    continue;
                }
                let dx = (px0 + lx) as f32 + 0.5 - p.mean[0];
                let q = (a * dx + by) * dx + qy;
                if q > cut {
                    continue;
                }
                let alpha = (p.opacity * exp_neg(-0.5 * q)).min(MAX_ALPHA);
                if alpha < MIN_ALPHA {
                    continue;
                }
                let w = t * alpha;
                for (acc, col) in rgb[k].iter_mut().zip(p.colour) {
                    *acc += w * col;
                }
                let next = t * (1.0 - alpha);
                trans[k] = next;
                if next < MIN_TRANSMITTANCE {
                    *row_done |= 1 << lx;
                    if *row_done == full_row {
                        rows_left -= 1;
                    }
                }
            }
        }
        if rows_left == 0 {
            break;
        }
    }
    for ly in 0..th {
        for lx in 0..tw {
            let k = ly * TILE + lx;
            let o = (ly * width + px0 + lx) * 3;
            for c in 0..3 {
                rows[o + c] = rgb[k][c] + trans[k] * background[c];
            }
        }
    }
}

/// Bits lo..=hi set (hi < 32).
#[inline]
fn span_bits(lo: usize, hi: usize) -> u32 {
    (((1u64 << (hi + 1)) - 1) as u32) & !((1u32 << lo) - 1)
}

/// `eˣ` for x in [−5, 0] (the footprint's range; any x ≤ 0 above −87) to a relative error of about 2e-7: x·log₂e is
/// split into an integer n and f ∈ [−½, ½], 2ᶠ by its degree-6 Taylor polynomial, 2ⁿ through
/// the exponent bits. Faster than the library `expf`, which dominates the compositing loop.
#[inline]
pub fn exp_neg(x: f32) -> f32 {
    let y = x * std::f32::consts::LOG2_E;
    // Round half away from zero for y ≤ 0 (a cast, not the library `roundf`).
    let n = (y - 0.5) as i32 as f32;
    let f = (y - n) * std::f32::consts::LN_2;
    let p = 1.0
        + f * (1.0
            + f * (0.5
                + f * (1.0 / 6.0 + f * (1.0 / 24.0 + f * (1.0 / 120.0 + f * (1.0 / 720.0))))));
    let scale = f32::from_bits((((n as i32) + 127).max(0) as u32) << 23);
    p * scale
}
