#!/usr/bin/env python3
"""A standard RTDE client against the emulator: SDU Robotics' ur_rtde (PyPI `ur_rtde`).

Start the simulated cell first (`cell sim assets/cell/cell.toml`, RTDE on 127.0.0.1:30004), then
`python3 bench/ur_rtde_client_check.py [HOST]`. ur_rtde negotiates protocol 2, reads the
controller version, sets up its 58-variable output recipe at 500 Hz (its name list ends with a
comma, which the controller ignores) and streams; this prints what it received and exits 1 if the
controller clock does not advance.
"""
import sys
import time

import rtde_receive

host = sys.argv[1] if len(sys.argv) > 1 else "127.0.0.1"
r = rtde_receive.RTDEReceiveInterface(host, 500.0)
time.sleep(0.5)
print("actual_q", r.getActualQ())
print("actual_TCP_pose", r.getActualTCPPose())
print("robot_mode", r.getRobotMode(), "safety_mode", r.getSafetyMode(), "runtime_state", r.getRuntimeState())
t0 = r.getTimestamp()
time.sleep(2.0)
dt = r.getTimestamp() - t0
print("controller time advanced %.3f s in 2 s" % dt)
r.disconnect()
sys.exit(0 if 1.9 < dt < 2.1 else 1)
