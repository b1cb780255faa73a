//! Faces: the skin-coloured object most often in view besides the hand.
//!
//! A frontal face is one large skin blob. A hand touching it merges with it
//! into one blob whose free end is the top of the head, and a still face
//! next to a still hand looks as hand-like as the hand. OpenCV's bundled
//! frontal-face Haar cascade (Debian package `opencv-data`) finds such faces
//! on the small grey working image, where one search costs several times the
//! rest of the detector: the whole image is searched every [`SEARCH_PERIOD`]
//! frames, a held face is looked for again near where it was every
//! [`FACE_PERIOD`] frames, and a face it stops finding is held for
//! [`FACE_HOLD`] runs (a hand in front of the face is exactly when it misses).
//!
//! [`suppress`] removes skin pixels inside each face's ellipse that have not
//! moved recently: the face goes, a hand passing in front of it stays.
//! Without the XML the detector works as before (one warning, no faces).

use std::path::Path;

use opencv::core::{Mat, Rect};
use opencv::prelude::*;

use super::cascade::{CascadeDetector, CascadeHit};
use super::DetectError;

/// Where Debian's `opencv-data` puts the cascade ([`super::DetectConfig`]'s default).
pub const DEFAULT_FACE_CASCADE: &str =
    "/usr/share/opencv4/haarcascades/haarcascade_frontalface_default.xml";

/// Frames between searches of the whole image. One search of a 320x240
/// working image costs 12–16 ms here (a compiler running on the other core),
/// several times the rest of the detector: every 60 frames (2 s at 30 fps)
/// it adds about 0.2 ms per frame, and a face entering the view is masked
/// within 2 s.
pub const SEARCH_PERIOD: u64 = 60;
/// Frames between looks for a held face in a window around it (a few % of
/// the image: a fraction of a millisecond). A face moves little in half a
/// second.
pub const FACE_PERIOD: u64 = 15;
/// Runs a face is kept without being found again (2 s at 30 fps): the
/// cascade misses a face the hand covers.
pub const FACE_HOLD: u32 = 4;
/// The window around a held face, in face widths beyond its box on each side.
const ROI_MARGIN: f64 = 0.5;
/// Smallest face looked for in that window, relative to the held face.
const ROI_MIN_SIZE: f64 = 0.7;
/// The cascade's own window (24 px for the frontal-face cascades).
const MIN_WINDOW: i32 = 24;
/// Smallest face searched, as a fraction of the working image's shorter
/// side. Faces that matter are large (on the dev clips 22–36 %); the
/// smallest scales cost most.
const MIN_FACE_FRAC: f64 = 0.15;
/// Cascade scale step. 1.2 finds every face the finer 1.1 finds on the dev
/// clips (all of akstheme's, volctl's, 61 of 64 of huytung_1hand's sampled
/// frames) at half the cost.
const SCALE_STEP: f64 = 1.2;
/// The ellipse masked around a cascade box, in box widths: the box spans
/// brows to mouth; the ellipse reaches the forehead above and the chin below.
const ELLIPSE_HALF_WIDTH: f64 = 0.6;
const ELLIPSE_HALF_HEIGHT: f64 = 0.8;
const ELLIPSE_SHIFT_DOWN: f64 = 0.0;
/// The neck ellipse, in box sizes: from the chin to below the collar.
/// huytung_volctl acquired its neck at frame 4 before; with the other
/// mechanisms in place the neck changes its median by 0.04 % only.
const NECK_CENTRE_DOWN: f64 = 1.4;
const NECK_HALF_WIDTH: f64 = 0.4;
const NECK_HALF_HEIGHT: f64 = 0.5;
/// Motion history (255 = moved this frame, −32 per still frame) above which
/// a skin pixel in a face counts as moving: it moved in the last few frames.
const MOVING: u8 = 128;
/// Least skin fraction of a face's ellipse. Faces on the dev clips are
/// 45–80 % skin (hair, eyes, glasses and a hand-lit side are not); a false
/// hit on a shirt about 2 %.
pub const MIN_FACE_SKIN: f64 = 0.25;

