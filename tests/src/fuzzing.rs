//! The bodies of the fuzz targets (`fuzz/`, run with `cargo +nightly fuzz`), kept here so that
//! the seed corpus and every input a fuzzer ever found replay as ordinary tests
//! (`tests/tests/fuzz_replay.rs`) on the stable toolchain.
//!
//! One target per byte-level input of the two programs:
//!
//! | target | input | path through the code |
//! | --- | --- | --- |
//! | `fw_autopilot` | serial bytes from the low-level controller | firmware frame parser (stream) → codec → flight loop |
//! | `fw_gcs` | ground-station datagrams, signing on or off | firmware frame parser (datagrams, signature check, sender filter) → codec → flight loop |
//! | `fw_mocap` | motion-capture datagrams | firmware frame parser → codec (the mocap decoder) → estimator in the flight loop |
//! | `sim_autopilot` | serial bytes from the companion | harness decoder → low-level controller → plant |
//! | `sim_gcs` | ground-station bytes from the companion | harness decoder → operator |
//! | `core_config` | vehicle and structure TOML | the core's file parsers |
//! | `fw_config` | firmware configuration TOML | parse, validate, build both controllers and the loop |
//! | `scenario` | harness scenario TOML | parse, validate, build and step the simulation |
//! | `fw_log` | a flight log file | the log reader |
//!
//! Every target asserts what must hold for any input: no panic, every value that leaves an
//! accepting stage finite (setpoints, telemetry, rotor commands, parsed models), and the
//! counters accounting for what came in (frames handed on = frames counted as accepted; every
//! byte the harness's decoder received is garbage, part of a frame or still buffered; every
//! frame of a log is a record or counted as corrupt).
//!
//! Input layouts: byte 0 of a stream target sets how the rest is cut into reads; a datagram
//! target reads `[len_lo, len_hi, bytes…]` records (the last one takes what is left).

use fahex_core::lie::Se3;
use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::control::AnalyticController;
use fahex_firmware::flight::{
    FlightLoop, FrozenClock, GcsMsg, Input, LowLevelMsg, Outputs, ShellStatus,
};
use fahex_firmware::flightlog::{LogHeader, LogReader, LogWriter, Record};
use fahex_firmware::mav::codec::{Codec, Decoded, LinkRole};
use fahex_firmware::mav::frame::{
    Decoded as Frame, Encoder, FrameCheck, FrameParser, RxCounters, RxSnapshot, SenderFilter,
};
use fahex_sim::mavio::{Decoder, Encoder as SimEncoder, Msg};
use fahex_sim::scenario::Scenario;
use fahex_sim::sim::Sim;
use mavlink::dialects::common::{
    MavAutopilot, MavCmd, MavFrame, MavMessage, MavModeFlag, MavResult, MavSeverity, MavState,
    MavType, PositionTargetTypemask, ATTITUDE_QUATERNION_DATA, ATT_POS_MOCAP_DATA,
    COMMAND_ACK_DATA, COMMAND_LONG_DATA, HEARTBEAT_DATA, NAMED_VALUE_FLOAT_DATA,
    SET_ATTITUDE_TARGET_DATA, SET_POSITION_TARGET_LOCAL_NED_DATA, STATUSTEXT_DATA,
};
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion};

/// The ground-station signing key of the `fw_gcs` target (and its signed seeds).
pub const GCS_KEY: [u8; 32] = [0x5A; 32];

