//! Status lines that fit the terminal they are redrawn on.
//!
//! A line is a list of [`Field`]s in the order they are shown, each with a rank
//! (what is dropped first when the width is short), a full text and a compact one.
//! A field may be a [`Field::tail`] of the one before it (a reference after its
//! angle): written without a separator, and only beside it. The last column is
//! never written: a terminal that wraps there would turn every redraw into a new
//! line.

/// The width assumed when the terminal does not say.
pub const DEFAULT_COLUMNS: usize = 80;

/// One piece of a status line.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    /// Lower ranks are kept longer (0: always, as far as it fits).
    pub rank: u8,
    pub full: String,
    pub compact: String,
    /// Written right after the field before it, and dropped with it.
    pub tail: bool,
}

impl Field {
    pub fn new(rank: u8, full: impl Into<String>, compact: impl Into<String>) -> Self {
        Self {
            rank,
            full: full.into(),
            compact: compact.into(),
            tail: false,
        }
    }

    /// A field whose text is the same at every width.
    pub fn same(rank: u8, text: impl Into<String>) -> Self {
        let text = text.into();
        Self::new(rank, text.clone(), text)
    }

    /// A field joined to the one before it, kept only where that one is (and
    /// tried after it, whatever its rank).
    pub fn tail(rank: u8, full: impl Into<String>, compact: impl Into<String>) -> Self {
        Self {
            tail: true,
            ..Self::new(rank, full, compact)
        }
    }
}

/// Columns a text takes on a terminal: one per character, none for combining
/// marks (the hat of `k̂`). Every character this crate prints is narrow.
pub fn width(s: &str) -> usize {
    s.chars()
        .filter(|c| !('\u{0300}'..='\u{036f}').contains(c))
        .count()
}

/// A field's rank, or its head's where that is worse: a tail is tried after its head.
fn effective_rank(fields: &[Field], i: usize) -> u8 {
    let mut rank = fields[i].rank;
    let mut j = i;
    while fields[j].tail && j > 0 {
        j -= 1;
        rank = rank.max(fields[j].rank);
    }
    rank
}

/// Which fields fit in `budget` columns with the full or the compact texts.
fn keep(fields: &[Field], budget: usize, compact: bool) -> Vec<bool> {
    let sep = if compact { 1 } else { 2 };
    fn text(f: &Field, compact: bool) -> &str {
        if compact { &f.compact } else { &f.full }
    }
    let mut order: Vec<usize> = (0..fields.len()).collect();
    order.sort_by_key(|&i| effective_rank(fields, i));
    let mut keep = vec![false; fields.len()];
    let mut used = 0;
    // Once a field does not fit, none ranked below it is shown (a narrow one would
    // fit, but it would be shown over a better one).
    let mut worst_kept = u8::MAX;
    for i in order {
        let rank = effective_rank(fields, i);
        let head = fields[i].tail.then(|| i.checked_sub(1)).flatten();
        if rank > worst_kept || head.is_some_and(|h| !keep[h]) {
            continue;
        }
        let w = width(text(&fields[i], compact));
        let extra = if used == 0 || fields[i].tail {
            w
        } else {
            w + sep
        };
        if used + extra <= budget {
            keep[i] = true;
            used += extra;
        } else {
            worst_kept = rank;
        }
    }
    keep
}

/// The fields that fit in `columns - 1`, best rank first (none below one that
/// does not fit), shown in their order.
/// The full texts are used unless the compact ones keep a field they drop that
/// ranks above every field they keep and the compact ones drop.
pub fn fit(fields: &[Field], columns: usize) -> String {
    let budget = columns.saturating_sub(1);
    let full = keep(fields, budget, false);
    let short = keep(fields, budget, true);
    let mut order: Vec<usize> = (0..fields.len()).collect();
    order.sort_by_key(|&i| effective_rank(fields, i));
    let compact = order
        .iter()
        .find(|&&i| full[i] != short[i])
        .is_some_and(|&i| short[i]);
    let kept = if compact { short } else { full };
    let mut line = String::new();
    for (f, _) in fields.iter().zip(&kept).filter(|(_, k)| **k) {
        if !line.is_empty() && !f.tail {
            line.push_str(if compact { " " } else { "  " });
        }
        line.push_str(if compact { &f.compact } else { &f.full });
    }
    truncate(&line, budget)
}

