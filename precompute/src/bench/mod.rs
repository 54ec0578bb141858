//! Measurement tools: warp fidelity against analytic deformations (`deform-bench`).

pub mod deform_bench;
