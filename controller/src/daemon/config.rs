//! The daemon's configuration: every tunable, loadable from TOML, checked with
//! errors that name the key and its allowed range. [`params`] is the part of it
//! that MAVLink sees: which settings are parameters, their names and ranges.

pub mod params;

use aero_bridge::mav;
use aero_bridge::rig::link::hil::HilConfig;
use aero_bridge::rig::link::spi::port::PortConfig as SpiPortConfig;
use aero_bridge::rig::link::{LinkOptions, LinkUri};
use aero_bridge::rig::quanser::QuanserConfig;
use aero_sim_device::RigConfig;
use serde::{Deserialize, Serialize};

use crate::pipeline::core::{LinkTiming, MAX_COMMAND_DELAY_SAMPLES};
pub use crate::pipeline::safety::SafetyConfig;
use aero_model::control::ControlConfig;
use aero_model::ekf::EkfConfig;
use aero_model::model::Params;
use aero_model::reference::ReferencePair;
use aero_sim_device::overlay::overlay;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DaemonConfig {
    pub link: LinkConfig,
    /// The design model; its `k_pp`, `k_yy` are the EKF's initial guesses.
    pub model: Params,
    pub controller: ControlConfig,
    pub ekf: EkfConfig,
    pub reference: ReferencePair,
    pub safety: SafetyConfig,
    /// The rig simulated in this process when `link.uri = "sim"` (sim-device's one
    /// `[rig]` schema).
    pub rig: RigConfig,
    pub mavlink: MavlinkConfig,
}

impl crate::pipeline::spec::LoopConfig for DaemonConfig {
    fn loop_spec(&self) -> crate::pipeline::spec::LoopSpec<'_> {
        crate::pipeline::spec::LoopSpec {
            model: &self.model,
            control: &self.controller,
            ekf: &self.ekf,
            reference: &self.reference,
            safety: &self.safety,
        }
    }
}

