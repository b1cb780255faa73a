//! What the engine knows of a stage: a descriptor, found in a catalog.
//!
//! The engine names no stage. A pipeline is read against a [`Catalog`]
//! (mimic's is `stages::registry::CATALOG`), which turns a node's
//! `stage = "…"` into a [`Kind`] — its name, input [`Port`]s and output —,
//! its `[node.config]` table into a [`NodeConfig`], and, when a run starts,
//! the node into the stage object the node loop drives ([`Built`]).
//!
//! ```ignore
//! let p = Pipeline::parse(&CATALOG, text, path, &sets)?; // ports checked by type
//! let built = p.catalog.build(&p, &p.nodes[1], &opts)?;   // a Source, Stage or Sink
//! let detect: Option<&DetectConfig> = p.nodes[1].config.get(); // the catalog's own type
//! ```
//!
//! The pipeline keeps the catalog it was read with, so threads mode,
//! processes mode and the sequential runner all build nodes the same way.

use std::any::Any;
use std::fmt;

use crate::engine::config::{Node, Pipeline};
use crate::engine::runtime::RunOptions;
use crate::engine::stage::{Built, StageError};
use crate::msg::MessageType;

/// One input port of a stage kind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Port {
    /// What the port is for, in error messages.
    pub name: &'static str,
    pub ty: MessageType,
    /// A node of this kind must connect it.
    pub required: bool,
}

impl Port {
    /// A required port.
    pub const fn new(name: &'static str, ty: MessageType) -> Self {
        Self {
            name,
            ty,
            required: true,
        }
    }

    /// The same port, which a node may leave unconnected.
    pub const fn optional(self) -> Self {
        Self {
            required: false,
            ..self
        }
    }
}

/// A stage kind as the engine sees it.
#[derive(Debug)]
pub struct KindInfo {
    /// The name pipeline files use (`stage = "detect"`).
    pub name: &'static str,
    /// Input ports, each of its own message type (none: a source).
    pub inputs: &'static [Port],
    /// The output: its name (`node.<name>` in inputs) and type; `None`: a sink.
    pub output: Option<(&'static str, MessageType)>,
    /// The run's result comes from this node (a command sink, the batch
    /// plan, a recording): the run is over when it is.
    pub ends_run: bool,
    /// Its configuration names an arm file (`arm = …`), which the pipeline's
    /// `[arm] file` fills in: one arm for the whole pipeline.
    pub takes_arm: bool,
}

/// A stage kind: a handle on its (static) descriptor.
#[derive(Clone, Copy)]
pub struct Kind(pub &'static KindInfo);

impl Kind {
    pub fn name(self) -> &'static str {
        self.0.name
    }
    pub fn inputs(self) -> &'static [Port] {
        self.0.inputs
    }
    /// The message type written, or `None` for a sink.
    pub fn output(self) -> Option<MessageType> {
        self.0.output.map(|(_, ty)| ty)
    }
    /// Name of the output (`""` for a sink).
    pub fn output_name(self) -> &'static str {
        self.0.output.map_or("", |(name, _)| name)
    }
    pub fn is_source(self) -> bool {
        self.0.inputs.is_empty()
    }
    pub fn ends_run(self) -> bool {
        self.0.ends_run
    }
    pub fn takes_arm(self) -> bool {
        self.0.takes_arm
    }
}

impl PartialEq for Kind {
    fn eq(&self, other: &Self) -> bool {
        self.0.name == other.0.name
    }
}
impl Eq for Kind {}

impl fmt::Debug for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.0.name)
    }
}

/// A node's typed configuration, of a type only its catalog knows.
pub trait NodeConfig: Any + fmt::Debug + Send + Sync {
    /// The arm file it names (`None`: the built-in arm, or no arm).
    fn arm(&self) -> Option<&str>;
    fn clone_box(&self) -> Box<dyn NodeConfig>;
}

impl Clone for Box<dyn NodeConfig> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

impl dyn NodeConfig {
    /// The configuration as the catalog's type `T`.
    pub fn get<T: 'static>(&self) -> Option<&T> {
        (self as &dyn Any).downcast_ref()
    }
    pub fn get_mut<T: 'static>(&mut self) -> Option<&mut T> {
        (self as &mut dyn Any).downcast_mut()
    }
}

/// The stage kinds a pipeline may use, and how their nodes are made.
pub trait Catalog: fmt::Debug + Send + Sync {
    /// The kind called `name`, or an error that lists the kinds.
    fn kind(&self, name: &str) -> Result<Kind, String>;
    /// A node's configuration of `kind` from its `[node.config]` table,
    /// refusing unknown fields and values out of range.
    fn config(&self, kind: Kind, table: toml::Table) -> Result<Box<dyn NodeConfig>, String>;
    /// The stage object of `node`.
    fn build(&self, p: &Pipeline, node: &Node, opts: &RunOptions) -> Result<Built, StageError>;
    /// The kind of the node that `--set ID.KEY=VALUE` adds to a pipeline
    /// without a node `ID` (mimic: `view`); it reads, latest-only, the last
    /// node writing each of its ports' types.
    fn attachable(&self, _id: &str) -> Option<Kind> {
        None
    }
}
