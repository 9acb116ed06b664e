//! Saving parameters off the control loop.
//!
//! An accepted PARAM_SET is handed to the saver, which writes it to the file a
//! little later on its own thread (debounced: a slider dragged in QGC is many sets
//! and one write), and never later than [`MAX_DELAY`] after the first edit not yet
//! saved, however often edits come. The file is edited, not rewritten:
//! `toml_edit` changes the values of the keys that changed and keeps everything
//! else — the user's comments, order and layout. The write goes to a temporary
//! file beside the real one (a symlinked config: beside its target, which stays
//! the file written), with the file's permissions, renamed over it, so a crash
//! never leaves half a config. A save that fails is said to the ground
//! (STATUSTEXT), counted, kept pending and tried again after [`RETRY_AFTER`]; the
//! temporary file is removed.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use aero_bridge::mav::{Severity, StatusText};

use toml_edit::{DocumentMut, Item, Table};

use super::config::DaemonConfig;
use super::params::{self, SaveEntry};

/// How long the saver waits after the last change before writing.
pub const DEBOUNCE: Duration = Duration::from_millis(500);
/// The longest an accepted edit waits to be written, however often edits come.
pub const MAX_DELAY: Duration = Duration::from_secs(2);
/// After a failed save, the next try.
pub const RETRY_AFTER: Duration = Duration::from_secs(5);

/// When the next write is due: [`DEBOUNCE`] after the last edit, but no later
/// than [`MAX_DELAY`] after the first edit still unsaved.
#[derive(Debug, Default)]
struct Schedule {
    first_unsaved: Option<Instant>,
    due: Option<Instant>,
}

impl Schedule {
    fn edited(&mut self, now: Instant, debounce: Duration) {
        let first = *self.first_unsaved.get_or_insert(now);
        self.due = Some((now + debounce).min(first + MAX_DELAY.max(debounce)));
    }
    fn saved(&mut self) {
        *self = Self::default();
    }
    fn failed(&mut self, now: Instant) {
        self.due = Some(now + RETRY_AFTER);
    }
}

/// Where parameters are kept without `--config`: `$XDG_CONFIG_HOME/aero/params.toml`
/// (`~/.config/aero/params.toml`), or `None` when the system has no home.
pub fn default_params_file() -> Option<PathBuf> {
    directories::BaseDirs::new().map(|d| d.config_dir().join("aero").join("params.toml"))
}

/// The outcome of a save, for `MAV_CMD_PREFLIGHT_STORAGE`.
pub type SaveReply = tokio::sync::oneshot::Sender<Result<(), String>>;

enum Job {
    /// The config after a change, and the parameters that changed (`None`: all).
    /// Turned into file entries on the saver's thread, not the loop's.
    Update(Box<DaemonConfig>, Option<&'static str>),
    Now(SaveReply),
}

/// The handle the daemon keeps; dropping it writes what is pending and stops the
/// thread.
pub struct Saver {
    path: PathBuf,
    tx: Option<mpsc::Sender<Job>>,
    thread: Option<JoinHandle<()>>,
    failures: Arc<AtomicU64>,
}

/// Where the saver says a failed save: the ground's status-text queue.
pub type StatusTx = tokio::sync::mpsc::Sender<StatusText>;

impl Saver {
    /// Starts the saver thread for `path` (created on the first write if missing);
    /// failed saves are said on `status` (when given) as well as in the log.
    pub fn start(
        path: PathBuf,
        debounce: Duration,
        status: Option<StatusTx>,
    ) -> std::io::Result<Self> {
        let (tx, rx) = mpsc::channel();
        let p = path.clone();
        let failures = Arc::new(AtomicU64::new(0));
        let report = Report {
            status,
            failures: failures.clone(),
            failing: false,
        };
        let thread = std::thread::Builder::new()
            .name("aero-saver".into())
            .spawn(move || serve(&p, debounce, &rx, report))?;
        Ok(Self {
            path,
            tx: Some(tx),
            thread: Some(thread),
            failures,
        })
    }

    /// Saves that failed so far.
    pub fn failures(&self) -> u64 {
        self.failures.load(Ordering::Relaxed)
    }

