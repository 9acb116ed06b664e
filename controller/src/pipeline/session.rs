//! The device session a loop is in: the handshake it took, how the samples since
//! are numbered and clocked, and where this session's encoder zero stands in the
//! frame of the first. [`Core`](super::core::Core) asks it of every sample before
//! any maths: whether to take the sample at all, how much device time it covers,
//! and whether the device booted again.

use aero_bridge::rig::link::{SeqTracker, SeqVerdict};
use aero_bridge::rig::proto::{DeviceInfo, SensorSample};

/// A sample whose sequence number or timestamp does not follow the last one's
/// as a healthy device's do. The loop copes (a nominal period stands in for a
/// clock that jumped); the shell says so.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Anomaly {
    /// The sequence number jumped ahead by this much (more than
    /// [`SEQ_JUMP_SAMPLES`]: not a few lost samples).
    SeqJump(u32),
    /// The timestamp did not advance (frozen) or went back.
    TimestampStalled { delta_us: i64 },
    /// The timestamp leapt ahead by a second or more.
    TimestampLeap { delta_us: u64 },
}

impl std::fmt::Display for Anomaly {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Anomaly::SeqJump(n) => write!(f, "the rig's sequence number jumped by {n}"),
            Anomaly::TimestampStalled { delta_us } => write!(
                f,
                "the rig's timestamp did not advance ({delta_us} µs): the nominal period stands in"
            ),
            Anomaly::TimestampLeap { delta_us } => write!(
                f,
                "the rig's timestamp leapt {delta_us} µs ahead: the nominal period stands in"
            ),
        }
    }
}

/// A sequence jump beyond this many samples is an anomaly, not a loss.
pub const SEQ_JUMP_SAMPLES: u32 = 1000;

/// Why a sample was not acted on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Skip {
    /// No handshake yet: counts cannot be turned into radians.
    NoDeviceInfo,
    /// Older than the last one (reordered).
    Stale,
    /// The last sample again: the device re-sent it because our answer was lost.
    /// Answer with [`Core::last_command`](super::core::Core::last_command); the
    /// estimate must not step twice.
    Duplicate,
}

/// Device time from the session's previous sample to this one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Elapsed {
    /// Sample periods covered: 1, or more after lost samples.
    pub periods: u32,
    pub s: f64,
    /// The same in whole microseconds, for a sum without round-off.
    pub us: u64,
}

/// A sample the session takes, and how it follows the one before.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Arrival {
    /// The handshake the sample is read with.
    pub info: DeviceInfo,
    /// `None` for the first sample of a session.
    pub elapsed: Option<Elapsed>,
    pub anomaly: Option<Anomaly>,
    /// The numbers began again without a handshake: the device booted again, and
    /// this sample opens a new session.
    pub restarted: bool,
}

/// The current device session.
#[derive(Clone, Debug, Default)]
pub struct Session {
    info: Option<DeviceInfo>,
    seq: SeqTracker,
    last_ts_us: Option<u32>,
    /// Samples of this session (since the last handshake or reboot).
    samples: u64,
    /// The next sample restarts the state estimate at its measurement.
    restart_state: bool,
    /// Added to the measured `[θ, ψ]`: where this session's encoder zero stands in
    /// the frame of the first session (see [`Session::carry_frame`]).
    zero_rad: [f64; 2],
    /// The last sequence number of the previous session of the same rig: a new
    /// session whose numbers start below it is a device that booted again.
    prev_session_seq: Option<u32>,
}

impl Session {
    pub fn info(&self) -> Option<&DeviceInfo> {
        self.info.as_ref()
    }

    /// The sequence number of the last sample taken in this session.
    pub fn last_seq(&self) -> Option<u32> {
        self.seq.last()
    }

    /// A handshake was taken and samples have come since.
    pub fn streaming(&self) -> bool {
        self.info.is_some() && self.seq.last().is_some()
    }

    /// Samples of this session (since the last handshake or reboot).
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Where this session's encoder zero stands in the first session's frame (rad).
    pub fn encoder_zero_rad(&self) -> [f64; 2] {
        self.zero_rad
    }

    /// A handshake: a new session. Says whether it means a reboot (a second one
    /// while samples were flowing).
    pub fn on_device_info(&mut self, info: DeviceInfo) -> bool {
        let rebooted = self.streaming();
        let same_rig = self.info.is_some_and(|old| old.device_id == info.device_id);
        self.info = Some(info);
        self.restart();
        if !same_rig {
            // Another rig (or the first): its zero is where it was powered.
            self.zero_rad = [0.0; 2];
            self.prev_session_seq = None;
        }
        rebooted
    }

    /// A device that cannot be read (another protocol version): no samples are
    /// taken until the next handshake.
    pub fn forget_device(&mut self) {
        self.info = None;
    }