/// A fuzz target: its name (the folder of its corpus) and its body.
pub type Target = (&'static str, fn(&[u8]));

/// Every target.
pub const TARGETS: &[Target] = &[
    ("fw_autopilot", fw_autopilot),
    ("fw_gcs", fw_gcs),
    ("fw_mocap", fw_mocap),
    ("sim_autopilot", sim_autopilot),
    ("sim_gcs", sim_gcs),
    ("core_config", core_config),
    ("fw_config", fw_config),
    ("scenario", scenario),
    ("fw_log", fw_log),
];

/// The body of the target called `name`.
pub fn target(name: &str) -> Option<fn(&[u8])> {
    TARGETS.iter().find(|(n, _)| *n == name).map(|(_, f)| *f)
}

/// Cuts `bytes` into reads of 1 to 64 bytes, sizes drawn from `seed` (a serial driver hands
/// over whatever arrived).
fn reads(seed: u8, bytes: &[u8]) -> Vec<&[u8]> {
    let mut x = u32::from(seed) | 0x100;
    let mut out = Vec::new();
    let mut rest = bytes;
    while !rest.is_empty() {
        x = x.wrapping_mul(1_103_515_245).wrapping_add(12_345);
        let n = if seed == 0 {
            rest.len()
        } else {
            1 + (x >> 16) as usize % 64
        };
        let (a, b) = rest.split_at(n.min(rest.len()));
        out.push(a);
        rest = b;
    }
    out
}

/// Splits `[len_lo, len_hi, bytes…]` records into datagrams.
fn datagrams(mut bytes: &[u8]) -> Vec<&[u8]> {
    let mut out = Vec::new();
    while bytes.len() >= 2 {
        let n = usize::from(u16::from_le_bytes([bytes[0], bytes[1]]));
        let body = &bytes[2..];
        let (a, b) = body.split_at(n.min(body.len()));
        out.push(a);
        bytes = b;
    }
    out
}

/// Datagram records of `frames`, one frame per datagram.
pub fn datagram_records(frames: &[Vec<u8>]) -> Vec<u8> {
    let mut v = Vec::new();
    for f in frames {
        v.extend_from_slice(&(f.len() as u16).to_le_bytes());
        v.extend_from_slice(f);
    }
    v
}

fn finite(xs: &[f64]) -> bool {
    xs.iter().all(|x| x.is_finite())
}

fn codec(cfg: &FirmwareConfig) -> Codec {
    Codec::from_config(cfg)
}

fn new_loop(cfg: &FirmwareConfig) -> FlightLoop<AnalyticController> {
    let c = AnalyticController::from_config(cfg, cfg.controller.period_s)
        .expect("the default configuration is valid");
    FlightLoop::new(cfg, c).expect("the default configuration is valid")
}

/// Step `k` of a hovering flight: the loop at 0.01·`k` s on [`nominal_inputs`]; returns the time.
fn nominal_step(fl: &mut FlightLoop<AnalyticController>, k: u32, out: &mut Outputs) -> f64 {
    let t = 0.01 * f64::from(k);
    fl.step(
        t,
        &nominal_inputs(t),
        &ShellStatus::default(),
        &FrozenClock(t),
        out,
    );
    t
}

/// What the loop sends must be finite, and the codec must turn it into messages that frame.
fn check_outputs(codec: &Codec, cfg: &FirmwareConfig, out: &Outputs, t_s: f64) {
    let mut enc = Encoder::new(1, 191, None, 0);
    for m in &out.low_level {
        if let LowLevelMsg::Setpoint(s) = m {
            assert!(
                finite(s.force.as_slice()) && finite(s.rate.as_slice()),
                "non-finite setpoint {s:?}"
            );
        }
        let msg = codec.encode_low_level(m, cfg.vehicle.f_max_n, t_s);
        if let MavMessage::SET_ATTITUDE_TARGET(d) = &msg {
            assert!(
                d.q.iter().all(|x| x.is_finite())
                    && d.thrust_body
                        .iter()
                        .all(|x| x.is_finite() && x.abs() <= 1.0)
                    && [d.body_roll_rate, d.body_pitch_rate, d.body_yaw_rate]
                        .iter()
                        .all(|x| x.is_finite()),
                "bad SET_ATTITUDE_TARGET {d:?}"
            );
        }
        assert!(enc.encode(&msg).raw_bytes().len() > 10);
    }
    for g in &out.gcs {
        match g {
            GcsMsg::Attitude { q, omega, .. } => {
                assert!(finite(q) && finite(omega), "non-finite attitude {g:?}")
            }
            GcsMsg::Position { p, v, .. } => {
                assert!(finite(p) && finite(v), "non-finite position {g:?}")
            }
            GcsMsg::Named { value, .. } => assert!(value.is_finite(), "{g:?}"),
            _ => {}
        }
        assert!(enc.encode(&codec.encode_gcs(g)).raw_bytes().len() > 10);
    }
}

fn check_estimate(fl: &FlightLoop<AnalyticController>) {
    if let Some(e) = fl.last_estimate() {
        assert!(e.pose.is_finite() && finite(e.twist.as_slice()), "{e:?}");
    }
    let r: Se3 = fl.reference();
    assert!(r.is_finite(), "non-finite reference {r:?}");
}

/// Runs the flight loop over the inputs decoded from `batches` (one loop step of 10 ms each),
/// with a live low-level controller and mocap stream alongside when `supply` is set, so that
/// the loop flies and the fuzzed input reaches the controller.
fn drive_loop(cfg: &FirmwareConfig, batches: &[Vec<Input>], supply: bool) {
    let codec = codec(cfg);
    let mut fl = new_loop(cfg);
    let mut out = Outputs::default();
    let shell = ShellStatus::default();
    let mut inputs = Vec::new();
    for (k, batch) in batches.iter().enumerate() {
        let t = 0.01 * (k + 1) as f64;
        inputs.clear();
        if supply {
            inputs.extend(nominal_inputs(t));
        }
        inputs.extend_from_slice(batch);
        fl.step(t, &inputs, &shell, &FrozenClock(t), &mut out);
        check_outputs(&codec, cfg, &out, t);
        check_estimate(&fl);
    }
}

/// A hovering vehicle's inputs at `t`: a mocap pose at 0.8 m, the low-level controller armed
/// and its attitude, and (at 0.05 s) the operator's arm command.
fn nominal_inputs(t: f64) -> Vec<Input> {
    let mut v = vec![
        Input::Mocap {
            t_s: t,
            capture_s: Some(t),
            q: [1.0, 0.0, 0.0, 0.0],
            p: [0.0, 0.0, 0.8],
        },
        Input::LowLevelHeartbeat {
            t_s: t,
            armed: t > 0.1,
            custom_mode: 0,
        },
        Input::LowLevelAttitude {
            t_s: t,
            q: [1.0, 0.0, 0.0, 0.0],
            omega: [0.0; 3],
        },
    ];
    if (t - 0.05).abs() < 1e-9 {
        v.push(Input::ArmDisarm {
            from: fahex_firmware::flight::Peer {
                system_id: 255,
                component_id: 190,
            },
            arm: true,
        });
    }
    v
}

/// Decodes one frame on `role` and collects the input.
fn collect(codec: &Codec, role: LinkRole, t: f64, d: &Frame) -> Option<Input> {
    match codec.decode(role, t, &d.header, &d.message) {
        Decoded::Input(i) => Some(i),
        // Parameter requests go to the parameter server, not the flight loop.
        Decoded::Param(_) | Decoded::Ignored | Decoded::Unexpected => None,
    }
}

/// How a firmware link hands its bytes to the frame parser:
/// [`FrameParser::push_stream`] or [`FrameParser::push_datagram`].
type Push = fn(&mut FrameParser, &[u8], &FrameCheck, &RxCounters, &mut dyn FnMut(Frame));

/// One firmware link under fuzzing: how its bytes arrive, whom it accepts and in what role the
/// codec reads its frames.
struct FwLink {
    push: Push,
    check: FrameCheck,
    role: LinkRole,
}

/// Feeds `chunks` (the link's reads or datagrams, `bytes` in all) through the link's frame
/// parser and codec, checking every frame handed on (its sender, then `on_frame` with the
/// input it decoded to) and the counters against what came in. Returns the counters, for the
/// link's own checks, and the decoded inputs of each chunk.
fn fw_link(
    cfg: &FirmwareConfig,
    link: &FwLink,
    bytes: &[u8],
    chunks: Vec<&[u8]>,
    on_frame: impl Fn(&Frame, Option<&Input>),
) -> (RxSnapshot, Vec<Vec<Input>>) {
    let codec = codec(cfg);
    let counters = RxCounters::default();
    let mut parser = FrameParser::new();
    let mut handed_on = 0u32;
    let mut batches = Vec::new();
    for (k, chunk) in chunks.into_iter().enumerate() {
        let t = 0.01 * (k + 1) as f64;
        let mut batch = Vec::new();
        (link.push)(&mut parser, chunk, &link.check, &counters, &mut |d| {
            handed_on += 1;
            assert!(link.check.senders.allows(&d.header), "{:?}", d.header);
            let input = collect(&codec, link.role, t, &d);
            on_frame(&d, input.as_ref());
            batch.extend(input);
        });
        batches.push(batch);
    }
    let s = counters.snapshot();
    assert_eq!(s.accepted, handed_on);
    assert!(s.garbage_bytes as usize <= bytes.len());
    (s, batches)
}

/// Serial bytes from the low-level controller into the firmware.
pub fn fw_autopilot(data: &[u8]) {
    let Some((&seed, bytes)) = data.split_first() else {
        return;
    };
    let cfg = FirmwareConfig::default();
    let senders = SenderFilter::Exact {
        system_id: cfg.mavlink.system_id,
        component_id: cfg.mavlink.low_level_component_id,
    };
    let link = FwLink {
        push: FrameParser::push_stream,
        check: FrameCheck::new(senders, None, 0),
        role: LinkRole::Autopilot,
    };
    let (_, batches) = fw_link(&cfg, &link, bytes, reads(seed, bytes), |_, _| {});
    drive_loop(&cfg, &batches, seed & 1 == 1);
}

/// Ground-station datagrams into the firmware; byte 0's low bit turns signing on.
pub fn fw_gcs(data: &[u8]) {
    let Some((&opt, bytes)) = data.split_first() else {
        return;
    };
    let signing = opt & 1 == 1;
    let cfg = FirmwareConfig::default();
    let senders = SenderFilter::Systems(cfg.security.gcs_system_ids.clone());
    let link = FwLink {
        push: FrameParser::push_datagram,
        check: FrameCheck::new(
            senders,
            signing.then_some(GCS_KEY),
            cfg.security.signing_link_id,
        ),
        role: LinkRole::Gcs,
    };
    let only_signed = |d: &Frame, _: Option<&Input>| {
        if signing {
            assert!(
                d.signed && d.version == MavlinkVersion::V2,
                "unsigned frame passed"
            );
        }
    };
    let (s, batches) = fw_link(&cfg, &link, bytes, datagrams(bytes), only_signed);
    if !signing {
        assert_eq!(s.unsigned + s.bad_signature, 0);
    }
    drive_loop(&cfg, &batches, opt & 2 == 2);
}

/// Motion-capture datagrams into the firmware's mocap decoder and estimator.
pub fn fw_mocap(data: &[u8]) {
    let Some((&opt, bytes)) = data.split_first() else {
        return;
    };
    let cfg = FirmwareConfig::default();
    let codec = codec(&cfg);
    let link = FwLink {
        push: FrameParser::push_datagram,
        check: FrameCheck::new(SenderFilter::Any, None, 0),
        role: LinkRole::Mocap,
    };
    let only_poses = |_: &Frame, i: Option<&Input>| {
        if let Some(i) = i {
            assert!(matches!(i, Input::Mocap { .. }), "{i:?}");
        }
    };
    let (_, batches) = fw_link(&cfg, &link, bytes, datagrams(bytes), only_poses);
    // With `opt` odd the low-level controller is live and armed as well, so the decoded poses
    // drive the controller; otherwise they only feed the estimator.
    let mut fl = new_loop(&cfg);
    let mut out = Outputs::default();
    for (k, batch) in batches.iter().enumerate() {
        let t = 0.01 * (k + 1) as f64;
        let mut inputs: Vec<Input> = Vec::new();
        if opt & 1 == 1 {
            inputs.extend(
                nominal_inputs(t)
                    .into_iter()
                    .filter(|i| !matches!(i, Input::Mocap { .. })),
            );
        }
        inputs.extend_from_slice(batch);
        fl.step(
            t,
            &inputs,
            &ShellStatus::default(),
            &FrozenClock(t),
            &mut out,
        );
        check_outputs(&codec, &cfg, &out, t);
        check_estimate(&fl);
    }
}

/// Feeds `bytes` to the harness's decoder in reads cut by `seed` and checks its accounting;
/// returns the decoded messages per read.
fn sim_decode(seed: u8, bytes: &[u8]) -> Vec<Vec<(MavHeader, Msg)>> {
    let mut dec = Decoder::new();
    let mut per_read = Vec::new();
    let mut got = 0u64;
    for r in reads(seed, bytes) {
        dec.push(r);
        let mut msgs = Vec::new();
        while let Some(m) = dec.next_message() {
            msgs.push(m);
        }
        got += msgs.len() as u64;
        per_read.push(msgs);
        let s = dec.stats;
        assert_eq!(
            s.bytes_in,
            s.garbage_bytes + dec.frame_bytes() + dec.buffered() as u64,
            "bytes unaccounted for: {s:?}"
        );
    }
    let s = dec.stats;
    assert_eq!(s.bytes_in, bytes.len() as u64);
    assert_eq!(s.frames_in, got);
    per_read
}

fn check_sim(sim: &Sim) {
    let st = sim.plant.state();
    assert!(
        finite(st.p.as_slice())
            && finite(st.v.as_slice())
            && finite(st.w.as_slice())
            && finite(st.r.as_slice()),
        "non-finite plant state {st:?}"
    );
    let f_max = sim.scenario.vehicle.f_max_n;
    for c in sim.lowlevel.output() {
        assert!(
            c.is_finite() && (0.0..=f_max).contains(&c),
            "rotor command {c}"
        );
    }
    let sp = sim.lowlevel.setpoint();
    assert!(
        finite(sp.force.as_slice()) && finite(sp.rate.as_slice()),
        "{sp:?}"
    );
}

fn fuzz_sim() -> Sim {
    let mut sc = Scenario {
        duration_s: 10.0,
        real_time: false,
        ..Scenario::default()
    };
    sc.operator.arm_at_s = None;
    Sim::new(sc).expect("the default scenario is valid")
}

/// Feeds a fuzz input (byte 0 the seed that cuts the reads) to a fresh harness: each read's
/// messages through `handle`, then one step, checked, then `drain` of what it sent. `None` for
/// an empty input.
fn sim_fed(
    data: &[u8],
    handle: fn(&mut Sim, &MavHeader, &Msg),
    drain: fn(&mut Sim),
) -> Option<Sim> {
    let (&seed, bytes) = data.split_first()?;
    let mut sim = fuzz_sim();
    for msgs in sim_decode(seed, bytes) {
        for (h, m) in &msgs {
            handle(&mut sim, h, m);
        }
        sim.step();
        check_sim(&sim);
        drain(&mut sim);
    }
    Some(sim)
}

/// Bytes from the companion on the harness's low-level link: decoder, low-level controller,
/// plant (1 ms per read).
pub fn sim_autopilot(data: &[u8]) {
    sim_fed(data, Sim::handle_autopilot, |sim| {
        sim.outbox.autopilot.clear();
        sim.outbox.mocap.clear();
        sim.outbox.gcs.clear();
    });
}

/// Bytes from the companion on the harness's ground-station link: decoder, operator.
pub fn sim_gcs(data: &[u8]) {
    let Some(sim) = sim_fed(data, Sim::handle_gcs, |sim| sim.outbox.gcs.clear()) else {
        return;
    };
    // The events serialise (they go to events.jsonl).
    for e in sim.events() {
        assert!(serde_json::to_string(e).is_ok());
    }
}

/// Vehicle and structure TOML into the core's parsers; byte 0 picks which.
pub fn core_config(data: &[u8]) {
    let Some((&which, bytes)) = data.split_first() else {
        return;
    };
    let Ok(text) = std::str::from_utf8(bytes) else {
        return;
    };
    let vehicle = fahex_core::model::Vehicle::table_3_2();
    if which & 1 == 0 {
        if let Ok(v) = fahex_core::config::parse_vehicle(text, "fuzz.toml") {
            assert!(v.mass.is_finite() && v.mass > 0.0, "{v:?}");
            assert!(finite(v.inertia.as_slice()), "{v:?}");
            if let Ok(s) = fahex_core::model::Structure::kaufman(&v) {
                check_structure(&s);
            }
        }
    } else if let Ok(s) = fahex_core::config::parse_structure(text, &vehicle, "fuzz.toml") {
        check_structure(&s);
    }
}

fn check_structure(s: &fahex_core::model::Structure) {
    for r in &s.rotors {
        assert!(finite(r.pos.as_slice()), "{r:?}");
        let a = r.axis();
        assert!(
            finite(a.as_slice()) && (a.norm() - 1.0).abs() < 1e-9,
            "{r:?}"
        );
    }
    let m = fahex_core::alloc::allocation_matrix(s);
    assert!(finite(m.as_slice()));
}

/// Firmware configuration TOML: parse and validate; an accepted configuration must build the
/// controllers and the loop, and the loop must run.
pub fn fw_config(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    // `schedule_file` names a file to read; the fuzzer must not read the machine's files.
    if text.contains("schedule_file") {
        return;
    }
    let Ok(cfg) = FirmwareConfig::from_toml_str(text, None) else {
        return;
    };
    let analytic = AnalyticController::from_config(&cfg, cfg.controller.period_s);
    assert!(
        analytic.is_ok(),
        "validated but no fallback: {:?}",
        analytic.err()
    );
    let fl = FlightLoop::new(&cfg, analytic.unwrap_or_else(|_| unreachable!()));
    assert!(fl.is_ok(), "validated but no loop: {:?}", fl.err());
    if let Ok(mut fl) = fl {
        let codec = codec(&cfg);
        let mut out = Outputs::default();
        for k in 1..=5 {
            let t = nominal_step(&mut fl, k, &mut out);
            check_outputs(&codec, &cfg, &out, t);
        }
    }
    // The NMPC's problem construction must not panic either (it may refuse the values).
    let _ = fahex_firmware::nmpc::build_controller(&cfg);
}

/// Harness scenario TOML: parse and validate; an accepted scenario must build and step.
pub fn scenario(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let Ok(sc) = Scenario::from_toml(text, "fuzz.toml") else {
        return;
    };
    let mut sim = match Sim::new(sc) {
        Ok(s) => s,
        Err(e) => panic!("validated but does not build: {e}"),
    };
    for _ in 0..20 {
        sim.step();
    }
    let st = sim.plant.state();
    assert!(finite(st.p.as_slice()) && finite(st.r.as_slice()), "{st:?}");
}

/// A flight log file into the reader: it ends, and every frame after the header is either a
/// record or counted as corrupt or (the last one, cut off) truncated.
pub fn fw_log(data: &[u8]) {
    let Ok(mut r) = LogReader::new(data) else {
        return;
    };
    let Some(h) = data.iter().position(|b| *b == 0) else {
        panic!("a header was read without its terminating zero");
    };
    let rest = &data[h + 1..];
    // The reader takes frames up to each zero; a last frame without one is torn.
    let frames = rest.iter().filter(|b| **b == 0).count()
        + usize::from(rest.last().is_some_and(|b| *b != 0));
    let mut records = 0usize;
    while r
        .next_record()
        .expect("reading memory cannot fail")
        .is_some()
    {
        records += 1;
        assert!(records <= rest.len(), "more records than bytes");
    }
    // A torn last frame counts as truncated, every other bad frame as corrupt.
    assert!(r.truncated <= 1, "more than one torn frame");
    assert_eq!(
        records as u64 + r.skipped(),
        frames as u64,
        "frames unaccounted for"
    );
}

// ---------------------------------------------------------------------------------------------
// Seeds.

fn hb(mavtype: MavType, autopilot: MavAutopilot, armed: bool) -> MavMessage {
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype,
        autopilot,
        base_mode: if armed {
            MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        } else {
            MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        },
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

fn arm_cmd(target: (u8, u8), arm: bool) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: target.0,
        target_component: target.1,
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        param1: if arm { 1.0 } else { 0.0 },
        ..COMMAND_LONG_DATA::default()
    })
}

