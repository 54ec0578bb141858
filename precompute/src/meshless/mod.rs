//! The meshless discretisation: kernel placement, connected supports and the Q-GMLS shape functions.

pub mod kernels;
pub mod qgmls;
pub mod supports;