    /// Takes `s` or says why not. `answered`: the last sample taken has been
    /// answered (a repeat of it is then the device asking again). `beam` is the
    /// filter's `[θ̂, ψ̂]`, asked for only when a reboot moves the frame.
    pub fn on_sample(
        &mut self,
        s: &SensorSample,
        answered: bool,
        beam: impl FnOnce() -> [f64; 2],
    ) -> Result<Arrival, Skip> {
        let info = self.info.ok_or(Skip::NoDeviceInfo)?;
        let mut anomaly = None;
        let mut restarted = false;
        let ahead = match self.seq.next(s.seq) {
            SeqVerdict::First => {
                // Sequence numbers restart at 0 when a device boots (docs/protocol.md); a
                // host that only reconnected sees them go on.
                if let Some(prev) = self.prev_session_seq.take()
                    && (s.seq.wrapping_sub(prev) as i32) <= 0
                {
                    self.carry_frame(beam());
                }
                None
            }
            SeqVerdict::Next => Some(1),
            SeqVerdict::Gap(missing) => {
                if missing > SEQ_JUMP_SAMPLES {
                    anomaly = Some(Anomaly::SeqJump(missing.saturating_add(1)));
                }
                Some(missing.saturating_add(1))
            }
            SeqVerdict::Repeat if answered => return Err(Skip::Duplicate),
            SeqVerdict::Repeat | SeqVerdict::Late => return Err(Skip::Stale),
            SeqVerdict::Restart => {
                restarted = true;
                self.carry_frame(beam());
                self.restart();
                self.prev_session_seq = None;
                self.seq.next(s.seq);
                None
            }
        };
        let elapsed = match (ahead, self.last_ts_us) {
            (Some(periods), Some(last_ts)) => {
                let dt_us = s.timestamp_us.wrapping_sub(last_ts);
                let dt = f64::from(dt_us) * 1e-6;
                // A clock jump (or a wrap we cannot tell apart) falls back to the
                // nominal period rather than propagating the filter for an hour.
                let (s, us) = if dt > 0.0 && dt < 1.0 {
                    (dt, u64::from(dt_us))
                } else {
                    let signed = dt_us as i32;
                    anomaly = anomaly.or(Some(if signed <= 0 {
                        Anomaly::TimestampStalled {
                            delta_us: i64::from(signed),
                        }
                    } else {
                        Anomaly::TimestampLeap {
                            delta_us: u64::from(dt_us),
                        }
                    }));
                    let dt = info.sample_period_s() * f64::from(periods);
                    (dt, (dt * 1e6).round() as u64)
                };
                Some(Elapsed { periods, s, us })
            }
            _ => None,
        };
        self.last_ts_us = Some(s.timestamp_us);
        self.samples += 1;
        Ok(Arrival {
            info,
            elapsed,
            anomaly,
            restarted,
        })
    }

    /// The next sample restarts the state estimate at its measurement.
    pub fn restart_estimate(&mut self) {
        self.restart_state = true;
    }

    /// Whether this sample restarts the state estimate (once per request).
    pub fn take_estimate_restart(&mut self) -> bool {
        std::mem::take(&mut self.restart_state)
    }

    /// A device that reboots zeroes its encoders where the beam stands, and the
    /// model's gravity term (and the reference) would then act on a shifted angle:
    /// learning on it biases `k̂_pp` by tens of per cent. The filter's state,
    /// predicted one period past the last sample, is where the beam was when the
    /// device went down, so the new zero is put there. Only right when the reboot
    /// is quick next to the beam's motion; a rig power-cycled for seconds while the
    /// beam falls lands off by what it fell (docs/daemon.md, "Known limits").
    fn carry_frame(&mut self, beam: [f64; 2]) {
        if beam.iter().all(|v| v.is_finite()) {
            self.zero_rad = beam;
        }
    }

    fn restart(&mut self) {
        self.prev_session_seq = self.seq.last().or(self.prev_session_seq);
        self.seq.reset();
        self.samples = 0;
        self.last_ts_us = None;
        // New encoder zero: the old state estimate is meaningless; the gains are not.
        self.restart_state = true;
    }
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use aero_bridge::rig::proto::{PROTOCOL_VERSION, Status};

    /// A 1 kHz rig of 2880 and 4096 counts per turn: the pipeline's tests' rig.
    pub(in crate::pipeline) fn info() -> DeviceInfo {
        DeviceInfo {
            version: PROTOCOL_VERSION,
            pitch_counts_per_rev: 2880,
            yaw_counts_per_rev: 4096,
            sample_rate_hz: 1000,
            device_id: 7,
            has_gyro: false,
        }
    }

    fn at(seq: u32, timestamp_us: u32) -> SensorSample {
        SensorSample {
            seq,
            timestamp_us,
            pitch_counts: 0,
            yaw_counts: 0,
            gyro: None,
            status: Status::empty(),
        }
    }

    const BEAM: [f64; 2] = [0.25, -0.5];

    /// A session of `info()` that has taken samples `0..n`, answered.
    fn streamed(n: u32) -> Session {
        let mut s = Session::default();
        s.on_device_info(info());
        for seq in 0..n {
            s.on_sample(&at(seq, seq * 1000), true, || BEAM).unwrap();
        }
        s
    }

