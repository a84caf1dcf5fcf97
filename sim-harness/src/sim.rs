//! The simulation: plant, low-level controller, motion capture, operator and disturbances
//! advanced together on one virtual clock (integer microseconds). No I/O: messages from the
//! links go in through `handle_*`, messages for the links collect in the [`Outbox`]. The binary
//! pumps real sockets around it; tests drive it directly.

use std::collections::BTreeMap;
use std::io::Write;

use fahex_core::config::InputError;
use mavlink::MavHeader;
use nalgebra::Vector3;
use serde::Serialize;

use crate::geom::{from_rpy, rpy};
use crate::lowlevel::LowLevel;
use crate::mavio::{LinkStats, Msg};
use crate::metrics::{self, FlightMetrics, Sample, TrackingMetrics};
use crate::mocap::{Mocap, MocapSample};
use crate::operator::Operator;
use crate::plant::{ContactEvent, ExternalLoads, Plant, RigidState};
use crate::px4sim::{Px4Sim, Px4SimStats};
use crate::scenario::{Disturbances, Scenario};

/// Messages waiting to be sent, per link.
#[derive(Debug, Default)]
pub struct Outbox {
    /// Low-level controller → companion.
    pub autopilot: Vec<Msg>,
    /// Motion capture → companion.
    pub mocap: Vec<Msg>,
    /// Operator → companion (ground-station link).
    pub gcs: Vec<Msg>,
}

/// A logged event.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Event {
    pub t_s: f64,
    pub source: &'static str,
    #[serde(flatten)]
    pub detail: serde_json::Value,
}

/// The end-of-run report.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub sim_time_s: f64,
    pub metrics: FlightMetrics,
    /// How the scenario's trajectory was tracked (only with a trajectory).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub tracking: Option<TrackingMetrics>,
    /// Time with at least one rotor command clipped to `[0, f_max]` while armed, s.
    pub saturation_time_s: f64,
    pub failsafe_events: usize,
    pub setpoints_accepted: u64,
    pub setpoints_rejected: u64,
    /// PX4 protocol: ODOMETRY messages the low level received (0 otherwise).
    pub odometry_received: u64,
    /// With PX4 SITL as the low level: the simulator link's lockstep counters.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub px4_sim: Option<Px4SimStats>,
    pub mocap_captured: u64,
    /// Mocap samples suppressed by dropout windows.
    pub mocap_dropouts: u64,
    pub touchdowns: usize,
    pub max_touchdown_speed_m_s: f64,
    pub armed_at_end: bool,
    pub final_position_m: [f64; 3],
    pub final_rpy_rad: [f64; 3],
    /// Per-link counters (received frames, garbage, CRC errors, sequence gaps, send drops).
    pub links: BTreeMap<String, LinkStats>,
    pub events: Vec<Event>,
}

/// The simulated world.
pub struct Sim {
    pub scenario: Scenario,
    pub plant: Plant,
    pub lowlevel: LowLevel,
    pub mocap: Mocap,
    pub operator: Operator,
    disturbances: Disturbances,
    now_us: u64,
    dt_us: u64,
    pub outbox: Outbox,
    events: Vec<Event>,
    samples: Vec<Sample>,
    next_sample_us: u64,
    sample_us: u64,
    saturation_us: u64,
    failures_done: Vec<bool>,
    touchdowns: usize,
    max_touchdown_speed: f64,
    log: Option<Box<dyn Write + Send>>,
    mocap_buf: Vec<MocapSample>,
    /// The payload being carried (mass, body-frame position).
    payload: Option<(f64, Vector3<f64>)>,
    /// PX4 SITL as the low level (instead of the stand-in), when attached.
    px4: Option<Px4Sim>,
}

const LOG_HEADER: &str =
    "t_s,x_m,y_m,z_m,roll_rad,pitch_rad,yaw_rad,vx_m_s,vy_m_s,vz_m_s,wx_rad_s,wy_rad_s,wz_rad_s,\
f1_n,f2_n,f3_n,f4_n,f5_n,f6_n,cmd1_n,cmd2_n,cmd3_n,cmd4_n,cmd5_n,cmd6_n,\
sp_fx_n,sp_fy_n,sp_fz_n,sp_wx_rad_s,sp_wy_rad_s,sp_wz_rad_s,armed,landed,saturated,\
ref_x_m,ref_y_m,ref_z_m,ref_roll_rad,ref_pitch_rad,ref_yaw_rad";

