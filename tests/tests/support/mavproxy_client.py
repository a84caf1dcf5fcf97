"""MAVProxy (pip `mavproxy`) as a ground station of the firmware, scripted through its command
line on standard input: it connects, fetches the parameters, arms, takes off to 1 m, lands and
waits for the disarm. Prints one JSON object: each step, whether MAVProxy printed what the step
waits for, and MAVProxy's whole output.

usage: mavproxy_client.py PORT PARAMS
PORT: the loopback UDP port the firmware sends its ground-station link to (`udpout`); PARAMS:
how many parameters the firmware has.
Run it in a scratch folder: MAVProxy writes its telemetry log and parameter file there.
"""

import json
import queue
import subprocess
import sys
import threading
import time


def main():
    port = int(sys.argv[1])
    n_params = int(sys.argv[2])
    p = subprocess.Popen(
        ["mavproxy.py", f"--master=udpin:127.0.0.1:{port}", "--source-system=255", "--nowait"],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
    )
    lines = queue.Queue()
    threading.Thread(target=lambda: [lines.put(l.rstrip()) for l in p.stdout], daemon=True).start()
    transcript = []

    def wait_for(text, timeout_s):
        end = time.time() + timeout_s
        while time.time() < end:
            try:
                line = lines.get(timeout=0.1)
            except queue.Empty:
                continue
            transcript.append(line)
            if text in line:
                return True
        return False

    def send(cmd):
        transcript.append(f"> {cmd}")
        p.stdin.write(cmd + "\n")
        p.stdin.flush()

    steps = []
    script = [
        (None, "online system 1", 20.0),
        ("param fetch", f"Received {n_params} parameters", 30.0),
        ("arm throttle", "COMPONENT_ARM_DISARM: ACCEPTED", 10.0),
        (None, "ARMED", 5.0),
        ("takeoff 1", "NAV_TAKEOFF: ACCEPTED", 10.0),
        (None, "takeoff done", 15.0),
        ("long NAV_LAND", "NAV_LAND: ACCEPTED", 10.0),
        (None, "landed: disarming", 30.0),
        (None, "DISARMED", 5.0),
    ]
    for cmd, expect, timeout_s in script:
        if cmd:
            send(cmd)
        ok = wait_for(expect, timeout_s)
        steps.append({"command": cmd, "expect": expect, "seen": ok})
        if not ok:
            break
    p.kill()
    print(json.dumps({"steps": steps, "transcript": transcript}), flush=True)


if __name__ == "__main__":
    main()
