//! Module cycles in a crate's source: a light scan, not a compiler's view, enough to
//! catch a new upward `use`.
//!
//! Every module's children must form a DAG: a file that names `crate::a::b::…`,
//! `super::…` or `self::…` adds an edge from its own module's ancestor-sibling to the
//! target's, at the level where their paths part. A module naming its own ancestor
//! (its parent's items, the re-exports there) or its own descendant adds none: a parent
//! wires its children, and a child may use what the parent defines. Comments and
//! `#[cfg(test)]` items are left out (a test may reach anywhere).

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// A module path below the crate root (`["rig", "link", "port"]`).
type ModPath = Vec<String>;

/// One module-level dependency: `from` names `to`, first seen in `file`.
#[derive(Debug, Clone)]
struct Edge {
    file: PathBuf,
}

/// What the scan found: the edges at each level, for a test to check it saw some.
#[derive(Debug, Default)]
pub struct Graph {
    /// Parent module → its children's edges (child → children it names, with where).
    levels: BTreeMap<ModPath, BTreeMap<String, BTreeMap<String, Edge>>>,
}

impl Graph {
    /// Scans every `.rs` file under `src` (a crate's `src/`).
    pub fn scan(src: &Path) -> Graph {
        let mut all = Vec::new();
        files(src, &mut all);
        let modules: BTreeSet<ModPath> = all.iter().map(|p| module_of(src, p)).collect();
        let mut g = Graph::default();
        for p in &all {
            let from = module_of(src, p);
            let text = code(&std::fs::read_to_string(p).expect("a readable source file"));
            for path in paths(&text, &from) {
                let Some(to) = (1..=path.len())
                    .rev()
                    .map(|n| path[..n].to_vec())
                    .find(|m| modules.contains(m))
                else {
                    continue;
                };
                g.add(&from, &to, p.strip_prefix(src).unwrap_or(p));
            }
        }
        g
    }

    fn add(&mut self, from: &ModPath, to: &ModPath, file: &Path) {
        let common = from.iter().zip(to).take_while(|(a, b)| a == b).count();
        if common == from.len() || common == to.len() {
            return;
        }
        self.levels
            .entry(from[..common].to_vec())
            .or_default()
            .entry(from[common].clone())
            .or_default()
            .entry(to[common].clone())
            .or_insert_with(|| Edge {
                file: file.to_owned(),
            });
    }

    /// The edges among the children of `parent` (`"a -> b"`), for a test to check
    /// that the scan saw the uses it should.
    pub fn edges_under(&self, parent: &[&str]) -> Vec<String> {
        let key: ModPath = parent.iter().map(|s| s.to_string()).collect();
        self.levels
            .get(&key)
            .into_iter()
            .flatten()
            .flat_map(|(a, tos)| tos.keys().map(move |b| format!("{a} -> {b}")))
            .collect()
    }

    /// Every cycle found, one line each, naming the parent, the path round and the
    /// file behind each step (empty: none).
    pub fn cycles(&self) -> Vec<String> {
        self.cycles_under(&[])
    }

    /// [`Graph::cycles`] among the modules at or below `root`.
    pub fn cycles_under(&self, root: &[&str]) -> Vec<String> {
        let mut found = Vec::new();
        let mut seen: BTreeSet<BTreeSet<String>> = BTreeSet::new();
        let below = |parent: &ModPath| {
            parent.len() >= root.len() && parent.iter().zip(root).all(|(a, b)| a == b)
        };
        for (parent, edges) in self.levels.iter().filter(|(p, _)| below(p)) {
            for start in edges.keys() {
                let mut path = vec![start.clone()];
                if back(edges, start, start, &mut path) {
                    let members: BTreeSet<String> = path.iter().cloned().collect();
                    if !seen.insert(members) {
                        continue;
                    }
                    let steps: Vec<String> = path
                        .windows(2)
                        .map(|w| format!("{} ({})", w[1], edges[&w[0]][&w[1]].file.display()))
                        .collect();
                    let at: String = parent.iter().map(|m| format!("::{m}")).collect();
                    found.push(format!("in crate{at}: {start} -> {}", steps.join(" -> ")));
                }
            }
        }
        found
    }
}

