//! Learned movements by name: `mimic replay CLIP --name wave` saves the
//! movement into a per-user library, `mimic list` shows it, `mimic play
//! wave` plays it.
//!
//! ```text
//! $MIMIC_LIBRARY, else $XDG_DATA_HOME/mimic/movements, else ~/.local/share/mimic/movements
//!   wave/
//!     movement.toml    name, source clip and trim, arm name, when, frames, duration
//!     arm.toml         the arm file the movement was planned for (as mimic read it)
//!     trajectory.csv   summary.json  {detections,workspace,arm_path,joints}.{png,svg,csv}  [overlay.mp4]
//! ```
//!
//! A movement is saved all at once (a staged directory swapped in), never
//! over an existing name unless asked (`--replace`), and is played only on
//! the arm it was planned for: [`Entry::check_arm`] refuses another.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::arm::Arm;
use crate::output::staged::{OutputError, Replace, Staged};

/// Why the library refused.
#[derive(Debug, thiserror::Error)]
pub enum LibraryError {
    #[error("movement name {0:?}: use letters, digits, '_', '-' or '.' (not starting with '.'), at most 64")]
    BadName(String),
    #[error("a movement named {name:?} exists already ({path}); pass --replace to overwrite it, or choose another name")]
    Exists { name: String, path: PathBuf },
    #[error("no movement named {name:?} in the library {dir} (mimic list shows them)")]
    Unknown { name: String, dir: PathBuf },
    #[error("movement library {dir}: {source}")]
    Io {
        dir: PathBuf,
        source: std::io::Error,
    },
    #[error("movement library: {0}")]
    Output(#[from] OutputError),
    #[error("{path}: {reason}")]
    Bad { path: PathBuf, reason: String },
    #[error(
        "movement {name:?} was planned for the arm {planned:?} ({path}), not for {given:?}: \
         re-plan it for this arm (mimic replay {clip} --arm YOUR.toml --name {name} --replace)"
    )]
    OtherArm {
        name: String,
        planned: String,
        given: String,
        path: PathBuf,
        clip: String,
    },
}

/// What `movement.toml` records.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Movement {
    pub name: String,
    /// The clip it was learned from, as given to `replay`.
    pub source: String,
    pub from_s: Option<f64>,
    pub to_s: Option<f64>,
    /// The `name` of the arm file it was planned for.
    pub arm: String,
    /// When it was saved, seconds since the Unix epoch.
    pub saved_unix_s: u64,
    pub frames: u64,
    /// From the first to the last command, on the arm's time.
    pub duration_s: f64,
}

/// The library directory.
#[derive(Clone, Debug)]
pub struct Library {
    dir: PathBuf,
}

/// One saved movement.
#[derive(Clone, Debug)]
pub struct Entry {
    pub dir: PathBuf,
    pub movement: Movement,
}

/// The files of a replay's output that a saved movement keeps.
const KEPT: [&str; 15] = [
    "trajectory.csv",
    "summary.json",
    "detections.png",
    "detections.svg",
    "detections.csv",
    "workspace.png",
    "workspace.svg",
    "workspace.csv",
    "arm_path.png",
    "arm_path.svg",
    "arm_path.csv",
    "joints.png",
    "joints.svg",
    "joints.csv",
    "overlay.mp4",
];

