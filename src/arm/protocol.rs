//! The binary serial protocol between mimic and the arm firmware, host side.
//!
//! The firmware in `firmware/` drives the servos; this module is the other
//! end of its wire format, described byte by byte in `firmware/PROTOCOL.md`.
//! In short, every frame is
//!
//! ```text
//! 0x00  COBS( type | seq u16 | body | CRC-32 u32 )  0x00        (all little-endian)
//! ```
//!
//! * **COBS** removes every 0x00 from the frame, so 0x00 is an unambiguous
//!   delimiter: after line noise, a dropped byte or a reset, the receiver is
//!   back in step at the next 0x00. Senders put a 0x00 *before* each frame as
//!   well, so noise between frames becomes a frame of its own and is
//!   rejected instead of spoiling the next one.
//! * **CRC-32** (the zlib/Ethernet polynomial) rejects corrupted frames: any
//!   single changed byte, and any other damage with probability 1 − 2⁻³².
//! * **seq** numbers frames. The device echoes the request's seq in its
//!   answer and reports the last one it accepted, so the host can match
//!   acknowledgements and count what was lost.
//!
//! The same layouts are implemented in C in
//! `firmware/mimic_arm/src/mimic_protocol.c`; both implementations are
//! checked against the shared test vectors in `firmware/test/vectors.txt`.
//!
//! Everything here works on fixed-size buffers and never allocates, so
//! encoding a target per video frame costs well under a microsecond.

use std::fmt;

use thiserror::Error;

/// Version of the message layouts. Host and firmware must match exactly.
pub const PROTOCOL_VERSION: u8 = 1;
/// Joints a message can carry (the ATmega328P firmware drives 2).
pub const MAX_JOINTS: usize = 4;
/// Largest payload (type, seq, body; without the CRC) of any message.
pub const MAX_PAYLOAD: usize = 32;
/// Payload plus CRC: what COBS encodes.
pub const MAX_DECODED: usize = MAX_PAYLOAD + 4;
/// Largest COBS encoding of a frame (no delimiters).
pub const MAX_ENCODED: usize = MAX_DECODED + 1;
/// Largest frame on the wire, with the leading and trailing 0x00.
pub const MAX_WIRE: usize = MAX_ENCODED + 2;
/// Smallest valid decoded frame: type, seq and CRC.
pub const MIN_DECODED: usize = 7;

/// Message types. Host → device below 0x80, device → host from 0x80.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum MsgType {
    Hello = 0x01,
    Config = 0x02,
    Target = 0x03,
    StatusRequest = 0x04,
    HelloReply = 0x81,
    Status = 0x82,
}

impl MsgType {
    pub fn from_u8(b: u8) -> Option<Self> {
        Some(match b {
            0x01 => MsgType::Hello,
            0x02 => MsgType::Config,
            0x03 => MsgType::Target,
            0x04 => MsgType::StatusRequest,
            0x81 => MsgType::HelloReply,
            0x82 => MsgType::Status,
            _ => return None,
        })
    }

    /// Upper-case name as used in `firmware/test/vectors.txt`.
    pub fn name(self) -> &'static str {
        match self {
            MsgType::Hello => "HELLO",
            MsgType::Config => "CONFIG",
            MsgType::Target => "TARGET",
            MsgType::StatusRequest => "STATUS_REQ",
            MsgType::HelloReply => "HELLO_REPLY",
            MsgType::Status => "STATUS",
        }
    }
}

impl fmt::Display for MsgType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What the device says about a request (the `result` of a STATUS).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Outcome {
    Ok,
    /// A well-formed frame of a type the device does not handle.
    UnknownType,
    /// The body length does not fit the type.
    BadLength,
    /// A CONFIG value outside what the firmware accepts.
    BadValue,
    /// A TARGET before any CONFIG.
    NotConfigured,
    /// A TARGET whose joint count differs from the configured one.
    BadJoints,
    /// A code this host does not know (newer firmware).
    Other(u8),
}

impl Outcome {
    pub fn from_u8(b: u8) -> Self {
        match b {
            0 => Outcome::Ok,
            1 => Outcome::UnknownType,
            2 => Outcome::BadLength,
            3 => Outcome::BadValue,
            4 => Outcome::NotConfigured,
            5 => Outcome::BadJoints,
            other => Outcome::Other(other),
        }
    }

    pub fn to_u8(self) -> u8 {
        match self {
            Outcome::Ok => 0,
            Outcome::UnknownType => 1,
            Outcome::BadLength => 2,
            Outcome::BadValue => 3,
            Outcome::NotConfigured => 4,
            Outcome::BadJoints => 5,
            Outcome::Other(b) => b,
        }
    }
}

