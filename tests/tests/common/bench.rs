//! The test's end of a serial bench: the firmware on a new pseudo-terminal, a scripted
//! autopilot on its other end, motion capture and the operator on loopback UDP.

use std::ffi::OsStr;
use std::fs::File;
use std::io::{self, Read, Write};
use std::net::UdpSocket;
use std::os::fd::OwnedFd;
use std::path::Path;
use std::process::ExitStatus;
use std::time::{Duration, Instant};

use fahex_e2e::bench::{open_pty, start_firmware, Sender};
use fahex_e2e::procs::{ChildGuard, Collector};
use fahex_firmware::config::FirmwareConfig;
use fahex_sim::mavio::Decoder;
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavState, MavType, COMMAND_LONG_DATA,
    HEARTBEAT_DATA,
};

/// The firmware's MAVLink ids in `cfg`: (system, component, low-level controller's component).
pub fn mavlink_ids(cfg: &FirmwareConfig) -> (u8, u8, u8) {
    let m = &cfg.mavlink;
    (m.system_id, m.component_id, m.low_level_component_id)
}

/// A PX4 heartbeat of a hexarotor, armed (active) or not (standby), with `custom_mode`.
pub fn px4_heartbeat(armed: bool, custom_mode: u32) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode,
        mavtype: MavType::MAV_TYPE_HEXAROTOR,
        autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
        base_mode: base,
        system_status: if armed {
            MavState::MAV_STATE_ACTIVE
        } else {
            MavState::MAV_STATE_STANDBY
        },
        mavlink_version: 3,
    })
}

/// The operator's arm command to `(system, component)`.
pub fn arm_command(system: u8, component: u8) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: system,
        target_component: component,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: 1.0,
        ..COMMAND_LONG_DATA::default()
    })
}

pub struct Bench {
    /// The scripted autopilot's end of the serial line (non-blocking).
    master: File,
    _slave: OwnedFd,
    fw: ChildGuard,
    fw_stderr: Collector,
    start: Instant,
    mocap: UdpSocket,
    gcs: UdpSocket,
    mocap_port: u16,
    gcs_port: u16,
    autopilot: Sender,
    mocap_tx: Sender,
    operator: Sender,
    /// The firmware's frames on the serial line.
    pub dec: Decoder,
    /// The firmware's frames to the operator.
    pub gcs_dec: Decoder,
    /// Serial writes that failed.
    pub write_failures: u32,
    buf: [u8; 4096],
}

impl Bench {
    /// Starts `firmware` on a new pseudo-terminal for `run_s` seconds with the extra arguments
    /// `extra`, its log in `dir`; the scripted autopilot sends as `autopilot`, motion capture
    /// as (1, 197), the operator as (255, 190). The clock starts once the firmware has.
    pub fn start(
        firmware: &Path,
        dir: &Path,
        run_s: f64,
        extra: &[&OsStr],
        autopilot: (u8, u8),
    ) -> Self {
        let (master, slave, pty) = open_pty();
        let bench = start_firmware(firmware, &pty, dir, run_s, extra).unwrap();
        let start = Instant::now();
        let mocap = UdpSocket::bind("127.0.0.1:0").unwrap();
        let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
        gcs.set_nonblocking(true).unwrap();
        Self {
            master,
            _slave: slave,
            fw: bench.process,
            fw_stderr: bench.stderr,
            start,
            mocap,
            gcs,
            mocap_port: bench.mocap_port,
            gcs_port: bench.gcs_port,
            autopilot: Sender::new(u32::from(autopilot.0), autopilot.1),
            mocap_tx: Sender::new(1, 197),
            operator: Sender::new(255, 190),
            dec: Decoder::new(),
            gcs_dec: Decoder::new(),
            write_failures: 0,
            buf: [0u8; 4096],
        }
    }

    /// Seconds since the firmware started.
    pub fn now(&self) -> f64 {
        self.start.elapsed().as_secs_f64()
    }

    /// Everything the firmware wrote to the serial line so far, into [`Bench::dec`].
    pub fn read_serial(&mut self) {
        while let Ok(n @ 1..) = self.master.read(&mut self.buf) {
            self.dec.push(&self.buf[..n]);
        }
    }

    /// A frame from the scripted autopilot on the serial line; a failed write is counted.
    pub fn send_serial(&mut self, m: &MavMessage) {
        if self.master.write_all(&self.autopilot.frame(m)).is_err() {
            self.write_failures += 1;
        }
    }

    /// A motion-capture frame to the firmware.
    pub fn send_mocap(&mut self, m: &MavMessage) {
        let _ = self
            .mocap
            .send_to(&self.mocap_tx.frame(m), ("127.0.0.1", self.mocap_port));
    }

    /// A frame from the operator to the firmware.
    pub fn send_gcs(&mut self, m: &MavMessage) -> io::Result<usize> {
        self.gcs
            .send_to(&self.operator.frame(m), ("127.0.0.1", self.gcs_port))
    }

    /// Everything the firmware sent the operator so far, into [`Bench::gcs_dec`].
    pub fn read_gcs(&mut self) {
        while let Ok(n) = self.gcs.recv(&mut self.buf) {
            self.gcs_dec.push(&self.buf[..n]);
        }
    }

    /// Waits up to 5 s for the firmware to end; its status and standard error.
    pub fn finish(&mut self) -> (Option<ExitStatus>, String) {
        let status = self.fw.wait_timeout(Duration::from_secs(5)).unwrap();
        (status, self.fw_stderr.finish(Duration::from_secs(2)))
    }
}