/// A face box in working-image pixels (top-left corner and size).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Face {
    pub x: f64,
    pub y: f64,
    pub w: f64,
    pub h: f64,
}

impl Face {
    /// The masked ellipse: centre and half-axes.
    pub fn ellipse(&self) -> (f64, f64, f64, f64) {
        (
            self.x + 0.5 * self.w,
            self.y + (0.5 + ELLIPSE_SHIFT_DOWN) * self.h,
            ELLIPSE_HALF_WIDTH * self.w,
            ELLIPSE_HALF_HEIGHT * self.h,
        )
    }

    /// The neck's ellipse below the face: the skin left below a masked
    /// face is otherwise an isolated, breathing blob that looks like a palm.
    pub fn neck(&self) -> (f64, f64, f64, f64) {
        (
            self.x + 0.5 * self.w,
            self.y + NECK_CENTRE_DOWN * self.h,
            NECK_HALF_WIDTH * self.w,
            NECK_HALF_HEIGHT * self.h,
        )
    }

    /// Whether the point (working pixels) lies in the masked face or neck.
    pub fn contains(&self, x: f64, y: f64) -> bool {
        [self.ellipse(), self.neck()]
            .iter()
            .any(|&(cx, cy, ax, ay)| ((x - cx) / ax).powi(2) + ((y - cy) / ay).powi(2) <= 1.0)
    }

    fn overlaps(&self, o: &Face) -> bool {
        let (ax, ay) = (self.x + 0.5 * self.w, self.y + 0.5 * self.h);
        let (bx, by) = (o.x + 0.5 * o.w, o.y + 0.5 * o.h);
        (ax - bx).abs() < 0.5 * (self.w + o.w) && (ay - by).abs() < 0.5 * (self.h + o.h)
    }
}

/// A square face box from a cascade hit in a window at (`x0`, `y0`).
fn face_of(hit: &CascadeHit, x0: i32, y0: i32) -> Face {
    Face {
        x: hit.x - hit.radius + x0 as f64,
        y: hit.y - hit.radius + y0 as f64,
        w: 2.0 * hit.radius,
        h: 2.0 * hit.radius,
    }
}

/// The faces in view, from a periodically run cascade.
///
/// The whole-image searches run on a thread of their own, at the lowest
/// priority: one costs several times the rest of the detector's frame, and
/// run in line it was the skin path's latency tail (`mimic bench`, Zen 5:
/// the detect stage's p99 6.7 ms against a p50 of 1.3 ms, one frame in
/// 60). Such a search, asked for at one [`update`](Self::update), is taken
/// in at the next: the thread's answer, waited for up to [`WAIT`] (it is
/// always there at a camera's rate; a replay at full speed may wait a
/// little), or else this thread's own search of the same image with a
/// second cascade, which finds the same faces. So those faces are one frame
/// old, a replay's outputs do not depend on how fast the thread was, and a
/// busy machine that leaves the thread no time costs at most [`WAIT`] a
/// search. The first frame's search and the cheap looks around held faces
/// run here, at once.
pub struct FaceTracker {
    search: Option<Search>,
    frame: u64,
    /// Held faces with the number of runs since each was last found.
    faces: Vec<(Face, u32)>,
    out: Vec<Face>,
}

/// A search: the whole image, or windows around the faces held.
struct Request {
    grey: Mat,
    /// The faces to look for again; empty: search the whole image.
    held: Vec<Face>,
}

/// The cascade and its buffers.
struct Searcher {
    cascade: CascadeDetector,
    /// A copy of the window searched around a held face.
    window: Mat,
}

impl Searcher {
    fn run(&mut self, r: &Request) -> Result<Vec<Face>, DetectError> {
        self.run_on(&r.grey, &r.held)
    }

