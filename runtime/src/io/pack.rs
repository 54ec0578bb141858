//! The `.pien` pack: a compact binary form of [`ReducedModel`] for embedded use.
//!
//! Layout: 8 magic bytes `PIENERF\0`, the format version as little-endian `u32`, then the model
//! encoded with bincode 2 (standard configuration) through serde.

use std::path::Path;

use crate::error::{Error, Result};
use crate::model::{FORMAT_VERSION, ReducedModel};

/// The first 8 bytes of every `.pien` file.
pub const MAGIC: &[u8; 8] = b"PIENERF\0";

/// Upper bound on what the decoder may allocate for one claim (bincode's limit), 16 GiB.
const DECODE_LIMIT: usize = 1 << 34;

fn config() -> bincode::config::Configuration<
    bincode::config::LittleEndian,
    bincode::config::Varint,
    bincode::config::Limit<DECODE_LIMIT>,
> {
    bincode::config::standard().with_limit::<DECODE_LIMIT>()
}

/// Encodes a model as pack bytes.
pub fn to_bytes(model: &ReducedModel) -> Result<Vec<u8>> {
    let mut out = Vec::with_capacity(64);
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&model.format_version.to_le_bytes());
    let body = bincode::serde::encode_to_vec(model, config())
        .map_err(|e| Error::Other(format!("encoding model: {e}")))?;
    out.extend_from_slice(&body);
    Ok(out)
}

/// Decodes pack bytes; `path` is only used in error messages.
pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<ReducedModel> {
    if bytes.len() < 12 || &bytes[..8] != MAGIC {
        return Err(Error::format(
            path,
            "not a .pien model pack (magic bytes missing)",
        ));
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if version != FORMAT_VERSION {
        return Err(Error::Version {
            path: path.into(),
            found: version,
            supported: FORMAT_VERSION,
        });
    }
    let (model, used): (ReducedModel, usize) =
        bincode::serde::decode_from_slice(&bytes[12..], config())
            .map_err(|e| Error::invalid(path, format!("corrupt or truncated pack: {e}")))?;
    if used != bytes.len() - 12 {
        return Err(Error::invalid(path, "trailing bytes after the model"));
    }
    if model.format_version != version {
        return Err(Error::invalid(path, "header and body versions differ"));
    }
    model
        .check()
        .map_err(|reason| Error::invalid(path, reason))?;
    Ok(model)
}

/// Writes a pack to `path` atomically (temporary sibling + rename).
pub fn write(path: &Path, model: &ReducedModel) -> Result<()> {
    model
        .check()
        .map_err(|reason| Error::invalid(path, reason))?;
    let bytes = to_bytes(model)?;
    crate::io::atomic::write_bytes(path, &bytes).map_err(|e| Error::io(path, e))
}

/// Reads a pack from `path`.
pub fn read(path: &Path) -> Result<ReducedModel> {
    if path.is_dir() {
        return Err(Error::format(path, "is a directory"));
    }
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    from_bytes(&bytes, path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::testing::synthetic;

    #[test]
    fn pack_round_trip_is_exact() {
        let m = synthetic(50, 12, 3);
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("m.pien");
        write(&p, &m).unwrap();
        assert_eq!(read(&p).unwrap(), m);
        let c = crate::model::testing::synthetic_captured(50, 12, 3);
        write(&p, &c).unwrap();
        assert_eq!(read(&p).unwrap(), c);
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "no temporary left"
        );
    }

    #[test]
    fn bad_packs_are_rejected() {
        let m = synthetic(10, 7, 4);
        let bytes = to_bytes(&m).unwrap();
        let p = Path::new("x.pien");
        let truncated = from_bytes(&bytes[..bytes.len() / 2], p).unwrap_err();
        assert!(
            truncated.to_string().contains("corrupt or truncated"),
            "{truncated}"
        );
        let mut wrong_version = bytes.clone();
        wrong_version[8] = 99;
        assert!(matches!(
            from_bytes(&wrong_version, p),
            Err(Error::Version { found: 99, .. })
        ));
        assert!(matches!(
            from_bytes(b"hello world!!", p),
            Err(Error::Format { .. })
        ));
        // A corrupted length prefix must fail cleanly rather than allocate for it.
        let mut huge = bytes.clone();
        for b in &mut huge[12..40] {
            *b = 0xff;
        }
        assert!(from_bytes(&huge, p).is_err());
    }
}
