//! The harness's links: rust-mavlink-style endpoint strings (`udpin:HOST:PORT`,
//! `udpout:HOST:PORT`, `tcpin:HOST:PORT`, `tcpout:HOST:PORT`, `serial:PATH:BAUD`, plus `pty`
//! for a pseudo-terminal pair made here) opened as non-blocking byte pipes, with MAVLink
//! framing on top. All reads and writes return at once, so one thread can pump every link
//! between simulation steps.

use std::fmt;
use std::io::{self, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream, ToSocketAddrs, UdpSocket};
use std::str::FromStr;
use std::time::Duration;

use mavlink::MavHeader;
use serialport::{SerialPort, TTYPort};

use crate::mavio::{Decoder, Encoder, LinkStats, Msg};

/// Bytes queued for a peer that does not read are capped at this many; frames beyond it are
/// dropped whole (and counted) so the stream stays decodable.
const TX_QUEUE_CAP: usize = 64 * 1024;

/// Where a link goes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    /// Bind `HOST:PORT` and answer the most recent sender.
    UdpIn(String),
    /// Send to `HOST:PORT` from an ephemeral port.
    UdpOut(String),
    /// Listen on `HOST:PORT` and serve one client at a time.
    TcpIn(String),
    /// Connect to `HOST:PORT`.
    TcpOut(String),
    /// A serial device.
    Serial { path: String, baud: u32 },
    /// A new pseudo-terminal pair; the peer opens the printed path.
    Pty,
}

/// A malformed endpoint string.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid endpoint `{0}`: expected udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT, serial:PATH:BAUD or pty")]
pub struct EndpointError(pub String);

impl FromStr for Endpoint {
    type Err = EndpointError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let err = || EndpointError(s.to_string());
        if s == "pty" {
            return Ok(Endpoint::Pty);
        }
        let (kind, rest) = s.split_once(':').ok_or_else(err)?;
        let host_port = |r: &str| -> Result<String, EndpointError> {
            let (h, p) = r.rsplit_once(':').ok_or_else(err)?;
            if h.is_empty() || p.parse::<u16>().is_err() {
                return Err(err());
            }
            Ok(r.to_string())
        };
        match kind {
            "udpin" => Ok(Endpoint::UdpIn(host_port(rest)?)),
            "udpout" => Ok(Endpoint::UdpOut(host_port(rest)?)),
            "tcpin" => Ok(Endpoint::TcpIn(host_port(rest)?)),
            "tcpout" => Ok(Endpoint::TcpOut(host_port(rest)?)),
            "serial" => {
                let (path, baud) = rest.rsplit_once(':').ok_or_else(err)?;
                let baud = baud.parse::<u32>().map_err(|_| err())?;
                if path.is_empty() {
                    return Err(err());
                }
                Ok(Endpoint::Serial {
                    path: path.to_string(),
                    baud,
                })
            }
            _ => Err(err()),
        }
    }
}

impl fmt::Display for Endpoint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Endpoint::UdpIn(a) => write!(f, "udpin:{a}"),
            Endpoint::UdpOut(a) => write!(f, "udpout:{a}"),
            Endpoint::TcpIn(a) => write!(f, "tcpin:{a}"),
            Endpoint::TcpOut(a) => write!(f, "tcpout:{a}"),
            Endpoint::Serial { path, baud } => write!(f, "serial:{path}:{baud}"),
            Endpoint::Pty => write!(f, "pty"),
        }
    }
}

/// What a peer needs to know to reach a link that was just opened.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Opened {
    /// The path of the pseudo-terminal the peer should open.
    Pty(String),
    /// The local address a socket is bound to.
    Bound(SocketAddr),
}

enum Io {
    Udp {
        sock: UdpSocket,
        peer: Option<SocketAddr>,
        fixed_peer: bool,
    },
    TcpIn {
        listener: TcpListener,
        stream: Option<TcpStream>,
    },
    TcpOut {
        stream: TcpStream,
    },
    Serial {
        port: TTYPort,
        // The pty's slave end stays open so the master never sees a hang-up while the peer
        // (re)opens the device.
        _slave: Option<TTYPort>,
    },
}

