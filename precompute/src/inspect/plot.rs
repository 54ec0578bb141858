//! `inspect --plot`: one PNG picture of a model — its spectrum, a summary, and three
//! orthographic views of the integration points with the kernels drawn over them.
//!
//! Layout ([`WIDTH`] × [`HEIGHT`] pixels, see [`PANELS`]): top left the spectrum (frequency
//! per mode; rigid modes hollow grey, elastic ones filled; estimated errors as vertical bars
//! when given), top right the counts, bottom the x–y, x–z and y–z views of the IPs coloured
//! by volume (viridis) with kernel centres as red dots and their support radii as circles.
//! Text uses the bundled DejaVu Sans (no system fonts).

use std::path::Path;

use plotters::prelude::*;
use plotters::style::FontStyle;

use super::Summary;
use crate::error::{Error, Result};

/// Picture width, pixels.
pub const WIDTH: u32 = 1200;
/// Picture height, pixels.
pub const HEIGHT: u32 = 900;
/// Height of the top row (spectrum and summary), pixels.
const TOP: u32 = 400;
/// Width of the spectrum panel, pixels.
const SPECTRUM_W: u32 = 800;

/// The panels as `(name, x0, y0, x1, y1)` pixel rectangles (`x1`, `y1` exclusive).
pub const PANELS: [(&str, u32, u32, u32, u32); 5] = [
    ("spectrum", 0, 0, SPECTRUM_W, TOP),
    ("summary", SPECTRUM_W, 0, WIDTH, TOP),
    ("x-y", 0, TOP, WIDTH / 3, HEIGHT),
    ("x-z", WIDTH / 3, TOP, 2 * WIDTH / 3, HEIGHT),
    ("y-z", 2 * WIDTH / 3, TOP, WIDTH, HEIGHT),
];

const FONT: &[u8] = include_bytes!("../../../data/fonts/DejaVuSans.ttf");
pub(crate) const FAMILY: &str = "sans-serif";

pub(crate) fn plot_err(e: impl std::fmt::Display) -> Error {
    Error::Invalid(format!("plot: {e}"))
}

pub(crate) fn register_font() -> Result<()> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(plot_err("the bundled font does not load"))
    }
}

/// Writes the picture of `summary` to `path` as a PNG (atomically). `estimated_errors`, when
/// given, are per-mode frequency error estimates in Hz, drawn as bars.
pub fn write_png(summary: &Summary, estimated_errors: Option<&[f64]>, path: &Path) -> Result<()> {
    let png = render_png(summary, estimated_errors)?;
    pienerf_runtime::io::atomic::write_bytes(path, &png).map_err(|e| Error::io(path, e))
}

/// The picture of `summary`, PNG-encoded.
pub fn render_png(summary: &Summary, estimated_errors: Option<&[f64]>) -> Result<Vec<u8>> {
    let rgb = render_rgb(summary, estimated_errors)?;
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, WIDTH, HEIGHT);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        enc.set_compression(png::Compression::Best);
        enc.set_adaptive_filter(png::AdaptiveFilterType::Adaptive);
        let mut w = enc.write_header().map_err(plot_err)?;
        w.write_image_data(&rgb).map_err(plot_err)?;
    }
    Ok(out)
}

/// The picture of `summary` as `WIDTH × HEIGHT` RGB bytes, row-major.
pub fn render_rgb(summary: &Summary, estimated_errors: Option<&[f64]>) -> Result<Vec<u8>> {
    register_font()?;
    let mut buf = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let panel = |i: usize| {
            let (_, x0, y0, x1, y1) = PANELS[i];
            root.clone().shrink((x0, y0), (x1 - x0, y1 - y0))
        };
        spectrum(&panel(0), summary, estimated_errors)?;
        text_panel(&panel(1), summary)?;
        let vols = &summary.model.ips.volume;
        let (vmin, vmax) = min_max(vols.iter().copied());
        for (i, axes) in [(0usize, 1usize), (0, 2), (1, 2)].into_iter().enumerate() {
            view(&panel(2 + i), summary, axes, (vmin, vmax))?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(buf)
}

fn min_max(v: impl Iterator<Item = f64>) -> (f64, f64) {
    v.filter(|x| x.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        })
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

fn font(size: u32) -> TextStyle<'static> {
    (FAMILY, size).into_font().color(&BLACK)
}

