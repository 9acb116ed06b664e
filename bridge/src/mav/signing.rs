//! MAVLink 2 signing that neither a clock nor a crash can break.
//!
//! The key is what QGroundControl and MAVProxy make of a passphrase: SHA-256 of
//! its text. Timestamps are 10 µs ticks since 2015-01-01, as the signing spec says.
//!
//! The vehicle's *now* is the larger of its wall clock (when plausible: not before
//! [`CLOCK_FLOOR`]) and the stamp stored beside the key file plus the time since
//! start — so a host whose clock is unset or behind the stored stamp carries on
//! from the stored stamp. A signed frame is accepted only with a timestamp at most
//! [`FUTURE_WINDOW`] ahead of that now, newer than its stream's last, and above
//! the floor left by an unclean stop. The store (`KEYFILE.timestamp`) holds our
//! stamp, every stream's last stamp and an `open LINK` line while we run; it is
//! written every [`STORE_EVERY`] and at a clean exit (without the `open` line). A
//! store still `open` at start means the last run was killed: every frame must
//! then be newer than the stored stamp + [`STORE_EVERY`] + [`FUTURE_WINDOW`], the
//! most any frame accepted before the kill can have carried. `docs/mavlink.md`
//! ("Signing") gives the numbers and the recovery (`--signing-resync`).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use mavlink::MAVLinkV2MessageRaw;
use mavlink::consts::v2::{IFLAG_SIGNED, SIGNATURE_TIMESTAMP_SIZE, SIGNATURE_VALUE_SIZE};
use sha2::{Digest, Sha256};
use tokio::time::Instant;

use super::MavError;

/// How often the timestamps are stored while running (and the most the floor
/// after an unclean stop adds for it).
pub const STORE_EVERY: Duration = Duration::from_secs(10);
/// How far a signed frame's timestamp may run ahead of the vehicle's now.
pub const FUTURE_WINDOW: Duration = Duration::from_secs(10);
/// A wall clock before this (2025-01-01 UTC) is unset, not a time: a board with
/// no RTC boots in 1970 or at its image's build date.
pub const CLOCK_FLOOR_UNIX_S: u64 = 1_735_689_600;
/// [`CLOCK_FLOOR_UNIX_S`] in signing ticks.
pub const CLOCK_FLOOR: u64 = (CLOCK_FLOOR_UNIX_S - EPOCH_2015_UNIX_S) * TICKS_PER_S;
/// A timestamp past this (2075-01-01 UTC) is not a time either: the 48 bits of a
/// signature wrap in 2104, and a vehicle whose now ran up to the wrap (a clock,
/// or the first frame of a ground station with a wrong one) would sign stamps
/// that go back. No wall clock past it is believed, and no frame stamped past it
/// is accepted or sets the time.
pub const CLOCK_CEILING_UNIX_S: u64 = 3_313_526_400;
/// [`CLOCK_CEILING_UNIX_S`] in signing ticks.
pub const CLOCK_CEILING: u64 = (CLOCK_CEILING_UNIX_S - EPOCH_2015_UNIX_S) * TICKS_PER_S;
/// The most often a sender under the floor is answered with our signed
/// HEARTBEAT (so its stack catches its stamp up, see [`Signer::catch_up_due`]):
/// a flood of replayed frames gets a few answers a second, not one each.
pub const CATCH_UP_EVERY: Duration = Duration::from_millis(250);
/// A new stream's first frame may be this much older than our timestamp (the
/// MAVLink rule: one minute).
const NEW_STREAM_WINDOW: u64 = 60 * TICKS_PER_S;
/// At most this many streams are remembered (a flood of invented sources cannot
/// grow the table; the oldest are forgotten).
const MAX_STREAMS: usize = 256;
const EPOCH_2015_UNIX_S: u64 = 1_420_070_400;
/// Signing timestamps count 10 µs.
pub const TICKS_PER_S: u64 = 100_000;

/// Whether a wall clock reads a time ([`CLOCK_FLOOR`] to [`CLOCK_CEILING`]).
fn plausible(wall: u64) -> bool {
    (CLOCK_FLOOR..=CLOCK_CEILING).contains(&wall)
}

fn ticks(d: Duration) -> u64 {
    (d.as_micros() / 10).min(u128::from(u64::MAX)) as u64
}

/// Why signing does not start on a store it cannot write, and the fix.
fn unwritable(name: &str, e: &std::io::Error) -> String {
    let dir = Path::new(name)
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .map_or_else(|| ".".to_owned(), |d| d.display().to_string());
    format!(
        "cannot write the signing store {name}: {e}. Signing does not start without it: \
         it is what keeps a frame captured before a crash from being taken again after \
         it. Make {dir} writable, or give the store a writable place with \
         `mavlink.signing_store = \"PATH\"` in the config of `aero run` (or keep the key \
         file in a writable directory)"
    )
}

