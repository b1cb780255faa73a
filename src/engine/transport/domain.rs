//! iceoryx2 configuration and stale-resource cleanup.
//!
//! All of mimic's iceoryx2 resources live in a *domain*: a file-name prefix
//! (`iox2_<domain>_`) under `/dev/shm` and `/tmp/iceoryx2`. Processes see each
//! other only within one domain, so tests (and a second pipeline on the same
//! machine) can run beside a live pipeline, and cleanup touches only mimic's
//! own files, never another iceoryx2 user's.
//!
//! The configuration is built in code and handed to every node explicitly:
//! iceoryx2 then never looks for a config file, so it never logs its "No
//! config file was loaded" warning.
//!
//! A process that dies without dropping its node (SIGKILL, a crash, an abort)
//! leaves its node, ports and shared memory behind. iceoryx2 can tell that the
//! node is dead (its monitoring lock is gone) and remove everything it owned;
//! [`cleanup_stale`] does that for a domain and is meant to be called by the
//! supervisor before it starts a pipeline's processes. (Measured with
//! iceoryx2 0.10: a killed child counts as dead as soon as it has exited,
//! before it is reaped — its locks go with the process, not with its zombie.
//! A supervisor should reap its children anyway.)
//!
//! What stays for good is one 16-byte file per domain, iceoryx2's node
//! counter (`/dev/shm/iox2_<domain>_…global_mgmt`), shared by all processes
//! of the domain. That is harmless for a fixed domain, but a test that uses
//! a fresh domain per run should [`remove_domain`] when it is done.

use core::time::Duration;
use std::sync::Once;

use iceoryx2::config::Config;
use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::prelude::*;

use super::error::TransportError;

/// The domain used when none is given.
pub const DEFAULT_DOMAIN: &str = "mimic";

const MAX_DOMAIN_LEN: usize = 48;

/// How long [`cleanup_stale`] waits for another process that is cleaning the
/// same dead node at the same time.
const CLEANUP_WAIT: Duration = Duration::from_millis(500);

/// Checks a domain name: 1–48 characters of `[A-Za-z0-9_-]`.
pub fn validate_domain(domain: &str) -> Result<(), TransportError> {
    let bad = |reason| TransportError::InvalidName {
        what: "domain",
        name: domain.to_owned(),
        reason,
    };
    if domain.is_empty() {
        return Err(bad("empty"));
    }
    if domain.len() > MAX_DOMAIN_LEN {
        return Err(bad("longer than 48 characters"));
    }
    if !domain
        .bytes()
        .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'-')
    {
        return Err(bad("only letters, digits, '_' and '-' are allowed"));
    }
    Ok(())
}

/// The iceoryx2 configuration of a domain: iceoryx2's defaults with the
/// domain's file prefix.
pub fn iceoryx2_config(domain: &str) -> Result<Config, TransportError> {
    validate_domain(domain)?;
    let prefix = format!("iox2_{domain}_");
    let prefix = FileName::new(prefix.as_bytes()).map_err(|e| TransportError::Domain {
        domain: domain.to_owned(),
        op: "building the file prefix",
        source: Box::new(e),
    })?;
    let mut config = Config::default();
    config.global.prefix = prefix;
    Ok(config)
}

/// iceoryx2's log level unless `IOX2_LOG_LEVEL` says otherwise.
const IOX2_DEFAULT_LEVEL: LogLevel = LogLevel::Warn;

/// Sets iceoryx2's own log level once per process: `IOX2_LOG_LEVEL` if set,
/// else warnings and errors only (iceoryx2 prints to stderr; its info output
/// is not useful to mimic's users).
pub(crate) fn init_iceoryx2_logging() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Without a config file iceoryx2 warns, on first use of its global
        // config (dead-node cleanup uses it), that it takes the defaults —
        // which is what mimic intends. Load it once quietly.
        iceoryx2::prelude::set_log_level(LogLevel::Error);
        let _ = Config::global_config();
        set_log_level_from_env_or(IOX2_DEFAULT_LEVEL);
    });
}

/// The nodes of a domain by state, as iceoryx2 sees them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NodeCensus {
    pub alive: usize,
    pub dead: usize,
    /// Nodes of processes this user may not inspect.
    pub inaccessible: usize,
    /// Nodes whose files are inconsistent (half created or half removed).
    pub undefined: usize,
}

