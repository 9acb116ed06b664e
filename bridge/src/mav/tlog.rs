//! The tlog file format: records of an 8-byte big-endian `u64` of microseconds since
//! the Unix epoch followed by one raw MAVLink frame (signature included), nothing
//! between records. This is what MAVProxy and QGroundControl write, and what
//! pymavlink's `mavlink_connection("x.tlog")` and `mavlogdump.py` read.

use std::fs::File;
use std::io::{self, BufReader, BufWriter, Read, Write};
use std::path::Path;
use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use mavlink::dialects::common::MavMessage;
use mavlink::{MavHeader, MavlinkVersion};

use super::counters::{VehicleCounters, inc};

/// Microseconds since the Unix epoch now (0 if the clock is before 1970).
pub fn now_us() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_micros() as u64)
        .unwrap_or(0)
}

/// Appends records to a tlog.
pub struct TlogWriter<W: Write> {
    out: W,
    records: u64,
}

impl TlogWriter<BufWriter<File>> {
    /// Creates (truncating) `path`.
    pub fn create(path: &Path) -> io::Result<Self> {
        Ok(Self::new(BufWriter::new(File::create(path)?)))
    }
}

impl<W: Write> TlogWriter<W> {
    pub fn new(out: W) -> Self {
        Self { out, records: 0 }
    }

    /// Writes one record: `timestamp_us`, then `frame` as it went over the wire.
    pub fn write(&mut self, timestamp_us: u64, frame: &[u8]) -> io::Result<()> {
        self.out.write_all(&timestamp_us.to_be_bytes())?;
        self.out.write_all(frame)?;
        self.records += 1;
        Ok(())
    }

    pub fn records(&self) -> u64 {
        self.records
    }

    pub fn flush(&mut self) -> io::Result<()> {
        self.out.flush()
    }

    pub fn into_inner(self) -> W {
        self.out
    }
}

/// One record read back.
#[derive(Debug, Clone)]
pub struct TlogRecord {
    pub timestamp_us: u64,
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub signed: bool,
    pub message: MavMessage,
}

/// Why reading stopped.
#[derive(Debug, thiserror::Error)]
pub enum TlogError {
    #[error("tlog I/O: {0}")]
    Io(#[from] io::Error),
    #[error("tlog corrupt at byte {offset}: {reason}")]
    Corrupt { offset: u64, reason: &'static str },
    #[error("tlog ends inside a record at byte {offset} (recording cut short?)")]
    Truncated { offset: u64 },
}

/// Reads a tlog as `(timestamp, message)` records, in file order.
///
/// Frames with a valid layout but a message unknown to the common dialect (or a bad
/// CRC) are skipped and counted in [`TlogReader::skipped`]. A corrupt or truncated
/// record yields one `Err` and ends the iteration.
pub struct TlogReader<R: Read> {
    input: R,
    offset: u64,
    skipped: u64,
    done: bool,
}

impl TlogReader<BufReader<File>> {
    pub fn open(path: &Path) -> io::Result<Self> {
        Ok(Self::new(BufReader::new(File::open(path)?)))
    }
}

/// Fills `buf` completely; `Ok(false)` if the input ended before the first byte.
fn read_full<R: Read>(input: &mut R, buf: &mut [u8]) -> Result<bool, (usize, io::Error)> {
    let mut got = 0;
    while got < buf.len() {
        match input.read(&mut buf[got..]) {
            Ok(0) if got == 0 => return Ok(false),
            Ok(0) => return Err((got, io::ErrorKind::UnexpectedEof.into())),
            Ok(n) => got += n,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) => return Err((got, e)),
        }
    }
    Ok(true)
}

impl<R: Read> TlogReader<R> {
    pub fn new(input: R) -> Self {
        Self {
            input,
            offset: 0,
            skipped: 0,
            done: false,
        }
    }

    /// Records skipped so far (unknown message or bad CRC).
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    fn fill(&mut self, buf: &mut [u8], first: bool) -> Result<bool, TlogError> {
        match read_full(&mut self.input, buf) {
            Ok(true) => {
                self.offset += buf.len() as u64;
                Ok(true)
            }
            Ok(false) if first => Ok(false),
            Ok(false) => Err(TlogError::Truncated {
                offset: self.offset,
            }),
            Err((_, e)) if e.kind() == io::ErrorKind::UnexpectedEof => Err(TlogError::Truncated {
                offset: self.offset,
            }),
            Err((_, e)) => Err(TlogError::Io(e)),
        }
    }

