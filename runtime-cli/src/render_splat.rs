//! `render --renderer splat`: the 3DGS splats bound to the model once, moved per frame and
//! rasterized (`pienerf_runtime::render::splat`).

use std::path::Path;
use std::time::Instant;

use pienerf_runtime::field::gaussians::read_splats;
use pienerf_runtime::model::state::State;
use pienerf_runtime::render::Image;
use pienerf_runtime::render::camera::Camera;
use pienerf_runtime::render::splat::scene::{SceneBinding, check_selection};
use pienerf_runtime::render::splat::{DeformedSplats, SplatCloud, SplatOptions, SplatRenderer};
use pienerf_runtime::warp::deformer::Deformer;
use pienerf_runtime::{Error, ReducedModel};

use crate::render::{Sink, Timing};

/// Reads a 3DGS .ply as the rasterizer's cloud.
pub fn load(path: &Path) -> Result<SplatCloud, Error> {
    SplatCloud::new(&read_splats(path)?).map_err(|e| Error::invalid(path, e.to_string()))
}

/// How a captured scene is drawn.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// Draw the splats the capture record leaves out, at rest (false: the body alone).
    pub background: bool,
}

/// The cloud to draw and its binding: the whole scene (the capture record's selection moves,
/// the rest stays), or with `background` false the selected body alone.
pub fn scene(
    model: &ReducedModel,
    cloud: SplatCloud,
    opts: Options,
) -> Result<(SplatCloud, SceneBinding), Error> {
    let selection = model
        .capture
        .as_ref()
        .and_then(|c| c.selected_splats.as_deref());
    match selection {
        Some(sel) if !opts.background => {
            check_selection(sel, cloud.len())?;
            let body = cloud.subset(sel);
            let binding = SceneBinding::new(model, &body, None)?;
            Ok((body, binding))
        }
        _ => {
            let binding = SceneBinding::from_model(model, &cloud)?;
            Ok((cloud, binding))
        }
    }
}

/// Renders `cloud` for every state from every camera; returns the stage times (no ray
/// samples: 0).
pub fn frames(
    model: &ReducedModel,
    cloud: &SplatCloud,
    opts: Options,
    states: &[State],
    cams: &[Camera],
    sink: &mut Sink,
) -> Result<(Timing, usize), Error> {
    let (cloud, mut binding) = scene(model, cloud.clone(), opts)?;
    let cloud = &cloud;
    let deformer = Deformer::new(model);
    let mut renderer = SplatRenderer::new();
    let mut deformed = DeformedSplats::default();
    let mut image = Image {
        width: 0,
        height: 0,
        rgb: Vec::new(),
    };
    let opts = SplatOptions::default();
    let mut timing = Timing::default();
    for (f, state) in states.iter().enumerate() {
        let t = Instant::now();
        binding.deform(&deformer, state, &mut deformed)?;
        timing.deform += t.elapsed().as_secs_f64();
        for (v, cam) in cams.iter().enumerate() {
            let s = renderer.render(cloud, &deformed, cam, &opts, &mut image);
            timing.project += s.project;
            timing.bin_sort += s.bin_sort;
            timing.shade += s.shade;
            sink.put(f, v, &image)?;
        }
    }
    Ok((timing, 0))
}
