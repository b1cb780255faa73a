//! The typed message ports: [`Publisher<T>`] and [`Subscriber<T>`] for the
//! small `Copy` messages of [`crate::msg`], over whichever transport their
//! [`super::Context`] was made with.

use core::fmt;
use core::time::Duration;

use super::{channel, iox, IpcService, LocalService, SeqTracker, TransportError};
use crate::msg::Message;
use iox::Receive as _;

// ------------------------------------------------------------- messages

pub(super) enum PubInner<T: Message> {
    Ipc(Box<iox::MsgPublisher<IpcService, T>>),
    Local(Box<iox::MsgPublisher<LocalService, T>>),
    Channel(channel::MsgPublisher<T>),
}

/// Sends `T` messages to every subscriber of a service.
pub struct Publisher<T: Message> {
    pub(super) inner: PubInner<T>,
}

impl<T: Message> Publisher<T> {
    /// Sends one message. Under `Fifo` this may wait for a full subscriber.
    pub fn send(&mut self, msg: T) -> Result<(), TransportError> {
        match &mut self.inner {
            PubInner::Ipc(p) => p.send(msg),
            PubInner::Local(p) => p.send(msg),
            PubInner::Channel(p) => p.send(msg),
        }
    }

    publisher_bookkeeping!(PubInner[Ipc, Local, Channel], "Messages");
}

impl<T: Message> fmt::Debug for Publisher<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Publisher")
            .field("service", &self.service())
            .field("kind", &T::TYPE)
            .field("sent", &self.sent())
            .finish()
    }
}

pub(super) enum SubInner<T: Message> {
    Ipc(Box<iox::MsgSubscriber<IpcService, T>>),
    Local(Box<iox::MsgSubscriber<LocalService, T>>),
    Channel(channel::MsgSubscriber<T>),
}

/// Receives `T` messages from a service.
pub struct Subscriber<T: Message> {
    pub(super) inner: SubInner<T>,
}

impl<T: Message> Subscriber<T> {
    /// The next message if one is waiting.
    pub fn try_recv(&mut self) -> Result<Option<T>, TransportError> {
        match &mut self.inner {
            SubInner::Ipc(s) => s.try_recv(),
            SubInner::Local(s) => s.try_recv(),
            SubInner::Channel(s) => Ok(s.try_recv()),
        }
    }

    /// The next message, waiting (asleep) up to `timeout` for one to arrive;
    /// `Ok(None)` when none came.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<T>, TransportError> {
        match &mut self.inner {
            SubInner::Ipc(s) => iox::recv_timeout(&mut **s, timeout),
            SubInner::Local(s) => iox::recv_timeout(&mut **s, timeout),
            SubInner::Channel(s) => Ok(s.recv_timeout(timeout)),
        }
    }

    subscriber_bookkeeping!(SubInner[Ipc, Local, Channel], "Messages");
}

impl<T: Message> fmt::Debug for Subscriber<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Subscriber")
            .field("service", &self.service())
            .field("kind", &T::TYPE)
            .field("received", &self.received())
            .field("dropped", &self.dropped())
            .finish()
    }
}

// --------------------------------------------------------------- frames
