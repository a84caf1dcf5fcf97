//! The firmware's link security in a real-time flight: a spoofed mocap stream from another
//! loopback address is dropped and counted while the vehicle holds its hover; with MAVLink
//! signing on, unsigned and wrongly signed ground-station commands are dropped and counted and
//! nothing arms, until a correctly signed arm command arrives.

mod common;

use std::net::UdpSocket;
use std::path::Path;
use std::time::Duration;

use common::{binaries, exclusive, reference, short_scenario, test_dir, wait_until};
use fahex_e2e::flight::{write_scenario, Flight, FlightSpec};
use fahex_e2e::summary::read_state;
use fahex_firmware::config::FirmwareConfig;
use fahex_sim::mavio::Encoder;
use mavlink::dialects::common::{MavCmd, MavMessage, ATT_POS_MOCAP_DATA, COMMAND_LONG_DATA};
use mavlink::{MavHeader, SigningConfig, SigningData};

fn write_config(dir: &Path, cfg: &FirmwareConfig) -> std::path::PathBuf {
    let path = dir.join("firmware.toml");
    std::fs::write(&path, toml::to_string_pretty(cfg).unwrap()).unwrap();
    path
}

#[test]
fn a_spoofed_mocap_stream_from_another_address_is_dropped_and_the_vehicle_holds() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("spoofed_mocap");
    let sc = short_scenario(9.0, 1.0, vec![reference(0.0, [0.0, 0.0, 0.8])]);
    let scenario = write_scenario(&dir, "hover.toml", &sc).unwrap();
    // Only the harness's address may send motion capture.
    let mut cfg = FirmwareConfig::default();
    cfg.security.mocap_source = Some("127.0.0.1".into());
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.firmware_config = Some(write_config(&dir, &cfg));
    spec.plots = false;
    let flight = Flight::start(&bins, &spec).unwrap();

    // From 127.0.0.2 (still the loopback interface): well-formed ATT_POS_MOCAP at 100 Hz
    // claiming the vehicle is 1 m north of where it is, from 3 s to 7 s.
    let spoofer = UdpSocket::bind("127.0.0.2:0").unwrap();
    let to = ("127.0.0.1", flight.mocap_port);
    let mut enc = Encoder::new(1, 197);
    let mut sent = 0u64;
    wait_until(&flight, 3.0);
    while flight.time_s() < 7.0 {
        let m = MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
            time_usec: (flight.time_s() * 1e6) as u64,
            q: [1.0, 0.0, 0.0, 0.0],
            x: -1.0,
            y: 0.0,
            z: -0.8,
            ..ATT_POS_MOCAP_DATA::default()
        });
        let mut buf = Vec::new();
        enc.encode(&m, &mut buf);
        if spoofer.send_to(&buf, to).is_ok() {
            sent += 1;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let o = flight.finish().unwrap();
    let report = fahex_e2e::report::render(&o);
    assert!(sent > 200, "{sent}");

    let c = o
        .firmware
        .as_ref()
        .and_then(|f| f.counters)
        .expect("firmware counters");
    assert!(
        u64::from(c.mocap.wrong_source) >= sent * 9 / 10,
        "{} of {sent} spoofed frames rejected\n{report}",
        c.mocap.wrong_source
    );
    assert!(c.mocap.accepted > 600, "{report}");
    // The vehicle never moved toward the spoofed pose.
    let rows = read_state(&o.out_dir.join("state.csv")).unwrap();
    let sideways = rows
        .iter()
        .filter(|r| r.t_s >= 3.0)
        .map(|r| r.position_m[0].hypot(r.position_m[1]))
        .fold(0.0, f64::max);
    assert!(sideways < 0.02, "{sideways:.3} m off\n{report}");
    assert!(o.summary.armed_at_end, "{report}");
    assert_eq!(o.summary.failsafe_events, 0, "{report}");
    // The ground station was told.
    assert!(
        o.events
            .iter()
            .any(|e| e.field("text").is_some_and(|t| t.starts_with("security:"))),
        "{report}"
    );
}

fn arm_command() -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: 1,
        target_component: 191,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        confirmation: 0,
        param1: 1.0,
        ..COMMAND_LONG_DATA::default()
    })
}

