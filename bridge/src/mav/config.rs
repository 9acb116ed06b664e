//! What the vehicle side is told at start: identity, endpoints, signing, tlog, rates.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use super::MavError;
use profile::Profile;

pub mod profile;

/// Where telemetry goes and commands come from, and how often each stream is sent.
///
/// `Default` is what `aero run` uses with no flags: sysid 1, compid 1, one endpoint
/// `udpout:127.0.0.1:14550` (QGroundControl's default port), no signing, no tlog.
#[derive(Debug, Clone)]
pub struct VehicleConfig {
    /// MAVLink system id of the vehicle, in [`SYSID_RANGE`] (0 is broadcast,
    /// 251–255 are ground stations' by convention; 255 is QGC's own).
    pub sysid: u8,
    /// MAVLink component id: must be [`COMPID`] (QGC follows the autopilot only).
    pub compid: u8,
    /// AUTOPILOT_VERSION `uid`: 0 (unknown) or a real device id, never made up.
    pub uid: u64,
    /// Where to serve, all at once: a connection string ([`Endpoint::parse`]) and
    /// its stream profile.
    pub endpoints: Vec<EndpointConfig>,
    /// MAVLink 2 signing key. With a key, every frame sent is signed and unsigned or
    /// badly signed state-changing requests are rejected (see `docs/mavlink.md`).
    pub signing_key: Option<[u8; 32]>,
    /// Where the signing timestamps are kept across restarts (`KEYFILE.timestamp`,
    /// see [`super::signing`]); `None` keeps them in memory only.
    pub signing_store: Option<PathBuf>,
    /// Bring stored signing stamps more than the window ahead of the clock back
    /// to it (`aero run --signing-resync`; see [`super::signing::SignerOptions`]).
    pub signing_resync: bool,
    /// Write every frame sent and received to this file in the standard tlog format.
    pub tlog: Option<PathBuf>,
    /// Initial stream rates; ground stations can change them with
    /// `MAV_CMD_SET_MESSAGE_INTERVAL`, and `0` there restores these.
    pub rates: StreamRates,
    /// How long the daemon may take to answer a [`super::Request`] before the
    /// ground station is told it failed.
    pub request_timeout: Duration,
    /// A refusal is explained by STATUSTEXT at most once per subject (parameter,
    /// command) in this long; the PARAM_VALUE / COMMAND_ACK outcome is always sent.
    pub refusal_quiet: Duration,
    /// Clients one `tcpin` endpoint serves at once; more are refused (closed at
    /// once, counted in `tcp_refused`), so idle connections cannot use up the
    /// process's descriptors.
    pub max_tcp_clients: usize,
    /// The shared TCP server on this machine (`aero ground`, MAVProxy and scripts
    /// connect to it together; see [`SHARED_PORT`]). Unlike `endpoints`, a port
    /// already taken (by another vehicle) is said and skipped, not an error.
    pub shared: Option<SocketAddr>,
}

/// The shared endpoint's port: ArduPilot SITL's TCP server port, which MAVProxy
/// users already type (`--master tcp:127.0.0.1:5760`).
pub const SHARED_PORT: u16 = 5760;
/// [`VehicleConfig::max_tcp_clients`] unless configured.
pub const DEFAULT_MAX_TCP_CLIENTS: usize = 16;

/// Vehicle system ids accepted.
pub const SYSID_RANGE: std::ops::RangeInclusive<u8> = 1..=250;
/// The only component id accepted: the autopilot's.
pub const COMPID: u8 = 1;

impl Default for VehicleConfig {
    fn default() -> Self {
        Self {
            sysid: 1,
            compid: COMPID,
            uid: 0,
            endpoints: vec!["udpout:127.0.0.1:14550".into()],
            signing_key: None,
            signing_store: None,
            signing_resync: false,
            tlog: None,
            rates: StreamRates::default(),
            request_timeout: Duration::from_secs(2),
            refusal_quiet: Duration::from_secs(5),
            max_tcp_clients: DEFAULT_MAX_TCP_CLIENTS,
            shared: None,
        }
    }
}

