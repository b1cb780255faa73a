//! Each stage kind's configuration: serde structs that reject unknown
//! fields, with defaults, and [`StageConfig::validate`], which checks every
//! value against its range when the pipeline is read.

use std::path::PathBuf;

use serde::{Deserialize, Deserializer};

use crate::stages::outlier::Statistic;

/// A node's typed configuration.
#[derive(Clone, Debug, PartialEq)]
pub enum StageConfig {
    Camera(CameraConfig),
    File(FileConfig),
    Synthetic(SyntheticConfig),
    Detect(DetectConfig),
    OutlierOnline(OutlierConfig),
    SplineOnline(SplineConfig),
    WorkspaceMap(MapConfig),
    Ik(IkConfig),
    Commands(CommandsConfig),
    BatchPlan(BatchPlanConfig),
    View(ViewConfig),
    Record(RecordConfig),
}

impl StageConfig {
    /// The kind this is the configuration of.
    pub fn kind(&self) -> super::StageKind {
        use super::StageKind as K;
        match self {
            StageConfig::Camera(_) => K::Camera,
            StageConfig::File(_) => K::File,
            StageConfig::Synthetic(_) => K::Synthetic,
            StageConfig::Detect(_) => K::Detect,
            StageConfig::OutlierOnline(_) => K::OutlierOnline,
            StageConfig::SplineOnline(_) => K::SplineOnline,
            StageConfig::WorkspaceMap(_) => K::WorkspaceMap,
            StageConfig::Ik(_) => K::Ik,
            StageConfig::Commands(_) => K::Commands,
            StageConfig::BatchPlan(_) => K::BatchPlan,
            StageConfig::View(_) => K::View,
            StageConfig::Record(_) => K::Record,
        }
    }
}

/// Checks that `value` of setting `key` lies in `lo..=hi` (finite).
fn within<T: PartialOrd + std::fmt::Debug + Copy>(
    key: &str,
    value: T,
    lo: T,
    hi: T,
) -> Result<(), String> {
    // `!(a <= b)` rather than `a > b`: NaN is outside every range.
    #[allow(clippy::neg_cmp_op_on_partial_ord)]
    if !(lo <= value && value <= hi) {
        return Err(format!(
            "{key} = {value:?} is outside its range {lo:?}..={hi:?}"
        ));
    }
    Ok(())
}

fn one_of(key: &str, value: &str, allowed: &[&str]) -> Result<(), String> {
    if allowed.contains(&value) {
        Ok(())
    } else {
        Err(format!(
            "{key} = {value:?} is not one of {}",
            allowed.join(", ")
        ))
    }
}

/// The longest a run may be asked to last, seconds (a day).
const MAX_SECONDS: f64 = 86_400.0;

