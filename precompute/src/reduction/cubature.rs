//! Optimised cubature (An, Kim & James 2008): a small set of IPs with non-negative weights whose
//! weighted nonlinear forces reproduce the all-IP reduced forces.
//!
//! # What is fitted
//! The runtime's reduced force is `f(z) = Σ_k g_k(z) + K_D z` ([`pienerf_runtime::sim::forces`]):
//! `g_k` is IP k's nonlinear force (`∂W_k/∂z`, `[r]`) and `K_D z` the quadratic strain-gradient
//! part, which stays exact over all IPs under cubature. The cubature replaces `Σ_k g_k` by
//! `Σ_{k∈C} w_k g_k`, so the fit target of pose `z_s` is `b_s = f(z_s) − K_D z_s`.
//!
//! # Training poses
//! `z_m = a ξ_m ω_1/ω_m` with `ξ_m ~ N(0, 1)` over the r elastic coordinates (ω_m = √λ_m):
//! every mode gets the same expected strain energy `½ω_m² z_m²`. The amplitude a is set so
//! that the largest displacement-gradient norm over all IPs, `max_k ‖F_k − I‖_F`, equals a
//! target drawn log-uniformly from `[STRAIN_MIN, STRAIN_MAX]` (0.1% to 60%: the linear range,
//! where the fit must reproduce the stiffness, up to large rotations and stretches). With a
//! modal-derivative basis ([`crate::reduction::modal_derivatives`]) the basis vectors already span the
//! quadratic directions, so the same sampling covers them. Held-back validation poses are drawn
//! the same way from an independent random stream.
//!
//! # Greedy selection with NNLS
//! Each pose's rows are divided by `‖b_s‖`, so that every pose counts equally. The columns
//! `a_k = (g_k(z_s)/‖b_s‖)_s` (length S·r) are computed for a candidate pool of at most
//! [`CANDIDATE_POOL`] IPs drawn at random once. From the residual `ρ = b − A_C w` (initially
//! b) each iteration adds the candidate with the largest `a_kᵀρ / ‖a_k‖`, refits all weights by
//! non-negative least squares ([`nnls`], Lawson–Hanson, warm-started from the previous
//! weights), and drops points whose weight became zero. It stops when the relative training
//! error `‖ρ‖/‖b‖` (the RMS over poses of the per-pose relative force error) reaches the
//! target, at the point budget, or when no candidate correlates positively with ρ.

use nalgebra::{DMatrix, DVector};
use pienerf_runtime::math::rng::SplitMix64;
use pienerf_runtime::model::{Cubature, ReducedModel};
use pienerf_runtime::sim::forces::{Quadrature, ReducedForces};
use pienerf_runtime::sim::material::MaterialModel;
use rayon::prelude::*;

use crate::{Error, Result};

/// Default relative training error at which the greedy selection stops (1%).
pub const DEFAULT_ERROR_TARGET: f64 = 0.01;
/// Smallest target of the largest displacement-gradient norm of a training pose.
pub const STRAIN_MIN: f64 = 1e-3;
/// Largest target of the largest displacement-gradient norm of a training pose.
pub const STRAIN_MAX: f64 = 0.6;
/// Fewest training poses.
pub const MIN_TRAINING_POSES: usize = 100;
/// Training equations (S·r) per allowed cubature point, at least: more poses are drawn when
/// the point budget is large and r small, so the fit stays overdetermined.
pub const EQUATIONS_PER_POINT: usize = 8;
/// Held-back validation poses.
pub const VALIDATION_POSES: usize = 25;
/// Largest candidate pool (bounds the memory of the column matrix, S·r × pool f64).
pub const CANDIDATE_POOL: usize = 3000;
/// Greedy iterations allowed per point of the budget (points dropped by NNLS cost iterations).
const ITERATIONS_PER_POINT: usize = 3;
/// Seed of the random streams (poses, pool).
pub const DEFAULT_SEED: u64 = 0x5EED_C0BA;
/// NNLS: dual feasibility tolerance relative to `max |Aᵀb|`.
const NNLS_TOLERANCE: f64 = 1e-12;
/// NNLS: ridge added (relative to the largest diagonal) when a passive Gram block is singular.
const NNLS_RIDGE: f64 = 1e-12;
/// NNLS: outer iterations allowed per variable.
const NNLS_ITERATIONS_PER_VARIABLE: usize = 3;