    /// Searches `grey` whole (`held` empty) or in windows around `held`.
    fn run_on(&mut self, grey: &Mat, held: &[Face]) -> Result<Vec<Face>, DetectError> {
        let c = &mut self.cascade;
        let (w, h) = (grey.cols().max(1), grey.rows().max(1));
        let mut found = Vec::new();
        if held.is_empty() {
            // The cascade sizes its search by the image height.
            c.min_size_frac = MIN_FACE_FRAC * w.min(h) as f64 / h as f64;
            let hits = c.detect(grey)?;
            found.extend(hits.iter().map(|hit| face_of(hit, 0, 0)));
            return Ok(found);
        }
        for f in held {
            let m = ROI_MARGIN * f.w;
            let x0 = ((f.x - m).floor() as i32).clamp(0, w);
            let y0 = ((f.y - m).floor() as i32).clamp(0, h);
            let x1 = ((f.x + f.w + m).ceil() as i32).clamp(0, w);
            let y1 = ((f.y + f.h + m).ceil() as i32).clamp(0, h);
            if x1 - x0 < MIN_WINDOW || y1 - y0 < MIN_WINDOW {
                continue;
            }
            let roi = Rect::new(x0, y0, x1 - x0, y1 - y0);
            let window = |e| DetectError::OpenCv("face: window", e);
            Mat::roi(grey, roi)
                .and_then(|sub| sub.copy_to(&mut self.window))
                .map_err(window)?;
            c.min_size_frac = ROI_MIN_SIZE * f.h / roi.height as f64;
            let hits = c.detect(&self.window)?;
            found.extend(hits.iter().map(|hit| face_of(hit, roi.x, roi.y)));
        }
        Ok(found)
    }
}

type Found = Result<Vec<Face>, DetectError>;

/// The searcher of this thread, and a second one on a thread of its own
/// for the whole-image searches.
struct Search {
    here: Searcher,
    worker: Option<Worker>,
    /// The whole-image search asked for and not yet taken in, and whether
    /// the worker has it.
    pending: Option<(Request, bool)>,
}

/// The thread that runs whole-image searches.
struct Worker {
    ask: crossbeam_channel::Sender<Request>,
    answer: crossbeam_channel::Receiver<Found>,
    /// Answers still to come to searches it was too late for.
    stale: usize,
}

/// How long [`FaceTracker::update`] waits for the worker's answer before
/// it searches the frame itself (the same search on the same image: the
/// same faces). A search takes a few milliseconds; the worker only runs in
/// time the pipeline leaves, which a busy machine may not leave.
const WAIT: std::time::Duration = std::time::Duration::from_millis(20);

impl Search {
    /// `worker`: a second cascade for the thread (`None`: all in line).
    fn new(here: Searcher, worker: Option<Searcher>) -> Self {
        Self {
            here,
            worker: worker.and_then(Worker::start),
            pending: None,
        }
    }

    /// Asks for a whole-image search of `r`, taken in by [`take`](Self::take).
    fn later(&mut self, r: Request) -> Result<(), DetectError> {
        let sent = match self.worker.as_mut() {
            Some(w) => {
                let copy = Request {
                    grey: r
                        .grey
                        .try_clone()
                        .map_err(|e| DetectError::OpenCv("face: frame copy", e))?,
                    held: r.held.clone(),
                };
                w.ask.try_send(copy).is_ok()
            }
            None => false,
        };
        self.pending = Some((r, sent));
        Ok(())
    }

    /// The search [`later`](Self::later) asked for: the worker's answer, or
    /// this thread's own if the worker has none within [`WAIT`].
    fn take(&mut self) -> Option<Found> {
        let (r, sent) = self.pending.take()?;
        if let (true, Some(w)) = (sent, self.worker.as_mut()) {
            let deadline = std::time::Instant::now() + WAIT;
            loop {
                match w.answer.recv_deadline(deadline) {
                    Ok(_) if w.stale > 0 => w.stale -= 1,
                    Ok(found) => return Some(found),
                    Err(crossbeam_channel::RecvTimeoutError::Timeout) => {
                        w.stale += 1;
                        break;
                    }
                    Err(crossbeam_channel::RecvTimeoutError::Disconnected) => {
                        self.worker = None;
                        break;
                    }
                }
            }
        }
        Some(self.here.run(&r))
    }
}

