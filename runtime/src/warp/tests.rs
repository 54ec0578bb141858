//! Tests of the warp: round trips through analytic deformations, the local maps, the
//! candidate search against brute force, the deformer's layout, and the throughput bench.

use nalgebra::Vector3;

use super::deformer::{Deformer, rest_ips};
use super::local_map::solve3;
use super::*;
use crate::math::fd::{approximate_jacobian, relative_error};
use crate::model::state::State;
use crate::model::testing::synthetic;

/// Position, F[c][j] and ∇F[c][j][l] of a deformation at one rest point.
type Jet = ([f64; 3], [[f64; 3]; 3], [[[f64; 3]; 3]; 3]);
/// An analytic deformation: its jet at rest point X.
type Map = dyn Fn([f64; 3]) -> Jet;

/// IPs on a regular lattice of spacing h filling the unit ball.
fn ball_lattice(h: f64) -> Vec<[f64; 3]> {
    let n = (1.0 / h).ceil() as i32;
    let mut out = Vec::new();
    for i in -n..=n {
        for j in -n..=n {
            for k in -n..=n {
                let p = [i as f64 * h, j as f64 * h, k as f64 * h];
                if p.iter().map(|v| v * v).sum::<f64>() <= 1.0 {
                    out.push(p);
                }
            }
        }
    }
    out
}

fn deform(points: &[[f64; 3]], map: &Map) -> Vec<DeformedIp> {
    points
        .iter()
        .map(|&p| {
            let (x, f, gf) = map(p);
            DeformedIp::new(x, p, &f, &gf)
        })
        .collect()
}

/// Twist about the y axis by `rate` radians per unit height: smooth, not polynomial.
fn twist(rate: f64) -> impl Fn([f64; 3]) -> Jet {
    move |p: [f64; 3]| {
        let [x, y, z] = p;
        let (s, c) = (rate * y).sin_cos();
        let pos = [c * x + s * z, y, -s * x + c * z];
        // ∂/∂y of (c, s) = rate (−s, c).
        let f = [
            [c, rate * (-s * x + c * z), s],
            [0.0, 1.0, 0.0],
            [-s, rate * (-c * x - s * z), c],
        ];
        let r2 = rate * rate;
        let mut g = [[[0.0; 3]; 3]; 3];
        // Row 0: F00 = c, F01 = rate(−s x + c z), F02 = s.
        g[0][0][1] = -rate * s;
        g[0][1][0] = -rate * s;
        g[0][1][1] = r2 * (-c * x - s * z);
        g[0][1][2] = rate * c;
        g[0][2][1] = rate * c;
        // Row 2: F20 = −s, F21 = rate(−c x − s z), F22 = c.
        g[2][0][1] = -rate * c;
        g[2][1][0] = -rate * c;
        g[2][1][1] = r2 * (s * x - c * z);
        g[2][1][2] = -rate * s;
        g[2][2][1] = -rate * s;
        (pos, f, g)
    }
}

/// A quadratic map x = X + A X + ½ B(X, X), with a B not symmetric in (c, j).
fn quadratic_map(p: [f64; 3]) -> Jet {
    let a = [[0.1, 0.05, 0.0], [0.0, -0.1, 0.08], [0.03, 0.0, 0.12]];
    let mut b = [[[0.0; 3]; 3]; 3];
    b[0][1][1] = 0.4; // x bends with y²
    b[1][0][2] = 0.3; // y gains x·z
    b[1][2][0] = 0.3;
    b[2][0][0] = -0.25;
    let mut x = p;
    let mut f = [[0.0; 3]; 3];
    for c in 0..3 {
        for j in 0..3 {
            x[c] += a[c][j] * p[j];
            f[c][j] = if c == j { 1.0 } else { 0.0 } + a[c][j];
            for l in 0..3 {
                x[c] += 0.5 * b[c][j][l] * p[j] * p[l];
                f[c][j] += b[c][j][l] * p[l];
            }
        }
    }
    (x, f, b)
}

