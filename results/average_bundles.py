"""Average the weights of several bundles that share one architecture into a new bundle: the
checkpoints of one run, or runs continued from one source with different seeds (their weights
start from one point, so their mean is a policy, where the mean of unrelated runs is not).

    python3 -m venv /tmp/onnxenv && /tmp/onnxenv/bin/pip install onnx numpy
    /tmp/onnxenv/bin/python results/average_bundles.py OUT BUNDLE...

Every floating-point initializer of actor.onnx and encoder.onnx becomes the mean of the bundles';
the graphs and the manifest are the last bundle's, except the manifest's `notes`, which name every
input with its own notes (its iterations and env-steps), so the bundle says what it is."""

import json
import os
import sys

import numpy as np
import onnx
from onnx import numpy_helper


def main() -> None:
    out, bundles = sys.argv[1], sys.argv[2:]
    if len(bundles) < 2:
        raise SystemExit("usage: average_bundles.py OUT BUNDLE BUNDLE...")
    os.makedirs(out, exist_ok=True)
    with open(os.path.join(bundles[-1], "manifest.json")) as f:
        manifest = json.load(f)
    inputs = []
    for b in bundles:
        with open(os.path.join(b, "manifest.json")) as f:
            inputs.append({"bundle": os.path.normpath(b), **json.load(f).get("notes", {})})
    manifest["notes"] = {"weights": f"the mean of {len(bundles)} bundles' weights", "averaged_from": inputs}
    with open(os.path.join(out, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=2)
        f.write("\n")
    for net in ("actor.onnx", "encoder.onnx"):
        paths = [os.path.join(b, net) for b in bundles]
        if not all(os.path.exists(p) for p in paths):
            continue  # Base and Base+Curr bundles have no encoder
        models = [onnx.load(p) for p in paths]
        averaged = models[-1]
        for i, initializer in enumerate(averaged.graph.initializer):
            names = {m.graph.initializer[i].name for m in models}
            if names != {initializer.name}:
                raise SystemExit(f"{net}: the bundles' graphs differ at initializer {i} ({names})")
            arrays = [numpy_helper.to_array(m.graph.initializer[i]) for m in models]
            if arrays[0].dtype.kind == "f":
                mean = np.mean(arrays, axis=0).astype(arrays[0].dtype)
                initializer.CopyFrom(numpy_helper.from_array(mean, initializer.name))
        onnx.save(averaged, os.path.join(out, net))
    print(f"averaged {len(bundles)} bundles into {out}")


if __name__ == "__main__":
    main()
