//! The live view (`--view`), through the binary and in a real browser.
//!
//! * The command stream is the same with a view attached (and a viewer
//!   watching) as without: same trajectory, row for row.
//! * A port in use, a bad address, a viewer that goes away: one clear line,
//!   or the run goes on.
//! * In headless Chromium (Debian's `chromium` and `chromium-driver`, which
//!   `setup.sh` installs), spoken to over the W3C WebDriver protocol: the
//!   image updates where the hand moves, the readouts change, the arm drawn
//!   is the arm commanded (the tip found in the canvas's pixels against the
//!   forward kinematics of the angles in `trajectory.csv`); five pages at
//!   once, closed mid-stream, and stalled viewers that never read do not
//!   stall the pipeline. Screenshots are kept in `target/tmp/view/` for a
//!   person to look at. Without the browser the browser tests print why
//!   and skip (under `CI=true` that is a failure: `setup.sh` installs it).
//!
//! Every process runs under a timeout that fails the test with its output.

mod common;

// The simulated arm (simavr running the real firmware), for the
// acknowledged pulses.
#[path = "firmware/build.rs"]
mod build;
#[path = "firmware/harness.rs"]
mod harness;

use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use common::{mimic, mimic_cmd, Child, Scratch, TIMEOUT};
use serde_json::{json, Value};

/// The tests here run one at a time: each runs a live pipeline (and one a
/// browser) on a machine of two cores, and they would measure each other.
static ONE_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn serial() -> std::sync::MutexGuard<'static, ()> {
    ONE_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner())
}

/// A port free now (taken again by the test's own process a moment later).
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