/// One MAVLink 2 frame from the ground station (255/190), signed with `key`.
fn signed_frame(key: [u8; 32], seq: u8, msg: &MavMessage) -> Vec<u8> {
    let signing = SigningData::from_config(SigningConfig::new(key, 0, true, false));
    let header = MavHeader {
        system_id: 255,
        component_id: 190,
        sequence: seq,
    };
    let mut out = Vec::new();
    mavlink::write_v2_msg_signed(&mut out, header, msg, Some(&signing)).unwrap();
    out
}

#[test]
fn with_signing_on_unsigned_and_badly_signed_commands_are_dropped_until_a_signed_arm() {
    let _one = exclusive();
    let bins = binaries();
    let dir = test_dir("signing");
    // The harness's operator arms at 1 s, unsigned: it must not take effect.
    let sc = short_scenario(9.0, 1.0, vec![reference(0.0, [0.0, 0.0, 0.8])]);
    let scenario = write_scenario(&dir, "hover.toml", &sc).unwrap();
    let key: [u8; 32] = std::array::from_fn(|i| (i as u8).wrapping_mul(37).wrapping_add(11));
    let wrong: [u8; 32] = std::array::from_fn(|i| (i as u8).wrapping_mul(53).wrapping_add(5));
    std::fs::write(dir.join("gcs.key"), key).unwrap();
    let mut cfg = FirmwareConfig::default();
    cfg.security.signing_key_file = Some(dir.join("gcs.key"));
    let mut spec = FlightSpec::new(dir.join("out"));
    spec.scenario = Some(scenario);
    spec.firmware_config = Some(write_config(&dir, &cfg));
    spec.plots = false;
    let flight = Flight::start(&bins, &spec).unwrap();

    // Arm commands signed with the wrong key at 10 Hz from 2 s to 4 s, then one signed
    // correctly, repeated until the vehicle arms.
    let gcs = UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = ("127.0.0.1", flight.gcs_port);
    let mut seq = 0u8;
    let mut bad_sent = 0u32;
    wait_until(&flight, 2.0);
    while flight.time_s() < 4.0 {
        if gcs
            .send_to(&signed_frame(wrong, seq, &arm_command()), to)
            .is_ok()
        {
            bad_sent += 1;
        }
        seq = seq.wrapping_add(1);
        std::thread::sleep(Duration::from_millis(100));
    }
    let t_good = flight.time_s();
    while flight.time_s() < t_good + 1.0 {
        let _ = gcs.send_to(&signed_frame(key, seq, &arm_command()), to);
        seq = seq.wrapping_add(1);
        std::thread::sleep(Duration::from_millis(200));
    }
    let o = flight.finish().unwrap();
    let report = fahex_e2e::report::render(&o);
    assert!(bad_sent >= 15, "{bad_sent}");

    let c = o
        .firmware
        .as_ref()
        .and_then(|f| f.counters)
        .expect("firmware counters");
    assert!(c.gcs.unsigned > 0, "unsigned frames not counted\n{report}");
    assert!(
        c.gcs.bad_signature >= bad_sent,
        "{} of {bad_sent} badly signed frames rejected\n{report}",
        c.gcs.bad_signature
    );
    // Nothing armed before the correctly signed command; it armed after it.
    let armed: Vec<f64> = o
        .events
        .iter()
        .filter(|e| e.source == "lowlevel" && e.name() == "armed")
        .map(|e| e.t_s)
        .collect();
    assert_eq!(armed.len(), 1, "{armed:?}\n{report}");
    assert!(
        armed[0] >= t_good - 0.05 && armed[0] < t_good + 1.0,
        "armed at {:.3} s, signed arm sent from {t_good:.3} s\n{report}",
        armed[0]
    );
    let rows = read_state(&o.out_dir.join("state.csv")).unwrap();
    for r in rows.iter().filter(|r| r.t_s < t_good - 0.05) {
        assert!(!r.armed && r.landed, "moved before the signed arm: {r:?}");
    }
    assert!(o.summary.armed_at_end, "{report}");
}
