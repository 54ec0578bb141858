//! Hyperelastic energy of one integration point: a small cuboid of material in which the
//! deformation gradient varies linearly (seed §B).
//!
//! # Variables and index conventions
//! The kinematics of an IP are its deformation gradient `F` and the spatial gradient of `F`,
//! `D_l = ∂F/∂X_l` (l = 0, 1, 2; X in metres). Both are stored as row-major 3×3 matrices:
//! `F[c][j] = ∂x_c/∂X_j`, `D_l[c][j] = ∂F_cj/∂X_l`. The dense derivative routines use a flat
//! 36-vector `v` with `v[3c + j] = F[c][j]` and `v[9 + 9l + 3c + j] = D_l[c][j]`.
//!
//! # Integrated energies (V = volume, h_l = cuboid edge along axis l, all SI)
//! Neo-Hookean, `Ψ = μ/2 (tr FᵀF − 3) − μ ℓ(J) + λ/2 ℓ(J)²`, with `g_l = ∂_l J = cof F : D_l`
//! and `e_l = ½ ∂_l² J = F : cof D_l` (J along the cuboid is a cubic in X when F is linear):
//!
//! ```text
//! U = V Ψ(F) + μV/24 Σ_l h_l² ‖D_l‖² + λV/24 ℓ'(J)² Σ_l h_l² g_l²
//!            − μV/24 Σ_l h_l² (ℓ''(J) g_l² + 2 ℓ'(J) e_l)
//! ```
//!
//! The first line is seed eq. 12–14 (`∇J/J` becomes `ℓ'(J) ∇J`). The second line is the
//! second-order cuboid term of `−μ ℓ(J)`, `−μ V/24 Σ_l h_l² ∂_l² ℓ(J)`, which the seed's
//! first-order expansion of `log J` drops. Without it the `‖D_l‖²` term charges energy for a
//! spatially varying rotation (bending: `D_l` skew at `F = I`), which stiffens thin parts by
//! `0.385/n²` with n IPs across them (ν = 0.3). With it the tangent at rest is exactly the
//! cuboid integral of linear elasticity, `V/12 Σ_l h_l² [μ ‖sym D_l‖² + λ/2 (tr D_l)²]` in its
//! second-moment part, and the energy stays invariant under rotations (`e_l`, `g_l` and J are).
//!
//! ARAP, `Ψ = μ ‖F − R‖²` with `R` the rotation of the polar decomposition of `F` (seed eq. 8
//! with its cuboid term, scaled by μ so that its small-strain shear stiffness equals the
//! Neo-Hookean one; ARAP has no volume stiffness, λ is unused):
//!
//! `U = μV ‖F − R‖² + μV/12 Σ_l h_l² ‖D_l‖²`
//!
//! # Inversion safety
//! `ℓ(J) = log J` for `J ≥ J_SAFE`; below it, `ℓ` continues as the second-order Taylor
//! polynomial of `log` at `J_SAFE`: `ℓ(J) = log J₀ + t/J₀ − t²/(2J₀²)`, `t = J − J₀`. The
//! continuation is C² at `J₀`, finite for every J (zero and negative included), and `ℓ → −∞`
//! as `J → −∞`, so the energy keeps growing as an element inverts. No evaluation produces NaN
//! for finite input.

use nalgebra::{Matrix3, SMatrix, SVector};

/// Below this volume ratio the logarithm is continued by its Taylor polynomial (see module docs).
pub const J_SAFE: f64 = 0.05;

/// 36×36 Hessian in the flat `v` layout of the module docs.
pub type Hessian36 = SMatrix<f64, 36, 36>;
/// 36-vector in the flat `v` layout.
pub type Vector36 = SVector<f64, 36>;
/// 9×9 matrix over row-major flattened 3×3 matrices (index `3c + j`).
pub type Matrix9 = SMatrix<f64, 9, 9>;

/// The constitutive model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum MaterialModel {
    /// Compressible Neo-Hookean with the cuboid terms of seed eq. 12–14 plus the second-order
    /// term of `log J` (module docs; the default, and its tangent at rest is the model's
    /// stiffness matrix K).
    #[default]
    NeoHookean,
    /// As-rigid-as-possible, seed eq. 7–8.
    Arap,
}

impl std::str::FromStr for MaterialModel {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "neo-hookean" => Ok(MaterialModel::NeoHookean),
            "arap" => Ok(MaterialModel::Arap),
            _ => Err(format!(
                "unknown material {s:?} (expected neo-hookean or arap)"
            )),
        }
    }
}

/// The physical data of one IP.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CuboidPoint {
    /// Volume, m³.
    pub volume: f64,
    /// Squared cuboid edge lengths h_l², m².
    pub extent_sq: [f64; 3],
    /// Lamé shear modulus μ, Pa.
    pub mu: f64,
    /// Lamé first parameter λ, Pa.
    pub lambda: f64,
}

