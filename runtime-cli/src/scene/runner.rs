//! Steps a [`Scene`]: one [`Simulator`] per object in a [`World`] (contact between objects),
//! placed and launched as the scene says, with the scene's colliders and friction, its pokes as
//! timed loads, its grabs moved along their keyframes before every step.

use pienerf_runtime::model::state::State;
use pienerf_runtime::sim::collider::Collider;
use pienerf_runtime::sim::dynamics::{GrabId, Poke, SimulationOptions, Simulator};
use pienerf_runtime::sim::forces::Quadrature;
use pienerf_runtime::sim::world::{BodyId, World};

use super::{ColliderSpec, Scene, SceneGrab};

/// What one scene step did, summed over the objects.
#[derive(Clone, Copy, Debug, Default)]
pub struct SceneStep {
    pub newton_iterations: usize,
    pub unconverged: usize,
    /// IPs in contact (ground and colliders).
    pub contacts: usize,
}

/// A running scene.
pub struct SceneRun<'a> {
    scene: &'a Scene,
    world: World,
    /// The body of each object, in object order.
    ids: Vec<BodyId>,
    /// The live handle of each scene grab while it is active.
    grabs: Vec<Option<GrabId>>,
}

/// Options of object `i` of `scene`: the scene's settings, its pokes, the ground in the model's
/// scene units.
fn options(scene: &Scene, i: usize) -> SimulationOptions {
    let model = &scene.objects[i].model;
    let quadrature = if scene.full_forces || model.cubature.ip_index.is_empty() {
        Quadrature::AllIps
    } else {
        Quadrature::Weighted {
            ips: model.cubature.ip_index.clone(),
            weights: model.cubature.weight.clone(),
        }
    };
    let pokes = scene
        .pokes
        .iter()
        .filter(|p| p.object == i)
        .map(|p| Poke {
            point: p.point,
            force: p.force,
            t0: p.start,
            t1: p.end,
        })
        .collect();
    SimulationOptions {
        dt: scene.dt,
        integrator: scene.integrator,
        gravity: scene.gravity,
        ground: scene.ground.map(|g| g / model.scale),
        pokes,
        rayleigh: scene.damping,
        quadrature,
        ..SimulationOptions::default()
    }
}

impl<'a> SceneRun<'a> {
    /// Sets up every object at its initial placement and velocity.
    pub fn new(scene: &'a Scene) -> anyhow::Result<Self> {
        let mut world = World::new();
        let mut ids = Vec::with_capacity(scene.objects.len());
        for (i, o) in scene.objects.iter().enumerate() {
            let what = |e: pienerf_runtime::Error| {
                anyhow::anyhow!("{}: object[{i}] ({}): {e}", scene.path.display(), o.name)
            };
            let mut sim = Simulator::new(o.model.clone(), options(scene, i)).map_err(what)?;
            if let Some(r) = o.rotation {
                sim.set_orientation(r).map_err(what)?;
            }
            let position = o.position.map(|p| p.map(|x| x / o.model.scale));
            sim.set_rigid(position, o.velocity, o.angular_velocity)
                .map_err(what)?;
            ids.push(world.add_body(sim));
        }
        let colliders: Vec<Collider> = scene.colliders.iter().map(collider).collect();
        let at = |e: pienerf_runtime::Error| anyhow::anyhow!("{}: {e}", scene.path.display());
        world.set_colliders(&colliders).map_err(at)?;
        world.set_friction(scene.friction).map_err(at)?;
        world
            .set_contact_damping(scene.contact_damping)
            .map_err(at)?;
        Ok(SceneRun {
            scene,
            world,
            ids,
            grabs: vec![None; scene.grabs.len()],
        })
    }

    /// The simulator of object `i`.
    pub fn body(&self, i: usize) -> &Simulator {
        self.world.body(self.ids[i])
    }

    /// Number of objects.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.body(0).time()
    }

    /// One time step of every object; grabs start, move and end at the step's start time.
    pub fn step(&mut self) -> anyhow::Result<SceneStep> {
        self.update_grabs()?;
        let r = self.world.step()?;
        Ok(SceneStep {
            newton_iterations: r.newton_iterations,
            unconverged: self.world.reports().iter().filter(|r| !r.converged).count(),
            contacts: r.contacts,
        })
    }

    fn update_grabs(&mut self) -> anyhow::Result<()> {
        let t = self.time();
        for (g, live) in self.scene.grabs.iter().zip(&mut self.grabs) {
            let sim = self.world.body_mut(self.ids[g.object]);
            let active = t >= g.start && t < g.end;
            match (*live, active) {
                (None, true) => {
                    let id = sim.grab(g.point)?;
                    move_grab(sim, id, g, t)?;
                    *live = Some(id);
                }
                (Some(id), true) => move_grab(sim, id, g, t)?,
                (Some(id), false) => {
                    sim.release(id)?;
                    *live = None;
                }
                (None, false) => {}
            }
        }
        Ok(())
    }

    /// Grabs the material point of object `object` nearest `rest_point` (its model's scene
    /// units) with the runtime's grab spring.
    pub fn grab(&mut self, object: usize, rest_point: [f64; 3]) -> anyhow::Result<GrabId> {
        Ok(self.world.body_mut(self.ids[object]).grab(rest_point)?)
    }

    /// Moves a grab of object `object` to `target` (m, world).
    pub fn move_grab(&mut self, object: usize, id: GrabId, target: [f64; 3]) -> anyhow::Result<()> {
        let sim = self.world.body_mut(self.ids[object]);
        let s = sim.model().scale;
        Ok(sim.move_grab(id, target.map(|x| x / s))?)
    }

    /// Lets go of a grab of object `object`.
    pub fn release(&mut self, object: usize, id: GrabId) -> anyhow::Result<()> {
        Ok(self.world.body_mut(self.ids[object]).release(id)?)
    }

    /// Every object's state (positions in its model's scene units).
    pub fn states(&self) -> Vec<State> {
        (0..self.len()).map(|i| self.body(i).state()).collect()
    }

    /// The first object whose state is not finite, and what is not.
    pub fn non_finite(&self) -> Option<(usize, &'static str)> {
        (0..self.len()).find_map(|i| crate::simulate::non_finite(self.body(i)).map(|w| (i, w)))
    }
}

fn move_grab(sim: &mut Simulator, id: GrabId, g: &SceneGrab, t: f64) -> anyhow::Result<()> {
    let s = sim.model().scale;
    sim.move_grab(id, g.target(t).map(|x| x / s))?;
    Ok(())
}

/// The runtime's collider of a scene collider (both world, metres).
fn collider(c: &ColliderSpec) -> Collider {
    match *c {
        ColliderSpec::Plane { point, normal } => Collider::Plane { point, normal },
        ColliderSpec::Sphere { center, radius } => Collider::Sphere { center, radius },
        ColliderSpec::Box {
            center,
            half_extents,
            rotation,
        } => Collider::Box {
            center,
            half_extents,
            rotation,
        },
    }
}
