//! Frames per second of the 3DGS splat renderer on a deforming Spot: 100k splats (the Spot
//! generator), 512×512, one orbit camera, mode 6 oscillating (2 cycles, 33 frames, repeated),
//! per stage. Run with `RAYON_NUM_THREADS=2`; `PIENERF_SPOT_MODEL` may name a built model
//! (else one with 20 modes is built at the default settings, about 30 s); `SPLAT_COUNT`
//! changes the splat count.

use std::time::Instant;

use pienerf_runtime::field::gaussians::read_splats;
use pienerf_runtime::render::modes::{DEFAULT_AMPLITUDE, DEFAULT_FRAMES_PER_CYCLE, oscillation};
use pienerf_runtime::render::splat::bind::SplatBinding;
use pienerf_runtime::render::splat::{
    DeformedSplats, SplatCloud, SplatOptions, SplatRenderer, StageSeconds,
};
use pienerf_runtime::render::{Image, camera};
use pienerf_runtime::warp::deformer::Deformer;
use pienerf_tests::build_spot_model;
use pienerf_tests::spot_splats::write_spot_splats;

/// Splats unless `$SPLAT_COUNT` says otherwise.
const SPLATS: usize = 100_000;
/// Image edge, pixels.
const SIZE: usize = 512;
/// Passes over the trajectory (the first one warms the buffers up and is not timed).
const PASSES: usize = 4;

pub fn splat_render() {
    let dir = tempfile::tempdir().unwrap();
    let count = std::env::var("SPLAT_COUNT")
        .ok()
        .map(|s| s.parse().expect("SPLAT_COUNT must be a count"))
        .unwrap_or(SPLATS);
    let scene = dir.path().join("spot_3dgs.ply");
    write_spot_splats(&scene, count, 7);
    let model_path = match std::env::var("PIENERF_SPOT_MODEL") {
        Ok(p) => std::path::PathBuf::from(p),
        Err(_) => build_spot_model(dir.path(), 26, None, None),
    };
    let model = pienerf_runtime::io::model_h5::read_model(&model_path).unwrap();
    let cloud = SplatCloud::new(&read_splats(&scene).unwrap()).unwrap();
    let t = Instant::now();
    let mut binding = SplatBinding::from_model(&model, &cloud).unwrap();
    let bind_s = t.elapsed().as_secs_f64();
    let cam = camera::orbit(&cloud.bounds(), 1, SIZE, SIZE).remove(0);
    let states = oscillation(&model, 6, DEFAULT_AMPLITUDE, DEFAULT_FRAMES_PER_CYCLE, 2).unwrap();
    let deformer = Deformer::new(&model);
    let mut renderer = SplatRenderer::new();
    let mut deformed = DeformedSplats::default();
    let mut image = Image {
        width: 0,
        height: 0,
        rgb: Vec::new(),
    };
    let opts = SplatOptions::default();
    let mut sum = StageSeconds::default();
    let (mut entries, mut frames) = (0usize, 0usize);
    let (mut cpu_deform, mut cpu_raster) = (0.0, 0.0);
    for pass in 0..PASSES {
        for state in &states {
            let (t, c0) = (Instant::now(), cpu_seconds());
            binding.deform(&deformer, state, &mut deformed).unwrap();
            let c1 = cpu_seconds();
            let mut s = renderer.render(&cloud, &deformed, &cam, &opts, &mut image);
            let c2 = cpu_seconds();
            s.deform = t.elapsed().as_secs_f64() - s.project - s.bin_sort - s.shade;
            if pass > 0 {
                sum.add(&s);
                entries += renderer.tile_entries();
                frames += 1;
                cpu_deform += c1 - c0;
                cpu_raster += c2 - c1;
            }
        }
    }
    let n = frames as f64;
    let ms = |v: f64| 1e3 * v / n;
    println!(
        "Spot: {} IPs ({} bound), {} modes; {count} splats, {SIZE}×{SIZE}, binding {bind_s:.2} s, \
         RAYON_NUM_THREADS={:?}",
        model.ips.len(),
        binding.ips.len(),
        model.modes.count(),
        std::env::var("RAYON_NUM_THREADS").ok()
    );
    println!(
        "{frames} frames: {:.1} frames/s; ms per frame: deform {:.2}, project {:.2}, bin/sort {:.2}, \
         shade {:.2}, total {:.2}; {:.0} tile entries per frame",
        n / sum.total(),
        ms(sum.deform),
        ms(sum.project),
        ms(sum.bin_sort),
        ms(sum.shade),
        ms(sum.total()),
        entries as f64 / n
    );
    println!(
        "CPU time per frame (all threads): deform {:.2} ms, project + bin/sort + shade {:.2} ms; \
         wall/CPU = {:.2} (load average {})",
        ms(cpu_deform),
        ms(cpu_raster),
        sum.total() / (cpu_deform + cpu_raster),
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
    assert!(image.rgb.iter().any(|&v| v < 0.5), "nothing drawn");
}

/// CPU seconds this process's threads have run (Linux `/proc/self/task/*/schedstat`, ns
/// resolution; 0 elsewhere): on a shared machine the wall clock also counts other programs.
fn cpu_seconds() -> f64 {
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return 0.0;
    };
    tasks
        .filter_map(|t| std::fs::read_to_string(t.ok()?.path().join("schedstat")).ok())
        .filter_map(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .sum::<f64>()
        * 1e-9
}
