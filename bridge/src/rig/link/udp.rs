//! UDP transport. A datagram holds one or more whole frames, encoded exactly as on a
//! serial line. The host `connect`s to the device's address; the device binds it and
//! answers whoever it last heard a good frame from.

use std::io;
use std::net::SocketAddr;

use tokio::net::UdpSocket;

use crate::rig::proto::Message;

use super::counters::{Counter, LinkStats};
use super::rx::Rx;
use super::{LinkError, write_frame};

#[derive(Debug)]
pub(crate) struct Udp {
    socket: UdpSocket,
    role: Role,
    rx: Rx,
}

#[derive(Debug)]
enum Role {
    /// Host side: the socket is connected, so the kernel drops datagrams from others.
    Host,
    /// Device side: `peer` is the last address that sent a good frame; `from` the sender
    /// of the datagram being decoded.
    Device {
        peer: Option<SocketAddr>,
        from: Option<SocketAddr>,
    },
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
            rx: Rx::new(true),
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
            rx: Rx::new(true),
        })
    }

    pub(crate) fn local_addr(&self) -> Option<SocketAddr> {
        self.socket.local_addr().ok()
    }

    pub(crate) fn peer(&self) -> Option<SocketAddr> {
        match self.role {
            Role::Host => self.socket.peer_addr().ok(),
            Role::Device { peer, .. } => peer,
        }
    }

    pub(crate) async fn send(&mut self, msg: &Message, stats: &LinkStats) -> Result<(), LinkError> {
        let frame = write_frame(msg)?;
        let bytes = frame.as_bytes();
        let sent = match self.role {
            Role::Host => self.socket.send(bytes).await,
            Role::Device { peer: None, .. } => return Err(LinkError::NoPeer),
            Role::Device { peer: Some(to), .. } => self.socket.send_to(bytes, to).await,
        };
        match sent {
            Ok(_) => {
                stats.bump(Counter::frames_out);
                stats.add(Counter::bytes_out, bytes.len() as u64);
                Ok(())
            }
            // An ICMP "port unreachable" from an earlier datagram: the device is not up
            // (yet). UDP promises no delivery, so this datagram is simply lost.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(()),
            Err(e) => Err(e.into()),
        }
    }

    pub(crate) async fn recv(&mut self, stats: &LinkStats) -> Result<Message, LinkError> {
        loop {
            if let Some(msg) = self.rx.next_message(stats) {
                if let Role::Device { peer, from } = &mut self.role {
                    *peer = *from;
                }
                return Ok(msg);
            }
            // `recv`/`recv_from` are cancel-safe: a datagram is taken whole or not at all.
            let received = match self.role {
                Role::Host => self.socket.recv(self.rx.space()).await.map(|n| (n, None)),
                Role::Device { .. } => self
                    .socket
                    .recv_from(self.rx.space())
                    .await
                    .map(|(n, a)| (n, Some(a))),
            };
            match received {
                Ok((n, addr)) => {
                    self.rx.filled(n, stats);
                    if let Role::Device { from, .. } = &mut self.role {
                        *from = addr;
                    }
                }
                // See `send`: the device is not listening yet; keep waiting for it.
                Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {}
                Err(e) => return Err(e.into()),
            }
        }
    }
}
