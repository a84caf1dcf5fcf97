"""MAVSDK (pip `mavsdk` >= 4, the native library) as a ground station of the firmware, as a new
user would fly it: discover the autopilot, arm, take off, hover, land, wait for the disarm.
Prints one JSON object with what it saw and did; every sample carries the wall clock (s since
1970) so the test can compare it with the harness's true state.

usage: mavsdk_client.py PORT
PORT: the loopback UDP port the firmware sends its ground-station link to (`udpout`).
"""

import json
import math
import sys
import threading
import time

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.param import Param
from mavsdk.plugins.telemetry import Telemetry


def main():
    port = int(sys.argv[1])
    out = {"steps": [], "errors": []}
    lock = threading.Lock()
    positions = []  # (unix s, relative altitude m, latitude deg, longitude deg)
    attitudes = []  # (unix s, roll, pitch, yaw) degrees, NED/FRD
    armed = []  # (unix s, armed)
    landed = []  # (unix s, landed state)
    texts = []  # (unix s, STATUSTEXT)

    def step(name, **kw):
        kw["name"] = name
        kw["at"] = time.time()
        out["steps"].append(kw)

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    mavsdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = mavsdk.first_autopilot(timeout_s=20.0)
    if system is None:
        out["errors"].append("no autopilot discovered")
        print(json.dumps(out), flush=True)
        return
    step(
        "discovered",
        system_id=system.get_system_id(),
        component_ids=list(system.component_ids()),
        has_autopilot=system.has_autopilot(),
        autopilot=str(system.autopilot_type()),
        vehicle=str(system.vehicle_type()),
    )
    telemetry = Telemetry(system)
    action = Action(system)
    param = Param(system)

    def on_position(p, _):
        with lock:
            positions.append((time.time(), p.relative_altitude_m, p.latitude_deg, p.longitude_deg))

    def on_attitude(a, _):
        with lock:
            attitudes.append((time.time(), a.roll_deg, a.pitch_deg, a.yaw_deg))

    def on_armed(a, _):
        with lock:
            if not armed or armed[-1][1] != a:
                armed.append((time.time(), bool(a)))

    def on_landed(s, _):
        with lock:
            if not landed or landed[-1][1] != int(s):
                landed.append((time.time(), int(s)))

    def on_text(t, _):
        with lock:
            texts.append((time.time(), t.text))

    telemetry.subscribe_status_text(on_text)
    telemetry.subscribe_position(on_position)
    telemetry.subscribe_attitude_euler(on_attitude)
    telemetry.subscribe_armed(on_armed)
    telemetry.subscribe_landed_state(on_landed)

    def wait(pred, timeout_s):
        end = time.time() + timeout_s
        while time.time() < end:
            with lock:
                if pred():
                    return True
            time.sleep(0.05)
        return False

    try:
        # Let a second of telemetry arrive first (the estimator needs mocap).
        wait(lambda: len(positions) > 10, 10.0)
        # Parameters: the list, a read, a set, and a set the firmware refuses.
        listed = param.get_all_params()
        step(
            "params_listed",
            # JSON has no infinity: an unbounded input bound comes as the string "inf".
            floats={p.name: p.value if math.isfinite(p.value) else str(p.value)
                    for p in listed.float_params},
            ints=len(listed.int_params),
        )
        step("param_read", value=param.get_param_float("GS_LAND_SPEED"))
        param.set_param_float("MIS_TAKEOFF_ALT", 1.0)
        step("param_set", value=param.get_param_float("MIS_TAKEOFF_ALT"))
        try:
            param.set_param_float("GS_LAND_SPEED", -1.0)
            refused = None
        except Exception as e:
            refused = f"{type(e).__name__}: {e}"
        step("param_refused", error=refused, value=param.get_param_float("GS_LAND_SPEED"))
        # MAVSDK sends its own take-off altitude in NAV_TAKEOFF's param7.
        action.set_takeoff_altitude(1.0)
        step("takeoff_altitude_set")
        action.arm()
        step("arm_acknowledged")
        # A limit that may not change in flight.
        try:
            param.set_param_float("LIM_MAX_RATE", 3.0)
            refused = None
        except Exception as e:
            refused = f"{type(e).__name__}: {e}"
        step("param_refused_armed", error=refused, value=param.get_param_float("LIM_MAX_RATE"))
        if not wait(lambda: armed and armed[-1][1], 5.0):
            out["errors"].append("never reported armed")
        action.takeoff()
        step("takeoff_acknowledged")
        if wait(lambda: positions and abs(positions[-1][1] - 1.0) < 0.05, 20.0):
            step("at_takeoff_height")
        else:
            out["errors"].append("never reached the take-off height")
        # Hover: 3 s of telemetry to compare with the truth.
        time.sleep(3.0)
        step("hover_done")
        # Fly 0.3 m north, 0.2 m east and up to 1.2 m, turning to 30 degrees (clockwise from
        # north), given by latitude and longitude from the home position.
        home = telemetry.home()
        r = 6378137.0
        lat = home.latitude_deg + math.degrees(0.3 / r)
        lon = home.longitude_deg + math.degrees(0.2 / (r * math.cos(math.radians(home.latitude_deg))))
        action.goto_location(lat, lon, home.absolute_altitude_m + 1.2, 30.0)
        step("goto_acknowledged", home=[home.latitude_deg, home.longitude_deg, home.absolute_altitude_m])
        time.sleep(6.0)
        step("goto_done")
        action.land()
        step("land_acknowledged")
        if wait(lambda: armed and not armed[-1][1], 30.0):
            step("disarmed")
        else:
            out["errors"].append("never reported disarmed after landing")
        # EXTENDED_SYS_STATE comes at 2 Hz: the next one says on the ground.
        wait(lambda: landed and landed[-1][1] == 1, 3.0)
    except Exception as e:  # MAVSDK raises ActionError with the result
        out["errors"].append(f"{type(e).__name__}: {e}")
    with lock:
        out["positions"] = positions
        out["attitudes"] = attitudes
        out["armed"] = armed
        out["landed"] = landed
        out["texts"] = texts
    print(json.dumps(out), flush=True)
    # The native library's threads do not always end by themselves.
    sys.stdout.flush()
    import os

    os._exit(0)


if __name__ == "__main__":
    main()
