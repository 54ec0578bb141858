//! The C ABI (feature `capi`): opaque handles over [`ReducedModel`] and [`Simulator`], declared
//! in `runtime/include/pienerf.h` (a test keeps the two in sync).
//!
//! # Conventions
//! - Functions returning `int` return [`PIEN_OK`] (0) on success and a non-zero `PIEN_E_*`
//!   code on error; functions returning a pointer return NULL on error. After an error,
//!   `pien_last_error()` gives a one-line message (thread-local, valid until the next call on
//!   the same thread; an empty string when there was none; never NULL).
//! - No panic crosses the boundary: every entry point runs under `catch_unwind` and reports a
//!   panic as [`PIEN_E_INTERNAL`].
//! - Units and axes are the Rust API's: positions in scene units, world axes, forces in N,
//!   gravity in m/s², time in s. The ground is the plane `y = height` with normal +y.
//! - A simulator shares the model (reference counted): the model handle may be freed as soon
//!   as the simulators made from it exist.
//! - A handle may be used from any thread, but not from two threads at once.

use std::cell::RefCell;
use std::ffi::{CStr, CString, c_char, c_int};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::Arc;

use crate::error::Error;
use crate::model::ReducedModel;
use crate::sim::dynamics::{GrabId, SimulationOptions, Simulator};
use crate::sim::forces::Quadrature;

/// Success.
pub const PIEN_OK: c_int = 0;
/// A NULL pointer, a bad value or an unknown handle.
pub const PIEN_E_INVALID: c_int = 1;
/// A file that cannot be read or is not a valid model.
pub const PIEN_E_IO: c_int = 2;
/// A solver failure.
pub const PIEN_E_NUMERICAL: c_int = 3;
/// A bug in the library (a caught panic).
pub const PIEN_E_INTERNAL: c_int = 4;

/// A loaded model (opaque to C).
pub struct PienModel(Arc<ReducedModel>);

/// A simulation of a model (opaque to C).
pub struct PienSim(Simulator);

thread_local! {
    static LAST_ERROR: RefCell<CString> = RefCell::new(CString::default());
}

fn set_error(message: &str) {
    let clean = message.replace(['\0', '\n'], " ");
    LAST_ERROR.with(|e| *e.borrow_mut() = CString::new(clean).unwrap_or_default());
}

fn code_of(e: &Error) -> c_int {
    match e {
        Error::Io { .. } | Error::Format { .. } | Error::Version { .. } | Error::Invalid { .. } => {
            PIEN_E_IO
        }
        #[cfg(feature = "hdf5")]
        Error::Hdf5 { .. } => PIEN_E_IO,
        Error::Numerical(_) => PIEN_E_NUMERICAL,
        _ => PIEN_E_INVALID,
    }
}

/// Runs `f`, turning errors and panics into a code and the thread's last error.
fn guard(f: impl FnOnce() -> Result<(), Error>) -> c_int {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => PIEN_OK,
        Ok(Err(e)) => {
            set_error(&e.to_string());
            code_of(&e)
        }
        Err(_) => {
            set_error("internal error: the library panicked");
            PIEN_E_INTERNAL
        }
    }
}

/// Runs `f` for a pointer result: NULL on error or panic.
fn guard_ptr<T>(f: impl FnOnce() -> Result<T, Error>) -> *mut T {
    let mut out = None;
    let code = guard(|| {
        out = Some(f()?);
        Ok(())
    });
    match (code, out) {
        (PIEN_OK, Some(v)) => Box::into_raw(Box::new(v)),
        _ => std::ptr::null_mut(),
    }
}

fn null(what: &str) -> Error {
    Error::InvalidOption(format!("{what} is NULL"))
}

/// `&mut` of a simulator handle, or an error for NULL.
///
/// # Safety
/// `s` is NULL or a live handle from [`pien_sim_new`] not used elsewhere meanwhile.
unsafe fn sim_mut<'a>(s: *mut PienSim) -> Result<&'a mut Simulator, Error> {
    // SAFETY: the caller's contract.
    unsafe { s.as_mut() }
        .map(|s| &mut s.0)
        .ok_or_else(|| null("the simulator"))
}

/// # Safety
/// `s` is NULL or a live handle from [`pien_sim_new`].
unsafe fn sim_ref<'a>(s: *const PienSim) -> Result<&'a Simulator, Error> {
    // SAFETY: the caller's contract.
    unsafe { s.as_ref() }
        .map(|s| &s.0)
        .ok_or_else(|| null("the simulator"))
}

/// # Safety
/// `p` is NULL or points to 3 readable doubles.
unsafe fn vec3(p: *const f64, what: &str) -> Result<[f64; 3], Error> {
    if p.is_null() {
        return Err(null(what));
    }
    // SAFETY: the caller's contract.
    Ok(unsafe { [*p, *p.add(1), *p.add(2)] })
}

/// The thread's last error message (never NULL; empty when there was none).
#[unsafe(no_mangle)]
pub extern "C" fn pien_last_error() -> *const c_char {
    LAST_ERROR.with(|e| e.borrow().as_ptr())
}

