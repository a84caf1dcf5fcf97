//! `systemctl stop` and Ctrl-C: the real binary, flying against loopback UDP peers played by
//! the test (low-level controller, mocap bridge, ground station), gets SIGTERM or SIGINT from
//! `kill`. It must exit with status 0, command the low-level controller to disarm
//! (COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM, param1 = 0) if it was armed, and leave a log
//! whose last records read back (flushed and closed, the shutdown's disarm event included).

mod common;

use std::net::{SocketAddr, UdpSocket};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::peers::{self, send_ll_status};
use fahex_firmware::flightlog::{CauseCode, EventKind, LogReader, ModeCode, Record};
use fahex_firmware::mav::frame::{Decoded, Encoder, FrameCheck, FrameParser, SenderFilter};
use mavlink::dialects::common::{MavCmd, MavMessage, ATT_POS_MOCAP_DATA, COMMAND_LONG_DATA};

/// The binary, run directly, or through qemu-user when this test itself runs under qemu.
fn bin() -> Command {
    let exe = env!("CARGO_BIN_EXE_fahex-firmware");
    let direct = Command::new(exe).arg("--version").output();
    if matches!(&direct, Ok(o) if o.status.success()) {
        return Command::new(exe);
    }
    let (qemu, sysroot) = match std::env::consts::ARCH {
        "aarch64" => ("qemu-aarch64", "/usr/aarch64-linux-gnu"),
        "arm" => ("qemu-arm", "/usr/arm-linux-gnueabihf"),
        other => panic!("cannot run the {other} binary"),
    };
    let mut c = Command::new(qemu);
    c.args(["-L", sysroot, exe]);
    c
}

fn decode_all(bytes: &[u8], parser: &mut FrameParser) -> Vec<Decoded> {
    peers::decode_all(bytes, parser, &FrameCheck::new(SenderFilter::Any, None, 0))
}

/// What the fake low-level controller heard.
#[derive(Default)]
struct Heard {
    /// Arm/disarm commands (param1) with the time they arrived.
    arm_cmds: Vec<(Instant, f32)>,
    setpoints: usize,
}

struct Peers {
    done: Arc<AtomicBool>,
    armed: Arc<AtomicBool>,
    heard: Arc<Mutex<Heard>>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

/// Starts the low-level controller (heartbeat and attitude at 50 Hz once it has heard the
/// firmware; arms and disarms on command) and the mocap bridge (hover at 0.8 m, 100 Hz).
fn start_peers(ll: UdpSocket, mocap_to: SocketAddr) -> Peers {
    let done = Arc::new(AtomicBool::new(false));
    let armed = Arc::new(AtomicBool::new(false));
    let heard = Arc::new(Mutex::new(Heard::default()));
    let ll_thread = {
        let (done, armed, heard) = (done.clone(), armed.clone(), heard.clone());
        std::thread::spawn(move || {
            ll.set_read_timeout(Some(Duration::from_millis(10)))
                .unwrap();
            let mut enc = Encoder::new(1, 1, None, 0);
            let mut parser = FrameParser::new();
            let mut buf = [0u8; 2048];
            let mut fw: Option<SocketAddr> = None;
            let mut next = Instant::now();
            while !done.load(Ordering::Relaxed) {
                if let Ok((n, from)) = ll.recv_from(&mut buf) {
                    fw = Some(from);
                    for d in decode_all(&buf[..n], &mut parser) {
                        let mut h = heard.lock().unwrap();
                        match &d.message {
                            MavMessage::COMMAND_LONG(c)
                                if c.command == MavCmd::MAV_CMD_COMPONENT_ARM_DISARM =>
                            {
                                armed.store(c.param1 == 1.0, Ordering::Relaxed);
                                h.arm_cmds.push((Instant::now(), c.param1));
                            }
                            MavMessage::SET_ATTITUDE_TARGET(_) => h.setpoints += 1,
                            _ => {}
                        }
                    }
                }
                if let (Some(fw), true) = (fw, Instant::now() >= next) {
                    next += Duration::from_millis(20);
                    send_ll_status(&ll, &mut enc, fw, armed.load(Ordering::Relaxed));
                }
            }
        })
    };
    let mocap_thread = {
        let done = done.clone();
        std::thread::spawn(move || {
            let s = UdpSocket::bind("127.0.0.1:0").unwrap();
            let mut enc = Encoder::new(1, 197, None, 0);
            while !done.load(Ordering::Relaxed) {
                let f = enc.encode(&MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
                    q: [1.0, 0.0, 0.0, 0.0],
                    z: -0.8,
                    ..ATT_POS_MOCAP_DATA::default()
                }));
                let _ = s.send_to(f.raw_bytes(), mocap_to);
                std::thread::sleep(Duration::from_millis(10));
            }
        })
    };
    Peers {
        done,
        armed,
        heard,
        threads: vec![ll_thread, mocap_thread],
    }
}