impl Default for DaemonConfig {
    /// The built-in rig is the simulated rig's default, whose true direct gains
    /// are 20 % above Table 1 (the design model's guess): a new user sees the EKF
    /// identify them.
    fn default() -> Self {
        let rig = RigConfig::default();
        Self {
            link: LinkConfig::default(),
            model: Params::default(),
            controller: ControlConfig::default(),
            ekf: EkfConfig::default(),
            reference: ReferencePair::default(),
            safety: SafetyConfig::default(),
            rig,
            mavlink: MavlinkConfig::default(),
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkConfig {
    /// `sim`, `serial:/dev/ttyUSB0?baud=921600`, `can:can0`, `udp:127.0.0.1:9000`.
    pub uri: String,
    /// No sensor sample for this long → Failsafe (ms).
    pub sample_timeout_ms: f64,
    /// How long to wait for the device's answer to a handshake (ms).
    pub handshake_timeout_ms: u64,
    /// Silence after which the link is reopened and the handshake redone (ms).
    pub link_lost_ms: u64,
    /// Reconnection back-off, doubling from the first to the second (ms).
    pub reconnect_backoff_ms: [u64; 2],
    /// Give up (an error) if no rig has answered this long after start (s); 0 waits
    /// for ever, as for a USB adapter plugged in later.
    pub connect_timeout_s: f64,
    /// SPI and HIL links: the sample clock (Hz). Unset: the link's default (1000 Hz
    /// on `spi:`, 500 Hz on `hil:`); see [`LinkConfig::rate_hz`].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rate_hz: Option<f64>,
    /// SPI links: missed deadlines in a row that make a failsafe.
    pub max_missed_deadlines: u32,
    /// SPI links: `SCHED_FIFO` priority of the port's thread (1–99; 0 = normal).
    pub realtime_priority: u8,
    /// SPI and `hil:` links: |I| of either motor above this (A) fails safe, either
    /// direction; none by default.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_current_a: Option<f64>,
    /// SPI links: the Quanser Aero's facts (docs/quanser.md).
    pub quanser: QuanserConfig,
    /// `hil:` links: the board's wiring, clock and watchdog (docs/quanser.md).
    pub hil: HilConfig,
    /// Samples between a command's answer and the period the rig applies it in, for
    /// the estimator's prediction. Unset: 1, right for every link `aero run` drives
    /// (the free-running devices, the built-in `sim` included, latch a command at the
    /// next period boundary; so does the SPI bus). 0 is lockstep.
    pub command_delay_samples: Option<usize>,
}

impl LinkConfig {
    /// What opening this link needs beyond its URI ([`Link::connect`](aero_bridge::rig::link::Link::connect)).
    pub fn options(&self) -> LinkOptions {
        LinkOptions {
            rate_hz: self.rate_hz,
            max_missed_deadlines: self.max_missed_deadlines,
            realtime_priority: self.realtime_priority,
            quanser: self.quanser,
            hil: self.hil.clone(),
            max_current_a: self.max_current_a,
        }
    }

    /// The sample clock of an SPI or HIL link: `rate_hz`, or that link's default
    /// ([`LinkOptions::rate_hz`]).
    pub fn rate_hz(&self) -> f64 {
        match self.uri.parse::<LinkUri>() {
            Ok(uri) => self.options().rate_hz(&uri),
            Err(_) => self.rate_hz.unwrap_or(SpiPortConfig::default().rate_hz),
        }
    }
}

/// The reference of a real SPI rig when none is configured. The paper's 0.0316 rad is
/// about 10 counts of the first Aero's pitch encoder: the EKF would identify the gains
/// from quantization noise. These move pitch by ~50 counts and yaw by ~400.
pub fn spi_default_reference() -> ReferencePair {
    use aero_model::reference::Reference;
    let sine = |amplitude, frequency_hz| Reference::Sine {
        amplitude,
        frequency_hz,
        offset: 0.0,
        phase_rad: 0.0,
    };
    ReferencePair {
        pitch: sine(0.15, 0.2),
        yaw: sine(0.6, 0.1),
    }
}

impl LinkConfig {
    /// The default [`LinkConfig::command_delay_samples`] of a link to a rig with a clock
    /// of its own (a free-running device, the SPI bus).
    pub const DEFAULT_COMMAND_DELAY_SAMPLES: usize = 1;

    /// [`LinkConfig::command_delay_samples`] unless set: none for the built-in rig,
    /// which steps in lockstep with our commands, else
    /// [`LinkConfig::DEFAULT_COMMAND_DELAY_SAMPLES`].
    pub fn command_delay_samples(&self) -> usize {
        self.command_delay_samples.unwrap_or_else(|| {
            if matches!(self.uri.parse(), Ok(LinkUri::Sim)) {
                0
            } else {
                Self::DEFAULT_COMMAND_DELAY_SAMPLES
            }
        })
    }

    /// What the estimator needs to know of this link's timing.
    pub fn timing(&self) -> LinkTiming {
        LinkTiming {
            sample_timeout_s: self.sample_timeout_ms / 1000.0,
            command_delay_samples: self.command_delay_samples(),
        }
    }
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self {
            uri: "sim".into(),
            sample_timeout_ms: 20.0,
            handshake_timeout_ms: 250,
            link_lost_ms: 500,
            reconnect_backoff_ms: [50, 2000],
            rate_hz: None,
            max_missed_deadlines: SpiPortConfig::default().max_missed_deadlines,
            realtime_priority: SpiPortConfig::default().realtime_priority,
            max_current_a: None,
            quanser: QuanserConfig::default(),
            hil: HilConfig::default(),
            command_delay_samples: None,
            connect_timeout_s: 0.0,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MavlinkConfig {
    /// Ground-station endpoints, each a connection string or `{ uri, profile }`;
    /// empty turns MAVLink off.
    pub endpoints: Vec<super::endpoint::MavEndpoint>,
    pub sysid: u8,
    pub compid: u8,
    /// A file holding the 32-byte signing key (raw, or 64 hex digits).
    pub signing_key_file: Option<String>,
    /// A file holding a signing passphrase, as QGroundControl and MAVProxy take
    /// it (key = SHA-256 of the text, one trailing newline stripped).
    pub signing_passphrase_file: Option<String>,
    /// Where the signing timestamps are kept across restarts; unset: beside the
    /// key or passphrase file (`FILE.timestamp`). Must be writable: signing does
    /// not start without it.
    pub signing_store: Option<String>,
    /// Write every MAVLink frame, both ways, to this tlog.
    pub tlog: Option<String>,
    /// ATTITUDE rate (Hz).
    pub attitude_hz: f64,
    /// NAMED_VALUE_FLOAT rate per name (Hz).
    pub named_values_hz: f64,
    /// `aero run --signing-resync` (for one start, never from a file).
    #[serde(skip)]
    pub signing_resync: bool,
    /// The TCP server on this machine that `aero ground`, MAVProxy and scripts
    /// share (`HOST:PORT`; `""` for none). Served besides `endpoints`; a port
    /// already taken (another vehicle) is said and skipped.
    pub shared: String,
    /// Clients each `tcpin` endpoint (the shared one included) serves at once.
    pub max_tcp_clients: usize,
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            endpoints: vec!["udpout:127.0.0.1:14550".into()],
            sysid: 1,
            compid: 1,
            signing_key_file: None,
            signing_passphrase_file: None,
            signing_store: None,
            tlog: None,
            attitude_hz: 50.0,
            named_values_hz: 10.0,
            signing_resync: false,
            shared: format!("127.0.0.1:{}", mav::SHARED_PORT),
            max_tcp_clients: mav::DEFAULT_MAX_TCP_CLIENTS,
        }
    }
}

impl MavlinkConfig {
    /// What the vehicle side itself checks, named by config key, so that a config
    /// that validates also starts MAVLink.
    pub fn validate(&self) -> Result<(), String> {
        mav::check_ids(self.sysid, self.compid).map_err(|e| format!("mavlink.{e}"))?;
        let (min, max) = (mav::streams::MIN_RATE_HZ, mav::streams::MAX_RATE_HZ);
        for (key, hz) in [
            ("mavlink.attitude_hz", self.attitude_hz),
            ("mavlink.named_values_hz", self.named_values_hz),
        ] {
            // The vehicle's own rule (`streams::rate_ok`), on the f64 as written.
            let in_range = hz == 0.0 || (f64::from(min)..=f64::from(max)).contains(&hz);
            if !in_range {
                return Err(format!(
                    "{key} = {hz} must be 0 (off) or in [{min}, {max}] Hz"
                ));
            }
        }
        self.endpoint_configs()?;
        self.shared_addr()?;
        if self.max_tcp_clients == 0 {
            return Err("mavlink.max_tcp_clients = 0 would refuse every TCP client".into());
        }
        if self.signing_key_file.is_some() && self.signing_passphrase_file.is_some() {
            return Err(
                "mavlink.signing_key_file and mavlink.signing_passphrase_file: give one".into(),
            );
        }
        Ok(())
    }

    /// The shared endpoint's address (`None` when `mavlink.shared = ""`).
    pub fn shared_addr(&self) -> Result<Option<std::net::SocketAddr>, String> {
        if self.shared.is_empty() {
            return Ok(None);
        }
        self.shared.parse().map(Some).map_err(|_| {
            format!(
                "mavlink.shared = {:?} must be IP:PORT (e.g. \"127.0.0.1:{}\") or \"\" for none",
                self.shared,
                mav::SHARED_PORT
            )
        })
    }

    /// The endpoints as the vehicle side takes them; errors name the entry's key.
    pub fn endpoint_configs(&self) -> Result<Vec<mav::EndpointConfig>, String> {
        self.endpoints
            .iter()
            .enumerate()
            .map(|(i, e)| e.resolve(i))
            .collect()
    }

    /// The signing key, read from its file, and where its timestamps are stored
    /// (`mavlink.signing_store`, else `FILE.timestamp` beside it); `None`
    /// without signing.
    pub fn signing(&self) -> Result<Option<([u8; 32], std::path::PathBuf)>, mav::MavError> {
        use std::path::Path;
        let signing = match (&self.signing_key_file, &self.signing_passphrase_file) {
            (Some(k), _) => Some((
                mav::load_signing_key(Path::new(k))?,
                mav::signing::store_path(Path::new(k)),
            )),
            (None, Some(p)) => Some((
                mav::signing::load_passphrase(Path::new(p))?,
                mav::signing::store_path(Path::new(p)),
            )),
            (None, None) => None,
        };
        Ok(signing.map(|(key, beside)| {
            let store = self
                .signing_store
                .as_ref()
                .map_or(beside, std::path::PathBuf::from);
            (key, store)
        }))
    }

    /// The vehicle side's config; `signing` (from [`Self::signing`]) is read by the
    /// caller, being files.
    pub fn vehicle_config(
        &self,
        signing: Option<([u8; 32], std::path::PathBuf)>,
    ) -> mav::VehicleConfig {
        let (signing_key, signing_store) =
            signing.map_or((None, None), |(k, p)| (Some(k), Some(p)));
        mav::VehicleConfig {
            sysid: self.sysid,
            compid: self.compid,
            // Checked by `validate`; a config that did not pass has no endpoints here.
            endpoints: self.endpoint_configs().unwrap_or_default(),
            // MAVLink off (no endpoints) means off, shared endpoint included.
            shared: if self.endpoints.is_empty() {
                None
            } else {
                self.shared_addr().ok().flatten()
            },
            max_tcp_clients: self.max_tcp_clients,
            signing_key,
            signing_store,
            signing_resync: self.signing_resync,
            tlog: self.tlog.as_ref().map(std::path::PathBuf::from),
            rates: mav::StreamRates {
                attitude_hz: self.attitude_hz as f32,
                named_values_hz: self.named_values_hz as f32,
                ..mav::StreamRates::default()
            },
            ..mav::VehicleConfig::default()
        }
    }
}

/// Keys of older versions (dotted paths) and where they went.
const MOVED: &[(&str, &str)] = &[
    (
        "sim",
        "[sim] moved to [rig]: [sim.truth] is [rig.truth]; sim.rate_hz, sim.watchdog_ms and \
         sim.seed are rig.device.rate_hz, rig.device.watchdog_ms and rig.device.seed",
    ),
    (
        "link.quanser.max_current_raw",
        "link.quanser.max_current_raw is no longer read (it compared raw counts from 0, \
         where the panel reads 0 A as 8190): set link.max_current_a, the limit on |I| in \
         amperes for SPI and HIL alike (docs/quanser.md)",
    ),
    (
        "link.hil.max_current_a",
        "link.hil.max_current_a moved to link.max_current_a (one limit on |I| in amperes \
         for SPI and HIL alike): put it under [link]",
    ),
];

/// A configuration that cannot be used, naming the key.
#[derive(Debug, thiserror::Error)]
pub enum DaemonConfigError {
    // Not `#[from]` (which would make it the source as well): a chain printed
    // with `{:#}` would repeat it. One line, as `aero sim` says it.
    #[error("{}", aero_sim_device::overlay::toml_error(.0))]
    Toml(toml::de::Error),
    #[error("{0}")]
    Range(String),
}

impl From<toml::de::Error> for DaemonConfigError {
    fn from(e: toml::de::Error) -> Self {
        DaemonConfigError::Toml(e)
    }
}

fn in_range(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), DaemonConfigError> {
    if v.is_finite() && (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(DaemonConfigError::Range(format!(
            "{key} = {v} is out of range [{lo}, {hi}]{unit}"
        )))
    }
}

/// The longest `link.connect_timeout_s` (a day); 0 means no limit.
pub const MAX_CONNECT_TIMEOUT_S: f64 = 86_400.0;
/// The shortest `link.connect_timeout_s` other than 0 (1 ms).
pub const MIN_CONNECT_TIMEOUT_S: f64 = 1e-3;

#[cfg(test)]
impl DaemonConfig {
    /// The error, as text, of overlaying `text`, which the test expects refused.
    pub(crate) fn overlay_error(&self, text: &str) -> String {
        match self.overlay_toml(text) {
            Ok(_) => panic!("accepted:\n{text}"),
            Err(e) => e.to_string(),
        }
    }
}

impl DaemonConfig {
    /// Applies a TOML document over `self` (tables merge key by key).
    pub fn overlay_toml(&self, text: &str) -> Result<DaemonConfig, DaemonConfigError> {
        let cfg = overlay(self, text, MOVED, DaemonConfigError::Range)?;
        cfg.validate()?;
        Ok(cfg)
    }

    pub fn validate(&self) -> Result<(), DaemonConfigError> {
        let range = DaemonConfigError::Range;
        self.link
            .uri
            .parse::<aero_bridge::rig::link::LinkUri>()
            .map_err(|e| range(format!("link.uri = {:?}: {e}", self.link.uri)))?;
        // Every setting that is a MAVLink parameter, against the parameter's range.
        params::validate_config(self).map_err(range)?;
        in_range(
            "link.sample_timeout_ms",
            self.link.sample_timeout_ms,
            1.0,
            10_000.0,
            " ms",
        )?;
        in_range(
            "link.handshake_timeout_ms",
            self.link.handshake_timeout_ms as f64,
            1.0,
            60_000.0,
            " ms",
        )?;
        in_range(
            "link.link_lost_ms",
            self.link.link_lost_ms as f64,
            1.0,
            600_000.0,
            " ms",
        )?;
        let [lo, hi] = self.link.reconnect_backoff_ms;
        if !(1..=600_000).contains(&lo) || hi < lo || hi > 600_000 {
            return Err(range(format!(
                "link.reconnect_backoff_ms = [{lo}, {hi}] must satisfy 1 <= min <= max <= 600000"
            )));
        }
        in_range("link.rate_hz", self.link.rate_hz(), 10.0, 5000.0, " Hz")?;
        in_range(
            "link.max_missed_deadlines",
            f64::from(self.link.max_missed_deadlines),
            1.0,
            100_000.0,
            "",
        )?;
        in_range(
            "link.realtime_priority",
            f64::from(self.link.realtime_priority),
            0.0,
            99.0,
            "",
        )?;
        self.link
            .quanser
            .validate()
            .map_err(|e| range(e.to_string()))?;
        if let Ok(uri) = self.link.uri.parse::<LinkUri>() {
            self.link.options().check(&uri).map_err(range)?;
        }
        if let Some(a) = self.link.max_current_a {
            aero_bridge::rig::quanser::current::check_limit(a).map_err(|e| range(e.to_string()))?;
        }
        if let Some(d) = self
            .link
            .command_delay_samples
            .filter(|d| *d > MAX_COMMAND_DELAY_SAMPLES)
        {
            return Err(range(format!(
                "link.command_delay_samples = {d} is out of range [0, {MAX_COMMAND_DELAY_SAMPLES}]"
            )));
        }
        in_range(
            "link.connect_timeout_s",
            self.link.connect_timeout_s,
            0.0,
            MAX_CONNECT_TIMEOUT_S,
            " s (0 = wait for ever)",
        )?;
        let t = self.link.connect_timeout_s;
        if t > 0.0 && t < MIN_CONNECT_TIMEOUT_S {
            // Below a millisecond it would round to no limit at all.
            return Err(range(format!(
                "link.connect_timeout_s = {t} is below {MIN_CONNECT_TIMEOUT_S} s (0 = wait for ever)"
            )));
        }
        self.model
            .validate()
            .map_err(|e| range(format!("model.{e}")))?;
        self.controller.validate().map_err(range)?;
        self.ekf.validate().map_err(range)?;
        self.reference.validate().map_err(range)?;
        self.safety.validate().map_err(range)?;
        self.safety
            .check_reference(&self.reference)
            .map_err(range)?;
        self.rig.validate().map_err(|e| range(e.to_string()))?;
        self.mavlink.validate().map_err(range)?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoint_tables_carry_a_profile_and_bad_ones_are_named() {
        let cfg = DaemonConfig::default()
            .overlay_toml(
                "[[mavlink.endpoints]]\nuri = \"udpout:127.0.0.1:14550\"\n\
                 [[mavlink.endpoints]]\nuri = \"udpin:0.0.0.0:14551\"\nprofile = \"radio\"\n",
            )
            .unwrap();
        let eps = cfg.mavlink.vehicle_config(None).endpoints;
        assert_eq!(eps.len(), 2);
        assert_eq!(eps[0].profile, None, "picked from the link");
        assert_eq!(eps[1].profile, Some(mav::Profile::Radio));
        let e = DaemonConfig::default().overlay_error(
            "[[mavlink.endpoints]]\nuri = \"udpout:127.0.0.1:14550\"\n\
                 [[mavlink.endpoints]]\nuri = \"udpin:0.0.0.0:14551\"\nprofile = \"slow\"\n",
        );
        assert!(e.contains("mavlink.endpoints[1].profile"), "{e}");
        // The old form, a list of strings, still reads.
        let cfg = DaemonConfig::default()
            .overlay_toml("[mavlink]\nendpoints = [\"udpin:0.0.0.0:14550\"]\n")
            .unwrap();
        assert_eq!(cfg.mavlink.endpoints[0].uri, "udpin:0.0.0.0:14550");
    }

    #[test]
    fn defaults_are_valid_and_overlay_names_bad_keys() {
        let cfg = DaemonConfig::default();
        cfg.validate().unwrap();
        let err = cfg.overlay_error("[safety]\nenvelope = 3\n");
        assert!(err.contains("envelope"), "{err}");
        let err = cfg.overlay_error("[safety]\npitch_envelope_deg = 120\n");
        assert!(
            err.contains("safety.pitch_envelope_deg") && err.contains("[1, 90]"),
            "{err}"
        );
        let err = cfg.overlay_error("[link]\nuri = \"tcp:1\"\n");
        assert!(err.contains("link.uri"), "{err}");
        let cfg = cfg
            .overlay_toml("[link]\nuri = \"udp:127.0.0.1:9000\"\n[controller]\nk2 = 9.0\n")
            .unwrap();
        assert_eq!(cfg.link.uri, "udp:127.0.0.1:9000");
        assert_eq!(cfg.controller.k2, 9.0);
        assert_eq!(cfg.controller.k1, 1.7);
        // A rate whose period overflows a Duration is refused, not passed on.
        let err = cfg.overlay_error("[mavlink]\nattitude_hz = 1e-30\n");
        assert!(err.contains("mavlink.attitude_hz"), "{err}");
        assert!(cfg.overlay_toml("[mavlink]\nattitude_hz = 0\n").is_ok());
    }

    #[test]
    fn spi_keys_are_checked_by_name() {
        let cfg = DaemonConfig::default();
        for (toml, key) in [
            ("[link]\nrate_hz = 5\n", "link.rate_hz"),
            (
                "[link]\nmax_missed_deadlines = 0\n",
                "link.max_missed_deadlines",
            ),
            (
                "[link.quanser]\npitch_sign = 2\n",
                "link.quanser.pitch_sign",
            ),
            ("[link.quanser]\nlayout = \"aero9\"\n", "aero9"),
            ("[link.quanser]\nbase = 1\n", "base"),
        ] {
            let err = cfg.overlay_error(toml);
            assert!(err.contains(key), "{toml}: {err}");
        }
        let cfg = cfg
            .overlay_toml("[link]\nuri = \"spi:/dev/spidev0.0\"\nrate_hz = 400\nmax_current_a = 0.8\n[link.quanser]\npitch_cpr = 2880\ncurrent_encoding = \"magnitude\"\nbyte_gap_us = 5\n")
            .unwrap();
        let port = cfg.link.options().spi_port(&cfg.link.uri.parse().unwrap());
        assert_eq!(
            (port.rate_hz, port.quanser.pitch_cpr, port.quanser.yaw_cpr),
            (400.0, 2880, 4096)
        );
        assert_eq!(port.max_current_a, Some(0.8));
        assert_eq!(
            (port.quanser.current_encoding, port.quanser.byte_gap_us),
            (aero_bridge::rig::quanser::CurrentEncoding::Magnitude, 5)
        );
        // The SPI default follows Quanser's examples: 500 Hz.
        assert_eq!(DaemonConfig::default().link.rate_hz(), 500.0);
    }

    #[test]
    fn one_current_limit_for_spi_and_hil_and_the_old_keys_name_it() {
        let cfg = DaemonConfig::default();
        for old in [
            "[link.quanser]\nmax_current_raw = 900\n",
            "[link.hil]\nmax_current_a = 3.0\n",
        ] {
            let err = cfg.overlay_error(old);
            assert!(
                err.contains("link.max_current_a") && err.contains("amperes"),
                "{old}: {err}"
            );
        }
        let err = cfg.overlay_error("[link]\nmax_current_a = -1\n");
        assert!(
            err.starts_with("link.max_current_a = -1 must be above 0 A"),
            "{err}"
        );
        // On SPI, a limit the offset-binary sense cannot see below zero is refused;
        // on HIL the same number is a limit like any other.
        let err = cfg.overlay_error("[link]\nuri = \"spi-sim:/tmp/x\"\nmax_current_a = 2.0\n");
        assert!(
            err.contains("beyond what the panel's current sense reads"),
            "{err}"
        );
        let hil = cfg
            .overlay_toml("[link]\nuri = \"hil:quanser_aero2_usb\"\nmax_current_a = 2.0\n")
            .unwrap();
        let uri: LinkUri = hil.link.uri.parse().unwrap();
        let port = hil
            .link
            .options()
            .hil_port(&uri, "quanser_aero2_usb")
            .unwrap();
        assert_eq!(port.settings.max_current_a, Some(2.0));
        // Byte gaps that do not fit the period are refused by name.
        let err = cfg.overlay_error(
            "[link]\nuri = \"spi:/dev/spidev0.0\"\n[link.quanser]\nbyte_gap_us = 100\n",
        );
        assert!(err.contains("byte_gap_us = 100"), "{err}");
    }

    #[test]
    fn hil_links_default_to_500_hz_and_their_card_and_keys_are_checked_by_name() {
        let cfg = DaemonConfig::default()
            .overlay_toml("[link]\nuri = \"hil:quanser_aero_usb?id=1\"\n")
            .unwrap();
        let uri: LinkUri = cfg.link.uri.parse().unwrap();
        let port = cfg
            .link
            .options()
            .hil_port(&uri, "quanser_aero_usb")
            .unwrap();
        assert_eq!((port.rate_hz, port.identifier.as_str()), (500.0, "1"));
        assert_eq!(port.settings.axes.pitch_cpr, 2048);
        assert_eq!(cfg.link.rate_hz(), 500.0);
        let err = cfg.overlay_error("[link.hil]\nwatchdog_ms = 1000\n");
        assert!(err.contains("link.hil.watchdog_ms = 1000"), "{err}");
        let err = cfg.overlay_error("[link.hil]\nclock = \"wall\"\n");
        assert!(err.contains("wall"), "{err}");
        // Off hil: the SPI default stays.
        assert_eq!(
            DaemonConfig::default().link.rate_hz(),
            SpiPortConfig::default().rate_hz
        );
    }

    #[test]
    fn a_connect_timeout_too_small_to_mean_a_limit_is_refused() {
        let cfg = DaemonConfig::default();
        let err = cfg.overlay_error("[link]\nconnect_timeout_s = 1e-308\n");
        assert!(err.contains("below 0.001 s"), "{err}");
        assert!(
            cfg.overlay_toml("[link]\nconnect_timeout_s = 0.0\n")
                .is_ok()
        );
        assert!(
            cfg.overlay_toml("[link]\nconnect_timeout_s = 0.001\n")
                .is_ok()
        );
    }
}
