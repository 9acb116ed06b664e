//! A record as one MCAP file (`aero run --record FILE.mcap`), and how `aero replay`
//! reads it back.
//!
//! What is in it:
//! - the live topics of [`crate::daemon::live`] with their schemas, one message per
//!   snapshot (what `--foxglove` serves);
//! - `/aero/record` ([`RECORD`]): every sample, the CSV record's line as JSON
//!   (the same columns, the same schema: [`crate::record`]'s structs);
//! - metadata `aero.sidecar`: the sidecar's text (`toml`), in pieces as the CSV's
//!   sidecar is appended to — its opening, each `[[event]]` where it happened among
//!   the rows, `[end]` at a clean finish. Their texts joined are the sidecar.
//!
//! Messages are not chunked: each is a whole record in the file as soon as its
//! batch is written, so a file a `kill -9` left without a footer is read up to its
//! last whole message. Bytes reach the file in batches that end on a record; a
//! batch the disk did not take whole is cut back off (as the CSV's lines are), and
//! nothing more is written after a failure: the file then reads as a cut one.

use std::cell::RefCell;
use std::collections::{BTreeMap, HashMap};
use std::io::{Read, Write};
use std::path::Path;
use std::rc::Rc;

use mcap::records::{MessageHeader, Metadata, Record as McapRecord};
use mcap::sans_io::linear_reader::{LinearReadEvent, LinearReader, LinearReaderOptions};
use mcap::write::NoSeek;
use schemars::JsonSchema;
use serde::Serialize;

use crate::daemon::live::{self, Snapshot, Topic};
use crate::daemon::recorder::{LoopColumns, Record, Sink};
use crate::record::{ReplayColumns, RowIn, SignalColumns};

/// Every sample's line.
pub const RECORD: Topic = Topic {
    name: "/aero/record",
    schema_name: "aero.Record",
};

/// The metadata records that hold the sidecar's text, under the key [`SIDECAR_KEY`].
pub const SIDECAR: &str = "aero.sidecar";
pub const SIDECAR_KEY: &str = "toml";

/// Whether `path` names an MCAP record (by its extension, as `--record` chooses).
pub fn is_mcap(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("mcap"))
}

/// A line of `/aero/record`: the CSV's line, every column under its name.
#[derive(Serialize, JsonSchema)]
struct RecordLine {
    #[serde(flatten)]
    signals: SignalColumns,
    #[serde(flatten)]
    timing: LoopColumns,
    #[serde(flatten)]
    replay: ReplayColumns,
}

/// Formatted bytes are handed to the file in batches of about this many.
const BATCH: usize = 1 << 16;

/// What the MCAP writer writes into: held in memory until [`Held::commit`], at a
/// record's end, hands it to the file whole or not at all.
struct HeldFile<S: Sink> {
    out: S,
    buf: Vec<u8>,
    /// Bytes the file holds, all whole records.
    good: u64,
    /// The first failure: nothing is written after it.
    failed: Option<String>,
}

struct Held<S: Sink>(Rc<RefCell<HeldFile<S>>>);

impl<S: Sink> Clone for Held<S> {
    fn clone(&self) -> Self {
        Held(self.0.clone())
    }
}

