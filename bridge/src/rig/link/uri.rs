//! Link URIs: the one place where `serial:…`, `can:…`, `udp:…`, `spi:…`, `spi-sim:…`,
//! `hil:…` and `sim` are parsed.

use std::fmt;
use std::str::FromStr;

use crate::rig::proto::can::{CanConfig, CanConfigError, DEFAULT_BASE_ID};

/// The baud rate when a `serial:` URI names none.
pub const DEFAULT_BAUD: u32 = 921_600;

/// Where the rig is.
///
/// ```
/// use aero_bridge::rig::link::LinkUri;
/// let uri: LinkUri = "serial:/dev/ttyUSB0?baud=115200".parse().unwrap();
/// assert_eq!(uri, LinkUri::Serial { path: "/dev/ttyUSB0".into(), baud: 115_200 });
/// assert_eq!(uri.to_string(), "serial:/dev/ttyUSB0?baud=115200");
/// let err = "foo:bar".parse::<LinkUri>().unwrap_err();
/// assert_eq!(err.to_string(), "unknown scheme `foo` (expected serial:, can:, udp:, spi:, spi-sim:, hil: or sim)");
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub enum LinkUri {
    /// `serial:PATH[?baud=N]`: a tty (USB-serial adapter, UART, or a pty), 8N1, no flow
    /// control.
    Serial {
        /// The device path.
        path: String,
        /// Baud rate (default [`DEFAULT_BAUD`]).
        baud: u32,
    },
    /// `can:IFACE[?id=BASE]`: a SocketCAN interface; `BASE` in hex (`0x100`) or decimal.
    Can {
        /// The interface name, e.g. `can0`.
        interface: String,
        /// The device's identifiers.
        config: CanConfig,
    },
    /// `udp:HOST:PORT`: the host sends to (and the device binds) this address.
    Udp {
        /// Host name or IP address (IPv6 in brackets: `udp:[::1]:9000`).
        host: String,
        /// UDP port.
        port: u16,
    },
    /// `spi:DEV[?hz=N]`: a Quanser Aero's SPI panel on a Linux spidev node (Linux only);
    /// without `hz` the clock is `link.quanser.spi_hz`.
    Spi {
        /// The spidev node, e.g. `/dev/spidev0.0`.
        path: String,
        /// SPI clock (Hz), if given.
        hz: Option<u32>,
    },
    /// `spi-sim:PATH`: a simulated SPI panel serving a Unix-domain `SOCK_SEQPACKET`
    /// socket at PATH (`aero-sim-device --spi-sim PATH`).
    SpiSim {
        /// The socket's path.
        path: String,
    },
    /// `hil:CARD_TYPE[?id=IDENTIFIER]`: a board driven through Quanser's HIL library,
    /// e.g. `hil:quanser_aero2_usb`. Everything after `id=` is the identifier, verbatim
    /// (Quanser identifiers carry options of their own, e.g.
    /// `0@tcpip://localhost:18950?nagle='off'`).
    Hil {
        /// The HIL card type, e.g. `quanser_aero2_usb`.
        card_type: String,
        /// The card identifier as given (`None`: [`DEFAULT_HIL_ID`]); kept to print back.
        id: Option<String>,
    },
    /// `sim`: the simulated rig in this process (see [`mem_pair`](super::mem_pair)).
    Sim,
}

/// The HIL card identifier when a `hil:` URI names none: the first board of its type.
pub const DEFAULT_HIL_ID: &str = "0";

impl LinkUri {
    /// A `hil:` URI's card identifier (the default when it names none).
    pub fn hil_identifier(&self) -> Option<&str> {
        match self {
            LinkUri::Hil { id, .. } => Some(id.as_deref().unwrap_or(DEFAULT_HIL_ID)),
            LinkUri::Serial { .. }
            | LinkUri::Udp { .. }
            | LinkUri::Can { .. }
            | LinkUri::Spi { .. }
            | LinkUri::SpiSim { .. }
            | LinkUri::Sim => None,
        }
    }
}