/// The first `columns` columns of `s` (a line narrower than its first field).
fn truncate(s: &str, columns: usize) -> String {
    let mut out = String::new();
    let mut w = 0;
    for c in s.chars() {
        let cw = width(c.encode_utf8(&mut [0; 4]));
        if w + cw > columns {
            break;
        }
        w += cw;
        out.push(c);
    }
    out
}

/// The width of the terminal on `fd`, if it is one and says.
pub fn columns(fd: std::os::fd::RawFd) -> Option<usize> {
    // SAFETY: TIOCGWINSZ writes one `winsize` into the struct given; a bad or
    // non-terminal fd makes it fail, which is checked.
    let mut ws: libc::winsize = unsafe { std::mem::zeroed() };
    let ok = unsafe { libc::ioctl(fd, libc::TIOCGWINSZ, &mut ws) } == 0;
    (ok && ws.ws_col > 0).then_some(usize::from(ws.ws_col))
}

/// Clears the terminal's current line and puts the cursor at its start.
pub const CLEAR_LINE: &str = "\r\x1b[2K";

#[cfg(test)]
mod tests {
    use super::*;

    fn fields() -> Vec<Field> {
        vec![
            Field::same(0, "ARMED   "),
            Field::new(3, format!("t {:>38}", "12.5 s"), "t12"),
            Field::new(1, "θ +10.00°", "θ+10.0"),
            Field::tail(4, " (ref +10.00°)", "/+10.0"),
            Field::new(2, "k̂pp 0.0137", "kpp.0137"),
        ]
    }

    #[test]
    fn drops_the_worst_ranked_first_and_keeps_the_order() {
        let wide = fit(&fields(), 200);
        assert!(wide.starts_with("ARMED     t "), "{wide}");
        assert!(
            wide.ends_with("12.5 s  θ +10.00° (ref +10.00°)  k̂pp 0.0137"),
            "{wide}"
        );
        // 8 + 2 + 40 + 2 + 9 + 14 + 2 + 10 = 87 columns: at 87 the time (rank 3)
        // would go in full, which the compact texts keep: they are used.
        assert_eq!(fit(&fields(), 88), wide);
        assert_eq!(fit(&fields(), 87), "ARMED    t12 θ+10.0/+10.0 kpp.0137");
        // The compact texts keep the time (rank 3) down to 29 columns.
        assert_eq!(fit(&fields(), 29), "ARMED    t12 θ+10.0 kpp.0137");
        assert_eq!(fit(&fields(), 28), "ARMED    θ+10.0 kpp.0137");
        // Where the full texts keep as much, they are used.
        let two = [Field::same(0, "STATE"), Field::new(1, "full", "f")];
        assert_eq!(fit(&two, 20), "STATE  full");
        assert_eq!(fit(&two, 11), "STATE f");
        assert!(width(&fit(&fields(), 5)) <= 4);
        for cols in 1..120 {
            assert!(width(&fit(&fields(), cols)) < cols.max(1), "{cols}");
        }
    }

    #[test]
    fn a_tail_shows_only_beside_its_head() {
        let f = vec![
            Field::same(0, "STATE"),
            Field::new(2, "head", "head"),
            Field::tail(1, "+tail", "+tail"),
        ];
        assert_eq!(fit(&f, 100), "STATE  head+tail");
        assert_eq!(fit(&f, 12), "STATE  head");
        // Too narrow for the head: its tail, though it would fit, is not shown alone.
        assert_eq!(fit(&f, 10), "STATE");
    }
}
