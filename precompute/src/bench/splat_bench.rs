//! `deform-bench --renderer splat`: the splat path scored against the analytic deformation of
//! the same splats.
//!
//! 1. The analytic deformation φ is projected onto the model's Q-GMLS space and gives every
//!    IP's x_k, F_k, ∇F_k, exactly as for the march ([`super::deform_bench`]).
//! 2. **Ours**: the splats are bound to the model's IPs
//!    ([`SceneBinding`]: with a capture record only the selected splats, the others stay at
//!    rest in ours and in the truth) and moved by the projected IPs' blended local maps, then rasterized.
//! 3. **Ground truth**: every splat moved analytically, centre φ(X) and `Σ' = F Σ Fᵀ` with the
//!    exact F = ∂φ/∂X at its centre (and the SH direction rotated back by F's rotation, as in
//!    ours), rasterized by the same rasterizer with the same cameras.
//!
//! Scores: per-view MSE and PSNR and their means, as the march path reports them.

use std::path::Path;
use std::time::Instant;

use nalgebra::Point3;
use pienerf_runtime::field::Aabb;
use pienerf_runtime::field::gaussians::read_splats;
use pienerf_runtime::io::model_h5;
use pienerf_runtime::render::splat::scene::SceneBinding;
use pienerf_runtime::render::splat::{
    DeformedSplats, IDENTITY, SplatCloud, SplatOptions, SplatRenderer,
};
use pienerf_runtime::render::{self, Image, camera};

use super::deform_bench::{
    AnalyticMap, BenchOptions, ViewScore, discretisation, mean_rest_psnr, per_view_json, project,
    shape_functions, union,
};
use crate::error::{Error, Result};

/// The benchmark's result.
#[derive(Clone, Debug)]
pub struct SplatBenchReport {
    pub views: Vec<ViewScore>,
    /// Mean of the per-view MSEs and PSNRs.
    pub mse: f64,
    pub psnr: f64,
    pub splats: usize,
    /// IPs the splats are bound to.
    pub bound_ips: usize,
    /// RMS over splats of |x'_ours − φ(X)|, relative to the rest box diagonal, and of
    /// ‖F_ours − F‖ (Frobenius).
    pub centre_error: f64,
    pub gradient_error: f64,
    /// RMS over IPs of the projection's |u_h − u| (relative to the diagonal) and ‖F_h − F‖.
    pub projection_error: f64,
    pub projection_gradient_error: f64,
    pub threads: usize,
    /// Stage times, s.
    pub seconds: Vec<(String, f64)>,
    pub images: Vec<std::path::PathBuf>,
}

impl SplatBenchReport {
    pub fn to_json(&self, opts: &BenchOptions) -> serde_json::Value {
        let seconds: serde_json::Map<String, serde_json::Value> = self
            .seconds
            .iter()
            .map(|(k, v)| (k.clone(), (*v).into()))
            .collect();
        serde_json::json!({
            "renderer": "splat",
            "deformation": opts.deformation.name(),
            "amount": opts.deformation.amount(),
            "width": opts.width,
            "height": opts.height,
            "views": opts.views,
            "psnr": self.psnr,
            "mse": self.mse,
            "per_view": per_view_json(&self.views),
            "rest_psnr": mean_rest_psnr(&self.views),
            "splats": self.splats,
            "bound_ips": self.bound_ips,
            "centre_error": self.centre_error,
            "gradient_error": self.gradient_error,
            "projection_error": self.projection_error,
            "projection_gradient_error": self.projection_gradient_error,
            "threads": self.threads,
            "seconds": seconds,
            "images": self.images.iter().map(|p| p.display().to_string()).collect::<Vec<_>>(),
        })
    }
}

/// The splats moved by the exact map: centre φ(X), F = ∂φ/∂X at X.
fn analytic(cloud: &SplatCloud, map: &AnalyticMap) -> DeformedSplats {
    let (position, f) = cloud
        .position
        .iter()
        .map(|p| {
            let (x, f) = map.forward(&Point3::new(p[0] as f64, p[1] as f64, p[2] as f64));
            (
                [x.x as f32, x.y as f32, x.z as f32],
                std::array::from_fn(|i| f[(i / 3, i % 3)] as f32),
            )
        })
        .unzip();
    DeformedSplats { position, f }
}

/// RMS centre and F differences between two deformations of the same splats.
fn differences(a: &DeformedSplats, b: &DeformedSplats) -> (f64, f64) {
    let n = a.position.len().max(1) as f64;
    let sq = |x: &[f32], y: &[f32]| {
        x.iter()
            .zip(y)
            .map(|(p, q)| (*p as f64 - *q as f64).powi(2))
            .sum::<f64>()
    };
    let dx: f64 = a
        .position
        .iter()
        .zip(&b.position)
        .map(|(p, q)| sq(p, q))
        .sum();
    let df: f64 = a.f.iter().zip(&b.f).map(|(p, q)| sq(p, q)).sum();
    ((dx / n).sqrt(), (df / n).sqrt())
}

