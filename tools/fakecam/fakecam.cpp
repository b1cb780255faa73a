// mimic-fakecam: a V4L2 capture device in user space, for tests and for
// trying mimic without a webcam.
//
//   MIMIC_FAKECAM=clip.mp4 LD_PRELOAD=target/release/libmimic_fakecam.so mimic mirror
//
// Loaded with LD_PRELOAD, it takes over one device path (MIMIC_FAKECAM_DEVICE,
// default /dev/video0) and answers the libc calls a V4L2 client makes on it:
// open, ioctl (also through syscall(SYS_ioctl), which the `v4l` crate uses),
// mmap/munmap of the buffers, close, read/write (refused, as on a
// streaming-only device) and the stat family (the path "exists" as a
// character device). Every other path and descriptor goes straight to the
// next definition (dlsym RTLD_NEXT).
//
// The descriptor handed out is a real eventfd whose counter is the number of
// filled buffers waiting to be dequeued, so poll, ppoll, select and epoll
// report readiness at the frame rate without being intercepted. Buffers live
// in a memfd; mmap of the device maps the memfd at the buffer's offset.
//
// Frames come from MIMIC_FAKECAM (a video file, decoded with OpenCV, fitted
// into the negotiated size with grey bars, looped) or, when it is unset, a
// built-in synthetic hand moving on a figure eight. A producer thread makes
// frame k for the instant t0 + k / fps (t0: when frame 0 is ready after
// STREAMON), fills the oldest queued buffer and stamps it with that instant on
// CLOCK_MONOTONIC. Formats: YUYV (BT.601 limited range), MJPEG (real JPEG
// frames) and GREY (only offered when asked for, see `formats=`); sizes
// 320x240, 640x480, 800x600, 1280x720; 30, 15 and 10 fps.
//
// Faults and quirks: MIMIC_FAKECAM_FAULTS, a comma-separated list (see
// tools/fakecam/README.md and parse_faults below). A log of what the device
// did, one line per event (`frame seq=K ts_ns=T ...`), goes to
// MIMIC_FAKECAM_LOG when set.

#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <linux/videodev2.h>
#include <poll.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <sys/sysmacros.h>
#include <time.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>
#include <opencv2/videoio.hpp>

#define EXPORT extern "C" __attribute__((visibility("default")))

