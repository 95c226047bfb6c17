//! Files written so that a reader never sees a part of one.

use std::fs;
use std::io::Write;
use std::path::Path;

use serde::Serialize;

use crate::error::LearnerError;

/// Writes `value` as JSON to a temporary file beside `path`, then renames it into place, so a
/// reader never sees half a file.
pub fn write_json_atomically<T: Serialize>(path: &Path, value: &T) -> Result<(), LearnerError> {
    write_atomically(path, |f| {
        serde_json::to_writer(&mut *f, value).map_err(std::io::Error::other)?;
        f.write_all(b"\n")
    })
}

/// Writes the file `path` through `fill` into a temporary file beside it, synced, then renamed
/// into place: a reader sees the old file or the whole new one, never a part.
pub fn write_atomically(
    path: &Path,
    fill: impl FnOnce(&mut std::io::BufWriter<fs::File>) -> std::io::Result<()>,
) -> Result<(), LearnerError> {
    let io = |e: std::io::Error| LearnerError::Io {
        path: path.display().to_string(),
        source: e,
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    fs::create_dir_all(dir).map_err(io)?;
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        let mut f = std::io::BufWriter::new(fs::File::create(&tmp)?);
        fill(&mut f)?;
        f.into_inner().map_err(|e| e.into_error())?.sync_all()?;
        fs::rename(&tmp, path)
    };
    write().map_err(|e| {
        let _ = fs::remove_file(&tmp);
        io(e)
    })
}
