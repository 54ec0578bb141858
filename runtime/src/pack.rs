//! The `.pien` pack: a compact binary form of [`ReducedModel`] for embedded use.
//!
//! Layout: 8 magic bytes `PIENERF\0`, the format version as little-endian `u32`, then the model
//! encoded with bincode 2 (standard configuration) through serde.
