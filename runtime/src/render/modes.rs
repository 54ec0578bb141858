//! Mode-shape animations: the reduced states that make one mode of a model oscillate, for the
//! same renderers as every other state.
//!
//! Mode `k` indexes the model's modes with the rigid ones first (a free body's first elastic
//! mode is 6). The peak displacement is given as a fraction of the object's size: the largest
//! edge of the rest IPs' bounding box, in metres.

use crate::error::{Error, Result};
use crate::model::ReducedModel;
use crate::model::state::State;

/// Default peak displacement of a mode animation, as a fraction of the object size.
pub const DEFAULT_AMPLITUDE: f64 = 0.05;

/// Default frames per oscillation cycle.
pub const DEFAULT_FRAMES_PER_CYCLE: usize = 16;

/// The largest edge of the rest IPs' bounding box, m.
pub fn object_size(model: &ReducedModel) -> f64 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &model.ips.position {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max) * model.scale
}

/// Checks that `mode` is an elastic mode of `model`; returns its elastic coordinate index.
pub fn elastic_index(model: &ReducedModel, mode: usize) -> Result<usize> {
    let (rigid, count) = (model.modes.rigid_modes, model.modes.count());
    if mode < rigid || mode >= count {
        return Err(Error::Other(format!(
            "--mode {mode}: the model's elastic modes are {rigid}..={} (modes 0..{rigid} are rigid)",
            count.saturating_sub(1)
        )));
    }
    Ok(mode - rigid)
}

/// The modal coordinate at which the largest IP displacement of `mode` is
/// `amplitude × object_size`.
pub fn peak_coordinate(model: &ReducedModel, mode: usize, amplitude: f64) -> Result<f64> {
    elastic_index(model, mode)?;
    if !(amplitude.is_finite() && amplitude > 0.0) {
        return Err(Error::Other(format!(
            "--amplitude {amplitude} must be positive"
        )));
    }
    let largest = (0..model.ips.len())
        .map(|k| {
            let d = model.modes.displacement(k, mode);
            d.iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt()
        })
        .fold(0.0, f64::max);
    if largest <= 0.0 {
        return Err(Error::Other(format!("mode {mode} has no displacement")));
    }
    Ok(amplitude * object_size(model) / largest)
}

/// The state with coordinate `z` on `mode` and every other coordinate zero, frame at rest.
pub fn mode_state(model: &ReducedModel, mode: usize, z: f64) -> Result<State> {
    let i = elastic_index(model, mode)?;
    let elastic = model.modes.count() - model.modes.rigid_modes;
    let mut state = State::at_rest(elastic, model.rigid.center_of_mass);
    state.z[i] = z;
    Ok(state)
}

/// `frames_per_cycle × cycles + 1` states of `mode` oscillating as `z = z_peak sin(2π t)`,
/// from rest back to rest (the last frame is the first one, one period later).
pub fn oscillation(
    model: &ReducedModel,
    mode: usize,
    amplitude: f64,
    frames_per_cycle: usize,
    cycles: usize,
) -> Result<Vec<State>> {
    if frames_per_cycle < 2 || cycles == 0 {
        return Err(Error::Other(
            "a mode animation needs at least 2 frames per cycle and 1 cycle".into(),
        ));
    }
    let peak = peak_coordinate(model, mode, amplitude)?;
    (0..=frames_per_cycle * cycles)
        .map(|f| {
            let phase = std::f64::consts::TAU * f as f64 / frames_per_cycle as f64;
            // sin(2π n) is not exactly 0 in floating point; whole periods are rest exactly.
            let z = if f % frames_per_cycle == 0 {
                0.0
            } else {
                peak * phase.sin()
            };
            mode_state(model, mode, z)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::testing::synthetic;

    #[test]
    fn oscillation_peaks_at_the_amplitude_and_returns_to_rest() {
        let m = synthetic(200, 10, 3);
        let mode = m.modes.rigid_modes;
        let states = oscillation(&m, mode, 0.05, 8, 2).unwrap();
        assert_eq!(states.len(), 17);
        assert_eq!(states[0].z, states[8].z);
        assert_eq!(states[0].z, states[16].z);
        assert!(states[0].z.iter().all(|&z| z == 0.0));
        let peak = peak_coordinate(&m, mode, 0.05).unwrap();
        assert!((states[2].z[0] - peak).abs() < 1e-12 * peak);
        assert!((states[6].z[0] + peak).abs() < 1e-12 * peak);
        let largest = (0..m.ips.len())
            .map(|k| {
                let d = m.modes.displacement(k, mode);
                peak * d.iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt()
            })
            .fold(0.0, f64::max);
        assert!((largest - 0.05 * object_size(&m)).abs() < 1e-9 * largest);
    }

    #[test]
    fn rigid_and_missing_modes_and_bad_amplitudes_are_refused() {
        let m = synthetic(50, 10, 3);
        assert_eq!(m.modes.rigid_modes, 6);
        assert!(oscillation(&m, 0, 0.05, 8, 1).is_err());
        assert!(oscillation(&m, 5, 0.05, 8, 1).is_err());
        assert!(oscillation(&m, m.modes.count(), 0.05, 8, 1).is_err());
        let first = m.modes.rigid_modes;
        assert!(peak_coordinate(&m, first, -1.0).is_err());
        assert!(peak_coordinate(&m, first, f64::NAN).is_err());
        assert!(oscillation(&m, first, 0.05, 1, 1).is_err());
    }
}
