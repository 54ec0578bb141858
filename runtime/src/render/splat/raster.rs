//! Tile binning, per-tile depth sort and front-to-back compositing (the conventions are in the
//! module documentation of [`super`]).

use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
use super::composite::row_avx2;
use super::composite::{Kernel, RowSplat, TilePixels, row_scalar};
use super::{Projected, TILE};
use crate::render::Image;

/// Per tile, its splats front to back: the splats of tile `ty·tiles_x + tx` are
/// `entries[offsets[t]..offsets[t + 1]]`, by view depth, ties by splat index. The visible
/// splats are sorted once by depth (a stable radix sort of the f32 depth bits: a positive
/// f32's bits order as the float), then cut into consecutive depth bands; in parallel, each
/// band counts its splats per tile, a prefix sum over (tile, band) gives each band its slots
/// in each tile's list, and each band fills them, so each tile's list comes out sorted and
/// the same whatever the number of bands.
#[derive(Clone, Debug, Default)]
pub struct TileLists {
    tiles_x: usize,
    tiles_y: usize,
    /// `[tiles + 1]`.
    offsets: Vec<u32>,
    entries: Vec<u32>,
    /// Per splat, `(depth bits, splat)` when visible, else `(u32::MAX, splat)`; then the
    /// visible ones alone, sorted by depth (scratch).
    order: Vec<(u32, u32)>,
    /// The radix sort's other buffer (scratch).
    swap: Vec<(u32, u32)>,
    /// Per splat, its inclusive tile ranges `[tx0, tx1, ty0, ty1]` when visible (scratch: the
    /// fill pass reads them in depth order, from a small table rather than the projections).
    ranges: Vec<[u16; 4]>,
    /// Band b's count in tile t at `b·tiles + t`, then its fill cursor there (scratch).
    band_cursor: Vec<u32>,
    /// The tiles by entry count, largest first (the order the shade pass takes them in, so
    /// that the last tasks are short).
    by_size: Vec<u32>,
}

/// Bits per radix-sort pass.
const RADIX_BITS: u32 = 8;
/// Splats per parallel task of the key pass.
const KEY_CHUNK: usize = 4096;
/// Depth bands per thread of the binning passes.
const BANDS_PER_THREAD: usize = 4;
/// Fewest splats per depth band.
const MIN_BAND: usize = 2048;

/// The tiles a projected splat overlaps, as inclusive tile ranges `[tx0, tx1, ty0, ty1]`.
fn tile_range(p: &Projected) -> [u16; 4] {
    [p.x0, p.x1, p.y0, p.y1].map(|v| (v / TILE as i32) as u16)
}

/// The image's tiles at most, so that a tile index fits [`TileLists::ranges`].
const MAX_TILES_PER_AXIS: usize = u16::MAX as usize;

/// A buffer that parallel tasks write at indices no two tasks share.
#[derive(Clone, Copy)]
struct Disjoint<T>(*mut T);

// SAFETY: tasks only write through the pointer at indices no other task touches, while the
// buffer it points into is borrowed mutably by the function that spawned them.
unsafe impl<T: Send> Send for Disjoint<T> {}
// SAFETY: as above.
unsafe impl<T: Send> Sync for Disjoint<T> {}

impl<T> Disjoint<T> {
    fn new(buffer: &mut [T]) -> Self {
        Disjoint(buffer.as_mut_ptr())
    }

    /// Writes `v` at index k.
    ///
    /// # Safety
    /// k lies inside the buffer, and no other task reads or writes index k meanwhile.
    #[inline(always)]
    unsafe fn write(self, k: usize, v: T) {
        // SAFETY: the caller's contract.
        unsafe { self.0.add(k).write(v) }
    }
}

impl TileLists {
    /// Lists the visible splats of `projected` in the tiles of a `width × height` image,
    /// front to back (reusing the buffers; the passes over splats run in parallel).
    pub fn build(&mut self, projected: &[Projected], width: usize, height: usize) {
        self.tiles_x = width.div_ceil(TILE);
        self.tiles_y = height.div_ceil(TILE);
        assert!(self.tiles_x.max(self.tiles_y) <= MAX_TILES_PER_AXIS);
        self.sorted_keys(projected);
        let bands = (rayon::current_num_threads() * BANDS_PER_THREAD)
            .min(self.order.len() / MIN_BAND)
            .max(1);
        let band_len = self.order.len().div_ceil(bands).max(1);
        self.count_per_band(band_len);
        let total = self.band_offsets();
        self.fill(band_len, total);
        self.sort_by_size();
    }