/// The continued logarithm ℓ and its first four derivatives at J (given as `J − 1`, so that
/// `ℓ = log1p(J − 1)` loses nothing at small strain).
#[derive(Clone, Copy, Debug)]
pub struct SafeLog {
    pub value: f64,
    pub d1: f64,
    pub d2: f64,
    pub d3: f64,
    pub d4: f64,
}

impl SafeLog {
    pub fn at(j_minus_one: f64) -> Self {
        let j = 1.0 + j_minus_one;
        if j >= J_SAFE {
            SafeLog {
                value: j_minus_one.ln_1p(),
                d1: 1.0 / j,
                d2: -1.0 / (j * j),
                d3: 2.0 / (j * j * j),
                d4: -6.0 / (j * j * j * j),
            }
        } else {
            let j0 = J_SAFE;
            let t = j - j0;
            SafeLog {
                value: j0.ln() + t / j0 - t * t / (2.0 * j0 * j0),
                d1: 1.0 / j0 - t / (j0 * j0),
                d2: -1.0 / (j0 * j0),
                d3: 0.0,
                d4: 0.0,
            }
        }
    }
}

/// Levi-Civita symbol ε_abc.
fn levi_civita(a: usize, b: usize, c: usize) -> f64 {
    match (a, b, c) {
        (0, 1, 2) | (1, 2, 0) | (2, 0, 1) => 1.0,
        (0, 2, 1) | (2, 1, 0) | (1, 0, 2) => -1.0,
        _ => 0.0,
    }
}

/// The cofactor matrix `cof F = ∂J/∂F` (so that `cof F = J F⁻ᵀ` for invertible F).
pub fn cofactor(f: &Matrix3<f64>) -> Matrix3<f64> {
    let mut c = Matrix3::zeros();
    for a in 0..3 {
        for b in 0..3 {
            let (a1, a2) = ((a + 1) % 3, (a + 2) % 3);
            let (b1, b2) = ((b + 1) % 3, (b + 2) % 3);
            c[(a, b)] = f[(a1, b1)] * f[(a2, b2)] - f[(a1, b2)] * f[(a2, b1)];
        }
    }
    c
}

/// `Z(A)[(ab),(cd)] = Σ_ef ε_ace ε_bdf A_ef`, a symmetric 9×9 matrix linear in A.
/// `Z(F)` is the Hessian `∂²J/∂F²`, and `Z(D)` is `∂²(cof F : D)/∂F²`. Only entries with
/// `a ≠ c` and `b ≠ d` are non-zero; then e and f are the remaining indices.
pub fn triple_product_matrix(a: &Matrix3<f64>) -> Matrix9 {
    let mut z = Matrix9::zeros();
    for p in 0..3 {
        for r in (0..3).filter(|&r| r != p) {
            let e = 3 - p - r;
            let se = levi_civita(p, r, e);
            for q in 0..3 {
                for s in (0..3).filter(|&s| s != q) {
                    let f = 3 - q - s;
                    z[(3 * p + q, 3 * r + s)] = se * levi_civita(q, s, f) * a[(e, f)];
                }
            }
        }
    }
    z
}

/// The directional derivative of the cofactor, `dcof(F)[X] = Z(F) · vec X` (also equal to
/// `Z(X) · vec F`), without forming Z.
pub fn cofactor_derivative(f: &Matrix3<f64>, x: &Matrix3<f64>) -> Matrix3<f64> {
    let mut c = Matrix3::zeros();
    for a in 0..3 {
        for b in 0..3 {
            let (a1, a2) = ((a + 1) % 3, (a + 2) % 3);
            let (b1, b2) = ((b + 1) % 3, (b + 2) % 3);
            c[(a, b)] = x[(a1, b1)] * f[(a2, b2)] + f[(a1, b1)] * x[(a2, b2)]
                - x[(a1, b2)] * f[(a2, b1)]
                - f[(a1, b2)] * x[(a2, b1)];
        }
    }
    c
}

/// Row-major flattening of a 3×3 matrix (index `3c + j`).
pub fn flatten(m: &Matrix3<f64>) -> SVector<f64, 9> {
    SVector::<f64, 9>::from_fn(|i, _| m[(i / 3, i % 3)])
}

/// Inverse of [`flatten`].
pub fn unflatten(v: &[f64]) -> Matrix3<f64> {
    Matrix3::from_fn(|c, j| v[3 * c + j])
}