/// Loads a model (`.pien`, or `.h5` when built with HDF5). NULL on error.
///
/// # Safety
/// `path` is NULL or a NUL-terminated string.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_model_load(path: *const c_char) -> *mut PienModel {
    guard_ptr(|| {
        if path.is_null() {
            return Err(null("the path"));
        }
        // SAFETY: the caller's contract.
        let path = unsafe { CStr::from_ptr(path) };
        let path = path
            .to_str()
            .map_err(|_| Error::InvalidOption("the path is not UTF-8".into()))?;
        Ok(PienModel(Arc::new(ReducedModel::load(path)?)))
    })
}

/// Frees a model (NULL is ignored). Simulators made from it stay valid.
///
/// # Safety
/// `m` is NULL or a handle from [`pien_model_load`], not freed before.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_model_free(m: *mut PienModel) {
    if !m.is_null() {
        // SAFETY: the caller's contract; a drop does not panic.
        drop(unsafe { Box::from_raw(m) });
    }
}

/// A simulation of `m` at rest with time step `dt` (s): Newmark, Neo-Hookean, no gravity, no
/// ground, no damping, the model's cubature forces when it has a cubature (all IPs otherwise),
/// the caller's thread pool. NULL on error.
///
/// # Safety
/// `m` is NULL or a live handle from [`pien_model_load`].
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_new(m: *const PienModel, dt: f64) -> *mut PienSim {
    guard_ptr(|| {
        // SAFETY: the caller's contract.
        let model = unsafe { m.as_ref() }.ok_or_else(|| null("the model"))?;
        let model = model.0.clone();
        let quadrature = if model.cubature.ip_index.is_empty() {
            Quadrature::AllIps
        } else {
            Quadrature::Weighted {
                ips: model.cubature.ip_index.clone(),
                weights: model.cubature.weight.clone(),
            }
        };
        let opts = SimulationOptions {
            dt,
            quadrature,
            ..SimulationOptions::default()
        };
        Ok(PienSim(Simulator::new(model, opts)?))
    })
}

/// Frees a simulator (NULL is ignored).
///
/// # Safety
/// `s` is NULL or a handle from [`pien_sim_new`], not freed before.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_free(s: *mut PienSim) {
    if !s.is_null() {
        // SAFETY: the caller's contract.
        drop(unsafe { Box::from_raw(s) });
    }
}

/// Sets gravity (m/s², world axes).
///
/// # Safety
/// `s` is NULL or a live simulator handle.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_set_gravity(s: *mut PienSim, gx: f64, gy: f64, gz: f64) -> c_int {
    // SAFETY: the caller's contract.
    guard(|| unsafe { sim_mut(s) }?.set_gravity([gx, gy, gz]))
}

/// Sets the ground to the plane `y = height` (scene units).
///
/// # Safety
/// `s` is NULL or a live simulator handle.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_set_ground(s: *mut PienSim, height: f64) -> c_int {
    // SAFETY: the caller's contract.
    guard(|| unsafe { sim_mut(s) }?.set_ground(Some(height)))
}

/// Removes the ground.
///
/// # Safety
/// `s` is NULL or a live simulator handle.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_remove_ground(s: *mut PienSim) -> c_int {
    // SAFETY: the caller's contract.
    guard(|| unsafe { sim_mut(s) }?.set_ground(None))
}

/// Sets Rayleigh damping `C = alpha M + beta K` (alpha in 1/s, beta in s; both ≥ 0).
///
/// # Safety
/// `s` is NULL or a live simulator handle.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_set_damping(s: *mut PienSim, alpha: f64, beta: f64) -> c_int {
    // SAFETY: the caller's contract.
    guard(|| unsafe { sim_mut(s) }?.set_damping(alpha, beta))
}

/// Applies `force` (N, world) at the material point nearest the rest point `point` (scene
/// units) from the next step on, until `pien_sim_clear_forces`.
///
/// # Safety
/// `s` is NULL or a live simulator handle; `point` and `force` are NULL or 3 doubles each.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_apply_force(
    s: *mut PienSim,
    point: *const f64,
    force: *const f64,
) -> c_int {
    guard(|| {
        // SAFETY: the caller's contract.
        let (p, f) = unsafe { (vec3(point, "the point")?, vec3(force, "the force")?) };
        // SAFETY: the caller's contract.
        unsafe { sim_mut(s) }?.apply_force_at(p, f)
    })
}

/// Removes every force of `pien_sim_apply_force`.
///
/// # Safety
/// `s` is NULL or a live simulator handle.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_clear_forces(s: *mut PienSim) -> c_int {
    guard(|| {
        // SAFETY: the caller's contract.
        unsafe { sim_mut(s) }?.clear_forces();
        Ok(())
    })
}

/// Grabs the material point nearest the rest point `point` (scene units); returns the grab's
/// id (≥ 0), or −1 on error. The grab's target starts where the point is.
///
/// # Safety
/// `s` is NULL or a live simulator handle; `point` is NULL or 3 doubles.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_grab(s: *mut PienSim, point: *const f64) -> i64 {
    let mut id = -1;
    guard(|| {
        // SAFETY: the caller's contract.
        let p = unsafe { vec3(point, "the point") }?;
        // SAFETY: the caller's contract.
        let g = unsafe { sim_mut(s) }?.grab(p)?;
        id = i64::try_from(g.0).map_err(|_| Error::Other("grab ids exhausted".into()))?;
        Ok(())
    });
    id
}

