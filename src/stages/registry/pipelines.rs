//! The pipeline validator (`engine::config`) with mimic's stages: ports
//! matched by type, the view attached by `--set view.…`, one arm, stage swaps.

use std::path::Path;

use crate::engine::config::*;
use crate::msg::MessageType;
use crate::stages::registry::*;

/// A `[[node]]` table: `id` running `stage`, reading `input` unless it is empty.
fn node(id: &str, stage: &str, input: &str) -> String {
    let mut t = format!("[[node]]\nid = \"{id}\"\nstage = \"{stage}\"\n");
    if !input.is_empty() {
        t += &format!("inputs = [\"{input}\"]\n");
    }
    t
}

/// A pipeline file: its name, then its nodes.
fn file(name: &str, nodes: &[String]) -> String {
    format!("\nname = \"{name}\"\n{}", nodes.concat())
}

/// The whole chain, from a synthetic source to the commands sink.
fn good() -> String {
    file(
        "t",
        &[
            node("source", "synthetic", "") + "[node.config]\nseconds = 1.0\n",
            node("detect", "detect", "source.frames") + "queue = \"latest\"\n",
            node("outliers", "outlier_online", "detect.detections"),
            node("smooth", "spline_online", "outliers.detections"),
            node("map", "workspace_map", "smooth.points"),
            node("ik", "ik", "map.targets"),
            node("sink", "commands", "ik.commands"),
        ],
    )
}

/// `text` as the pipeline file `p.toml` with `sets`; its error as it reads.
fn parse(text: &str, sets: &[Override]) -> Result<Pipeline, String> {
    Pipeline::parse(&CATALOG, text, Path::new("p.toml"), sets).map_err(|e| e.to_string())
}

fn err(text: &str) -> String {
    parse(text, &[]).err().unwrap_or_default()
}

#[test]
fn a_good_pipeline_is_ordered_sources_first() {
    let p = parse(&good(), &[]).unwrap();
    let ids: Vec<&str> = p.nodes.iter().map(|n| n.id.as_str()).collect();
    assert_eq!(
        ids,
        ["source", "detect", "outliers", "smooth", "map", "ik", "sink"]
    );
    assert_eq!(p.node("detect").unwrap().inputs[0].queue, Queue::Latest);
    assert_eq!(p.node("ik").unwrap().inputs[0].queue, Queue::Fifo);
    let readers: Vec<&str> = p.readers_of("ik").map(|(n, _)| n.id.as_str()).collect();
    assert_eq!(readers, ["sink"]);
}

const VIEW: &str = r#"
[[node]]
id = "view"
stage = "view"
inputs = ["source.frames", { from = "ik.commands", queue = "latest" }]
queue = "latest"
"#;

#[test]
fn a_node_reads_several_inputs_each_with_its_own_queue() {
    let text = format!("{}{VIEW}", good());
    let p = parse(&text, &[]).unwrap();
    let view = p.node("view").unwrap();
    assert_eq!(p.nodes.last().unwrap().id, "view", "after all it reads");
    let got: Vec<(&str, MessageType, Queue)> = view
        .inputs
        .iter()
        .map(|i| (i.node.as_str(), i.ty, i.queue))
        .collect();
    assert_eq!(
        got,
        [
            ("source", MessageType::Frame, Queue::Latest),
            ("ik", MessageType::Command, Queue::Latest)
        ]
    );
    // ik.commands: the sink's fifo and the view's latest-only are two
    // outlets; source.frames: detect and view share one (both latest).
    let o = p.outlets("ik");
    assert_eq!(o.len(), 2);
    assert_eq!((o[0].queue, o[0].readers, o[0].index), (Queue::Fifo, 1, 0));
    assert_eq!(
        (o[1].queue, o[1].readers, o[1].index),
        (Queue::Latest, 1, 1)
    );
    assert_eq!(p.outlet_of(&view.inputs[1]).index, 1);
    let o = p.outlets("source");
    assert_eq!((o.len(), o[0].readers), (1, 2));
    // An output nobody reads still has its one outlet.
    assert_eq!(p.outlets("view").len(), 1);
}