/// Counts the nodes of `domain` (ipc only; local and crossbeam leave nothing
/// behind).
pub fn census(domain: &str) -> Result<NodeCensus, TransportError> {
    let config = iceoryx2_config(domain)?;
    let mut census = NodeCensus::default();
    list_nodes(domain, &config, |state| match state {
        NodeState::Alive(_) => census.alive += 1,
        NodeState::Dead(_) => census.dead += 1,
        NodeState::Inaccessible(_) => census.inaccessible += 1,
        NodeState::Undefined(_) => census.undefined += 1,
    })?;
    Ok(census)
}

/// Calls `each` with every node of `domain`.
fn list_nodes(
    domain: &str,
    config: &Config,
    mut each: impl FnMut(NodeState<ipc_threadsafe::Service>),
) -> Result<(), TransportError> {
    Node::<ipc_threadsafe::Service>::list(config, |state| {
        each(state);
        CallbackProgression::Continue
    })
    .map_err(|e| TransportError::Domain {
        domain: domain.to_owned(),
        op: "listing nodes",
        source: Box::new(e),
    })
}

/// What [`cleanup_stale`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct CleanupReport {
    /// Dead nodes found.
    pub dead: usize,
    /// Dead nodes whose resources were removed.
    pub cleaned: usize,
    /// Dead nodes that could not be removed (permissions, or another process
    /// still busy removing them); each is logged.
    pub failed: usize,
}

/// Removes the nodes, ports and services that dead processes left in `domain`.
/// Services still used by a live node stay; a service only the dead node used
/// disappears with it (its shared memory in `/dev/shm` included).
pub fn cleanup_stale(domain: &str) -> Result<CleanupReport, TransportError> {
    init_iceoryx2_logging();
    let config = iceoryx2_config(domain)?;
    let mut dead = Vec::new();
    list_nodes(domain, &config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
    })?;

    let mut report = CleanupReport {
        dead: dead.len(),
        ..CleanupReport::default()
    };
    // Two runs starting at once both clean up: removing a dead node whose
    // service the other has just removed makes iceoryx2 warn on stderr that
    // the service does not exist, which is the state the cleanup is after.
    // At the default level only its errors show while it runs; each node
    // it cannot remove is logged below.
    let _quiet = (!dead.is_empty()).then(QuietIceoryx2::new);
    for view in dead {
        let pid = view.details().as_ref().map(|d| d.process_id().value());
        let name = view
            .details()
            .as_ref()
            .map(|d| d.name().as_str().to_owned());
        match view.blocking_remove_stale_resources(CLEANUP_WAIT) {
            Ok(()) => {
                report.cleaned += 1;
                tracing::info!(
                    domain,
                    pid,
                    node = name.as_deref(),
                    "removed a dead iceoryx2 node"
                );
            }
            Err(error) => {
                report.failed += 1;
                tracing::warn!(
                    domain,
                    pid,
                    node = name.as_deref(),
                    ?error,
                    "cannot remove a dead iceoryx2 node"
                );
            }
        }
    }
    Ok(report)
}

/// Raises iceoryx2's log level from mimic's default
/// ([`IOX2_DEFAULT_LEVEL`]) to errors while it lives, and puts it back;
/// a level the user asked for through `IOX2_LOG_LEVEL` is left alone.
struct QuietIceoryx2(bool);

impl QuietIceoryx2 {
    fn new() -> Self {
        let default = std::env::var_os("IOX2_LOG_LEVEL").is_none();
        if default {
            set_log_level(LogLevel::Error);
        }
        Self(default)
    }
}

impl Drop for QuietIceoryx2 {
    fn drop(&mut self) {
        if self.0 {
            set_log_level(IOX2_DEFAULT_LEVEL);
        }
    }
}

/// Removes what is left of a domain nobody uses any more: iceoryx2's
/// per-domain node counter. Does nothing and returns `Ok(false)` while the
/// domain has any node (alive, or dead and not yet cleaned up); `Ok(true)`
/// once the counter is gone (or was never there).
///
/// For tests and tools that use a throw-away domain. It must not race with a
/// process starting in the same domain (which would then share a counter
/// with nobody), so call it only when no process will use the domain again.
pub fn remove_domain(domain: &str) -> Result<bool, TransportError> {
    if census(domain)? != NodeCensus::default() {
        return Ok(false);
    }
    let config = iceoryx2_config(domain)?;
    // SAFETY: iceoryx2 requires that no process uses the domain while its
    // management segment is removed. The census just found no node in it —
    // every iceoryx2 user of a domain has one, this process included — and
    // the caller promises (see above) that none is being started.
    unsafe { iceoryx2::testing::remove_global_mgmt_segment::<ipc_threadsafe::Service>(&config) }
        .map(|_| true)
        .map_err(|e| TransportError::Domain {
            domain: domain.to_owned(),
            op: "removing the management segment",
            source: Box::new(e),
        })
}
