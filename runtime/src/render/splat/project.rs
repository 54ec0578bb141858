//! EWA projection of deformed splats to screen-space Gaussians with their colours (the
//! conventions are in the module documentation of [`super`]).

use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
mod avx2;

use super::composite::Kernel;
use super::sh;
use super::{CUTOFF_SIGMAS, DILATION, DeformedSplats, MIN_ALPHA, NEAR, SplatCloud};
use crate::render::camera::Camera;

/// Splats per parallel task.
const CHUNK: usize = 1024;

/// One splat on screen. A culled splat has an empty pixel box (`x0 > x1`). 60 bytes, aligned
/// to a 64-byte cache line: the shade pass reads them at random and fetches one line each.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[repr(C, align(64))]
pub struct Projected {
    /// Projected centre, continuous pixel coordinates (u right, w down).
    pub mean: [f32; 2],
    /// Σ₂⁻¹ as (a, b, c): `q = a du² + 2b du dw + c dw²`.
    pub conic: [f32; 3],
    pub opacity: f32,
    /// The footprint's cut on q: the 3σ ellipse (9), or the smaller one outside which α falls
    /// below [`MIN_ALPHA`], `2 ln(o / MIN_ALPHA)`.
    pub cut: f32,
    pub colour: [f32; 3],
    /// View depth t of the centre, scene units.
    pub depth: f32,
    /// Inclusive pixel ranges whose centres can lie inside the 3σ ellipse, clamped to the image.
    pub x0: i32,
    pub x1: i32,
    pub y0: i32,
    pub y1: i32,
}

impl Projected {
    fn culled() -> Self {
        Projected {
            x0: 1,
            x1: 0,
            ..Self::default()
        }
    }

    pub fn is_visible(&self) -> bool {
        self.x0 <= self.x1 && self.y0 <= self.y1
    }
}

/// What every splat's projection shares: the camera in f32.
struct View {
    origin: [f32; 3],
    /// World-to-camera rotation Rᵀ, row-major (rows: right, up, back).
    w: [[f32; 3]; 3],
    focal: f32,
    half: [f32; 2],
    size: [i32; 2],
}

impl View {
    fn new(cam: &Camera) -> Self {
        let r = &cam.rotation;
        View {
            origin: [cam.position.x, cam.position.y, cam.position.z].map(|v| v as f32),
            w: std::array::from_fn(|a| std::array::from_fn(|b| r[(b, a)] as f32)),
            focal: cam.focal() as f32,
            half: [0.5 * cam.width as f32, 0.5 * cam.height as f32],
            size: [cam.width as i32, cam.height as i32],
        }
    }
}

/// Projects every splat into `out` (resized to the cloud's length), in parallel, with the
/// fastest [`Kernel`] this CPU runs.
pub fn project_all(
    cloud: &SplatCloud,
    deformed: &DeformedSplats,
    cam: &Camera,
    out: &mut Vec<Projected>,
) {
    project_with(Kernel::detect(), cloud, deformed, cam, out);
}

/// [`project_all`] with the given kernel: [`Kernel::Avx2`] eight splats at a time (module
/// `avx2`), [`Kernel::Scalar`] one at a time by the portable code. The caller makes sure the
/// CPU runs the kernel (as [`Kernel::detect`] does).
pub(super) fn project_with(
    kernel: Kernel,
    cloud: &SplatCloud,
    deformed: &DeformedSplats,
    cam: &Camera,
    out: &mut Vec<Projected>,
) {
    let view = View::new(cam);
    out.resize(cloud.len(), Projected::default());
    out.par_chunks_mut(CHUNK)
        .enumerate()
        .for_each(|(c, chunk)| match kernel {
            Kernel::Scalar => project_chunk(cloud, deformed, c * CHUNK, &view, chunk),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the caller only passes `Kernel::Avx2` on a CPU with AVX2 and FMA.
            Kernel::Avx2 => unsafe {
                avx2::project_chunk(cloud, deformed, c * CHUNK, &view, chunk)
            },
        });
}

/// Splats `first..first + out.len()` into `out`.
fn project_chunk(
    cloud: &SplatCloud,
    deformed: &DeformedSplats,
    first: usize,
    view: &View,
    out: &mut [Projected],
) {
    for (j, o) in out.iter_mut().enumerate() {
        *o = project(cloud, deformed, first + j, view).unwrap_or_else(Projected::culled);
    }
}

