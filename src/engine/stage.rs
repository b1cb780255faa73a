//! What a stage is to the engine: one type behind one of three traits.
//!
//! ```text
//! Source           frames out            (camera, file, synthetic)
//! Stage<In, Out>   one message in, at most one out   (detect, outlier, smooth, map, ik)
//! Sink             messages of its ports in, an outcome at the end (commands, batch, view)
//! ```
//!
//! A stage never sees a thread, a process or a queue: the engine's node
//! loop ([`super::node`]) receives, calls [`Stage::process`] and publishes,
//! the same in threads mode, in processes mode and in the sequential runner
//! ([`super::sequential`]), which calls the very same objects one after
//! another. Stages are made by the pipeline's catalog ([`super::catalog`])
//! from their typed configuration; their errors are boxed, and the engine
//! reports them with the node's id.

use std::any::Any;
use std::fmt;
use std::time::Duration;

use crate::engine::runtime::{LiveStatus, ProgressFn, RunOptions};
use crate::engine::supervisor::NodeSummary;
use crate::engine::transport::FrameSample;
use crate::msg::{FrameHeader, Message, MessageType};

/// A stage's error, reported by the engine with the node's id.
pub type StageError = Box<dyn std::error::Error + Send + Sync>;

/// The error of a stage that stopped because the run was asked to (Ctrl-C)
/// before its results were complete: nothing was committed.
#[derive(Debug, thiserror::Error)]
#[error("stopped before the results were complete")]
pub struct Stopped;

/// What a stage is told of the run it is in.
pub struct RunCtx<'a> {
    /// The node's id.
    pub node: &'a str,
    /// Source frames (by `seq`) left out of service times and latency.
    pub warmup: u64,
    /// A live run's status, for a status line and the view.
    pub status: Option<&'a LiveStatus>,
    /// Told how a batch sink gets on.
    pub progress: Option<&'a ProgressFn>,
    /// The run's options: its stop flag.
    opts: &'a RunOptions,
    ended: std::cell::Cell<bool>,
}

impl<'a> RunCtx<'a> {
    /// What node `node` of a run with `opts` is told.
    pub(crate) fn new(node: &'a str, opts: &'a RunOptions) -> Self {
        Self {
            node,
            warmup: opts.warmup,
            status: opts.status.as_deref(),
            progress: opts.progress.as_ref(),
            opts,
            ended: std::cell::Cell::new(false),
        }
    }

    /// Whether the run was asked to stop (Ctrl-C, another node failed).
    pub fn stopped(&self) -> bool {
        self.opts.stopped()
    }

    /// Ends the run from this stage (a recording that has its frames): the
    /// rest of the pipeline stops, and this node takes what is still on
    /// its way for a moment without processing it, then ends.
    pub fn end_run(&self) {
        self.ended.set(true);
        self.opts
            .stop
            .store(true, std::sync::atomic::Ordering::Release);
    }

    /// Whether this stage ended the run.
    pub fn ended_run(&self) -> bool {
        self.ended.get()
    }
}

/// A frame as a stage reads it: its header and its BGR8 pixels, in place
/// (shared memory in the engine, the source's buffer in the sequential runner).
pub trait FrameView {
    fn header(&self) -> &FrameHeader;
    fn pixels(&self) -> &[u8];
}

impl FrameView for FrameSample {
    fn header(&self) -> &FrameHeader {
        FrameSample::header(self)
    }
    fn pixels(&self) -> &[u8] {
        FrameSample::pixels(self)
    }
}

/// A frame borrowed from a buffer (the sequential runner's).
pub struct FrameRef<'a> {
    pub header: FrameHeader,
    pub pixels: &'a [u8],
}

impl FrameView for FrameRef<'_> {
    fn header(&self) -> &FrameHeader {
        &self.header
    }
    fn pixels(&self) -> &[u8] {
        self.pixels
    }
}

/// What a stage can take in: a message type, or [`Frames`].
pub trait Inbound: 'static {
    const TYPE: MessageType;
    /// How a stage is handed one (a reference to the message, a frame view).
    type Ref<'a>: Copy;
    /// The message, if `r` is of this type.
    fn pick(r: Received<'_>) -> Option<Self::Ref<'_>>;
}