impl Sim {
    /// Builds the world of `scenario` at t = 0.
    pub fn new(scenario: Scenario) -> Result<Self, InputError> {
        scenario.validate("scenario")?;
        let af = scenario.airframe("scenario")?;
        let i = &scenario.initial;
        let r = from_rpy(&Vector3::from(i.rpy_rad));
        let state = RigidState {
            r,
            p: Vector3::from(i.position_m),
            v: r.transpose() * Vector3::from(i.velocity_m_s),
            w: Vector3::from(i.rate_rad_s),
        };
        let plant = Plant::new(af.clone(), scenario.plant, state);
        let lowlevel = LowLevel::new(scenario.lowlevel, af, scenario.seed.wrapping_add(1));
        let mocap = Mocap::new(scenario.mocap.clone(), scenario.seed.wrapping_add(2));
        let trajectory = scenario.operator.build_trajectory("scenario")?;
        let operator = Operator::with_trajectory(scenario.operator.clone(), trajectory);
        let disturbances = Disturbances::new(&scenario);
        let dt_us = (scenario.plant.dt_s * 1e6).round() as u64;
        let sample_us = ((1e6 / scenario.log_hz.max(1.0)).round() as u64).max(dt_us);
        let n_fail = scenario.rotor_failures.len();
        Ok(Self {
            scenario,
            plant,
            lowlevel,
            mocap,
            operator,
            disturbances,
            now_us: 0,
            dt_us,
            outbox: Outbox::default(),
            events: Vec::new(),
            samples: Vec::new(),
            next_sample_us: 0,
            sample_us,
            saturation_us: 0,
            failures_done: vec![false; n_fail],
            touchdowns: 0,
            max_touchdown_speed: 0.0,
            log: None,
            mocap_buf: Vec::new(),
            payload: None,
            px4: None,
        })
    }

    /// Streams the state log (CSV, one row per `log_hz` tick) to `w`.
    pub fn set_log(&mut self, mut w: Box<dyn Write + Send>) -> std::io::Result<()> {
        writeln!(w, "{LOG_HEADER}")?;
        self.log = Some(w);
        Ok(())
    }

    pub fn now_us(&self) -> u64 {
        self.now_us
    }

    pub fn now_s(&self) -> f64 {
        self.now_us as f64 * 1e-6
    }

    /// Plant step, µs.
    pub fn dt_us(&self) -> u64 {
        self.dt_us
    }

    pub fn events(&self) -> &[Event] {
        &self.events
    }

    fn event(&mut self, source: &'static str, detail: serde_json::Value) {
        self.events.push(Event {
            t_s: self.now_s(),
            source,
            detail,
        });
    }

    /// Makes PX4 SITL the low level: the stand-in is set aside, the plant takes PX4's motor
    /// outputs, and the low-level link carries PX4's simulator interface ([`crate::px4sim`]);
    /// PX4's clock reads `offset_us` at t = 0.
    pub fn attach_px4(&mut self, offset_us: u64) -> Result<(), InputError> {
        let af = self.scenario.airframe("scenario")?;
        let f_max = std::array::from_fn(|i| af.rotor_f_max(i));
        let ll = &self.scenario.lowlevel;
        self.px4 = Some(Px4Sim::new(
            f_max,
            offset_us,
            af.gravity,
            ll.gyro_noise_rad_s,
            ll.accel_noise_m_s2,
            self.scenario.seed.wrapping_add(4),
        ));
        Ok(())
    }

    /// The PX4 simulator interface, when attached.
    pub fn px4(&mut self) -> Option<&mut Px4Sim> {
        self.px4.as_mut()
    }

    /// Whether the clock waits for PX4's answer to its last step.
    pub fn waiting_for_px4(&self) -> bool {
        self.px4.as_ref().is_some_and(Px4Sim::waiting)
    }

    /// Whether the low level (the stand-in or PX4) has the rotors armed.
    pub fn low_level_armed(&self) -> bool {
        match &self.px4 {
            Some(px) => px.armed(),
            None => self.lowlevel.armed(),
        }
    }

    /// A message from PX4 on the simulator link.
    pub fn handle_px4(&mut self, msg: &Msg) {
        if let Some(px) = self.px4.as_mut() {
            px.handle(msg);
        }
    }

    /// A message from the companion on the low-level link.
    pub fn handle_autopilot(&mut self, header: &MavHeader, msg: &Msg) {
        let mut replies = Vec::new();
        self.lowlevel.handle(self.now_us, header, msg, &mut replies);
        self.outbox.autopilot.extend(replies);
        self.drain_lowlevel_events();
    }

    /// A message from the companion on the ground-station link.
    pub fn handle_gcs(&mut self, header: &MavHeader, msg: &Msg) {
        self.operator.handle(self.now_us, header, msg);
        self.drain_operator_events();
    }

