//! The shipped pipeline files are valid, and bad ones are refused with the
//! file, the node and the reason.

use std::path::Path;

use mimic::engine::{Mode, Override, Pipeline};
use mimic::stages::StageKind;

fn shipped(name: &str) -> Pipeline {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("pipelines")
        .join(name);
    mimic::stages::registry::load_file(&p, &[]).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn shipped_pipelines_validate() {
    let m = shipped("mirror.toml");
    assert_eq!(
        m.nodes.first().map(|n| n.kind),
        Some(StageKind::Camera.kind())
    );
    assert_eq!(m.nodes.last().map(|n| n.id.as_str()), Some("serial"));
    let r = shipped("replay.toml");
    assert_eq!(
        r.nodes.last().map(|n| n.kind),
        Some(StageKind::BatchPlan.kind())
    );
    let b = shipped("bench.toml");
    assert_eq!(b.mode, Mode::Processes);
}

/// Every file in `pipelines/`, not only the ones named above, loads and
/// validates, and each is a built-in: `BUILTIN` embeds the files by name,
/// so a file added there without its `builtin:NAME` (or a built-in whose
/// file was renamed) is caught here.
#[test]
fn every_file_in_pipelines_loads_and_is_a_builtin() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines");
    let mut files: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .map(|p| p.file_stem().unwrap().to_string_lossy().into_owned())
        .collect();
    files.sort();
    for name in &files {
        shipped(&format!("{name}.toml"));
    }
    let mut builtins: Vec<&str> = mimic::engine::builtin::BUILTIN
        .iter()
        .map(|(n, _)| *n)
        .collect();
    builtins.sort();
    assert_eq!(
        files, builtins,
        "pipelines/ and the built-ins name different pipelines"
    );
}

#[test]
fn the_documented_overrides_exist() {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines");
    let sets: Vec<Override> = ["source.path=clip.mp4", "sink.out=runs/x"]
        .iter()
        .map(|s| s.parse().unwrap())
        .collect();
    mimic::stages::registry::load_file(&p.join("replay.toml"), &sets).unwrap();
    let serial: Override = "serial.port=/dev/ttyACM0".parse().unwrap();
    mimic::stages::registry::load_file(&p.join("mirror.toml"), &[serial]).unwrap();
}

#[test]
fn a_missing_file_is_named() {
    let e = mimic::stages::registry::load_file(Path::new("pipelines/nope.toml"), &[])
        .unwrap_err()
        .to_string();
    assert!(e.starts_with("pipelines/nope.toml: "), "{e}");
}
