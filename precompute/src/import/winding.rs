//! Robust inside/outside test for real triangle meshes: the generalized winding number, and a
//! closest-point query, both on one bounding-volume hierarchy over the triangles.
//!
//! **Winding number** (Jacobson, Kavan, Sorkine-Hornung 2013): w(q) = Σ_t Ω_t(q) / 4π, with
//! Ω_t the signed solid angle of triangle t seen from q (Van Oosterom–Strackee formula),
//! positive when q is behind the triangle (on the side opposite its right-hand-rule normal).
//! For a closed, outward-oriented mesh w = 1 inside and 0 outside; for self-overlapping closed
//! meshes it counts the layers. We call q *inside* when w(q) ≥ [`INSIDE_THRESHOLD`] = ½.
//!
//! **Open surfaces.** For a mesh with holes w is no longer an integer: it varies smoothly
//! (harmonically) across each opening, from ≈ 1 deep inside to ≈ 0 outside, and equals ½ on
//! a "soap film" spanning the hole. A hole small compared with the sampling spacing is thus
//! closed as if patched, while near a large opening (say a box with a missing face) points
//! between the rim and the missing face read w ≈ ½ and the inside region ends roughly at a
//! minimal surface across the opening. Loose flaps (a single open sheet) give w ≈ ±½ only
//! right next to the sheet, so a sheet alone encloses (almost) nothing.
//!
//! **Fast evaluation** (Barill, Dickson, Schmidt, Levin, Jacobson 2018): each BVH node stores
//! the area-weighted centre p̃ of its triangles, the radius r of the ball about p̃ holding them
//! and three moments of the oriented area: N = Σ_t a_t n_t, M = Σ_t a_t n_t ⊗ (c_t − p̃) and
//! T = Σ_t n_t ⊗ ∫_t (x − p̃)(x − p̃)ᵀ dA (a_t, n_t, c_t: area, unit normal and centroid of
//! triangle t; the integrals are exact for triangles). A node whose centre is farther than
//! β·r from q contributes the Taylor expansion, to second order about p̃, of the dipole kernel
//! F(x) = (x − q) / (4π |x − q|³) integrated against n dA, with d = p̃ − q:
//!   4π·w_node ≈ N·d/|d|³ + M : ∇F̂ + ½ T ⋮ ∇²F̂   (F̂ = 4πF, see `far_field`),
//! so the dropped terms are O((r/|d|)³) relative to the node's contribution. Nearer nodes are
//! opened and nearby triangles summed exactly. With β = [`DEFAULT_BETA`] = 2, on Spot the
//! largest error over 2,500 test points is ≈ 5e-3 and the mean ≈ 8e-4 (tests).

use rayon::prelude::*;

use crate::import::mesh::{TriangleMesh, cross, dot, sub};

/// Points with a winding number at least this are inside the shape.
pub const INSIDE_THRESHOLD: f64 = 0.5;

/// Default accuracy parameter β of the hierarchical approximation: a BVH node is evaluated by
/// its far-field expansion when its centre is more than β times its radius from the query.
pub const DEFAULT_BETA: f64 = 2.0;

/// Most triangles in a BVH leaf.
const LEAF_SIZE: usize = 4;

/// Traversal stack capacity; median splits keep the depth ≤ log₂(n / LEAF_SIZE) + 2, far below.
const STACK_SIZE: usize = 96;

/// One BVH node: bounding box, children or triangle range, and far-field data.
#[derive(Clone, Debug)]
struct Node {
    lo: [f64; 3],
    hi: [f64; 3],
    /// Leaf: first triangle (BVH order); inner: index of the left child.
    first: u32,
    /// Leaf: number of triangles (> 0); inner: 0.
    count: u32,
    /// Inner: index of the right child.
    right: u32,
    /// Area-weighted centre p̃ of the triangles (scene units).
    centre: [f64; 3],
    /// Radius of the ball about `centre` holding all the node's triangles.
    radius: f64,
    /// Far-field expansion coefficients.
    far: FarField,
}

