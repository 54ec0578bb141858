//! Measurement tools: warp and splat fidelity against analytic deformations (`deform-bench`).

pub mod deform_bench;
pub mod splat_bench;
