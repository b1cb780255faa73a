//! The messages that flow between mimic's pipeline stages, shared by every
//! process of a pipeline.
//!
//! Every type here is `#[repr(C)]`, `Copy` and derives iceoryx2's
//! [`ZeroCopySend`], so it can be placed in shared memory as it is and read by
//! another process without serialisation. That only works if all processes
//! agree on the layout, which is why the types live in this one module and
//! nowhere else (iceoryx2 refuses to connect ports whose payload type name,
//! size or alignment differ). Fields that cross a process boundary are plain
//! integers and floats: no `bool`, no Rust enums, no pointers — a byte from
//! another process is always a valid `u8`, never an invalid `bool`.
//!
//! Every message carries the `seq` and `capture_ns` of the camera frame it was
//! derived from: stages copy them from input to output, so the sink can
//! measure end-to-end latency as `monotonic_ns() - capture_ns`, across
//! processes, because [`monotonic_ns`] reads `CLOCK_MONOTONIC`, which every
//! process on the machine shares.
//!
//! A frame is not a single message type: its pixels are a `[u8]` slice payload
//! and [`FrameHeader`] travels beside them as the slice's user header (see
//! the engine's transport).

use core::fmt;
use core::str::FromStr;

use iceoryx2::prelude::ZeroCopySend;

/// Nanoseconds of `CLOCK_MONOTONIC`: comparable between processes on the same
/// machine (unlike [`std::time::Instant`], whose value cannot be sent).
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable `timespec` for the duration of the
    // call, and CLOCK_MONOTONIC is a clock id every Linux kernel supports.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    // clock_gettime can only fail with EFAULT/EINVAL, i.e. never here.
    debug_assert_eq!(rc, 0, "clock_gettime(CLOCK_MONOTONIC) failed");
    (ts.tv_sec as u64)
        .wrapping_mul(1_000_000_000)
        .wrapping_add(ts.tv_nsec as u64)
}

/// Pixel layout of a frame's payload. A `u32` newtype rather than a Rust enum,
/// so that an unknown value from another process is representable (and
/// reported by [`PixelFormat::bytes_per_pixel`]) instead of being undefined
/// behaviour.
#[repr(C)]
#[derive(Clone, Copy, Default, PartialEq, Eq, Hash, ZeroCopySend)]
pub struct PixelFormat(pub u32);

impl PixelFormat {
    /// 8-bit blue, green, red, interleaved (OpenCV's default).
    pub const BGR8: Self = Self(0);
    /// 8-bit grey.
    pub const GRAY8: Self = Self(1);
    /// YUV 4:2:2, Y0 U Y1 V (what most webcams deliver raw).
    pub const YUYV: Self = Self(2);

    /// Bytes per pixel, or `None` for a value this build does not know.
    pub const fn bytes_per_pixel(self) -> Option<u32> {
        match self {
            Self::BGR8 => Some(3),
            Self::GRAY8 => Some(1),
            Self::YUYV => Some(2),
            _ => None,
        }
    }

    /// Lower-case name (`"bgr8"`, `"gray8"`, `"yuyv"`), `None` if unknown.
    pub const fn name(self) -> Option<&'static str> {
        match self {
            Self::BGR8 => Some("bgr8"),
            Self::GRAY8 => Some("gray8"),
            Self::YUYV => Some("yuyv"),
            _ => None,
        }
    }
}

impl fmt::Debug for PixelFormat {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.name() {
            Some(name) => f.write_str(name),
            None => write!(f, "PixelFormat({})", self.0),
        }
    }
}

/// The user header of a frame; the pixels are the `[u8]` payload beside it,
/// row after row, `stride` bytes apart.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct FrameHeader {
    /// Sequence number given by the source, one per captured frame.
    pub seq: u64,
    /// `monotonic_ns()` when the frame was captured (or read, in replay).
    pub capture_ns: u64,
    /// Index of the frame in the source (container frame number in replay).
    pub frame: u64,
    /// Source timestamp of the frame (presentation time), nanoseconds.
    pub t_ns: u64,
    pub width: u32,
    pub height: u32,
    /// Bytes from the start of one row to the start of the next.
    pub stride: u32,
    pub format: PixelFormat,
}