impl Library {
    /// `dir`, else `$MIMIC_LIBRARY`, else `$XDG_DATA_HOME/mimic/movements`,
    /// else `~/.local/share/mimic/movements`.
    pub fn new(dir: Option<&Path>) -> Self {
        let dir = dir.map(Path::to_path_buf).unwrap_or_else(|| {
            if let Some(d) = std::env::var_os("MIMIC_LIBRARY").filter(|d| !d.is_empty()) {
                return PathBuf::from(d);
            }
            std::env::var_os("XDG_DATA_HOME")
                .filter(|d| !d.is_empty())
                .map(PathBuf::from)
                .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")))
                .unwrap_or_else(|| PathBuf::from(".local/share"))
                .join("mimic")
                .join("movements")
        });
        Library { dir }
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Checks a movement name: it becomes a directory name.
    pub fn check_name(name: &str) -> Result<(), LibraryError> {
        let ok = !name.is_empty()
            && name.len() <= 64
            && !name.starts_with('.')
            && name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'));
        if ok {
            Ok(())
        } else {
            Err(LibraryError::BadName(name.to_string()))
        }
    }

    /// Where `name` is (or would be) saved.
    pub fn path_of(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    /// Prepares saving `name` before any work is done: the name is valid,
    /// not taken (unless `replace`), and the library writable (a staging
    /// directory is created in it, removed again if the save never
    /// happens).
    pub fn prepare(&self, name: &str, replace: bool) -> Result<Staged, LibraryError> {
        Self::check_name(name)?;
        let target = self.path_of(name);
        if !replace && target.exists() {
            return Err(LibraryError::Exists {
                name: name.to_string(),
                path: target,
            });
        }
        Ok(Staged::new(&target, Replace::Ours)?)
    }

    /// Fills `staged` from a replay's output directory and swaps it in.
    pub fn save(
        &self,
        staged: Staged,
        out_dir: &Path,
        arm: &Arm,
        movement: &Movement,
    ) -> Result<Entry, LibraryError> {
        let io = |source| LibraryError::Io {
            dir: self.dir.clone(),
            source,
        };
        for f in KEPT {
            let from = out_dir.join(f);
            if from.is_file() {
                std::fs::copy(&from, staged.path(f)).map_err(io)?;
            }
        }
        std::fs::write(staged.path("arm.toml"), arm.to_toml()).map_err(io)?;
        let text = toml::to_string(movement).map_err(|e| LibraryError::Bad {
            path: staged.path("movement.toml"),
            reason: e.to_string(),
        })?;
        std::fs::write(staged.path("movement.toml"), text).map_err(io)?;
        let dir = staged.commit()?;
        Ok(Entry {
            dir,
            movement: movement.clone(),
        })
    }

    /// The saved movements, by name. A library that does not exist yet is
    /// empty; an entry whose `movement.toml` cannot be read is an error
    /// naming it.
    pub fn list(&self) -> Result<Vec<Entry>, LibraryError> {
        let rd = match std::fs::read_dir(&self.dir) {
            Ok(rd) => rd,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(source) => {
                return Err(LibraryError::Io {
                    dir: self.dir.clone(),
                    source,
                })
            }
        };
        let mut out = Vec::new();
        for e in rd.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if Self::check_name(&name).is_err() || !e.path().join("movement.toml").is_file() {
                continue; // staging directories and strangers
            }
            out.push(self.find(&name)?);
        }
        out.sort_by(|a, b| a.movement.name.cmp(&b.movement.name));
        Ok(out)
    }

    /// The movement `name`.
    pub fn find(&self, name: &str) -> Result<Entry, LibraryError> {
        Self::check_name(name)?;
        let dir = self.path_of(name);
        let path = dir.join("movement.toml");
        if !path.is_file() {
            return Err(LibraryError::Unknown {
                name: name.to_string(),
                dir: self.dir.clone(),
            });
        }
        let text =
            crate::files::read_text(&path, crate::files::SMALL).map_err(|e| LibraryError::Bad {
                path: path.clone(),
                reason: e.to_string(),
            })?;
        let movement: Movement = toml::from_str(&text).map_err(|e| LibraryError::Bad {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        Ok(Entry { dir, movement })
    }
}

impl Entry {
    pub fn trajectory(&self) -> PathBuf {
        self.dir.join("trajectory.csv")
    }

    /// Refuses to play this movement on an arm other than the one it was
    /// planned for: joint angles and pulses of another arm move the wrong
    /// way, or too far.
    pub fn check_arm(&self, arm: &Arm) -> Result<(), LibraryError> {
        let path = self.dir.join("arm.toml");
        let planned = Arm::load(&path).map_err(|e| LibraryError::Bad {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        if planned == *arm {
            Ok(())
        } else {
            Err(LibraryError::OtherArm {
                name: self.movement.name.clone(),
                planned: planned.name,
                given: arm.name.clone(),
                path,
                clip: self.movement.source.clone(),
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn movement(name: &str) -> Movement {
        Movement {
            name: name.into(),
            source: "clip.mp4".into(),
            from_s: Some(1.0),
            to_s: None,
            arm: "paper-2link".into(),
            saved_unix_s: 1_800_000_000,
            frames: 3,
            duration_s: 0.1,
        }
    }

    #[test]
    fn save_list_find_and_refuse() {
        let tmp = tempfile::tempdir().unwrap();
        let out = tmp.path().join("out");
        std::fs::create_dir(&out).unwrap();
        std::fs::write(
            out.join("trajectory.csv"),
            "t_s,theta1_deg,theta2_deg\n0,40,-20\n",
        )
        .unwrap();
        std::fs::write(out.join("unrelated.txt"), "x").unwrap();
        let lib = Library::new(Some(&tmp.path().join("lib")));
        assert!(lib.list().unwrap().is_empty(), "a missing library is empty");
        let arm = Arm::default_arm();
        let staged = lib.prepare("wave", false).unwrap();
        let e = lib.save(staged, &out, &arm, &movement("wave")).unwrap();
        assert!(e.trajectory().is_file() && e.dir.join("arm.toml").is_file());
        assert!(!e.dir.join("unrelated.txt").exists());
        let names: Vec<String> = lib
            .list()
            .unwrap()
            .into_iter()
            .map(|e| e.movement.name)
            .collect();
        assert_eq!(names, ["wave"]);
        assert_eq!(lib.find("wave").unwrap().movement, movement("wave"));
        // The name is taken: refused before anything is written, unless replaced.
        let msg = lib.prepare("wave", false).unwrap_err().to_string();
        assert!(
            msg.contains("exists already") && msg.contains("--replace"),
            "{msg}"
        );
        assert!(lib.prepare("wave", true).is_ok());
        // Bad and unknown names.
        for bad in ["", "../x", ".hidden", "a b", "a/b"] {
            assert!(
                matches!(Library::check_name(bad), Err(LibraryError::BadName(_))),
                "{bad:?}"
            );
        }
        let msg = lib.find("nope").unwrap_err().to_string();
        assert!(
            msg.contains("no movement named \"nope\"") && msg.contains("mimic list"),
            "{msg}"
        );
        // The arm it was planned for, and no other.
        e.check_arm(&arm).unwrap();
        let other = Arm {
            name: "other".into(),
            ..arm.clone()
        };
        let msg = e.check_arm(&other).unwrap_err().to_string();
        assert!(
            msg.contains("planned for the arm \"paper-2link\"") && msg.contains("re-plan"),
            "{msg}"
        );
    }

    #[test]
    fn an_unwritable_library_is_refused_before_any_work() {
        let tmp = tempfile::tempdir().unwrap();
        let file = tmp.path().join("not-a-dir");
        std::fs::write(&file, "x").unwrap();
        let lib = Library::new(Some(&file));
        let msg = lib.prepare("wave", false).unwrap_err().to_string();
        assert!(msg.contains("movement library"), "{msg}");
    }
}
