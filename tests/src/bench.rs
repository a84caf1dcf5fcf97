//! A serial bench: a raw pseudo-terminal pair for the firmware's `serial:` endpoint, MAVLink 2
//! framing for the scripted peers on its other end, and the firmware started on it.

use std::ffi::OsStr;
use std::fs::File;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};
use std::path::Path;
use std::process::{Command, Stdio};

use mavlink::dialects::common::{MavMessage, ATTITUDE_QUATERNION_DATA, ATT_POS_MOCAP_DATA};
use mavlink::MavHeader;

use crate::ports::free_udp_port;
use crate::procs::{ChildGuard, Collector};

/// A pseudo-terminal pair in raw mode: (master, slave, slave path). The slave stays open for
/// the test's lifetime so that the master never sees a hang-up while the firmware opens it.
pub fn open_pty() -> (File, OwnedFd, String) {
    let mut master: libc::c_int = -1;
    let mut slave: libc::c_int = -1;
    let mut name = [0 as libc::c_char; 128];
    // SAFETY: a zeroed termios is a valid value to fill; cfmakeraw only writes to it.
    let mut tio: libc::termios = unsafe { std::mem::zeroed() };
    unsafe { libc::cfmakeraw(&mut tio) };
    // SAFETY: every pointer is valid for the call; `name` holds more than the kernel's longest
    // pts path; the window size may be null.
    let r = unsafe {
        libc::openpty(
            &mut master,
            &mut slave,
            name.as_mut_ptr(),
            &tio,
            std::ptr::null(),
        )
    };
    assert_eq!(r, 0, "openpty: {}", std::io::Error::last_os_error());
    // SAFETY: openpty returned two new descriptors that nothing else owns.
    let (master, slave) = unsafe { (OwnedFd::from_raw_fd(master), OwnedFd::from_raw_fd(slave)) };
    // SAFETY: fcntl on a descriptor we own.
    unsafe {
        let fl = libc::fcntl(master.as_raw_fd(), libc::F_GETFL);
        assert!(fl >= 0);
        assert_eq!(
            libc::fcntl(master.as_raw_fd(), libc::F_SETFL, fl | libc::O_NONBLOCK),
            0
        );
    }
    // SAFETY: openpty wrote a NUL-terminated path into `name`.
    let path = unsafe { std::ffi::CStr::from_ptr(name.as_ptr()) }
        .to_string_lossy()
        .into_owned();
    (File::from(master), slave, path)
}

/// One MAVLink 2 frame from `(system, component)` with a running sequence number.
pub struct Sender {
    header: MavHeader,
}

impl Sender {
    pub fn new(system_id: u32, component_id: u8) -> Self {
        Self {
            header: MavHeader {
                system_id,
                component_id,
                sequence: 0,
            },
        }
    }

    pub fn frame(&mut self, m: &MavMessage) -> Vec<u8> {
        let mut v = Vec::new();
        mavlink::write_v2_msg(&mut v, self.header, m).expect("writing to memory");
        self.header.sequence = self.header.sequence.wrapping_add(1);
        v
    }
}

/// A flight controller's ATTITUDE_QUATERNION of a level vehicle at rest, at `t_s` after boot.
pub fn level_attitude(t_s: f64) -> MavMessage {
    MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        time_boot_ms: (t_s * 1e3) as u32,
        q1: 1.0,
        ..ATTITUDE_QUATERNION_DATA::default()
    })
}

/// A motion-capture sample of a level vehicle at `ned_m` (NED, m), captured at `t_s`.
pub fn level_mocap(t_s: f64, ned_m: [f32; 3]) -> MavMessage {
    MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
        time_usec: (t_s * 1e6) as u64,
        q: [1.0, 0.0, 0.0, 0.0],
        x: ned_m[0],
        y: ned_m[1],
        z: ned_m[2],
        ..ATT_POS_MOCAP_DATA::default()
    })
}

/// The firmware binary started on a serial bench.
pub struct BenchFirmware {
    pub process: ChildGuard,
    /// Its standard error, collected as it comes.
    pub stderr: Collector,
    /// The loopback UDP ports it listens on for mocap and for a ground station.
    pub mocap_port: u16,
    pub gcs_port: u16,
}

/// Starts `firmware` with its low-level link on the serial device `pty` at 921600 baud,
/// motion capture and a ground station on free loopback UDP ports (`udpin`), its flight log
/// `firmware.log` in `dir`, running `run_s` seconds; `extra` are more arguments (e.g.
/// `--config FILE`).
pub fn start_firmware(
    firmware: &Path,
    pty: &str,
    dir: &Path,
    run_s: f64,
    extra: &[&OsStr],
) -> io::Result<BenchFirmware> {
    let mocap_port = free_udp_port()?;
    let gcs_port = free_udp_port()?;
    let mut cmd = Command::new(firmware);
    cmd.args(extra)
        .arg("--autopilot")
        .arg(format!("serial:{pty}:921600"))
        .arg("--mocap")
        .arg(format!("udpin:127.0.0.1:{mocap_port}"))
        .arg("--gcs")
        .arg(format!("udpin:127.0.0.1:{gcs_port}"))
        .arg("--log")
        .arg(dir.join("firmware.log"))
        .arg("--duration-s")
        .arg(run_s.to_string())
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    let mut process = ChildGuard::spawn("fahex-firmware", &mut cmd)?;
    let err = process
        .child_mut()
        .stderr
        .take()
        .ok_or_else(|| io::Error::other("no stderr"))?;
    Ok(BenchFirmware {
        process,
        stderr: Collector::start(err, None),
        mocap_port,
        gcs_port,
    })
}
