//! Faults of a real-time flight of the real binaries, each checked for what a user wants: the
//! firmware process dying stops the rotors at the low-level controller's timeout; silent motion
//! capture switches the firmware to its fallback within its timeout plus one control period
//! and ends in a disarm, with no rotor command after it; garbage on the mocap port and on the
//! serial link is counted and dropped while the vehicle flies on.

mod common;

use common::{binaries, exclusive, reference, short_scenario, test_dir, wait_until};
use fahex_e2e::flight::{write_scenario, Flight, FlightSpec};
use fahex_e2e::summary::read_state;
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::flightlog::{CauseCode, EventKind, ModeCode};
use fahex_sim::mocap::Window;
use fahex_sim::scenario::{Fault, FaultDirection, FaultKind};

/// Slack for the scheduling of three processes on a busy two-core machine, s.
const SLACK_S: f64 = 0.25;

#[test]
fn killing_the_firmware_mid_flight_stops_the_rotors_within_the_low_level_timeout() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("firmware_killed");
    let sc = short_scenario(8.0, 1.0, vec![reference(0.0, [0.0, 0.0, 0.8])]);
    let timeout = sc.lowlevel.companion_timeout_s;
    let f_max = sc.vehicle.f_max_n;
    let scenario = write_scenario(&dir, "hover.toml", &sc).unwrap();
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.plots = false;
    let mut flight = Flight::start(&bins, &spec).unwrap();
    wait_until(&flight, 4.5);
    let airborne = flight.telemetry().position_m.is_some_and(|p| p[2] > 0.5);
    let t_kill = flight.kill_firmware().unwrap();
    let o = flight.finish().unwrap();
    let report = fahex_e2e::report::render(&o);
    assert!(airborne, "not flying before the kill\n{report}");
    assert!(o.firmware_killed);

    // The low-level failsafe fired once, after the kill, within the setpoint timeout.
    let fs: Vec<_> = o
        .events
        .iter()
        .filter(|e| e.source == "lowlevel" && e.name() == "failsafe")
        .collect();
    assert_eq!(fs.len(), 1, "{report}");
    assert_eq!(fs[0].field("reason"), Some("companion_timeout"), "{report}");
    let t_fs = fs[0].t_s;
    assert!(
        t_fs > t_kill - 0.05 && t_fs <= t_kill + timeout + SLACK_S,
        "failsafe at {t_fs:.3} s, firmware killed at {t_kill:.3} s\n{report}"
    );
    assert!(!o.summary.armed_at_end, "{report}");

    // From the failsafe on: disarmed, every rotor commanded to zero, and the rotors spun down
    // within their lag (time constant 30 ms).
    let rows = read_state(&o.out_dir.join("state.csv")).unwrap();
    let after: Vec<_> = rows.iter().filter(|r| r.t_s > t_fs + 0.005).collect();
    assert!(!after.is_empty());
    for r in &after {
        assert!(!r.armed, "armed at {:.3} s", r.t_s);
        assert!(r.thrust_cmd_n.iter().all(|&c| c == 0.0), "{r:?}");
        if r.t_s > t_fs + 0.3 {
            assert!(r.thrust_n.iter().all(|&f| f < 0.01 * f_max), "{r:?}");
        }
    }
    // The vehicle is down.
    assert!(o.summary.final_position_m[2] < 0.05, "{report}");
    // The harness kept running to its end and ended cleanly without its companion.
    assert!(
        o.harness_status.is_some_and(|x| x.success()),
        "{}",
        o.harness_stderr
    );
    assert!((o.summary.sim_time_s - 8.0).abs() < 0.01, "{report}");
}