/// One MAVLink link.
pub struct Link {
    io: Io,
    decoder: Decoder,
    txq: Vec<u8>,
    tx_stats: LinkStats,
}

fn resolve(a: &str) -> io::Result<SocketAddr> {
    a.to_socket_addrs()?
        .next()
        .ok_or_else(|| io::Error::new(io::ErrorKind::AddrNotAvailable, a.to_string()))
}

impl Link {
    /// Opens `ep`.
    pub fn open(ep: &Endpoint) -> io::Result<(Link, Option<Opened>)> {
        let (io, opened) = match ep {
            Endpoint::UdpIn(a) => {
                let sock = UdpSocket::bind(resolve(a)?)?;
                sock.set_nonblocking(true)?;
                let local = sock.local_addr()?;
                (
                    Io::Udp {
                        sock,
                        peer: None,
                        fixed_peer: false,
                    },
                    Some(Opened::Bound(local)),
                )
            }
            Endpoint::UdpOut(a) => {
                let peer = resolve(a)?;
                // A loopback peer is answered from the loopback interface only, so the socket
                // is not reachable from the network.
                let local: SocketAddr = match (peer.is_ipv4(), peer.ip().is_loopback()) {
                    (true, true) => "127.0.0.1:0",
                    (true, false) => "0.0.0.0:0",
                    (false, true) => "[::1]:0",
                    (false, false) => "[::]:0",
                }
                .parse()
                .map_err(io::Error::other)?;
                let sock = UdpSocket::bind(local)?;
                sock.set_nonblocking(true)?;
                let local = sock.local_addr()?;
                (
                    Io::Udp {
                        sock,
                        peer: Some(peer),
                        fixed_peer: true,
                    },
                    Some(Opened::Bound(local)),
                )
            }
            Endpoint::TcpIn(a) => {
                let listener = TcpListener::bind(resolve(a)?)?;
                listener.set_nonblocking(true)?;
                let local = listener.local_addr()?;
                (
                    Io::TcpIn {
                        listener,
                        stream: None,
                    },
                    Some(Opened::Bound(local)),
                )
            }
            Endpoint::TcpOut(a) => {
                let stream = TcpStream::connect(resolve(a)?)?;
                stream.set_nonblocking(true)?;
                stream.set_nodelay(true)?;
                let local = stream.local_addr()?;
                (Io::TcpOut { stream }, Some(Opened::Bound(local)))
            }
            Endpoint::Serial { path, baud } => {
                let mut port = serialport::new(path, *baud)
                    .timeout(Duration::ZERO)
                    .open_native()
                    .map_err(io::Error::other)?;
                port.set_timeout(Duration::ZERO).map_err(io::Error::other)?;
                (Io::Serial { port, _slave: None }, None)
            }
            Endpoint::Pty => {
                let (mut master, slave) = TTYPort::pair().map_err(io::Error::other)?;
                master
                    .set_timeout(Duration::ZERO)
                    .map_err(io::Error::other)?;
                let name = slave
                    .name()
                    .ok_or_else(|| io::Error::other("pseudo-terminal without a name"))?;
                (
                    Io::Serial {
                        port: master,
                        _slave: Some(slave),
                    },
                    Some(Opened::Pty(name)),
                )
            }
        };
        Ok((
            Link {
                io,
                decoder: Decoder::new(),
                txq: Vec::new(),
                tx_stats: LinkStats::default(),
            },
            opened,
        ))
    }

    /// Whether a peer is there: a `tcpin` link has accepted its client (checked by
    /// [`Link::poll`]); every other kind counts as connected.
    pub fn connected(&self) -> bool {
        match &self.io {
            Io::TcpIn { stream, .. } => stream.is_some(),
            _ => true,
        }
    }

