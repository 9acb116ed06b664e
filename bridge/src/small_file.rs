//! A file a person names on the command line (a config, a key, a passphrase), read
//! whole but never more than a bound: `--config /dev/zero` or a log passed by
//! mistake is an error that says so, not a process that eats the memory.

use std::io::Read;
use std::path::Path;

/// The most a config file may hold (one is a few KiB).
pub const CONFIG_MAX_BYTES: u64 = 1 << 20;
/// The most a signing key or passphrase file may hold.
pub const KEY_MAX_BYTES: u64 = 4096;

/// The bytes of `path`, if it holds at most `max` of them.
pub fn read(path: &Path, max: u64) -> std::io::Result<Vec<u8>> {
    let f = std::fs::File::open(path)?;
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
    fn an_endless_file_is_refused_by_its_size_and_a_small_one_read() {
        let err = read(Path::new("/dev/zero"), 4096).unwrap_err();
        assert!(err.to_string().contains("larger than 4096 bytes"), "{err}");
        let p = std::env::temp_dir().join(format!("aero-small-{}", std::process::id()));
        std::fs::write(&p, "x = 1\n").unwrap();
        assert_eq!(read_text(&p, 6).unwrap(), "x = 1\n");
        assert!(read_text(&p, 5).is_err(), "one byte over the bound");
        std::fs::write(&p, [0xff, 0xfe]).unwrap();
        assert!(read_text(&p, 10).unwrap_err().to_string().contains("UTF-8"));
        std::fs::remove_file(&p).ok();
    }
}
