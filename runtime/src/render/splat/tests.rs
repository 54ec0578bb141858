use nalgebra::{Point3, Rotation3, Vector3};

use super::bind::SplatBinding;
use super::*;
use crate::field::gaussians::SH_C0;
use crate::math::rng::SplitMix64;
use crate::warp::testing::{ball_lattice, deformed_ips, twist};

fn splat(position: [f64; 3], sigma: [f64; 3], opacity: f64, rgb: [f64; 3]) -> Splat {
    Splat {
        position,
        log_scale: sigma.map(f64::ln),
        rotation: [1.0, 0.0, 0.0, 0.0],
        opacity_logit: (opacity / (1.0 - opacity)).ln(),
        f_dc: rgb.map(|c| (c - 0.5) / SH_C0),
        sh_degree: 0,
        sh_rest: [[0.0; 3]; SH_REST],
    }
}

fn front_camera(w: usize, h: usize) -> Camera {
    Camera::look_at(
        Point3::new(0.0, 0.0, 4.0),
        Point3::origin(),
        Vector3::y(),
        0.7,
        w,
        h,
    )
}

#[test]
fn one_splat_has_the_ewa_footprint_and_alpha() {
    let cam = front_camera(64, 48);
    let s = 0.05;
    let cloud = SplatCloud::new(&[splat([0.2, 0.1, 0.0], [s; 3], 0.8, [1.0, 0.0, 0.25])]).unwrap();
    let img = render_image(&cloud, &cloud.at_rest(), &cam, &SplatOptions::default());
    let f = cam.focal();
    // Projected centre and standard deviation (pixels), plus the dilation.
    let (u, w) = (32.0 + f * 0.2 / 4.0, 24.0 - f * 0.1 / 4.0);
    // Σ₂ = s² J Jᵀ + 0.3 I with J at camera-space (0.2, 0.1, −4).
    let (t, vx, vy) = (4.0, 0.2, 0.1);
    let j0 = [f / t, 0.0, f * vx / (t * t)];
    let j1 = [0.0, -f / t, -f * vy / (t * t)];
    let dot = |a: &[f64; 3], b: &[f64; 3]| s * s * (a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
    let (a, b, c) = (
        dot(&j0, &j0) + DILATION as f64,
        dot(&j0, &j1),
        dot(&j1, &j1) + DILATION as f64,
    );
    let det = a * c - b * b;
    let pixel = |i: usize, j: usize| {
        let (du, dw) = (i as f64 + 0.5 - u, j as f64 + 0.5 - w);
        let q = (c * du * du - 2.0 * b * du * dw + a * dw * dw) / det;
        let a = if q <= 9.0 {
            (0.8 * (-0.5 * q).exp()).min(0.99)
        } else {
            0.0
        };
        let a = if a < 1.0 / 255.0 { 0.0 } else { a };
        [a + (1.0 - a), 1.0 - a, 0.25 * a + (1.0 - a)]
    };
    let mut worst = 0.0f64;
    for j in 0..48 {
        for i in 0..64 {
            let e = pixel(i, j);
            for (c, ec) in e.iter().enumerate() {
                worst = worst.max((img.rgb[(j * 64 + i) * 3 + c] as f64 - ec).abs());
            }
        }
    }
    assert!(worst < 1e-5, "{worst}");
    // The darkest green is at the projected centre.
    let g = |i: usize, j: usize| img.rgb[(j * 64 + i) * 3 + 1];
    let (ci, cj) = (u.floor() as usize, w.floor() as usize);
    assert!(g(ci, cj) < 0.3 && g(ci + 4, cj) > g(ci, cj));
}

#[test]
fn nearer_splats_cover_farther_ones_and_opaque_pixels_stop() {
    let cam = front_camera(32, 32);
    let disk =
        |z: f64, opacity: f64, rgb: [f64; 3]| splat([0.0, 0.0, z], [3.0, 3.0, 0.01], opacity, rgb);
    // Front to back: red α = 0.99 (T = 0.01), blue α = 0.6 (T = 0.004), green α = 0.99
    // (T = 4e-5 < 1e-4: the pixel stops), then a black splat that must not be reached.
    let layers = [
        disk(1.0, 0.999, [1.0, 0.0, 0.0]),
        disk(0.5, 0.6, [0.0, 0.0, 1.0]),
        disk(0.0, 0.999, [0.0, 1.0, 0.0]),
        disk(-0.5, 0.999, [0.0, 0.0, 0.0]),
    ];
    let t_end = 0.01 * 0.4 * 0.01;
    let expect = [0.99 + t_end, 0.01 * 0.4 * 0.99 + t_end, 0.01 * 0.6 + t_end];
    for order in [[0, 1, 2, 3], [3, 2, 1, 0], [2, 0, 3, 1]] {
        let cloud = SplatCloud::new(&order.map(|k| layers[k])).unwrap();
        let img = render_image(&cloud, &cloud.at_rest(), &cam, &SplatOptions::default());
        let centre = &img.rgb[(16 * 32 + 16) * 3..(16 * 32 + 16) * 3 + 3];
        for c in 0..3 {
            assert!(
                (centre[c] as f64 - expect[c]).abs() < 1e-5,
                "{centre:?} {expect:?}"
            );
        }
    }
}

#[test]
fn sh_basis_is_orthonormal_on_the_sphere() {
    // Monte-Carlo Gram matrix of the 16 functions: 4π·mean(Y_a Y_b) ≈ δ_ab.
    let mut rng = SplitMix64::new(3);
    let n = 200_000;
    let mut gram = [[0.0f64; SH_COEFFS]; SH_COEFFS];
    for _ in 0..n {
        let v = Vector3::new(rng.normal(), rng.normal(), rng.normal()).normalize();
        let b = sh::basis([v.x as f32, v.y as f32, v.z as f32], 3);
        for a in 0..SH_COEFFS {
            for c in 0..SH_COEFFS {
                gram[a][c] += b[a] as f64 * b[c] as f64;
            }
        }
    }
    let scale = 4.0 * std::f64::consts::PI / n as f64;
    for (a, row) in gram.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            let e = if a == c { 1.0 } else { 0.0 };
            assert!((v * scale - e).abs() < 0.03, "({a}, {c}): {}", v * scale);
        }
    }
}