/// A node's moments contracted into the coefficients that [`far_field`] needs: with N, M, T as
/// in the module docs, only N, tr M, the symmetric part of M, T's two traces and T's fully
/// symmetric part enter the expansion.
#[derive(Clone, Debug, Default)]
struct FarField {
    /// Vector area N = Σ a_t n_t (scene units²).
    dipole: [f64; 3],
    /// tr M (scene units³).
    m_trace: f64,
    /// dᵀ M d = Σ_s m_sym[s] d_j d_k over the pairs (j, k) of [`SYM_PAIRS`].
    m_sym: [f64; 6],
    /// Σ_ijk T_ijk (δ_ij d_k + δ_ik d_j + δ_jk d_i) = t_lin · d.
    t_lin: [f64; 3],
    /// Σ_ijk T_ijk d_i d_j d_k = Σ_m t_cubic[m] d_i d_j d_k over the triples of [`SYM_TRIPLES`].
    t_cubic: [f64; 10],
}

/// Index pairs j ≤ k of a symmetric 3 × 3 tensor.
const SYM_PAIRS: [(usize, usize); 6] = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)];

/// Index of the pair (j, k) in [`SYM_PAIRS`], either order.
const SYM_INDEX: [[usize; 3]; 3] = [[0, 1, 2], [1, 3, 4], [2, 4, 5]];

/// Index triples i ≤ j ≤ k of a fully symmetric 3 × 3 × 3 tensor.
const SYM_TRIPLES: [[usize; 3]; 10] = [
    [0, 0, 0],
    [0, 0, 1],
    [0, 0, 2],
    [0, 1, 1],
    [0, 1, 2],
    [0, 2, 2],
    [1, 1, 1],
    [1, 1, 2],
    [1, 2, 2],
    [2, 2, 2],
];

impl FarField {
    /// Contracts N, M (row-major) and T (`[i][pair (jk)]`) into the coefficients.
    fn new(dipole: [f64; 3], m: [f64; 9], t: [[f64; 6]; 3]) -> Self {
        let m_sym = SYM_PAIRS.map(|(j, k)| {
            if j == k {
                m[4 * j]
            } else {
                m[3 * j + k] + m[3 * k + j]
            }
        });
        let t_at = |i: usize, j: usize, k: usize| t[i][SYM_INDEX[j][k]];
        let t_lin = std::array::from_fn(|a| {
            2.0 * (t_at(0, 0, a) + t_at(1, 1, a) + t_at(2, 2, a)) + t[a][0] + t[a][3] + t[a][5]
        });
        let mut t_cubic = [0.0; 10];
        for idx in 0..27 {
            let (i, j, k) = (idx / 9, (idx / 3) % 3, idx % 3);
            let mut sorted = [i, j, k];
            sorted.sort_unstable();
            let slot = SYM_TRIPLES.iter().position(|&x| x == sorted).unwrap_or(0);
            t_cubic[slot] += t_at(i, j, k);
        }
        Self {
            dipole,
            m_trace: m[0] + m[4] + m[8],
            m_sym,
            t_lin,
            t_cubic,
        }
    }
}

/// Result of [`TriangleBvh::closest_point`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ClosestPoint {
    /// Index of the nearest triangle in the mesh.
    pub triangle: usize,
    /// Barycentric coordinates of the point on it (weights of corners 0, 1, 2; sum 1).
    pub barycentric: [f64; 3],
    /// The closest point itself (scene units).
    pub point: [f64; 3],
    /// Its squared distance to the query (scene units²).
    pub distance_squared: f64,
}

/// A bounding-volume hierarchy over a mesh's triangles for winding numbers and closest points.
#[derive(Clone, Debug)]
pub struct TriangleBvh {
    nodes: Vec<Node>,
    /// Triangle corners in BVH order.
    tris: Vec<[[f64; 3]; 3]>,
    /// Mesh triangle index of each BVH slot.
    order: Vec<u32>,
    beta: f64,
}

