//! `aero rig stop --link hil:…`: the board's outputs off, without a port thread or a
//! task: open, clear an expired watchdog (which would refuse the write), 0 V,
//! amplifiers off and a red LED, close.

use super::config::Channels;
use super::ffi::HilLibrary;
use super::port::HilPortConfig;
use super::session::{Board, CallError, Session};
use crate::rig::link::LinkError;

/// What the stop found and did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stopped {
    /// The card was protected by an expired watchdog, and cleared.
    pub cleared: bool,
    /// The combined write was refused and each kind of channel was written alone.
    pub per_kind: bool,
}

/// Clears, then writes the final outputs (0 V, amplifiers off, red), one kind of
/// channel at a time if the combined write is refused; the first error when nothing
/// switched the amplifiers off.
pub fn stop_outputs<B: Board>(board: &mut B, c: &Channels) -> Result<Stopped, CallError> {
    let cleared = board.watchdog_clear()?;
    let o = Session::final_outputs();
    let combined = board.write(
        &c.motor_volts,
        &c.amplifier_enable,
        &c.led,
        &o.volts,
        &o.enable,
        &o.led,
    );
    if combined.is_ok() {
        return Ok(Stopped {
            cleared,
            per_kind: false,
        });
    }
    // The amplifiers first: off is what matters.
    board.write(&[], &c.amplifier_enable, &[], &[], &o.enable, &[])?;
    board.write(&c.motor_volts, &[], &[], &o.volts, &[], &[])?;
    let _ = board.write(&[], &[], &c.led, &[], &[], &o.led);
    Ok(Stopped {
        cleared,
        per_kind: true,
    })
}

/// Opens the card `cfg` names and [`stop_outputs`]; what to print.
pub fn stop_board(cfg: &HilPortConfig) -> Result<String, LinkError> {
    let lib = HilLibrary::open(cfg.settings.library.as_deref())
        .map_err(|e| LinkError::Hil(e.to_string()))?;
    let mut card = lib
        .open_card(&cfg.card_type, &cfg.identifier)
        .map_err(|e| {
            LinkError::Hil(format!(
                "cannot open HIL card `{}` `{}` with {}: {e}",
                cfg.card_type,
                cfg.identifier,
                lib.path()
            ))
        })?;
    let s = stop_outputs(&mut card, &cfg.settings.channels).map_err(|e| {
        LinkError::Hil(format!(
            "HIL card `{}` `{}`: {e}",
            cfg.card_type, cfg.identifier
        ))
    })?;
    drop(card);
    Ok(format!(
        "0 V, amplifiers off, LED red on HIL card `{}` `{}`{}{}",
        cfg.card_type,
        cfg.identifier,
        if s.cleared {
            "; the board's watchdog had expired (the last run did not stop cleanly): cleared"
        } else {
            ""
        },
        if s.per_kind {
            "; the combined write was refused, each kind of channel written alone"
        } else {
            ""
        }
    ))
}
