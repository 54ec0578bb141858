//! The viewer's framebuffer and what is drawn on it besides the object: the spring line
//! (Bresenham), point markers, shaded panels and text in the bundled font (`ab_glyph`).
//!
//! Pixels are `0x00RRGGBB` (minifb's layout), row-major from the top row.

use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};
use pienerf_runtime::render::Image;

/// The overlay font, compiled in (no system fonts needed).
const FONT: &[u8] = include_bytes!("../../../data/fonts/DejaVuSans.ttf");

/// A `width × height` image of `0x00RRGGBB` pixels.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Framebuffer {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u32>,
}

/// Packs RGB bytes into a pixel.
pub fn rgb(r: u8, g: u8, b: u8) -> u32 {
    (u32::from(r) << 16) | (u32::from(g) << 8) | u32::from(b)
}

fn channels(p: u32) -> [u8; 3] {
    [(p >> 16) as u8, (p >> 8) as u8, p as u8]
}

fn blend(dst: u32, src: u32, alpha: f32) -> u32 {
    let (d, s) = (channels(dst), channels(src));
    let mix = |a: u8, b: u8| (a as f32 + (b as f32 - a as f32) * alpha).round() as u8;
    rgb(mix(d[0], s[0]), mix(d[1], s[1]), mix(d[2], s[2]))
}

impl Framebuffer {
    pub fn new(width: usize, height: usize) -> Self {
        Framebuffer {
            width,
            height,
            pixels: vec![0; width * height],
        }
    }

    /// Fills the framebuffer with `image` scaled to it (nearest neighbour).
    pub fn blit_scaled(&mut self, image: &Image) {
        if image.width == 0 || image.height == 0 {
            return;
        }
        let bytes = image.to_rgb8();
        for j in 0..self.height {
            let sj = j * image.height / self.height;
            for i in 0..self.width {
                let si = i * image.width / self.width;
                let k = 3 * (sj * image.width + si);
                self.pixels[j * self.width + i] = rgb(bytes[k], bytes[k + 1], bytes[k + 2]);
            }
        }
    }

    /// The framebuffer as an RGB image (values in [0, 1]).
    pub fn to_image(&self) -> Image {
        let rgb = self
            .pixels
            .iter()
            .flat_map(|&p| channels(p).map(|c| c as f32 / 255.0))
            .collect();
        Image {
            width: self.width,
            height: self.height,
            rgb,
        }
    }

    /// Blends `colour` into pixel (x, y) with weight `alpha` (ignored outside).
    pub fn put(&mut self, x: i64, y: i64, colour: u32, alpha: f32) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let k = y as usize * self.width + x as usize;
        self.pixels[k] = blend(self.pixels[k], colour, alpha.clamp(0.0, 1.0));
    }

    /// A line from `a` to `b` (screen coordinates, pixels), `thickness` pixels wide (Bresenham
    /// on the pixel grid, each pixel widened to a square).
    pub fn line(&mut self, a: (f64, f64), b: (f64, f64), colour: u32, thickness: i64) {
        let limit = 4.0 * (self.width + self.height) as f64;
        let inside = |p: (f64, f64)| p.0.abs() < limit && p.1.abs() < limit;
        if !inside(a) || !inside(b) {
            return;
        }
        let (mut x0, mut y0) = (a.0.floor() as i64, a.1.floor() as i64);
        let (x1, y1) = (b.0.floor() as i64, b.1.floor() as i64);
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let mut err = dx + dy;
        let lo = -(thickness - 1) / 2;
        loop {
            for oy in lo..lo + thickness {
                for ox in lo..lo + thickness {
                    self.put(x0 + ox, y0 + oy, colour, 1.0);
                }
            }
            if x0 == x1 && y0 == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x0 += sx;
            }
            if e2 <= dx {
                err += dx;
                y0 += sy;
            }
        }
    }

    /// A filled disc of `radius` pixels centred at `c` (screen coordinates).
    pub fn disc(&mut self, c: (f64, f64), radius: f64, colour: u32) {
        let r = radius.ceil() as i64;
        let (cx, cy) = (c.0.floor() as i64, c.1.floor() as i64);
        for y in cy - r..=cy + r {
            for x in cx - r..=cx + r {
                let d = ((x - cx) as f64).hypot((y - cy) as f64);
                if d <= radius {
                    self.put(x, y, colour, 1.0);
                }
            }
        }
    }

    /// Darkens the rectangle `[x, x + w) × [y, y + h)` by blending black with `alpha`.
    pub fn shade(&mut self, x: i64, y: i64, w: i64, h: i64, alpha: f32) {
        for j in y..y + h {
            for i in x..x + w {
                self.put(i, j, 0, alpha);
            }
        }
    }
}