    /// Writes what is pending, stops the thread, and returns the failed saves
    /// (the last write included).
    pub fn close(mut self) -> u64 {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
        self.failures()
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Parameter `name` changed in `cfg`: save it (later). Never blocks; costs the
    /// caller a copy of the config.
    pub fn changed(&self, cfg: &DaemonConfig, name: &str) {
        if let Some(name) = params::static_name(name) {
            self.send(Job::Update(Box::new(cfg.clone()), Some(name)));
        }
    }

    /// Saves every parameter of `cfg` now, answering through `reply` once written.
    pub fn save_all(&self, cfg: &DaemonConfig, reply: SaveReply) {
        self.send(Job::Update(Box::new(cfg.clone()), None));
        self.send(Job::Now(reply));
    }

    fn send(&self, job: Job) {
        if let Some(tx) = &self.tx
            && let Err(mpsc::SendError(job)) = tx.send(job)
            && let Job::Now(reply) = job
        {
            let _ = reply.send(Err("the parameter saver has stopped".into()));
        }
    }
}

impl Drop for Saver {
    fn drop(&mut self) {
        self.tx = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// How a failed save is told.
struct Report {
    status: Option<StatusTx>,
    failures: Arc<AtomicU64>,
    /// Said once per run of failures; a success ends it.
    failing: bool,
}

impl Report {
    fn outcome(&mut self, r: &Result<(), String>) {
        match r {
            Ok(()) => self.failing = false,
            Err(e) => {
                self.failures.fetch_add(1, Ordering::Relaxed);
                tracing::warn!("parameter save failed: {e}");
                if !std::mem::replace(&mut self.failing, true)
                    && let Some(s) = &self.status
                {
                    let _ = s.try_send(StatusText::new(
                        Severity::Error,
                        format!("Parameters not saved: {e}"),
                    ));
                }
            }
        }
    }
}

fn serve(path: &Path, debounce: Duration, rx: &mpsc::Receiver<Job>, mut report: Report) {
    let mut pending: BTreeMap<&'static str, SaveEntry> = BTreeMap::new();
    let mut sched = Schedule::default();
    loop {
        let job = match sched.due {
            None => rx.recv().map_err(|_| mpsc::RecvTimeoutError::Disconnected),
            Some(d) => rx.recv_timeout(d.saturating_duration_since(Instant::now())),
        };
        match job {
            Ok(Job::Update(cfg, name)) => {
                let names = name.map(|n| [n]);
                for e in params::save_entries(&cfg, names.as_ref().map(|n| &n[..])) {
                    pending.insert(e.key, e);
                }
                sched.edited(Instant::now(), debounce);
            }
            Ok(Job::Now(reply)) => {
                let r = flush(path, &mut pending);
                report.outcome(&r);
                match r {
                    Ok(()) => sched.saved(),
                    Err(_) => sched.failed(Instant::now()),
                }
                let _ = reply.send(r);
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {
                let r = flush(path, &mut pending);
                report.outcome(&r);
                match r {
                    Ok(()) => sched.saved(),
                    Err(_) => sched.failed(Instant::now()),
                }
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                let r = flush(path, &mut pending);
                report.outcome(&r);
                return;
            }
        }
    }
}

/// Writes what is pending; on failure it stays pending (a later edit or retry
/// writes it with the rest).
fn flush(path: &Path, pending: &mut BTreeMap<&'static str, SaveEntry>) -> Result<(), String> {
    if pending.is_empty() {
        return Ok(());
    }
    let entries: Vec<SaveEntry> = pending.values().cloned().collect();
    write(path, &entries)?;
    pending.clear();
    tracing::info!(
        "saved {} parameter setting(s) to {}",
        entries.len(),
        path.display()
    );
    Ok(())
}

/// Edits `path` so that it holds `entries`, keeping everything else as it was.
pub fn write(path: &Path, entries: &[SaveEntry]) -> Result<(), String> {
    let text =
        match aero_bridge::small_file::read_text(path, aero_bridge::small_file::CONFIG_MAX_BYTES) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => String::new(),
            Err(e) => return Err(format!("cannot read {}: {e}", path.display())),
        };
    // A file we cannot parse is left alone rather than replaced.
    let mut doc: DocumentMut = text
        .parse()
        .map_err(|e| format!("cannot save to {}: {e}", path.display()))?;
    // New tables go after every table already there, in the order they are made.
    let mut next = max_position(doc.as_table()) + 1;
    for e in entries {
        apply(&mut doc, e, &mut next)?;
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
    }
    replace_file(path, doc.to_string().as_bytes(), |p, b| {
        std::fs::write(p, b)
    })
    .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// The file a write to `path` must change: `path`, or where its symlinks lead
/// (the link itself stays).
fn real_target(path: &Path) -> PathBuf {
    let mut p = path.to_path_buf();
    // A bounded walk: a symlink loop is left to fail at the write.
    for _ in 0..32 {
        match std::fs::read_link(&p) {
            Ok(next) => {
                p = match p.parent() {
                    Some(dir) if next.is_relative() => dir.join(next),
                    _ => next,
                }
            }
            Err(_) => break,
        }
    }
    p
}

/// Replaces the file at `path` (or its symlink's target) with `bytes`: written to
/// `TARGET.saving` by `write_tmp`, given the old file's permissions, renamed over
/// it. On failure the temporary file is removed and the old file is untouched.
fn replace_file(
    path: &Path,
    bytes: &[u8],
    write_tmp: impl FnOnce(&Path, &[u8]) -> std::io::Result<()>,
) -> std::io::Result<()> {
    let target = real_target(path);
    let mut tmp = target.as_os_str().to_owned();
    tmp.push(".saving");
    let tmp = PathBuf::from(tmp);
    let perms = std::fs::metadata(&target).ok().map(|m| m.permissions());
    let r = write_tmp(&tmp, bytes)
        .and_then(|()| match perms {
            Some(p) => std::fs::set_permissions(&tmp, p),
            None => Ok(()),
        })
        .and_then(|()| std::fs::rename(&tmp, &target));
    if r.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    r
}

fn to_item(v: &toml::Value) -> Result<Item, String> {
    Ok(match v {
        toml::Value::Float(f) => toml_edit::value(*f),
        toml::Value::Integer(i) => toml_edit::value(*i),
        toml::Value::Boolean(b) => toml_edit::value(*b),
        toml::Value::String(s) => toml_edit::value(s.as_str()),
        other => {
            // Arrays and tables: through their TOML text, so nested values keep
            // their types.
            let text = toml::to_string(&toml::Table::from_iter([("v".to_owned(), other.clone())]))
                .map_err(|e| e.to_string())?;
            let doc: DocumentMut = text.parse().map_err(|e| format!("{e}"))?;
            doc.as_table()
                .get("v")
                .cloned()
                .ok_or_else(|| "value vanished in conversion".to_string())?
        }
    })
}

fn max_position(t: &Table) -> isize {
    t.iter()
        .filter_map(|(_, i)| i.as_table())
        .map(|c| c.position().unwrap_or(0).max(max_position(c)))
        .fold(t.position().unwrap_or(0), isize::max)
}

/// The table at dotted `path`, made (implicitly) where missing.
fn table_mut<'a>(
    doc: &'a mut DocumentMut,
    path: &[&str],
    next: &mut isize,
) -> Result<&'a mut Table, String> {
    let mut t = doc.as_table_mut();
    for seg in path {
        let item = t.entry(seg).or_insert_with(|| {
            let mut new = Table::new();
            new.set_implicit(true);
            new.set_position(Some(*next));
            *next += 1;
            Item::Table(new)
        });
        t = item
            .as_table_mut()
            .ok_or_else(|| format!("cannot save: '{seg}' in the file is not a table"))?;
    }
    Ok(t)
}

fn apply(doc: &mut DocumentMut, e: &SaveEntry, next: &mut isize) -> Result<(), String> {
    let parts: Vec<&str> = e.key.split('.').collect();
    let (field, parents) = parts.split_last().ok_or("empty key")?;
    if let Some((table_key, whole)) = &e.table {
        let tparts: Vec<&str> = table_key.split('.').collect();
        let present = {
            let mut t = Some(doc.as_table());
            for seg in &tparts {
                t = t.and_then(|t| t.get(seg)).and_then(Item::as_table);
            }
            t.is_some()
        };
        if !present {
            let (last, up) = tparts.split_last().ok_or("empty key")?;
            let mut item = to_item(whole)?;
            if let Some(v) = item.as_inline_table().cloned() {
                item = Item::Table(v.into_table());
            }
            if let Some(t) = item.as_table_mut() {
                t.set_position(Some(*next));
                *next += 1;
            }
            table_mut(doc, up, next)?.insert(last, item);
            return Ok(());
        }
    }
    let t = table_mut(doc, parents, next)?;
    let new = to_item(&e.value)?;
    match t.get_mut(field).and_then(Item::as_value_mut) {
        // Keep the comment and spacing around the old value.
        Some(old) => {
            let decor = old.decor().clone();
            if let Ok(mut v) = new.into_value() {
                *v.decor_mut() = decor;
                *old = v;
            }
        }
        None => {
            t.insert(field, new);
        }
    }
    Ok(())
}

/// Applies the parameters saved in `path` (if it exists) over `cfg`. Returns the
/// new config and, for the log line, what changed (`NAME old -> new`).
pub fn load_saved(cfg: &DaemonConfig, path: &Path) -> Result<(DaemonConfig, Vec<String>), String> {
    let text =
        match aero_bridge::small_file::read_text(path, aero_bridge::small_file::CONFIG_MAX_BYTES) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok((cfg.clone(), vec![])),
            Err(e) => return Err(format!("cannot read {}: {e}", path.display())),
        };
    let next = cfg
        .overlay_toml(&text)
        .map_err(|e| format!("in saved parameters {}: {e}", path.display()))?;
    let before = params::param_defs(cfg);
    let after = params::param_defs(&next);
    let changed = before
        .iter()
        .zip(&after)
        .filter(|(b, a)| b.value != a.value)
        .map(|(b, a)| format!("{} {} -> {}", a.name, b.value, a.value))
        .collect();
    Ok((next, changed))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn temp(tag: &str) -> PathBuf {
        let n = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_nanos();
        std::env::temp_dir().join(format!("aero-saver-{tag}-{}-{n}.toml", std::process::id()))
    }