/// The key QGroundControl and MAVProxy derive from a passphrase: SHA-256 of the
/// text, with one trailing newline (as editors leave it) stripped.
pub fn key_from_passphrase(text: &str) -> [u8; 32] {
    let text = text
        .strip_suffix("\r\n")
        .or_else(|| text.strip_suffix('\n'))
        .unwrap_or(text);
    Sha256::digest(text.as_bytes()).into()
}

/// Reads a passphrase file (see [`key_from_passphrase`]).
pub fn load_passphrase(path: &Path) -> Result<[u8; 32], MavError> {
    let text =
        crate::small_file::read_text(path, crate::small_file::KEY_MAX_BYTES).map_err(|e| {
            MavError::BadSigningKey {
                reason: format!("passphrase file {}: {e}", path.display()),
            }
        })?;
    if text.trim().is_empty() {
        return Err(MavError::BadSigningKey {
            reason: format!(
                "passphrase file {}: the passphrase is empty",
                path.display()
            ),
        });
    }
    Ok(key_from_passphrase(&text))
}

/// Where the timestamps for the key in `key_file` are stored.
pub fn store_path(key_file: &Path) -> PathBuf {
    let mut p = key_file.as_os_str().to_owned();
    p.push(".timestamp");
    PathBuf::from(p)
}

/// Where a signer keeps its stamps between runs: the file beside the key, or
/// (tests) anything that fails as a read-only or full disk does.
pub trait Store: Send {
    /// The stored text; `None` when nothing is stored yet (a first run).
    fn load(&self) -> std::io::Result<Option<String>>;
    /// Replaces the stored text whole (never leaves half of it).
    fn replace(&mut self, text: &str) -> std::io::Result<()>;
    /// What to call it in a message (its path).
    fn name(&self) -> String;
}

/// The store file (`KEYFILE.timestamp`), replaced by a temporary file renamed
/// over it.
pub struct FileStore(pub PathBuf);

impl Store for FileStore {
    fn load(&self) -> std::io::Result<Option<String>> {
        match crate::small_file::read_text(&self.0, crate::small_file::CONFIG_MAX_BYTES) {
            Ok(text) => Ok(Some(text)),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(None),
            Err(e) => Err(e),
        }
    }
    fn replace(&mut self, text: &str) -> std::io::Result<()> {
        let mut tmp = self.0.as_os_str().to_owned();
        tmp.push(".saving");
        let tmp = PathBuf::from(tmp);
        let r = std::fs::write(&tmp, text).and_then(|()| std::fs::rename(&tmp, &self.0));
        if r.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        r
    }
    fn name(&self) -> String {
        self.0.display().to_string()
    }
}

/// Where a signer's now comes from: the wall clock in ticks (0 before 2015) and
/// the time since the signer started. Injected so tests and the fuzzer can move
/// time at will.
pub trait Clock: Send {
    fn wall_ticks(&self) -> u64;
    fn since_start(&self) -> Duration;
}

/// The system's wall clock and a monotonic clock started with the signer.
pub struct SystemClock(std::time::Instant);

impl Default for SystemClock {
    fn default() -> Self {
        Self(std::time::Instant::now())
    }
}

impl Clock for SystemClock {
    fn wall_ticks(&self) -> u64 {
        let us = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .map_or(0, |d| d.as_micros());
        (us.saturating_sub(u128::from(EPOCH_2015_UNIX_S) * 1_000_000) / 10) as u64
    }
    fn since_start(&self) -> Duration {
        self.0.elapsed()
    }
}

/// A clock moved by hand: shared cells of wall ticks and ticks since start.
#[derive(Clone, Default)]
pub struct ManualClock {
    pub wall: std::sync::Arc<std::sync::atomic::AtomicU64>,
    pub elapsed: std::sync::Arc<std::sync::atomic::AtomicU64>,
}

impl Clock for ManualClock {
    fn wall_ticks(&self) -> u64 {
        self.wall.load(std::sync::atomic::Ordering::Relaxed)
    }
    fn since_start(&self) -> Duration {
        Duration::from_micros(
            self.elapsed
                .load(std::sync::atomic::Ordering::Relaxed)
                .saturating_mul(10),
        )
    }
}

/// How a signer starts.
pub struct SignerOptions {
    /// The link id put in every signature (0 for the vehicle; a ground station
    /// uses its own, so the two are separate streams even with one sysid).
    pub link_id: u8,
    /// The recovery: stamps in the store more than [`FUTURE_WINDOW`] ahead of now
    /// are brought down to it (a store pushed into the future by a ground station
    /// with a wrong clock, or by a version without the window). With the wall
    /// clock unset, now is taken from the first validly signed frame.
    pub resync: bool,
    pub clock: Box<dyn Clock>,
}

impl Default for SignerOptions {
    fn default() -> Self {
        Self {
            link_id: 0,
            resync: false,
            clock: Box::new(SystemClock::default()),
        }
    }
}

/// Why a signed frame was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Not our key's signature.
    Signature,
    /// Not newer than its stream's last frame, or too old for a new stream.
    Replay,
    /// More than [`FUTURE_WINDOW`] ahead of the vehicle's now, by this many ticks.
    Ahead(u64),
    /// Not above the floor an unclean stop left.
    BeforeFloor,
}

