//! The one table of mimic's stages: each kind's name, ports, configuration
//! and the type that serves it — the [`Catalog`] the engine is given.
//!
//! ```ignore
//! let p = registry::load("builtin:mirror", &sets)?;  // a Pipeline read with CATALOG
//! let c: &StageConfig = registry::config_of(&p.nodes[1])?; // the typed config
//! ```
//!
//! Each kind has at most one output and any number of input ports, each
//! carrying one message type; the validator connects a node's inputs to its
//! ports by type, one connection per port (the `view` sink reads frames,
//! detections, commands, … at once). The configurations (`config.rs`) are
//! plain serde structs that reject unknown fields, so a typo in a pipeline
//! file is an error naming the field instead of a silently ignored setting.
//! Adding a stage: a folder under `stages/`, a variant here, its ports and
//! its config, one arm in [`build`].

mod config;
#[cfg(test)]
mod pipelines;

pub use config::*;

use std::path::Path;

use crate::engine::builtin::{self, LoadError};
use crate::engine::catalog::{Catalog, Kind, KindInfo, NodeConfig, Port};
use crate::engine::config::{ConfigError, Node, Override, Pipeline};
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
    /// Commands to the serial arm or a dry run, with latency; the arm's
    /// acknowledged pulses on its `acks` output.
    Commands,
    /// Sink: stages 3–7 over the whole clip (the batch replay).
    BatchPlan,
    /// Sink: the live web page (camera with overlay, arm, readouts).
    View,
    /// Writes the frames to a video (`mimic record`), after a countdown;
    /// says how it gets on on its `status` output.
    Record,
}