impl FrameHeader {
    /// `stride × height`: the payload length this header describes, if the
    /// product fits in `usize`.
    pub fn payload_len(&self) -> Option<usize> {
        (self.stride as usize).checked_mul(self.height as usize)
    }

    /// This header's geometry beside the `len` bytes its pixels came in, for
    /// the error of a buffer that does not hold them: `N bytes for WxH stride S`.
    pub fn buffer_mismatch(&self, len: usize) -> String {
        format!(
            "{len} bytes for {}x{} stride {}",
            self.width, self.height, self.stride
        )
    }
}

/// The fused hand detection of one frame (stage 2's output).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct DetectionMsg {
    pub seq: u64,
    pub capture_ns: u64,
    pub frame: u64,
    pub t_ns: u64,
    /// Palm centre, full-frame pixels (OpenCV convention: column c is x = c).
    pub x_px: f64,
    pub y_px: f64,
    pub radius_px: f64,
    /// 0..1.
    pub confidence: f32,
    /// 1 if a hand was found in this frame; the position fields are 0 otherwise.
    pub detected: u8,
    /// 1 if the outlier filter kept the detection.
    pub kept: u8,
    /// Which detector won: one of the `SOURCE_*` constants.
    pub source: u8,
    /// The static detector the stage runs: one of the `DETECTOR_*` constants.
    pub detector: u8,
    /// Size of the frame the detection is in (the workspace map needs it).
    pub width: u32,
    pub height: u32,
    /// The landmark network's 21 hand landmarks (x, y in full-frame pixels,
    /// z relative depth in the same scale), valid when `has_landmarks` is 1.
    pub landmarks: [[f32; 3]; 21],
    pub has_landmarks: u8,
    /// 1 if this detection restarts the track: the landmark network found
    /// the hand far from the model-free run before it (stage 3 sets it; the
    /// smoother then forgets its window). See `stages::outlier::reacquire`.
    pub restart: u8,
}

impl DetectionMsg {
    pub const SOURCE_NONE: u8 = 0;
    pub const SOURCE_SKIN: u8 = 1;
    pub const SOURCE_CASCADE: u8 = 2;
    pub const SOURCE_MOTION: u8 = 3;
    pub const SOURCE_LANDMARKS: u8 = 4;

    pub const DETECTOR_SKIN: u8 = 1;
    pub const DETECTOR_CASCADE: u8 = 2;
    pub const DETECTOR_LANDMARKS: u8 = 3;

    /// The name of a `DETECTOR_*` code, as `--detector` spells it.
    pub const fn detector_name(code: u8) -> &'static str {
        match code {
            Self::DETECTOR_SKIN => "skin",
            Self::DETECTOR_CASCADE => "cascade",
            Self::DETECTOR_LANDMARKS => "landmarks",
            _ => "unknown",
        }
    }
}

/// Where a path point came from, carried to the sink so a live run's
/// trajectory has the same columns as a replay's: the raw detection of the
/// frame the point is for, the smoothed point, and (from stage 5 on) its
/// place in the arm's workspace.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct Track {
    /// The frame the point is for.
    pub point_frame: u64,
    /// Source timestamp of `point_frame`, nanoseconds.
    pub t_ns: u64,
    pub raw_x_px: f64,
    pub raw_y_px: f64,
    pub smooth_x_px: f64,
    pub smooth_y_px: f64,
    pub arm_x_m: f64,
    pub arm_y_m: f64,
    /// 1 if `point_frame` had a detection, and 1 if the outlier filter kept it.
    pub detected: u8,
    pub kept: u8,
    /// Size of the frame, pixels.
    pub width: u32,
    pub height: u32,
    /// The landmarks of `point_frame`'s detection, valid when `has_landmarks` is 1.
    pub landmarks: [[f32; 3]; 21],
    pub has_landmarks: u8,
    /// The detect stage's static detector (a `DetectionMsg::DETECTOR_*` code).
    pub detector: u8,
}

