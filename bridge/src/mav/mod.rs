//! The vehicle side of MAVLink 2: what makes `aero run` a live vehicle in
//! QGroundControl, MAVProxy and pymavlink scripts.
//!
//! # Wiring it into the daemon
//!
//! ```no_run
//! # async fn demo() -> Result<(), aero_bridge::mav::MavError> {
//! use aero_bridge::mav::*;
//! let (mut daemon, links) = channels(Telemetry::default());
//! let params = vec![ParamDef::new("KP_THETA", 2.0, 0.0, 20.0, "pitch P gain")];
//! let vehicle = MavVehicle::bind(VehicleConfig::default(), params).await?;
//! let counters = vehicle.counters();            // readable at any time
//! let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
//! let task = tokio::spawn(vehicle.run(links, async { let _ = stopped.await; }));
//!
//! // In the control loop, every Nth sample — never blocks, never allocates:
//! daemon.telemetry.send_replace(Telemetry { seq: 1, ..Default::default() });
//! // On a safety transition (drop-on-full; these are rare):
//! let _ = daemon.status.try_send(StatusText::new(Severity::Warning, "FAILSAFE: rig link lost"));
//! // Between two samples, apply what the ground asked:
//! while let Ok(req) = daemon.requests.try_recv() {
//!     match req {
//!         Request::SetParam { value, reply, .. } => { let _ = reply.send(Ok(value)); }
//!         Request::Arm { reply } | Request::Disarm { reply } | Request::SaveParams { reply } => {
//!             let _ = reply.send(Ok(()));
//!         }
//!     }
//! }
//! let _ = stop.send(());
//! task.await.ok();
//! # let _ = counters; Ok(()) }
//! ```
//!
//! # Why a `watch` channel for telemetry
//!
//! The loop publishes with [`tokio::sync::watch::Sender::send_replace`]: a short
//! uncontended lock and a copy of a `Copy` struct, whatever happens downstream. There
//! is no queue to fill, so a slow, absent or flooding ground station cannot make the
//! loop wait or allocate; the vehicle task reads the *latest* snapshot when a stream is
//! due, and intermediate snapshots are superseded (counted in
//! [`VehicleCounters::snapshots_superseded`] from [`Telemetry::seq`]) rather than
//! queued and sent late. Things that must not be coalesced — status texts — go through
//! a small bounded `mpsc` the loop feeds with `try_send`. Requests flow the other way
//! through a bounded `mpsc` the loop drains with `try_recv`; the vehicle task never
//! waits for the answer (each answer is awaited in its own small task with a timeout).
//!
//! Behaviour on the wire (streams, names, parameters, commands, signing, tlog) is
//! documented in `docs/mavlink.md`.

mod config;
mod counters;
pub(crate) mod frame;
mod ftp;
mod lanes;
mod mission;
mod params;
mod rates;
mod refusals;
mod requests;
mod shared;
pub mod signing;
pub mod streams;
mod telemetry;
pub mod tlog;
mod transport;
mod vehicle;

use std::net::SocketAddr;
use std::sync::Arc;

use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;

/// The `mavlink` crate whose types this API hands out (`tlog::TlogRecord::message`).
pub use mavlink;

pub use config::profile::{PROFILE_NAMES, Profile, RADIO_RATES};
pub use config::{
    COMPID, DEFAULT_MAX_TCP_CLIENTS, Endpoint, EndpointConfig, SHARED_PORT, SYSID_RANGE,
    StreamRates, VehicleConfig, check_ids, load_signing_key, parse_signing_key,
};
pub use counters::{CountersSnapshot, VehicleCounters};
pub use params::ParamDef;
pub use requests::Request;
pub use streams::{BOARD_VALUES, CURRENT_VALUES, NAMED_VALUES, STALE_VALUE};
pub use telemetry::{Identification, RigLinkHealth, Severity, StatusText, Telemetry, VehicleState};
pub use transport::{MAX_PEERS, PEER_EXPIRY, PEER_IDLE};

/// Errors that stop the vehicle side from starting. Once running, bad input is
/// counted and answered, never an error.
#[derive(Debug, thiserror::Error)]
pub enum MavError {
    #[error("MAVLink endpoint '{endpoint}': {reason}")]
    BadEndpoint { endpoint: String, reason: String },
    /// The cause is the source, said once by whoever prints the chain.
    #[error("MAVLink endpoint {endpoint}")]
    Io {
        endpoint: String,
        #[source]
        source: std::io::Error,
    },
    #[error("MAVLink config: {0}")]
    BadConfig(String),
    #[error("MAVLink parameter table: {0}")]
    BadParam(String),
    /// `reason` names the key or passphrase file and what is wrong with it.
    #[error("MAVLink signing: {reason}")]
    BadSigningKey { reason: String },
    #[error("tlog {path}: {source}")]
    Tlog {
        path: String,
        #[source]
        source: std::io::Error,
    },
}

