//! After setup, `Simulator::step`, the per-frame deformation (`Deformer::deform_into`, and a
//! captured scene's splats, `SceneBinding::deform`) and the point queries allocate nothing: a counting global allocator (counting only while a flag is
//! set) around warm steps, over integrators, quadratures, thread settings and loads.
//!
//! A binary of its own without the test harness (`harness = false`): the counter is global, so
//! the checks run one after another from `main` with no other test threads alive.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use pienerf_runtime::field::gaussians::{SH_REST, Splat};
use pienerf_runtime::model::state::State;
use pienerf_runtime::model::{ReducedModel, testing};
use pienerf_runtime::render::splat::scene::SceneBinding;
use pienerf_runtime::render::splat::{DeformedSplats, SplatCloud};
use pienerf_runtime::sim::collider::Collider;
use pienerf_runtime::sim::dynamics::{
    DeformedPoint, GrabId, Integrator, PointBinding, SimulationOptions, Simulator, StepReport,
};
use pienerf_runtime::sim::forces::Quadrature;
use pienerf_runtime::sim::newton::NewtonOptions;
use pienerf_runtime::warp::deformer::{DeformedIp, Deformer};

/// `System`, counting allocations (`alloc`, `alloc_zeroed`, `realloc`) while [`COUNTING`] is set.
struct Counting;

static COUNTING: AtomicBool = AtomicBool::new(false);
static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

fn count() {
    if COUNTING.load(Ordering::SeqCst) {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
    }
}

