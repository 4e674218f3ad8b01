#!/usr/bin/env python3
"""The fusion network's 2D U-Net topology on ONNX Runtime (CPU), for a side-by-side figure
with `cargo bench -p bench --bench ufo_network -- ufo/unet2d`.

Same topology as `ufo::nn::fusion::Unet2d` at inference: four levels of two 3x3 convolutions
(BatchNorm folded into them, so a conv with bias) and ReLU, a strided 3x3 convolution down
between levels, bilinear upsampling, concatenation with the skip, two 3x3 convolutions per
decoder level, and the 1x1 head to 10 classes. Random weights (timing does not depend on them).

    python3 -m pip install numpy onnx onnxruntime
    python3 bench/peers/unet2d_onnxruntime.py            # ci, lean and paper, 2 threads
    python3 bench/peers/unet2d_onnxruntime.py lean --threads 2 --runs 30

Prints the median forward time per preset and GFLOP/s counted as `Unet2d::flops` counts them
(2 x multiply-adds of every convolution).
"""
import argparse
import time

import numpy as np
import onnx
import onnxruntime as ort
from onnx import TensorProto, helper, numpy_helper

PRESETS = {
    # name: (channels per level, BEV side)
    "ci": ([16, 24, 32, 48], 128),
    "lean": ([24, 32, 64, 96], 256),
    "paper": ([64, 96, 128, 192], 512),
}
CLASSES = 10


def flops(ch, h, w):
    def conv(ci, co, level):
        return 2 * 9 * ci * co * (h >> level) * (w >> level)

    f = 2 * ch[0] * CLASSES * h * w
    for l in range(4):
        f += 2 * conv(ch[l], ch[l], l)
        if l > 0:
            f += conv(ch[l - 1], ch[l], l)
        if l < 3:
            f += conv(ch[l + 1] + ch[l], ch[l], l) + conv(ch[l], ch[l], l)
    return f


def build(ch, side, rng):
    nodes, inits = [], []
    counter = [0]

    def name(prefix):
        counter[0] += 1
        return f"{prefix}{counter[0]}"

    def conv(x, ci, co, k=3, stride=1, relu=True):
        w, b, y = name("w"), name("b"), name("y")
        std = np.sqrt(2.0 / (ci * k * k))
        inits.append(numpy_helper.from_array((rng.standard_normal((co, ci, k, k)) * std).astype(np.float32), w))
        inits.append(numpy_helper.from_array(np.zeros(co, np.float32), b))
        pad = k // 2
        nodes.append(helper.make_node("Conv", [x, w, b], [y], kernel_shape=[k, k], strides=[stride, stride],
                                      pads=[pad, pad, pad, pad]))
        if not relu:
            return y
        r = name("r")
        nodes.append(helper.make_node("Relu", [y], [r]))
        return r

    x = "bev"
    skips = []
    for l in range(4):
        if l > 0:
            x = conv(x, ch[l - 1], ch[l], stride=2)
        x = conv(conv(x, ch[l], ch[l]), ch[l], ch[l])
        skips.append(x)
    for l in (2, 1, 0):
        size = name("size")
        s = side >> l
        inits.append(numpy_helper.from_array(np.array([1, ch[l + 1], s, s], np.int64), size))
        up = name("up")
        nodes.append(helper.make_node("Resize", [x, "", "", size], [up], mode="linear",
                                      coordinate_transformation_mode="half_pixel"))
        cat = name("cat")
        nodes.append(helper.make_node("Concat", [up, skips[l]], [cat], axis=1))
        x = conv(conv(cat, ch[l + 1] + ch[l], ch[l]), ch[l], ch[l])
    logits = conv(x, ch[0], CLASSES, k=1, relu=False)
    graph = helper.make_graph(
        nodes, "unet2d",
        [helper.make_tensor_value_info("bev", TensorProto.FLOAT, [1, ch[0], side, side])],
        [helper.make_tensor_value_info(logits, TensorProto.FLOAT, [1, CLASSES, side, side])],
        inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    onnx.checker.check_model(model)
    return model


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("presets", nargs="*", default=list(PRESETS), choices=list(PRESETS))
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--runs", type=int, default=20)
    a = p.parse_args()
    rng = np.random.default_rng(1)
    print(f"onnxruntime {ort.__version__}, {a.threads} threads, median of {a.runs} runs after 3 warm-up runs")
    for preset in a.presets:
        ch, side = PRESETS[preset]
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = a.threads
        opts.inter_op_num_threads = 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        sess = ort.InferenceSession(build(ch, side, rng).SerializeToString(), opts,
                                    providers=["CPUExecutionProvider"])
        x = rng.standard_normal((1, ch[0], side, side)).astype(np.float32)
        for _ in range(3):
            sess.run(None, {"bev": x})
        times = []
        for _ in range(a.runs):
            t = time.perf_counter()
            out = sess.run(None, {"bev": x})[0]
            times.append(time.perf_counter() - t)
        assert out.shape == (1, CLASSES, side, side) and np.isfinite(out).all()
        med = float(np.median(times))
        print(f"ufo/unet2d/{preset} (onnxruntime): {med * 1e3:.1f} ms, {flops(ch, side, side) / med / 1e9:.1f} GFLOP/s")


if __name__ == "__main__":
    main()
