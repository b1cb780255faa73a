//! Pipelines as files a user works with: `mimic check` validates one and
//! prints its graph, `mimic graph` draws it (Graphviz dot or Mermaid), and
//! `mimic run builtin:NAME --print` prints a built-in one to start from.

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};

use mimic::engine::{Mode, Pipeline, Queue, TransportKind};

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
    // One row per connection: a node with several inputs has several rows.
    for n in &p.nodes {
        let output = match n.kind.output() {
            Some(t) => format!("{} ({})", n.kind.output_name(), t.name()),
            None => "- (sink)".into(),
        };
        let rows: Vec<(String, &str, &str)> = if n.inputs.is_empty() {
            vec![("-".into(), "-", "-")]
        } else {
            n.inputs
                .iter()
                .map(|i| {
                    (
                        format!("{}.{}", i.node, i.output),
                        i.ty.name(),
                        queue(i.queue),
                    )
                })
                .collect()
        };
        for (k, (input, message, q)) in rows.iter().enumerate() {
            let (id, stage, m, out) = if k == 0 {
                (n.id.as_str(), n.kind.name(), mode(n.mode), output.as_str())
            } else {
                ("", "", "", "")
            };
            println!("{id:<10} {stage:<15} {input:<22} {message:<10} {q:<7} {m:<9} {out}");
        }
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
                for i in &n.inputs {
                    out.push_str(&format!(
                        "  {} -> {} [label={}];\n",
                        dot_id(&i.node),
                        dot_id(&n.id),
                        dot_id(&format!("{}, {}", i.ty.name(), queue(i.queue)))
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
                for i in &n.inputs {
                    out.push_str(&format!(
                        "  {} -- \"{}, {}\" --> {}\n",
                        i.node,
                        i.ty.name(),
                        queue(i.queue),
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
        Some(name) => mimic::engine::builtin::BUILTIN
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| t.to_string())
            .context("no such built-in pipeline")?,
        None => std::fs::read_to_string(spec).with_context(|| format!("reading {spec}"))?,
    };
    print!("{text}");
    Ok(())
}