namespace {

// ---------------------------------------------------------------- real calls

template <typename F>
F next_symbol(const char* name) {
  return reinterpret_cast<F>(dlsym(RTLD_NEXT, name));
}

#define REAL(name, type)                                             \
  static type real_##name() {                                        \
    static std::atomic<type> p{nullptr};                             \
    type f = p.load(std::memory_order_acquire);                      \
    if (!f) {                                                        \
      f = next_symbol<type>(#name);                                  \
      p.store(f, std::memory_order_release);                         \
    }                                                                \
    return f;                                                        \
  }

using open_t = int (*)(const char*, int, ...);
using openat_t = int (*)(int, const char*, int, ...);
using open2_t = int (*)(const char*, int);
using openat2_t = int (*)(int, const char*, int);
using close_t = int (*)(int);
using ioctl_t = int (*)(int, unsigned long, ...);
using syscall_t = long (*)(long, ...);
using mmap_t = void* (*)(void*, size_t, int, int, int, off_t);
using munmap_t = int (*)(void*, size_t);
using read_t = ssize_t (*)(int, void*, size_t);
using write_t = ssize_t (*)(int, const void*, size_t);
using stat_t = int (*)(const char*, struct stat*);
using stat64_t = int (*)(const char*, struct stat64*);
using fstat_t = int (*)(int, struct stat*);
using fstat64_t = int (*)(int, struct stat64*);
using fstatat_t = int (*)(int, const char*, struct stat*, int);
using fstatat64_t = int (*)(int, const char*, struct stat64*, int);
using statx_t = int (*)(int, const char*, int, unsigned, struct statx*);
using access_t = int (*)(const char*, int);
using faccessat_t = int (*)(int, const char*, int, int);

REAL(open, open_t)
REAL(open64, open_t)
REAL(openat, openat_t)
REAL(openat64, openat_t)
REAL(__open_2, open2_t)
REAL(__open64_2, open2_t)
REAL(__openat_2, openat2_t)
REAL(__openat64_2, openat2_t)
REAL(close, close_t)
REAL(ioctl, ioctl_t)
REAL(syscall, syscall_t)
REAL(mmap, mmap_t)
REAL(mmap64, mmap_t)
REAL(munmap, munmap_t)
REAL(read, read_t)
REAL(write, write_t)
REAL(stat, stat_t)
REAL(stat64, stat64_t)
REAL(lstat, stat_t)
REAL(lstat64, stat64_t)
REAL(fstat, fstat_t)
REAL(fstat64, fstat64_t)
REAL(fstatat, fstatat_t)
REAL(fstatat64, fstatat64_t)
REAL(statx, statx_t)
REAL(access, access_t)
REAL(faccessat, faccessat_t)

// ------------------------------------------------------------------- helpers

int64_t now_ns() {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return int64_t(ts.tv_sec) * 1000000000LL + ts.tv_nsec;
}

std::string device_path() {
  const char* d = getenv("MIMIC_FAKECAM_DEVICE");
  return (d && *d) ? d : "/dev/video0";
}

bool is_device(const char* path) {
  if (!path) return false;
  // Leaked on purpose, as every global here: calls may arrive from exit handlers.
  static const std::string* dev = new std::string(device_path());
  return *dev == path;
}

// The fd of the open fake device, -1 when closed: the one check on every
// intercepted call, so it is a lock-free load.
std::atomic<int> g_fd{-1};

bool is_ours(int fd) { return fd >= 0 && fd == g_fd.load(std::memory_order_acquire); }

// Formats one line (cut at 510 bytes) and writes it to `fd` in one write:
// on an O_APPEND file, lines never interleave.
void write_line(int fd, const char* fmt, va_list ap) {
  char line[512];
  int n = vsnprintf(line, sizeof line - 1, fmt, ap);
  if (n < 0) return;
  if (n > int(sizeof line) - 2) n = int(sizeof line) - 2;
  line[n++] = '\n';
  ssize_t w = real_write()(fd, line, size_t(n));
  (void)w;
}

void say(const char* fmt, ...) __attribute__((format(printf, 1, 2)));
void say(const char* fmt, ...) {
  va_list ap;
  va_start(ap, fmt);
  write_line(2, fmt, ap);
  va_end(ap);
}

// The event log (MIMIC_FAKECAM_LOG), opened at the first device open.
int g_log = -1;

void logf(const char* fmt, ...) __attribute__((format(printf, 1, 2)));
void logf(const char* fmt, ...) {
  if (g_log < 0) return;
  va_list ap;
  va_start(ap, fmt);
  write_line(g_log, fmt, ap);
  va_end(ap);
}

// How often each entry point was taken for the device, logged at close:
// which calls a client really makes (the v4l crate: open, syscall(SYS_ioctl),
// mmap, munmap, close; Rust's Path::exists: statx).
enum Entry {
  kOpen, kIoctl, kSyscallIoctl, kMmap, kMunmap, kClose, kReadWrite, kStat, kStatx, kEntries
};
const char* const kEntryNames[kEntries] = {"open",  "ioctl",      "syscall_ioctl",
                                           "mmap",  "munmap",     "close",
                                           "read_write", "stat", "statx"};
std::atomic<unsigned> g_calls[kEntries];

void count(Entry e) { g_calls[e].fetch_add(1, std::memory_order_relaxed); }

std::string fourcc_name(uint32_t f) {
  char s[5] = {char(f & 0xff), char((f >> 8) & 0xff), char((f >> 16) & 0xff),
               char((f >> 24) & 0xff), 0};
  return s;
}

// ------------------------------------------------------------ configuration

struct Size {
  uint32_t w, h;
};
const Size kSizes[] = {{320, 240}, {640, 480}, {800, 600}, {1280, 720}};
const uint32_t kRates[] = {30, 15, 10};

enum class BusyAt { None, Open, Fmt, Reqbufs, Streamon };

struct Faults {
  int64_t unplug_after = -1;  // frames dequeued before the device disappears
  BusyAt busy = BusyAt::None;
  std::set<uint32_t> drop;        // sequences never delivered
  std::set<uint32_t> error;       // sequences delivered with V4L2_BUF_FLAG_ERROR
  std::map<uint32_t, int> slow;   // sequence -> ms late
  std::set<uint32_t> garbage;     // MJPEG sequences with a trailing byte
  bool garbage_all = false;
  std::set<uint32_t> reorder;     // sequence K dequeued after K+1
  bool shuffle = false;           // fill the newest queued buffer, not the oldest
  uint32_t pad = 0;               // bytes of padding per line (YUYV, GREY)
  Size force = {0, 0};            // S_FMT grants this size whatever is asked
  bool ts_unknown = false;        // timestamps flagged V4L2_BUF_FLAG_TIMESTAMP_UNKNOWN
  std::vector<uint32_t> formats = {V4L2_PIX_FMT_YUYV, V4L2_PIX_FMT_MJPEG};
};

bool parse_u32(const std::string& s, uint32_t* out) {
  if (s.empty() || s.size() > 9) return false;
  for (char c : s)
    if (c < '0' || c > '9') return false;
  *out = uint32_t(strtoul(s.c_str(), nullptr, 10));
  return true;
}

// Parses MIMIC_FAKECAM_FAULTS; on a bad item says why on stderr and fails.
bool parse_faults(const char* text, Faults* f) {
  if (!text) return true;
  std::string all = text;
  size_t pos = 0;
  bool formats_given = false;
  while (pos <= all.size()) {
    size_t comma = all.find(',', pos);
    if (comma == std::string::npos) comma = all.size();
    std::string item = all.substr(pos, comma - pos);
    pos = comma + 1;
    while (!item.empty() && item.front() == ' ') item.erase(item.begin());
    while (!item.empty() && item.back() == ' ') item.pop_back();
    if (item.empty()) continue;
    size_t eq = item.find('=');
    std::string key = item.substr(0, eq);
    std::string val = eq == std::string::npos ? "" : item.substr(eq + 1);
    uint32_t n = 0;
    auto bad = [&](const char* want) {
      say("mimic-fakecam: MIMIC_FAKECAM_FAULTS: bad item \"%s\" (%s)", item.c_str(), want);
      return false;
    };
    if (key == "unplug") {
      if (!parse_u32(val, &n)) return bad("unplug=N: frames delivered before the unplug");
      f->unplug_after = n;
    } else if (key == "busy") {
      if (val.empty() || val == "open") f->busy = BusyAt::Open;
      else if (val == "fmt") f->busy = BusyAt::Fmt;
      else if (val == "reqbufs") f->busy = BusyAt::Reqbufs;
      else if (val == "streamon") f->busy = BusyAt::Streamon;
      else return bad("busy[=open|fmt|reqbufs|streamon]");
    } else if (key == "drop") {
      if (!parse_u32(val, &n)) return bad("drop=K: the frame with sequence K is lost");
      f->drop.insert(n);
    } else if (key == "error") {
      if (!parse_u32(val, &n)) return bad("error=K: frame K comes with V4L2_BUF_FLAG_ERROR");
      f->error.insert(n);
    } else if (key == "slow") {
      size_t colon = val.find(':');
      uint32_t ms = 0;
      if (colon == std::string::npos || !parse_u32(val.substr(0, colon), &n) ||
          !parse_u32(val.substr(colon + 1), &ms))
        return bad("slow=K:MS: frame K is ready MS ms after its timestamp");
      f->slow[n] = int(ms);
    } else if (key == "garbage") {
      if (val.empty()) f->garbage_all = true;
      else if (parse_u32(val, &n)) f->garbage.insert(n);
      else return bad("garbage[=K]: one byte after the JPEG's end, on every frame or frame K");
    } else if (key == "reorder") {
      if (!parse_u32(val, &n)) return bad("reorder=K: frame K is dequeued after frame K+1");
      f->reorder.insert(n);
    } else if (key == "shuffle" && val.empty()) {
      f->shuffle = true;
    } else if (key == "pad") {
      if (!parse_u32(val, &n) || n % 2 != 0 || n > 4096)
        return bad("pad=B: B (even, <= 4096) bytes of padding after each line");
      f->pad = n;
    } else if (key == "size") {
      size_t x = val.find('x');
      uint32_t w = 0, h = 0;
      if (x == std::string::npos || !parse_u32(val.substr(0, x), &w) ||
          !parse_u32(val.substr(x + 1), &h) || w < 16 || h < 16 || w > 4096 || h > 4096 ||
          w % 2 != 0)
        return bad("size=WxH: S_FMT grants this size whatever is asked");
      f->force = {w, h};
    } else if (key == "timestamps" && val == "unknown") {
      f->ts_unknown = true;
    } else if (key == "formats") {
      if (!formats_given) f->formats.clear();
      formats_given = true;
      size_t p = 0;
      while (p <= val.size()) {
        size_t plus = val.find('+', p);
        if (plus == std::string::npos) plus = val.size();
        std::string name = val.substr(p, plus - p);
        p = plus + 1;
        if (name == "YUYV") f->formats.push_back(V4L2_PIX_FMT_YUYV);
        else if (name == "MJPG") f->formats.push_back(V4L2_PIX_FMT_MJPEG);
        else if (name == "GREY") f->formats.push_back(V4L2_PIX_FMT_GREY);
        else return bad("formats=F[+F...], F one of YUYV, MJPG, GREY");
      }
    } else {
      say("mimic-fakecam: MIMIC_FAKECAM_FAULTS: unknown item \"%s\" (known: unplug=N, "
          "busy[=open|fmt|reqbufs|streamon], drop=K, error=K, slow=K:MS, garbage[=K], "
          "reorder=K, shuffle, pad=B, size=WxH, timestamps=unknown, formats=F+F)",
          item.c_str());
      return false;
    }
  }
  if (f->formats.empty()) {
    say("mimic-fakecam: MIMIC_FAKECAM_FAULTS: formats= offers nothing");
    return false;
  }
  return true;
}

// ------------------------------------------------------------------- formats

struct PixFormat {
  uint32_t fourcc = V4L2_PIX_FMT_YUYV;
  uint32_t w = 640, h = 480;
  uint32_t bytesperline = 1280;
  uint32_t sizeimage = 640 * 480 * 2;
};

Size nearest_size(uint32_t w, uint32_t h) {
  Size best = kSizes[0];
  int64_t best_d = INT64_MAX;
  for (const Size& s : kSizes) {
    int64_t d = std::llabs(int64_t(s.w) - w) + std::llabs(int64_t(s.h) - h);
    if (d < best_d) best_d = d, best = s;
  }
  return best;
}

bool offered(const Faults& f, uint32_t fourcc) {
  for (uint32_t x : f.formats)
    if (x == fourcc) return true;
  return false;
}

// What the driver grants for a request: its format if offered (else its
// first), the nearest size, lines of the format's width plus the padding.
PixFormat negotiate(const Faults& f, uint32_t fourcc, uint32_t w, uint32_t h, bool setting) {
  PixFormat p;
  p.fourcc = offered(f, fourcc) ? fourcc : f.formats[0];
  Size s = nearest_size(w, h);
  if (setting && f.force.w) s = f.force;
  p.w = s.w;
  p.h = s.h;
  switch (p.fourcc) {
    case V4L2_PIX_FMT_YUYV:
      p.bytesperline = p.w * 2 + f.pad;
      p.sizeimage = p.bytesperline * p.h;
      break;
    case V4L2_PIX_FMT_GREY:
      p.bytesperline = p.w + f.pad;
      p.sizeimage = p.bytesperline * p.h;
      break;
    default:  // MJPEG: compressed, no line length; room for a worst-case frame
      p.bytesperline = 0;
      p.sizeimage = p.w * p.h * 2;
      break;
  }
  return p;
}

uint32_t nearest_rate(uint32_t fps) {
  uint32_t best = kRates[0];
  for (uint32_t r : kRates)
    if (std::llabs(int64_t(r) - fps) < std::llabs(int64_t(best) - fps)) best = r;
  return best;
}

void fill_pix(v4l2_pix_format* pix, const PixFormat& p) {
  memset(pix, 0, sizeof *pix);
  pix->width = p.w;
  pix->height = p.h;
  pix->pixelformat = p.fourcc;
  pix->field = V4L2_FIELD_NONE;
  pix->bytesperline = p.bytesperline;
  pix->sizeimage = p.sizeimage;
  pix->colorspace = p.fourcc == V4L2_PIX_FMT_MJPEG ? V4L2_COLORSPACE_JPEG : V4L2_COLORSPACE_SRGB;
}

// -------------------------------------------------------------- the pictures

// Frames of the clip or of the synthetic hand, as BGR at the stream's size.
class Pictures {
 public:
  // Opens the clip (empty: synthetic); false with a reason when it cannot.
  bool open(const std::string& clip, std::string* why) {
    clip_ = clip;
    if (clip_.empty()) return true;
    return reopen(why);
  }

