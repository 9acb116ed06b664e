//! The Quanser Aero's SPI panel, simulated: the same physics and effects as the
//! protocol device, served byte for byte on a `spi-sim:` socket (see `docs/quanser.md`).
//!
//! Per host transaction: the rig is advanced from the end of the last transaction to
//! now (or by one fixed period in lockstep) with the motor words that transaction
//! carried, the sensors are read into the MISO bytes, then this transaction's presets
//! and motor words take effect. Like the real panel as far as is known, there is no
//! command watchdog unless one is asked for: a host that stops talking leaves the
//! motors running, so tests of the host's shutdown prove the host's shutdown.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use aero_bridge::rig::link::spi::Frame;
use aero_bridge::rig::link::spi::seqpacket::{PeerEvent, SeqpacketListener, SeqpacketPeer};
use aero_bridge::rig::quanser::codec::{BASE_WRITE_PRESETS, CORE_WRITE_MOTORS};
use aero_bridge::rig::quanser::{Miso, Mosi, QuanserConfig, TRANSACTION_LEN, i24, motor_volts};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::Serialize;

use crate::effects::{Effects, Plant};
use crate::hil_board::STANDIN_OHMS;
use crate::physics::Params;
use crate::sensors::Sensors;

/// The simulated panel's settings.
#[derive(Debug, Clone)]
pub struct PanelConfig {
    /// The panel's facts (IDs, encoder resolution, wiring); first-Aero defaults, the
    /// same as the host's.
    pub quanser: QuanserConfig,
    /// The true rig.
    pub truth: Params,
    /// Motor lag, friction, stops, noise (quantization is always on, at the panel's
    /// resolution).
    pub effects: Effects,
    /// Advance one fixed period per transaction instead of the host's elapsed time.
    pub lockstep: bool,
    /// The fixed period's rate (Hz), with `lockstep`.
    pub rate_hz: f64,
    /// Motors off after this long without a transaction; none by default.
    pub watchdog: Option<Duration>,
    /// Sensor noise seed.
    pub seed: u64,
    /// Rig time (s) from which the panel answers nothing, for `stall_for` of wall time.
    pub stall_at: Option<f64>,
    /// See `stall_at`.
    pub stall_for: Duration,
    /// Every answer this late (from `slow_at`, if given).
    pub reply_delay: Duration,
    /// Rig time (s) from which answers are late by `reply_delay`; `None`: always.
    pub slow_at: Option<f64>,
    /// Rig time (s) from which MISO floats (all bytes 0xFF): the panel lost.
    pub float_at: Option<f64>,
}

impl Default for PanelConfig {
    fn default() -> Self {
        PanelConfig {
            quanser: QuanserConfig::default(),
            truth: Params::default(),
            effects: Effects::default(),
            lockstep: false,
            rate_hz: 1000.0,
            watchdog: None,
            seed: 0,
            stall_at: None,
            stall_for: Duration::from_secs(1),
            reply_delay: Duration::ZERO,
            slow_at: None,
            float_at: None,
        }
    }
}

/// What the panel saw, printed as one JSON line when it stops.
#[derive(Debug, Clone, Default, Serialize)]
pub struct PanelSummary {
    /// Hosts that connected.
    pub hosts: u64,
    /// Transactions answered.
    pub transactions: u64,
    /// Packets of the wrong size (answered with a floating bus).
    pub malformed: u64,
    /// Reset transactions (encoder presets written).
    pub resets: u64,
    /// The motor words of the last transaction, motor 0 and motor 1.
    pub last_motor_words: [u16; 2],
    /// Whether the last transaction switched both amplifiers off.
    pub last_amplifiers_off: bool,
    /// Rig time simulated (s).
    pub rig_time_s: f64,
    /// The angles at the end, rad `[pitch, yaw]`.
    pub final_angles_rad: [f64; 2],
    /// After a stall, whether each of the first transactions switched both amplifiers
    /// off (the first is the host's, sent before the stall; the next its fresh one).
    pub after_stall_off: Vec<bool>,
}

/// The panel's state between transactions.
struct Panel {
    cfg: PanelConfig,
    plant: Plant,
    sensors: Sensors,
    noise: StdRng,
    /// Encoder counts the presets added, `[pitch, yaw]`.
    offset: [i32; 2],
    last: Option<Instant>,
    time_s: f64,
    stalled_once: bool,
    summary: PanelSummary,
}

