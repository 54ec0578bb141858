//! A captured scene's static background for the ray march: the body the capture record's
//! region selects is looked up through the body's map (the ray warp), the rest of the field
//! where it is.
//!
//! # The lookups of a deformed-space sample x
//! - **Body** ([`RestMap::to_rest`]): when the body's map takes x to a rest point X inside the
//!   region, the field at X (the deformed body, as without a background); else nothing.
//! - **Background** ([`RestMap::background_at`]): x itself, unwarped, when x lies inside the
//!   field's box and is not **vacated**, i.e. not (inside the region and claimed by the body's
//!   map **at rest**): the body moved away from its rest samples, which must not show twice.
//!
//! Where both are present (the body moved over background) the renderer adds their
//! densities and mixes their colours, so the body's empty margin (region cells around it
//! within the warp's reach) does not hide the background behind it.
//!
//! At rest the body's map is the identity where it claims points, so a sample is either
//! body (in the region) or background (outside it) and reads the field at itself: the split
//! scene renders as the unsplit one. Region cells the body's rest map does not reach (the
//! mask can exceed the IPs' reach by a fraction of a cell) are not moved by the model, so they
//! stay with the background rather than vanish; a body rest point the map finds outside the
//! region is not body.
//!
//! # Empty-space skipping
//! The background is not empty, and the field has no occupancy structure of its own, so runs
//! are skipped only **outside the field's box**: the run is the body map's empty run, cut at
//! the point where the ray enters the field's box (0 inside it). A scene whose field box is
//! much larger than the body therefore marches every lattice sample in that box, each with a
//! body lookup (docs/BENCHMARKS.md, "Captured scenes", measures the cost).

use nalgebra::{Point3, Vector3};

use super::{RestMap, slab};
use crate::error::Result;
use crate::field::Aabb;
use crate::model::ReducedModel;
use crate::model::capture::VoxelMask;
use crate::warp::deformer::{ip_spacing, rest_ips};
use crate::warp::{Warp, WarpOptions};

/// The body's map (usually a [`crate::warp::Warp`]) with the static background around it.
pub struct WithBackground<'a> {
    body: &'a dyn RestMap,
    rest: &'a dyn RestMap,
    region: &'a VoxelMask,
    /// The field's box; `None` draws the body alone.
    field: Option<Aabb>,
}

impl<'a> WithBackground<'a> {
    /// The body moved by `body` inside `region` (rest space, scene units), the background the
    /// field's own inside `field` (the field's box, scene units); `rest` is the body's map at
    /// rest (for the warp: the warp of the rest-state IPs), which tells the vacated samples.
    pub fn new(
        body: &'a dyn RestMap,
        rest: &'a dyn RestMap,
        region: &'a VoxelMask,
        field: Aabb,
    ) -> Self {
        WithBackground {
            body,
            rest,
            region,
            field: Some(field),
        }
    }

    /// The body alone: rule 1 only (a sample is the body's or empty).
    pub fn body_only(body: &'a dyn RestMap, region: &'a VoxelMask) -> Self {
        WithBackground {
            body,
            rest: body,
            region,
            field: None,
        }
    }
}

impl RestMap for WithBackground<'_> {
    fn to_rest(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
        self.body
            .to_rest(x)
            .filter(|r| self.region.contains((*r).into()))
    }

    fn background_at(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
        if !self.field.is_some_and(|f| f.contains(x)) {
            return None;
        }
        let vacated = self.region.contains((*x).into()) && self.rest.to_rest(x).is_some();
        (!vacated).then_some(*x)
    }

    fn bounds(&self) -> Aabb {
        let b = self.body.bounds();
        match self.field {
            Some(f) => Aabb::new(b.min.inf(&f.min), b.max.sup(&f.max)),
            None => b,
        }
    }

    fn empty_run(&self, x: &Point3<f64>, d: &Vector3<f64>) -> f64 {
        let run = self.body.empty_run(x, d);
        if run <= 0.0 {
            return 0.0;
        }
        match self.field.and_then(|f| slab(&f, x, d)) {
            None => run,
            Some((t0, _)) => run.min(t0),
        }
    }
}

/// What the march keeps to draw a model's captured scene: the body's rest-state warp and
/// the capture region, built once; [`SceneMarch::map`] wraps each frame's warp.
pub struct SceneMarch {
    rest: Warp,
    region: VoxelMask,
    field: Aabb,
    background: bool,
}

impl SceneMarch {
    /// For a model with a capture record (`None` without one): `field` is the scene field's
    /// box (scene units); `background` false draws the body alone.
    pub fn new(model: &ReducedModel, field: Aabb, background: bool) -> Result<Option<Self>> {
        let Some(capture) = &model.capture else {
            return Ok(None);
        };
        let rest = Warp::new(&rest_ips(model), ip_spacing(model), WarpOptions::default())?;
        Ok(Some(SceneMarch {
            rest,
            region: capture.region.clone(),
            field,
            background,
        }))
    }