    /// The visible splats as `(depth bits, splat)` in `order`, sorted by depth, and their tile
    /// ranges in `ranges`.
    fn sorted_keys(&mut self, projected: &[Projected]) {
        self.order.resize(projected.len(), (0, 0));
        self.ranges.resize(projected.len(), [0; 4]);
        self.order
            .par_chunks_mut(KEY_CHUNK)
            .zip(self.ranges.par_chunks_mut(KEY_CHUNK))
            .zip(projected.par_chunks(KEY_CHUNK))
            .enumerate()
            .for_each(|(c, ((keys, ranges), ps))| {
                for (j, ((k, r), p)) in keys.iter_mut().zip(ranges).zip(ps).enumerate() {
                    let i = (c * KEY_CHUNK + j) as u32;
                    *k = if p.is_visible() {
                        *r = tile_range(p);
                        (p.depth.to_bits(), i)
                    } else {
                        (u32::MAX, i)
                    };
                }
            });
        self.order.retain(|k| k.0 != u32::MAX);
        radix_sort(&mut self.order, &mut self.swap);
    }

    /// Band b's count per tile, for bands of `band_len` consecutive sorted splats.
    fn count_per_band(&mut self, band_len: usize) {
        let tiles = self.tiles_x * self.tiles_y;
        let bands = self.order.len().div_ceil(band_len).max(1);
        self.band_cursor.clear();
        self.band_cursor.resize(bands * tiles, 0);
        let (tiles_x, ranges) = (self.tiles_x, &self.ranges);
        self.band_cursor
            .par_chunks_mut(tiles)
            .zip(self.order.par_chunks(band_len))
            .for_each(|(count, band)| {
                for &(_, i) in band {
                    let [tx0, tx1, ty0, ty1] = ranges[i as usize].map(usize::from);
                    for ty in ty0..=ty1 {
                        for c in &mut count[ty * tiles_x + tx0..=ty * tiles_x + tx1] {
                            *c += 1;
                        }
                    }
                }
            });
    }

    /// The tile offsets, and in place of each band's count per tile its first slot there
    /// (tile by tile, bands front to back); returns the number of entries.
    fn band_offsets(&mut self) -> u32 {
        let tiles = self.tiles_x * self.tiles_y;
        let bands = self.band_cursor.len() / tiles;
        self.offsets.clear();
        let mut total = 0u32;
        for t in 0..tiles {
            self.offsets.push(total);
            for b in 0..bands {
                let c = &mut self.band_cursor[b * tiles + t];
                (*c, total) = (total, total + *c);
            }
        }
        self.offsets.push(total);
        total
    }

    /// Every band writes its splats into its slots of each tile it overlaps, in depth order.
    fn fill(&mut self, band_len: usize, total: u32) {
        let tiles = self.tiles_x * self.tiles_y;
        self.entries.resize(total as usize, 0);
        let out = Disjoint::new(&mut self.entries);
        let (tiles_x, ranges) = (self.tiles_x, &self.ranges);
        self.band_cursor
            .par_chunks_mut(tiles)
            .zip(self.order.par_chunks(band_len))
            .for_each(|(cursor, band)| {
                for &(_, i) in band {
                    let [tx0, tx1, ty0, ty1] = ranges[i as usize].map(usize::from);
                    for ty in ty0..=ty1 {
                        for c in &mut cursor[ty * tiles_x + tx0..=ty * tiles_x + tx1] {
                            debug_assert!(*c < total);
                            // SAFETY: band b's slots in tile t are its count there from its
                            // first slot on (`band_offsets`): inside `entries`, and no other
                            // band's.
                            unsafe { out.write(*c as usize, i) };
                            *c += 1;
                        }
                    }
                }
            });
    }

    /// The tiles by entry count, largest first, ties by tile index.
    fn sort_by_size(&mut self) {
        let tiles = self.tiles_x * self.tiles_y;
        self.by_size.clear();
        self.by_size.extend(0..tiles as u32);
        let offsets = &self.offsets;
        let size = |t: u32| offsets[t as usize + 1] - offsets[t as usize];
        self.by_size
            .sort_unstable_by_key(|&t| (std::cmp::Reverse(size(t)), t));
    }

    /// Number of (tile, splat) entries.
    pub fn entries(&self) -> usize {
        self.entries.len()
    }

    /// The splats of tile t, front to back.
    fn tile(&self, t: usize) -> &[u32] {
        &self.entries[self.offsets[t] as usize..self.offsets[t + 1] as usize]
    }
}

