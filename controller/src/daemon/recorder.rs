//! `--record FILE.csv`: the per-sample log, written by its own thread so the
//! loop only ever does a non-blocking hand-off (and counts what it had to drop).

use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use crate::pipeline::core::LoopRow;
use crate::scenario::SignalColumns;

/// Rows buffered between the loop and the writer: 4 s at 1 kHz.
const QUEUE: usize = 4096;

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

pub struct Recorder {
    tx: Option<SyncSender<Record>>,
    thread: Option<JoinHandle<csv::Result<u64>>>,
    dropped: u64,
}

impl Recorder {
    /// Creates the file (an error names it) and starts the writer.
    pub fn create(path: &Path) -> std::io::Result<Recorder> {
        let file = File::create(path)?;
        let (tx, rx) = sync_channel::<Record>(QUEUE);
        let thread = std::thread::Builder::new()
            .name("aero-recorder".into())
            .spawn(move || {
                let mut w = csv::Writer::from_writer(BufWriter::with_capacity(1 << 16, file));
                let mut n = 0u64;
                for r in rx {
                    w.serialize(csv_line(&r))?;
                    n += 1;
                }
                w.flush()?;
                Ok(n)
            })?;
        Ok(Recorder {
            tx: Some(tx),
            thread: Some(thread),
            dropped: 0,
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

    pub fn dropped(&self) -> u64 {
        self.dropped
    }

    /// Flushes and closes the file; returns the rows written.
    pub fn finish(mut self) -> std::io::Result<u64> {
        drop(self.tx.take());
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r.map_err(std::io::Error::other),
            Some(Err(_)) => Err(std::io::Error::other("recorder thread panicked")),
            None => Ok(0),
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
        assert_eq!(rec.finish().unwrap(), 10);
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
}