/// (link id, system id, component id): one signing stream.
type StreamKey = (u8, u8, u8);

/// What a store file says.
#[derive(Default)]
struct Stored {
    timestamp: u64,
    floor: u64,
    open: Vec<u8>,
    streams: HashMap<StreamKey, u64>,
}

impl Stored {
    /// `timestamp T`, `floor F`, `open LINK`, `stream LINK SYSID COMPID T`, one a line.
    fn parse(text: &str) -> Result<Self, String> {
        let mut s = Self::default();
        for (n, line) in text.lines().enumerate() {
            let f: Vec<&str> = line.split_whitespace().collect();
            let num = |s: &str| {
                s.parse::<u64>()
                    .map_err(|_| format!("line {}: bad number '{s}'", n + 1))
            };
            let id = |s: &str| {
                s.parse::<u8>()
                    .map_err(|_| format!("line {}: bad id '{s}'", n + 1))
            };
            match f.as_slice() {
                [] => {}
                ["timestamp", t] => s.timestamp = s.timestamp.max(num(t)?),
                ["floor", t] => s.floor = s.floor.max(num(t)?),
                ["open", l] => s.open.push(id(l)?),
                ["stream", l, sy, c, t] => {
                    let e = s.streams.entry((id(l)?, id(sy)?, id(c)?)).or_insert(0);
                    *e = (*e).max(num(t)?);
                }
                _ => return Err(format!("line {}: not understood: {line}", n + 1)),
            }
        }
        Ok(s)
    }
}

pub struct Signer {
    key: [u8; 32],
    link_id: u8,
    /// Our timestamp: the next frame we sign carries at least this.
    timestamp: u64,
    streams: HashMap<StreamKey, u64>,
    store: Option<Box<dyn Store>>,
    stored_at: Option<Instant>,
    clock: Box<dyn Clock>,
    /// Now, from the store: the stamp at start, plus the time since start.
    base: u64,
    /// Whether now is known at all (a plausible clock or a stored stamp); if not,
    /// the first validly signed frame sets it.
    anchored: bool,
    /// Every frame must be newer than this (an unclean stop's floor).
    floor: u64,
    /// What the last save wrote as our timestamp: no frame is accepted beyond it
    /// plus [`STORE_EVERY`] plus [`FUTURE_WINDOW`], so the floor after a kill
    /// holds even if the wall clock jumped since (`None`: no store; 0: not yet).
    saved: Option<u64>,
    /// With `resync`: stored stamps are brought down once now is known.
    resync_pending: bool,
    /// Set once, when the store said the last run was killed (for the log).
    unclean: bool,
    /// Whether a resync brought the stored stamps down.
    resynced: bool,
    /// When (since start) a sender under the floor was last answered.
    caught_up_at: Option<Duration>,
}

impl Signer {
    /// A vehicle's signer for `key` (link id 0, the system clock); with `store`,
    /// loads it (a missing file is a first run).
    pub fn new(key: [u8; 32], store: Option<PathBuf>) -> Result<Self, MavError> {
        Self::open(key, store, SignerOptions::default())
    }

    /// [`Self::new`] with options.
    pub fn open(
        key: [u8; 32],
        store: Option<PathBuf>,
        opts: SignerOptions,
    ) -> Result<Self, MavError> {
        let store = store.map(|p| Box::new(FileStore(p)) as Box<dyn Store>);
        Self::open_store(key, store, opts)
    }

    /// [`Self::open`] on any [`Store`]. The store is written at once (our `open`
    /// line): one that cannot be written is refused here, since a run that cannot
    /// store its stamps would, after a crash, take again every frame it took
    /// before it.
    pub fn open_store(
        key: [u8; 32],
        store: Option<Box<dyn Store>>,
        opts: SignerOptions,
    ) -> Result<Self, MavError> {
        let stored = match &store {
            Some(st) => match st.load() {
                Ok(Some(text)) => Stored::parse(&text).map_err(|why| MavError::BadSigningKey {
                    reason: format!("{}: {why}", st.name()),
                })?,
                Ok(None) => Stored::default(),
                Err(e) => {
                    return Err(MavError::BadSigningKey {
                        reason: format!("{}: {e}", st.name()),
                    });
                }
            },
            None => Stored::default(),
        };
        let mut s = Self::from_stored(key, store, opts, stored);
        if let Err(e) = s.save(false) {
            let name = s.store.as_ref().map_or_else(String::new, |st| st.name());
            return Err(MavError::BadSigningKey {
                reason: unwritable(&name, &e),
            });
        }
        Ok(s)
    }

    /// A signer started from a store's text, with no file behind it (restarts
    /// without I/O, for the fuzzer).
    pub fn from_store_text(key: [u8; 32], opts: SignerOptions, text: &str) -> Result<Self, String> {
        let mut s = Self::from_stored(key, None, opts, Stored::parse(text)?);
        s.saved = Some(if s.anchored { s.now() } else { 0 });
        Ok(s)
    }