/// What a stage can put out: every message type but frames.
pub trait Outbound: Message {
    fn made(self) -> Made;
}

/// The input type of a stage that reads frames.
pub struct Frames;

impl Inbound for Frames {
    const TYPE: MessageType = MessageType::Frame;
    type Ref<'a> = &'a dyn FrameView;
    fn pick(r: Received<'_>) -> Option<&dyn FrameView> {
        match r {
            Received::Frame(f) => Some(f),
            _ => None,
        }
    }
}

macro_rules! message_enums {
    ($($v:ident: $t:ty),*) => {
        /// A message as it reaches a stage or a sink, of any type.
        #[derive(Clone, Copy)]
        pub enum Received<'a> {
            Frame(&'a dyn FrameView),
            $($v(&'a $t)),*
        }

        impl Received<'_> {
            pub fn ty(&self) -> MessageType {
                match self {
                    Received::Frame(_) => MessageType::Frame,
                    $(Received::$v(_) => MessageType::$v),*
                }
            }

            /// The `seq` of the source frame it comes from.
            pub fn seq(&self) -> u64 {
                match self {
                    Received::Frame(f) => f.header().seq,
                    $(Received::$v(m) => m.seq),*
                }
            }
        }

        /// A message a stage made, of any type but a frame (only sources make frames).
        #[derive(Clone, Copy, Debug, PartialEq)]
        pub enum Made {
            $($v($t)),*
        }

        impl Made {
            pub fn as_received(&self) -> Received<'_> {
                match self {
                    $(Made::$v(m) => Received::$v(m)),*
                }
            }
        }

        $(
            impl Inbound for $t {
                const TYPE: MessageType = <$t as Message>::TYPE;
                type Ref<'a> = &'a $t;
                fn pick(r: Received<'_>) -> Option<&$t> {
                    match r {
                        Received::$v(m) => Some(m),
                        _ => None,
                    }
                }
            }
            impl Outbound for $t {
                fn made(self) -> Made {
                    Made::$v(self)
                }
            }
        )*
    };
}
crate::msg::with_message_types!(message_enums);

/// One frame a source made: its header (the engine sets `seq`) and how
/// long making it took, without waiting for it to be due.
#[derive(Clone, Copy, Debug)]
pub struct Produced {
    pub header: FrameHeader,
    pub work_ns: u64,
}

/// A source of frames: a camera, a video file, the synthetic renderer.
pub trait Source {
    /// Bytes of one frame (BGR8, `width * height * 3`).
    fn frame_len(&self) -> usize;
    /// The rate it releases frames at (0: as fast as they are taken).
    fn fps(&self) -> f64;
    /// What it is, as the device granted it (a camera's format).
    fn describe(&self) -> Option<String> {
        None
    }
    /// How long it runs when it does not end by itself (`None`: until it does, or is stopped).
    fn limit(&self) -> Option<Duration> {
        None
    }
    /// Writes frame `seq` into `pixels` (`frame_len` bytes, in place: a
    /// loaned shared-memory buffer in the engine); `None` at the end.
    fn next(&mut self, seq: u64, pixels: &mut [u8]) -> Processed<Produced>;
}

/// One step of a stage: the message to publish (`None`: nothing this time).
pub type Processed<M> = Result<Option<M>, StageError>;

/// How a stage or sink ends: what the run produced, if its result comes
/// from there.
pub type Ending = Result<Option<Box<dyn Outcome>>, StageError>;

/// A stage: one message in, at most one out.
pub trait Stage {
    type In: Inbound;
    type Out: Outbound;
    fn process(
        &mut self,
        input: <Self::In as Inbound>::Ref<'_>,
        ctx: &RunCtx,
    ) -> Processed<Self::Out>;
    /// How many messages it handled, if that is what its report should say
    /// it sent (a command node: commands handed to the arm, whatever it
    /// puts out); `None`: the messages it put out.
    fn sent(&self) -> Option<u64> {
        None
    }
    /// The stream ended (`complete`) or the run was stopped: what the run
    /// produced, if this stage is where its result comes from.
    fn finish(&mut self, _complete: bool, _ctx: &RunCtx) -> Ending {
        Ok(None)
    }
}

