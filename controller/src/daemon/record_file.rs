//! `--record FILE`: a CSV record ([`Recorder`]) or an MCAP one
//! ([`McapRecorder`]), chosen by the file's extension.

use std::path::Path;

use super::live::Snapshot;
use super::mcap_recorder::McapRecorder;
use super::recorder::{Record, RecordReport, Recorder};
use crate::record::Event;

/// `--record`'s file, chosen by its extension: CSV rows with a sidecar beside them
/// ([`Recorder`]), or one MCAP file ([`McapRecorder`]).
pub enum RecordFile {
    Csv(Recorder),
    Mcap(McapRecorder),
}

impl RecordFile {
    /// See [`Recorder::create`]; a name ending in `.mcap` makes an MCAP record.
    pub fn create(path: &Path, opening: &str) -> std::io::Result<RecordFile> {
        if super::mcap_record::is_mcap(path) {
            McapRecorder::create(path, opening).map(RecordFile::Mcap)
        } else {
            Recorder::create(path, Some(opening)).map(RecordFile::Csv)
        }
    }

    pub fn push(&mut self, r: Record) {
        match self {
            RecordFile::Csv(c) => c.push(r),
            RecordFile::Mcap(m) => m.push(r),
        }
    }

    /// A snapshot of the live topics (only an MCAP record keeps them).
    pub fn live(&mut self, s: &Snapshot) {
        if let RecordFile::Mcap(m) = self {
            m.live(s);
        }
    }

    pub fn event(&mut self, e: Event) {
        match self {
            RecordFile::Csv(c) => c.event(e),
            RecordFile::Mcap(m) => m.event(e),
        }
    }

    pub fn finish(self) -> RecordReport {
        match self {
            RecordFile::Csv(c) => c.finish(),
            RecordFile::Mcap(m) => m.finish(),
        }
    }
}