/// Waits until something listens on `port`.
fn wait_listening(port: u16, limit: Duration) -> bool {
    let t0 = Instant::now();
    while t0.elapsed() < limit {
        if TcpStream::connect(("127.0.0.1", port)).is_ok() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    false
}

/// Starts `mimic args --view 127.0.0.1:PORT` (a free port) in the scratch
/// directory and waits until the view listens: the run and the port.
fn start_viewed(s: &Scratch, args: &[&str]) -> (Child, u16) {
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    let mut args = args.to_vec();
    args.extend(["--view", &addr]);
    let child = Child::spawn(mimic_cmd(&s.0, &args));
    assert!(
        wait_listening(port, Duration::from_secs(60)),
        "the view never listened"
    );
    (child, port)
}

/// [`start_viewed`] for `mimic mirror --source clip` with `extra` arguments.
fn mirror_viewed(s: &Scratch, clip: &Path, extra: &[&str]) -> (Child, u16) {
    let mut args = vec!["mirror", "--source", clip.to_str().unwrap()];
    args.extend(extra);
    start_viewed(s, &args)
}

/// A synthetic demonstration (`mimic synth`): a waving hand on a plain
/// background, so the frames differ where the hand moves.
fn clip(dir: &Path, seconds: u32) -> PathBuf {
    let out = dir.join("wave.mp4");
    let o = mimic(
        dir,
        &[
            "synth",
            "--motion",
            "wave",
            "--seconds",
            &seconds.to_string(),
            "--seed",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert!(o.status.success(), "{}", common::stderr(&o));
    out
}

/// The rows of a live `trajectory.csv` without the columns that are times
/// of this run (capture, emit, latency) or its name.
fn commands_of(csv: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(csv).unwrap_or_else(|e| panic!("{}: {e}", csv.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    let skip: Vec<usize> = ["capture_ns", "emit_ns", "latency_us", "run", "restart"]
        .iter()
        .filter_map(|c| header.iter().position(|h| h == c))
        .collect();
    assert_eq!(skip.len(), 5, "{header:?}");
    lines
        .map(|l| {
            l.split(',')
                .enumerate()
                .filter(|(i, _)| !skip.contains(i))
                .map(|(_, v)| v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect()
}

/// A WebSocket viewer in this process: reads `frames` frames then hangs up,
/// or reads until the server closes.
fn ws_viewer(port: u16, frames: Option<usize>) -> std::thread::JoinHandle<usize> {
    std::thread::spawn(move || {
        let t0 = Instant::now();
        let mut ws = loop {
            match tungstenite::client::connect(format!("ws://127.0.0.1:{port}/ws")) {
                Ok((ws, _)) => break ws,
                Err(_) if t0.elapsed() < Duration::from_secs(60) => {
                    std::thread::sleep(Duration::from_millis(50))
                }
                Err(e) => panic!("cannot connect a viewer: {e}"),
            }
        };
        let mut n = 0;
        while let Ok(m) = ws.read() {
            if m.is_binary() {
                n += 1;
                if frames.is_some_and(|f| n >= f) {
                    break;
                }
            }
        }
        n
    })
}

/// A `[[node]]` of a pipeline file: `id` running `stage` on `input` through
/// a `queue` queue.
fn node(id: &str, stage: &str, input: &str, queue: &str) -> String {
    format!("[[node]]\nid = \"{id}\"\nstage = \"{stage}\"\ninputs = [\"{input}\"]\nqueue = \"{queue}\"\n")
}

/// Every connection lossless, the clip as fast as it goes: the same commands
/// every run, whatever the machine is doing.
fn fifo_pipeline() -> String {
    let mut p = String::from(
        "name = \"viewtest\"\n[[node]]\nid = \"source\"\nstage = \"file\"\n[node.config]\nrealtime = false\n",
    );
    for (id, stage, input) in [
        ("detect", "detect", "source.frames"),
        ("outliers", "outlier_online", "detect.detections"),
        ("smooth", "spline_online", "outliers.detections"),
        ("map", "workspace_map", "smooth.points"),
        ("ik", "ik", "map.targets"),
        ("serial", "commands", "ik.commands"),
    ] {
        p += &node(id, stage, input, "fifo");
    }
    p
}

/// The trajectory of `mimic run` on the fifo pipeline, with or without a
/// view (and a viewer reading every frame it is sent).
fn run_fifo(s: &Scratch, clip: &Path, out: &str, mode: &str, view: bool) -> Vec<String> {
    let p = s.path("fifo.toml");
    std::fs::write(&p, fifo_pipeline()).unwrap();
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    let mut args = vec![
        "run".to_string(),
        p.display().to_string(),
        "--mode".into(),
        mode.into(),
        "--set".into(),
        format!("source.path={}", clip.display()),
        "--set".into(),
        format!("serial.out={}", s.path(out).display()),
    ];
    if view {
        args.extend(["--view".into(), addr]);
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let child = Child::spawn(mimic_cmd(&s.0, &args));
    let viewer = view.then(|| ws_viewer(port, None));
    let o = child.wait(TIMEOUT);
    assert!(o.status.success(), "{}", common::stderr(&o));
    if let Some(v) = viewer {
        let frames = v.join().expect("viewer");
        println!("{mode}: the viewer got {frames} frames");
        assert!(frames > 0, "the viewer saw nothing");
    }
    commands_of(&s.path(out).join("trajectory.csv"))
}

#[test]
fn a_view_does_not_change_the_command_stream() {
    let _one = serial();
    let s = Scratch::new("view-same");
    let clip = clip(&s.0, 4);
    for mode in ["threads", "processes"] {
        let without = run_fifo(&s, &clip, &format!("{mode}-plain"), mode, false);
        let with = run_fifo(&s, &clip, &format!("{mode}-view"), mode, true);
        assert_eq!(without.len(), 120, "{mode}: one command per frame");
        assert_eq!(with.len(), without.len(), "{mode}: rows");
        for (a, b) in without.iter().zip(&with) {
            assert_eq!(a, b, "{mode}: the view changed a command");
        }
        println!(
            "{mode}: {} commands identical with and without --view",
            with.len()
        );
    }
}

#[test]
fn bad_view_addresses_are_one_line_before_anything_runs() {
    let _one = serial();
    let s = Scratch::new("view-bad");
    let clip = clip(&s.0, 2);
    let c = clip.to_str().unwrap();
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let o = mimic(
        &s.0,
        &[
            "mirror",
            "--source",
            c,
            "--view",
            &format!("127.0.0.1:{port}"),
        ],
    );
    common::assert_clear_failure(&o, "cannot listen");
    assert!(
        common::stderr(&o).contains("--view HOST:PORT"),
        "{}",
        common::stderr(&o)
    );
    assert!(
        common::stdout(&o).is_empty(),
        "nothing ran: {}",
        common::stdout(&o)
    );
    let o = mimic(&s.0, &["mirror", "--source", c, "--view", "localhost"]);
    common::assert_clear_failure(&o, "--view \"localhost\" is not an address and port");
    let o = mimic(
        &s.0,
        &["mirror", "--source", c, "--view", "10.254.254.254:8080"],
    );
    common::assert_clear_failure(&o, "cannot listen");
    // A view node written in a pipeline file, on a port in use: its node
    // and the reason, before any frame flows.
    let p = s.path("v.toml");
    let look = node("look", "view", "source.frames", "latest");
    std::fs::write(
        &p,
        format!(
            "{}{look}[node.config]\naddr = \"127.0.0.1:{port}\"\n",
            fifo_pipeline()
        ),
    )
    .unwrap();
    let src = format!("source.path={c}");
    let o = mimic(&s.0, &["run", p.to_str().unwrap(), "--set", &src]);
    common::assert_clear_failure(&o, "node \"look\": view: cannot listen on");
    let o = mimic(
        &s.0,
        &[
            "run",
            p.to_str().unwrap(),
            "--set",
            &src,
            "--set",
            "look.addr=here",
        ],
    );
    common::assert_clear_failure(&o, "node \"look\": config: addr = \"here\"");
    drop(taken);
}

#[test]
fn viewers_that_hang_up_or_never_read_do_not_stop_the_run() {
    let _one = serial();
    let s = Scratch::new("view-hangup");
    let clip = clip(&s.0, 6);
    let out = s.path("run");
    let (child, port) = mirror_viewed(&s, &clip, &["--out", out.to_str().unwrap()]);
    // Three that never read a byte after the handshake (their socket
    // buffers fill, the server cuts them off), one that hangs up after five
    // frames and comes back for five more.
    let stalled: Vec<_> = (0..3)
        .map(|_| tungstenite::client::connect(format!("ws://127.0.0.1:{port}/ws")).unwrap())
        .collect();
    assert_eq!(ws_viewer(port, Some(5)).join().unwrap(), 5);
    assert_eq!(
        ws_viewer(port, Some(5)).join().unwrap(),
        5,
        "a viewer reconnects"
    );
    // A request that is not HTTP at all.
    let mut junk = TcpStream::connect(("127.0.0.1", port)).unwrap();
    junk.write_all(b"\x16\x03\x01 hello?\r\n\r\n").unwrap();
    let mut reply = String::new();
    let _ = junk.read_to_string(&mut reply);
    assert!(reply.starts_with("HTTP/1.1 400"), "{reply}");
    let o = child.wait(TIMEOUT);
    drop(stalled);
    assert!(o.status.success(), "{}", common::stderr(&o));
    let rows = commands_of(&out.join("trajectory.csv"));
    // The arm's path went on to the end of the clip: the stalled viewers
    // only lost frames of their own.
    let last: u64 = rows
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    println!(
        "{} commands, last for frame {last}; {}",
        rows.len(),
        common::stdout(&o)
    );
    assert!(last >= 170, "the commands stopped at frame {last} of 180");
    assert!(
        rows.len() >= 90,
        "only {} commands of 180 frames",
        rows.len()
    );
}

// ------------------------------------------------------------ browser

/// Finds `name` on the PATH.
fn which(name: &str) -> Option<PathBuf> {
    std::env::var_os("PATH")?
        .to_str()?
        .split(':')
        .map(|d| Path::new(d).join(name))
        .find(|p| p.is_file())
}

/// Headless Chromium under chromedriver, spoken to over W3C WebDriver.
struct Browser {
    _driver: Child,
    base: String,
    agent: ureq::Agent,
}

impl Browser {
    /// `None` (and why, printed) when Chromium or its driver is missing.
    fn start() -> Option<Self> {
        let (Some(chromium), Some(driver)) = (which("chromium"), which("chromedriver")) else {
            let why = "chromium or chromedriver not found (apt-get install chromium chromium-driver, as ./setup.sh does)";
            if std::env::var("CI").is_ok_and(|v| v == "true") {
                panic!("CI=true but the browser tests cannot run: {why}");
            }
            println!("skipped: {why}");
            return None;
        };
        let port = free_port();
        let mut cmd = std::process::Command::new(driver);
        cmd.arg(format!("--port={port}"));
        let child = Child::spawn(cmd);
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .http_status_as_error(false)
            .timeout_global(Some(Duration::from_secs(120)))
            .build()
            .into();
        let url = format!("http://127.0.0.1:{port}");
        let t0 = Instant::now();
        while agent.get(format!("{url}/status")).call().is_err() {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "chromedriver did not start"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        let mut b = Browser {
            _driver: child,
            base: String::new(),
            agent,
        };
        let caps = json!({"capabilities": {"alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": {
                "binary": chromium.to_str().unwrap(),
                "args": ["--headless=new", "--no-sandbox", "--disable-gpu",
                         "--disable-dev-shm-usage", "--window-size=1400,1050",
                         "--hide-scrollbars"]
            }
        }}});
        let r = b.post(&format!("{url}/session"), caps);
        let id = r["sessionId"]
            .as_str()
            .unwrap_or_else(|| panic!("no session: {r}"));
        b.base = format!("{url}/session/{id}");
        Some(b)
    }

    /// The `value` of a WebDriver reply.
    fn value(reply: Result<ureq::http::Response<ureq::Body>, ureq::Error>) -> Value {
        let mut r = reply.expect("webdriver");
        let v: Value = r
            .body_mut()
            .with_config()
            .limit(64 << 20)
            .read_json()
            .expect("webdriver json");
        v["value"].clone()
    }

    fn post(&self, url: &str, body: Value) -> Value {
        Self::value(self.agent.post(url).send_json(body))
    }

    fn get(&self, path: &str) -> Value {
        Self::value(self.agent.get(format!("{}{path}", self.base)).call())
    }

    fn cmd(&self, path: &str, body: Value) -> Value {
        self.post(&format!("{}{path}", self.base), body)
    }

    fn goto(&self, url: &str) {
        self.cmd("/url", json!({ "url": url }));
    }

    fn js(&self, script: &str) -> Value {
        self.cmd("/execute/sync", json!({ "script": script, "args": [] }))
    }

    /// Waits until `script` returns something truthy.
    fn wait_for(&self, script: &str, limit: Duration) -> Value {
        let t0 = Instant::now();
        loop {
            let v = self.js(script);
            if !(v.is_null() || v == json!(false)) {
                return v;
            }
            assert!(t0.elapsed() < limit, "timed out waiting for: {script}");
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    fn png(b64: &Value) -> Vec<u8> {
        use base64::Engine;
        base64::engine::general_purpose::STANDARD
            .decode(b64.as_str().expect("a screenshot"))
            .expect("base64")
    }

    fn screenshot(&self) -> Vec<u8> {
        Self::png(&self.get("/screenshot"))
    }

    fn element_screenshot(&self, css: &str) -> Vec<u8> {
        let e = self.cmd("/element", json!({"using": "css selector", "value": css}));
        let id = e
            .as_object()
            .and_then(|o| o.values().next())
            .and_then(|v| v.as_str())
            .unwrap_or_else(|| panic!("no element {css}: {e}"))
            .to_string();
        Self::png(&self.get(&format!("/element/{id}/screenshot")))
    }

    fn new_window(&self) -> String {
        let w = self.cmd("/window/new", json!({"type": "tab"}));
        w["handle"].as_str().expect("a window").to_string()
    }

    fn switch_to(&self, handle: &str) {
        self.cmd("/window", json!({ "handle": handle }));
    }

    fn close_window(&self) {
        let _ = self.agent.delete(format!("{}/window", self.base)).call();
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if !self.base.is_empty() {
            let _ = self.agent.delete(&self.base).call();
        }
    }
}

/// Where the screenshots are kept for a person to look at.
fn shots_dir() -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("view");
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A PNG's pixels (RGB order).
fn decode(png: &[u8]) -> image::RgbImage {
    image::load_from_memory(png).expect("a PNG").to_rgb8()
}

/// Share of pixels that changed by more than 40 (of 255) in any channel.
fn changed_share(a: &[u8], b: &[u8]) -> f64 {
    let (a, b) = (decode(a), decode(b));
    assert_eq!(a.dimensions(), b.dimensions());
    let (pa, pb) = (a.as_raw(), b.as_raw());
    let changed = pa
        .chunks(3)
        .zip(pb.chunks(3))
        .filter(|(x, y)| x.iter().zip(*y).any(|(p, q)| p.abs_diff(*q) > 40))
        .count();
    changed as f64 / (pa.len() / 3) as f64
}

/// The rows of `trajectory.csv` by `emit_frame`: `(theta1, theta2)`.
fn angles_by_frame(csv: &Path) -> std::collections::HashMap<u64, (f64, f64)> {
    let text = std::fs::read_to_string(csv).unwrap();
    let mut lines = text.lines();
    let h: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |n: &str| h.iter().position(|c| *c == n).unwrap();
    let (e, t1, t2) = (col("emit_frame"), col("theta1_deg"), col("theta2_deg"));
    lines
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            (
                v[e].parse().unwrap(),
                (v[t1].parse().unwrap(), v[t2].parse().unwrap()),
            )
        })
        .collect()
}

#[test]
fn the_page_in_chromium_follows_the_run() {
    let _one = serial();
    let Some(browser) = Browser::start() else {
        return;
    };
    let s = Scratch::new("view-browser");
    let clip = clip(&s.0, 20);
    let out = s.path("run");
    let (child, port) = mirror_viewed(&s, &clip, &["--out", out.to_str().unwrap()]);
    let page = format!("http://127.0.0.1:{port}/");
    browser.goto(&page);
    browser.wait_for(
        "return window.mimicView && mimicView.frames > 5 && mimicView.state && mimicView.state.paired && mimicView.state.theta_deg",
        Duration::from_secs(60),
    );
    let dir = shots_dir();

    // The image updates where the hand moves.
    let a = browser.element_screenshot("#cam");
    let ra = browser.js("return [mimicView.state.seq, document.getElementById('theta').textContent, document.getElementById('lat').textContent, document.getElementById('fps').textContent]");
    std::thread::sleep(Duration::from_millis(700));
    let b = browser.element_screenshot("#cam");
    let rb = browser.js("return [mimicView.state.seq, document.getElementById('theta').textContent, document.getElementById('lat').textContent, document.getElementById('fps').textContent]");
    let share = changed_share(&a, &b);
    println!(
        "camera image: {:.2} % of pixels changed in 0.7 s; readouts {ra} -> {rb}",
        share * 100.0
    );
    assert!(share > 0.002, "the image did not update ({share})");
    assert!(
        share < 0.5,
        "the whole image changed ({share}): not the hand moving"
    );
    // The readouts change.
    assert!(rb[0].as_u64() > ra[0].as_u64(), "seq {ra} -> {rb}");
    assert_ne!(ra[1], rb[1], "theta readout frozen");
    std::fs::write(dir.join("page.png"), browser.screenshot()).unwrap();

    // The arm drawn is the arm commanded: the red tip found in the canvas's
    // pixels sits at the forward kinematics of the angles the sink sent for
    // that frame (from trajectory.csv, after the run).
    let mut tips = Vec::new();
    for _ in 0..3 {
        let t = browser.js("return mimicView.findTip()");
        assert!(!t.is_null(), "no tip drawn");
        tips.push((
            t,
            browser.js("return [mimicView.hello.links_m, mimicView.armTransform.scale]"),
        ));
        std::thread::sleep(Duration::from_millis(400));
    }

    // Five pages at once, four of them closed again mid-stream; the first
    // page keeps updating.
    let first = browser.js("return window.name || 'first'");
    let _ = first;
    let main = browser.get("/window").as_str().unwrap().to_string();
    let mut others = Vec::new();
    for _ in 0..5 {
        let h = browser.new_window();
        browser.switch_to(&h);
        browser.goto(&page);
        others.push(h);
    }
    for h in &others {
        browser.switch_to(h);
        browser.wait_for(
            "return window.mimicView && mimicView.frames > 2",
            Duration::from_secs(60),
        );
    }
    let viewers = browser.js("return mimicView.state.viewers");
    println!("viewers with five more pages: {viewers}");
    assert!(viewers.as_u64() >= Some(6), "{viewers}");
    std::fs::write(dir.join("page-six-viewers.png"), browser.screenshot()).unwrap();
    for h in &others[1..] {
        browser.switch_to(h);
        browser.close_window();
    }
    browser.switch_to(&main);
    let before = browser.js("return mimicView.frames").as_u64().unwrap();
    std::thread::sleep(Duration::from_secs(1));
    let after = browser.js("return mimicView.frames").as_u64().unwrap();
    println!(
        "the first page showed {} frames in the second after the others closed",
        after - before
    );
    assert!(
        after > before + 5,
        "the first page stalled: {before} -> {after}"
    );
    std::fs::write(dir.join("page-end.png"), browser.screenshot()).unwrap();
    println!("screenshots in {}", dir.display());

    let o = child.wait(TIMEOUT);
    assert!(o.status.success(), "{}", common::stderr(&o));
    let angles = angles_by_frame(&out.join("trajectory.csv"));
    for (t, geo) in &tips {
        let st = &t["state"];
        let seq = st["command_seq"].as_u64().unwrap();
        let shown = (
            st["theta_deg"][0].as_f64().unwrap(),
            st["theta_deg"][1].as_f64().unwrap(),
        );
        let sent = angles[&seq];
        assert!(
            (shown.0 - sent.0).abs() < 0.01 && (shown.1 - sent.1).abs() < 0.01,
            "frame {seq}: page shows {shown:?}, the sink sent {sent:?}"
        );
        let (l1, l2) = (geo[0][0].as_f64().unwrap(), geo[0][1].as_f64().unwrap());
        let scale = geo[1].as_f64().unwrap();
        let (a1, a2) = (sent.0.to_radians(), (sent.0 + sent.1).to_radians());
        let fk = [l1 * a1.cos() + l2 * a2.cos(), l1 * a1.sin() + l2 * a2.sin()];
        let m = [t["m"][0].as_f64().unwrap(), t["m"][1].as_f64().unwrap()];
        let off_px = ((m[0] - fk[0]).powi(2) + (m[1] - fk[1]).powi(2)).sqrt() * scale;
        println!("frame {seq}: θ {sent:?}, tip drawn {off_px:.2} px from the forward kinematics");
        assert!(
            off_px < 2.0,
            "frame {seq}: the tip is drawn {off_px:.1} px off"
        );
    }
    // The largest distance between the tips drawn at the sampled moments:
    // on a periodic wave two samples may fall on the same place, all of
    // them only if the drawing is stuck.
    let tip = |k: usize| {
        [
            tips[k].0["m"][0].as_f64().unwrap(),
            tips[k].0["m"][1].as_f64().unwrap(),
        ]
    };
    let mut moved = 0.0f64;
    for a in 0..tips.len() {
        for b in a + 1..tips.len() {
            let (p, q) = (tip(a), tip(b));
            moved = moved.max(((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt());
        }
    }
    assert!(moved > 0.002, "the drawn arm did not move ({moved} m)");
}

/// How late each way of streaming shows a frame in Chromium: the page reads
/// the seq stamped into each frame off the screen every animation frame
/// and compares with its capture time. Prints the figures in the README.
#[test]
#[ignore = "a measurement: cargo test --release --test view -- --ignored --nocapture"]
fn latency_websocket_against_mjpeg() {
    let _one = serial();
    let Some(browser) = Browser::start() else {
        return;
    };
    let s = Scratch::new("view-latency");
    let clip = clip(&s.0, 40);
    let (child, port) = mirror_viewed(&s, &clip, &["--set", "view.stamp=true"]);
    for round in 0..2 {
        for stream in ["ws", "mjpeg"] {
            browser.goto(&format!("http://127.0.0.1:{port}/?measure&stream={stream}"));
            std::thread::sleep(Duration::from_secs(8));
            let v = browser.js("return mimicView.shownLatencyMs");
            let mut l: Vec<f64> = v
                .as_array()
                .unwrap()
                .iter()
                .filter_map(|x| x.as_f64())
                .collect();
            // The first second is the page starting.
            let skip = l.len() / 8;
            l.drain(..skip);
            l.sort_by(|a, b| a.total_cmp(b));
            let q = |p: f64| l[((l.len() - 1) as f64 * p) as usize];
            assert!(l.len() > 30, "{stream}: only {} frames shown", l.len());
            println!(
                "round {round} {stream:>5}: {} frames shown, capture -> on screen p50 {:.0} ms, p90 {:.0} ms, max {:.0} ms",
                l.len(),
                q(0.5),
                q(0.9),
                q(1.0)
            );
        }
    }
    drop(child);
}

// ------------------------------------------------------------ record --view

/// Every frame of a video, decoded.
fn frames_of(video: &Path) -> Vec<opencv::core::Mat> {
    let mut cap = mimic::video::Decoder::open(video)
        .unwrap_or_else(|e| panic!("{} does not open: {e}", video.display()));
    let mut out = Vec::new();
    loop {
        let mut m = opencv::core::Mat::default();
        if !cap.read(&mut m).unwrap_or(false) {
            break;
        }
        out.push(m);
    }
    out
}

/// Mean absolute difference of two images of one size, per channel value.
fn mean_diff(a: &opencv::core::Mat, b: &opencv::core::Mat) -> f64 {
    use opencv::prelude::*;
    let (pa, pb) = (a.data_bytes().unwrap(), b.data_bytes().unwrap());
    assert_eq!(pa.len(), pb.len());
    pa.iter()
        .zip(pb)
        .map(|(x, y)| x.abs_diff(*y) as f64)
        .sum::<f64>()
        / pa.len() as f64
}

/// No temporary recording left in `dir` (nothing half-written).
fn no_partials(dir: &Path) {
    let left: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains("partial"))
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn record_with_a_view_writes_what_record_without_one_does() {
    let _one = serial();
    let s = Scratch::new("view-record-same");
    let clip = clip(&s.0, 4);
    let c = clip.to_str().unwrap();
    let record = |out: &str, view: Option<u16>| {
        let mut args = vec!["record", "--source", c, "--countdown", "0", "--out", out];
        let addr = view.map(|p| format!("127.0.0.1:{p}"));
        if let Some(a) = &addr {
            args.extend(["--view", a.as_str()]);
        }
        let child = Child::spawn(mimic_cmd(&s.0, &args));
        let viewer = view.map(|p| ws_viewer(p, None));
        let o = child.wait(TIMEOUT);
        assert!(o.status.success(), "{}", common::stderr(&o));
        if let Some(v) = viewer {
            let n = v.join().expect("viewer");
            println!("the viewer got {n} frames");
            assert!(n > 0, "the viewer saw nothing");
        }
        common::stdout(&o)
    };
    let plain = record("plain.mp4", None);
    let viewed = record("viewed.mp4", Some(free_port()));
    println!("without: {plain}with: {viewed}");
    assert!(plain.contains("recorded 120 frames"), "{plain}");
    assert!(viewed.contains("recorded 120 frames"), "{viewed}");
    let (a, b) = (
        frames_of(&s.path("plain.mp4")),
        frames_of(&s.path("viewed.mp4")),
    );
    assert_eq!((a.len(), b.len()), (120, 120), "frames in the files");
    let worst = a
        .iter()
        .zip(&b)
        .map(|(x, y)| mean_diff(x, y))
        .fold(0.0f64, f64::max);
    println!("largest mean difference of a frame with and without --view: {worst}");
    assert!(worst < 0.5, "the view changed what was recorded ({worst})");
    no_partials(&s.0);
}

#[test]
fn record_view_on_a_port_in_use_or_a_bad_address_is_one_line_and_no_file() {
    let _one = serial();
    let s = Scratch::new("view-record-bad");
    let clip = clip(&s.0, 2);
    let c = clip.to_str().unwrap();
    let taken = TcpListener::bind("127.0.0.1:0").unwrap();
    let port = taken.local_addr().unwrap().port();
    let busy = format!("127.0.0.1:{port}");
    for (addr, needle) in [
        (busy.as_str(), "cannot listen"),
        (
            "localhost",
            "--view \"localhost\" is not an address and port",
        ),
        ("10.254.254.254:8080", "cannot listen"),
    ] {
        let o = mimic(
            &s.0,
            &[
                "record",
                "--source",
                c,
                "--countdown",
                "0",
                "--out",
                "x.mp4",
                "--view",
                addr,
            ],
        );
        common::assert_clear_failure(&o, needle);
        assert!(common::stdout(&o).is_empty(), "{}", common::stdout(&o));
        assert!(!s.path("x.mp4").exists(), "{addr}: a file was written");
        no_partials(&s.0);
    }
    drop(taken);
}

#[test]
fn the_record_page_in_chromium_counts_down_then_records() {
    let _one = serial();
    let Some(browser) = Browser::start() else {
        return;
    };
    let s = Scratch::new("view-record-browser");
    let clip = clip(&s.0, 12);
    let out = s.path("me.mp4");
    let (child, port) = start_viewed(
        &s,
        &[
            "record",
            "--source",
            clip.to_str().unwrap(),
            "--countdown",
            "3",
            "--seconds",
            "4",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    browser.goto(&format!("http://127.0.0.1:{port}/"));
    let dir = shots_dir();
    // The countdown: over the image, in the header, the recording's card.
    let cd = browser.wait_for(
        "const s = window.mimicView && mimicView.state; return s && s.record && s.record.state === 'countdown' && mimicView.frames > 2 && getComputedStyle(document.getElementById('countdown')).display === 'flex' && [document.getElementById('cdn').textContent, document.getElementById('rec').textContent]",
        Duration::from_secs(60),
    );
    println!("countdown shown: {cd}");
    let n: u32 = cd[0].as_str().unwrap().parse().unwrap();
    assert!((1..=3).contains(&n), "{cd}");
    assert!(cd[1].as_str().unwrap().starts_with("recording in "), "{cd}");
    std::fs::write(dir.join("record-countdown.png"), browser.screenshot()).unwrap();
    // Then the recording indicator, while the image goes on updating.
    let rec = browser.wait_for(
        "const s = mimicView.state; return s.record.state === 'recording' && s.record.frames > 10 && getComputedStyle(document.getElementById('countdown')).display === 'none' && document.getElementById('rec').textContent",
        Duration::from_secs(30),
    );
    println!("recording shown: {rec}");
    let text = rec.as_str().unwrap();
    assert!(
        text.starts_with("REC 00:0") && text.len() == "REC 00:00".len(),
        "{rec}"
    );
    let a = browser.element_screenshot("#cam");
    let fa = browser.js("return mimicView.state.record.frames");
    std::thread::sleep(Duration::from_millis(700));
    let b = browser.element_screenshot("#cam");
    let fb = browser.js("return mimicView.state.record.frames");
    let share = changed_share(&a, &b);
    println!(
        "camera image while recording: {:.2} % of pixels changed in 0.7 s; frames written {fa} -> {fb}",
        share * 100.0
    );
    assert!(share > 0.002, "the image did not update ({share})");
    assert!(fb.as_u64() > fa.as_u64(), "frames written {fa} -> {fb}");
    std::fs::write(dir.join("record-rec.png"), browser.screenshot()).unwrap();
    println!("screenshots in {}", dir.display());

    let o = child.wait(TIMEOUT);
    assert!(o.status.success(), "{}", common::stderr(&o));
    assert!(
        common::stdout(&o).contains("recorded 120 frames"),
        "{}",
        common::stdout(&o)
    );
    // The file plays: 4 s at 30 fps, and the countdown's frames are not in
    // it: its first frame is the clip's frame 90 (3 s at 30 fps), give or
    // take the pacing of one frame.
    let rec = frames_of(&out);
    assert_eq!(rec.len(), 120, "frames in {}", out.display());
    let src = frames_of(&clip);
    let (best, d) = (0..src.len().min(140))
        .map(|k| (k, mean_diff(&rec[0], &src[k])))
        .min_by(|x, y| x.1.total_cmp(&y.1))
        .unwrap();
    println!("the recording starts at the clip's frame {best} (mean difference {d:.2})");
    assert!((89..=91).contains(&best), "starts at frame {best}");
    no_partials(&s.0);
}

#[test]
fn the_page_draws_the_pulses_a_serial_arm_acknowledges() {
    let _one = serial();
    if harness::skip_without_firmware("the_page_draws_the_pulses_a_serial_arm_acknowledges") {
        return;
    }
    let Some(browser) = Browser::start() else {
        return;
    };
    let sim = harness::Sim::start();
    let s = Scratch::new("view-ack");
    let clip = clip(&s.0, 20);
    let (child, port) = mirror_viewed(&s, &clip, &["--serial", &sim.pty]);
    browser.goto(&format!("http://127.0.0.1:{port}/"));
    // The arm answers: its output pulses reach the page, and the green arm
    // is drawn where the angles of those pulses put it.
    let got = browser.wait_for(
        "const s = window.mimicView && mimicView.state; return s && s.ack && s.ack.theta_deg && s.ack.acked > 10 && mimicView.ackTip && getComputedStyle(document.getElementById('acklegend')).display !== 'none' && [s.ack, s.pulse_us, mimicView.ackTip, document.getElementById('pulsess').textContent]",
        Duration::from_secs(90),
    );
    println!("acknowledged: {got}");
    let ack = &got[0];
    let out = [
        ack["pulse_us"][0].as_u64().unwrap(),
        ack["pulse_us"][1].as_u64().unwrap(),
    ];
    assert!(
        out.iter().all(|p| (500..=2500).contains(p)),
        "pulses the arm outputs: {out:?}"
    );
    assert_eq!(ack["refused"], 0, "{ack}");
    assert!(
        got[3]
            .as_str()
            .unwrap()
            .contains(&format!("arm outputs {} / {}", out[0], out[1])),
        "{got}"
    );
    // The green tip sits at the forward kinematics of the acknowledged angles.
    let geo = browser
        .js("return [mimicView.hello.links_m, mimicView.state.ack.theta_deg, mimicView.ackTip.m]");
    let (l1, l2) = (geo[0][0].as_f64().unwrap(), geo[0][1].as_f64().unwrap());
    let (t1, t2) = (geo[1][0].as_f64().unwrap(), geo[1][1].as_f64().unwrap());
    let (a1, a2) = (t1.to_radians(), (t1 + t2).to_radians());
    let fk = [l1 * a1.cos() + l2 * a2.cos(), l1 * a1.sin() + l2 * a2.sin()];
    let m = [geo[2][0].as_f64().unwrap(), geo[2][1].as_f64().unwrap()];
    let off = ((m[0] - fk[0]).powi(2) + (m[1] - fk[1]).powi(2)).sqrt();
    assert!(off < 1e-6, "the acknowledged tip is {off} m off");
    std::thread::sleep(Duration::from_millis(500));
    std::fs::write(
        shots_dir().join("page-acknowledged.png"),
        browser.screenshot(),
    )
    .unwrap();
    std::fs::write(
        shots_dir().join("arm-acknowledged.png"),
        browser.element_screenshot("#armcard"),
    )
    .unwrap();
    let o = child.wait(TIMEOUT);
    assert!(o.status.success(), "{}", common::stderr(&o));
    drop(sim);
}
