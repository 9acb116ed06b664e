//! The endpoints: one task each, moving raw frames between sockets and the vehicle task.
//!
//! Own transports rather than the `mavlink` crate's connections, for three reasons:
//! a UDP listener answers every recent peer (the crate answers only the last sender,
//! which any stray datagram can hijack), a TCP server takes many clients (up to a cap), and
//! every received datagram is seen whole, so garbage can be counted.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::{Duration, Instant};

use mavlink::dialects::common::MavMessage;
use mavlink::{AsyncMavlinkReader, MAVLinkMessageRaw};
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;

use super::config::Endpoint;
use super::counters::{VehicleCounters, add, inc};
use super::lanes::{Budget, LaneRx, LaneTx, RADIO_MAX_BAUD, lanes};
use super::{MavError, frame};

/// A frame received on endpoint `endpoint` (its index in the config), from `from`
/// where the transport knows the sender (UDP).
pub(crate) struct Inbound {
    pub(crate) frame: MAVLinkMessageRaw,
    pub(crate) endpoint: usize,
    pub(crate) from: Option<SocketAddr>,
}

/// Frames queued per endpoint (or per TCP client) before new ones are dropped.
const OUT_QUEUE: usize = 512;
/// A `udpin` peer that has sent nothing valid for this long is no longer served.
pub const PEER_EXPIRY: Duration = Duration::from_secs(30);
/// A `udpin` peer that has sent nothing valid for this long is idle: when the list
/// is full, the one idle longest makes room for a new sender. Ground stations send
/// a HEARTBEAT every second, so a live one is never idle.
pub const PEER_IDLE: Duration = Duration::from_secs(5);
/// At most this many `udpin` peers, so a spoofing flood cannot grow the list.
pub const MAX_PEERS: usize = 8;
/// Admissions queued from the vehicle task to a `udpin` endpoint.
const ADMIT_QUEUE: usize = 16;
const RECONNECT: Duration = Duration::from_secs(1);

/// What the vehicle task tells a `udpin` endpoint about a sender.
pub(crate) enum Admission {
    /// Serve it (its signed frame passed the signature *and* replay checks).
    Peer(SocketAddr),
    /// Send it these bytes once, and nothing else: our signed HEARTBEAT for a
    /// sender whose stamp is under the floor a crash left, so that its MAVLink
    /// stack takes our stamp and its next frame passes (it is not made a peer).
    Once(SocketAddr, Arc<[u8]>),
}

pub(crate) struct Opened {
    pub(crate) tx: LaneTx,
    pub(crate) task: JoinHandle<()>,
    pub(crate) local: Option<SocketAddr>,
    /// `udpin` with signing on: the vehicle task names the senders to serve here,
    /// once their frame has passed the signature *and* replay checks.
    pub(crate) admit: Option<mpsc::Sender<Admission>>,
}

#[derive(Clone)]
struct Ctx {
    endpoint: usize,
    inbound: mpsc::Sender<Inbound>,
    counters: Arc<VehicleCounters>,
    /// With signing on, a `udpin` sender becomes a peer only when the vehicle task
    /// admits it (a validly signed, fresh frame): neither a spoofed unsigned
    /// datagram nor a replayed signed one can point telemetry elsewhere.
    signed_only: bool,
    /// The vehicle's own (sysid, compid): a frame carrying them is our own,
    /// reflected, and never makes its sender a peer.
    own: (u8, u8),
}

impl Ctx {
    fn forward(&self, frame: MAVLinkMessageRaw, from: Option<SocketAddr>) {
        inc(&self.counters.rx_frames);
        let f = Inbound {
            frame,
            endpoint: self.endpoint,
            from,
        };
        if self.inbound.try_send(f).is_err() {
            inc(&self.counters.rx_overflow);
        }
    }
}