const FRAMES: [Port; 1] = [Port::new("frames", MessageType::Frame)];
const DETECTIONS: [Port; 1] = [Port::new("detections", MessageType::Detection)];
const POINTS: [Port; 1] = [Port::new("points", MessageType::PathPoint)];
const TARGETS: [Port; 1] = [Port::new("targets", MessageType::ArmPoint)];
const COMMANDS: [Port; 1] = [Port::new("commands", MessageType::Command)];
const VIEW_PORTS: [Port; 5] = [
    Port::new("frames", MessageType::Frame),
    Port::new("detections", MessageType::Detection).optional(),
    Port::new("commands", MessageType::Command).optional(),
    Port::new("record", MessageType::RecordStatus).optional(),
    Port::new("acks", MessageType::Ack).optional(),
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

/// The descriptors, in the order of [`ALL`].
static INFO: [KindInfo; 12] = [
    StageKind::Camera.info(),
    StageKind::File.info(),
    StageKind::Synthetic.info(),
    StageKind::Detect.info(),
    StageKind::OutlierOnline.info(),
    StageKind::SplineOnline.info(),
    StageKind::WorkspaceMap.info(),
    StageKind::Ik.info(),
    StageKind::Commands.info(),
    StageKind::BatchPlan.info(),
    StageKind::View.info(),
    StageKind::Record.info(),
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
    const fn info(self) -> KindInfo {
        use MessageType as M;
        use StageKind as K;
        let (name, inputs, output): (_, &'static [Port], _) = match self {
            K::Camera => ("camera", &[], Some(("frames", M::Frame))),
            K::File => ("file", &[], Some(("frames", M::Frame))),
            K::Synthetic => ("synthetic", &[], Some(("frames", M::Frame))),
            K::Detect => ("detect", &FRAMES, Some(("detections", M::Detection))),
            K::OutlierOnline => (
                "outlier_online",
                &DETECTIONS,
                Some(("detections", M::Detection)),
            ),
            K::SplineOnline => ("spline_online", &DETECTIONS, Some(("points", M::PathPoint))),
            K::WorkspaceMap => ("workspace_map", &POINTS, Some(("targets", M::ArmPoint))),
            K::Ik => ("ik", &TARGETS, Some(("commands", M::Command))),
            K::Commands => ("commands", &COMMANDS, Some(("acks", M::Ack))),
            K::BatchPlan => ("batch_plan", &DETECTIONS, None),
            K::View => ("view", &VIEW_PORTS, None),
            K::Record => ("record", &FRAMES, Some(("status", M::RecordStatus))),
        };
        KindInfo {
            name,
            inputs,
            output,
            // The run's result comes from these (the command sink's latency
            // and trajectory, the batch plan, the recording); a view only watches.
            ends_run: matches!(self, K::Commands | K::BatchPlan | K::Record),
            // One arm for the map, the IK, the sinks (`[arm] file`).
            takes_arm: matches!(
                self,
                K::WorkspaceMap | K::Ik | K::Commands | K::BatchPlan | K::View
            ),
        }
    }

    /// The engine's handle on this kind.
    pub fn kind(self) -> Kind {
        Kind(&INFO[self as usize])
    }

    /// The kind of a node read with [`CATALOG`].
    pub fn of(node: &Node) -> Option<StageKind> {
        node.kind.name().parse().ok()
    }

    pub fn name(self) -> &'static str {
        self.kind().name()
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

/// mimic's stages, for the engine.
#[derive(Debug)]
pub struct Registry;

/// The catalog every mimic pipeline is read with.
pub static CATALOG: Registry = Registry;

impl Catalog for Registry {
    fn kind(&self, name: &str) -> Result<Kind, String> {
        name.parse::<StageKind>().map(StageKind::kind)
    }
    fn config(&self, kind: Kind, table: toml::Table) -> Result<Box<dyn NodeConfig>, String> {
        let c = self.kind_of(kind)?.parse_config(table)?;
        Ok(Box::new(c))
    }
    fn build(&self, p: &Pipeline, node: &Node, opts: &RunOptions) -> Result<Built, StageError> {
        build(p, node, opts)
    }
    fn attachable(&self, id: &str) -> Option<Kind> {
        (id == VIEW_NODE).then(|| StageKind::View.kind())
    }
}

impl Registry {
    fn kind_of(&self, kind: Kind) -> Result<StageKind, String> {
        kind.name().parse()
    }
}

/// The node id that `--set view.KEY=VALUE` (what `--view ADDR` passes)
/// attaches to a pipeline without one: a `view` node reading the frame
/// source, the last detections, the commands, … each latest-only.
pub const VIEW_NODE: &str = "view";

/// Loads `builtin:NAME` or a pipeline file with mimic's stages, applying `sets`.
pub fn load(spec: &str, sets: &[Override]) -> Result<Pipeline, LoadError> {
    builtin::load(&CATALOG, spec, sets)
}

/// Reads a pipeline file with mimic's stages.
pub fn load_file(path: &Path, sets: &[Override]) -> Result<Pipeline, ConfigError> {
    Pipeline::load(&CATALOG, path, sets)
}

/// The typed configuration of a node read with [`CATALOG`].
pub fn config_of(node: &Node) -> Result<&StageConfig, NotOurs> {
    node.config.get().ok_or_else(|| NotOurs(node.id.clone()))
}

/// One kind's configuration type, found inside a [`StageConfig`].
pub trait KindConfig: Sized {
    const KIND: StageKind;
    fn inside(c: &mut StageConfig) -> Option<&mut Self>;
}

macro_rules! kind_configs {
    ($($kind:ident => $ty:ty),* $(,)?) => {$(
        impl KindConfig for $ty {
            const KIND: StageKind = StageKind::$kind;
            fn inside(c: &mut StageConfig) -> Option<&mut Self> {
                match c {
                    StageConfig::$kind(c) => Some(c),
                    _ => None,
                }
            }
        }
    )*};
}

kind_configs! {
    Camera => CameraConfig, File => FileConfig, Synthetic => SyntheticConfig,
    Detect => DetectConfig, OutlierOnline => OutlierConfig, SplineOnline => SplineConfig,
    WorkspaceMap => MapConfig, Ik => IkConfig, Commands => CommandsConfig,
    BatchPlan => BatchPlanConfig, View => ViewConfig, Record => RecordConfig,
}

/// Changes the typed configuration of node `id` (of the kind `T` is for)
/// in a pipeline read with [`CATALOG`], and checks it again: what a
/// program does instead of writing `--set` text.
///
/// ```ignore
/// registry::configure(&mut p, "source", |f: &mut FileConfig| f.path = Some(video))?;
/// ```
pub fn configure<T: KindConfig>(
    p: &mut Pipeline,
    id: &str,
    change: impl FnOnce(&mut T),
) -> Result<(), ConfigError> {
    let (node, err) = node_mut(p, id)?;
    let config = node
        .config
        .get_mut::<StageConfig>()
        .and_then(T::inside)
        .ok_or_else(|| err(format!("is not a {} stage", T::KIND.name())))?;
    change(config);
    node.config
        .get::<StageConfig>()
        .map_or(Ok(()), StageConfig::validate)
        .map_err(|e| err(format!("config: {e}")))
}

/// Node `id` of `p`, and how to say what is wrong with it.
fn node_mut<'a>(
    p: &'a mut Pipeline,
    id: &str,
) -> Result<(&'a mut Node, impl Fn(String) -> ConfigError), ConfigError> {
    let path = p.path.display().to_string();
    let node = id.to_string();
    let err = move |reason: String| ConfigError::Node {
        path: path.clone(),
        node: node.clone(),
        reason,
    };
    match p.nodes.iter_mut().find(|n| n.id == id) {
        Some(n) => Ok((n, err)),
        None => Err(err("there is no such node".into())),
    }
}

/// Replaces node `id`'s stage by `config`'s kind, with the same ports
/// (e.g. a pipeline's camera by a file source), and checks it: the typed
/// `--set source.stage=file`.
pub fn swap(p: &mut Pipeline, id: &str, config: StageConfig) -> Result<(), ConfigError> {
    let (node, err) = node_mut(p, id)?;
    let kind = config.kind().kind();
    if kind.output() != node.kind.output() || kind.inputs() != node.kind.inputs() {
        return Err(err(format!(
            "stage {} has other ports than {}",
            kind.name(),
            node.kind.name()
        )));
    }
    config.validate().map_err(|e| err(format!("config: {e}")))?;
    node.kind = kind;
    node.config = Box::new(config);
    Ok(())
}

/// A source kind's configuration as the source node takes it.
fn source_config(c: &StageConfig) -> Option<crate::stages::source::node::SourceConfig<'_>> {
    use crate::stages::source::node::SourceConfig as S;
    match c {
        StageConfig::Camera(c) => Some(S::Camera(c)),
        StageConfig::File(f) => Some(S::File(f)),
        StageConfig::Synthetic(s) => Some(S::Synthetic(s)),
        _ => None,
    }
}

