//! The stage kinds a pipeline may use, their configuration and their ports.
//!
//! Each kind has at most one output and any number of input ports
//! ([`Port`]), each carrying one message type; the validator connects a
//! node's inputs to its ports by type, one connection per port (the `view`
//! sink reads frames, detections and commands at once). The configurations are plain
//! serde structs that reject unknown fields, so a typo in a pipeline file is
//! an error naming the field instead of a silently ignored setting.

use serde::Deserialize;

use crate::engine::config::{Node, Pipeline};
use crate::engine::runtime::RunOptions;
use crate::engine::stage::{Built, StageError};

pub use crate::msg::MessageType;

/// Every stage kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StageKind {
    /// A V4L2 camera (`/dev/video0`).
    Camera,
    /// A video file, paced at its frame rate or as fast as possible.
    File,
    /// The synthetic demonstration renderer, paced.
    Synthetic,
    /// Stage 2: hand detection.
    Detect,
    /// Stage 3 live: the sliding-window link-distance filter.
    OutlierOnline,
    /// Stage 4 live: the fixed-lag smoothing spline.
    SplineOnline,
    /// Stage 5 live: the fixed image → workspace map.
    WorkspaceMap,
    /// Stages 6–7: inverse kinematics, joint speed limit, servo pulses.
    Ik,
    /// Sink: commands to the serial arm or a dry run, with latency.
    Commands,
    /// Sink: stages 3–7 over the whole clip (the batch replay).
    BatchPlan,
    /// Sink: the live web page (camera with overlay, arm, readouts).
    View,
    /// Sink: writes the frames to a video (`mimic record`), after a
    /// countdown; says how it gets on on its `status` output.
    Record,
}

/// One input port of a stage kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Port {
    /// What the port is for, in error messages.
    pub name: &'static str,
    pub ty: MessageType,
    /// A node of this kind must connect it.
    pub required: bool,
}

const fn port(name: &'static str, ty: MessageType) -> Port {
    Port {
        name,
        ty,
        required: true,
    }
}

const FRAMES: [Port; 1] = [port("frames", MessageType::Frame)];
const DETECTIONS: [Port; 1] = [port("detections", MessageType::Detection)];
const POINTS: [Port; 1] = [port("points", MessageType::PathPoint)];
const TARGETS: [Port; 1] = [port("targets", MessageType::ArmPoint)];
const COMMANDS: [Port; 1] = [port("commands", MessageType::Command)];
const VIEW_PORTS: [Port; 5] = [
    port("frames", MessageType::Frame),
    Port {
        required: false,
        ..port("detections", MessageType::Detection)
    },
    Port {
        required: false,
        ..port("commands", MessageType::Command)
    },
    Port {
        required: false,
        ..port("record", MessageType::RecordStatus)
    },
    Port {
        required: false,
        ..port("acks", MessageType::Ack)
    },
];

const ALL: [StageKind; 12] = [
    StageKind::Camera,
    StageKind::File,
    StageKind::Synthetic,
    StageKind::Detect,
    StageKind::OutlierOnline,
    StageKind::SplineOnline,
    StageKind::WorkspaceMap,
    StageKind::Ik,
    StageKind::Commands,
    StageKind::BatchPlan,
    StageKind::View,
    StageKind::Record,
];

impl std::str::FromStr for StageKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        ALL.iter().copied().find(|k| k.name() == s).ok_or_else(|| {
            let names: Vec<&str> = ALL.iter().map(|k| k.name()).collect();
            format!("unknown stage {s:?} (stages: {})", names.join(", "))
        })
    }
}

