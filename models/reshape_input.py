"""Give a YOLOv5 ONNX export (`train.py export`) another fixed input size, without its weights.

    python models/reshape_input.py IN.onnx OUT.onnx --height 288 --width 352 [--check]
        [--same-as REF.onnx]

A 640 x 480 frame letterboxed into a square input is a quarter padding: 320 x 320 holds a
320 x 240 image. An input of the frame's own aspect (384 x 288, 416 x 320) spends the
network's time on pixels of the image. The convolutions do not care about the input size,
but an export bakes it into a few constants:

- the Detect head: per level the reshape to (1, 3, no, ny, nx), the grid (arange ny, nx and
  their shapes) and the flattened (1, 3 ny nx, no);
- coordinate attention (CAM): its average pools span the whole feature map (kernel [1, W]
  and [H, 1]) and a slice splits their concatenation at H and H + W.

Every constant rewritten is first checked against the value the old size implies, so an
export of another layout fails loudly instead of giving a wrong model. `--same-as` runs the
result and REF (a torch export of the same weights at that size, or a file made earlier)
on one random input and fails unless the outputs are equal bit for bit: CI checks that this
rewrite of `models/yolov5n-cbg-sim.onnx` at 384 x 384 is `train.py export --img 384`, and
that the shipped `models/yolov5n-cbg-sim-352x288.onnx` is this rewrite. Needs `onnx`,
`numpy` and `onnxruntime`.
"""

import argparse

import numpy as np
import onnx
from onnx import helper, numpy_helper

STRIDES = (8, 16, 32)


def input_hw(model):
    dims = model.graph.input[0].type.tensor_type.shape.dim
    return dims[2].dim_value, dims[3].dim_value