/// Everything about one IP's energy that the reduced projection needs, in the variables
/// `(F, g, e)` with `g_l = cof F : D_l` and `e_l = F : cof D_l`, apart from the part that is
/// quadratic in `D` (`½ c_D Σ_l h_l² ‖D_l‖²` with `c_D` = [`quadratic_gradient_coefficient`]).
///
/// The full energy is `W(F, g(F, D), e(F, D)) + ½ c_D Σ h_l² ‖D_l‖²`. W is linear in e and
/// has no g–e coupling (`∂²W/∂e² = ∂²W/∂g∂e = 0`) for both models.
///
/// The first derivatives only ([`local_response`]); the second ones are [`LocalSecondOrder`]
/// ([`local_response_with_hessian`]), kept apart so that a force evaluation neither fills
/// nor moves them.
#[derive(Clone, Debug)]
pub struct LocalResponse {
    /// `W`, J.
    pub energy: f64,
    /// `∂W/∂F` at fixed g (row-major, index `3c + j`), J.
    pub d_f: SVector<f64, 9>,
    /// `∂W/∂g_l`, J·m.
    pub d_g: [f64; 3],
    /// `∂W/∂e_l`, J·m².
    pub d_e: [f64; 3],
}

/// The second derivatives of W in `(F, g, e)` (see [`LocalResponse`]).
#[derive(Clone, Debug)]
pub struct LocalSecondOrder {
    /// `∂²W/∂F²` at fixed g.
    pub d_ff: Matrix9,
    /// `∂²W/∂F∂g_l`, column l.
    pub d_fg: SMatrix<f64, 9, 3>,
    /// `∂²W/∂g²` (diagonal).
    pub d_gg: [f64; 3],
    /// `∂²W/∂F∂e_l`, column l.
    pub d_fe: SMatrix<f64, 9, 3>,
}

/// The constitutive quantities at one IP for one model.
pub struct LocalKinematics {
    pub f: Matrix3<f64>,
    /// `H = F − I`, kept separately so that small strains lose no precision.
    pub h: Matrix3<f64>,
    /// `J − 1 = tr H + tr cof H + det H`, free of cancellation.
    pub j_minus_one: f64,
    /// `cof H`.
    pub cof_h: Matrix3<f64>,
    /// `tr cof H + det H` (the part of J − 1 above first order in H).
    pub i2_det: f64,
    pub cof: Matrix3<f64>,
    /// `g_l = cof F : D_l` (`∂_l J`).
    pub g: [f64; 3],
    /// `e_l = F : cof D_l` (`½ ∂_l² J` along the cuboid).
    pub e: [f64; 3],
    /// `cof D_l` (`∂e_l/∂F`).
    pub cof_d: [Matrix3<f64>; 3],
}

impl LocalKinematics {
    /// Kinematics at F.
    pub fn new(f: &Matrix3<f64>, d: &[Matrix3<f64>; 3]) -> Self {
        Self::from_displacement_gradient(&(f - Matrix3::identity()), d)
    }

    /// `∂²J/∂F² = Z(F)` (for Hessians).
    pub fn det_hessian(&self) -> Matrix9 {
        triple_product_matrix(&self.f)
    }

    /// Kinematics from the displacement gradient `H = F − I` (the precise form).
    pub fn from_displacement_gradient(h: &Matrix3<f64>, d: &[Matrix3<f64>; 3]) -> Self {
        let f = h + Matrix3::identity();
        let cof_h = cofactor(h);
        // det H by cofactor expansion along the first row.
        let det_h =
            h[(0, 0)] * cof_h[(0, 0)] + h[(0, 1)] * cof_h[(0, 1)] + h[(0, 2)] * cof_h[(0, 2)];
        let i2_det = cof_h.trace() + det_h;
        // cof(I + H) = cof H + (1 + tr H) I − Hᵀ.
        let cof = cof_h + Matrix3::identity() * (1.0 + h.trace()) - h.transpose();
        let g = [cof.dot(&d[0]), cof.dot(&d[1]), cof.dot(&d[2])];
        let cof_d = [cofactor(&d[0]), cofactor(&d[1]), cofactor(&d[2])];
        let e = [f.dot(&cof_d[0]), f.dot(&cof_d[1]), f.dot(&cof_d[2])];
        LocalKinematics {
            f,
            h: *h,
            j_minus_one: h.trace() + i2_det,
            cof_h,
            i2_det,
            cof,
            g,
            e,
            cof_d,
        }
    }
}

/// `c_D` of the quadratic `D` term `½ c_D Σ_l h_l² ‖D_l‖²`, in J (h_l² ‖D_l‖² is
/// dimensionless): μV/12 for Neo-Hookean, μV/6 for ARAP.
pub fn quadratic_gradient_coefficient(model: MaterialModel, p: &CuboidPoint) -> f64 {
    match model {
        MaterialModel::NeoHookean => p.mu * p.volume / 12.0,
        MaterialModel::Arap => p.mu * p.volume / 6.0,
    }
}

/// Evaluates `W` and its first derivatives in `(F, g, e)` (see [`LocalResponse`]).
pub fn local_response(model: MaterialModel, p: &CuboidPoint, k: &LocalKinematics) -> LocalResponse {
    match model {
        MaterialModel::NeoHookean => neo_hookean_local(p, k, &NeoHookeanScalars::at(p, k)),
        MaterialModel::Arap => arap_local(p, k, &polar(&k.f)),
    }
}