impl StageKind {
    pub fn name(self) -> &'static str {
        match self {
            StageKind::Camera => "camera",
            StageKind::File => "file",
            StageKind::Synthetic => "synthetic",
            StageKind::Detect => "detect",
            StageKind::OutlierOnline => "outlier_online",
            StageKind::SplineOnline => "spline_online",
            StageKind::WorkspaceMap => "workspace_map",
            StageKind::Ik => "ik",
            StageKind::Commands => "commands",
            StageKind::BatchPlan => "batch_plan",
            StageKind::View => "view",
            StageKind::Record => "record",
        }
    }

    /// The input ports (none for a source).
    pub fn inputs(self) -> &'static [Port] {
        match self {
            StageKind::Camera | StageKind::File | StageKind::Synthetic => &[],
            StageKind::Detect | StageKind::Record => &FRAMES,
            StageKind::OutlierOnline | StageKind::SplineOnline | StageKind::BatchPlan => {
                &DETECTIONS
            }
            StageKind::WorkspaceMap => &POINTS,
            StageKind::Ik => &TARGETS,
            StageKind::Commands => &COMMANDS,
            StageKind::View => &VIEW_PORTS,
        }
    }

    /// The message type written, or `None` for a sink.
    pub fn output(self) -> Option<MessageType> {
        match self {
            StageKind::Camera | StageKind::File | StageKind::Synthetic => Some(MessageType::Frame),
            StageKind::Detect | StageKind::OutlierOnline => Some(MessageType::Detection),
            StageKind::SplineOnline => Some(MessageType::PathPoint),
            StageKind::WorkspaceMap => Some(MessageType::ArmPoint),
            StageKind::Ik => Some(MessageType::Command),
            StageKind::Record => Some(MessageType::RecordStatus),
            StageKind::Commands => Some(MessageType::Ack),
            StageKind::BatchPlan | StageKind::View => None,
        }
    }

    /// Name of the output port (`node.<name>` in inputs).
    pub fn output_name(self) -> &'static str {
        match self.output() {
            Some(MessageType::Frame) => "frames",
            Some(MessageType::Detection) => "detections",
            Some(MessageType::PathPoint) => "points",
            Some(MessageType::ArmPoint) => "targets",
            Some(MessageType::Command) => "commands",
            Some(MessageType::RecordStatus) => "status",
            Some(MessageType::Ack) => "acks",
            None => "",
        }
    }

    pub fn is_source(self) -> bool {
        self.inputs().is_empty()
    }

    /// Whether a run's result comes from this sink (the command sink's
    /// latency and trajectory, the batch plan): the run is over when it is.
    /// A view is a sink that only watches.
    pub fn ends_run(self) -> bool {
        matches!(
            self,
            StageKind::Commands | StageKind::BatchPlan | StageKind::Record
        )
    }

    /// Whether this stage's settings name an arm file (`arm = …`): the map,
    /// the IK and the sinks. A pipeline gives them one arm (`[arm] file`).
    pub fn takes_arm(self) -> bool {
        matches!(
            self,
            StageKind::WorkspaceMap
                | StageKind::Ik
                | StageKind::Commands
                | StageKind::BatchPlan
                | StageKind::View
        )
    }

    /// Parses a node's `[node.config]` table into this kind's configuration.
    pub fn parse_config(self, table: toml::Table) -> Result<StageConfig, String> {
        let c = self.parse_unchecked(table)?;
        c.validate()?;
        Ok(c)
    }

    fn parse_unchecked(self, table: toml::Table) -> Result<StageConfig, String> {
        let v = toml::Value::Table(table);
        let e = |e: toml::de::Error| e.to_string();
        Ok(match self {
            StageKind::Camera => StageConfig::Camera(v.try_into().map_err(e)?),
            StageKind::File => StageConfig::File(v.try_into().map_err(e)?),
            StageKind::Synthetic => StageConfig::Synthetic(v.try_into().map_err(e)?),
            StageKind::Detect => StageConfig::Detect(v.try_into().map_err(e)?),
            StageKind::OutlierOnline => StageConfig::OutlierOnline(v.try_into().map_err(e)?),
            StageKind::SplineOnline => StageConfig::SplineOnline(v.try_into().map_err(e)?),
            StageKind::WorkspaceMap => StageConfig::WorkspaceMap(v.try_into().map_err(e)?),
            StageKind::Ik => StageConfig::Ik(v.try_into().map_err(e)?),
            StageKind::Commands => StageConfig::Commands(v.try_into().map_err(e)?),
            StageKind::BatchPlan => StageConfig::BatchPlan(v.try_into().map_err(e)?),
            StageKind::View => StageConfig::View(v.try_into().map_err(e)?),
            StageKind::Record => StageConfig::Record(v.try_into().map_err(e)?),
        })
    }
}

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
    /// The arm file this stage uses (`None`: the built-in default, or a
    /// stage without an arm).
    pub fn arm(&self) -> Option<&str> {
        match self {
            StageConfig::WorkspaceMap(c) => c.arm.as_deref(),
            StageConfig::Ik(c) => c.arm.as_deref(),
            StageConfig::Commands(c) => c.arm.as_deref(),
            StageConfig::BatchPlan(c) => c.arm.as_deref(),
            StageConfig::View(c) => c.arm.as_deref(),
            _ => None,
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
                within("window", c.window, 2, 100_000)?;
                one_of("statistic", &c.statistic, &["mean_std", "median_mad"])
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
                if let Some(l) = c.lambda {
                    within("lambda", l, 1e-12, 1e12)?;
                }
                one_of("outliers", &c.outliers, &["mean_std", "median_mad"])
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
    pub path: String,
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
    pub cascade: Option<String>,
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
    /// "mean_std" or "median_mad".
    pub statistic: String,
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
            statistic: "mean_std".into(),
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
    /// Serial port of the arm; empty = dry run.
    pub port: String,
    pub baud: u32,
    pub arm: Option<String>,
    /// Directory for `trajectory.csv` (and `latency.csv`); empty = none.
    pub out: String,
    /// Record end-to-end latency in a histogram (bench sinks).
    pub latency: bool,
    /// Replace `out` even if mimic did not write it.
    pub force: bool,
}

impl Default for CommandsConfig {
    fn default() -> Self {
        Self {
            port: String::new(),
            baud: 115_200,
            arm: None,
            out: String::new(),
            latency: true,
            force: false,
        }
    }
}

#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct BatchPlanConfig {
    pub out: String,
    pub arm: Option<String>,
    /// "mean_std" or "median_mad".
    pub outliers: String,
    pub k: f64,
    pub lambda: Option<f64>,
    /// Also write overlay.mp4 (re-reads `video`).
    pub render: bool,
    /// The video, for the overlay and the summary (normally the file source's path).
    pub video: String,
    /// Replace `out` even if mimic did not write it.
    pub force: bool,
    /// Files moved into the output with the results (the demo's clip and truth).
    pub adopt: Vec<String>,
    /// A synthetic clip's ground truth (`mimic synth`'s `.truth.csv`), drawn
    /// in `detections.png`; empty: none.
    pub truth: String,
}

