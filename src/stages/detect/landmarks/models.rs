//! Where the hand models and onnxruntime are installed, and whether they are
//! intact.
//!
//! `setup.sh` (through `tools/models/install.sh`) converts MediaPipe's
//! palm-detection and hand-landmark networks to ONNX and installs them with
//! onnxruntime's shared library into one directory, with a `manifest.toml`
//! that lists every file's size and SHA-256. mimic never downloads anything:
//! it looks in that directory, checks every file it will use against the
//! manifest (a truncated copy or a half-finished install is caught here, not
//! as a crash inside onnxruntime) and loads the library once per process.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use sha2::{Digest, Sha256};

/// The command that installs the models.
pub const INSTALL_HINT: &str = "run ./setup.sh (or tools/models/install.sh) to install them";

/// The onnxruntime library the models are installed with.
pub const ORT_LIBRARY: &str = "libonnxruntime.so.1.32.0";
/// Its version, as the library reports it.
pub const ORT_VERSION: &str = "1.32.0";

/// Which size of MediaPipe's networks to run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Variant {
    /// The larger networks (MediaPipe's `model_complexity=1`, its default).
    #[default]
    Full,
    /// The smaller, faster networks (`model_complexity=0`).
    Lite,
}

impl Variant {
    pub fn name(self) -> &'static str {
        match self {
            Variant::Full => "full",
            Variant::Lite => "lite",
        }
    }
    pub fn palm_file(self) -> &'static str {
        match self {
            Variant::Full => "palm_detection_full.onnx",
            Variant::Lite => "palm_detection_lite.onnx",
        }
    }
    pub fn landmark_file(self) -> &'static str {
        match self {
            Variant::Full => "hand_landmark_full.onnx",
            Variant::Lite => "hand_landmark_lite.onnx",
        }
    }
}

/// Why the models cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(
        "the hand-landmark models are not installed in {dir} (no manifest.toml): {INSTALL_HINT}"
    )]
    NotInstalled { dir: PathBuf },
    #[error("{path}: unreadable manifest ({reason}): {INSTALL_HINT}")]
    Manifest { path: PathBuf, reason: String },
    #[error("{path} is missing: {INSTALL_HINT}")]
    Missing { path: PathBuf },
    #[error("{path} is {actual} bytes, the manifest says {expected} (truncated or replaced): {INSTALL_HINT}")]
    Size {
        path: PathBuf,
        expected: u64,
        actual: u64,
    },
    #[error(
        "{path} fails its checksum (sha256 {actual}, the manifest says {expected}): {INSTALL_HINT}"
    )]
    Checksum {
        path: PathBuf,
        expected: String,
        actual: String,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("onnxruntime {path}: {reason}: {INSTALL_HINT}")]
    Runtime { path: PathBuf, reason: String },
    #[error("onnxruntime: {0}")]
    Ort(String),
}

/// One installed file, as the manifest lists it.
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
pub struct FileEntry {
    pub name: String,
    pub bytes: u64,
    pub sha256: String,
    /// How it was made ("converted", "extracted"), for `mimic models`.
    #[serde(default)]
    pub origin: String,
    /// The wheel it came from and its path in there.
    #[serde(default)]
    pub wheel: String,
    #[serde(default)]
    pub path_in_wheel: String,
}

impl FileEntry {
    /// One line saying where the file came from.
    pub fn provenance(&self) -> String {
        match (self.wheel.is_empty(), self.path_in_wheel.is_empty()) {
            (false, false) => format!("{} from {}:{}", self.origin, self.wheel, self.path_in_wheel),
            (false, true) => format!("{} from {}", self.origin, self.wheel),
            _ => self.origin.clone(),
        }
    }
}

#[derive(Debug, serde::Deserialize)]
struct ManifestFile {
    #[serde(default)]
    file: Vec<FileEntry>,
}

/// An installation directory and its manifest.
#[derive(Clone, Debug)]
pub struct Install {
    pub dir: PathBuf,
    pub files: Vec<FileEntry>,
}