/// Sorts `keys` by their first member, stably (least significant digit first, [`RADIX_BITS`]
/// per pass, passes whose digit is the same for every key skipped); `swap` is scratch.
fn radix_sort(keys: &mut Vec<(u32, u32)>, swap: &mut Vec<(u32, u32)>) {
    const BUCKETS: usize = 1 << RADIX_BITS;
    swap.resize(keys.len(), (0, 0));
    for pass in 0..u32::BITS.div_ceil(RADIX_BITS) {
        let shift = pass * RADIX_BITS;
        let digit = |k: &(u32, u32)| ((k.0 >> shift) as usize) & (BUCKETS - 1);
        let mut start = [0usize; BUCKETS];
        keys.iter().for_each(|k| start[digit(k)] += 1);
        if start.contains(&keys.len()) {
            continue;
        }
        let mut sum = 0;
        for s in start.iter_mut() {
            (*s, sum) = (sum, sum + *s);
        }
        for k in keys.iter() {
            let d = digit(k);
            swap[start[d]] = *k;
            start[d] += 1;
        }
        std::mem::swap(keys, swap);
    }
}

/// Composites every tile into `image` (resized to `width × height`), one tile per parallel
/// task, the tiles with the most entries first, and adds `T·background`.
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
    let kernel = Kernel::detect();
    let out = Disjoint::new(&mut image.rgb);
    tiles.by_size.par_iter().for_each(|&t| {
        let t = t as usize;
        let (tx, ty) = (t % tiles.tiles_x, t / tiles.tiles_x);
        let tile = Tile {
            px0: tx * TILE,
            py0: ty * TILE,
            width,
            height,
        };
        let mut px = TilePixels::default();
        composite_tile(kernel, projected, tiles.tile(t), &tile, &mut px);
        tile.write(&px, background, out);
    });
}

/// One tile of a `width × height` image, its first pixel at (px0, py0).
struct Tile {
    px0: usize,
    py0: usize,
    width: usize,
    height: usize,
}

impl Tile {
    /// Its size in pixels (TILE or fewer at the image's right and bottom edges).
    fn size(&self) -> (usize, usize) {
        (
            TILE.min(self.width - self.px0),
            TILE.min(self.height - self.py0),
        )
    }

    /// `C + T·background` into the tile's pixels of the row-major `[height][width][3]` image
    /// behind `image` (this tile's pixels alone).
    fn write(&self, px: &TilePixels, background: [f32; 3], image: Disjoint<f32>) {
        let (tw, th) = self.size();
        for ly in 0..th {
            for lx in 0..tw {
                let k = ly * TILE + lx;
                let o = ((self.py0 + ly) * self.width + self.px0 + lx) * 3;
                for (c, (rgb, bg)) in px.rgb.iter().zip(background).enumerate() {
                    // SAFETY: pixel (px0 + lx, py0 + ly) lies in the image and in no other
                    // tile.
                    unsafe { image.write(o + c, rgb[k] + px.trans[k] * bg) };
                }
            }
        }
    }
}

/// Composites `splats` (front to back) into the tile's pixels with the chosen row kernel.
fn composite_tile(
    kernel: Kernel,
    projected: &[Projected],
    splats: &[u32],
    tile: &Tile,
    px: &mut TilePixels,
) {
    match kernel {
        Kernel::Scalar => composite_with(projected, splats, tile, px, row_scalar),
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `Kernel::Avx2` is only detected on a CPU with AVX2 and FMA.
        Kernel::Avx2 => unsafe { composite_avx2(projected, splats, tile, px) },
    }
}

/// [`composite_with`] compiled for AVX2+FMA around [`row_avx2`] (inlined).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn composite_avx2(projected: &[Projected], splats: &[u32], tile: &Tile, px: &mut TilePixels) {
    composite_with(projected, splats, tile, px, |px, ly, lo, hi, s| {
        row_avx2(px, ly, lo, hi, s)
    });
}

