//! The harness as PX4's simulator: the other end of PX4 SITL's `simulator_mavlink` module.
//!
//! PX4 connects as a TCP client (port 4560 + instance). Every `period_us` (4 ms, PX4's
//! 250 Hz IMU rate) of the virtual clock the harness sends HIL_SENSOR (accelerometer, gyro,
//! magnetometer, barometer) and HIL_STATE_QUATERNION (ground truth) of the plant's state;
//! HIL_SENSOR's `time_usec` is PX4's clock (lockstep). PX4 answers each step with one
//! HIL_ACTUATOR_CONTROLS: motor outputs in [0, 1] (`controls[0..6]`, PX4's `PWM_MAIN_FUNC1..6`
//! = motors 1-6), zero while disarmed, `mode` bit 128 when armed. The motor model is PX4's
//! linear thrust model (`THR_MDL_FAC` = 0, `CA_ROTORn_CT` = f_max): rotor i is commanded
//! `f_max_i · u_i` N, which the plant's rotor dynamics then follow.
//!
//! Once PX4 has answered a step, the clock waits for the answer to every later step
//! ([`Px4Sim::waiting`]); the I/O shell gives up on an answer after a wall-clock timeout
//! ([`Px4Sim::skip`], counted). Before PX4's first answer (its start-up) the clock runs free.
//!
//! Frames as in the rest of the harness: world z-up (x north, y west), body FLU; messages in
//! NED/FRD. No I/O here: messages in through [`Px4Sim::handle`], out into a `Vec`.

use fahex_core::frames::{body_to_frd, world_to_ned};
use mavlink::dialects::common::{
    HilSensorUpdatedFlags, MavModeFlag, HIL_ACTUATOR_CONTROLS_DATA, HIL_SENSOR_DATA,
    HIL_STATE_QUATERNION_DATA,
};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::mavio::{attitude_quaternion, Msg};
use crate::plant::RigidState;
use crate::rng::Rng;

/// PX4's simulated IMU period, µs (`IMU_INTEG_RATE` 250 Hz in `px4-rc.simulator`).
pub const HIL_PERIOD_US: u64 = 4000;
/// The Earth's field at the lab, NED, gauss (declination 0, so lab x is magnetic north).
const MAG_NED_GAUSS: [f64; 3] = [0.21, 0.0, 0.42];
/// The lab's position for HIL_STATE_QUATERNION: latitude, longitude (deg), altitude (m).
const HOME: (f64, f64, f64) = (47.397_742, 8.545_594, 488.0);
const EARTH_RADIUS_M: f64 = 6_371_000.0;
/// Sea-level standard pressure, Pa, and temperature, °C.
const P0_PA: f64 = 101_325.0;
const T0_C: f64 = 15.0;

/// Counters of the simulator link, reported in the summary.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Px4SimStats {
    /// HIL_SENSOR messages sent (lockstep steps).
    pub steps: u64,
    /// HIL_ACTUATOR_CONTROLS received.
    pub answers: u64,
    /// Steps the clock went past without PX4's answer (timeout).
    pub missed: u64,
    /// HIL_ACTUATOR_CONTROLS with a non-finite output (that rotor commanded 0).
    pub non_finite: u64,
}

/// The simulator side of PX4 SITL's interface.
#[derive(Debug, Clone)]
pub struct Px4Sim {
    f_max: [f64; 6],
    /// PX4's clock at the harness's t = 0, µs.
    offset_us: u64,
    next_step_us: u64,
    lockstep: bool,
    waiting: bool,
    cmd: [f64; 6],
    armed: bool,
    gyro_noise_rad_s: f64,
    accel_noise_m_s2: f64,
    gravity: f64,
    rng: Rng,
    pub stats: Px4SimStats,
}

impl Px4Sim {
    /// A simulator for rotors of thrust limits `f_max` (N); PX4's clock reads `offset_us` at
    /// the harness's t = 0 (> 0: PX4 takes time 0 as "not started").
    pub fn new(
        f_max: [f64; 6],
        offset_us: u64,
        gravity: f64,
        gyro_noise_rad_s: f64,
        accel_noise_m_s2: f64,
        seed: u64,
    ) -> Self {
        Self {
            f_max,
            offset_us: offset_us.max(1),
            next_step_us: 0,
            lockstep: false,
            waiting: false,
            cmd: [0.0; 6],
            armed: false,
            gyro_noise_rad_s,
            accel_noise_m_s2,
            gravity,
            rng: Rng::new(seed),
            stats: Px4SimStats::default(),
        }
    }

