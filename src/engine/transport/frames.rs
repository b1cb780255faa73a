//! The frame ports: [`FramePublisher`] loans a buffer ([`FrameLoan`]) that
//! the stage fills in place and sends; [`FrameSubscriber`] receives a
//! [`FrameSample`] that borrows the same memory until it is dropped.

use core::fmt;
use core::time::Duration;
use std::sync::Arc;

use super::{channel, iox, IpcService, LocalService, SeqTracker, TransportError};
use crate::msg::FrameHeader;
use iox::Receive as _;

pub(super) enum FramePubInner {
    Ipc(Box<iox::FramePublisher<IpcService>>),
    Local(Box<iox::FramePublisher<LocalService>>),
    Shared(channel::SharedFramePublisher),
    Copy(channel::CopyFramePublisher),
}

/// Publishes frames: [`loan`](Self::loan) a buffer, write the pixels into
/// it, [`send`](Self::send) it.
pub struct FramePublisher {
    pub(super) inner: FramePubInner,
}

impl FramePublisher {
    /// A buffer of `len` pixel bytes with `header` attached, to be written in
    /// place and passed to [`send`](Self::send). One loan at a time: a second
    /// `loan` before the first is sent or dropped fails on iceoryx2.
    pub fn loan(&mut self, header: FrameHeader, len: usize) -> Result<FrameLoan, TransportError> {
        let inner = match &mut self.inner {
            FramePubInner::Ipc(p) => LoanInner::Ipc(p.loan(header, len)?),
            FramePubInner::Local(p) => LoanInner::Local(p.loan(header, len)?),
            FramePubInner::Shared(p) => LoanInner::Shared(p.loan(len)?, header),
            FramePubInner::Copy(p) => LoanInner::Staged(p.loan(header, len)?),
        };
        Ok(FrameLoan { inner })
    }

    /// Sends a loan of this publisher. Under `Fifo` this may wait for a full
    /// subscriber.
    pub fn send(&mut self, loan: FrameLoan) -> Result<(), TransportError> {
        match (&mut self.inner, loan.inner) {
            (FramePubInner::Ipc(p), LoanInner::Ipc(s)) => p.send(s),
            (FramePubInner::Local(p), LoanInner::Local(s)) => p.send(s),
            (FramePubInner::Shared(p), LoanInner::Shared(f, header)) => p.send(f, header),
            (FramePubInner::Copy(p), LoanInner::Staged(s)) => p.send(s),
            _ => Err(TransportError::ForeignLoan {
                service: self.service().to_owned(),
            }),
        }
    }

    /// Loans, copies `pixels` in and sends: for a stage that has its frame
    /// in a buffer of its own already.
    pub fn send_copy(&mut self, header: FrameHeader, pixels: &[u8]) -> Result<(), TransportError> {
        let mut loan = self.loan(header, pixels.len())?;
        loan.pixels_mut().copy_from_slice(pixels);
        self.send(loan)
    }

    /// Largest frame (pixel bytes) this publisher can loan.
    pub fn max_len(&self) -> usize {
        match &self.inner {
            FramePubInner::Ipc(p) => p.max_len(),
            FramePubInner::Local(p) => p.max_len(),
            FramePubInner::Shared(p) => p.max_len(),
            FramePubInner::Copy(p) => p.max_len(),
        }
    }

    /// Pixel buffers the transport has copied so far: one per subscriber per
    /// frame for [`Transport::CrossbeamCopy`](super::Transport::CrossbeamCopy), always 0 for the zero-copy
    /// transports (the zero-copy tests assert this).
    pub fn copies(&self) -> u64 {
        match &self.inner {
            FramePubInner::Copy(p) => p.copies(),
            _ => 0,
        }
    }

    publisher_bookkeeping!(FramePubInner[Ipc, Local, Shared, Copy], "Frames");
}

impl fmt::Debug for FramePublisher {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FramePublisher")
            .field("service", &self.service())
            .field("max_len", &self.max_len())
            .field("sent", &self.sent())
            .finish()
    }
}

pub(super) enum LoanInner {
    Ipc(iox::FrameSampleMut<IpcService>),
    Local(iox::FrameSampleMut<LocalService>),
    /// The header stays beside the buffer until `send` puts it in.
    Shared(Arc<channel::SharedFrame>, FrameHeader),
    Staged(channel::Staged),
}

/// A frame buffer lent by a [`FramePublisher`]: on iceoryx2, a chunk of the
/// shared memory the subscribers will read. Dropping it unsent gives it back.
pub struct FrameLoan {
    pub(super) inner: LoanInner,
}

impl FrameLoan {
    pub fn header(&self) -> &FrameHeader {
        match &self.inner {
            LoanInner::Ipc(s) => &s.user_header().header,
            LoanInner::Local(s) => &s.user_header().header,
            LoanInner::Shared(_, header) => header,
            LoanInner::Staged(s) => &s.header,
        }
    }

    pub fn header_mut(&mut self) -> &mut FrameHeader {
        match &mut self.inner {
            LoanInner::Ipc(s) => &mut s.user_header_mut().header,
            LoanInner::Local(s) => &mut s.user_header_mut().header,
            LoanInner::Shared(_, header) => header,
            LoanInner::Staged(s) => &mut s.header,
        }
    }

