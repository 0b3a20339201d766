#!/usr/bin/env python3
"""MuJoCo reference runs on Unitree's MJCF (h1_2_handless.xml) for the simulator's validation.

The MJCF is loaded unchanged, then configured like the project's simulator: dt 5 ms, armature
0.01 on every joint, joint PD tau = kp (q* - q) - kd dq at the paper's training gains computed
in Python every step and clipped at the joints' effort limits (the MJCF's actuatorfrcrange), the
default pose, the pelvis lowered until the soles rest flat on the floor, released from rest.

    python3 tests/reference/mujoco_reference.py MJCF fall          # time to fall, direction
    python3 tests/reference/mujoco_reference.py MJCF bench [S]     # real-time factor, first second
    python3 tests/reference/mujoco_reference.py MJCF native [S]    # the same in MuJoCo's own loop

`native` is MuJoCo at its own speed: the PD becomes position-servo actuators (gain kp, bias
-kp q - kd dq, force clipped at the effort limit), so `mujoco.rollout` steps it in C with no
Python per step, on 1 and 2 threads.

Prints one JSON object.
"""
import json
import sys
import time

import mujoco
import numpy as np

# SPEC 2: default pose and training gains, motor order.
DEFAULT = {"hip_pitch": -0.16, "knee": 0.36, "ankle_pitch": -0.2, "shoulder_pitch": 0.4, "elbow": 0.3}
GAINS = {
    "hip_yaw": (200, 5), "hip_pitch": (200, 5), "hip_roll": (200, 5), "knee": (300, 7.5),
    "ankle_pitch": (60, 1), "ankle_roll": (40, 0.3), "torso": (600, 15), "shoulder_pitch": (80, 2),
    "shoulder_roll": (80, 2), "shoulder_yaw": (40, 1), "elbow": (40, 1), "wrist_roll": (60, 0.5),
    "wrist_pitch": (60, 0.5), "wrist_yaw": (60, 0.5),
}
FALL_HEIGHT_M = 0.6


def short(name):
    n = name.replace("_joint", "")
    for side in ("left_", "right_"):
        n = n.removeprefix(side)
    return n


def load_spec(path):
    """Unitree's MJCF at the project's dt (5 ms) and armature (0.01 on every hinge)."""
    spec = mujoco.MjSpec.from_file(path)
    spec.option.timestep = 0.005
    for j in spec.joints:
        if j.type == mujoco.mjtJoint.mjJNT_HINGE:
            j.armature = 0.01
    return spec


def setup(path):
    model = load_spec(path).compile()
    data = mujoco.MjData(model)
    joints = [model.joint(i) for i in range(model.njnt) if model.jnt_type[i] == mujoco.mjtJoint.mjJNT_HINGE]
    qadr = np.array([j.qposadr[0] for j in joints])
    dadr = np.array([j.dofadr[0] for j in joints])
    names = [j.name for j in joints]
    q0 = np.array([DEFAULT.get(short(n), 0.0) for n in names])
    kp = np.array([GAINS[short(n)][0] for n in names], dtype=float)
    kd = np.array([GAINS[short(n)][1] for n in names], dtype=float)
    # Actuators are plain motors on the joints in the same order; their force range is the limit.
    limit = np.array([model.jnt_actfrcrange[model.joint(n).id][1] for n in names])
    return model, data, qadr, dadr, q0, kp, kd, limit


def release(model, data, qadr, q0):
    mujoco.mj_resetData(model, data)
    data.qpos[qadr] = q0
    has_mesh_feet = any(
        "ankle_roll" in model.body(model.geom_bodyid[g]).name and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
        for g in range(model.ngeom))
    if not has_mesh_feet:
        # The project's MJCF (server/src/sim/mjcf.rs) already stands the default pose on its soles.
        mujoco.mj_forward(model, data)
        return
    data.qpos[2] = 1.2
    mujoco.mj_forward(model, data)
    # Lower the pelvis until the lowest foot vertex touches z = 0 (soles flat: the legs are symmetric).
    lowest = np.inf
    for g in range(model.ngeom):
        body = model.body(model.geom_bodyid[g]).name
        if "ankle_roll" in body and model.geom_contype[g] and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            mesh = model.geom_dataid[g]
            start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
            verts = model.mesh_vert[start:start + count]
            world = data.geom_xpos[g] + verts @ data.geom_xmat[g].reshape(3, 3).T
            lowest = min(lowest, world[:, 2].min())
    data.qpos[2] -= lowest
    mujoco.mj_forward(model, data)


def step(model, data, qadr, dadr, q0, kp, kd, limit):
    q = data.qpos[qadr]
    dq = data.qvel[dadr]
    data.ctrl[:] = np.clip(kp * (q0 - q) - kd * dq, -limit, limit)
    mujoco.mj_step(model, data)