impl<S: Sink> Write for Held<S> {
    fn write(&mut self, b: &[u8]) -> std::io::Result<usize> {
        let mut h = self.0.borrow_mut();
        if h.failed.is_none() {
            h.buf.extend_from_slice(b);
        }
        Ok(b.len())
    }
    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl<S: Sink> Held<S> {
    /// Writes what is held. `Err` with the failure (the file cut back to its
    /// last whole record), also when an earlier one stopped the writing.
    fn commit(&self) -> Result<(), String> {
        let mut h = self.0.borrow_mut();
        if let Some(e) = &h.failed {
            return Err(e.clone());
        }
        let HeldFile { out, buf, good, .. } = &mut *h;
        if buf.is_empty() {
            return Ok(());
        }
        match write_whole(out, buf) {
            Ok(()) => {
                *good += buf.len() as u64;
                buf.clear();
                Ok(())
            }
            Err(e) => {
                let what = match out.cut_to(*good) {
                    Ok(()) => e.to_string(),
                    Err(c) => format!("{e} (and cutting back the partial record: {c})"),
                };
                buf.clear();
                h.failed = Some(what.clone());
                Err(what)
            }
        }
    }

    fn held(&self) -> usize {
        self.0.borrow().buf.len()
    }
}

/// All of `buf` into `out`, however many writes that takes.
fn write_whole<S: Sink>(out: &mut S, mut buf: &[u8]) -> std::io::Result<()> {
    while !buf.is_empty() {
        match out.write_some(buf)? {
            0 => return Err(std::io::ErrorKind::WriteZero.into()),
            n => buf = &buf[n..],
        }
    }
    Ok(())
}

/// The channel ids of [`live::TOPICS`] then [`RECORD`].
struct Channels {
    live: [u16; 4],
    record: u16,
}

/// Writes one MCAP record: what the recorder's thread does with rows, snapshots
/// and events.
pub(crate) struct McapWriter<S: Sink> {
    writer: Option<mcap::Writer<NoSeek<Held<S>>>>,
    held: Held<S>,
    channels: Channels,
    /// Unix time (ns) of device time 0: messages' log time is device time on it.
    epoch_ns: u64,
    seq: u32,
    /// Rows held, not yet in the file.
    rows_held: u64,
    pub(crate) written: u64,
    /// Rows the file did not take (or that came after a failure).
    pub(crate) lost: u64,
    error: Option<String>,
    path: String,
}

fn mcap_error(e: mcap::McapError) -> String {
    e.to_string()
}

impl<S: Sink> McapWriter<S> {
    /// Starts the file: header, schemas, channels and the sidecar's `opening`.
    pub(crate) fn new(out: S, path: &str, opening: &str) -> Result<Self, String> {
        let held = Held(Rc::new(RefCell::new(HeldFile {
            out,
            buf: Vec::with_capacity(BATCH + 8192),
            good: 0,
            failed: None,
        })));
        let options = mcap::WriteOptions::new()
            .use_chunks(false)
            .disable_seeking(true)
            .compression(None)
            .profile("")
            .library(format!("aero {}", env!("CARGO_PKG_VERSION")));
        let mut writer = options
            .create(NoSeek::new(held.clone()))
            .map_err(mcap_error)?;
        let mut channel = |topic: &Topic, schema: &[u8]| -> Result<u16, String> {
            let id = writer
                .add_schema(topic.schema_name, "jsonschema", schema)
                .map_err(mcap_error)?;
            writer
                .add_channel(id, topic.name, "json", &BTreeMap::new())
                .map_err(mcap_error)
        };
        let mut live = [0u16; 4];
        for (i, (topic, schema)) in live::TOPICS.iter().zip(live::schemas()).enumerate() {
            live[i] = channel(topic, &schema)?;
        }
        let record = channel(&RECORD, &live::schema_of::<RecordLine>())?;
        let epoch_ns = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos() as u64);
        let mut w = Self {
            writer: Some(writer),
            held,
            channels: Channels { live, record },
            epoch_ns,
            seq: 0,
            rows_held: 0,
            written: 0,
            lost: 0,
            error: None,
            path: path.to_owned(),
        };
        w.metadata(opening);
        w.commit();
        match w.error.take() {
            Some(e) => Err(e),
            None => Ok(w),
        }
    }

    fn fail(&mut self, what: String) {
        if self.error.is_none() {
            tracing::error!(
                "record {}: {what}; rows are dropped from here (counted in the summary); \
                 the file reads up to its last whole message",
                self.path
            );
            self.error = Some(what);
        }
    }

    fn failed(&self) -> bool {
        self.error.is_some()
    }

    fn commit(&mut self) {
        let rows = std::mem::take(&mut self.rows_held);
        match self.held.commit() {
            Ok(()) => self.written += rows,
            Err(e) => {
                self.lost += rows;
                self.fail(e);
            }
        }
    }