#[test]
fn bad_multi_input_files_name_node_and_reason() {
    let with = |inputs: &str| {
        err(&format!(
            "{}{}",
            good(),
            VIEW.replace(
                "inputs = [\"source.frames\", { from = \"ik.commands\", queue = \"latest\" }]",
                inputs,
            )
        ))
    };
    let e = with("inputs = [\"ik.commands\"]");
    assert!(
        e.contains("node \"view\": stage view needs an input carrying frame (its frames port)"),
        "{e}"
    );
    let e = with("inputs = [\"source.frames\", \"map.targets\"]");
    assert!(e.contains("node \"view\": input \"map.targets\" carries arm_point but stage view reads frame or detection or command"), "{e}");
    let e = with("inputs = [\"source.frames\", \"detect.detections\", \"outliers.detections\"]");
    assert!(e.contains("node \"view\": input \"outliers.detections\": stage view reads one detection input, and \"detect.detections\" is connected to it already"), "{e}");
    let e = with("inputs = [{ from = \"source.frames\", queue = \"newest\" }]");
    assert!(
        e.contains("node \"view\": input \"source.frames\": queue = \"newest\" is not"),
        "{e}"
    );
    let e = with("inputs = [{ form = \"source.frames\" }]");
    assert!(
        e.contains("node \"view\"") && e.contains("unknown field `form`"),
        "{e}"
    );
    let e = with("inputs = [3]");
    assert!(e.contains("node \"view\": input 3 must be"), "{e}");
    let e = err(&format!("{}{VIEW}", good()).replace("[[node]]\nid = \"view\"\nstage = \"view\"", "[[node]]\nid = \"view\"\nstage = \"view\"\n[node.config]\naddr = \"here\"\n[[node]]\nid = \"v2\"\nstage = \"view\""));
    assert!(e.contains("node \"view\": config: addr = \"here\""), "{e}");
}

#[test]
fn set_view_attaches_a_latest_only_view() {
    let set: Override = "view.addr=127.0.0.1:9000".parse().unwrap();
    let p = parse(&good(), &[set]).unwrap();
    let view = p.node("view").unwrap();
    assert_eq!(view.kind, StageKind::View.kind());
    let got: Vec<String> = view
        .inputs
        .iter()
        .map(|i| format!("{}.{} {:?}", i.node, i.output, i.queue))
        .collect();
    assert_eq!(
        got,
        [
            "source.frames Latest",
            "outliers.detections Latest",
            "ik.commands Latest",
            "sink.acks Latest"
        ]
    );
    match config_of(view).unwrap() {
        StageConfig::View(c) => assert_eq!(c.addr, "127.0.0.1:9000"),
        other => panic!("{other:?}"),
    }
    // The other connections are as the file says.
    assert_eq!(p.node("sink").unwrap().inputs[0].queue, Queue::Fifo);
    let bad: Override = "view.addr=nowhere".parse().unwrap();
    let e = parse(&good(), &[bad]).unwrap_err();
    assert!(
        e.contains("node \"view\": config: addr = \"nowhere\""),
        "{e}"
    );
    let bad: Override = "view.stage=ik".parse().unwrap();
    assert!(parse(&good(), &[bad]).is_err());
}

#[test]
fn each_bad_file_names_file_node_and_reason() {
    let e = err("name = \"t\"\nbogus = 1\n[[node]]\nid=\"a\"\nstage=\"synthetic\"\n");
    assert!(
        e.starts_with("p.toml: ") && e.contains("unknown field `bogus`"),
        "{e}"
    );
    assert!(
        err(&good().replace("stage = \"ik\"", "stage = \"teleport\""))
            .contains("node \"ik\": unknown stage \"teleport\"")
    );
    assert!(
        err(&good().replace("inputs = [\"map.targets\"]", "inputs = [\"mapp.targets\"]"))
            .contains("node \"ik\": input \"mapp.targets\": there is no node \"mapp\"")
    );
    assert!(
        err(&good().replace("inputs = [\"map.targets\"]", "inputs = [\"map.frames\"]"))
            .contains("has no output \"frames\"")
    );
    assert!(err(&good().replace(
        "inputs = [\"map.targets\"]",
        "inputs = [\"source.frames\"]\nqueue=\"fifo\""
    ))
    .contains("node \"ik\""));
    let e = err(&good().replace(
        "inputs = [\"ik.commands\"]",
        "inputs = [\"detect.detections\"]",
    ));
    assert!(e.contains("node \"sink\": input \"detect.detections\" carries detection but stage commands reads command"), "{e}");
    let e = err(&good().replace(
        "[node.config]\nseconds = 1.0",
        "[node.config]\nsecondz = 1.0",
    ));
    assert!(
        e.contains("node \"source\": config:") && e.contains("secondz"),
        "{e}"
    );
    let e = err(&good().replace(
        "inputs = [\"outliers.detections\"]",
        "inputs = [\"sink.nothing\"]",
    ));
    assert!(e.contains("node \"smooth\""), "{e}");
    assert!(
        err(&good().replace("id = \"map\"", "id = \"ik\"")).contains("node \"ik\": duplicate id")
    );
    assert!(err("name = \"t\"\n").contains("no [[node]] entries"));
}

