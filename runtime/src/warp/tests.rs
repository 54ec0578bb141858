//! Tests of the warp: round trips through analytic deformations, the local maps, the
//! candidate search against brute force and the deformer's layout.

use nalgebra::Vector3;

use super::deformer::{Deformer, rest_ips};
use super::local_map::solve3;
use super::testing::{Jet, Map, ball_lattice, deformed_ips, twist};
use super::*;
use crate::math::fd::{approximate_jacobian, relative_error};
use crate::model::state::State;
use crate::model::testing::synthetic;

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
    let mut ips = deformed_ips(&pts, map);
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
    let ips = deformed_ips(&pts, &move |p| (p, eye, [[[0.0; 3]; 3]; 3]));
    for kind in WarpKind::ALL {
        let warp = Warp::new(&ips, 0.1, WarpOptions::with_kind(kind)).unwrap();
        for p in [[0.1234, -0.5, 0.3], [0.0, 0.0, 0.0], [0.7, 0.1, 0.66]] {
            let x = Point3::from(p);
            assert_eq!(warp.warp(&x), Some(x), "{kind:?}");
        }
        // Beyond reach of every IP: empty, never the origin.
        assert_eq!(warp.warp(&Point3::new(1.3, 0.0, 0.0)), None);
        assert_eq!(warp.warp(&Point3::new(50.0, 0.0, 0.0)), None);
        assert_eq!(warp.candidate_count(&Point3::new(50.0, 0.0, 0.0)), 0);
    }
}

#[test]
fn nearest_search_agrees_with_brute_force() {
    let pts = ball_lattice(0.13);
    let tw = twist(1.0);
    let ips = deformed_ips(&pts, &tw);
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
            .ips
            .iter()
            .map(|ip| ip.position)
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
        assert!(warp.candidate_count(&Point3::from(p)) >= n);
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

/// The f32 selection of a full scan: the `k` nearest IPs with `d² < r²`, ties to the
/// lower index, over every IP.
fn brute_force_selection(warp: &Warp, p: [f64; 3], k: usize) -> Vec<u32> {
    let pf = p.map(|v| v as f32);
    let mut all: Vec<(f32, u32)> = warp
        .hash
        .ips
        .iter()
        .map(|ip| ip.position)
        .zip(&warp.hash.radius)
        .enumerate()
        .filter_map(|(i, (q, &r))| {
            let d2: f32 = (0..3).map(|a| (pf[a] - q[a]) * (pf[a] - q[a])).sum();
            (d2 < (r * r) as f32).then_some((d2, i as u32))
        })
        .collect();
    all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    all.iter().take(k).map(|v| v.1).collect()
}

#[test]
fn early_exit_selects_exactly_what_a_full_scan_selects() {
    let h = 0.08;
    let pts = ball_lattice(h);
    for (map, name) in [(twist(1.0), "twist"), (twist(0.0), "rest")] {
        let ips = deformed_ips(&pts, &map);
        for k in 1..=MAX_NEIGHBOURS {
            let opts = WarpOptions {
                neighbours: k,
                ..WarpOptions::default()
            };
            let warp = Warp::new(&ips, h, opts).unwrap();
            let (mut read, mut listed) = (0, 0);
            for i in 0..4000 {
                let t = i as f64;
                let p = [
                    2.2 * (t * 0.618_034).fract() - 1.1,
                    2.2 * (t * 0.414_214).fract() - 1.1,
                    2.2 * (t * 0.732_051).fract() - 1.1,
                ];
                let mut near = [(0u32, 0.0); 3];
                let n = warp.hash.nearest(p, k, &mut near);
                let got: Vec<u32> = near[..n].iter().map(|v| v.0).collect();
                assert_eq!(
                    got,
                    brute_force_selection(&warp, p, k),
                    "{name}, k {k}, {p:?}"
                );
                read += warp.candidate_count(&Point3::from(p));
                listed += warp.list_length(&Point3::from(p));
            }
            assert!(
                4 * read < 3 * listed,
                "{name}, k {k}: read {read} of {listed} entries"
            );
        }
    }
}

#[test]
fn empty_runs_cover_only_unexplained_points() {
    let h = 0.08;
    let ips = deformed_ips(&ball_lattice(h), &twist(1.0));
    let warp = Warp::new(&ips, h, WarpOptions::default()).unwrap();
    let b = warp.bounds();
    let mut skipped = 0.0;
    for i in 0..300 {
        let t = i as f64;
        let o = Point3::new(
            b.min.x + (b.max.x - b.min.x) * (t * 0.618_034).fract(),
            b.min.y + (b.max.y - b.min.y) * (t * 0.414_214).fract(),
            b.min.z,
        );
        let d = Vector3::new(0.3 * (t * 0.732_051).fract() - 0.15, 0.1, 1.0).normalize();
        let run = warp.empty_run(&o, &d);
        let end = run.min((b.max.z - b.min.z) * 2.0);
        skipped += end;
        let steps = (end / (0.1 * h)).ceil() as usize;
        for s in 0..steps {
            let x = o + (s as f64 * 0.1 * h).min(end * (1.0 - 1e-9)) * d;
            assert_eq!(
                warp.warp(&x),
                None,
                "ray {i} at {s}: skipped an explained point"
            );
        }
    }
    assert!(skipped > 0.0, "no empty space was skipped");
}

#[test]
fn empty_runs_reach_the_first_ball_entry_and_no_explained_point() {
    let h = 0.08;
    let ips = deformed_ips(&ball_lattice(h), &twist(1.0));
    let warp = Warp::new(&ips, h, WarpOptions::default()).unwrap();
    let b = warp.bounds();
    let cell = 0.5 * warp.search_radius();
    let step = 0.01 * h;
    let mut hits = 0;
    for i in 0..200 {
        let t = i as f64;
        let o = Point3::new(
            0.8 * (t * 0.618_034).fract() - 0.4,
            0.8 * (t * 0.414_214).fract() - 0.4,
            b.min.z,
        );
        let d = Vector3::new(0.3 * (t * 0.732_051).fract() - 0.15, 0.1, 1.0).normalize();
        // The first entry of the ray into any IP's ball, by brute force.
        let entry = (0..ips.len())
            .filter_map(|k| {
                let e = o.coords - Vector3::from(warp.hash.ips[k].position.map(f64::from));
                let r = warp.hash.radius[k];
                let (bb, c) = (e.dot(&d), e.norm_squared() - r * r);
                let disc = bb * bb - c;
                (disc >= 0.0 && -bb + disc.sqrt() > 0.0).then(|| (-bb - disc.sqrt()).max(0.0))
            })
            .fold(f64::INFINITY, f64::min);
        let Some(first) = (0..(4.0 / step) as usize)
            .map(|s| s as f64 * step)
            .find(|&u| warp.warp(&(o + u * d)).is_some())
        else {
            continue;
        };
        let run = warp.empty_run(&o, &d);
        assert!(
            run <= first,
            "ray {i}: run {run} passes an explained point at {first}"
        );
        assert!(
            run >= entry - 1e-3 * cell,
            "ray {i}: run {run} stops short of the first ball entry {entry}"
        );
        hits += 1;
    }
    assert!(hits > 100, "{hits} rays met the ball");
}

/// A 30³ grid over [−1.3, 1.3]³ with density in the ball of radius 0.6 and in the slab
/// 0.75 < x < 0.85 (σ = 50).
fn ball_and_slab_grid() -> crate::field::RadianceGrid {
    use crate::field::{Aabb, RadianceGrid};
    let n = 30;
    let b = Aabb::new(Point3::new(-1.3, -1.3, -1.3), Point3::new(1.3, 1.3, 1.3));
    let mut g =
        RadianceGrid::new([n; 3], b, vec![0.0; n * n * n], vec![0.5; 3 * n * n * n]).unwrap();
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let p = g.cell_center(x, y, z);
                let i = g.index(x, y, z);
                let inside = p.coords.norm() < 0.6 || (0.75..0.85).contains(&p.x);
                g.density[i] = if inside { 50.0 } else { 0.0 };
            }
        }
    }
    g
}

