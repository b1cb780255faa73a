//! The node loops: one per role (source, stage, sink), for every stage kind.
//!
//! A node is one loop: wait for an input message (blocking, with a timeout
//! so a stop request is seen), hand it to its stage, publish what comes
//! out. Sources write frames straight into a loaned transport buffer —
//! shared memory with iceoryx2 — so a frame is never copied between
//! stages. The end of a stream travels as a message whose `seq` is
//! [`END_SEQ`]; each node forwards it and exits, so a finite source drains
//! the whole pipeline. Threads mode runs these loops on threads, processes
//! mode one per child process; nothing here knows which.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::engine::config::{Input, Node, Outlet, Pipeline, Queue};
use crate::engine::runtime::{NodeReport, RunError, RunOptions};
use crate::engine::stage::{
    AnyStage, Built, Made, Outcome, Received, RunCtx, Sink, Source, StageError, Stopped,
};
use crate::engine::transport::{
    self, Context, FramePublisher, FrameSample, FrameSubscriber, PortOptions, Publisher,
    Subscriber, Transport, TransportError,
};
use crate::msg::{FrameHeader, Message, MessageType};

/// `seq` of the message that ends a stream.
pub const END_SEQ: u64 = u64::MAX;

/// How long a node waits for input before looking at the stop flag.
pub(crate) const POLL: Duration = Duration::from_millis(50);

/// How long a sink with several inputs waits before looking after the
/// others (a view's frame left without its command) and at the stop flag.
const SINK_POLL: Duration = Duration::from_millis(20);

/// How long a stage that ended the run goes on taking what is still coming.
const DRAIN: Duration = Duration::from_secs(1);

/// The result of running one node.
pub struct NodeOutcome {
    pub report: NodeReport,
    pub sink: Option<Box<dyn Outcome>>,
}

/// The service of one outlet of `node`'s output. Services are named after
/// the run's domain too: two runs in one process (tests, a library user)
/// must not meet on the same services. The first outlet has the plain
/// name; a second queue policy on the same output gets a service of its own.
fn service(p: &Pipeline, run_id: &str, node: &str, outlet: &Outlet) -> String {
    let output = p.node(node).map(|n| n.kind.output_name()).unwrap_or("out");
    let output = match (outlet.index, outlet.queue) {
        (0, _) => output.to_string(),
        (_, Queue::Latest) => format!("{output}-latest"),
        (_, Queue::Fifo) => format!("{output}-fifo"),
    };
    let run = format!("{}-{}", p.name, run_id);
    transport::service_name(&run, node, &output)
        .unwrap_or_else(|_| format!("mimic/{run}/{node}.{output}"))
}

/// Frames and messages in flight per fifo connection: enough to ride out a
/// slow frame, small enough that a stalled reader blocks its writer soon.
const FIFO_DEPTH: usize = 16;

/// Frames in flight per fifo frame connection: each one is a whole frame of
/// shared memory per subscriber, so fewer than for small messages.
const FRAME_FIFO_DEPTH: usize = 4;

/// The port settings of an outlet, the same on both ends.
fn outlet_options(o: &Outlet, ty: MessageType) -> PortOptions {
    let base = match (o.queue, ty) {
        (Queue::Latest, _) => PortOptions::latest(),
        // A fifo writer waits for ever: in a batch job, a slow reader is normal.
        (Queue::Fifo, MessageType::Frame) => {
            PortOptions::fifo(FRAME_FIFO_DEPTH).with_fifo_timeout(None)
        }
        (Queue::Fifo, _) => PortOptions::fifo(FIFO_DEPTH).with_fifo_timeout(None),
    };
    base.with_max_subscribers(o.readers.max(base.max_subscribers))
}

/// A node's message output: one publisher per outlet, the control path's
/// first (outlets are in the order of their readers, and a view comes last).
struct Fanout<T: Message> {
    pubs: Vec<Publisher<T>>,
}

impl<T: Message> Fanout<T> {
    fn open(ctx: &Context, p: &Pipeline, run_id: &str, node: &str) -> Result<Self, TransportError> {
        let pubs = p
            .outlets(node)
            .iter()
            .map(|o| ctx.publisher::<T>(&service(p, run_id, node, o), &outlet_options(o, T::TYPE)))
            .collect::<Result<_, _>>()?;
        Ok(Self { pubs })
    }