    fn from_stored(
        key: [u8; 32],
        store: Option<Box<dyn Store>>,
        opts: SignerOptions,
        stored: Stored,
    ) -> Self {
        let unclean = stored.open.contains(&opts.link_id);
        // Everything accepted or sent before a kill is at most this new.
        let killed_floor = if unclean {
            stored.timestamp + ticks(STORE_EVERY) + ticks(FUTURE_WINDOW)
        } else {
            0
        };
        let base = stored.timestamp.max(killed_floor);
        let wall = opts.clock.wall_ticks();
        let mut s = Self {
            key,
            link_id: opts.link_id,
            timestamp: base,
            streams: stored.streams,
            saved: store.as_ref().map(|_| 0),
            store,
            stored_at: None,
            anchored: plausible(wall) || base > 0,
            base,
            floor: stored.floor.max(killed_floor),
            clock: opts.clock,
            resync_pending: opts.resync,
            unclean,
            resynced: false,
            caught_up_at: None,
        };
        if s.resync_pending && plausible(wall) {
            s.resync_to(wall);
        } else if s.resync_pending {
            // No clock: now comes from the first validly signed frame.
            s.anchored = false;
        }
        if s.anchored {
            s.saved = s.saved.map(|_| s.now());
        }
        s
    }

    /// Brings every stored stamp down to at most `now` + [`FUTURE_WINDOW`]: no
    /// frame above that is accepted anyway, so nothing that could replay is lost.
    fn resync_to(&mut self, now: u64) {
        let cap = now + ticks(FUTURE_WINDOW);
        self.base = now.saturating_sub(ticks(self.clock.since_start()));
        self.timestamp = self.timestamp.min(now);
        self.floor = self.floor.min(cap);
        for t in self.streams.values_mut() {
            *t = (*t).min(cap);
        }
        self.saved = self.saved.map(|_| now);
        self.resync_pending = false;
        self.resynced = true;
        self.anchored = true;
    }

    /// Whether a sender refused as [`Refusal::BeforeFloor`] may be answered now
    /// with our signed HEARTBEAT: at most once per [`CATCH_UP_EVERY`]. Its stack
    /// takes our stamp, which is above the floor, and its next frame passes; the
    /// frame refused stays refused, so nothing captured before a crash replays.
    pub fn catch_up_due(&mut self) -> bool {
        let now = self.clock.since_start();
        let due = self
            .caught_up_at
            .is_none_or(|t| now.saturating_sub(t) >= CATCH_UP_EVERY);
        if due {
            self.caught_up_at = Some(now);
        }
        due
    }

    /// Whether the store said the last run did not stop cleanly.
    pub fn was_unclean(&self) -> bool {
        self.unclean
    }

    /// The signer's now, in ticks: the wall clock when plausible, else (or when
    /// later) the stored stamp plus the time since start.
    pub fn now(&self) -> u64 {
        let wall = self.clock.wall_ticks();
        let wall = if plausible(wall) { wall } else { 0 };
        wall.max(self.base + ticks(self.clock.since_start()))
    }

    /// The link id put in every signature.
    pub fn set_link_id(&mut self, id: u8) {
        self.link_id = id;
    }

    /// The store's text as a save writes it; `open` while running.
    fn store_text(&self, stored: Option<Stored>, open: bool) -> String {
        let mut floor = self.floor;
        let mut others = Vec::new();
        let mut streams = self.streams.clone();
        let mut timestamp = self.timestamp.max(self.now());
        if let Some(st) = stored {
            // Another process on the same key file (a ground station beside the
            // vehicle): neither may forget the other's stamps or open marker.
            // After a resync, stamps beyond our window are not taken back: they
            // are what it brought down (no frame beyond it is accepted anyway).
            let cap = if self.resynced {
                self.now() + ticks(FUTURE_WINDOW)
            } else {
                u64::MAX
            };
            if !self.resync_pending {
                timestamp = timestamp.max(st.timestamp.min(cap));
                floor = floor.max(st.floor.min(cap));
            }
            others = st.open.into_iter().filter(|l| *l != self.link_id).collect();
            for (k, t) in st.streams {
                let t = t.min(cap);
                let e = streams.entry(k).or_insert(t);
                if !self.resync_pending {
                    *e = (*e).max(t);
                }
            }
        }
        let mut text = format!("timestamp {timestamp}\n");
        if floor > 0 {
            text.push_str(&format!("floor {floor}\n"));
        }
        others.sort_unstable();
        others.dedup();
        if open {
            others.push(self.link_id);
        }
        for l in others {
            text.push_str(&format!("open {l}\n"));
        }
        for ((l, s, c), t) in &streams {
            text.push_str(&format!("stream {l} {s} {c} {t}\n"));
        }
        text
    }

    /// A save without a file: the text it would write (`closing`: as at a clean
    /// exit), counted as saved. For restarts without I/O (the fuzzer).
    pub fn save_text(&mut self, closing: bool) -> String {
        let text = self.store_text(None, !closing);
        self.saved = Some(self.timestamp.max(self.now()));
        text
    }