    /// PX4's clock at the harness's time `t_us`, µs.
    pub fn px4_time_us(&self, t_us: u64) -> u64 {
        self.offset_us + t_us
    }

    /// Whether a step is due at `t_us` (the sensors of the state at `t_us` go out first).
    pub fn due(&self, t_us: u64) -> bool {
        t_us >= self.next_step_us
    }

    /// Whether the clock must wait for PX4's answer to the last step.
    pub fn waiting(&self) -> bool {
        self.waiting
    }

    /// Gives up on the answer to the last step (the shell's timeout).
    pub fn skip(&mut self) {
        if self.waiting {
            self.waiting = false;
            self.stats.missed += 1;
        }
    }

    /// The rotor thrust commands PX4's last outputs ask for, N.
    pub fn command(&self) -> [f64; 6] {
        self.cmd
    }

    /// Whether PX4 reported itself armed in its last HIL_ACTUATOR_CONTROLS.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The step at `t_us`: HIL_SENSOR and HIL_STATE_QUATERNION of `s` with specific force
    /// `sf` (body, m/s²) into `out`. From PX4's first answer on, the clock then waits.
    pub fn step(&mut self, t_us: u64, s: &RigidState, sf: &Vector3<f64>, out: &mut Vec<Msg>) {
        let time_usec = self.px4_time_us(t_us);
        out.push(self.sensor(time_usec, s, sf));
        out.push(ground_truth(time_usec, s, sf));
        self.next_step_us = t_us + HIL_PERIOD_US;
        self.stats.steps += 1;
        self.waiting = self.lockstep;
    }

    fn sensor(&mut self, time_usec: u64, s: &RigidState, sf: &Vector3<f64>) -> Msg {
        let mut noisy = |sigma: f64| sigma * self.rng.normal();
        let acc = body_to_frd(sf)
            + Vector3::new(
                noisy(self.accel_noise_m_s2),
                noisy(self.accel_noise_m_s2),
                noisy(self.accel_noise_m_s2),
            );
        let gyro = body_to_frd(&s.w)
            + Vector3::new(
                noisy(self.gyro_noise_rad_s),
                noisy(self.gyro_noise_rad_s),
                noisy(self.gyro_noise_rad_s),
            );
        let mag_world = world_to_ned(&Vector3::from(MAG_NED_GAUSS));
        let mag = body_to_frd(&(s.r.transpose() * mag_world));
        let (pressure_hpa, temperature_c) = standard_atmosphere(HOME.2 + s.p.z, self.gravity);
        let f = |x: f64| x as f32;
        Msg::HIL_SENSOR(HIL_SENSOR_DATA {
            time_usec,
            xacc: f(acc.x),
            yacc: f(acc.y),
            zacc: f(acc.z),
            xgyro: f(gyro.x),
            ygyro: f(gyro.y),
            zgyro: f(gyro.z),
            xmag: f(mag.x),
            ymag: f(mag.y),
            zmag: f(mag.z),
            abs_pressure: f(pressure_hpa),
            diff_pressure: 0.0,
            pressure_alt: f(HOME.2 + s.p.z),
            temperature: f(temperature_c),
            fields_updated: sensor_fields(),
            id: 0,
        })
    }

    /// A message from PX4 on the simulator link; HIL_ACTUATOR_CONTROLS sets the command.
    pub fn handle(&mut self, msg: &Msg) {
        if let Msg::HIL_ACTUATOR_CONTROLS(a) = msg {
            let (cmd, bad) = rotor_commands(a, &self.f_max);
            self.cmd = cmd;
            self.stats.non_finite += bad;
            self.armed = a.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
            self.stats.answers += 1;
            self.lockstep = true;
            self.waiting = false;
        }
    }
}

/// Accelerometer, gyro, magnetometer, absolute pressure, pressure altitude and temperature
/// (no differential pressure: no airspeed sensor).
fn sensor_fields() -> HilSensorUpdatedFlags {
    HilSensorUpdatedFlags::from_bits_truncate(0b1_1011_1111_1111)
}