impl TriangleBvh {
    /// Builds the hierarchy (median splits along the longest axis of the centroid bounds).
    /// The mesh's face indices must be in range ([`TriangleMesh::validate`]).
    pub fn new(mesh: &TriangleMesh) -> Self {
        let mut order: Vec<u32> = (0..mesh.triangles.len() as u32).collect();
        let all: Vec<[[f64; 3]; 3]> = (0..mesh.triangles.len())
            .map(|t| mesh.triangle_points(t))
            .collect();
        let mut nodes = Vec::with_capacity(2 * all.len() / LEAF_SIZE + 1);
        if !all.is_empty() {
            build(&all, &mut order, 0, &mut nodes);
        }
        let tris = order.iter().map(|&t| all[t as usize]).collect();
        Self {
            nodes,
            tris,
            order,
            beta: DEFAULT_BETA,
        }
    }

    /// Sets the accuracy parameter β (larger is more accurate and slower; clamped to ≥ 1).
    pub fn with_beta(mut self, beta: f64) -> Self {
        self.beta = beta.max(1.0);
        self
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.tris.len()
    }

    /// Generalized winding number at `q`, hierarchical approximation (module docs).
    pub fn winding_number(&self, q: [f64; 3]) -> f64 {
        let Some(_) = self.nodes.first() else {
            return 0.0;
        };
        let mut stack = [0u32; STACK_SIZE];
        let mut top = 1;
        let mut sum = 0.0;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            let d = sub(node.centre, q);
            let dist2 = dot(d, d);
            if dist2 > (self.beta * node.radius).powi(2) {
                sum += far_field(node, d, dist2);
            } else if node.count > 0 {
                let range = node.first as usize..(node.first + node.count) as usize;
                sum += self.tris[range]
                    .iter()
                    .map(|t| solid_angle(t, q))
                    .sum::<f64>();
            } else {
                stack[top] = node.first;
                stack[top + 1] = node.right;
                top += 2;
            }
        }
        sum / (4.0 * std::f64::consts::PI)
    }

    /// Exact winding number at `q`: the plain sum over all triangles (O(n), for reference).
    pub fn winding_number_exact(&self, q: [f64; 3]) -> f64 {
        self.tris.iter().map(|t| solid_angle(t, q)).sum::<f64>() / (4.0 * std::f64::consts::PI)
    }

    /// Whether `q` is inside: w(q) ≥ [`INSIDE_THRESHOLD`].
    pub fn is_inside(&self, q: [f64; 3]) -> bool {
        self.winding_number(q) >= INSIDE_THRESHOLD
    }

    /// Winding numbers at many points, in parallel.
    pub fn winding_numbers(&self, qs: &[[f64; 3]]) -> Vec<f64> {
        qs.par_iter().map(|&q| self.winding_number(q)).collect()
    }

    /// The point of the mesh surface nearest to `q` (ties: the first triangle found).
    /// `None` only for a mesh without triangles.
    pub fn closest_point(&self, q: [f64; 3]) -> Option<ClosestPoint> {
        self.nodes.first()?;
        let mut best: Option<ClosestPoint> = None;
        let mut best_d2 = f64::INFINITY;
        let mut stack = [0u32; STACK_SIZE];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            if box_distance2(node, q) >= best_d2 {
                continue;
            }
            if node.count > 0 {
                for slot in node.first as usize..(node.first + node.count) as usize {
                    let (point, bary) = closest_on_triangle(&self.tris[slot], q);
                    let e = sub(point, q);
                    let d2 = dot(e, e);
                    if d2 < best_d2 {
                        best_d2 = d2;
                        let triangle = self.order[slot] as usize;
                        best = Some(ClosestPoint {
                            triangle,
                            barycentric: bary,
                            point,
                            distance_squared: d2,
                        });
                    }
                }
                continue;
            }
            let (l, r) = (node.first, node.right);
            let (dl, dr) = (
                box_distance2(&self.nodes[l as usize], q),
                box_distance2(&self.nodes[r as usize], q),
            );
            let (near, far) = if dl <= dr { (l, r) } else { (r, l) };
            stack[top] = far;
            stack[top + 1] = near;
            top += 2;
        }
        best
    }
}

