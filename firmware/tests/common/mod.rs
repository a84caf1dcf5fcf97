//! In-process software-in-the-loop: the firmware's flight loop against the simulation harness
//! on one virtual clock, with every message going through MAVLink bytes both ways (the
//! firmware's framing, checks and codec on its side; the same framing on the harness side).

#![allow(dead_code)]

pub mod peers;

use fahex_firmware::config::FirmwareConfig;
use fahex_firmware::control::Controller;
use fahex_firmware::flight::{FlightLoop, FrozenClock, Input, Outputs, ShellStatus};
use fahex_firmware::flightlog::Record;
use fahex_firmware::mav::codec::{Codec, Decoded, LinkRole};
use fahex_firmware::mav::frame::{Encoder, FrameCheck, FrameParser, RxCounters, SenderFilter};
use fahex_firmware::nmpc::build_controller;
use fahex_sim::scenario::Scenario;
use fahex_sim::sim::Sim;
use mavlink::dialects::common::{MavCmd, MavMessage, COMMAND_LONG_DATA, SYS_STATUS_DATA};
use nalgebra::{Matrix3, Vector3};

/// One recorded instant of the true state.
#[derive(Debug, Clone, Copy)]
pub struct TrueSample {
    pub t: f64,
    pub p: Vector3<f64>,
    pub r: Matrix3<f64>,
    pub armed: bool,
}

/// A SET_ATTITUDE_TARGET as it went over the wire.
#[derive(Debug, Clone, Copy)]
pub struct WireSetpoint {
    pub t: f64,
    pub rates: [f32; 3],
    pub thrust_body: [f32; 3],
}

pub struct Side {
    parser: FrameParser,
    check: FrameCheck,
    counters: RxCounters,
}

impl Side {
    fn new(senders: SenderFilter) -> Self {
        Self {
            parser: FrameParser::new(),
            check: FrameCheck::new(senders, None, 0),
            counters: RxCounters::default(),
        }
    }
}

pub struct Sil<C: Controller> {
    pub sim: Sim,
    pub fl: FlightLoop<C>,
    pub cfg: FirmwareConfig,
    codec: Codec,
    sim_ap: Encoder,
    sim_mocap: Encoder,
    sim_gcs: Encoder,
    /// A second ground station (MAVSDK's ids, 245/190): [`Sil::send_gcs`].
    peer_gcs: Encoder,
    /// Messages that peer sends at the next step.
    pub peer_outbox: Vec<MavMessage>,
    /// Inputs handed to the loop at the next step as they are (e.g. what the parameter
    /// server sends).
    pub inject: Vec<Input>,
    /// Every message the firmware sent to the ground stations, decoded, with its time (s).
    pub gcs_seen: Vec<(f64, MavMessage)>,
    fw_enc: Encoder,
    /// The firmware's encoder for the ground-station links (its vehicle identity).
    fw_gcs_enc: Encoder,
    fw_ap: Side,
    fw_mocap: Side,
    fw_gcs: Side,
    sim_side: Side,
    pub out: Outputs,
    inputs: Vec<Input>,
    pub now_us: u64,
    pub step_us: u64,
    pub log: Vec<Record>,
    pub wire: Vec<WireSetpoint>,
    pub samples: Vec<TrueSample>,
    pub texts: Vec<(f64, String)>,
    /// Wall time of each `FlightLoop::step` that ran the nominal controller, s.
    pub control_step_s: Vec<f64>,
    /// Wall time of the other steps, s.
    pub other_step_s: Vec<f64>,
    /// Called with `true` just before and `false` just after each `FlightLoop::step`.
    pub count_step_allocations: Option<Box<dyn Fn(bool)>>,
    /// Drop every mocap message while this returns true for the current time.
    pub mocap_blackout: Box<dyn Fn(f64) -> bool>,
    /// When set, every step's time, inputs and shell status are appended (for replays).
    pub recorded_steps: Option<Vec<(f64, Vec<Input>, ShellStatus)>>,
}

/// The harness scenario of the seed experiment (Section 5.2), as fast as possible.
pub fn seed_scenario() -> Scenario {
    let mut s = Scenario {
        real_time: false,
        ..Scenario::default()
    };
    // Realistic motion-capture noise on top of the default 0.15 s latency.
    s.mocap.position_noise_m = 1e-3;
    s.mocap.attitude_noise_rad = 2e-3;
    s
}

/// The plant of the first acceptance row: +10 % mass, ±5 % thrust coefficients, the centre
/// of mass 1 cm off, a 0.3 N steady wind.
pub fn mismatched() -> Scenario {
    let mut sc = seed_scenario();
    sc.vehicle.mass_kg *= 1.1;
    sc.plant.thrust_error = [0.05, -0.05, 0.05, -0.05, 0.05, -0.05];
    sc.plant.com_offset_m = [0.01, 0.0, 0.0];
    sc.wind.constant_n = [0.3, 0.0, 0.0];
    sc
}