impl fmt::Display for Outcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Outcome::Ok => f.write_str("ok"),
            Outcome::UnknownType => f.write_str("unknown message type"),
            Outcome::BadLength => f.write_str("bad message length"),
            Outcome::BadValue => f.write_str("value out of range"),
            Outcome::NotConfigured => f.write_str("not configured"),
            Outcome::BadJoints => f.write_str("wrong number of joints"),
            Outcome::Other(b) => write!(f, "result code {b}"),
        }
    }
}

/// The STATUS flags byte.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct StatusFlags(pub u8);

impl StatusFlags {
    pub const CONFIGURED: u8 = 0x01;
    pub const WATCHDOG: u8 = 0x02;
    pub const ACTIVE: u8 = 0x04;
    pub const SLEWING: u8 = 0x08;

    /// Joint limits have been received.
    pub fn configured(self) -> bool {
        self.0 & Self::CONFIGURED != 0
    }
    /// The link watchdog tripped: the arm holds its last position.
    pub fn watchdog(self) -> bool {
        self.0 & Self::WATCHDOG != 0
    }
    /// Pulses are being output.
    pub fn active(self) -> bool {
        self.0 & Self::ACTIVE != 0
    }
    /// The speed limit is still moving the output toward the target.
    pub fn slewing(self) -> bool {
        self.0 & Self::SLEWING != 0
    }
}

/// Up to [`MAX_JOINTS`] values, one per joint, without allocation.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct PerJoint<T: Copy + Default> {
    len: u8,
    items: [T; MAX_JOINTS],
}

impl<T: Copy + Default> PerJoint<T> {
    /// `None` if `values` is empty or longer than [`MAX_JOINTS`].
    pub fn from_slice(values: &[T]) -> Option<Self> {
        if values.is_empty() || values.len() > MAX_JOINTS {
            return None;
        }
        let mut items = [T::default(); MAX_JOINTS];
        items[..values.len()].copy_from_slice(values);
        Some(PerJoint {
            len: values.len() as u8,
            items,
        })
    }

    /// An empty set (only STATUS may carry zero joints).
    pub fn empty() -> Self {
        PerJoint {
            len: 0,
            items: [T::default(); MAX_JOINTS],
        }
    }

    pub fn as_slice(&self) -> &[T] {
        &self.items[..usize::from(self.len)]
    }

    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl<T: Copy + Default, const N: usize> From<[T; N]> for PerJoint<T> {
    /// `N` must be 1..=MAX_JOINTS (checked at compile time).
    fn from(a: [T; N]) -> Self {
        const { assert!(N >= 1 && N <= MAX_JOINTS) };
        let mut items = [T::default(); MAX_JOINTS];
        items[..N].copy_from_slice(&a);
        PerJoint {
            len: N as u8,
            items,
        }
    }
}

impl<T: Copy + Default + fmt::Debug> fmt::Debug for PerJoint<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.as_slice()).finish()
    }
}

/// Pulse widths in microseconds, one per joint.
pub type Pulses = PerJoint<u16>;

/// The pulse range one joint may be sent.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct PulseRange {
    pub min_us: u16,
    pub max_us: u16,
}

/// Firmware release.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub struct FirmwareVersion {
    pub major: u8,
    pub minor: u8,
    pub patch: u8,
}

impl fmt::Display for FirmwareVersion {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{}.{}", self.major, self.minor, self.patch)
    }
}

/// The device's answer to HELLO.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct HelloReply {
    pub version: u8,
    pub firmware: FirmwareVersion,
    /// Joints the firmware drives; CONFIG and TARGET carry exactly this many.
    pub joints: u8,
    pub period_us: u16,
    /// Pulse bounds CONFIG may use.
    pub min_us: u16,
    pub max_us: u16,
    pub watchdog_max_ms: u16,
}

/// Joint limits and safety settings.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Config {
    /// Hold the last position after this long without a TARGET.
    pub watchdog_ms: u16,
    /// Largest change of a pulse per PWM period; 0 = no speed limit.
    pub max_step_us: u16,
    pub limits: PerJoint<PulseRange>,
}

