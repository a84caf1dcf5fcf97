"""Reads a PX4 ULog with pyulog and prints what the PX4-in-the-loop test checks, as JSON:
the time PX4 spent armed in OFFBOARD, the rate of the vision odometry it received while so,
and the collective thrust setpoint (body z, normalised) at the end of the flight."""
import json
import sys

from pyulog import ULog

NAV_STATE_OFFBOARD = 14
ARMING_STATE_ARMED = 2

log = ULog(sys.argv[1], ["vehicle_status", "vehicle_visual_odometry", "vehicle_thrust_setpoint"])
topics = {d.name: d.data for d in log.data_list if d.multi_id == 0}
status = topics["vehicle_status"]
t = status["timestamp"]
offboard = [
    i for i in range(len(t))
    if status["nav_state"][i] == NAV_STATE_OFFBOARD and status["arming_state"][i] == ARMING_STATE_ARMED
]
start = t[offboard[0]] if offboard else 0
end = t[offboard[-1]] if offboard else 0
odom = topics.get("vehicle_visual_odometry", {"timestamp": []})["timestamp"]
n_odom = sum(1 for x in odom if start <= x <= end)
thrust = topics["vehicle_thrust_setpoint"]
last = [i for i in range(len(thrust["timestamp"])) if thrust["timestamp"][i] <= end]
print(json.dumps({
    "offboard_armed_s": (end - start) / 1e6,
    "odometry_hz": n_odom / max((end - start) / 1e6, 1e-9),
    "thrust_z": float(thrust["xyz[2]"][last[-1]]) if last else None,
}))