fn spectrum(area: &Area, s: &Summary, errors: Option<&[f64]>) -> Result<()> {
    let modes = &s.model.modes;
    let f = modes.frequencies_hz();
    let rigid = modes.rigid_modes.min(f.len());
    let err = |i: usize| {
        errors
            .and_then(|e| e.get(i))
            .copied()
            .filter(|e| e.is_finite())
            .map_or(0.0, f64::abs)
    };
    let top = f
        .iter()
        .enumerate()
        .map(|(i, &x)| x + err(i))
        .fold(0.0f64, f64::max);
    let top = if top > 0.0 { 1.1 * top } else { 1.0 };
    let n = f.len().max(1) as f64;
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!(
                "Spectrum: {} modes ({} rigid){}",
                f.len(),
                rigid,
                if errors.is_some() {
                    ", bars: estimated error"
                } else {
                    ""
                }
            ),
            font(18),
        )
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(64)
        .build_cartesian_2d(-0.5..n - 0.5, 0.0..top)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc("mode index")
        .y_desc("frequency (Hz)")
        .label_style(font(13))
        .axis_desc_style(font(14))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .x_labels(f.len().clamp(2, 20))
        .light_line_style(BLACK.mix(0.04))
        .draw()
        .map_err(plot_err)?;
    let blue = RGBColor(31, 90, 180);
    let grey = RGBColor(130, 130, 130);
    if let Some(e) = errors {
        for (i, (&fi, _)) in f.iter().zip(e).enumerate() {
            let d = err(i);
            if d > 0.0 {
                let x = i as f64;
                let style = ShapeStyle::from(&RED).stroke_width(2);
                chart
                    .draw_series([
                        PathElement::new(vec![(x, (fi - d).max(0.0)), (x, fi + d)], style),
                        PathElement::new(vec![(x - 0.2, fi + d), (x + 0.2, fi + d)], style),
                        PathElement::new(
                            vec![(x - 0.2, (fi - d).max(0.0)), (x + 0.2, (fi - d).max(0.0))],
                            style,
                        ),
                    ])
                    .map_err(plot_err)?;
            }
        }
    }
    if f.len() > rigid + 1 {
        chart
            .draw_series(LineSeries::new(
                f.iter()
                    .enumerate()
                    .skip(rigid)
                    .map(|(i, &x)| (i as f64, x)),
                blue.mix(0.4),
            ))
            .map_err(plot_err)?;
    }
    chart
        .draw_series(
            f.iter()
                .enumerate()
                .take(rigid)
                .map(|(i, &x)| Circle::new((i as f64, x), 6, grey.stroke_width(2))),
        )
        .map_err(plot_err)?
        .label("rigid")
        .legend(move |(x, y)| Circle::new((x + 10, y), 6, grey.stroke_width(2)));
    chart
        .draw_series(
            f.iter()
                .enumerate()
                .skip(rigid)
                .map(|(i, &x)| Circle::new((i as f64, x), 6, blue.filled())),
        )
        .map_err(plot_err)?
        .label("elastic")
        .legend(move |(x, y)| Circle::new((x + 10, y), 6, blue.filled()));
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .label_font(font(14))
        .draw()
        .map_err(plot_err)?;
    Ok(())
}

/// A number in plain notation when that reads well, else scientific.
fn num(x: f64) -> String {
    if x == 0.0 || (1e-3..1e5).contains(&x.abs()) {
        format!("{x:.5}")
    } else {
        format!("{x:.4e}")
    }
}

