//! `aero run --record` on a disk that fills (a 256 KiB tmpfs with 60 KiB left):
//! the header and the rows before the failure stay, whole and in order, and the
//! run says what went wrong. Needs `mount` (root); said and skipped without it.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use aero_tests::procs::{Proc, scratch};

struct Mounted<'a>(&'a Path);

impl Drop for Mounted<'_> {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.0).status();
    }
}

#[test]
fn a_disk_that_fills_keeps_the_records_header_and_first_rows() {
    let dir = scratch("record-full-disk");
    let mnt = dir.join("mnt");
    std::fs::create_dir_all(&mnt).unwrap();
    let mounted = Command::new("mount")
        .args(["-t", "tmpfs", "-o", "size=256k", "tmpfs"])
        .arg(&mnt)
        .status()
        .is_ok_and(|s| s.success());
    if !mounted {
        eprintln!("skipped: cannot mount a tmpfs here (not root?)");
        return;
    }
    let _unmount = Mounted(&mnt);
    std::fs::write(mnt.join("filler"), vec![0u8; 196 * 1024]).unwrap();
    let record = mnt.join("r.csv");
    let out = Proc::spawn(
        "aero",
        &[
            "run",
            "--quiet",
            "--json",
            "--shared",
            "off",
            "--no-mavlink",
            "--no-save",
            "--duration",
            "3",
            "--record",
            record.to_str().unwrap(),
        ],
    )
    .wait(Duration::from_secs(120));
    assert!(
        !out.success,
        "a failed record must fail the run: {}",
        out.stdout
    );
    let summary = out.json();
    assert!(summary["record_error"].is_string(), "{summary}");
    let text = std::fs::read_to_string(&record).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("a header").split(',').collect();
    assert_eq!(header[0], "t", "{header:?}");
    let sample = header.iter().position(|h| *h == "sample").unwrap();
    let rows: Vec<u64> = lines
        .map(|l| l.split(',').nth(sample).unwrap().parse().unwrap())
        .collect();
    assert!(!rows.is_empty(), "no row kept");
    assert!(text.ends_with('\n'), "the last row is cut");
    assert!(
        rows.iter().enumerate().all(|(i, s)| *s == i as u64 + 1),
        "the rows kept are not the first ones in order: from {:?}",
        rows.first()
    );
    assert_eq!(
        Some(rows.len() as u64),
        summary["records_written"].as_u64(),
        "{summary}"
    );
    assert!(summary["records_dropped"].as_u64() > Some(0), "{summary}");
}