/// What is wrong with a link URI.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum UriError {
    /// Nothing given.
    #[error(
        "empty link URI (expected serial:PATH, can:IFACE, udp:HOST:PORT, spi:DEV, spi-sim:PATH, hil:CARD_TYPE or sim)"
    )]
    Empty,
    /// A scheme this crate does not know.
    #[error("unknown scheme `{0}` (expected serial:, can:, udp:, spi:, spi-sim:, hil: or sim)")]
    UnknownScheme(String),
    /// The part after the scheme is missing.
    #[error("`{scheme}:` needs {what}, e.g. `{example}`")]
    Missing {
        /// The scheme.
        scheme: &'static str,
        /// What it needs.
        what: &'static str,
        /// A valid URI of that scheme.
        example: &'static str,
    },
    /// A query parameter the scheme does not take.
    #[error("unknown parameter `{param}` for `{scheme}:` (expected {expected})")]
    UnknownParam {
        /// The scheme.
        scheme: &'static str,
        /// The parameter as given.
        param: String,
        /// The parameters the scheme takes.
        expected: &'static str,
    },
    /// A query parameter without `=value`.
    #[error("parameter `{0}` has no value (write `{0}=…`)")]
    NoValue(String),
    /// The baud rate is not a positive integer.
    #[error("baud `{0}` is not a positive whole number")]
    BadBaud(String),
    /// The SPI clock is not a positive integer.
    #[error("hz `{0}` is not a positive whole number")]
    BadHz(String),
    /// The CAN base identifier is not a number.
    #[error("CAN id `{0}` is not a number (write it in hex as 0x100 or in decimal)")]
    BadCanId(String),
    /// The CAN base identifier is a number the protocol cannot use.
    #[error(transparent)]
    CanConfig(#[from] CanConfigError),
    /// A `udp:` URI without `:PORT`.
    #[error("`udp:{0}` has no port (write udp:HOST:PORT, e.g. udp:127.0.0.1:9000)")]
    NoPort(String),
    /// The UDP port is not a number in 0–65535.
    #[error("port `{0}` is not a number from 0 to 65535")]
    BadPort(String),
    /// Something after `sim`.
    #[error("`sim` takes no address or parameters, got `{0}`")]
    SimWithArgs(String),
    /// MAVLink's `serial:PORT:BAUD` given for the rig link.
    #[error(
        "the rig link writes the baud rate as a parameter: `serial:{path}?baud={baud}` \
         (`serial:PORT:BAUD` is the MAVLink endpoints' form)"
    )]
    SerialColonBaud {
        /// The device path.
        path: String,
        /// The baud rate as given.
        baud: String,
    },
}

impl FromStr for LinkUri {
    type Err = UriError;

    fn from_str(s: &str) -> Result<Self, UriError> {
        let s = s.trim();
        if s.is_empty() {
            return Err(UriError::Empty);
        }
        let (scheme, rest) = s.split_once(':').unwrap_or((s, ""));
        match scheme {
            "sim" if rest.is_empty() => Ok(LinkUri::Sim),
            "sim" => Err(UriError::SimWithArgs(rest.to_owned())),
            "serial" => parse_serial(rest),
            "can" => parse_can(rest),
            "udp" => parse_udp(rest),
            "spi" => parse_spi(rest),
            "spi-sim" => parse_spi_sim(rest),
            "hil" => parse_hil(rest),
            other => Err(UriError::UnknownScheme(other.to_owned())),
        }
    }
}

/// `name=value` pairs after `?`, separated by `&`.
fn params(query: Option<&str>) -> impl Iterator<Item = Result<(&str, &str), UriError>> {
    query
        .into_iter()
        .flat_map(|q| q.split('&'))
        .filter(|p| !p.is_empty())
        .map(|p| {
            p.split_once('=')
                .ok_or_else(|| UriError::NoValue(p.to_owned()))
        })
}

/// What a scheme's URI looks like, for its errors.
struct Form {
    scheme: &'static str,
    /// What follows the scheme.
    what: &'static str,
    example: &'static str,
}

impl Form {
    fn missing(&self) -> UriError {
        UriError::Missing {
            scheme: self.scheme,
            what: self.what,
            example: self.example,
        }
    }

    /// `rest` as `TARGET?KEY=VALUE&...`: the target, which must be there, each
    /// value of `key` (the one parameter the scheme takes) handed to `value` in
    /// order; any other parameter is an error.
    fn target<'a>(
        &self,
        rest: &'a str,
        key: &'static str,
        mut value: impl FnMut(&'a str) -> Result<(), UriError>,
    ) -> Result<&'a str, UriError> {
        let (target, query) = split_query(rest);
        if target.is_empty() {
            return Err(self.missing());
        }
        for param in params(query) {
            match param? {
                (k, v) if k == key => value(v)?,
                (other, _) => {
                    return Err(UriError::UnknownParam {
                        scheme: self.scheme,
                        param: other.to_owned(),
                        expected: key,
                    });
                }
            }
        }
        Ok(target)
    }
}