/// Binds what can be bound now (so a port in use is an error at start) and spawns the
/// endpoint's task. Links that come and go (tcpout, serial) reconnect inside the task.
pub(crate) async fn open(
    endpoint: usize,
    ep: Endpoint,
    inbound: mpsc::Sender<Inbound>,
    counters: Arc<VehicleCounters>,
    signed_only: bool,
    own: (u8, u8),
    tcp_cap: usize,
) -> Result<Opened, MavError> {
    let ctx = Ctx {
        endpoint,
        inbound,
        counters,
        signed_only,
        own,
    };
    let mut admit = None;
    let (tx, rx) = lanes(OUT_QUEUE);
    let io = |e: std::io::Error| MavError::Io {
        endpoint: ep.to_string(),
        source: e,
    };
    let (task, local) = match &ep {
        Endpoint::UdpIn(addr) => {
            let sock = UdpSocket::bind(addr).await.map_err(io)?;
            let local = sock.local_addr().ok();
            let (atx, arx) = mpsc::channel(ADMIT_QUEUE);
            admit = Some(atx);
            (tokio::spawn(udp_task(sock, None, rx, arx, ctx)), local)
        }
        Endpoint::UdpOut(dest) | Endpoint::UdpBcast(dest) => {
            let any: SocketAddr = if dest.is_ipv4() {
                "0.0.0.0:0".parse().expect("literal address")
            } else {
                "[::]:0".parse().expect("literal address")
            };
            let sock = UdpSocket::bind(any).await.map_err(io)?;
            if matches!(ep, Endpoint::UdpBcast(_)) {
                sock.set_broadcast(true).map_err(io)?;
            }
            let local = sock.local_addr().ok();
            // A fixed destination: nothing to admit (the sender is dropped at once).
            let (_, arx) = mpsc::channel(1);
            (
                tokio::spawn(udp_task(sock, Some(*dest), rx, arx, ctx)),
                local,
            )
        }
        Endpoint::TcpIn(addr) => {
            let listener = TcpListener::bind(addr).await.map_err(io)?;
            let local = listener.local_addr().ok();
            (tokio::spawn(tcpin_task(listener, rx, ctx, tcp_cap)), local)
        }
        Endpoint::TcpOut(addr) => {
            let addr = *addr;
            let task = tokio::spawn(reconnecting(rx, ctx, move || async move {
                let s = TcpStream::connect(addr).await?;
                let _ = s.set_nodelay(true);
                Ok(s)
            }));
            (task, None)
        }
        Endpoint::Serial { port, baud } => {
            let (port, baud) = (port.clone(), *baud);
            // A radio: streams get part of its bytes, replies the rest.
            let rx = if baud <= RADIO_MAX_BAUD {
                rx.with_budget(Budget::radio(baud), ctx.counters.clone())
            } else {
                rx
            };
            let task = tokio::spawn(reconnecting(rx, ctx, move || {
                let (port, baud) = (port.clone(), baud);
                async move {
                    use tokio_serial::SerialPortBuilderExt;
                    tokio_serial::new(port, baud)
                        .open_native_async()
                        .map_err(std::io::Error::from)
                }
            }));
            (task, None)
        }
    };
    Ok(Opened {
        tx,
        task,
        local,
        admit,
    })
}

/// `udpin` peers: who gets telemetry, each until [`PEER_EXPIRY`] after its last
/// admitted frame; at most [`MAX_PEERS`], the longest idle (over [`PEER_IDLE`])
/// replaced by a newcomer when full.
#[derive(Default)]
struct Peers(Vec<(SocketAddr, Instant)>);

/// What [`Peers::admit`] did with a sender.
#[derive(Debug, PartialEq, Eq)]
enum Admitted {
    Known,
    Added,
    /// Took the place of this idle peer.
    Replaced(SocketAddr),
    /// The list is full of peers heard within [`PEER_IDLE`].
    Refused,
}

impl Peers {
    fn admit(&mut self, from: SocketAddr, now: Instant) -> Admitted {
        self.0
            .retain(|(_, seen)| now.saturating_duration_since(*seen) < PEER_EXPIRY);
        if let Some(p) = self.0.iter_mut().find(|(a, _)| *a == from) {
            p.1 = now;
            return Admitted::Known;
        }
        if self.0.len() < MAX_PEERS {
            self.0.push((from, now));
            return Admitted::Added;
        }
        match self
            .0
            .iter_mut()
            .filter(|(_, seen)| now.saturating_duration_since(*seen) >= PEER_IDLE)
            .min_by_key(|(_, seen)| *seen)
        {
            Some(p) => {
                let old = p.0;
                *p = (from, now);
                Admitted::Replaced(old)
            }
            None => Admitted::Refused,
        }
    }