/// The device's state, sent as the answer to every request and, with
/// `reply_to == 0`, when the watchdog trips.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Status {
    /// Type of the request answered; 0 for an unsolicited report.
    pub reply_to: u8,
    pub result: Outcome,
    pub flags: StatusFlags,
    /// Seq of the last frame the device accepted.
    pub last_seq: u16,
    /// Corrupted or truncated frames received (wrapping counter).
    pub bad_frames: u16,
    /// Intact frames refused (unknown type, bad length or values).
    pub rejected: u16,
    /// Target values clamped to the joint limits.
    pub clamped: u16,
    /// Accepted frames whose seq did not follow the previous one.
    pub seq_gaps: u16,
    pub watchdog_trips: u16,
    /// Device clock in microseconds (wraps after ~71 minutes).
    pub time_us: u32,
    /// Pulses being output (0 for joints not yet active).
    pub out: Pulses,
}

impl Status {
    /// The request type this answers, `None` for an unsolicited report.
    pub fn reply_to(&self) -> Option<MsgType> {
        MsgType::from_u8(self.reply_to)
    }
}

/// A message of either direction.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Message {
    Hello { version: u8 },
    HelloReply(HelloReply),
    Config(Config),
    Target(Pulses),
    StatusRequest,
    Status(Status),
}

impl Message {
    pub fn msg_type(&self) -> MsgType {
        match self {
            Message::Hello { .. } => MsgType::Hello,
            Message::HelloReply(_) => MsgType::HelloReply,
            Message::Config(_) => MsgType::Config,
            Message::Target(_) => MsgType::Target,
            Message::StatusRequest => MsgType::StatusRequest,
            Message::Status(_) => MsgType::Status,
        }
    }
}

/// A numbered message.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Frame {
    pub seq: u16,
    pub msg: Message,
}

/// Why a message could not be encoded.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum EncodeError {
    #[error("a {kind} message needs 1..={MAX_JOINTS} joints, got {joints}")]
    Joints { kind: MsgType, joints: usize },
}

/// Why received bytes were not a valid frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum FrameError {
    #[error("frame longer than {MAX_ENCODED} bytes before a delimiter")]
    Oversize,
    #[error("invalid COBS encoding")]
    Cobs,
    #[error("frame too short ({len} bytes decoded, at least {MIN_DECODED} needed)")]
    Short { len: usize },
    #[error("CRC mismatch (frame says {stated:#010x}, bytes give {computed:#010x})")]
    Crc { stated: u32, computed: u32 },
    /// Intact (the CRC matches) but of a type this side does not know.
    #[error("unknown message type {msg_type:#04x} (seq {seq})")]
    UnknownType { msg_type: u8, seq: u16 },
    /// Intact but with a body that does not fit its type.
    #[error("{msg_type} message (seq {seq}) with a {len}-byte body")]
    Length {
        msg_type: MsgType,
        seq: u16,
        len: usize,
    },
}

impl FrameError {
    /// Whether the frame was damaged in transit (as opposed to intact but not
    /// understood, which the firmware answers with a refusal).
    pub fn is_corruption(&self) -> bool {
        matches!(
            self,
            FrameError::Oversize
                | FrameError::Cobs
                | FrameError::Short { .. }
                | FrameError::Crc { .. }
        )
    }
}

const CRC_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// CRC-32 as in zlib, Ethernet and PNG (reflected 0xEDB88320, init and final
/// XOR 0xFFFFFFFF): `crc32(b"123456789") == 0xCBF43926`.
pub fn crc32(data: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in data {
        crc = CRC_TABLE[usize::from((crc as u8) ^ b)] ^ (crc >> 8);
    }
    !crc
}

/// COBS-encodes `src` into `dst` (no delimiter). Returns the encoded length,
/// or `None` if `dst` is too small (`src.len() + src.len() / 254 + 1` always
/// suffices).
pub fn cobs_encode(src: &[u8], dst: &mut [u8]) -> Option<usize> {
    let mut code_at = 0usize;
    let mut out = 1usize;
    let mut code = 1u8;
    if dst.is_empty() {
        return None;
    }
    for &b in src {
        if b == 0 {
            *dst.get_mut(code_at)? = code;
            code_at = out;
            out += 1;
            code = 1;
        } else {
            *dst.get_mut(out)? = b;
            out += 1;
            code += 1;
            if code == 0xFF {
                *dst.get_mut(code_at)? = code;
                code_at = out;
                out += 1;
                code = 1;
            }
        }
    }
    *dst.get_mut(code_at)? = code;
    Some(out)
}