fn frame_of(enc: &mut Encoder, m: &MavMessage) -> Vec<u8> {
    enc.encode(m).raw_bytes().to_vec()
}

/// A MAVLink 2 frame signed with `key` at a signature time far in the future (2059, plus the
/// sequence number in 10 µs ticks), so that the seed stays acceptable to a fresh signing state
/// whatever the date it is replayed on.
pub fn signed_frame(key: &[u8; 32], header: MavHeader, link_id: u8, m: &MavMessage) -> Vec<u8> {
    let mut raw = MAVLinkV2MessageRaw::new();
    raw.serialize_message_for_signing(header, m);
    *raw.signature_link_id_mut() = link_id;
    // Newer for each sequence number, so that a run of seed frames is not a replay.
    let ts: u64 = (1 << 47) + u64::from(header.sequence);
    raw.signature_timestamp_bytes_mut()
        .copy_from_slice(&ts.to_le_bytes()[..6]);
    let mut sig = [0u8; 6];
    raw.calculate_signature(key, &mut sig);
    raw.signature_value_mut().copy_from_slice(&sig);
    raw.raw_bytes().to_vec()
}

fn low_level_stream() -> Vec<u8> {
    let mut enc = Encoder::new(1, 1, None, 0);
    let mut v = Vec::new();
    for k in 0..12 {
        if k % 4 == 0 {
            v.extend(frame_of(
                &mut enc,
                &hb(
                    MavType::MAV_TYPE_HEXAROTOR,
                    MavAutopilot::MAV_AUTOPILOT_PX4,
                    k > 3,
                ),
            ));
        }
        v.extend(frame_of(
            &mut enc,
            &MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                time_boot_ms: 10 * k,
                q1: 1.0,
                rollspeed: 0.01,
                ..ATTITUDE_QUATERNION_DATA::default()
            }),
        ));
    }
    v.extend(frame_of(
        &mut enc,
        &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
            command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            result: MavResult::MAV_RESULT_ACCEPTED,
            ..COMMAND_ACK_DATA::default()
        }),
    ));
    v
}