fn parse_serial(rest: &str) -> Result<LinkUri, UriError> {
    const FORM: Form = Form {
        scheme: "serial",
        what: "a device path",
        example: "serial:/dev/ttyUSB0?baud=921600",
    };
    // `/dev/ttyUSB0:921600`: MAVLink's form. (Device names of their own, such as
    // /dev/serial/by-path/…-usb-0:1.4:1.0-port0, do not end in `:DIGITS`.)
    if let Some((path, baud)) = rest.rsplit_once(':')
        && !path.is_empty()
        && !baud.is_empty()
        && baud.bytes().all(|b| b.is_ascii_digit())
    {
        return Err(UriError::SerialColonBaud {
            path: path.to_owned(),
            baud: baud.to_owned(),
        });
    }
    let mut baud = DEFAULT_BAUD;
    let path = FORM.target(rest, "baud", |v| {
        baud = v
            .parse()
            .ok()
            .filter(|&b: &u32| b > 0)
            .ok_or_else(|| UriError::BadBaud(v.to_owned()))?;
        Ok(())
    })?;
    Ok(LinkUri::Serial {
        path: path.to_owned(),
        baud,
    })
}

fn parse_can(rest: &str) -> Result<LinkUri, UriError> {
    const FORM: Form = Form {
        scheme: "can",
        what: "an interface name",
        example: "can:can0?id=0x100",
    };
    let mut config = CanConfig::new(u32::from(DEFAULT_BASE_ID))?;
    let interface = FORM.target(rest, "id", |v| {
        let n = match v.strip_prefix("0x").or_else(|| v.strip_prefix("0X")) {
            Some(hex) => u32::from_str_radix(hex, 16),
            None => v.parse(),
        }
        .map_err(|_| UriError::BadCanId(v.to_owned()))?;
        config = CanConfig::new(n)?;
        Ok(())
    })?;
    Ok(LinkUri::Can {
        interface: interface.to_owned(),
        config,
    })
}

fn parse_udp(rest: &str) -> Result<LinkUri, UriError> {
    const FORM: Form = Form {
        scheme: "udp",
        what: "HOST:PORT",
        example: "udp:127.0.0.1:9000",
    };
    if rest.is_empty() {
        return Err(FORM.missing());
    }
    let (host, port) = rest
        .rsplit_once(':')
        .filter(|(host, _)| !host.is_empty() && !host.ends_with(':'))
        .ok_or_else(|| UriError::NoPort(rest.to_owned()))?;
    // A bare IPv6 address has colons of its own; it must be bracketed to carry a port.
    if host.contains(':') && !(host.starts_with('[') && host.ends_with(']')) {
        return Err(UriError::NoPort(rest.to_owned()));
    }
    let port = port
        .parse()
        .map_err(|_| UriError::BadPort(port.to_owned()))?;
    let host = host.trim_start_matches('[').trim_end_matches(']');
    Ok(LinkUri::Udp {
        host: host.to_owned(),
        port,
    })
}

fn parse_spi(rest: &str) -> Result<LinkUri, UriError> {
    const FORM: Form = Form {
        scheme: "spi",
        what: "a spidev node",
        example: "spi:/dev/spidev0.0?hz=1000000",
    };
    let mut hz = None;
    let path = FORM.target(rest, "hz", |v| {
        hz = Some(
            v.parse()
                .ok()
                .filter(|&h: &u32| h > 0)
                .ok_or_else(|| UriError::BadHz(v.to_owned()))?,
        );
        Ok(())
    })?;
    Ok(LinkUri::Spi {
        path: path.to_owned(),
        hz,
    })
}

fn parse_spi_sim(rest: &str) -> Result<LinkUri, UriError> {
    const FORM: Form = Form {
        scheme: "spi-sim",
        what: "a socket path",
        example: "spi-sim:/tmp/aero-spi.sock",
    };
    let (path, query) = split_query(rest);
    if path.is_empty() {
        return Err(FORM.missing());
    }
    if let Some(q) = query.filter(|q| !q.is_empty()) {
        let first = q.split('&').next().unwrap_or(q);
        let name = first.split_once('=').map_or(first, |(k, _)| k);
        return Err(UriError::UnknownParam {
            scheme: FORM.scheme,
            param: name.to_owned(),
            expected: "none",
        });
    }
    Ok(LinkUri::SpiSim {
        path: path.to_owned(),
    })
}