/// A point of the smoothed path (stage 4's output). Smoothing looks ahead, so
/// the point published on the arrival of frame `frame` is for the earlier frame
/// `point_frame = frame − lag_frames`.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct PathPointMsg {
    pub seq: u64,
    pub capture_ns: u64,
    /// The frame whose arrival produced this point.
    pub frame: u64,
    /// The frame the point is for.
    pub point_frame: u64,
    /// Source timestamp of `point_frame`, nanoseconds.
    pub t_ns: u64,
    pub x_px: f64,
    pub y_px: f64,
    pub lag_frames: u32,
    /// 1 if the path has a value here (0 before the first detection).
    pub valid: u8,
    /// Frame size, for the workspace map.
    pub width: u32,
    pub height: u32,
    pub track: Track,
}

/// A path point scaled into the arm's workspace (stage 5's output), metres.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct ArmPointMsg {
    pub seq: u64,
    pub capture_ns: u64,
    pub frame: u64,
    pub point_frame: u64,
    pub x_m: f64,
    pub y_m: f64,
    pub track: Track,
}

/// Joint angles and the servo pulses that command them (stages 6–7).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct CommandMsg {
    pub seq: u64,
    pub capture_ns: u64,
    pub frame: u64,
    pub point_frame: u64,
    pub theta1_deg: f64,
    pub theta2_deg: f64,
    /// Pulse width per joint, whole microseconds.
    pub pulse_us: [u16; 2],
    pub track: Track,
}

/// Calls macro `$m` with every message type but frames, as `Variant: Type`
/// pairs (the variant named as in [`MessageType`]): the one list the
/// engine's enums over message types are generated from, so a new message
/// type is added here and in [`MessageType`] only.
macro_rules! with_message_types {
    ($m:ident) => {
        $m! {
            Detection: $crate::msg::DetectionMsg,
            PathPoint: $crate::msg::PathPointMsg,
            ArmPoint: $crate::msg::ArmPointMsg,
            Command: $crate::msg::CommandMsg,
            RecordStatus: $crate::msg::RecordStatusMsg,
            Ack: $crate::msg::AckMsg
        }
    };
}
pub(crate) use with_message_types;

/// What a serial arm acknowledged: the pulses its firmware outputs, as its
/// newest STATUS answer says (the command sink's `acks` output, for a view).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct AckMsg {
    /// The command after which the answer was read.
    pub seq: u64,
    pub capture_ns: u64,
    pub frame: u64,
    /// Pulse width per joint the device outputs, µs (0: joint not active yet).
    pub pulse_us: [u16; 2],
    /// Targets acknowledged and refused so far.
    pub acked: u64,
    pub refused: u64,
}

/// What a `record` sink is doing, one per frame it takes (for a view's
/// countdown and recording indicator).
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, ZeroCopySend)]
pub struct RecordStatusMsg {
    pub seq: u64,
    pub capture_ns: u64,
    pub frame: u64,
    /// Frames written so far (repeats included).
    pub written: u64,
    /// Of those, written again for frames the source lost.
    pub repeated: u64,
    /// Frames the recording will have at most.
    pub limit: u64,
    /// Countdown left, ms (0 once recording).
    pub countdown_ms: u64,
    /// The rate the video is written at.
    pub fps: f64,
    /// One of the `STATE_*` constants.
    pub state: u8,
}

impl RecordStatusMsg {
    /// Counting down: frames are shown, not written.
    pub const STATE_COUNTDOWN: u8 = 0;
    pub const STATE_RECORDING: u8 = 1;
    /// The limit is reached (or the source ended): the file is being finished.
    pub const STATE_DONE: u8 = 2;
}

/// The kinds of data a pipeline connection can carry. The pipeline validator
/// checks that both ends of a connection name the same one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum MessageType {
    Frame,
    Detection,
    PathPoint,
    ArmPoint,
    Command,
    RecordStatus,
    Ack,
}

/// The names of [`MessageType`]s, as written in pipeline files.
pub const MESSAGE_TYPES: &[&str] = &[
    "frame",
    "detection",
    "path_point",
    "arm_point",
    "command",
    "record_status",
    "ack",
];

impl MessageType {
    pub const ALL: [MessageType; 7] = [
        MessageType::Frame,
        MessageType::Detection,
        MessageType::PathPoint,
        MessageType::ArmPoint,
        MessageType::Command,
        MessageType::RecordStatus,
        MessageType::Ack,
    ];

