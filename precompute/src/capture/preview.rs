//! `build --preview OUT.png`: three orthographic views of a capture, drawn before the
//! expensive stages: the body's splats (or cells) in their colour, the rest grey, the kernel
//! centres as black dots and the ground plane as a blue line.
//!
//! Views (left to right): the two horizontal axes against `up` (front, side), then the top
//! view; each spans [`WINDOW`] times the body's largest extent around its centre, with equal
//! scales. Points are drawn as single pixels, kernels as 3×3 squares. Positions are scene
//! units.

use std::path::Path;

use pienerf_runtime::field::gaussians::{SH_C0, Splat};
use pienerf_runtime::model::capture::GroundPlane;
use plotters::prelude::*;

use super::occupancy::Lattice;
use crate::error::{Error, Result};
use crate::inspect::plot::{FAMILY, plot_err, register_font};

/// Picture width, pixels.
pub const WIDTH: u32 = 1500;
/// Picture height, pixels.
pub const HEIGHT: u32 = 560;
/// Height of the caption row, pixels.
const CAPTION: u32 = 60;
/// Most points drawn (a regular subset of the scene when it has more).
pub const MAX_POINTS: usize = 400_000;
/// Each view spans this many times the body's largest extent.
pub const WINDOW: f64 = 2.2;

/// What a preview draws.
#[derive(Clone, Debug, Default)]
pub struct Scene {
    /// Scene points, scene units.
    pub points: Vec<[f64; 3]>,
    /// Per point: its colour when it belongs to the body, `None` (grey) otherwise.
    pub colours: Vec<Option<[u8; 3]>>,
    pub ground: Option<GroundPlane>,
    /// Unit up vector.
    pub up: [f64; 3],
    /// Points in the whole scene (before subsetting) and in the body.
    pub total: usize,
    pub selected: usize,
}

fn stride(n: usize) -> usize {
    n.div_ceil(MAX_POINTS).max(1)
}

impl Scene {
    /// The splats' centres, the selected ones in their DC colour.
    pub fn of_splats(
        splats: &[Splat],
        selected: &[bool],
        ground: Option<GroundPlane>,
        up: [f64; 3],
    ) -> Self {
        let step = stride(splats.len());
        let (points, colours) = splats
            .iter()
            .zip(selected)
            .step_by(step)
            .map(|(s, &sel)| {
                let rgb = s
                    .f_dc
                    .map(|f| ((0.5 + SH_C0 * f).clamp(0.0, 1.0) * 255.0) as u8);
                (s.position, sel.then_some(rgb))
            })
            .unzip();
        Self {
            points,
            colours,
            ground,
            up,
            total: splats.len(),
            selected: selected.iter().filter(|&&b| b).count(),
        }
    }

    /// The occupied cells' centres, the body's in orange.
    pub fn of_cells(
        lattice: &Lattice,
        occupied: &[bool],
        body: &[bool],
        ground: Option<GroundPlane>,
        up: [f64; 3],
    ) -> Self {
        let cells: Vec<usize> = (0..occupied.len())
            .filter(|&i| occupied[i] || body[i])
            .collect();
        let step = stride(cells.len());
        let (points, colours) = cells
            .iter()
            .step_by(step)
            .map(|&i| (lattice.centre(i), body[i].then_some([230, 120, 30])))
            .unzip();
        Self {
            points,
            colours,
            ground,
            up,
            total: cells.len(),
            selected: body.iter().filter(|&&b| b).count(),
        }
    }

    /// Points without a capture (a mesh or point cloud): all of them the body, in blue.
    pub fn of_body(points: Vec<[f64; 3]>, up: [f64; 3]) -> Self {
        let n = points.len();
        Self {
            colours: vec![Some([40, 90, 200]); n],
            points,
            ground: None,
            up,
            total: n,
            selected: n,
        }
    }
}

