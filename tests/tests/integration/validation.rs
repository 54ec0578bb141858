//! The accuracy validation set (issue 17): the checked-in meshes and FEM references are what
//! their scripts promise, and a cheap build of the fastest shape is within 2% with an error
//! estimate that does not under-report. The whole set at the defaults (≤ 2% and the estimate
//! within a factor of 2 of the true error) is the bench study `validation`.

use pienerf_precompute::import::scene::load_mesh;
use pienerf_tests::validation::{self, ELASTIC_MODES, Honesty, SHAPES};

/// Convergence tolerance of the references between their two finest tet levels.
const CONVERGED: f64 = 0.003;

fn frequencies(level: &serde_json::Value) -> Vec<f64> {
    let mut hz: Vec<f64> = level["frequencies_hz"]
        .as_array()
        .expect("frequencies_hz")
        .iter()
        .map(|f| f.as_f64().unwrap())
        .collect();
    hz.sort_by(f64::total_cmp);
    hz
}

#[test]
fn validation_meshes_are_closed_small_and_normalised_to_one_metre() {
    for shape in SHAPES {
        let mesh = load_mesh(&validation::mesh(shape)).unwrap();
        assert!(
            mesh.triangles.len() <= 6000,
            "{shape}: {} triangles",
            mesh.triangles.len()
        );
        assert!(mesh.signed_volume() > 0.0, "{shape}: not closed outward");
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for v in &mesh.vertices {
            for a in 0..3 {
                lo[a] = lo[a].min(v[a]);
                hi[a] = hi[a].max(v[a]);
            }
        }
        let longest = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
        assert!(
            (longest - 1.0).abs() < 1e-6,
            "{shape}: longest edge {longest}"
        );
    }
}

#[test]
fn fem_references_have_six_rigid_modes_and_converged_elastic_modes() {
    for shape in SHAPES {
        let r = validation::reference_json(shape);
        let levels = r["levels"].as_array().expect("levels");
        assert!(
            levels.len() >= 2,
            "{shape}: one tet level cannot show convergence"
        );
        let fine = frequencies(&levels[levels.len() - 1]);
        let coarse = frequencies(&levels[levels.len() - 2]);
        assert_eq!(fine.len(), 12, "{shape}");
        let first_elastic = fine[6];
        assert!(
            fine[5] < 1e-3 * first_elastic,
            "{shape}: rigid modes {:?}",
            &fine[..6]
        );
        for i in 6..6 + ELASTIC_MODES {
            let change = (coarse[i] - fine[i]).abs() / fine[i];
            assert!(
                change <= CONVERGED,
                "{shape} mode {i}: {:.3}% between levels",
                100.0 * change
            );
        }
        assert_eq!(
            validation::reference_hz(shape),
            fine[6..6 + ELASTIC_MODES].to_vec()
        );
    }
}

/// The ring (thick everywhere, the cheapest shape) at 250 kernels and ~5.5k IPs: every compared
/// mode within 2% of the FEM reference, and the worst-mode estimate at least the worst true
/// error (measured: true 0.13%, estimate 0.76%, docs/BENCHMARKS.md §17).
#[test]
fn cheap_ring_build_is_within_two_percent_and_its_estimate_does_not_under_report() {
    let report = validation::build("ring", Some(250), Some(0.03));
    let (errors, estimates) = validation::errors_and_estimates("ring", &report);
    assert_eq!(errors.len(), ELASTIC_MODES);
    for (i, e) in errors.iter().enumerate() {
        assert!(e.abs() <= 0.02, "ring mode {i}: {:+.2}%", 100.0 * e);
    }
    let h = Honesty::new(&errors, &estimates);
    assert!(
        h.worst_estimate >= h.worst_error && h.worst_estimate.is_finite(),
        "estimate {:.3}% under the true error {:.3}%",
        100.0 * h.worst_estimate,
        100.0 * h.worst_error
    );
}
