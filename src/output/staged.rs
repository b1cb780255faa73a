//! Output directories that mimic owns, replaced all at once.
//!
//! ```text
//! let staged = Staged::new(Path::new("runs/wave"), Replace::Ours)?;
//! std::fs::write(staged.path("trajectory.csv"), csv)?;
//! staged.commit()?;            // runs/wave now holds exactly these files
//! ```
//!
//! `--out DIR` belongs to mimic only if mimic made it: every directory mimic
//! writes holds a marker file ([`MARKER`]). A directory that exists, is not
//! empty and has no marker is somebody else's and is refused unless the user
//! says `--force` — mimic never deletes files it did not write.
//!
//! A batch result (replay, demo) is written into a uniquely named staging
//! directory beside the target and swapped in by one atomic
//! `renameat2(RENAME_EXCHANGE)`; the previous result, now under the staging
//! name, is removed after. A run that fails half-way — a bad frame, a full
//! disk, Ctrl-C, a crash at any instant — leaves the previous result exactly
//! as it was, and the staging directories of runs that died are removed by
//! the next run into the same parent. A live record ([`LiveDir`]) cannot wait
//! for the end, so it replaces the previous result at the start and is
//! written in place as it goes.

use std::fs;
use std::io;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// The file that marks a directory as mimic's output (it names the run).
pub const MARKER: &str = ".mimic-output";

/// Why an output directory could not be prepared or committed.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    #[error("cannot write output directory {path}: {source}")]
    Create { path: PathBuf, source: io::Error },
    #[error("{path} exists and is not a directory")]
    NotADirectory { path: PathBuf },
    #[error("{path} is not empty and was not written by mimic (no {MARKER} in it): choose another output directory, or pass --force to replace it and everything in it")]
    NotOurs { path: PathBuf },
    #[error("cannot replace {path}: {source}")]
    Commit { path: PathBuf, source: io::Error },
}

/// Whether a directory mimic did not write may be replaced.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Replace {
    /// Only an absent or empty directory, or an earlier output of mimic's.
    #[default]
    Ours,
    /// Any directory (`--force`): its whole content is replaced.
    Anything,
}

impl Replace {
    pub fn from_force(force: bool) -> Self {
        if force {
            Replace::Anything
        } else {
            Replace::Ours
        }
    }
}

/// What a directory at the target path is.
fn check_target(target: &Path, replace: Replace) -> Result<(), OutputError> {
    match fs::symlink_metadata(target) {
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(source) => Err(OutputError::Create {
            path: target.to_path_buf(),
            source,
        }),
        Ok(m) if !m.is_dir() => Err(OutputError::NotADirectory {
            path: target.to_path_buf(),
        }),
        Ok(_) => {
            if replace == Replace::Anything || target.join(MARKER).is_file() {
                return Ok(());
            }
            let mut entries = fs::read_dir(target).map_err(|source| OutputError::Create {
                path: target.to_path_buf(),
                source,
            })?;
            if entries.next().is_none() {
                Ok(())
            } else {
                Err(OutputError::NotOurs {
                    path: target.to_path_buf(),
                })
            }
        }
    }
}

fn parent_and_name(target: &Path) -> (PathBuf, String) {
    let name = target
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "out".into());
    let parent = match target.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    (parent, name)
}