#[test]
fn mocap_silence_falls_back_within_the_timeout_and_then_disarms() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("mocap_silence");
    let start = 4.0;
    let mut sc = short_scenario(10.0, 1.0, vec![reference(0.0, [0.0, 0.0, 0.8])]);
    sc.mocap.dropouts = vec![Window {
        start_s: start,
        end_s: 100.0,
    }];
    let latency = sc.mocap.latency_s;
    let scenario = write_scenario(&dir, "mocap_silence.toml", &sc).unwrap();
    let fw = FirmwareConfig::default();
    let timeout = fw.failsafe.mocap_timeout_s;
    let period = fw.controller.period_s;
    let fallback_max = fw.failsafe.fallback_max_s;
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.plots = false;
    let o = Flight::start(&bins, &spec).unwrap().finish().unwrap();
    let report = fahex_e2e::report::render(&o);

    // In the firmware's own log: the switch to the fallback for lost mocap came when the
    // newest pose was older than the timeout but not by more than one control period.
    let tl = o.timeline.as_ref().expect("firmware log");
    let t_lost = tl
        .events
        .iter()
        .find_map(|e| match e.kind {
            EventKind::ModeChange {
                to: ModeCode::Fallback(CauseCode::MocapLost),
                ..
            } => Some(e.t_s),
            _ => None,
        })
        .unwrap_or_else(|| panic!("no mocap-lost fallback in the firmware log\n{report}"));
    let at = tl
        .periods
        .iter()
        .find(|p| p.t_s >= t_lost - 1e-9)
        .expect("a period at the transition");
    assert_eq!(at.mode, ModeCode::Fallback(CauseCode::MocapLost));
    assert!(
        at.mocap_age_s > timeout && at.mocap_age_s <= timeout + period + 0.02,
        "mocap age {:.3} s at the fallback (timeout {timeout} s, period {period} s)",
        at.mocap_age_s
    );

    // End to end, on the harness's clock: the last pose before the silence reached the
    // firmware `latency` after the dropout began; the operator heard of the fallback within
    // the timeout plus one period of that.
    let heard = o
        .events
        .iter()
        .find(|e| e.field("text") == Some("failsafe: mocap lost, fallback"))
        .unwrap_or_else(|| panic!("no STATUSTEXT for the fallback\n{report}"));
    let delay = heard.t_s - (start + latency);
    assert!(
        delay > timeout - 0.05 && delay <= timeout + period + SLACK_S,
        "fallback reported {delay:.3} s after the mocap went silent\n{report}"
    );

    // The fallback is bounded: the firmware disarms when it expires, the low-level controller
    // disarms with it, and no rotor is commanded afterwards.
    assert!(
        tl.events.iter().any(|e| matches!(
            e.kind,
            EventKind::ModeChange {
                to: ModeCode::Disarmed,
                ..
            }
        )),
        "{report}"
    );
    let disarm = o
        .events
        .iter()
        .find(|e| e.source == "lowlevel" && e.name() == "disarmed" && e.t_s > heard.t_s)
        .unwrap_or_else(|| panic!("the low-level controller was not disarmed\n{report}"));
    assert!(
        disarm.t_s <= heard.t_s + fallback_max + SLACK_S,
        "disarmed {:.3} s after the fallback began\n{report}",
        disarm.t_s - heard.t_s
    );
    let rows = read_state(&o.out_dir.join("state.csv")).unwrap();
    let after: Vec<_> = rows.iter().filter(|r| r.t_s > disarm.t_s + 0.005).collect();
    assert!(!after.is_empty());
    for r in &after {
        assert!(!r.armed, "armed again at {:.3} s", r.t_s);
        assert!(r.thrust_cmd_n.iter().all(|&c| c == 0.0), "{r:?}");
    }
    assert!(!o.summary.armed_at_end, "{report}");
    assert_eq!(o.summary.failsafe_events, 0, "{report}");
    assert!(o.summary.mocap_dropouts > 0, "{report}");
}

/// A small deterministic generator for the garbage (xorshift64).
struct Garbage(u64);

