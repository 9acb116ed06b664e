//! A file a person names on the command line (a config, a key, a passphrase, a
//! record, a sidecar, a sweep part), read with a bound: whole but never more than
//! a size, or line by line with no line longer than a length. `--config
//! /dev/zero` or a log passed by mistake is an error that says so, not a process
//! that eats the memory; a FIFO or a device is refused before it is opened (a
//! FIFO's open waits for a writer that may never come).

use std::io::Read;
use std::path::Path;

/// The most a config file may hold (one is a few KiB).
pub const CONFIG_MAX_BYTES: u64 = 1 << 20;
/// The most a signing key or passphrase file may hold.
pub const KEY_MAX_BYTES: u64 = 4096;

/// The longest line of a CSV that aero reads (a record's row or a sweep's run is
/// well under 1 KiB).
pub const LINE_MAX_BYTES: usize = 1 << 16;

/// Opens `path` for reading if it is a regular file (or a link to one).
pub fn open(path: &Path) -> std::io::Result<std::fs::File> {
    let m = std::fs::metadata(path)?;
    if !m.is_file() {
        use std::os::unix::fs::FileTypeExt;
        let t = m.file_type();
        let what = if t.is_fifo() {
            "a FIFO"
        } else if t.is_dir() {
            "a directory"
        } else if t.is_char_device() || t.is_block_device() {
            "a device"
        } else {
            "a socket"
        };
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("{what}, not a regular file: name the file itself"),
        ));
    }
    std::fs::File::open(path)
}

/// A reader that fails at a line longer than its bound, so a CSV reader above it
/// never holds more than that of one line.
pub struct BoundedLines<R> {
    inner: R,
    max: usize,
    /// Bytes since the last newline.
    run: usize,
    /// Lines ended so far.
    lines: u64,
}

impl<R> BoundedLines<R> {
    /// `inner`, with lines of at most `max` bytes (the newline not counted).
    pub fn new(inner: R, max: usize) -> Self {
        Self {
            inner,
            max,
            run: 0,
            lines: 0,
        }
    }
}

impl<R: Read> Read for BoundedLines<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        for &b in &buf[..n] {
            if b == b'\n' {
                self.run = 0;
                self.lines += 1;
            } else {
                self.run += 1;
                if self.run > self.max {
                    return Err(std::io::Error::new(
                        std::io::ErrorKind::InvalidData,
                        format!(
                            "line {} is longer than {} (is it the right file?)",
                            self.lines + 1,
                            size(self.max as u64)
                        ),
                    ));
                }
            }
        }
        Ok(n)
    }
}

/// [`open`], read through [`BoundedLines`] with lines of at most [`LINE_MAX_BYTES`].
pub fn open_lines(path: &Path) -> std::io::Result<BoundedLines<std::io::BufReader<std::fs::File>>> {
    Ok(BoundedLines::new(
        std::io::BufReader::new(open(path)?),
        LINE_MAX_BYTES,
    ))
}

/// The bytes of `path`, if it is a regular file holding at most `max` of them.
pub fn read(path: &Path, max: u64) -> std::io::Result<Vec<u8>> {
    let f = open(path)?;
    let mut bytes = Vec::new();
    f.take(max + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("larger than {} (is it the right file?)", size(max)),
        ));
    }
    Ok(bytes)
}

/// [`read`] as UTF-8 text.
pub fn read_text(path: &Path, max: u64) -> std::io::Result<String> {
    String::from_utf8(read(path, max)?)
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidData, "not UTF-8 text"))
}

fn size(bytes: u64) -> String {
    if bytes >= 1 << 20 {
        format!("{} MiB", bytes >> 20)
    } else {
        format!("{bytes} bytes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_device_a_fifo_or_a_directory_is_refused_before_it_is_opened() {
        let err = read(Path::new("/dev/zero"), 4096).unwrap_err();
        assert!(
            err.to_string().contains("a device, not a regular file"),
            "{err}"
        );
        let dir = std::env::temp_dir().join(format!("aero-small-fifo-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let err = read(&dir, 4096).unwrap_err();
        assert!(err.to_string().contains("a directory"), "{err}");
        let fifo = dir.join("fifo");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        if made.is_ok_and(|s| s.success()) {
            // Would block for ever in the open if it were tried.
            let err = read(&fifo, 4096).unwrap_err();
            assert!(
                err.to_string().contains("a FIFO, not a regular file"),
                "{err}"
            );
            assert!(open_lines(&fifo).is_err());
        }
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn a_line_longer_than_the_bound_fails_the_reader() {
        let text = format!("a,b\n1,2\n{}\n3,4\n", "x".repeat(100));
        let mut out = String::new();
        let err = BoundedLines::new(text.as_bytes(), 99)
            .read_to_string(&mut out)
            .unwrap_err();
        assert!(
            err.to_string().contains("line 3 is longer than 99 bytes"),
            "{err}"
        );
        let mut out = String::new();
        BoundedLines::new(text.as_bytes(), 100)
            .read_to_string(&mut out)
            .unwrap();
        assert_eq!(out, text);
    }

    #[test]
    fn a_large_file_is_refused_by_its_size_and_a_small_one_read() {
        let p = std::env::temp_dir().join(format!("aero-small-{}", std::process::id()));
        std::fs::write(&p, "x = 1\n").unwrap();
        assert_eq!(read_text(&p, 6).unwrap(), "x = 1\n");
        assert!(read_text(&p, 5).is_err(), "one byte over the bound");
        std::fs::write(&p, [0xff, 0xfe]).unwrap();
        assert!(read_text(&p, 10).unwrap_err().to_string().contains("UTF-8"));
        std::fs::remove_file(&p).ok();
    }
}