  // Starts a stream of `w`x`h` frames at `fps` from the clip's first frame.
  void start(uint32_t w, uint32_t h, uint32_t fps) {
    w_ = w, h_ = h, fps_ = fps;
    canvas_.create(int(h), int(w), CV_8UC3);
    if (!clip_.empty() && next_index_ != 0) {
      std::string why;
      reopen(&why);
    }
    if (!clip_.empty()) {
      double s = std::min(double(w) / cw_, double(h) / ch_);
      int sw = int(std::lround(cw_ * s)), sh = int(std::lround(ch_ * s));
      fit_ = cv::Rect(int(w - sw) / 2, int(h - sh) / 2, sw, sh);
      logf("fit clip=%dx%d scale=%.6f x0=%d y0=%d w=%d h=%d", cw_, ch_, s, fit_.x, fit_.y, sw,
           sh);
    }
  }

  // Frame `k` of the stream into `out` (valid until the next call); returns
  // the clip's frame index shown (-1 for the synthetic hand).
  int64_t frame(uint32_t k, const cv::Mat** out) {
    if (clip_.empty()) {
      synthetic(k);
      *out = &canvas_;
      return -1;
    }
    int64_t want = int64_t(std::floor(double(k) * clip_fps_ / fps_ + 1e-6));
    if (count_ > 0) want %= count_;
    if (want < next_index_ - 1 || (want == next_index_ - 1 && raw_.empty())) {
      std::string why;
      reopen(&why);
    }
    while (next_index_ <= want) {
      if (!cap_.read(raw_) || raw_.empty()) {
        // The container's frame count was too high: the clip ends here.
        count_ = next_index_;
        if (count_ == 0) break;
        want %= count_;
        std::string why;
        reopen(&why);
        continue;
      }
      next_index_++;
    }
    cv::Mat upright;
    const cv::Mat* src = &raw_;
    if (rotate_ >= 0 && !raw_.empty()) {
      cv::rotate(raw_, upright, rotate_);
      src = &upright;
    }
    canvas_.setTo(cv::Scalar(114, 114, 114));
    if (!src->empty()) cv::resize(*src, canvas_(fit_), fit_.size(), 0, 0, cv::INTER_AREA);
    *out = &canvas_;
    return next_index_ - 1;
  }

 private:
  bool reopen(std::string* why) {
    cap_.release();
    if (!cap_.open(clip_, cv::CAP_FFMPEG) || !cap_.isOpened()) {
      *why = "not a readable video";
      return false;
    }
    // As mimic's file source: turn a rotation-tagged clip as FFmpeg does
    // (OpenCV 4.6 turns 90 degrees the wrong way by itself).
    int deg = int(std::lround(cap_.get(cv::CAP_PROP_ORIENTATION_META))) % 360;
    if (deg < 0) deg += 360;
    rotate_ = deg == 90 ? cv::ROTATE_90_COUNTERCLOCKWISE
              : deg == 180 ? cv::ROTATE_180
              : deg == 270 ? cv::ROTATE_90_CLOCKWISE
                           : -1;
    if (rotate_ >= 0) cap_.set(cv::CAP_PROP_ORIENTATION_AUTO, 0);
    cw_ = int(cap_.get(cv::CAP_PROP_FRAME_WIDTH));
    ch_ = int(cap_.get(cv::CAP_PROP_FRAME_HEIGHT));
    if (rotate_ == cv::ROTATE_90_CLOCKWISE || rotate_ == cv::ROTATE_90_COUNTERCLOCKWISE)
      std::swap(cw_, ch_);
    clip_fps_ = cap_.get(cv::CAP_PROP_FPS);
    if (!(clip_fps_ > 0 && clip_fps_ < 1000)) clip_fps_ = 30;
    if (count_ < 0) {
      double n = cap_.get(cv::CAP_PROP_FRAME_COUNT);
      count_ = n > 0 ? int64_t(std::lround(n)) : 0;
    }
    if (cw_ <= 0 || ch_ <= 0) {
      *why = "it has no video stream";
      return false;
    }
    next_index_ = 0;
    raw_.release();
    return true;
  }

  // A skin-toned hand (palm, four fingers, thumb) on a textured wall, on a
  // figure eight with a 4 s period; the frame number is written in a corner.
  void synthetic(uint32_t k) {
    const int w = int(w_), h = int(h_);
    canvas_.setTo(cv::Scalar(96, 104, 112));
    const int step = std::max(8, std::min(w, h) / 12);
    for (int x = 0; x < w; x += step)
      cv::line(canvas_, {x, 0}, {x, h}, cv::Scalar(84, 92, 100), 1);
    for (int y = 0; y < h; y += step)
      cv::line(canvas_, {0, y}, {w, y}, cv::Scalar(84, 92, 100), 1);
    const double t = double(k) / fps_, a = 2 * M_PI * t / 4.0;
    const double cx = w * (0.5 + 0.28 * std::sin(a)), cy = h * (0.55 + 0.18 * std::sin(2 * a));
    const double r = 0.09 * std::min(w, h);
    const cv::Scalar skin(120, 160, 215);
    cv::ellipse(canvas_, cv::Point(int(cx), int(cy)), cv::Size(int(r), int(r * 1.15)), 0, 0, 360,
                skin, cv::FILLED, cv::LINE_AA);
    for (int i = 0; i < 4; i++) {
      double fx = cx + (i - 1.5) * r * 0.5, fy = cy - r * 0.9;
      cv::line(canvas_, cv::Point(int(fx), int(fy)),
               cv::Point(int(fx + (i - 1.5) * r * 0.12), int(fy - r * (1.0 + 0.15 * (i == 1 || i == 2)))),
               skin, std::max(2, int(r * 0.38)), cv::LINE_AA);
    }
    cv::line(canvas_, cv::Point(int(cx + r * 0.8), int(cy)),
             cv::Point(int(cx + r * 1.6), int(cy - r * 0.6)), skin, std::max(2, int(r * 0.4)),
             cv::LINE_AA);
    cv::rectangle(canvas_, cv::Rect(int(cx - r * 0.6), int(cy + r), int(r * 1.2), h), skin,
                  cv::FILLED);
    char label[32];
    snprintf(label, sizeof label, "%u", k);
    cv::putText(canvas_, label, {8, std::max(16, h / 16)}, cv::FONT_HERSHEY_SIMPLEX,
                std::max(0.4, h / 600.0), cv::Scalar(240, 240, 240), 1, cv::LINE_AA);
  }