    fn send(&mut self, m: T) -> Result<(), TransportError> {
        for p in &mut self.pubs {
            p.send(m)?;
        }
        Ok(())
    }

    fn send_end(&mut self) -> Result<(), TransportError> {
        let mut m = T::default();
        m.set_seq(END_SEQ);
        self.send(m)
    }
}

macro_rules! transport_enums {
    ($($v:ident: $t:ty),*) => {
        /// A message taken from an input, of any type.
        enum Got {
            Frame(FrameSample),
            $($v($t)),*
        }

        impl Got {
            fn received(&self) -> Received<'_> {
                match self {
                    Got::Frame(f) => Received::Frame(f),
                    $(Got::$v(m) => Received::$v(m)),*
                }
            }
        }

        /// One input connection of a node, of any type.
        enum Inlet {
            Frame(FrameSubscriber),
            $($v(Subscriber<$t>)),*
        }

        impl Inlet {
            fn open(ctx: &Context, p: &Pipeline, run_id: &str, input: &Input) -> Result<Self, TransportError> {
                let o = p.outlet_of(input);
                let (s, opts) = (service(p, run_id, &input.node, &o), outlet_options(&o, input.ty));
                Ok(match input.ty {
                    MessageType::Frame => Inlet::Frame(ctx.frame_subscriber(&s, &opts)?),
                    $(MessageType::$v => Inlet::$v(ctx.subscriber(&s, &opts)?)),*
                })
            }

            /// The next message, waiting up to `timeout` (`None`: not waiting).
            fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<Got>, TransportError> {
                Ok(match (self, timeout) {
                    (Inlet::Frame(s), Some(t)) => s.recv_timeout(t)?.map(Got::Frame),
                    (Inlet::Frame(s), None) => s.try_recv()?.map(Got::Frame),
                    $(
                        (Inlet::$v(s), Some(t)) => s.recv_timeout(t)?.map(Got::$v),
                        (Inlet::$v(s), None) => s.try_recv()?.map(Got::$v),
                    )*
                })
            }

            fn dropped(&self) -> u64 {
                match self {
                    Inlet::Frame(s) => s.dropped(),
                    $(Inlet::$v(s) => s.dropped()),*
                }
            }
        }

        /// A stage's output, of any message type.
        enum Outlets {
            $($v(Fanout<$t>)),*
        }

        impl Outlets {
            fn open(ctx: &Context, p: &Pipeline, run_id: &str, node: &str, ty: MessageType) -> Result<Self, RunError> {
                let tr = transport_err(node);
                Ok(match ty {
                    $(MessageType::$v => Outlets::$v(Fanout::open(ctx, p, run_id, node).map_err(tr)?),)*
                    MessageType::Frame => {
                        return Err(RunError::Other {
                            node: node.to_string(),
                            reason: "only a source writes frames".into(),
                        })
                    }
                })
            }

            fn send(&mut self, m: Made) -> Result<(), TransportError> {
                match (self, m) {
                    $((Outlets::$v(f), Made::$v(m)) => f.send(m),)*
                    // `AnyStage` makes only its output type.
                    _ => unreachable!("a stage made a message of another type than its output"),
                }
            }

            fn send_end(&mut self) -> Result<(), TransportError> {
                match self {
                    $(Outlets::$v(f) => f.send_end()),*
                }
            }
        }
    };
}
crate::msg::with_message_types!(transport_enums);

impl Got {
    fn seq(&self) -> u64 {
        self.received().seq()
    }

    fn is_end(&self) -> bool {
        self.seq() == END_SEQ
    }
}

/// A source's frame output: the first outlet's frames are written in place
/// (zero-copy); a second queue policy on the same output costs one copy per
/// frame into its own service.
struct FrameFanout {
    first: FramePublisher,
    more: Vec<FramePublisher>,
    any_latest: bool,
}