    fn message(&mut self, channel: u16, t: f64, data: &[u8]) -> Result<(), String> {
        let time = self.epoch_ns + (t.max(0.0) * 1e9) as u64;
        self.seq = self.seq.wrapping_add(1);
        let Some(w) = self.writer.as_mut() else {
            return Err("the MCAP writer is closed".into());
        };
        w.write_to_known_channel(
            &MessageHeader {
                channel_id: channel,
                sequence: self.seq,
                log_time: time,
                publish_time: time,
            },
            data,
        )
        .map_err(mcap_error)
    }

    fn metadata(&mut self, text: &str) {
        let Some(w) = self.writer.as_mut() else {
            return;
        };
        let m = Metadata {
            name: SIDECAR.to_owned(),
            metadata: BTreeMap::from([(SIDECAR_KEY.to_owned(), text.to_owned())]),
        };
        if let Err(e) = w.write_metadata(&m) {
            self.fail(mcap_error(e));
        }
    }

    /// One sample's line on `/aero/record`.
    pub(crate) fn push(&mut self, r: &Record) {
        if self.failed() {
            self.lost += 1;
            return;
        }
        let (signals, timing, replay) = crate::daemon::recorder::csv_line(r);
        let line = RecordLine {
            signals,
            timing,
            replay,
        };
        let sent = serde_json::to_vec(&line)
            .map_err(|e| e.to_string())
            .and_then(|data| self.message(self.channels.record, r.row.t, &data));
        match sent {
            Ok(()) => self.rows_held += 1,
            Err(e) => {
                self.lost += 1;
                return self.fail(e);
            }
        }
        if self.held.held() >= BATCH {
            self.commit();
        }
    }

    /// A snapshot's live topics.
    pub(crate) fn live(&mut self, s: &Snapshot) {
        if self.failed() {
            return;
        }
        for (i, data) in live::messages(s, 0).iter().enumerate() {
            if let Err(e) = self.message(self.channels.live[i], s.row.t, data) {
                return self.fail(e);
            }
        }
    }

    /// A piece of the sidecar (an `[[event]]`), in the file at once, after the
    /// rows before it.
    pub(crate) fn sidecar(&mut self, text: &str) {
        if self.failed() {
            return;
        }
        self.metadata(text);
        self.commit();
    }

    /// The last rows, `end` (the sidecar's `[end]` text) and the footer, unless a
    /// write failed (the file then ends at its last whole message). Rows written,
    /// and the first failure.
    pub(crate) fn finish(mut self, end: impl FnOnce(u64, u64) -> String) -> (u64, Option<String>) {
        self.commit();
        if !self.failed() {
            let text = end(self.written, self.lost);
            self.metadata(&text);
            if let Some(mut w) = self.writer.take()
                && let Err(e) = w.finish()
            {
                self.fail(mcap_error(e));
            }
            self.commit();
        }
        // A writer not finished writes its footer on drop: into a failed file,
        // where nothing more is written.
        drop(self.writer.take());
        (self.written, self.error)
    }
}

/// An MCAP record read back: the sidecar's text, whether the file was cut, and
/// its rows in order (read as the file is, never held whole).
pub struct McapRows {
    reader: LinearReader,
    file: std::fs::File,
    record_channel: Option<u16>,
    path: String,
    /// Rows read so far.
    pub rows: u64,
    /// The file ended mid-record or without its footer (a `kill -9`).
    pub cut: bool,
}

/// What [`open`] found beside the rows.
pub struct Opened {
    /// The sidecar's text, its pieces joined in order.
    pub sidecar: String,
    /// No footer, or a record cut off at the end.
    pub cut: bool,
    pub rows: McapRows,
}

/// A whole record is at most this long (a row is under 2 KiB; the sidecar's
/// opening a few).
const RECORD_LIMIT: usize = 64 << 20;

fn reader() -> LinearReader {
    LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_end_magic(true)
            .with_record_length_limit(RECORD_LIMIT),
    )
}

enum Step {
    Record(u8, Vec<u8>),
    End { cut: bool },
}