/// The models directory: `$MIMIC_MODELS_DIR`, else
/// `$XDG_DATA_HOME/mimic/models`, else `~/.local/share/mimic/models`.
pub fn models_dir() -> PathBuf {
    if let Some(d) = std::env::var_os("MIMIC_MODELS_DIR").filter(|d| !d.is_empty()) {
        return PathBuf::from(d);
    }
    let data = std::env::var_os("XDG_DATA_HOME")
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".local/share")))
        .unwrap_or_else(|| PathBuf::from(".local/share"));
    data.join("mimic").join("models")
}

/// The largest manifest read (it lists a handful of files).
const MAX_MANIFEST_BYTES: u64 = 64 * 1024;

impl Install {
    /// Reads the manifest of `dir`.
    pub fn open(dir: &Path) -> Result<Self, ModelError> {
        let path = dir.join("manifest.toml");
        let meta = match std::fs::metadata(&path) {
            Ok(m) => m,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(ModelError::NotInstalled {
                    dir: dir.to_path_buf(),
                })
            }
            Err(source) => return Err(ModelError::Io { path, source }),
        };
        let bad = |reason: String| ModelError::Manifest {
            path: path.clone(),
            reason,
        };
        if !meta.is_file() || meta.len() > MAX_MANIFEST_BYTES {
            return Err(bad("not a small regular file".into()));
        }
        let text =
            crate::files::read_text(&path, MAX_MANIFEST_BYTES).map_err(|e| bad(e.to_string()))?;
        let m: ManifestFile = toml::from_str(&text).map_err(|e| bad(e.message().to_string()))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            files: m.file,
        })
    }

    /// The installation in [`models_dir`].
    pub fn locate() -> Result<Self, ModelError> {
        Self::open(&models_dir())
    }

    /// Whether a usable installation seems present (a manifest exists); the
    /// files are checked when they are loaded.
    pub fn present() -> bool {
        models_dir().join("manifest.toml").is_file()
    }

    pub fn entry(&self, name: &str) -> Option<&FileEntry> {
        self.files.iter().find(|f| f.name == name)
    }

    /// The path of `name`, checked against its manifest entry (size and
    /// SHA-256).
    pub fn verified(&self, name: &str) -> Result<PathBuf, ModelError> {
        let path = self.dir.join(name);
        let entry = self.entry(name).ok_or_else(|| ModelError::Manifest {
            path: self.dir.join("manifest.toml"),
            reason: format!("it does not list {name}"),
        })?;
        verify(&path, entry)?;
        Ok(path)
    }
}

/// Checks, before anything runs, that the networks of `variant` and the
/// onnxruntime library are installed and intact.
pub fn check(variant: Variant) -> Result<Install, ModelError> {
    let install = Install::locate()?;
    for name in [variant.palm_file(), variant.landmark_file(), ORT_LIBRARY] {
        install.verified(name)?;
    }
    Ok(install)
}

/// What identifies one checked file: path, expected sha256, and the size and
/// modification time it had when it was checked.
type Checked = (PathBuf, String, u64, Option<std::time::SystemTime>);

/// Files this process has already checked: a run checks its models before it
/// starts and again where the detector is built; a file changed since
/// (size or mtime) is checked again.
static VERIFIED: std::sync::Mutex<Vec<Checked>> = std::sync::Mutex::new(Vec::new());

/// Checks one file against its manifest entry (once per process while the
/// file is unchanged).
pub fn verify(path: &Path, entry: &FileEntry) -> Result<(), ModelError> {
    let meta = std::fs::metadata(path).ok();
    let key = (
        path.to_path_buf(),
        entry.sha256.to_ascii_lowercase(),
        meta.as_ref().map(|m| m.len()).unwrap_or(u64::MAX),
        meta.and_then(|m| m.modified().ok()),
    );
    let known = |v: &Vec<Checked>| key.3.is_some() && v.contains(&key);
    if VERIFIED.lock().map(|v| known(&v)).unwrap_or(false) {
        return Ok(());
    }
    verify_now(path, entry)?;
    if let Ok(mut v) = VERIFIED.lock() {
        v.push(key);
    }
    Ok(())
}