/// Depth-first search for a path from `at` back to `start`.
fn back(
    edges: &BTreeMap<String, BTreeMap<String, Edge>>,
    start: &str,
    at: &str,
    path: &mut Vec<String>,
) -> bool {
    for next in edges.get(at).into_iter().flat_map(|m| m.keys()) {
        if next == start {
            path.push(next.clone());
            return true;
        }
        if !path.contains(next) {
            path.push(next.clone());
            if back(edges, start, next, path) {
                return true;
            }
            path.pop();
        }
    }
    false
}

fn files(dir: &Path, out: &mut Vec<PathBuf>) {
    let mut entries: Vec<PathBuf> = std::fs::read_dir(dir)
        .expect("a readable source directory")
        .map(|e| e.expect("a directory entry").path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            files(&p, out);
        } else if p.extension().is_some_and(|x| x == "rs")
            // A test module in a file of its own (`#[cfg(test)] mod tests;`) is a
            // test, which may reach anywhere, as an inline one is.
            && p.file_name().is_some_and(|n| n != "tests.rs")
        {
            out.push(p);
        }
    }
}

/// `src/a/b.rs` and `src/a/b/mod.rs` are `a::b`; `src/lib.rs` is the root.
fn module_of(src: &Path, file: &Path) -> ModPath {
    let rel = file.strip_prefix(src).expect("a file under src");
    let mut parts: Vec<String> = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    let last = parts.pop().unwrap_or_default();
    let stem = last.trim_end_matches(".rs");
    if !matches!(stem, "mod" | "lib" | "main") {
        parts.push(stem.to_owned());
    }
    parts
}

/// The source without comments and `#[cfg(test)]` items.
pub fn code(text: &str) -> String {
    let mut out = String::new();
    let mut skip_depth: Option<i32> = None;
    let mut depth = 0;
    let mut pending_test = false;
    for line in text.lines() {
        let l = line.trim_start();
        if l.starts_with("//") {
            continue;
        }
        if l.starts_with("#[cfg(test)]") {
            pending_test = true;
            continue;
        }
        let opens = l.matches('{').count() as i32;
        let closes = l.matches('}').count() as i32;
        if pending_test && skip_depth.is_none() {
            skip_depth = Some(depth);
            pending_test = false;
        }
        depth += opens - closes;
        match skip_depth {
            Some(d) if depth <= d && (opens > 0 || closes > 0 || l.ends_with(';')) => {
                skip_depth = None;
            }
            Some(_) => {}
            None => {
                let kept = line.split(" //").next().unwrap_or(line);
                out.push_str(kept);
                out.push('\n');
            }
        }
    }
    out
}

fn is_ident(c: char) -> bool {
    c.is_alphanumeric() || c == '_'
}

/// Every path the code names from `crate::`, `super::` or `self::`, as absolute
/// segments (use-trees expanded: `super::{a, b::C}` is two).
fn paths(text: &str, module: &ModPath) -> Vec<ModPath> {
    let mut out = Vec::new();
    let bytes: Vec<char> = text.chars().collect();
    let mut i = 0;
    while i < bytes.len() {
        let boundary = i == 0 || !is_ident(bytes[i - 1]);
        if boundary && bytes[i].is_alphabetic() {
            let word: String = bytes[i..].iter().take_while(|c| is_ident(**c)).collect();
            let after = i + word.chars().count();
            let next_is_path = bytes.get(after) == Some(&':') && bytes.get(after + 1) == Some(&':');
            let base = match word.as_str() {
                "crate" if next_is_path => Some((Vec::new(), after)),
                "self" if next_is_path => Some((module.clone(), after)),
                "super" if next_is_path => {
                    // `a/b.rs` and `a/b/mod.rs` are both `a::b`: `super` is `a`.
                    let mut base = module[..module.len().saturating_sub(1)].to_vec();
                    let mut at = after;
                    while text_at(&bytes, at + 2, "super::") {
                        base.pop();
                        at += 2 + 5;
                    }
                    Some((base, at))
                }
                _ => None,
            };
            if let Some((base, at)) = base {
                let mut pos = at + 2;
                tree(&bytes, &mut pos, base, &mut out);
                i = pos.max(i + 1);
                continue;
            }
            i = after;
            continue;
        }
        i += 1;
    }
    out
}