/// Evaluates `W` with its first and second derivatives in `(F, g, e)`.
pub fn local_response_with_hessian(
    model: MaterialModel,
    p: &CuboidPoint,
    k: &LocalKinematics,
) -> (LocalResponse, LocalSecondOrder) {
    match model {
        MaterialModel::NeoHookean => {
            let sc = NeoHookeanScalars::at(p, k);
            (neo_hookean_local(p, k, &sc), neo_hookean_second(p, k, &sc))
        }
        MaterialModel::Arap => {
            let pol = polar(&k.f);
            (arap_local(p, k, &pol), arap_second(p, &pol))
        }
    }
}

/// `j − log(1 + j)` given `log1p_j = log(1 + j)`, accurate also for small j.
fn log1p_remainder(j: f64, log1p_j: f64) -> f64 {
    if j.abs() < 1e-3 {
        let j2 = j * j;
        j2 * (0.5 - j / 3.0 + j2 / 4.0 - j2 * j / 5.0 + j2 * j2 / 6.0)
    } else {
        j - log1p_j
    }
}

/// The isochoric-plus-log part `μ/2 (‖F‖² − 3) − μ ℓ(J)` and its F-gradient (before the
/// λ terms), computed without cancellation at small strain on the regular branch.
fn neo_hookean_mu_part(mu: f64, k: &LocalKinematics, l: &SafeLog) -> (f64, Matrix3<f64>) {
    let j = 1.0 + k.j_minus_one;
    if j >= J_SAFE {
        let (ch, i2_det) = (&k.cof_h, k.i2_det);
        let energy =
            mu * (0.5 * k.h.norm_squared() - i2_det + log1p_remainder(k.j_minus_one, l.value));
        // F − cof F / J = H + ((i₂ + det H) I + Hᵀ − cof H) / J.
        let diff = k.h + (Matrix3::identity() * i2_det + k.h.transpose() - ch) / j;
        (energy, diff * mu)
    } else {
        let energy = 0.5 * mu * (k.f.norm_squared() - 3.0) - mu * l.value;
        (energy, (k.f - k.cof * l.d1) * mu)
    }
}

/// The scalars shared by the Neo-Hookean energy, its gradient and its Hessian at one IP.
struct NeoHookeanScalars {
    log: SafeLog,
    /// `q = Σ h² g²`, `pe = Σ h² e`.
    q: f64,
    pe: f64,
    /// The cuboid terms `A(J) q + B(J) pe`: A = s ℓ'² − t ℓ'', B = −2t ℓ' (s = λV/24,
    /// t = μV/24) and their
    /// J-derivatives a1, a2, b1, b2.
    a0: f64,
    a1: f64,
    a2: f64,
    b0: f64,
    b1: f64,
    b2: f64,
}

impl NeoHookeanScalars {
    fn at(p: &CuboidPoint, k: &LocalKinematics) -> Self {
        let (mu, lambda, v) = (p.mu, p.lambda, p.volume);
        let l = SafeLog::at(k.j_minus_one);
        let (s, t) = (lambda * v / 24.0, mu * v / 24.0);
        NeoHookeanScalars {
            q: (0..3).map(|i| p.extent_sq[i] * k.g[i] * k.g[i]).sum(),
            pe: (0..3).map(|i| p.extent_sq[i] * k.e[i]).sum(),
            a0: s * l.d1 * l.d1 - t * l.d2,
            a1: 2.0 * s * l.d1 * l.d2 - t * l.d3,
            a2: 2.0 * s * (l.d2 * l.d2 + l.d1 * l.d3) - t * l.d4,
            b0: -2.0 * t * l.d1,
            b1: -2.0 * t * l.d2,
            b2: -2.0 * t * l.d3,
            log: l,
        }
    }
}

fn neo_hookean_local(
    p: &CuboidPoint,
    k: &LocalKinematics,
    sc: &NeoHookeanScalars,
) -> LocalResponse {
    let (lambda, v, l) = (p.lambda, p.volume, &sc.log);
    let (mu_energy, mu_stress) = neo_hookean_mu_part(p.mu, k, l);
    let energy = v * (mu_energy + 0.5 * lambda * l.value * l.value) + sc.a0 * sc.q + sc.b0 * sc.pe;
    let coef = v * lambda * l.value * l.d1 + sc.a1 * sc.q + sc.b1 * sc.pe;
    LocalResponse {
        energy,
        d_f: flatten(&mu_stress) * v + flatten(&k.cof) * coef,
        d_g: [0, 1, 2].map(|i| 2.0 * sc.a0 * p.extent_sq[i] * k.g[i]),
        d_e: [0, 1, 2].map(|i| sc.b0 * p.extent_sq[i]),
    }
}