#[test]
fn occupied_warp_drops_only_samples_of_zero_density_and_changes_no_other() {
    use crate::field::RadianceField;
    let h = 0.1;
    let grid = ball_and_slab_grid();
    let occupancy = grid.occupancy().unwrap();
    let ips = deformed_ips(&ball_lattice(h), &twist(1.5));
    for kind in WarpKind::ALL {
        let warp = Warp::new(&ips, h, WarpOptions::with_kind(kind)).unwrap();
        let b = warp.bounds();
        let (mut dropped, mut kept) = (0, 0);
        for i in 0..20_000 {
            let t = i as f64;
            let x = Point3::new(
                b.min.x + (b.max.x - b.min.x) * (t * 0.618_034).fract(),
                b.min.y + (b.max.y - b.min.y) * (t * 0.414_214).fract(),
                b.min.z + (b.max.z - b.min.z) * (t * 0.732_051).fract(),
            );
            let (full, occupied) = (warp.warp(&x), warp.warp_occupied(&x, &occupancy));
            match (full, occupied) {
                (Some(a), Some(o)) => {
                    assert_eq!(a, o, "{kind:?}: sample {i} moved");
                    kept += 1;
                }
                (Some(a), None) => {
                    assert_eq!(grid.density(&a), 0.0, "{kind:?}: sample {i} dropped");
                    dropped += 1;
                }
                (None, o) => assert_eq!(o, None, "{kind:?}: sample {i} gained a point"),
            }
        }
        assert!(
            dropped > 100 && kept > 100,
            "{kind:?}: {dropped} dropped, {kept} kept"
        );
    }
}
