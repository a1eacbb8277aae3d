"""A small TensorFlow.js graph-model runner in pure PyTorch.

Reads a graph model (model.json: `modelTopology.node` with op/input/attr, `weightsManifest` naming the
.bin shards, each weight's dtype and quantisation) and evaluates the nodes an output needs, in
dependency order, with torch ops that follow TensorFlow's definitions (NHWC images, TF's SAME padding,
ResizeBilinear's pixel conventions, StridedSlice's masks). Only the ops of the graphs the people stage
uses are here; a graph with any other op is refused when it loads, naming the op and the file.

Images stay NHWC as TF sees them; a convolution views them as NCHW with channels-last strides, so
the layout changes cost no copies.
"""

from __future__ import annotations

import base64
import json
import math
import weakref
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F


class TFJSError(RuntimeError):
    """A graph model that cannot be read or run; the message names the file."""


_DTYPES = {"DT_FLOAT": torch.float32, "DT_INT32": torch.int32, "DT_INT64": torch.int64, "DT_BOOL": torch.bool}
_MANIFEST_DTYPES = {"float32": (np.float32, torch.float32), "int32": (np.int32, torch.int32),
                    "bool": (np.bool_, torch.bool)}
_QUANTISED = {"uint8": np.uint8, "uint16": np.uint16, "float16": np.float16}


def read_weights(manifest: list, folder: Path, model_file: Path) -> dict[str, torch.Tensor]:
    """Every weight of the manifest as a tensor of its original dtype (quantised ones dequantised)."""
    weights = {}
    for group in manifest:
        data = b"".join((folder / p).read_bytes() for p in group["paths"])
        offset = 0
        for w in group["weights"]:
            shape = [int(d) for d in w["shape"]]
            count = math.prod(shape)
            if w["dtype"] not in _MANIFEST_DTYPES:
                raise TFJSError(f"{model_file}: weight {w['name']} has dtype {w['dtype']!r}, not supported")
            np_dtype, torch_dtype = _MANIFEST_DTYPES[w["dtype"]]
            q = w.get("quantization")
            stored = np.dtype(_QUANTISED[q["dtype"]] if q else np_dtype)
            size = count * stored.itemsize
            if offset + size > len(data):
                raise TFJSError(f"{model_file}: the weight shards end inside weight {w['name']}")
            raw = np.frombuffer(data, dtype=stored, count=count, offset=offset)
            offset += size
            if q and q["dtype"] != "float16":
                # affine quantisation: value = q * scale + min
                raw = raw.astype(np.float32) * np.float32(q["scale"]) + np.float32(q["min"])
                if w["dtype"] == "int32":
                    raw = np.round(raw)
            weights[w["name"]] = torch.from_numpy(raw.astype(np_dtype).reshape(shape))
    return weights


def _attr(node: dict, key: str, default=None):
    """An attribute's value: ints, floats, bools, strings (decoded), lists of them, or a dtype."""
    a = node.get("attr", {}).get(key)
    if a is None:
        return default
    if "list" in a:
        lst = a["list"]
        if "i" in lst:
            return [int(v) for v in lst["i"]]
        if "f" in lst:
            return [float(v) for v in lst["f"]]
        if "s" in lst:
            return [base64.b64decode(v).decode() for v in lst["s"]]
        return []
    if "i" in a:
        return int(a["i"])
    if "f" in a:
        return float(a["f"])
    if "b" in a:
        return bool(a["b"])
    if "s" in a:
        return base64.b64decode(a["s"]).decode()
    if "type" in a:
        return a["type"]
    return default


def _ints(t) -> list[int]:
    return [int(v) for v in torch.as_tensor(t).reshape(-1).tolist()]


# --- convolution and pooling -------------------------------------------------------------------------