/// Settings of a cubature fit.
#[derive(Clone, Debug)]
pub struct CubatureOptions {
    /// Point budget N.
    pub max_points: usize,
    /// Relative training error at which to stop.
    pub error_target: f64,
    /// Elastic coordinates r the forces are fitted on (`None`: all of the model's).
    pub modes: Option<usize>,
    pub material: MaterialModel,
    /// Training poses (`None`: the larger of [`MIN_TRAINING_POSES`] and
    /// `EQUATIONS_PER_POINT · max_points / r`).
    pub training_poses: Option<usize>,
    pub validation_poses: usize,
    pub candidate_pool: usize,
    pub seed: u64,
}

impl CubatureOptions {
    /// A budget of `max_points` with the defaults otherwise.
    pub fn new(max_points: usize) -> Self {
        CubatureOptions {
            max_points,
            error_target: DEFAULT_ERROR_TARGET,
            modes: None,
            material: MaterialModel::NeoHookean,
            training_poses: None,
            validation_poses: VALIDATION_POSES,
            candidate_pool: CANDIDATE_POOL,
            seed: DEFAULT_SEED,
        }
    }
}

/// The result of [`fit`].
#[derive(Clone, Debug)]
pub struct CubatureFit {
    /// IP indices, weights and the relative training error.
    pub cubature: Cubature,
    /// RMS over the held-back poses of `‖f_C − f_all‖ / ‖f_all − K_D z‖`.
    pub validation_error: f64,
    /// The largest per-pose value of the same ratio.
    pub validation_max: f64,
    pub training_poses: usize,
    pub validation_poses: usize,
    /// Candidates the points were chosen from.
    pub candidates: usize,
    /// `(points, training error)` after each greedy iteration.
    pub history: Vec<(usize, f64)>,
}

/// Fits a cubature to the nonlinear reduced forces of `model`. `progress(points, budget)` is
/// called after each greedy iteration.
pub fn fit(
    model: &ReducedModel,
    opts: &CubatureOptions,
    progress: Option<&dyn Fn(usize, usize)>,
) -> Result<CubatureFit> {
    validate(model, opts)?;
    let forces = ReducedForces::new(model, opts.material, opts.modes, Quadrature::AllIps)
        .map_err(|e| Error::Invalid(format!("cubature: {e}")))?;
    let r = forces.coordinates();
    let poses_wanted = opts.training_poses.unwrap_or_else(|| {
        MIN_TRAINING_POSES.max((EQUATIONS_PER_POINT * opts.max_points).div_ceil(r))
    });
    let mut rng = SplitMix64::new(opts.seed);
    let train = poses(model, r, poses_wanted, &mut rng);
    let held_back = poses(
        model,
        r,
        opts.validation_poses,
        &mut SplitMix64::new(opts.seed ^ VALIDATION_STREAM),
    );
    let targets: Vec<DVector<f64>> = train.iter().map(|z| nonlinear_target(&forces, z)).collect();
    let scales: Vec<f64> = targets
        .iter()
        .map(|b| 1.0 / b.norm().max(f64::MIN_POSITIVE))
        .collect();
    let b = stack(&targets, &scales);
    let pool = candidate_pool(model.ips.len(), opts.candidate_pool, &mut rng);
    let columns = candidate_columns(&forces, &pool, &train, &scales);
    let greedy = select(&columns, &b, opts, progress)?;
    let mut order: Vec<(u32, f64)> = greedy
        .points
        .iter()
        .zip(&greedy.weights)
        .map(|(&c, &w)| (pool[c] as u32, w))
        .collect();
    order.sort_by_key(|&(k, _)| k);
    let cubature = Cubature {
        ip_index: order.iter().map(|&(k, _)| k).collect(),
        weight: order.iter().map(|&(_, w)| w).collect(),
        training_error: Some(greedy.error),
    };
    let (validation_error, validation_max) =
        force_error(model, opts.material, Some(r), &cubature, &held_back)?;
    Ok(CubatureFit {
        cubature,
        validation_error,
        validation_max,
        training_poses: train.len(),
        validation_poses: held_back.len(),
        candidates: pool.len(),
        history: greedy.history,
    })
}