impl Worker {
    fn start(mut searcher: Searcher) -> Option<Self> {
        let (ask, requests) = crossbeam_channel::bounded::<Request>(1);
        let (answers, answer) = crossbeam_channel::bounded::<Found>(1);
        let started = std::thread::Builder::new()
            .name("face-search".into())
            .spawn(move || {
                lower_priority();
                // Ends when the tracker (the sender) is dropped.
                for r in requests {
                    if answers.send(searcher.run(&r)).is_err() {
                        return;
                    }
                }
            });
        match started {
            Ok(_) => Some(Self {
                ask,
                answer,
                stale: 0,
            }),
            Err(e) => {
                tracing::warn!(error = %e, "no thread for the face search; it runs in line");
                None
            }
        }
    }
}

/// Lowers the calling thread's priority to nice [`SEARCH_NICE`], so that a
/// search runs in the time the pipeline leaves and a stage woken by a frame
/// has the core first. Failing that, it stays as it is.
fn lower_priority() {
    // SAFETY: plain system calls on the calling thread.
    let rc = unsafe {
        let tid = libc::syscall(libc::SYS_gettid) as libc::id_t;
        libc::setpriority(libc::PRIO_PROCESS, tid, SEARCH_NICE)
    };
    if rc != 0 {
        tracing::debug!(error = %std::io::Error::last_os_error(), "face search stays at normal priority");
    }
}

/// The face search thread's nice value.
const SEARCH_NICE: i32 = 19;

impl FaceTracker {
    /// Loads the cascade at `path` (twice: once for the search thread);
    /// `None`, or a file that cannot be loaded, gives a tracker that never
    /// sees a face (the latter with one warning).
    pub fn new(path: Option<&Path>) -> Self {
        let load = |p: &Path| {
            CascadeDetector::load(p).map(|mut c| {
                // Faces of interest are large; the smallest scales cost most.
                c.scale_factor = SCALE_STEP;
                c.min_neighbors = 4;
                Searcher {
                    cascade: c,
                    window: Mat::default(),
                }
            })
        };
        let search = path.and_then(|p| match load(p) {
            Ok(here) => Some(Search::new(here, load(p).ok())),
            Err(e) => {
                tracing::warn!(error = %e, "face cascade not loaded; faces are not masked (install opencv-data or set face_cascade)");
                None
            }
        });
        Self {
            search,
            frame: 0,
            faces: Vec::new(),
            out: Vec::new(),
        }
    }

    /// Whether a cascade is loaded.
    pub fn enabled(&self) -> bool {
        self.search.is_some()
    }

    /// Takes the next grey working frame: takes in the whole-image search
    /// asked for at the previous call, then searches this one. The whole
    /// image is searched every [`SEARCH_PERIOD`] frames (on the search
    /// thread, but the first frame's here); held faces are looked for
    /// again, here, in a window around each, every [`FACE_PERIOD`] frames.
    pub fn update(&mut self, grey: &Mat) -> Result<&[Face], DetectError> {
        let frame = self.frame;
        self.frame += 1;
        let Some(search) = self.search.as_mut() else {
            return Ok(&self.out);
        };
        if let Some(found) = search.take() {
            Self::take_in(&mut self.faces, &mut self.out, &found?);
        }
        let full = frame.is_multiple_of(SEARCH_PERIOD);
        let check = frame.is_multiple_of(FACE_PERIOD) && !self.faces.is_empty();
        if full && frame > 0 {
            let grey = grey
                .try_clone()
                .map_err(|e| DetectError::OpenCv("face: frame copy", e))?;
            search.later(Request {
                grey,
                held: Vec::new(),
            })?;
        } else if full || check {
            // The first frame's search is waited for (the skin detector's
            // first lock must not fall on a face); a look in windows around
            // the held faces costs a fraction of a millisecond.
            let held = if full {
                Vec::new()
            } else {
                self.faces.iter().map(|&(f, _)| f).collect()
            };
            let found = search.here.run_on(grey, &held)?;
            Self::take_in(&mut self.faces, &mut self.out, &found);
        }
        Ok(&self.out)
    }

