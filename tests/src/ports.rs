//! Free UDP ports on the loopback interface.

use std::collections::HashSet;
use std::io;
use std::net::UdpSocket;
use std::sync::Mutex;

static GIVEN: Mutex<Option<HashSet<u16>>> = Mutex::new(None);

/// A UDP port on 127.0.0.1 that was free a moment ago and that this process has not handed out
/// before (tests running in parallel never get the same port). The kernel picks it from its
/// ephemeral range, so another program taking it in between is unlikely but possible.
pub fn free_udp_port() -> io::Result<u16> {
    let mut given = GIVEN.lock().unwrap_or_else(|e| e.into_inner());
    let given = given.get_or_insert_with(HashSet::new);
    for _ in 0..64 {
        let port = UdpSocket::bind("127.0.0.1:0")?.local_addr()?.port();
        if given.insert(port) {
            return Ok(port);
        }
    }
    Err(io::Error::new(
        io::ErrorKind::AddrInUse,
        "no free loopback UDP port",
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ports_are_distinct_and_bindable() {
        let a = free_udp_port().unwrap();
        let b = free_udp_port().unwrap();
        assert_ne!(a, b);
        assert!(a > 0 && b > 0);
        UdpSocket::bind(("127.0.0.1", a)).unwrap();
    }
}