impl FrameFanout {
    fn open(
        ctx: &Context,
        p: &Pipeline,
        run_id: &str,
        node: &str,
        len: usize,
    ) -> Result<Self, TransportError> {
        let outlets = p.outlets(node);
        let mut pubs = outlets
            .iter()
            .map(|o| {
                ctx.frame_publisher(
                    &service(p, run_id, node, o),
                    &outlet_options(o, MessageType::Frame),
                    len,
                )
            })
            .collect::<Result<Vec<_>, _>>()?;
        let first = pubs.remove(0);
        Ok(Self {
            first,
            more: pubs,
            any_latest: outlets.iter().any(|o| o.queue == Queue::Latest),
        })
    }

    fn send(&mut self, mut loan: transport::FrameLoan) -> Result<(), TransportError> {
        let header = *loan.header();
        for extra in &mut self.more {
            extra.send_copy(header, loan.pixels_mut())?;
        }
        self.first.send(loan)
    }

    fn send_end(&mut self) -> Result<(), TransportError> {
        let end = FrameHeader {
            seq: END_SEQ,
            ..FrameHeader::default()
        };
        for p in std::iter::once(&mut self.first).chain(self.more.iter_mut()) {
            let loan = p.loan(end, 0)?;
            p.send(loan)?;
        }
        Ok(())
    }
}

/// The transport error of `node`, as the run reports it.
fn transport_err(node: &str) -> impl Fn(TransportError) -> RunError + Copy + '_ {
    move |source| RunError::Transport {
        node: node.to_string(),
        source,
    }
}

/// The stage error of `node`, or the stop it means.
pub(crate) fn stage_err(node: &str, e: StageError) -> RunError {
    if e.is::<Stopped>() {
        RunError::Stopped(node.to_string())
    } else {
        RunError::Stage {
            node: node.to_string(),
            source: e,
        }
    }
}

/// What every role's loop works with: the pipeline, the node, its
/// transport context, the run's options and what the stage is told.
#[derive(Clone, Copy)]
struct Env<'a> {
    p: &'a Pipeline,
    node: &'a Node,
    io: &'a Context,
    opts: &'a RunOptions,
    ctx: &'a RunCtx<'a>,
    /// Says the node's ports exist.
    signal_ready: &'a dyn Fn(),
}

impl Env<'_> {
    /// The node's connection from `input`.
    fn inlet(&self, input: &Input) -> Result<Inlet, RunError> {
        Inlet::open(self.io, self.p, &self.opts.run_id, input).map_err(transport_err(&self.node.id))
    }

    /// The node's output, of type `ty`.
    fn outlets(&self, ty: MessageType) -> Result<Outlets, RunError> {
        Outlets::open(self.io, self.p, &self.opts.run_id, &self.node.id, ty)
    }
}

/// Counts message `m` from `inlet` in: one more received, and what the
/// inlet lost so far if `m` is still in the warm-up. Its `seq`, and the
/// instant its handling starts.
fn count_in(report: &mut NodeReport, warmup: u64, m: &Got, inlet: &Inlet) -> (u64, Instant) {
    report.received += 1;
    let seq = m.seq();
    report.note_warmup_drops(warmup, seq, inlet.dropped());
    (seq, Instant::now())
}

/// Runs one node until its input ends or `opts.stop` is set. `ready` is set
/// once its ports exist.
pub fn run_node(
    p: &Pipeline,
    node: &Node,
    transport: Transport,
    opts: &RunOptions,
    ready: Option<&AtomicBool>,
) -> Result<NodeOutcome, RunError> {
    let tr = transport_err(&node.id);
    let mut report = NodeReport::new(node);
    if let Some(core) = p
        .nodes
        .iter()
        .position(|n| n.id == node.id)
        .and_then(|i| opts.cores.core_for(i))
    {
        crate::engine::affinity::pin_current_thread(core).map_err(|e| RunError::Other {
            node: node.id.clone(),
            reason: e.to_string(),
        })?;
    }
    let ctx = RunCtx::new(&node.id, opts);
    // Built first: a sink that cannot start (a view's port in use, an
    // unwritable output) fails before any frame flows.
    let built = p
        .catalog
        .build(p, node, opts)
        .map_err(|e| stage_err(&node.id, e))?;
    let io = Context::in_domain(transport, &node.id, transport::DEFAULT_DOMAIN).map_err(tr)?;
    let signal_ready = || {
        if let Some(r) = ready {
            r.store(true, Ordering::Release);
        }
    };
    let env = Env {
        p,
        node,
        io: &io,
        opts,
        ctx: &ctx,
        signal_ready: &signal_ready,
    };
    let sink = match built {
        Built::Source(src) => run_source(env, src, &mut report).map(|()| None)?,
        Built::Stage(stage) => run_stage(env, stage, &mut report)?,
        Built::Sink(sink) => run_sink(env, sink, &mut report)?,
    };
    Ok(NodeOutcome { report, sink })
}