/// The next record of `reader` fed from `file`, or the end: the end of a whole
/// file, or of the last whole record of a cut one.
fn next_record(
    reader: &mut LinearReader,
    file: &mut std::fs::File,
    saw_footer: &mut bool,
) -> Result<Step, String> {
    loop {
        match reader.next_event() {
            None => return Ok(Step::End { cut: !*saw_footer }),
            Some(Err(mcap::McapError::UnexpectedEof)) => return Ok(Step::End { cut: true }),
            Some(Err(e)) => return Err(e.to_string()),
            Some(Ok(LinearReadEvent::ReadRequest(n))) => {
                let buf = reader.insert(n);
                let got = file.read(buf).map_err(|e| e.to_string())?;
                reader.notify_read(got);
            }
            Some(Ok(LinearReadEvent::Record { opcode, data })) => {
                if opcode == mcap::records::op::FOOTER {
                    *saw_footer = true;
                }
                return Ok(Step::Record(opcode, data.to_vec()));
            }
        }
    }
}

/// Opens an MCAP record: a first pass gathers the sidecar; the rows are read on
/// a second, as they are replayed.
pub fn open(path: &Path) -> Result<Opened, String> {
    let name = path.display().to_string();
    let open = || std::fs::File::open(path).map_err(|e| format!("{name}: {e}"));
    let mut file = open()?;
    let mut r = reader();
    let mut sidecar = String::new();
    let mut saw_footer = false;
    let mut record_channel = None;
    let cut = loop {
        match next_record(&mut r, &mut file, &mut saw_footer).map_err(|e| format!("{name}: {e}"))? {
            Step::End { cut } => break cut,
            Step::Record(opcode, data) => match mcap::parse_record(opcode, &data) {
                Ok(McapRecord::Metadata(m)) if m.name == SIDECAR => {
                    if let Some(t) = m.metadata.get(SIDECAR_KEY) {
                        sidecar.push_str(t);
                    }
                }
                Ok(McapRecord::Channel(c)) if c.topic == RECORD.name => {
                    record_channel = Some(c.id);
                }
                Ok(_) => {}
                Err(e) => return Err(format!("{name}: {e}")),
            },
        }
    };
    if sidecar.is_empty() {
        return Err(format!(
            "{name}: no {SIDECAR} metadata: only an MCAP file written by `aero run --record \
             FILE.mcap` can be replayed"
        ));
    }
    Ok(Opened {
        sidecar,
        cut,
        rows: McapRows {
            reader: reader(),
            file: open()?,
            record_channel,
            path: name,
            rows: 0,
            cut,
        },
    })
}

/// A cell of the CSV row a JSON value stands for: the number's own shortest
/// text (it reads back to the same bits), `NaN` for JSON's null.
fn cell(v: &serde_json::Value) -> String {
    match v {
        serde_json::Value::Null => "NaN".to_owned(),
        serde_json::Value::String(s) => s.clone(),
        other => other.to_string(),
    }
}

/// A `/aero/record` message as the row replay reads: through the same
/// deserialization as a CSV line.
fn row_in(data: &[u8]) -> Result<RowIn, String> {
    let map: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(data).map_err(|e| e.to_string())?;
    let mut headers = csv::StringRecord::new();
    let mut cells = csv::StringRecord::new();
    for (k, v) in &map {
        headers.push_field(k);
        cells.push_field(&cell(v));
    }
    cells.deserialize(Some(&headers)).map_err(|e| e.to_string())
}

impl Iterator for McapRows {
    type Item = Result<RowIn, String>;
    fn next(&mut self) -> Option<Self::Item> {
        let mut saw_footer = false;
        loop {
            let step = match next_record(&mut self.reader, &mut self.file, &mut saw_footer) {
                Ok(s) => s,
                Err(e) => return Some(Err(format!("{}: {e}", self.path))),
            };
            let Step::Record(opcode, data) = step else {
                return None;
            };
            if opcode != mcap::records::op::MESSAGE {
                continue;
            }
            match mcap::parse_record(opcode, &data) {
                Ok(McapRecord::Message { header, data })
                    if Some(header.channel_id) == self.record_channel =>
                {
                    self.rows += 1;
                    return Some(row_in(&data).map_err(|e| {
                        format!(
                            "{} message {} of {}: {e}",
                            self.path, self.rows, RECORD.name
                        )
                    }));
                }
                Ok(_) => {}
                Err(e) => return Some(Err(format!("{}: {e}", self.path))),
            }
        }
    }
}