impl Garbage {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// Random bytes, or the start of a MAVLink 2 frame cut short, or a MAVLink 1 start marker
    /// followed by noise.
    fn datagram(&mut self) -> Vec<u8> {
        let n = 1 + (self.next() % 280) as usize;
        let mut v: Vec<u8> = (0..n).map(|_| self.next() as u8).collect();
        match self.next() % 3 {
            0 => {}
            1 => {
                // ATT_POS_MOCAP (id 138) header, payload cut short.
                v = vec![0xFD, 120, 0, 0, 7, 1, 197, 138, 0, 0];
                v.extend((0..(self.next() % 40)).map(|_| self.next() as u8));
            }
            _ => v[0] = 0xFE,
        }
        v
    }
}

#[test]
fn short_mocap_dropouts_and_garbage_on_the_mocap_port_leave_the_vehicle_flying() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("dropouts_and_garbage");
    let hover = [0.0, 0.0, 0.8];
    let mut sc = short_scenario(11.0, 1.0, vec![reference(0.0, hover)]);
    sc.mocap.dropouts = vec![
        Window {
            start_s: 5.0,
            end_s: 5.3,
        },
        Window {
            start_s: 6.5,
            end_s: 6.8,
        },
    ];
    let scenario = write_scenario(&dir, "dropouts.toml", &sc).unwrap();
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.plots = false;
    let flight = Flight::start(&bins, &spec).unwrap();

    // Garbage datagrams at about 50 Hz into the firmware's mocap port from 4 s to 8 s.
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = ("127.0.0.1", flight.mocap_port);
    let mut g = Garbage(0x9E37_79B9_7F4A_7C15);
    let mut sent = 0u32;
    wait_until(&flight, 4.0);
    while flight.time_s() < 8.0 {
        if sock.send_to(&g.datagram(), to).is_ok() {
            sent += 1;
        }
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let o = flight.finish().unwrap();
    let report = fahex_e2e::report::render(&o);
    assert!(sent > 100, "{sent}");

    // The flight went on: armed throughout, no low-level failsafe, no touchdown, well clear
    // of the floor and on track horizontally from 5 s on, back at the hover point at the end.
    // (Each dropout sends the firmware into its mocap-lost fallback, a slow descent, until
    // the pose has been fresh again for a while; the sag is reported, not bounded tightly.)
    assert!(o.summary.armed_at_end, "{report}");
    assert_eq!(o.summary.failsafe_events, 0, "{report}");
    assert_eq!(o.summary.touchdowns, 0, "{report}");
    assert!(o.summary.mocap_dropouts > 0, "{report}");
    let rows = read_state(&o.out_dir.join("state.csv")).unwrap();
    let late: Vec<_> = rows.iter().filter(|r| r.t_s >= 5.0).collect();
    let lowest = late
        .iter()
        .map(|r| r.position_m[2])
        .fold(f64::INFINITY, f64::min);
    let sideways = late
        .iter()
        .map(|r| r.position_m[0].hypot(r.position_m[1]))
        .fold(0.0, f64::max);
    assert!(lowest > 0.1, "down to {lowest:.3} m\n{report}");
    assert!(sideways < 0.05, "{sideways:.3} m off sideways\n{report}");
    let fin = common::distance(o.summary.final_position_m, hover);
    assert!(fin < 0.05, "final error {fin:.3} m\n{report}");
    eprintln!("lowest altitude after the dropouts {lowest:.3} m, largest horizontal error {sideways:.3} m");

    // The garbage was counted and dropped by the firmware.
    let c = o
        .firmware
        .as_ref()
        .and_then(|f| f.counters)
        .expect("firmware counters");
    assert!(c.mocap.malformed() > 0, "{report}");
    assert!(c.mocap.accepted > 500, "{report}");
    eprintln!("{report}");
}

