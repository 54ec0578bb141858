use super::*;
use pienerf_runtime::field::{Aabb, RadianceGrid};

/// An analytic density field for tests.
struct FnField<F> {
    f: F,
    bbox: Aabb,
}

impl<F: Fn(&Point3<f64>) -> f64 + Send + Sync> RadianceField for FnField<F> {
    fn density(&self, x: &Point3<f64>) -> f64 {
        if self.bbox.contains(x) {
            (self.f)(x)
        } else {
            0.0
        }
    }
    fn rgb(&self, _: &Point3<f64>) -> [f64; 3] {
        [0.5; 3]
    }
    fn bbox(&self) -> Aabb {
        self.bbox
    }
}

fn unit_box() -> Aabb {
    Aabb::new(Point3::origin(), Point3::new(1.0, 1.0, 1.0))
}

fn in_box(p: &Point3<f64>, lo: [f64; 3], hi: [f64; 3]) -> bool {
    (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a])
}

const LO: [f64; 3] = [0.13, 0.21, 0.33];
const HI: [f64; 3] = [0.87, 0.58, 0.71];

fn box_volume(lo: [f64; 3], hi: [f64; 3]) -> f64 {
    (0..3).map(|a| hi[a] - lo[a]).product()
}

fn box_field() -> FnField<impl Fn(&Point3<f64>) -> f64 + Send + Sync> {
    FnField {
        f: |p: &Point3<f64>| if in_box(p, LO, HI) { 1000.0 } else { 0.0 },
        bbox: unit_box(),
    }
}

#[test]
fn analytic_box_volume_positions_and_materials() {
    let opts = SamplingOptions {
        spacing: Some(0.05),
        scale: 2.0,
        ..Default::default()
    };
    let (ips, rep) = sample_field(&box_field(), &opts).unwrap();
    let exact = box_volume(LO, HI) * 8.0;
    let err = (rep.total_volume - exact).abs() / exact;
    println!(
        "analytic box: {} IPs, {} boundary, volume {:.6} vs {exact:.6} (rel err {err:.2e}), {:.3} s",
        ips.len(),
        rep.boundary_cells,
        rep.total_volume,
        rep.seconds
    );
    assert!(err < 0.005, "{err}");
    assert_eq!(rep.occupied_cells, ips.len());
    assert_eq!(rep.dims, [20, 20, 20]);
    let (mu, lambda) = opts.material.lame();
    for i in 0..ips.len() {
        let p = Point3::from(ips.position[i].map(|v| v / 2.0));
        assert!(in_box(&p, LO, HI), "{p:?}");
        let cuboid: f64 = ips.extent[i].iter().product();
        assert!((cuboid - ips.volume[i]).abs() < 1e-12 * ips.volume[i]);
        assert!(ips.volume[i] <= (0.1f64).powi(3) * (1.0 + 1e-12));
        assert_eq!(
            (ips.mu[i], ips.lambda[i], ips.density[i]),
            (mu, lambda, opts.material.density)
        );
    }
}

#[test]
fn box_shaped_grid_volume_within_half_a_percent() {
    // A 64³ grid with σ = 2·threshold in the cells of [0.25, 0.75]³ and 0 elsewhere: the
    // trilinear iso-surface σ = threshold passes through the faces of the cell block.
    let n = 64;
    let sigma_in = 2.0 * SamplingOptions::default().density_threshold();
    let mut density = vec![0.0f32; n * n * n];
    let inside = |i: usize| (16..48).contains(&i);
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                if inside(x) && inside(y) && inside(z) {
                    density[(z * n + y) * n + x] = sigma_in as f32;
                }
            }
        }
    }
    let grid = RadianceGrid::new([n; 3], unit_box(), density, vec![0.5; 3 * n * n * n]).unwrap();
    let opts = SamplingOptions {
        spacing: Some(1.0 / 30.0),
        ..Default::default()
    };
    let (_, rep) = sample_field(&grid, &opts).unwrap();
    let err = (rep.total_volume - 0.125).abs() / 0.125;
    println!(
        "grid box: {} IPs, volume {:.6} vs 0.125 (rel err {err:.2e}), {:.3} s",
        rep.occupied_cells, rep.total_volume, rep.seconds
    );
    assert!(err < 0.005, "{err}");
}