    #[test]
    fn a_jumped_sequence_and_a_frozen_backward_or_leaping_clock_are_anomalies() {
        let mut s = Session::default();
        s.on_device_info(info());
        let mut run = |x: SensorSample| s.on_sample(&x, true, || BEAM).unwrap().anomaly;
        assert_eq!(run(at(0, 0)), None);
        assert_eq!(run(at(1, 1000)), None);
        assert_eq!(
            run(at(5, 5000)),
            None,
            "a few lost samples are not an anomaly"
        );
        assert_eq!(run(at(1_000_006, 6000)), Some(Anomaly::SeqJump(1_000_001)));
        assert_eq!(
            run(at(1_000_007, 6000)),
            Some(Anomaly::TimestampStalled { delta_us: 0 })
        );
        assert_eq!(
            run(at(1_000_008, 5000)),
            Some(Anomaly::TimestampStalled { delta_us: -1000 })
        );
        assert_eq!(
            run(at(1_000_009, 5000 + (1 << 31))),
            Some(Anomaly::TimestampStalled {
                delta_us: -(1 << 31)
            }),
            "+2^31 us reads as going back: it cannot be told from a wrap"
        );
        assert_eq!(
            run(at(1_000_010, 5000 + (1 << 31) + 2_000_000)),
            Some(Anomaly::TimestampLeap {
                delta_us: 2_000_000
            })
        );
        assert_eq!(run(at(1_000_011, 5000 + (1 << 31) + 2_001_000)), None);
    }

    #[test]
    fn elapsed_time_is_the_timestamps_or_the_nominal_periods_after_a_clock_jump() {
        let mut s = streamed(1);
        let e = s.on_sample(&at(4, 3500), true, || BEAM).unwrap().elapsed;
        assert_eq!(
            e,
            Some(Elapsed {
                periods: 4,
                s: 3500.0 * 1e-6,
                us: 3500
            })
        );
        // Frozen: four lost-and-found periods of the handshake's 1 kHz.
        let e = s.on_sample(&at(8, 3500), true, || BEAM).unwrap().elapsed;
        assert_eq!(
            e,
            Some(Elapsed {
                periods: 4,
                s: info().sample_period_s() * 4.0,
                us: 4000
            })
        );
        assert_eq!(s.samples(), 3);
    }

    #[test]
    fn no_handshake_a_repeat_and_a_late_sample_are_not_taken() {
        let mut s = Session::default();
        assert_eq!(
            s.on_sample(&at(0, 0), true, || BEAM),
            Err(Skip::NoDeviceInfo)
        );
        let mut s = streamed(10);
        assert_eq!(
            s.on_sample(&at(9, 9000), true, || BEAM),
            Err(Skip::Duplicate)
        );
        assert_eq!(s.on_sample(&at(9, 9000), false, || BEAM), Err(Skip::Stale));
        assert_eq!(s.on_sample(&at(5, 5000), true, || BEAM), Err(Skip::Stale));
        assert_eq!((s.last_seq(), s.samples()), (Some(9), 10));
    }

    #[test]
    fn a_new_session_numbered_from_below_the_last_carries_the_beam_into_the_frame() {
        // A handshake, then numbers from 0: the device booted again.
        let mut s = streamed(200);
        assert!(
            s.on_device_info(info()),
            "a handshake while streaming is a reboot"
        );
        let a = s.on_sample(&at(0, 0), true, || BEAM).unwrap();
        assert!(!a.restarted && a.elapsed.is_none());
        assert_eq!(s.encoder_zero_rad(), BEAM);
        // Numbers from 0 without a handshake: the same, and said.
        let mut s = streamed(200);
        let a = s.on_sample(&at(0, 0), true, || BEAM).unwrap();
        assert!(a.restarted);
        assert_eq!((s.encoder_zero_rad(), s.samples()), (BEAM, 1));
        assert!(s.take_estimate_restart() && !s.take_estimate_restart());
        // A beam the filter lost is no frame: the old zero stays.
        let mut s = streamed(200);
        s.on_sample(&at(0, 0), true, || [f64::NAN, 0.0]).unwrap();
        assert_eq!(s.encoder_zero_rad(), [0.0; 2]);
        // A host that reconnected: the numbers go on, the frame stays.
        let mut s = streamed(200);
        s.on_device_info(info());
        s.on_sample(&at(210, 210_000), true, || panic!("not asked"))
            .unwrap();
        assert_eq!(s.encoder_zero_rad(), [0.0; 2]);
        // Another rig: its own zero, whatever its numbers.
        let mut s = streamed(200);
        s.on_device_info(DeviceInfo {
            device_id: info().device_id + 1,
            ..info()
        });
        s.on_sample(&at(0, 0), true, || panic!("not asked"))
            .unwrap();
        assert_eq!(s.encoder_zero_rad(), [0.0; 2]);
    }
}