fn neo_hookean_second(
    p: &CuboidPoint,
    k: &LocalKinematics,
    sc: &NeoHookeanScalars,
) -> LocalSecondOrder {
    let (mu, lambda, v, l) = (p.mu, p.lambda, p.volume, &sc.log);
    let cof = flatten(&k.cof);
    let coef_j = v * (-mu + lambda * l.value) * l.d1 + sc.a1 * sc.q + sc.b1 * sc.pe;
    let coef_cc =
        v * (lambda * l.d1 * l.d1 + (-mu + lambda * l.value) * l.d2) + sc.a2 * sc.q + sc.b2 * sc.pe;
    let mut out = LocalSecondOrder {
        d_ff: Matrix9::identity() * (v * mu)
            + cof * cof.transpose() * coef_cc
            + k.det_hessian() * coef_j,
        d_fg: SMatrix::zeros(),
        d_gg: [0.0; 3],
        d_fe: SMatrix::zeros(),
    };
    for i in 0..3 {
        out.d_fg
            .set_column(i, &(cof * (2.0 * sc.a1 * p.extent_sq[i] * k.g[i])));
        out.d_fe.set_column(i, &(cof * (sc.b1 * p.extent_sq[i])));
        out.d_gg[i] = 2.0 * sc.a0 * p.extent_sq[i];
    }
    out
}

/// The polar decomposition `F = R S` (det R = +1 also for inverted F) with the signed
/// singular values and the SVD factors: `F = U diag(σ) Vᵀ`, U and V rotations.
struct Polar {
    r: Matrix3<f64>,
    u: Matrix3<f64>,
    sigma: [f64; 3],
    v: Matrix3<f64>,
}

fn polar(f: &Matrix3<f64>) -> Polar {
    let svd = f.svd(true, true);
    let mut u = svd.u.expect("svd u");
    let mut vt = svd.v_t.expect("svd v_t");
    let mut sigma = [
        svd.singular_values[0],
        svd.singular_values[1],
        svd.singular_values[2],
    ];
    if u.determinant() < 0.0 {
        u.column_mut(2).neg_mut();
        sigma[2] = -sigma[2];
    }
    if vt.determinant() < 0.0 {
        vt.row_mut(2).neg_mut();
        sigma[2] = -sigma[2];
    }
    Polar {
        r: u * vt,
        u,
        sigma,
        v: vt.transpose(),
    }
}

/// Smallest denominator σ_i + σ_j used in the rotation derivative (degenerate F).
const MIN_SIGMA_SUM: f64 = 1e-8;

fn arap_local(p: &CuboidPoint, k: &LocalKinematics, pol: &Polar) -> LocalResponse {
    let c = p.mu * p.volume;
    let diff = k.f - pol.r;
    LocalResponse {
        energy: c * diff.norm_squared(),
        d_f: flatten(&diff) * (2.0 * c),
        d_g: [0.0; 3],
        d_e: [0.0; 3],
    }
}

fn arap_second(p: &CuboidPoint, pol: &Polar) -> LocalSecondOrder {
    let c = p.mu * p.volume;
    let (u, sigma, vmat) = (&pol.u, &pol.sigma, &pol.v);
    let mut dr = Matrix9::zeros();
    for col in 0..9 {
        let mut x = Matrix3::zeros();
        x[(col / 3, col % 3)] = 1.0;
        let m = u.transpose() * x * vmat;
        let mut omega = Matrix3::zeros();
        for i in 0..3 {
            for j in 0..3 {
                if i != j {
                    let sum = sigma[i] + sigma[j];
                    let den = if sum.abs() < MIN_SIGMA_SUM {
                        MIN_SIGMA_SUM.copysign(sum)
                    } else {
                        sum
                    };
                    omega[(i, j)] = (m[(i, j)] - m[(j, i)]) / den;
                }
            }
        }
        dr.set_column(col, &flatten(&(u * omega * vmat.transpose())));
    }
    LocalSecondOrder {
        d_ff: (Matrix9::identity() - dr) * (2.0 * c),
        d_fg: SMatrix::zeros(),
        d_gg: [0.0; 3],
        d_fe: SMatrix::zeros(),
    }
}

/// Unpacks the flat 36-vector of the module docs.
pub fn unpack(v: &[f64]) -> (Matrix3<f64>, [Matrix3<f64>; 3]) {
    (
        unflatten(&v[0..9]),
        [
            unflatten(&v[9..18]),
            unflatten(&v[18..27]),
            unflatten(&v[27..36]),
        ],
    )
}

/// Total integrated energy of the IP, J.
pub fn energy(
    model: MaterialModel,
    p: &CuboidPoint,
    f: &Matrix3<f64>,
    d: &[Matrix3<f64>; 3],
) -> f64 {
    let k = LocalKinematics::new(f, d);
    let w = local_response(model, p, &k).energy;
    let cd = quadratic_gradient_coefficient(model, p);
    w + 0.5
        * cd
        * (0..3)
            .map(|l| p.extent_sq[l] * d[l].norm_squared())
            .sum::<f64>()
}