fn sphere_error(spacing: f64, boundary: usize) -> f64 {
    let r = 0.3;
    let field = FnField {
        f: move |p: &Point3<f64>| {
            if (p - Point3::new(0.5, 0.5, 0.5)).norm() < r {
                50.0
            } else {
                0.0
            }
        },
        bbox: unit_box(),
    };
    let opts = SamplingOptions {
        spacing: Some(spacing),
        boundary_subsamples: boundary,
        ..Default::default()
    };
    let exact = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
    (sample_field(&field, &opts).unwrap().1.total_volume - exact).abs() / exact
}

#[test]
fn sphere_volume_converges_with_spacing() {
    let errors: Vec<f64> = [0.2, 0.1, 0.05, 0.025]
        .iter()
        .map(|&h| sphere_error(h, 8))
        .collect();
    let plain: Vec<f64> = [0.2, 0.1, 0.05, 0.025]
        .iter()
        .map(|&h| sphere_error(h, 4))
        .collect();
    println!(
        "sphere rel. volume error, h = 0.2 0.1 0.05 0.025: refined {errors:?}, unrefined {plain:?}"
    );
    // At h = 0.2 (three cells across) the error is luck; from h = 0.1 on it falls.
    assert!(errors[2] < errors[1] && errors[3] < errors[1], "{errors:?}");
    assert!(errors[3] < 1e-3, "{errors:?}");
}

#[test]
fn thin_plate_on_the_lattice_keeps_its_volume() {
    // The validation plate: 1 × 0.6 × 0.04 m at a spacing of 3.1 cells through the thickness,
    // so both faces cut their cells at the same offset (0.57 of a cell) everywhere. A grid of
    // 8 × 8 × 8 sub-cell centres rounds that to 0.5 on both faces (4% of the volume lost).
    let hi = [1.0, 0.6, 0.04];
    let field = FnField {
        f: move |p: &Point3<f64>| if in_box(p, [0.0; 3], hi) { 1000.0 } else { 0.0 },
        bbox: Aabb::new(Point3::origin(), hi.into()),
    };
    let opts = SamplingOptions {
        spacing: Some(0.0128),
        ..Default::default()
    };
    let (_, rep) = sample_field(&field, &opts).unwrap();
    let err = (rep.total_volume - 0.024).abs() / 0.024;
    assert!(err < 0.002, "volume {} ({err:.2e})", rep.total_volume);
}

#[test]
fn pin_boxes_pin_exactly_the_ips_inside() {
    let pin = PinBox {
        min: [0.0, 0.0, 0.0],
        max: [0.3, 1.0, 1.0],
    };
    let opts = SamplingOptions {
        spacing: Some(0.04),
        scale: 0.5,
        pins: vec![pin],
        ..Default::default()
    };
    let (ips, _) = sample_field(&box_field(), &opts).unwrap();
    let pinned = ips.pinned.iter().filter(|p| **p).count();
    assert!(
        pinned > 10 && pinned < ips.len(),
        "{pinned} of {}",
        ips.len()
    );
    for (p, &is_pinned) in ips.position.iter().zip(&ips.pinned) {
        assert_eq!(pin.contains(p.map(|v| v / 0.5)), is_pinned);
    }
}

#[test]
fn specks_are_removed_and_reported() {
    let speck_lo = [0.02, 0.02, 0.02];
    let speck_hi = [0.08, 0.08, 0.08];
    let field = FnField {
        f: move |p: &Point3<f64>| {
            if in_box(p, LO, HI) || in_box(p, speck_lo, speck_hi) {
                1000.0
            } else {
                0.0
            }
        },
        bbox: unit_box(),
    };
    let base = SamplingOptions {
        spacing: Some(0.05),
        ..Default::default()
    };
    let (all, rep_all) = sample_field(&field, &base).unwrap();
    assert_eq!(rep_all.dropped_specks, 0);
    let opts = SamplingOptions {
        min_speck_fraction: Some(0.01),
        ..base
    };
    let (kept, rep) = sample_field(&field, &opts).unwrap();
    println!(
        "specks: dropped {} component(s), {} cells, volume {:.3e} (speck {:.3e})",
        rep.dropped_specks,
        rep.dropped_cells,
        rep.dropped_volume,
        box_volume(speck_lo, speck_hi)
    );
    assert_eq!(rep.dropped_specks, 1);
    assert_eq!(kept.len() + rep.dropped_cells, all.len());
    // The speck spans 1.2 cells, so its sampled volume is quantised at h/8 per face.
    assert!(
        (rep.dropped_volume - box_volume(speck_lo, speck_hi)).abs()
            < 0.2 * box_volume(speck_lo, speck_hi)
    );
    let in_speck = |p: &[f64; 3]| p.iter().all(|&c| c < 0.1);
    assert_eq!(
        all.position.iter().filter(|p| in_speck(p)).count(),
        rep.dropped_cells
    );
    assert!((rep.total_volume + rep.dropped_volume - rep_all.total_volume).abs() < 1e-12);
    assert!(kept.position.iter().all(|p| p[0] > 0.1));
}