/// Checks a parameter table as [`MavVehicle::bind`] will (names, ranges, initial
/// values), so a daemon can refuse a config before anything starts.
pub fn check_params(params: &[ParamDef]) -> Result<(), MavError> {
    params::ParamTable::new(params.to_vec()).map(|_| ())
}

/// Capacity of the status-text queue (daemon → vehicle).
pub const STATUS_QUEUE: usize = 32;
/// Capacity of the request queue (vehicle → daemon). Small on purpose: a ground
/// station that floods requests gets "busy" answers instead of a growing backlog.
pub const REQUEST_QUEUE: usize = 16;

/// The daemon's ends of the channels.
pub struct DaemonEnd {
    /// Publish with `send_replace` (never blocks).
    pub telemetry: watch::Sender<Telemetry>,
    /// Status texts for the ground (`try_send`; full means the ground side is far
    /// behind and the text is dropped).
    pub status: mpsc::Sender<StatusText>,
    /// Drain with `try_recv` between samples.
    pub requests: mpsc::Receiver<Request>,
}

/// The vehicle task's ends of the channels, given to [`MavVehicle::run`].
pub struct VehicleLinks {
    pub telemetry: watch::Receiver<Telemetry>,
    pub status: mpsc::Receiver<StatusText>,
    pub requests: mpsc::Sender<Request>,
}

/// Makes the three channels between the daemon and the vehicle task.
pub fn channels(initial: Telemetry) -> (DaemonEnd, VehicleLinks) {
    let (ttx, trx) = watch::channel(initial);
    let (stx, srx) = mpsc::channel(STATUS_QUEUE);
    let (rtx, rrx) = mpsc::channel(REQUEST_QUEUE);
    (
        DaemonEnd {
            telemetry: ttx,
            status: stx,
            requests: rrx,
        },
        VehicleLinks {
            telemetry: trx,
            status: srx,
            requests: rtx,
        },
    )
}

/// A vehicle whose endpoints are bound, ready to [`run`](Self::run).
///
/// Binding first means a bad endpoint, a port in use or an unwritable tlog is an
/// error before the daemon arms anything, and that `udpin:…:0` / `tcpin:…:0` can be
/// asked which port they got.
pub struct MavVehicle {
    cfg: VehicleConfig,
    params: params::ParamTable,
    counters: Arc<VehicleCounters>,
    inbound: mpsc::Receiver<transport::Inbound>,
    outs: Vec<lanes::LaneTx>,
    admits: Vec<Option<mpsc::Sender<transport::Admission>>>,
    profiles: Vec<Profile>,
    tasks: Vec<JoinHandle<()>>,
    local: Vec<Option<SocketAddr>>,
    tlog: Option<tlog::TlogSink>,
    signer: Option<signing::Signer>,
    /// For [`MavVehicle::injector`]; weak so that the inbound side still closes
    /// when every endpoint is gone.
    inject: mpsc::WeakSender<transport::Inbound>,
}

/// Hands datagrams to a running vehicle as if an endpoint had received them: the
/// inbound handler without a socket, for fuzzing and tests.
#[derive(Clone)]
pub struct Injector(mpsc::Sender<transport::Inbound>);

impl Injector {
    /// Splits `datagram` into MAVLink frames as a UDP endpoint does and queues
    /// them; returns how many were queued (a full queue drops, never waits).
    pub fn datagram(&self, datagram: &[u8]) -> usize {
        let mut n = 0;
        frame::split_datagram(datagram, |frame| {
            let f = transport::Inbound {
                frame,
                endpoint: 0,
                from: None,
            };
            n += usize::from(self.0.try_send(f).is_ok());
        });
        n
    }
}