    /// The faces found by a search: the held faces found again are renewed,
    /// new ones added, and those missed too often dropped.
    fn take_in(faces: &mut Vec<(Face, u32)>, out: &mut Vec<Face>, found: &[Face]) {
        for (_, misses) in faces.iter_mut() {
            *misses += 1;
        }
        for &f in found {
            faces.retain(|(g, _)| !g.overlaps(&f));
            faces.push((f, 0));
        }
        faces.retain(|&(_, m)| m <= FACE_HOLD);
        out.clear();
        out.extend(faces.iter().map(|&(f, _)| f));
    }

    /// The faces held now.
    pub fn faces(&self) -> &[Face] {
        &self.out
    }
}

/// Clears skin pixels (`mask`, `width` wide, non-zero = skin) inside each
/// face's ellipse unless `motion` (the motion history, same size; may be
/// empty) says they moved recently. A face whose ellipse is less than
/// [`MIN_FACE_SKIN`] skin is a false cascade hit (a shirt pattern) and is
/// left alone; the faces acted on are appended to `kept`.
pub fn suppress(
    faces: &[Face],
    mask: &mut [u8],
    width: usize,
    motion: &[u8],
    kept: &mut Vec<Face>,
) {
    if width == 0 {
        return;
    }
    let height = mask.len() / width;
    let has_motion = motion.len() == mask.len();
    let moving = |i: usize| has_motion && motion[i] >= MOVING;
    for f in faces {
        let (cx, cy, ax, ay) = f.ellipse();
        let x0 = (cx - ax).floor().max(0.0) as usize;
        let x1 = ((cx + ax).ceil().max(0.0) as usize).min(width);
        let y0 = (cy - ay).floor().max(0.0) as usize;
        let y1 = ((cy + ay).ceil().max(0.0) as usize).min(height);
        let inside = |x: usize, y: usize| {
            let (dx, dy) = ((x as f64 + 0.5 - cx) / ax, (y as f64 + 0.5 - cy) / ay);
            dx * dx + dy * dy <= 1.0
        };
        let (mut n, mut skin) = (0usize, 0usize);
        for y in y0..y1 {
            for x in x0..x1 {
                if inside(x, y) {
                    n += 1;
                    skin += usize::from(mask[y * width + x] != 0);
                }
            }
        }
        if n == 0 || (skin as f64) < MIN_FACE_SKIN * n as f64 {
            continue;
        }
        kept.push(*f);
        for (cx, cy, ax, ay) in [f.ellipse(), f.neck()] {
            clear_still(mask, width, (cx, cy, ax, ay), &moving);
        }
    }
}

