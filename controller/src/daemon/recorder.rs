//! `--record FILE.csv`: the per-sample log, written by its own thread so the
//! loop only ever does a non-blocking hand-off (and counts what it had to drop).
//!
//! Rows reach the file in whole lines: they are formatted in memory and written
//! in chunks, and a chunk the file did not take whole (a full disk) is cut back
//! off, so the CSV never ends mid-line. The first failure is logged at once; the
//! rows it costs are counted with the dropped ones, and the run's summary says
//! what went wrong.

use std::fs::File;
use std::io::{Seek, Write};
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use aero_bridge::rig::link::SampleExtras;
use aero_bridge::rig::proto::{SensorSample, VoltageCommand};

use crate::pipeline::core::LoopRow;
use crate::record::{self, End, Event, ReplayColumns, SignalColumns};

/// Rows buffered between the loop and the writer: 4 s at 1 kHz.
const QUEUE: usize = 4096;
/// Formatted rows are written to the file in chunks of about this many bytes.
const CHUNK: usize = 1 << 16;

/// One row plus the loop's timing for it.
#[derive(Clone, Copy, Debug)]
pub struct Record {
    pub row: LoopRow,
    /// Samples the pipeline has processed, this one included (the `sample`
    /// column: a gap in it is a dropped row).
    pub index: u64,
    /// What the pipeline read, and the command it answered with.
    pub sample: SensorSample,
    pub command: VoltageCommand,
    pub compute_ns: u64,
    pub turnaround_ns: u64,
    /// When the sample arrived, on the host's monotonic clock since the run began:
    /// against `t` (the device's clock) it shows how late the loop ran.
    pub received_ns: u64,
    /// What the link read beside the sample: the SPI panel's raw currents, a HIL
    /// board's currents in A, tachometer rates and gyro.
    pub extras: SampleExtras,
}

/// The columns of a line between [`SignalColumns`] and [`ReplayColumns`]: the
/// loop's timing and what only some links carry (empty elsewhere).
#[derive(serde::Serialize, schemars::JsonSchema)]
pub(crate) struct LoopColumns {
    compute_us: f64,
    turnaround_us: f64,
    received_us: f64,
    /// The motor currents (A) of the links that carry them (the SPI panel, a HIL
    /// board); then a HIL board's tachometers' axis rates (rad/s) and gyro (rad/s, the
    /// board's axes).
    pitch_current_a: Option<f64>,
    yaw_current_a: Option<f64>,
    pitch_rate_tach: Option<f64>,
    yaw_rate_tach: Option<f64>,
    gyro_x: Option<f64>,
    gyro_y: Option<f64>,
    gyro_z: Option<f64>,
}

/// A line of the file.
pub(crate) fn csv_line(r: &Record) -> (SignalColumns, LoopColumns, ReplayColumns) {
    let board = r.extras.board;
    let amps = r
        .extras
        .motor_current_a
        .or(board.map(|b| b.motor_current_a));
    let rest = LoopColumns {
        compute_us: r.compute_ns as f64 / 1000.0,
        turnaround_us: r.turnaround_ns as f64 / 1000.0,
        received_us: r.received_ns as f64 / 1000.0,
        pitch_current_a: amps.map(|c| c[0]),
        yaw_current_a: amps.map(|c| c[1]),
        pitch_rate_tach: board.map(|b| b.axis_rate_rad_s[0]),
        yaw_rate_tach: board.map(|b| b.axis_rate_rad_s[1]),
        gyro_x: board.map(|b| b.gyro_rad_s[0]),
        gyro_y: board.map(|b| b.gyro_rad_s[1]),
        gyro_z: board.map(|b| b.gyro_rad_s[2]),
    };
    (
        SignalColumns::new(&r.row),
        rest,
        ReplayColumns::new(r.index, &r.row, &r.sample, &r.command),
    )
}

