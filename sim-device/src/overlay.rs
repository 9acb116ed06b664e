//! A TOML document merged over a config, key by key: how every command applies
//! `--config` files and flags over its defaults.

use serde::Serialize;

/// An error naming where a key of an older version (a dotted path: `link.hil.key`)
/// moved, if `doc` has one.
fn moved_keys(doc: &toml::Table, moved: &[(&str, &str)]) -> Result<(), String> {
    let has = |path: &str| {
        let mut table = doc;
        let mut keys = path.split('.').peekable();
        while let Some(key) = keys.next() {
            match (table.get(key), keys.peek()) {
                (Some(_), None) => return true,
                (Some(toml::Value::Table(t)), Some(_)) => table = t,
                _ => return false,
            }
        }
        false
    };
    match moved.iter().find(|(key, _)| has(key)) {
        Some((_, why)) => Err(why.to_string()),
        None => Ok(()),
    }
}

/// `text` (a TOML document) merged over `base` by [`merge_tables`], as a config
/// again; a key of an older version (`moved`) is an error made by `moved_error`.
/// Validating the result is the caller's.
pub fn overlay<T, E>(
    base: &T,
    text: &str,
    moved: &[(&str, &str)],
    moved_error: fn(String) -> E,
) -> Result<T, E>
where
    T: Serialize + serde::de::DeserializeOwned,
    E: From<toml::de::Error>,
{
    let overlay: toml::Table = toml::from_str(text)?;
    moved_keys(&overlay, moved).map_err(moved_error)?;
    let mut merged = toml::Table::try_from(base).expect("a config always serialises");
    merge_tables(&mut merged, overlay);
    Ok(toml::Value::Table(merged).try_into()?)
}

/// `overlay`'s keys set over `base`'s, recursing into tables (a reference shape
/// table, with `shape`, replaces the old one whole).
pub fn merge_tables(base: &mut toml::Table, overlay: toml::Table) {
    for (key, value) in overlay {
        match (base.get_mut(&key), value) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) if !o.contains_key("shape") => {
                merge_tables(b, o)
            }
            (_, v) => {
                base.insert(key, v);
            }
        }
    }
}

/// A TOML or wrong-key error on one line, the same for every command:
/// `line 2, column 1: …` for bad TOML, `[controller]: unknown field …` for a key
/// (the `toml` crate puts the table on a line of its own, and ends with a newline).
pub fn toml_error(e: &toml::de::Error) -> String {
    let message = e.message().trim();
    let text = e.to_string();
    let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
    let first = lines.next().unwrap_or("");
    if let Some(at) = first.strip_prefix("TOML parse error at ") {
        return format!("{at}: {message}");
    }
    let table = text
        .lines()
        .filter_map(|l| l.trim().strip_prefix("in `")?.strip_suffix('`'))
        .next_back();
    let message = message
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("in `"))
        .collect::<Vec<_>>()
        .join(" ");
    match table {
        Some(t) => format!("[{t}]: {message}"),
        None => message,
    }
}