/// Strictly decodes one COBS frame (without its delimiter) into `dst`.
/// Rejects a 0x00 inside, a block running past the end, and output that does
/// not fit.
pub fn cobs_decode(src: &[u8], dst: &mut [u8]) -> Result<usize, FrameError> {
    let (mut i, mut out) = (0usize, 0usize);
    while i < src.len() {
        let code = src[i];
        i += 1;
        if code == 0 {
            return Err(FrameError::Cobs);
        }
        let run = usize::from(code - 1);
        let block = src.get(i..i + run).ok_or(FrameError::Cobs)?;
        if block.contains(&0) {
            return Err(FrameError::Cobs);
        }
        dst.get_mut(out..out + run)
            .ok_or(FrameError::Oversize)?
            .copy_from_slice(block);
        i += run;
        out += run;
        if code != 0xFF && i < src.len() {
            *dst.get_mut(out).ok_or(FrameError::Oversize)? = 0;
            out += 1;
        }
    }
    Ok(out)
}

/// Little-endian writer over a fixed buffer; every message fits in
/// [`MAX_PAYLOAD`], which the encoders guarantee by construction.
struct Writer<'a> {
    buf: &'a mut [u8; MAX_PAYLOAD],
    len: usize,
}

impl Writer<'_> {
    fn u8(&mut self, v: u8) {
        self.buf[self.len] = v;
        self.len += 1;
    }
    fn u16(&mut self, v: u16) {
        self.buf[self.len..self.len + 2].copy_from_slice(&v.to_le_bytes());
        self.len += 2;
    }
    fn u32(&mut self, v: u32) {
        self.buf[self.len..self.len + 4].copy_from_slice(&v.to_le_bytes());
        self.len += 4;
    }
}

fn le16(b: &[u8], at: usize) -> u16 {
    u16::from_le_bytes([b[at], b[at + 1]])
}

fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

fn check_joints(kind: MsgType, n: usize, allow_zero: bool) -> Result<(), EncodeError> {
    if (n == 0 && !allow_zero) || n > MAX_JOINTS {
        Err(EncodeError::Joints { kind, joints: n })
    } else {
        Ok(())
    }
}

impl Frame {
    pub fn new(seq: u16, msg: Message) -> Self {
        Frame { seq, msg }
    }

    /// Serialises type, seq and body into `out`; returns the length.
    pub fn payload(&self, out: &mut [u8; MAX_PAYLOAD]) -> Result<usize, EncodeError> {
        let mut w = Writer { buf: out, len: 0 };
        w.u8(self.msg.msg_type() as u8);
        w.u16(self.seq);
        match &self.msg {
            Message::Hello { version } => w.u8(*version),
            Message::HelloReply(h) => {
                w.u8(h.version);
                w.u8(h.firmware.major);
                w.u8(h.firmware.minor);
                w.u8(h.firmware.patch);
                w.u8(h.joints);
                w.u16(h.period_us);
                w.u16(h.min_us);
                w.u16(h.max_us);
                w.u16(h.watchdog_max_ms);
            }
            Message::Config(c) => {
                check_joints(MsgType::Config, c.limits.len(), false)?;
                w.u8(c.limits.len() as u8);
                w.u16(c.watchdog_ms);
                w.u16(c.max_step_us);
                for r in c.limits.as_slice() {
                    w.u16(r.min_us);
                    w.u16(r.max_us);
                }
            }
            Message::Target(p) => {
                check_joints(MsgType::Target, p.len(), false)?;
                for &us in p.as_slice() {
                    w.u16(us);
                }
            }
            Message::StatusRequest => {}
            Message::Status(s) => {
                check_joints(MsgType::Status, s.out.len(), true)?;
                w.u8(s.reply_to);
                w.u8(s.result.to_u8());
                w.u8(s.flags.0);
                w.u8(s.out.len() as u8);
                w.u16(s.last_seq);
                w.u16(s.bad_frames);
                w.u16(s.rejected);
                w.u16(s.clamped);
                w.u16(s.seq_gaps);
                w.u16(s.watchdog_trips);
                w.u32(s.time_us);
                for &us in s.out.as_slice() {
                    w.u16(us);
                }
            }
        }
        Ok(w.len)
    }

    /// Encodes the frame as it goes on the wire: `0x00`, the COBS bytes,
    /// `0x00`. Returns the number of bytes written to `out`.
    pub fn encode(&self, out: &mut [u8; MAX_WIRE]) -> Result<usize, EncodeError> {
        let mut raw = [0u8; MAX_DECODED];
        let mut payload = [0u8; MAX_PAYLOAD];
        let n = self.payload(&mut payload)?;
        raw[..n].copy_from_slice(&payload[..n]);
        raw[n..n + 4].copy_from_slice(&crc32(&payload[..n]).to_le_bytes());
        out[0] = 0;
        // MAX_WIRE leaves room for the worst case, so this cannot fail.
        let e = cobs_encode(&raw[..n + 4], &mut out[1..MAX_WIRE - 1]).unwrap_or(0);
        out[1 + e] = 0;
        Ok(e + 2)
    }