/// The tile loop: per splat, per row of its box in the tile (skipped when all the box's pixels
/// of the row have stopped), the box's span of the row composited by `row` (which tests each
/// pixel against the ellipse).
#[inline(always)]
fn composite_with(
    projected: &[Projected],
    splats: &[u32],
    tile: &Tile,
    px: &mut TilePixels,
    mut row: impl FnMut(&mut TilePixels, usize, usize, usize, &RowSplat) -> u32,
) {
    let (px0, py0) = (tile.px0, tile.py0);
    let (tw, th) = tile.size();
    // Bit lx of `done[ly]`: that pixel has stopped (T < MIN_TRANSMITTANCE); a row span whose
    // pixels have all stopped is skipped with one test (occluded splats cost almost nothing).
    let mut done = [0u32; TILE];
    let full_row = (1u32 << tw) - 1;
    let mut rows_left = th;
    for (k, &i) in splats.iter().enumerate() {
        // The projections are read in depth order, i.e. at random: fetch ahead.
        if let Some(&ahead) = splats.get(k + PREFETCH_AHEAD) {
            prefetch(&projected[ahead as usize]);
        }
        let p = &projected[i as usize];
        let xa = (p.x0 as usize).max(px0) - px0;
        let xb = (p.x1 as usize).min(px0 + tw - 1) - px0;
        let ya = (p.y0 as usize).max(py0) - py0;
        let yb = (p.y1 as usize).min(py0 + th - 1) - py0;
        let [a, b, c] = p.conic;
        let span = span_bits(xa, xb);
        let s = RowSplat {
            dx0: (px0 as f32) + 0.5 - p.mean[0],
            a,
            by: 0.0,
            qy: 0.0,
            cut: p.cut,
            opacity: p.opacity,
            colour: p.colour,
        };
        let dy0 = py0 as f32 + 0.5 - p.mean[1];
        for (ly, row_done) in done.iter_mut().enumerate().take(yb + 1).skip(ya) {
            if *row_done & span == span {
                continue;
            }
            let dy = dy0 + ly as f32;
            let s = RowSplat {
                by: 2.0 * b * dy,
                qy: c * dy * dy,
                ..s
            };
            let was_full = *row_done == full_row;
            *row_done |= row(px, ly, xa, xb, &s) & full_row;
            if !was_full && *row_done == full_row {
                rows_left -= 1;
            }
        }
        if rows_left == 0 {
            break;
        }
    }
}

/// Tile entries fetched ahead of the one composited.
const PREFETCH_AHEAD: usize = 8;

/// Asks the CPU to bring `p`'s cache lines in (a hint; nothing where no instruction is known).
#[inline(always)]
fn prefetch(p: &Projected) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_MM_HINT_T0, _mm_prefetch};
        // SAFETY: a prefetch is a hint that never faults; `*p` is one cache line.
        unsafe { _mm_prefetch::<_MM_HINT_T0>((p as *const Projected).cast::<i8>()) };
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = p;
}

/// Bits lo..=hi set (hi < 32).
#[inline]
fn span_bits(lo: usize, hi: usize) -> u32 {
    (((1u64 << (hi + 1)) - 1) as u32) & !((1u32 << lo) - 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 20,000 pseudo-random splats (every 7th culled; depths on a coarse grid, so many tie) on a
    /// 300 × 200 image: every tile lists exactly the visible splats whose box overlaps it, by
    /// depth, ties by splat index (the radix sort is stable and the depth bands keep the order).
    #[test]
    fn tile_lists_hold_each_overlapping_splat_once_front_to_back() {
        let (w, h) = (300usize, 200usize);
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = move |n: u64| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % n) as i32
        };
        let projected: Vec<Projected> = (0..20_000)
            .map(|i| {
                if i % 7 == 0 {
                    return Projected {
                        x0: 1,
                        x1: 0,
                        ..Projected::default()
                    };
                }
                let (x0, y0) = (next(w as u64), next(h as u64));
                Projected {
                    x0,
                    x1: (x0 + next(48)).min(w as i32 - 1),
                    y0,
                    y1: (y0 + next(48)).min(h as i32 - 1),
                    depth: 0.5 + next(5000) as f32 * 1e-3,
                    ..Projected::default()
                }
            })
            .collect();
        let mut lists = TileLists::default();
        lists.build(&projected, w, h);
        let tiles_x = w.div_ceil(TILE);
        let mut total = 0;
        for t in 0..tiles_x * h.div_ceil(TILE) {
            let (tx, ty) = (t % tiles_x, t / tiles_x);
            let mut expected: Vec<u32> = (0..projected.len() as u32)
                .filter(|&i| {
                    let p = &projected[i as usize];
                    let [x0, x1, y0, y1] = tile_range(p).map(usize::from);
                    p.is_visible() && (x0..=x1).contains(&tx) && (y0..=y1).contains(&ty)
                })
                .collect();
            expected.sort_by(|&a, &b| {
                let depth = |i: u32| projected[i as usize].depth;
                depth(a).total_cmp(&depth(b)).then(a.cmp(&b))
            });
            assert_eq!(lists.tile(t), &expected[..], "tile {t}");
            total += expected.len();
        }
        assert_eq!(lists.entries(), total);
    }
}
