//! The `pienerf-runtime` command's integration tests, one binary for all of them.

mod cli;
mod cli_render;
mod view;

/// HDF5 opens files without close-on-exec: a child spawned by one test while another test
/// writes an .h5 would inherit (and keep locked) that file, so the tests of this binary run
/// one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Holds [`SERIAL`] for one test.
pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}
