//! Pipeline files: a declared dataflow of stages, validated before anything runs.
//!
//! A pipeline is a TOML file of nodes. Each node names a stage kind, its
//! stage configuration, the outputs it reads (`inputs = ["node.output"]`,
//! one per input port of its stage, matched by message type), the queue
//! policy of those connections (`queue`, or per input `{ from = "node.output",
//! queue = "fifo" }`) and optionally its own run mode:
//!
//! ```toml
//! name = "mirror"
//! mode = "threads"          # or "processes"; a node may override it
//!
//! [[node]]
//! id = "detect"
//! stage = "detect"
//! inputs = ["source.frames"]
//! queue = "latest"          # live: newest frame only; "fifo" loses nothing
//! [node.config]
//! work_size = 320
//! ```
//!
//! Every table rejects unknown fields. Validation checks, before any stage
//! starts, that ids are unique, every input names an existing node's
//! output, the graph has no cycle, each input finds a port of its message
//! type (one connection per port, every required port connected); each
//! error names the file, the node and the reason. An output may have many
//! readers; [`Pipeline::outlets`] groups them by queue policy. `--set
//! node.key=value` overrides one value of a node's configuration (the value
//! is read as TOML, or as a string when it is not valid TOML); `--set
//! node.stage=KIND` replaces a node's stage, e.g. the camera of a live
//! pipeline by a file source with the same output; `--set ID.KEY=VALUE`
//! naming no node attaches one where the catalog has a kind for `ID`
//! ([`Catalog::attachable`]: mimic's `view`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::engine::catalog::{Catalog, Kind, NodeConfig};
use crate::msg::MessageType;

/// How nodes run.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq, Hash, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Every node a thread of one process.
    Threads,
    /// Every node a child process (`mimic node`), supervised.
    Processes,
}

impl std::str::FromStr for Mode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "threads" => Ok(Mode::Threads),
            "processes" => Ok(Mode::Processes),
            other => Err(format!("unknown mode {other:?} (threads or processes)")),
        }
    }
}

/// What a connection does when its reader falls behind.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum Queue {
    /// Keep only the newest message: a slow stage skips, it never lags.
    Latest,
    /// Keep every message in order (batch jobs).
    Fifo,
}