/// Stream selector of the validation poses (xor-ed into the seed).
const VALIDATION_STREAM: u64 = 0xA5A5_5A5A_0F0F_F0F0;

fn validate(model: &ReducedModel, opts: &CubatureOptions) -> Result<()> {
    if opts.max_points == 0 {
        return Err(Error::Invalid(
            "--cubature: the point budget must be at least 1".into(),
        ));
    }
    if !(opts.error_target.is_finite() && opts.error_target > 0.0 && opts.error_target < 1.0) {
        return Err(Error::Invalid(format!(
            "--cubature-error {} must lie in (0, 1)",
            opts.error_target
        )));
    }
    if opts.candidate_pool == 0 || opts.training_poses == Some(0) {
        return Err(Error::Invalid(
            "cubature: no candidates or no training poses".into(),
        ));
    }
    let first = model.modes.rigid_modes;
    if model.modes.eigenvalues[first..]
        .iter()
        .any(|&l| l.is_nan() || l <= 0.0)
    {
        return Err(Error::Invalid(
            "cubature: the elastic eigenvalues must be positive".into(),
        ));
    }
    Ok(())
}

/// `count` random training poses (module docs) on the first `r` elastic coordinates.
pub fn training_poses(model: &ReducedModel, r: usize, count: usize, seed: u64) -> Vec<Vec<f64>> {
    poses(model, r, count, &mut SplitMix64::new(seed))
}

fn poses(model: &ReducedModel, r: usize, count: usize, rng: &mut SplitMix64) -> Vec<Vec<f64>> {
    let first = model.modes.rigid_modes;
    let omega: Vec<f64> = model.modes.eigenvalues[first..first + r]
        .iter()
        .map(|l| l.sqrt())
        .collect();
    (0..count)
        .map(|_| {
            let dir: Vec<f64> = omega.iter().map(|w| rng.normal() * omega[0] / w).collect();
            let peak = max_gradient_norm(model, &dir);
            let strain = STRAIN_MIN * (STRAIN_MAX / STRAIN_MIN).powf(rng.uniform());
            let a = strain / peak.max(f64::MIN_POSITIVE);
            dir.iter().map(|d| a * d).collect()
        })
        .collect()
}

/// `max_k ‖Σ_m z_m G_{k,m}‖_F` over all IPs (z on the first elastic modes).
pub fn max_gradient_norm(model: &ReducedModel, z: &[f64]) -> f64 {
    let first = model.modes.rigid_modes;
    (0..model.ips.len())
        .into_par_iter()
        .map(|k| {
            let mut h = [0.0f64; 9];
            for (m, &zm) in z.iter().enumerate() {
                let g = model.modes.gradient(k, first + m);
                h.iter_mut().zip(g).for_each(|(a, &b)| *a += zm * b as f64);
            }
            h.iter().map(|v| v * v).sum::<f64>().sqrt()
        })
        .reduce(|| 0.0, f64::max)
}

/// The all-IP nonlinear force `f(z) − K_D z`.
fn nonlinear_target(forces: &ReducedForces, z: &[f64]) -> DVector<f64> {
    forces.evaluate(z, false).force - forces.quadratic_force(z)
}

/// Pose blocks scaled by `scales`, stacked into one vector of length S·r.
fn stack(blocks: &[DVector<f64>], scales: &[f64]) -> DVector<f64> {
    let r = blocks.first().map_or(0, |b| b.len());
    DVector::from_iterator(
        blocks.len() * r,
        blocks
            .iter()
            .zip(scales)
            .flat_map(|(b, &s)| b.iter().map(move |v| v * s)),
    )
}

