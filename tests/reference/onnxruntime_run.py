#!/usr/bin/env python3
"""Runs ONNX files with onnxruntime (PyPI), the independent runtime the tract tests compare with.

    python3 tests/reference/onnxruntime_run.py CASES.json

CASES.json: [{"model": path, "input_name": name, "inputs": [[...], ...]}, ...]. Prints JSON:
per case, per input row, a dict of output name -> values.
"""
import json
import sys

import numpy as np
import onnxruntime as ort


def main():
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