/// A node read with another catalog than mimic's.
#[derive(Debug, thiserror::Error)]
#[error("node {0:?} is not one of mimic's stages")]
pub struct NotOurs(pub String);

impl NodeConfig for StageConfig {
    fn arm(&self) -> Option<&str> {
        match self {
            StageConfig::WorkspaceMap(c) => c.arm.as_deref(),
            StageConfig::Ik(c) => c.arm.as_deref(),
            StageConfig::Commands(c) => c.arm.as_deref(),
            StageConfig::BatchPlan(c) => c.arm.as_deref(),
            StageConfig::View(c) => c.arm.as_deref(),
            _ => None,
        }
    }
    fn clone_box(&self) -> Box<dyn NodeConfig> {
        Box::new(self.clone())
    }
}

/// Builds the stage of `node` from its typed configuration: the one place
/// that knows which type serves which kind.
pub fn build(p: &Pipeline, node: &Node, opts: &RunOptions) -> Result<Built, StageError> {
    use crate::stages::{command, detect, ik, outlier, smooth, source, workspace};
    let config = config_of(node)?;
    Ok(match config {
        StageConfig::Camera(_) | StageConfig::File(_) | StageConfig::Synthetic(_) => Built::source(
            source::node::SourceNode::new(source_config(config).ok_or("not a source")?)?,
        ),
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
            if let Some(port) = &c.port {
                sink = sink.with_serial(command::serial::LiveLink::open(c, port)?);
            }
            Built::stage(sink)
        }
        StageConfig::BatchPlan(c) => {
            // The file source's trim, for the summary and the overlay.
            let trim = p
                .nodes
                .iter()
                .find_map(|n| match config_of(n) {
                    Ok(StageConfig::File(f)) => Some(crate::stages::source::file::Trim {
                        from_s: f.from_s,
                        to_s: f.to_s,
                    }),
                    _ => None,
                })
                .unwrap_or_default();
            Built::sink(crate::plan::sink::BatchPlanSink::new(c, trim)?)
        }
        StageConfig::View(c) => Built::sink(crate::stages::view::ViewNode::start(c)?),
        StageConfig::Record(c) => {
            // The rate of the source it records.
            let source = node
                .input_of(MessageType::Frame)
                .and_then(|i| p.node(&i.node))
                .and_then(|n| config_of(n).ok())
                .and_then(source_config);
            Built::stage(source::record_node::RecordNode::new(c, source)?)
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_ports_are_consistent() {
        for (i, k) in ALL.into_iter().enumerate() {
            // `kind()` indexes INFO, which is in the order of ALL.
            assert_eq!(k as usize, i);
            assert_eq!(k.name().parse::<StageKind>().unwrap(), k);
            let d = k.kind();
            assert_eq!(d.is_source(), d.inputs().is_empty());
            // Ports of one kind carry different types: a connection finds its port by type.
            let ports = d.inputs();
            for (i, a) in ports.iter().enumerate() {
                assert!(ports[i + 1..].iter().all(|b| b.ty != a.ty), "{}", k.name());
            }
            assert_eq!(d.output().is_none(), d.output_name().is_empty());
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