    /// Counters of this link (receive side from the decoder, send side from the queue).
    pub fn stats(&self) -> LinkStats {
        let mut s = self.decoder.stats;
        s.bytes_out = self.tx_stats.bytes_out;
        s.frames_out = self.tx_stats.frames_out;
        s.tx_dropped = self.tx_stats.tx_dropped;
        s.injected_tx_bytes = self.tx_stats.injected_tx_bytes;
        s.injected_rx_bytes = self.tx_stats.injected_rx_bytes;
        s
    }

    /// Writes `bytes` (not a frame: injected garbage) toward the peer between whole frames; a
    /// datagram link sends them as one datagram. Counted as injected (and, on a stream link,
    /// in `bytes_out` once written), not as frames.
    pub fn send_garbage(&mut self, bytes: &[u8]) {
        match &mut self.io {
            Io::Udp { sock, peer, .. } => {
                if let Some(p) = peer {
                    if sock.send_to(bytes, *p).is_ok() {
                        self.tx_stats.injected_tx_bytes += bytes.len() as u64;
                    }
                }
            }
            _ => {
                if self.txq.len() + bytes.len() > TX_QUEUE_CAP {
                    return;
                }
                // The queue holds whole frames (a partly written one at its head), so the end
                // of the queue is a frame boundary.
                self.txq.extend_from_slice(bytes);
                self.tx_stats.injected_tx_bytes += bytes.len() as u64;
                self.flush();
            }
        }
    }

    /// Feeds `bytes` to this link's decoder as if they had been received, if the decoder is
    /// between frames (nothing of a frame pending); returns whether it did. The next
    /// [`Link::poll`] decodes them with what arrives.
    pub fn inject_received(&mut self, bytes: &[u8]) -> bool {
        if self.decoder.buffered() > 0 {
            return false;
        }
        self.decoder.push(bytes);
        self.tx_stats.injected_rx_bytes += bytes.len() as u64;
        true
    }

    /// Reads everything available now and returns the decoded messages.
    pub fn poll(&mut self) -> Vec<(MavHeader, Msg)> {
        let mut buf = [0u8; 4096];
        // Bounded so a flooding peer cannot starve the simulation.
        for _ in 0..64 {
            let n = match &mut self.io {
                Io::Udp {
                    sock,
                    peer,
                    fixed_peer,
                } => match sock.recv_from(&mut buf) {
                    Ok((n, from)) => {
                        if !*fixed_peer {
                            *peer = Some(from);
                        }
                        n
                    }
                    Err(_) => 0,
                },
                Io::TcpIn { listener, stream } => {
                    if let Ok((s, _)) = listener.accept() {
                        let _ = s.set_nonblocking(true);
                        let _ = s.set_nodelay(true);
                        *stream = Some(s);
                    }
                    match stream {
                        Some(s) => match s.read(&mut buf) {
                            Ok(0) => {
                                *stream = None;
                                0
                            }
                            Ok(n) => n,
                            Err(e) if e.kind() == io::ErrorKind::WouldBlock => 0,
                            Err(_) => {
                                *stream = None;
                                0
                            }
                        },
                        None => 0,
                    }
                }
                Io::TcpOut { stream } => stream.read(&mut buf).unwrap_or(0),
                Io::Serial { port, .. } => port.read(&mut buf).unwrap_or(0),
            };
            if n == 0 {
                break;
            }
            self.decoder.push(&buf[..n]);
        }
        let mut out = Vec::new();
        while let Some(m) = self.decoder.next_message() {
            out.push(m);
        }
        out
    }

    /// Queues one message and tries to send.
    pub fn send(&mut self, enc: &mut Encoder, msg: &Msg) {
        let mut frame = Vec::with_capacity(64);
        enc.encode(msg, &mut frame);
        self.send_bytes(&frame);
    }