    fn next_record(&mut self) -> Result<Option<TlogRecord>, TlogError> {
        loop {
            let mut ts = [0u8; 8];
            if !self.fill(&mut ts, true)? {
                return Ok(None);
            }
            let start = self.offset;
            let mut frame = [0u8; mavlink::consts::MAX_FRAME_SIZE];
            self.fill(&mut frame[..3], false)?;
            let payload_len = usize::from(frame[1]);
            let len = match frame[0] {
                mavlink::MAV_STX => 1 + 5 + payload_len + 2,
                mavlink::MAV_STX_V2 => {
                    let iflags = frame[2];
                    let mut n = 1 + 9 + payload_len + 2;
                    if iflags & mavlink::consts::v2::IFLAG_SIGNED != 0 {
                        n += mavlink::consts::v2::SIGNATURE_SIZE;
                    }
                    if iflags & mavlink::consts::v2::IFLAG_SYSID32 != 0 {
                        n += mavlink::consts::v2::SYSID32_EXTRA_HEADER_SIZE;
                    }
                    n
                }
                _ => {
                    self.done = true;
                    return Err(TlogError::Corrupt {
                        offset: start,
                        reason: "record does not start with a MAVLink magic byte",
                    });
                }
            };
            self.fill(&mut frame[3..len], false)?;
            let mut parsed = None;
            super::frame::split_datagram(&frame[..len], |raw| {
                if parsed.is_none() {
                    let signed = matches!(&raw, mavlink::MAVLinkMessageRaw::V2(v)
                        if v.incompatibility_flags() & mavlink::consts::v2::IFLAG_SIGNED != 0);
                    parsed = super::frame::decode(&raw).map(|(h, m)| (h, raw.version(), signed, m));
                }
            });
            match parsed {
                Some((header, version, signed, message)) => {
                    return Ok(Some(TlogRecord {
                        timestamp_us: u64::from_be_bytes(ts),
                        header,
                        version,
                        signed,
                        message,
                    }));
                }
                None => self.skipped += 1,
            }
        }
    }
}

impl<R: Read> Iterator for TlogReader<R> {
    type Item = Result<TlogRecord, TlogError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        match self.next_record() {
            Ok(Some(r)) => Some(Ok(r)),
            Ok(None) => {
                self.done = true;
                None
            }
            Err(e) => {
                self.done = true;
                Some(Err(e))
            }
        }
    }
}

/// How often the vehicle's tlog is flushed to the file, however steady the
/// traffic: a killed daemon loses at most this much.
pub const FLUSH_EVERY: Duration = Duration::from_millis(500);

/// The vehicle's tlog: a writer thread fed through a bounded queue, so that file
/// I/O never stalls the MAVLink task (and so never the control loop behind it).
pub(crate) struct TlogSink {
    tx: SyncSender<(u64, Arc<[u8]>)>,
    counters: Arc<VehicleCounters>,
}

impl TlogSink {
    pub(crate) fn start(path: &Path, counters: Arc<VehicleCounters>) -> io::Result<Self> {
        let out = Batch::new(File::create(path)?, path);
        let (tx, rx) = sync_channel::<(u64, Arc<[u8]>)>(4096);
        let c = counters.clone();
        std::thread::Builder::new()
            .name("mav-tlog".into())
            .spawn(move || drain(out, &rx, &c, FLUSH_EVERY))?;
        Ok(Self { tx, counters })
    }

    pub(crate) fn record(&self, frame: Arc<[u8]>) {
        match self.tx.try_send((now_us(), frame)) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                inc(&self.counters.tlog_dropped)
            }
        }
    }
}

/// Records gathered between flushes. A flush that fails drops its records (they
/// are counted, and the first failure is logged at once); whole records only
/// reach the file, so a reader never meets half of one from us.
struct Batch<W: Write> {
    out: W,
    path: String,
    buf: Vec<u8>,
    records: u64,
    failed: bool,
}

