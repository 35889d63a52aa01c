"""One-off conversion of MediaPipe's person segmentation models (.tflite) to the ONNX files shipped in
torchsil/runtime/models/ (run once by a maintainer; nothing here runs at install or run time).

    python -m venv /tmp/convert-venv
    /tmp/convert-venv/bin/pip install tf2onnx==1.17.0 tensorflow-cpu==2.22.0 onnx
    pip download --no-deps mediapipe==0.10.14 -d /tmp/mp && cd /tmp/mp && unzip -oq mediapipe-0.10.14-*.whl
    /tmp/convert-venv/bin/python export/convert_mediapipe.py --wheel-root /tmp/mp --out torchsil/runtime/models

Models (Apache-2.0, from the mediapipe 0.10.14 wheel):

* ``mediapipe/modules/selfie_segmentation/selfie_segmentation_landscape.tflite`` → ``selfie_landscape.onnx``
  (input ``[1, 144, 256, 3]`` RGB in [0, 1], output ``[1, 144, 256, 1]`` person probability). Its last layer is
  MediaPipe's custom op ``Convolution2DTransposeBias``, which tf2onnx leaves unconverted; it is replaced here by
  an ONNX ``ConvTranspose`` (kernel 2, stride 2, SAME padding = exact 2x upsampling, weights OHWI → IOHW) plus the
  layout transposes around it.
* ``mediapipe/modules/pose_landmark/pose_landmark_full.tflite`` → ``pose_landmark_full.onnx`` (input
  ``[1, 256, 256, 3]`` RGB in [0, 1] of a person-centred square crop; outputs ``Identity_1`` ``[1, 1]`` presence
  score and ``Identity_2`` ``[1, 256, 256, 1]`` segmentation logits; the landmark outputs are kept but unused).

Weights are stored as float16 with a ``Cast`` to float32 in front of each (the .tflite files store float16
weights too, behind ``DEQUANTIZE``): the file halves, ONNX Runtime folds the casts at load and computes in
float32. The float32 graph and the stored one are compared on a random input before saving.
"""
from __future__ import annotations

import argparse
import hashlib
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import onnx
from onnx import helper, numpy_helper

MODELS = {
    "selfie_landscape": "mediapipe/modules/selfie_segmentation/selfie_segmentation_landscape.tflite",
    "pose_landmark_full": "mediapipe/modules/pose_landmark/pose_landmark_full.tflite",
}
OPSET = 17


def replace_transpose_conv_bias(model: onnx.ModelProto) -> None:
    """MediaPipe's ``Convolution2DTransposeBias`` (NHWC, weights [O, kh, kw, I], bias [O]) → ``ConvTranspose``."""
    g = model.graph
    inits = {i.name: i for i in g.initializer}
    hits = [k for k, n in enumerate(g.node) if n.op_type == "TFL_Convolution2DTransposeBias"]
    for k in reversed(hits):
        node = g.node[k]
        feed = next(n for n in g.node if node.input[0] in n.output)
        assert feed.op_type == "Transpose" and list(feed.attribute[0].ints) == [0, 2, 3, 1], feed
        w = numpy_helper.to_array(inits[node.input[1]])  # [O, kh, kw, I]
        b = numpy_helper.to_array(inits[node.input[2]])  # [O]
        assert w.shape[1:3] == (2, 2), w.shape  # kernel 2, stride 2, SAME: exact 2x, no padding to emulate
        wn, bn = f"{node.name}_W", f"{node.name}_B"
        g.initializer.extend([numpy_helper.from_array(np.ascontiguousarray(w.transpose(3, 0, 1, 2)), wn),
                              numpy_helper.from_array(b.astype(np.float32), bn)])
        ct = helper.make_node("ConvTranspose", [feed.input[0], wn, bn], [f"{node.name}_nchw"],
                              name=f"{node.name}_convtranspose", kernel_shape=[2, 2], strides=[2, 2])
        back = helper.make_node("Transpose", [f"{node.name}_nchw"], [node.output[0]], name=f"{node.name}_nhwc",
                                perm=[0, 2, 3, 1])
        g.node.remove(node)
        g.node.insert(k, back)
        g.node.insert(k, ct)
        if not any(feed.output[0] in n.input for n in g.node):
            g.node.remove(feed)
        for name in node.input[1:]:
            if not any(name in n.input for n in g.node):
                g.initializer.remove(inits[name])


def store_float16(model: onnx.ModelProto, min_size: int = 16) -> None:
    """Float32 initializers of at least ``min_size`` elements → float16 initializer + Cast(to=float)."""
    g = model.graph
    casts = []
    for init in list(g.initializer):
        if init.data_type != onnx.TensorProto.FLOAT or int(np.prod(init.dims)) < min_size:
            continue
        arr = numpy_helper.to_array(init)
        g.initializer.remove(init)
        g.initializer.append(numpy_helper.from_array(arr.astype(np.float16), init.name + "_f16"))
        casts.append(helper.make_node("Cast", [init.name + "_f16"], [init.name], name=init.name + "_cast",
                                      to=onnx.TensorProto.FLOAT))
    for c in reversed(casts):
        g.node.insert(0, c)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--wheel-root", type=Path, required=True, help="folder where the mediapipe wheel is unzipped")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    import onnxruntime as ort

    args.out.mkdir(parents=True, exist_ok=True)
    for name, rel in MODELS.items():
        src = args.wheel_root / rel
        with tempfile.TemporaryDirectory() as tmp:
            raw = Path(tmp) / f"{name}.onnx"
            subprocess.run([sys.executable, "-m", "tf2onnx.convert", "--tflite", str(src), "--output", str(raw),
                            "--opset", str(OPSET)], check=True)
            model = onnx.load(raw)
        replace_transpose_conv_bias(model)
        onnx.checker.check_model(model)
        ref = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
        store_float16(model)
        sha = hashlib.sha256(src.read_bytes()).hexdigest()
        for k, v in {"source": f"mediapipe 0.10.14 wheel: {rel}", "source_sha256": sha, "license": "Apache-2.0",
                     "converted_with": "tf2onnx 1.17.0 (--tflite) + export/convert_mediapipe.py"}.items():
            helper.set_model_props(model, {**{p.key: p.value for p in model.metadata_props}, k: v})
        onnx.checker.check_model(model)
        new = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
        inp = ref.get_inputs()[0]
        x = np.random.default_rng(0).uniform(0, 1, [int(d) for d in inp.shape]).astype(np.float32)
        for a, b, o in zip(ref.run(None, {inp.name: x}), new.run(None, {inp.name: x}), ref.get_outputs()):
            print(f"{name}:{o.name} {list(a.shape)} float16 storage max |diff| {np.abs(a - b).max():.3g} "
                  f"(range {a.min():.3g}..{a.max():.3g})")
        onnx.save(model, args.out / f"{name}.onnx")
        print(f"saved {args.out / f'{name}.onnx'} ({(args.out / f'{name}.onnx').stat().st_size / 1e6:.2f} MB), "
              f"source sha256 {sha}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
