#!/usr/bin/env python3
"""Runs ONNX files with onnxruntime (PyPI), the independent runtime the tract tests compare with.

    python3 tests/reference/onnxruntime_run.py CASES.json
    python3 tests/reference/onnxruntime_run.py bench SECONDS MODEL INPUT_NAME SIZE [MODEL INPUT_NAME SIZE ...]

The second form prints the median microseconds per single-row run of each model (one thread,
as a control loop would run it). CASES.json: [{"model": path, "input_name": name, "inputs": [[...], ...]}, ...]. Prints JSON:
per case, per input row, a dict of output name -> values.
"""
import json
import sys

import numpy as np
import onnxruntime as ort


def bench(seconds, specs):
    import time
    out = {"onnxruntime_version": ort.__version__}
    for model, input_name, size in specs:
        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
        x = {input_name: np.random.default_rng(0).uniform(-1, 1, (1, int(size))).astype(np.float32)}
        for _ in range(100):
            session.run(None, x)
        samples = []
        deadline = time.perf_counter() + seconds
        while time.perf_counter() < deadline:
            start = time.perf_counter()
            for _ in range(50):
                session.run(None, x)
            samples.append((time.perf_counter() - start) / 50 * 1e6)
        out[model] = float(np.median(samples))
    print(json.dumps(out))


def main():
    if sys.argv[1] == "bench":
        args = sys.argv[3:]
        return bench(float(sys.argv[2]), [args[i:i + 3] for i in range(0, len(args), 3)])
    cases = json.load(open(sys.argv[1]))
    out = []
    for case in cases:
        session = ort.InferenceSession(case["model"], providers=["CPUExecutionProvider"])
        names = [o.name for o in session.get_outputs()]
        rows = []
        for x in case["inputs"]:
            result = session.run(names, {case["input_name"]: np.asarray([x], dtype=np.float32)})
            rows.append({n: r[0].astype(float).tolist() for n, r in zip(names, result)})
        out.append(rows)
    print(json.dumps({"onnxruntime_version": ort.__version__, "cases": out}))


if __name__ == "__main__":
    main()