/// Moves grab `id`'s target to `target` (scene units, world).
///
/// # Safety
/// `s` is NULL or a live simulator handle; `target` is NULL or 3 doubles.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_move_grab(s: *mut PienSim, id: i64, target: *const f64) -> c_int {
    guard(|| {
        // SAFETY: the caller's contract.
        let t = unsafe { vec3(target, "the target") }?;
        let id = u64::try_from(id).map_err(|_| Error::UnknownGrab(u64::MAX))?;
        // SAFETY: the caller's contract.
        unsafe { sim_mut(s) }?.move_grab(GrabId(id), t)
    })
}

/// Releases grab `id`.
///
/// # Safety
/// `s` is NULL or a live simulator handle.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_release(s: *mut PienSim, id: i64) -> c_int {
    guard(|| {
        let id = u64::try_from(id).map_err(|_| Error::UnknownGrab(u64::MAX))?;
        // SAFETY: the caller's contract.
        unsafe { sim_mut(s) }?.release(GrabId(id))
    })
}

/// Back to rest at t = 0, without forces or grabs.
///
/// # Safety
/// `s` is NULL or a live simulator handle.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_reset(s: *mut PienSim) -> c_int {
    guard(|| {
        // SAFETY: the caller's contract.
        unsafe { sim_mut(s) }?.reset();
        Ok(())
    })
}

/// Advances `steps` time steps (≥ 0).
///
/// # Safety
/// `s` is NULL or a live simulator handle.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_step(s: *mut PienSim, steps: c_int) -> c_int {
    guard(|| {
        if steps < 0 {
            return Err(Error::InvalidOption(format!("{steps} steps")));
        }
        // SAFETY: the caller's contract.
        let sim = unsafe { sim_mut(s) }?;
        for _ in 0..steps {
            sim.step();
        }
        Ok(())
    })
}

/// Simulated time (s); NaN for NULL.
///
/// # Safety
/// `s` is NULL or a live simulator handle.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_time(s: *const PienSim) -> f64 {
    // SAFETY: the caller's contract.
    unsafe { s.as_ref() }.map_or(f64::NAN, |s| s.0.time())
}

/// Number of IPs; 0 for NULL.
///
/// # Safety
/// `s` is NULL or a live simulator handle.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_ip_count(s: *const PienSim) -> usize {
    // SAFETY: the caller's contract.
    unsafe { s.as_ref() }.map_or(0, |s| s.0.ip_count())
}

/// Writes the IPs' world positions (scene units) as `x0 y0 z0 x1 …` into `xyz`, which holds
/// `3 n` doubles; `n` must equal `pien_sim_ip_count`.
///
/// # Safety
/// `s` is NULL or a live simulator handle; `xyz` is NULL or has room for `3 n` doubles.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_ip_positions(
    s: *const PienSim,
    xyz: *mut f64,
    n: usize,
) -> c_int {
    guard(|| {
        // SAFETY: the caller's contract.
        let sim = unsafe { sim_ref(s) }?;
        if xyz.is_null() {
            return Err(null("the output"));
        }
        if n != sim.ip_count() {
            return Err(Error::InvalidOption(format!(
                "room for {n} positions, the model has {} IPs",
                sim.ip_count()
            )));
        }
        // SAFETY: `xyz` holds 3n doubles (the caller's contract); [f64; 3] has f64's alignment.
        let out = unsafe { std::slice::from_raw_parts_mut(xyz.cast::<[f64; 3]>(), n) };
        sim.ip_positions(out)
    })
}

/// The current world position (scene units) and deformation gradient (`f[3c + j] = F_cj`,
/// row-major) of the rest point `rest`; `f` may be NULL.
///
/// # Safety
/// `s` is NULL or a live simulator handle; `rest` and `position` are NULL or 3 doubles; `f` is
/// NULL or 9 doubles.
#[unsafe(no_mangle)]
pub unsafe extern "C" fn pien_sim_point(
    s: *const PienSim,
    rest: *const f64,
    position: *mut f64,
    f: *mut f64,
) -> c_int {
    guard(|| {
        // SAFETY: the caller's contract.
        let sim = unsafe { sim_ref(s) }?;
        // SAFETY: the caller's contract.
        let p = sim.point(unsafe { vec3(rest, "the rest point") }?)?;
        if position.is_null() {
            return Err(null("the position output"));
        }
        // SAFETY: the caller's contract.
        unsafe { std::ptr::copy_nonoverlapping(p.position.as_ptr(), position, 3) };
        if !f.is_null() {
            let flat: Vec<f64> = p.f.iter().flatten().copied().collect();
            // SAFETY: the caller's contract.
            unsafe { std::ptr::copy_nonoverlapping(flat.as_ptr(), f, 9) };
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests;