    /// Whether our now has run half of [`STORE_EVERY`] past the last save (the
    /// stamp test of [`Self::save_if_due`]).
    pub fn save_due(&self) -> bool {
        self.saved
            .is_some_and(|s| self.now() > s + ticks(STORE_EVERY) / 2)
    }

    /// The bound on what [`Self::check`] accepts: the window ahead of now, and
    /// no further than the last save allows the floor after a kill to cover.
    fn limit(&self, now: u64) -> u64 {
        let w = ticks(FUTURE_WINDOW);
        match self.saved {
            // 0: time was just taken from a frame; stored at the next save.
            Some(s) if s > 0 => (now + w).min(s + ticks(STORE_EVERY) + w),
            _ => now + w,
        }
    }

    /// Writes the store now (whole, see [`Store::replace`]), merged with what is
    /// stored; `closing` at a clean exit (drops our `open` line).
    pub fn save(&mut self, closing: bool) -> std::io::Result<()> {
        let Some(store) = self.store.as_ref() else {
            return Ok(());
        };
        let stored = store
            .load()
            .ok()
            .flatten()
            // A store that does not parse is replaced (it was checked at start).
            .and_then(|t| Stored::parse(&t).ok());
        let text = self.store_text(stored, !closing);
        // Counted as saved even when the write fails: a store that took the first
        // write (at start) and fails later (a disk filled since) must not stop a
        // disarm getting through; only the floor after a kill then rests on the
        // last write that was taken, and the caller says so.
        self.saved = Some(self.timestamp.max(self.now()));
        self.stored_at = Some(Instant::now());
        match self.store.as_mut() {
            Some(st) => st.replace(&text),
            None => Ok(()),
        }
    }

    /// Saves when the last save is [`STORE_EVERY`] old, or our now has run half
    /// of it past what was saved (a wall clock that jumped).
    pub fn save_if_due(&mut self, now: Instant) -> std::io::Result<()> {
        if self.store.is_none() {
            return Ok(());
        }
        let by_time = self
            .stored_at
            .is_none_or(|t| now.duration_since(t) >= STORE_EVERY);
        if by_time || self.save_due() {
            self.save(false)
        } else {
            Ok(())
        }
    }

