//! Endpoints in the rust-mavlink connection-string form and the byte transports behind them.
//!
//! `udpin:ADDR:PORT` (bind, reply to the last sender), `udpout:HOST:PORT` (send to it, accept
//! replies), `udpbcast:ADDR:PORT` (broadcast), `tcpin:ADDR:PORT` (accept one client at a
//! time), `tcpout:HOST:PORT`, `serial:PATH:BAUD` (8N1). The link owns its sockets so that the
//! firmware can check each datagram's source address and never block its control loop.

use std::io::{self, Read, Write};
use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream, ToSocketAddrs, UdpSocket};
use std::sync::{Arc, Mutex};
use std::time::Duration;

/// A parsed endpoint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Endpoint {
    UdpIn(String),
    UdpOut(String),
    UdpBroadcast(String),
    TcpIn(String),
    TcpOut(String),
    Serial { path: String, baud: u32 },
}

/// A malformed connection string.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{input}` is not a MAVLink endpoint ({reason}); use udpin:ADDR:PORT, udpout:HOST:PORT, udpbcast:ADDR:PORT, tcpin:ADDR:PORT, tcpout:HOST:PORT or serial:PATH:BAUD")]
pub struct EndpointError {
    pub input: String,
    pub reason: &'static str,
}

fn host_port(s: &str) -> bool {
    match s.rsplit_once(':') {
        Some((h, p)) => !h.is_empty() && p.parse::<u16>().is_ok(),
        None => false,
    }
}

impl Endpoint {
    pub fn parse(s: &str) -> Result<Self, EndpointError> {
        let err = |reason| EndpointError {
            input: s.to_string(),
            reason,
        };
        let (proto, rest) = s.split_once(':').ok_or_else(|| err("no protocol"))?;
        let addr = rest.to_string();
        let net = |e: Endpoint| {
            if host_port(rest) {
                Ok(e)
            } else {
                Err(err("expected HOST:PORT"))
            }
        };
        match proto {
            "udpin" => net(Endpoint::UdpIn(addr)),
            "udpout" => net(Endpoint::UdpOut(addr)),
            "udpbcast" => net(Endpoint::UdpBroadcast(addr)),
            "tcpin" => net(Endpoint::TcpIn(addr)),
            "tcpout" => net(Endpoint::TcpOut(addr)),
            "serial" => {
                let (path, baud) = rest
                    .rsplit_once(':')
                    .ok_or_else(|| err("expected PATH:BAUD"))?;
                let baud = baud.parse().map_err(|_| err("invalid baud rate"))?;
                if path.is_empty() {
                    return Err(err("empty serial path"));
                }
                Ok(Endpoint::Serial {
                    path: path.to_string(),
                    baud,
                })
            }
            _ => Err(err("unknown protocol")),
        }
    }

    /// Whether the transport delivers datagrams (frames must not span reads).
    pub fn is_datagram(&self) -> bool {
        matches!(
            self,
            Endpoint::UdpIn(_) | Endpoint::UdpOut(_) | Endpoint::UdpBroadcast(_)
        )
    }
}

/// Which datagram sources a link accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SourceFilter {
    pub ip: IpAddr,
    pub port: Option<u16>,
}

impl SourceFilter {
    /// `IP` or `IP:PORT` (IPv6 as `[::1]:PORT`).
    pub fn parse(s: &str) -> Result<Self, String> {
        if let Ok(a) = s.parse::<SocketAddr>() {
            return Ok(Self {
                ip: a.ip(),
                port: Some(a.port()),
            });
        }
        s.trim_matches(|c| c == '[' || c == ']')
            .parse::<IpAddr>()
            .map(|ip| Self { ip, port: None })
            .map_err(|_| format!("`{s}` is not an IP address or IP:PORT"))
    }

    pub fn allows(&self, a: &SocketAddr) -> bool {
        let ip = match a.ip() {
            IpAddr::V6(v6) => v6.to_ipv4_mapped().map(IpAddr::V4).unwrap_or(a.ip()),
            v4 => v4,
        };
        ip == self.ip && self.port.is_none_or(|p| p == a.port())
    }
}