fn parse_hil(rest: &str) -> Result<LinkUri, UriError> {
    const FORM: Form = Form {
        scheme: "hil",
        what: "a card type",
        example: "hil:quanser_aero2_usb?id=0",
    };
    let (card_type, query) = split_query(rest);
    if card_type.is_empty() {
        return Err(FORM.missing());
    }
    // Only `id=`, and all of the rest is the identifier: its own `?`, `&` and `=` are
    // Quanser's (a proxy URI's options), not ours.
    let id = match query {
        None => None,
        Some(q) => match q.strip_prefix("id=") {
            Some(id) => Some(id.to_owned()),
            None if q == "id" => return Err(UriError::NoValue("id".into())),
            None => {
                let name = q.split(['=', '&']).next().unwrap_or(q);
                return Err(UriError::UnknownParam {
                    scheme: FORM.scheme,
                    param: name.to_owned(),
                    expected: "id",
                });
            }
        },
    };
    if id.as_deref() == Some("") {
        return Err(UriError::NoValue("id".into()));
    }
    Ok(LinkUri::Hil {
        card_type: card_type.to_owned(),
        id,
    })
}

fn split_query(s: &str) -> (&str, Option<&str>) {
    match s.split_once('?') {
        Some((a, q)) => (a, Some(q)),
        None => (s, None),
    }
}

impl fmt::Display for LinkUri {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            LinkUri::Serial { path, baud } => write!(f, "serial:{path}?baud={baud}"),
            LinkUri::Can { interface, config } => {
                write!(f, "can:{interface}?id=0x{:03x}", config.base_id())
            }
            LinkUri::Udp { host, port } if host.contains(':') => write!(f, "udp:[{host}]:{port}"),
            LinkUri::Udp { host, port } => write!(f, "udp:{host}:{port}"),
            LinkUri::Spi { path, hz: None } => write!(f, "spi:{path}"),
            LinkUri::Spi { path, hz: Some(hz) } => write!(f, "spi:{path}?hz={hz}"),
            LinkUri::SpiSim { path } => write!(f, "spi-sim:{path}"),
            LinkUri::Hil {
                card_type,
                id: None,
            } => write!(f, "hil:{card_type}"),
            LinkUri::Hil {
                card_type,
                id: Some(id),
            } => write!(f, "hil:{card_type}?id={id}"),
            LinkUri::Sim => f.write_str("sim"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<LinkUri, String> {
        s.parse::<LinkUri>().map_err(|e| e.to_string())
    }

    #[test]
    fn valid_uris() {
        assert_eq!(
            parse("serial:/dev/ttyUSB0"),
            Ok(LinkUri::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: DEFAULT_BAUD
            })
        );
        assert_eq!(
            parse("can:can0"),
            Ok(LinkUri::Can {
                interface: "can0".into(),
                config: CanConfig::default()
            })
        );
        assert_eq!(
            parse("can:vcan1?id=0x2a0"),
            Ok(LinkUri::Can {
                interface: "vcan1".into(),
                config: CanConfig::new(0x2a0).unwrap()
            })
        );
        assert_eq!(
            parse("can:can0?id=512").map(|u| u.to_string()),
            Ok("can:can0?id=0x200".into())
        );
        assert_eq!(
            parse("udp:127.0.0.1:9000"),
            Ok(LinkUri::Udp {
                host: "127.0.0.1".into(),
                port: 9000
            })
        );
        assert_eq!(
            parse("udp:[::1]:9000"),
            Ok(LinkUri::Udp {
                host: "::1".into(),
                port: 9000
            })
        );
        assert_eq!(parse(" sim "), Ok(LinkUri::Sim));
        assert_eq!(
            parse("spi:/dev/spidev0.0"),
            Ok(LinkUri::Spi {
                path: "/dev/spidev0.0".into(),
                hz: None
            })
        );
        assert_eq!(
            parse("spi:/dev/spidev1.2?hz=500000"),
            Ok(LinkUri::Spi {
                path: "/dev/spidev1.2".into(),
                hz: Some(500_000)
            })
        );
        let virtual_twin = parse("hil:quanser_aero2_usb?id=0@tcpip://localhost:18950").unwrap();
        assert_eq!(
            virtual_twin,
            LinkUri::Hil {
                card_type: "quanser_aero2_usb".into(),
                id: Some("0@tcpip://localhost:18950".into())
            }
        );
        assert_eq!(
            virtual_twin.hil_identifier(),
            Some("0@tcpip://localhost:18950")
        );
        assert_eq!(
            parse("hil:quanser_aero_usb").unwrap().hil_identifier(),
            Some("0")
        );
        assert_eq!(
            parse("spi-sim:/tmp/aero.sock"),
            Ok(LinkUri::SpiSim {
                path: "/tmp/aero.sock".into()
            })
        );
    }

