//! Saving parameters off the control loop.
//!
//! An accepted PARAM_SET is handed to the saver, which writes it to the file a
//! little later on its own thread (debounced: a slider dragged in QGC is many sets
//! and one write). The file is edited, not rewritten: `toml_edit` changes the
//! values of the keys that changed and keeps everything else — the user's
//! comments, order and layout. The write goes to a temporary file renamed over
//! the old one, so a crash never leaves half a config.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use toml_edit::{DocumentMut, Item, Table};

use super::config::DaemonConfig;
use super::params::{self, SaveEntry};

/// How long the saver waits after the last change before writing.
pub const DEBOUNCE: Duration = Duration::from_millis(500);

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
}

impl Saver {
    /// Starts the saver thread for `path` (created on the first write if missing).
    pub fn start(path: PathBuf, debounce: Duration) -> std::io::Result<Self> {
        let (tx, rx) = mpsc::channel();
        let p = path.clone();
        let thread = std::thread::Builder::new()
            .name("aero-saver".into())
            .spawn(move || serve(&p, debounce, &rx))?;
        Ok(Self {
            path,
            tx: Some(tx),
            thread: Some(thread),
        })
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

fn serve(path: &Path, debounce: Duration, rx: &mpsc::Receiver<Job>) {
    let mut pending: BTreeMap<&'static str, SaveEntry> = BTreeMap::new();
    let mut due: Option<Instant> = None;
    loop {
        let job = match due {
            None => rx.recv().map_err(|_| mpsc::RecvTimeoutError::Disconnected),
            Some(d) => rx.recv_timeout(d.saturating_duration_since(Instant::now())),
        };
        match job {
            Ok(Job::Update(cfg, name)) => {
                let names = name.map(|n| [n]);
                for e in params::save_entries(&cfg, names.as_ref().map(|n| &n[..])) {
                    pending.insert(e.key, e);
                }
                due = Some(Instant::now() + debounce);
            }
            Ok(Job::Now(reply)) => {
                let r = flush(path, &mut pending);
                due = None;
                let _ = reply.send(r);
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {
                if let Err(e) = flush(path, &mut pending) {
                    tracing::warn!("{e}");
                }
                due = None;
            }
            Err(mpsc::RecvTimeoutError::Disconnected) => {
                if let Err(e) = flush(path, &mut pending) {
                    tracing::warn!("{e}");
                }
                return;
            }
        }
    }
}

fn flush(path: &Path, pending: &mut BTreeMap<&'static str, SaveEntry>) -> Result<(), String> {
    if pending.is_empty() {
        return Ok(());
    }
    let entries: Vec<SaveEntry> = std::mem::take(pending).into_values().collect();
    write(path, &entries)?;
    tracing::info!(
        "saved {} parameter setting(s) to {}",
        entries.len(),
        path.display()
    );
    Ok(())
}

/// Edits `path` so that it holds `entries`, keeping everything else as it was.
pub fn write(path: &Path, entries: &[SaveEntry]) -> Result<(), String> {
    let text = match std::fs::read_to_string(path) {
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
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".saving");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, doc.to_string())
        .and_then(|()| std::fs::rename(&tmp, path))
        .map_err(|e| format!("cannot write {}: {e}", path.display()))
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
    let text = match std::fs::read_to_string(path) {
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
            let saver = Saver::start(path.clone(), Duration::from_millis(50)).unwrap();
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
        let saver = Saver::start(path.clone(), Duration::from_secs(3600)).unwrap();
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
}