/// A name no other staging directory of this or any process has.
fn unique(name: &str, what: &str) -> String {
    static N: AtomicU64 = AtomicU64::new(0);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!(
        ".{name}.{what}-{}-{}x{nanos:08x}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// Whether process `pid` is alive.
fn alive(pid: i32) -> bool {
    // SAFETY: kill(2) with signal 0 only checks that the process exists and
    // may be signalled; it has no effect on it.
    let r = unsafe { libc::kill(pid, 0) };
    r == 0 || io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
}

/// Removes the staging directories (`.NAME.partial-PID-…`, `.NAME.old-PID-…`)
/// that runs which died left in `parent`. Directories of live processes are
/// left alone: two runs may share a parent.
pub fn remove_stale(parent: &Path) {
    let Ok(entries) = fs::read_dir(parent) else {
        return;
    };
    for e in entries.flatten() {
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(rest) = name.strip_prefix('.') else {
            continue;
        };
        // `.NAME.KIND-PID-Nxnanos` with KIND one of ours.
        let Some(tail) = ["partial-", "old-", "scratch-"]
            .iter()
            .find_map(|k| rest.rsplit_once(&format!(".{k}")).map(|(_, t)| t))
        else {
            continue;
        };
        let Some(pid) = tail.split('-').next().and_then(|p| p.parse::<i32>().ok()) else {
            continue;
        };
        if pid > 0 && pid != std::process::id() as i32 && !alive(pid) {
            let _ = fs::remove_dir_all(e.path());
        }
    }
}

fn write_marker(dir: &Path, run: &str) -> io::Result<()> {
    fs::write(dir.join(MARKER), format!("mimic output\nrun = {run}\n"))
}

/// The run a marker names, if `dir` has one.
fn marker_run(dir: &Path) -> Option<String> {
    let text = fs::read_to_string(dir.join(MARKER)).ok()?;
    text.lines()
        .find_map(|l| l.strip_prefix("run = "))
        .map(str::to_string)
}

/// Swaps `staging` in for `target` in one step; returns where the previous
/// content went (the staging path), if there was any.
fn swap_in(staging: &Path, target: &Path) -> io::Result<bool> {
    use std::ffi::CString;
    use std::os::unix::ffi::OsStrExt;
    if fs::symlink_metadata(target).is_err() {
        fs::rename(staging, target)?;
        return Ok(false);
    }
    let c = |p: &Path| {
        CString::new(p.as_os_str().as_bytes())
            .map_err(|_| io::Error::new(io::ErrorKind::InvalidInput, "path with a NUL byte"))
    };
    let (a, b) = (c(staging)?, c(target)?);
    // SAFETY: both are valid NUL-terminated paths for the duration of the
    // call; renameat2 only reads them.
    let r = unsafe {
        libc::renameat2(
            libc::AT_FDCWD,
            a.as_ptr(),
            libc::AT_FDCWD,
            b.as_ptr(),
            libc::RENAME_EXCHANGE,
        )
    };
    if r == 0 {
        return Ok(true);
    }
    let e = io::Error::last_os_error();
    if e.raw_os_error() != Some(libc::EINVAL) && e.raw_os_error() != Some(libc::ENOSYS) {
        return Err(e);
    }
    // A file system without the exchange: move the old one aside under a
    // name the next run cleans up if we die between the two renames.
    let (parent, name) = parent_and_name(target);
    let old = parent.join(unique(&name, "old"));
    fs::rename(target, &old)?;
    if let Err(e) = fs::rename(staging, target) {
        let _ = fs::rename(&old, target);
        return Err(e);
    }
    let _ = fs::remove_dir_all(&old);
    Ok(false)
}

/// A staging directory that becomes `target` on [`Staged::commit`] and is
/// removed if dropped uncommitted.
#[derive(Debug)]
pub struct Staged {
    target: PathBuf,
    staging: PathBuf,
    committed: bool,
}

impl Staged {
    /// Checks that `target` may be written and creates the staging directory
    /// beside it (creating parents), removing stale ones of dead runs.
    pub fn new(target: &Path, replace: Replace) -> Result<Self, OutputError> {
        check_target(target, replace)?;
        let (parent, name) = parent_and_name(target);
        let create_err = |source| OutputError::Create {
            path: target.to_path_buf(),
            source,
        };
        fs::create_dir_all(&parent).map_err(create_err)?;
        remove_stale(&parent);
        let staging = parent.join(unique(&name, "partial"));
        fs::create_dir(&staging).map_err(create_err)?;
        let staged = Self {
            target: target.to_path_buf(),
            staging,
            committed: false,
        };
        write_marker(&staged.staging, "batch").map_err(create_err)?;
        Ok(staged)
    }

    /// Path of a file inside the staging directory.
    pub fn path(&self, file: &str) -> PathBuf {
        self.staging.join(file)
    }

    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Swaps the staging directory in for `target` in one step.
    pub fn commit(mut self) -> Result<PathBuf, OutputError> {
        let err = |source| OutputError::Commit {
            path: self.target.clone(),
            source,
        };
        if swap_in(&self.staging, &self.target).map_err(err)? {
            // The staging name now holds the previous result.
            let _ = fs::remove_dir_all(&self.staging);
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

/// The output directory of a live run: replaces any previous result when
/// the run starts, then is written in place, so a killed run keeps what it
/// had. A node of the same run that is restarted finds its marker and
/// continues in it.
pub struct LiveDir {
    pub path: PathBuf,
    /// Whether this run had already started the directory (a restart).
    pub resumed: bool,
}

impl LiveDir {
    pub fn open(target: &Path, run: &str, replace: Replace) -> Result<Self, OutputError> {
        if marker_run(target).as_deref() == Some(run) {
            return Ok(Self {
                path: target.to_path_buf(),
                resumed: true,
            });
        }
        let staged = Staged::new(target, replace)?;
        write_marker(&staged.staging, run).map_err(|source| OutputError::Create {
            path: target.to_path_buf(),
            source,
        })?;
        let path = staged.commit()?;
        Ok(Self {
            path,
            resumed: false,
        })
    }
}

/// A scratch directory in `parent` for files made before their output
/// directory exists (the demo's clip); removed on drop, and by the next run
/// if this process dies.
pub struct Scratch(PathBuf);

impl Scratch {
    pub fn new(parent: &Path, name: &str) -> io::Result<Self> {
        fs::create_dir_all(parent)?;
        remove_stale(parent);
        let d = parent.join(unique(name, "scratch"));
        fs::create_dir(&d)?;
        Ok(Self(d))
    }
    pub fn path(&self, file: &str) -> PathBuf {
        self.0.join(file)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(d: &Path) -> Vec<String> {
        let mut v: Vec<String> = fs::read_dir(d)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn commit_replaces_and_drop_keeps_previous() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("run");
        let s = Staged::new(&target, Replace::Ours).unwrap();
        fs::write(s.path("a.txt"), "first").unwrap();
        s.commit().unwrap();
        assert_eq!(fs::read_to_string(target.join("a.txt")).unwrap(), "first");
        assert!(target.join(MARKER).is_file());

        // A failed second run (dropped uncommitted) leaves the first intact.
        let s = Staged::new(&target, Replace::Ours).unwrap();
        fs::write(s.path("a.txt"), "half").unwrap();
        drop(s);
        assert_eq!(fs::read_to_string(target.join("a.txt")).unwrap(), "first");
        assert_eq!(names(d.path()), ["run"], "staging directory left behind");

        let s = Staged::new(&target, Replace::Ours).unwrap();
        fs::write(s.path("b.txt"), "second").unwrap();
        s.commit().unwrap();
        assert!(!target.join("a.txt").exists());
        assert_eq!(fs::read_to_string(target.join("b.txt")).unwrap(), "second");
        assert_eq!(names(d.path()), ["run"]);
    }

    #[test]
    fn a_directory_mimic_did_not_write_is_refused_unless_forced() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("photos");
        fs::create_dir(&target).unwrap();
        // An empty directory the user made is fine.
        Staged::new(&target, Replace::Ours).unwrap();
        fs::write(target.join("a.jpg"), "x").unwrap();
        let e = Staged::new(&target, Replace::Ours).err().unwrap();
        assert!(matches!(e, OutputError::NotOurs { .. }), "{e}");
        assert!(e.to_string().contains("--force"));
        assert_eq!(fs::read_to_string(target.join("a.jpg")).unwrap(), "x");
        let s = Staged::new(&target, Replace::Anything).unwrap();
        s.commit().unwrap();
        assert!(!target.join("a.jpg").exists());
    }

    #[test]
    fn target_that_is_a_file_is_refused() {
        let d = tempfile::tempdir().unwrap();
        let f = d.path().join("x");
        fs::write(&f, "").unwrap();
        assert!(matches!(
            Staged::new(&f, Replace::Anything),
            Err(OutputError::NotADirectory { .. })
        ));
    }

    #[test]
    fn stale_staging_of_dead_runs_is_removed_and_live_ones_kept() {
        let d = tempfile::tempdir().unwrap();
        // A pid that cannot be running (above the kernel's maximum).
        let dead = d.path().join(".run.partial-4194305-0x0");
        let old = d.path().join(".run.old-4194306-3x1");
        let mine = d
            .path()
            .join(format!(".run.partial-{}-9x9", std::process::id()));
        let user = d.path().join(".hidden-partial-1");
        for p in [&dead, &old, &mine, &user] {
            fs::create_dir(p).unwrap();
        }
        let s = Staged::new(&d.path().join("run"), Replace::Ours).unwrap();
        assert!(!dead.exists() && !old.exists());
        assert!(mine.exists() && user.exists());
        s.commit().unwrap();
    }

    #[test]
    fn a_live_directory_replaces_at_start_and_a_restart_resumes_it() {
        let d = tempfile::tempdir().unwrap();
        let target = d.path().join("live");
        let a = LiveDir::open(&target, "r1", Replace::Ours).unwrap();
        assert!(!a.resumed);
        fs::write(target.join("trajectory.csv"), "rows").unwrap();
        let again = LiveDir::open(&target, "r1", Replace::Ours).unwrap();
        assert!(again.resumed);
        assert_eq!(
            fs::read_to_string(target.join("trajectory.csv")).unwrap(),
            "rows"
        );
        let next = LiveDir::open(&target, "r2", Replace::Ours).unwrap();
        assert!(!next.resumed);
        assert!(!target.join("trajectory.csv").exists());
        assert_eq!(names(d.path()), ["live"]);
    }
}
