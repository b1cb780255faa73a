//! Each stage kind's configuration: serde structs that reject unknown
//! fields, with defaults, and [`StageConfig::validate`], which checks every
//! value against its range when the pipeline is read.

pub use crate::plan::sink::BatchPlanConfig;
pub use crate::stages::command::node::CommandsConfig;
pub use crate::stages::detect::node::DetectConfig;
pub use crate::stages::ik::node::IkConfig;
pub use crate::stages::outlier::node::OutlierConfig;
pub use crate::stages::smooth::node::SplineConfig;
pub use crate::stages::source::node::{CameraConfig, FileConfig, SyntheticConfig};
pub use crate::stages::source::record_node::RecordConfig;
pub use crate::stages::view::node::ViewConfig;
pub use crate::stages::workspace::node::MapConfig;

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
                within("min_radii", c.min_radii, 0.0, 100.0)?;
                within("reacquire_radii", c.reacquire_radii, 0.0, 100.0)?;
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
                within("reacquire_radii", c.reacquire_radii, 0.0, 100.0)?;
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
