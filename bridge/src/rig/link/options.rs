//! What opening a link needs beyond its URI: the sample clock and deadlines of the two
//! thread ports, the SPI panel's facts and the HIL board's wiring. The daemon's
//! `[link]` table and `aero rig` hand one of these to [`Link::connect`](super::Link::connect),
//! whatever the link; the framed links ignore it.

use super::hil::{self, HilConfig, HilConfigError, HilPortConfig, HilSettings};
use super::spi::config::{
    DEFAULT_MAX_MISSED_DEADLINES, DEFAULT_REALTIME_PRIORITY, PortConfig as SpiPortConfig,
};
use super::{DEFAULT_HIL_ID, LinkUri};
use crate::rig::quanser::QuanserConfig;

/// See the module docs.
#[derive(Debug, Clone, PartialEq)]
pub struct LinkOptions {
    /// SPI and HIL links: the sample clock (Hz); `None`, the link's own default
    /// ([`LinkOptions::rate_hz`]).
    pub rate_hz: Option<f64>,
    /// SPI and HIL links: late or lost samples in a row that make a fault.
    pub max_missed_deadlines: u32,
    /// SPI and HIL links: `SCHED_FIFO` priority of the port's thread (1–99; 0 keeps
    /// normal scheduling).
    pub realtime_priority: u8,
    /// SPI links: the Quanser Aero's facts.
    pub quanser: QuanserConfig,
    /// HIL links: `[link.hil]`, resolved per card by [`LinkOptions::hil_port`].
    pub hil: HilConfig,
    /// SPI and HIL links: |I| of either motor above this (A) fails safe; none by
    /// default.
    pub max_current_a: Option<f64>,
}

impl Default for LinkOptions {
    fn default() -> Self {
        LinkOptions {
            rate_hz: None,
            max_missed_deadlines: DEFAULT_MAX_MISSED_DEADLINES,
            realtime_priority: DEFAULT_REALTIME_PRIORITY,
            quanser: QuanserConfig::default(),
            hil: HilConfig::default(),
            max_current_a: None,
        }
    }
}

impl LinkOptions {
    /// The sample clock the port of `uri` runs at: `rate_hz`, or the link's default
    /// (the vendor's 500 Hz on `hil:`, the SPI port's own on `spi:`). The framed links
    /// are paced by the device, whose rate this does not set.
    pub fn rate_hz(&self, uri: &LinkUri) -> f64 {
        self.rate_hz.unwrap_or(match uri {
            LinkUri::Hil { .. } => hil::config::DEFAULT_RATE_HZ,
            LinkUri::Spi { .. }
            | LinkUri::SpiSim { .. }
            | LinkUri::Serial { .. }
            | LinkUri::Udp { .. }
            | LinkUri::Can { .. }
            | LinkUri::Sim => SpiPortConfig::default().rate_hz,
        })
    }

    /// What the SPI port needs, for `uri`.
    pub fn spi_port(&self, uri: &LinkUri) -> SpiPortConfig {
        SpiPortConfig {
            quanser: self.quanser,
            rate_hz: self.rate_hz(uri),
            max_missed_deadlines: self.max_missed_deadlines,
            realtime_priority: self.realtime_priority,
            max_current_a: self.max_current_a,
        }
    }

    /// What the HIL port needs for the card `card_type` at `uri` (the identifier from
    /// the URI, else the first board). The error names the `[link.hil]` key.
    pub fn hil_port(
        &self,
        uri: &LinkUri,
        card_type: &str,
    ) -> Result<HilPortConfig, HilConfigError> {
        let identifier = uri.hil_identifier().unwrap_or(DEFAULT_HIL_ID);
        Ok(HilPortConfig {
            card_type: card_type.to_owned(),
            identifier: identifier.to_owned(),
            settings: HilSettings {
                max_current_a: self.max_current_a,
                ..self.hil.settings(card_type, identifier)?
            },
            rate_hz: self.rate_hz(uri),
            max_missed_deadlines: self.max_missed_deadlines,
            realtime_priority: self.realtime_priority,
        })
    }

    /// `Ok` when the port `uri` names could be configured from these options: on a
    /// `hil:` link the `[link.hil]` keys for that card, on SPI what only the whole of
    /// its settings can tell (the current limit against the panel's sense, the byte
    /// gaps against the period). The message names the keys.
    pub fn check(&self, uri: &LinkUri) -> Result<(), String> {
        match uri {
            LinkUri::Hil { card_type, .. } => self
                .hil_port(uri, card_type)
                .map(drop)
                .map_err(|e| e.to_string()),
            LinkUri::Spi { hz, .. } => self
                .spi_port(uri)
                .validate(hz.unwrap_or(self.quanser.spi_hz)),
            LinkUri::SpiSim { .. } => self.spi_port(uri).validate(self.quanser.spi_hz),
            LinkUri::Serial { .. } | LinkUri::Udp { .. } | LinkUri::Can { .. } | LinkUri::Sim => {
                Ok(())
            }
        }
    }
}