    /// Logs events stamped in µs from `source`.
    fn log_events<E: Serialize>(&mut self, source: &'static str, events: Vec<(u64, E)>) {
        for (t, e) in events {
            self.events.push(Event {
                t_s: t as f64 * 1e-6,
                source,
                detail: serde_json::to_value(e).unwrap_or_default(),
            });
        }
    }

    fn drain_lowlevel_events(&mut self) {
        let events = self.lowlevel.take_events();
        self.log_events("lowlevel", events);
    }

    fn drain_operator_events(&mut self) {
        let events = self.operator.take_events();
        self.log_events("operator", events);
    }

    /// Advances the world by one plant step; with PX4 attached, a due PX4 step goes out first
    /// and the clock then stands still until PX4 has answered it.
    pub fn step(&mut self) {
        if let Some(px) = self.px4.as_mut() {
            if px.due(self.now_us) {
                let state = *self.plant.state();
                let sf = self.plant.specific_force();
                px.step(self.now_us, &state, &sf, &mut self.outbox.autopilot);
            }
            if px.waiting() {
                return;
            }
        }
        let t = self.now_s();
        for (k, f) in self.scenario.rotor_failures.clone().iter().enumerate() {
            if f.period_s > 0.0 {
                // Intermittent: in its off share of each period, or healthy.
                let off = t >= f.at_s && (t - f.at_s).rem_euclid(f.period_s) < f.off_s;
                if off != self.failures_done[k] {
                    self.failures_done[k] = off;
                    let eta = if off { f.efficiency } else { 1.0 };
                    self.plant.set_rotor_efficiency(f.rotor - 1, eta);
                    self.event(
                        "fault",
                        serde_json::json!({"event": if off { "rotor_off" } else { "rotor_back" }, "rotor": f.rotor, "efficiency": eta}),
                    );
                }
                continue;
            }
            if !self.failures_done[k] && t >= f.at_s {
                self.failures_done[k] = true;
                if f.stuck_full {
                    self.plant.set_rotor_stuck(f.rotor - 1);
                    self.event(
                        "fault",
                        serde_json::json!({"event": "rotor_stuck_full", "rotor": f.rotor}),
                    );
                } else {
                    self.plant.set_rotor_efficiency(f.rotor - 1, f.efficiency);
                    self.event(
                        "fault",
                        serde_json::json!({"event": "rotor_failure", "rotor": f.rotor, "efficiency": f.efficiency}),
                    );
                }
            }
        }
        let payload = self
            .scenario
            .payloads
            .iter()
            .find(|p| t >= p.attach_s && p.detach_s.is_none_or(|d| t < d));
        let carried = payload.map(|p| (p.mass_kg, Vector3::from(p.offset_m)));
        if carried != self.payload {
            self.payload = carried;
            self.plant.set_payload(carried);
            let detail = match carried {
                Some((m, _)) => serde_json::json!({"event": "payload_attached", "mass_kg": m}),
                None => serde_json::json!({"event": "payload_released"}),
            };
            self.event("plant", detail);
        }
        // Sensors and the operator see the state at t, then the controller acts, then the
        // plant moves to t + dt.
        let state = *self.plant.state();
        let sf = self.plant.specific_force();
        let mut msgs = Vec::new();
        if self.px4.is_none() {
            self.lowlevel.observe_rotors(self.plant.thrusts());
            self.lowlevel.telemetry(self.now_us, &state, &sf, &mut msgs);
            self.outbox.autopilot.append(&mut msgs);
        }
        self.mocap.step(self.now_us, &state, &mut self.mocap_buf);
        for s in self.mocap_buf.drain(..) {
            self.outbox.mocap.push(s.message(&self.mocap.config));
        }
        self.operator.step(self.now_us, &mut self.outbox.gcs);

        let dt = self.dt_us as f64 * 1e-6;
        let (force_world, wrench_body) = self.disturbances.at(t, dt);
        let cmd = match &self.px4 {
            Some(px) => px.command(),
            None => {
                self.lowlevel.observe_attitude(&state.r);
                self.lowlevel.step(self.now_us, &state.w, &mut msgs);
                self.outbox.autopilot.append(&mut msgs);
                if self.lowlevel.armed() && self.lowlevel.saturated() {
                    self.saturation_us += self.dt_us;
                }
                self.lowlevel.output()
            }
        };
        let ev = self.plant.step(
            &cmd,
            &ExternalLoads {
                force_world,
                wrench_body,
            },
        );
        self.now_us += self.dt_us;
        match ev {
            Some(ContactEvent::Liftoff) => {
                self.event("plant", serde_json::json!({"event": "liftoff"}))
            }
            Some(ContactEvent::Touchdown { speed_m_s }) => {
                self.touchdowns += 1;
                self.max_touchdown_speed = self.max_touchdown_speed.max(speed_m_s);
                self.event(
                    "plant",
                    serde_json::json!({"event": "touchdown", "speed_m_s": speed_m_s}),
                );
            }
            None => {}
        }
        let state = *self.plant.state();
        self.drain_lowlevel_events();
        self.drain_operator_events();
        if self.now_us >= self.next_sample_us {
            self.next_sample_us += self.sample_us;
            self.record(&state);
        }
    }