fn gcs_messages() -> Vec<MavMessage> {
    vec![
        hb(
            MavType::MAV_TYPE_GCS,
            MavAutopilot::MAV_AUTOPILOT_INVALID,
            false,
        ),
        arm_cmd((1, 191), true),
        MavMessage::SET_POSITION_TARGET_LOCAL_NED(SET_POSITION_TARGET_LOCAL_NED_DATA {
            target_system: 1,
            target_component: 191,
            coordinate_frame: MavFrame::MAV_FRAME_LOCAL_NED,
            type_mask: PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VX_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VY_IGNORE
                | PositionTargetTypemask::POSITION_TARGET_TYPEMASK_VZ_IGNORE,
            x: 0.2,
            y: 0.5,
            z: -0.8,
            yaw: 0.1,
            ..SET_POSITION_TARGET_LOCAL_NED_DATA::default()
        }),
        MavMessage::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
            target_system: 1,
            target_component: 191,
            q: [0.99, 0.1, 0.0, 0.0],
            ..SET_ATTITUDE_TARGET_DATA::default()
        }),
        arm_cmd((1, 191), false),
    ]
}

fn mocap_frames() -> Vec<Vec<u8>> {
    let mut enc = Encoder::new(1, 197, None, 0);
    (0..10u64)
        .map(|k| {
            frame_of(
                &mut enc,
                &MavMessage::ATT_POS_MOCAP(ATT_POS_MOCAP_DATA {
                    time_usec: 10_000 * (k + 1),
                    q: [1.0, 0.0, 0.0, 0.0],
                    x: 0.001 * k as f32,
                    y: 0.0,
                    z: -0.8,
                    ..ATT_POS_MOCAP_DATA::default()
                }),
            )
        })
        .collect()
}