    /// Convenience: the wire bytes as a vector (tests, tools; the sending
    /// path uses [`encode`](Self::encode) on a stack buffer).
    pub fn to_wire(&self) -> Result<Vec<u8>, EncodeError> {
        let mut buf = [0u8; MAX_WIRE];
        let n = self.encode(&mut buf)?;
        Ok(buf[..n].to_vec())
    }

    /// Parses payload bytes (type, seq, body; the CRC already checked).
    pub fn parse_payload(p: &[u8]) -> Result<Frame, FrameError> {
        if p.len() < 3 {
            return Err(FrameError::Short { len: p.len() });
        }
        let seq = le16(p, 1);
        let body = &p[3..];
        let Some(kind) = MsgType::from_u8(p[0]) else {
            return Err(FrameError::UnknownType {
                msg_type: p[0],
                seq,
            });
        };
        let bad_len = FrameError::Length {
            msg_type: kind,
            seq,
            len: body.len(),
        };
        let msg = match kind {
            MsgType::Hello => {
                if body.len() != 1 {
                    return Err(bad_len);
                }
                Message::Hello { version: body[0] }
            }
            MsgType::HelloReply => {
                if body.len() != 13 {
                    return Err(bad_len);
                }
                Message::HelloReply(HelloReply {
                    version: body[0],
                    firmware: FirmwareVersion {
                        major: body[1],
                        minor: body[2],
                        patch: body[3],
                    },
                    joints: body[4],
                    period_us: le16(body, 5),
                    min_us: le16(body, 7),
                    max_us: le16(body, 9),
                    watchdog_max_ms: le16(body, 11),
                })
            }
            MsgType::Config => {
                let n = usize::from(*body.first().ok_or(bad_len)?);
                if n == 0 || n > MAX_JOINTS || body.len() != 5 + 4 * n {
                    return Err(bad_len);
                }
                let mut limits = PerJoint::<PulseRange>::empty();
                limits.len = n as u8;
                for (j, r) in limits.items.iter_mut().take(n).enumerate() {
                    *r = PulseRange {
                        min_us: le16(body, 5 + 4 * j),
                        max_us: le16(body, 7 + 4 * j),
                    };
                }
                Message::Config(Config {
                    watchdog_ms: le16(body, 1),
                    max_step_us: le16(body, 3),
                    limits,
                })
            }
            MsgType::Target => {
                if body.is_empty() || body.len() > 2 * MAX_JOINTS || !body.len().is_multiple_of(2) {
                    return Err(bad_len);
                }
                Message::Target(read_pulses(body, 0, body.len() / 2))
            }
            MsgType::StatusRequest => {
                if !body.is_empty() {
                    return Err(bad_len);
                }
                Message::StatusRequest
            }
            MsgType::Status => {
                if body.len() < 20 {
                    return Err(bad_len);
                }
                let n = usize::from(body[3]);
                if n > MAX_JOINTS || body.len() != 20 + 2 * n {
                    return Err(bad_len);
                }
                Message::Status(Status {
                    reply_to: body[0],
                    result: Outcome::from_u8(body[1]),
                    flags: StatusFlags(body[2]),
                    last_seq: le16(body, 4),
                    bad_frames: le16(body, 6),
                    rejected: le16(body, 8),
                    clamped: le16(body, 10),
                    seq_gaps: le16(body, 12),
                    watchdog_trips: le16(body, 14),
                    time_us: le32(body, 16),
                    out: read_pulses(body, 20, n),
                })
            }
        };
        Ok(Frame { seq, msg })
    }

    /// Decodes one frame from its COBS bytes (without the 0x00 delimiters).
    pub fn decode(encoded: &[u8]) -> Result<Frame, FrameError> {
        if encoded.len() > MAX_ENCODED {
            return Err(FrameError::Oversize);
        }
        let mut raw = [0u8; MAX_DECODED];
        let n = cobs_decode(encoded, &mut raw)?;
        if n < MIN_DECODED {
            return Err(FrameError::Short { len: n });
        }
        let (payload, crc) = raw[..n].split_at(n - 4);
        let stated = le32(crc, 0);
        let computed = crc32(payload);
        if stated != computed {
            return Err(FrameError::Crc { stated, computed });
        }
        Frame::parse_payload(payload)
    }
}