/// Recursively builds the node for BVH slots `offset..offset + order.len()`; returns its index.
fn build(all: &[[[f64; 3]; 3]], order: &mut [u32], offset: usize, nodes: &mut Vec<Node>) -> u32 {
    let index = nodes.len() as u32;
    nodes.push(summarize(all, order, offset));
    if order.len() <= LEAF_SIZE {
        return index;
    }
    let axis = longest_centroid_axis(all, order);
    let mid = order.len() / 2;
    order.select_nth_unstable_by(mid, |&a, &b| {
        centroid(&all[a as usize])[axis].total_cmp(&centroid(&all[b as usize])[axis])
    });
    let (left, right) = order.split_at_mut(mid);
    let l = build(all, left, offset, nodes);
    let r = build(all, right, offset + mid, nodes);
    let node = &mut nodes[index as usize];
    (node.first, node.count, node.right) = (l, 0, r);
    index
}

/// A leaf node over `order` (slots from `offset`) with its bounds and far-field data; `build`
/// turns it into an inner node when it splits.
fn summarize(all: &[[[f64; 3]; 3]], order: &[u32], offset: usize) -> Node {
    let tris = || order.iter().map(|&t| &all[t as usize]);
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for p in tris().flatten() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let (mut area_sum, mut weighted, mut plain, mut dipole) = (0.0, [0.0; 3], [0.0; 3], [0.0; 3]);
    for t in tris() {
        let (c, va) = (centroid(t), vector_area(t));
        let a = dot(va, va).sqrt();
        area_sum += a;
        for k in 0..3 {
            weighted[k] += a * c[k];
            plain[k] += c[k] / order.len() as f64;
            dipole[k] += va[k];
        }
    }
    let centre = if area_sum > 0.0 {
        weighted.map(|x| x / area_sum)
    } else {
        plain
    };
    let (mut moment, mut second) = ([0.0; 9], [[0.0; 6]; 3]);
    let mut radius2: f64 = 0.0;
    for t in tris() {
        let (rel, va) = (sub(centroid(t), centre), vector_area(t));
        let spread = area_second_moment(t);
        for i in 0..3 {
            for j in 0..3 {
                moment[3 * i + j] += va[i] * rel[j];
            }
            for (s, &(j, k)) in SYM_PAIRS.iter().enumerate() {
                second[i][s] += va[i] * (rel[j] * rel[k] + spread[s]);
            }
        }
        for p in t {
            let e = sub(*p, centre);
            radius2 = radius2.max(dot(e, e));
        }
    }
    let radius = radius2.sqrt();
    let (first, count) = (offset as u32, order.len() as u32);
    let far = FarField::new(dipole, moment, second);
    Node {
        lo,
        hi,
        first,
        count,
        right: 0,
        centre,
        radius,
        far,
    }
}

/// Axis (0, 1, 2) along which the triangle centroids spread most.
fn longest_centroid_axis(all: &[[[f64; 3]; 3]], order: &[u32]) -> usize {
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for &t in order {
        let c = centroid(&all[t as usize]);
        for k in 0..3 {
            lo[k] = lo[k].min(c[k]);
            hi[k] = hi[k].max(c[k]);
        }
    }
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    (0..3)
        .max_by(|&a, &b| ext[a].total_cmp(&ext[b]))
        .unwrap_or(0)
}

fn centroid(t: &[[f64; 3]; 3]) -> [f64; 3] {
    std::array::from_fn(|k| (t[0][k] + t[1][k] + t[2][k]) / 3.0)
}