    /// [`Self::admit`], counted.
    fn admit_counted(&mut self, from: SocketAddr, counters: &VehicleCounters) {
        match self.admit(from, Instant::now()) {
            Admitted::Known | Admitted::Added => {}
            Admitted::Replaced(_) => inc(&counters.udpin_peers_replaced),
            Admitted::Refused => inc(&counters.udpin_peers_refused),
        }
    }
}

async fn udp_task(
    sock: UdpSocket,
    dest: Option<SocketAddr>,
    mut out: LaneRx,
    mut admit: mpsc::Receiver<Admission>,
    ctx: Ctx,
) {
    let mut peers = Peers::default();
    let mut admit_open = dest.is_none();
    let mut buf = vec![0u8; 65536];
    loop {
        tokio::select! {
            r = sock.recv_from(&mut buf) => {
                let Ok((n, from)) = r else {
                    // ICMP errors from an earlier send surface here; nothing to do but
                    // not spin on them.
                    tokio::time::sleep(Duration::from_millis(10)).await;
                    continue;
                };
                let (mut valid, mut foreign) = (false, false);
                let garbage = frame::split_datagram(&buf[..n], |f| {
                    valid = true;
                    foreign |= (f.system_id(), f.component_id()) != (u32::from(ctx.own.0), ctx.own.1);
                    ctx.forward(f, Some(from));
                });
                add(&ctx.counters.rx_garbage_bytes, garbage as u64);
                if !valid {
                    inc(&ctx.counters.rx_garbage_datagrams);
                } else if dest.is_none() && !ctx.signed_only && foreign {
                    peers.admit_counted(from, &ctx.counters);
                }
            }
            a = admit.recv(), if admit_open => match a {
                Some(a) => on_admission(a, &sock, &mut peers, &ctx.counters),
                None => admit_open = false,
            },
            f = out.recv() => {
                let Some((_, f)) = f else { return };
                // An admission queued before this frame goes first: the answer
                // to a new peer's first frame (a COMMAND_ACK) is queued just after
                // the admission its frame earned, and must reach it.
                while admit_open && let Ok(a) = admit.try_recv() {
                    on_admission(a, &sock, &mut peers, &ctx.counters);
                }
                let targets = dest.into_iter().chain(peers.0.iter().map(|(a, _)| *a));
                for to in targets {
                    // Never wait on the network: a full socket buffer drops the frame.
                    if sock.try_send_to(&f, to).is_err() {
                        inc(&ctx.counters.tx_dropped);
                    }
                }
            }
        }
    }
}

fn on_admission(a: Admission, sock: &UdpSocket, peers: &mut Peers, counters: &VehicleCounters) {
    match a {
        Admission::Peer(from) => peers.admit_counted(from, counters),
        Admission::Once(to, bytes) => {
            if sock.try_send_to(&bytes, to).is_err() {
                inc(&counters.tx_dropped);
            }
        }
    }
}

/// After a failed accept (no free descriptor: EMFILE, ENFILE), wait this long before
/// the next: the connection stays queued, so accepting again at once would spin.
const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);