/// What one read returned.
pub enum Received {
    /// Bytes of a stream.
    Stream(usize),
    /// One datagram and its source.
    Datagram(usize, SocketAddr),
    /// Nothing within the read timeout.
    Nothing,
}

/// The receiving half of a transport (owned by a reader thread).
pub enum RxHalf {
    Udp(UdpSocket, Arc<Mutex<Option<SocketAddr>>>, bool),
    Tcp(TcpRx),
    Serial(Box<serialport::TTYPort>),
    /// A character device opened without line configuration (see [`open`]), non-blocking.
    Device(std::fs::File),
}

/// The sending half (owned by a writer thread).
pub enum TxHalf {
    Udp(UdpSocket, Arc<Mutex<Option<SocketAddr>>>),
    Tcp(Arc<Mutex<Option<TcpStream>>>),
    Serial(Box<serialport::TTYPort>),
    Device(std::fs::File),
}

/// Opens a serial device as a plain non-blocking file, keeping its current line settings.
fn open_device(path: &str) -> io::Result<(RxHalf, TxHalf)> {
    use std::os::unix::fs::OpenOptionsExt;
    // O_NOCTTY | O_NONBLOCK (the generic Linux values, also those of arm and aarch64).
    const FLAGS: i32 = 0o400 | 0o4000;
    let f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .custom_flags(FLAGS)
        .open(path)?;
    let g = f.try_clone()?;
    Ok((RxHalf::Device(f), TxHalf::Device(g)))
}

/// TCP receive side: a fixed stream, or a listener that (re)accepts one client.
pub struct TcpRx {
    listener: Option<TcpListener>,
    stream: Option<TcpStream>,
    shared: Arc<Mutex<Option<TcpStream>>>,
}

/// Read timeout of the reader threads (bounds how long a thread takes to notice shutdown).
pub const READ_TIMEOUT: Duration = Duration::from_millis(20);

fn resolve(s: &str) -> io::Result<SocketAddr> {
    s.to_socket_addrs()?
        .next()
        .ok_or_else(|| io::Error::new(io::ErrorKind::AddrNotAvailable, "no address"))
}

/// Opens the endpoint, returning its two halves.
pub fn open(ep: &Endpoint) -> io::Result<(RxHalf, TxHalf)> {
    match ep {
        Endpoint::UdpIn(a) => {
            let s = UdpSocket::bind(resolve(a)?)?;
            s.set_read_timeout(Some(READ_TIMEOUT))?;
            let peer = Arc::new(Mutex::new(None));
            Ok((
                RxHalf::Udp(s.try_clone()?, peer.clone(), true),
                TxHalf::Udp(s, peer),
            ))
        }
        Endpoint::UdpOut(a) | Endpoint::UdpBroadcast(a) => {
            let dest = resolve(a)?;
            // A loopback peer is reached from the loopback interface only, so nothing on the
            // network can send to this socket; any other peer needs every interface.
            let bind: SocketAddr = match (dest.is_ipv4(), dest.ip().is_loopback()) {
                (true, true) => "127.0.0.1:0".parse().expect("literal"),
                (true, false) => "0.0.0.0:0".parse().expect("literal"),
                (false, true) => "[::1]:0".parse().expect("literal"),
                (false, false) => "[::]:0".parse().expect("literal"),
            };
            let s = UdpSocket::bind(bind)?;
            if matches!(ep, Endpoint::UdpBroadcast(_)) {
                s.set_broadcast(true)?;
            }
            s.set_read_timeout(Some(READ_TIMEOUT))?;
            let peer = Arc::new(Mutex::new(Some(dest)));
            Ok((
                RxHalf::Udp(s.try_clone()?, peer.clone(), false),
                TxHalf::Udp(s, peer),
            ))
        }
        Endpoint::TcpOut(a) => {
            let s = TcpStream::connect_timeout(&resolve(a)?, Duration::from_secs(2))?;
            s.set_read_timeout(Some(READ_TIMEOUT))?;
            s.set_nodelay(true)?;
            let shared = Arc::new(Mutex::new(Some(s.try_clone()?)));
            Ok((
                RxHalf::Tcp(TcpRx {
                    listener: None,
                    stream: Some(s),
                    shared: shared.clone(),
                }),
                TxHalf::Tcp(shared),
            ))
        }
        Endpoint::TcpIn(a) => {
            let l = TcpListener::bind(resolve(a)?)?;
            l.set_nonblocking(true)?;
            let shared = Arc::new(Mutex::new(None));
            Ok((
                RxHalf::Tcp(TcpRx {
                    listener: Some(l),
                    stream: None,
                    shared: shared.clone(),
                }),
                TxHalf::Tcp(shared),
            ))
        }
        Endpoint::Serial { path, baud } => {
            let opened = serialport::new(path, *baud)
                .data_bits(serialport::DataBits::Eight)
                .parity(serialport::Parity::None)
                .stop_bits(serialport::StopBits::One)
                .flow_control(serialport::FlowControl::None)
                .timeout(READ_TIMEOUT)
                .open_native();
            let port = match opened {
                Ok(p) => p,
                // Only emulators (qemu-user) lack the termios2 calls every Linux kernel has:
                // there, use the device with its current settings (ptys need none).
                Err(e) if e.description.contains("not implemented") => return open_device(path),
                Err(e) => return Err(io::Error::other(e)),
            };
            // Drop what the device buffered before we opened it (stale telemetry).
            let _ = serialport::SerialPort::clear(&port, serialport::ClearBuffer::Input);
            let mut tx = port.try_clone_native().map_err(io::Error::other)?;
            serialport::SerialPort::set_timeout(&mut tx, Duration::from_millis(100))
                .map_err(io::Error::other)?;
            Ok((RxHalf::Serial(Box::new(port)), TxHalf::Serial(Box::new(tx))))
        }
    }
}

