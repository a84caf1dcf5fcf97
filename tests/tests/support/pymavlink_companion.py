"""An independent companion computer for the end-to-end tests: pymavlink on the harness's
low-level link (the Pixhawk side). It announces itself, arms the harness's low-level controller,
streams SET_ATTITUDE_TARGET with a body thrust at 20 Hz, disarms, and decodes everything the
harness sends (heartbeats, attitude, acknowledgements, status texts). Prints one JSON object
with what it saw at the end.

usage: pymavlink_companion.py PORT SECONDS THRUST_Z
  PORT      the harness's udpin port on 127.0.0.1
  SECONDS   how long to run; arms at 1 s, disarms 2 s before the end
  THRUST_Z  body thrust along FRD z, normalised (negative: up)
"""

import json
import math
import os
import struct
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

from pymavlink.generator.mavcrc import x25crc  # noqa: E402

sys.dont_write_bytecode = True  # no __pycache__ next to the scripts
from mav_tally import Tally  # noqa: E402

ARM = mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM
ARMED = mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
# Newer than this pymavlink's common.xml (2.4.x has neither the flag nor the thrust_body
# extension of SET_ATTITUDE_TARGET), so the frame is built here; the rest is pymavlink's.
THRUST_BODY_SET = 32
SET_ATTITUDE_TARGET = mavutil.mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET
SET_ATTITUDE_TARGET_CRC_EXTRA = mavutil.mavlink.MAVLink_set_attitude_target_message.crc_extra


def set_attitude_target_frame(mav, time_boot_ms, type_mask, q, rates, thrust_body):
    """One MAVLink 2 SET_ATTITUDE_TARGET frame with the thrust_body extension, from and to
    system 1, using and advancing pymavlink's own sequence number."""
    payload = struct.pack(
        "<I4f4fBBB3f",
        time_boot_ms,
        *q,
        *rates,
        0.0,
        1,
        1,
        type_mask,
        *thrust_body,
    )
    while len(payload) > 1 and payload[-1] == 0:
        payload = payload[:-1]
    header = struct.pack(
        "<BBBBBBB",
        len(payload),
        0,
        0,
        mav.seq,
        mav.srcSystem,
        mav.srcComponent,
        SET_ATTITUDE_TARGET & 0xFF,
    ) + struct.pack("<H", SET_ATTITUDE_TARGET >> 8)
    crc = x25crc(header + payload)
    crc.accumulate(bytes([SET_ATTITUDE_TARGET_CRC_EXTRA]))
    mav.seq = (mav.seq + 1) % 256
    return b"\xfd" + header + payload + struct.pack("<H", crc.crc)


def main():
    port = int(sys.argv[1])
    seconds = float(sys.argv[2])
    thrust_z = float(sys.argv[3])
    conn = mavutil.mavlink_connection(
        f"udpout:127.0.0.1:{port}",
        dialect="common",
        source_system=1,
        source_component=191,
    )
    mav = conn.mav
    start = time.time()
    tally = Tally()
    hb_types = set()
    autopilots = set()
    armed_states = []
    acks = []
    texts = []
    quat_norm_err = 0.0
    non_finite = 0
    setpoints = 0
    arm_sent_at = None
    disarm_sent_at = None
    armed_seen_at = None
    next_hb = 0.0
    next_sp = 0.0

    def now():
        return time.time() - start

    while now() < seconds:
        t = now()
        if t >= next_hb:
            next_hb = t + 0.5
            mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_ONBOARD_CONTROLLER,
                mavutil.mavlink.MAV_AUTOPILOT_INVALID,
                0,
                0,
                mavutil.mavlink.MAV_STATE_ACTIVE,
            )
        if arm_sent_at is None and t >= 1.0:
            arm_sent_at = t
            mav.command_long_send(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0)
        armed_phase = arm_sent_at is not None and disarm_sent_at is None
        if armed_phase and t >= next_sp:
            next_sp = t + 0.05
            frame = set_attitude_target_frame(
                mav,
                int(t * 1e3),
                mavutil.mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
                | mavutil.mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
                | THRUST_BODY_SET,
                [1.0, 0.0, 0.0, 0.0],
                [0.0, 0.0, 0.0],
                [0.0, 0.0, thrust_z],
            )
            conn.write(frame)
            setpoints += 1
        if disarm_sent_at is None and t >= seconds - 2.0:
            disarm_sent_at = t
            mav.command_long_send(1, 1, ARM, 0, 0, 0, 0, 0, 0, 0, 0)

        msg = conn.recv_match(blocking=True, timeout=0.01)
        while msg is not None:
            kind = tally.add(msg)
            if kind == "HEARTBEAT":
                hb_types.add(msg.type)
                autopilots.add(msg.autopilot)
                armed = bool(msg.base_mode & ARMED)
                if not armed_states or armed_states[-1][1] != armed:
                    armed_states.append([round(now(), 3), armed])
                if armed and armed_seen_at is None:
                    armed_seen_at = now()
            elif kind == "ATTITUDE_QUATERNION":
                v = [msg.q1, msg.q2, msg.q3, msg.q4, msg.rollspeed, msg.pitchspeed, msg.yawspeed]
                if not all(math.isfinite(x) for x in v):
                    non_finite += 1
                n = math.sqrt(msg.q1**2 + msg.q2**2 + msg.q3**2 + msg.q4**2)
                quat_norm_err = max(quat_norm_err, abs(n - 1.0))
            elif kind == "COMMAND_ACK":
                acks.append(
                    {
                        "t_s": round(now(), 3),
                        "command": msg.command,
                        "result": msg.result,
                        "target": [msg.target_system, msg.target_component],
                    }
                )
            elif kind == "STATUSTEXT":
                texts.append(msg.text)
            msg = conn.recv_match(blocking=False)

    print(
        json.dumps(
            {
                **tally.summary(mav),
                "heartbeat_types": sorted(hb_types),
                "autopilots": sorted(autopilots),
                "armed_states": armed_states,
                "armed_seen_at": armed_seen_at,
                "arm_sent_at": arm_sent_at,
                "disarm_sent_at": disarm_sent_at,
                "acks": acks,
                "texts": texts,
                "quat_norm_err": quat_norm_err,
                "non_finite": non_finite,
                "setpoints_sent": setpoints,
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