/// `min(n, pool)` distinct IP indices drawn uniformly (partial Fisher–Yates), ascending.
fn candidate_pool(n: usize, pool: usize, rng: &mut SplitMix64) -> Vec<usize> {
    let mut all: Vec<usize> = (0..n).collect();
    let count = pool.min(n);
    for i in 0..count {
        let j = i + rng.below((n - i) as u64) as usize;
        all.swap(i, j);
    }
    let mut chosen = all[..count].to_vec();
    chosen.sort_unstable();
    chosen
}

/// Column c (length S·r) holds `g_{pool[c]}(z_s) · scales[s]` stacked over the poses.
fn candidate_columns(
    forces: &ReducedForces,
    pool: &[usize],
    poses: &[Vec<f64>],
    scales: &[f64],
) -> DMatrix<f64> {
    let r = forces.coordinates();
    let rows = poses.len() * r;
    let data: Vec<f64> = pool
        .par_iter()
        .flat_map_iter(|&k| {
            let mut col = Vec::with_capacity(rows);
            for (z, &s) in poses.iter().zip(scales) {
                let (_, g) = forces.ip_force(k, z);
                col.extend(g.iter().map(|v| v * s));
            }
            col
        })
        .collect();
    DMatrix::from_vec(rows, pool.len(), data)
}

/// The greedy selection's outcome: pool columns, weights, relative error, history.
struct Greedy {
    points: Vec<usize>,
    weights: Vec<f64>,
    error: f64,
    history: Vec<(usize, f64)>,
}

/// Greedy selection with NNLS refits over the columns `a` against `b` (module docs).
fn select(
    a: &DMatrix<f64>,
    b: &DVector<f64>,
    opts: &CubatureOptions,
    progress: Option<&dyn Fn(usize, usize)>,
) -> Result<Greedy> {
    let norms: Vec<f64> = a.column_iter().map(|c| c.norm()).collect();
    let b_norm = b.norm();
    if b_norm.is_nan() || b_norm <= 0.0 || norms.iter().any(|v| !v.is_finite()) {
        return Err(Error::Numerical(
            "cubature: the training forces are zero or not finite".into(),
        ));
    }
    let mut excluded: Vec<bool> = norms.iter().map(|&v| v == 0.0).collect();
    let mut points: Vec<usize> = Vec::new();
    let mut gram = DMatrix::<f64>::zeros(0, 0);
    let mut atb: Vec<f64> = Vec::new();
    let mut weights: Vec<f64> = Vec::new();
    let mut residual = b.clone();
    let mut error = 1.0;
    let mut history = Vec::new();
    for _ in 0..ITERATIONS_PER_POINT * opts.max_points {
        if error <= opts.error_target || points.len() >= opts.max_points {
            break;
        }
        let Some(best) = best_candidate(a, &norms, &residual, &excluded) else {
            break;
        };
        // Normalised column: the Gram matrix has a unit diagonal.
        let col = a.column(best) / norms[best];
        let cross: Vec<f64> = points
            .iter()
            .map(|&p| a.column(p).dot(&col) / norms[p])
            .collect();
        gram = grow(&gram, &cross);
        atb.push(col.dot(b));
        points.push(best);
        excluded[best] = true;
        weights.push(0.0);
        let x = nnls(&gram, &DVector::from_column_slice(&atb), Some(&weights));
        let keep: Vec<usize> = (0..points.len()).filter(|&i| x[i] > 0.0).collect();
        if keep.len() < points.len() {
            gram = gram.select_rows(&keep).select_columns(&keep);
            atb = keep.iter().map(|&i| atb[i]).collect();
            points = keep.iter().map(|&i| points[i]).collect();
        }
        weights = keep.iter().map(|&i| x[i]).collect();
        residual = b.clone();
        for (&p, &w) in points.iter().zip(&weights) {
            residual.axpy(-w / norms[p], &a.column(p), 1.0);
        }
        error = residual.norm() / b_norm;
        history.push((points.len(), error));
        if let Some(cb) = progress {
            cb(points.len(), opts.max_points);
        }
    }
    let weights = points
        .iter()
        .zip(&weights)
        .map(|(&p, &w)| w / norms[p])
        .collect();
    Ok(Greedy {
        points,
        weights,
        error,
        history,
    })
}