    /// Steps until the clock reaches `t_us`, or until it waits for PX4.
    pub fn run_until(&mut self, t_us: u64) {
        while self.now_us + self.dt_us <= t_us {
            self.step();
            if self.waiting_for_px4() {
                break;
            }
        }
    }

    fn record(&mut self, s: &RigidState) {
        let armed = self.low_level_armed();
        self.samples.push(Sample {
            t: self.now_s(),
            p: s.p,
            r: s.r,
            armed,
        });
        let Some(log) = self.log.as_mut() else {
            return;
        };
        let e = rpy(&s.r);
        let v = s.world_velocity();
        let f = self.plant.thrusts();
        let c = match &self.px4 {
            Some(px) => px.command(),
            None => self.lowlevel.output(),
        };
        let sp = self.lowlevel.setpoint();
        let t = self.now_us as f64 * 1e-6;
        let (rp, re) = self
            .operator
            .reference_pose_at(self.now_us)
            .unwrap_or(([f64::NAN; 3], [f64::NAN; 3]));
        let mut row = format!(
            "{t:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6},{:.6}",
            s.p.x, s.p.y, s.p.z, e.x, e.y, e.z, v.x, v.y, v.z, s.w.x, s.w.y, s.w.z
        );
        for x in f.iter().chain(c.iter()) {
            row.push_str(&format!(",{x:.5}"));
        }
        for x in sp.force.iter().chain(sp.rate.iter()) {
            row.push_str(&format!(",{x:.5}"));
        }
        row.push_str(&format!(
            ",{},{},{}",
            u8::from(armed),
            u8::from(self.plant.landed()),
            u8::from(self.lowlevel.saturated())
        ));
        for x in rp.iter().chain(re.iter()) {
            row.push_str(&format!(",{x:.5}"));
        }
        if writeln!(log, "{row}").is_err() {
            self.log = None;
        }
    }

    /// The end-of-run report; `links` are the I/O shell's counters (empty in-process).
    pub fn summary(&mut self, links: BTreeMap<String, LinkStats>) -> Summary {
        if let Some(log) = self.log.as_mut() {
            let _ = log.flush();
        }
        let dt = self.sample_us as f64 * 1e-6;
        let start = Vector3::from(self.scenario.initial.position_m);
        let m = metrics::compute(
            &self.samples,
            dt,
            &self.scenario.operator.reference,
            start,
            self.now_s(),
        );
        let tracking = self.operator.trajectory().map(|tr| {
            metrics::tracking(
                &self.samples,
                tr,
                self.operator.arm_ack_us().map(|t| t as f64 * 1e-6),
                self.scenario.operator.trajectory_stream,
            )
        });
        let s = self.plant.state();
        let e = rpy(&s.r);
        Summary {
            sim_time_s: self.now_s(),
            metrics: m,
            tracking,
            saturation_time_s: self.saturation_us as f64 * 1e-6,
            failsafe_events: self
                .events
                .iter()
                .filter(|e| e.detail.get("event").and_then(|v| v.as_str()) == Some("failsafe"))
                .count(),
            setpoints_accepted: self.lowlevel.setpoints_accepted,
            setpoints_rejected: self.lowlevel.setpoints_rejected,
            odometry_received: self.lowlevel.odometry_received,
            px4_sim: self.px4.as_ref().map(|p| p.stats),
            mocap_captured: self.mocap.captured,
            mocap_dropouts: self.mocap.dropped,
            touchdowns: self.touchdowns,
            max_touchdown_speed_m_s: self.max_touchdown_speed,
            armed_at_end: self.low_level_armed(),
            final_position_m: [s.p.x, s.p.y, s.p.z],
            final_rpy_rad: [e.x, e.y, e.z],
            links,
            events: self.events.clone(),
        }
    }

    /// Whether any failsafe event has happened.
    pub fn failsafe_fired(&self) -> bool {
        self.events.iter().any(|e| {
            e.source == "lowlevel"
                && e.detail.get("event").and_then(|v| v.as_str()) == Some("failsafe")
        })
    }
}
