"""Reads a `wrenchflow ur-replay` server with SDU's ur_rtde client (PyPI `ur_rtde` 1.6.x,
Python bindings of its C++ RTDE client), as a user's program would read a real UR, and
stops it with ur_rtde's DashboardClient. One JSON object per line on stdout.

    python3 ur_rtde_read.py --host 127.0.0.2 --count 40
"""
import argparse
import json
import time

import dashboard_client
import rtde_receive

ap = argparse.ArgumentParser()
ap.add_argument("--host", required=True, help="the server's address (RTDE on its port 30004)")
ap.add_argument("--dashboard-port", type=int, default=29999)
ap.add_argument("--count", type=int, default=40, help="readings, 25 ms apart")
a = ap.parse_args()

# Numbers as their repr strings: the reader compares them bit for bit, and a JSON number
# may be parsed to a neighbouring double (serde_json's default float parsing).
def exact(v):
    return [repr(float(x)) for x in v] if isinstance(v, (list, tuple)) else repr(float(v))


r = rtde_receive.RTDEReceiveInterface(a.host)
for _ in range(a.count):
    print(
        json.dumps(
            {
                "timestamp": exact(r.getTimestamp()),
                "actual_q": exact(r.getActualQ()),
                "actual_qd": exact(r.getActualQd()),
                "actual_current": exact(r.getActualCurrent()),
                "target_q": exact(r.getTargetQ()),
            }
        ),
        flush=True,
    )
    time.sleep(0.025)
r.disconnect()

d = dashboard_client.DashboardClient(a.host, a.dashboard_port)
d.connect()
d.stop()
print(json.dumps({"dashboard": "stop sent"}), flush=True)
d.disconnect()