fn text_at(s: &[char], at: usize, what: &str) -> bool {
    what.chars()
        .enumerate()
        .all(|(k, c)| s.get(at + k) == Some(&c))
}

fn skip_ws(s: &[char], pos: &mut usize) {
    while s.get(*pos).is_some_and(|c| c.is_whitespace()) {
        *pos += 1;
    }
}

/// Parses a use-tree (or a plain path) at `pos`, pushing every full path.
fn tree(s: &[char], pos: &mut usize, mut prefix: ModPath, out: &mut Vec<ModPath>) {
    loop {
        skip_ws(s, pos);
        if s.get(*pos) == Some(&'{') {
            *pos += 1;
            loop {
                skip_ws(s, pos);
                match s.get(*pos) {
                    Some('}') => {
                        *pos += 1;
                        return;
                    }
                    Some(',') => *pos += 1,
                    None => return,
                    _ => {
                        let before = *pos;
                        tree(s, pos, prefix.clone(), out);
                        // `as x`, `*`: skip to the next separator.
                        while s.get(*pos).is_some_and(|c| !matches!(c, ',' | '}')) {
                            *pos += 1;
                        }
                        if *pos == before {
                            *pos += 1;
                        }
                    }
                }
            }
        }
        let word: String = s[*pos..].iter().take_while(|c| is_ident(**c)).collect();
        if word.is_empty() {
            out.push(prefix);
            return;
        }
        *pos += word.chars().count();
        if word != "self" {
            prefix.push(word);
        }
        if text_at(s, *pos, "::") {
            *pos += 2;
        } else {
            out.push(prefix);
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(p: &[&str]) -> ModPath {
        p.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn use_trees_expand_and_super_climbs_from_a_file_or_a_mod_rs() {
        let code = "use super::{a, b::{C, d::E}};\nuse crate::x::y as z;\nfn f() { self::g::h(); }";
        let got = paths(code, &m(&["p", "q"]));
        assert_eq!(
            got,
            vec![
                m(&["p", "a"]),
                m(&["p", "b", "C"]),
                m(&["p", "b", "d", "E"]),
                m(&["x", "y"]),
                m(&["p", "q", "g", "h"]),
            ]
        );
        assert_eq!(
            paths("use super::super::a;", &m(&["p", "q", "r"])),
            vec![m(&["p", "a"])]
        );
    }

    #[test]
    fn a_cycle_between_siblings_is_found_and_a_parent_child_use_is_not() {
        let mut g = Graph::default();
        let f = Path::new("f.rs");
        g.add(&m(&["link", "port"]), &m(&["link", "spi", "report"]), f);
        g.add(&m(&["link", "spi", "port"]), &m(&["link", "port"]), f);
        g.add(&m(&["link", "spi"]), &m(&["link"]), f);
        g.add(&m(&["link"]), &m(&["link", "spi"]), f);
        let cycles = g.cycles();
        assert_eq!(cycles.len(), 1, "{cycles:?}");
        assert!(cycles[0].starts_with("in crate::link: "), "{cycles:?}");
        g.levels.clear();
        g.add(&m(&["link", "spi", "port"]), &m(&["link", "port"]), f);
        assert!(g.cycles().is_empty());
    }

    #[test]
    fn comments_and_test_modules_are_left_out() {
        let text = "use crate::a;\n// use crate::b;\nfn f() {} // crate::c\n#[cfg(test)]\nmod tests {\n    use crate::d;\n}\nuse crate::e;\n";
        let got = paths(&code(text), &m(&["z"]));
        assert_eq!(got, vec![m(&["a"]), m(&["e"])]);
    }
}
