//! The meshless discretisation: kernel placement, connected supports and the Q-GMLS shape functions.
//!
//! Dependencies run one way: [`point_grid`] and [`kernel_index`] (spatial indices on the
//! runtime's cell grid) ← [`kernels`] (placement) ← [`supports`], [`qgmls`].

pub mod kernel_index;
pub mod kernels;
pub mod point_grid;
pub mod qgmls;
pub mod supports;
