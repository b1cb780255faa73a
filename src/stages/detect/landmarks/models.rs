//! Where the hand models and onnxruntime are installed, and whether they are
//! intact.
//!
//! `setup.sh` (through `tools/models/install.sh`) converts MediaPipe's
//! palm-detection and hand-landmark networks to ONNX and installs them with
//! onnxruntime's shared library (the build with OpenVINO's execution
//! provider, and OpenVINO's CPU plugin) into one directory, with a `manifest.toml`
//! that lists every file's size and SHA-256. mimic never downloads anything:
//! it looks in that directory, checks every file it will use against the
//! manifest (a truncated copy or a half-finished install is caught here, not
//! as a crash inside onnxruntime) and loads the library once per process.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use sha2::{Digest, Sha256};

use super::net::Backend;

/// The command that installs the models.
pub const INSTALL_HINT: &str = "run ./setup.sh (or tools/models/install.sh) to install them";

/// The onnxruntime library the models are installed with.
pub const ORT_LIBRARY: &str = "libonnxruntime.so.1.24.1";
/// Its version, as the library reports it.
pub const ORT_VERSION: &str = "1.24.1";
/// What [`Backend::Openvino`] loads besides [`ORT_LIBRARY`]: onnxruntime's
/// OpenVINO execution provider, OpenVINO, its ONNX reader and CPU plugin, and
/// the threading library they use. onnxruntime finds them beside itself.
/// (Where OpenCV has already brought in a `libtbb.so.12`, as Debian's does,
/// the dynamic loader gives OpenVINO that one: the same oneTBB ABI.)
pub const OPENVINO_LIBRARIES: [&str; 6] = [
    "libonnxruntime_providers_shared.so",
    OPENVINO_PROVIDER,
    "libopenvino.so.2541",
    "libopenvino_onnx_frontend.so.2541",
    "libopenvino_intel_cpu_plugin.so",
    "libtbb.so.12",
];

/// onnxruntime's OpenVINO execution provider, the library through which it
/// runs OpenVINO.
pub const OPENVINO_PROVIDER: &str = "libonnxruntime_providers_openvino.so";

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
    #[error("{path} does not list {name} (it was written by another version of the installer): {INSTALL_HINT}")]
    NotListed { path: PathBuf, name: String },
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
    #[error("OpenVINO is not installed in {dir} (an install from before it was added): {INSTALL_HINT}, or run the networks with --backend cpu")]
    NoOpenVino { dir: PathBuf },
    #[error("{path}, onnxruntime's OpenVINO execution provider, does not load ({reason}): {INSTALL_HINT}, or run the networks with --backend cpu")]
    Provider { path: PathBuf, reason: String },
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
        let entry = self.entry(name).ok_or_else(|| ModelError::NotListed {
            path: self.dir.join("manifest.toml"),
            name: name.to_string(),
        })?;
        verify(&path, entry)?;
        Ok(path)
    }
}

impl Install {
    /// The backend for a run that names none: OpenVINO where this
    /// installation has it (an older one may not), else onnxruntime's own kernels.
    pub fn default_backend(&self) -> Backend {
        if OPENVINO_LIBRARIES.iter().all(|l| self.entry(l).is_some()) {
            Backend::Openvino
        } else {
            Backend::Cpu
        }
    }

    /// The backend `asked` for, or the default, after checking every file
    /// it and the networks of `variant` load.
    pub fn check(&self, variant: Variant, asked: Option<Backend>) -> Result<Backend, ModelError> {
        let backend = asked.unwrap_or_else(|| self.default_backend());
        // An install of another version lacks this onnxruntime too: that,
        // not OpenVINO, is what to report.
        if self.entry(ORT_LIBRARY).is_none() {
            return Err(ModelError::NotListed {
                path: self.dir.join("manifest.toml"),
                name: ORT_LIBRARY.to_string(),
            });
        }
        if backend == Backend::Openvino && self.default_backend() != Backend::Openvino {
            return Err(ModelError::NoOpenVino {
                dir: self.dir.clone(),
            });
        }
        for name in [variant.palm_file(), variant.landmark_file(), ORT_LIBRARY] {
            self.verified(name)?;
        }
        if backend == Backend::Openvino {
            for name in OPENVINO_LIBRARIES {
                self.verified(name)?;
            }
        }
        Ok(backend)
    }
}

/// Checks, before anything runs, that the networks of `variant` and what
/// runs them on `backend` (`None`: the default) are installed and intact.
pub fn check(variant: Variant, backend: Option<Backend>) -> Result<Install, ModelError> {
    let install = Install::locate()?;
    install.check(variant, backend)?;
    Ok(install)
}

/// What identifies one checked file: its path, the sha256 it was checked
/// against and its [`identity`] then.
type Checked = (PathBuf, String, String);