/// (1/A) ∫_t (x − c)(x − c)ᵀ dA about the centroid c = (1/12) Σ_i (v_i − c)(v_i − c)ᵀ, as the
/// symmetric pairs of [`SYM_PAIRS`].
fn area_second_moment(t: &[[f64; 3]; 3]) -> [f64; 6] {
    let c = centroid(t);
    let d = t.map(|v| sub(v, c));
    SYM_PAIRS.map(|(j, k)| d.iter().map(|e| e[j] * e[k]).sum::<f64>() / 12.0)
}

/// Area times unit normal, ½ (b − a) × (c − a).
fn vector_area(t: &[[f64; 3]; 3]) -> [f64; 3] {
    cross(sub(t[1], t[0]), sub(t[2], t[0])).map(|x| 0.5 * x)
}

/// The node's far-field contribution to 4π·w (module docs); `d` = centre − q, `dist2` = |d|².
///
/// Taylor expansion of F(x) = (x − q)/|x − q|³ about p̃ to second order: with r = d,
/// ∂_j F_i = δ_ij/r³ − 3 r_i r_j/r⁵ and
/// ∂_jk F_i = −3 (δ_ij r_k + δ_ik r_j + δ_jk r_i)/r⁵ + 15 r_i r_j r_k/r⁷, contracted with
/// N, M and ½T ([`FarField`] holds the contracted coefficients).
fn far_field(node: &Node, d: [f64; 3], dist2: f64) -> f64 {
    let f = &node.far;
    let inv2 = 1.0 / dist2;
    let inv3 = inv2 * inv2.sqrt();
    let quadratic: f64 = SYM_PAIRS
        .iter()
        .zip(&f.m_sym)
        .map(|(&(j, k), c)| c * d[j] * d[k])
        .sum();
    let cubic: f64 = SYM_TRIPLES
        .iter()
        .zip(&f.t_cubic)
        .map(|(&[i, j, k], c)| c * d[i] * d[j] * d[k])
        .sum();
    let first = dot(f.dipole, d);
    let second = f.m_trace - 3.0 * quadratic * inv2;
    let third = 0.5 * (-3.0 * dot(f.t_lin, d) + 15.0 * cubic * inv2) * inv2;
    (first + second + third) * inv3
}

/// Signed solid angle of triangle `t` seen from `q` (Van Oosterom & Strackee 1983), in
/// (−2π, 2π]; 0 when q is a corner.
pub fn solid_angle(t: &[[f64; 3]; 3], q: [f64; 3]) -> f64 {
    let [a, b, c] = t.map(|p| sub(p, q));
    let (la, lb, lc) = (dot(a, a).sqrt(), dot(b, b).sqrt(), dot(c, c).sqrt());
    let num = dot(a, cross(b, c));
    let den = la * lb * lc + dot(a, b) * lc + dot(b, c) * la + dot(c, a) * lb;
    2.0 * num.atan2(den)
}

/// Squared distance from `q` to the node's box (0 inside).
fn box_distance2(node: &Node, q: [f64; 3]) -> f64 {
    (0..3)
        .map(|k| {
            let e = (node.lo[k] - q[k]).max(q[k] - node.hi[k]).max(0.0);
            e * e
        })
        .sum()
}

