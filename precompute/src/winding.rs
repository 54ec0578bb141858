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
//! the area-weighted centre p̃ of its triangles, the radius r of the ball about p̃ holding them,
//! the vector area N = Σ_t a_t n_t and the first moment M = Σ_t a_t n_t ⊗ (c_t − p̃) (a_t, n_t,
//! c_t: area, unit normal and centroid of triangle t). A node whose centre is farther than
//! β·r from q contributes its far-field expansion of the dipole kernel
//! F(x) = (x − q) / (4π |x − q|³) about p̃, with d = p̃ − q:
//!   w_node ≈ N·d / (4π|d|³) + [tr M / |d|³ − 3 dᵀM d / |d|⁵] / 4π
//! (dipole + first moment, exact for each triangle's linear part); nearer nodes are opened and
//! nearby triangles summed exactly. With β = [`DEFAULT_BETA`] = 2 the error is ≲ 1e-3 (measured
//! in the tests).

use rayon::prelude::*;

use crate::mesh::{TriangleMesh, cross, dot, sub};

/// Points with a winding number at least this are inside the shape.
pub const INSIDE_THRESHOLD: f64 = 0.5;

/// Default accuracy parameter β of the hierarchical approximation: a BVH node is evaluated by
/// its far-field expansion when its centre is more than β times its radius from the query.
pub const DEFAULT_BETA: f64 = 2.0;

/// Most triangles in a BVH leaf.
const LEAF_SIZE: usize = 8;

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
    /// Vector area N = Σ a_t n_t (scene units²).
    dipole: [f64; 3],
    /// First moment M_ij = Σ a_t n_{t,i} (c_t − p̃)_j, row-major (scene units³).
    moment: [f64; 9],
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
        let all: Vec<[[f64; 3]; 3]> = (0..mesh.triangles.len()).map(|t| mesh.triangle_points(t)).collect();
        let mut nodes = Vec::with_capacity(2 * all.len() / LEAF_SIZE + 1);
        if !all.is_empty() {
            build(&all, &mut order, 0, &mut nodes);
        }
        let tris = order.iter().map(|&t| all[t as usize]).collect();
        Self { nodes, tris, order, beta: DEFAULT_BETA }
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
        let Some(_) = self.nodes.first() else { return 0.0 };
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
                sum += self.tris[range].iter().map(|t| solid_angle(t, q)).sum::<f64>();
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
                        best = Some(ClosestPoint { triangle, barycentric: bary, point, distance_squared: d2 });
                    }
                }
                continue;
            }
            let (l, r) = (node.first, node.right);
            let (dl, dr) = (box_distance2(&self.nodes[l as usize], q), box_distance2(&self.nodes[r as usize], q));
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
    let centre = if area_sum > 0.0 { weighted.map(|x| x / area_sum) } else { plain };
    let mut moment = [0.0; 9];
    let mut radius2: f64 = 0.0;
    for t in tris() {
        let (rel, va) = (sub(centroid(t), centre), vector_area(t));
        for i in 0..3 {
            for j in 0..3 {
                moment[3 * i + j] += va[i] * rel[j];
            }
        }
        for p in t {
            let e = sub(*p, centre);
            radius2 = radius2.max(dot(e, e));
        }
    }
    let radius = radius2.sqrt();
    let (first, count) = (offset as u32, order.len() as u32);
    Node { lo, hi, first, count, right: 0, centre, radius, dipole, moment }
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
    (0..3).max_by(|&a, &b| ext[a].total_cmp(&ext[b])).unwrap_or(0)
}

fn centroid(t: &[[f64; 3]; 3]) -> [f64; 3] {
    std::array::from_fn(|k| (t[0][k] + t[1][k] + t[2][k]) / 3.0)
}

/// Area times unit normal, ½ (b − a) × (c − a).
fn vector_area(t: &[[f64; 3]; 3]) -> [f64; 3] {
    cross(sub(t[1], t[0]), sub(t[2], t[0])).map(|x| 0.5 * x)
}

/// The node's far-field contribution to 4π·w (module docs); `d` = centre − q, `dist2` = |d|².
fn far_field(node: &Node, d: [f64; 3], dist2: f64) -> f64 {
    let inv = 1.0 / dist2.sqrt();
    let inv3 = inv * inv * inv;
    let m = &node.moment;
    let trace = m[0] + m[4] + m[8];
    let md = [dot([m[0], m[1], m[2]], d), dot([m[3], m[4], m[5]], d), dot([m[6], m[7], m[8]], d)];
    dot(node.dipole, d) * inv3 + trace * inv3 - 3.0 * dot(d, md) * inv3 * inv * inv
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
        return on_edge(b, c, (d4 - d3) / ((d4 - d3) + (d5 - d6)), |s| [0.0, 1.0 - s, s]);
    }
    let sum = va + vb + vc;
    if !(sum > 0.0) {
        return closest_on_edges(t, q);
    }
    let (v, w) = (vb / sum, vc / sum);
    let p = std::array::from_fn(|k| a[k] + ab[k] * v + ac[k] * w);
    (p, [1.0 - v - w, v, w])
}

/// The point p + s (e − p) with `s` clamped to [0, 1] (NaN → 0) and its barycentrics.
fn on_edge(p: [f64; 3], e: [f64; 3], s: f64, bary: impl Fn(f64) -> [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let s = if s.is_nan() { 0.0 } else { s.clamp(0.0, 1.0) };
    (std::array::from_fn(|k| p[k] + (e[k] - p[k]) * s), bary(s))
}

/// Closest point over the three edges of a (degenerate) triangle.
fn closest_on_edges(t: &[[f64; 3]; 3], q: [f64; 3]) -> ([f64; 3], [f64; 3]) {
    let seg = |i: usize, j: usize| {
        let (p, e) = (t[i], t[j]);
        let d = sub(e, p);
        let len2 = dot(d, d);
        let s = if len2 > 0.0 { dot(sub(q, p), d) / len2 } else { 0.0 };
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