/// A ground station's COMMAND_LONG to the firmware (system 1, component 1), params 1 to 7.
pub fn gcs_command(command: MavCmd, p: [f32; 7]) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA {
        target_system: 1,
        target_component: 1,
        command,
        param1: p[0],
        param2: p[1],
        param3: p[2],
        param4: p[3],
        param5: p[4],
        param6: p[5],
        param7: p[6],
        confirmation: 0,
    })
}

/// The seed experiment with the harness's operator silent (no arming, no references), flown
/// by the default configuration's controller: a ground station in the test flies it.
pub fn silent_sil() -> Sil<Box<dyn Controller + Send>> {
    let mut sc = seed_scenario();
    sc.operator.silent = true;
    let cfg = FirmwareConfig::default();
    let controller = build_controller(&cfg).unwrap();
    Sil::new(sc, cfg, controller)
}

impl<C: Controller> Sil<C> {
    pub fn new(scenario: Scenario, cfg: FirmwareConfig, controller: C) -> Self {
        let sim = Sim::new(scenario).expect("scenario");
        let fl = FlightLoop::new(&cfg, controller).expect("flight loop");
        let m = &cfg.mavlink;
        let codec = Codec::from_config(&cfg);
        let ll = sim.lowlevel.config;
        let op = &sim.operator.config;
        Self {
            codec,
            sim_ap: Encoder::new(ll.system_id, ll.component_id, None, 0),
            sim_mocap: Encoder::new(
                sim.mocap.config.system_id,
                sim.mocap.config.component_id,
                None,
                0,
            ),
            sim_gcs: Encoder::new(op.system_id, op.component_id, None, 0),
            peer_gcs: Encoder::new(245, 190, None, 0),
            peer_outbox: Vec::new(),
            inject: Vec::new(),
            gcs_seen: Vec::new(),
            fw_enc: Encoder::new(m.system_id, m.component_id, None, 0),
            fw_gcs_enc: Encoder::new(m.system_id, cfg.ground_station.component_id, None, 0),
            fw_ap: Side::new(SenderFilter::Exact {
                system_id: m.system_id,
                component_id: m.low_level_component_id,
            }),
            fw_mocap: Side::new(SenderFilter::Any),
            fw_gcs: Side::new(SenderFilter::Systems(cfg.security.gcs_system_ids.clone())),
            sim_side: Side::new(SenderFilter::Any),
            sim,
            fl,
            cfg,
            out: Outputs::default(),
            inputs: Vec::new(),
            now_us: 0,
            step_us: 10_000,
            log: Vec::new(),
            wire: Vec::new(),
            samples: Vec::new(),
            texts: Vec::new(),
            control_step_s: Vec::new(),
            other_step_s: Vec::new(),
            count_step_allocations: None,
            mocap_blackout: Box::new(|_| false),
            recorded_steps: None,
        }
    }

    fn deliver(&mut self, t: f64) {
        let ap: Vec<MavMessage> = self.sim.outbox.autopilot.drain(..).collect();
        let mocap: Vec<MavMessage> = self.sim.outbox.mocap.drain(..).collect();
        let gcs: Vec<MavMessage> = self.sim.outbox.gcs.drain(..).collect();
        let codec = self.codec;
        let inputs = &mut self.inputs;
        let mut take = |role: LinkRole, d: fahex_firmware::mav::frame::Decoded| {
            if let Decoded::Input(i) = codec.decode(role, t, &d.header, &d.message) {
                inputs.push(i);
            }
        };
        // Low-level link: a byte stream (serial).
        let mut bytes = Vec::new();
        for m in &ap {
            bytes.extend_from_slice(self.sim_ap.encode(m).raw_bytes());
        }
        let s = &mut self.fw_ap;
        s.parser
            .push_stream(&bytes, &s.check, &s.counters, &mut |d| {
                take(LinkRole::Autopilot, d)
            });
        // Mocap and ground station: one datagram per message.
        if !(self.mocap_blackout)(t) {
            for m in &mocap {
                let raw = self.sim_mocap.encode(m);
                let s = &mut self.fw_mocap;
                s.parser
                    .push_datagram(raw.raw_bytes(), &s.check, &s.counters, &mut |d| {
                        take(LinkRole::Mocap, d)
                    });
            }
        }
        for m in &gcs {
            let raw = self.sim_gcs.encode(m);
            let s = &mut self.fw_gcs;
            s.parser
                .push_datagram(raw.raw_bytes(), &s.check, &s.counters, &mut |d| {
                    take(LinkRole::Gcs, d)
                });
        }
        for m in std::mem::take(&mut self.peer_outbox) {
            let raw = self.peer_gcs.encode(&m);
            let s = &mut self.fw_gcs;
            s.parser
                .push_datagram(raw.raw_bytes(), &s.check, &s.counters, &mut |d| {
                    take(LinkRole::Gcs, d)
                });
        }
        self.inputs.append(&mut self.inject);
    }

    /// Queues a message from the second ground station (system 245, component 190).
    pub fn send_gcs(&mut self, m: MavMessage) {
        self.peer_outbox.push(m);
    }

    /// The latest SYS_STATUS the firmware sent to the ground stations.
    pub fn last_sys_status(&self) -> Option<SYS_STATUS_DATA> {
        self.gcs_seen.iter().rev().find_map(|(_, m)| match m {
            MavMessage::SYS_STATUS(s) => Some(s.clone()),
            _ => None,
        })
    }

