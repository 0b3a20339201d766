"""Average the weights of several bundles of one training run into a new bundle (an offline
experiment beside `[distill] weight_average_decay`, the trainer's own moving average).

    python3 -m venv /tmp/onnxenv && /tmp/onnxenv/bin/pip install onnx numpy
    /tmp/onnxenv/bin/python results/average_bundles.py OUT BUNDLE...

Every floating-point initializer of actor.onnx and encoder.onnx becomes the mean of the bundles';
the graphs and the manifest are the last bundle's (bundles of one run share both)."""

import os
import shutil
import sys

import numpy as np
import onnx
from onnx import numpy_helper


def main() -> None:
    out, bundles = sys.argv[1], sys.argv[2:]
    if len(bundles) < 2:
        raise SystemExit("usage: average_bundles.py OUT BUNDLE BUNDLE...")
    os.makedirs(out, exist_ok=True)
    shutil.copy(os.path.join(bundles[-1], "manifest.json"), out)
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