/// The candidate with the largest positive `a_kᵀρ/‖a_k‖`, among those not excluded.
fn best_candidate(
    a: &DMatrix<f64>,
    norms: &[f64],
    residual: &DVector<f64>,
    excluded: &[bool],
) -> Option<usize> {
    (0..a.ncols())
        .into_par_iter()
        .filter(|&c| !excluded[c])
        .map(|c| (c, a.column(c).dot(residual) / norms[c]))
        .filter(|&(_, s)| s > 0.0)
        .reduce_with(|x, y| {
            if y.1 > x.1 || (y.1 == x.1 && y.0 < x.0) {
                y
            } else {
                x
            }
        })
        .map(|(c, _)| c)
}

/// The Gram matrix with one more row and column: `cross` off the diagonal, 1 on it.
fn grow(gram: &DMatrix<f64>, cross: &[f64]) -> DMatrix<f64> {
    let p = gram.nrows();
    DMatrix::from_fn(p + 1, p + 1, |i, j| match (i < p, j < p) {
        (true, true) => gram[(i, j)],
        (true, false) => cross[i],
        (false, true) => cross[j],
        (false, false) => 1.0,
    })
}

/// Non-negative least squares `min ‖Ax − b‖, x ≥ 0` by Lawson–Hanson on the normal equations:
/// `gram = AᵀA` (p×p), `atb = Aᵀb`. `start` (optional, length p, clamped to ≥ 0) warm-starts
/// the passive set with its positive entries. Returns x (exact zeros off the passive set).
pub fn nnls(gram: &DMatrix<f64>, atb: &DVector<f64>, start: Option<&[f64]>) -> DVector<f64> {
    let p = atb.len();
    assert_eq!(gram.shape(), (p, p), "nnls: Gram matrix shape");
    let mut x = DVector::<f64>::zeros(p);
    if let Some(s) = start {
        assert_eq!(s.len(), p, "nnls: start length");
        x.iter_mut().zip(s).for_each(|(x, &s)| *x = s.max(0.0));
    }
    let mut passive: Vec<bool> = x.iter().map(|&v| v > 0.0).collect();
    let tol = NNLS_TOLERANCE * atb.amax().max(f64::MIN_POSITIVE);
    if passive.iter().any(|&b| b) {
        restore_feasibility(gram, atb, &mut x, &mut passive);
    }
    for _ in 0..NNLS_ITERATIONS_PER_VARIABLE * p.max(1) {
        let w = atb - gram * &x;
        let entering = (0..p)
            .filter(|&i| !passive[i] && w[i] > tol)
            .max_by(|&i, &j| w[i].total_cmp(&w[j]));
        let Some(t) = entering else {
            break;
        };
        passive[t] = true;
        restore_feasibility(gram, atb, &mut x, &mut passive);
        if !passive[t] {
            // The entering variable left at once (degenerate): stop rather than cycle.
            break;
        }
    }
    x
}

