//! `make_capture`: writes the synthetic captures of [`pienerf_tests::captures`] (Spot and the
//! torus, 3DGS and radiance grid) for the docs, benchmarks and manual tries.

use std::path::PathBuf;
use std::time::Instant;

use pienerf_tests::captures::{CaptureSpec, Shape, write_capture, write_grid_capture};

/// Cells per object size of the grid captures.
const GRID_CELLS_PER_SIZE: usize = 64;

/// Writes `spot_capture.ply`, `torus_capture.ply`, `spot_capture.h5`, `torus_capture.h5` (and
/// `torus.obj`) to `$PIENERF_CAPTURE_DIR` (default `target/captures`); prints each file's
/// crop box (the `--crop` argument of the docs) and ground height.
pub fn make_capture() {
    let dir = std::env::var_os("PIENERF_CAPTURE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../target/captures"));
    std::fs::create_dir_all(&dir).expect("create the capture folder");
    for shape in [Shape::Spot, Shape::Torus] {
        let spec = CaptureSpec::issue(shape);
        let t = Instant::now();
        let splats = write_capture(&dir, &spec);
        let grid = write_grid_capture(&dir, &spec, GRID_CELLS_PER_SIZE);
        let crop: Vec<String> = splats.crop().iter().map(|v| format!("{v:.4}")).collect();
        for f in [&splats, &grid] {
            println!(
                "{}: --crop {} (ground at y = {:.4}, mesh {})",
                f.path.display(),
                crop.join(" "),
                f.ground_height,
                f.mesh.display()
            );
        }
        println!("  {:?}: {:.1} s", shape, t.elapsed().as_secs_f64());
    }
}