/// Where a record's bytes go: a file, or (tests) a disk that fills. What
/// [`Appender`] guarantees rests on these three; the CSV lines here and any other
/// record format share it.
pub(crate) trait Sink {
    /// Writes some of `buf` and says how much (as [`Write::write`]).
    fn write_some(&mut self, buf: &[u8]) -> std::io::Result<usize>;
    /// Makes what was written durable (fsync).
    fn sync(&mut self) -> std::io::Result<()>;
    /// Cuts the file back to `len` bytes; the next write appends there.
    fn cut_to(&mut self, len: u64) -> std::io::Result<()>;
}

impl Sink for File {
    fn write_some(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.write(buf)
    }
    fn sync(&mut self) -> std::io::Result<()> {
        self.sync_data()
    }
    fn cut_to(&mut self, len: u64) -> std::io::Result<()> {
        self.set_len(len)?;
        self.seek(std::io::SeekFrom::Start(len)).map(|_| ())
    }
}

/// Appends whole units (CSV lines, a sidecar's tables) to a [`Sink`] so that a
/// full disk cannot spoil what is there: the header first, synced before any
/// unit ([`Self::begin`] fails if it cannot be); each unit whole or not at all;
/// a failed write cuts back only the unit it left partial, never what was
/// written before it.
pub(crate) struct Appender<S: Sink> {
    out: S,
    /// Bytes the file holds, all in whole units.
    good: u64,
}

/// What [`Appender::append`] did.
pub(crate) struct Appended {
    /// Units now in the file, from the start of the chunk.
    pub(crate) units: usize,
    /// Why the rest is not.
    pub(crate) error: Option<std::io::Error>,
}

impl<S: Sink> Appender<S> {
    /// Writes `header` whole and syncs it; an error if either fails (the record
    /// is then refused before it takes a row).
    pub(crate) fn begin(out: S, header: &[u8]) -> std::io::Result<Self> {
        let mut a = Self { out, good: 0 };
        if let Some(e) = a.append(header, &[header.len()]).error {
            return Err(e);
        }
        a.out.sync()?;
        Ok(a)
    }

    /// Appends the units of `chunk`, each ending at one of `ends` (ascending,
    /// the last `chunk.len()`): as many whole ones as the file takes.
    pub(crate) fn append(&mut self, chunk: &[u8], ends: &[usize]) -> Appended {
        let mut n = 0;
        let failed = loop {
            if n >= chunk.len() {
                break None;
            }
            match self.out.write_some(&chunk[n..]) {
                Ok(0) => {
                    break Some(std::io::Error::new(
                        std::io::ErrorKind::WriteZero,
                        "the file takes no more bytes",
                    ));
                }
                Ok(k) => n += k,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(e) => break Some(e),
            }
        };
        let units = ends.partition_point(|&e| e <= n);
        let kept = if units == 0 { 0 } else { ends[units - 1] };
        let error = failed.map(|e| {
            if kept == n {
                return e;
            }
            // Part of a unit is in: cut it off, back to the last whole one.
            match self.out.cut_to(self.good + kept as u64) {
                Ok(()) => e,
                Err(c) => std::io::Error::new(
                    e.kind(),
                    format!("{e} (and cutting back the partial row: {c})"),
                ),
            }
        });
        self.good += kept as u64;
        Appended { units, error }
    }

    /// Makes what was appended durable.
    pub(crate) fn sync(&mut self) -> std::io::Result<()> {
        self.out.sync()
    }
}

/// The CSV header line, as the rows' columns name it.
fn header_line() -> Vec<u8> {
    let r = Record {
        row: LoopRow::default(),
        index: 0,
        sample: SensorSample {
            seq: 0,
            timestamp_us: 0,
            pitch_counts: 0,
            yaw_counts: 0,
            gyro: None,
            status: aero_bridge::rig::proto::Status::empty(),
        },
        command: VoltageCommand::from_volts(0, 0, 0.0, 0.0, false),
        compute_ns: 0,
        turnaround_ns: 0,
        received_ns: 0,
        extras: SampleExtras::default(),
    };
    let mut w = csv::WriterBuilder::new()
        .has_headers(true)
        .from_writer(Vec::new());
    // Into a Vec, of plain numbers: neither can fail.
    let _ = w.serialize(csv_line(&r));
    let mut bytes = w.into_inner().unwrap_or_default();
    let end = bytes.iter().position(|&b| b == b'\n').map_or(0, |i| i + 1);
    bytes.truncate(end);
    bytes
}

