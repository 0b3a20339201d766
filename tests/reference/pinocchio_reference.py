#!/usr/bin/env python3
"""Reference values from Pinocchio (PyPI `pin`) for the project's dynamics tests.

For random configurations of a URDF with a free-flyer base (random position and orientation,
joints uniform within their limits, random velocities and accelerations) it writes, as JSON:
the world placement of every link frame, the 6 x nv LOCAL_WORLD_ALIGNED Jacobians of both hand
points and of the torso, the generalized gravity, RNEA, the joint-space mass matrix (CRBA) and the
centre of mass.

The hand points are the centres of mass of the wrist_yaw links, read from Pinocchio's own model
(the project defines them so), so nothing here depends on the project's code.

    python3 tests/reference/pinocchio_reference.py URDF --count 200 --seed 1 --out ref.json
"""
import argparse
import json
import sys

import numpy as np
import pinocchio as pin


def symmetric(m):
    upper = np.triu(m)
    return upper + np.triu(upper, 1).T


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("urdf")
    parser.add_argument("--count", type=int, default=200)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()

    model = pin.buildModelFromUrdf(args.urdf, pin.JointModelFreeFlyer())
    for side in ("left", "right"):
        joint = model.getJointId(f"{side}_wrist_yaw_joint")
        body_frame = model.getFrameId(f"{side}_wrist_yaw_link")
        placement = pin.SE3(np.eye(3), model.inertias[joint].lever.copy())
        model.addFrame(pin.Frame(f"{side}_hand_point", joint, body_frame, placement, pin.FrameType.OP_FRAME))
    data = model.createData()
    rng = np.random.default_rng(args.seed)

    link_frames = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    jacobian_frames = ["left_hand_point", "right_hand_point", "torso_link"]
    lower = model.lowerPositionLimit[7:]
    upper = model.upperPositionLimit[7:]

    samples = []
    for _ in range(args.count):
        quaternion = rng.normal(size=4)
        quaternion /= np.linalg.norm(quaternion)  # uniform over SO(3)
        q = np.concatenate([rng.uniform(-1.0, 1.0, 3), quaternion[[1, 2, 3, 0]], rng.uniform(lower, upper)])
        v = rng.uniform(-1.0, 1.0, model.nv)
        a = rng.uniform(-2.0, 2.0, model.nv)

        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        pin.computeJointJacobians(model, data, q)
        placements = {}
        for name in link_frames:
            m = data.oMf[model.getFrameId(name)]
            placements[name] = {"translation": m.translation.tolist(), "rotation": m.rotation.tolist()}
        jacobians = {
            name: pin.getFrameJacobian(model, data, model.getFrameId(name), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED).tolist()
            for name in jacobian_frames
        }
        hand_points = {
            name: data.oMf[model.getFrameId(name)].translation.tolist() for name in jacobian_frames[:2]
        }
        samples.append({
            "base_position": q[:3].tolist(),
            "base_quaternion_wxyz": [q[6], q[3], q[4], q[5]],
            "q": q[7:].tolist(),
            "v": v.tolist(),
            "a": a.tolist(),
            "placements": placements,
            "hand_points": hand_points,
            "jacobians": jacobians,
            "gravity": pin.computeGeneralizedGravity(model, data, q).tolist(),
            "rnea": pin.rnea(model, data, q, v, a).tolist(),
            # crba fills the upper triangle only.
            "mass_matrix": symmetric(pin.crba(model, data, q)).tolist(),
            "com": pin.centerOfMass(model, data, q).tolist(),
            "mass": float(pin.computeTotalMass(model)),
        })

    out = {
        "pinocchio_version": pin.__version__,
        "gravity": model.gravity.linear.tolist(),
        "joint_names": list(model.names[2:]),
        "samples": samples,
    }
    with open(args.out, "w") as f:
        json.dump(out, f)
    print(f"wrote {len(samples)} samples to {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