impl Default for BatchPlanConfig {
    fn default() -> Self {
        Self {
            out: String::new(),
            arm: None,
            outliers: "mean_std".into(),
            k: 2.0,
            lambda: None,
            render: false,
            video: String::new(),
            force: false,
            adopt: Vec::new(),
            truth: String::new(),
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

/// Builds the stage of `node` from its typed configuration: the one place
/// that knows which type serves which kind.
pub fn build(p: &Pipeline, node: &Node, opts: &RunOptions) -> Result<Built, StageError> {
    use crate::stages::{command, detect, ik, outlier, smooth, source, workspace};
    Ok(match &node.config {
        StageConfig::Camera(_) | StageConfig::File(_) | StageConfig::Synthetic(_) => {
            Built::source(source::node::SourceNode::new(&node.config)?)
        }
        StageConfig::Detect(c) => Built::stage(detect::node::DetectNode::new(c)?),
        StageConfig::OutlierOnline(c) => Built::stage(outlier::node::OutlierNode::new(c)?),
        StageConfig::SplineOnline(c) => Built::stage(smooth::node::SplineNode::new(c)?),
        StageConfig::WorkspaceMap(c) => Built::stage(workspace::node::MapNode::new(c)?),
        StageConfig::Ik(c) => Built::stage(ik::node::IkNode::new(c)?),
        StageConfig::Commands(c) => {
            let tag = command::node::RunTag {
                run: opts.run_id.clone(),
                restart: opts.restart,
            };
            let mut sink = command::node::CommandSink::new(c, opts.warmup, &tag)?;
            if !c.port.is_empty() {
                sink = sink.with_serial(command::serial::LiveLink::open(c)?);
            }
            Built::stage(sink)
        }
        StageConfig::BatchPlan(c) => {
            // The file source's trim, for the summary and the overlay.
            let trim = p
                .nodes
                .iter()
                .find_map(|n| match &n.config {
                    StageConfig::File(f) => Some(crate::stages::source::file::Trim {
                        from_s: f.from_s,
                        to_s: f.to_s,
                    }),
                    _ => None,
                })
                .unwrap_or_default();
            Built::sink(crate::plan::sink::BatchPlanSink::new(c, trim)?)
        }
        StageConfig::View(c) => Built::sink(crate::stages::view::ViewNode::start(c)?),
        StageConfig::Record(c) => Built::stage(source::record_node::RecordNode::new(p, node, c)?),
    })
}

/// A recording (`mimic record`, as a pipeline: `record --view`).
#[derive(Clone, Debug, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct RecordConfig {
    /// The video file to write (written under a temporary name, renamed when complete).
    pub out: String,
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
            out: String::new(),
            seconds: 10.0,
            countdown_s: 0.0,
            fps: 0.0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_ports_are_consistent() {
        for k in ALL {
            assert_eq!(k.name().parse::<StageKind>().unwrap(), k);
            assert_eq!(k.is_source(), k.inputs().is_empty());
            // Ports of one kind carry different types: a connection finds its port by type.
            let ports = k.inputs();
            for (i, a) in ports.iter().enumerate() {
                assert!(ports[i + 1..].iter().all(|b| b.ty != a.ty), "{}", k.name());
            }
            assert_eq!(k.output().is_none(), k.output_name().is_empty());
        }
        assert!("nope"
            .parse::<StageKind>()
            .unwrap_err()
            .contains("stages: camera, file"));
    }

    #[test]
    fn every_default_is_valid_and_values_out_of_range_are_named() {
        for k in ALL {
            let c = k.parse_config(toml::Table::new());
            assert!(c.is_ok(), "{}: {c:?}", k.name());
        }
        let bad = |kind: StageKind, key: &str, v: toml::Value| {
            let mut t = toml::Table::new();
            t.insert(key.into(), v);
            kind.parse_config(t).unwrap_err()
        };
        let e = bad(
            StageKind::Detect,
            "extra_delay_ms",
            toml::Value::Float(1e308),
        );
        assert!(
            e.contains("extra_delay_ms = 1e308") && e.contains("0.0..=10000.0"),
            "{e}"
        );
        let e = bad(
            StageKind::Detect,
            "extra_delay_ms",
            toml::Value::Float(f64::NAN),
        );
        assert!(e.contains("NaN"), "{e}");
        let e = bad(
            StageKind::OutlierOnline,
            "window",
            toml::Value::Integer(100_000_000_000),
        );
        assert!(e.contains("window = 100000000000"), "{e}");
        let e = bad(StageKind::Detect, "work_size", toml::Value::Integer(0));
        assert!(e.contains("work_size = 0"), "{e}");
        let e = bad(StageKind::Commands, "baud", toml::Value::Integer(0));
        assert!(e.contains("baud = 0"), "{e}");
        let e = bad(
            StageKind::View,
            "addr",
            toml::Value::String("localhost".into()),
        );
        assert!(e.contains("addr = \"localhost\" is not an address"), "{e}");
        let e = bad(StageKind::SplineOnline, "lag", toml::Value::Integer(21));
        assert!(e.contains("lag = 21") && e.contains("0..=20"), "{e}");
    }

    #[test]
    fn configs_default_and_reject_unknown_fields() {
        let c = StageKind::SplineOnline
            .parse_config(toml::Table::new())
            .unwrap();
        assert_eq!(c, StageConfig::SplineOnline(SplineConfig::default()));
        let mut t = toml::Table::new();
        t.insert("lagg".into(), toml::Value::Integer(2));
        assert!(StageKind::SplineOnline
            .parse_config(t)
            .unwrap_err()
            .contains("lagg"));
    }
}
