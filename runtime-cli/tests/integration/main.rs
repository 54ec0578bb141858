//! The `pienerf-runtime` command's integration tests, one binary for all of them.

mod cli;
mod cli_render;