fn run_source(env: Env, mut src: Box<dyn Source>, report: &mut NodeReport) -> Result<(), RunError> {
    let (p, node, io, opts) = (env.p, env.node, env.io, env.opts);
    let tr = transport_err(&node.id);
    report.note = src.describe();
    let len = src.frame_len();
    let mut publisher = FrameFanout::open(io, p, &opts.run_id, &node.id, len).map_err(tr)?;
    (env.signal_ready)();
    // Readers are started first and poll every POLL; give each a couple of
    // periods to notice this publisher and connect (iceoryx2 holds a fifo
    // publisher back only for subscribers that have connected), so the
    // first frames are not lost. Crossbeam connects at creation.
    if matches!(io.transport(), Transport::Ipc | Transport::Local) {
        std::thread::sleep(2 * POLL);
    }
    let limit = src.limit();
    let started = Instant::now();
    let mut seq = 0u64;
    while !opts.stopped() && limit.is_none_or(|l| started.elapsed() < l) {
        let mut loan = publisher
            .first
            .loan(FrameHeader::default(), len)
            .map_err(tr)?;
        // Decoded/rendered straight into the loaned buffer: written once,
        // never copied between stages.
        let made = match src.next(seq, loan.pixels_mut()) {
            Ok(m) => m,
            // The stream ends here; what came before is finished downstream.
            Err(e) if seq > 0 => {
                report.failure = Some(stage_err(&node.id, e).to_string());
                None
            }
            Err(e) => return Err(stage_err(&node.id, e)),
        };
        let Some(made) = made else { break };
        *loan.header_mut() = made.header;
        publisher.send(loan).map_err(tr)?;
        seq += 1;
        report.received += 1;
        report.sent += 1;
        if let Some(st) = &opts.status {
            st.frames_in.fetch_add(1, Ordering::Relaxed);
        }
        // Making the frame; not the wait for it to be due.
        report.served(opts.warmup, seq - 1, made.work_ns / 1000);
    }
    // On a latest-only connection the end marker would replace a last
    // frame not yet taken; it comes when the next frame would have.
    let fps = src.fps();
    if publisher.any_latest && !opts.stopped() && fps > 0.0 {
        std::thread::sleep(Duration::from_secs_f64(1.0 / fps.max(1.0)));
    }
    publisher.send_end().map_err(tr)
}

