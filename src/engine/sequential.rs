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

use opencv::core::Mat;
use opencv::prelude::*;

use crate::engine::config::{Node, Pipeline};
use crate::engine::runtime::{source_spec, NodeReport, RunError, RunOptions, SinkOutcome};
use crate::msg::{ArmPointMsg, CommandMsg, DetectionMsg, PathPointMsg};
use crate::stages::nodes::{DetectNode, IkNode, MapNode, OutlierNode, SplineNode};
use crate::stages::registry::StageConfig;
use crate::stages::sinks::CommandSink;

/// A message between two stages of the chain.
enum Msg {
    Detection(DetectionMsg),
    Point(PathPointMsg),
    Target(ArmPointMsg),
    Command(CommandMsg),
}

// A handful of these live for the whole run: their size does not matter.
#[allow(clippy::large_enum_variant)]
enum Step {
    Detect(DetectNode),
    Outlier(OutlierNode),
    Spline(SplineNode),
    Map(MapNode),
    Ik(IkNode),
    Sink(CommandSink),
}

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

/// Runs `p` in this thread and reports per node as [`crate::engine::runtime::run_threads`] does.
pub fn run_sequential(
    p: &Pipeline,
    opts: &RunOptions,
) -> Result<(Vec<NodeReport>, Option<SinkOutcome>), RunError> {
    let nodes = chain(p)?;
    let other = |node: &Node, reason: String| RunError::Other {
        node: node.id.clone(),
        reason,
    };
    if let Some(core) = opts.cores.core_for(0) {
        crate::engine::affinity::pin_current_thread(core)
            .map_err(|e| other(nodes[0], e.to_string()))?;
    }
    let ne = |node: &Node| {
        let id = node.id.clone();
        move |source| RunError::Node {
            node: id.clone(),
            source,
        }
    };
    let mut steps = Vec::with_capacity(nodes.len() - 1);
    for n in &nodes[1..] {
        steps.push(match &n.config {
            StageConfig::Detect(c) => Step::Detect(DetectNode::new(c).map_err(ne(n))?),
            StageConfig::OutlierOnline(c) => Step::Outlier(OutlierNode::new(c).map_err(ne(n))?),
            StageConfig::SplineOnline(c) => Step::Spline(SplineNode::new(c).map_err(ne(n))?),
            StageConfig::WorkspaceMap(c) => Step::Map(MapNode::new(c).map_err(ne(n))?),
            StageConfig::Ik(c) => Step::Ik(IkNode::new(c).map_err(ne(n))?),
            StageConfig::Commands(c) => {
                if !c.port.is_empty() {
                    return Err(other(
                        n,
                        "the floor runs dry; it does not drive an arm".into(),
                    ));
                }
                Step::Sink(
                    CommandSink::new(c, opts.warmup, &opts.tag()).map_err(|source| {
                        RunError::Sink {
                            node: n.id.clone(),
                            source,
                        }
                    })?,
                )
            }
            _ => {
                return Err(other(
                    n,
                    format!("stage {} cannot run in the floor", n.kind.name()),
                ))
            }
        });
    }
    let spec = source_spec(&nodes[0].config).map_err(|r| other(nodes[0], r))?;
    let mut src = crate::stages::source::paced::open(&spec).map_err(|source| RunError::Source {
        node: nodes[0].id.clone(),
        source,
    })?;
    let info = src.info();
    let mut reports: Vec<NodeReport> = nodes.iter().map(|n| NodeReport::new(n)).collect();
    let mut frame = Mat::default();
    let mut seq = 0u64;
    let mut lag = 0u32;
    while !opts.stopped() {
        let Some(c) = src.next(&mut frame).map_err(|source| RunError::Source {
            node: nodes[0].id.clone(),
            source,
        })?
        else {
            break;
        };
        if frame.cols() != info.width || frame.rows() != info.height || !frame.is_continuous() {
            return Err(other(nodes[0], "the source changed frame size".into()));
        }
        let header = c.header(seq, &info);
        seq += 1;
        reports[0].received += 1;
        reports[0].sent += 1;
        reports[0].served(opts.warmup, header.seq, c.work_ns / 1000);
        let pixels = frame.data_bytes().map_err(|e| other(nodes[0], e.message))?;
        let mut msg: Option<Msg> = None;
        for (i, step) in steps.iter_mut().enumerate() {
            let node = nodes[i + 1];
            let report = &mut reports[i + 1];
            report.received += 1;
            let t0 = Instant::now();
            // What the step passes on, and whether it consumed its input (a sink).
            let (out, consumed) = match (step, msg.take()) {
                (Step::Detect(s), None) => (
                    Some(Msg::Detection(
                        s.process(&header, pixels).map_err(|e| ne(node)(e))?,
                    )),
                    false,
                ),
                (Step::Outlier(s), Some(Msg::Detection(m))) => {
                    (Some(Msg::Detection(s.process(m))), false)
                }
                (Step::Spline(s), Some(Msg::Detection(m))) => (
                    s.process(m).map_err(|e| ne(node)(e))?.map(Msg::Point),
                    false,
                ),
                (Step::Map(s), Some(Msg::Point(m))) => (
                    Some(Msg::Target(s.process(m).map_err(|e| ne(node)(e))?)),
                    false,
                ),
                (Step::Ik(s), Some(Msg::Target(m))) => (s.process(m).map(Msg::Command), false),
                (Step::Sink(s), Some(Msg::Command(m))) => {
                    lag = (m.frame - m.track.point_frame) as u32;
                    s.push(&m).map_err(|source| RunError::Sink {
                        node: node.id.clone(),
                        source,
                    })?;
                    (None, true)
                }
                _ => {
                    return Err(other(
                        node,
                        "its input is not what the previous stage makes".into(),
                    ))
                }
            };
            let us = t0.elapsed().as_micros() as u64;
            report.served(opts.warmup, header.seq, us);
            if consumed {
                report.sent += 1;
            }
            match out {
                Some(m) => {
                    report.sent += 1;
                    msg = Some(m);
                }
                None => break,
            }
        }
    }
    let sink = match steps.pop() {
        Some(Step::Sink(s)) => {
            let mut stats = s.stats.clone();
            stats.finish();
            let node = nodes[nodes.len() - 1];
            let trajectory = s.finish().map_err(|source| RunError::Sink {
                node: node.id.clone(),
                source,
            })?;
            Some(SinkOutcome::Live {
                stats: Box::new(stats),
                lag_frames: lag,
                trajectory,
            })
        }
        _ => None,
    };
    Ok((reports, sink))
}
