//! The timing and heavy correctness studies, and the data generator, outside the test suites:
//!
//! ```sh
//! cargo bench -p pienerf-tests --bench studies -- NAME [NAME...]
//! ```
//!
//! runs the named studies in order and prints their results to stdout; without a name it lists
//! them. A study's checks are assertions: a failed one panics, so the run exits non-zero. An
//! unknown name exits with status 2 before anything runs. Cargo runs the binary in `tests/`, so
//! paths in environment variables (`PIENERF_SPOT_MODEL`, `SPOT_3DGS`) are best absolute.

mod capture_scene;
mod captures;
mod embedding;
mod fuzz;
mod grid_render;
mod mechanics;
mod reduced;
mod scene_data;
mod splat_render;
mod spot_gaussians;
mod stages;
mod validation;

use std::process::ExitCode;
use std::time::Instant;

/// One study: its name on the command line, a one-line description, and its body.
struct Study {
    name: &'static str,
    about: &'static str,
    run: fn(),
}

const STUDIES: &[Study] = &[
    Study {
        name: "capture_scene",
        about: "data: a demo captured scene (Spot splats on a ground before a wall, the grid \
                scene, a pinned model with capture records) in $CAPTURE_OUT",
        run: capture_scene::capture_scene,
    },
    Study {
        name: "capture_render",
        about: "timing: ms/frame with the static background vs the body alone (100k body \
                splats at 512², the grid scene at 256²)",
        run: capture_scene::capture_render,
    },
    Study {
        name: "make_capture",
        about: "data: synthetic captures (Spot, torus; 3DGS .ply and grid .h5) in target/captures",
        run: captures::make_capture,
    },
    Study {
        name: "winding_spot",
        about: "timing: 128³ fast winding-number queries on Spot's bounding box",
        run: stages::winding_spot,
    },
    Study {
        name: "voxelize_spot",
        about: "timing: voxelize Spot at 128³ (density and colour passes), its enclosed volume",
        run: stages::voxelize_spot,
    },
    Study {
        name: "sampling_gaussians",
        about: "timing: sample 200k splats in a unit ball; asserts the sampled volume within 20%",
        run: stages::sampling_gaussians,
    },
    Study {
        name: "shape_functions_spot",
        about: "timing: kernels and shape functions on Spot's 30k IPs; asserts quadratic \
                reproduction",
        run: stages::shape_functions_spot,
    },
    Study {
        name: "modal_30k_dofs",
        about: "timing: eigen-solver on 30,000 DOFs, r = 30; asserts the exact spectrum",
        run: stages::modal_30k_dofs,
    },
    Study {
        name: "warp_throughput",
        about: "timing: nearest / linear / quadratic warps per second, 14.5k-IP twisted ball",
        run: stages::warp_throughput,
    },
    Study {
        name: "grid_frame_rate",
        about: "timing: frames/s of the warped Spot grid at 256² and 512², per stage \
                ($PIENERF_SPOT_MODEL, $PIENERF_SPOT_GRID, [$PIENERF_TRAJECTORY])",
        run: grid_render::grid_frame_rate,
    },
    Study {
        name: "locking",
        about: "study: quadratic vs linear basis on thin free beams and cantilevers, equal DOFs",
        run: mechanics::locking,
    },
    Study {
        name: "fullspace_large_load",
        about: "check: full-space Newton converges under a 40%-deflection load, with stiffening",
        run: mechanics::fullspace_large_load,
    },
    Study {
        name: "fullspace_energy",
        about: "check: Newmark conserves and backward Euler dissipates a released bar's energy",
        run: mechanics::fullspace_energy,
    },
    Study {
        name: "modal_derivatives_large_load",
        about: "check: 30 modal derivatives within 5% of full-space statics under a large load",
        run: reduced::modal_derivatives_large_load,
    },
    Study {
        name: "spot_steps_per_second",
        about: "timing: runtime steps/s on Spot, r = 10, 30, 60, cubature vs all IPs \
                (RAYON_NUM_THREADS=1)",
        run: reduced::spot_steps_per_second,
    },
    Study {
        name: "embed_costs",
        about: "timing: µs per call of the live API (step, grab, queries) on $PIENERF_SPOT_MODEL",
        run: embedding::embed_costs,
    },
    Study {
        name: "contact_soak",
        about: "timing: issue 18's drop scene on $PIENERF_SPOT_MODEL, rate and Newton stats over time",
        run: embedding::contact_soak,
    },
    Study {
        name: "spot_gaussians",
        about: "generator: write a 3DGS capture of Spot (SH degree 3) to $SPOT_3DGS, $SPOT_3DGS_SPLATS splats (40k)",
        run: spot_gaussians::spot_gaussians,
    },
    Study {
        name: "demo_splats",
        about: "data: checker-coloured splats on the demo scenes' meshes in $PIENERF_DEMO_DIR \
                (data/scenes/build.sh)",
        run: scene_data::demo_splats,
    },
    Study {
        name: "fuzz",
        about: "check: mutation-fuzz every file reader for $PIENERF_FUZZ_SECONDS (default 60) \
                each; asserts no panic, no slow input, one-line errors",
        run: fuzz::fuzz,
    },
    Study {
        name: "fuzz_replay",
        about: "check: re-read the fuzz findings in $PIENERF_FUZZ_REPLAY three times each, \
                printing outcome and times",
        run: fuzz::fuzz_replay,
    },
    Study {
        name: "splat_render",
        about: "timing: splat renderer frames/s by stage, 100k Spot splats, 512², mode 6 \
                oscillating (RAYON_NUM_THREADS=2)",
        run: splat_render::splat_render,
    },
    Study {
        name: "validation",
        about: "accuracy: the six validation shapes at the defaults against tetgen + CalculiX; \
                asserts <= 2% and the error estimate within a factor of 2 (minutes, ~4.7 GB)",
        run: validation::validation,
    },
];

fn main() -> ExitCode {
    // `cargo bench` appends `--bench` to the arguments.
    let names: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if names.is_empty() {
        println!("cargo bench -p pienerf-tests --bench studies -- NAME [NAME...], NAME one of:");
        for s in STUDIES {
            println!("  {:30} {}", s.name, s.about);
        }
        return ExitCode::SUCCESS;
    }
    let mut studies = Vec::new();
    for name in &names {
        match STUDIES.iter().find(|s| s.name == name) {
            Some(s) => studies.push(s),
            None => {
                eprintln!("unknown study {name:?}; run without a name for the list");
                return ExitCode::from(2);
            }
        }
    }
    for s in studies {
        println!("== {}: {}", s.name, s.about);
        let t = Instant::now();
        (s.run)();
        println!("== {} done in {:.1} s", s.name, t.elapsed().as_secs_f64());
    }
    ExitCode::SUCCESS
}
