//! The Spot 3DGS generator ([`pienerf_tests::spot_splats`]) as a study: writes the capture and
//! reads it back. Render it with
//! `pienerf-runtime render MODEL --scene spot_3dgs.ply --orbit 4 -o DIR`.

use std::path::PathBuf;

use pienerf_runtime::field::RadianceField;
use pienerf_runtime::field::gaussians::{GaussianField, read_splats};
use pienerf_tests::spot_splats::write_spot_splats;

/// Number of splats unless `$SPOT_3DGS_SPLATS` says otherwise.
const SPLATS: usize = 40_000;

/// Writes the splats to `$SPOT_3DGS` (default `spot_3dgs.ply` in the temporary folder) and
/// reads them back.
pub fn spot_gaussians() {
    let out = std::env::var_os("SPOT_3DGS")
        .map(PathBuf::from)
        .unwrap_or_else(|| std::env::temp_dir().join("spot_3dgs.ply"));
    let count = std::env::var("SPOT_3DGS_SPLATS")
        .ok()
        .map(|s| s.parse().expect("SPOT_3DGS_SPLATS must be a count"))
        .unwrap_or(SPLATS);
    let sigma = write_spot_splats(&out, count, 7);
    let splats = read_splats(&out).expect("read back");
    assert!(splats.iter().all(|s| s.sh_degree == 3));
    let field = GaussianField::new(&splats).expect("field");
    assert_eq!(field.len(), count);
    let b = field.bbox();
    assert!(b.extent().x > 0.9 && b.extent().y > 1.6, "{b:?}");
    println!("wrote {} ({count} splats, σ = {sigma:.4})", out.display());
}
