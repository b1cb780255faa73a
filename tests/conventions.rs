//! The command line behaves like the tools users know: progress on a
//! terminal and none in a pipe, one exit status per outcome (0, 1, 2, 130),
//! Ctrl-C that keeps what was done, a closed stdout that is not an error,
//! pipeline files that can be checked and drawn, shell completions.
//!
//! Everything runs on the built-in synthetic clip (`mimic synth`): no data
//! beside the checkout is needed. No test measures time; the ones that
//! interrupt a command wait for a sign that it is under way first.

mod common;

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{
    assert_clear_failure, mimic, mimic_cmd, stderr, stdout, words, Child, Scratch, TIMEOUT,
};

fn synth(s: &Scratch, name: &str, seconds: &str, size: &str) {
    let o = mimic(
        &s.0,
        &["synth", "--seconds", seconds, "--size", size, "--out", name],
    );
    assert!(o.status.success(), "synth: {}", stderr(&o));
}

/// Waits (without a time limit of its own beyond [`TIMEOUT`]) until `cond`.
fn wait_for(what: &str, mut cond: impl FnMut() -> bool) {
    let t0 = Instant::now();
    while !cond() {
        assert!(t0.elapsed() < TIMEOUT, "never saw {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn assert_usage_error(o: &Output, needle: &str) {
    let err = stderr(o);
    assert_eq!(o.status.code(), Some(2), "usage error expected: {err}");
    assert!(err.starts_with("mimic: error: "), "{err}");
    assert!(err.contains(needle), "expected {needle:?} in: {err}");
    assert_eq!(err.lines().count(), 1, "one line expected: {err}");
}

fn has_ansi(b: &[u8]) -> bool {
    b.contains(&0x1b)
}

#[test]
fn replay_under_a_terminal_shows_a_bar_that_moves() {
    let s = Scratch::new("conv-bar");
    synth(&s, "clip.mp4", "10", "640x480");
    // `script` gives the command a pseudo-terminal and copies what it
    // draws to our pipe.
    let mimic = env!("CARGO_BIN_EXE_mimic");
    let mut cmd = Command::new("script");
    cmd.args([
        "-q",
        "-e",
        "-c",
        &format!("{mimic} replay clip.mp4 --detector skin --out r"),
        "/dev/null",
    ])
    .current_dir(&s.0)
    .env("MIMIC_LOG", "error")
    .env("TERM", "xterm");
    let o = Child::spawn(cmd).wait(TIMEOUT);
    let screen = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(o.status.success(), "{screen}{}", stderr(&o));
    // Every count the bar showed, in order.
    let counts: Vec<u64> = screen
        .split("/300 frames")
        .filter_map(|before| {
            let digits: String = before
                .chars()
                .rev()
                .take_while(|c| c.is_ascii_digit())
                .collect();
            digits.chars().rev().collect::<String>().parse().ok()
        })
        .collect();
    assert!(
        counts.iter().any(|&n| n > 0 && n < 300),
        "no count between 0 and 300 drawn before the end: {counts:?}\n{screen}"
    );
    assert!(
        counts.windows(2).all(|w| w[0] <= w[1]),
        "the count went back: {counts:?}"
    );
    assert!(screen.contains("frames           300"), "{screen}");
}

#[test]
fn with_stderr_piped_there_are_no_bars_and_no_colour() {
    let s = Scratch::new("conv-pipe");
    synth(&s, "clip.mp4", "2", "320x240");
    let mut c = mimic_cmd(
        &s.0,
        &["replay", "clip.mp4", "--detector", "skin", "--out", "r"],
    );
    // Plenty of log lines, which a terminal would get in colour.
    c.env_remove("MIMIC_LOG").env("RUST_LOG", "debug");
    let o = Child::spawn(c).wait(TIMEOUT);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("DEBUG"), "RUST_LOG is not honoured");
    assert!(
        !has_ansi(&o.stderr),
        "ANSI escapes in a pipe: {}",
        stderr(&o)
    );
    assert!(!has_ansi(&o.stdout));
    assert!(!stderr(&o).contains("frames/s eta"), "a bar in a pipe");
    // -q: errors only.
    let o = mimic(&s.0, &words("-q replay clip.mp4 --detector skin --out r"));
    assert!(o.status.success());
    assert_eq!(stderr(&o), "");
}

#[test]
fn exit_status_is_0_1_or_2() {
    let s = Scratch::new("conv-exit");
    let o = mimic(&s.0, &["arm"]);
    assert_eq!(o.status.code(), Some(0));
    let o = mimic(&s.0, &["replay", "missing.mp4", "--detector", "skin"]);
    assert_clear_failure(&o, "missing.mp4");
    assert_usage_error(&mimic(&s.0, &["replay"]), "VIDEO");
    assert_usage_error(&mimic(&s.0, &["frobnicate"]), "frobnicate");
    // Numbers out of range are named with their range, negative ones too.
    assert_usage_error(
        &mimic(&s.0, &["replay", "x.mp4", "--lambda", "-1"]),
        "'--lambda <LAMBDA>': must be a positive number, got -1",
    );
    assert_usage_error(
        &mimic(&s.0, &["synth", "--size", "640", "--out", "x.mp4"]),
        "WIDTHxHEIGHT",
    );
    assert_usage_error(
        &mimic(&s.0, &["synth", "--motion", "jump", "--out", "x.mp4"]),
        "possible values: wave, circle, figure8",
    );
    // Flags that contradict each other.
    assert_usage_error(
        &mimic(
            &s.0,
            &["mirror", "--source", "a.mp4", "--device", "/dev/video1"],
        ),
        "cannot be used with",
    );
    assert_usage_error(
        &mimic(
            &s.0,
            &[
                "record", "--source", "a.mp4", "--size", "320x240", "--out", "x.mp4",
            ],
        ),
        "cannot be used with",
    );
    // Help is not an error.
    let o = mimic(&s.0, &["replay", "--help"]);
    assert_eq!(o.status.code(), Some(0));
    assert!(stdout(&o).contains("Examples:"), "{}", stdout(&o));
    assert!(!s.path("x.mp4").exists());
}

/// Every command's `--help` ends with examples (the README says so): the
/// commands are read from `mimic --help`, so a new one is held to it too.
#[test]
fn every_command_help_has_examples() {
    let s = Scratch::new("conv-examples");
    let o = mimic(&s.0, &["--help"]);
    assert_eq!(o.status.code(), Some(0));
    let top = stdout(&o);
    let commands: Vec<String> = top
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .filter(|c| c != "help")
        .collect();
    assert!(commands.len() >= 18, "{commands:?} from\n{top}");
    let missing: Vec<&String> = commands
        .iter()
        .filter(|c| !stdout(&mimic(&s.0, &[c.as_str(), "--help"])).contains("\nExamples:\n"))
        .collect();
    assert!(missing.is_empty(), "no examples in the help of {missing:?}");
}

#[test]
fn a_closed_stdout_ends_quietly_with_0() {
    let s = Scratch::new("conv-epipe");
    // The reader is gone before mimic writes a line.
    let mut c = mimic_cmd(&s.0, &["completions", "bash"]);
    c.stdout(Stdio::piped()).stderr(Stdio::piped());
    let mut child = c.spawn().expect("start mimic");
    drop(child.stdout.take());
    let o = child.wait_with_output().expect("wait");
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(stderr(&o), "");
    // The documented case, through a shell pipeline.
    let mimic = env!("CARGO_BIN_EXE_mimic");
    let o = Command::new("bash")
        .args([
            "-c",
            &format!("set -o pipefail; {mimic} arm | head -1; {mimic} completions bash | head -1"),
        ])
        .current_dir(&s.0)
        .output()
        .expect("bash");
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
    assert!(stdout(&o).starts_with("# mimic arm file"), "{}", stdout(&o));
}

#[test]
fn ctrl_c_of_record_keeps_a_playable_file_and_exits_130() {
    let s = Scratch::new("conv-record");
    synth(&s, "long.mp4", "30", "320x240");
    let child = Child::spawn(mimic_cmd(
        &s.0,
        &words("record --source long.mp4 --seconds 30 --countdown 0 --out takes/rec.mp4"),
    ));
    // Under way: the recording's temporary file holds some frames.
    let partial = s.path(&format!("takes/rec.partial-{}.mp4", child.pid()));
    wait_for("frames being recorded", || {
        std::fs::metadata(&partial).is_ok_and(|m| m.len() > 20_000)
    });
    child.signal(libc::SIGINT);
    let o = child.wait(TIMEOUT);
    let (out, err) = (stdout(&o), stderr(&o));
    assert_eq!(o.status.code(), Some(130), "{out}{err}");
    assert!(err.starts_with("mimic: interrupted: the "), "{err}");
    assert!(!partial.exists(), "the temporary file is left");
    let frames: u64 = out
        .split("recorded ")
        .nth(1)
        .and_then(|t| t.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no frame count in: {out}"));
    assert!(frames > 0 && frames < 900, "{out}");
    // The file opens and has the frames recorded.
    let video = mimic::stages::source::file::VideoSource::open(
        &s.path("takes/rec.mp4"),
        mimic::stages::source::file::Trim::default(),
    )
    .expect("the recording opens");
    assert_eq!(video.info().frame_count, frames);
}

/// The hidden entries beside `dir` (staging directories of runs).
fn staging_beside(dir: &Path) -> Vec<String> {
    common::hidden_entries(dir.parent().unwrap())
}

#[test]
fn ctrl_c_of_replay_keeps_the_previous_result_and_exits_130() {
    let s = Scratch::new("conv-replay");
    synth(&s, "short.mp4", "2", "320x240");
    synth(&s, "long.mp4", "60", "640x480");
    let o = mimic(
        &s.0,
        &words("replay short.mp4 --detector skin --out runs/r"),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let before = std::fs::read(s.path("runs/r/trajectory.csv")).unwrap();

    let child = Child::spawn(mimic_cmd(
        &s.0,
        &words("replay long.mp4 --detector skin --out runs/r"),
    ));
    // Under way: its staging directory is there.
    let runs = s.path("runs");
    wait_for("the staging directory", || {
        !staging_beside(&runs.join("r")).is_empty()
    });
    child.signal(libc::SIGINT);
    let o = child.wait(TIMEOUT);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(130), "{err}");
    assert_eq!(
        err.trim_end(),
        "mimic: interrupted: nothing written; runs/r is as it was"
    );
    assert_eq!(staging_beside(&runs.join("r")), Vec::<String>::new());
    assert_eq!(
        std::fs::read(s.path("runs/r/trajectory.csv")).unwrap(),
        before,
        "the previous result changed"
    );
}

#[test]
fn ctrl_c_of_mirror_exits_130_after_its_report() {
    let s = Scratch::new("conv-mirror");
    synth(&s, "long.mp4", "60", "320x240");
    let child = Child::spawn(mimic_cmd(
        &s.0,
        &words("mirror --source long.mp4 --detector skin --out live"),
    ));
    let rows = s.path("live/trajectory.csv");
    wait_for("commands written", || {
        std::fs::metadata(&rows).is_ok_and(|m| m.len() > 2_000)
    });
    child.signal(libc::SIGINT);
    let o = child.wait(TIMEOUT);
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    assert!(stdout(&o).contains("end to end"), "{}", stdout(&o));
    assert_eq!(stderr(&o), "mimic: interrupted\n");
}

#[test]
fn errors_say_what_to_do_in_the_users_terms() {
    let s = Scratch::new("conv-errors");
    // An output directory that does not exist yet is made.
    let o = mimic(
        &s.0,
        &words("synth --seconds 1 --size 160x120 --out new/dir/c.mp4"),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(s.path("new/dir/c.mp4").is_file());

    // A clip with no hand: named, with what to try; mirror fails as replay does.
    common::write_video(&s.path("wall.mp4"), 320, 240, 30, |_, _| {});
    let o = mimic(
        &s.0,
        &["replay", "wall.mp4", "--detector", "skin", "--out", "o"],
    );
    assert_clear_failure(&o, "wall.mp4: no hand detected in any of 30 frames; try ");
    assert!(!stderr(&o).contains("node \""), "{}", stderr(&o));
    assert!(stderr(&o).contains("--detector") && stderr(&o).contains("--from/--to"));
    let o = mimic(
        &s.0,
        &["mirror", "--source", "wall.mp4", "--detector", "skin"],
    );
    assert_clear_failure(
        &o,
        "no command for the arm: no hand detected in 30 frames of wall.mp4",
    );

    // A missing serial port is found before the replay, not after it.
    let o = mimic(
        &s.0,
        &words("replay new/dir/c.mp4 --detector skin --out o --serial /dev/ttyMIMICNONE"),
    );
    assert_clear_failure(&o, "serial port /dev/ttyMIMICNONE does not exist");
    assert!(
        !s.path("o").exists(),
        "the replay ran before the port was checked"
    );

    // --seconds with --source plays that much of the file.
    let o = mimic(
        &s.0,
        &words("mirror --source new/dir/c.mp4 --seconds 0.5 --detector skin"),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let source_line = stdout(&o)
        .lines()
        .find(|l| l.starts_with("source "))
        .map(str::to_string)
        .unwrap_or_default();
    let frames: u64 = source_line
        .split_whitespace()
        .nth(2)
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!((1..=16).contains(&frames), "{source_line}");

    // The arm from the environment, named when it is bad.
    let o = common::mimic_env(&s.0, &["arm"], &[("MIMIC_ARM", "nope.toml".as_ref())]);
    assert_clear_failure(&o, "nope.toml");
}

#[test]
fn every_shipped_pipeline_checks_and_draws() {
    let s = Scratch::new("conv-check");
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("pipelines");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap().flatten() {
        let path = e.path();
        if path.extension().is_none_or(|x| x != "toml") {
            continue;
        }
        n += 1;
        let p = path.to_str().unwrap();
        let o = mimic(&s.0, &["check", p]);
        let out = stdout(&o);
        assert!(o.status.success(), "{p}: {}", stderr(&o));
        assert!(out.contains("is valid"), "{out}");
        assert!(out.contains("queue") && out.contains("message"), "{out}");
        let o = mimic(&s.0, &["graph", p]);
        assert!(o.status.success() && stdout(&o).starts_with("digraph "));
        assert!(stdout(&o).contains(" -> "), "{}", stdout(&o));
        let o = mimic(&s.0, &["graph", p, "--format", "mermaid"]);
        assert!(o.status.success() && stdout(&o).starts_with("flowchart LR"));
    }
    assert!(n >= 3, "pipelines/ has {n} files");
    // A built-in one printed is the shipped file, and checks as it is.
    let o = mimic(&s.0, &["run", "builtin:mirror", "--print"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        stdout(&o),
        std::fs::read_to_string(dir.join("mirror.toml")).unwrap()
    );
    std::fs::write(s.path("mine.toml"), stdout(&o)).unwrap();
    let o = mimic(&s.0, &["check", "mine.toml"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stdout(&o).contains("serial     commands        ik.commands            command    fifo"),
        "{}",
        stdout(&o)
    );
}

#[test]
fn each_bad_pipeline_of_the_corpus_is_refused_by_check() {
    let s = Scratch::new("conv-bad");
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pipelines/bad");
    let mut n = 0;
    for e in std::fs::read_dir(&dir).unwrap().flatten() {
        let path = e.path();
        let text = std::fs::read_to_string(&path).unwrap();
        let needle = text
            .lines()
            .next()
            .and_then(|l| l.strip_prefix("# expect: "))
            .unwrap_or_else(|| panic!("{}: no `# expect:` line", path.display()));
        let o = mimic(&s.0, &["check", path.to_str().unwrap()]);
        assert_clear_failure(&o, needle);
        assert!(stderr(&o).contains(path.file_name().unwrap().to_str().unwrap()));
        n += 1;
    }
    assert!(n >= 10, "{n} bad pipelines");
}

#[test]
fn completions_are_valid_shell() {
    let s = Scratch::new("conv-completions");
    let o = mimic(&s.0, &["completions", "bash"]);
    assert!(o.status.success(), "{}", stderr(&o));
    std::fs::write(s.path("mimic.bash"), &o.stdout).unwrap();
    let check = Command::new("bash")
        .args(["-n", s.path("mimic.bash").to_str().unwrap()])
        .output()
        .expect("bash");
    assert!(check.status.success(), "{}", stderr(&check));
    assert!(stdout(&o).contains("replay") && stdout(&o).contains("--detector"));
    for shell in ["zsh", "fish"] {
        let o = mimic(&s.0, &["completions", shell]);
        assert!(o.status.success() && o.stdout.len() > 1000, "{shell}");
    }
    assert_usage_error(&mimic(&s.0, &["completions", "tcsh"]), "possible values");
}
