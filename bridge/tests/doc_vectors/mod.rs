//! Test vectors written in the docs, one a line: `PREFIX NAME KIND: VALUE`
//! (`vector hello serial: 7E 01 …` in docs/protocol.md, `quanser reset mosi: …`
//! in docs/quanser.md). Shared by the tests that check our codecs against them.

/// The `(NAME, VALUE)` of each `PREFIX NAME KIND: VALUE` line of `doc` whose kind
/// is `kind`, the value trimmed.
pub fn doc_vectors(doc: &str, prefix: &str, kind: &str) -> Vec<(String, String)> {
    doc.lines()
        .filter_map(|l| l.trim().strip_prefix(prefix)?.strip_prefix(' '))
        .filter_map(|l| {
            let (head, value) = l.split_once(':')?;
            let mut head = head.split_whitespace();
            let (name, k) = (head.next()?, head.next()?);
            (k == kind).then(|| (name.to_owned(), value.trim().to_owned()))
        })
        .collect()
}
