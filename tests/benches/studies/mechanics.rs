//! Beam studies: locking of the two bases (docs/BENCHMARKS.md §3) and the heavy checks of the
//! full-space nonlinear model (a large load, the energy of the implicit integrators).

use pienerf_precompute::mechanics::assembly::{self, Operator};
use pienerf_precompute::mechanics::fullspace::{
    DynamicState, NEWTON_OPTIONS, NonlinearModel, StaticOptions, norm,
};
use pienerf_precompute::mechanics::statics;
use pienerf_precompute::meshless::kernels::Kernels;
use pienerf_precompute::meshless::qgmls::{Basis, ShapeFunctions};
use pienerf_precompute::sampling::IntegrationPoints;
use pienerf_runtime::sim::dynamics::Integrator;
use pienerf_runtime::sim::material::MaterialModel;
use pienerf_tests::beams::{cantilever_tip, locking_errors, mean_deflection, tip_ips, tip_load};
use pienerf_tests::{STEEL, box_ips, discretise};

/// Quadratic vs linear basis (seed Fig. 2) at equal DOFs on thin steel beams 1 m long: free
/// beams in three-point bending and clamped cantilevers, errors against Timoshenko.
pub fn locking() {
    let cases = [
        (0.04, 0.01, 20),
        (0.04, 0.01, 40),
        (0.04, 0.01, 80),
        (0.04, 0.005, 40),
        (0.01, 0.005, 30),
        (0.01, 0.005, 60),
    ];
    for (h, spacing, kernels) in cases {
        let (quad, lin) = locking_errors(h, spacing, kernels);
        println!(
            "free, L/h {:.0}, IP spacing {spacing}, {} DOFs: quadratic {:+.3}%, linear {:+.3}%",
            1.0 / h,
            30 * kernels,
            100.0 * quad,
            100.0 * lin
        );
    }
    for (h, spacing, kernels) in cases {
        let (quad, reference) = cantilever_tip(spacing, kernels, Basis::Quadratic, 1.0, h);
        let (lin, _) = cantilever_tip(spacing, kernels * 5 / 2, Basis::Linear, 1.0, h);
        println!(
            "cantilever, L/h {:.0}, IP spacing {spacing}, {} DOFs: quadratic {:+.2}%, linear \
             {:+.2}%",
            1.0 / h,
            30 * kernels,
            100.0 * (quad - reference) / reference,
            100.0 * (lin - reference) / reference
        );
    }
}

/// Length (x) of the full-space studies' steel bar, m.
const BAR_LENGTH: f64 = 0.2;

/// The full-space studies' bar: steel, `BAR_LENGTH` × 4 cm × 4 cm on a 1 cm IP grid, clamped by
/// pinning the IPs at x < 2 cm, 32 quadratic kernels.
fn steel_bar() -> (IntegrationPoints, Kernels, ShapeFunctions) {
    let ips = box_ips([0.0; 3], [BAR_LENGTH, 0.04, 0.04], 0.01, STEEL, |p| {
        p[0] < 0.02
    });
    let (kernels, sf) = discretise(&ips, 32, Basis::Quadratic);
    (ips, kernels, sf)
}

/// A tip load whose linear deflection is 40% of the bar's length: the Newton solve (4 load
/// increments, Neo-Hookean) reaches its tolerance, and geometric stiffening keeps the
/// deflection between 20% and 40%.
pub fn fullspace_large_load() {
    let (ips, kernels, sf) = steel_bar();
    let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
    let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
    let tip = tip_ips(&ips, BAR_LENGTH);
    let f = tip_load(&sf, nl.dofs(), &tip, 100.0);
    let linear = mean_deflection(&sf, &tip, &statics::solve(&k, &f).unwrap());
    let scale = 0.4 * BAR_LENGTH / linear;
    let big: Vec<f64> = f.iter().map(|x| x * scale).collect();
    let opts = StaticOptions {
        load_steps: 4,
        ..StaticOptions::default()
    };
    let sol = nl.solve_static(&big, &opts).unwrap();
    let deflection = mean_deflection(&sf, &tip, &sol.q);
    let imbalance: Vec<f64> = nl
        .force(&sol.q)
        .iter()
        .zip(&big)
        .map(|(a, b)| a - b)
        .collect();
    let residual = norm(&imbalance) / norm(&big);
    println!(
        "large load: tip {deflection:.4} m ({:.1}% of L), {} increments, {} iterations, \
         residual {residual:.2e}",
        100.0 * deflection / BAR_LENGTH,
        sol.solved_increments(),
        sol.iterations()
    );
    assert!(residual <= opts.newton.tolerance, "residual {residual:e}");
    assert!(
        deflection >= 0.2 * BAR_LENGTH,
        "tip deflection {deflection}"
    );
    assert!(deflection < 0.4 * BAR_LENGTH, "no geometric stiffening");
}

/// Ten implicit steps of 0.1 ms (most of the first bending period) of the bar released from a
/// statically bent pose: Newmark conserves the energy (drift < 1%), backward Euler dissipates
/// it monotonically (below 90% at the end).
pub fn fullspace_energy() {
    let (ips, kernels, sf) = steel_bar();
    let nl = NonlinearModel::new(&ips, &kernels, &sf, MaterialModel::NeoHookean).unwrap();
    let k = assembly::assemble(Operator::Stiffness, &ips, &kernels, &sf);
    let m = assembly::assemble(Operator::Mass, &ips, &kernels, &sf);
    let f = tip_load(&sf, nl.dofs(), &tip_ips(&ips, BAR_LENGTH), 2e4);
    let q0 = statics::solve(&k, &f).unwrap();
    let zero = vec![0.0; nl.dofs()];
    let total = |s: &DynamicState| {
        let mv = m.mul_vec(&s.v);
        0.5 * s.v.iter().zip(&mv).map(|(a, b)| a * b).sum::<f64>() + nl.energy(&s.q)
    };
    let dt = 1e-4;
    let opts = NEWTON_OPTIONS;
    for integrator in [Integrator::Newmark, Integrator::BackwardEuler] {
        let a = nl.initial_acceleration(&m, &q0, &zero).unwrap();
        let mut s = DynamicState {
            q: q0.clone(),
            v: zero.clone(),
            a,
        };
        let e0 = total(&s);
        let mut energies = vec![e0];
        for _ in 0..10 {
            let (next, report) = nl
                .step_implicit(&m, &s, dt, &zero, integrator, &opts)
                .unwrap();
            assert!(report.relative_residual <= opts.tolerance);
            s = next;
            energies.push(total(&s));
        }
        let drift = energies.iter().map(|e| (e - e0).abs()).fold(0.0, f64::max) / e0;
        println!(
            "{integrator:?}: max |E − E0|/E0 = {drift:.2e}, final {:.4}",
            energies[10] / e0
        );
        match integrator {
            // Exact conservation holds for linear systems; measured 1.6e-3 here.
            Integrator::Newmark => assert!(drift < 1e-2, "Newmark drift {drift:e}"),
            Integrator::BackwardEuler => {
                assert!(energies.windows(2).all(|w| w[1] <= w[0] * (1.0 + 1e-9)));
                assert!(energies[10] < 0.9 * e0);
            }
        }
    }
}