impl StageConfig {
    /// Checks every numeric setting against its documented range (and every
    /// name against its choices), so a bad value is refused when the
    /// pipeline is loaded, naming the key, the value and the range, instead
    /// of failing — or allocating terabytes — when the stage runs.
    pub fn validate(&self) -> Result<(), String> {
        match self {
            StageConfig::Camera(c) => {
                within("width", c.width, 16, 7680)?;
                within("height", c.height, 16, 4320)?;
                within("fps", c.fps, 1, 1000)?;
                within("seconds", c.seconds, 0.0, MAX_SECONDS)?;
                one_of("format", &c.format, &["auto", "yuyv", "mjpeg"])
            }
            StageConfig::File(c) => {
                for (k, v) in [("from_s", c.from_s), ("to_s", c.to_s)] {
                    if let Some(v) = v {
                        within(k, v, -1e7, 1e7)?;
                    }
                }
                if let Some(f) = c.fps {
                    within("fps", f, 0.01, 1000.0)?;
                }
                Ok(())
            }
            StageConfig::Synthetic(c) => {
                within("seconds", c.seconds, 0.01, MAX_SECONDS)?;
                within("fps", c.fps, 1.0, 1000.0)?;
                within("width", c.width, 64, 7680)?;
                within("height", c.height, 64, 4320)?;
                one_of("motion", &c.motion, &["wave", "circle", "figure8"])
            }
            StageConfig::Detect(c) => {
                within("work_size", c.work_size, 32, 4096)?;
                within("threads", c.threads, 1, 64)?;
                within("extra_delay_ms", c.extra_delay_ms, 0.0, 10_000.0)
            }
            StageConfig::OutlierOnline(c) => {
                within("k", c.k, 0.1, 100.0)?;
                within("window", c.window, 2, 100_000)
            }
            StageConfig::SplineOnline(c) => {
                within("window", c.window, 3, 10_000)?;
                within("lag", c.lag, 0, c.window.saturating_sub(1))?;
                within("lambda", c.lambda, 1e-12, 1e6)?;
                within("lead_s", c.lead_s, 0.0, 1.0)
            }
            StageConfig::WorkspaceMap(_) => Ok(()),
            StageConfig::Ik(c) => match c.max_joint_speed_deg_s {
                Some(v) => within("max_joint_speed_deg_s", v, 1.0, 100_000.0),
                None => Ok(()),
            },
            StageConfig::Commands(c) => within("baud", c.baud, 300, 4_000_000),
            StageConfig::BatchPlan(c) => {
                within("k", c.k, 0.1, 100.0)?;
                match c.lambda {
                    Some(l) => within("lambda", l, 1e-12, 1e12),
                    None => Ok(()),
                }
            }
            StageConfig::View(c) => {
                if c.addr.parse::<std::net::SocketAddr>().is_err() {
                    return Err(format!(
                        "addr = {:?} is not an address and port like 127.0.0.1:8080",
                        c.addr
                    ));
                }
                within("quality", c.quality, 10, 100)?;
                within("max_fps", c.max_fps, 1.0, 120.0)?;
                within("max_width", c.max_width, 64, 7680)?;
                within("window_s", c.window_s, 1.0, 600.0)
            }
            StageConfig::Record(c) => {
                within("seconds", c.seconds, 0.01, MAX_SECONDS)?;
                within("countdown_s", c.countdown_s, 0.0, 3600.0)?;
                if c.fps != 0.0 {
                    within("fps", c.fps, 0.01, 1000.0)?;
                }
                Ok(())
            }
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub device: String,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
    /// "auto", "yuyv" or "mjpeg".
    pub format: String,
    /// Stop after this many seconds (0 = run until stopped).
    pub seconds: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            device: "/dev/video0".into(),
            width: 640,
            height: 480,
            fps: 30,
            format: "auto".into(),
            seconds: 0.0,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct FileConfig {
    #[serde(deserialize_with = "path_or_none")]
    pub path: Option<PathBuf>,
    /// Play at the clip's frame rate (as if it were the camera) or as fast as possible.
    pub realtime: bool,
    pub from_s: Option<f64>,
    pub to_s: Option<f64>,
    /// Release frames at this rate instead of the clip's own (with `realtime`).
    pub fps: Option<f64>,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SyntheticConfig {
    pub motion: String,
    pub seconds: f64,
    pub fps: f64,
    pub width: i32,
    pub height: i32,
    pub seed: u64,
    pub realtime: bool,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self {
            motion: "wave".into(),
            seconds: 10.0,
            fps: 30.0,
            width: 640,
            height: 480,
            seed: 1,
            realtime: true,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DetectConfig {
    pub work_size: i32,
    #[serde(deserialize_with = "path_or_none")]
    pub cascade: Option<PathBuf>,
    /// "landmarks", "skin" or "cascade"; absent: landmarks when installed, else skin.
    pub detector: Option<crate::stages::detect::Detector>,
    /// Size of the landmark networks: "full" or "lite".
    pub model: crate::stages::detect::landmarks::Variant,
    /// onnxruntime threads per landmark network.
    pub threads: usize,
    /// Extra time per frame, for tests of a slow stage (ms).
    pub extra_delay_ms: f64,
}

impl Default for DetectConfig {
    fn default() -> Self {
        Self {
            work_size: 320,
            cascade: None,
            detector: None,
            model: crate::stages::detect::landmarks::Variant::Full,
            threads: 1,
            extra_delay_ms: 0.0,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct OutlierConfig {
    pub k: f64,
    pub statistic: Statistic,
    pub window: usize,
}

impl Default for OutlierConfig {
    fn default() -> Self {
        Self {
            // The window's statistic is local: in a slow stretch its σ is small
            // and the fast stretch after it looks like outliers. k = 3 over 30
            // links rejects what the batch rule (k = 2 over the whole clip)
            // rejects, measured on the synthetic clips.
            k: 3.0,
            statistic: Statistic::MeanStd,
            window: 30,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct SplineConfig {
    pub window: usize,
    pub lag: usize,
    pub lambda: f64,
    /// Forecast past the newest frame, seconds.
    pub lead_s: f64,
}

impl Default for SplineConfig {
    fn default() -> Self {
        let d = crate::stages::smooth::fixed_lag::SmootherConfig::default();
        Self {
            window: d.window,
            lag: d.lag,
            lambda: d.lambda,
            lead_s: d.lead_s,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct MapConfig {
    /// Arm file; the built-in default when absent.
    pub arm: Option<String>,
}

#[derive(Clone, Debug, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    pub arm: Option<String>,
    /// A cap on every joint's speed below the arm file's `max_speed_deg_s`
    /// (deg/s); absent: the arm file's limits alone (speed and acceleration
    /// per joint).
    pub max_joint_speed_deg_s: Option<f64>,
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct CommandsConfig {
    /// Serial port of the arm; none: a dry run.
    #[serde(deserialize_with = "text_or_none")]
    pub port: Option<String>,
    pub baud: u32,
    pub arm: Option<String>,
    /// Directory for `trajectory.csv` (and `latency.csv`); none: not written.
    #[serde(deserialize_with = "path_or_none")]
    pub out: Option<PathBuf>,
    /// Record end-to-end latency in a histogram (bench sinks).
    pub latency: bool,
    /// Replace `out` even if mimic did not write it.
    pub force: bool,
}

impl Default for CommandsConfig {
    fn default() -> Self {
        Self {
            port: None,
            baud: 115_200,
            arm: None,
            out: None,
            latency: true,
            force: false,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BatchPlanConfig {
    /// The output directory (required).
    #[serde(deserialize_with = "path_or_none")]
    pub out: Option<PathBuf>,
    pub arm: Option<String>,
    pub outliers: Statistic,
    pub k: f64,
    pub lambda: Option<f64>,
    /// Also write overlay.mp4 (re-reads `video`).
    pub render: bool,
    /// The video, for the overlay and the summary (normally the file source's path).
    #[serde(deserialize_with = "path_or_none")]
    pub video: Option<PathBuf>,
    /// Replace `out` even if mimic did not write it.
    pub force: bool,
    /// Files moved into the output with the results (the demo's clip and truth).
    pub adopt: Vec<PathBuf>,
    /// A synthetic clip's ground truth (`mimic synth`'s `.truth.csv`), drawn
    /// in `detections.png`.
    #[serde(deserialize_with = "path_or_none")]
    pub truth: Option<PathBuf>,
}

impl Default for BatchPlanConfig {
    fn default() -> Self {
        Self {
            out: None,
            arm: None,
            outliers: Statistic::MeanStd,
            k: 2.0,
            lambda: None,
            render: false,
            video: None,
            force: false,
            adopt: Vec::new(),
            truth: None,
        }
    }
}

/// The live view (`mimic mirror --view`): a web page with the camera
/// image and overlay, the arm and the readouts.
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct ViewConfig {
    /// Address and port to serve the page on; anything but loopback is
    /// reachable from the network (a warning says so).
    pub addr: String,
    /// JPEG quality, 10..=100.
    pub quality: i32,
    /// The most frames per second encoded for the page.
    pub max_fps: f64,
    /// Frames wider than this are scaled down before encoding, pixels.
    pub max_width: i32,
    /// Arm file, for the arm drawing and its workspace.
    pub arm: Option<String>,
    /// Seconds of e2e latency the p50/p99 readouts and the plot cover.
    pub window_s: f64,
    /// Stamp each frame's `seq` into its top-left corner as 16 black/white
    /// blocks, so a page can tell which frame it shows (latency
    /// measurements of the page itself).
    pub stamp: bool,
}

impl Default for ViewConfig {
    fn default() -> Self {
        Self {
            addr: "127.0.0.1:8080".into(),
            quality: 75,
            max_fps: 30.0,
            max_width: 960,
            arm: None,
            window_s: 5.0,
            stamp: false,
        }
    }
}

/// A recording (`mimic record`, as a pipeline: `record --view`).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// The video file to write (written under a temporary name, renamed when
    /// complete); required.
    #[serde(deserialize_with = "path_or_none")]
    pub out: Option<PathBuf>,
    /// Seconds to record, at the source's rate.
    pub seconds: f64,
    /// Seconds of frames passed on (to a view) but not written before recording starts.
    pub countdown_s: f64,
    /// The rate to write at; 0: the frame source's (a camera: the rate asked of it).
    pub fps: f64,
}

impl Default for RecordConfig {
    fn default() -> Self {
        Self {
            out: None,
            seconds: 10.0,
            countdown_s: 0.0,
            fps: 0.0,
        }
    }
}

/// A path setting: absent or `""` (what older pipeline files wrote for
/// "unset") is `None`.
fn path_or_none<'de, D: Deserializer<'de>>(d: D) -> Result<Option<PathBuf>, D::Error> {
    Ok(text_or_none(d)?.map(PathBuf::from))
}

/// A text setting: absent or `""` is `None`.
fn text_or_none<'de, D: Deserializer<'de>>(d: D) -> Result<Option<String>, D::Error> {
    Ok(Option::<String>::deserialize(d)?.filter(|s| !s.is_empty()))
}
