//! UDP transport: one unit per datagram. The host `connect`s to the device's address;
//! the device binds it and answers whoever it last heard from.

use std::io;
use std::net::SocketAddr;

use tokio::net::UdpSocket;

use super::LinkError;
use super::serial::READ_CHUNK;
use super::transport::{Transport, TransportKind};

#[derive(Debug)]
pub(crate) struct Udp {
    socket: UdpSocket,
    role: Role,
}

#[derive(Debug)]
enum Role {
    /// Host side: the socket is connected, so the kernel drops datagrams from others.
    Host,
    /// Device side: `peer` is the address to answer, `from` the sender of the datagram
    /// last received. The port promotes `from` to `peer` once that datagram held a good
    /// frame ([`Transport::accept_peer`]), so garbage from elsewhere cannot steal the link.
    Device {
        peer: Option<SocketAddr>,
        from: Option<SocketAddr>,
    },
}

impl Drop for Udp {
    /// The fd may be reused once closed: no last word goes to it.
    fn drop(&mut self) {
        use std::os::fd::AsRawFd;
        super::last_word::forget_fd(self.socket.as_raw_fd());
    }
}

impl Udp {
    pub(crate) async fn connect(host: &str, port: u16) -> Result<Self, LinkError> {
        let open_err = |source| LinkError::Open {
            uri: format!("udp:{host}:{port}"),
            source,
        };
        let target = tokio::net::lookup_host((host, port))
            .await
            .map_err(open_err)?
            .next()
            .ok_or_else(|| open_err(io::Error::new(io::ErrorKind::NotFound, "no address")))?;
        let local: SocketAddr = if target.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            ([0u16; 8], 0).into()
        };
        let socket = UdpSocket::bind(local).await.map_err(open_err)?;
        socket.connect(target).await.map_err(open_err)?;
        Ok(Udp {
            socket,
            role: Role::Host,
        })
    }

    pub(crate) async fn bind(host: &str, port: u16) -> Result<Self, LinkError> {
        let socket = UdpSocket::bind((host, port))
            .await
            .map_err(|source| LinkError::Open {
                uri: format!("udp:{host}:{port}"),
                source,
            })?;
        Ok(Udp {
            socket,
            role: Role::Device {
                peer: None,
                from: None,
            },
        })
    }
}

impl Transport for Udp {
    type Unit = Vec<u8>;

    async fn recv(&mut self, unit: &mut Vec<u8>) -> Result<(), LinkError> {
        loop {
            unit.clear();
            unit.reserve(READ_CHUNK);
            // `recv_buf`/`recv_buf_from` are cancel-safe: a datagram is taken whole or
            // not at all.
            let received = match self.role {
                Role::Host => self.socket.recv_buf(unit).await.map(|_| None),
                Role::Device { .. } => self.socket.recv_buf_from(unit).await.map(|(_, a)| Some(a)),
            };
            match received {
                Ok(addr) => {
                    if let Role::Device { from, .. } = &mut self.role {
                        *from = addr;
                    }
                    return Ok(());
                }
                // An ICMP "port unreachable" from an earlier datagram: the other end is
                // not up (yet), or went away. Keep waiting for it.
                Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {}
                Err(e) => return Err(e.into()),
            }
        }
    }

    async fn send(&mut self, unit: &mut Vec<u8>) -> Result<(), LinkError> {
        let sent = match self.role {
            Role::Host => self.socket.send(unit).await,
            Role::Device { peer: None, .. } => return Err(LinkError::NoPeer),
            Role::Device { peer: Some(to), .. } => self.socket.send_to(unit, to).await,
        };
        match sent {
            Ok(_) => Ok(()),
            // See `recv`: UDP promises no delivery, so this datagram is simply lost.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    fn kind(&self) -> TransportKind {
        TransportKind::Udp
    }

    /// Host side only: its socket is connected, so write(2) reaches the device.
    fn raw_fd(&self) -> Option<std::os::fd::RawFd> {
        use std::os::fd::AsRawFd;
        matches!(self.role, Role::Host).then(|| self.socket.as_raw_fd())
    }

    fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    fn peer_addr(&self) -> Option<SocketAddr> {
        match self.role {
            Role::Host => self.socket.peer_addr().ok(),
            Role::Device { peer, .. } => peer,
        }
    }

    fn accept_peer(&mut self) {
        if let Role::Device { peer, from } = &mut self.role {
            *peer = *from;
        }
    }
}