fn read_pulses(b: &[u8], at: usize, n: usize) -> Pulses {
    let mut p = Pulses::empty();
    p.len = n as u8;
    for (j, us) in p.items.iter_mut().take(n).enumerate() {
        *us = le16(b, at + 2 * j);
    }
    p
}

/// Splits a byte stream at 0x00 delimiters and decodes each frame.
///
/// Empty frames (consecutive delimiters) are padding and produce nothing; a
/// frame longer than [`MAX_ENCODED`] is reported once as
/// [`FrameError::Oversize`] when its delimiter arrives.
#[derive(Clone, Debug)]
pub struct Decoder {
    buf: [u8; MAX_ENCODED],
    len: usize,
    overflow: bool,
}

impl Default for Decoder {
    fn default() -> Self {
        Self::new()
    }
}

impl Decoder {
    pub fn new() -> Self {
        Decoder {
            buf: [0; MAX_ENCODED],
            len: 0,
            overflow: false,
        }
    }

    /// Feeds one byte; returns a result when a non-empty frame ends.
    pub fn push(&mut self, byte: u8) -> Option<Result<Frame, FrameError>> {
        if byte != 0 {
            match self.buf.get_mut(self.len) {
                Some(slot) => {
                    *slot = byte;
                    self.len += 1;
                }
                None => self.overflow = true,
            }
            return None;
        }
        let (len, overflow) = (self.len, self.overflow);
        self.len = 0;
        self.overflow = false;
        if overflow {
            Some(Err(FrameError::Oversize))
        } else if len == 0 {
            None
        } else {
            Some(Frame::decode(&self.buf[..len]))
        }
    }

    /// Feeds a slice, calling `on_frame` for every frame that ends in it.
    pub fn feed(&mut self, bytes: &[u8], mut on_frame: impl FnMut(Result<Frame, FrameError>)) {
        for &b in bytes {
            if let Some(r) = self.push(b) {
                on_frame(r);
            }
        }
    }

    /// Bytes of an unfinished frame held so far.
    pub fn pending(&self) -> usize {
        self.len
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn target(seq: u16, a: u16, b: u16) -> Frame {
        Frame::new(seq, Message::Target(Pulses::from([a, b])))
    }

    fn status() -> Status {
        Status {
            reply_to: MsgType::Target as u8,
            result: Outcome::Ok,
            flags: StatusFlags(StatusFlags::CONFIGURED | StatusFlags::ACTIVE),
            last_seq: 77,
            bad_frames: 3,
            rejected: 1,
            clamped: 9,
            seq_gaps: 2,
            watchdog_trips: 4,
            time_us: 0xDEAD_BEEF,
            out: Pulses::from([1500, 1200]),
        }
    }

    #[test]
    fn crc32_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }

    #[test]
    fn cobs_known_examples() {
        // From Cheshire & Baker's paper / the usual COBS examples.
        let cases: &[(&[u8], &[u8])] = &[
            (&[], &[0x01]),
            (&[0x00], &[0x01, 0x01]),
            (&[0x00, 0x00], &[0x01, 0x01, 0x01]),
            (&[0x00, 0x11, 0x00], &[0x01, 0x02, 0x11, 0x01]),
            (&[0x11, 0x22, 0x00, 0x33], &[0x03, 0x11, 0x22, 0x02, 0x33]),
            (&[0x11, 0x22, 0x33, 0x44], &[0x05, 0x11, 0x22, 0x33, 0x44]),
            (&[0x11, 0x00, 0x00, 0x00], &[0x02, 0x11, 0x01, 0x01, 0x01]),
        ];
        for (raw, enc) in cases {
            let mut buf = [0u8; 16];
            let n = cobs_encode(raw, &mut buf).unwrap();
            assert_eq!(&buf[..n], *enc, "{raw:02x?}");
            let mut back = [0u8; 16];
            let m = cobs_decode(enc, &mut back).unwrap();
            assert_eq!(&back[..m], *raw);
        }
    }

    #[test]
    fn cobs_rejects_malformed() {
        let mut out = [0u8; 16];
        assert_eq!(
            cobs_decode(&[0x05, 0x11, 0x22], &mut out),
            Err(FrameError::Cobs)
        );
        assert_eq!(cobs_decode(&[0x02, 0x00], &mut out), Err(FrameError::Cobs));
        assert_eq!(cobs_decode(&[0x00], &mut out), Err(FrameError::Cobs));
        assert!(cobs_decode(&[0x05, 1, 2, 3, 4], &mut [0u8; 3]).is_err());
        assert!(cobs_encode(&[1, 2, 3], &mut [0u8; 3]).is_none());
        assert!(cobs_encode(&[1, 2, 3], &mut []).is_none());
    }