impl Panel {
    fn new(cfg: PanelConfig) -> Panel {
        let effects = Effects {
            quantize: true,
            ..cfg.effects
        };
        Panel {
            plant: Plant::new(cfg.truth, cfg.effects),
            sensors: Sensors::new(&effects, [cfg.quanser.pitch_cpr, cfg.quanser.yaw_cpr]),
            noise: StdRng::seed_from_u64(cfg.seed),
            offset: [0; 2],
            last: None,
            time_s: 0.0,
            stalled_once: false,
            summary: PanelSummary::default(),
            cfg,
        }
    }

    /// Advances the rig by `dt` with the held voltages, in steps of at most 1 ms; the
    /// watchdog (if any) cuts them after `watchdog` of silence.
    fn advance(&mut self, mut dt: f64) {
        if let Some(wd) = self.cfg.watchdog
            && dt > wd.as_secs_f64()
        {
            self.advance(wd.as_secs_f64());
            self.plant.set_voltage([0.0; 2]);
            dt -= wd.as_secs_f64();
        }
        while dt > 0.0 {
            let h = dt.min(1e-3);
            self.plant.step(h);
            self.time_s += h;
            dt -= h;
        }
    }

    /// One transaction: the MISO bytes for `mosi_bytes`, which then take effect.
    fn transact(&mut self, mosi_bytes: &Frame, now: Instant) -> Frame {
        let dt = if self.cfg.lockstep {
            1.0 / self.cfg.rate_hz
        } else {
            // The first transaction, or one after a long silence, does not jump the rig
            // through seconds in one go.
            self.last.map_or(0.0, |t| (now - t).as_secs_f64().min(1.0))
        };
        self.advance(dt);
        self.summary.transactions += 1;
        let q = self.cfg.quanser;
        let floating = self.cfg.float_at.is_some_and(|t| self.time_s >= t);
        let reading = self.sensors.read(&self.plant.rig.state, &mut self.noise);
        let counts = [reading.pitch_counts, reading.yaw_counts];
        let signs = [q.pitch_sign, q.yaw_sign].map(i32::from);
        let tach = self.plant.rig.state.q_dot;
        let per_rad = [q.pitch_cpr, q.yaw_cpr].map(|c| f64::from(c) / std::f64::consts::TAU);
        let v = self.plant.effective_voltage();
        let [pm, ym] = q.motor_of_axis();
        let mut currents = [0u16; 2];
        // Each motor's current is its voltage over the stand-in's resistance, encoded
        // as `[link.quanser]` says (offset binary by default: 8190 at rest).
        let amps = |axis: usize, sign: i8| v[axis] * f64::from(sign) / STANDIN_OHMS;
        currents[pm] = q.current_encoding.raw(amps(0, q.pitch_sign));
        currents[ym] = q.current_encoding.raw(amps(1, q.yaw_sign));
        let miso = Miso {
            base_id: q.base_id,
            pitch: i24::wrap((counts[0] + self.offset[0]).wrapping_mul(signs[0])),
            yaw: i24::wrap((counts[1] + self.offset[1]).wrapping_mul(signs[1])),
            tach_pitch: i24::wrap((tach[0] * per_rad[0]).round() as i32 * signs[0]),
            tach_yaw: i24::wrap((tach[1] * per_rad[1]).round() as i32 * signs[1]),
            core_id: q.core_id,
            currents,
            ..Miso::default()
        };
        self.apply(&Mosi::decode(mosi_bytes));
        self.last = Some(Instant::now());
        if floating {
            [0xFF; TRANSACTION_LEN]
        } else {
            miso.encode()
        }
    }

    fn apply(&mut self, mosi: &Mosi) {
        let q = self.cfg.quanser;
        if mosi.base_mask & BASE_WRITE_PRESETS == BASE_WRITE_PRESETS {
            // Incremental encoders preset: they read the preset where the rig is now.
            self.sensors.rezero(&self.plant.rig.state);
            self.offset = [mosi.presets[2], mosi.presets[3]];
            self.summary.resets += 1;
        }
        if mosi.core_mask & CORE_WRITE_MOTORS == CORE_WRITE_MOTORS {
            let [pm, ym] = q.motor_of_axis();
            let volts = |w: u16| motor_volts(w, q.volts_per_count).unwrap_or(0.0);
            self.plant.set_voltage([
                volts(mosi.motors[pm]) * f64::from(q.pitch_sign),
                volts(mosi.motors[ym]) * f64::from(q.yaw_sign),
            ]);
            self.summary.last_motor_words = mosi.motors;
            self.summary.last_amplifiers_off = mosi.amplifiers_off();
            if self.stalled_once && self.summary.after_stall_off.len() < 3 {
                self.summary.after_stall_off.push(mosi.amplifiers_off());
            }
        }
    }

