//! Timings of the pipeline's pieces (docs/BENCHMARKS.md §4 "Stage benchmarks" and §6):
//! winding numbers, voxelization, sampling, kernels and shape functions, the eigen-solver and
//! the warp.

use std::sync::Mutex;
use std::time::Instant;

use nalgebra::Point3;
use pienerf_precompute::import::mesh::obj::read_obj;
use pienerf_precompute::import::voxelize::{INSIDE_DENSITY, voxelize_with_progress};
use pienerf_precompute::import::winding::{INSIDE_THRESHOLD, TriangleBvh};
use pienerf_precompute::meshless::kernels::{KernelOptions, place_kernels_with_report};
use pienerf_precompute::meshless::qgmls::{self, Basis};
use pienerf_precompute::reduction::modal::testing::kronecker_pencil;
use pienerf_precompute::reduction::modal::{self, ModalOptions, m_orthonormality_error};
use pienerf_precompute::sampling::{SamplingOptions, sample_field};
use pienerf_runtime::field::gaussians::{GaussianField, SH_REST, SUGGESTED_ALPHA_STEP, Splat};
use pienerf_runtime::math::fd::relative_error;
use pienerf_runtime::math::rng::SplitMix64;
use pienerf_runtime::warp::testing::{ball_lattice, deformed_ips, twist};
use pienerf_runtime::warp::{Warp, WarpKind, WarpOptions};
use pienerf_tests::spot_obj;
use rayon::prelude::*;

/// The centres of the cells of an `n`³ lattice spanning `[lo, hi]`.
fn lattice(lo: [f64; 3], hi: [f64; 3], n: usize) -> Vec<[f64; 3]> {
    (0..n * n * n)
        .map(|i| {
            let c = [i % n, (i / n) % n, i / (n * n)];
            std::array::from_fn(|k| lo[k] + (c[k] as f64 + 0.5) / n as f64 * (hi[k] - lo[k]))
        })
        .collect()
}

/// 128³ fast winding-number queries on the lattice spanning Spot's bounding box.
pub fn winding_spot() {
    let mesh = read_obj(&spot_obj()).unwrap();
    let start = Instant::now();
    let bvh = TriangleBvh::new(&mesh);
    let build = start.elapsed();
    let b = mesh.bbox();
    let points = lattice(b.min.into(), b.max.into(), 128);
    let start = Instant::now();
    let w = bvh.winding_numbers(&points);
    let t = start.elapsed();
    let inside = w.iter().filter(|&&x| x >= INSIDE_THRESHOLD).count();
    println!(
        "Spot BVH build {build:?}; {} winding queries in {t:?} on {} threads ({inside} inside)",
        points.len(),
        rayon::current_num_threads()
    );
}

/// Spot voxelized at 128³: the whole call, and the end of its density pass (the progress
/// callback counts the density pass's z-slices first, then the colour pass's).
pub fn voxelize_spot() {
    let mesh = read_obj(&spot_obj()).unwrap();
    let density_done = Mutex::new(None);
    let start = Instant::now();
    let progress = |done: usize, total: usize| {
        if 2 * done == total {
            *density_done.lock().unwrap() = Some(start.elapsed());
        }
    };
    let grid = voxelize_with_progress(&mesh, 128, Some(&progress)).unwrap();
    let t = start.elapsed();
    let e = grid.bbox.extent();
    let cell = e[0] * e[1] * e[2] / grid.dims.iter().product::<usize>() as f64;
    let volume = grid.density.iter().map(|&d| f64::from(d)).sum::<f64>() * cell / INSIDE_DENSITY;
    let density = density_done.lock().unwrap().expect("density pass reported");
    println!(
        "Spot voxelized at 128 ({:?} cells) in {t:?} on {} threads (surface marks and density \
         {density:?}, colour {:?}); volume {volume:.4} (mesh {:.4})",
        grid.dims,
        rayon::current_num_threads(),
        t - density,
        mesh.signed_volume()
    );
}

