//! Pipelines as files a user works with: `mimic check` validates one and
//! prints its graph, `mimic graph` draws it (Graphviz dot or Mermaid), and
//! `mimic run builtin:NAME --print` prints a built-in one to start from.

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};

use mimic::pipeline::{Mode, Pipeline, Queue, TransportKind};

#[derive(Args)]
pub struct CheckArgs {
    /// Pipeline file (or builtin:mirror, builtin:replay, builtin:bench)
    pub pipeline: String,
    /// Check it with this node setting overridden: NODE.KEY=VALUE (repeatable)
    #[arg(long = "set", value_name = "NODE.KEY=VALUE")]
    pub sets: Vec<String>,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum GraphFormat {
    /// Graphviz (`dot -Tsvg`)
    Dot,
    /// Mermaid flowchart (renders in Markdown on most code hosts)
    Mermaid,
}

#[derive(Args)]
pub struct GraphArgs {
    /// Pipeline file (or builtin:mirror, builtin:replay, builtin:bench)
    pub pipeline: String,
    #[arg(long, value_enum, default_value = "dot")]
    pub format: GraphFormat,
}

fn load(spec: &str, sets: &[String]) -> Result<Pipeline> {
    let overrides = sets
        .iter()
        .map(|s| s.parse().map_err(anyhow::Error::new))
        .collect::<Result<Vec<_>>>()?;
    super::engine::load_pipeline(spec, &overrides)
}

fn queue(q: Queue) -> &'static str {
    match q {
        Queue::Latest => "latest",
        Queue::Fifo => "fifo",
    }
}

fn mode(m: Mode) -> &'static str {
    match m {
        Mode::Threads => "threads",
        Mode::Processes => "processes",
    }
}

/// The message type on the connection into `n` (its input's output type).
fn carried(n: &mimic::pipeline::Node) -> &'static str {
    n.kind.input().map_or("-", |t| t.name())
}

/// `mimic check`: validate, then the graph as a table.
pub fn cmd_check(a: CheckArgs) -> Result<()> {
    let p = load(&a.pipeline, &a.sets)?;
    println!(
        "{}: pipeline {:?} is valid: {} nodes, {} mode, {} transport between threads{}",
        p.path.display(),
        p.name,
        p.nodes.len(),
        mode(p.mode),
        match p.transport {
            TransportKind::Iceoryx2 => "iceoryx2",
            TransportKind::Crossbeam => "crossbeam",
        },
        p.arm
            .as_deref()
            .map(|f| format!(", arm {f}"))
            .unwrap_or_default()
    );
    println!(
        "{:<10} {:<15} {:<22} {:<10} {:<7} {:<9} output",
        "node", "stage", "input", "message", "queue", "mode"
    );
    for n in &p.nodes {
        let input = n
            .input
            .as_deref()
            .and_then(|i| p.node(i))
            .map(|u| format!("{}.{}", u.id, u.kind.output_name()))
            .unwrap_or_else(|| "-".into());
        let output = match n.kind.output() {
            Some(t) => format!("{} ({})", n.kind.output_name(), t.name()),
            None => "- (sink)".into(),
        };
        println!(
            "{:<10} {:<15} {:<22} {:<10} {:<7} {:<9} {output}",
            n.id,
            n.kind.name(),
            input,
            carried(n),
            if n.input.is_some() {
                queue(n.queue)
            } else {
                "-"
            },
            mode(n.mode),
        );
    }
    Ok(())
}

fn dot_id(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

/// `mimic graph`: dot or Mermaid on stdout.
pub fn cmd_graph(a: GraphArgs) -> Result<()> {
    let p = load(&a.pipeline, &[])?;
    let mut out = String::new();
    match a.format {
        GraphFormat::Dot => {
            out.push_str(&format!("digraph {} {{\n", dot_id(&p.name)));
            out.push_str("  rankdir=LR;\n  node [shape=box, fontname=\"Helvetica\"];\n");
            for n in &p.nodes {
                out.push_str(&format!(
                    "  {} [label={}];\n",
                    dot_id(&n.id),
                    dot_id(&format!("{}\\n{} ({})", n.id, n.kind.name(), mode(n.mode)))
                ));
            }
            for n in &p.nodes {
                if let Some(u) = &n.input {
                    out.push_str(&format!(
                        "  {} -> {} [label={}];\n",
                        dot_id(u),
                        dot_id(&n.id),
                        dot_id(&format!("{}, {}", carried(n), queue(n.queue)))
                    ));
                }
            }
            out.push_str("}\n");
        }
        GraphFormat::Mermaid => {
            out.push_str("flowchart LR\n");
            // Node ids are letters, digits, '_' and '-' (validated), which
            // Mermaid takes as they are.
            for n in &p.nodes {
                out.push_str(&format!(
                    "  {}[\"{}<br/>{} ({})\"]\n",
                    n.id,
                    n.id,
                    n.kind.name(),
                    mode(n.mode)
                ));
            }
            for n in &p.nodes {
                if let Some(u) = &n.input {
                    out.push_str(&format!(
                        "  {u} -- \"{}, {}\" --> {}\n",
                        carried(n),
                        queue(n.queue),
                        n.id
                    ));
                }
            }
        }
    }
    print!("{out}");
    Ok(())
}

/// `mimic run SPEC --print`: the pipeline's text (checked first), to copy.
pub fn print(spec: &str) -> Result<()> {
    load(spec, &[])?;
    let text = match spec.strip_prefix("builtin:") {
        Some(name) => mimic::pipeline::builtin::BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| t.to_string())
            .context("no such built-in pipeline")?,
        None => std::fs::read_to_string(spec).with_context(|| format!("reading {spec}"))?,
    };
    print!("{text}");
    Ok(())
}