    const USER_FILE: &str = "\
# my rig
[controller]
k1 = 1.7   # tuned by hand
k2 = 9.0

[safety]
pitch_envelope_deg = 50.0 # stops at 55
";

    #[test]
    fn edits_keep_comments_layout_and_other_keys() {
        let path = temp("keep");
        std::fs::write(&path, USER_FILE).unwrap();
        let mut cfg = DaemonConfig::default().overlay_toml(USER_FILE).unwrap();
        cfg.controller.k2 = 12.5;
        cfg.ekf.identify = aero_model::ekf::Identify::None;
        let mut entries = params::save_entries(&cfg, Some(&["CTL_K2", "EKF_IDENT"]));
        entries.extend(params::save_entries(&cfg, Some(&["REF_P_AMP"])));
        write(&path, &entries).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(
            text.starts_with("# my rig\n[controller]\nk1 = 1.7   # tuned by hand\n"),
            "{text}"
        );
        assert!(text.contains("k2 = 12.5"), "{text}");
        assert!(
            text.contains("pitch_envelope_deg = 50.0 # stops at 55"),
            "{text}"
        );
        assert!(text.contains("identify = \"none\""), "{text}");
        let (safety, reference) = (text.find("[safety]"), text.find("[reference.pitch]"));
        assert!(
            safety.is_some() && reference.is_some() && safety < reference,
            "new tables go after the user's: {text}"
        );
        // The file reads back as the config that was saved.
        let back = DaemonConfig::default().overlay_toml(&text).unwrap();
        assert_eq!(back, cfg, "{text}");
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_broken_file_is_left_alone() {
        let path = temp("broken");
        std::fs::write(&path, "[controller\nk2 = ").unwrap();
        let cfg = DaemonConfig::default();
        let e = write(&path, &params::save_entries(&cfg, None)).unwrap_err();
        assert!(e.contains("cannot save"), "{e}");
        assert_eq!(
            std::fs::read_to_string(&path).unwrap(),
            "[controller\nk2 = "
        );
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn debounced_changes_land_once_and_load_back_with_what_changed() {
        let dir = temp("dir");
        let path = dir.join("aero").join("params.toml");
        let mut cfg = DaemonConfig::default();
        {
            let saver = Saver::start(path.clone(), Duration::from_millis(50), None).unwrap();
            for k2 in [10.0, 11.0, 12.0] {
                cfg.controller.k2 = k2;
                saver.changed(&cfg, "CTL_K2");
            }
            // Dropping the saver writes what is pending.
        }
        let (loaded, changed) = load_saved(&DaemonConfig::default(), &path).unwrap();
        assert_eq!(loaded.controller.k2, 12.0);
        assert_eq!(changed, vec!["CTL_K2 7 -> 12".to_string()], "{changed:?}");
        // PREFLIGHT_STORAGE: everything, now, with an answer.
        let saver = Saver::start(path.clone(), Duration::from_secs(3600), None).unwrap();
        cfg.controller.k1 = 2.5;
        let (tx, mut rx) = tokio::sync::oneshot::channel();
        saver.save_all(&cfg, tx);
        let answer = loop {
            match rx.try_recv() {
                Ok(a) => break a,
                Err(tokio::sync::oneshot::error::TryRecvError::Empty) => {
                    std::thread::sleep(Duration::from_millis(5))
                }
                Err(e) => panic!("{e}"),
            }
        };
        answer.unwrap();
        let (loaded, _) = load_saved(&DaemonConfig::default(), &path).unwrap();
        assert_eq!((loaded.controller.k1, loaded.controller.k2), (2.5, 12.0));
        drop(saver);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn a_save_comes_within_max_delay_of_the_first_edit_however_often_edits_come() {
        let t0 = Instant::now();
        let mut s = Schedule::default();
        // An edit every 100 ms for 10 s: each alone would push the write back.
        for i in 0..100 {
            let now = t0 + Duration::from_millis(100 * i);
            if s.due.is_some_and(|d| d <= now) {
                break;
            }
            s.edited(now, DEBOUNCE);
        }
        assert_eq!(s.due, Some(t0 + MAX_DELAY));
        // A lone edit still waits only the debounce.
        s.saved();
        let t1 = t0 + Duration::from_secs(60);
        s.edited(t1, DEBOUNCE);
        assert_eq!(s.due, Some(t1 + DEBOUNCE));
    }

    #[test]
    fn a_failed_save_is_said_to_the_ground_counted_and_kept_for_later() {
        let path = temp("fails");
        std::fs::write(&path, "[controller\nk2 = ").unwrap();
        let (tx, mut rx) = tokio::sync::mpsc::channel(8);
        let saver = Saver::start(path.clone(), Duration::from_millis(10), Some(tx)).unwrap();
        let mut cfg = DaemonConfig::default();
        cfg.controller.k2 = 12.0;
        saver.changed(&cfg, "CTL_K2");
        let t0 = Instant::now();
        let text = loop {
            match rx.try_recv() {
                Ok(t) => break t,
                Err(_) if t0.elapsed() < Duration::from_secs(15) => {
                    std::thread::sleep(Duration::from_millis(5))
                }
                Err(e) => panic!("no status text: {e}"),
            }
        };
        assert_eq!(text.severity, Severity::Error);
        assert!(
            text.text.starts_with("Parameters not saved: cannot save"),
            "{}",
            text.text
        );
        assert_eq!(saver.failures(), 1);
        // Once the file can be written again, the edit that failed lands.
        std::fs::write(&path, "").unwrap();
        drop(saver);
        let (loaded, _) = load_saved(&DaemonConfig::default(), &path).unwrap();
        assert_eq!(loaded.controller.k2, 12.0);
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_write_that_fails_halfway_leaves_the_file_and_no_temporary() {
        let path = temp("half");
        std::fs::write(&path, USER_FILE).unwrap();
        let r = replace_file(&path, b"[controller]\nk2 = 3.0\n", |p, b| {
            std::fs::write(p, &b[..5])?;
            Err(std::io::Error::other("No space left on device"))
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), USER_FILE);
        let mut tmp = path.clone().into_os_string();
        tmp.push(".saving");
        assert!(!Path::new(&tmp).exists(), "stray .saving left");
        let _ = std::fs::remove_file(&path);
    }

    #[test]
    fn a_symlinked_config_stays_a_symlink_and_the_file_keeps_its_mode() {
        use std::os::unix::fs::PermissionsExt;
        let dir = temp("link");
        std::fs::create_dir_all(dir.join("real")).unwrap();
        let target = dir.join("real").join("aero.toml");
        std::fs::write(&target, USER_FILE).unwrap();
        std::fs::set_permissions(&target, std::fs::Permissions::from_mode(0o600)).unwrap();
        let link = dir.join("aero.toml");
        std::os::unix::fs::symlink("real/aero.toml", &link).unwrap();
        let mut cfg = DaemonConfig::default().overlay_toml(USER_FILE).unwrap();
        cfg.controller.k2 = 12.5;
        write(&link, &params::save_entries(&cfg, Some(&["CTL_K2"]))).unwrap();
        let meta = std::fs::symlink_metadata(&link).unwrap();
        assert!(
            meta.file_type().is_symlink(),
            "the link was replaced by a file"
        );
        assert!(
            std::fs::read_to_string(&target)
                .unwrap()
                .contains("k2 = 12.5")
        );
        let mode = std::fs::metadata(&target).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