    #[test]
    fn display_parses_back() {
        for s in [
            "serial:/dev/pts/3?baud=115200",
            "can:can0?id=0x100",
            "udp:localhost:14",
            "udp:[::1]:9000",
            "spi:/dev/spidev0.0",
            "spi:/dev/spidev0.1?hz=2000000",
            "spi-sim:/tmp/a b.sock",
            "hil:quanser_aero2_usb",
            "hil:quanser_aero_usb?id=1",
            "hil:quanser_aero2_usb?id=0@tcpip://localhost:18950?nagle='off'&x=1",
            "sim",
        ] {
            let uri = s.parse::<LinkUri>().unwrap();
            assert_eq!(uri.to_string(), s);
            assert_eq!(uri.to_string().parse::<LinkUri>().unwrap(), uri);
        }
    }

    #[test]
    fn errors_say_what_is_wrong() {
        let cases = [
            (
                "",
                "empty link URI (expected serial:PATH, can:IFACE, udp:HOST:PORT, spi:DEV, spi-sim:PATH, hil:CARD_TYPE or sim)",
            ),
            (
                "foo:bar",
                "unknown scheme `foo` (expected serial:, can:, udp:, spi:, spi-sim:, hil: or sim)",
            ),
            (
                "tcp",
                "unknown scheme `tcp` (expected serial:, can:, udp:, spi:, spi-sim:, hil: or sim)",
            ),
            (
                "serial:/dev/ttyS0?baud=abc",
                "baud `abc` is not a positive whole number",
            ),
            (
                "serial:/dev/ttyS0?baud=0",
                "baud `0` is not a positive whole number",
            ),
            (
                "serial:?baud=9600",
                "`serial:` needs a device path, e.g. `serial:/dev/ttyUSB0?baud=921600`",
            ),
            (
                "serial:/dev/ttyS0?speed=9600",
                "unknown parameter `speed` for `serial:` (expected baud)",
            ),
            (
                "serial:/dev/ttyS0?baud",
                "parameter `baud` has no value (write `baud=…`)",
            ),
            (
                "can:",
                "`can:` needs an interface name, e.g. `can:can0?id=0x100`",
            ),
            (
                "can:can0?id=0x101",
                "CAN base id 0x101 is invalid: it must be a multiple of 0x10 and at most 0x7f0 (11-bit identifiers)",
            ),
            (
                "can:can0?id=zz",
                "CAN id `zz` is not a number (write it in hex as 0x100 or in decimal)",
            ),
            (
                "udp:127.0.0.1",
                "`udp:127.0.0.1` has no port (write udp:HOST:PORT, e.g. udp:127.0.0.1:9000)",
            ),
            (
                "udp:127.0.0.1:99999",
                "port `99999` is not a number from 0 to 65535",
            ),
            (
                "udp:::1:9000",
                "`udp:::1:9000` has no port (write udp:HOST:PORT, e.g. udp:127.0.0.1:9000)",
            ),
            (
                "spi:",
                "`spi:` needs a spidev node, e.g. `spi:/dev/spidev0.0?hz=1000000`",
            ),
            (
                "spi:/dev/spidev0.0?hz=0",
                "hz `0` is not a positive whole number",
            ),
            (
                "spi:/dev/spidev0.0?mode=2",
                "unknown parameter `mode` for `spi:` (expected hz)",
            ),
            (
                "spi-sim:",
                "`spi-sim:` needs a socket path, e.g. `spi-sim:/tmp/aero-spi.sock`",
            ),
            (
                "spi-sim:/tmp/s?hz=1",
                "unknown parameter `hz` for `spi-sim:` (expected none)",
            ),
            (
                "hil:",
                "`hil:` needs a card type, e.g. `hil:quanser_aero2_usb?id=0`",
            ),
            (
                "hil:quanser_aero2_usb?board=1",
                "unknown parameter `board` for `hil:` (expected id)",
            ),
            (
                "hil:quanser_aero2_usb?id=",
                "parameter `id` has no value (write `id=…`)",
            ),
            (
                "sim:fast",
                "`sim` takes no address or parameters, got `fast`",
            ),
        ];
        for (input, message) in cases {
            assert_eq!(parse(input), Err(message.to_owned()), "input {input:?}");
        }
    }
}