/// `F Σ Fᵀ` for Σ as (xx, yy, zz, xy, xz, yz), F row-major; the result as a full 3×3.
#[inline(always)]
fn push_forward(f: &[f32; 9], s: &[f32; 6]) -> [[f32; 3]; 3] {
    let m = [[s[0], s[3], s[4]], [s[3], s[1], s[5]], [s[4], s[5], s[2]]];
    let fs: [[f32; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| (0..3).map(|k| f[3 * i + k] * m[k][j]).sum())
    });
    std::array::from_fn(|i| std::array::from_fn(|j| (0..3).map(|k| fs[i][k] * f[3 * j + k]).sum()))
}

/// The view-direction clamp of the projection's Jacobian, in half fields of view (3DGS: 1.3).
pub const FRUSTUM_CLAMP: f32 = 1.3;

/// Splat i on screen, `None` when culled (behind the near plane, degenerate, invisible, or
/// with an inverted F when its colour needs the rotation).
#[inline(always)]
fn project(cloud: &SplatCloud, deformed: &DeformedSplats, i: usize, v: &View) -> Option<Projected> {
    let opacity = cloud.opacity[i];
    if opacity < MIN_ALPHA {
        return None;
    }
    let p = deformed.position[i];
    let rel: [f32; 3] = std::array::from_fn(|a| p[a] - v.origin[a]);
    let cs: [f32; 3] =
        std::array::from_fn(|a| v.w[a][0] * rel[0] + v.w[a][1] * rel[1] + v.w[a][2] * rel[2]);
    let t = -cs[2];
    if t.is_nan() || t < NEAR {
        return None;
    }
    let f = &deformed.f[i];
    let sigma = push_forward(f, &cloud.covariance[i]);
    let (ft, ft2) = (v.focal / t, v.focal / (t * t));
    // The Jacobian is taken at the centre's view direction clamped to [`FRUSTUM_CLAMP`] times
    // the half field of view (as 3DGS does): far outside the view cone the linearisation would
    // blow a splat up over the whole image.
    let clamp = |x: f32, half: f32| {
        let lim = FRUSTUM_CLAMP * half / v.focal;
        (x / t).clamp(-lim, lim) * t
    };
    let (jx, jy) = (clamp(cs[0], v.half[0]), clamp(cs[1], v.half[1]));
    // Rows of J·W (2×3).
    let rows: [[f32; 3]; 2] = [
        std::array::from_fn(|b| ft * v.w[0][b] + ft2 * jx * v.w[2][b]),
        std::array::from_fn(|b| -ft * v.w[1][b] - ft2 * jy * v.w[2][b]),
    ];
    let quad = |r: &[f32; 3], s: &[f32; 3]| -> f32 {
        (0..3)
            .map(|a| r[a] * (0..3).map(|b| sigma[a][b] * s[b]).sum::<f32>())
            .sum()
    };
    let a = quad(&rows[0], &rows[0]) + DILATION;
    let b = quad(&rows[0], &rows[1]);
    let c = quad(&rows[1], &rows[1]) + DILATION;
    let det = a * c - b * b;
    if !(det > 0.0 && det.is_finite()) {
        return None;
    }
    let mean = [v.half[0] + ft * cs[0], v.half[1] - ft * cs[1]];
    let cut = (CUTOFF_SIGMAS * CUTOFF_SIGMAS).min(2.0 * (opacity / MIN_ALPHA).ln());
    let ext = [(cut * a).sqrt(), (cut * c).sqrt()];
    // Pixel k has its centre at k + ½.
    let lo = |a: usize| ((mean[a] - ext[a] - 0.5).ceil().max(0.0)).min(v.size[a] as f32) as i32;
    let hi =
        |a: usize| ((mean[a] + ext[a] - 0.5).floor().min((v.size[a] - 1) as f32)).max(-1.0) as i32;
    let (x0, x1, y0, y1) = (lo(0), hi(0), lo(1), hi(1));
    if x0 > x1 || y0 > y1 {
        return None;
    }
    let norm = (rel[0] * rel[0] + rel[1] * rel[1] + rel[2] * rel[2]).sqrt();
    let mut dir = rel.map(|x| x / norm);
    if cloud.sh_degree > 0 {
        let r = sh::polar_rotation(f)?;
        dir = sh::rotate_back(&r, dir);
    }
    Some(Projected {
        mean,
        conic: [c / det, -b / det, a / det],
        opacity,
        cut,
        colour: sh::colour(&cloud.sh[i], dir, cloud.sh_degree),
        depth: t,
        x0,
        x1,
        y0,
        y1,
    })
}
