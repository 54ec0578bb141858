//! Scene import: mesh formats, point clouds, voxelization of meshes into radiance grids, and the winding-number inside test.

pub mod mesh;
pub mod pointcloud;
pub mod scene;
pub mod splats;
pub mod voxelize;
pub mod winding;