/// The in-process transport of threads mode.
#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "lowercase")]
pub enum TransportKind {
    Iceoryx2,
    Crossbeam,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct FileSpec {
    name: String,
    #[serde(default = "default_mode")]
    mode: Mode,
    #[serde(default = "default_transport")]
    transport: TransportKind,
    /// Raises the node limit for this file (up to [`HARD_MAX_NODES`]).
    max_nodes: Option<usize>,
    /// The arm every stage that needs one uses (`[arm] file = "my.toml"`).
    arm: Option<ArmSpec>,
    #[serde(default)]
    node: Vec<NodeSpec>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ArmSpec {
    file: String,
}

/// The override target of the pipeline-wide arm: `--set arm.file=F` (what
/// `--arm F` of `mirror`, `run` and `bench` passes).
pub const ARM_OVERRIDE: (&str, &str) = ("arm", "file");

/// Nodes a pipeline may have unless its file says `max_nodes = N`: a live
/// pipeline is a handful of stages; each node is a thread or a process.
pub const DEFAULT_MAX_NODES: usize = 32;
/// The most `max_nodes` may allow.
pub const HARD_MAX_NODES: usize = 256;

fn default_mode() -> Mode {
    Mode::Threads
}

fn default_transport() -> TransportKind {
    TransportKind::Crossbeam
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct NodeSpec {
    id: String,
    stage: String,
    /// `"node.output"` strings, or `{ from = "node.output", queue = "…" }`
    /// tables (read by hand: serde's untagged enums give no useful errors).
    #[serde(default)]
    inputs: Vec<toml::Value>,
    queue: Option<Queue>,
    mode: Option<Mode>,
    #[serde(default)]
    config: toml::Table,
}

/// One connection into a node: the output it reads and the queue policy of
/// this connection (each connection keeps its own; see [`Pipeline::outlets`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Input {
    /// The upstream node's id.
    pub node: String,
    /// The upstream node's output (`frames`, `detections`, …).
    pub output: String,
    pub ty: MessageType,
    pub queue: Queue,
}

/// One validated node.
#[derive(Clone, Debug)]
pub struct Node {
    pub id: String,
    pub kind: Kind,
    /// Its configuration, of its catalog's type (`node.config.get::<T>()`).
    pub config: Box<dyn NodeConfig>,
    /// Its connections, one per input port used (none for a source).
    pub inputs: Vec<Input>,
    pub mode: Mode,
}

impl Node {
    /// The connection carrying `ty`, if this node has one.
    pub fn input_of(&self, ty: MessageType) -> Option<&Input> {
        self.inputs.iter().find(|i| i.ty == ty)
    }
}

/// One publisher of a node's output: the readers that share a queue policy
/// share one service (zero-copy for frames); a second policy gets a service
/// of its own.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Outlet {
    pub queue: Queue,
    /// Readers on this service.
    pub readers: usize,
    /// Its place among the output's outlets (0: the plain service name).
    pub index: usize,
}

/// A validated pipeline, nodes in topological order (sources first).
#[derive(Clone, Debug)]
pub struct Pipeline {
    pub name: String,
    /// What its stages are: the catalog it was read with, which also
    /// builds its nodes.
    pub catalog: &'static dyn Catalog,
    /// The pipeline's arm file (`[arm] file`), given to every stage that
    /// uses one; `None`: the built-in arm.
    pub arm: Option<String>,
    pub path: PathBuf,
    pub mode: Mode,
    pub transport: TransportKind,
    pub nodes: Vec<Node>,
}

/// Why a pipeline file was refused.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{path}: node {node:?}: {reason}")]
    Node {
        path: String,
        node: String,
        reason: String,
    },
    #[error("{path}: {reason}")]
    Graph { path: String, reason: String },
    #[error("--set {assignment:?}: {reason}")]
    Set { assignment: String, reason: String },
    #[error("pipeline file {0}")]
    File(crate::files::FileError),
}

/// One `--set node.key=value` override.
#[derive(Clone, Debug, PartialEq)]
pub struct Override {
    pub node: String,
    pub key: String,
    pub value: toml::Value,
    pub text: String,
}

impl Override {
    /// The pipeline's arm file (what `--arm FILE` sets): `arm.file=FILE`.
    pub fn arm(file: &str) -> Self {
        Override {
            node: ARM_OVERRIDE.0.into(),
            key: ARM_OVERRIDE.1.into(),
            value: toml::Value::String(file.into()),
            text: format!(
                "{}.{}={}",
                ARM_OVERRIDE.0,
                ARM_OVERRIDE.1,
                toml::Value::String(file.into())
            ),
        }
    }
}

impl std::str::FromStr for Override {
    type Err = ConfigError;
    fn from_str(s: &str) -> Result<Self, ConfigError> {
        let bad = |reason: &str| ConfigError::Set {
            assignment: s.to_string(),
            reason: reason.to_string(),
        };
        let (lhs, rhs) = s
            .split_once('=')
            .ok_or_else(|| bad("expected node.key=value"))?;
        let (node, key) = lhs
            .trim()
            .split_once('.')
            .ok_or_else(|| bad("expected node.key=value"))?;
        if node.is_empty() || key.is_empty() {
            return Err(bad("expected node.key=value"));
        }
        let rhs = rhs.trim();
        // A TOML literal when it is one (numbers, booleans, quoted strings), else a bare string.
        let value = format!("v = {rhs}")
            .parse::<toml::Table>()
            .ok()
            .and_then(|mut t| t.remove("v"))
            .unwrap_or_else(|| toml::Value::String(rhs.to_string()));
        Ok(Override {
            node: node.to_string(),
            key: key.to_string(),
            value,
            text: s.to_string(),
        })
    }
}

