//! `aero run --foxglove [ADDR]`: the live topics ([`crate::daemon::live`]) served over the
//! Foxglove WebSocket protocol (`foxglove.websocket.v1`, the official SDK), for
//! Foxglove and PlotJuggler to plot while the rig learns.
//!
//! It lives here, beside the MAVLink hand-off, rather than in the bridge: the SDK
//! is the wire (as the `mavlink` crate is MAVLink's), and what is left is which
//! topics carry what — the controller's schema, the record's own columns. A
//! bridge module would only pass bytes through.
//!
//! Read-only: no capability is advertised, so the SDK refuses client publishing,
//! parameters and services — an unsigned way around MAVLink signing to the
//! motors. Bound beyond loopback it warns: anyone who reaches the port sees the
//! rig's live state.
//!
//! The loop never waits on it: it replaces a [`Snapshot`] in a `watch` channel
//! every few samples (the same point it publishes MAVLink's), and a task on the
//! auxiliary runtime publishes the latest one; snapshots it had no time for are
//! skipped and counted (`snapshots_skipped` on `/aero/link`, and the summary).
//! The SDK queues per client and drops the oldest for a slow one.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use anyhow::Context as _;
use foxglove::{RawChannel, Schema, WebSocketServerHandle};
use tokio::sync::watch;

use crate::daemon::live::{self, Snapshot};

/// `--foxglove` without an address: Foxglove's own default.
pub const DEFAULT_ADDR: &str = "127.0.0.1:8765";

/// Messages queued per client before the oldest are dropped (about 1 s of every
/// topic at the snapshot rate).
const CLIENT_BACKLOG: usize = 1024;

/// What the publisher did, for the run's summary.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct FoxgloveReport {
    /// The address it listened on (the port chosen when 0 was asked for).
    pub address: String,
    /// Snapshots published, and those skipped because it fell behind.
    pub published: u64,
    pub skipped: u64,
}

/// The running server and its publisher.
pub struct FoxgloveServer {
    /// The SDK's context the channels and the server belong to (kept for their life).
    _ctx: Arc<foxglove::Context>,
    handle: Option<WebSocketServerHandle>,
    task: tokio::task::JoinHandle<()>,
    address: SocketAddr,
    published: Arc<AtomicU64>,
    skipped: Arc<AtomicU64>,
}

/// Whether clients beyond this host can reach `addr`.
pub fn beyond_loopback(addr: &SocketAddr) -> bool {
    !addr.ip().is_loopback()
}

impl FoxgloveServer {
    /// Binds `addr` (port 0: any free port, see [`FoxgloveServer::address`]) on
    /// `aux` and publishes what arrives on `snapshots`.
    pub async fn start(
        addr: SocketAddr,
        aux: &tokio::runtime::Handle,
        mut snapshots: watch::Receiver<Snapshot>,
    ) -> anyhow::Result<Self> {
        if beyond_loopback(&addr) {
            tracing::warn!(
                "Foxglove server on {addr}: anyone who reaches it sees the rig's live state \
                 (it is read-only: no publishing, parameters or services); bind 127.0.0.1 \
                 and tunnel (ssh -L) to keep it on this host"
            );
        }
        let ctx = foxglove::Context::new();
        let channels = live::TOPICS
            .iter()
            .zip(live::schemas())
            .map(|(topic, schema)| {
                ctx.channel_builder(topic.name)
                    .message_encoding("json")
                    .schema(Schema::new(topic.schema_name, "jsonschema", schema))
                    .build_raw()
                    .with_context(|| format!("Foxglove channel {}", topic.name))
            })
            .collect::<anyhow::Result<Vec<Arc<RawChannel>>>>()?;
        let server = ctx
            .websocket_server()
            .name(format!("aero {}", env!("CARGO_PKG_VERSION")))
            .bind(addr.ip().to_string(), addr.port())
            .message_backlog_size(CLIENT_BACKLOG)
            .tokio_runtime(aux);
        let handle = aux
            .spawn(server.start())
            .await
            .context("Foxglove server start-up task")?
            .map_err(|e| anyhow::anyhow!("cannot serve Foxglove on {addr}: {e}"))?;
        let address = SocketAddr::new(addr.ip(), handle.port());
        let published = Arc::new(AtomicU64::new(0));
        let skipped = Arc::new(AtomicU64::new(0));
        let (p, s) = (published.clone(), skipped.clone());
        let task = aux.spawn(async move {
            let mut last: Option<u64> = None;
            while snapshots.changed().await.is_ok() {
                let snap = *snapshots.borrow_and_update();
                if let Some(l) = last {
                    s.fetch_add(snap.seq.saturating_sub(l + 1), Ordering::Relaxed);
                }
                last = Some(snap.seq);
                for (ch, msg) in channels
                    .iter()
                    .zip(live::messages(&snap, s.load(Ordering::Relaxed)))
                {
                    ch.log(&msg);
                }
                p.fetch_add(1, Ordering::Relaxed);
            }
        });
        Ok(Self {
            _ctx: ctx,
            handle: Some(handle),
            task,
            address,
            published,
            skipped,
        })
    }

    /// Where it listens.
    pub fn address(&self) -> SocketAddr {
        self.address
    }

    /// Stops the publisher and closes the clients' connections.
    pub async fn stop(mut self) -> FoxgloveReport {
        self.task.abort();
        if let Some(h) = self.handle.take() {
            let _ = tokio::time::timeout(std::time::Duration::from_secs(2), h.stop().wait()).await;
        }
        FoxgloveReport {
            address: self.address.to_string(),
            published: self.published.load(Ordering::Relaxed),
            skipped: self.skipped.load(Ordering::Relaxed),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_loopback_is_quiet() {
        for (a, beyond) in [
            ("127.0.0.1:8765", false),
            ("[::1]:8765", false),
            ("0.0.0.0:8765", true),
            ("192.0.2.7:8765", true),
        ] {
            assert_eq!(beyond_loopback(&a.parse().unwrap()), beyond, "{a}");
        }
        assert!(!beyond_loopback(&DEFAULT_ADDR.parse().unwrap()));
    }
}