/// Rotor thrust commands (N) for PX4's normalized outputs `a.controls[0..6]` and how many of
/// them were not finite (commanded 0). Outputs are clamped to [0, 1]; disarmed, all are 0.
pub fn rotor_commands(a: &HIL_ACTUATOR_CONTROLS_DATA, f_max: &[f64; 6]) -> ([f64; 6], u64) {
    let armed = a.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
    let mut cmd = [0.0; 6];
    let mut bad = 0;
    for i in 0..6 {
        let u = f64::from(a.controls[i]);
        if !u.is_finite() {
            bad += 1;
            continue;
        }
        if armed {
            cmd[i] = u.clamp(0.0, 1.0) * f_max[i];
        }
    }
    (cmd, bad)
}

/// Pressure (hPa) and temperature (°C) of the ICAO standard atmosphere at altitude `h` m.
pub fn standard_atmosphere(h: f64, gravity: f64) -> (f64, f64) {
    const LAPSE_K_M: f64 = 0.0065;
    const T0_K: f64 = T0_C + 273.15;
    const R_AIR: f64 = 287.053;
    let t = T0_K - LAPSE_K_M * h;
    let p = P0_PA * (t / T0_K).powf(gravity / (R_AIR * LAPSE_K_M));
    (p / 100.0, t - 273.15)
}