    /// Signs a frame serialized for signing.
    pub fn sign(&mut self, raw: &mut MAVLinkV2MessageRaw) {
        self.timestamp = self.timestamp.max(self.now());
        let ts = self.timestamp.to_le_bytes();
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&ts[..SIGNATURE_TIMESTAMP_SIZE]);
        *raw.signature_link_id_mut() = self.link_id;
        let mut sig = [0u8; SIGNATURE_VALUE_SIZE];
        raw.calculate_signature(&self.key, &mut sig);
        raw.signature_value_mut().copy_from_slice(&sig);
        self.timestamp += 1;
    }

    /// Whether a signed frame carries our key's signature, ignoring timestamps.
    fn signature_matches(key: &[u8; 32], raw: &MAVLinkV2MessageRaw) -> bool {
        if raw.incompatibility_flags() & IFLAG_SIGNED == 0 {
            return false;
        }
        let mut sig = [0u8; SIGNATURE_VALUE_SIZE];
        raw.calculate_signature(key, &mut sig);
        sig == raw.signature_value()
    }

    /// Verifies a signed frame (see [`Self::check`]).
    pub fn verify(&mut self, raw: &MAVLinkV2MessageRaw) -> bool {
        self.check(raw).is_ok()
    }

    /// Verifies a signed frame: our key's signature; a timestamp at most
    /// [`FUTURE_WINDOW`] ahead of now, above the floor, and newer than the
    /// stream's last (or, for a stream never seen, not older than a minute).
    pub fn check(&mut self, raw: &MAVLinkV2MessageRaw) -> Result<(), Refusal> {
        if !Self::signature_matches(&self.key, raw) {
            return Err(Refusal::Signature);
        }
        let t = raw.signature_timestamp();
        if t > CLOCK_CEILING {
            return Err(Refusal::Ahead(t.saturating_sub(self.now())));
        }
        if !self.anchored {
            // No clock and nothing stored: the first frame with our key sets now.
            let since = ticks(self.clock.since_start());
            if self.resync_pending {
                self.resync_to(t);
            }
            self.base = t.saturating_sub(since);
            self.anchored = true;
            // Stored at once (see `save_due`): a restart must not take the same
            // first frame again.
            self.saved = self.saved.map(|_| 0);
            tracing::info!("MAVLink signing: no clock, time taken from the first signed frame");
        }
        let now = self.now();
        self.timestamp = self.timestamp.max(now);
        if t > self.limit(now) {
            return Err(Refusal::Ahead(t - now));
        }
        if t <= self.floor {
            return Err(Refusal::BeforeFloor);
        }
        let stream = (
            raw.signature_link_id(),
            raw.system_id().min(255) as u8,
            raw.component_id(),
        );
        let fresh = match self.streams.get(&stream) {
            Some(&last) => t > last,
            None => t + NEW_STREAM_WINDOW >= self.timestamp,
        };
        if !fresh {
            return Err(Refusal::Replay);
        }
        if self.streams.len() >= MAX_STREAMS
            && !self.streams.contains_key(&stream)
            && let Some(oldest) = self
                .streams
                .iter()
                .min_by_key(|(_, t)| **t)
                .map(|(k, _)| *k)
        {
            // A forgotten stream's frames must still not replay: the floor rises.
            let t_old = self.streams.remove(&oldest).unwrap_or(0);
            self.floor = self.floor.max(t_old);
        }
        self.streams.insert(stream, t);
        self.timestamp = self.timestamp.max(t);
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::MavHeader;
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};
    use std::sync::atomic::Ordering;

    const KEY: [u8; 32] = [0x42; 32];
    /// 2026-12-01 in ticks: a plausible wall clock.
    const T0: u64 = (1_795_996_800 - EPOCH_2015_UNIX_S) * TICKS_PER_S;
    const S: u64 = TICKS_PER_S;

    fn temp_dir(tag: &str) -> PathBuf {
        let n = SystemTime::now()
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap_or_default()
            .as_nanos();
        let d = std::env::temp_dir().join(format!("aero-signing-{tag}-{}-{n}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn clock_at(wall: u64) -> ManualClock {
        let c = ManualClock::default();
        c.wall.store(wall, Ordering::Relaxed);
        c
    }

    fn vehicle(store: Option<PathBuf>, clock: &ManualClock, resync: bool) -> Signer {
        Signer::open(
            KEY,
            store,
            SignerOptions {
                link_id: 0,
                resync,
                clock: Box::new(clock.clone()),
            },
        )
        .unwrap()
    }

    fn signed_by(signer: &mut Signer, sysid: u8) -> MAVLinkV2MessageRaw {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(
            MavHeader {
                system_id: u32::from(sysid),
                component_id: 190,
                sequence: 0,
            },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        );
        signer.sign(&mut raw);
        raw
    }

    /// A ground station's frame stamped `t` (its own clock, whatever it reads), link 1.
    fn frame_at(t: u64, sysid: u8) -> MAVLinkV2MessageRaw {
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message_for_signing(
            MavHeader {
                system_id: u32::from(sysid),
                component_id: 190,
                sequence: 0,
            },
            &MavMessage::HEARTBEAT(HEARTBEAT_DATA::default()),
        );
        raw.signature_timestamp_bytes_mut()
            .copy_from_slice(&t.to_le_bytes()[..SIGNATURE_TIMESTAMP_SIZE]);
        *raw.signature_link_id_mut() = 1;
        let mut sig = [0u8; SIGNATURE_VALUE_SIZE];
        raw.calculate_signature(&KEY, &mut sig);
        raw.signature_value_mut().copy_from_slice(&sig);
        assert_eq!(raw.signature_timestamp(), t);
        raw
    }

    #[test]
    fn passphrase_key_is_sha256_of_the_text_without_its_newline() {
        // sha256("aero") — the key QGC and MAVProxy make of the passphrase "aero".
        let want: [u8; 32] = Sha256::digest(b"aero").into();
        assert_eq!(key_from_passphrase("aero"), want);
        assert_eq!(key_from_passphrase("aero\n"), want);
        assert_eq!(key_from_passphrase("aero\r\n"), want);
        assert_ne!(key_from_passphrase("aero\n\n"), want, "one newline only");
    }

    #[test]
    fn replays_are_refused_across_a_restart() {
        let dir = temp_dir("replay");
        let store = store_path(&dir.join("key"));
        let key = key_from_passphrase("aero");
        let mut ground = Signer::new(key, None).unwrap();
        let frame = signed_by(&mut ground, 255);
        let later = signed_by(&mut ground, 255);

        let mut vehicle = Signer::new(key, Some(store.clone())).unwrap();
        assert!(vehicle.verify(&frame));
        assert!(!vehicle.verify(&frame), "replay in the same run");
        assert!(vehicle.verify(&later));
        vehicle.save(true).unwrap();
        drop(vehicle);

        // Without the store the restarted vehicle would take the recent frame.
        let mut forgetful = Signer::new(key, None).unwrap();
        assert!(forgetful.verify(&frame));
        let mut restarted = Signer::new(key, Some(store.clone())).unwrap();
        assert!(!restarted.verify(&frame), "replay after a restart");
        assert!(restarted.verify(&signed_by(&mut ground, 255)));

        let other = signed_by(&mut Signer::new([9; 32], None).unwrap(), 255);
        assert!(!restarted.verify(&other), "wrong key");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn our_timestamp_starts_after_the_stored_one() {
        let dir = temp_dir("ts");
        let store = dir.join("k.timestamp");
        let wall = SystemClock::default().wall_ticks();
        let future = wall + 3_600 * S;
        std::fs::write(&store, format!("timestamp {future}\n")).unwrap();
        let mut s = Signer::new([1; 32], Some(store.clone())).unwrap();
        let raw = signed_by(&mut s, 1);
        assert!(raw.signature_timestamp() >= future);
        std::fs::write(&store, "timestamp soon\n").unwrap();
        assert!(Signer::new([1; 32], Some(store)).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_frame_stamped_years_ahead_is_refused_and_locks_no_one_out() {
        let dir = temp_dir("ahead");
        let store = dir.join("k.timestamp");
        let clock = clock_at(T0);
        let mut v = vehicle(Some(store.clone()), &clock, false);
        v.save(false).unwrap();
        let ten_years = 10 * 365 * 86_400 * S;
        assert_eq!(
            v.check(&frame_at(T0 + ten_years, 255)),
            Err(Refusal::Ahead(ten_years))
        );
        // Just inside and just outside the window.
        let w = ticks(FUTURE_WINDOW);
        assert!(v.check(&frame_at(T0 + w, 254)).is_ok());
        assert!(matches!(
            v.check(&frame_at(T0 + w + 1, 253)),
            Err(Refusal::Ahead(_))
        ));
        // A true-clock ground station, now and after a restart.
        assert!(v.check(&frame_at(T0 + 1, 255)).is_ok());
        v.save(true).unwrap();
        clock.elapsed.store(0, Ordering::Relaxed);
        clock.wall.store(T0 + 5 * S, Ordering::Relaxed);
        let mut v = vehicle(Some(store), &clock, false);
        assert!(!v.was_unclean());
        assert!(v.check(&frame_at(T0 + 5 * S, 250)).is_ok(), "a new stream");
        assert!(v.check(&frame_at(T0 + 5 * S, 255)).is_ok(), "a known one");
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn an_unset_clock_or_one_behind_the_store_carries_on_from_the_stored_stamp() {
        let dir = temp_dir("behind");
        let store = dir.join("k.timestamp");
        std::fs::write(&store, format!("timestamp {T0}\n")).unwrap();
        let w = ticks(FUTURE_WINDOW);
        // Unset (1970: 0 ticks) and behind the store (a plausible date a day
        // earlier, as a board restoring its last shutdown time might have).
        for wall in [0, T0 - 86_400 * S] {
            // As stored by a clean stop (each start writes the store).
            std::fs::write(&store, format!("timestamp {T0}\n")).unwrap();
            let clock = clock_at(wall);
            clock.elapsed.store(5 * S, Ordering::Relaxed);
            let mut v = vehicle(Some(store.clone()), &clock, false);
            assert_eq!(v.now(), T0 + 5 * S, "wall {wall}");
            assert!(v.check(&frame_at(T0 + 5 * S + w, 255)).is_ok());
            assert!(matches!(
                v.check(&frame_at(T0 + 5 * S + w + 1, 254)),
                Err(Refusal::Ahead(_))
            ));
        }
        // No clock and nothing stored: the first signed frame sets now, but not
        // one stamped near the 48-bit wrap (the fuzzer's find: our stamps then
        // wrapped and went back), nor does a wall clock there count.
        let clock = clock_at(0);
        let mut v = vehicle(None, &clock, false);
        let near_wrap = (1u64 << 48) - 256;
        assert!(matches!(
            v.check(&frame_at(near_wrap, 255)),
            Err(Refusal::Ahead(_))
        ));
        assert_eq!(v.now(), 0, "no time taken from it");
        let far = vehicle(None, &clock_at(near_wrap), false);
        assert_eq!(far.now(), 0, "a wall clock at the wrap is not believed");
        assert!(v.check(&frame_at(T0, 255)).is_ok());
        assert_eq!(v.now(), T0);
        assert!(matches!(
            v.check(&frame_at(T0 + 365 * 86_400 * S, 254)),
            Err(Refusal::Ahead(_))
        ));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn after_a_kill_no_frame_accepted_before_it_is_accepted_again() {
        let dir = temp_dir("kill");
        let store = dir.join("k.timestamp");
        let clock = clock_at(T0);
        let mut v = vehicle(Some(store.clone()), &clock, false);
        v.save(false).unwrap();
        // Frames after the last save, up to the edge of what is accepted: as
        // late as the save interval allows, and as far ahead as the window.
        let step = ticks(STORE_EVERY) - 1;
        clock.wall.store(T0 + step, Ordering::Relaxed);
        clock.elapsed.store(step, Ordering::Relaxed);
        let captured = [
            frame_at(T0 + 1, 255),
            frame_at(T0 + step, 250),
            frame_at(T0 + step + ticks(FUTURE_WINDOW), 251),
        ];
        for f in &captured {
            assert!(v.check(f).is_ok());
        }
        // kill -9: no save. The restart finds the store still open.
        drop(v);
        let restart = clock_at(T0 + step + S);
        let mut v = vehicle(Some(store.clone()), &restart, false);
        assert!(v.was_unclean());
        for f in &captured {
            assert_eq!(v.check(f), Err(Refusal::BeforeFloor));
        }
        // The lockout of a true-clock ground station: until its clock passes the
        // floor, at most STORE_EVERY + FUTURE_WINDOW after the last save.
        let floor = T0 + ticks(STORE_EVERY) + ticks(FUTURE_WINDOW);
        assert_eq!(v.check(&frame_at(floor, 249)), Err(Refusal::BeforeFloor));
        assert!(v.check(&frame_at(floor + 1, 249)).is_ok());
        // The floor outlives a clean restart too.
        v.save(true).unwrap();
        let mut v = vehicle(Some(store), &clock_at(T0 + 2 * step), false);
        assert!(!v.was_unclean());
        for f in &captured {
            assert!(v.check(f).is_err());
        }
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn resync_brings_a_store_pushed_into_the_future_back() {
        let dir = temp_dir("resync");
        let store = dir.join("k.timestamp");
        let ahead = T0 + 10 * 365 * 86_400 * S;
        // As a version without the window left it.
        std::fs::write(
            &store,
            format!("timestamp {ahead}\nstream 1 255 190 {ahead}\n"),
        )
        .unwrap();
        let clock = clock_at(T0);
        let mut stuck = vehicle(Some(store.clone()), &clock, false);
        assert!(stuck.check(&frame_at(T0, 255)).is_err(), "locked out");
        stuck.save(true).unwrap();
        let mut v = vehicle(Some(store.clone()), &clock, true);
        assert!(v.check(&frame_at(T0, 250)).is_ok(), "a new stream");
        // The stream stamped ahead: refused for at most the window.
        let w = ticks(FUTURE_WINDOW);
        assert_eq!(v.check(&frame_at(T0 + w, 255)), Err(Refusal::Replay));
        clock.wall.store(T0 + w, Ordering::Relaxed);
        assert!(v.check(&frame_at(T0 + w + 1, 255)).is_ok());
        assert!(signed_by(&mut v, 1).signature_timestamp() < T0 + 2 * w);
        v.save(true).unwrap();
        let text = std::fs::read_to_string(&store).unwrap();
        assert!(!text.contains(&ahead.to_string()), "{text}");
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A store that reads as empty and refuses every write, as a read-only disk
    /// does to root too.
    struct ReadOnly;

    impl Store for ReadOnly {
        fn load(&self) -> std::io::Result<Option<String>> {
            Ok(None)
        }
        fn replace(&mut self, _: &str) -> std::io::Result<()> {
            Err(std::io::Error::new(
                std::io::ErrorKind::ReadOnlyFilesystem,
                "Read-only file system",
            ))
        }
        fn name(&self) -> String {
            "/ro/key.timestamp".into()
        }
    }

    fn opts(clock: &ManualClock) -> SignerOptions {
        SignerOptions {
            link_id: 0,
            resync: false,
            clock: Box::new(clock.clone()),
        }
    }

    #[test]
    fn a_store_that_cannot_be_written_is_refused_at_start_with_the_fix() {
        let clock = clock_at(T0);
        let err = match Signer::open_store(KEY, Some(Box::new(ReadOnly)), opts(&clock)) {
            Ok(_) => panic!("a read-only store was taken"),
            Err(e) => e.to_string(),
        };
        for want in [
            "cannot write the signing store /ro/key.timestamp",
            "Read-only file system",
            "Make /ro writable",
            "mavlink.signing_store",
        ] {
            assert!(err.contains(want), "{want:?} not in: {err}");
        }
        // No store, nothing to write.
        assert!(Signer::open_store(KEY, None, opts(&clock)).is_ok());
    }

    #[test]
    fn a_sender_under_the_floor_catches_up_from_our_heartbeat_and_nothing_replays() {
        let dir = temp_dir("catch-up");
        let store = dir.join("k.timestamp");
        let clock = clock_at(T0);
        let mut v = vehicle(Some(store.clone()), &clock, false);
        let captured = frame_at(T0 + 1, 250);
        assert!(v.check(&captured).is_ok());
        drop(v); // kill -9
        // Restarted 2 s later: a ground station whose stack stamps from its own
        // (true) start time, as pymavlink does, is under the floor.
        let restart = clock_at(T0 + 2 * S);
        let mut v = vehicle(Some(store), &restart, false);
        assert!(v.was_unclean());
        let theirs = T0 + 2 * S;
        assert_eq!(v.check(&frame_at(theirs, 255)), Err(Refusal::BeforeFloor));
        assert!(v.catch_up_due(), "the first one is answered");
        assert!(!v.catch_up_due(), "not twice at once");
        let step = CATCH_UP_EVERY.as_micros() as u64 / 10;
        restart.elapsed.store(step, Ordering::Relaxed);
        assert!(v.catch_up_due(), "again after CATCH_UP_EVERY");
        // Our HEARTBEAT: its stack takes the larger stamp, and is heard.
        let heartbeat = signed_by(&mut v, 1).signature_timestamp();
        let theirs = theirs.max(heartbeat) + 1;
        assert!(v.check(&frame_at(theirs, 255)).is_ok(), "caught up");
        // What was captured before the kill is still refused.
        assert_eq!(v.check(&captured), Err(Refusal::BeforeFloor));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