#[test]
fn polar_rotation_recovers_the_rotation_of_a_stretch() {
    let r = Rotation3::from_axis_angle(
        &nalgebra::Unit::new_normalize(Vector3::new(1.0, 2.0, 0.5)),
        1.1,
    );
    let sym = nalgebra::Matrix3::new(1.3, 0.2, 0.1, 0.2, 0.8, -0.05, 0.1, -0.05, 1.1);
    let f = r.matrix() * sym;
    let ff: [f32; 9] = std::array::from_fn(|i| f[(i / 3, i % 3)] as f32);
    let got = sh::polar_rotation(&ff).unwrap();
    for i in 0..9 {
        assert!(
            (got[i] as f64 - r.matrix()[(i / 3, i % 3)]).abs() < 1e-5,
            "{got:?}"
        );
    }
    assert!(sh::polar_rotation(&[0.0; 9]).is_none());
}

/// A cloud with view-dependent colour (degree 3), random splats in a ball.
fn sh_cloud(n: usize, seed: u64) -> Vec<Splat> {
    let mut rng = SplitMix64::new(seed);
    (0..n)
        .map(|_| {
            let p = [rng.symmetric(), rng.symmetric(), rng.symmetric()].map(|v| 0.6 * v);
            let mut s = splat(p, [0.04, 0.03, 0.01], 0.7, [0.5, 0.4, 0.3]);
            s.rotation = [rng.normal(), rng.normal(), rng.normal(), rng.normal()];
            s.sh_degree = 3;
            for band in s.sh_rest.iter_mut() {
                *band = [rng.symmetric(), rng.symmetric(), rng.symmetric()].map(|v| 0.4 * v);
            }
            s
        })
        .collect()
}