fn companion_stream(for_autopilot: bool) -> Vec<u8> {
    let mut enc = SimEncoder::new(1, 191);
    let mut v = Vec::new();
    let mut push = |m: &Msg, v: &mut Vec<u8>| enc.encode(m, v);
    push(
        &hb(
            MavType::MAV_TYPE_ONBOARD_CONTROLLER,
            MavAutopilot::MAV_AUTOPILOT_INVALID,
            false,
        ),
        &mut v,
    );
    if for_autopilot {
        push(&arm_cmd((1, 1), true), &mut v);
        for _ in 0..5 {
            push(
                &fahex_sim::standin::setpoint(
                    nalgebra::Vector3::new(0.0, 0.0, 6.2),
                    nalgebra::Vector3::new(0.0, 0.0, 0.1),
                    3.0,
                ),
                &mut v,
            );
        }
        push(&arm_cmd((1, 1), false), &mut v);
    } else {
        push(
            &MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                result: MavResult::MAV_RESULT_ACCEPTED,
                ..COMMAND_ACK_DATA::default()
            }),
            &mut v,
        );
        push(
            &MavMessage::STATUSTEXT(STATUSTEXT_DATA {
                severity: MavSeverity::MAV_SEVERITY_INFO,
                text: "armed: NMPC active".into(),
                ..STATUSTEXT_DATA::default()
            }),
            &mut v,
        );
        push(
            &MavMessage::NAMED_VALUE_FLOAT(NAMED_VALUE_FLOAT_DATA {
                name: "solve_ms".into(),
                value: 0.02,
                ..NAMED_VALUE_FLOAT_DATA::default()
            }),
            &mut v,
        );
    }
    v
}