#[test]
fn serial_garbage_both_ways_is_counted_and_dropped_and_the_hover_is_unaffected() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("serial_garbage");
    let hover = [0.0, 0.0, 0.8];
    let (start, end) = (5.0, 11.5);
    let mut sc = short_scenario(14.0, 1.0, vec![reference(0.0, hover)]);
    sc.faults = vec![Fault {
        kind: FaultKind::SerialGarbage,
        start_s: start,
        end_s: end,
        rate_hz: 50.0,
        direction: FaultDirection::Both,
    }];
    let scenario = write_scenario(&dir, "serial_garbage.toml", &sc).unwrap();
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.plots = false;
    let o = Flight::start(&bins, &spec).unwrap().finish().unwrap();
    let report = fahex_e2e::report::render(&o);
    let ll = o.summary.links["autopilot"];
    eprintln!("harness autopilot link: {ll:?}");

    // Both ways: about 50 bursts a second for 6.5 s toward the firmware; fewer into the
    // harness's parser, where a burst waits while a cut frame before it is still undecided
    // (the harness's parser holds it until its claimed length has arrived).
    assert!(ll.injected_tx_bytes > 5000, "{report}");
    assert!(ll.injected_rx_bytes > 2000, "{report}");

    // The harness dropped what it was fed, byte for byte (up to one frame's length for a
    // burst still undecided at the end), and lost no real frame of the firmware's.
    assert!(
        ll.garbage_bytes <= ll.injected_rx_bytes && ll.garbage_bytes + 280 >= ll.injected_rx_bytes,
        "garbage {} B, injected {} B\n{report}",
        ll.garbage_bytes,
        ll.injected_rx_bytes
    );
    assert_eq!(ll.sequence_gaps, 0, "{report}");
    let armed = o.summary.metrics.armed_time_s;
    assert!(
        o.summary.setpoints_accepted as f64 > 0.9 * 20.0 * armed,
        "{} setpoints in {armed:.1} s\n{report}",
        o.summary.setpoints_accepted
    );
    assert_eq!(o.summary.setpoints_rejected, 0, "{report}");

    // The firmware dropped and counted what the harness wrote toward it: skipped garbage
    // bytes plus one byte per rejected candidate frame (bad checksum or unknown id) account
    // for the injected bytes.
    let c = o
        .firmware
        .as_ref()
        .and_then(|f| f.counters)
        .expect("firmware counters");
    let a = c.autopilot;
    let dropped = u64::from(a.garbage_bytes) + u64::from(a.crc) + u64::from(a.unknown_message);
    eprintln!("firmware autopilot link: {a:?}");
    assert!(
        a.garbage_bytes > 0 && a.crc + a.unknown_message > 0,
        "{a:?}\n{report}"
    );
    assert!(
        dropped <= ll.injected_tx_bytes && dropped + 280 >= ll.injected_tx_bytes,
        "firmware dropped {dropped} B, {} B injected\n{report}",
        ll.injected_tx_bytes
    );
    assert_eq!(a.parse + a.unsupported_flags + a.wrong_sender, 0, "{a:?}");
    assert!(a.accepted > 2000, "{a:?}");

    // The flight: no failsafe on either side, armed to the end, within 5 cm of the hover
    // point from the start of the garbage to the end.
    assert_eq!(o.summary.failsafe_events, 0, "{report}");
    assert!(o.summary.armed_at_end, "{report}");
    assert_eq!(o.summary.touchdowns, 0, "{report}");
    let fw = o.firmware.as_ref().unwrap();
    assert_eq!(fw.fallback_periods, 0, "{report}");
    assert_eq!(c.fallbacks, 0, "{report}");
    let rows = read_state(&o.out_dir.join("state.csv")).unwrap();
    let worst = rows
        .iter()
        .filter(|r| r.t_s >= start)
        .map(|r| common::distance(r.position_m, hover))
        .fold(0.0, f64::max);
    eprintln!("largest distance from the hover point during and after the garbage: {worst:.4} m");
    assert!(worst < 0.05, "{worst:.3} m off\n{report}");
    eprintln!("{report}");
}