impl MavVehicle {
    /// Validates `cfg` and `params`, binds every endpoint and opens the tlog.
    /// Must be called inside a Tokio runtime.
    pub async fn bind(cfg: VehicleConfig, params: Vec<ParamDef>) -> Result<Self, MavError> {
        let endpoints = cfg.validate()?;
        let params = params::ParamTable::new(params)?;
        let signer = match cfg.signing_key {
            Some(k) => Some(signing::Signer::open(
                k,
                cfg.signing_store.clone(),
                signing::SignerOptions {
                    resync: cfg.signing_resync,
                    ..Default::default()
                },
            )?),
            None => None,
        };
        if signer.as_ref().is_some_and(signing::Signer::was_unclean) {
            tracing::warn!(
                "MAVLink signing: the last run did not stop cleanly; signed frames are taken again once their stamp passes the stored one by {} s",
                (signing::STORE_EVERY + signing::FUTURE_WINDOW).as_secs()
            );
        }
        let counters = Arc::new(VehicleCounters::default());
        let (in_tx, inbound) = mpsc::channel(1024);
        let mut outs = Vec::new();
        let mut tasks = Vec::new();
        let mut local = Vec::new();
        let mut admits = Vec::new();
        let mut profiles = Vec::new();
        let signed_only = cfg.signing_key.is_some();
        let cap = cfg.max_tcp_clients;
        let own = (cfg.sysid, cfg.compid);
        // Last, and not twice: an endpoint may already be the same server.
        let shared = cfg
            .shared
            .filter(|a| !endpoints.iter().any(|(e, _)| *e == Endpoint::TcpIn(*a)))
            .map(|a| (Endpoint::TcpIn(a), Profile::Full));
        let configured = endpoints.len();
        for (i, (ep, profile)) in endpoints.into_iter().chain(shared).enumerate() {
            let is_shared = i == configured;
            let opened = transport::open(
                i,
                ep,
                in_tx.clone(),
                counters.clone(),
                signed_only,
                own,
                cap,
            );
            match opened.await {
                Err(MavError::Io { source, .. })
                    if is_shared && source.kind() == std::io::ErrorKind::AddrInUse =>
                {
                    let addr = cfg.shared.expect("the shared endpoint");
                    // Last in the list: skipping it leaves the others' indices alone.
                    tasks.push(tokio::spawn(shared::who_holds(addr, cfg.sysid)));
                }
                Ok(o) => {
                    outs.push(o.tx);
                    tasks.push(o.task);
                    local.push(o.local);
                    admits.push(o.admit);
                    profiles.push(profile);
                }
                Err(e) => {
                    tasks.iter().for_each(JoinHandle::abort);
                    return Err(e);
                }
            }
        }
        let tlog = match &cfg.tlog {
            Some(p) => Some(tlog::TlogSink::start(p, counters.clone()).map_err(|e| {
                tasks.iter().for_each(JoinHandle::abort);
                MavError::Tlog {
                    path: p.display().to_string(),
                    source: e,
                }
            })?),
            None => None,
        };
        Ok(Self {
            cfg,
            params,
            counters,
            inbound,
            outs,
            admits,
            profiles,
            tasks,
            local,
            tlog,
            inject: in_tx.downgrade(),
            signer,
        })
    }

    /// The stream profile of each endpoint, in config order.
    pub fn profiles(&self) -> &[Profile] {
        &self.profiles
    }

    /// The local address of each endpoint, in config order (`None` for tcpout/serial).
    pub fn local_addrs(&self) -> &[Option<SocketAddr>] {
        &self.local
    }

    pub fn counters(&self) -> Arc<VehicleCounters> {
        self.counters.clone()
    }

    /// A way in that bypasses the endpoints (see [`Injector`]).
    pub fn injector(&self) -> Option<Injector> {
        self.inject.upgrade().map(Injector)
    }

    /// Serves the ground until `shutdown` completes or the daemon drops its
    /// telemetry sender. Endpoint tasks are stopped on return.
    pub async fn run(
        self,
        links: VehicleLinks,
        shutdown: impl std::future::Future<Output = ()>,
    ) -> Result<(), MavError> {
        let (done_tx, done_rx) = mpsc::channel(REQUEST_QUEUE * 2);
        // One schedule per profile in use, shared by the endpoints that have it.
        let now = tokio::time::Instant::now();
        let mut groups: Vec<(Profile, vehicle::Group)> = Vec::new();
        let mut group_of = Vec::with_capacity(self.profiles.len());
        for (i, p) in self.profiles.iter().enumerate() {
            let g = match groups.iter().position(|(q, _)| q == p) {
                Some(g) => g,
                None => {
                    let sched = streams::Scheduler::new(&p.rates(&self.cfg.rates), now);
                    groups.push((
                        *p,
                        vehicle::Group {
                            sched,
                            members: Vec::new(),
                        },
                    ));
                    groups.len() - 1
                }
            };
            groups[g].1.members.push(i);
            group_of.push(g);
        }
        let v = vehicle::Vehicle {
            sysid: self.cfg.sysid,
            compid: self.cfg.compid,
            uid: self.cfg.uid,
            refusals: refusals::Refusals::new(self.cfg.refusal_quiet),
            enc: frame::Encoder::new(self.cfg.sysid, self.cfg.compid),
            outs: self.outs,
            admits: self.admits,
            tlog: self.tlog,
            counters: self.counters,
            signer: self.signer,
            params: self.params,
            groups: groups.into_iter().map(|(_, g)| g).collect(),
            group_of,
            last_mode: None,
            last_identification: None,
            link_rate: streams::LinkRate::default(),
            telemetry: links.telemetry,
            last_seq: None,
            requests: links.requests,
            done_tx,
            request_timeout: self.cfg.request_timeout,
            statustext_id: 0,
            lists_served: std::collections::HashMap::new(),
        };
        let tasks = self.tasks;
        let r = v.run(self.inbound, done_rx, links.status, shutdown).await;
        tasks.iter().for_each(JoinHandle::abort);
        r
    }
}

/// [`MavVehicle::bind`] then [`MavVehicle::run`].
pub async fn run_vehicle(
    cfg: VehicleConfig,
    params: Vec<ParamDef>,
    links: VehicleLinks,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), MavError> {
    MavVehicle::bind(cfg, params)
        .await?
        .run(links, shutdown)
        .await
}