/// Stream rates in Hz; `0.0` disables a stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamRates {
    /// HEARTBEAT. Ground stations declare the link lost after 3.5 s without one.
    pub heartbeat_hz: f32,
    /// ATTITUDE (θ̂, ψ̂ and their rates).
    pub attitude_hz: f32,
    /// The NAMED_VALUE_FLOAT group (references, gains, voltages, estimator health).
    pub named_values_hz: f32,
    /// SYS_STATUS (rig-link error and drop rates, loop load).
    pub sys_status_hz: f32,
    /// SYSTEM_TIME (clients align logs with it).
    pub system_time_hz: f32,
    /// CURRENT_MODE (the common dialect's "low rate (nominally 0.5 Hz)"); it is
    /// also sent at once when the mode changes.
    pub current_mode_hz: f32,
}

impl Default for StreamRates {
    fn default() -> Self {
        Self {
            heartbeat_hz: 1.0,
            attitude_hz: 50.0,
            named_values_hz: 10.0,
            sys_status_hz: 2.0,
            system_time_hz: 1.0,
            current_mode_hz: 0.5,
        }
    }
}

/// One endpoint: a connection string and, optionally, its stream profile
/// (`None`: [`Profile::auto`]).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EndpointConfig {
    pub uri: String,
    pub profile: Option<Profile>,
}

impl From<&str> for EndpointConfig {
    fn from(uri: &str) -> Self {
        Self {
            uri: uri.to_owned(),
            profile: None,
        }
    }
}

impl From<String> for EndpointConfig {
    fn from(uri: String) -> Self {
        Self { uri, profile: None }
    }
}

impl EndpointConfig {
    /// The parsed endpoint and the profile it gets.
    pub fn resolve(&self) -> Result<(Endpoint, Profile), MavError> {
        let ep = Endpoint::parse(&self.uri)?;
        let profile = self.profile.unwrap_or_else(|| Profile::auto(&ep));
        Ok((ep, profile))
    }
}

/// A parsed endpoint connection string.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// `udpin:ADDR:PORT` — listen; answer every peer that sent valid MAVLink recently.
    UdpIn(SocketAddr),
    /// `udpout:ADDR:PORT` — push to a fixed ground station and hear its replies.
    UdpOut(SocketAddr),
    /// `udpbcast:ADDR:PORT` — like `udpout` to a broadcast address.
    UdpBcast(SocketAddr),
    /// `tcpin:ADDR:PORT` — TCP server; any number of clients.
    TcpIn(SocketAddr),
    /// `tcpout:ADDR:PORT` — TCP client, reconnecting when the server goes away.
    TcpOut(SocketAddr),
    /// `serial:PORT:BAUD` — e.g. a telemetry radio on `/dev/ttyUSB0`.
    Serial { port: String, baud: u32 },
}

impl Endpoint {
    /// Parses `udpin:`, `udpout:`, `udpbcast:`, `tcpin:`, `tcpout:` (each `HOST:PORT`,
    /// host resolved once now) and `serial:PORT:BAUD`.
    pub fn parse(s: &str) -> Result<Self, MavError> {
        let bad = |why: &str| MavError::BadEndpoint {
            endpoint: s.to_owned(),
            reason: why.to_owned(),
        };
        let (scheme, rest) = s
            .split_once(':')
            .ok_or_else(|| bad("expected SCHEME:ADDRESS"))?;
        let addr = || -> Result<SocketAddr, MavError> {
            use std::net::ToSocketAddrs;
            rest.to_socket_addrs()
                .map_err(|e| bad(&format!("bad HOST:PORT: {e}")))?
                .next()
                .ok_or_else(|| bad("HOST:PORT resolves to nothing"))
        };
        match scheme {
            "udpin" => Ok(Self::UdpIn(addr()?)),
            "udpout" => Ok(Self::UdpOut(addr()?)),
            "udp" => Err(bad(&format!(
                "`udp:` means two things: MAVProxy's `udp:` listens (write `udpin:{rest}`), \
                 the rig link's `udp:` sends (write `udpout:{rest}`)"
            ))),
            "udpbcast" => Ok(Self::UdpBcast(addr()?)),
            "tcpin" => Ok(Self::TcpIn(addr()?)),
            "tcpout" | "tcp" => Ok(Self::TcpOut(addr()?)),
            "serial" => {
                if let Some((port, query)) = rest.split_once('?') {
                    let baud = query.strip_prefix("baud=").unwrap_or("BAUD");
                    return Err(bad(&format!(
                        "MAVLink serial endpoints are written `serial:{port}:{baud}` \
                         (`?baud=` is the rig link's form)"
                    )));
                }
                let (port, baud) = rest.rsplit_once(':').ok_or_else(|| {
                    bad(&format!(
                        "expected serial:PORT:BAUD, e.g. serial:{rest}:57600"
                    ))
                })?;
                let baud = baud
                    .parse()
                    .map_err(|_| bad(&format!("baud rate '{baud}' is not a number")))?;
                if port.is_empty() {
                    return Err(bad("empty serial port"));
                }
                Ok(Self::Serial {
                    port: port.to_owned(),
                    baud,
                })
            }
            other => Err(bad(&format!(
                "unknown scheme '{other}' (udpin, udpout, udpbcast, tcpin, tcpout, tcp, serial)"
            ))),
        }
    }
}

