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

use crate::pipeline::core::LoopRow;
use crate::scenario::SignalColumns;

/// Rows buffered between the loop and the writer: 4 s at 1 kHz.
const QUEUE: usize = 4096;
/// Formatted rows are written to the file in chunks of about this many bytes.
const CHUNK: usize = 1 << 16;

/// One row plus the loop's timing for it.
#[derive(Clone, Copy, Debug)]
pub struct Record {
    pub row: LoopRow,
    pub compute_ns: u64,
    pub turnaround_ns: u64,
    /// When the sample arrived, on the host's monotonic clock since the run began:
    /// against `t` (the device's clock) it shows how late the loop ran.
    pub received_ns: u64,
    /// Motor currents (raw panel units) `[pitch, yaw]`, on links that carry them (SPI).
    pub motor_current_raw: Option<[u16; 2]>,
}

/// The columns of a line after [`SignalColumns`] (`aero sim`'s; θ, ψ measured,
/// their rates not measured and left empty): state and timing.
#[derive(serde::Serialize)]
struct LoopColumns {
    state: String,
    seq: u32,
    status: u8,
    trace_p: f64,
    compute_us: f64,
    turnaround_us: f64,
    id_state: &'static str,
    received_us: f64,
    /// Empty on our protocol, which carries no currents.
    pitch_current_raw: Option<u16>,
    yaw_current_raw: Option<u16>,
}

/// A line of the file.
fn csv_line(r: &Record) -> (SignalColumns, LoopColumns) {
    let row = &r.row;
    let rest = LoopColumns {
        state: row.state.map_or("-".to_string(), |s| s.to_string()),
        seq: row.seq,
        status: row.status_bits,
        trace_p: row.trace_p,
        compute_us: r.compute_ns as f64 / 1000.0,
        turnaround_us: r.turnaround_ns as f64 / 1000.0,
        id_state: row.id_state.name(),
        received_us: r.received_ns as f64 / 1000.0,
        pitch_current_raw: r.motor_current_raw.map(|c| c[0]),
        yaw_current_raw: r.motor_current_raw.map(|c| c[1]),
    };
    (SignalColumns::measured(row), rest)
}

/// A file that can be cut back to a length (a partly written chunk undone).
pub(crate) trait Sink: Write {
    fn cut_to(&mut self, len: u64) -> std::io::Result<()>;
}

impl Sink for File {
    fn cut_to(&mut self, len: u64) -> std::io::Result<()> {
        self.set_len(len)?;
        self.seek(std::io::SeekFrom::Start(len)).map(|_| ())
    }
}

/// Whole lines into a [`Sink`]: what the writer thread does with the rows.
pub(crate) struct Lines<S: Sink> {
    out: S,
    /// Formatted lines not yet in the file.
    buf: Vec<u8>,
    /// The header line is written with the first row.
    header_done: bool,
    /// Rows in `buf`.
    rows: u64,
    /// Bytes the file holds, all whole lines.
    good: u64,
    written: u64,
    lost: Arc<AtomicU64>,
    error: Option<String>,
    path: String,
}

impl<S: Sink> Lines<S> {
    pub(crate) fn new(out: S, path: &str, lost: Arc<AtomicU64>) -> Self {
        Self {
            out,
            buf: Vec::with_capacity(CHUNK + 4096),
            header_done: false,
            rows: 0,
            good: 0,
            written: 0,
            lost,
            error: None,
            path: path.to_owned(),
        }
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
            .has_headers(!self.header_done)
            .from_writer(std::mem::take(&mut self.buf));
        let line = w.serialize(csv_line(r));
        self.buf = match w.into_inner() {
            Ok(b) => b,
            // A Vec never fails to take the bytes: this is not reached.
            Err(_) => Vec::with_capacity(CHUNK + 4096),
        };
        if let Err(e) = line {
            self.lost.fetch_add(1, Ordering::Relaxed);
            return self.fail(e.to_string());
        }
        self.header_done = true;
        self.rows += 1;
        if self.buf.len() >= CHUNK {
            self.write_out();
        }
    }

    /// Hands what is formatted to the file, whole or not at all.
    pub(crate) fn write_out(&mut self) {
        if self.buf.is_empty() {
            return;
        }
        let chunk = std::mem::take(&mut self.buf);
        let rows = std::mem::take(&mut self.rows);
        match self.out.write_all(&chunk).and_then(|()| self.out.flush()) {
            Ok(()) => {
                self.good += chunk.len() as u64;
                self.written += rows;
            }
            Err(e) => {
                self.lost.fetch_add(rows, Ordering::Relaxed);
                // Part of the chunk may be in: cut it off at the last whole line.
                let cut = self.out.cut_to(self.good);
                let what = match cut {
                    Ok(()) => e.to_string(),
                    Err(c) => format!("{e} (and cutting back the partial line: {c})"),
                };
                self.fail(what);
            }
        }
        // Keep the buffer's capacity for the next chunk.
        self.buf = chunk;
        self.buf.clear();
    }