/// HIL_STATE_QUATERNION (PX4's ground truth) of `s`.
fn ground_truth(time_usec: u64, s: &RigidState, sf: &Vector3<f64>) -> Msg {
    let w = body_to_frd(&s.w);
    let p = world_to_ned(&s.p);
    let v = world_to_ned(&(s.r * s.v));
    let a = body_to_frd(sf);
    let lat = HOME.0 + (p.x / EARTH_RADIUS_M).to_degrees();
    let lon = HOME.1 + (p.y / (EARTH_RADIUS_M * HOME.0.to_radians().cos())).to_degrees();
    let cm = |x: f64| (x * 100.0).round().clamp(-32_767.0, 32_767.0) as i16;
    let mg = |x: f64| (x / 9.806_65 * 1000.0).round().clamp(-32_767.0, 32_767.0) as i16;
    Msg::HIL_STATE_QUATERNION(HIL_STATE_QUATERNION_DATA {
        time_usec,
        attitude_quaternion: attitude_quaternion(&s.r),
        rollspeed: w.x as f32,
        pitchspeed: w.y as f32,
        yawspeed: w.z as f32,
        lat: (lat * 1e7).round() as i32,
        lon: (lon * 1e7).round() as i32,
        alt: ((HOME.2 - p.z) * 1000.0).round() as i32,
        vx: cm(v.x),
        vy: cm(v.y),
        vz: cm(v.z),
        ind_airspeed: 0,
        true_airspeed: 0,
        xacc: mg(a.x),
        yacc: mg(a.y),
        zacc: mg(a.z),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::common::HilActuatorControlsFlags;
    use nalgebra::Matrix3;

    fn resting() -> RigidState {
        RigidState {
            r: Matrix3::identity(),
            p: Vector3::zeros(),
            v: Vector3::zeros(),
            w: Vector3::zeros(),
        }
    }

    fn controls(u: [f32; 6], armed: bool) -> HIL_ACTUATOR_CONTROLS_DATA {
        let mut c = [0.0; 16];
        c[..6].copy_from_slice(&u);
        HIL_ACTUATOR_CONTROLS_DATA {
            time_usec: 0,
            flags: HilActuatorControlsFlags::HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP,
            controls: c,
            mode: if armed {
                MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED
                    | MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            } else {
                MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            },
        }
    }

    #[test]
    fn a_resting_vehicle_reads_one_g_up_in_frd_and_standard_pressure() {
        let mut px = Px4Sim::new([3.0; 6], 1_000_000, 9.81, 0.0, 0.0, 1);
        let s = resting();
        let mut out = Vec::new();
        px.step(0, &s, &Vector3::new(0.0, 0.0, 9.81), &mut out);
        let Msg::HIL_SENSOR(h) = &out[0] else {
            panic!("{:?}", out[0])
        };
        // An accelerometer at rest measures the reaction to gravity: −g along FRD's z (down).
        assert!((f64::from(h.zacc) + 9.81).abs() < 1e-5, "{}", h.zacc);
        assert_eq!(h.time_usec, 1_000_000);
        // Level and facing north: the field's north and down components as they are.
        assert!((f64::from(h.xmag) - 0.21).abs() < 1e-6);
        assert!((f64::from(h.zmag) - 0.42).abs() < 1e-6);
        // 488 m by the usual barometric formula p0 (1 − 2.25577e-5 h)^5.25588.
        let p = 1013.25 * (1.0f64 - 2.25577e-5 * 488.0).powf(5.25588);
        assert!(
            (f64::from(h.abs_pressure) - p).abs() < 0.1,
            "{} vs {p}",
            h.abs_pressure
        );
        let Msg::HIL_STATE_QUATERNION(g) = &out[1] else {
            panic!("{:?}", out[1])
        };
        assert_eq!(g.attitude_quaternion, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(g.alt, 488_000);
    }

    #[test]
    fn yawed_ninety_degrees_left_the_field_points_to_the_right_of_the_nose() {
        // Yaw +90° about world z-up turns the nose west; north is then to the right (FRD +y).
        let mut s = resting();
        s.r =
            *nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), std::f64::consts::FRAC_PI_2)
                .matrix();
        let mut px = Px4Sim::new([3.0; 6], 1, 9.81, 0.0, 0.0, 1);
        let mut out = Vec::new();
        px.step(0, &s, &Vector3::new(0.0, 0.0, 9.81), &mut out);
        let Msg::HIL_SENSOR(h) = &out[0] else {
            panic!()
        };
        assert!(f64::from(h.xmag).abs() < 1e-6 && (f64::from(h.ymag) - 0.21).abs() < 1e-6);
    }

    #[test]
    fn outputs_map_linearly_to_thrust_and_only_while_armed() {
        let f_max = [3.0, 3.0, 3.0, 3.0, 2.0, 1.0];
        let (cmd, bad) = rotor_commands(&controls([0.5, 1.2, -0.1, 0.0, 1.0, 0.25], true), &f_max);
        assert_eq!(cmd, [1.5, 3.0, 0.0, 0.0, 2.0, 0.25]);
        assert_eq!(bad, 0);
        let (cmd, _) = rotor_commands(&controls([0.5; 6], false), &f_max);
        assert_eq!(cmd, [0.0; 6]);
        let (cmd, bad) =
            rotor_commands(&controls([f32::NAN, 0.5, 0.5, 0.5, 0.5, 0.5], true), &f_max);
        assert_eq!((cmd[0], bad), (0.0, 1));
    }

    #[test]
    fn the_clock_runs_free_until_px4_answers_and_then_waits_for_every_answer() {
        let mut px = Px4Sim::new([3.0; 6], 1, 9.81, 0.0, 0.0, 1);
        let s = resting();
        let g = Vector3::new(0.0, 0.0, 9.81);
        let mut out = Vec::new();
        px.step(0, &s, &g, &mut out);
        assert!(!px.waiting(), "PX4 is still starting");
        assert!(!px.due(HIL_PERIOD_US - 1) && px.due(HIL_PERIOD_US));
        px.handle(&Msg::HIL_ACTUATOR_CONTROLS(controls([0.4; 6], true)));
        assert!(px.armed());
        assert_eq!(px.command(), [f64::from(0.4f32) * 3.0; 6]);
        px.step(HIL_PERIOD_US, &s, &g, &mut out);
        assert!(px.waiting());
        px.skip();
        assert!(!px.waiting());
        assert_eq!(px.stats.missed, 1);
        assert_eq!((px.stats.steps, px.stats.answers), (2, 1));
    }

    #[test]
    fn the_standard_atmosphere_matches_its_table() {
        // ICAO: 1013.25 hPa at 0 m, 898.76 hPa at 1000 m (8.5 °C).
        let (p0, t0) = standard_atmosphere(0.0, 9.806_65);
        assert!((p0 - 1013.25).abs() < 1e-9 && (t0 - 15.0).abs() < 1e-12);
        let (p1, t1) = standard_atmosphere(1000.0, 9.806_65);
        assert!((p1 - 898.76).abs() < 0.05, "{p1}");
        assert!((t1 - 8.5).abs() < 1e-9);
    }
}