/// Largest |warp(map(X)) − X| over quasi-random X inside the ball, with IP spacing 0.08
/// (25 IPs across, about Spot's density).
fn round_trip_error(map: &Map, kind: WarpKind, grad_transform: Option<fn(&mut DeformedIp)>) -> f64 {
    let h = 0.08;
    let pts = ball_lattice(h);
    let mut ips = deform(&pts, map);
    if let Some(t) = grad_transform {
        ips.iter_mut().for_each(t);
    }
    let warp = Warp::new(&ips, h, WarpOptions::with_kind(kind)).unwrap();
    let mut worst: f64 = 0.0;
    let mut checked = 0;
    for i in 0..400 {
        // Quasi-random rest points inside the radius-0.8 ball.
        let t = i as f64;
        let rest = [
            0.8 * (t * 0.618_034).fract() - 0.4,
            0.8 * (t * 0.414_214).fract() - 0.4,
            0.8 * (t * 0.732_051).fract() - 0.4,
        ];
        let x = map(rest).0;
        let back = warp
            .warp(&Point3::from(x))
            .expect("interior point explained");
        worst = worst.max((back - Point3::from(rest)).norm());
        checked += 1;
    }
    assert_eq!(checked, 400);
    worst
}

#[test]
fn quadratic_round_trip_is_within_1e_5_of_the_object_size() {
    // Object size: the unit ball's diameter, 2; the benchmark's twist, 60° over the height.
    let size = 2.0;
    let tw = twist(std::f64::consts::FRAC_PI_3 / size);
    let quad = round_trip_error(&tw, WarpKind::Quadratic, None);
    let lin = round_trip_error(&tw, WarpKind::Linear, None);
    assert!(quad < 1e-5 * size, "quadratic twist round trip {quad}");
    assert!(
        lin > 10.0 * quad,
        "linear {lin} should be much worse than {quad}"
    );
    let exact = round_trip_error(&quadratic_map, WarpKind::Quadratic, None);
    assert!(exact < 1e-6 * size, "quadratic map round trip {exact}");
}

#[test]
fn transposing_the_grad_f_slices_breaks_the_round_trip() {
    // Swap the first two indices, ∇F[c][j][l] ↔ ∇F[j][c][l]: a producer that wrote the
    // gradient of Fᵀ. The quadratic map's B is not symmetric in (c, j), so it must show.
    fn transpose(ip: &mut DeformedIp) {
        let g = ip.grad_f;
        for c in 0..3 {
            for j in 0..3 {
                for l in 0..3 {
                    ip.grad_f[9 * c + 3 * j + l] = g[9 * j + 3 * c + l];
                }
            }
        }
    }
    let good = round_trip_error(&quadratic_map, WarpKind::Quadratic, None);
    let bad = round_trip_error(&quadratic_map, WarpKind::Quadratic, Some(transpose));
    assert!(good < 1e-6, "{good}");
    assert!(
        bad > 1e3 * good && bad > 1e-4,
        "transposed slices gave {bad}"
    );
}

#[test]
fn solve3_inverts_and_refuses_singular_matrices() {
    let a = [[2.0, 0.3, -1.0], [0.1, 1.5, 0.4], [0.7, -0.2, 3.0]];
    let x = [0.3, -1.2, 0.8];
    let b: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| a[i][j] * x[j]).sum());
    let s = solve3(&a, b).unwrap();
    assert!((0..3).all(|i| (s[i] - x[i]).abs() < 1e-14), "{s:?}");
    assert!(solve3(&[[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 0.0]], b).is_none());
}

#[test]
fn newton_jacobian_matches_finite_differences() {
    let (x, f, g) = quadratic_map([0.3, -0.2, 0.5]);
    let ip = WarpIp::new(&DeformedIp::new(x, [0.3, -0.2, 0.5], &f, &g));
    let d = [0.05, -0.03, 0.02];
    let q = [0.04, 0.01, -0.06];
    let (_, jac) = ip.residual_and_jacobian(q, d);
    let fd = approximate_jacobian(
        |q| ip.residual_and_jacobian([q[0], q[1], q[2]], d).0.to_vec(),
        &q,
        1e-5,
    );
    let exact: Vec<f64> = jac.iter().flatten().copied().collect();
    assert!(relative_error(&exact, &fd, 1e-12) < 1e-8);
}