    /// Queues raw bytes (one or more whole frames) and tries to send.
    pub fn send_bytes(&mut self, frame: &[u8]) {
        match &mut self.io {
            Io::Udp { sock, peer, .. } => {
                // Datagram links send each frame on its own, never queued.
                let sent = peer.is_some_and(|p| sock.send_to(frame, p).is_ok());
                if sent {
                    self.tx_stats.frames_out += 1;
                    self.tx_stats.bytes_out += frame.len() as u64;
                } else {
                    self.tx_stats.tx_dropped += 1;
                }
            }
            _ => {
                if self.txq.len() + frame.len() > TX_QUEUE_CAP {
                    self.tx_stats.tx_dropped += 1;
                    return;
                }
                self.txq.extend_from_slice(frame);
                self.tx_stats.frames_out += 1;
                self.flush();
            }
        }
    }

    /// Writes as much of the queue as the peer takes now.
    pub fn flush(&mut self) {
        while !self.txq.is_empty() {
            let r = match &mut self.io {
                Io::Udp { .. } => return,
                Io::TcpIn { stream, .. } => match stream {
                    Some(s) => s.write(&self.txq),
                    None => {
                        // No client: nothing can be delivered; keep the stream decodable.
                        self.txq.clear();
                        return;
                    }
                },
                Io::TcpOut { stream } => stream.write(&self.txq),
                Io::Serial { port, .. } => port.write(&self.txq),
            };
            match r {
                Ok(0) | Err(_) => return,
                Ok(n) => {
                    self.tx_stats.bytes_out += n as u64;
                    self.txq.drain(..n);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mavio::Encoder;
    use mavlink::dialects::common::HEARTBEAT_DATA;

    #[test]
    fn endpoint_strings_parse_and_print_back() {
        for s in [
            "udpin:0.0.0.0:14540",
            "udpout:127.0.0.1:14550",
            "tcpin:127.0.0.1:5760",
            "tcpout:localhost:5760",
            "serial:/dev/ttyACM0:921600",
            "pty",
        ] {
            let e: Endpoint = s.parse().unwrap();
            assert_eq!(e.to_string(), s);
        }
        assert_eq!(
            "serial:/dev/ttyUSB0:57600".parse::<Endpoint>().unwrap(),
            Endpoint::Serial {
                path: "/dev/ttyUSB0".into(),
                baud: 57600
            }
        );
        for bad in [
            "udp:1.2.3.4:5",
            "udpin:1.2.3.4",
            "udpin::5",
            "udpout:h:99999",
            "serial:/dev/x",
            "serial::9600",
            "tty",
        ] {
            assert!(bad.parse::<Endpoint>().is_err(), "{bad}");
        }
    }

    /// Sends `msg` from `from` every 5 ms until `to` receives something (at most 1 s); what
    /// `to` received.
    fn exchange(
        from: &mut Link,
        to: &mut Link,
        enc: &mut Encoder,
        msg: &Msg,
    ) -> Vec<(MavHeader, Msg)> {
        let mut got = Vec::new();
        for _ in 0..200 {
            from.send(enc, msg);
            got.extend(to.poll());
            if !got.is_empty() {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
        got
    }

    #[test]
    fn a_udpout_link_to_a_loopback_peer_is_bound_to_the_loopback_interface() {
        let (_l, opened) = Link::open(&Endpoint::UdpOut("127.0.0.1:9".into())).unwrap();
        let Some(Opened::Bound(a)) = opened else {
            panic!("{opened:?}")
        };
        assert!(a.ip().is_loopback(), "{a}");
    }

    #[test]
    fn tcp_links_carry_frames_both_ways() {
        let (mut server, opened) = Link::open(&Endpoint::TcpIn("127.0.0.1:0".into())).unwrap();
        let Some(Opened::Bound(addr)) = opened else {
            panic!()
        };
        let (mut client, _) = Link::open(&Endpoint::TcpOut(addr.to_string())).unwrap();
        let mut enc = Encoder::new(1, 191);
        let hb = Msg::HEARTBEAT(HEARTBEAT_DATA::default());
        let got = exchange(&mut client, &mut server, &mut enc, &hb);
        assert_eq!(got[0].1, hb);
        assert_eq!(got[0].0.component_id, 191);
        // And back to the client.
        let back = exchange(&mut server, &mut client, &mut enc, &hb);
        assert_eq!(back[0].1, hb);
    }
}
