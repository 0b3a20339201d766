#!/usr/bin/env python3
"""Times Pinocchio on the same per-tick work as `fame bench dynamics`, for a side-by-side ratio.

Prints one JSON object: median nanoseconds per call of each benchmark, timed like the Rust
harness (batches of calls, median over batches). Python's call overhead is included, as it is
for anyone who calls Pinocchio from Python (the paper's deployment does).

    python3 tests/reference/pinocchio_bench.py assets/h12.urdf
"""
import json
import sys
import time

import numpy as np
import pinocchio as pin


def measure(f, budget_s=1.0):
    batch = 1
    while True:
        start = time.perf_counter()
        for _ in range(batch):
            f()
        if time.perf_counter() - start >= 1e-3:
            break
        batch *= 2
    samples = []
    deadline = time.perf_counter() + budget_s
    while len(samples) < 20 or time.perf_counter() < deadline:
        start = time.perf_counter()
        for _ in range(batch):
            f()
        samples.append((time.perf_counter() - start) / batch * 1e9)
    return float(np.median(samples))


def main():
    urdf = sys.argv[1]
    budget = float(sys.argv[2]) if len(sys.argv) > 2 else 1.0
    model = pin.buildModelFromUrdf(urdf, pin.JointModelFreeFlyer())
    data = model.createData()
    q = pin.neutral(model)
    q[2] = 1.0
    # C1 upper body on the default legs (as the Rust benchmark).
    default = {1: -0.16, 3: 0.36, 4: -0.2, 7: -0.16, 9: 0.36, 10: -0.2}
    c1 = [0, -0.9, 0, 0, 0.5, 0, 0, 0, -0.9, 0, 0, 0.5, 0, 0, 0]
    for i, v in default.items():
        q[7 + i] = v
    for k, v in enumerate(c1):
        q[7 + 12 + k] = v
    frames = [model.getFrameId(n) for n in ("left_hand_point", "right_hand_point", "torso_link")]
    v = np.array([0.3 * np.cos(0.7 * i) for i in range(model.nv)])
    a = np.array([0.5 * np.sin(1.3 * i) for i in range(model.nv)])

    def tick():
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        for f in frames:
            pin.getFrameJacobian(model, data, f, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        pin.computeGeneralizedGravity(model, data, q)

    hands = [model.getFrameId(n) for n in ("left_hand_point", "right_hand_point")]
    # The arm joints' velocity indices (torso joint 12 is the chain's root side, excluded).
    arms = [list(range(6 + 13, 6 + 20)), list(range(6 + 20, 6 + 27))]
    tau = np.array([0.5 * np.sin(i) for i in range(model.nv)])

    def quasi_static():
        # The paper's estimator with Pinocchio: hand Jacobians and gravity torques, then the
        # pseudo-inverse of J^T on each arm's seven joints.
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        g = pin.computeGeneralizedGravity(model, data, q)
        for frame, cols in zip(hands, arms):
            jac = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3, cols]
            np.linalg.pinv(jac.T) @ (g[cols] - tau[cols])

    def dynamic():
        # The dynamic estimator with Pinocchio: the whole tree's RNEA (the arm rows of the
        # floating-base equations of motion), hand Jacobians, the same pseudo-inverse.
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        id_torques = pin.rnea(model, data, q, v, a)
        for frame, cols in zip(hands, arms):
            jac = pin.getFrameJacobian(model, data, frame, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)[:3, cols]
            np.linalg.pinv(jac.T) @ (id_torques[cols] - tau[cols])

    out = {
        "pinocchio_version": pin.__version__,
        "estimator quasi_static: both hands": measure(quasi_static, budget),
        "estimator dynamic: both hands": measure(dynamic, budget),
        "whole tree: FK + 3 frame Jacobians + gravity": measure(tick, budget),
        "whole tree: RNEA": measure(lambda: pin.rnea(model, data, q, v, a), budget),
        "whole tree: mass matrix (CRBA)": measure(lambda: pin.crba(model, data, q), budget),
    }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