/// Sampling a synthetic 3DGS scene: 200k small splats filling the unit ball.
pub fn sampling_gaussians() {
    let mut rng = SplitMix64::new(1);
    let mut r = || rng.uniform();
    let splats: Vec<Splat> = (0..200_000)
        .map(|_| {
            let p = loop {
                let p = [2.0 * r() - 1.0, 2.0 * r() - 1.0, 2.0 * r() - 1.0];
                if p.iter().map(|v| v * v).sum::<f64>() < 1.0 {
                    break p;
                }
            };
            Splat {
                position: p,
                log_scale: [
                    (0.01 + 0.02 * r()).ln(),
                    (0.01 + 0.02 * r()).ln(),
                    (0.01 + 0.02 * r()).ln(),
                ],
                rotation: [r(), r(), r(), r()],
                opacity_logit: 2.0,
                f_dc: [0.0; 3],
                sh_degree: 0,
                sh_rest: [[0.0; 3]; SH_REST],
            }
        })
        .collect();
    let t = Instant::now();
    let field = GaussianField::new(&splats).unwrap();
    let build = t.elapsed().as_secs_f64();
    let opts = SamplingOptions {
        delta: SUGGESTED_ALPHA_STEP,
        min_speck_fraction: Some(0.001),
        ..Default::default()
    };
    let (ips, rep) = sample_field(&field, &opts).unwrap();
    let ball = 4.0 / 3.0 * std::f64::consts::PI;
    println!(
        "200k splats: build {build:.2} s; sampling {} cells, {} IPs, {} boundary, volume {:.4} \
         (ball {ball:.4}), {} specks dropped, {:.2} s",
        rep.cells,
        ips.len(),
        rep.boundary_cells,
        rep.total_volume,
        rep.dropped_specks,
        rep.seconds
    );
    assert!(rep.total_volume > 0.8 * ball && rep.total_volume < 1.2 * ball);
}

/// Value, gradient `[c][j]` and Hessian `[c][j][l]` of a vector field at one point.
type Jet = ([f64; 3], [[f64; 3]; 3], [[[f64; 3]; 3]; 3]);

/// The quadratic field `u_c(x) = α_c + β_c·x + ½ xᵀΓ_c x` with seeded coefficients.
fn quadratic_field(seed: u64) -> impl Fn([f64; 3]) -> Jet {
    let mut rng = SplitMix64::new(seed);
    let alpha: [f64; 3] = std::array::from_fn(|_| rng.symmetric());
    let beta: [[f64; 3]; 3] = std::array::from_fn(|_| std::array::from_fn(|_| rng.symmetric()));
    let gamma: [[[f64; 3]; 3]; 3] = std::array::from_fn(|_| {
        let m: [[f64; 3]; 3] =
            std::array::from_fn(|_| std::array::from_fn(|_| 10.0 * rng.symmetric()));
        std::array::from_fn(|j| std::array::from_fn(|l| 0.5 * (m[j][l] + m[l][j])))
    });
    move |x| {
        let gx: [[f64; 3]; 3] = std::array::from_fn(|c| {
            std::array::from_fn(|j| (0..3).map(|l| gamma[c][j][l] * x[l]).sum())
        });
        let u = std::array::from_fn(|c| {
            alpha[c]
                + (0..3)
                    .map(|j| (beta[c][j] + 0.5 * gx[c][j]) * x[j])
                    .sum::<f64>()
        });
        let grad = std::array::from_fn(|c| std::array::from_fn(|j| beta[c][j] + gx[c][j]));
        (u, grad, gamma)
    }
}

