"""Checks an exported actor: onnx.checker accepts it, and ONNX Runtime's
outputs equal the trainer's (given in a JSON file) within 1e-5."""
import json
import sys

import numpy as np
import onnx
import onnxruntime as ort

model_path, data_path = sys.argv[1], sys.argv[2]
onnx.checker.check_model(onnx.load(model_path), full_check=True)
data = json.load(open(data_path))
b = data["batch"]
feeds = {
    "vector": np.array(data["vector"], dtype=np.float32).reshape(b, 10),
    "grids": np.array(data["grids"], dtype=np.float32).reshape(b, 3 * 57 * 57),
    "hidden": np.array(data["hidden"], dtype=np.float32).reshape(b, 128),
}
opts = ort.SessionOptions()
opts.intra_op_num_threads = 1
sess = ort.InferenceSession(model_path, opts, providers=["CPUExecutionProvider"])
mean, std, hidden_out = sess.run(["mean", "std", "hidden_out"], feeds)
worst = 0.0
for name, got in [("mean", mean), ("std", std), ("hidden_out", hidden_out)]:
    want = np.array(data[name], dtype=np.float32).reshape(got.shape)
    diff = float(np.max(np.abs(got - want)))
    worst = max(worst, diff)
    print(f"{name}: max |onnxruntime - trainer| = {diff:.3g}")
sys.exit(0 if worst <= 1e-5 else 1)