/// The connection string again (`udpin:127.0.0.1:14560`), as a user writes it.
impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
            Self::UdpBcast(a) => write!(f, "udpbcast:{a}"),
            Self::TcpIn(a) => write!(f, "tcpin:{a}"),
            Self::TcpOut(a) => write!(f, "tcpout:{a}"),
            Self::Serial { port, baud } => write!(f, "serial:{port}:{baud}"),
        }
    }
}

impl Endpoint {
    /// What the endpoint does, for a person: `sends to 127.0.0.1:14550`.
    pub fn describe(&self) -> String {
        match self {
            Self::UdpIn(a) => format!("listens on UDP {a} (answers who sends to it)"),
            Self::UdpOut(a) => format!("sends to UDP {a}"),
            Self::UdpBcast(a) => format!("broadcasts to UDP {a}"),
            Self::TcpIn(a) => format!("serves TCP clients on {a}"),
            Self::TcpOut(a) => format!("connects to TCP {a}"),
            Self::Serial { port, baud } => format!("serial {port} at {baud} baud"),
        }
    }
}

/// Reads a signing key file: either exactly 32 raw bytes, or 64 hex digits
/// (surrounding whitespace allowed), so a key can be made with `openssl rand -hex 32`.
pub fn load_signing_key(path: &std::path::Path) -> Result<[u8; 32], MavError> {
    let what = || format!("signing key file {}", path.display());
    let bytes = crate::small_file::read(path, crate::small_file::KEY_MAX_BYTES).map_err(|e| {
        MavError::BadSigningKey {
            reason: format!("{}: {e}", what()),
        }
    })?;
    parse_signing_key(&bytes).map_err(|e| match e {
        MavError::BadSigningKey { reason } => MavError::BadSigningKey {
            reason: format!("{}: {reason}", what()),
        },
        other => other,
    })
}

/// A key from a file's bytes: exactly 32 raw bytes, or 64 hex digits.
pub fn parse_signing_key(bytes: &[u8]) -> Result<[u8; 32], MavError> {
    if let Ok(key) = <[u8; 32]>::try_from(bytes) {
        return Ok(key);
    }
    let expected = "expected 32 raw bytes or 64 hex digits (`openssl rand -hex 32`)";
    let text = std::str::from_utf8(bytes)
        .map(str::trim)
        .map_err(|_| MavError::BadSigningKey {
            reason: format!("{expected}, got {} bytes", bytes.len()),
        })?;
    let mut key = [0u8; 32];
    if text.len() != 64 {
        return Err(MavError::BadSigningKey {
            reason: format!("{expected}, got {} characters", text.len()),
        });
    }
    hex::decode_to_slice(text, &mut key).map_err(|_| MavError::BadSigningKey {
        reason: format!("{expected}, got 64 characters that are not all hex digits"),
    })?;
    Ok(key)
}

