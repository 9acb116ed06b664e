//! A real pseudo-terminal for the tests of what `aero` draws on a terminal: the
//! child gets the pty as its controlling terminal (so a resize sends it SIGWINCH,
//! as a terminal emulator's does) and everything it writes is collected.

use std::fs::File;
use std::io::Read;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::os::unix::process::CommandExt;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};

/// A child running on a pty of a given size.
pub struct PtyChild {
    pub child: Child,
    master: OwnedFd,
    output: Arc<Mutex<Vec<u8>>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

fn winsize(cols: u16) -> libc::winsize {
    libc::winsize {
        ws_row: 24,
        ws_col: cols,
        ws_xpixel: 0,
        ws_ypixel: 0,
    }
}

impl PtyChild {
    /// Starts `cmd` with stdin, stdout and stderr on a new pty `cols` wide.
    pub fn spawn(mut cmd: Command, cols: u16) -> PtyChild {
        let (mut master, mut slave) = (0, 0);
        let ws = winsize(cols);
        // SAFETY: openpty writes two descriptors; the name and termios are not asked for.
        let r = unsafe {
            libc::openpty(
                &mut master,
                &mut slave,
                std::ptr::null_mut(),
                std::ptr::null(),
                &ws,
            )
        };
        assert_eq!(r, 0, "openpty: {}", std::io::Error::last_os_error());
        // SAFETY: both were just opened and are owned here only.
        let (master, slave) =
            unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
        let io = |fd: &OwnedFd| Stdio::from(fd.try_clone().expect("dup the pty"));
        cmd.stdin(io(&slave)).stdout(io(&slave)).stderr(io(&slave));
        // SAFETY: only async-signal-safe calls between fork and exec.
        unsafe {
            cmd.pre_exec(|| {
                if libc::setsid() < 0 || libc::ioctl(0, libc::TIOCSCTTY, 0) < 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = cmd
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {cmd:?}: {e}"));
        drop(slave);
        let output = Arc::new(Mutex::new(Vec::new()));
        let mut file = File::from(master.try_clone().expect("dup the pty master"));
        let reader = {
            let output = output.clone();
            std::thread::spawn(move || {
                let mut buf = [0u8; 4096];
                // EIO once the child and its descendants have closed the pty.
                while let Ok(n) = file.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    output.lock().unwrap().extend_from_slice(&buf[..n]);
                }
            })
        };
        PtyChild {
            child,
            master,
            output,
            reader: Some(reader),
        }
    }

    /// Everything written so far.
    pub fn output(&self) -> Vec<u8> {
        self.output.lock().unwrap().clone()
    }

    /// Resizes the terminal: the kernel sends SIGWINCH to the child.
    pub fn resize(&self, cols: u16) {
        let ws = winsize(cols);
        // SAFETY: TIOCSWINSZ reads one winsize.
        let r = unsafe { libc::ioctl(self.master.as_raw_fd(), libc::TIOCSWINSZ, &ws) };
        assert_eq!(r, 0, "TIOCSWINSZ: {}", std::io::Error::last_os_error());
    }

    /// Waits (patiently) until `pred` holds for the output so far; panics with the
    /// output after `timeout`.
    pub fn wait_for(&self, what: &str, timeout: std::time::Duration, pred: impl Fn(&str) -> bool) {
        let end = std::time::Instant::now() + timeout;
        loop {
            let out = String::from_utf8_lossy(&self.output()).into_owned();
            if pred(&out) {
                return;
            }
            assert!(
                std::time::Instant::now() < end,
                "no {what} within {timeout:?}; the terminal shows:\n{out}"
            );
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    }

    /// SIGTERM, then everything the child wrote.
    pub fn stop(mut self) -> Vec<u8> {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let _ = self.child.wait();
        if let Some(r) = self.reader.take() {
            let _ = r.join();
        }
        self.output()
    }
}

impl Drop for PtyChild {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// What a terminal was sent, cut where a line is redrawn (`\r` + erase-line).
#[derive(Debug)]
pub struct Screen {
    /// Redraws that did not end their line: the status updates.
    pub updates: Vec<String>,
    /// Lines that ended (`\n`): log lines, texts, the summary.
    pub lines: Vec<String>,
}

/// Columns a text takes (combining marks take none; everything aero prints is narrow).
pub fn columns(s: &str) -> usize {
    s.chars()
        .filter(|c| !('\u{0300}'..='\u{036f}').contains(c))
        .count()
}

/// Splits `raw` at each `\r\x1b[2K`; colour codes (`\x1b[…m`) are dropped first.
pub fn screen(raw: &[u8]) -> Screen {
    let text = strip_colours(&String::from_utf8_lossy(raw));
    let mut s = Screen {
        updates: vec![],
        lines: vec![],
    };
    for (i, piece) in text.split("\r\x1b[2K").enumerate() {
        // The pty turns `\n` into `\r\n`.
        let piece = piece.replace("\r\n", "\n");
        if i == 0 {
            // Before the first redraw: plain lines (a banner).
            s.lines.extend(piece.lines().map(str::to_owned));
            continue;
        }
        match piece.strip_suffix('\n') {
            Some(line) => s.lines.extend(line.split('\n').map(str::to_owned)),
            None => s.updates.push(piece),
        }
    }
    s
}

fn strip_colours(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    let mut rest = s;
    while let Some(i) = rest.find("\x1b[") {
        out.push_str(&rest[..i]);
        let after = &rest[i + 2..];
        let end = after
            .find(|c: char| !(c.is_ascii_digit() || c == ';'))
            .unwrap_or(after.len());
        if after[end..].starts_with('m') {
            rest = &after[end + 1..];
        } else {
            // Not a colour (the erase-line): kept.
            out.push_str("\x1b[");
            rest = after;
        }
    }
    out.push_str(rest);
    out
}