// SAFETY: every call is forwarded unchanged to `System`.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc(layout) }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        count();
        unsafe { System.alloc_zeroed(layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        unsafe { System.realloc(ptr, layout, new_size) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations made (on any thread) while `f` runs.
fn allocations<R>(f: impl FnOnce() -> R) -> (usize, R) {
    ALLOCATIONS.store(0, Ordering::SeqCst);
    COUNTING.store(true, Ordering::SeqCst);
    let out = f();
    COUNTING.store(false, Ordering::SeqCst);
    (ALLOCATIONS.load(Ordering::SeqCst), out)
}

/// Steps before counting.
const WARM_UP: usize = 10;
/// Steps counted.
const COUNTED: usize = 20;

/// The synthetic model with `n` IPs and 10 elastic modes, scaled to small strains (as the
/// simulator's unit tests scale it).
fn model(n: usize) -> ReducedModel {
    let mut m = testing::synthetic(n, 16, 3);
    for v in m.modes.gradient.iter_mut() {
        *v *= 0.1;
    }
    for v in m.modes.displacement.iter_mut() {
        *v *= 0.01;
    }
    m
}

/// The ground height of the loaded scene: the lowest few percent of the IPs (rest positions
/// uniform in the unit cube) start in contact.
const GROUND: f64 = 0.08;

#[derive(Clone, Copy, Debug, PartialEq)]
enum Scene {
    /// Free flight from an elastic excitation.
    Free,
    /// Gravity, the ground, a box and a sphere collider, friction, a live force and a moving
    /// grab.
    Loaded,
}

#[derive(Clone, Debug)]
struct Case {
    scene: Scene,
    integrator: Integrator,
    cubature: bool,
    threads: Option<usize>,
    reuse_tangent: bool,
}

fn simulator(m: &Arc<ReducedModel>, case: &Case) -> Simulator {
    let quadrature = if case.cubature {
        Quadrature::Weighted {
            ips: m.cubature.ip_index.clone(),
            weights: m.cubature.weight.clone(),
        }
    } else {
        Quadrature::AllIps
    };
    let loaded = case.scene == Scene::Loaded;
    let opts = SimulationOptions {
        // Small enough steps for Newmark's energy check to pass through the contacts.
        dt: if loaded { 0.002 } else { 0.01 },
        integrator: case.integrator,
        gravity: if loaded { [0.0, -9.81, 0.0] } else { [0.0; 3] },
        ground: loaded.then_some(GROUND),
        rayleigh: (0.5, 0.0),
        quadrature,
        threads: case.threads,
        newton: NewtonOptions {
            reuse_tangent: case.reuse_tangent,
            ..NewtonOptions::default()
        },
        ..Default::default()
    };
    let mut sim = Simulator::new(m.clone(), opts).unwrap();
    if loaded {
        sim.apply_force_at([0.5, 0.5, 0.5], [0.0, 0.0, 25.0])
            .unwrap();
        // A box whose top is just above the ground under the middle, a ball beside the body,
        // and friction on every contact.
        let s = m.scale;
        let top = GROUND * s + 0.005;
        sim.set_colliders(&[
            Collider::Box {
                center: [0.5 * s, top - 0.5, 0.5 * s],
                half_extents: [0.25 * s, 0.5, 0.25 * s],
                rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            },
            Collider::Sphere {
                center: [0.5 * s, GROUND * s, -0.3 * s],
                radius: 0.35 * s,
            },
        ])
        .unwrap();
        sim.set_friction(0.3).unwrap();
    } else {
        let r = sim.coordinates();
        let z: Vec<f64> = (0..r).map(|i| 0.3 * ((i as f64) * 1.7).sin()).collect();
        sim.set_elastic(&z, &vec![0.0; r]).unwrap();
        sim.set_rigid(None, [0.1, 0.0, 0.0], [0.5, 1.0, -0.3])
            .unwrap();
    }
    sim
}

/// Takes `steps` steps (moving the grab, when there is one, before each). With `common`, every
/// step must take the common path: converged at the first attempt, no sub-steps, no energy
/// rejection (warm-up steps, e.g. the first impact, may take the retry path).
fn run(
    sim: &mut Simulator,
    grab: Option<GrabId>,
    steps: usize,
    common: Option<&Case>,
) -> StepReport {
    let mut total = StepReport::default();
    for _ in 0..steps {
        if let Some(id) = grab {
            let t = sim.time();
            sim.move_grab(id, [0.2 + 2.0 * t, 0.8, 0.4]).unwrap();
        }
        let rep = sim.step();
        if let Some(case) = common {
            assert!(
                rep.converged && rep.substeps == 1 && rep.energy_rejections == 0,
                "{case:?}: step {} left the common path: {rep:?}",
                sim.steps()
            );
        }
        total.newton_iterations += rep.newton_iterations;
        total.tangent_evaluations += rep.tangent_evaluations;
        total.contacts += rep.contacts;
    }
    total
}

/// The per-frame work of a host: the state, the deformed IPs, the IP positions and bound
/// points, all into buffers made beforehand.
struct Frame {
    state: State,
    ips: Vec<DeformedIp>,
    positions: Vec<[f64; 3]>,
    points: Vec<DeformedPoint>,
}

fn frame(sim: &Simulator, deformer: &Deformer, binding: &PointBinding, out: &mut Frame) {
    sim.state_into(&mut out.state);
    deformer.deform_into(&out.state, &mut out.ips).unwrap();
    sim.ip_positions(&mut out.positions).unwrap();
    sim.deform_points(binding, &mut out.points).unwrap();
}

/// One case: warm up, then count the steps and frames inside the simulator's pool (or, for
/// `threads: None`, inside `pool`, the caller's pool).
fn check(m: &Arc<ReducedModel>, case: &Case, pool: &rayon::ThreadPool) {
    let mut sim = simulator(m, case);
    let grab = (case.scene == Scene::Loaded).then(|| sim.grab([0.2, 0.8, 0.4]).unwrap());
    let deformer = Deformer::new(m);
    let rest: Vec<[f64; 3]> = (0..40).map(|i| [0.025 * i as f64, 0.5, 0.3]).collect();
    let binding = sim.bind_points(&rest).unwrap();
    let mut out = Frame {
        state: sim.state(),
        ips: deformer.deform(&sim.state()).unwrap(),
        positions: vec![[0.0; 3]; sim.ip_count()],
        points: vec![DeformedPoint::default(); rest.len()],
    };
    let inside = |sim: &mut Simulator, out: &mut Frame| {
        run(sim, grab, WARM_UP, None);
        allocations(|| {
            let total = run(sim, grab, COUNTED, Some(case));
            frame(sim, &deformer, &binding, out);
            total
        })
    };
    let (n, total) = match case.threads {
        Some(_) => sim.in_pool(|sim| inside(sim, &mut out)),
        None => pool.install(|| inside(&mut sim, &mut out)),
    };
    assert_eq!(
        n, 0,
        "{case:?}: {n} allocations in {COUNTED} steps and a frame"
    );
    assert!(total.newton_iterations > 0, "{case:?}: the steps iterated");
    if !case.reuse_tangent {
        assert!(
            total.tangent_evaluations > 0,
            "{case:?}: tangents were built"
        );
    }
    if case.scene == Scene::Loaded {
        assert!(total.contacts > 0, "{case:?}: the body touched the ground");
    }
    // The buffers hold what the allocating calls return.
    assert_eq!(out.state, sim.state());
    assert_eq!(out.ips, deformer.deform(&sim.state()).unwrap());
    assert_eq!(out.points[7], sim.point(rest[7]).unwrap());
}

/// Steps and frames called from outside every pool with more than one thread: each step and
/// each parallel frame query hands one job to the pool, and rayon's injector queue
/// (crossbeam-deque) allocates one block per 63 jobs. Returns the allocations and the jobs.
fn outside(m: &Arc<ReducedModel>) -> (usize, usize) {
    let case = Case {
        scene: Scene::Loaded,
        integrator: Integrator::Newmark,
        cubature: false,
        threads: Some(2),
        reuse_tangent: true,
    };
    let mut sim = simulator(m, &case);
    let deformer = Deformer::new(m);
    let mut state = sim.state();
    let mut ips = deformer.deform(&state).unwrap();
    let steps = 200;
    run(&mut sim, None, WARM_UP, None);
    let (n, _) = allocations(|| {
        for _ in 0..steps {
            sim.step();
            sim.state_into(&mut state);
            deformer.deform_into(&state, &mut ips).unwrap();
        }
    });
    (n, 2 * steps)
}

/// A captured scene's per-frame splat deformation (the selected splats moved, the others copied
/// through at rest) allocates nothing once its buffers have grown.
fn scene_splats(m: &ReducedModel, pool: &rayon::ThreadPool) -> usize {
    let splats: Vec<Splat> = (0..20_000)
        .map(|i| Splat {
            position: [(i % 100) as f64 / 100.0, (i / 100 % 20) as f64 / 20.0, 0.5],
            log_scale: [0.01f64.ln(); 3],
            rotation: [1.0, 0.0, 0.0, 0.0],
            opacity_logit: 0.0,
            f_dc: [0.0; 3],
            sh_degree: 0,
            sh_rest: [[0.0; 3]; SH_REST],
        })
        .collect();
    let cloud = SplatCloud::new(&splats).unwrap();
    let selected: Vec<bool> = (0..cloud.len()).map(|i| i % 3 == 0).collect();
    let mut binding = SceneBinding::new(m, &cloud, Some(&selected)).unwrap();
    let deformer = Deformer::new(m);
    let mut state = State::at_rest(
        m.modes.count() - m.modes.rigid_modes,
        m.rigid.center_of_mass,
    );
    state.z.iter_mut().for_each(|z| *z = 0.01);
    let mut out = DeformedSplats::default();
    pool.install(|| {
        binding.deform(&deformer, &state, &mut out).unwrap();
        allocations(|| {
            for _ in 0..5 {
                binding.deform(&deformer, &state, &mut out).unwrap();
            }
        })
        .0
    })
}

fn main() {
    // Enough IPs for several parallel chunks of the force sums and the tangent.
    let m = Arc::new(model(700));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let mut cases = 0;
    for scene in [Scene::Free, Scene::Loaded] {
        for integrator in [Integrator::Newmark, Integrator::BackwardEuler] {
            for cubature in [false, true] {
                for threads in [None, Some(1), Some(2)] {
                    let case = Case {
                        scene,
                        integrator,
                        cubature,
                        threads,
                        reuse_tangent: threads != Some(1),
                    };
                    check(&m, &case, &pool);
                    cases += 1;
                }
            }
        }
    }
    let scene = scene_splats(&m, &pool);
    assert_eq!(
        scene, 0,
        "a captured scene's splat frame allocated {scene} times"
    );
    let (n, jobs) = outside(&m);
    assert!(
        n <= jobs.div_ceil(32),
        "{n} allocations for {jobs} jobs handed to the pool from outside"
    );
    println!(
        "no_alloc: {cases} cases of {COUNTED} steps and a frame: 0 allocations; from outside \
         the pool: {n} allocations for {jobs} jobs"
    );
}