#[test]
fn rest_state_maps_every_kind_to_the_identity_and_far_points_to_empty() {
    let pts = ball_lattice(0.1);
    let eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let ips = deform(&pts, &move |p| (p, eye, [[[0.0; 3]; 3]; 3]));
    for kind in WarpKind::ALL {
        let warp = Warp::new(&ips, 0.1, WarpOptions::with_kind(kind)).unwrap();
        for p in [[0.1234, -0.5, 0.3], [0.0, 0.0, 0.0], [0.7, 0.1, 0.66]] {
            let x = Point3::from(p);
            assert_eq!(warp.warp(&x), Some(x), "{kind:?}");
        }
        // Beyond reach of every IP: empty, never the origin.
        assert_eq!(warp.warp(&Point3::new(1.3, 0.0, 0.0)), None);
        assert_eq!(warp.warp(&Point3::new(50.0, 0.0, 0.0)), None);
    }
}

#[test]
fn nearest_search_agrees_with_brute_force() {
    let pts = ball_lattice(0.13);
    let tw = twist(1.0);
    let ips = deform(&pts, &tw);
    let warp = Warp::new(&ips, 0.13, WarpOptions::default()).unwrap();
    let hash = &warp.hash;
    for i in 0..200 {
        let t = i as f64;
        let p = [
            2.4 * (t * 0.618_034).fract() - 1.2,
            2.4 * (t * 0.414_214).fract() - 1.2,
            2.4 * (t * 0.732_051).fract() - 1.2,
        ];
        let mut near = [(0u32, 0.0); 3];
        let n = hash.nearest(p, 3, &mut near);
        let mut brute: Vec<f64> = hash
            .position
            .iter()
            .zip(&hash.radius)
            .map(|(q, &r)| ((0..3).map(|a| (p[a] - q[a] as f64).powi(2)).sum::<f64>(), r))
            .filter(|&(d2, r)| d2 < r * r)
            .map(|(d2, _)| d2)
            .collect();
        let r = warp.search_radius();
        brute.sort_by(f64::total_cmp);
        brute.truncate(3);
        let got: Vec<f64> = near[..n].iter().map(|v| v.1).collect();
        // Selection runs in f32: equal up to f32 rounding of the squared distances.
        assert_eq!(got.len(), brute.len(), "at {p:?}");
        for (g, b) in got.iter().zip(&brute) {
            assert!(
                (g - b).abs() <= 1e-6 * r * r,
                "at {p:?}: {got:?} vs {brute:?}"
            );
        }
    }
}

#[test]
fn deformer_matches_the_model_layout_and_the_rigid_frame() {
    let model = synthetic(30, 10, 4);
    let elastic = 10 - model.modes.rigid_modes;
    let mut state = State::at_rest(elastic, model.rigid.center_of_mass);
    state.z = vec![0.3, -0.2, 0.0, 0.5];
    state.frame.translation = [1.0, 2.0, 3.0];
    let q = nalgebra::UnitQuaternion::from_euler_angles(0.2, -0.4, 0.9);
    state.frame.set_rotation(&q);
    let ips = Deformer::new(&model).deform(&state).unwrap();
    let rot = q.to_rotation_matrix().into_inner();
    let k = 7;
    let first = model.modes.rigid_modes;
    let zs = &state.z;
    let u: Vector3<f64> = Vector3::from_fn(|c, _| {
        (0..zs.len())
            .map(|m| zs[m] * model.modes.displacement(k, first + m)[c] as f64)
            .sum()
    });
    let com = Vector3::from(model.rigid.center_of_mass);
    let x = Vector3::new(1.0, 2.0, 3.0)
        + rot * (Vector3::from(model.ips.position[k]) + u / model.scale - com);
    for a in 0..3 {
        assert!((ips[k].position[a] as f64 - x[a]).abs() < 1e-5);
    }
    // ∇F[c][j][l] = scale Σ_a R[c][a] Σ_m z_m H[a][j][l], index 9c + 3j + l.
    let (c, j, l) = (2, 0, 1);
    let want: f64 = (0..3)
        .map(|a| {
            rot[(c, a)]
                * (0..zs.len())
                    .map(|m| zs[m] * model.modes.hessian(k, first + m)[9 * a + 3 * j + l] as f64)
                    .sum::<f64>()
        })
        .sum::<f64>()
        * model.scale;
    assert!((ips[k].grad_f[9 * c + 3 * j + l] as f64 - want).abs() < 1e-5);
    // Too many coordinates is an error, not a panic.
    state.z = vec![0.0; elastic + 1];
    assert!(Deformer::new(&model).deform(&state).is_err());
}