/// Gradient of [`energy`] in the flat 36-vector layout.
pub fn gradient(
    model: MaterialModel,
    p: &CuboidPoint,
    f: &Matrix3<f64>,
    d: &[Matrix3<f64>; 3],
) -> Vector36 {
    let k = LocalKinematics::new(f, d);
    let w = local_response(model, p, &k);
    let cd = quadratic_gradient_coefficient(model, p);
    let mut out = Vector36::zeros();
    let mut pf = w.d_f;
    for (l, dl) in d.iter().enumerate() {
        // ∂g_l/∂F = ∂e_l/∂D_l = Y_l; ∂g_l/∂D_l = cof F; ∂e_l/∂F = cof D_l.
        let y = flatten(&k.det_hessian_apply(dl));
        pf += y * w.d_g[l] + flatten(&k.cof_d[l]) * w.d_e[l];
        let dl = flatten(&k.cof) * w.d_g[l] + y * w.d_e[l] + flatten(dl) * (cd * p.extent_sq[l]);
        out.fixed_rows_mut::<9>(9 + 9 * l).copy_from(&dl);
    }
    out.fixed_rows_mut::<9>(0).copy_from(&pf);
    out
}

impl LocalKinematics {
    /// `∂(cof F : A)/∂F = Z(F) · vec A`, as a matrix.
    pub fn det_hessian_apply(&self, a: &Matrix3<f64>) -> Matrix3<f64> {
        cofactor_derivative(&self.f, a)
    }
}