impl Pipeline {
    /// Reads and validates a pipeline file, applying `overrides`.
    pub fn load(
        catalog: &'static dyn Catalog,
        path: &Path,
        overrides: &[Override],
    ) -> Result<Self, ConfigError> {
        let text = crate::files::read_text(path, crate::files::SMALL).map_err(|e| match e {
            crate::files::FileError::Io { path, source } => ConfigError::Io {
                path: path.display().to_string(),
                source,
            },
            other => ConfigError::File(other),
        })?;
        Self::parse(catalog, &text, path, overrides)
    }

    /// Validates pipeline text; `path` names it in errors.
    pub fn parse(
        catalog: &'static dyn Catalog,
        text: &str,
        path: &Path,
        overrides: &[Override],
    ) -> Result<Self, ConfigError> {
        let p = path.display().to_string();
        let spec: FileSpec = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: p.clone(),
            message: one_line(&e.to_string()),
        })?;
        let node_err = |node: &str, reason: String| ConfigError::Node {
            path: p.clone(),
            node: node.to_string(),
            reason,
        };
        let graph_err = |reason: String| ConfigError::Graph {
            path: p.clone(),
            reason,
        };
        if spec.node.is_empty() {
            return Err(graph_err("no [[node]] entries".into()));
        }
        let limit = spec.max_nodes.unwrap_or(DEFAULT_MAX_NODES);
        if limit > HARD_MAX_NODES {
            return Err(graph_err(format!(
                "max_nodes = {limit} is above the largest allowed, {HARD_MAX_NODES}"
            )));
        }
        if spec.node.len() > limit {
            return Err(graph_err(format!(
                "{} nodes is more than the limit of {limit} (set max_nodes = N, up to {HARD_MAX_NODES}, to allow more)",
                spec.node.len()
            )));
        }
        // The pipeline's arm: the file's `[arm] file`, or `--set arm.file=F`.
        let mut arm = spec.arm.as_ref().map(|a| a.file.clone());
        for o in overrides.iter().filter(|o| o.node == ARM_OVERRIDE.0) {
            match (&o.key, &o.value) {
                (k, toml::Value::String(f)) if k == ARM_OVERRIDE.1 => arm = Some(f.clone()),
                _ => {
                    return Err(ConfigError::Set {
                        assignment: o.text.clone(),
                        reason: "the pipeline's arm is set as arm.file=PATH".into(),
                    })
                }
            }
        }
        if arm.as_deref().is_some_and(str::is_empty) {
            return Err(graph_err("[arm] file must not be empty".into()));
        }
        if spec.node.iter().any(|n| n.id == ARM_OVERRIDE.0) {
            return Err(node_err(
                ARM_OVERRIDE.0,
                "\"arm\" is reserved for the pipeline's [arm] table; use another id".into(),
            ));
        }
        // `--set ID.…` naming no node of the file attaches a node `ID`
        // when the catalog has a kind for it (mimic: `--view` adds a view).
        let mut attached: Vec<(&str, Kind)> = Vec::new();
        for o in overrides.iter().filter(|o| o.node != ARM_OVERRIDE.0) {
            if spec.node.iter().any(|n| n.id == o.node) || attached.iter().any(|a| a.0 == o.node) {
                continue;
            }
            match catalog.attachable(&o.node) {
                Some(kind) => attached.push((o.node.as_str(), kind)),
                None => {
                    return Err(ConfigError::Set {
                        assignment: o.text.clone(),
                        reason: format!("{p} has no node {:?}", o.node),
                    })
                }
            }
        }

        let mut seen = HashMap::new();
        let mut nodes = Vec::with_capacity(spec.node.len());
        for (i, n) in spec.node.into_iter().enumerate() {
            if n.id.is_empty()
                || !n
                    .id
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
            {
                return Err(node_err(
                    &n.id,
                    "ids are letters, digits, '_' or '-'".into(),
                ));
            }
            if seen.insert(n.id.clone(), i).is_some() {
                return Err(node_err(&n.id, "duplicate id".into()));
            }
            // `--set node.stage=KIND` swaps the stage itself (the file's config
            // for the old kind is then dropped: it belongs to another stage).
            let swapped = overrides
                .iter()
                .rev()
                .find(|o| o.node == n.id && o.key == "stage");
            let stage = match swapped.map(|o| &o.value) {
                Some(toml::Value::String(s)) => s.clone(),
                Some(_) => {
                    return Err(node_err(&n.id, "--set stage=... needs a stage name".into()))
                }
                None => n.stage.clone(),
            };
            let kind = catalog.kind(&stage).map_err(|e| node_err(&n.id, e))?;
            let mut table = if swapped.is_some() {
                toml::Table::new()
            } else {
                n.config
            };
            for o in overrides
                .iter()
                .filter(|o| o.node == n.id && o.key != "stage")
            {
                table.insert(o.key.clone(), o.value.clone());
            }
            let config = stage_config(catalog, kind, table, arm.as_deref())
                .map_err(|e| node_err(&n.id, e))?;
            if kind.is_source() && !n.inputs.is_empty() {
                return Err(node_err(
                    &n.id,
                    format!("stage {} is a source and takes no inputs", kind.name()),
                ));
            }
            let default_queue = n.queue.unwrap_or(Queue::Fifo);
            let mut inputs = Vec::with_capacity(n.inputs.len());
            for v in &n.inputs {
                inputs.push(input_spec(v, default_queue).map_err(|e| node_err(&n.id, e))?);
            }
            nodes.push((n.id, kind, config, inputs, n.mode.unwrap_or(spec.mode)));
        }
        for (id, kind) in attached {
            let mut table = toml::Table::new();
            for o in overrides.iter().filter(|o| o.node == id) {
                if o.key == "stage" {
                    return Err(ConfigError::Set {
                        assignment: o.text.clone(),
                        reason: format!("{p} has no node {id:?} to change the stage of; --set {id}.KEY=VALUE attaches a {} node", kind.name()),
                    });
                }
                table.insert(o.key.clone(), o.value.clone());
            }
            let config =
                stage_config(catalog, kind, table, arm.as_deref()).map_err(|e| node_err(id, e))?;
            // Each port reads the last node writing its type (the frame
            // source; the detections after the outlier filter, which knows
            // what was rejected; …), on a latest-only connection of its own.
            let mut inputs = Vec::new();
            for port in kind.inputs() {
                let last = nodes
                    .iter()
                    .rev()
                    .find(|n| n.1.output() == Some(port.ty))
                    .map(|n| format!("{}.{}", n.0, n.1.output_name()));
                match last {
                    Some(from) => inputs.push((from, Queue::Latest)),
                    None if port.required => {
                        return Err(node_err(
                            id,
                            format!("the pipeline has no {} for its {} port", port.ty, port.name),
                        ))
                    }
                    None => {}
                }
            }
            nodes.push((id.to_string(), kind, config, inputs, spec.mode));
        }

        // One arm for the whole pipeline: a map planned for one arm and
        // commands calibrated for another would move the wrong joints.
        let mut arms = nodes.iter().filter(|n| n.1.takes_arm());
        if let Some(first) = arms.next() {
            let name =
                |a: Option<&str>| a.map_or("the built-in arm".to_string(), |f| format!("{f:?}"));
            for other in arms {
                if other.2.arm() != first.2.arm() {
                    return Err(graph_err(format!(
                        "nodes name different arms: {:?} uses {}, {:?} uses {}; name it once, in [arm] file = …",
                        first.0,
                        name(first.2.arm()),
                        other.0,
                        name(other.2.arm())
                    )));
                }
            }
        }

        // Resolve inputs and check message types: each connection finds the
        // port of its type, one connection per port, every required port
        // connected.
        let index: HashMap<String, usize> = nodes
            .iter()
            .enumerate()
            .map(|(i, n)| (n.0.clone(), i))
            .collect();
        let mut upstream: Vec<Vec<usize>> = vec![Vec::new(); nodes.len()];
        let mut resolved: Vec<Vec<Input>> = vec![Vec::new(); nodes.len()];
        for (i, (id, kind, _, inputs, _)) in nodes.iter().enumerate() {
            let ports = kind.inputs();
            let mut used: Vec<Option<&str>> = vec![None; ports.len()];
            for (input, queue) in inputs {
                let (src, out) = input
                    .split_once('.')
                    .ok_or_else(|| node_err(id, format!("input {input:?} must be node.output")))?;
                let j = *index.get(src).ok_or_else(|| {
                    node_err(id, format!("input {input:?}: there is no node {src:?}"))
                })?;
                let src_kind = nodes[j].1;
                if out != src_kind.output_name() {
                    return Err(node_err(
                        id,
                        format!("input {input:?}: node {src:?} ({}) has no output {out:?}; its output is {:?}", src_kind.name(), src_kind.output_name()),
                    ));
                }
                let got = src_kind.output();
                let Some(k) = ports.iter().position(|p| Some(p.ty) == got) else {
                    let want: Vec<&str> = ports.iter().map(|p| p.ty.name()).collect();
                    return Err(node_err(
                        id,
                        format!(
                            "input {input:?} carries {} but stage {} reads {}",
                            got.map(|t| t.name()).unwrap_or("nothing"),
                            kind.name(),
                            want.join(" or ")
                        ),
                    ));
                };
                if let Some(first) = used[k] {
                    return Err(node_err(
                        id,
                        format!(
                            "input {input:?}: stage {} reads one {} input, and {first:?} is connected to it already",
                            kind.name(),
                            ports[k].ty
                        ),
                    ));
                }
                used[k] = Some(input.as_str());
                if j == i {
                    return Err(graph_err(format!("cycle through nodes {id}")));
                }
                upstream[i].push(j);
                resolved[i].push(Input {
                    node: src.to_string(),
                    output: out.to_string(),
                    ty: ports[k].ty,
                    queue: *queue,
                });
            }
            for (port, used) in ports.iter().zip(&used) {
                if port.required && used.is_none() {
                    return Err(node_err(
                        id,
                        if ports.len() == 1 {
                            format!("stage {} needs one input carrying {}", kind.name(), port.ty)
                        } else {
                            format!(
                                "stage {} needs an input carrying {} (its {} port)",
                                kind.name(),
                                port.ty,
                                port.name
                            )
                        },
                    ));
                }
            }
        }

        // Topological order; a node left over is on a cycle.
        let mut order = Vec::with_capacity(nodes.len());
        let mut placed = vec![false; nodes.len()];
        while order.len() < nodes.len() {
            let before = order.len();
            for i in 0..nodes.len() {
                if !placed[i] && upstream[i].iter().all(|&j| placed[j]) {
                    placed[i] = true;
                    order.push(i);
                }
            }
            if order.len() == before {
                let cyclic: Vec<&str> = (0..nodes.len())
                    .filter(|&i| !placed[i])
                    .map(|i| nodes[i].0.as_str())
                    .collect();
                return Err(graph_err(format!(
                    "cycle through nodes {}",
                    cyclic.join(", ")
                )));
            }
        }

        let mut slots: Vec<Option<_>> = nodes.into_iter().zip(resolved).map(Some).collect();
        let nodes = order
            .into_iter()
            .filter_map(|i| slots[i].take())
            .map(|((id, kind, config, _, mode), inputs)| Node {
                id,
                kind,
                config,
                inputs,
                mode,
            })
            .collect();
        Ok(Pipeline {
            name: spec.name,
            catalog,
            arm,
            path: path.to_path_buf(),
            mode: spec.mode,
            transport: spec.transport,
            nodes,
        })
    }

    pub fn node(&self, id: &str) -> Option<&Node> {
        self.nodes.iter().find(|n| n.id == id)
    }

    /// Forces every node into `mode` (the command line's `--mode`).
    pub fn set_mode(&mut self, mode: Mode) {
        self.mode = mode;
        for n in &mut self.nodes {
            n.mode = mode;
        }
    }

    /// The nodes reading `id`'s output, with their connections, in order.
    pub fn readers_of<'a>(&'a self, id: &'a str) -> impl Iterator<Item = (&'a Node, &'a Input)> {
        self.nodes.iter().flat_map(move |n| {
            n.inputs
                .iter()
                .filter(move |i| i.node == id)
                .map(move |i| (n, i))
        })
    }

    /// The publishers of `id`'s output: one per queue policy among its
    /// readers, in the order they first appear. An output nobody reads has
    /// one fifo outlet without readers (it publishes into the void, as a
    /// service without subscribers does).
    pub fn outlets(&self, id: &str) -> Vec<Outlet> {
        let mut out: Vec<Outlet> = Vec::new();
        for (_, input) in self.readers_of(id) {
            match out.iter_mut().find(|o| o.queue == input.queue) {
                Some(o) => o.readers += 1,
                None => out.push(Outlet {
                    queue: input.queue,
                    readers: 1,
                    index: out.len(),
                }),
            }
        }
        if out.is_empty() {
            out.push(Outlet {
                queue: Queue::Fifo,
                readers: 0,
                index: 0,
            });
        }
        out
    }

    /// The outlet a connection reads from.
    pub fn outlet_of(&self, input: &Input) -> Outlet {
        let outlets = self.outlets(&input.node);
        outlets
            .iter()
            .copied()
            .find(|o| o.queue == input.queue)
            .unwrap_or(outlets[0])
    }
}

