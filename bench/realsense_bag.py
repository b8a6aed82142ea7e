#!/usr/bin/env python3
"""Writes a short RealSense .bag with librealsense's own recorder (pyrealsense2 software_device),
of a known synthetic scene: a fronto-parallel plane at 0.7 m with a box covering the centre of
the image. Depth z16 and colour rgb8 share one pinhole model (no distortion, identity
extrinsics), so aligned depth equals raw depth. Frame i's box top is at 0.600 + 0.002 i m and its
box colour is (20, 180 + 10 i, 40), so a reader can tell which depth frame was paired with which
colour frame. Frames are written 1/30 s apart, as a camera would deliver them: librealsense's
playback replays the recorded arrival times.

Usage: python3 bench/realsense_bag.py OUT.bag   (needs pyrealsense2, see scripts/realsense-sdk)
The Rust test drivers/tests/sensor_realsense.rs checks the playback against these constants.
"""
import sys
import time

import numpy as np
import pyrealsense2 as rs

W, H = 64, 48
FX, FY, PPX, PPY = 60.0, 61.0, 31.5, 23.5
DEPTH_UNITS = 0.001
PLANE_Z, BOX_Z = 0.7, 0.6
BOX_Z_STEP = 0.002  # per frame
BOX = (16, 48, 12, 36)  # columns [16, 48), rows [12, 36)
FRAMES = 5
SERIAL = "RS-SYNTH-0001"


def depth_image(i):
    z = np.full((H, W), int(round(PLANE_Z / DEPTH_UNITS)), np.uint16)
    c0, c1, r0, r1 = BOX
    z[r0:r1, c0:c1] = int(round((BOX_Z + BOX_Z_STEP * i) / DEPTH_UNITS))
    z[0, 0] = 0  # one hole: must come back as NaN
    return z


def color_image(i):
    img = np.zeros((H, W, 3), np.uint8)
    img[..., 0] = 200
    c0, c1, r0, r1 = BOX
    img[r0:r1, c0:c1] = (20, 180 + 10 * i, 40)
    return img


def main(path):
    intr = rs.intrinsics()
    intr.width, intr.height = W, H
    intr.fx, intr.fy, intr.ppx, intr.ppy = FX, FY, PPX, PPY
    intr.model = rs.distortion.brown_conrady
    intr.coeffs = [0.0] * 5

    dev = rs.software_device()
    dev.register_info(rs.camera_info.name, "Synthetic D400")
    dev.register_info(rs.camera_info.serial_number, SERIAL)
    ds = dev.add_sensor("Stereo Module")
    cs = dev.add_sensor("RGB Camera")

    vd = rs.video_stream()
    vd.type, vd.index, vd.uid = rs.stream.depth, 0, 0
    vd.width, vd.height, vd.fps, vd.bpp = W, H, 30, 2
    vd.fmt, vd.intrinsics = rs.format.z16, intr
    depth_profile = ds.add_video_stream(vd)
    ds.add_read_only_option(rs.option.depth_units, DEPTH_UNITS)

    vc = rs.video_stream()
    vc.type, vc.index, vc.uid = rs.stream.color, 0, 1
    vc.width, vc.height, vc.fps, vc.bpp = W, H, 30, 3
    vc.fmt, vc.intrinsics = rs.format.rgb8, intr
    color_profile = cs.add_video_stream(vc)

    ext = rs.extrinsics()
    ext.rotation = [1, 0, 0, 0, 1, 0, 0, 0, 1]
    ext.translation = [0, 0, 0]
    depth_profile.register_extrinsics_to(color_profile, ext)

    recorder = rs.recorder(path, dev)
    ds.open(depth_profile)
    cs.open(color_profile)
    # frames are consumed by the recorder; the syncer keeps the software sensors streaming
    sync = rs.syncer()
    ds.start(sync)
    cs.start(sync)

    for i in range(FRAMES):
        time.sleep(1.0 / 30.0)
        depth, color = depth_image(i), color_image(i)
        t = 1000.0 + i * 1000.0 / 30.0
        for sensor, profile, data, bpp in (
            (ds, depth_profile, depth, 2),
            (cs, color_profile, color, 3),
        ):
            f = rs.software_video_frame()
            f.pixels = np.ascontiguousarray(data)
            f.bpp, f.stride = bpp, W * bpp
            f.timestamp, f.domain = t, rs.timestamp_domain.hardware_clock
            f.frame_number, f.profile = i, profile.as_video_stream_profile()
            if sensor is ds:
                f.depth_units = DEPTH_UNITS
            sensor.on_video_frame(f)
    ds.stop()
    cs.stop()
    ds.close()
    cs.close()
    recorder.pause()
    del recorder  # closing the recorder finishes the file


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit(__doc__)
    main(sys.argv[1])
