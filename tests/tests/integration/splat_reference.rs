//! The splat rasterizer at rest against an independent numpy implementation of the same 3DGS
//! forward pass (`tests/scripts/splat_reference.py`) on 60k Spot splats with SH degree 3.
//!
//! Needs `/usr/bin/python3` with numpy. Without it the test says so and passes, except under
//! `CI=true`, where its absence is a failure.

use std::path::Path;
use std::process::Command;

use pienerf_runtime::field::gaussians::read_splats;
use pienerf_runtime::render::splat::{SplatCloud, SplatOptions, render_image};
use pienerf_runtime::render::{self, camera};
use pienerf_tests::spot_splats::write_spot_splats;

const PYTHON: &str = "/usr/bin/python3";
const SPLATS: usize = 60_000;
const SIZE: usize = 256;

fn numpy_present() -> bool {
    let ok = Command::new(PYTHON)
        .args(["-c", "import numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !ok {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI needs /usr/bin/python3 with numpy"
        );
        eprintln!("splat_reference: numpy missing, the reference is not checked");
    }
    ok
}

/// Reads a float32 `.npy` written by numpy (little-endian, C order).
fn read_npy(path: &Path) -> Vec<f32> {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[..6], b"\x93NUMPY");
    let header_len = match bytes[6] {
        1 => u16::from_le_bytes([bytes[8], bytes[9]]) as usize + 10,
        _ => u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize + 12,
    };
    let header = String::from_utf8_lossy(&bytes[..header_len]);
    assert!(
        header.contains("'<f4'") && header.contains("'fortran_order': False"),
        "{header}"
    );
    bytes[header_len..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

#[test]
fn splat_render_at_rest_matches_the_numpy_reference() {
    if !numpy_present() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let scene = dir.path().join("spot.ply");
    write_spot_splats(&scene, SPLATS, 11);
    let cloud = SplatCloud::new(&read_splats(&scene).unwrap()).unwrap();
    assert_eq!(cloud.sh_degree, 3);
    let opts = SplatOptions::default();
    for (v, cam) in camera::orbit(&cloud.bounds(), 2, SIZE, SIZE)
        .iter()
        .enumerate()
    {
        let ours = render_image(&cloud, &cloud.at_rest(), cam, &opts);
        let r = &cam.rotation;
        let json = serde_json::json!({
            "position": [cam.position.x, cam.position.y, cam.position.z],
            "rotation": (0..3).map(|i| (0..3).map(|j| r[(i, j)]).collect::<Vec<_>>()).collect::<Vec<_>>(),
            "fov_x": cam.fov_x,
            "width": cam.width,
            "height": cam.height,
            "background": opts.background,
        });
        let cam_path = dir.path().join(format!("camera{v}.json"));
        std::fs::write(&cam_path, json.to_string()).unwrap();
        let out = dir.path().join(format!("reference{v}.npy"));
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/splat_reference.py");
        let o = Command::new(PYTHON)
            .arg(script)
            .arg(&scene)
            .arg(&cam_path)
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let reference = read_npy(&out);
        assert_eq!(reference.len(), ours.rgb.len());
        let theirs = render::Image {
            width: SIZE,
            height: SIZE,
            rgb: reference,
        };
        let psnr = render::psnr(ours.mse(&theirs));
        // The object covers a good part of the view, and its pixels are not flat.
        let covered = ours
            .rgb
            .chunks(3)
            .filter(|p| p.iter().any(|&c| c < 0.9))
            .count();
        assert!(
            covered > SIZE * SIZE / 10,
            "view {v}: {covered} pixels covered"
        );
        assert!(psnr >= 40.0, "view {v}: {psnr:.2} dB");
        println!("view {v}: {psnr:.2} dB against numpy, {covered} pixels covered");
    }
}