/// Checks one file against its manifest entry, whatever was checked before.
pub fn verify_now(path: &Path, entry: &FileEntry) -> Result<(), ModelError> {
    let meta = match std::fs::metadata(path) {
        Ok(m) => m,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(ModelError::Missing {
                path: path.to_path_buf(),
            })
        }
        Err(source) => {
            return Err(ModelError::Io {
                path: path.to_path_buf(),
                source,
            })
        }
    };
    if meta.len() != entry.bytes {
        return Err(ModelError::Size {
            path: path.to_path_buf(),
            expected: entry.bytes,
            actual: meta.len(),
        });
    }
    let actual = sha256_file(path)?;
    if !actual.eq_ignore_ascii_case(&entry.sha256) {
        return Err(ModelError::Checksum {
            path: path.to_path_buf(),
            expected: entry.sha256.clone(),
            actual,
        });
    }
    Ok(())
}

/// SHA-256 of a file, lower-case hex.
pub fn sha256_file(path: &Path) -> Result<String, ModelError> {
    use std::io::Read;
    let io = |source| ModelError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut f = std::fs::File::open(path).map_err(io)?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    loop {
        let n = f.read(&mut buf).map_err(io)?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
    }
    Ok(h.finalize().iter().map(|b| format!("{b:02x}")).collect())
}

static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();

/// The process's onnxruntime environment, loading the installed library on
/// first use. The library is checked against the manifest first: loading a
/// truncated or foreign `.so` would fail inside the dynamic loader or, worse,
/// in the middle of a run.
pub fn environment(install: &Install) -> Result<ort::environment::Environment, ModelError> {
    let lib = install.verified(ORT_LIBRARY)?;
    let env = ENVIRONMENT.get_or_init(|| {
        let builder = ort::init_from(&lib).map_err(|e| e.to_string())?;
        builder
            .with_name("mimic")
            .with_telemetry(false)
            .build()
            .map_err(|e| e.to_string())
    });
    match env {
        Ok(e) => Ok(e.clone()),
        Err(reason) => Err(ModelError::Runtime {
            path: lib,
            reason: reason.clone(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn install_with(dir: &Path, content: &[u8]) -> Install {
        std::fs::write(dir.join("m.onnx"), content).unwrap();
        let sha: String = Sha256::digest(content)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        std::fs::write(
            dir.join("manifest.toml"),
            format!(
                "[[file]]\nname = \"m.onnx\"\nbytes = {}\nsha256 = \"{sha}\"\norigin = \"test\"\n",
                content.len()
            ),
        )
        .unwrap();
        Install::open(dir).unwrap()
    }

    #[test]
    fn intact_files_pass_and_damaged_ones_say_how_to_fix_it() {
        let d = tempfile::tempdir().unwrap();
        let inst = install_with(d.path(), b"model bytes");
        assert_eq!(inst.verified("m.onnx").unwrap(), d.path().join("m.onnx"));

        std::fs::write(d.path().join("m.onnx"), b"model").unwrap();
        let e = inst.verified("m.onnx").unwrap_err().to_string();
        assert!(e.contains("truncated") && e.contains("setup.sh"), "{e}");

        std::fs::write(d.path().join("m.onnx"), b"MODEL bytes").unwrap();
        let e = inst.verified("m.onnx").unwrap_err().to_string();
        assert!(
            e.contains("fails its checksum") && e.contains("setup.sh"),
            "{e}"
        );

        std::fs::remove_file(d.path().join("m.onnx")).unwrap();
        let e = inst.verified("m.onnx").unwrap_err().to_string();
        assert!(e.contains("is missing"), "{e}");

        let e = inst.verified("other.onnx").unwrap_err().to_string();
        assert!(e.contains("does not list other.onnx"), "{e}");
    }

    #[test]
    fn no_manifest_is_not_installed_and_a_bad_one_is_named() {
        let d = tempfile::tempdir().unwrap();
        let e = Install::open(d.path()).unwrap_err();
        assert!(matches!(e, ModelError::NotInstalled { .. }), "{e}");
        std::fs::write(d.path().join("manifest.toml"), "[[file]]\nname = 3\n").unwrap();
        let e = Install::open(d.path()).unwrap_err().to_string();
        assert!(e.contains("unreadable manifest"), "{e}");
    }
}