/// Whole lines into a [`Sink`]: what the writer thread does with the rows.
pub(crate) struct Lines<S: Sink> {
    out: Appender<S>,
    /// Formatted lines not yet in the file.
    buf: Vec<u8>,
    /// Where each line in `buf` ends.
    ends: Vec<usize>,
    written: u64,
    lost: Arc<AtomicU64>,
    error: Option<String>,
    path: String,
}

impl<S: Sink> Lines<S> {
    /// Writes the header (synced) before any row; an error if it cannot.
    pub(crate) fn new(out: S, path: &str, lost: Arc<AtomicU64>) -> std::io::Result<Self> {
        Ok(Self {
            out: Appender::begin(out, &header_line())?,
            buf: Vec::with_capacity(CHUNK + 4096),
            ends: Vec::new(),
            written: 0,
            lost,
            error: None,
            path: path.to_owned(),
        })
    }

    fn fail(&mut self, what: String) {
        if self.error.is_none() {
            tracing::error!(
                "record {}: {what}; rows are dropped while it fails (counted in the summary)",
                self.path
            );
            self.error = Some(what);
        }
    }

    pub(crate) fn push(&mut self, r: &Record) {
        let mut w = csv::WriterBuilder::new()
            .has_headers(false)
            .from_writer(std::mem::take(&mut self.buf));
        let line = w.serialize(csv_line(r));
        self.buf = match w.into_inner() {
            Ok(b) => b,
            // A Vec never fails to take the bytes: this is not reached.
            Err(_) => Vec::with_capacity(CHUNK + 4096),
        };
        if let Err(e) = line {
            self.lost.fetch_add(1, Ordering::Relaxed);
            // Nothing of a line that failed stays in the buffer.
            self.buf.truncate(self.ends.last().copied().unwrap_or(0));
            return self.fail(e.to_string());
        }
        self.ends.push(self.buf.len());
        if self.buf.len() >= CHUNK {
            self.write_out();
        }
    }

    /// Hands what is formatted to the file, in whole lines.
    pub(crate) fn write_out(&mut self) {
        if self.buf.is_empty() {
            return;
        }
        let done = self.out.append(&self.buf, &self.ends);
        self.written += done.units as u64;
        self.lost
            .fetch_add((self.ends.len() - done.units) as u64, Ordering::Relaxed);
        if let Some(e) = done.error {
            self.fail(e.to_string());
        }
        // Keep the buffer's capacity for the next chunk.
        self.buf.clear();
        self.ends.clear();
    }

    /// Rows written, and the first failure.
    pub(crate) fn finish(mut self) -> (u64, Option<String>) {
        self.write_out();
        if let Err(e) = self.out.sync() {
            self.fail(e.to_string());
        }
        (self.written, self.error)
    }
}

/// What the record came to.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RecordReport {
    pub written: u64,
    /// Rows the writer could not keep up with, or that the file did not take.
    pub dropped: u64,
    /// The first write failure (a full disk…), if any: the file then lacks rows.
    pub error: Option<String>,
}

pub struct Recorder {
    tx: Option<SyncSender<Entry>>,
    thread: Option<JoinHandle<Written>>,
    dropped: u64,
    lost: Arc<AtomicU64>,
    /// Events the queue had no room for yet: sent before the next row, never
    /// dropped (a record missing an event cannot be replayed).
    pending: Vec<Event>,
}

/// What goes to the writer thread.
enum Entry {
    Row(Box<Record>),
    Event(Event),
}