fn text_panel(area: &Area, s: &Summary) -> Result<()> {
    let m = &s.model;
    let pinned = m.ips.pinned.iter().filter(|&&p| p).count();
    let volume: f64 = m.ips.volume.iter().sum();
    let (vmin, vmax) = min_max(m.ips.volume.iter().copied());
    let mut lines = vec![
        format!("IPs: {}", m.ips.len()),
        format!("pinned IPs: {pinned}"),
        format!("total volume: {} m³", num(volume)),
        format!("mass: {} kg", num(m.rigid.mass)),
    ];
    match &s.full {
        Some(f) => {
            lines.push(format!(
                "kernels: {} ({} basis)",
                f.kernel_radius.len(),
                f.basis
            ));
            lines.push(format!("DOFs: {}", f.stiffness.nrows));
        }
        None => {
            lines.push("kernels: not in this file".into());
            lines.push("DOFs: not in this file".into());
        }
    }
    lines.push(format!("modes: {}", m.modes.count()));
    lines.push(format!("rigid modes: {}", m.modes.rigid_modes));
    lines.push(format!("scale: {} m per scene unit", m.scale));
    area.draw(&Rectangle::new([(6, 6), (392, 392)], BLACK.stroke_width(1)))
        .map_err(plot_err)?;
    area.draw(&Text::new("Model", (20, 16), font(20)))
        .map_err(plot_err)?;
    for (i, l) in lines.iter().enumerate() {
        area.draw(&Text::new(l.as_str(), (20, 52 + 26 * i as i32), font(16)))
            .map_err(plot_err)?;
    }
    // The colour bar of the views.
    let y0 = 52 + 26 * lines.len() as i32 + 14;
    area.draw(&Text::new(
        "IP volume (m³), views below:",
        (20, y0),
        font(14),
    ))
    .map_err(plot_err)?;
    let legend = if s.full.is_some() {
        "red: kernel centres, circles: support radii"
    } else {
        "no kernels in this file: IPs only"
    };
    area.draw(&Text::new(legend, (20, y0 + 62), font(13)))
        .map_err(plot_err)?;
    let (x0, x1, yb) = (20i32, 370i32, y0 + 22);
    for x in x0..x1 {
        let t = f64::from(x - x0) / f64::from(x1 - x0 - 1);
        area.draw(&Rectangle::new(
            [(x, yb), (x + 1, yb + 18)],
            ViridisRGB::get_color(t).filled(),
        ))
        .map_err(plot_err)?;
    }
    area.draw(&Text::new(format!("{vmin:.3e}"), (x0, yb + 22), font(13)))
        .map_err(plot_err)?;
    let hi = format!("{vmax:.3e}");
    area.draw(&Text::new(hi, (x1 - 70, yb + 22), font(13)))
        .map_err(plot_err)?;
    Ok(())
}

const AXIS: [&str; 3] = ["x", "y", "z"];

