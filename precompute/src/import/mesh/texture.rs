//! Diffuse textures: PNG images sampled bilinearly at a mesh's texture coordinates.

use std::fs::File;
use std::io::BufReader;
use std::path::Path;

use super::check_file;
use crate::error::{Error, Result};

/// An RGB texture image, rows top to bottom: `rgb[(row·width + col)·3 + c]`, values in [0, 1]
/// exactly as stored in the image file (usually sRGB-encoded, see the module docs).
#[derive(Clone, Debug, Default)]
pub struct Texture {
    pub width: usize,
    pub height: usize,
    pub rgb: Vec<f32>,
}

impl Texture {
    /// Reads a PNG image: 1, 2, 4, 8 or 16 bits per channel; grey, grey + alpha, RGB, RGBA or
    /// palette. Alpha is dropped; grey is replicated to three channels; values are divided by
    /// the largest code (255 or 65535).
    pub fn read_png(path: &Path) -> Result<Texture> {
        let file = File::open(path).map_err(|e| Error::io(path, e))?;
        let mut decoder = png::Decoder::new(BufReader::new(file));
        decoder.set_transformations(png::Transformations::EXPAND);
        let bad = |e: png::DecodingError| Error::input(path, format!("PNG decoding failed: {e}"));
        let mut reader = decoder.read_info().map_err(bad)?;
        let mut buf = vec![0u8; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).map_err(bad)?;
        let channels = match info.color_type {
            png::ColorType::Grayscale => 1,
            png::ColorType::GrayscaleAlpha => 2,
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            png::ColorType::Indexed => {
                return Err(Error::input(path, "PNG palette was not expanded"));
            }
        };
        let samples = decode_samples(&buf[..info.buffer_size()], info.bit_depth);
        let (width, height) = (info.width as usize, info.height as usize);
        if width == 0 || height == 0 || samples.len() < width * height * channels {
            return Err(Error::input(path, "PNG image is empty or truncated"));
        }
        let mut rgb = Vec::with_capacity(width * height * 3);
        for px in samples.chunks_exact(channels).take(width * height) {
            let c = if channels < 3 {
                [px[0]; 3]
            } else {
                [px[0], px[1], px[2]]
            };
            rgb.extend_from_slice(&c);
        }
        Ok(Texture { width, height, rgb })
    }

    /// The colour of texel (`row`, `col`), row 0 at the top of the image.
    pub fn texel(&self, row: usize, col: usize) -> [f32; 3] {
        let i = (row * self.width + col) * 3;
        [self.rgb[i], self.rgb[i + 1], self.rgb[i + 2]]
    }

    /// Bilinearly filtered colour at texture coordinates (u, v), v up (OBJ convention: v = 0 is
    /// the bottom row of the image, v = 1 the top).
    ///
    /// Texel (row, col) has its centre at u = (col + ½)/width, v = 1 − (row + ½)/height.
    /// Coordinates outside [0, 1] repeat (only their fractional part is used); the filter clamps
    /// at the image border, so colours never bleed from one edge of the image to the other.
    /// Non-finite coordinates sample (0, 0).
    pub fn sample_bilinear(&self, u: f32, v: f32) -> [f32; 3] {
        let x = repeat_unit(u) * self.width as f32 - 0.5;
        let y = (1.0 - repeat_unit(v)) * self.height as f32 - 0.5;
        let (c0, c1, fx) = filter_taps(x, self.width);
        let (r0, r1, fy) = filter_taps(y, self.height);
        let (a, b) = (self.texel(r0, c0), self.texel(r0, c1));
        let (c, d) = (self.texel(r1, c0), self.texel(r1, c1));
        std::array::from_fn(|k| {
            let top = a[k] + (b[k] - a[k]) * fx;
            let bottom = c[k] + (d[k] - c[k]) * fx;
            top + (bottom - top) * fy
        })
    }
}

/// Samples of a decoded PNG buffer as [0, 1] values (16-bit samples are big-endian).
fn decode_samples(bytes: &[u8], depth: png::BitDepth) -> Vec<f32> {
    match depth {
        png::BitDepth::Sixteen => bytes
            .chunks_exact(2)
            .map(|b| f32::from(u16::from_be_bytes([b[0], b[1]])) / 65535.0)
            .collect(),
        _ => bytes.iter().map(|&b| f32::from(b) / 255.0).collect(),
    }
}

/// Maps a texture coordinate into [0, 1]: values already there are kept (so 1 stays 1), others
/// are replaced by their fractional part; NaN/∞ become 0.
fn repeat_unit(t: f32) -> f32 {
    if !t.is_finite() {
        0.0
    } else if (0.0..=1.0).contains(&t) {
        t
    } else {
        t - t.floor()
    }
}

/// The two texel indices and the interpolation weight of the second for a continuous texel
/// coordinate `x` (texel centres at integers), clamped to `0..n`.
fn filter_taps(x: f32, n: usize) -> (usize, usize, f32) {
    let last = (n - 1) as f32;
    let x = x.clamp(0.0, last);
    let i0 = x.floor();
    let i1 = (i0 + 1.0).min(last);
    (i0 as usize, i1 as usize, x - i0)
}

/// Reads a texture image; only PNG is supported.
pub(super) fn read_texture(path: &Path) -> Result<Texture> {
    let is_png = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    if !is_png {
        return Err(Error::input(
            path,
            "unsupported texture format (only PNG textures are read)",
        ));
    }
    check_file(path)?;
    Texture::read_png(path)
}
