"""An independent MAVLink peer for the end-to-end tests: listens on a loopback UDP port where the
firmware sends its ground-station telemetry, decodes every frame with pymavlink (MAVLink 2,
common dialect) for a given time and prints one JSON object with what it saw.

usage: pymavlink_peer.py PORT SECONDS
Prints `ready` once the socket is bound, then the JSON summary at the end.
"""

import json
import math
import os
import sys
import time

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

sys.dont_write_bytecode = True  # no __pycache__ next to the scripts
from mav_tally import Tally  # noqa: E402


def main():
    port = int(sys.argv[1])
    seconds = float(sys.argv[2])
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", dialect="common", source_system=254, source_component=190
    )
    print("ready", flush=True)
    tally = Tally()
    hb_types = set()
    modes = []
    armed = False
    texts = []
    named = {}
    position = None
    quat_norm_err = 0.0
    non_finite = {}
    first = None
    last = None
    end = time.time() + seconds
    while time.time() < end:
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None:
            continue
        kind = tally.add(msg)
        if kind is None:
            continue
        now = time.time()
        first = first or now
        last = now
        # Every float finite, but for ODOMETRY's covariances, whose first element is MAVLink's
        # NaN marker for "unknown".
        for field, value in msg.to_dict().items():
            values = value if isinstance(value, list) else [value]
            if kind == "ODOMETRY" and field in ("pose_covariance", "velocity_covariance"):
                values = values[1:]
            if any(isinstance(x, float) and not math.isfinite(x) for x in values):
                key = f"{kind}.{field}"
                non_finite[key] = non_finite.get(key, 0) + 1
        if kind == "HEARTBEAT":
            hb_types.add(msg.type)
            if not modes or modes[-1] != msg.custom_mode:
                modes.append(msg.custom_mode)
            armed |= bool(msg.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        elif kind == "ATTITUDE_QUATERNION":
            n = math.sqrt(msg.q1**2 + msg.q2**2 + msg.q3**2 + msg.q4**2)
            quat_norm_err = max(quat_norm_err, abs(n - 1.0))
        elif kind == "LOCAL_POSITION_NED":
            position = [msg.x, msg.y, msg.z]
        elif kind == "STATUSTEXT":
            texts.append(msg.text)
        elif kind == "NAMED_VALUE_FLOAT":
            named[msg.name] = msg.value
    mav = conn.mav
    print(
        json.dumps(
            {
                **tally.summary(mav),
                "packets": getattr(mav, "total_packets_received", 0),
                "heartbeat_types": sorted(hb_types),
                "modes": modes,
                "armed": armed,
                "texts": texts,
                "named": named,
                "position_ned": position,
                "quat_norm_err": quat_norm_err,
                "non_finite": non_finite,
                "span_s": (last - first) if first else 0.0,
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