fn view(area: &Area, s: &Summary, (a, b): (usize, usize), (vmin, vmax): (f64, f64)) -> Result<()> {
    let ips = &s.model.ips;
    let kernels = s
        .full
        .as_ref()
        .map(|f| (&f.kernel_position, &f.kernel_radius));
    // Bounds of everything drawn: IPs, and kernel supports.
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    let mut grow = |p: [f64; 3], r: f64| {
        for (k, &ax) in [a, b].iter().enumerate() {
            lo[k] = lo[k].min(p[ax] - r);
            hi[k] = hi[k].max(p[ax] + r);
        }
    };
    for &p in &ips.position {
        grow(p, 0.0);
    }
    if let Some((pos, rad)) = kernels {
        for (&p, &r) in pos.iter().zip(rad) {
            grow(p, r);
        }
    }
    if !(lo[0].is_finite() && lo[1].is_finite() && hi[0].is_finite() && hi[1].is_finite()) {
        lo = [-1.0; 2];
        hi = [1.0; 2];
    }
    let title = format!(
        "{}–{} view{}",
        AXIS[a],
        AXIS[b],
        if kernels.is_none() {
            " (IPs only: no kernels in file)"
        } else {
            ""
        }
    );
    let area = area.titled(&title, font(16)).map_err(plot_err)?;
    // Equal scaling: the plot area is the panel less the margins and label areas.
    let (margin, xl, yl) = (10u32, 32u32, 56u32);
    let (w, h) = area.dim_in_pixel();
    let pw = f64::from(w.saturating_sub(2 * margin + yl).max(10));
    let ph = f64::from(h.saturating_sub(2 * margin + xl).max(10));
    let span = [(hi[0] - lo[0]).max(1e-12), (hi[1] - lo[1]).max(1e-12)];
    let px_per_unit = (pw / span[0]).min(ph / span[1]) * 0.95;
    let half = [0.5 * pw / px_per_unit, 0.5 * ph / px_per_unit];
    let mid = [0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1])];
    let mut chart = ChartBuilder::on(&area)
        .margin(margin)
        .x_label_area_size(xl)
        .y_label_area_size(yl)
        .build_cartesian_2d(
            mid[0] - half[0]..mid[0] + half[0],
            mid[1] - half[1]..mid[1] + half[1],
        )
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc(AXIS[a])
        .y_desc(AXIS[b])
        .label_style(font(12))
        .axis_desc_style(font(13))
        .x_labels(5)
        .y_labels(5)
        .light_line_style(WHITE.mix(0.0))
        .draw()
        .map_err(plot_err)?;
    let colour = |v: f64| {
        let t = if vmax > vmin {
            ((v - vmin) / (vmax - vmin)).clamp(0.0, 1.0)
        } else {
            0.5
        };
        ViridisRGB::get_color(t)
    };
    // Far IPs first, so the near ones are on top (the viewing axis is the third one).
    let c = 3 - a - b;
    let mut order: Vec<usize> = (0..ips.len()).collect();
    order.sort_by(|&i, &j| ips.position[i][c].total_cmp(&ips.position[j][c]));
    chart
        .draw_series(order.iter().map(|&i| {
            let p = ips.position[i];
            Circle::new((p[a], p[b]), 2, colour(ips.volume[i]).filled())
        }))
        .map_err(plot_err)?;
    if let Some((pos, rad)) = kernels {
        let red = RGBColor(200, 30, 30);
        chart
            .draw_series(pos.iter().zip(rad).map(|(p, &r)| {
                let px = (r * px_per_unit).round().max(1.0) as i32;
                Circle::new((p[a], p[b]), px, red.mix(0.18).stroke_width(1))
            }))
            .map_err(plot_err)?;
        chart
            .draw_series(
                pos.iter()
                    .map(|p| Circle::new((p[a], p[b]), 2, red.filled())),
            )
            .map_err(plot_err)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use pienerf_runtime::model::testing::synthetic;

    #[test]
    fn estimated_errors_are_drawn_as_bars() {
        let summary = Summary {
            model: synthetic(40, 9, 6),
            full: None,
            file_bytes: 0,
        };
        let plain = render_rgb(&summary, None).unwrap();
        let errors: Vec<f64> = (0..9).map(|i| 0.1 * i as f64).collect();
        let barred = render_rgb(&summary, Some(&errors)).unwrap();
        assert_eq!(plain.len(), (WIDTH * HEIGHT * 3) as usize);
        let (_, x0, y0, x1, y1) = PANELS[0];
        let red_in_spectrum = |rgb: &[u8]| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| 3 * (y * WIDTH + x) as usize))
                .filter(|&i| rgb[i] > 200 && rgb[i + 1] < 60 && rgb[i + 2] < 60)
                .count()
        };
        assert_eq!(red_in_spectrum(&plain), 0);
        assert!(red_in_spectrum(&barred) > 50);
        let png = render_png(&summary, Some(&errors)).unwrap();
        assert_eq!(&png[1..4], b"PNG");
        if let Ok(keep) = std::env::var("PIENERF_KEEP_PLOT") {
            std::fs::write(keep, &png).unwrap();
        }
    }
}