impl<W: Write> Batch<W> {
    fn new(out: W, path: &Path) -> Self {
        Self {
            out,
            path: path.display().to_string(),
            buf: Vec::with_capacity(1 << 16),
            records: 0,
            failed: false,
        }
    }

    fn push(&mut self, ts: u64, frame: &[u8], counters: &VehicleCounters) {
        self.buf.extend_from_slice(&ts.to_be_bytes());
        self.buf.extend_from_slice(frame);
        self.records += 1;
        if self.buf.len() >= 1 << 16 {
            self.flush(counters);
        }
    }

    fn flush(&mut self, counters: &VehicleCounters) {
        if self.buf.is_empty() {
            return;
        }
        let r = self
            .out
            .write_all(&self.buf)
            .and_then(|()| self.out.flush());
        if let Err(e) = r {
            super::counters::add(&counters.tlog_dropped, self.records);
            inc(&counters.tlog_write_errors);
            if !std::mem::replace(&mut self.failed, true) {
                tracing::error!(
                    "tlog {}: {e}; records are dropped from now on while writing fails (counted in the summary)",
                    self.path
                );
            }
        }
        self.buf.clear();
        self.records = 0;
    }
}

fn drain<W: Write>(
    mut out: Batch<W>,
    rx: &Receiver<(u64, Arc<[u8]>)>,
    counters: &VehicleCounters,
    every: Duration,
) {
    let mut next = std::time::Instant::now() + every;
    loop {
        // Flushed every `every` whatever the traffic: steady telemetry never
        // leaves a quiet gap to flush in.
        let wait = next.saturating_duration_since(std::time::Instant::now());
        match rx.recv_timeout(wait) {
            Ok((ts, frame)) => out.push(ts, &frame, counters),
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {}
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                out.flush(counters);
                return;
            }
        }
        if std::time::Instant::now() >= next {
            out.flush(counters);
            next = std::time::Instant::now() + every;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mav::frame::Encoder;
    use mavlink::dialects::common::{ATTITUDE_DATA, HEARTBEAT_DATA};

    #[test]
    fn round_trip_keeps_timestamps_and_messages() {
        let mut enc = Encoder::new(1, 1);
        let mut signer = crate::mav::signing::Signer::new([9; 32], None).unwrap();
        let mut w = TlogWriter::new(Vec::new());
        w.write(
            1_700_000_000_000_001,
            &enc.encode(
                &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
                Some(&mut signer),
            ),
        )
        .unwrap();
        let att = ATTITUDE_DATA {
            pitch: 0.25,
            ..Default::default()
        };
        w.write(
            1_700_000_000_500_000,
            &enc.encode(&MavMessage::ATTITUDE(att), Some(&mut signer)),
        )
        .unwrap();
        let bytes = w.into_inner();
        let recs: Vec<_> = TlogReader::new(&bytes[..])
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(recs.len(), 2);
        assert_eq!(recs[0].timestamp_us, 1_700_000_000_000_001);
        assert!(recs[0].signed);
        assert!(matches!(&recs[1].message, MavMessage::ATTITUDE(a) if a.pitch == 0.25));
        assert_eq!(recs[1].timestamp_us, 1_700_000_000_500_000);
    }

    #[test]
    fn truncated_and_corrupt_files_end_with_an_error() {
        let mut enc = Encoder::new(1, 1);
        let mut w = TlogWriter::new(Vec::new());
        w.write(
            5,
            &enc.encode(&MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()), None),
        )
        .unwrap();
        let bytes = w.into_inner();
        let cut = &bytes[..bytes.len() - 3];
        let out: Vec<_> = TlogReader::new(cut).collect();
        assert_eq!(out.len(), 1);
        assert!(matches!(out[0], Err(TlogError::Truncated { .. })));

        let mut junk = 7u64.to_be_bytes().to_vec();
        junk.extend_from_slice(&[0x00, 0x01, 0x02, 0x03]);
        let out: Vec<_> = TlogReader::new(&junk[..]).collect();
        assert!(matches!(
            out[..],
            [Err(TlogError::Corrupt { offset: 8, .. })]
        ));
    }
}