/// Closest point of triangle `t` to `q` and its barycentric coordinates (Ericson, Real-Time
/// Collision Detection §5.1.5); degenerate triangles fall back to their edges.
pub fn closest_on_triangle(t: &[[f64; 3]; 3], q: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let [a, b, c] = *t;
    let (ab, ac, ap) = (sub(b, a), sub(c, a), sub(q, a));
    let (d1, d2) = (dot(ab, ap), dot(ac, ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return (a, [1.0, 0.0, 0.0]);
    }
    let bp = sub(q, b);
    let (d3, d4) = (dot(ab, bp), dot(ac, bp));
    if d3 >= 0.0 && d4 <= d3 {
        return (b, [0.0, 1.0, 0.0]);
    }
    let cp = sub(q, c);
    let (d5, d6) = (dot(ab, cp), dot(ac, cp));
    if d6 >= 0.0 && d5 <= d6 {
        return (c, [0.0, 0.0, 1.0]);
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return on_edge(a, b, d1 / (d1 - d3), |s| [1.0 - s, s, 0.0]);
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return on_edge(a, c, d2 / (d2 - d6), |s| [1.0 - s, 0.0, s]);
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        return on_edge(b, c, (d4 - d3) / ((d4 - d3) + (d5 - d6)), |s| {
            [0.0, 1.0 - s, s]
        });
    }
    let sum = va + vb + vc;
    if sum.is_nan() || sum <= 0.0 {
        return closest_on_edges(t, q);
    }
    let (v, w) = (vb / sum, vc / sum);
    let p = std::array::from_fn(|k| a[k] + ab[k] * v + ac[k] * w);
    (p, [1.0 - v - w, v, w])
}

/// The point p + s (e − p) with `s` clamped to [0, 1] (NaN → 0) and its barycentrics.
fn on_edge(
    p: [f64; 3],
    e: [f64; 3],
    s: f64,
    bary: impl Fn(f64) -> [f64; 3],
) -> ([f64; 3], [f64; 3]) {
    let s = if s.is_nan() { 0.0 } else { s.clamp(0.0, 1.0) };
    (std::array::from_fn(|k| p[k] + (e[k] - p[k]) * s), bary(s))
}

/// Closest point over the three edges of a (degenerate) triangle.
fn closest_on_edges(t: &[[f64; 3]; 3], q: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let seg = |i: usize, j: usize| {
        let (p, e) = (t[i], t[j]);
        let d = sub(e, p);
        let len2 = dot(d, d);
        let s = if len2 > 0.0 {
            dot(sub(q, p), d) / len2
        } else {
            0.0
        };
        on_edge(p, e, s, |s| {
            let mut b = [0.0; 3];
            b[i] = 1.0 - s;
            b[j] += s;
            b
        })
    };
    let dist2 = |r: &([f64; 3], [f64; 3])| dot(sub(r.0, q), sub(r.0, q));
    [seg(0, 1), seg(1, 2), seg(2, 0)]
        .into_iter()
        .min_by(|x, y| dist2(x).total_cmp(&dist2(y)))
        .unwrap_or((t[0], [1.0, 0.0, 0.0]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::import::mesh::obj::read_obj;
    use crate::import::mesh::tests::{barycentric, box_mesh, sphere_mesh, spot_path};
    use pienerf_runtime::math::rng::SplitMix64;

    /// A point uniformly in the box [lo − pad, hi + pad] of `mesh`.
    fn random_point(rng: &mut SplitMix64, mesh: &TriangleMesh, pad: f64) -> [f64; 3] {
        let b = mesh.bbox();
        std::array::from_fn(|k| b.min[k] - pad + (b.max[k] - b.min[k] + 2.0 * pad) * rng.uniform())
    }

    /// A point at signed distance `offset` along the normal of a random surface point.
    fn near_surface(rng: &mut SplitMix64, mesh: &TriangleMesh, offset: f64) -> [f64; 3] {
        let t = (rng.uniform() * mesh.triangles.len() as f64) as usize;
        let p = mesh.triangle_points(t);
        let b = barycentric(rng, 0.0);
        let n = cross(sub(p[1], p[0]), sub(p[2], p[0]));
        let len = dot(n, n).sqrt();
        std::array::from_fn(|k| {
            b[0] * p[0][k] + b[1] * p[1][k] + b[2] * p[2][k] + offset * n[k] / len
        })
    }

    #[test]
    fn far_field_error_is_third_order() {
        // A curved patch: 64 sphere triangles near the north pole, one node.
        let sphere = sphere_mesh(4);
        let tris: Vec<[[f64; 3]; 3]> = (0..sphere.triangles.len())
            .map(|t| sphere.triangle_points(t))
            .filter(|t| t.iter().all(|p| p[2] > 0.8))
            .collect();
        let order: Vec<u32> = (0..tris.len() as u32).collect();
        let node = summarize(&tris, &order, 0);
        let dir = [0.3, -0.5, 0.8f64];
        let error = |dist: f64| {
            let q: [f64; 3] =
                std::array::from_fn(|k| node.centre[k] - dist * dir[k] / dot(dir, dir).sqrt());
            let d = sub(node.centre, q);
            let exact: f64 = tris.iter().map(|t| solid_angle(t, q)).sum();
            (far_field(&node, d, dot(d, d)) - exact).abs()
        };
        let r = node.radius;
        let (e2, e4, e8, e16) = (
            error(2.0 * r),
            error(4.0 * r),
            error(8.0 * r),
            error(16.0 * r),
        );
        println!(
            "patch of {} triangles, r {r:.3}: far-field error {e2:.2e} at 2r, {e4:.2e} at 4r, {e8:.2e} at 8r, {e16:.2e} at 16r",
            tris.len()
        );
        // Dropped terms are O(|d|⁻⁵): doubling |d| divides the error by → 2⁵ = 32 (a missing
        // second-order term would give 2⁴ = 16).
        assert!(e2 > e4 && e4 > e8 && e8 / e16 > 26.0, "ratio {}", e8 / e16);
    }

    #[test]
    fn octant_solid_angle() {
        let t = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
        assert!((solid_angle(&t, [0.0; 3]) - std::f64::consts::FRAC_PI_2).abs() < 1e-14);
        assert!((solid_angle(&t, [1.0; 3]) + solid_angle(&t, [0.0; 3]) - 0.0).abs() > 0.1);
        assert_eq!(solid_angle(&t, [1.0, 0.0, 0.0]), 0.0);
    }

    #[test]
    fn fast_matches_exact_on_spot() {
        let mesh = read_obj(&spot_path()).unwrap();
        let bvh = TriangleBvh::new(&mesh);
        let mut rng = SplitMix64::new(7);
        let mut points: Vec<[f64; 3]> = (0..1500)
            .map(|_| random_point(&mut rng, &mesh, 0.2))
            .collect();
        for offset in [-0.02, -0.002, 0.002, 0.02] {
            points.extend((0..250).map(|_| near_surface(&mut rng, &mesh, offset)));
        }
        let fast = bvh.winding_numbers(&points);
        let errors: Vec<f64> = points
            .iter()
            .zip(&fast)
            .map(|(&q, &w)| (w - bvh.winding_number_exact(q)).abs())
            .collect();
        let max = errors.iter().cloned().fold(0.0, f64::max);
        let mean = errors.iter().sum::<f64>() / errors.len() as f64;
        println!(
            "Spot fast vs exact winding number over {} points: max {max:.2e}, mean {mean:.2e}",
            points.len()
        );
        assert!(max < 0.01, "max error {max}");
        // Away from the surface the exact value is an integer: 1 inside, 0 outside.
        let near_integer = points[..1500].iter().all(|&q| {
            let w = bvh.winding_number_exact(q);
            w.abs() < 1e-6
                || (w - 1.0).abs() < 1e-6
                || bvh.closest_point(q).unwrap().distance_squared < 1e-4
        });
        assert!(near_integer);
    }

    #[test]
    fn closed_box_and_sphere() {
        let cube = TriangleBvh::new(&box_mesh([0.0; 3], [1.0; 3]));
        for q in [[0.5, 0.5, 0.5], [0.01, 0.99, 0.5], [0.999, 0.001, 0.999]] {
            assert!((cube.winding_number(q) - 1.0).abs() < 1e-9, "{q:?}");
        }
        for q in [[1.5, 0.5, 0.5], [-0.001, 0.5, 0.5], [3.0, -2.0, 7.0]] {
            assert!(cube.winding_number(q).abs() < 1e-9, "{q:?}");
        }
        let sphere_mesh = sphere_mesh(4);
        let sphere = TriangleBvh::new(&sphere_mesh);
        let mut rng = SplitMix64::new(3);
        let mut worst: f64 = 0.0;
        for _ in 0..400 {
            let q = random_point(&mut rng, &sphere_mesh, 0.5);
            let r = dot(q, q).sqrt();
            if (r - 1.0).abs() < 0.05 {
                continue;
            }
            let expected = if r < 1.0 { 1.0 } else { 0.0 };
            worst = worst.max((sphere.winding_number(q) - expected).abs());
        }
        println!(
            "sphere (2048 triangles): worst |w − indicator| at ≥ 0.05 from the surface {worst:.2e}"
        );
        assert!(worst < 5e-3);
    }

    #[test]
    fn open_box_is_half_inside_at_the_hole() {
        let mut mesh = box_mesh([0.0; 3], [1.0; 3]);
        mesh.triangles
            .retain(|t| !t.iter().all(|&i| mesh.vertices[i as usize][2] == 1.0));
        assert_eq!(mesh.triangles.len(), 10);
        let bvh = TriangleBvh::new(&mesh);
        let centre = bvh.winding_number_exact([0.5, 0.5, 0.5]);
        let hole = bvh.winding_number_exact([0.5, 0.5, 1.0]);
        let below = bvh.winding_number_exact([0.5, 0.5, 0.95]);
        let above = bvh.winding_number_exact([0.5, 0.5, 1.05]);
        println!(
            "open box: w(centre) {centre:.4}, w(below hole) {below:.4}, w(hole) {hole:.4}, w(above) {above:.4}"
        );
        assert!(
            (centre - 5.0 / 6.0).abs() < 1e-12,
            "the hole subtends 1/6 of the sphere"
        );
        assert!((hole - 0.5).abs() < 1e-12);
        assert!(below > 0.5 && below < 0.6 && above < 0.5 && above > 0.4);
        assert!(bvh.is_inside([0.5, 0.5, 0.9]) && !bvh.is_inside([0.5, 0.5, 1.1]));
    }

    #[test]
    fn closest_point_matches_brute_force() {
        let mesh = read_obj(&spot_path()).unwrap();
        let bvh = TriangleBvh::new(&mesh);
        let mut rng = SplitMix64::new(11);
        for _ in 0..300 {
            let q = random_point(&mut rng, &mesh, 0.3);
            let c = bvh.closest_point(q).unwrap();
            let brute = (0..mesh.triangles.len())
                .map(|t| {
                    let (p, _) = closest_on_triangle(&mesh.triangle_points(t), q);
                    dot(sub(p, q), sub(p, q))
                })
                .fold(f64::INFINITY, f64::min);
            assert!((c.distance_squared - brute).abs() <= 1e-12 * (1.0 + brute));
            let t = mesh.triangle_points(c.triangle);
            let b = c.barycentric;
            let p: [f64; 3] =
                std::array::from_fn(|k| b[0] * t[0][k] + b[1] * t[1][k] + b[2] * t[2][k]);
            assert!(dot(sub(p, c.point), sub(p, c.point)) < 1e-20);
            assert!(b.iter().all(|&x| (-1e-12..=1.0 + 1e-12).contains(&x)));
        }
    }

    #[test]
    fn closest_point_on_degenerate_triangles() {
        let line = [[0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        let (p, b) = closest_on_triangle(&line, [1.5, 1.0, 0.0]);
        assert!((p[0] - 1.5).abs() < 1e-12 && p[1] == 0.0);
        assert!(b.iter().all(|x| x.is_finite()) && (b.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let point = [[1.0; 3]; 3];
        assert_eq!(closest_on_triangle(&point, [0.0; 3]).0, [1.0; 3]);
        assert_eq!(solid_angle(&point, [0.0; 3]), 0.0);
    }
}