/// Waits for the child to exit (at most `limit`), returning its status and the time it took.
fn wait_exit(child: &mut Child, limit: Duration) -> (std::process::ExitStatus, Duration) {
    let t0 = Instant::now();
    loop {
        if let Some(st) = child.try_wait().unwrap() {
            return (st, t0.elapsed());
        }
        if t0.elapsed() > limit {
            let _ = child.kill();
            panic!("the firmware did not exit within {limit:?} of the signal");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

/// Flies (armed or not) for a moment, sends `signal`, and checks the stop.
fn stop_with(signal: &str, arm: bool) {
    let dir = std::env::temp_dir().join(format!("fahex-signals-{}-{signal}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log = dir.join("flight.log");
    let _ = std::fs::remove_file(&log);
    let ll = UdpSocket::bind("127.0.0.1:0").unwrap();
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    gcs.set_read_timeout(Some(Duration::from_millis(10)))
        .unwrap();
    let mocap_port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mocap_addr: SocketAddr = format!("127.0.0.1:{mocap_port}").parse().unwrap();
    let mut child = bin()
        .args([
            "--autopilot",
            &format!("udpout:{}", ll.local_addr().unwrap()),
        ])
        .args(["--mocap", &format!("udpin:{mocap_addr}")])
        .args(["--gcs", &format!("udpout:{}", gcs.local_addr().unwrap())])
        .arg("--log")
        .arg(&log)
        .args(["--duration-s", "30"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let peers = start_peers(ll, mocap_addr);

    // The ground station: wait for the firmware's heartbeat, then arm; fly a second.
    let t0 = Instant::now();
    let mut parser = FrameParser::new();
    let mut buf = [0u8; 4096];
    let mut fw = None;
    let mut armed_at = None;
    let mut gcs_enc = Encoder::new(255, 190, None, 0);
    while t0.elapsed() < Duration::from_secs(10) {
        if let Ok((n, from)) = gcs.recv_from(&mut buf) {
            let _ = decode_all(&buf[..n], &mut parser);
            fw = Some(from);
        }
        if !arm && fw.is_some() && t0.elapsed() > Duration::from_millis(800) {
            break;
        }
        if let (Some(fw), true, None) = (fw, arm, armed_at) {
            if t0.elapsed() > Duration::from_millis(600) {
                let cmd = MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
                    param1: 1.0,
                    command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                    target_system: 1,
                    target_component: 191,
                    ..COMMAND_LONG_DATA::default()
                });
                gcs.send_to(gcs_enc.encode(&cmd).raw_bytes(), fw).unwrap();
                armed_at = Some(Instant::now());
            }
        }
        if armed_at.is_some_and(|t| t.elapsed() > Duration::from_millis(1000)) {
            break;
        }
    }
    assert!(fw.is_some(), "no heartbeat from the firmware");
    if arm {
        assert!(
            peers.armed.load(Ordering::Relaxed),
            "the firmware did not arm"
        );
        assert!(peers.heard.lock().unwrap().setpoints > 5, "no setpoints");
    }

    let kill_at = Instant::now();
    // The shell's `kill` (a builtin, so no procps needed).
    let st = Command::new("sh")
        .args(["-c", &format!("kill -{signal} {}", child.id())])
        .status()
        .unwrap();
    assert!(st.success());
    let (status, took) = wait_exit(&mut child, Duration::from_secs(5));
    std::thread::sleep(Duration::from_millis(50));
    peers.done.store(true, Ordering::Relaxed);
    for t in peers.threads {
        t.join().unwrap();
    }
    let mut stderr = String::new();
    use std::io::Read;
    child
        .stderr
        .take()
        .unwrap()
        .read_to_string(&mut stderr)
        .unwrap();
    eprintln!("SIG{signal}: exited in {took:?}: {stderr}");
    assert_eq!(status.code(), Some(0), "{stderr}");
    assert!(stderr.contains("control periods"), "{stderr}");

    // The low-level controller was told to disarm after the signal (if it was armed).
    let heard = peers.heard.lock().unwrap();
    let disarms = heard
        .arm_cmds
        .iter()
        .filter(|(t, p)| *t >= kill_at && *p == 0.0)
        .count();
    if arm {
        assert!(
            disarms >= 1,
            "no disarm after SIG{signal}: {:?}",
            heard.arm_cmds.len()
        );
        assert!(!peers.armed.load(Ordering::Relaxed));
    } else {
        assert_eq!(disarms, 0, "disarm sent while never armed");
    }

    // The log is complete: no torn frame, and (armed) it ends with the shutdown's disarm.
    let mut rd = LogReader::new(std::fs::File::open(&log).unwrap()).unwrap();
    let recs: Vec<Record> = (&mut rd).map(|r| r.unwrap()).collect();
    assert_eq!((rd.corrupt, rd.truncated), (0, 0));
    // The last record is the shutdown's counters, agreeing with the exit summary.
    let periods_run: u32 = stderr
        .split(" control periods")
        .next()
        .and_then(|h| h.rsplit(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no period count in {stderr}"));
    match recs.last() {
        Some(Record::Counters(c)) => assert_eq!(c.control_periods, periods_run),
        other => panic!("last record {other:?}"),
    }
    if arm {
        let periods = recs
            .iter()
            .filter(|r| matches!(r, Record::Period(p) if p.mode == ModeCode::Nominal))
            .count();
        assert!(periods >= 10, "{periods} nominal periods logged");
        let last_event = recs
            .iter()
            .rev()
            .find_map(|r| match r {
                Record::Event(e) => Some(e.kind),
                _ => None,
            })
            .unwrap();
        assert_eq!(
            last_event,
            EventKind::ModeChange {
                from: ModeCode::Nominal,
                to: ModeCode::Disarmed,
                cause: Some(CauseCode::Commanded),
            }
        );
        // Nothing was flown after it.
        let pos = recs
            .iter()
            .rposition(|r| matches!(r, Record::Event(_)))
            .unwrap();
        assert!(!recs[pos..].iter().any(|r| matches!(r, Record::Period(_))));
        assert!(periods_run >= 10);
    }
}

#[test]
fn sigterm_while_armed_disarms_flushes_the_log_and_exits_0() {
    stop_with("TERM", true);
}

#[test]
fn sigint_while_disarmed_exits_0_with_a_readable_log() {
    stop_with("INT", false);
}