/// Horizontal and vertical axis of each view and whether the vertical one is flipped.
fn views(up: [f64; 3]) -> [(usize, usize, bool, &'static str); 3] {
    let u = (0..3)
        .max_by(|&a, &b| up[a].abs().total_cmp(&up[b].abs()))
        .unwrap_or(1);
    let (p, q) = ((u + 1) % 3, (u + 2) % 3);
    let flip = up[u] < 0.0;
    [
        (p, u, flip, "front"),
        (q, u, flip, "side"),
        (p, q, false, "top"),
    ]
}

/// The body's centre and the half-width of the views.
fn window(scene: &Scene) -> ([f64; 3], f64) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let body: Vec<&[f64; 3]> = scene
        .points
        .iter()
        .zip(&scene.colours)
        .filter_map(|(p, c)| c.is_some().then_some(p))
        .collect();
    let set: Vec<&[f64; 3]> = if body.is_empty() {
        scene.points.iter().collect()
    } else {
        body
    };
    for p in set {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let centre = [0, 1, 2].map(|a| 0.5 * (lo[a] + hi[a]));
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    (centre, 0.5 * WINDOW * extent.max(1e-9))
}

/// Scene point → pixel of a view, `None` outside it.
type ToPixel<'a> = dyn Fn(&[f64; 3]) -> Option<(i32, i32)> + 'a;

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

fn draw_view(
    area: &Area,
    scene: &Scene,
    kernels: &[[f64; 3]],
    view: (usize, usize, bool, &str),
    (centre, half): ([f64; 3], f64),
) -> Result<()> {
    let (a, b, flip, name) = view;
    let (w, h) = area.dim_in_pixel();
    let size = w.min(h) as f64 - 10.0;
    let to_px = |p: &[f64; 3]| -> Option<(i32, i32)> {
        let x = (p[a] - centre[a]) / half;
        let mut y = (p[b] - centre[b]) / half;
        if flip {
            y = -y;
        }
        ((-1.0..=1.0).contains(&x) && (-1.0..=1.0).contains(&y)).then_some((
            (5.0 + 0.5 * (x + 1.0) * size) as i32,
            (5.0 + 0.5 * (1.0 - y) * size) as i32,
        ))
    };
    let grey = RGBColor(185, 185, 185);
    for (p, c) in scene.points.iter().zip(&scene.colours) {
        if c.is_none()
            && let Some(px) = to_px(p)
        {
            area.draw_pixel(px, &grey).map_err(plot_err)?;
        }
    }
    for (p, c) in scene.points.iter().zip(&scene.colours) {
        if let (Some([r, g, bl]), Some(px)) = (c, to_px(p)) {
            area.draw_pixel(px, &RGBColor(*r, *g, *bl))
                .map_err(plot_err)?;
        }
    }
    if let Some(g) = scene.ground.filter(|_| b != a && name != "top") {
        ground_line(area, &g, (a, b), centre, half, &to_px)?;
    }
    for k in kernels {
        if let Some((x, y)) = to_px(k) {
            area.draw(&Rectangle::new(
                [(x - 1, y - 1), (x + 1, y + 1)],
                BLACK.filled(),
            ))
            .map_err(plot_err)?;
        }
    }
    let axis = ["x", "y", "z"];
    area.draw(&Text::new(
        format!("{name}: {} right, {} up", axis[a], axis[b]),
        (8, 8),
        (FAMILY, 15).into_font().color(&BLACK),
    ))
    .map_err(plot_err)?;
    area.draw(&Rectangle::new(
        [(0, 0), (w as i32 - 1, h as i32 - 1)],
        BLACK.mix(0.3),
    ))
    .map_err(plot_err)
}

/// The ground plane's trace in the view of axes `(a, b)` through the window's centre.
fn ground_line(
    area: &Area,
    g: &GroundPlane,
    (a, b): (usize, usize),
    centre: [f64; 3],
    half: f64,
    to_px: &ToPixel,
) -> Result<()> {
    let n = g.normal;
    if n[b].abs() < 1e-9 {
        return Ok(());
    }
    let mut pts = Vec::new();
    for i in 0..=200 {
        let mut p = centre;
        p[a] = centre[a] + half * (-1.0 + i as f64 / 100.0);
        let rest: f64 = (0..3).filter(|&k| k != b).map(|k| n[k] * p[k]).sum();
        p[b] = (g.height - rest) / n[b];
        if let Some(px) = to_px(&p) {
            pts.push(px);
        }
    }
    for px in pts.iter().step_by(2) {
        area.draw(&Rectangle::new(
            [*px, (px.0 + 1, px.1)],
            RGBColor(40, 80, 220).filled(),
        ))
        .map_err(plot_err)?;
    }
    Ok(())
}

/// The preview as `WIDTH × HEIGHT` RGB bytes, row-major. `kernels`: centres, scene units.
pub fn render_rgb(scene: &Scene, kernels: &[[f64; 3]]) -> Result<Vec<u8>> {
    register_font()?;
    let mut buf = vec![0u8; (WIDTH * HEIGHT * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (WIDTH, HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(plot_err)?;
        let caption = format!(
            "capture preview: {} points, {} in the body (colour), rest grey; {} kernels (black){}",
            scene.total,
            scene.selected,
            kernels.len(),
            scene
                .ground
                .map(|g| format!("; ground (blue) at {:.4} along {:?}", g.height, g.normal))
                .unwrap_or_default()
        );
        root.draw(&Text::new(
            caption,
            (12, 20),
            (FAMILY, 17).into_font().color(&BLACK),
        ))
        .map_err(plot_err)?;
        let win = window(scene);
        let panel_w = WIDTH / 3;
        for (i, v) in views(scene.up).into_iter().enumerate() {
            let area = root
                .clone()
                .shrink((i as u32 * panel_w, CAPTION), (panel_w, HEIGHT - CAPTION));
            draw_view(&area, scene, kernels, v, win)?;
        }
        root.present().map_err(plot_err)?;
    }
    Ok(buf)
}

/// Writes the preview PNG to `path` (atomically).
pub fn write_png(path: &Path, scene: &Scene, kernels: &[[f64; 3]]) -> Result<()> {
    let rgb = render_rgb(scene, kernels)?;
    let mut out = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut out, WIDTH, HEIGHT);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let mut w = enc.write_header().map_err(plot_err)?;
        w.write_image_data(&rgb).map_err(plot_err)?;
    }
    pienerf_runtime::io::atomic::write_bytes(path, &out).map_err(|e| Error::io(path, e))
}
