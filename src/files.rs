//! Writing the CLI's output files.

use anyhow::{Context, Result};

/// Writes `bytes` to `path` through a temporary file and a rename, so a
/// reader never sees half a file and a failed write leaves the old one.
pub fn write_atomic(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("renaming to {}", path.display()))
}