/// Kernel placement and quadratic shape functions on the IPs of Spot voxelized at h = 2.88 cm
/// (about 30k, the cell centres inside the mesh), 400 kernels; the shape functions must
/// reproduce a quadratic field with its derivatives.
pub fn shape_functions_spot() {
    let h = 0.0288;
    let mesh = read_obj(&spot_obj()).unwrap();
    let b = mesh.bbox();
    let cells = |a: usize| (b.min[a] / h).floor() as i64..(b.max[a] / h).ceil() as i64;
    let lattice: Vec<[f64; 3]> = cells(2)
        .flat_map(|k| cells(1).flat_map(move |j| cells(0).map(move |i| [i, j, k])))
        .map(|c| c.map(|i| (i as f64 + 0.5) * h))
        .collect();
    let w = TriangleBvh::new(&mesh).winding_numbers(&lattice);
    let points: Vec<[f64; 3]> = lattice
        .into_iter()
        .zip(w)
        .filter(|&(_, w)| w >= INSIDE_THRESHOLD)
        .map(|(p, _)| p)
        .collect();
    let volumes = vec![h * h * h; points.len()];
    let t0 = Instant::now();
    let (kernels, placement) =
        place_kernels_with_report(&points, &volumes, &KernelOptions::default()).unwrap();
    let t1 = Instant::now();
    let (sf, report) = qgmls::shape_functions(&kernels, &points, Basis::Quadratic).unwrap();
    let t2 = Instant::now();
    println!("{} IPs, {} kernels", points.len(), kernels.len());
    println!("placement {:.3} s: {placement:?}", (t1 - t0).as_secs_f64());
    println!(
        "shape functions {:.3} s: {report:?}",
        (t2 - t1).as_secs_f64()
    );
    println!(
        "entries {}, memory {:.0} MB",
        sf.kernel_index.len(),
        (sf.value.len() + sf.gradient.len() + sf.hessian.len()) as f64 * 8e-6
    );
    let field = quadratic_field(9);
    let q = qgmls::dofs_from_field(&kernels, Basis::Quadratic, &field);
    let mut err = [0.0f64; 3];
    for k in (0..points.len()).step_by(7) {
        let (u, g, hess) = qgmls::interpolate(&sf, k, &q);
        let (u0, g0, h0) = field(points[k]);
        let flat = |g: [[f64; 3]; 3]| g.concat();
        let flat3 = |h: [[[f64; 3]; 3]; 3]| h.concat().concat();
        err[0] = err[0].max(relative_error(&u, &u0, 1.0));
        err[1] = err[1].max(relative_error(&flat(g), &flat(g0), 1.0));
        err[2] = err[2].max(relative_error(&flat3(hess), &flat3(h0), 1.0));
    }
    println!("quadratic reproduction error (value, gradient, Hessian) {err:?}");
    assert!(err.iter().all(|&e| e < 1e-9), "{err:?}");
}

/// The eigen-solver on 30,000 DOFs in dense 30 × 30 blocks (210 non-zeros per row), r = 30,
/// against the exact spectrum.
pub fn modal_30k_dofs() {
    let t = Instant::now();
    let (k, m, exact) = kronecker_pencil([10, 10, 10], 30);
    println!(
        "pencil: n = {}, nnz(K) = {} ({} per row), built in {:.2} s",
        k.nrows,
        k.nnz(),
        k.nnz() / k.nrows,
        t.elapsed().as_secs_f64()
    );
    let t = Instant::now();
    let opts = ModalOptions {
        modes: 30,
        ..Default::default()
    };
    let res = modal::solve(&k, &m, None, &opts, None).unwrap();
    let total = t.elapsed().as_secs_f64();
    let worst_eig = (0..30)
        .map(|j| (res.eigenvalues[j] - exact[j]).abs() / exact[j].abs())
        .fold(0.0, f64::max);
    let worst_res = res.residuals.iter().copied().fold(0.0, f64::max);
    let ortho = m_orthonormality_error(&m, res.vectors.as_ref());
    println!(
        "r = 30: factor {:.2} s, iterate {:.2} s, total {total:.2} s; {} block iterations, \
         {} restarts, shift {:.3e}; worst eigenvalue error {worst_eig:.1e}, worst residual \
         {worst_res:.1e}, M-orthonormality {ortho:.1e}",
        res.seconds_factor, res.seconds_iterate, res.iterations, res.restarts, res.shift
    );
    assert!(worst_eig < 1e-9 && worst_res < 1e-8 && ortho < 1e-10);
}

/// Throughput of each warp on a Spot-sized problem (about 14k IPs in a ball, twist 60° over
/// the height), samples inside the object along parallel rays, all threads.
pub fn warp_throughput() {
    let h = 0.066;
    let pts = ball_lattice(h);
    let tw = twist(std::f64::consts::FRAC_PI_3 / 2.0);
    let ips = deformed_ips(&pts, &tw);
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
        let t = Instant::now();
        let warp = Warp::new(&ips, h, WarpOptions::with_kind(kind)).unwrap();
        let build = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let hits: usize = samples
            .par_chunks(4096)
            .map(|c| c.iter().filter(|x| warp.warp(x).is_some()).count())
            .sum();
        let secs = t.elapsed().as_secs_f64();
        let scanned: usize = samples[..10_000]
            .iter()
            .map(|x| warp.candidate_count(x))
            .sum();
        println!(
            "{:9} {} IPs, {:.1} candidates/query: build {:.1} ms, {:.2} M points/s on {} threads \
             ({hits} explained)",
            kind.name(),
            ips.len(),
            scanned as f64 / 1e4,
            build * 1e3,
            samples.len() as f64 / secs / 1e6,
            rayon::current_num_threads()
        );
    }
}
