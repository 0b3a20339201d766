"""Unitree's own Python SDK (PyPI `unitree_sdk2` 1.0.1 on the `cyclonedds` 11.0.1 wheel) as the
project's DDS peer, for tests/dds.rs. Run inside a network namespace with `lo` up.

  drive DURATION   the controller side against `fame virtual-h12`: reads rt/lowstate (CRC checked
                   here), holds a pose with rt/lowcmd, reports how well the joints track it.
  robot DURATION   the robot side against `fame serve --robot dds`: publishes rt/lowstate at
                   500 Hz (CRC sealed here), records every rt/lowcmd, stops publishing for a while
                   and reports what the server commanded before, during and after.

Prints one JSON object. Every message's CRC is checked with this file's own code (table-driven, to
keep up with 500 Hz): Unitree's CRC-32 over the message's C struct image, every 32-bit word but the
crc itself.
Every 25th is checked with Unitree's own CRC as well (`unitree_sdk2py.utils.crc.CRC` on its
pure-Python path: the wheel lacks the compiled library its Linux path loads).
"""

import json
import struct
import sys
import threading
import time
import types

# The wheel's package __init__ imports a `b2` module it does not ship.
sys.modules.setdefault("unitree_sdk2py.b2", types.ModuleType("unitree_sdk2py.b2"))
from unitree_sdk2py.core.channel import ChannelFactoryInitialize, ChannelPublisher, ChannelSubscriber  # noqa: E402
from unitree_sdk2py.idl.default import (  # noqa: E402
    unitree_hg_msg_dds__LowCmd_,
    unitree_hg_msg_dds__LowState_,
)
from unitree_sdk2py.idl.unitree_hg.msg.dds_ import LowCmd_, LowState_  # noqa: E402

def unitree_crc():
    """Unitree's own CRC object, on its pure-Python path (`_crc_py` over its pack formats)."""
    import ctypes

    class _NoLibrary:
        def __getattr__(self, name):
            return self

    load = ctypes.CDLL
    ctypes.CDLL = lambda *args, **kwargs: _NoLibrary()
    try:
        from unitree_sdk2py.utils.crc import CRC

        crc = CRC()
    finally:
        ctypes.CDLL = load
    crc.platform = "pure-python"  # anything but Linux selects _crc_py
    return crc


SDK_CRC = unitree_crc()
SDK_CHECK_EVERY = 25

MOTORS = 27
# The project's default pose (assets/h12.toml), motor order.
DEFAULT_POSE = [0.0, -0.16, 0.0, 0.36, -0.2, 0.0] * 2 + [0.0] + [0.4, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0] * 2

LOW_CMD_LAYOUT = "<2B2x" + "B3x5fI" * 35 + "5I"
LOW_STATE_LAYOUT = "<2I2B2xI" + "13fh2x" + "B3x4f2hf7I" * 35 + "40B5I"


def _crc32_table() -> list:
    """Unitree's CRC-32 (polynomial 0x04C11DB7, MSB first, no reflection) a byte at a time."""
    table = []
    for byte in range(256):
        crc = byte << 24
        for _ in range(8):
            crc = ((crc << 1) ^ 0x04C11DB7 if crc & 0x80000000 else crc << 1) & 0xFFFFFFFF
        table.append(crc)
    return table


CRC32_TABLE = _crc32_table()


def crc32_words(image: bytes) -> int:
    """Unitree's CRC over the struct image's 32-bit little-endian words, all but the last (the crc
    field), each fed most significant bit first. A table a byte at a time, not a loop a bit at a
    time: the bitwise loop takes ~2 ms a message in Python, too slow for 500 states a second (the
    peer then falls behind and reads ever older states)."""
    words = len(image) // 4 - 1
    big_endian = struct.pack(f">{words}I", *struct.unpack_from(f"<{words}I", image))
    crc = 0xFFFFFFFF
    for byte in big_endian:
        crc = ((crc << 8) & 0xFFFFFFFF) ^ CRC32_TABLE[(crc >> 24) ^ byte]
    return crc


