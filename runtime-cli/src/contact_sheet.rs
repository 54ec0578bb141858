//! `render --mode all`: a contact sheet PNG, one tile per elastic mode at its peak displacement
//! (first camera), each labelled with its index and frequency.

use pienerf_runtime::Error;
use pienerf_runtime::ReducedModel;
use pienerf_runtime::render::modes;
use pienerf_runtime::render::{self, Image, RenderOptions, output};
use pienerf_runtime::warp::Warp;
use pienerf_runtime::warp::WarpOptions;
use pienerf_runtime::warp::deformer::{Deformer, ip_spacing};
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use crate::render::{RenderArgs, cameras, load_scene};

/// The font of the labels, compiled in (no system fonts needed).
const FONT: &[u8] = include_bytes!("../../data/fonts/DejaVuSans.ttf");
/// Height of the label strip above each tile, pixels.
const LABEL_HEIGHT: usize = 22;

/// Renders and writes the contact sheet.
pub fn run(args: &RenderArgs, model: &ReducedModel) -> anyhow::Result<()> {
    let [w, h] = [args.size[0], args.size[1]];
    if args.output.extension().and_then(|e| e.to_str()) != Some("png") {
        return Err(Error::invalid(&args.output, "--mode all writes a .png contact sheet").into());
    }
    if args.output.is_dir() {
        return Err(Error::invalid(&args.output, "the output is a directory").into());
    }
    let (field, density_scale) = load_scene(args.scene_path())?;
    let cam = cameras(args, &field.bbox(), w, h)?.remove(0);
    let opts = RenderOptions {
        density_scale,
        ..RenderOptions::for_bounds(&field.bbox())
    };
    let deformer = Deformer::new(model);
    let spacing = ip_spacing(model);
    let first = model.modes.rigid_modes;
    let freqs = model.modes.frequencies_hz();
    let mut tiles = Vec::new();
    for (k, f) in freqs.iter().enumerate().skip(first) {
        let z = modes::peak_coordinate(model, k, args.amplitude)?;
        let ips = deformer.deform(&modes::mode_state(model, k, z)?)?;
        let warp = Warp::new(&ips, spacing, WarpOptions::with_kind(args.warp))?;
        let (img, _) = render::render(field.as_ref(), &warp, &cam, &opts);
        tiles.push((format!("mode {k}: {f:.3} Hz"), img));
    }
    if tiles.is_empty() {
        return Err(Error::Other("the model has no elastic modes".into()).into());
    }
    let sheet = compose(&tiles, w, h)?;
    output::write_png(&args.output, &sheet)?;
    if args.json {
        let v = serde_json::json!({
            "modes": tiles.len(),
            "first_mode": first,
            "tile_width": w,
            "tile_height": h,
            "output": args.output.display().to_string(),
        });
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        println!(
            "wrote {} ({} modes from mode {first})",
            args.output.display(),
            tiles.len()
        );
    }
    Ok(())
}

/// Lays the tiles out in a near-square grid with a label strip above each.
fn compose(tiles: &[(String, Image)], w: usize, h: usize) -> anyhow::Result<Image> {
    let cols = (tiles.len() as f64).sqrt().ceil() as usize;
    let rows = tiles.len().div_ceil(cols);
    let (sw, sh) = (cols * w, rows * (h + LABEL_HEIGHT));
    let mut rgb = vec![255u8; sw * sh * 3];
    for (i, (_, img)) in tiles.iter().enumerate() {
        let (x0, y0) = (
            (i % cols) * w,
            (i / cols) * (h + LABEL_HEIGHT) + LABEL_HEIGHT,
        );
        let src = img.to_rgb8();
        for y in 0..h {
            let dst = ((y0 + y) * sw + x0) * 3;
            rgb[dst..dst + 3 * w].copy_from_slice(&src[y * w * 3..(y + 1) * w * 3]);
        }
    }
    register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| anyhow::anyhow!("the bundled label font is invalid"))?;
    {
        let area = BitMapBackend::with_buffer(&mut rgb, (sw as u32, sh as u32)).into_drawing_area();
        let style = ("sans-serif", 15).into_font().color(&BLACK);
        for (i, (label, _)) in tiles.iter().enumerate() {
            let (x0, y0) = ((i % cols) * w, (i / cols) * (h + LABEL_HEIGHT));
            area.draw(&Text::new(
                label.as_str(),
                (x0 as i32 + 4, y0 as i32 + 3),
                &style,
            ))
            .map_err(|e| anyhow::anyhow!("drawing a label: {e}"))?;
        }
        area.present()
            .map_err(|e| anyhow::anyhow!("drawing the labels: {e}"))?;
    }
    Ok(Image {
        width: sw,
        height: sh,
        rgb: rgb.iter().map(|&v| v as f32 / 255.0).collect(),
    })
}