/// Files this process has already checked: a run checks its models before it
/// starts and again where the detector is built.
static VERIFIED: std::sync::Mutex<Vec<Checked>> = std::sync::Mutex::new(Vec::new());

/// A file's identity as the filesystem reports it: size, modification and
/// status-change times (ns), inode and device. Any write to a file, or a
/// rename over it, changes its status-change time, which no user tool sets
/// back; so a file whose identity is what it was at a full check still holds
/// the bytes that check hashed (git's index trusts the same fields).
fn identity(meta: &std::fs::Metadata) -> String {
    use std::os::unix::fs::MetadataExt;
    format!(
        "{}:{}.{:09}:{}.{:09}:{}:{}",
        meta.len(),
        meta.mtime(),
        meta.mtime_nsec(),
        meta.ctime(),
        meta.ctime_nsec(),
        meta.ino(),
        meta.dev()
    )
}

/// How long a file must have been left alone for a check of it to be kept.
/// The filesystem's clock ticks coarsely (a few ms), so a file rewritten in
/// the same tick as its check, to the same size, keeps its identity; one
/// whose last change is this much older cannot be in that tick (git treats
/// its "racily clean" index entries the same way).
const SETTLED_S: f64 = 2.0;

/// Whether the file was last changed more than `settle_s` seconds ago.
fn settled(meta: &std::fs::Metadata, settle_s: f64) -> bool {
    use std::os::unix::fs::MetadataExt;
    let changed = meta.ctime() as f64 + meta.ctime_nsec() as f64 * 1e-9;
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0);
    now - changed > settle_s
}

/// Where full checks are remembered across runs, so that a run does not hash
/// ~170 MB of networks and libraries each time it starts:
/// `$XDG_CACHE_HOME/mimic/verified` (else `~/.cache/mimic/verified`).
fn ledger_path() -> Option<PathBuf> {
    let cache = std::env::var_os("XDG_CACHE_HOME")
        .filter(|d| !d.is_empty())
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))?;
    Some(cache.join("mimic").join("verified"))
}

/// The most lines the ledger keeps (one per checked file).
const LEDGER_LINES: usize = 64;

/// The lines of the ledger `file`, `SHA256 IDENTITY PATH`.
fn ledger(file: &Path) -> Vec<(String, String, PathBuf)> {
    let Ok(text) = crate::files::read_text(file, 64 * 1024) else {
        return Vec::new();
    };
    text.lines()
        .filter_map(|l| {
            let mut f = l.splitn(3, ' ');
            Some((
                f.next()?.to_string(),
                f.next()?.to_string(),
                PathBuf::from(f.next()?),
            ))
        })
        .collect()
}

/// Adds one full check to the ledger `ledger_file` (best effort: a ledger
/// that cannot be written only means the next run hashes again).
fn remember(ledger_file: &Path, path: &Path, sha256: &str, id: &str) {
    let Some(text_path) = path.to_str().filter(|p| !p.contains('\n')) else {
        return;
    };
    let mut lines: Vec<String> = ledger(ledger_file)
        .into_iter()
        .filter(|(_, _, p)| p != path && p.exists())
        .filter_map(|(s, i, p)| Some(format!("{s} {i} {}", p.to_str()?)))
        .collect();
    lines.push(format!("{sha256} {id} {text_path}"));
    let skip = lines.len().saturating_sub(LEDGER_LINES);
    let text: String = lines[skip..].iter().map(|l| format!("{l}\n")).collect();
    let Some(dir) = ledger_file.parent() else {
        return;
    };
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let tmp = dir.join(format!(".verified.{}.{n}", std::process::id()));
    let written = std::fs::create_dir_all(dir)
        .and_then(|()| std::fs::write(&tmp, text))
        .and_then(|()| std::fs::rename(&tmp, ledger_file));
    if written.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
}

/// Checks one file against its manifest entry. A full check (size and
/// SHA-256) of a [`settled`] file is done once and kept, in this process and
/// in the ledger, for as long as the file's [`identity`] stays the same.
pub fn verify(path: &Path, entry: &FileEntry) -> Result<(), ModelError> {
    verify_in(path, entry, ledger_path().as_deref(), SETTLED_S)
}