    /// The messages the firmware sent to the ground stations after `from_s`.
    pub fn gcs_after(&self, from_s: f64) -> impl Iterator<Item = &(f64, MavMessage)> {
        self.gcs_seen.iter().filter(move |(t, _)| *t > from_s)
    }

    fn send(&mut self, t: f64) {
        let f_max = self.cfg.vehicle.f_max_n;
        let mut to_ap = Vec::new();
        for m in self.out.low_level.iter() {
            to_ap.push(self.codec.encode_low_level(m, f_max, t));
        }
        for msg in to_ap {
            let raw = self.fw_enc.encode(&msg);
            let mut got = Vec::new();
            let s = &mut self.sim_side;
            s.parser
                .push_stream(raw.raw_bytes(), &s.check, &s.counters, &mut |d| got.push(d));
            for d in got {
                if let MavMessage::SET_ATTITUDE_TARGET(sp) = &d.message {
                    self.wire.push(WireSetpoint {
                        t,
                        rates: [sp.body_roll_rate, sp.body_pitch_rate, sp.body_yaw_rate],
                        thrust_body: sp.thrust_body,
                    });
                }
                self.sim.handle_autopilot(&d.header, &d.message);
            }
        }
        let mut to_gcs = Vec::new();
        for m in self.out.gcs.iter() {
            if let fahex_firmware::flight::GcsMsg::Status { text, .. } = m {
                self.texts.push((t, text.to_string()));
            }
            to_gcs.push(self.codec.encode_gcs(m));
        }
        for msg in to_gcs {
            let raw = self.fw_gcs_enc.encode(&msg);
            let mut got = Vec::new();
            let s = &mut self.sim_side;
            s.parser
                .push_datagram(raw.raw_bytes(), &s.check, &s.counters, &mut |d| got.push(d));
            for d in got {
                self.sim.handle_gcs(&d.header, &d.message);
                self.gcs_seen.push((t, d.message));
            }
        }
        self.log.extend(self.out.log.iter().copied());
    }

    /// Advances both sides by `seconds` of virtual time in 10 ms steps.
    pub fn run_for(&mut self, seconds: f64) {
        let end = self.now_us + (seconds * 1e6).round() as u64;
        while self.now_us < end {
            self.now_us += self.step_us;
            self.sim.run_until(self.now_us);
            let t = self.now_us as f64 * 1e-6;
            self.inputs.clear();
            self.deliver(t);
            let shell = ShellStatus {
                autopilot: self.fw_ap.counters.snapshot(),
                mocap: self.fw_mocap.counters.snapshot(),
                gcs: self.fw_gcs.counters.snapshot(),
                ..ShellStatus::default()
            };
            let inputs = std::mem::take(&mut self.inputs);
            if let Some(r) = &mut self.recorded_steps {
                r.push((t, inputs.clone(), shell));
            }
            let before = self.fl.counters().control_periods;
            if let Some(f) = &self.count_step_allocations {
                f(true);
            }
            let w0 = std::time::Instant::now();
            self.fl
                .step(t, &inputs, &shell, &FrozenClock(t), &mut self.out);
            let dt = w0.elapsed().as_secs_f64();
            if let Some(f) = &self.count_step_allocations {
                f(false);
            }
            if self.fl.counters().control_periods != before {
                self.control_step_s.push(dt);
            } else {
                self.other_step_s.push(dt);
            }
            self.inputs = inputs;
            self.send(t);
            let s = *self.sim.plant.state();
            self.samples.push(TrueSample {
                t,
                p: s.p,
                r: s.r,
                armed: self.sim.lowlevel.armed(),
            });
        }
    }

    /// Time after `from_s` until the true position stays within `band` of `target` up to
    /// `to_s` (None if it never settles).
    pub fn settling_time(
        &self,
        from_s: f64,
        to_s: f64,
        target: Vector3<f64>,
        band: f64,
    ) -> Option<f64> {
        let seg: Vec<&TrueSample> = self
            .samples
            .iter()
            .filter(|s| s.t >= from_s && s.t < to_s)
            .collect();
        match seg.iter().rposition(|s| (s.p - target).norm() > band) {
            None => Some(0.0),
            Some(i) if i + 1 < seg.len() => Some(seg[i + 1].t - from_s),
            Some(_) => None,
        }
    }

    /// (min, median, max) of a list of durations, s.
    pub fn stats(v: &[f64]) -> (f64, f64, f64) {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        if v.is_empty() {
            return (0.0, 0.0, 0.0);
        }
        (v[0], v[v.len() / 2], v[v.len() - 1])
    }

    /// Largest tilt of the body z axis from vertical between the two times, rad.
    pub fn peak_tilt(&self, from_s: f64, to_s: f64) -> f64 {
        self.samples
            .iter()
            .filter(|s| s.t >= from_s && s.t < to_s)
            .map(|s| s.r[(2, 2)].clamp(-1.0, 1.0).acos())
            .fold(0.0, f64::max)
    }
}
