//! MAVLink 2 signing that survives a restart.
//!
//! The key is what QGroundControl and MAVProxy make of a passphrase: SHA-256 of
//! its text. Our timestamp (10 µs units since 2015-01-01) starts from the larger
//! of the clock and the one stored beside the key file, so a host whose clock
//! starts in the past does not reuse timestamps; and the last timestamp seen per
//! signing stream is stored too, so a frame captured before a restart is still a
//! replay after it. The store (`KEYFILE.timestamp`) is written at least once a
//! minute and at exit.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

use mavlink::MAVLinkV2MessageRaw;
use mavlink::consts::v2::{IFLAG_SIGNED, SIGNATURE_TIMESTAMP_SIZE, SIGNATURE_VALUE_SIZE};
use sha2::{Digest, Sha256};
use tokio::time::Instant;

use super::MavError;

/// How often the timestamps are stored while running.
pub const STORE_EVERY: Duration = Duration::from_secs(60);
/// A new stream's first frame may be this much older than our timestamp (the
/// MAVLink rule: one minute, in 10 µs units).
const NEW_STREAM_WINDOW: u64 = 60 * 100_000;
/// At most this many streams are remembered (a flood of invented sources cannot
/// grow the table; the oldest are forgotten).
const MAX_STREAMS: usize = 256;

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
    let text = std::fs::read_to_string(path).map_err(|e| MavError::BadSigningKey {
        reason: format!("passphrase file {}: {e}", path.display()),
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

fn clock() -> u64 {
    let us = SystemTime::now()
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_micros());
    (us.saturating_sub(1_420_070_400_000_000) / 10) as u64
}

/// (link id, system id, component id): one signing stream.
type StreamKey = (u8, u8, u8);

pub(crate) struct Signer {
    key: [u8; 32],
    link_id: u8,
    timestamp: u64,
    streams: HashMap<StreamKey, u64>,
    store: Option<PathBuf>,
    stored_at: Option<Instant>,
}

impl Signer {
    /// A signer for `key`; with `store`, loads it (a missing file is a first run).
    pub(crate) fn new(key: [u8; 32], store: Option<PathBuf>) -> Result<Self, MavError> {
        let mut s = Self {
            key,
            link_id: 0,
            timestamp: clock(),
            streams: HashMap::new(),
            store,
            stored_at: None,
        };
        if let Some(p) = s.store.clone() {
            match std::fs::read_to_string(&p) {
                Ok(text) => s.load(&text).map_err(|why| MavError::BadSigningKey {
                    reason: format!("{}: {why}", p.display()),
                })?,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => {
                    return Err(MavError::BadSigningKey {
                        reason: format!("{}: {e}", p.display()),
                    });
                }
            }
        }
        Ok(s)
    }

    /// `timestamp T` then one `stream LINK SYSID COMPID T` per line.
    fn load(&mut self, text: &str) -> Result<(), String> {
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
                ["timestamp", t] => self.timestamp = self.timestamp.max(num(t)?),
                ["stream", l, s, c, t] => {
                    self.streams.insert((id(l)?, id(s)?, id(c)?), num(t)?);
                }
                _ => return Err(format!("line {}: not understood: {line}", n + 1)),
            }
        }
        Ok(())
    }

    /// The link id put in every signature (0 for the vehicle; a ground station
    /// uses its own, so the two are separate streams even with one sysid).
    pub(crate) fn set_link_id(&mut self, id: u8) {
        self.link_id = id;
    }

    /// Writes the store now (temporary file renamed over the old one), merged
    /// with what is stored: a vehicle and a ground station on one host may share
    /// a passphrase file, and neither may forget the other's timestamps.
    pub(crate) fn save(&mut self) -> std::io::Result<()> {
        let Some(p) = self.store.clone() else {
            return Ok(());
        };
        if let Ok(text) = std::fs::read_to_string(&p) {
            let mut stored = Self {
                key: self.key,
                link_id: self.link_id,
                timestamp: 0,
                streams: HashMap::new(),
                store: None,
                stored_at: None,
            };
            // A store that does not parse is replaced (it was checked at start).
            if stored.load(&text).is_ok() {
                self.timestamp = self.timestamp.max(stored.timestamp);
                for (k, t) in stored.streams {
                    let e = self.streams.entry(k).or_insert(t);
                    *e = (*e).max(t);
                }
            }
        }
        let mut text = format!("timestamp {}\n", self.timestamp.max(clock()));
        for ((l, s, c), t) in &self.streams {
            text.push_str(&format!("stream {l} {s} {c} {t}\n"));
        }
        let mut tmp = p.as_os_str().to_owned();
        tmp.push(".saving");
        let tmp = PathBuf::from(tmp);
        std::fs::write(&tmp, text)?;
        std::fs::rename(&tmp, &p)?;
        self.stored_at = Some(Instant::now());
        Ok(())
    }

    /// Saves when the last save is [`STORE_EVERY`] old.
    pub(crate) fn save_if_due(&mut self, now: Instant) -> std::io::Result<()> {
        if self.store.is_none()
            || self
                .stored_at
                .is_some_and(|t| now.duration_since(t) < STORE_EVERY)
        {
            return Ok(());
        }
        self.save()
    }

    /// Signs a frame serialized for signing.
    pub(crate) fn sign(&mut self, raw: &mut MAVLinkV2MessageRaw) {
        self.timestamp = self.timestamp.max(clock());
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

    /// Verifies a signed frame: our key's signature, and a timestamp newer than
    /// the stream's last (or, for a stream never seen, not older than a minute).
    pub(crate) fn verify(&mut self, raw: &MAVLinkV2MessageRaw) -> bool {
        if !Self::signature_matches(&self.key, raw) {
            return false;
        }
        self.timestamp = self.timestamp.max(clock());
        let t = raw.signature_timestamp();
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
            return false;
        }
        if self.streams.len() >= MAX_STREAMS
            && !self.streams.contains_key(&stream)
            && let Some(oldest) = self
                .streams
                .iter()
                .min_by_key(|(_, t)| **t)
                .map(|(k, _)| *k)
        {
            self.streams.remove(&oldest);
        }
        self.streams.insert(stream, t);
        self.timestamp = self.timestamp.max(t);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::MavHeader;
    use mavlink::dialects::common::{HEARTBEAT_DATA, MavMessage};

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
        let dir =
            std::env::temp_dir().join(format!("aero-signing-{}-{}", std::process::id(), clock()));
        std::fs::create_dir_all(&dir).unwrap();
        let store = store_path(&dir.join("key"));
        let key = key_from_passphrase("aero");
        let mut ground = Signer::new(key, None).unwrap();
        let frame = signed_by(&mut ground, 255);
        let later = signed_by(&mut ground, 255);

        let mut vehicle = Signer::new(key, Some(store.clone())).unwrap();
        assert!(vehicle.verify(&frame));
        assert!(!vehicle.verify(&frame), "replay in the same run");
        assert!(vehicle.verify(&later));
        vehicle.save().unwrap();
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
        let dir = std::env::temp_dir().join(format!(
            "aero-signing-ts-{}-{}",
            std::process::id(),
            clock()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        let store = dir.join("k.timestamp");
        let future = clock() + 3_600 * 100_000;
        std::fs::write(&store, format!("timestamp {future}\n")).unwrap();
        let mut s = Signer::new([1; 32], Some(store.clone())).unwrap();
        let raw = signed_by(&mut s, 1);
        assert!(raw.signature_timestamp() >= future);
        std::fs::write(&store, "timestamp soon\n").unwrap();
        assert!(Signer::new([1; 32], Some(store)).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