#[test]
fn default_spacing_and_bad_settings() {
    let (_, rep) = sample_field(&box_field(), &SamplingOptions::default()).unwrap();
    assert_eq!(rep.spacing, 1.0 / DEFAULT_CELLS_ALONG_LONGEST as f64);
    let empty = FnField {
        f: |_: &Point3<f64>| 1.0,
        bbox: unit_box(),
    };
    let msg = sample_field(&empty, &SamplingOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        msg.contains("no occupied cells") && msg.contains("1.0000"),
        "{msg}"
    );
    let bad = [
        SamplingOptions {
            spacing: Some(0.0),
            ..Default::default()
        },
        SamplingOptions {
            spacing: Some(-1.0),
            ..Default::default()
        },
        SamplingOptions {
            spacing: Some(1e-4),
            ..Default::default()
        },
        SamplingOptions {
            threshold: 1.0,
            ..Default::default()
        },
        SamplingOptions {
            delta: 0.0,
            ..Default::default()
        },
        SamplingOptions {
            subsamples: 0,
            ..Default::default()
        },
        SamplingOptions {
            boundary_subsamples: 2,
            ..Default::default()
        },
        SamplingOptions {
            scale: f64::NAN,
            ..Default::default()
        },
        SamplingOptions {
            min_speck_fraction: Some(1.0),
            ..Default::default()
        },
        SamplingOptions {
            material: Material {
                poisson: 0.5,
                ..Default::default()
            },
            ..Default::default()
        },
        SamplingOptions {
            pins: vec![PinBox {
                min: [1.0; 3],
                max: [0.0; 3],
            }],
            ..Default::default()
        },
    ];
    for opts in bad {
        let err = sample_field(&box_field(), &opts).unwrap_err();
        assert!(matches!(err, Error::Invalid(_)), "{opts:?}: {err}");
    }
    let flat = FnField {
        f: |_: &Point3<f64>| 1000.0,
        bbox: Aabb::new(Point3::origin(), Point3::new(1.0, 0.0, 1.0)),
    };
    assert!(sample_field(&flat, &SamplingOptions::default()).is_err());
}

#[test]
fn thin_fin_cells_are_cut_and_the_block_is_not() {
    // A 0.4 m block with a fin 0.04 m (two cells) thick: under 2·κ·h = 0.08 m for κ = 2.
    let block = ([0.0; 3], [0.4, 0.4, 0.4]);
    let fin = ([0.4, 0.0, 0.18], [0.8, 0.4, 0.22]);
    let field = FnField {
        f: move |p: &Point3<f64>| {
            let inside = in_box(p, block.0, block.1) || in_box(p, fin.0, fin.1);
            if inside { 1000.0 } else { 0.0 }
        },
        bbox: Aabb::new(Point3::origin(), Point3::new(0.8, 0.4, 0.4)),
    };
    let plain = SamplingOptions {
        spacing: Some(0.02),
        ..Default::default()
    };
    let cut = SamplingOptions {
        refine_thin: Some(2.0),
        ..plain.clone()
    };
    let (before, rep_before) = sample_field(&field, &plain).unwrap();
    let (after, rep) = sample_field(&field, &cut).unwrap();
    let exact = box_volume(block.0, block.1) + box_volume(fin.0, fin.1);
    assert_eq!(rep_before.cut_cells, 0);
    assert!((rep.total_volume - exact).abs() < 0.005 * exact, "{rep:?}");
    assert!((rep.total_volume - rep_before.total_volume).abs() < 1e-3 * exact);
    let fin_cells = 20 * 20 * 2;
    assert!(
        (fin_cells * 9 / 10..fin_cells + fin_cells / 4).contains(&rep.cut_cells),
        "{} cut",
        rep.cut_cells
    );
    assert_eq!(after.len(), before.len() + 7 * rep.cut_cells);
    // The block is never cut (a few fin corner cells, whose chords run diagonally, are not).
    let small = (0.01f64).powi(3) * (1.0 + 1e-9);
    for (p, &v) in after.position.iter().zip(&after.volume) {
        if p[0] < 0.36 {
            assert!(v > small, "block IP at {p:?} has volume {v}");
        }
    }
}
