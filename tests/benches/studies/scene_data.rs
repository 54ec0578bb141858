//! The demo scenes' splats (`data/scenes/build.sh`): flat splats on each demo mesh, coloured
//! by a checker pattern so that motion and deformation show.

use std::path::PathBuf;

use pienerf_precompute::import::mesh::obj::read_obj;
use pienerf_tests::spot_splats::{SplatColour, write_mesh_splats};

/// `(mesh stem, splat count, checker colours a and b, checker cell in scene units)`.
type DemoSplats = (&'static str, usize, [f32; 3], [f32; 3], f64);

const OBJECTS: &[DemoSplats] = &[
    ("box", 20_000, [0.85, 0.25, 0.15], [0.95, 0.8, 0.3], 0.075),
    ("ball", 20_000, [0.15, 0.35, 0.85], [0.85, 0.9, 0.95], 0.075),
    ("sheet", 40_000, [0.2, 0.6, 0.3], [0.9, 0.9, 0.75], 0.1),
    ("post_soft", 15_000, [0.5, 0.2, 0.6], [0.9, 0.75, 0.9], 0.08),
    (
        "post_stiff",
        15_000,
        [0.3, 0.3, 0.3],
        [0.85, 0.85, 0.85],
        0.08,
    ),
];

/// Writes `$PIENERF_DEMO_DIR/<stem>.ply` for every `<stem>.obj` of [`OBJECTS`] found there.
pub fn demo_splats() {
    let dir = PathBuf::from(std::env::var("PIENERF_DEMO_DIR").expect("set $PIENERF_DEMO_DIR"));
    for &(stem, count, a, b, cell) in OBJECTS {
        let mesh_path = dir.join(format!("{stem}.obj"));
        if !mesh_path.is_file() {
            continue;
        }
        let mesh = read_obj(&mesh_path).expect("read the demo mesh");
        let out = dir.join(format!("{stem}.ply"));
        let colour = SplatColour::Checker { a, b, cell };
        let sigma = write_mesh_splats(&mesh, colour, &out, count, 7);
        println!("{}: {count} splats, σ = {sigma:.4}", out.display());
    }
}