fn run_stage(
    env: Env,
    mut stage: Box<dyn AnyStage>,
    report: &mut NodeReport,
) -> Result<Option<Box<dyn Outcome>>, RunError> {
    let (node, opts, ctx) = (env.node, env.opts, env.ctx);
    let tr = transport_err(&node.id);
    let input = node
        .input_of(stage.input())
        .ok_or_else(|| RunError::Other {
            node: node.id.clone(),
            reason: format!("no {} input", stage.input()),
        })?;
    let mut inlet = env.inlet(input)?;
    let mut out = env.outlets(stage.output())?;
    (env.signal_ready)();
    let mut complete = false;
    loop {
        if ctx.ended_run() {
            // The stage ended the run: what is still on its way is taken,
            // not processed, for a moment (a source in this process stops
            // at once; one in another process once this node has ended).
            let until = Instant::now() + DRAIN;
            while Instant::now() < until {
                match inlet.recv(Some(POLL)).map_err(tr)? {
                    Some(m) if m.is_end() => break,
                    _ => {}
                }
            }
            out.send_end().map_err(tr)?;
            complete = true;
            break;
        }
        let Some(m) = inlet.recv(Some(POLL)).map_err(tr)? else {
            if opts.stopped() {
                break;
            }
            continue;
        };
        if m.is_end() {
            out.send_end().map_err(tr)?;
            complete = true;
            break;
        }
        let (seq, t0) = count_in(report, opts.warmup, &m, &inlet);
        let made = stage
            .step(m.received(), ctx)
            .map_err(|e| stage_err(&node.id, e))?;
        let us = t0.elapsed().as_micros() as u64;
        // A frame's shared memory goes back before the result is published.
        drop(m);
        if let (Some(st), Inlet::Frame(s)) = (&opts.status, &inlet) {
            st.dropped.store(s.dropped(), Ordering::Relaxed);
        }
        if let Some(m) = made {
            out.send(m).map_err(tr)?;
            report.sent += 1;
        }
        report.served(opts.warmup, seq, us);
    }
    report.dropped = inlet.dropped();
    if let Some(n) = stage.sent() {
        report.sent = n;
    }
    stage
        .finish(complete && (ctx.ended_run() || !opts.stopped()), ctx)
        .map_err(|e| stage_err(&node.id, e))
}

/// A sink's loop: it waits on the input [`Sink::wake_on`] names and takes
/// whatever else is waiting when it wakes; it ends when every input has.
fn run_sink(
    env: Env,
    mut sink: Box<dyn Sink>,
    report: &mut NodeReport,
) -> Result<Option<Box<dyn Outcome>>, RunError> {
    let (node, opts, ctx) = (env.node, env.opts, env.ctx);
    let tr = transport_err(&node.id);
    let se = |e| stage_err(&node.id, e);
    let mut inlets = node
        .inputs
        .iter()
        .map(|i| env.inlet(i))
        .collect::<Result<Vec<_>, _>>()?;
    let types: Vec<MessageType> = node.inputs.iter().map(|i| i.ty).collect();
    let wake = sink.connect(&types).min(inlets.len().saturating_sub(1));
    let poll = if inlets.len() > 1 { SINK_POLL } else { POLL };
    (env.signal_ready)();
    let mut ended = vec![false; inlets.len()];
    let mut dropped: Vec<(MessageType, u64)> = types.iter().map(|t| (*t, 0)).collect();
    // The input waited on: the wake input while it runs, else the first that does.
    let waited = |ended: &[bool]| {
        if !ended[wake] {
            Some(wake)
        } else {
            ended.iter().position(|e| !e)
        }
    };
    while !opts.stopped() {
        let Some(w) = waited(&ended) else { break };
        // The message woken for is held until what waits on the other
        // inputs is taken (a view gets a command's frame before the command).
        let mut woke = inlets[w].recv(Some(poll)).map_err(tr)?;
        let order = (0..inlets.len())
            .filter(|&i| i != w)
            .chain(std::iter::once(w));
        for i in order {
            let mut next = if i == w { woke.take() } else { None };
            loop {
                if ended[i] {
                    break;
                }
                let m = match next.take() {
                    Some(m) => m,
                    None => match inlets[i].recv(None).map_err(tr)? {
                        Some(m) => m,
                        None => break,
                    },
                };
                if m.is_end() {
                    ended[i] = true;
                    break;
                }
                let (seq, t0) = count_in(report, opts.warmup, &m, &inlets[i]);
                sink.take(m.received(), ctx).map_err(se)?;
                drop(m);
                report.sent += 1;
                report.served(opts.warmup, seq, t0.elapsed().as_micros() as u64);
            }
        }
        for (d, inlet) in dropped.iter_mut().zip(&inlets) {
            d.1 = inlet.dropped();
        }
        sink.idle(&dropped, ctx).map_err(se)?;
    }
    report.dropped = inlets.first().map(Inlet::dropped).unwrap_or(0);
    if let Some(n) = sink.sent() {
        report.sent = n;
    }
    let complete = ended.iter().all(|e| *e) && !opts.stopped();
    sink.finish(complete, ctx).map_err(se)
}