fn timed_out(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut | io::ErrorKind::Interrupted
    )
}

impl RxHalf {
    /// For `udpin`: replies go to `from` from now on. Call only after a frame from it was
    /// accepted, so a rejected sender cannot redirect the link.
    pub fn accept_peer(&self, from: SocketAddr) {
        if let RxHalf::Udp(_, peer, true) = self {
            if let Ok(mut p) = peer.lock() {
                *p = Some(from);
            }
        }
    }

    /// Waits up to [`READ_TIMEOUT`] for input. Errors are link failures (the caller retries
    /// after a pause).
    pub fn recv(&mut self, buf: &mut [u8]) -> io::Result<Received> {
        match self {
            RxHalf::Udp(s, _, _) => match s.recv_from(buf) {
                Ok((n, from)) => Ok(Received::Datagram(n, from)),
                Err(e) if timed_out(&e) => Ok(Received::Nothing),
                // ICMP "port unreachable" from a previous send surfaces here on Linux.
                Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(Received::Nothing),
                Err(e) => Err(e),
            },
            RxHalf::Tcp(t) => {
                if t.stream.is_none() {
                    if let Some(l) = &t.listener {
                        match l.accept() {
                            Ok((s, _)) => {
                                s.set_nonblocking(false)?;
                                s.set_read_timeout(Some(READ_TIMEOUT))?;
                                s.set_nodelay(true)?;
                                if let Ok(mut g) = t.shared.lock() {
                                    *g = Some(s.try_clone()?);
                                }
                                t.stream = Some(s);
                            }
                            Err(e) if timed_out(&e) => {
                                std::thread::sleep(READ_TIMEOUT);
                                return Ok(Received::Nothing);
                            }
                            Err(e) => return Err(e),
                        }
                    } else {
                        std::thread::sleep(READ_TIMEOUT);
                        return Ok(Received::Nothing);
                    }
                }
                let s = t.stream.as_mut().expect("stream set above");
                match s.read(buf) {
                    Ok(0) => {
                        // Peer closed: forget it (a listener accepts the next client).
                        t.stream = None;
                        if let Ok(mut g) = t.shared.lock() {
                            *g = None;
                        }
                        Ok(Received::Nothing)
                    }
                    Ok(n) => Ok(Received::Stream(n)),
                    Err(e) if timed_out(&e) => Ok(Received::Nothing),
                    Err(e) => {
                        t.stream = None;
                        Err(e)
                    }
                }
            }
            RxHalf::Serial(p) => match p.read(buf) {
                Ok(0) => Ok(Received::Nothing),
                Ok(n) => Ok(Received::Stream(n)),
                Err(e) if timed_out(&e) => Ok(Received::Nothing),
                Err(e) => Err(e),
            },
            RxHalf::Device(f) => match f.read(buf) {
                Ok(0) => {
                    std::thread::sleep(Duration::from_millis(2));
                    Ok(Received::Nothing)
                }
                Ok(n) => Ok(Received::Stream(n)),
                Err(e) if timed_out(&e) => {
                    std::thread::sleep(Duration::from_millis(2));
                    Ok(Received::Nothing)
                }
                Err(e) => Err(e),
            },
        }
    }
}

