//! Reading the small text files a user hands mimic (arm and pipeline files,
//! trajectories, references) with a size limit, and writing one whole
//! ([`write_atomic`]).
//!
//! ```text
//! let text = files::read_text(path, files::SMALL)?;
//! ```
//!
//! A path to a FIFO, a device (`/dev/zero`, `/dev/stdin`) or a directory is
//! refused before it is opened — opening a FIFO blocks until a writer comes,
//! and reading `/dev/zero` never ends — and a regular file larger than the
//! limit is refused by its size, so no input can hang a run or fill memory.

use std::io::Read;
use std::path::{Path, PathBuf};

/// The limit for configuration files (arm, pipeline, manifest): 1 MiB.
pub const SMALL: u64 = 1 << 20;
/// The limit for tables (trajectories, references, truth): 256 MiB.
pub const TABLE: u64 = 256 << 20;

/// Why a file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: not a regular file ({kind}); give the path of a file")]
    NotRegular { path: PathBuf, kind: &'static str },
    #[error("{path}: {bytes} bytes is more than the {limit} bytes such a file may have")]
    TooLarge {
        path: PathBuf,
        bytes: u64,
        limit: u64,
    },
    #[error("{path}: not UTF-8 text")]
    NotText { path: PathBuf },
}

impl FileError {
    /// The underlying I/O error kind, if the file could not be opened or read.
    pub fn io_kind(&self) -> Option<std::io::ErrorKind> {
        match self {
            FileError::Io { source, .. } => Some(source.kind()),
            _ => None,
        }
    }
}

/// Checks that `path` is a regular file no larger than `limit`.
pub fn check_regular(path: &Path, limit: u64) -> Result<u64, FileError> {
    use std::os::unix::fs::FileTypeExt;
    let io = |source| FileError::Io {
        path: path.to_path_buf(),
        source,
    };
    let meta = std::fs::metadata(path).map_err(io)?;
    let t = meta.file_type();
    let kind = if t.is_dir() {
        Some("a directory")
    } else if t.is_fifo() {
        Some("a FIFO")
    } else if t.is_char_device() || t.is_block_device() {
        Some("a device")
    } else if t.is_socket() {
        Some("a socket")
    } else {
        None
    };
    if let Some(kind) = kind {
        return Err(FileError::NotRegular {
            path: path.to_path_buf(),
            kind,
        });
    }
    if meta.len() > limit {
        return Err(FileError::TooLarge {
            path: path.to_path_buf(),
            bytes: meta.len(),
            limit,
        });
    }
    Ok(meta.len())
}

/// Reads a regular text file of at most `limit` bytes.
pub fn read_text(path: &Path, limit: u64) -> Result<String, FileError> {
    let bytes = read_bytes(path, limit)?;
    String::from_utf8(bytes).map_err(|_| FileError::NotText {
        path: path.to_path_buf(),
    })
}

/// Reads a regular file of at most `limit` bytes.
pub fn read_bytes(path: &Path, limit: u64) -> Result<Vec<u8>, FileError> {
    check_regular(path, limit)?;
    let io = |source| FileError::Io {
        path: path.to_path_buf(),
        source,
    };
    let f = std::fs::File::open(path).map_err(io)?;
    // The file may grow between the check and the read: read one byte more
    // than allowed to notice.
    let mut buf = Vec::new();
    f.take(limit + 1).read_to_end(&mut buf).map_err(io)?;
    if buf.len() as u64 > limit {
        return Err(FileError::TooLarge {
            path: path.to_path_buf(),
            bytes: buf.len() as u64,
            limit,
        });
    }
    Ok(buf)
}

/// Writes `bytes` to `path` via a temporary sibling and a rename, so a
/// reader sees the old file or the new one, never half of it.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    std::fs::write(&tmp, bytes)?;
    std::fs::rename(&tmp, path).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

/// A path setting: absent or `""` (what older pipeline files wrote for
/// "unset") is `None`.
pub fn path_or_none<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> Result<Option<std::path::PathBuf>, D::Error> {
    Ok(text_or_none(d)?.map(std::path::PathBuf::from))
}

/// A text setting: absent or `""` is `None`.
pub fn text_or_none<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    Ok(<Option<String> as serde::Deserialize>::deserialize(d)?.filter(|s| !s.is_empty()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_fifos_directories_and_large_files_are_refused() {
        let e = read_text(Path::new("/dev/zero"), SMALL).unwrap_err();
        assert!(e.to_string().contains("a device"), "{e}");
        let d = tempfile::tempdir().unwrap();
        let e = read_text(d.path(), SMALL).unwrap_err();
        assert!(e.to_string().contains("a directory"), "{e}");
        let fifo = d.path().join("f");
        let c = std::ffi::CString::new(fifo.to_str().unwrap()).unwrap();
        // SAFETY: a valid NUL-terminated path; mkfifo only creates the node.
        assert_eq!(unsafe { libc::mkfifo(c.as_ptr(), 0o600) }, 0);
        let e = read_text(&fifo, SMALL).unwrap_err();
        assert!(e.to_string().contains("a FIFO"), "{e}");
        let big = d.path().join("big");
        std::fs::write(&big, vec![b'a'; 2000]).unwrap();
        let e = read_text(&big, 1000).unwrap_err();
        assert!(e.to_string().contains("2000 bytes"), "{e}");
        assert_eq!(read_text(&big, 2000).unwrap().len(), 2000);
        std::fs::write(&big, [0xffu8, 0xfe]).unwrap();
        assert!(matches!(
            read_text(&big, 10),
            Err(FileError::NotText { .. })
        ));
    }
}