    /// Pixel bytes in this loan.
    pub fn len(&self) -> usize {
        match &self.inner {
            LoanInner::Ipc(s) => s.payload().len(),
            LoanInner::Local(s) => s.payload().len(),
            LoanInner::Shared(f, _) => f.len(),
            LoanInner::Staged(s) => s.len,
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The buffer to write the pixels into, in place. Its bytes are those of
    /// an earlier frame (or zeros): write all of them.
    pub fn pixels_mut(&mut self) -> &mut [u8] {
        match &mut self.inner {
            LoanInner::Ipc(s) => s.payload_mut(),
            LoanInner::Local(s) => s.payload_mut(),
            LoanInner::Shared(f, _) => match Arc::get_mut(f) {
                Some(f) => f.pixels_mut(),
                // Unreachable: a loaned buffer is not shared before `send`
                // (it was unique when loaned, and only the loan holds it).
                None => &mut [],
            },
            LoanInner::Staged(s) => &mut s.buf[..s.len],
        }
    }

    /// Copies `pixels` into the loan; they must be exactly [`len`](Self::len)
    /// bytes.
    pub fn copy_from_slice(&mut self, pixels: &[u8]) -> Result<(), TransportError> {
        let len = self.len();
        if pixels.len() != len {
            return Err(TransportError::LengthMismatch {
                len,
                got: pixels.len(),
            });
        }
        self.pixels_mut().copy_from_slice(pixels);
        Ok(())
    }
}

impl fmt::Debug for FrameLoan {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FrameLoan")
            .field("header", self.header())
            .field("len", &self.len())
            .finish()
    }
}

pub(super) enum FrameSubInner {
    Ipc(Box<iox::FrameSubscriber<IpcService>>),
    Local(Box<iox::FrameSubscriber<LocalService>>),
    Shared(channel::SharedFrameSubscriber),
    Copy(channel::CopyFrameSubscriber),
}

/// Receives frames.
pub struct FrameSubscriber {
    pub(super) inner: FrameSubInner,
}

impl FrameSubscriber {
    /// The next frame if one is waiting.
    pub fn try_recv(&mut self) -> Result<Option<FrameSample>, TransportError> {
        Ok(match &mut self.inner {
            FrameSubInner::Ipc(s) => s.try_recv()?.map(SampleInner::Ipc),
            FrameSubInner::Local(s) => s.try_recv()?.map(SampleInner::Local),
            FrameSubInner::Shared(s) => s.try_recv().map(SampleInner::Shared),
            FrameSubInner::Copy(s) => s.try_recv().map(SampleInner::Copied),
        }
        .map(|inner| FrameSample { inner }))
    }

    /// The next frame, waiting (asleep) up to `timeout` for one to arrive.
    pub fn recv_timeout(
        &mut self,
        timeout: Duration,
    ) -> Result<Option<FrameSample>, TransportError> {
        let inner = match &mut self.inner {
            FrameSubInner::Ipc(s) => iox::recv_timeout(&mut **s, timeout)?.map(SampleInner::Ipc),
            FrameSubInner::Local(s) => {
                iox::recv_timeout(&mut **s, timeout)?.map(SampleInner::Local)
            }
            FrameSubInner::Shared(s) => s.recv_timeout(timeout).map(SampleInner::Shared),
            FrameSubInner::Copy(s) => s.recv_timeout(timeout).map(SampleInner::Copied),
        };
        Ok(inner.map(|inner| FrameSample { inner }))
    }

    subscriber_bookkeeping!(FrameSubInner[Ipc, Local, Shared, Copy], "Frames");
}

impl fmt::Debug for FrameSubscriber {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FrameSubscriber")
            .field("service", &self.service())
            .field("received", &self.received())
            .field("dropped", &self.dropped())
            .finish()
    }
}

pub(super) enum SampleInner {
    Ipc(iox::FrameSampleRef<IpcService>),
    Local(iox::FrameSampleRef<LocalService>),
    Shared(Arc<channel::SharedFrame>),
    Copied(channel::CopiedFrame),
}

/// A received frame. `pixels()` borrows the publisher's buffer (shared memory
/// on ipc) for as long as the sample lives; drop it to give the buffer back.
pub struct FrameSample {
    pub(super) inner: SampleInner,
}

impl FrameSample {
    pub fn header(&self) -> &FrameHeader {
        match &self.inner {
            SampleInner::Ipc(s) => &s.user_header().header,
            SampleInner::Local(s) => &s.user_header().header,
            SampleInner::Shared(f) => &f.header,
            SampleInner::Copied(f) => &f.header,
        }
    }

    /// The pixel bytes, in place. `pixels().as_ptr()` is the address the
    /// zero-copy tests check against the publisher's loan.
    pub fn pixels(&self) -> &[u8] {
        match &self.inner {
            SampleInner::Ipc(s) => s.payload(),
            SampleInner::Local(s) => s.payload(),
            SampleInner::Shared(f) => f.pixels(),
            SampleInner::Copied(f) => f.pixels(),
        }
    }
}

impl fmt::Debug for FrameSample {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("FrameSample")
            .field("header", self.header())
            .field("len", &self.pixels().len())
            .finish()
    }
}