def fall(path):
    model, data, qadr, dadr, q0, kp, kd, limit = setup(path)
    release(model, data, qadr, q0)
    start = data.qpos[:3].copy()
    t_fall = None
    while data.time < 5.0:
        step(model, data, qadr, dadr, q0, kp, kd, limit)
        if t_fall is None and data.qpos[2] < FALL_HEIGHT_M:
            t_fall = data.time
            at_fall = data.qpos[:3].copy()
    return {
        "mujoco_version": mujoco.__version__,
        "initial_pelvis_z_m": float(start[2]),
        "time_to_fall_s": t_fall,
        "displacement_at_fall_m": (at_fall - start).tolist() if t_fall else None,
    }


def bench(path, seconds):
    model, data, qadr, dadr, q0, kp, kd, limit = setup(path)
    release(model, data, qadr, q0)
    snapshot = (data.qpos.copy(), data.qvel.copy())
    steps = 0
    start = time.perf_counter()
    while time.perf_counter() - start < seconds:
        data.qpos[:], data.qvel[:] = snapshot
        data.time = 0.0
        for _ in range(200):  # the first second after release
            step(model, data, qadr, dadr, q0, kp, kd, limit)
        steps += 200
    wall = time.perf_counter() - start
    # Without the Python PD loop: MuJoCo's own stepping cost, with ctrl held.
    data.qpos[:], data.qvel[:] = snapshot
    raw_start = time.perf_counter()
    for _ in range(steps // 4):
        mujoco.mj_step(model, data)
    raw_wall = time.perf_counter() - raw_start
    return {
        "mujoco_version": mujoco.__version__,
        "steps": steps,
        "us_per_step": wall / steps * 1e6,
        "real_time_factor": steps * 0.005 / wall,
        "us_per_step_without_python_pd": raw_wall / (steps // 4) * 1e6,
    }


def servo_model(path):
    """Unitree's MJCF with the training PD as MuJoCo position servos (ctrl = the default pose)."""
    spec = load_spec(path)
    if not spec.actuators:
        # The project's own MJCF (server/src/sim/mjcf.rs) has no actuators: one motor per hinge,
        # its force range the joint's `actuatorfrcrange` (the effort limit).
        for j in spec.joints:
            if j.type == mujoco.mjtJoint.mjJNT_HINGE:
                spec.add_actuator(target=j.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
    model = spec.compile()
    for a in spec.actuators:
        joint = model.joint(a.target)
        kp, kd = GAINS[short(joint.name)]
        limit = model.jnt_actfrcrange[joint.id][1]
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.gainprm[0] = kp
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.biasprm[0:3] = [0.0, -kp, -kd]
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        a.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.forcerange = [-limit, limit]
    return spec.compile()


def native(path, seconds):
    from mujoco import rollout
    model = servo_model(path)
    data = mujoco.MjData(model)
    _, _, qadr, _, q0, _, _, _ = setup(path)
    release(model, data, qadr, q0)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    initial = np.empty(mujoco.mj_stateSize(model, spec))
    mujoco.mj_getState(model, data, initial, spec)
    # The servo targets: each actuator's joint at its default angle.
    ctrl = np.array([q0[list(qadr).index(model.jnt_qposadr[model.actuator_trnid[i, 0]])] for i in range(model.nu)])
    out = {"mujoco_version": mujoco.__version__}
    for threads in (1, 2):
        datas = [mujoco.MjData(model) for _ in range(threads)]
        nbatch = 10 * threads
        control = np.tile(ctrl, (nbatch, 200, 1))
        states = np.tile(initial, (nbatch, 1))
        steps, start = 0, time.perf_counter()
        while time.perf_counter() - start < seconds / 2:
            rollout.rollout(model, datas, states, control, nstep=200)
            steps += nbatch * 200
        wall = time.perf_counter() - start
        out[f"threads_{threads}"] = {"steps_per_s": steps / wall, "us_per_step": wall / steps * 1e6 * threads}
    # The same first second still stands (the servo PD is the Python PD's equal).
    state, _ = rollout.rollout(model, [mujoco.MjData(model)], initial[None, :], np.tile(ctrl, (1, 200, 1)), nstep=200)
    out["pelvis_z_after_1_s_m"] = float(state[0, -1, 1 + 2])
    return out


def main():
    path, mode = sys.argv[1], sys.argv[2]
    if mode == "fall":
        out = fall(path)
    elif mode == "bench":
        out = bench(path, float(sys.argv[3]) if len(sys.argv) > 3 else 2.0)
    elif mode == "native":
        out = native(path, float(sys.argv[3]) if len(sys.argv) > 3 else 2.0)
    else:
        raise SystemExit(f"unknown mode {mode}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
