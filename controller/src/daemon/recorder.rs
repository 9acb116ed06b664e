//! `--record FILE.csv`: the per-sample log, written by its own thread so the
//! loop only ever does a non-blocking hand-off (and counts what it had to drop).

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use super::core::LoopRow;

/// Rows buffered between the loop and the writer: 4 s at 1 kHz.
const QUEUE: usize = 4096;

/// The CSV header: `aero sim`'s columns (θ, ψ measured; their rates are not
/// measured and left empty), then state and timing.
pub const HEADER: &str = "t,theta,theta_dot,psi,psi_dot,theta_hat,theta_dot_hat,psi_hat,psi_dot_hat,kpp_hat,kyy_hat,vp,vy,theta_ref,psi_ref,state,seq,status,trace_p,compute_us,turnaround_us,received_us";

/// One row plus the loop's timing for it.
#[derive(Clone, Copy, Debug)]
pub struct Record {
    pub row: LoopRow,
    pub compute_ns: u64,
    pub turnaround_ns: u64,
    /// When the sample arrived, on the host's monotonic clock since the run began:
    /// against `t` (the device's clock) it shows how late the loop ran.
    pub received_ns: u64,
}

pub struct Recorder {
    tx: Option<SyncSender<Record>>,
    thread: Option<JoinHandle<std::io::Result<u64>>>,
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
                let mut w = BufWriter::with_capacity(1 << 16, file);
                writeln!(w, "{HEADER}")?;
                let mut n = 0u64;
                for r in rx {
                    write_row(&mut w, &r)?;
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
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(std::io::Error::other("recorder thread panicked")),
            None => Ok(0),
        }
    }
}

fn write_row(w: &mut impl Write, r: &Record) -> std::io::Result<()> {
    let row = &r.row;
    let [th, thd, ps, psd] = row.x_hat;
    write!(
        w,
        "{},{},,{},,{},{},{},{},{},{},{},{},{},{},",
        row.t,
        row.y[0],
        row.y[1],
        th,
        thd,
        ps,
        psd,
        row.kpp_hat,
        row.kyy_hat,
        row.vp,
        row.vy,
        row.theta_ref,
        row.psi_ref
    )?;
    let state = row.state.map_or("-".to_string(), |s| s.to_string());
    writeln!(
        w,
        "{state},{},{},{},{:.3},{:.3},{:.3}",
        row.seq,
        row.status_bits,
        row.trace_p,
        r.compute_ns as f64 / 1000.0,
        r.turnaround_ns as f64 / 1000.0,
        r.received_ns as f64 / 1000.0
    )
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
            });
        }
        assert_eq!(rec.finish().unwrap(), 10);
        let text = std::fs::read_to_string(&path).unwrap();
        let mut lines = text.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
        assert_eq!(rows.len(), 10);
        assert!(rows.iter().all(|r| r.len() == header.len()));
        assert_eq!(
            rows[3][header.iter().position(|h| *h == "seq").unwrap()],
            "3"
        );
        let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
        assert_eq!(rows[3][col("compute_us")], "1.500");
        assert_eq!(rows[3][col("received_us")], "4000.000");
        std::fs::remove_file(path).ok();
    }
}
