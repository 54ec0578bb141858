//! The fast warped grid renderer (empty-space skipping, tiles, early-exit candidate search)
//! against what it must reproduce: a rest render through the warp equals the unwarped render, a
//! poke on one end of a bar changes the image only where that end and its IPs' reach project,
//! and neither skipping empty space nor dropping samples of zero density changes a pixel.

use nalgebra::{Point3, Vector3};
use pienerf_precompute::import::mesh::TriangleMesh;
use pienerf_precompute::import::voxelize::voxelize;
use pienerf_runtime::field::{Aabb, RadianceField};
use pienerf_runtime::render::{
    self, Identity, Image, OccupiedWarp, RenderOptions, RestMap, camera,
};
use pienerf_runtime::warp::testing::{Jet, deformed_ips};
use pienerf_runtime::warp::{Warp, WarpOptions};

const MIN: [f64; 3] = [0.0, 0.0, 0.0];
const MAX: [f64; 3] = [0.6, 0.1, 0.1];
/// IP lattice spacing.
const H: f64 = 0.02;
/// Rest x beyond which the poke bends the bar.
const POKE_FROM: f64 = 0.42;
/// Bend of the poke: y gains `POKE · (x − POKE_FROM)²`.
const POKE: f64 = 2.0;

/// Layers of IPs beyond the bar's faces, so that their trust regions cover the grid's
/// interpolated falloff outside the surface.
const PAD: usize = 2;

/// IPs at the centres of an H-lattice filling the bar grown by `PAD` layers.
fn lattice() -> Vec<[f64; 3]> {
    let n = |a: usize| ((MAX[a] - MIN[a]) / H).round() as usize + 2 * PAD;
    let at = |a: usize, i: usize| MIN[a] + (i as f64 + 0.5 - PAD as f64) * H;
    let mut out = Vec::new();
    for k in 0..n(2) {
        for j in 0..n(1) {
            for i in 0..n(0) {
                out.push([at(0, i), at(1, j), at(2, k)]);
            }
        }
    }
    out
}

/// The identity, bent upwards beyond `POKE_FROM` (C¹: a quadratic in x − POKE_FROM).
fn poke(p: [f64; 3]) -> Jet {
    let mut jet = rest(p);
    let s = p[0] - POKE_FROM;
    if s > 0.0 {
        jet.0[1] += POKE * s * s;
        jet.1[1][0] = 2.0 * POKE * s;
        jet.2[1][0][0] = 2.0 * POKE;
    }
    jet
}

/// The rest state: the identity.
fn rest(p: [f64; 3]) -> Jet {
    let eye = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    (p, eye, [[[0.0; 3]; 3]; 3])
}

/// Whether the ray `o + t d`, t ≥ 0, meets the box.
fn meets(b: &Aabb, o: &Point3<f64>, d: &Vector3<f64>) -> bool {
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for a in 0..3 {
        let (near, far) = ((b.min[a] - o[a]) / d[a], (b.max[a] - o[a]) / d[a]);
        t0 = t0.max(near.min(far));
        t1 = t1.min(near.max(far));
    }
    t0 <= t1
}

/// A map that never reports empty runs: the renderer then looks up every lattice sample.
struct NoSkip<'a>(&'a Warp);

impl RestMap for NoSkip<'_> {
    fn to_rest(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
        self.0.warp(x)
    }
    fn bounds(&self) -> Aabb {
        self.0.bounds()
    }
}

fn pixel(img: &Image, i: usize, j: usize) -> &[f32] {
    &img.rgb[(j * img.width + i) * 3..(j * img.width + i) * 3 + 3]
}

#[test]
fn a_poked_end_changes_the_image_only_where_it_moved_and_skipping_changes_nothing() {
    let grid = voxelize(&TriangleMesh::cuboid(MIN, MAX), 48).unwrap();
    let points = lattice();
    let rest_warp = Warp::new(&deformed_ips(&points, &rest), H, WarpOptions::default()).unwrap();
    let poked_ips = deformed_ips(&points, &poke);
    let poked_warp = Warp::new(&poked_ips, H, WarpOptions::default()).unwrap();
    // A frame around the bar and its bent end; sizes that are not multiples of the tile.
    let frame = Aabb::new(
        Point3::from(MIN),
        Point3::new(MAX[0], MAX[1] + 0.08, MAX[2]),
    );
    let cam = camera::orbit(&frame, 1, 61, 37).remove(0);
    let opts = RenderOptions::for_bounds(&grid.bbox());

    let (plain, _) = render::render(&grid, &Identity(grid.bbox()), &cam, &opts);
    let (at_rest, _) = render::render(&grid, &rest_warp, &cam, &opts);
    let worst = plain
        .rgb
        .iter()
        .zip(&at_rest.rgb)
        .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(
        worst <= 1e-6,
        "rest render through the warp differs by {worst}"
    );

    let (poked, stats) = render::render(&grid, &poked_warp, &cam, &opts);
    let (unskipped, full) = render::render(&grid, &NoSkip(&poked_warp), &cam, &opts);
    assert_eq!(poked, unskipped, "empty-space skipping changed the image");
    assert!(stats.skipped > 0 && full.skipped == 0);
    assert!(stats.samples < full.samples);
    assert_eq!(stats.explained, full.explained);

    // Dropping the samples whose rest point surely has zero density changes no pixel either,
    // and it drops some (the IPs' balls reach past the bar's surface).
    let occupancy = grid.occupancy();
    let occupied = OccupiedWarp {
        warp: &poked_warp,
        occupancy: occupancy.as_ref(),
    };
    let (dropped, fewer) = render::render(&grid, &occupied, &cam, &opts);
    assert_eq!(
        poked, dropped,
        "dropping zero-density samples changed the image"
    );
    assert!(fewer.explained < stats.explained, "{fewer:?} vs {stats:?}");

    // Where the moved IPs (rest x beyond POKE_FROM) can explain samples, deformed or not.
    let reach = poked_warp.search_radius();
    let moved: Vec<[f64; 3]> = points
        .iter()
        .zip(&poked_ips)
        .filter(|(p, _)| p[0] > POKE_FROM)
        .flat_map(|(p, ip)| [*p, ip.position.map(f64::from)])
        .collect();
    let lo = (0..3).map(|a| moved.iter().map(|p| p[a]).fold(f64::INFINITY, f64::min) - reach);
    let hi = (0..3).map(|a| moved.iter().map(|p| p[a]).fold(f64::NEG_INFINITY, f64::max) + reach);
    let lo: Vec<f64> = lo.collect();
    let hi: Vec<f64> = hi.collect();
    let moved_box = Aabb::new(
        Point3::new(lo[0], lo[1], lo[2]),
        Point3::new(hi[0], hi[1], hi[2]),
    );
    let (mut changed, mut elsewhere) = (0, 0);
    for j in 0..cam.height {
        for i in 0..cam.width {
            let (o, d) = cam.ray(i, j);
            let differs = pixel(&poked, i, j) != pixel(&plain, i, j);
            if !meets(&moved_box, &o, &d) {
                elsewhere += differs as usize;
            } else if pixel(&poked, i, j)
                .iter()
                .zip(pixel(&plain, i, j))
                .any(|(a, b)| (a - b).abs() > 0.1)
            {
                changed += 1;
            }
        }
    }
    assert_eq!(elsewhere, 0, "pixels away from the poked end changed");
    assert!(changed >= 20, "only {changed} pixels show the poke");
}