/// Text drawing in the bundled font.
pub struct TextRenderer {
    font: FontRef<'static>,
}

impl TextRenderer {
    pub fn new() -> Self {
        TextRenderer {
            font: FontRef::try_from_slice(FONT).expect("the bundled font is a valid TrueType file"),
        }
    }

    /// Height of a line of text at `size` pixels, pixels.
    pub fn line_height(&self, size: f32) -> f32 {
        self.font.as_scaled(PxScale::from(size)).height()
    }

    /// Width of `text` at `size` pixels, pixels.
    pub fn width(&self, text: &str, size: f32) -> f32 {
        let f = self.font.as_scaled(PxScale::from(size));
        text.chars().map(|c| f.h_advance(f.glyph_id(c))).sum()
    }

    /// Draws one line of `text` with its top-left corner at `(x, y)`, `size` pixels high.
    pub fn draw(&self, fb: &mut Framebuffer, x: f32, y: f32, text: &str, size: f32, colour: u32) {
        let scaled = self.font.as_scaled(PxScale::from(size));
        let mut caret = x;
        let baseline = y + scaled.ascent();
        for c in text.chars() {
            let id = scaled.glyph_id(c);
            let glyph = id.with_scale_and_position(size, point(caret, baseline));
            caret += scaled.h_advance(id);
            let Some(outline) = self.font.outline_glyph(glyph) else {
                continue;
            };
            let b = outline.px_bounds();
            outline.draw(|gx, gy, coverage| {
                let px = b.min.x as i64 + gx as i64;
                let py = b.min.y as i64 + gy as i64;
                fb.put(px, py, colour, coverage);
            });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_joins_its_end_pixels_and_stays_inside() {
        let mut fb = Framebuffer::new(20, 10);
        fb.line((1.5, 1.5), (17.5, 8.5), rgb(255, 0, 0), 1);
        assert_eq!(fb.pixels[20 + 1], rgb(255, 0, 0));
        assert_eq!(fb.pixels[8 * 20 + 17], rgb(255, 0, 0));
        let lit = fb.pixels.iter().filter(|&&p| p != 0).count();
        assert_eq!(lit, 17, "one pixel per column of the x-major line");
        fb.line((-5.0, -5.0), (30.0, 30.0), rgb(0, 255, 0), 3);
    }

    #[test]
    fn text_marks_pixels_inside_its_box() {
        let t = TextRenderer::new();
        let mut fb = Framebuffer::new(80, 20);
        t.draw(&mut fb, 2.0, 2.0, "fps 30", 12.0, rgb(255, 255, 255));
        let w = t.width("fps 30", 12.0).ceil() as usize + 2;
        let lit: Vec<usize> = (0..fb.pixels.len())
            .filter(|&k| fb.pixels[k] != 0)
            .collect();
        assert!(!lit.is_empty());
        assert!(lit.iter().all(|&k| k % 80 <= w + 1 && k / 80 < 18));
    }

    #[test]
    fn scaling_repeats_source_pixels() {
        let im = Image {
            width: 2,
            height: 1,
            rgb: vec![1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        };
        let mut fb = Framebuffer::new(4, 2);
        fb.blit_scaled(&im);
        let (red, blue) = (rgb(255, 0, 0), rgb(0, 0, 255));
        assert_eq!(fb.pixels, vec![red, red, blue, blue, red, red, blue, blue]);
        assert_eq!(fb.to_image().to_rgb8(), {
            let mut big = Image {
                width: 4,
                height: 2,
                rgb: Vec::new(),
            };
            for _ in 0..2 {
                big.rgb
                    .extend([1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
            }
            big.to_rgb8()
        });
    }
}