/// The topics of an MCAP file and their schemas' names (for tests and checks).
pub fn topics(path: &Path) -> Result<HashMap<String, String>, String> {
    let name = path.display().to_string();
    let mut file = std::fs::File::open(path).map_err(|e| format!("{name}: {e}"))?;
    let mut r = reader();
    let mut saw_footer = false;
    let mut schemas = HashMap::new();
    let mut topics = HashMap::new();
    while let Step::Record(opcode, data) =
        next_record(&mut r, &mut file, &mut saw_footer).map_err(|e| format!("{name}: {e}"))?
    {
        match mcap::parse_record(opcode, &data) {
            Ok(McapRecord::Schema { header, .. }) => {
                schemas.insert(header.id, header.name);
            }
            Ok(McapRecord::Channel(c)) => {
                topics.insert(
                    c.topic,
                    schemas.get(&c.schema_id).cloned().unwrap_or_default(),
                );
            }
            _ => {}
        }
    }
    Ok(topics)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::daemon::recorder::Lines;
    use crate::pipeline::core::LoopRow;
    use aero_bridge::rig::link::SampleExtras;
    use aero_bridge::rig::proto::{SensorSample, Status, VoltageCommand};
    use std::sync::Arc;
    use std::sync::atomic::AtomicU64;

    /// Sample `i` with values whose shortest decimal forms are long.
    fn row(i: u32) -> Record {
        let x = f64::from(i);
        Record {
            row: LoopRow {
                t: x * 1e-3,
                seq: i,
                y: [x / 3.0, -x / 7.0],
                x_hat: [0.1 * x, 1e-300 * x, -x / 11.0, std::f64::consts::PI * x],
                kpp_hat: 0.01144 + x * 1.1e-9,
                kyy_hat: 0.013728 - x / 9.0e9,
                nis: if i == 3 { f64::NAN } else { x.sqrt() },
                trace_p: 1.0 / (x + 1.0),
                ..LoopRow::default()
            },
            index: u64::from(i) + 1,
            sample: SensorSample {
                seq: i,
                timestamp_us: i * 1000,
                pitch_counts: -(i as i32),
                yaw_counts: 3 * i as i32,
                gyro: None,
                status: Status::empty(),
            },
            command: VoltageCommand::from_volts(i + 1, i, 1.5, -0.25, true),
            compute_ns: 1500,
            turnaround_ns: 2500,
            received_ns: u64::from(i) * 1_000_000,
            extras: SampleExtras::default(),
        }
    }

    fn scratch(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("aero-mcap-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    /// What replay compares of a row, as bits.
    fn bits(r: &RowIn) -> Vec<u64> {
        let mut v: Vec<u64> = r.out.values().iter().map(|x| x.to_bits()).collect();
        v.extend([
            r.sample,
            u64::from(r.seq),
            u64::from(r.timestamp_us),
            r.pitch_counts as u64,
            r.yaw_counts as u64,
            u64::from(r.status),
            r.cmd_pitch_mv as u64,
            r.cmd_yaw_mv as u64,
            u64::from(r.cmd_enable),
            u64::from(r.cmd_seq),
        ]);
        v
    }

    #[test]
    fn rows_read_back_from_mcap_are_the_csv_rows_bit_for_bit() {
        let dir = scratch("same");
        let (csv_path, mcap_path) = (dir.join("r.csv"), dir.join("r.mcap"));
        let n = 2000;
        let mut lines = Lines::new(
            std::fs::File::create(&csv_path).unwrap(),
            "r.csv",
            Arc::new(AtomicU64::new(0)),
        )
        .unwrap();
        let mut mcap = McapWriter::new(
            std::fs::File::create(&mcap_path).unwrap(),
            "r.mcap",
            "[record]\n",
        )
        .unwrap();
        for i in 0..n {
            lines.push(&row(i));
            mcap.push(&row(i));
            if i % 5 == 0 {
                mcap.live(&Snapshot {
                    row: row(i).row,
                    ..Snapshot::default()
                });
            }
            if i == 700 {
                mcap.sidecar("\n[[event]]\nafter_sample = 700\nkind = \"disarm\"\n");
            }
        }
        assert_eq!(lines.finish(), (u64::from(n), None));
        assert_eq!(
            mcap.finish(|rows, lost| format!("\n[end]\nrows = {rows}\nrows_dropped = {lost}\n")),
            (u64::from(n), None)
        );

        let from_csv: Vec<RowIn> = csv::Reader::from_path(&csv_path)
            .unwrap()
            .deserialize()
            .map(Result::unwrap)
            .collect();
        let opened = open(&mcap_path).unwrap();
        assert!(!opened.cut);
        assert_eq!(
            opened.sidecar,
            "[record]\n\n[[event]]\nafter_sample = 700\nkind = \"disarm\"\n\n[end]\nrows = 2000\nrows_dropped = 0\n"
        );
        let from_mcap: Vec<RowIn> = opened.rows.map(Result::unwrap).collect();
        assert_eq!(from_mcap.len(), from_csv.len());
        for (a, b) in from_csv.iter().zip(&from_mcap) {
            assert_eq!(bits(a), bits(b), "sample {}", a.sample);
            assert_eq!(
                (&a.out.state, &a.out.id_state),
                (&b.out.state, &b.out.id_state)
            );
        }
        assert!(from_mcap[3].out.nis.is_nan());
        let topics = topics(&mcap_path).unwrap();
        assert_eq!(topics.len(), 5, "{topics:?}");
        assert_eq!(topics[RECORD.name], RECORD.schema_name);
        std::fs::remove_dir_all(&dir).ok();
    }

    /// A disk with room for `room` bytes, that takes what fits of a write and
    /// then fails, as a full disk does.
    struct Full {
        data: Rc<RefCell<Vec<u8>>>,
        room: usize,
    }

    impl Write for Full {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            let mut d = self.data.borrow_mut();
            let n = buf.len().min(self.room - d.len());
            if n == 0 {
                return Err(std::io::Error::other("No space left on device"));
            }
            d.extend_from_slice(&buf[..n]);
            Ok(n)
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    impl Sink for Full {
        fn write_some(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.write(buf)
        }
        fn sync(&mut self) -> std::io::Result<()> {
            Ok(())
        }
        fn cut_to(&mut self, len: u64) -> std::io::Result<()> {
            self.data.borrow_mut().truncate(len as usize);
            Ok(())
        }
    }

    #[test]
    fn a_full_disk_leaves_whole_messages_and_counts_what_it_cost() {
        let data = Rc::new(RefCell::new(Vec::new()));
        let disk = Full {
            data: data.clone(),
            room: 300_000,
        };
        let mut w = McapWriter::new(disk, "x.mcap", "[record]\n").unwrap();
        let n = 5000;
        for i in 0..n {
            w.push(&row(i));
        }
        let lost_before_finish = w.lost;
        let (written, error) = w.finish(|_, _| unreachable!("no [end] after a failure"));
        assert!(error.is_some_and(|e| e.contains("No space")));
        assert!(written > 0 && written < u64::from(n), "{written}");
        assert_eq!(written + lost_before_finish, u64::from(n));
        // What the disk holds reads as a cut record: every row whole, none after.
        let dir = scratch("full");
        let path = dir.join("x.mcap");
        std::fs::write(&path, &*data.borrow()).unwrap();
        let opened = open(&path).unwrap();
        assert!(opened.cut);
        let rows: Vec<RowIn> = opened.rows.map(Result::unwrap).collect();
        assert_eq!(rows.len() as u64, written);
        assert_eq!(
            bits(rows.last().unwrap()),
            bits(&{
                let r = row(written as u32 - 1);
                let mut w = csv::Writer::from_writer(Vec::new());
                w.serialize(crate::daemon::recorder::csv_line(&r)).unwrap();
                csv::Reader::from_reader(&w.into_inner().unwrap()[..])
                    .deserialize::<RowIn>()
                    .next()
                    .unwrap()
                    .unwrap()
            })
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_file_that_is_not_an_aero_record_is_refused_by_name() {
        let dir = scratch("other");
        let path = dir.join("o.mcap");
        std::fs::write(&path, b"not an mcap file at all").unwrap();
        let err = open(&path).err().unwrap();
        assert!(err.contains("o.mcap"), "{err}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