def cells(height, width):
    """Rows of the output: 3 anchors per cell of each level."""
    return sum(3 * (height // s) * (width // s) for s in STRIDES)


def set_const(node, value):
    node.attribute[0].t.CopyFrom(numpy_helper.from_array(value.astype(numpy_helper.to_array(node.attribute[0].t).dtype)))


def reshape(model, height, width):
    if height % 32 or width % 32:
        raise SystemExit(f"input {width} x {height}: both sides must be multiples of 32")
    g = model.graph
    old = input_hw(model)
    old_levels = {s: (old[0] // s, old[1] // s) for s in STRIDES}
    new_levels = {s: (height // s, width // s) for s in STRIDES}
    head = g.output[0].name
    producer = next(n for n in g.node if head in n.output)
    prefix = producer.name.rsplit("/", 1)[0] + "/"  # the Detect module, e.g. "/model.25/"
    rewritten = 0
    for n in g.node:
        if n.op_type != "Constant" or not n.name.startswith(prefix):
            continue
        v = numpy_helper.to_array(n.attribute[0].t)
        iv = v.astype(np.int64).ravel().tolist() if v.dtype.kind in "iu" else None
        for s in STRIDES:
            (oy, ox), (ny, nx) = old_levels[s], new_levels[s]
            if iv is not None and len(iv) == 5 and iv[:2] == [1, 3] and iv[3:] == [oy, ox]:
                set_const(n, np.array([1, 3, iv[2], ny, nx]))  # (1, 3, no, ny, nx)
            elif iv is not None and len(iv) == 5 and iv[:2] == [1, 3] and iv[2:] == [oy, ox, 2]:
                set_const(n, np.array([1, 3, ny, nx, 2]))  # the grid's shape
            elif iv is not None and len(iv) == 3 and iv[:2] == [1, 3 * oy * ox]:
                set_const(n, np.array([1, 3 * ny * nx, iv[2]]))  # flattened
            elif iv is not None and iv == [oy, ox] and v.shape == (2,):
                set_const(n, np.array([ny, nx]))
            elif v.dtype.kind == "f" and v.shape == (oy, 1) and np.array_equal(v.ravel(), np.arange(oy)):
                set_const(n, np.arange(ny, dtype=np.float32).reshape(ny, 1))  # grid rows
            elif v.dtype.kind == "f" and v.shape == (1, ox) and np.array_equal(v.ravel(), np.arange(ox)):
                set_const(n, np.arange(nx, dtype=np.float32).reshape(1, nx))  # grid columns
            else:
                continue
            rewritten += 1
            break
    # Per level: the head's reshape, the grid's two shapes, the flattened shape, [ny, nx], and
    # the grid's rows and columns.
    if rewritten != 7 * len(STRIDES):
        raise SystemExit(f"Detect head: rewrote {rewritten} constants, expected {7 * len(STRIDES)}")

    modules = {}  # coordinate attention module -> the stride of its feature map
    for p in (n for n in g.node if n.op_type == "AveragePool"):
        kernel = list(next(a for a in p.attribute if a.name == "kernel_shape").ints)
        level = next((s for s in STRIDES if kernel in ([1, old_levels[s][1]], [old_levels[s][0], 1])), None)
        if level is None:
            raise SystemExit(f"{p.name}: kernel {kernel} spans no whole feature map")
        ny, nx = new_levels[level]
        k = [1, nx] if kernel[0] == 1 else [ny, 1]  # [1, W] pools over the width
        for a in p.attribute:
            if a.name in ("kernel_shape", "strides"):
                a.CopyFrom(helper.make_attribute(a.name, k))
        modules[p.name.rsplit("/", 2)[0] + "/"] = level
    # The slices that split cat(pool_h, pool_w) at H and H + W: found first, then rewritten, so
    # a new value equal to an old one is not rewritten twice.
    for module, level in modules.items():
        (oy, ox), (ny, nx) = old_levels[level], new_levels[level]
        split = {oy: ny, oy + ox: ny + nx}
        found = []
        for n in g.node:
            if n.op_type == "Constant" and n.name.startswith(module) and n.name.count("/") == module.count("/"):
                v = numpy_helper.to_array(n.attribute[0].t)
                if v.dtype.kind in "iu" and v.shape == (1,) and int(v[0]) in split:
                    found.append((n, split[int(v[0])]))
        if sorted(int(numpy_helper.to_array(n.attribute[0].t)[0]) for n, _ in found) != sorted(split):
            raise SystemExit(f"{module}: expected the split constants {sorted(split)}")
        for n, value in found:
            set_const(n, np.array([value]))
    dims = g.input[0].type.tensor_type.shape.dim
    dims[2].dim_value, dims[3].dim_value = height, width
    out = g.output[0].type.tensor_type.shape.dim
    out[1].dim_value = cells(height, width)
    del g.value_info[:]
    return model


def run(path, x):
    import onnxruntime as ort

    s = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    return s.run(None, {s.get_inputs()[0].name: x})[0]


def check(path, height, width, same_as=None):
    x = np.random.default_rng(0).random((1, 3, height, width), dtype=np.float32)
    y = run(path, x)
    if y.shape[:2] != (1, cells(height, width)):
        raise SystemExit(f"{path}: output {y.shape}, expected (1, {cells(height, width)}, no)")
    print(f"{path}: input 1x3x{height}x{width}, output {list(y.shape)}")
    if same_as:
        ref = run(same_as, x)
        diff = float(np.abs(ref - y).max()) if ref.shape == y.shape else float("inf")
        if diff != 0.0:
            raise SystemExit(f"{path}: output differs from {same_as} ({ref.shape}, max |difference| {diff})")
        print(f"{path}: the same output as {same_as}, bit for bit")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("input")
    p.add_argument("output")
    p.add_argument("--height", type=int, required=True)
    p.add_argument("--width", type=int, required=True)
    p.add_argument("--check", action="store_true", help="run the result once with onnxruntime")
    p.add_argument("--same-as", metavar="REF", help="fail unless the result's output is REF's, bit for bit")
    a = p.parse_args()
    m = reshape(onnx.load(a.input), a.height, a.width)
    onnx.checker.check_model(m)
    onnx.save(m, a.output)
    if a.check or a.same_as:
        check(a.output, a.height, a.width, a.same_as)


if __name__ == "__main__":
    main()
