//! The low-level controller as a loopback UDP peer: its frames and a decoder for the firmware's.

use std::net::{SocketAddr, UdpSocket};

use fahex_firmware::mav::frame::{Decoded, Encoder, FrameCheck, FrameParser, RxCounters};
use mavlink::dialects::common::{
    MavMessage, MavModeFlag, MavType, ATTITUDE_QUATERNION_DATA, HEARTBEAT_DATA,
};

/// Every frame of one datagram that passes `check`.
pub fn decode_all(bytes: &[u8], parser: &mut FrameParser, check: &FrameCheck) -> Vec<Decoded> {
    let c = RxCounters::default();
    let mut out = Vec::new();
    parser.push_datagram(bytes, check, &c, &mut |d| out.push(d));
    out
}

/// The low-level controller's heartbeat, armed or not.
pub fn ll_heartbeat(armed: bool) -> MavMessage {
    let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
    if armed {
        base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
    }
    MavMessage::HEARTBEAT(HEARTBEAT_DATA {
        mavtype: MavType::MAV_TYPE_HEXAROTOR,
        base_mode: base,
        ..HEARTBEAT_DATA::default()
    })
}

/// One round of the low-level controller's stream to the firmware at `fw`: its heartbeat and
/// the attitude of a level vehicle.
pub fn send_ll_status(ll: &UdpSocket, enc: &mut Encoder, fw: SocketAddr, armed: bool) {
    let hb = enc.encode(&ll_heartbeat(armed));
    let _ = ll.send_to(hb.raw_bytes(), fw);
    let att = enc.encode(&MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
        q1: 1.0,
        ..ATTITUDE_QUATERNION_DATA::default()
    }));
    let _ = ll.send_to(att.raw_bytes(), fw);
}