/// What a sink leaves at the end of a run, for its caller (who knows the
/// type: `<dyn Outcome>::downcast_ref`) and for the node's report.
pub trait Outcome: Any + Send + fmt::Debug {
    /// Adds what the report of a node should say of it (latency, trajectory).
    fn summarize(&self, summary: &mut NodeSummary);
}

impl dyn Outcome {
    pub fn downcast_ref<T: Outcome>(&self) -> Option<&T> {
        (self as &dyn Any).downcast_ref()
    }

    pub fn downcast<T: Outcome>(self: Box<Self>) -> Option<Box<T>> {
        (self as Box<dyn Any>).downcast().ok()
    }
}

/// A sink: takes the messages of its ports; at the end of the stream,
/// what the run produced.
pub trait Sink {
    /// One message from one of its ports.
    fn take(&mut self, m: Received<'_>, ctx: &RunCtx) -> Result<(), StageError>;
    /// Told the types of its connected inputs before the first message;
    /// says which one (an index into `connected`) the engine waits on — the
    /// others are taken as they come when it wakes. Default: the last.
    fn connect(&mut self, connected: &[MessageType]) -> usize {
        connected.len().saturating_sub(1)
    }
    /// Called after every wake-up, with each connected input's type and
    /// the messages lost on it so far (latest-only queues).
    fn idle(&mut self, _dropped: &[(MessageType, u64)], _ctx: &RunCtx) -> Result<(), StageError> {
        Ok(())
    }
    /// How many messages it put out (a view: frames shown); `None`: those it took.
    fn sent(&self) -> Option<u64> {
        None
    }
    /// The stream ended (`complete`), or the run was stopped before it did.
    fn finish(self: Box<Self>, complete: bool, ctx: &RunCtx) -> Ending;
}

/// The object-safe face of a [`Stage`], as the engine holds it.
pub trait AnyStage {
    fn input(&self) -> MessageType;
    fn output(&self) -> MessageType;
    /// Processes `m` (of [`AnyStage::input`]'s type).
    fn step(&mut self, m: Received<'_>, ctx: &RunCtx) -> Processed<Made>;
    /// See [`Stage::sent`].
    fn sent(&self) -> Option<u64>;
    /// See [`Stage::finish`].
    fn finish(&mut self, complete: bool, ctx: &RunCtx) -> Ending;
}

struct Typed<S>(S);

impl<S: Stage> AnyStage for Typed<S> {
    fn input(&self) -> MessageType {
        <S::In as Inbound>::TYPE
    }
    fn output(&self) -> MessageType {
        <S::Out as Message>::TYPE
    }
    fn step(&mut self, m: Received<'_>, ctx: &RunCtx) -> Processed<Made> {
        let ty = m.ty();
        let Some(item) = <S::In as Inbound>::pick(m) else {
            return Err(format!("a {ty} message on a {} input", <S::In as Inbound>::TYPE).into());
        };
        Ok(self.0.process(item, ctx)?.map(Outbound::made))
    }
    fn sent(&self) -> Option<u64> {
        self.0.sent()
    }
    fn finish(&mut self, complete: bool, ctx: &RunCtx) -> Ending {
        self.0.finish(complete, ctx)
    }
}

/// A node as the registry builds it.
pub enum Built {
    Source(Box<dyn Source>),
    Stage(Box<dyn AnyStage>),
    Sink(Box<dyn Sink>),
}

impl Built {
    pub fn stage<S: Stage + 'static>(s: S) -> Self {
        Built::Stage(Box::new(Typed(s)))
    }
    pub fn source<S: Source + 'static>(s: S) -> Self {
        Built::Source(Box::new(s))
    }
    pub fn sink<S: Sink + 'static>(s: S) -> Self {
        Built::Sink(Box::new(s))
    }
}