    #[test]
    fn every_message_round_trips() {
        let frames = [
            Frame::new(
                1,
                Message::Hello {
                    version: PROTOCOL_VERSION,
                },
            ),
            Frame::new(
                1,
                Message::HelloReply(HelloReply {
                    version: 1,
                    firmware: FirmwareVersion {
                        major: 1,
                        minor: 0,
                        patch: 0,
                    },
                    joints: 2,
                    period_us: 20000,
                    min_us: 400,
                    max_us: 2600,
                    watchdog_max_ms: 10000,
                }),
            ),
            Frame::new(
                2,
                Message::Config(Config {
                    watchdog_ms: 250,
                    max_step_us: 0,
                    limits: PerJoint::from([
                        PulseRange {
                            min_us: 500,
                            max_us: 1889,
                        },
                        PulseRange {
                            min_us: 500,
                            max_us: 2500,
                        },
                    ]),
                }),
            ),
            target(3, 1500, 1000),
            Frame::new(4, Message::StatusRequest),
            Frame::new(5, Message::Status(status())),
            Frame::new(
                6,
                Message::Status(Status {
                    out: Pulses::empty(),
                    ..status()
                }),
            ),
        ];
        for f in frames {
            let wire = f.to_wire().unwrap();
            assert_eq!(wire[0], 0);
            assert_eq!(*wire.last().unwrap(), 0);
            assert!(wire[1..wire.len() - 1].iter().all(|&b| b != 0));
            assert_eq!(Frame::decode(&wire[1..wire.len() - 1]), Ok(f), "{f:?}");
            let mut d = Decoder::new();
            let mut got = Vec::new();
            d.feed(&wire, |r| got.push(r));
            assert_eq!(got, vec![Ok(f)]);
        }
    }

    #[test]
    fn encoding_refuses_bad_joint_counts() {
        let f = Frame::new(
            1,
            Message::Status(Status {
                out: Pulses::empty(),
                ..status()
            }),
        );
        assert!(f.to_wire().is_ok());
        let empty_target = Frame::new(1, Message::Target(Pulses::empty()));
        assert_eq!(
            empty_target.to_wire(),
            Err(EncodeError::Joints {
                kind: MsgType::Target,
                joints: 0
            })
        );
        assert!(Pulses::from_slice(&[1, 2, 3, 4, 5]).is_none());
        assert!(Pulses::from_slice(&[]).is_none());
    }

    #[test]
    fn intact_but_unknown_frames_are_not_corruption() {
        // A frame with a valid CRC but an unknown type.
        let payload = [0x7Fu8, 0x05, 0x00];
        let mut raw = payload.to_vec();
        raw.extend_from_slice(&crc32(&payload).to_le_bytes());
        let mut enc = [0u8; 16];
        let n = cobs_encode(&raw, &mut enc).unwrap();
        let e = Frame::decode(&enc[..n]).unwrap_err();
        assert_eq!(
            e,
            FrameError::UnknownType {
                msg_type: 0x7F,
                seq: 5
            }
        );
        assert!(!e.is_corruption());
        assert!(FrameError::Crc {
            stated: 0,
            computed: 1
        }
        .is_corruption());
    }

    #[test]
    fn decoder_resyncs_after_noise_and_reports_oversize_once() {
        let good = target(9, 1234, 1777).to_wire().unwrap();
        let mut stream = vec![0x55u8; 100]; // noise longer than any frame
        stream.extend_from_slice(&good);
        stream.extend_from_slice(&[0x13, 0x37]); // short noise
        stream.extend_from_slice(&good);
        let mut d = Decoder::new();
        let mut got = Vec::new();
        d.feed(&stream, |r| got.push(r));
        assert_eq!(got.len(), 4, "{got:?}");
        assert_eq!(got[0], Err(FrameError::Oversize));
        assert_eq!(got[1], Ok(target(9, 1234, 1777)));
        // The short noise ends at the next frame's leading 0x00: it is a bad
        // frame of its own and the frame after it is intact.
        assert!(matches!(got[2], Err(e) if e.is_corruption()));
        assert_eq!(got[3], Ok(target(9, 1234, 1777)));
        assert_eq!(d.pending(), 0);
    }

