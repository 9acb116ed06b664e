//! `--record FILE.mcap`: the MCAP record ([`crate::daemon::mcap_record`]) written by its own
//! thread, with the CSV recorder's hand-off: the loop never blocks, a row that
//! finds the queue full is dropped and counted, an event is never dropped (one
//! the queue has no room for waits for the next row), and a snapshot that finds
//! it full is skipped.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use super::recorder::{Record, RecordReport};
use crate::daemon::live::Snapshot;
use crate::daemon::mcap_record::McapWriter;
use crate::record::{self, End, Event};

/// Entries buffered between the loop and the writer: 4 s of rows at 1 kHz.
const QUEUE: usize = 4096;

enum Entry {
    Row(Box<Record>),
    Live(Box<Snapshot>),
    Event(Event),
}

pub struct McapRecorder {
    tx: Option<SyncSender<Entry>>,
    thread: Option<JoinHandle<(u64, Option<String>)>>,
    /// Rows the loop dropped (queue full) and the file did not take.
    dropped: Arc<AtomicU64>,
    lost: Arc<AtomicU64>,
    pending: Vec<Event>,
}

impl McapRecorder {
    /// Creates the file (an error names it), writes its start (`opening`: the
    /// sidecar's first text) and starts the writer.
    pub fn create(path: &Path, opening: &str) -> std::io::Result<McapRecorder> {
        if path.exists() {
            tracing::warn!("record: replacing the earlier {}", path.display());
        }
        let file = File::create(path)?;
        let name = path.display().to_string();
        let (tx, rx) = sync_channel::<Entry>(QUEUE);
        let dropped = Arc::new(AtomicU64::new(0));
        let lost = Arc::new(AtomicU64::new(0));
        let (loop_dropped, file_lost) = (dropped.clone(), lost.clone());
        let opening = opening.to_owned();
        let (ready_tx, ready_rx) = std::sync::mpsc::channel::<Result<(), String>>();
        let thread = std::thread::Builder::new()
            .name("aero-recorder".into())
            .spawn(move || {
                let mut w = match McapWriter::new(file, &name, &opening) {
                    Ok(w) => {
                        let _ = ready_tx.send(Ok(()));
                        w
                    }
                    Err(e) => {
                        let _ = ready_tx.send(Err(e.clone()));
                        return (0, Some(e));
                    }
                };
                for e in rx {
                    match e {
                        Entry::Row(r) => w.push(&r),
                        Entry::Live(s) => w.live(&s),
                        Entry::Event(e) => w.sidecar(&record::event_text(&e).unwrap_or_default()),
                    }
                    file_lost.store(w.lost, Ordering::Relaxed);
                }
                w.finish(|rows, lost| {
                    record::end_text(&End {
                        rows,
                        rows_dropped: lost + loop_dropped.load(Ordering::Relaxed),
                        error: None,
                    })
                    .unwrap_or_default()
                })
            })?;
        // The file's start is written before the run begins, so that a disk that
        // cannot take it is an error now.
        match ready_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(std::io::Error::other(format!("{}: {e}", path.display()))),
            Err(_) => return Err(std::io::Error::other("the recorder thread did not start")),
        }
        Ok(McapRecorder {
            tx: Some(tx),
            thread: Some(thread),
            dropped,
            lost,
            pending: Vec::new(),
        })
    }

    /// Never blocks: a full queue drops the row and counts it.
    pub fn push(&mut self, r: Record) {
        self.flush_events();
        if let Some(tx) = &self.tx
            && tx.try_send(Entry::Row(Box::new(r))).is_err()
        {
            self.dropped.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Never blocks: a full queue skips the snapshot (the rows keep every sample).
    pub fn live(&mut self, s: &Snapshot) {
        if let Some(tx) = &self.tx {
            let _ = tx.try_send(Entry::Live(Box::new(*s)));
        }
    }

    /// Never blocks and never drops it: one the queue has no room for waits for
    /// the next push.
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

    /// Rows dropped so far: by the loop (queue full) and by the file.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed) + self.lost.load(Ordering::Relaxed)
    }

    /// The last events, `[end]` and the footer; a write failure is in the report.
    pub fn finish(mut self) -> RecordReport {
        if let Some(tx) = &self.tx {
            for e in self.pending.drain(..) {
                let _ = tx.send(Entry::Event(e));
            }
        }
        drop(self.tx.take());
        let (written, error) = match self.thread.take().map(JoinHandle::join) {
            Some(Ok(w)) => w,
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