def low_cmd_crc(m) -> int:
    values = [m.mode_pr, m.mode_machine]
    for c in m.motor_cmd:
        values += [c.mode, c.q, c.dq, c.tau, c.kp, c.kd, c.reserve]
    values += list(m.reserve) + [m.crc]
    return crc32_words(struct.pack(LOW_CMD_LAYOUT, *values))


def low_state_crc(m) -> int:
    values = list(m.version) + [m.mode_pr, m.mode_machine, m.tick]
    i = m.imu_state
    values += list(i.quaternion) + list(i.gyroscope) + list(i.accelerometer) + list(i.rpy) + [i.temperature]
    for s in m.motor_state:
        values += [s.mode, s.q, s.dq, s.ddq, s.tau_est] + list(s.temperature) + [s.vol] + list(s.sensor)
        values += [s.motorstate] + list(s.reserve)
    values += list(m.wireless_remote) + list(m.reserve) + [m.crc]
    return crc32_words(struct.pack(LOW_STATE_LAYOUT, *values))


def drive(duration: float) -> dict:
    """Hold a pose (the legs hanging straight with the knees bent 0.3 rad, the elbows 0.3 rad
    past the default) in the fixed-pelvis virtual robot; report the tracking."""
    latest = {}
    counts = {"states": 0, "bad_crc": 0, "sdk_crc_checked": 0, "sdk_crc_bad": 0}
    # Tick advance from one received state to the next: 2 ms unless the peer dropped a state.
    tick_steps_ms = []

    def on_state(m):
        counts["states"] += 1
        if counts["states"] % SDK_CHECK_EVERY == 0:
            counts["sdk_crc_checked"] += 1
            counts["sdk_crc_bad"] += SDK_CRC.Crc(m) != m.crc
        if low_state_crc(m) != m.crc:
            counts["bad_crc"] += 1
            return
        if "m" in latest:
            tick_steps_ms.append(m.tick - latest["m"].tick)
        latest["received_at"] = time.time()
        latest["m"] = m

    sub = ChannelSubscriber("rt/lowstate", LowState_)
    sub.Init(on_state, 10)
    pub = ChannelPublisher("rt/lowcmd", LowCmd_)
    pub.Init()
    target = [0.0] * 12 + DEFAULT_POSE[12:]
    for j in (3, 9):  # knees
        target[j] = 0.3
    for j in (16, 23):  # elbows
        target[j] += 0.3
    waiting_since = time.time()
    while "m" not in latest and time.time() - waiting_since < 10:
        time.sleep(0.01)
    if "m" not in latest:
        return {"error": "no rt/lowstate from the virtual H1_2"}
    # The drive window starts at the first state, not at start-up: discovery takes seconds on a
    # loaded machine, and the robot's clock is compared with this side's over that window.
    start = time.time()
    discovery_s = start - waiting_since
    first_tick, first_received_at = latest["m"].tick, latest["received_at"]
    cmd = unitree_hg_msg_dds__LowCmd_()
    errors = []
    while time.time() - start < duration:
        state = latest["m"]
        cmd.mode_machine = state.mode_machine
        for j in range(MOTORS):
            c = cmd.motor_cmd[j]
            c.mode, c.q, c.dq, c.tau = 1, target[j], 0.0, 0.0
            c.kp, c.kd = (500.0, 10.0) if j < 13 else (200.0, 4.0)
        cmd.crc = low_cmd_crc(cmd)
        pub.Write(cmd)
        if time.time() - start > duration - 1.0:
            errors.append([abs(state.motor_state[j].q - target[j]) for j in range(MOTORS)])
        time.sleep(0.002)
    last, last_received_at = latest["m"], latest["received_at"]
    return {
        "discovery_s": round(discovery_s, 3),
        "watched_s": round(last_received_at - first_received_at, 3),
        "states": counts["states"],
        "bad_crc": counts["bad_crc"],
        "sdk_crc_checked": counts["sdk_crc_checked"],
        "sdk_crc_bad": counts["sdk_crc_bad"],
        "ticks": last.tick - first_tick,
        "tick_step_median_ms": sorted(tick_steps_ms)[len(tick_steps_ms) // 2] if tick_steps_ms else None,
        "mode_machine": last.mode_machine,
        "max_joint_error_rad": max(max(e) for e in errors),
        "joint_errors_rad": [round(max(e[j] for e in errors), 4) for j in range(MOTORS)],
        "quaternion_norm": sum(v * v for v in last.imu_state.quaternion) ** 0.5,
    }


def robot(duration: float, silence_at: float, silence_s: float) -> dict:
    """Publish a standing robot's state at 500 Hz (motors at the default pose, level IMU), fall
    silent for `silence_s` at `silence_at`, and record what comes back."""
    received = []
    lock = threading.Lock()

    def on_cmd(m):
        with lock:
            received.append((time.time(), m))

    sub = ChannelSubscriber("rt/lowcmd", LowCmd_)
    sub.Init(on_cmd, 10)
    pub = ChannelPublisher("rt/lowstate", LowState_)
    pub.Init()
    state = unitree_hg_msg_dds__LowState_()
    state.mode_machine = 6
    state.imu_state.quaternion = [1.0, 0.0, 0.0, 0.0]
    state.imu_state.accelerometer = [0.0, 0.0, 9.81]
    for j in range(MOTORS):
        state.motor_state[j].mode = 1
        state.motor_state[j].q = DEFAULT_POSE[j] + 0.1  # bent off the default: the soft move shows
    start = time.time()
    tick = 0
    last_state_before_silence = None
    resumed_at = None
    while time.time() - start < duration:
        t = time.time() - start
        if silence_at <= t < silence_at + silence_s:
            if last_state_before_silence is None:
                last_state_before_silence = time.time()
            time.sleep(0.002)
            continue
        if last_state_before_silence is not None and resumed_at is None:
            resumed_at = time.time()
        tick += 2
        state.tick = tick
        state.crc = low_state_crc(state)
        pub.Write(state)
        time.sleep(0.002)
    with lock:
        commands = list(received)
    bad = sum(1 for _, m in commands if low_cmd_crc(m) != m.crc)
    sdk_checked = commands[::SDK_CHECK_EVERY]
    sdk_bad = sum(1 for _, m in sdk_checked if SDK_CRC.Crc(m) != m.crc)
    kp_legs = [(t - start, sum(m.motor_cmd[j].kp for j in range(12)), m) for t, m in commands]
    first_stiff = next((t for t, kp, _ in kp_legs if kp > 0), None)
    zero_before = sum(1 for t, kp, _ in kp_legs if first_stiff is not None and t < first_stiff and kp == 0)
    # The first damping command after the silence began: kp 0 and kd 8 on every motor.
    damping_after = None
    if last_state_before_silence is not None:
        for t, m in commands:
            if t >= last_state_before_silence and all(
                m.motor_cmd[j].kp == 0 and abs(m.motor_cmd[j].kd - 8.0) < 1e-6 for j in range(MOTORS)
            ):
                damping_after = t - last_state_before_silence
                break
    # Where the soft move had brought the targets just before the silence.
    before = [m for t, _, m in kp_legs if t < silence_at - 0.05]
    target_error = (
        max(abs(before[-1].motor_cmd[j].q - DEFAULT_POSE[j]) for j in range(MOTORS)) if before else None
    )
    return {
        "commands": len(commands),
        "bad_crc": bad,
        "sdk_crc_checked": len(sdk_checked),
        "sdk_crc_bad": sdk_bad,
        "mode_machine_echoed": all(m.mode_machine == 6 for _, m in commands),
        "enabled_slots": sum(1 for c in commands[-1][1].motor_cmd if c.mode == 1) if commands else 0,
        "zero_torque_commands": zero_before,
        "first_stiff_s": first_stiff,
        "hold_target_error_rad": target_error,
        "damping_after_silence_s": damping_after,
        "damping_at_end": bool(commands)
        and all(commands[-1][1].motor_cmd[j].kp == 0 for j in range(MOTORS)),
    }


def main() -> None:
    mode, duration = sys.argv[1], float(sys.argv[2])
    ChannelFactoryInitialize(1, "lo")
    if mode == "drive":
        out = drive(duration)
    elif mode == "robot":
        out = robot(duration, silence_at=float(sys.argv[3]), silence_s=float(sys.argv[4]))
    else:
        raise SystemExit(f"unknown mode {mode}")
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