/// What the writer thread came to.
struct Written {
    rows: u64,
    error: Option<String>,
    meta: Option<Meta>,
}

/// The sidecar being appended to.
struct Meta {
    out: Appender<File>,
    path: String,
    error: Option<String>,
}

impl Meta {
    fn append(&mut self, text: Result<String, toml::ser::Error>) {
        if self.error.is_some() {
            return;
        }
        let r = text.map_err(|e| e.to_string()).and_then(|t| {
            let done = self.out.append(t.as_bytes(), &[t.len()]);
            done.error.map_or(Ok(()), |e| Err(e.to_string()))
        });
        if let Err(e) = r {
            tracing::error!(
                "record sidecar {}: {e}; the record cannot be replayed",
                self.path
            );
            self.error = Some(format!("{}: {e}", self.path));
        }
    }
}

/// A file the recorder may create or replace: a regular file or none yet. A
/// device (`/dev/full`), a FIFO or a directory is refused, so that nothing is
/// written beside it (the sidecar of `/dev/full` would be `/dev/full.meta.toml`).
fn writable_record_path(p: &Path) -> std::io::Result<()> {
    match std::fs::metadata(p) {
        Ok(m) if !m.is_file() => Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!(
                "{} is not a regular file (a device, a FIFO or a directory): give --record \
                 the path of a file to write",
                p.display()
            ),
        )),
        _ => Ok(()),
    }
}

impl Recorder {
    /// Creates the file with its header, written and synced before any row (an
    /// error names the file), and starts the writer. With `opening` (the
    /// sidecar's first text, see [`record::opening_text`]), the sidecar
    /// [`record::meta_path`] is written beside it, synced, and events go to it.
    /// An earlier record of the same name is replaced, and the log says so.
    pub fn create(path: &Path, opening: Option<&str>) -> std::io::Result<Recorder> {
        let meta_path = record::meta_path(path);
        writable_record_path(path)?;
        if opening.is_some() {
            writable_record_path(&meta_path)?;
        }
        for p in [path, meta_path.as_path()] {
            if opening.is_some() && p.exists() {
                tracing::warn!("record: replacing the earlier {}", p.display());
            }
        }
        let lost = Arc::new(AtomicU64::new(0));
        let mut lines = Lines::new(
            File::create(path)?,
            &path.display().to_string(),
            lost.clone(),
        )?;
        let mut meta = match opening {
            Some(text) => {
                let named = |e: std::io::Error| {
                    std::io::Error::new(e.kind(), format!("{}: {e}", meta_path.display()))
                };
                let f = File::create(&meta_path).map_err(named)?;
                Some(Meta {
                    out: Appender::begin(f, text.as_bytes()).map_err(named)?,
                    path: meta_path.display().to_string(),
                    error: None,
                })
            }
            None => None,
        };
        let (tx, rx) = sync_channel::<Entry>(QUEUE);
        let thread = std::thread::Builder::new()
            .name("aero-recorder".into())
            .spawn(move || {
                for e in rx {
                    match e {
                        Entry::Row(r) => lines.push(&r),
                        Entry::Event(e) => {
                            // The rows before it first: a reader of both files
                            // never sees an event ahead of its rows.
                            lines.write_out();
                            if let Some(m) = meta.as_mut() {
                                m.append(record::event_text(&e));
                            }
                        }
                    }
                }
                let (rows, error) = lines.finish();
                Written { rows, error, meta }
            })?;
        Ok(Recorder {
            tx: Some(tx),
            thread: Some(thread),
            dropped: 0,
            lost,
            pending: Vec::new(),
        })
    }