impl VehicleConfig {
    /// What [`super::MavVehicle::bind`] checks before binding anything: ids, rates,
    /// endpoints (parsed, not bound) with their profiles.
    pub fn validate(&self) -> Result<Vec<(Endpoint, Profile)>, MavError> {
        check_ids(self.sysid, self.compid).map_err(MavError::BadConfig)?;
        let hb = self.rates.heartbeat_hz;
        if hb < 1.0 / super::rates::MAX_HEARTBEAT_INTERVAL_S {
            return Err(MavError::BadConfig(format!(
                "heartbeat rate {hb} Hz under 1 Hz: ground stations declare the link lost after 3.5 s"
            )));
        }
        if self.endpoints.is_empty() && self.shared.is_none() {
            return Err(MavError::BadConfig("no MAVLink endpoint".into()));
        }
        if self.max_tcp_clients == 0 {
            return Err(MavError::BadConfig(
                "max_tcp_clients = 0 would refuse every TCP client".into(),
            ));
        }
        for (name, hz) in [
            ("heartbeat", self.rates.heartbeat_hz),
            ("attitude", self.rates.attitude_hz),
            ("named values", self.rates.named_values_hz),
            ("sys_status", self.rates.sys_status_hz),
            ("system_time", self.rates.system_time_hz),
            ("current_mode", self.rates.current_mode_hz),
        ] {
            if !super::rates::rate_ok(hz) {
                return Err(MavError::BadConfig(format!(
                    "{name} rate {hz} Hz must be 0 (off) or in [{}, {}] Hz",
                    super::rates::MIN_RATE_HZ,
                    super::rates::MAX_RATE_HZ
                )));
            }
        }
        self.endpoints.iter().map(EndpointConfig::resolve).collect()
    }
}

/// Checks a vehicle's ids; the error names the id and why (for config validation too).
pub fn check_ids(sysid: u8, compid: u8) -> Result<(), String> {
    if !SYSID_RANGE.contains(&sysid) {
        return Err(format!(
            "sysid = {sysid} is out of range [{}, {}] (0 is broadcast, 251-255 belong to ground stations)",
            SYSID_RANGE.start(),
            SYSID_RANGE.end()
        ));
    }
    if compid != COMPID {
        return Err(format!(
            "compid = {compid} must be {COMPID}: ground stations follow the autopilot component only"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_heartbeat_rate_are_enforced() {
        let ok = VehicleConfig::default();
        assert!(ok.validate().is_ok());
        for (sysid, compid, what) in [
            (0, 1, "sysid"),
            (255, 1, "sysid"),
            (251, 1, "sysid"),
            (1, 2, "compid"),
            (1, 0, "compid"),
        ] {
            let c = VehicleConfig {
                sysid,
                compid,
                ..VehicleConfig::default()
            };
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains(what), "{sysid}/{compid}: {e}");
        }
        let mut c = VehicleConfig::default();
        c.rates.heartbeat_hz = 0.2;
        assert!(c.validate().unwrap_err().to_string().contains("heartbeat"));
    }

    #[test]
    fn parses_every_scheme() {
        assert_eq!(
            Endpoint::parse("udpin:127.0.0.1:14550").unwrap(),
            Endpoint::UdpIn("127.0.0.1:14550".parse().unwrap())
        );
        assert_eq!(
            Endpoint::parse("tcpout:127.0.0.1:5760").unwrap(),
            Endpoint::TcpOut("127.0.0.1:5760".parse().unwrap())
        );
        assert_eq!(
            Endpoint::parse("serial:/dev/ttyUSB0:57600").unwrap(),
            Endpoint::Serial {
                port: "/dev/ttyUSB0".into(),
                baud: 57600
            }
        );
    }

    #[test]
    fn rejects_bad_endpoints_with_a_reason() {
        for bad in [
            "",
            "udpin",
            "http:1.2.3.4:80",
            "udpout:nohost",
            "serial:/dev/x:fast",
        ] {
            let err = Endpoint::parse(bad).unwrap_err();
            assert!(matches!(err, MavError::BadEndpoint { .. }), "{bad}: {err}");
        }
    }

    #[test]
    fn signing_key_raw_or_hex() {
        let raw = [7u8; 32];
        assert_eq!(parse_signing_key(&raw).unwrap(), raw);
        let hex = format!("{}\n", "07".repeat(32));
        assert_eq!(parse_signing_key(hex.as_bytes()).unwrap(), raw);
        assert!(parse_signing_key(b"short").is_err());
        assert!(parse_signing_key("zz".repeat(32).as_bytes()).is_err());
    }
}