    /// The name used in pipeline files (an element of [`MESSAGE_TYPES`]).
    pub const fn name(self) -> &'static str {
        match self {
            MessageType::Frame => "frame",
            MessageType::Detection => "detection",
            MessageType::PathPoint => "path_point",
            MessageType::ArmPoint => "arm_point",
            MessageType::Command => "command",
            MessageType::RecordStatus => "record_status",
            MessageType::Ack => "ack",
        }
    }

    /// The inverse of [`MessageType::name`].
    pub fn from_name(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|t| t.name() == name)
    }
}

impl fmt::Display for MessageType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A [`MessageType`] name that is not one of [`MESSAGE_TYPES`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown message type {name:?} (known: frame, detection, path_point, arm_point, command, record_status, ack)")]
pub struct UnknownMessageType {
    pub name: String,
}

impl FromStr for MessageType {
    type Err = UnknownMessageType;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::from_name(s).ok_or_else(|| UnknownMessageType { name: s.to_owned() })
    }
}

/// A message type that can be sent as a typed payload. The bounds are what
/// iceoryx2 needs (`ZeroCopySend + Debug`, `Default` for loaning) plus what the
/// in-process channels need (`Send + 'static`).
pub trait Message:
    Copy + fmt::Debug + Default + PartialEq + ZeroCopySend + Send + Sync + 'static
{
    const TYPE: MessageType;
    /// Sequence number of the frame this message was derived from.
    fn seq(&self) -> u64;
    /// `monotonic_ns()` of that frame's capture.
    fn capture_ns(&self) -> u64;
    /// Sets `seq` (the end of a stream is a message whose `seq` is `u64::MAX`).
    fn set_seq(&mut self, seq: u64);
}

macro_rules! impl_message {
    ($($ty:ty => $kind:expr),* $(,)?) => {$(
        impl Message for $ty {
            const TYPE: MessageType = $kind;
            fn seq(&self) -> u64 {
                self.seq
            }
            fn capture_ns(&self) -> u64 {
                self.capture_ns
            }
            fn set_seq(&mut self, seq: u64) {
                self.seq = seq;
            }
        }
    )*};
}

impl_message! {
    FrameHeader => MessageType::Frame,
    DetectionMsg => MessageType::Detection,
    PathPointMsg => MessageType::PathPoint,
    ArmPointMsg => MessageType::ArmPoint,
    CommandMsg => MessageType::Command,
    RecordStatusMsg => MessageType::RecordStatus,
    AckMsg => MessageType::Ack,
}

// The wire layout is part of the contract between processes: a change here
// must be deliberate (and all processes rebuilt together).
const _: () = {
    use core::mem::{align_of, size_of};
    assert!(size_of::<FrameHeader>() == 48 && align_of::<FrameHeader>() == 8);
    assert!(size_of::<Track>() == 336);
    assert!(size_of::<DetectionMsg>() == 328);
    assert!(size_of::<PathPointMsg>() == 408);
    assert!(size_of::<ArmPointMsg>() == 384);
    assert!(size_of::<CommandMsg>() == 392);
    assert!(size_of::<RecordStatusMsg>() == 72);
    assert!(size_of::<AckMsg>() == 48);
};

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn message_type_names_round_trip() {
        assert_eq!(MESSAGE_TYPES.len(), MessageType::ALL.len());
        for (t, name) in MessageType::ALL.iter().zip(MESSAGE_TYPES) {
            assert_eq!(t.name(), *name);
            assert_eq!(name.parse::<MessageType>(), Ok(*t));
        }
        assert!("frames".parse::<MessageType>().is_err());
    }

    #[test]
    fn monotonic_clock_advances() {
        let a = monotonic_ns();
        let b = monotonic_ns();
        assert!(a > 0 && b >= a);
    }

    #[test]
    fn pixel_format_sizes() {
        assert_eq!(PixelFormat::BGR8.bytes_per_pixel(), Some(3));
        assert_eq!(PixelFormat(99).bytes_per_pixel(), None);
        assert_eq!(format!("{:?}", PixelFormat(99)), "PixelFormat(99)");
    }
}
