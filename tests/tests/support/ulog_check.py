"""Reads a PX4 ULog with pyulog and prints what the PX4-in-the-loop test checks, as JSON: the
time PX4 spent armed in OFFBOARD; while so, the attitude setpoints it took, the rate of the
vision odometry it received and how far its fused local position strayed from the simulator's
ground truth; and the collective thrust setpoint (body z, normalised) at the end."""
import json
import sys

import numpy as np
from pyulog import ULog

NAV_STATE_OFFBOARD = 14
ARMING_STATE_ARMED = 2

log = ULog(sys.argv[1], [
    "vehicle_status", "vehicle_visual_odometry", "vehicle_thrust_setpoint",
    "vehicle_attitude_setpoint", "vehicle_local_position", "vehicle_local_position_groundtruth",
])
topics = {d.name: d.data for d in log.data_list if d.multi_id == 0}
status = topics["vehicle_status"]
t = status["timestamp"]
offboard = [
    i for i in range(len(t))
    if status["nav_state"][i] == NAV_STATE_OFFBOARD and status["arming_state"][i] == ARMING_STATE_ARMED
]
start = t[offboard[0]] if offboard else 0
end = t[offboard[-1]] if offboard else 0
span_s = max((end - start) / 1e6, 1e-9)


def during(topic):
    """Indices of `topic`'s samples while PX4 was armed in OFFBOARD."""
    ts = topics.get(topic, {"timestamp": []})["timestamp"]
    return [i for i in range(len(ts)) if start <= ts[i] <= end]


att_sp = during("vehicle_attitude_setpoint")
odom = during("vehicle_visual_odometry")
thrust = topics["vehicle_thrust_setpoint"]
last = [i for i in range(len(thrust["timestamp"])) if thrust["timestamp"][i] <= end]

# The estimate against the truth, matched by time.
est, truth = topics["vehicle_local_position"], topics["vehicle_local_position_groundtruth"]
worst = 0.0
for i in during("vehicle_local_position"):
    j = min(np.searchsorted(truth["timestamp"], est["timestamp"][i]), len(truth["timestamp"]) - 1)
    d = [est[k][i] - truth[k][j] for k in ("x", "y", "z")]
    worst = max(worst, float(np.sqrt(sum(x * x for x in d))))

print(json.dumps({
    "offboard_armed_s": span_s if offboard else 0.0,
    "attitude_setpoint_hz": len(att_sp) / span_s,
    "odometry_hz": len(odom) / span_s,
    "max_position_estimate_error_m": worst,
    "thrust_z": float(thrust["xyz[2]"][last[-1]]) if last else None,
}))