def same_padding(size: int, kernel: int, stride: int, dilation: int = 1) -> tuple[int, int]:
    """TF's SAME padding along one axis: output ceil(size/stride); the odd pixel goes after."""
    out = -(-size // stride)
    effective = (kernel - 1) * dilation + 1
    total = max((out - 1) * stride + effective - size, 0)
    return total // 2, total - total // 2


def _padding(x: torch.Tensor, node: dict, kernel: tuple, stride: tuple, dilation: tuple) -> tuple:
    """(top, bottom, left, right) of a convolution or pool on NHWC x, as TF pads it."""
    padding = _attr(node, "padding", "VALID")
    if padding == "VALID":
        return 0, 0, 0, 0
    if padding == "SAME":
        (top, bottom), (left, right) = (same_padding(x.shape[1 + i], kernel[i], stride[i], dilation[i])
                                        for i in range(2))
        return top, bottom, left, right
    if padding == "EXPLICIT":
        p = _attr(node, "explicit_paddings")      # NHWC pairs
        return p[2], p[3], p[4], p[5]
    raise ValueError(f"padding {padding!r}")


def _as_nchw(x: torch.Tensor, pads: tuple, value: float = 0.0, most=None) -> tuple[torch.Tensor, tuple]:
    """NHWC x as a channels-last NCHW view, and the (symmetric) padding left to the op itself, at most
    `most`. Other padding is written into a new NHWC buffer (F.pad on a channels-last view is slow)."""
    top, bottom, left, right = pads
    if top == bottom and left == right and (most is None or (top <= most[0] and left <= most[1])):
        return x.permute(0, 3, 1, 2), (top, left)
    n, h, w, c = x.shape
    out = x.new_full((n, h + top + bottom, w + left + right, c), value)
    out[:, top:top + h, left:left + w] = x
    return out.permute(0, 3, 1, 2), (0, 0)


def _hw(node: dict, key: str) -> tuple[int, int]:
    v = _attr(node, key, [1, 1, 1, 1])
    if _attr(node, "data_format", "NHWC") != "NHWC":
        raise ValueError(f"data_format {_attr(node, 'data_format')!r}")
    return v[1], v[2]


_TORCH_WEIGHTS: dict[int, tuple] = {}      # id(weight) -> (a weak reference to it, torch weight, groups)


def _torch_weight(w: torch.Tensor, depthwise: bool) -> tuple[torch.Tensor, int]:
    """HWIO (depthwise: H, W, in, multiplier) -> torch's OIHW, channels-last, and the group count;
    made once per weight tensor (a graph's weights are constants, converted every call otherwise)."""
    cached = _TORCH_WEIGHTS.get(id(w))
    if cached is None or cached[0]() is not w:
        kh, kw = w.shape[0], w.shape[1]
        if depthwise:
            # output channel c * multiplier + m, as torch's grouped convolution orders them
            weight, groups = w.reshape(kh, kw, -1).permute(2, 0, 1).unsqueeze(1), w.shape[2]
        else:
            weight, groups = w.permute(3, 2, 0, 1), 1
        cached = (weakref.ref(w, lambda _, key=id(w): _TORCH_WEIGHTS.pop(key, None)),
                  weight.contiguous(memory_format=torch.channels_last), groups)
        _TORCH_WEIGHTS[id(w)] = cached
    return cached[1], cached[2]


def conv2d(x: torch.Tensor, w: torch.Tensor, node: dict, depthwise: bool = False, bias=None) -> torch.Tensor:
    """x NHWC, w HWIO (depthwise: H, W, in, multiplier) -> NHWC, plus bias (C,) if given."""
    stride, dilation = _hw(node, "strides"), _hw(node, "dilations")
    kh, kw = w.shape[0], w.shape[1]
    pads = _padding(x, node, (kh, kw), stride, dilation)
    if (kh, kw, stride, pads) == (1, 1, (1, 1), (0, 0, 0, 0)) and not depthwise:
        # a pointwise convolution is one matrix product over NHWC pixels; torch's CPU path for a
        # channels-last 1x1 (im2col) costs about twice as much
        pixels = x.reshape(-1, x.shape[-1])
        weight = w.reshape(w.shape[2], w.shape[3])
        y = torch.mm(pixels, weight) if bias is None else torch.addmm(bias, pixels, weight)
        return y.reshape(*x.shape[:-1], -1)
    xc, pad = _as_nchw(x, pads)
    weight, groups = _torch_weight(w, depthwise)
    y = F.conv2d(xc, weight, bias, stride=stride, padding=pad, dilation=dilation, groups=groups)
    return y.permute(0, 2, 3, 1)


def _fused_conv(node: dict, x, w, *args, depthwise: bool = False) -> torch.Tensor:
    """A convolution and its fused ops; a leading BiasAdd goes into the convolution itself."""
    ops = _attr(node, "fused_ops", [])
    if ops[:1] == ["BiasAdd"]:
        return _fused(conv2d(x, w, node, depthwise, bias=args[0]), ops[1:], node, args[1:])
    return _fused(conv2d(x, w, node, depthwise), ops, node, args)


def _fused(y: torch.Tensor, ops: list, node: dict, args) -> torch.Tensor:
    extra = iter(args)
    for op in ops:
        if op == "BiasAdd":
            y = y + next(extra)
        elif op == "Relu":
            y = torch.relu_(y)
        elif op == "Relu6":
            y = y.clamp_(0.0, 6.0)
        elif op == "LeakyRelu":
            y = F.leaky_relu(y, _attr(node, "leakyrelu_alpha", 0.2))
        elif op == "Prelu":
            alpha = next(extra)
            y = torch.where(y >= 0, y, y * alpha)
        elif op == "Sigmoid":
            y = torch.sigmoid(y)
        else:
            raise ValueError(f"fused op {op!r}")
    return y


def max_pool(x: torch.Tensor, node: dict) -> torch.Tensor:
    kernel, stride = _hw(node, "ksize"), _hw(node, "strides")
    # max_pool2d pads with -inf itself, but at most half a kernel
    xc, pad = _as_nchw(x, _padding(x, node, kernel, stride, (1, 1)), -math.inf, (kernel[0] // 2, kernel[1] // 2))
    return F.max_pool2d(xc, kernel, stride, padding=pad).permute(0, 2, 3, 1)


def _resize_axis(size_in: int, size_out: int, align_corners: bool, half_pixel: bool):
    """Source indices (lower, upper) and the weight of upper, as TF's ResizeBilinear computes them."""
    if align_corners and size_out > 1:
        scale = (size_in - 1) / (size_out - 1)
    else:
        scale = size_in / size_out
    dst = torch.arange(size_out, dtype=torch.float64)
    src = (dst + 0.5) * scale - 0.5 if half_pixel else dst * scale
    lower = torch.floor(src)
    frac = (src - lower).float()
    low = lower.clamp(0, size_in - 1).long()
    high = torch.ceil(src).clamp(0, size_in - 1).long()
    return low, high, frac


def resize_bilinear(x: torch.Tensor, size, align_corners: bool = False, half_pixel: bool = False) -> torch.Tensor:
    """x NHWC resized to size (h, w)."""
    h, w = _ints(size)
    if x.dtype.is_floating_point and (half_pixel and not align_corners or align_corners and not half_pixel):
        # torch's bilinear is TF's for these two conventions (both clamp the source index the same way)
        y = F.interpolate(x.permute(0, 3, 1, 2), size=(h, w), mode="bilinear", align_corners=align_corners)
        return y.permute(0, 2, 3, 1)
    ylo, yhi, fy = _resize_axis(x.shape[1], h, align_corners, half_pixel)
    xlo, xhi, fx = _resize_axis(x.shape[2], w, align_corners, half_pixel)
    fy = fy.view(1, -1, 1, 1).to(x.dtype)
    fx = fx.view(1, 1, -1, 1).to(x.dtype)
    rows = x[:, ylo] * (1 - fy) + x[:, yhi] * fy
    return rows[:, :, xlo] * (1 - fx) + rows[:, :, xhi] * fx


# --- shapes and indexing -----------------------------------------------------------------------------

def strided_slice(x: torch.Tensor, begin, end, strides, begin_mask=0, end_mask=0, ellipsis_mask=0,
                  new_axis_mask=0, shrink_axis_mask=0) -> torch.Tensor:
    """tf.strided_slice: a spec entry per index of begin/end/strides; the masks are bit fields over them."""
    begin, end, strides = _ints(begin), _ints(end), _ints(strides)
    n = len(begin)
    real = sum(1 for i in range(n) if not (new_axis_mask >> i) & 1 and not (ellipsis_mask >> i) & 1)
    index = []
    for i in range(n):
        if (ellipsis_mask >> i) & 1:
            index += ["..."] * (x.dim() - real)
        elif (new_axis_mask >> i) & 1:
            index.append(None)
        elif (shrink_axis_mask >> i) & 1:
            index.append(("shrink", begin[i]))
        else:
            index.append((begin[i] if not (begin_mask >> i) & 1 else None,
                          end[i] if not (end_mask >> i) & 1 else None, strides[i]))
    index += ["..."] * (x.dim() - sum(1 for e in index if e is not None))   # unspecified dims are taken whole
    out, dim, squeeze = x, 0, []
    for entry in index:
        if entry is None:
            out = out.unsqueeze(dim)
        elif entry == "...":
            pass
        elif entry[0] == "shrink":
            b = entry[1] + out.shape[dim] if entry[1] < 0 else entry[1]
            out = out.narrow(dim, b, 1)
            squeeze.append(dim)
        else:
            # Python's slice clamping is TF's: masked ends become the full extent in the stride's direction.
            start, stop, step = slice(*entry).indices(out.shape[dim])
            picks = torch.arange(start, stop, step, device=out.device)
            out = out.narrow(dim, start, len(picks)) if step == 1 else out.index_select(dim, picks)
        dim += 1
    for d in reversed(squeeze):
        out = out.squeeze(d)
    return out


def gather_nd(params: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    indices = indices.long()
    m = indices.shape[-1]
    strides = torch.tensor([math.prod(params.shape[k + 1:m]) for k in range(m)], dtype=torch.long,
                           device=indices.device)
    flat = (indices * strides).sum(-1)
    return params.reshape(-1, *params.shape[m:])[flat]


def _reduce(fn, x, axes, keep):
    axes = [a % x.dim() for a in _ints(axes)] if x.dim() else []
    if not axes:
        return x
    return fn(x, dim=axes, keepdim=keep)


def _binary(fn):
    return lambda node, a, b: fn(a, b)


def _select(node, cond, a, b):
    if cond.dim() == 1 and a.dim() > 1:      # Select with a vector condition picks rows
        cond = cond.reshape(-1, *[1] * (a.dim() - 1))
    return torch.where(cond, a, b)


def _split_sizes(sizes: list[int], total: int) -> list[int]:
    if -1 in sizes:
        sizes = [total - (sum(sizes) + 1) if s == -1 else s for s in sizes]
    return sizes


def _sparse_to_dense(node, indices, shape, values, default):
    out = torch.full(_ints(shape), default.item(), dtype=values.dtype, device=values.device)
    indices = indices.long().reshape(-1, max(len(_ints(shape)), 1)) if indices.dim() < 2 else indices.long()
    values = values.expand(indices.shape[0]) if values.dim() == 0 else values
    out[tuple(indices.t())] = values
    return out


def _cast(node, x):
    return x.to(_DTYPES[_attr(node, "DstT")])


def _range(node, start, limit, delta):
    dtype = _DTYPES.get(_attr(node, "Tidx"), torch.int32)
    return torch.arange(start.item(), limit.item(), delta.item(), dtype=torch.float64, device=start.device).to(dtype)


def _top_k(node, x, k):
    values, indices = torch.topk(x, int(k), dim=-1, largest=True, sorted=True)
    return [values, indices.to(torch.int32)]


def _gather(node, params, indices, axis):
    if _attr(node, "batch_dims", 0):
        raise ValueError("GatherV2 with batch_dims")
    a = int(axis) % params.dim()
    picked = params.index_select(a, indices.reshape(-1).long())
    return picked.reshape(*params.shape[:a], *indices.shape, *params.shape[a + 1:])


def _tf_floordiv(a, b):
    if a.dtype.is_floating_point or b.dtype.is_floating_point:
        return torch.floor(a / b)
    return torch.div(a, b, rounding_mode="floor")


# Each op: fn(node, *inputs) -> a tensor or a list of tensors (ops with several outputs).
OPS = {
    "Identity": lambda node, x: x,
    "Cast": _cast,
    "Shape": lambda node, x: torch.tensor(list(x.shape), dtype=_DTYPES[_attr(node, "out_type", "DT_INT32")]),
    "Size": lambda node, x: torch.tensor(x.numel(), dtype=_DTYPES[_attr(node, "out_type", "DT_INT32")]),
    "AddV2": _binary(torch.add), "Add": _binary(torch.add), "Sub": _binary(torch.sub), "Mul": _binary(torch.mul),
    "RealDiv": _binary(torch.div), "FloorDiv": _binary(_tf_floordiv), "FloorMod": _binary(torch.remainder),
    "Maximum": _binary(torch.maximum), "Minimum": _binary(torch.minimum),
    "SquaredDifference": _binary(lambda a, b: (a - b) * (a - b)),
    "Less": _binary(torch.lt), "Greater": _binary(torch.gt), "GreaterEqual": _binary(torch.ge),
    "Equal": _binary(torch.eq), "LogicalAnd": _binary(torch.logical_and),
    "AddN": lambda node, *xs: sum(xs[1:], xs[0]),
    "Abs": lambda node, x: torch.abs(x), "Exp": lambda node, x: torch.exp(x),
    "Sigmoid": lambda node, x: torch.sigmoid(x), "Reciprocal": lambda node, x: 1.0 / x,
    "Relu": lambda node, x: torch.relu(x), "Relu6": lambda node, x: torch.clamp(x, 0.0, 6.0),
    "LeakyRelu": lambda node, x: F.leaky_relu(x, _attr(node, "alpha", 0.2)),
    "Select": _select,
    "Conv2D": lambda node, x, w: conv2d(x, w, node),
    "_FusedConv2D": _fused_conv,
    "DepthwiseConv2dNative": lambda node, x, w: conv2d(x, w, node, depthwise=True),
    "FusedDepthwiseConv2dNative": lambda node, x, w, *args: _fused_conv(node, x, w, *args, depthwise=True),
    "MaxPool": lambda node, x: max_pool(x, node),
    "ResizeBilinear": lambda node, x, size: resize_bilinear(x, size, _attr(node, "align_corners", False),
                                                            _attr(node, "half_pixel_centers", False)),
    "Mean": lambda node, x, axes: _reduce(torch.mean, x, axes, _attr(node, "keep_dims", False)),
    "Sum": lambda node, x, axes: _reduce(torch.sum, x, axes, _attr(node, "keep_dims", False)),
    "Max": lambda node, x, axes: _reduce(torch.amax, x, axes, _attr(node, "keep_dims", False)),
    "ArgMax": lambda node, x, axis: torch.argmax(x, dim=int(axis)).to(_DTYPES[_attr(node, "output_type",
                                                                                           "DT_INT64")]),
    "TopKV2": _top_k,
    "Reshape": lambda node, x, shape: x.reshape(_ints(shape)),
    "Squeeze": lambda node, x: (x.squeeze(tuple(_attr(node, "squeeze_dims", []))) if _attr(node, "squeeze_dims")
                                else x.squeeze()),
    "ExpandDims": lambda node, x, dim: x.unsqueeze(int(dim) if int(dim) >= 0 else x.dim() + 1 + int(dim)),
    "Transpose": lambda node, x, perm: x.permute(_ints(perm)),
    "Pack": lambda node, *xs: torch.stack(xs, dim=_attr(node, "axis", 0)),
    "Unpack": lambda node, x: list(torch.unbind(x, dim=_attr(node, "axis", 0))),
    "ConcatV2": lambda node, *xs: torch.cat(xs[:-1], dim=int(xs[-1])),
    "Split": lambda node, axis, x: list(torch.chunk(x, _attr(node, "num_split"), dim=int(axis))),
    "SplitV": lambda node, x, sizes, axis: list(torch.split(x, _split_sizes(_ints(sizes), x.shape[int(axis)]),
                                                            dim=int(axis))),
    "Tile": lambda node, x, reps: x.repeat(_ints(reps)),
    "Fill": lambda node, shape, value: torch.full(_ints(shape), value.item(), dtype=value.dtype, device=value.device),
    "Range": _range,
    "GatherNd": lambda node, params, indices: gather_nd(params, indices),
    "GatherV2": _gather,
    "SparseToDense": _sparse_to_dense,
    "Pad": lambda node, x, pads: F.pad(x, [p for pair in reversed(torch.as_tensor(pads).tolist()) for p in pair]),
    "PadV2": lambda node, x, pads, value: F.pad(x, [p for pair in reversed(torch.as_tensor(pads).tolist())
                                                    for p in pair], value=value.item()),
    "StridedSlice": lambda node, x, b, e, s: strided_slice(
        x, b, e, s, _attr(node, "begin_mask", 0), _attr(node, "end_mask", 0), _attr(node, "ellipsis_mask", 0),
        _attr(node, "new_axis_mask", 0), _attr(node, "shrink_axis_mask", 0)),
}


def _ref(name: str) -> tuple[str, int]:
    """'node:1' -> ('node', 1); 'node' -> ('node', 0)."""
    base, _, k = name.partition(":")
    return base, int(k) if k else 0


class GraphModel:
    """A TF.js graph model. `model(inputs)` -> the signature's outputs, by name, as torch tensors."""

    def __init__(self, model_json: str | Path, device: str | torch.device = "cpu"):
        self.path = Path(model_json)
        try:
            spec = json.loads(self.path.read_text())
            self.nodes = {n["name"]: n for n in spec["modelTopology"]["node"]}
            weights = read_weights(spec["weightsManifest"], self.path.parent, self.path)
        except (OSError, ValueError, KeyError) as e:
            raise TFJSError(f"{self.path}: not a readable TF.js graph model ({e})") from e
        self.device = torch.device(device)
        self.consts = {k: v.to(self.device) for k, v in weights.items()}
        signature = spec.get("signature", {})
        self.inputs = [n for n, node in self.nodes.items() if node["op"] == "Placeholder"]
        outs = signature.get("outputs") or {}
        self.outputs = [o["name"] for o in outs.values()] if outs else [n for n in self.nodes
                                                                         if self.nodes[n]["op"] == "Identity"]
        self._plans: dict[tuple, tuple] = {}
        self._plan(tuple(self.outputs))     # refuses a graph with an unknown op now, not mid-run

    def _plan(self, outputs: tuple) -> tuple:
        """Nodes in evaluation order, and after which step each node's value is no longer needed."""
        if outputs in self._plans:
            return self._plans[outputs]
        order, state = [], {}
        for out in outputs:
            stack = [(_ref(out)[0], False)]
            while stack:
                name, done = stack.pop()
                if done:
                    state[name] = 2
                    order.append(name)
                    continue
                if state.get(name):
                    continue
                if name not in self.nodes:
                    raise TFJSError(f"{self.path}: node {name!r} is referenced but not defined")
                node = self.nodes[name]
                op = node["op"]
                if op not in OPS and op not in ("Const", "Placeholder"):
                    raise TFJSError(f"{self.path}: op {op!r} (node {name}) is not supported by the TF.js runner")
                state[name] = 1
                stack.append((name, True))
                stack.extend((_ref(i)[0], False) for i in node.get("input", []) if not i.startswith("^"))
        last_use = {}
        for step, name in enumerate(order):
            for i in self.nodes[name].get("input", []):
                if not i.startswith("^"):
                    last_use[_ref(i)[0]] = step
        keep = {_ref(o)[0] for o in outputs}
        free_after = {}
        for name, step in last_use.items():
            if name not in keep and self.nodes[name]["op"] != "Const":
                free_after.setdefault(step, []).append(name)
        self._plans[outputs] = (order, free_after)
        return self._plans[outputs]

    def __call__(self, inputs, outputs=None) -> dict[str, torch.Tensor]:
        """inputs: a tensor (a graph with one input) or {placeholder name: tensor}.

        On the CPU the graph runs on one thread: torch splits a convolution's sums by the thread
        count, so the people found would differ between a laptop, a 16-core server and a Ray
        worker (which has one thread) by up to 0.1 m in the world."""
        if self.device.type != "cpu":
            return self._run(inputs, outputs)
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            return self._run(inputs, outputs)
        finally:
            torch.set_num_threads(threads)

    @torch.no_grad()
    def _run(self, inputs, outputs=None) -> dict[str, torch.Tensor]:
        if not isinstance(inputs, dict):
            inputs = {self.inputs[0]: inputs}
        inputs = {_ref(k)[0]: torch.as_tensor(v).to(self.device) for k, v in inputs.items()}
        wanted = tuple(outputs or self.outputs)
        order, free_after = self._plan(wanted)
        values: dict[str, list] = {}
        for step, name in enumerate(order):
            node = self.nodes[name]
            op = node["op"]
            if op == "Const":
                values[name] = [self.consts[name]]
            elif op == "Placeholder":
                if name not in inputs:
                    raise TFJSError(f"{self.path}: input {name!r} was not given")
                values[name] = [inputs[name]]
            else:
                args = []
                for i in node.get("input", []):
                    if not i.startswith("^"):
                        base, k = _ref(i)
                        args.append(values[base][k])
                try:
                    result = OPS[op](node, *args)
                except Exception as e:
                    raise TFJSError(f"{self.path}: op {op} (node {name}) failed: {e}") from e
                values[name] = result if isinstance(result, list) else [result]
            for gone in free_after.get(step, ()):
                values.pop(gone, None)
        return {o: values[_ref(o)[0]][_ref(o)[1]] for o in wanted}