/// Throughput of each warp on a Spot-sized problem (≈14k IPs in a ball, twist 60° over the
/// height, samples inside the object), all threads. Run with
/// `cargo test --release -p pienerf-runtime --lib bench_warp_throughput -- --ignored --nocapture`.
#[test]
#[ignore]
fn bench_warp_throughput() {
    let h = 0.066;
    let pts = ball_lattice(h);
    let tw = twist(std::f64::consts::FRAC_PI_3 / 2.0);
    let ips = deform(&pts, &tw);
    // Samples along parallel rays through the deformed ball, as a renderer takes them
    // (step h/8, ray spacing h/2), kept where they are inside the object.
    let mut samples: Vec<Point3<f64>> = Vec::new();
    let n = (2.0 / (0.5 * h)) as i32;
    for i in 0..n {
        for j in 0..n {
            let (x, y) = (
                -1.0 + (i as f64 + 0.5) * 0.5 * h,
                -1.0 + (j as f64 + 0.5) * 0.5 * h,
            );
            let mut z = -1.0;
            while z < 1.0 {
                if x * x + y * y + z * z < 0.95 {
                    samples.push(Point3::new(x, y, z));
                }
                z += h / 8.0;
            }
        }
    }
    for kind in WarpKind::ALL {
        let t = std::time::Instant::now();
        let warp = Warp::new(&ips, h, WarpOptions::with_kind(kind)).unwrap();
        let build = t.elapsed().as_secs_f64();
        let t = std::time::Instant::now();
        let hits: usize = samples
            .par_chunks(4096)
            .map(|c| c.iter().filter(|x| warp.warp(x).is_some()).count())
            .sum();
        let secs = t.elapsed().as_secs_f64();
        let hash = &warp.hash;
        let scanned: usize = samples[..10_000]
            .iter()
            .filter_map(|x| hash.grid.layout().flat_of([x.x, x.y, x.z]))
            .map(|c| hash.grid.entries(c).len())
            .sum();
        eprintln!(
            "{:9} {} IPs, {:.1} candidates/query: build {:.1} ms, {:.2} M points/s on {} threads ({hits} explained)",
            kind.name(),
            ips.len(),
            scanned as f64 / 1e4,
            build * 1e3,
            samples.len() as f64 / secs / 1e6,
            rayon::current_num_threads()
        );
    }
}

#[test]
fn warp_options_are_validated() {
    let ips = rest_ips(&synthetic(10, 6, 1));
    assert!(Warp::new(&ips, 0.0, WarpOptions::default()).is_err());
    let bad = WarpOptions {
        neighbours: 4,
        ..WarpOptions::default()
    };
    assert!(Warp::new(&ips, 0.1, bad).is_err());
    assert!(Warp::new(&[], 0.1, WarpOptions::default()).is_err());
    assert_eq!("linear".parse::<WarpKind>(), Ok(WarpKind::Linear));
    assert!("cubic".parse::<WarpKind>().is_err());
}