/// Runs the benchmark on a 3DGS scene (`opts.scene` must be a .ply).
pub fn run(opts: &BenchOptions) -> Result<SplatBenchReport> {
    if opts.views == 0 || opts.width == 0 || opts.height == 0 {
        return Err(Error::Invalid(
            "--views and --size must be at least 1".into(),
        ));
    }
    if opts.scene.extension().and_then(|e| e.to_str()) != Some("ply") {
        return Err(Error::input(
            &opts.scene,
            "--renderer splat needs a 3DGS .ply scene",
        ));
    }
    let mut seconds = Vec::new();
    let mut clock = Instant::now();
    let mut lap = |name: &str, seconds: &mut Vec<(String, f64)>| {
        seconds.push((name.to_string(), clock.elapsed().as_secs_f64()));
        clock = Instant::now();
    };
    let model = model_h5::read_model(&opts.model)?;
    let cloud = SplatCloud::new(&read_splats(&opts.scene)?)
        .map_err(|e| Error::input(&opts.scene, e.to_string()))?;
    let disc = discretisation(&model, &opts.model)?;
    lap("load", &mut seconds);
    let sf = shape_functions(&model, &disc)?;
    lap("shape_functions", &mut seconds);
    let p = project(&model, &disc, &sf, opts.deformation)?;
    lap("projection", &mut seconds);
    let mut binding = SceneBinding::from_model(&model, &cloud)?;
    lap("bind", &mut seconds);
    let mut ours = DeformedSplats::default();
    let body_ips = binding.body().gather(&p.ips);
    binding.apply(&body_ips, &mut ours);
    let mut truth = analytic(&cloud, &p.map);
    if let Some(sel) = model
        .capture
        .as_ref()
        .and_then(|c| c.selected_splats.as_ref())
    {
        // A captured scene: the background stays at rest in the truth too.
        for (i, _) in sel.iter().enumerate().filter(|(_, s)| !**s) {
            (truth.position[i], truth.f[i]) = (cloud.position[i], IDENTITY);
        }
    }
    let rest = cloud.at_rest();
    let (dx, df) = differences(&ours, &truth);
    lap("deform", &mut seconds);
    let rest_bounds = cloud.bounds();
    let frame = union(&rest_bounds, &p.map.image_bounds(&rest_bounds));
    let cams = camera::orbit(&frame, opts.views, opts.width, opts.height);
    let (views, images) = score_views(opts, &cams, &cloud, [&rest, &truth, &ours])?;
    lap("render", &mut seconds);
    let n = views.len() as f64;
    Ok(SplatBenchReport {
        mse: views.iter().map(|v| v.mse).sum::<f64>() / n,
        psnr: views.iter().map(|v| v.psnr).sum::<f64>() / n,
        views,
        splats: cloud.len(),
        bound_ips: binding.body().ips.len(),
        centre_error: dx / diagonal(&p.rest_box),
        gradient_error: df,
        projection_error: p.error / diagonal(&p.rest_box),
        projection_gradient_error: p.gradient_error,
        threads: rayon::current_num_threads(),
        seconds,
        images,
    })
}

fn diagonal(b: &Aabb) -> f64 {
    b.extent().norm()
}

/// Renders rest, truth and ours from every camera and scores ours against the truth.
fn score_views(
    opts: &BenchOptions,
    cams: &[camera::Camera],
    cloud: &SplatCloud,
    [rest, truth, ours]: [&DeformedSplats; 3],
) -> Result<(Vec<ViewScore>, Vec<std::path::PathBuf>)> {
    let splat_opts = SplatOptions::default();
    let mut renderer = SplatRenderer::new();
    let mut draw = |d: &DeformedSplats, cam: &camera::Camera| {
        let mut img = Image {
            width: 0,
            height: 0,
            rgb: Vec::new(),
        };
        let t = Instant::now();
        renderer.render(cloud, d, cam, &splat_opts, &mut img);
        (img, t.elapsed().as_secs_f64())
    };
    let mut views = Vec::new();
    let mut images = Vec::new();
    for (v, cam) in cams.iter().enumerate() {
        let (gt, _) = draw(truth, cam);
        let (warped, render_seconds) = draw(ours, cam);
        let (still, _) = draw(rest, cam);
        let mse = gt.mse(&warped);
        views.push(ViewScore {
            mse,
            psnr: render::psnr(mse),
            rest_psnr: render::psnr(gt.mse(&still)),
            render_seconds,
        });
        if let Some(dir) = &opts.images {
            images.push(write_strip(dir, opts, v, &[&still, &gt, &warped])?);
        }
    }
    Ok((views, images))
}

/// Writes `rest | truth | ours` side by side.
fn write_strip(
    dir: &Path,
    opts: &BenchOptions,
    v: usize,
    images: &[&Image],
) -> Result<std::path::PathBuf> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = format!(
        "{}_{}_splat_view{v}.png",
        opts.deformation.name(),
        opts.deformation.amount(),
    );
    let path = dir.join(name);
    render::output::write_png(&path, &Image::side_by_side(images))?;
    Ok(path)
}