#[test]
fn one_arm_for_the_whole_pipeline() {
    let arms = |p: &Pipeline| -> Vec<Option<String>> {
        p.nodes
            .iter()
            .filter(|n| n.kind.takes_arm())
            .map(|n| n.config.arm().map(str::to_string))
            .collect()
    };
    // `[arm] file` reaches the map, the IK and the sink.
    let with_arm = good().replacen(
        "name = \"t\"\n",
        "name = \"t\"\n[arm]\nfile = \"my.toml\"\n",
        1,
    );
    let p = parse(&with_arm, &[]).unwrap();
    assert_eq!(p.arm.as_deref(), Some("my.toml"));
    assert_eq!(arms(&p), vec![Some("my.toml".to_string()); 3]);
    // So does `--set arm.file=F` (what `--arm F` passes), over the file's.
    let set: Override = "arm.file=other.toml".parse().unwrap();
    let p = parse(&with_arm, &[set]).unwrap();
    assert_eq!(arms(&p), vec![Some("other.toml".to_string()); 3]);
    // Without one, all use the built-in arm.
    let p = parse(&good(), &[]).unwrap();
    assert_eq!(arms(&p), vec![None; 3]);
    // One node naming its own arm: an error before anything starts,
    // naming both nodes and both arms.
    let set: Override = "sink.arm=serial.toml".parse().unwrap();
    let e = parse(&good(), &[set]).unwrap_err();
    assert!(
        e.contains("different arms")
            && e.contains("\"map\" uses the built-in arm")
            && e.contains("\"sink\" uses \"serial.toml\""),
        "{e}"
    );
    let e = err(&with_arm.replace(
        "stage = \"ik\"\ninputs = [\"map.targets\"]",
        "stage = \"ik\"\ninputs = [\"map.targets\"]\n[node.config]\narm = \"x.toml\"",
    ));
    assert!(e.contains("node \"ik\"") && e.contains("differs"), "{e}");
    let set: Override = "arm.path=x.toml".parse().unwrap();
    let e = parse(&good(), &[set]).unwrap_err();
    assert!(e.contains("arm.file=PATH"), "{e}");
}

#[test]
fn a_cycle_is_found() {
    let cyc = file(
        "c",
        &[
            node("a", "outlier_online", "b.detections"),
            node("b", "outlier_online", "a.detections"),
        ],
    );
    assert!(
        err(&cyc).contains("p.toml: cycle through nodes a, b"),
        "{}",
        err(&cyc)
    );
}

#[test]
fn overrides_apply_and_are_checked() {
    let o: Override = "source.seconds=2.5".parse().unwrap();
    assert_eq!(o.value, toml::Value::Float(2.5));
    let s: Override = "sink.out=runs/x".parse().unwrap();
    assert_eq!(s.value, toml::Value::String("runs/x".into()));
    let p = parse(&good(), &[o]).unwrap();
    match config_of(p.node("source").unwrap()).unwrap() {
        StageConfig::Synthetic(c) => assert_eq!(c.seconds, 2.5),
        other => panic!("{other:?}"),
    }
    // Swapping a stage drops the old stage's config.
    let swap: Vec<Override> = ["source.stage=file", "source.path=clip.mp4"]
        .iter()
        .map(|s| s.parse().unwrap())
        .collect();
    let p = parse(&good(), &swap).unwrap();
    assert_eq!(p.node("source").unwrap().kind, StageKind::File.kind());
    let bad: Override = "nobody.x=1".parse().unwrap();
    let e = parse(&good(), &[bad]).unwrap_err();
    assert!(e.contains("has no node \"nobody\""), "{e}");
    assert!("justtext".parse::<Override>().is_err());
    let wrong: Override = "source.seconds=\"long\"".parse().unwrap();
    assert!(parse(&good(), &[wrong])
        .unwrap_err()
        .contains("node \"source\": config:"));
}