/// Clears the still skin pixels inside one ellipse.
fn clear_still(
    mask: &mut [u8],
    width: usize,
    (cx, cy, ax, ay): (f64, f64, f64, f64),
    moving: &dyn Fn(usize) -> bool,
) {
    let height = mask.len() / width;
    let x0 = (cx - ax).floor().max(0.0) as usize;
    let x1 = ((cx + ax).ceil().max(0.0) as usize).min(width);
    let y0 = (cy - ay).floor().max(0.0) as usize;
    let y1 = ((cy + ay).ceil().max(0.0) as usize).min(height);
    for y in y0..y1 {
        let dy = (y as f64 + 0.5 - cy) / ay;
        for x in x0..x1 {
            let dx = (x as f64 + 0.5 - cx) / ax;
            let i = y * width + x;
            if mask[i] != 0 && dx * dx + dy * dy <= 1.0 && !moving(i) {
                mask[i] = 0;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A uniform grey image.
    fn grey(width: i32, height: i32, value: f64) -> Mat {
        let v = opencv::core::Scalar::all(value);
        Mat::new_rows_cols_with_default(height, width, opencv::core::CV_8UC1, v).unwrap()
    }

    #[test]
    fn still_face_pixels_go_moving_hand_pixels_stay() {
        let (w, h) = (100usize, 80usize);
        let mut mask = vec![255u8; w * h];
        let mut motion = vec![0u8; w * h];
        // A hand moving across the face's lower half.
        for y in 40..50 {
            for x in 40..60 {
                motion[y * w + x] = 255;
            }
        }
        let face = Face {
            x: 30.0,
            y: 20.0,
            w: 40.0,
            h: 40.0,
        };
        let mut kept = Vec::new();
        suppress(&[face], &mut mask, w, &motion, &mut kept);
        assert_eq!(kept, vec![face]);
        assert_eq!(mask[30 * w + 50], 0, "still face pixel kept");
        assert_eq!(mask[45 * w + 50], 255, "moving hand pixel removed");
        assert_eq!(mask[5 * w + 5], 255, "pixel outside the face removed");
        // The ellipse reaches the forehead above the box; the neck goes too.
        assert_eq!(mask[15 * w + 50], 0);
        assert_eq!(mask[75 * w + 50], 0, "still neck pixel kept");
        assert!(face.contains(50.5, 75.5));
    }

    #[test]
    fn a_face_box_without_skin_is_ignored() {
        let (w, h) = (100usize, 80usize);
        let mut mask = vec![0u8; w * h];
        mask[10 * w + 10] = 255;
        let shirt = Face {
            x: 30.0,
            y: 20.0,
            w: 40.0,
            h: 40.0,
        };
        let skin_face = Face { x: 0.0, ..shirt };
        for y in 20..60 {
            for x in 0..40 {
                mask[y * w + x] = 255;
            }
        }
        let mut kept = Vec::new();
        suppress(&[shirt, skin_face], &mut mask, w, &[], &mut kept);
        assert_eq!(kept, vec![skin_face]);
    }

    #[test]
    fn searches_on_their_own_thread_answer_every_frame_in_turn() {
        let path = Path::new(DEFAULT_FACE_CASCADE);
        if !path.exists() {
            println!("skipped: {} is not installed (opencv-data)", path.display());
            return;
        }
        let mut t = FaceTracker::new(Some(path));
        assert!(t.enabled());
        assert!(t.search.as_ref().unwrap().worker.is_some());
        let blank = grey(320, 240, 128.0);
        // Three whole-image searches (frames 0, 60, 120), each taken in at
        // the next frame: the first at once, the others one frame late.
        for frame in 0..=2 * SEARCH_PERIOD + 1 {
            assert!(t.update(&blank).unwrap().is_empty(), "frame {frame}");
            let late = frame > 0 && frame.is_multiple_of(SEARCH_PERIOD);
            let pending = t.search.as_ref().unwrap().pending.as_ref();
            assert_eq!(pending.map(|p| p.1), late.then_some(true), "frame {frame}");
        }
        // A worker that never answers costs a search here, not a stall.
        let search = t.search.as_mut().unwrap();
        let (ask, _requests) = crossbeam_channel::bounded(1);
        let (_answers, answer) = crossbeam_channel::bounded(1);
        search.worker = Some(Worker {
            ask,
            answer,
            stale: 0,
        });
        let request = |grey: &Mat| Request {
            grey: grey.try_clone().unwrap(),
            held: Vec::new(),
        };
        search.later(request(&blank)).unwrap();
        let started = std::time::Instant::now();
        assert!(search.take().unwrap().unwrap().is_empty());
        assert!(started.elapsed() >= WAIT);
        assert_eq!(search.worker.as_ref().unwrap().stale, 1);
    }

    #[test]
    fn missing_cascade_gives_no_faces() {
        let mut t = FaceTracker::new(Some(Path::new("/nonexistent/face.xml")));
        assert!(!t.enabled());
        let image = grey(80, 60, 0.0);
        assert!(t.update(&image).unwrap().is_empty());
    }
}