#[test]
fn a_rigid_rotation_with_the_camera_leaves_the_image_unchanged() {
    // Rotating the object and the camera together: the view direction seen from each splat is
    // the rest one only if the SH direction is rotated back by R (highlights follow the object).
    let cloud = SplatCloud::new(&sh_cloud(400, 5)).unwrap();
    let cam = front_camera(48, 48);
    let rest = render_image(&cloud, &cloud.at_rest(), &cam, &SplatOptions::default());
    let rot = Rotation3::from_axis_angle(&Vector3::y_axis(), 0.9);
    let moved = DeformedSplats {
        position: cloud
            .position
            .iter()
            .map(|p| {
                let q = rot * Vector3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect(),
        f: vec![std::array::from_fn(|i| rot[(i / 3, i % 3)] as f32); cloud.len()],
    };
    let mut turned = cam;
    turned.position = rot * cam.position;
    turned.rotation = rot.matrix() * cam.rotation;
    let img = render_image(&cloud, &moved, &turned, &SplatOptions::default());
    let psnr = crate::render::psnr(rest.mse(&img));
    assert!(psnr > 60.0, "{psnr}");
    // Without the rotation of the SH direction the colours would differ.
    let unrotated = DeformedSplats {
        f: vec![IDENTITY; cloud.len()],
        ..moved.clone()
    };
    let mut wrong = render_image(&cloud, &unrotated, &turned, &SplatOptions::default());
    // (F = I also leaves the covariances unrotated: compare colour only where both cover.)
    wrong
        .rgb
        .iter_mut()
        .zip(&img.rgb)
        .for_each(|(a, b)| *a -= b);
    assert!(wrong.rgb.iter().any(|v| v.abs() > 0.05));
}

#[test]
fn binding_is_exact_at_rest_and_follows_a_twist() {
    let h = 0.1;
    let lattice = ball_lattice(h);
    let splats: Vec<[f32; 3]> = sh_cloud(2000, 9)
        .iter()
        .map(|s| s.position.map(|v| v as f32))
        .collect();
    let mut b = SplatBinding::new(&lattice, &splats).unwrap();
    let rest: Vec<_> = lattice
        .iter()
        .map(|&p| {
            crate::warp::deformer::DeformedIp::new(
                p,
                p,
                &[[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
                &[[[0.0; 3]; 3]; 3],
            )
        })
        .collect();
    let mut out = DeformedSplats::default();
    b.apply(&b.gather(&rest), &mut out);
    assert_eq!(out.position, splats);
    assert!(out.f.iter().all(|f| *f == IDENTITY));
    let rate = 1.0;
    let map = twist(rate);
    let ips = deformed_ips(&lattice, &map);
    b.apply(&b.gather(&ips), &mut out);
    let (mut worst_x, mut worst_f) = (0.0f64, 0.0f64);
    for (i, s) in splats.iter().enumerate() {
        let (x, f, _) = map(s.map(f64::from));
        for c in 0..3 {
            worst_x = worst_x.max((out.position[i][c] as f64 - x[c]).abs());
            for (j, fj) in f[c].iter().enumerate() {
                worst_f = worst_f.max((out.f[i][3 * c + j] as f64 - fj).abs());
            }
        }
    }
    // Third-order Taylor remainders: |x| ~ rate³ h³, |F| ~ rate³ h².
    assert!(worst_x < 2e-3 && worst_f < 3e-2, "{worst_x} {worst_f}");
    assert!(worst_x > 0.0);
}

#[test]
fn fast_exp_matches_the_library_on_the_footprint_range() {
    let worst = (0..=10_000)
        .map(|i| -5.0 * i as f32 / 10_000.0)
        .map(|x| ((composite::exp_neg(x) - x.exp()) / x.exp()).abs())
        .fold(0.0f32, f32::max);
    assert!(worst < 1e-6, "{worst}");
}

/// The AVX2 row kernel composites the same pixels as the portable one (where the CPU has it):
/// random splats over random partly stopped rows, every pixel and the stopped bits compared.
#[cfg(target_arch = "x86_64")]
#[test]
fn the_avx2_row_kernel_matches_the_scalar_one() {
    use composite::{Kernel, RowSplat, TilePixels, row_avx2, row_scalar};
    if Kernel::detect() != Kernel::Avx2 {
        return;
    }
    let mut rng = SplitMix64::new(11);
    let mut u = |lo: f64, hi: f64| (lo + (hi - lo) * rng.uniform()) as f32;
    let mut px = TilePixels::default();
    let (mut blended, mut worst) = (0usize, 0.0f32);
    for case in 0..2000 {
        if case % 50 == 0 {
            px = TilePixels::default();
        }
        let s = RowSplat {
            dx0: u(-16.0, 1.0),
            a: u(0.02, 1.5),
            by: u(-2.0, 2.0),
            qy: u(0.0, 6.0),
            cut: 9.0,
            opacity: u(0.0, 1.0),
            colour: [u(0.0, 1.0), u(0.0, 1.0), u(0.0, 1.0)],
        };
        let (lo, hi) = {
            let (a, b) = (u(0.0, 15.99) as usize, u(0.0, 15.99) as usize);
            (a.min(b), a.max(b))
        };
        let ly = u(0.0, 15.99) as usize;
        let before = px.trans;
        let mut scalar = px.clone();
        let bits_scalar = row_scalar(&mut scalar, ly, lo, hi, &s);
        // SAFETY: the CPU has AVX2 and FMA (checked above).
        let bits_avx2 = unsafe { row_avx2(&mut px, ly, lo, hi, &s) };
        let span = (lo..=hi).fold(0u32, |m, lx| m | (1 << lx));
        assert_eq!(bits_scalar, bits_avx2 & span, "case {case}");
        for k in 0..TILE * TILE {
            let pairs = [(scalar.trans[k], px.trans[k])]
                .into_iter()
                .chain((0..3).map(|c| (scalar.rgb[c][k], px.rgb[c][k])));
            for (a, b) in pairs {
                worst = worst.max((a - b).abs());
            }
        }
        blended += (0..TILE * TILE)
            .filter(|&k| scalar.trans[k] < before[k])
            .count();
        px = scalar;
    }
    assert!(worst < 1e-5, "{worst}");
    assert!(blended > 0);
}

/// The 8-lane AVX2 projection gives the portable one's splats (where the CPU has it): a
/// deformed cloud with SH degree 3 (F stretched and sheared, some splats behind the camera
/// or off screen), the same splats culled, the same depths, the same boxes but for a few
/// edges, the rest to f32 rounding.
#[test]
fn the_avx2_projection_matches_the_portable_one() {
    if composite::Kernel::detect() == composite::Kernel::Scalar {
        return;
    }
    let cloud = SplatCloud::new(&sh_cloud(3001, 9)).unwrap();
    let mut rng = SplitMix64::new(4);
    let mut deformed = cloud.at_rest();
    for (p, f) in deformed.position.iter_mut().zip(&mut deformed.f) {
        *p = p.map(|x| 6.0 * x);
        *f = std::array::from_fn(|k| IDENTITY[k] + 0.4 * rng.symmetric() as f32);
    }
    let cam = front_camera(96, 80);
    let (mut scalar, mut avx2) = (Vec::new(), Vec::new());
    project::project_with(
        composite::Kernel::Scalar,
        &cloud,
        &deformed,
        &cam,
        &mut scalar,
    );
    project::project_with(
        composite::Kernel::detect(),
        &cloud,
        &deformed,
        &cam,
        &mut avx2,
    );
    let close = |a: f32, b: f32| (a - b).abs() <= 1e-4 * (1.0 + a.abs().max(b.abs()));
    let (mut visible, mut boxes) = (0, 0);
    for (s, v) in scalar.iter().zip(&avx2) {
        assert_eq!(s.is_visible(), v.is_visible(), "{s:?} {v:?}");
        if !s.is_visible() {
            continue;
        }
        visible += 1;
        // The sort key is bit for bit the same (near-equal depths keep their order).
        assert_eq!(s.depth, v.depth);
        boxes += usize::from([s.x0, s.x1, s.y0, s.y1] != [v.x0, v.x1, v.y0, v.y1]);
        let fields = |p: &Projected| {
            let mut f = vec![p.opacity, p.cut, p.depth];
            f.extend(p.mean.iter().chain(&p.conic).chain(&p.colour));
            f
        };
        for (a, b) in fields(s).into_iter().zip(fields(v)) {
            assert!(close(a, b), "{s:?} {v:?}");
        }
    }
    assert!(visible > 500, "{visible}");
    // A box edge may move by a pixel where the ellipse ends at a pixel centre to rounding.
    assert!(boxes * 100 <= visible, "{boxes} of {visible}");
}