    /// The rest map of one frame: `warp` (the body's map in the frame's state, usually its
    /// deformed-state [`Warp`]) with the background.
    pub fn map<'a>(&'a self, warp: &'a dyn RestMap) -> WithBackground<'a> {
        if self.background {
            WithBackground::new(warp, &self.rest, &self.region, self.field)
        } else {
            WithBackground::body_only(warp, &self.region)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::field::RadianceGrid;
    use crate::render::camera::orbit;
    use crate::render::{Identity, RenderOptions, render};

    /// A 32³ grid over [−1, 1]³: a ball of radius 0.35 at (0, 0.1, 0) on a floor slab
    /// y < −0.5, and the mask of the ball's cells.
    fn scene() -> (RadianceGrid, VoxelMask) {
        let n = 32;
        let b = Aabb::new(Point3::new(-1.0, -1.0, -1.0), Point3::new(1.0, 1.0, 1.0));
        let mut g =
            RadianceGrid::new([n; 3], b, vec![0.0; n * n * n], vec![0.0; 3 * n * n * n]).unwrap();
        let mut inside = vec![false; n * n * n];
        let centre = Vector3::new(0.0, 0.1, 0.0);
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let p = g.cell_center(x, y, z);
                    let i = g.index(x, y, z);
                    let ball = (p.coords - centre).norm() < 0.35;
                    let floor = p.y < -0.5;
                    g.density[i] = if ball || floor { 80.0 } else { 0.0 };
                    let c = if ball {
                        [0.9, 0.2, 0.1]
                    } else {
                        [0.2, 0.5, 0.3]
                    };
                    g.rgb[3 * i..3 * i + 3].copy_from_slice(&c);
                    inside[i] = (p.coords - centre).norm() < 0.45;
                }
            }
        }
        let mask = VoxelMask {
            origin: [-1.0; 3],
            cell: 2.0 / n as f64,
            dims: [n; 3],
            inside,
        };
        (g, mask)
    }

    /// The body map of a rigid shift by `t`, defined within 0.5 of the shifted centre.
    struct Shift(Vector3<f64>);

    impl RestMap for Shift {
        fn to_rest(&self, x: &Point3<f64>) -> Option<Point3<f64>> {
            let r = x - self.0;
            ((r.coords - Vector3::new(0.0, 0.1, 0.0)).norm() < 0.5).then_some(r)
        }
        fn bounds(&self) -> Aabb {
            let c = Point3::new(0.0, 0.1, 0.0) + self.0;
            Aabb::new(c - Vector3::repeat(0.5), c + Vector3::repeat(0.5))
        }
    }

    #[test]
    fn at_rest_the_split_scene_renders_as_the_whole_and_a_shift_moves_only_the_body() {
        let (g, mask) = scene();
        let opts = RenderOptions::for_bounds(&g.bbox);
        let cam = orbit(&g.bbox, 1, 40, 40)[0];
        let (whole, _) = render(&g, &Identity(g.bbox), &cam, &opts);
        let rest = Shift(Vector3::zeros());
        let (split, _) = render(
            &g,
            &WithBackground::new(&rest, &rest, &mask, g.bbox),
            &cam,
            &opts,
        );
        assert_eq!(whole.rgb, split.rgb);
        let moved = Shift(Vector3::new(0.3, 0.0, 0.0));
        let map = WithBackground::new(&moved, &rest, &mask, g.bbox);
        // The floor is read in place, the ball through the shift, its rest place is empty.
        let probe = |p: [f64; 3]| {
            let x = Point3::from(p);
            (map.to_rest(&x), map.background_at(&x))
        };
        let floor = Point3::new(0.0, -0.8, 0.0);
        assert_eq!(probe(floor.into()), (None, Some(floor)));
        let (r, bg) = probe([0.3, 0.1, 0.0]);
        assert!((r.unwrap() - Point3::new(0.0, 0.1, 0.0)).norm() < 1e-12);
        assert_eq!(bg, None, "inside the region, vacated");
        let (r, bg) = probe([0.5, 0.1, 0.0]);
        assert!((r.unwrap() - Point3::new(0.2, 0.1, 0.0)).norm() < 1e-12);
        assert!(
            bg.is_some(),
            "outside the region: background behind the moved body"
        );
        assert_eq!(probe([-0.3, 0.1, 0.0]), (None, None));
        let (shifted, _) = render(&g, &map, &cam, &opts);
        assert!(shifted.mse(&whole) > 1e-3, "the ball moved");
    }
}
