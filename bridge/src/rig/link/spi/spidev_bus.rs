//! `spi:/dev/spidevB.C`: the panel on a Linux spidev node, SPI mode 2 (CPOL 1, CPHA 0),
//! MSB first, 8-bit words, one full-duplex message per transaction: one transfer, or
//! with `link.quanser.byte_gap_us` one transfer a byte with that pause after each but
//! the last, chip select held low throughout (one `SPI_IOC_MESSAGE`).

use std::io;
use std::path::Path;
use std::time::Duration;

use super::{BusResult, Frame, SpiBus, TRANSACTION_LEN};

/// The pause after each byte's segment (µs): `gap_us`, but none after the last, where
/// chip select goes high at once.
pub fn byte_gaps(gap_us: u16) -> [u16; TRANSACTION_LEN] {
    std::array::from_fn(|i| if i + 1 < TRANSACTION_LEN { gap_us } else { 0 })
}

/// Why a spidev node cannot be opened, said for a user at the board.
fn open_error(path: &Path, e: io::Error) -> io::Error {
    let hint = match e.kind() {
        io::ErrorKind::NotFound => {
            "no such device node: enable SPI (Raspberry Pi: `dtparam=spi=on` in config.txt) \
             and check `ls /dev/spidev*`"
        }
        io::ErrorKind::PermissionDenied => {
            "permission denied: add the user to the `spi` group (or a udev rule) and log in again"
        }
        _ => "is it a spidev node?",
    };
    io::Error::new(e.kind(), format!("{}: {e} ({hint})", path.display()))
}

/// The host's end of the panel's SPI bus on Linux.
#[cfg(target_os = "linux")]
#[derive(Debug)]
pub struct SpidevBus {
    dev: spidev::Spidev,
    gap_us: u16,
}

#[cfg(target_os = "linux")]
impl SpidevBus {
    /// Opens and configures `path` at `hz`, with `gap_us` after each byte but the last.
    pub fn open(path: &Path, hz: u32, gap_us: u16) -> io::Result<SpidevBus> {
        use spidev::{SpiModeFlags, Spidev, SpidevOptions};
        let mut dev = Spidev::open(path).map_err(|e| open_error(path, e))?;
        let options = SpidevOptions::new()
            .bits_per_word(8)
            .max_speed_hz(hz)
            .lsb_first(false)
            .mode(SpiModeFlags::SPI_MODE_2)
            .build();
        dev.configure(&options).map_err(|e| {
            io::Error::new(
                e.kind(),
                format!("{}: cannot set SPI mode 2 at {hz} Hz: {e}", path.display()),
            )
        })?;
        Ok(SpidevBus { dev, gap_us })
    }
}

#[cfg(target_os = "linux")]
impl SpiBus for SpidevBus {
    /// The kernel clocks the whole transaction in one ioctl; there is no answer to wait
    /// for, so `timeout` does not apply.
    fn transfer(&mut self, mosi: &Frame, miso: &mut Frame, _timeout: Duration) -> BusResult {
        if self.gap_us == 0 {
            let mut t = spidev::SpidevTransfer::read_write(mosi, miso);
            self.dev.transfer(&mut t)?;
            return Ok(());
        }
        // One segment a byte, on the stack: `cs_change` 0 keeps chip select low from
        // one segment to the next, and `delay_usecs` is the pause after a segment.
        let delays = byte_gaps(self.gap_us);
        let mut bytes = mosi.iter().zip(miso.iter_mut());
        let mut segments: [spidev::SpidevTransfer; TRANSACTION_LEN] = std::array::from_fn(|i| {
            let (tx, rx) = bytes.next().expect("one byte a segment");
            let mut t = spidev::SpidevTransfer::read_write(
                std::slice::from_ref(tx),
                std::slice::from_mut(rx),
            );
            t.delay_usecs = delays[i];
            t
        });
        self.dev.transfer_multiple(&mut segments)?;
        Ok(())
    }
}

/// Not Linux: there is no spidev.
#[cfg(not(target_os = "linux"))]
#[derive(Debug)]
pub struct SpidevBus;

#[cfg(not(target_os = "linux"))]
impl SpidevBus {
    /// Always fails: spidev is Linux's.
    pub fn open(path: &Path, _hz: u32, _gap_us: u16) -> io::Result<SpidevBus> {
        Err(io::Error::new(
            io::ErrorKind::Unsupported,
            format!(
                "{}: spi: links need Linux spidev (this build is not for Linux)",
                path.display()
            ),
        ))
    }
}

#[cfg(not(target_os = "linux"))]
impl SpiBus for SpidevBus {
    fn transfer(&mut self, _: &Frame, _: &mut Frame, _: Duration) -> BusResult {
        Err(super::BusError::Io(io::ErrorKind::Unsupported.into()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_missing_node_says_what_to_do() {
        let e = SpidevBus::open(Path::new("/dev/spidev-none.9"), 1_000_000, 0).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("/dev/spidev-none.9") && msg.contains("enable SPI"),
            "{msg}"
        );
    }

    #[test]
    fn a_byte_gap_follows_every_byte_but_the_last() {
        let gaps = byte_gaps(12);
        assert!(gaps[..TRANSACTION_LEN - 1].iter().all(|&g| g == 12));
        assert_eq!(gaps[TRANSACTION_LEN - 1], 0);
    }
}