  std::string clip_;
  cv::VideoCapture cap_;
  cv::Mat raw_, canvas_;
  int rotate_ = -1, cw_ = 0, ch_ = 0;
  double clip_fps_ = 30;
  int64_t count_ = -1, next_index_ = 0;
  cv::Rect fit_;
  uint32_t w_ = 640, h_ = 480, fps_ = 30;
};

// BGR to packed YUYV (BT.601, limited range: what a UVC camera sends and
// OpenCV's COLOR_YUV2BGR_YUYV expects), `bpl` bytes per line; padding is
// filled with 0xff so a reader that ignores the line length sees it.
void to_yuyv(const cv::Mat& bgr, uint8_t* out, uint32_t bpl) {
  const int w = bgr.cols, h = bgr.rows;
  for (int y = 0; y < h; y++) {
    const uint8_t* p = bgr.ptr<uint8_t>(y);
    uint8_t* o = out + size_t(y) * bpl;
    for (int x = 0; x + 1 < w; x += 2, p += 6, o += 4) {
      int b0 = p[0], g0 = p[1], r0 = p[2], b1 = p[3], g1 = p[4], r1 = p[5];
      int b = (b0 + b1 + 1) >> 1, g = (g0 + g1 + 1) >> 1, r = (r0 + r1 + 1) >> 1;
      o[0] = uint8_t(((66 * r0 + 129 * g0 + 25 * b0 + 128) >> 8) + 16);
      o[1] = uint8_t(((-38 * r - 74 * g + 112 * b + 128) >> 8) + 128);
      o[2] = uint8_t(((66 * r1 + 129 * g1 + 25 * b1 + 128) >> 8) + 16);
      o[3] = uint8_t(((112 * r - 94 * g - 18 * b + 128) >> 8) + 128);
    }
    if (bpl > uint32_t(w) * 2) memset(out + size_t(y) * bpl + w * 2, 0xff, bpl - w * 2);
  }
}

void to_grey(const cv::Mat& bgr, uint8_t* out, uint32_t bpl, cv::Mat* tmp) {
  cv::cvtColor(bgr, *tmp, cv::COLOR_BGR2GRAY);
  for (int y = 0; y < bgr.rows; y++) {
    memcpy(out + size_t(y) * bpl, tmp->ptr<uint8_t>(y), size_t(bgr.cols));
    if (bpl > uint32_t(bgr.cols)) memset(out + size_t(y) * bpl + bgr.cols, 0xff, bpl - bgr.cols);
  }
}

// ------------------------------------------------------------------- device

struct Buffer {
  uint32_t offset = 0, length = 0;
  uint32_t bytesused = 0, flags = 0, sequence = 0;
  int64_t ts_ns = 0;
  enum State { Idle, Queued, Filling, Done } state = Idle;
};

struct Mapping {
  void* addr;
  uint64_t generation;
  uint32_t offset;
};

struct Device {
  int fd = -1;
  bool nonblock = false;
  Faults faults;
  PixFormat fmt;
  uint32_t fps = 30;

  std::mutex m;
  std::condition_variable cv;
  std::vector<Buffer> bufs;
  std::deque<uint32_t> queued, done;
  int memfd = -1;
  uint8_t* mem = nullptr;  // our own mapping of the memfd
  size_t mem_len = 0;
  uint64_t generation = 0;  // of the buffer set, for the mappings' bookkeeping
  bool streaming = false, stop = false, unplugged = false;
  uint64_t dequeued = 0;
  std::thread producer;

