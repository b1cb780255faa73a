//! The single-thread floor: a linear pipeline's stages called one after
//! another in one thread, with no transport between them.
//!
//! This is the least a frame can cost on this machine — the same stage
//! wrappers the engine runs, minus every hop, wake-up and context switch —
//! and the baseline the engine's modes are measured against (`mimic bench
//! --baseline`). The source is paced as in the engine; a frame that is
//! still being processed when the next is due delays that one (there is no
//! queue to drop from), so compare the floor at rates it keeps up with.

use std::time::Instant;

use crate::engine::config::{Node, Pipeline};
use crate::engine::node::stage_err;
use crate::engine::runtime::{Finished, NodeReport, RunError, RunOptions};
use crate::engine::stage::{AnyStage, Built, FrameRef, Made, Received, RunCtx, Sink};

/// The nodes of `p` from its source to its sink, if `p` is one chain.
fn chain(p: &Pipeline) -> Result<Vec<&Node>, RunError> {
    let not_linear = |reason: String| RunError::Other {
        node: p.name.clone(),
        reason: format!("the single-thread floor needs a linear pipeline: {reason}"),
    };
    let sources: Vec<&Node> = p.nodes.iter().filter(|n| n.inputs.is_empty()).collect();
    let [source] = sources.as_slice() else {
        return Err(not_linear(format!("{} sources", sources.len())));
    };
    let mut out = vec![*source];
    while let Some((next, _)) = p.readers_of(&out[out.len() - 1].id).next() {
        let readers = p.readers_of(&out[out.len() - 1].id).count();
        if readers > 1 || next.inputs.len() > 1 {
            return Err(not_linear(format!(
                "{:?} has {readers} readers",
                out[out.len() - 1].id
            )));
        }
        out.push(next);
    }
    if out.len() != p.nodes.len() {
        return Err(not_linear(
            "some nodes are not on the source's chain".into(),
        ));
    }
    Ok(out)
}

/// Whether `p` can run as the floor: one chain from its source to its sink.
pub fn check_linear(p: &Pipeline) -> Result<(), RunError> {
    chain(p).map(|_| ())
}

/// Runs `p` in this thread and reports per node as [`super::runtime::run_threads`] does.
pub fn run_sequential(p: &Pipeline, opts: &RunOptions) -> Result<Finished, RunError> {
    let nodes = chain(p)?;
    let other = |node: &Node, reason: String| RunError::Other {
        node: node.id.clone(),
        reason,
    };
    if let Some(core) = opts.cores.core_for(0) {
        crate::engine::affinity::pin_current_thread(core)
            .map_err(|e| other(nodes[0], e.to_string()))?;
    }
    let build = |n: &Node| p.catalog.build(p, n, opts).map_err(|e| stage_err(&n.id, e));
    let mut stages: Vec<Box<dyn AnyStage>> = Vec::new();
    let mut sink: Option<Box<dyn Sink>> = None;
    for (i, n) in nodes.iter().enumerate().skip(1) {
        match build(n)? {
            Built::Stage(s) => stages.push(s),
            Built::Sink(s) if i == nodes.len() - 1 => sink = Some(s),
            _ => {
                return Err(other(
                    n,
                    format!(
                        "stage {} cannot run in the sequential runner",
                        n.kind.name()
                    ),
                ))
            }
        }
    }
    let Built::Source(mut src) = build(nodes[0])? else {
        return Err(other(nodes[0], "the first node is not a source".into()));
    };
    let mut reports: Vec<NodeReport> = nodes.iter().map(|n| NodeReport::new(n)).collect();
    reports[0].note = src.describe();
    let ctxs: Vec<RunCtx> = nodes.iter().map(|n| RunCtx::new(&n.id, opts)).collect();
    let mut pixels = vec![0u8; src.frame_len()];
    let limit = src.limit();
    let started = Instant::now();
    let mut seq = 0u64;
    while !opts.stopped()
        && limit.is_none_or(|l| started.elapsed() < l)
        && !ctxs.iter().any(RunCtx::ended_run)
    {
        let Some(made) = src
            .next(seq, &mut pixels)
            .map_err(|e| stage_err(&nodes[0].id, e))?
        else {
            break;
        };
        seq += 1;
        let header = made.header;
        reports[0].received += 1;
        reports[0].sent += 1;
        reports[0].served(opts.warmup, header.seq, made.work_ns / 1000);
        let frame = FrameRef {
            header,
            pixels: &pixels,
        };
        let mut msg: Option<Made> = None;
        // Whether every stage passed something on (or there is none).
        let mut through = true;
        let mut i = 1;
        for stage in stages.iter_mut() {
            let input = input_of(&msg, &frame);
            let report = &mut reports[i];
            report.received += 1;
            let t0 = Instant::now();
            let out = stage
                .step(input, &ctxs[i])
                .map_err(|e| stage_err(&nodes[i].id, e))?;
            report.served(opts.warmup, header.seq, t0.elapsed().as_micros() as u64);
            i += 1;
            match out {
                Some(m) => {
                    report.sent += 1;
                    msg = Some(m);
                }
                None => {
                    through = false;
                    break;
                }
            }
        }
        // Every stage passed something on: the sink takes it (the frame
        // itself, for a sink right after the source).
        if let (Some(s), true) = (sink.as_mut(), through) {
            let input = input_of(&msg, &frame);
            let report = &mut reports[i];
            report.received += 1;
            let t0 = Instant::now();
            s.take(input, &ctxs[i])
                .map_err(|e| stage_err(&nodes[i].id, e))?;
            report.sent += 1;
            report.served(opts.warmup, header.seq, t0.elapsed().as_micros() as u64);
        }
    }
    let complete = !opts.stopped();
    let last = nodes.len() - 1;
    let mut outcome = None;
    for (i, stage) in stages.iter_mut().enumerate() {
        if let Some(n) = stage.sent() {
            reports[i + 1].sent = n;
        }
        let o = stage
            .finish(complete, &ctxs[i + 1])
            .map_err(|e| stage_err(&nodes[i + 1].id, e))?;
        outcome = outcome.or(o);
    }
    if let Some(s) = sink {
        let o = s
            .finish(complete, &ctxs[last])
            .map_err(|e| stage_err(&nodes[last].id, e))?;
        outcome = outcome.or(o);
    }
    Ok((reports, outcome))
}

/// What the next node takes: the last stage's message, or the frame when
/// no stage came before it.
fn input_of<'a>(msg: &'a Option<Made>, frame: &'a FrameRef) -> Received<'a> {
    match msg {
        None => Received::Frame(frame),
        Some(m) => m.as_received(),
    }
}