    /// Never blocks: a full queue drops the row and counts it.
    pub fn push(&mut self, r: Record) {
        self.flush_events();
        if let Some(tx) = &self.tx {
            match tx.try_send(Entry::Row(Box::new(r))) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    self.dropped += 1
                }
            }
        }
    }

    /// An event between samples (see [`crate::record`]). Never blocks and never
    /// drops it: one the queue has no room for waits for the next push.
    pub fn event(&mut self, e: Event) {
        self.pending.push(e);
        self.flush_events();
    }

    fn flush_events(&mut self) {
        let Some(tx) = &self.tx else { return };
        while !self.pending.is_empty() {
            let e = self.pending.remove(0);
            match tx.try_send(Entry::Event(e)) {
                Ok(()) => {}
                Err(TrySendError::Full(Entry::Event(e))) => {
                    self.pending.insert(0, e);
                    return;
                }
                Err(_) => return,
            }
        }
    }

    /// Rows dropped so far: by the loop (queue full) and by the file (write failed).
    pub fn dropped(&self) -> u64 {
        self.dropped + self.lost.load(Ordering::Relaxed)
    }

    /// Flushes and closes the file (and the sidecar, with its `[end]`). A write
    /// failure is in the report, not an error: the run's summary is still due.
    pub fn finish(mut self) -> RecordReport {
        // The last events wait for no row: blocking here is off the loop.
        if let Some(tx) = &self.tx {
            for e in self.pending.drain(..) {
                let _ = tx.send(Entry::Event(e));
            }
        }
        drop(self.tx.take());
        let written = match self.thread.take().map(JoinHandle::join) {
            Some(Ok(w)) => w,
            Some(Err(_)) => Written {
                rows: 0,
                error: Some("the recorder thread panicked".to_owned()),
                meta: None,
            },
            None => Written {
                rows: 0,
                error: None,
                meta: None,
            },
        };
        let dropped = self.dropped();
        let mut error = written.error;
        if let Some(mut m) = written.meta {
            m.append(record::end_text(&End {
                rows: written.rows,
                rows_dropped: dropped,
                error: error.clone(),
            }));
            if m.error.is_none()
                && let Err(e) = m.out.sync()
            {
                m.error = Some(format!("{}: {e}", m.path));
            }
            error = error.or(m.error);
        }
        RecordReport {
            written: written.rows,
            dropped,
            error,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aero_bridge::rig::proto::Status;

    /// Sample `i`'s input and a command answering it.
    fn io(i: u32) -> (SensorSample, VoltageCommand) {
        let s = SensorSample {
            seq: i,
            timestamp_us: i * 1000,
            pitch_counts: -(i as i32),
            yaw_counts: 3 * i as i32,
            gyro: None,
            status: Status::empty(),
        };
        (s, VoltageCommand::from_volts(i + 1, i, 1.5, -0.25, true))
    }

    #[test]
    fn writes_header_and_rows() {
        let path = std::env::temp_dir().join(format!("aero-rec-{}.csv", std::process::id()));
        let mut rec = Recorder::create(&path, None).unwrap();
        for i in 0..10 {
            rec.push(Record {
                received_ns: 1_000_000 + u64::from(i) * 1_000_000,
                extras: SampleExtras {
                    motor_current_a: (i >= 5 && i != 7).then_some([0.125 * f64::from(i), -0.75]),
                    board: (i == 7).then_some(aero_bridge::rig::link::BoardReadings {
                        motor_current_a: [0.5, -0.25],
                        axis_rate_rad_s: [1.5, 2.5],
                        gyro_rad_s: [0.125, 0.0, -3.0],
                    }),
                },
                ..row(i)
            });
        }
        assert_eq!(
            rec.finish(),
            RecordReport {
                written: 10,
                dropped: 0,
                error: None
            }
        );
        let mut reader = csv::Reader::from_path(&path).unwrap();
        let header = reader.headers().unwrap().clone();
        let col = |name: &str| header.iter().position(|h| h == name).unwrap();
        assert_eq!(header.len(), 43);
        assert_eq!(
            (col("t"), col("psi"), col("turnaround_us"), col("id_state")),
            (0, 2, 14, 27)
        );
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 10);
        assert_eq!(&rows[3][col("seq")], "3");
        assert!(
            !header.iter().any(|h| h == "theta_dot"),
            "a rate is not measured"
        );
        assert_eq!(rows[3][col("compute_us")].parse::<f64>().unwrap(), 1.5);
        assert_eq!(&rows[3][col("id_state")], "learning");
        assert_eq!(rows[3][col("received_us")].parse::<f64>().unwrap(), 4000.0);
        // Currents: empty where the link carries none, amperes where it does (the
        // panel's, or a board's).
        assert_eq!(&rows[3][col("pitch_current_a")], "");
        assert_eq!(&rows[3][col("yaw_current_a")], "");
        assert_eq!(&rows[6][col("pitch_current_a")], "0.75");
        assert_eq!(&rows[6][col("yaw_current_a")], "-0.75");
        // A board's readings: empty but for the row that has them.
        assert_eq!(&rows[6][col("pitch_rate_tach")], "");
        let board = [
            "pitch_current_a",
            "yaw_current_a",
            "pitch_rate_tach",
            "yaw_rate_tach",
        ];
        let got: Vec<&str> = board.iter().map(|c| &rows[7][col(c)]).collect();
        assert_eq!(got, ["0.5", "-0.25", "1.5", "2.5"]);
        assert_eq!(&rows[7][col("gyro_z")], "-3.0");
        // What replay reads back.
        let back: Vec<crate::record::RowIn> = csv::Reader::from_path(&path)
            .unwrap()
            .deserialize()
            .map(Result::unwrap)
            .collect();
        assert_eq!(back[4].sensor_sample(), io(4).0);
        let cmd = io(4).1;
        assert_eq!(
            (
                back[4].cmd_seq,
                back[4].cmd_pitch_mv,
                back[4].cmd_yaw_mv,
                back[4].cmd_enable
            ),
            (cmd.seq, 1500, -250, 1)
        );
        assert_eq!(back[4].sample, 5);
        std::fs::remove_file(path).ok();
    }

    fn row(i: u32) -> Record {
        let (sample, command) = io(i);
        Record {
            row: LoopRow {
                t: f64::from(i) * 1e-3,
                seq: i,
                ..LoopRow::default()
            },
            index: u64::from(i) + 1,
            sample,
            command,
            compute_ns: 1500,
            turnaround_ns: 2500,
            received_ns: u64::from(i) * 1_000_000,
            extras: SampleExtras::default(),
        }
    }

    /// A disk with room for `room` bytes, that takes what fits of a write and
    /// then fails, as a full disk does.
    struct Full {
        data: Vec<u8>,
        room: usize,
        synced: usize,
    }

    impl Full {
        fn new(room: usize) -> Self {
            Self {
                data: Vec::new(),
                room,
                synced: 0,
            }
        }
    }

    impl Sink for &mut Full {
        fn write_some(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.room - self.data.len());
            if n == 0 {
                return Err(std::io::Error::other("No space left on device"));
            }
            self.data.extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn sync(&mut self) -> std::io::Result<()> {
            self.synced = self.data.len();
            Ok(())
        }
        fn cut_to(&mut self, len: u64) -> std::io::Result<()> {
            assert!(len as usize <= self.data.len());
            self.data.truncate(len as usize);
            Ok(())
        }
    }

    #[test]
    fn events_reach_the_sidecar_in_order_with_the_end_and_none_is_dropped() {
        let dir = std::env::temp_dir().join(format!("aero-rec-ev-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("r.csv");
        let cfg = crate::daemon::config::DaemonConfig::default();
        let opening =
            record::opening_text(&record::Header::new(None, None), record::MadeBy::Run, &cfg)
                .unwrap();
        let mut rec = Recorder::create(&path, Some(&opening)).unwrap();
        // More events than the queue holds, between rows: none may be lost.
        let n = QUEUE as u64 + 500;
        for i in 0..n {
            rec.event(Event {
                after_sample: i / 2,
                what: record::What::Param {
                    name: "CTL_K1".into(),
                    value: i as f64,
                },
            });
            if i % 2 == 1 {
                rec.push(row((i / 2) as u32));
            }
        }
        let report = rec.finish();
        let meta = crate::replay::Meta::load(&record::meta_path(&path)).unwrap();
        assert_eq!(meta.event.len() as u64, n);
        assert!(meta.event.iter().enumerate().all(|(i, e)| e.what
            == record::What::Param {
                name: "CTL_K1".into(),
                value: i as f64
            }));
        let end = meta.end.expect("[end] at a clean finish");
        assert_eq!(
            (end.rows, end.rows_dropped),
            (report.written, report.dropped)
        );
        assert_eq!(end.rows + end.rows_dropped, n / 2);
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_full_disk_leaves_whole_lines_and_counts_what_it_cost() {
        let mut disk = Full::new(200_000);
        let lost = Arc::new(AtomicU64::new(0));
        let mut lines = Lines::new(&mut disk, "x.csv", lost.clone()).unwrap();
        let n = 5000;
        for i in 0..n {
            lines.push(&row(i));
        }
        let (written, error) = lines.finish();
        assert!(error.is_some_and(|e| e.contains("No space")));
        assert!(written > 0 && written < u64::from(n), "{written}");
        assert_eq!(written + lost.load(Ordering::Relaxed), u64::from(n));
        let text = String::from_utf8(disk.data).unwrap();
        assert!(
            text.ends_with('\n'),
            "cut mid-line: …{}",
            &text[text.len() - 40..]
        );
        let mut reader = csv::Reader::from_reader(text.as_bytes());
        assert_eq!(reader.records().count() as u64, written);
    }

    #[test]
    fn a_disk_that_fills_keeps_the_header_and_every_row_before_the_failure() {
        let header = header_line();
        let one = {
            let mut d = Full::new(usize::MAX / 2);
            let mut l = Lines::new(&mut d, "x.csv", Arc::default()).unwrap();
            l.push(&row(0));
            l.finish();
            d.data.len() - header.len()
        };
        // Room for the header and 2.5 rows, less than one chunk: the first
        // write out fails part-way.
        for room in [header.len() + one * 5 / 2, header.len() + 1, header.len()] {
            let mut disk = Full::new(room);
            let lost = Arc::new(AtomicU64::new(0));
            let mut lines = Lines::new(&mut disk, "x.csv", lost.clone()).unwrap();
            assert_eq!(disk_synced(&lines), header.len(), "header synced first");
            for i in 0..100 {
                lines.push(&row(i));
            }
            let (written, error) = lines.finish();
            assert!(error.is_some(), "room {room}");
            let want = ((room - header.len()) / one) as u64;
            assert_eq!(written, want, "room {room}: every whole row that fit");
            assert_eq!(lost.load(Ordering::Relaxed), 100 - want);
            assert!(disk.data.starts_with(&header), "the header is kept");
            let back: Vec<crate::record::RowIn> = csv::Reader::from_reader(disk.data.as_slice())
                .deserialize()
                .map(Result::unwrap)
                .collect();
            assert_eq!(back.len() as u64, want);
            assert!(
                back.iter()
                    .enumerate()
                    .all(|(i, r)| r.sample == i as u64 + 1)
            );
        }
        // No room for the header: the record is refused before it takes a row.
        let mut disk = Full::new(header.len() - 1);
        let err = Lines::new(&mut disk, "x.csv", Arc::default()).err();
        assert!(err.is_some_and(|e| e.to_string().contains("No space")));
    }

    fn disk_synced(lines: &Lines<&mut Full>) -> usize {
        lines.out.out.synced
    }

    #[test]
    fn a_device_or_fifo_is_refused_as_a_record_and_nothing_is_written_beside_it() {
        let err = Recorder::create(Path::new("/dev/full"), Some("x = 1\n")).err();
        let err = err.expect("/dev/full taken as a record").to_string();
        assert!(err.contains("not a regular file"), "{err}");
        assert!(!Path::new("/dev/full.meta.toml").exists());
    }
}
