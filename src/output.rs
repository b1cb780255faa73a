//! All-or-nothing output directories.
//!
//! A replay writes several files (trajectory, figures, video). They are first
//! written into a staging directory beside the target and swapped in by
//! `rename` only when every file is complete, so a run that fails half-way —
//! a bad frame, a full disk, Ctrl-C — never leaves a half-overwritten result:
//! the previous results stay as they were.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};

/// Why an output directory could not be prepared or committed.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("cannot write output directory {path}: {source}")]
    Create { path: PathBuf, source: io::Error },
    #[error("{path} exists and is not a directory")]
    NotADirectory { path: PathBuf },
    #[error("cannot replace {path}: {source}")]
    Commit { path: PathBuf, source: io::Error },
}

/// A staging directory that becomes `target` on [`Staged::commit`] and is
/// removed if dropped uncommitted.
pub struct Staged {
    target: PathBuf,
    staging: PathBuf,
    committed: bool,
}

impl Staged {
    /// Creates the staging directory next to `target` (creating parents).
    pub fn new(target: &Path) -> Result<Self, OutputError> {
        if target.exists() && !target.is_dir() {
            return Err(OutputError::NotADirectory {
                path: target.to_path_buf(),
            });
        }
        let name = target
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_else(|| "out".into());
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let create_err = |source| OutputError::Create {
            path: target.to_path_buf(),
            source,
        };
        fs::create_dir_all(&parent).map_err(create_err)?;
        let staging = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if staging.exists() {
            fs::remove_dir_all(&staging).map_err(create_err)?;
        }
        fs::create_dir(&staging).map_err(create_err)?;
        Ok(Self {
            target: target.to_path_buf(),
            staging,
            committed: false,
        })
    }

    /// Path of a file inside the staging directory.
    pub fn path(&self, file: &str) -> PathBuf {
        self.staging.join(file)
    }

    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Swaps the staging directory in for `target`.
    pub fn commit(mut self) -> Result<PathBuf, OutputError> {
        let err = |source| OutputError::Commit {
            path: self.target.clone(),
            source,
        };
        if self.target.exists() {
            let old = self.staging.with_extension("old");
            fs::rename(&self.target, &old).map_err(err)?;
            if let Err(e) = fs::rename(&self.staging, &self.target) {
                // Put the previous results back before reporting.
                let _ = fs::rename(&old, &self.target);
                return Err(err(e));
            }
            let _ = fs::remove_dir_all(&old);
        } else {
            fs::rename(&self.staging, &self.target).map_err(err)?;
        }
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.staging);
        }
    }
}

/// Writes `bytes` to `path` via a temporary sibling and a rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> io::Result<()> {
    let tmp = path.with_extension(format!("tmp-{}", std::process::id()));
    fs::write(&tmp, bytes)?;
    fs::rename(&tmp, path).inspect_err(|_| {
        let _ = fs::remove_file(&tmp);
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("mimic-out-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&d);
        fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn commit_replaces_and_drop_keeps_previous() {
        let d = scratch("commit");
        let target = d.join("run");
        let s = Staged::new(&target).unwrap();
        fs::write(s.path("a.txt"), "first").unwrap();
        s.commit().unwrap();
        assert_eq!(fs::read_to_string(target.join("a.txt")).unwrap(), "first");

        // A failed second run (dropped uncommitted) leaves the first intact.
        let s = Staged::new(&target).unwrap();
        fs::write(s.path("a.txt"), "half").unwrap();
        drop(s);
        assert_eq!(fs::read_to_string(target.join("a.txt")).unwrap(), "first");
        let leftovers: Vec<_> = fs::read_dir(&d).unwrap().collect();
        assert_eq!(leftovers.len(), 1, "staging directory left behind");

        let s = Staged::new(&target).unwrap();
        fs::write(s.path("b.txt"), "second").unwrap();
        s.commit().unwrap();
        assert!(!target.join("a.txt").exists());
        assert_eq!(fs::read_to_string(target.join("b.txt")).unwrap(), "second");
        fs::remove_dir_all(&d).ok();
    }

    #[test]
    fn target_that_is_a_file_is_refused() {
        let d = scratch("file");
        let f = d.join("x");
        fs::write(&f, "").unwrap();
        assert!(matches!(
            Staged::new(&f),
            Err(OutputError::NotADirectory { .. })
        ));
        fs::remove_dir_all(&d).ok();
    }
}