  Pictures pictures;
};

// Locks: g_lock guards g_dev and is never held while taking another; a
// device's m may be held while taking g_maps_lock, which is a leaf.
std::mutex g_lock;
std::shared_ptr<Device>& g_dev = *new std::shared_ptr<Device>();
std::mutex g_maps_lock;
std::vector<Mapping>& g_maps = *new std::vector<Mapping>();  // the reader's, by generation
std::atomic<int> g_nmaps{0};
std::atomic<uint64_t> g_generation{0};

// Whether the reader has mapped buffer `offset` of `d` (-1: any buffer).
bool mapped(const Device& d, int64_t offset) {
  std::lock_guard<std::mutex> g(g_maps_lock);
  for (const Mapping& m : g_maps)
    if (m.generation == d.generation && (offset < 0 || m.offset == offset)) return true;
  return false;
}

void free_buffers(Device* d) {
  if (d->mem) munmap(d->mem, d->mem_len);
  if (d->memfd >= 0) real_close()(d->memfd);
  d->mem = nullptr;
  d->mem_len = 0;
  d->memfd = -1;
  d->bufs.clear();
  d->queued.clear();
  d->done.clear();
}

// Marks the device gone: every later ioctl fails with ENODEV, the fd stays
// readable so a poller wakes up and learns it.
void unplug(Device* d) {
  if (d->unplugged) return;
  d->unplugged = true;
  d->stop = true;
  eventfd_write(d->fd, uint64_t(1) << 40);
  d->cv.notify_all();
  logf("unplug after=%llu", (unsigned long long)d->dequeued);
}

// Puts a filled buffer on the done queue and wakes the reader (caller holds d->m).
void complete(Device* d, uint32_t idx) {
  d->bufs[idx].state = Buffer::Done;
  d->done.push_back(idx);
  eventfd_write(d->fd, 1);
  d->cv.notify_all();
}

void produce(Device* d) {
  std::vector<uint8_t> staged(d->fmt.sizeimage + 16);
  std::vector<uint8_t> jpeg;
  cv::Mat grey;
  const int64_t period = 1000000000LL / d->fps;
  const std::vector<int> jpeg_params = {cv::IMWRITE_JPEG_QUALITY, 85};
  int64_t t0 = 0;
  int held = -1;  // a reordered buffer waiting for its successor
  for (uint32_t k = 0;; k++) {
    if (k > 0) {
      // A producer that fell more than a frame behind (a slow frame, a
      // starved machine) loses the frames whose time has passed, as a
      // sensor would, and goes on with the next one on time.
      const int64_t now = now_ns();
      if (now - (t0 + int64_t(k) * period) > period) {
        const uint32_t next = uint32_t((now - t0) / period) + 1;
        for (; k < next; k++) logf("lost seq=%u reason=late", k);
      }
    }
    const cv::Mat* bgr = nullptr;
    int64_t clip_index = -1;
    uint32_t bytes = 0;
    try {
      clip_index = d->pictures.frame(k, &bgr);
      switch (d->fmt.fourcc) {
        case V4L2_PIX_FMT_YUYV:
          to_yuyv(*bgr, staged.data(), d->fmt.bytesperline);
          bytes = d->fmt.sizeimage;
          break;
        case V4L2_PIX_FMT_GREY:
          to_grey(*bgr, staged.data(), d->fmt.bytesperline, &grey);
          bytes = d->fmt.sizeimage;
          break;
        default:
          cv::imencode(".jpg", *bgr, jpeg, jpeg_params);
          if (d->faults.garbage_all || d->faults.garbage.count(k)) jpeg.push_back(0xa5);
          bytes = uint32_t(std::min<size_t>(jpeg.size(), d->fmt.sizeimage));
          memcpy(staged.data(), jpeg.data(), bytes);
          break;
      }
    } catch (const std::exception& e) {
      say("mimic-fakecam: making frame %u failed: %s", k, e.what());
      bytes = 0;
    }
    if (k == 0) t0 = now_ns();
    const int64_t due = t0 + int64_t(k) * period;
    auto slow = d->faults.slow.find(k);
    const int64_t ready = due + (slow == d->faults.slow.end() ? 0 : int64_t(slow->second) * 1000000);
    uint32_t idx;
    {
      std::unique_lock<std::mutex> lk(d->m);
      d->cv.wait_until(lk, std::chrono::steady_clock::time_point(std::chrono::nanoseconds(ready)),
                       [d] { return d->stop; });
      if (d->stop) break;
      if (d->faults.drop.count(k)) {
        logf("lost seq=%u reason=drop", k);
        continue;
      }
      if (d->queued.empty()) {
        logf("lost seq=%u reason=nobuffer", k);
        continue;
      }
      if (d->faults.shuffle) {
        idx = d->queued.back();
        d->queued.pop_back();
      } else {
        idx = d->queued.front();
        d->queued.pop_front();
      }
      d->bufs[idx].state = Buffer::Filling;
    }
    Buffer& b = d->bufs[idx];
    const bool error = d->faults.error.count(k) > 0;
    uint32_t n = std::min(bytes, b.length);
    if (error) n /= 2;  // a frame broken off half way
    memcpy(d->mem + b.offset, staged.data(), n);
    if (error) memset(d->mem + b.offset + n, 0, b.length - n);
    // Microseconds, as the timeval the reader gets.
    const int64_t ts = due / 1000 * 1000;
    uint32_t logged_flags = 0, logged_bytes = 0;
    {
      std::lock_guard<std::mutex> lk(d->m);
      b.bytesused = error ? n : std::min(bytes, b.length);
      b.sequence = k;
      b.ts_ns = ts;
      b.flags = (d->faults.ts_unknown ? V4L2_BUF_FLAG_TIMESTAMP_UNKNOWN
                                      : V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC) |
                (error ? V4L2_BUF_FLAG_ERROR : 0);
      logged_flags = b.flags;
      logged_bytes = b.bytesused;
      if (d->faults.reorder.count(k) && held < 0) {
        held = int(idx);
        b.state = Buffer::Filling;
      } else {
        complete(d, idx);
        if (held >= 0) {
          complete(d, uint32_t(held));
          held = -1;
        }
      }
    }
    logf("frame seq=%u ts_ns=%lld clip_frame=%lld bytes=%u buffer=%u flags=0x%x", k,
         (long long)ts, (long long)clip_index, logged_bytes, idx, logged_flags);
  }
  std::lock_guard<std::mutex> lk(d->m);
  if (held >= 0) d->bufs[held].state = Buffer::Idle;
}

// Stops the producer (caller must not hold d->m).
void stop_streaming(Device* d) {
  {
    std::lock_guard<std::mutex> lk(d->m);
    d->stop = true;
    d->cv.notify_all();
  }
  if (d->producer.joinable()) d->producer.join();
  std::lock_guard<std::mutex> lk(d->m);
  d->streaming = false;
  if (!d->unplugged) {
    // The eventfd's counter is the done queue's length: empty both.
    uint64_t v;
    for (size_t i = 0; i < d->done.size(); i++) eventfd_read(d->fd, &v);
  }
  d->queued.clear();
  d->done.clear();
  for (Buffer& b : d->bufs) b.state = Buffer::Idle;
}

// ------------------------------------------------------------------- ioctls

int fail(int e) {
  errno = e;
  return -1;
}

void fill_buffer(const Device& d, uint32_t idx, v4l2_buffer* vb) {
  const Buffer& b = d.bufs[idx];
  const uint32_t clock =
      d.faults.ts_unknown ? V4L2_BUF_FLAG_TIMESTAMP_UNKNOWN : V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC;
  vb->index = idx;
  vb->type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  vb->memory = V4L2_MEMORY_MMAP;
  vb->m.offset = b.offset;
  vb->length = b.length;
  vb->bytesused = b.bytesused;
  vb->field = V4L2_FIELD_NONE;
  vb->sequence = b.sequence;
  vb->timestamp.tv_sec = b.ts_ns / 1000000000LL;
  vb->timestamp.tv_usec = (b.ts_ns % 1000000000LL) / 1000;
  vb->flags = clock | (b.flags & V4L2_BUF_FLAG_ERROR);
  if (b.state == Buffer::Queued || b.state == Buffer::Filling) vb->flags |= V4L2_BUF_FLAG_QUEUED;
  if (b.state == Buffer::Done) vb->flags |= V4L2_BUF_FLAG_DONE;
  if (mapped(d, b.offset)) vb->flags |= V4L2_BUF_FLAG_MAPPED;
}

void copy_name(uint8_t* dst, size_t n, const char* src) {
  memset(dst, 0, n);
  strncpy(reinterpret_cast<char*>(dst), src, n - 1);
}

int do_ioctl(Device* d, unsigned long request, void* arg) {
  const unsigned req = unsigned(request);
  if (req == unsigned(VIDIOC_STREAMOFF) || req == unsigned(VIDIOC_STREAMON)) {
    if (!arg) return fail(EFAULT);
    std::unique_lock<std::mutex> lk(d->m);
    if (d->unplugged) return fail(ENODEV);
    if (*static_cast<int*>(arg) != V4L2_BUF_TYPE_VIDEO_CAPTURE) return fail(EINVAL);
    if (req == unsigned(VIDIOC_STREAMOFF)) {
      if (!d->streaming) {
        for (Buffer& b : d->bufs) b.state = Buffer::Idle;
        d->queued.clear();
        return 0;
      }
      lk.unlock();
      stop_streaming(d);
      logf("streamoff");
      return 0;
    }
    if (d->streaming) return 0;
    if (d->bufs.empty()) return fail(EINVAL);
    if (d->faults.busy == BusyAt::Streamon) return fail(EBUSY);
    d->streaming = true;
    d->stop = false;
    d->pictures.start(d->fmt.w, d->fmt.h, d->fps);
    logf("streamon %s %ux%u bytesperline=%u fps=%u buffers=%zu", fourcc_name(d->fmt.fourcc).c_str(),
         d->fmt.w, d->fmt.h, d->fmt.bytesperline, d->fps, d->bufs.size());
    d->producer = std::thread(produce, d);
    return 0;
  }

  if (!arg && req != unsigned(FIONBIO)) return fail(EFAULT);
  std::unique_lock<std::mutex> lk(d->m);
  if (d->unplugged) return fail(ENODEV);
  const Faults& f = d->faults;

  switch (req) {
    case VIDIOC_QUERYCAP: {
      auto* c = static_cast<v4l2_capability*>(arg);
      memset(c, 0, sizeof *c);
      copy_name(c->driver, sizeof c->driver, "mimic-fakecam");
      copy_name(c->card, sizeof c->card, "mimic fake camera");
      copy_name(c->bus_info, sizeof c->bus_info, "platform:mimic-fakecam");
      c->version = (6u << 16) | (1u << 8);
      c->device_caps = V4L2_CAP_VIDEO_CAPTURE | V4L2_CAP_STREAMING;
      c->capabilities = c->device_caps | V4L2_CAP_DEVICE_CAPS;
      return 0;
    }
    case VIDIOC_ENUM_FMT: {
      auto* e = static_cast<v4l2_fmtdesc*>(arg);
      if (e->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || e->index >= f.formats.size())
        return fail(EINVAL);
      uint32_t fc = f.formats[e->index];
      uint32_t index = e->index, type = e->type;
      memset(e, 0, sizeof *e);
      e->index = index;
      e->type = type;
      e->pixelformat = fc;
      e->flags = fc == V4L2_PIX_FMT_MJPEG ? V4L2_FMT_FLAG_COMPRESSED : 0;
      copy_name(e->description, sizeof e->description,
                fc == V4L2_PIX_FMT_YUYV   ? "YUYV 4:2:2"
                : fc == V4L2_PIX_FMT_MJPEG ? "Motion-JPEG"
                                           : "8-bit Greyscale");
      return 0;
    }
    case VIDIOC_ENUM_FRAMESIZES: {
      auto* e = static_cast<v4l2_frmsizeenum*>(arg);
      if (!offered(f, e->pixel_format) || e->index >= sizeof kSizes / sizeof kSizes[0])
        return fail(EINVAL);
      e->type = V4L2_FRMSIZE_TYPE_DISCRETE;
      e->discrete.width = kSizes[e->index].w;
      e->discrete.height = kSizes[e->index].h;
      return 0;
    }
    case VIDIOC_ENUM_FRAMEINTERVALS: {
      auto* e = static_cast<v4l2_frmivalenum*>(arg);
      Size s = nearest_size(e->width, e->height);
      if (!offered(f, e->pixel_format) || s.w != e->width || s.h != e->height ||
          e->index >= sizeof kRates / sizeof kRates[0])
        return fail(EINVAL);
      e->type = V4L2_FRMIVAL_TYPE_DISCRETE;
      e->discrete.numerator = 1;
      e->discrete.denominator = kRates[e->index];
      return 0;
    }
    case VIDIOC_G_FMT: {
      auto* fm = static_cast<v4l2_format*>(arg);
      if (fm->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return fail(EINVAL);
      fill_pix(&fm->fmt.pix, d->fmt);
      return 0;
    }
    case VIDIOC_S_FMT:
    case VIDIOC_TRY_FMT: {
      auto* fm = static_cast<v4l2_format*>(arg);
      if (fm->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return fail(EINVAL);
      const bool set = req == unsigned(VIDIOC_S_FMT);
      if (set && (f.busy == BusyAt::Fmt || !d->bufs.empty() || d->streaming)) return fail(EBUSY);
      PixFormat p = negotiate(f, fm->fmt.pix.pixelformat, fm->fmt.pix.width, fm->fmt.pix.height, set);
      fill_pix(&fm->fmt.pix, p);
      if (set) {
        logf("s_fmt asked=%s %ux%u granted=%s %ux%u bytesperline=%u sizeimage=%u",
             fourcc_name(fm->fmt.pix.pixelformat).c_str(), fm->fmt.pix.width, fm->fmt.pix.height,
             fourcc_name(p.fourcc).c_str(), p.w, p.h, p.bytesperline, p.sizeimage);
        d->fmt = p;
      }
      return 0;
    }
    case VIDIOC_G_PARM:
    case VIDIOC_S_PARM: {
      auto* sp = static_cast<v4l2_streamparm*>(arg);
      if (sp->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return fail(EINVAL);
      if (req == unsigned(VIDIOC_S_PARM)) {
        if (d->streaming) return fail(EBUSY);
        const v4l2_fract tpf = sp->parm.capture.timeperframe;
        uint32_t want = (tpf.numerator && tpf.denominator)
                            ? uint32_t(std::lround(double(tpf.denominator) / tpf.numerator))
                            : kRates[0];
        d->fps = nearest_rate(want);
        logf("s_parm asked=%u/%u granted=1/%u", tpf.numerator, tpf.denominator, d->fps);
      }
      memset(&sp->parm, 0, sizeof sp->parm);
      sp->parm.capture.capability = V4L2_CAP_TIMEPERFRAME;
      sp->parm.capture.timeperframe.numerator = 1;
      sp->parm.capture.timeperframe.denominator = d->fps;
      return 0;
    }
    case VIDIOC_REQBUFS: {
      auto* rb = static_cast<v4l2_requestbuffers*>(arg);
      if (rb->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || rb->memory != V4L2_MEMORY_MMAP)
        return fail(EINVAL);
      if (d->streaming) return fail(EBUSY);
      if (mapped(*d, -1)) return fail(EBUSY);  // still mapped, as vb2 says
      rb->capabilities = V4L2_BUF_CAP_SUPPORTS_MMAP;
      free_buffers(d);
      if (rb->count == 0) {
        logf("reqbufs 0");
        return 0;
      }
      if (f.busy == BusyAt::Reqbufs) return fail(EBUSY);
      uint32_t n = std::min<uint32_t>(std::max<uint32_t>(rb->count, 2), 16);
      const size_t page = size_t(sysconf(_SC_PAGESIZE));
      const size_t len = (d->fmt.sizeimage + page - 1) / page * page;
      int mfd = memfd_create("mimic-fakecam", MFD_CLOEXEC);
      if (mfd < 0) return fail(ENOMEM);
      if (ftruncate(mfd, off_t(len * n)) != 0) {
        real_close()(mfd);
        return fail(ENOMEM);
      }
      void* mem = real_mmap()(nullptr, len * n, PROT_READ | PROT_WRITE, MAP_SHARED, mfd, 0);
      if (mem == MAP_FAILED) {
        real_close()(mfd);
        return fail(ENOMEM);
      }
      d->memfd = mfd;
      d->mem = static_cast<uint8_t*>(mem);
      d->mem_len = len * n;
      d->generation = ++g_generation;
      d->bufs.assign(n, Buffer());
      for (uint32_t i = 0; i < n; i++) {
        d->bufs[i].offset = uint32_t(i * len);
        d->bufs[i].length = d->fmt.sizeimage;
      }
      rb->count = n;
      logf("reqbufs %u", n);
      return 0;
    }
    case VIDIOC_QUERYBUF:
    case VIDIOC_QBUF:
    case VIDIOC_DQBUF: {
      auto* vb = static_cast<v4l2_buffer*>(arg);
      if (vb->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || vb->memory != V4L2_MEMORY_MMAP)
        return fail(EINVAL);
      if (req == unsigned(VIDIOC_QUERYBUF)) {
        if (vb->index >= d->bufs.size()) return fail(EINVAL);
        fill_buffer(*d, vb->index, vb);
        return 0;
      }
      if (req == unsigned(VIDIOC_QBUF)) {
        if (vb->index >= d->bufs.size() || d->bufs[vb->index].state != Buffer::Idle)
          return fail(EINVAL);
        d->bufs[vb->index].state = Buffer::Queued;
        d->queued.push_back(vb->index);
        fill_buffer(*d, vb->index, vb);
        return 0;
      }
      if (!d->streaming) return fail(EINVAL);
      while (d->done.empty()) {
        if (d->nonblock) return fail(EAGAIN);
        d->cv.wait(lk, [d] { return !d->done.empty() || d->unplugged || !d->streaming; });
        if (d->unplugged) return fail(ENODEV);
        if (!d->streaming) return fail(EINVAL);
      }
      if (f.unplug_after >= 0 && d->dequeued >= uint64_t(f.unplug_after)) {
        unplug(d);
        return fail(ENODEV);
      }
      uint32_t idx = d->done.front();
      d->done.pop_front();
      uint64_t v;
      eventfd_read(d->fd, &v);
      d->bufs[idx].state = Buffer::Idle;
      d->dequeued++;
      fill_buffer(*d, idx, vb);
      return 0;
    }
    case VIDIOC_ENUMINPUT: {
      auto* in = static_cast<v4l2_input*>(arg);
      if (in->index != 0) return fail(EINVAL);
      memset(in, 0, sizeof *in);
      copy_name(in->name, sizeof in->name, "Camera 1");
      in->type = V4L2_INPUT_TYPE_CAMERA;
      return 0;
    }
    case VIDIOC_G_INPUT:
      *static_cast<int*>(arg) = 0;
      return 0;
    case VIDIOC_S_INPUT:
      return *static_cast<int*>(arg) == 0 ? 0 : fail(EINVAL);
    case VIDIOC_G_PRIORITY:
      *static_cast<uint32_t*>(arg) = V4L2_PRIORITY_DEFAULT;
      return 0;
    case VIDIOC_S_PRIORITY:
      return 0;
    case VIDIOC_QUERYCTRL:
    case VIDIOC_QUERY_EXT_CTRL:
    case VIDIOC_QUERYMENU:
    case VIDIOC_G_CTRL:
    case VIDIOC_S_CTRL:
    case VIDIOC_G_EXT_CTRLS:
    case VIDIOC_S_EXT_CTRLS:
    case VIDIOC_TRY_EXT_CTRLS:
      return fail(EINVAL);  // a camera without controls
    case FIONBIO:
      if (!arg) return fail(EFAULT);
      d->nonblock = *static_cast<int*>(arg) != 0;
      return 0;
    default:
      return fail(ENOTTY);
  }
}

std::shared_ptr<Device> device_of(int fd) {
  std::lock_guard<std::mutex> g(g_lock);
  if (g_dev && g_dev->fd == fd) return g_dev;
  return nullptr;
}

int ioctl_ours(int fd, unsigned long request, void* arg) {
  std::shared_ptr<Device> d = device_of(fd);
  if (!d) return fail(EBADF);
  try {
    return do_ioctl(d.get(), request, arg);
  } catch (const std::exception& e) {
    say("mimic-fakecam: ioctl 0x%lx failed: %s", request, e.what());
    return fail(EIO);
  }
}

// -------------------------------------------------------------- open, close

int open_device(int flags) {
  Faults faults;
  if (!parse_faults(getenv("MIMIC_FAKECAM_FAULTS"), &faults)) return fail(EINVAL);
  if (g_log < 0) {
    const char* lp = getenv("MIMIC_FAKECAM_LOG");
    if (lp && *lp) g_log = real_open()(lp, O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0644);
  }
  {
    std::lock_guard<std::mutex> g(g_lock);
    if (g_dev) {
      logf("open refused: already open");
      return fail(EBUSY);  // one reader at a time, as a camera in use
    }
  }
  if (faults.busy == BusyAt::Open) {
    logf("open refused: busy");
    return fail(EBUSY);
  }
  auto d = std::make_shared<Device>();
  d->faults = faults;
  d->fmt = negotiate(faults, faults.formats[0], 640, 480, false);
  const char* clip = getenv("MIMIC_FAKECAM");
  std::string why;
  try {
    if (!d->pictures.open(clip ? clip : "", &why)) {
      say("mimic-fakecam: MIMIC_FAKECAM=%s: %s", clip, why.c_str());
      return fail(EIO);
    }
  } catch (const std::exception& e) {
    say("mimic-fakecam: MIMIC_FAKECAM=%s: %s", clip ? clip : "", e.what());
    return fail(EIO);
  }
  d->nonblock = (flags & O_NONBLOCK) != 0;
  int fd = eventfd(0, EFD_NONBLOCK | EFD_SEMAPHORE | ((flags & O_CLOEXEC) ? EFD_CLOEXEC : 0));
  if (fd < 0) return -1;
  d->fd = fd;
  {
    std::lock_guard<std::mutex> g(g_lock);
    if (g_dev) {
      real_close()(fd);
      return fail(EBUSY);
    }
    g_dev = d;
    g_fd.store(fd, std::memory_order_release);
  }
  logf("open %s fd=%d clip=%s", device_path().c_str(), fd, clip ? clip : "(synthetic)");
  return fd;
}

int close_device(int fd) {
  std::shared_ptr<Device> d;
  {
    std::lock_guard<std::mutex> g(g_lock);
    if (!g_dev || g_dev->fd != fd) return real_close()(fd);
    d.swap(g_dev);
    g_fd.store(-1, std::memory_order_release);
  }
  stop_streaming(d.get());
  std::lock_guard<std::mutex> lk(d->m);
  // Mappings the reader still holds stay valid (they hold the memfd's pages).
  free_buffers(d.get());
  char calls[256];
  int n = 0;
  for (int e = 0; e < kEntries; e++)
    n += snprintf(calls + n, sizeof calls - size_t(n), " %s=%u", kEntryNames[e],
                  g_calls[e].load(std::memory_order_relaxed));
  logf("close calls:%s", calls);
  return real_close()(fd);
}

int flags_mode(int flags, va_list ap) {
  // O_TMPFILE includes O_DIRECTORY, so test all of its bits.
  return (flags & O_CREAT) || (flags & O_TMPFILE) == O_TMPFILE ? va_arg(ap, int) : 0;
}

// Declares `mode`: the variadic open's mode argument after `flags`, 0 when
// `flags` say there is none.
#define READ_MODE(flags)          \
  int mode;                       \
  {                               \
    va_list ap;                   \
    va_start(ap, flags);          \
    mode = flags_mode(flags, ap); \
    va_end(ap);                   \
  }

void fake_stat(const char* path, struct stat* st) {
  memset(st, 0, sizeof *st);
  const char* digits = path + strcspn(path, "0123456789");
  st->st_mode = S_IFCHR | 0660;
  st->st_rdev = makedev(81, unsigned(atoi(digits)));
  st->st_gid = 44;  // video
  st->st_nlink = 1;
  st->st_blksize = 4096;
}

}  // namespace

// ------------------------------------------------------------- interposers

EXPORT int open(const char* path, int flags, ...) {
  READ_MODE(flags);
  if (is_device(path)) return count(kOpen), open_device(flags);
  return real_open()(path, flags, mode);
}

EXPORT int open64(const char* path, int flags, ...) {
  READ_MODE(flags);
  if (is_device(path)) return count(kOpen), open_device(flags);
  return real_open64()(path, flags, mode);
}

EXPORT int openat(int dirfd, const char* path, int flags, ...) {
  READ_MODE(flags);
  if (is_device(path) && (path[0] == '/' || dirfd == AT_FDCWD))
    return count(kOpen), open_device(flags);
  return real_openat()(dirfd, path, flags, mode);
}

EXPORT int openat64(int dirfd, const char* path, int flags, ...) {
  READ_MODE(flags);
  if (is_device(path) && (path[0] == '/' || dirfd == AT_FDCWD))
    return count(kOpen), open_device(flags);
  return real_openat64()(dirfd, path, flags, mode);
}

// The _FORTIFY_SOURCE entry points.
EXPORT int __open_2(const char* path, int flags) {
  if (is_device(path)) return count(kOpen), open_device(flags);
  return real___open_2()(path, flags);
}

EXPORT int __open64_2(const char* path, int flags) {
  if (is_device(path)) return count(kOpen), open_device(flags);
  return real___open64_2()(path, flags);
}

EXPORT int __openat_2(int dirfd, const char* path, int flags) {
  if (is_device(path) && (path[0] == '/' || dirfd == AT_FDCWD))
    return count(kOpen), open_device(flags);
  return real___openat_2()(dirfd, path, flags);
}

EXPORT int __openat64_2(int dirfd, const char* path, int flags) {
  if (is_device(path) && (path[0] == '/' || dirfd == AT_FDCWD))
    return count(kOpen), open_device(flags);
  return real___openat64_2()(dirfd, path, flags);
}

EXPORT int close(int fd) {
  if (is_ours(fd)) return count(kClose), close_device(fd);
  return real_close()(fd);
}

EXPORT int ioctl(int fd, unsigned long request, ...) {
  va_list ap;
  va_start(ap, request);
  void* arg = va_arg(ap, void*);
  va_end(ap);
  if (is_ours(fd)) return count(kIoctl), ioctl_ours(fd, request, arg);
  return real_ioctl()(fd, request, arg);
}

// The `v4l` crate issues its ioctls as syscall(SYS_ioctl, ...) (libc's ioctl
// prototype differs between platforms); Rust's std also calls syscall() for
// futexes, so anything else goes through untouched, with all six arguments.
EXPORT long syscall(long number, ...) {
  va_list ap;
  va_start(ap, number);
  long a[6];
  for (long& x : a) x = va_arg(ap, long);
  va_end(ap);
  if (number == SYS_ioctl && is_ours(int(a[0])))
    return count(kSyscallIoctl), ioctl_ours(int(a[0]), (unsigned long)a[1], reinterpret_cast<void*>(a[2]));
  return real_syscall()(number, a[0], a[1], a[2], a[3], a[4], a[5]);
}

namespace {
void* map_ours(void* addr, size_t len, int prot, int flags, int fd, off_t off) {
  std::shared_ptr<Device> d = device_of(fd);
  if (!d) {
    errno = EBADF;
    return MAP_FAILED;
  }
  std::lock_guard<std::mutex> lk(d->m);
  if (d->unplugged) {
    errno = ENODEV;
    return MAP_FAILED;
  }
  if (!(flags & MAP_SHARED)) {
    errno = EINVAL;  // V4L2 buffers are shared mappings only
    return MAP_FAILED;
  }
  for (const Buffer& b : d->bufs) {
    if (off_t(b.offset) == off && len <= b.length) {
      void* p = real_mmap()(addr, len, prot, flags, d->memfd, off);
      if (p != MAP_FAILED) {
        std::lock_guard<std::mutex> g(g_maps_lock);
        g_maps.push_back({p, d->generation, b.offset});
        g_nmaps.fetch_add(1);
      }
      return p;
    }
  }
  errno = EINVAL;
  return MAP_FAILED;
}
}  // namespace

EXPORT void* mmap(void* addr, size_t len, int prot, int flags, int fd, off_t off) {
  if (is_ours(fd)) return count(kMmap), map_ours(addr, len, prot, flags, fd, off);
  return real_mmap()(addr, len, prot, flags, fd, off);
}

EXPORT void* mmap64(void* addr, size_t len, int prot, int flags, int fd, off_t off) {
  if (is_ours(fd)) return count(kMmap), map_ours(addr, len, prot, flags, fd, off);
  return real_mmap64()(addr, len, prot, flags, fd, off);
}

EXPORT int munmap(void* addr, size_t len) {
  if (g_nmaps.load(std::memory_order_acquire) > 0) {
    std::lock_guard<std::mutex> g(g_maps_lock);
    for (size_t i = 0; i < g_maps.size(); i++) {
      if (g_maps[i].addr == addr) {
        count(kMunmap);
        g_maps.erase(g_maps.begin() + long(i));
        g_nmaps.fetch_sub(1);
        break;
      }
    }
  }
  return real_munmap()(addr, len);
}

// A streaming-only device (no V4L2_CAP_READWRITE): read and write are refused,
// and must not touch the eventfd's counter.
EXPORT ssize_t read(int fd, void* buf, size_t n) {
  if (is_ours(fd)) return count(kReadWrite), fail(EINVAL);
  return real_read()(fd, buf, n);
}

EXPORT ssize_t write(int fd, const void* buf, size_t n) {
  if (is_ours(fd)) return count(kReadWrite), fail(EINVAL);
  return real_write()(fd, buf, n);
}

// The path exists as a character device (Rust's Path::exists is statx, then stat64).
EXPORT int stat(const char* path, struct stat* st) {
  if (is_device(path)) return count(kStat), fake_stat(path, st), 0;
  return real_stat()(path, st);
}

EXPORT int lstat(const char* path, struct stat* st) {
  if (is_device(path)) return count(kStat), fake_stat(path, st), 0;
  return real_lstat()(path, st);
}

EXPORT int stat64(const char* path, struct stat64* st) {
  if (is_device(path)) return count(kStat), fake_stat(path, reinterpret_cast<struct stat*>(st)), 0;
  return real_stat64()(path, st);
}

EXPORT int lstat64(const char* path, struct stat64* st) {
  if (is_device(path)) return count(kStat), fake_stat(path, reinterpret_cast<struct stat*>(st)), 0;
  return real_lstat64()(path, st);
}

EXPORT int fstatat(int dirfd, const char* path, struct stat* st, int flags) {
  if (is_device(path) && (path[0] == '/' || dirfd == AT_FDCWD)) return count(kStat), fake_stat(path, st), 0;
  return real_fstatat()(dirfd, path, st, flags);
}

EXPORT int fstatat64(int dirfd, const char* path, struct stat64* st, int flags) {
  if (is_device(path) && (path[0] == '/' || dirfd == AT_FDCWD))
    return count(kStat), fake_stat(path, reinterpret_cast<struct stat*>(st)), 0;
  return real_fstatat64()(dirfd, path, st, flags);
}

EXPORT int fstat(int fd, struct stat* st) {
  if (is_ours(fd)) return count(kStat), fake_stat(device_path().c_str(), st), 0;
  return real_fstat()(fd, st);
}

EXPORT int fstat64(int fd, struct stat64* st) {
  if (is_ours(fd)) return count(kStat), fake_stat(device_path().c_str(), reinterpret_cast<struct stat*>(st)), 0;
  return real_fstat64()(fd, st);
}

EXPORT int statx(int dirfd, const char* path, int flags, unsigned mask, struct statx* sx) {
  if (is_device(path) && (path[0] == '/' || dirfd == AT_FDCWD)) {
    count(kStatx);
    struct stat st;
    fake_stat(path, &st);
    memset(sx, 0, sizeof *sx);
    sx->stx_mask = STATX_BASIC_STATS & ~unsigned(STATX_SIZE | STATX_BLOCKS);
    sx->stx_mode = uint16_t(st.st_mode);
    sx->stx_nlink = 1;
    sx->stx_gid = st.st_gid;
    sx->stx_blksize = 4096;
    sx->stx_rdev_major = major(st.st_rdev);
    sx->stx_rdev_minor = minor(st.st_rdev);
    return 0;
  }
  return real_statx()(dirfd, path, flags, mask, sx);
}

EXPORT int access(const char* path, int mode) {
  if (is_device(path)) return count(kStat), (mode & X_OK) ? fail(EACCES) : 0;
  return real_access()(path, mode);
}

EXPORT int faccessat(int dirfd, const char* path, int mode, int flags) {
  if (is_device(path) && (path[0] == '/' || dirfd == AT_FDCWD))
    return count(kStat), (mode & X_OK) ? fail(EACCES) : 0;
  return real_faccessat()(dirfd, path, mode, flags);
}