/// The Lawson–Hanson inner loop: solve on the passive set; while the solution has
/// non-positive entries, step from x towards it as far as feasibility allows and drop the
/// variables that reach zero.
fn restore_feasibility(
    gram: &DMatrix<f64>,
    atb: &DVector<f64>,
    x: &mut DVector<f64>,
    passive: &mut [bool],
) {
    loop {
        let set: Vec<usize> = (0..passive.len()).filter(|&i| passive[i]).collect();
        if set.is_empty() {
            x.fill(0.0);
            return;
        }
        let s = solve_subset(gram, atb, &set);
        if s.iter().all(|&v| v > 0.0) {
            x.fill(0.0);
            for (&i, &v) in set.iter().zip(s.iter()) {
                x[i] = v;
            }
            return;
        }
        // The step length to the first passive variable that would turn non-positive.
        let (limit, alpha) = set
            .iter()
            .zip(s.iter())
            .filter(|&(_, &v)| v <= 0.0)
            .map(|(&i, &v)| (i, x[i] / (x[i] - v)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .expect("a non-positive entry exists");
        for (&i, &v) in set.iter().zip(s.iter()) {
            x[i] += alpha * (v - x[i]);
            if x[i] <= 0.0 {
                x[i] = 0.0;
                passive[i] = false;
            }
        }
        x[limit] = 0.0;
        passive[limit] = false;
    }
}

/// Solves `gram[set, set] s = atb[set]` (Cholesky; a tiny ridge when singular).
fn solve_subset(gram: &DMatrix<f64>, atb: &DVector<f64>, set: &[usize]) -> DVector<f64> {
    let g = gram.select_rows(set).select_columns(set);
    let h = DVector::from_iterator(set.len(), set.iter().map(|&i| atb[i]));
    if let Some(ch) = g.clone().cholesky() {
        return ch.solve(&h);
    }
    let ridge = NNLS_RIDGE * g.diagonal().amax().max(f64::MIN_POSITIVE);
    let n = set.len();
    match (g + DMatrix::identity(n, n) * ridge).cholesky() {
        Some(ch) => ch.solve(&h),
        None => DVector::zeros(n),
    }
}

/// RMS and largest over `poses` of `‖f_C(z) − f_all(z)‖ / ‖f_all(z) − K_D z‖`: the relative
/// error of the cubature forces against the all-IP nonlinear forces.
pub fn force_error(
    model: &ReducedModel,
    material: MaterialModel,
    r: Option<usize>,
    cubature: &Cubature,
    poses: &[Vec<f64>],
) -> Result<(f64, f64)> {
    let all = ReducedForces::new(model, material, r, Quadrature::AllIps)
        .map_err(|e| Error::Invalid(format!("cubature: {e}")))?;
    let weighted = Quadrature::Weighted {
        ips: cubature.ip_index.clone(),
        weights: cubature.weight.clone(),
    };
    let cub = ReducedForces::new(model, material, r, weighted)
        .map_err(|e| Error::Invalid(format!("cubature: {e}")))?;
    let errors: Vec<f64> = poses
        .iter()
        .map(|z| {
            let f_all = all.evaluate(z, false).force;
            let f_cub = cub.evaluate(z, false).force;
            let nl = (&f_all - all.quadratic_force(z)).norm();
            (f_cub - f_all).norm() / nl.max(f64::MIN_POSITIVE)
        })
        .collect();
    let n = errors.len().max(1) as f64;
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
    Ok((rms, errors.iter().copied().fold(0.0, f64::max)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use pienerf_runtime::model::testing;

    fn random_matrix(rows: usize, cols: usize, rng: &mut SplitMix64) -> DMatrix<f64> {
        DMatrix::from_fn(rows, cols, |_, _| rng.normal())
    }

    /// The NNLS optimum by enumeration of every passive set: the best feasible unconstrained
    /// least-squares solution on a subset (KKT: the optimum is one of them).
    fn brute_force(a: &DMatrix<f64>, b: &DVector<f64>) -> DVector<f64> {
        let p = a.ncols();
        let mut best = (b.norm_squared(), DVector::zeros(p));
        for mask in 1u32..(1 << p) {
            let set: Vec<usize> = (0..p).filter(|&i| mask & (1 << i) != 0).collect();
            let sub = a.select_columns(&set);
            let s = (sub.transpose() * &sub)
                .cholesky()
                .unwrap()
                .solve(&(sub.transpose() * b));
            if s.iter().all(|&v| v >= 0.0) {
                let res = (&sub * &s - b).norm_squared();
                if res < best.0 {
                    let mut x = DVector::zeros(p);
                    set.iter().zip(s.iter()).for_each(|(&i, &v)| x[i] = v);
                    best = (res, x);
                }
            }
        }
        best.1
    }

    #[test]
    fn nnls_matches_brute_force_enumeration() {
        let mut rng = SplitMix64::new(11);
        for trial in 0..40 {
            let (m, p) = (12, 2 + trial % 6);
            let a = random_matrix(m, p, &mut rng);
            let b = DVector::from_fn(m, |_, _| rng.normal());
            let gram = a.transpose() * &a;
            let atb = a.transpose() * &b;
            let want = brute_force(&a, &b);
            let got = nnls(&gram, &atb, None);
            assert!(got.iter().all(|&v| v >= 0.0));
            assert!(
                (&got - &want).norm() <= 1e-9 * want.norm().max(1.0),
                "trial {trial}: {got} vs {want}"
            );
            // A warm start from any non-negative point reaches the same optimum.
            let start: Vec<f64> = (0..p).map(|_| rng.uniform()).collect();
            let warm = nnls(&gram, &atb, Some(&start));
            assert!((&warm - &want).norm() <= 1e-9 * want.norm().max(1.0));
        }
    }

    #[test]
    fn nnls_recovers_a_non_negative_solution_exactly() {
        let mut rng = SplitMix64::new(3);
        let a = random_matrix(30, 8, &mut rng);
        let truth = DVector::from_vec(vec![0.0, 1.5, 0.0, 0.2, 3.0, 0.0, 0.7, 1.0]);
        let b = &a * &truth;
        let x = nnls(&(a.transpose() * &a), &(a.transpose() * &b), None);
        assert!((x - truth).norm() < 1e-10);
    }

    fn model() -> ReducedModel {
        let mut m = testing::synthetic(60, 12, 5);
        for v in m.modes.gradient.iter_mut() {
            *v *= 0.1;
        }
        m
    }

    #[test]
    fn training_poses_span_the_stated_strain_range() {
        let m = model();
        let poses = training_poses(&m, 6, 200, 1);
        let peaks: Vec<f64> = poses.iter().map(|z| max_gradient_norm(&m, z)).collect();
        assert!(
            peaks
                .iter()
                .all(|&p| (STRAIN_MIN * 0.999..=STRAIN_MAX * 1.001).contains(&p))
        );
        let lo = peaks.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = peaks.iter().copied().fold(0.0, f64::max);
        assert!(lo < 3.0 * STRAIN_MIN && hi > STRAIN_MAX / 3.0, "{lo} {hi}");
    }

    #[test]
    fn greedy_fit_reaches_the_target_with_non_negative_weights() {
        let m = model();
        let opts = CubatureOptions {
            training_poses: Some(40),
            validation_poses: 10,
            ..CubatureOptions::new(60)
        };
        let fit = fit(&m, &opts, None).unwrap();
        let c = &fit.cubature;
        let err = c.training_error.unwrap();
        assert!(err <= DEFAULT_ERROR_TARGET, "training error {err}");
        assert!(!c.ip_index.is_empty() && c.ip_index.len() <= 60);
        assert!(c.weight.iter().all(|&w| w > 0.0 && w.is_finite()));
        assert!(
            c.ip_index.windows(2).all(|w| w[0] < w[1])
                && c.ip_index[59.min(c.ip_index.len() - 1)] < 60
        );
        // The history's errors end at the reported one and fall overall.
        assert_eq!(fit.history.last().unwrap().1, err);
        assert!(fit.history[0].1 > err);
        assert!(fit.validation_error.is_finite() && fit.validation_max >= fit.validation_error);
        // A tighter budget stops at the budget with a larger error.
        let small = super::fit(
            &m,
            &CubatureOptions {
                max_points: 3,
                ..opts.clone()
            },
            None,
        )
        .unwrap();
        assert!(small.cubature.ip_index.len() <= 3);
        assert!(small.cubature.training_error.unwrap() > err);
    }

    #[test]
    fn bad_settings_are_rejected() {
        let m = model();
        assert!(fit(&m, &CubatureOptions::new(0), None).is_err());
        let bad = CubatureOptions {
            error_target: 0.0,
            ..CubatureOptions::new(10)
        };
        assert!(fit(&m, &bad, None).is_err());
        let many = CubatureOptions {
            modes: Some(99),
            ..CubatureOptions::new(10)
        };
        assert!(matches!(fit(&m, &many, None), Err(Error::Invalid(_))));
    }
}