    /// Rows written, and the first failure.
    pub(crate) fn finish(mut self) -> (u64, Option<String>) {
        self.write_out();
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
    tx: Option<SyncSender<Record>>,
    thread: Option<JoinHandle<(u64, Option<String>)>>,
    dropped: u64,
    lost: Arc<AtomicU64>,
}

impl Recorder {
    /// Creates the file (an error names it) and starts the writer.
    pub fn create(path: &Path) -> std::io::Result<Recorder> {
        let file = File::create(path)?;
        let (tx, rx) = sync_channel::<Record>(QUEUE);
        let lost = Arc::new(AtomicU64::new(0));
        let mut lines = Lines::new(file, &path.display().to_string(), lost.clone());
        let thread = std::thread::Builder::new()
            .name("aero-recorder".into())
            .spawn(move || {
                for r in rx {
                    lines.push(&r);
                }
                lines.finish()
            })?;
        Ok(Recorder {
            tx: Some(tx),
            thread: Some(thread),
            dropped: 0,
            lost,
        })
    }

    /// Never blocks: a full queue drops the row and counts it.
    pub fn push(&mut self, r: Record) {
        if let Some(tx) = &self.tx {
            match tx.try_send(r) {
                Ok(()) => {}
                Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => {
                    self.dropped += 1
                }
            }
        }
    }

    /// Rows dropped so far: by the loop (queue full) and by the file (write failed).
    pub fn dropped(&self) -> u64 {
        self.dropped + self.lost.load(Ordering::Relaxed)
    }

    /// Flushes and closes the file. A write failure is in the report, not an
    /// error: the run's summary is still due.
    pub fn finish(mut self) -> RecordReport {
        drop(self.tx.take());
        let (written, error) = match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            Some(Err(_)) => (0, Some("the recorder thread panicked".to_owned())),
            None => (0, None),
        };
        RecordReport {
            written,
            dropped: self.dropped(),
            error,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_header_and_rows() {
        let path = std::env::temp_dir().join(format!("aero-rec-{}.csv", std::process::id()));
        let mut rec = Recorder::create(&path).unwrap();
        for i in 0..10 {
            rec.push(Record {
                row: LoopRow {
                    t: i as f64 * 1e-3,
                    seq: i,
                    ..LoopRow::default()
                },
                compute_ns: 1500,
                turnaround_ns: 2500,
                received_ns: 1_000_000 + u64::from(i) * 1_000_000,
                motor_current_raw: (i >= 5).then_some([100 + i as u16, 7]),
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
        assert_eq!(header.len(), 25);
        assert_eq!(
            (
                col("t"),
                col("theta_dot"),
                col("turnaround_us"),
                col("id_state")
            ),
            (0, 2, 20, 21)
        );
        let rows: Vec<csv::StringRecord> = reader.records().map(Result::unwrap).collect();
        assert_eq!(rows.len(), 10);
        assert_eq!(&rows[3][col("seq")], "3");
        assert_eq!(&rows[3][col("theta_dot")], "", "not measured");
        assert_eq!(rows[3][col("compute_us")].parse::<f64>().unwrap(), 1.5);
        assert_eq!(&rows[3][col("id_state")], "learning");
        assert_eq!(rows[3][col("received_us")].parse::<f64>().unwrap(), 4000.0);
        // Currents: empty where the link carries none, raw counts where it does.
        assert_eq!(&rows[3][col("pitch_current_raw")], "");
        assert_eq!(&rows[3][col("yaw_current_raw")], "");
        assert_eq!(&rows[6][col("pitch_current_raw")], "106");
        assert_eq!(&rows[6][col("yaw_current_raw")], "7");
        std::fs::remove_file(path).ok();
    }

    fn row(i: u32) -> Record {
        Record {
            row: LoopRow {
                t: f64::from(i) * 1e-3,
                seq: i,
                ..LoopRow::default()
            },
            compute_ns: 1500,
            turnaround_ns: 2500,
            received_ns: u64::from(i) * 1_000_000,
            motor_current_raw: None,
        }
    }

    /// A disk with room for `room` bytes, that takes what fits of a write and
    /// then fails, as a full disk does.
    struct Full {
        data: Vec<u8>,
        room: usize,
    }

    impl Write for Full {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let n = buf.len().min(self.room - self.data.len());
            if n == 0 {
                return Err(std::io::Error::other("No space left on device"));
            }
            self.data.extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Sink for &mut Full {
        fn cut_to(&mut self, len: u64) -> std::io::Result<()> {
            self.data.truncate(len as usize);
            Ok(())
        }
    }

    #[test]
    fn a_full_disk_leaves_whole_lines_and_counts_what_it_cost() {
        let mut disk = Full {
            data: Vec::new(),
            room: 200_000,
        };
        let lost = Arc::new(AtomicU64::new(0));
        let mut lines = Lines::new(&mut disk, "x.csv", lost.clone());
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
    fn a_record_on_a_full_device_still_reports() {
        let Ok(mut rec) = Recorder::create(Path::new("/dev/full")) else {
            return; // no /dev/full on this system
        };
        for i in 0..10 {
            rec.push(row(i));
        }
        let r = rec.finish();
        assert_eq!((r.written, r.dropped), (0, 10));
        assert!(r.error.is_some());
    }
}