/// A node's typed configuration from its table, with the pipeline's arm
/// given to the stages that use one.
fn stage_config(
    catalog: &dyn Catalog,
    kind: Kind,
    mut table: toml::Table,
    arm: Option<&str>,
) -> Result<Box<dyn NodeConfig>, String> {
    if let Some(a) = arm.filter(|_| kind.takes_arm()) {
        if let Some(own) = table.get("arm") {
            if own.as_str() != Some(a) {
                return Err(format!(
                    "arm = {own} differs from the pipeline's [arm] file = {a:?}; name the arm once, in [arm]"
                ));
            }
        }
        table.insert("arm".into(), toml::Value::String(a.to_string()));
    }
    catalog
        .config(kind, table)
        .map_err(|e| format!("config: {}", one_line(&e)))
}

/// One entry of a node's `inputs`: `"node.output"` (with the node's
/// `queue`) or `{ from = "node.output", queue = "latest" }`.
fn input_spec(v: &toml::Value, default_queue: Queue) -> Result<(String, Queue), String> {
    match v {
        toml::Value::String(s) => Ok((s.clone(), default_queue)),
        toml::Value::Table(t) => {
            if let Some(k) = t.keys().find(|k| *k != "from" && *k != "queue") {
                return Err(format!(
                    "input {}: unknown field `{k}` (an input table has `from` and `queue`)",
                    toml::Value::Table(t.clone())
                ));
            }
            let from = t
                .get("from")
                .and_then(|f| f.as_str())
                .ok_or_else(|| "an input table needs from = \"node.output\"".to_string())?;
            let queue = match t.get("queue") {
                None => default_queue,
                Some(q) => match q.as_str() {
                    Some("latest") => Queue::Latest,
                    Some("fifo") => Queue::Fifo,
                    _ => {
                        return Err(format!(
                            "input {from:?}: queue = {q} is not \"latest\" or \"fifo\""
                        ))
                    }
                },
            };
            Ok((from.to_string(), queue))
        }
        other => Err(format!(
            "input {other} must be \"node.output\" or {{ from = \"node.output\", queue = \"latest\" }}"
        )),
    }
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}