impl TxHalf {
    /// Sends one frame. UDP without a known peer (udpin before the first datagram) and TCP
    /// without a client silently drop it.
    pub fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        match self {
            TxHalf::Udp(s, peer) => {
                let dest = peer.lock().ok().and_then(|p| *p);
                match dest {
                    Some(d) => match s.send_to(bytes, d) {
                        Ok(_) => Ok(()),
                        Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => Ok(()),
                        Err(e) => Err(e),
                    },
                    None => Ok(()),
                }
            }
            TxHalf::Tcp(shared) => {
                let mut g = shared
                    .lock()
                    .map_err(|_| io::Error::other("poisoned tcp lock"))?;
                match g.as_mut() {
                    Some(s) => s.write_all(bytes),
                    None => Ok(()),
                }
            }
            TxHalf::Serial(p) => p.write_all(bytes),
            TxHalf::Device(f) => {
                // Non-blocking: a full output buffer drops the rest of the frame (the
                // receiver resynchronises on the next start marker).
                let mut rest = bytes;
                let deadline = std::time::Instant::now() + Duration::from_millis(100);
                while !rest.is_empty() {
                    match f.write(rest) {
                        Ok(n) => rest = &rest[n..],
                        Err(e) if timed_out(&e) && std::time::Instant::now() < deadline => {
                            std::thread::sleep(Duration::from_millis(1))
                        }
                        Err(e) => return Err(e),
                    }
                }
                Ok(())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_rust_mavlink_forms() {
        assert_eq!(
            Endpoint::parse("udpin:0.0.0.0:14551").unwrap(),
            Endpoint::UdpIn("0.0.0.0:14551".into())
        );
        assert_eq!(
            Endpoint::parse("serial:/dev/ttyACM0:921600").unwrap(),
            Endpoint::Serial {
                path: "/dev/ttyACM0".into(),
                baud: 921600
            }
        );
        assert!(Endpoint::parse("tcpout:localhost:5760").is_ok());
        assert!(Endpoint::parse("udpout:[::1]:14550").is_ok());
        for bad in [
            "",
            "udp:1.2.3.4:5",
            "udpin:1.2.3.4",
            "udpin:1.2.3.4:99999",
            "serial:/dev/x:fast",
            "serial::9600",
        ] {
            let e = Endpoint::parse(bad).unwrap_err();
            assert!(e.to_string().contains("udpin:ADDR:PORT"), "{bad}");
        }
    }

    #[test]
    fn source_filter_matches_ip_and_optional_port() {
        let f = SourceFilter::parse("127.0.0.1").unwrap();
        assert!(f.allows(&"127.0.0.1:5000".parse().unwrap()));
        assert!(!f.allows(&"127.0.0.2:5000".parse().unwrap()));
        assert!(f.allows(&"[::ffff:127.0.0.1]:5000".parse().unwrap()));
        let f = SourceFilter::parse("10.0.0.5:1511").unwrap();
        assert!(f.allows(&"10.0.0.5:1511".parse().unwrap()));
        assert!(!f.allows(&"10.0.0.5:1512".parse().unwrap()));
        assert!(SourceFilter::parse("mocap.local").is_err());
    }

    #[test]
    fn udpout_to_a_loopback_peer_binds_loopback_only() {
        let (rx, _tx) = open(&Endpoint::UdpOut("127.0.0.1:9".into())).unwrap();
        let RxHalf::Udp(sock, _, _) = rx else {
            panic!("not a UDP link");
        };
        let local = sock.local_addr().unwrap();
        assert!(local.ip().is_loopback(), "{local}");
    }
}