/// Hessian of [`energy`] in the flat 36-vector layout (dense; for tests and full-space use).
pub fn hessian(
    model: MaterialModel,
    p: &CuboidPoint,
    f: &Matrix3<f64>,
    d: &[Matrix3<f64>; 3],
) -> Hessian36 {
    let k = LocalKinematics::new(f, d);
    let (w, w2) = local_response_with_hessian(model, p, &k);
    let det_hessian = k.det_hessian();
    let cd = quadratic_gradient_coefficient(model, p);
    let cof = flatten(&k.cof);
    // Jacobians of g and e with respect to v: dg_l/dv = [Y_l, cof F at block l],
    // de_l/dv = [cof D_l, Y_l at block l].
    let mut dg = SMatrix::<f64, 3, 36>::zeros();
    let mut de = SMatrix::<f64, 3, 36>::zeros();
    let mut d_hat = Matrix3::zeros();
    for (l, dl) in d.iter().enumerate() {
        let y = flatten(&k.det_hessian_apply(dl));
        dg.fixed_view_mut::<1, 9>(l, 0).copy_from(&y.transpose());
        dg.fixed_view_mut::<1, 9>(l, 9 + 9 * l)
            .copy_from(&cof.transpose());
        de.fixed_view_mut::<1, 9>(l, 0)
            .copy_from(&flatten(&k.cof_d[l]).transpose());
        de.fixed_view_mut::<1, 9>(l, 9 + 9 * l)
            .copy_from(&y.transpose());
        d_hat += dl * w.d_g[l];
    }
    let mut h = Hessian36::zeros();
    // W_FF + Σ_l (∂W/∂g_l) ∂²g_l/∂F² (∂²e_l/∂F² = 0).
    h.fixed_view_mut::<9, 9>(0, 0)
        .copy_from(&(w2.d_ff + triple_product_matrix(&d_hat)));
    for (l, dl) in d.iter().enumerate() {
        // ∂²g_l/∂F∂D_l = Z(F), ∂²e_l/∂F∂D_l = Z(D_l), ∂²e_l/∂D_l² = Z(F).
        let block = det_hessian * w.d_g[l] + triple_product_matrix(dl) * w.d_e[l];
        h.fixed_view_mut::<9, 9>(0, 9 + 9 * l).copy_from(&block);
        h.fixed_view_mut::<9, 9>(9 + 9 * l, 0)
            .copy_from(&block.transpose());
        let dd = det_hessian * w.d_e[l] + Matrix9::identity() * (cd * p.extent_sq[l]);
        h.fixed_view_mut::<9, 9>(9 + 9 * l, 9 + 9 * l)
            .copy_from(&dd);
    }
    // Chain terms through g and e: dgᵀ W_gg dg + W_Fg dg + dgᵀ W_gF + W_Fe de + deᵀ W_eF.
    let mut wgg = SMatrix::<f64, 3, 3>::zeros();
    for l in 0..3 {
        wgg[(l, l)] = w2.d_gg[l];
    }
    h += dg.transpose() * wgg * dg;
    let mut wfg36 = SMatrix::<f64, 36, 3>::zeros();
    wfg36.fixed_view_mut::<9, 3>(0, 0).copy_from(&w2.d_fg);
    let mut wfe36 = SMatrix::<f64, 36, 3>::zeros();
    wfe36.fixed_view_mut::<9, 3>(0, 0).copy_from(&w2.d_fe);
    let cross = wfg36 * dg + wfe36 * de;
    h += cross + cross.transpose();
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::fd::{approximate_gradient, approximate_jacobian, relative_error};

    fn point() -> CuboidPoint {
        CuboidPoint {
            volume: 2e-3,
            extent_sq: [0.01, 0.0144, 0.0081],
            mu: 3.4e5,
            lambda: 3.1e6,
        }
    }

    /// A deformation far from rest: stretched, sheared, with a sizeable gradient of F.
    fn state(scale: f64) -> Vec<f64> {
        let mut v: Vec<f64> = (0..36)
            .map(|i| scale * (((i * 37 + 11) % 17) as f64 / 17.0 - 0.5))
            .collect();
        for c in 0..3 {
            v[4 * c] += 1.0;
        }
        for x in &mut v[9..] {
            *x *= 3.0;
        }
        v
    }

    fn check_derivatives(model: MaterialModel, v: &[f64]) {
        let p = point();
        let e = |x: &[f64]| {
            let (f, d) = unpack(x);
            energy(model, &p, &f, &d)
        };
        let (f, d) = unpack(v);
        let g = gradient(model, &p, &f, &d);
        let g_fd = approximate_gradient(e, v, 1e-6);
        let err = relative_error(g.as_slice(), &g_fd, 1e-9);
        assert!(err < 1e-6, "{model:?} gradient error {err}");
        let h = hessian(model, &p, &f, &d);
        let h_fd = approximate_jacobian(
            |x| {
                let (f, d) = unpack(x);
                gradient(model, &p, &f, &d).as_slice().to_vec()
            },
            v,
            1e-6,
        );
        let h_rowmajor: Vec<f64> = (0..36)
            .flat_map(|i| (0..36).map(move |j| (i, j)))
            .map(|(i, j)| h[(i, j)])
            .collect();
        let err = relative_error(&h_rowmajor, &h_fd, 1e-6);
        assert!(err < 1e-5, "{model:?} hessian error {err}");
        assert!((h - h.transpose()).norm() <= 1e-9 * h.norm());
    }

    #[test]
    fn neo_hookean_derivatives_match_finite_differences() {
        check_derivatives(MaterialModel::NeoHookean, &state(0.6));
        check_derivatives(MaterialModel::NeoHookean, &state(0.1));
    }

    #[test]
    fn neo_hookean_derivatives_match_in_the_inverted_continuation() {
        let mut v = state(0.3);
        // Flip one column of F: J < 0.
        for c in 0..3 {
            v[3 * c] = -v[3 * c];
        }
        let (f, _) = unpack(&v);
        assert!(f.determinant() < J_SAFE);
        check_derivatives(MaterialModel::NeoHookean, &v);
        let p = point();
        let (f, d) = unpack(&v);
        assert!(energy(MaterialModel::NeoHookean, &p, &f, &d).is_finite());
        let zero = [Matrix3::zeros(); 3];
        assert!(energy(MaterialModel::NeoHookean, &p, &Matrix3::zeros(), &zero).is_finite());
    }

    #[test]
    fn arap_derivatives_match_finite_differences() {
        check_derivatives(MaterialModel::Arap, &state(0.6));
        check_derivatives(MaterialModel::Arap, &state(0.1));
    }

    #[test]
    fn energy_and_force_vanish_at_rest_and_energy_is_rotation_invariant() {
        let p = point();
        let zero = [Matrix3::zeros(); 3];
        for model in [MaterialModel::NeoHookean, MaterialModel::Arap] {
            assert!(energy(model, &p, &Matrix3::identity(), &zero).abs() < 1e-12);
            let g = gradient(model, &p, &Matrix3::identity(), &zero);
            assert!(g.norm() < 1e-9, "{model:?} rest force {}", g.norm());
            let (f, d) = unpack(&state(0.5));
            let r = nalgebra::Rotation3::from_euler_angles(0.7, -1.2, 2.1).into_inner();
            let rd = [r * d[0], r * d[1], r * d[2]];
            let e0 = energy(model, &p, &f, &d);
            let e1 = energy(model, &p, &(r * f), &rd);
            assert!(
                (e0 - e1).abs() <= 1e-10 * e0.abs(),
                "{model:?}: {e0} vs {e1}"
            );
        }
    }

    #[test]
    fn neo_hookean_tangent_at_rest_is_linear_elasticity_with_cuboid_terms() {
        let p = point();
        let zero = [Matrix3::zeros(); 3];
        let h = hessian(MaterialModel::NeoHookean, &p, &Matrix3::identity(), &zero);
        // A pure stretch e along x: energy ½ (2μ + λ) V e², so H_xx,xx = (2μ + λ) V.
        assert!((h[(0, 0)] - (2.0 * p.mu + p.lambda) * p.volume).abs() < 1e-6 * h[(0, 0)]);
        // Gradient of a stretch along x in direction y: (2μ + λ) V/12 h_y², as for the exact
        // integral of linear elasticity over the cuboid.
        let want = (2.0 * p.mu + p.lambda) * p.volume / 12.0 * p.extent_sq[1];
        assert!((h[(18, 18)] - want).abs() < 1e-9 * want);
        // The whole second-moment block: V/12 Σ_l h_l² [μ ‖sym D_l‖² + λ/2 (tr D_l)²] for any D.
        let v = Vector36::from_fn(|i, _| {
            if i < 9 {
                0.0
            } else {
                ((i * 7 + 2) % 11) as f64 - 5.0
            }
        });
        let (_, d) = unpack(v.as_slice());
        let exact: f64 = (0..3)
            .map(|l| {
                let sym = (d[l] + d[l].transpose()) * 0.5;
                p.volume / 12.0
                    * p.extent_sq[l]
                    * (p.mu * sym.norm_squared() + 0.5 * p.lambda * d[l].trace().powi(2))
            })
            .sum();
        let quad = 0.5 * v.dot(&(h * v));
        assert!((quad - exact).abs() < 1e-12 * exact, "{quad} vs {exact}");
    }

    #[test]
    fn a_varying_rotation_costs_no_energy_to_second_order() {
        // Bending at rest: F = I, every D_l skew. The exact integral of Ψ(I + Σ X_l D_l) over
        // the cuboid vanishes to second order; the seed's expansion would charge μV/24 h² ‖D‖².
        let p = point();
        let skew = |a: f64, b: f64, c: f64| Matrix3::new(0.0, -c, b, c, 0.0, -a, -b, a, 0.0);
        let d = [
            skew(0.3, -0.2, 0.5),
            skew(-0.1, 0.4, 0.2),
            skew(0.25, 0.1, -0.3),
        ];
        for eps in [1e-3, 1e-4] {
            let de = d.map(|m| m * eps);
            let e = energy(MaterialModel::NeoHookean, &p, &Matrix3::identity(), &de);
            let seed_term: f64 = (0..3)
                .map(|l| p.mu * p.volume / 24.0 * p.extent_sq[l] * de[l].norm_squared())
                .sum();
            assert!(e.abs() < 1e-6 * seed_term, "eps {eps}: {e} vs {seed_term}");
        }
    }

    #[test]
    fn triple_product_matrix_is_the_determinant_hessian() {
        let (f, d) = unpack(&state(0.7));
        let z = triple_product_matrix(&f);
        let fd = approximate_jacobian(
            |x| flatten(&cofactor(&unflatten(x))).as_slice().to_vec(),
            flatten(&f).as_slice(),
            1e-6,
        );
        let zr: Vec<f64> = (0..81).map(|i| z[(i / 9, i % 9)]).collect();
        assert!(relative_error(&zr, &fd, 1e-9) < 1e-8);
        let dc = cofactor_derivative(&f, &d[1]);
        assert!((flatten(&dc) - z * flatten(&d[1])).norm() < 1e-12 * dc.norm());
        assert!(
            (flatten(&dc) - triple_product_matrix(&d[1]) * flatten(&f)).norm() < 1e-12 * dc.norm()
        );
    }

    #[test]
    fn tiny_strains_keep_full_precision() {
        // At strains of 1e-7 the energy is ½ vᵀ K v to O(strain) relative; a naive
        // ‖F‖² − 3 would lose every digit.
        let p = point();
        let zero = [Matrix3::zeros(); 3];
        let k0 = hessian(MaterialModel::NeoHookean, &p, &Matrix3::identity(), &zero);
        let mut v = Vector36::zeros();
        for i in 0..9 {
            v[i] = 1e-7 * (((i * 5 + 3) % 7) as f64 / 7.0 - 0.4);
        }
        let (h, d) = unpack(v.as_slice());
        let kin = LocalKinematics::from_displacement_gradient(&h, &d);
        let e = local_response(MaterialModel::NeoHookean, &p, &kin);
        let quad = 0.5 * v.dot(&(k0 * v));
        assert!(
            (e.energy - quad).abs() < 1e-5 * quad,
            "{} vs {quad}",
            e.energy
        );
        let force = (k0 * v).fixed_rows::<9>(0).into_owned();
        assert!((e.d_f - force).norm() < 1e-5 * force.norm());
    }

    #[test]
    fn safe_log_is_c2_at_the_switch() {
        let a = SafeLog::at(J_SAFE * (1.0 + 1e-12) - 1.0);
        let b = SafeLog::at(J_SAFE * (1.0 - 1e-12) - 1.0);
        assert!((a.value - b.value).abs() < 1e-9);
        assert!((a.d1 - b.d1).abs() < 1e-7 * a.d1);
        assert!((a.d2 - b.d2).abs() < 1e-7 * a.d2.abs());
    }
}
