//! The precompute's integration tests, one binary (one link) for all of them.

mod cli_build;
mod cli_deform_bench;
mod cli_inspect;
mod kill_safety;
