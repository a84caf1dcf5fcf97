//! A stand-in companion for in-process runs and tests: the messages the firmware sends on the
//! low-level link, and a PD law on the true state that plays the NMPC's role. Not a
//! controller to fly: it reads the plant's state directly.

use fahex_core::frames::body_to_frd;
use fahex_core::lie::vee3;
use mavlink::dialects::common::{
    AttitudeTargetTypemask, MavAutopilot, MavCmd, MavModeFlag, MavState, MavType,
    COMMAND_LONG_DATA, HEARTBEAT_DATA, SET_ATTITUDE_TARGET_DATA,
};
use mavlink::MavHeader;
use nalgebra::Vector3;

use crate::airframe::Airframe;
use crate::mavio::Msg;
use crate::plant::RigidState;

/// The companion's header: the vehicle's system (1), the onboard-computer component (191).
pub fn companion() -> MavHeader {
    MavHeader {
        system_id: 1,
        component_id: 191,
        sequence: 0,
    }
}

/// The companion's HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER).
pub fn heartbeat() -> Msg {
    Msg::HEARTBEAT(HEARTBEAT_DATA {
        custom_mode: 0,
        mavtype: MavType::MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot: MavAutopilot::MAV_AUTOPILOT_INVALID,
        base_mode: MavModeFlag::empty(),
        system_status: MavState::MAV_STATE_ACTIVE,
        mavlink_version: 3,
    })
}

/// COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM to the low-level controller (1, 1).
pub fn arm(on: bool) -> Msg {
    Msg::COMMAND_LONG(COMMAND_LONG_DATA {
        param1: if on { 1.0 } else { 0.0 },
        command: MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
        target_system: 1,
        target_component: 1,
        ..COMMAND_LONG_DATA::default()
    })
}

/// SET_ATTITUDE_TARGET for body force `force` (N) and body rate `rate` (rad/s), both in the
/// body frame (z-up): rates and `thrust_body = force / (6 f_max)` in FRD, attitude ignored.
pub fn setpoint(force: Vector3<f64>, rate: Vector3<f64>, f_max: f64) -> Msg {
    let f = body_to_frd(&force) / (6.0 * f_max);
    let w = body_to_frd(&rate);
    Msg::SET_ATTITUDE_TARGET(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms: 0,
        q: [1.0, 0.0, 0.0, 0.0],
        body_roll_rate: w.x as f32,
        body_pitch_rate: w.y as f32,
        body_yaw_rate: w.z as f32,
        thrust: 0.0,
        target_system: 1,
        target_component: 1,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET,
        thrust_body: [f.x as f32, f.y as f32, f.z as f32],
    })
}

/// A PD law on the true state towards a level pose: world acceleration
/// `a = kp (p_ref − p) − kd ṗ` (each axis clamped to `max_accel_m_s2`) plus gravity as the body
/// force, and the body rate `ω = −k_att vee(R − Rᵀ)/2` towards `R = I`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdCompanion {
    /// Position gain, 1/s².
    pub kp: f64,
    /// Velocity gain, 1/s.
    pub kd: f64,
    /// Attitude gain, 1/s.
    pub k_att: f64,
    /// Bound on each axis of the commanded acceleration, m/s².
    pub max_accel_m_s2: f64,
}

impl PdCompanion {
    /// The SET_ATTITUDE_TARGET for `state` of `airframe` and the reference position `p_ref` (m).
    pub fn command(&self, state: &RigidState, airframe: &Airframe, p_ref: &Vector3<f64>) -> Msg {
        let lim = self.max_accel_m_s2;
        let a = ((p_ref - state.p) * self.kp - state.world_velocity() * self.kd)
            .map(|x| x.clamp(-lim, lim));
        let f_world = (a + Vector3::new(0.0, 0.0, airframe.gravity)) * airframe.mass;
        let f_body = state.r.transpose() * f_world;
        let e = vee3(&(state.r - state.r.transpose())) * 0.5;
        setpoint(f_body, -e * self.k_att, airframe.f_max)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use fahex_core::lie::exp_so3;
    use fahex_core::model::Vehicle;

    #[test]
    fn pd_command_hovers_in_place_and_turns_back_to_level() {
        let af = Airframe::experimental(&Vehicle::table_3_2()).unwrap();
        let pd = PdCompanion {
            kp: 4.0,
            kd: 3.0,
            k_att: 5.0,
            max_accel_m_s2: 2.0,
        };
        let p = Vector3::new(0.3, -0.2, 1.0);
        let w = Vector3::new(0.1, -0.05, 0.2);
        let s = RigidState::at_rest(exp_so3(&w), p);
        let Msg::SET_ATTITUDE_TARGET(m) = pd.command(&s, &af, &p) else {
            panic!()
        };
        // At the reference and at rest: the force holding the weight, body frame → FRD
        // (y and z flip), scaled by 6 f_max.
        let f = s.r.transpose() * Vector3::new(0.0, 0.0, af.mass * af.gravity);
        let tb = Vector3::new(f.x, -f.y, -f.z) / (6.0 * af.f_max);
        let got = Vector3::from(m.thrust_body.map(f64::from));
        assert!((got - tb).norm() < 1e-6, "{got:?} {tb:?}");
        // The rate opposes the rotation: vee(R − Rᵀ)/2 = sin θ u for R = exp(θ u), in FRD.
        let rate = Vector3::new(m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate);
        let expect = body_to_frd(&(-w.normalize() * w.norm().sin() * 5.0));
        assert!((rate.map(f64::from) - expect).norm() < 1e-6, "{rate:?}");
        // Far away, each axis of the acceleration is clamped.
        let far = Vector3::new(100.0, 0.0, 1.0);
        let Msg::SET_ATTITUDE_TARGET(m) = pd.command(
            &RigidState::at_rest(nalgebra::Matrix3::identity(), p),
            &af,
            &far,
        ) else {
            panic!()
        };
        let fx = f64::from(m.thrust_body[0]) * 6.0 * af.f_max;
        assert!((fx - 2.0 * af.mass).abs() < 1e-5, "{fx}");
    }
}