/// [`verify`] with the ledger `ledger_file` (`None`: none) and the time a
/// file must have been left alone for its check to be kept.
fn verify_in(
    path: &Path,
    entry: &FileEntry,
    ledger_file: Option<&Path>,
    settle_s: f64,
) -> Result<(), ModelError> {
    let sha = entry.sha256.to_ascii_lowercase();
    // Keyed by the file itself: a directory of links to an install (as the
    // tests make) shares the install's lines instead of adding its own.
    let real = std::fs::canonicalize(path).unwrap_or_else(|_| path.to_path_buf());
    let path = real.as_path();
    let id = match std::fs::metadata(path) {
        Ok(m) if settled(&m, settle_s) => identity(&m),
        _ => return verify_now(path, entry),
    };
    let key = (path.to_path_buf(), sha, id);
    if VERIFIED.lock().map(|v| v.contains(&key)).unwrap_or(false) {
        return Ok(());
    }
    let remembered = ledger_file.is_some_and(|l| {
        ledger(l)
            .into_iter()
            .any(|(s, i, p)| s == key.1 && i == key.2 && p == key.0)
    });
    if !remembered {
        verify_now(path, entry)?;
        if let Some(l) = ledger_file {
            remember(l, path, &key.1, &key.2);
        }
    }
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

/// Why the dynamic loader last refused a library onnxruntime tried to load
/// (an execution provider): onnxruntime only logs it, and its error says no
/// more than "Failed to load provider".
static LOAD_FAILURE: std::sync::Mutex<Option<String>> = std::sync::Mutex::new(None);

/// The loader's reason in an onnxruntime log line "… Failed to load library
/// PATH with error: PATH: REASON", if the line is one.
fn load_failure(message: &str) -> Option<String> {
    let (_, tail) = message.split_once("Failed to load library ")?;
    let (path, why) = tail.split_once(" with error: ")?;
    let why = why
        .strip_prefix(path)
        .and_then(|w| w.strip_prefix(": "))
        .unwrap_or(why);
    Some(why.trim().to_string())
}

/// Forgets the loader's last refusal: called before a load, so that
/// [`ModelError::explained`] names this load's reason, never an earlier one's.
pub fn forget_load_failure() {
    if let Ok(mut l) = LOAD_FAILURE.lock() {
        l.take();
    }
}

impl ModelError {
    /// This error with its cause named where onnxruntime hid it: a session
    /// that failed for want of the OpenVINO provider becomes
    /// [`ModelError::Provider`], naming the library and the loader's reason.
    pub fn explained(self, install: &Install) -> Self {
        match self {
            ModelError::Ort(m) if m.contains("Failed to load provider") => {
                let reason = LOAD_FAILURE
                    .lock()
                    .ok()
                    .and_then(|mut l| l.take())
                    .unwrap_or(m);
                ModelError::Provider {
                    path: install.dir.join(OPENVINO_PROVIDER),
                    reason,
                }
            }
            e => e,
        }
    }
}

/// The process's onnxruntime environment, loading the installed library on
/// first use. The library is checked against the manifest first: loading a
/// truncated or foreign `.so` would fail inside the dynamic loader or, worse,
/// in the middle of a run.
pub fn environment(install: &Install) -> Result<ort::environment::Environment, ModelError> {
    let lib = install.verified(ORT_LIBRARY)?;
    let env = ENVIRONMENT.get_or_init(|| {
        let builder = ort::init_from(&lib).map_err(|e| e.to_string())?;
        // onnxruntime's own log goes to stderr unless given a logger; its
        // errors come back to mimic as results too, so its lines are detail
        // (`-vv`), not messages for the user.
        let logger: ort::logging::LoggerFunction =
            std::sync::Arc::new(|level, category, _id, location, message| {
                if let Some(why) = load_failure(message) {
                    if let Ok(mut l) = LOAD_FAILURE.lock() {
                        *l = Some(why);
                    }
                }
                tracing::debug!(target: "onnxruntime", level = ?level, category, location, message);
            });
        builder
            .with_name("mimic")
            .with_telemetry(false)
            .with_logger(logger)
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

    #[test]
    fn the_loaders_reason_is_read_from_onnxruntimes_log_line() {
        let line = "/onnxruntime/core/session/provider_bridge_ort.cc:1957 onnxruntime::Provider& \
            onnxruntime::ProviderLibrary::Get() [ONNXRuntimeError] : 1 : FAIL : Failed to load \
            library /m/libonnxruntime_providers_openvino.so with error: \
            /m/libonnxruntime_providers_openvino.so: invalid ELF header";
        assert_eq!(load_failure(line).as_deref(), Some("invalid ELF header"));
        let other = "Failed to load library /m/x.so with error: libfoo.so.1: cannot open shared object file";
        assert_eq!(
            load_failure(other).as_deref(),
            Some("libfoo.so.1: cannot open shared object file")
        );
        assert_eq!(
            load_failure("All nodes placed on [CPUExecutionProvider]"),
            None
        );
    }

    #[test]
    fn a_provider_failure_names_this_loads_reason_not_an_earlier_one() {
        let install = Install {
            dir: PathBuf::from("/m"),
            files: Vec::new(),
        };
        let failed = || ModelError::Ort("x: Failed to load provider".into());
        *LOAD_FAILURE.lock().unwrap() = Some("invalid ELF header".into());
        let named = failed().explained(&install);
        assert!(named.to_string().contains("invalid ELF header"), "{named}");
        // A refusal logged before a load that then fails otherwise...
        *LOAD_FAILURE.lock().unwrap() = Some("stale".into());
        forget_load_failure();
        let plain = failed().explained(&install);
        assert!(!plain.to_string().contains("stale"), "{plain}");
        assert!(
            plain.to_string().contains("Failed to load provider"),
            "{plain}"
        );
    }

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

    fn entry_for(path: &Path) -> FileEntry {
        let content = std::fs::read(path).unwrap();
        FileEntry {
            name: path.file_name().unwrap().to_string_lossy().into(),
            bytes: content.len() as u64,
            sha256: Sha256::digest(&content)
                .iter()
                .map(|b| format!("{b:02x}"))
                .collect(),
            origin: "test".into(),
            wheel: String::new(),
            path_in_wheel: String::new(),
        }
    }

    #[test]
    fn a_settled_check_is_kept_until_the_file_changes() {
        let d = tempfile::tempdir().unwrap();
        let (file, ledger_file) = (d.path().join("lib.so"), d.path().join("cache/verified"));
        std::fs::write(&file, b"library bytes").unwrap();
        let entry = entry_for(&file);

        // Changed just now: checked, but not kept (the clock's tick could hide a rewrite).
        verify_in(&file, &entry, Some(&ledger_file), 60.0).unwrap();
        assert!(ledger(&ledger_file).is_empty());

        // Settled: kept, with the identity it had.
        verify_in(&file, &entry, Some(&ledger_file), 0.0).unwrap();
        let kept = ledger(&ledger_file);
        assert_eq!(kept.len(), 1);
        assert_eq!(kept[0].0, entry.sha256);
        assert_eq!(kept[0].2, file);
        let id = identity(&std::fs::metadata(&file).unwrap());
        assert_eq!(kept[0].1, id);

        // Rewritten to the same size: a new identity, so hashed again and refused.
        std::thread::sleep(std::time::Duration::from_millis(20));
        std::fs::write(&file, b"LIBRARY bytes").unwrap();
        assert_ne!(identity(&std::fs::metadata(&file).unwrap()), id);
        let e = verify_in(&file, &entry, Some(&ledger_file), 0.0).unwrap_err();
        assert!(matches!(e, ModelError::Checksum { .. }), "{e}");
    }

    #[test]
    fn the_ledger_keeps_one_line_per_file_and_drops_files_that_are_gone() {
        let d = tempfile::tempdir().unwrap();
        let ledger_file = d.path().join("verified");
        let files: Vec<PathBuf> = (0..3).map(|i| d.path().join(format!("f{i}"))).collect();
        for f in &files {
            std::fs::write(f, f.to_string_lossy().as_bytes()).unwrap();
            let e = entry_for(f);
            verify_in(f, &e, Some(&ledger_file), 0.0).unwrap();
            verify_in(f, &e, Some(&ledger_file), 0.0).unwrap();
        }
        assert_eq!(ledger(&ledger_file).len(), 3);
        std::fs::remove_file(&files[0]).unwrap();
        std::thread::sleep(std::time::Duration::from_millis(20));
        std::fs::write(&files[1], b"other").unwrap();
        let e = entry_for(&files[1]);
        verify_in(&files[1], &e, Some(&ledger_file), 0.0).unwrap();
        let kept: Vec<PathBuf> = ledger(&ledger_file).into_iter().map(|l| l.2).collect();
        assert_eq!(kept, vec![files[2].clone(), files[1].clone()]);
    }

    #[test]
    fn openvino_is_the_default_only_where_it_is_installed() {
        let d = tempfile::tempdir().unwrap();
        let mut cpu_only = install_with(d.path(), b"model bytes");
        let e = cpu_only.check(Variant::Full, None).unwrap_err().to_string();
        assert!(e.contains(&format!("does not list {ORT_LIBRARY}")), "{e}");
        let mut ort = cpu_only.files[0].clone();
        ort.name = ORT_LIBRARY.into();
        cpu_only.files.push(ort);
        assert_eq!(cpu_only.default_backend(), Backend::Cpu);
        let e = cpu_only
            .check(Variant::Full, Some(Backend::Openvino))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("OpenVINO is not installed") && e.contains("--backend cpu"),
            "{e}"
        );
        let mut both = cpu_only.clone();
        let networks = [Variant::Full.palm_file(), Variant::Full.landmark_file()];
        for name in networks.into_iter().chain(OPENVINO_LIBRARIES) {
            let mut f = both.files[0].clone();
            f.name = name.into();
            both.files.push(f);
        }
        assert_eq!(both.default_backend(), Backend::Openvino);
        // Listed but absent: named, with the fix.
        let e = both.check(Variant::Full, None).unwrap_err().to_string();
        assert!(e.contains("is missing") && e.contains("setup.sh"), "{e}");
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