async fn tcpin_task(listener: TcpListener, mut out: LaneRx, ctx: Ctx, cap: usize) {
    let mut clients: Vec<LaneTx> = Vec::new();
    let local = listener
        .local_addr()
        .map_or_else(|_| "?".to_owned(), |a| a.to_string());
    // Said once per run of refusals, not once per refused client.
    let mut refusing = false;
    loop {
        tokio::select! {
            acc = listener.accept() => {
                let (stream, from) = match acc {
                    Ok(a) => a,
                    Err(e) => {
                        inc(&ctx.counters.tcp_refused);
                        if !std::mem::replace(&mut refusing, true) {
                            tracing::warn!("MAVLink tcpin:{local}: cannot accept a client: {e}");
                        }
                        tokio::time::sleep(ACCEPT_BACKOFF).await;
                        continue;
                    }
                };
                clients.retain(|c| !c.is_closed());
                if clients.len() >= cap {
                    // Closed at once: the client sees the connection end before any
                    // frame, and the clients already served keep their share.
                    drop(stream);
                    inc(&ctx.counters.tcp_refused);
                    if !std::mem::replace(&mut refusing, true) {
                        tracing::warn!(
                            "MAVLink tcpin:{local}: refused {from}: {cap} clients already \
                             connected (mavlink.max_tcp_clients)"
                        );
                    }
                    continue;
                }
                refusing = false;
                let _ = stream.set_nodelay(true);
                let (tx, mut rx) = lanes(OUT_QUEUE);
                let ctx = ctx.clone();
                tokio::spawn(async move { run_stream(stream, &mut rx, &ctx).await });
                clients.push(tx);
            }
            f = out.recv() => {
                let Some((lane, f)) = f else { return };
                clients.retain(|c| match c.try_send(lane, f.clone()) {
                    Ok(()) => true,
                    Err(false) => {
                        inc(&ctx.counters.tx_dropped);
                        true
                    }
                    Err(true) => false,
                });
            }
        }
    }
}

async fn reconnecting<S, F, Fut>(mut out: LaneRx, ctx: Ctx, connect: F)
where
    S: AsyncRead + AsyncWrite + Send + Unpin + 'static,
    F: Fn() -> Fut,
    Fut: std::future::Future<Output = std::io::Result<S>>,
{
    loop {
        match connect().await {
            Ok(stream) => {
                run_stream(stream, &mut out, &ctx).await;
                if out.is_closed() {
                    return;
                }
            }
            Err(e) => tracing::debug!("MAVLink endpoint not connected: {e}"),
        }
        // Frames queued while down are stale by the time we reconnect.
        let wait = tokio::time::sleep(RECONNECT);
        tokio::pin!(wait);
        loop {
            tokio::select! {
                _ = &mut wait => break,
                f = out.recv() => match f {
                    Some(_) => inc(&ctx.counters.tx_dropped),
                    None => return,
                },
            }
        }
    }
}

/// Serves one byte stream until it fails or the vehicle stops.
async fn run_stream<S>(stream: S, out: &mut LaneRx, ctx: &Ctx)
where
    S: AsyncRead + AsyncWrite + Unpin,
{
    let (r, mut w) = tokio::io::split(stream);
    let mut reader = AsyncMavlinkReader::new(r);
    loop {
        tokio::select! {
            // Cancel-safe: a partly read frame stays buffered in the reader.
            r = reader.read_any_raw_message::<MavMessage>() => match r {
                Ok(f) => ctx.forward(f, None),
                Err(_) => return,
            },
            f = out.recv() => match f {
                Some((_, f)) => if w.write_all(&f).await.is_err() { return },
                None => return,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn addr(port: u16) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], port))
    }

    #[test]
    fn a_full_peer_list_gives_the_longest_idle_place_to_a_newcomer() {
        let t0 = Instant::now();
        let mut p = Peers::default();
        for i in 0..MAX_PEERS as u16 {
            let at = t0 + Duration::from_millis(u64::from(i));
            assert_eq!(p.admit(addr(1000 + i), at), Admitted::Added);
        }
        // All heard within PEER_IDLE: the newcomer waits.
        let soon = t0 + PEER_IDLE - Duration::from_millis(1);
        assert_eq!(p.admit(addr(2000), soon), Admitted::Refused);
        // Peer 1000 keeps talking; the others go quiet.
        let later = t0 + PEER_IDLE + Duration::from_millis(100);
        assert_eq!(p.admit(addr(1000), later), Admitted::Known);
        // 1001 is now the longest idle, and makes room.
        assert_eq!(p.admit(addr(2000), later), Admitted::Replaced(addr(1001)));
        assert_eq!(p.admit(addr(2001), later), Admitted::Replaced(addr(1002)));
        assert!(
            p.0.iter().any(|(a, _)| *a == addr(1000)),
            "the live one stays"
        );
        assert_eq!(p.0.len(), MAX_PEERS);
        // Past PEER_EXPIRY everyone silent is gone.
        let much_later = later + PEER_EXPIRY;
        assert_eq!(p.admit(addr(3000), much_later), Admitted::Added);
        assert_eq!(p.0.len(), 1);
    }
}
