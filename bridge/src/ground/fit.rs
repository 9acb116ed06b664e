//! Status lines that fit the terminal they are redrawn on.
//!
//! A line is a list of [`Field`]s in the order they are shown, each with a rank
//! (what is dropped first when the width is short) and a compact text used below
//! [`COMPACT_BELOW`] columns. The last column is never written: a terminal that
//! wraps there would turn every redraw into a new line.

/// Below this many columns the compact texts are used.
pub const COMPACT_BELOW: usize = 80;
/// The width assumed when the terminal does not say.
pub const DEFAULT_COLUMNS: usize = 80;

/// One piece of a status line.
#[derive(Debug, Clone, PartialEq)]
pub struct Field {
    /// Lower ranks are kept longer (0: always, as far as it fits).
    pub rank: u8,
    pub full: String,
    pub compact: String,
}

impl Field {
    pub fn new(rank: u8, full: impl Into<String>, compact: impl Into<String>) -> Self {
        Self {
            rank,
            full: full.into(),
            compact: compact.into(),
        }
    }

    /// A field whose text is the same at every width.
    pub fn same(rank: u8, text: impl Into<String>) -> Self {
        let text = text.into();
        Self::new(rank, text.clone(), text)
    }
}

/// Columns a text takes on a terminal: one per character, none for combining
/// marks (the hat of `k̂`). Every character this crate prints is narrow.
pub fn width(s: &str) -> usize {
    s.chars()
        .filter(|c| !('\u{0300}'..='\u{036f}').contains(c))
        .count()
}

/// The fields that fit in `columns - 1`, best rank first, shown in their order.
pub fn fit(fields: &[Field], columns: usize) -> String {
    let budget = columns.saturating_sub(1);
    let compact = columns < COMPACT_BELOW;
    let sep = if compact { " " } else { "  " };
    fn pick(f: &Field, compact: bool) -> &str {
        if compact { &f.compact } else { &f.full }
    }
    let text = |f| pick(f, compact);
    let mut order: Vec<usize> = (0..fields.len()).collect();
    order.sort_by_key(|&i| fields[i].rank);
    let mut keep = vec![false; fields.len()];
    let mut used = 0;
    for i in order {
        let w = width(text(&fields[i]));
        let extra = if used == 0 { w } else { w + sep.len() };
        if used + extra <= budget {
            keep[i] = true;
            used += extra;
        }
    }
    let line = fields
        .iter()
        .zip(&keep)
        .filter(|(_, k)| **k)
        .map(|(f, _)| text(f))
        .collect::<Vec<_>>()
        .join(sep);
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
            Field::new(1, "θ +10.00° (ref +10.00°)", "θ+10.0/+10.0"),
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
        // 8 + 2 + 40 + 2 + 23 + 2 + 10 = 87 columns: at 80 the time (rank 3) goes.
        let line = fit(&fields(), 80);
        assert_eq!(line, "ARMED     θ +10.00° (ref +10.00°)  k̂pp 0.0137");
        assert_eq!(width(&line), 45);
        let compact = fit(&fields(), 30);
        assert_eq!(compact, "ARMED    t12 θ+10.0/+10.0");
        assert!(width(&fit(&fields(), 5)) <= 4);
        for cols in 1..120 {
            assert!(width(&fit(&fields(), cols)) < cols.max(1), "{cols}");
        }
    }
}
