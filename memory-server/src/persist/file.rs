//! Checksummed files written durably, shared by the memory's snapshots and the learner's
//! checkpoints: a header of magic (8 bytes), payload length (u64 LE) and CRC-32 of the
//! payload (u32 LE), then the payload; written to `*.tmp`, fsynced, renamed, and the
//! directory fsynced; found again by a numbered name.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

/// Magic, payload length, checksum.
pub const HEADER: usize = 8 + 8 + 4;

/// A failed file operation: what was being done, to which file.
#[derive(Debug, thiserror::Error)]
#[error("{op} {path}: {source}")]
pub struct FileError {
    /// What was being done.
    pub op: &'static str,
    /// The file.
    pub path: PathBuf,
    /// Why it failed.
    pub source: std::io::Error,
}

/// The error of `op` on `path`, for `map_err`.
pub fn io<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> FileError + 'a {
    move |source| FileError {
        op,
        path: path.to_path_buf(),
        source,
    }
}

/// A buffer with room for the header: append the payload, then [`seal`] it.
pub fn unsealed() -> Vec<u8> {
    vec![0; HEADER]
}

/// [`unsealed`] in an existing buffer: cleared to the header's room, its allocation kept.
pub fn unsealed_into(buf: &mut Vec<u8>) {
    buf.clear();
    buf.resize(HEADER, 0);
}

/// Fills the header of `buf` (made by [`unsealed`], payload appended) for `magic`.
pub fn seal(magic: &[u8; 8], buf: &mut [u8]) {
    let len = (buf.len() - HEADER) as u64;
    let crc = crc32fast::hash(&buf[HEADER..]);
    buf[..8].copy_from_slice(magic);
    buf[8..16].copy_from_slice(&len.to_le_bytes());
    buf[16..20].copy_from_slice(&crc.to_le_bytes());
}

/// The payload of a sealed file of `magic` (`what` names the kind in the error), checked
/// against its length and checksum.
pub fn unseal<'a>(magic: &[u8; 8], bytes: &'a [u8], what: &str) -> Result<&'a [u8], String> {
    if bytes.len() < HEADER || &bytes[..8] != magic {
        return Err(format!("not a hec {what} (bad magic)"));
    }
    let len = u64::from_le_bytes(bytes[8..16].try_into().expect("8 bytes"));
    let crc = u32::from_le_bytes(bytes[16..20].try_into().expect("4 bytes"));
    let payload = &bytes[HEADER..];
    if payload.len() as u64 != len {
        return Err(format!(
            "header says {len} payload bytes, the file has {} (truncated?)",
            payload.len()
        ));
    }
    if crc32fast::hash(payload) != crc {
        return Err("checksum mismatch".into());
    }
    Ok(payload)
}

/// fsyncs a directory (after a rename or a new file in it).
pub fn sync_dir(dir: &Path) -> Result<(), FileError> {
    File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(io("fsyncing", dir))
}

/// Writes `bytes` to `path` so that a crash leaves the old file or the whole new one: a
/// temporary file, fsynced, renamed over `path`, the directory fsynced.
pub fn write_durably(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    let tmp = path.with_extension("tmp");
    let mut f = File::create(&tmp).map_err(io("creating", &tmp))?;
    f.write_all(bytes).map_err(io("writing", &tmp))?;
    f.sync_all().map_err(io("fsyncing", &tmp))?;
    drop(f);
    fs::rename(&tmp, path).map_err(io("renaming", &tmp))?;
    sync_dir(path.parent().unwrap_or(Path::new(".")))
}

/// Files `<prefix><number><suffix>` in `dir`, by number, highest first.
pub fn list_numbered(
    dir: &Path,
    prefix: &str,
    suffix: &str,
) -> Result<Vec<(u64, PathBuf)>, FileError> {
    let mut out = Vec::new();
    for entry in fs::read_dir(dir).map_err(io("reading", dir))? {
        let entry = entry.map_err(io("reading", dir))?;
        let name = entry.file_name();
        if let Some(n) = name
            .to_str()
            .and_then(|n| n.strip_prefix(prefix))
            .and_then(|n| n.strip_suffix(suffix))
            .and_then(|n| n.parse::<u64>().ok())
        {
            out.push((n, entry.path()));
        }
    }
    out.sort_by_key(|f| std::cmp::Reverse(f.0));
    Ok(out)
}