fn log_file() -> Vec<u8> {
    let cfg = FirmwareConfig::default();
    let mut fl = new_loop(&cfg);
    let mut out = Outputs::default();
    // A fixed opening time, so that the seed is the same on every generation.
    let header = LogHeader {
        unix_time_s: 1.8e9,
        ..LogHeader::new(1, 0.05, 100.0, 20)
    };
    let mut w = LogWriter::new(Vec::new(), &header).expect("writing to memory");
    for k in 1..=30 {
        nominal_step(&mut fl, k, &mut out);
        for r in &out.log {
            let r: &Record = r;
            w.write(r).expect("writing to memory");
        }
    }
    w.into_inner()
}

fn with_prefix(p: u8, v: &[u8]) -> Vec<u8> {
    let mut o = vec![p];
    o.extend_from_slice(v);
    o
}

/// The seed corpus: `(target, file name, bytes)`, written to `fuzz/corpus/<target>/`.
pub fn seeds() -> Vec<(&'static str, String, Vec<u8>)> {
    let mut s = Vec::new();
    let ll = low_level_stream();
    s.push(("fw_autopilot", "whole".to_string(), with_prefix(0, &ll)));
    s.push((
        "fw_autopilot",
        "reads_live".to_string(),
        with_prefix(7, &ll),
    ));
    let mut noisy = vec![0x00, 0xFD, 0x13, 0xFE, 0x37];
    noisy.extend_from_slice(&ll);
    noisy.truncate(noisy.len() - 5);
    s.push((
        "fw_autopilot",
        "garbage_truncated".to_string(),
        with_prefix(3, &noisy),
    ));

    let cfg = FirmwareConfig::default();
    let link = cfg.security.signing_link_id;
    let mut plain = Encoder::new(255, 190, None, 0);
    let unsigned: Vec<Vec<u8>> = gcs_messages()
        .iter()
        .map(|m| frame_of(&mut plain, m))
        .collect();
    let signed: Vec<Vec<u8>> = gcs_messages()
        .iter()
        .enumerate()
        .map(|(k, m)| {
            let h = MavHeader {
                system_id: 255,
                component_id: 190,
                sequence: k as u8,
            };
            signed_frame(&GCS_KEY, h, link, m)
        })
        .collect();
    s.push((
        "fw_gcs",
        "unsigned".to_string(),
        with_prefix(2, &datagram_records(&unsigned)),
    ));
    s.push((
        "fw_gcs",
        "signed".to_string(),
        with_prefix(3, &datagram_records(&signed)),
    ));
    let mut mixed = unsigned.clone();
    mixed.extend(signed.iter().cloned());
    let mut wrong = signed[1].clone();
    let n = wrong.len();
    wrong[n - 1] ^= 0x40;
    mixed.push(wrong);
    s.push((
        "fw_gcs",
        "mixed".to_string(),
        with_prefix(1, &datagram_records(&mixed)),
    ));

    let mc = mocap_frames();
    s.push((
        "fw_mocap",
        "poses".to_string(),
        with_prefix(1, &datagram_records(&mc)),
    ));
    let mut two = mc[0].clone();
    two.extend_from_slice(&mc[1]);
    let cut = mc[2][..mc[2].len() - 7].to_vec();
    s.push((
        "fw_mocap",
        "two_in_one_and_cut".to_string(),
        with_prefix(0, &datagram_records(&[two, cut, mc[3].clone()])),
    ));

    let ap = companion_stream(true);
    s.push(("sim_autopilot", "whole".to_string(), with_prefix(0, &ap)));
    s.push(("sim_autopilot", "reads".to_string(), with_prefix(5, &ap)));
    let gs = companion_stream(false);
    s.push(("sim_gcs", "whole".to_string(), with_prefix(0, &gs)));
    s.push(("sim_gcs", "reads".to_string(), with_prefix(9, &gs)));

    let vehicle = "mass_kg = 0.63\ninertia_kg_m2 = [2.5e-3, 2.5e-3, 4.6e-3]\narm_m = 0.11\n\
                   kappa_m = 0.016\nf_max_n = 3.0\n";
    s.push((
        "core_config",
        "vehicle".to_string(),
        with_prefix(0, vehicle.as_bytes()),
    ));
    let sctr = "class = \"sctr\"\nbeta = 0.0\ngamma = 0.4234\n";
    s.push((
        "core_config",
        "structure_class".to_string(),
        with_prefix(1, sctr.as_bytes()),
    ));
    let v = fahex_core::model::Vehicle::table_3_2();
    if let Ok(st) = fahex_core::model::Structure::okuma(&v) {
        let mut t = String::new();
        for r in &st.rotors {
            let (p, a) = (r.pos, r.axis());
            t += &format!(
                "[[rotors]]\npos = [{}, {}, {}]\naxis = [{}, {}, {}]\nspin = {}\n",
                p.x, p.y, p.z, a.x, a.y, a.z, r.spin
            );
        }
        s.push((
            "core_config",
            "structure_rotors".to_string(),
            with_prefix(1, t.as_bytes()),
        ));
    }

    if let Ok(t) = toml::to_string(&FirmwareConfig::default()) {
        s.push(("fw_config", "default".to_string(), t.into_bytes()));
    }
    s.push((
        "fw_config",
        "partial".to_string(),
        b"[controller]\nperiod_s = 0.05\n[structure]\nclass = \"pctr\"\nbeta = 0.3\ngamma = 0.0\n"
            .to_vec(),
    ));

    s.push((
        "scenario",
        "disturbed".to_string(),
        include_bytes!("../../sim-harness/scenarios/disturbed.toml").to_vec(),
    ));
    s.push((
        "scenario",
        "small".to_string(),
        b"duration_s = 5.0\n[mocap]\nlatency_s = 0.05\n[[rotor_failures]]\nrotor = 2\nat_s = 0.001\n"
            .to_vec(),
    ));

    let log = log_file();
    let head = log.len().min(2048);
    s.push(("fw_log", "short".to_string(), log[..head].to_vec()));
    s
}