    fn serve_host(&mut self, peer: &mut SeqpacketPeer, stop: &AtomicBool) -> std::io::Result<()> {
        let poll = Duration::from_millis(50);
        while !stop.load(Ordering::Acquire) {
            if !self.stalled_once && self.cfg.stall_at.is_some_and(|t| self.time_s >= t) {
                self.stalled_once = true;
                tracing::info!(at_s = self.time_s, "SPI panel goes silent");
                std::thread::sleep(self.cfg.stall_for);
                tracing::info!("SPI panel answers again");
            }
            match peer.next(poll)? {
                PeerEvent::Idle => {}
                PeerEvent::Closed => return Ok(()),
                PeerEvent::Malformed(n) => {
                    self.summary.malformed += 1;
                    tracing::warn!("SPI packet of {n} bytes, expected {TRANSACTION_LEN}");
                    peer.answer(&[0xFF; TRANSACTION_LEN])?;
                }
                PeerEvent::Transaction(mosi) => {
                    let miso = self.transact(&mosi, Instant::now());
                    let slow = self.cfg.slow_at.is_none_or(|t| self.time_s >= t);
                    if slow && !self.cfg.reply_delay.is_zero() {
                        std::thread::sleep(self.cfg.reply_delay);
                    }
                    peer.answer(&miso)?;
                }
            }
        }
        // Stopping: what the host already sent still takes effect (its last word may be
        // the amplifiers-off transaction).
        while let Ok(PeerEvent::Transaction(mosi)) = peer.next(Duration::ZERO) {
            let miso = self.transact(&mosi, Instant::now());
            let _ = peer.answer(&miso);
        }
        Ok(())
    }
}

/// Serves the panel at `path` until `stop`, host after host; `ready` is called once
/// the socket listens. Returns what it saw.
pub fn serve(
    path: &Path,
    cfg: PanelConfig,
    stop: Arc<AtomicBool>,
    ready: impl FnOnce(),
) -> std::io::Result<PanelSummary> {
    let listener = SeqpacketListener::bind(path)?;
    ready();
    let mut panel = Panel::new(cfg);
    while !stop.load(Ordering::Acquire) {
        let Some(mut peer) = listener.accept(Duration::from_millis(50))? else {
            continue;
        };
        panel.summary.hosts += 1;
        tracing::info!("SPI host connected");
        if let Err(e) = panel.serve_host(&mut peer, &stop) {
            tracing::warn!("SPI host lost: {e}");
        } else {
            tracing::info!("SPI host disconnected");
        }
    }
    panel.summary.rig_time_s = panel.time_s;
    panel.summary.final_angles_rad = panel.plant.rig.state.q;
    Ok(panel.summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use aero_bridge::rig::quanser::{Leds, motor_word};

    #[test]
    fn reset_zeroes_and_words_apply_after_the_transaction() {
        let mut p = Panel::new(PanelConfig {
            lockstep: true,
            ..PanelConfig::default()
        });
        let vpc = p.cfg.quanser.volts_per_count;
        let drive = Mosi::normal(Leds::GREEN, [motor_word(10.0, vpc), motor_word(0.0, vpc)]);
        let t = Instant::now();
        // The first answer: still at rest; the drive applies from now on.
        let first = Miso::decode(&p.transact(&drive.encode(), t));
        assert_eq!((first.base_id, first.core_id, first.pitch), (772, 775, 0));
        // At rest the currents read 0 A, offset binary as Quanser's library reads them.
        assert_eq!(first.currents, [8190, 8190]);
        for _ in 0..200 {
            p.transact(&drive.encode(), t);
        }
        let moved = Miso::decode(&p.transact(&Mosi::reset().encode(), t));
        assert!(
            moved.pitch > 10,
            "10 V on pitch for 0.2 s moves it: {}",
            moved.pitch
        );
        // 10 V over the stand-in's resistance, once the motor's lag has passed.
        let e = p.cfg.quanser.current_encoding;
        let driven = e.amperes(moved.currents[0]);
        assert!(
            (driven - 10.0 / STANDIN_OHMS).abs() < 0.05,
            "{driven} A from {:?}",
            moved.currents
        );
        assert!(e.amperes(moved.currents[1]).abs() < 1e-3);
        let after = Miso::decode(&p.transact(&Mosi::off(Leds::BLUE).encode(), t));
        assert!(
            after.pitch.abs() < moved.pitch,
            "the reset zeroed the encoder"
        );
        assert!(p.summary.last_amplifiers_off);
        assert_eq!(p.summary.resets, 1);
    }
}