    #[test]
    fn every_single_byte_corruption_and_truncation_is_rejected() {
        let f = Frame::new(5, Message::Status(status()));
        let wire = f.to_wire().unwrap();
        let body = &wire[1..]; // COBS bytes and the trailing delimiter
        let mut cases = 0;
        for i in 0..body.len() {
            for v in 0..=255u8 {
                if v == body[i] {
                    continue;
                }
                let mut s = vec![0u8];
                s.extend_from_slice(body);
                s[1 + i] = v;
                s.push(0);
                let mut d = Decoder::new();
                let mut bad = 0;
                d.feed(&s, |r| match r {
                    Ok(fr) => panic!("byte {i} = {v:#04x} accepted as {fr:?}"),
                    Err(e) => {
                        assert!(e.is_corruption(), "byte {i} = {v:#04x}: {e}");
                        bad += 1;
                    }
                });
                assert!(bad >= 1);
                cases += 1;
            }
        }
        assert_eq!(cases, body.len() * 255);
        for cut in 1..body.len() - 1 {
            let mut s = vec![0u8];
            s.extend_from_slice(&body[..cut]);
            s.push(0);
            assert!(matches!(
                Frame::decode(&s[1..s.len() - 1]),
                Err(e) if e.is_corruption()
            ));
        }
    }

    proptest! {
        #[test]
        fn prop_cobs_round_trip(data in prop::collection::vec(any::<u8>(), 0..600)) {
            let mut enc = vec![0u8; data.len() + data.len() / 254 + 1];
            let n = cobs_encode(&data, &mut enc).unwrap();
            prop_assert!(enc[..n].iter().all(|&b| b != 0));
            let mut dec = vec![0u8; data.len()];
            let m = cobs_decode(&enc[..n], &mut dec).unwrap();
            prop_assert_eq!(&dec[..m], &data[..]);
        }

        #[test]
        fn prop_target_round_trip(seq in any::<u16>(), us in prop::collection::vec(any::<u16>(), 1..=MAX_JOINTS)) {
            let f = Frame::new(seq, Message::Target(Pulses::from_slice(&us).unwrap()));
            let wire = f.to_wire().unwrap();
            let mut d = Decoder::new();
            let mut got = Vec::new();
            d.feed(&wire, |r| got.push(r));
            prop_assert_eq!(got, vec![Ok(f)]);
        }

        #[test]
        fn prop_status_round_trip(
            seq in any::<u16>(), reply_to in any::<u8>(), result in any::<u8>(), flags in any::<u8>(),
            counters in any::<[u16; 6]>(), time_us in any::<u32>(),
            us in prop::collection::vec(any::<u16>(), 0..=MAX_JOINTS),
        ) {
            let out = if us.is_empty() { Pulses::empty() } else { Pulses::from_slice(&us).unwrap() };
            let f = Frame::new(seq, Message::Status(Status {
                reply_to, result: Outcome::from_u8(result), flags: StatusFlags(flags),
                last_seq: counters[0], bad_frames: counters[1], rejected: counters[2],
                clamped: counters[3], seq_gaps: counters[4], watchdog_trips: counters[5],
                time_us, out,
            }));
            let wire = f.to_wire().unwrap();
            prop_assert_eq!(Frame::decode(&wire[1..wire.len() - 1]), Ok(f));
        }

        #[test]
        fn prop_random_bytes_never_panic_and_garbage_is_rejected(noise in prop::collection::vec(any::<u8>(), 0..200)) {
            let mut d = Decoder::new();
            d.feed(&noise, |_| {});
            // Whatever the noise left behind, a delimiter and a frame decode.
            let f = target(1, 1500, 1500);
            let mut got = Vec::new();
            d.feed(&f.to_wire().unwrap(), |r| got.push(r));
            prop_assert_eq!(got.last().copied(), Some(Ok(f)));
        }

        #[test]
        fn prop_single_byte_corruption_rejected(
            seq in any::<u16>(), a in any::<u16>(), b in any::<u16>(),
            pos in any::<prop::sample::Index>(), v in any::<u8>(),
        ) {
            let wire = target(seq, a, b).to_wire().unwrap();
            let i = 1 + pos.index(wire.len() - 1);
            prop_assume!(wire[i] != v);
            let mut s = wire.clone();
            s[i] = v;
            s.push(0);
            let mut d = Decoder::new();
            let mut ok = 0;
            d.feed(&s, |r| if r.is_ok() { ok += 1 });
            prop_assert_eq!(ok, 0);
        }
    }
}
