"""The TF.js graph runner: each op against plain numpy maths on tiny inputs, TF's padding and pixel
conventions spelled out, and a hand-written graph model (JSON + .bin, one weight uint8-quantised) run
end to end. No npm and no network: the real MoveNet file is only used where it is installed."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest
import torch

from tram_engine.models.registry import NPM_HUMAN_MODELS, default_models_dir
from tram_engine.models.tfjs import (OPS, GraphModel, TFJSError, conv2d, gather_nd, max_pool, resize_bilinear,
                                     same_padding, strided_slice)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def attrs(**kw) -> dict:
    """A node's attr block as the TF.js converter writes it."""
    out = {}
    for key, v in kw.items():
        if isinstance(v, bool):
            out[key] = {"b": v}
        elif isinstance(v, int):
            out[key] = {"i": str(v)}
        elif isinstance(v, float):
            out[key] = {"f": v}
        elif isinstance(v, str):
            out[key] = {"s": base64.b64encode(v.encode()).decode()}
        elif v and isinstance(v[0], str):
            out[key] = {"list": {"s": [base64.b64encode(s.encode()).decode() for s in v]}}
        else:
            out[key] = {"list": {"i": [str(i) for i in v]}}
    return {"attr": out}


def tf_same_pad(size, k, s, d=1):
    """TF's documented SAME rule, written out: output ceil(size/s), the odd pixel padded after."""
    out = int(np.ceil(size / s))
    total = max((out - 1) * s + (k - 1) * d + 1 - size, 0)
    return total // 2, total - total // 2


def np_conv(x, w, stride, dilation, pads, depthwise=False):
    """Direct NHWC convolution by loops; w HWIO (depthwise: H, W, in, multiplier)."""
    (pt, pb), (pl, pr) = pads
    x = np.pad(x, ((0, 0), (pt, pb), (pl, pr), (0, 0)))
    kh, kw = w.shape[:2]
    n, h, wd, c = x.shape
    oh = (h - (kh - 1) * dilation[0] - 1) // stride[0] + 1
    ow = (wd - (kw - 1) * dilation[1] - 1) // stride[1] + 1
    cout = c * w.shape[3] if depthwise else w.shape[3]
    y = np.zeros((n, oh, ow, cout))
    for i in range(oh):
        for j in range(ow):
            for a in range(kh):
                for b in range(kw):
                    px = x[:, i * stride[0] + a * dilation[0], j * stride[1] + b * dilation[1]]   # (n, c)
                    if depthwise:
                        y[:, i, j] += (px[:, :, None] * w[a, b][None]).reshape(n, -1)
                    else:
                        y[:, i, j] += px @ w[a, b]
    return y


@pytest.mark.parametrize("size,k,s,d,expected", [(5, 2, 2, 1, (0, 1)), (6, 2, 2, 1, (0, 0)), (7, 4, 2, 1, (1, 2)),
                                                 (6, 3, 1, 2, (2, 2)), (8, 3, 2, 1, (0, 1)), (3, 5, 1, 1, (2, 2))])
def test_same_padding_is_tfs(size, k, s, d, expected):
    assert same_padding(size, k, s, d) == expected == tf_same_pad(size, k, s, d)


@pytest.mark.parametrize("padding,k,stride,dilation,depthwise", [
    ("SAME", 2, 2, 1, False), ("SAME", 4, 2, 1, False), ("SAME", 3, 2, 1, True), ("SAME", 3, 1, 2, False),
    ("VALID", 3, 2, 1, False), ("SAME", 2, 1, 1, True), ("EXPLICIT", 3, 1, 1, False),
    ("SAME", 1, 1, 1, False), ("VALID", 1, 1, 1, False), ("EXPLICIT", 1, 1, 1, False), ("SAME", 1, 2, 1, False)])
def test_conv2d_matches_direct_convolution(padding, k, stride, dilation, depthwise, rng):
    x = rng.standard_normal((1, 7, 6, 3)).astype(np.float32)
    w = rng.standard_normal((k, k, 3, 2 if depthwise else 4)).astype(np.float32)
    explicit = [0, 0, 1, 2, 0, 1, 0, 0]
    node = attrs(strides=[1, stride, stride, 1], dilations=[1, dilation, dilation, 1], padding=padding,
                 explicit_paddings=explicit, data_format="NHWC")
    if padding == "SAME":
        pads = [tf_same_pad(n, k, stride, dilation) for n in (7, 6)]
    elif padding == "EXPLICIT":
        pads = [(1, 2), (0, 1)]
    else:
        pads = [(0, 0), (0, 0)]
    got = conv2d(torch.from_numpy(x), torch.from_numpy(w), node, depthwise=depthwise).numpy()
    want = np_conv(x.astype(np.float64), w.astype(np.float64), (stride, stride), (dilation, dilation), pads,
                   depthwise)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_fused_conv_applies_bias_and_activations_in_order(rng):
    x = torch.from_numpy(rng.standard_normal((1, 4, 4, 2)).astype(np.float32))
    w = torch.from_numpy(rng.standard_normal((1, 1, 2, 3)).astype(np.float32))
    bias = torch.tensor([0.5, -7.0, 8.0])
    base = attrs(strides=[1, 1, 1, 1], padding="VALID")
    plain = conv2d(x, w, base).numpy() + bias.numpy()
    relu6 = OPS["_FusedConv2D"]({"attr": {**base["attr"], **attrs(fused_ops=["BiasAdd", "Relu6"])["attr"]}},
                                x, w, bias).numpy()
    np.testing.assert_allclose(relu6, np.clip(plain, 0, 6), atol=1e-5)
    leaky = {"attr": {**base["attr"], **attrs(fused_ops=["BiasAdd", "LeakyRelu"], leakyrelu_alpha=0.1)["attr"]}}
    np.testing.assert_allclose(OPS["_FusedConv2D"](leaky, x, w, bias).numpy(),
                               np.where(plain > 0, plain, 0.1 * plain), atol=1e-5)
    alpha = torch.tensor([0.25, 0.5, 2.0])
    prelu = {"attr": {**base["attr"], **attrs(fused_ops=["BiasAdd", "Prelu"], num_args=2)["attr"]}}
    np.testing.assert_allclose(OPS["_FusedConv2D"](prelu, x, w, bias, alpha).numpy(),
                               np.where(plain >= 0, plain, alpha.numpy() * plain), atol=1e-5)


def test_max_pool_same_even_kernel_pads_after_with_minus_infinity():
    x = -np.arange(1, 26, dtype=np.float32).reshape(1, 5, 5, 1)     # all negative: zero padding would win
    node = attrs(ksize=[1, 2, 2, 1], strides=[1, 2, 2, 1], padding="SAME")
    got = max_pool(torch.from_numpy(x), node).numpy()[0, :, :, 0]
    # SAME: output 3x3, the extra pixel padded after, so window (i, j) covers rows 2i..2i+1 clipped to the image
    want = np.array([[x[0, 2 * i:2 * i + 2, 2 * j:2 * j + 2, 0].max() for j in range(3)] for i in range(3)])
    np.testing.assert_array_equal(got, want)


def np_resize(x, oh, ow, align_corners, half_pixel):
    """TF's ResizeBilinear for one image, pixel by pixel (x: H, W, C)."""
    h, w = x.shape[:2]

    def source(i, n_in, n_out):
        scale = (n_in - 1) / (n_out - 1) if align_corners and n_out > 1 else n_in / n_out
        s = (i + 0.5) * scale - 0.5 if half_pixel else i * scale
        lo = np.floor(s)
        return int(min(max(lo, 0), n_in - 1)), int(min(max(np.ceil(s), 0), n_in - 1)), s - lo

    out = np.zeros((oh, ow, x.shape[2]))
    for i in range(oh):
        y0, y1, fy = source(i, h, oh)
        for j in range(ow):
            x0, x1, fx = source(j, w, ow)
            top = x[y0, x0] * (1 - fx) + x[y0, x1] * fx
            bottom = x[y1, x0] * (1 - fx) + x[y1, x1] * fx
            out[i, j] = top * (1 - fy) + bottom * fy
    return out


@pytest.mark.parametrize("align_corners,half_pixel", [(False, True), (True, False), (False, False)])
@pytest.mark.parametrize("size", [(7, 5), (2, 3), (3, 8)])
def test_resize_bilinear_conventions(align_corners, half_pixel, size, rng):
    x = rng.standard_normal((1, 4, 5, 2)).astype(np.float32)
    got = resize_bilinear(torch.from_numpy(x), torch.tensor(size), align_corners, half_pixel).numpy()[0]
    np.testing.assert_allclose(got, np_resize(x[0].astype(np.float64), *size, align_corners, half_pixel),
                               rtol=1e-5, atol=1e-5)


def test_resize_half_pixel_known_values():
    # 2 -> 4 pixels with half-pixel centres: sources -0.25, 0.25, 0.75, 1.25 -> clamped 0, then lerps
    x = torch.tensor([0.0, 4.0]).reshape(1, 1, 2, 1)
    got = resize_bilinear(x, torch.tensor([1, 4]), False, True).reshape(-1).tolist()
    assert got == pytest.approx([0.0, 1.0, 3.0, 4.0])


@pytest.mark.parametrize("args,index", [
    (dict(begin=[1, 0], end=[3, 2], strides=[1, 1]), np.s_[1:3, 0:2]),
    (dict(begin=[1, 5], end=[0, 1], strides=[1, -2], begin_mask=0b01, end_mask=0b01), np.s_[:, 5:1:-2]),
    (dict(begin=[-1, 0], end=[0, 0], strides=[1, 1], shrink_axis_mask=0b01, end_mask=0b10), np.s_[-1, :]),
    (dict(begin=[0, 2], end=[0, 3], strides=[1, 1], ellipsis_mask=0b01), np.s_[..., 2:3]),
    (dict(begin=[0, 0, 1], end=[0, 0, 2], strides=[1, 1, 1], new_axis_mask=0b010, begin_mask=0b001,
          end_mask=0b001), np.s_[:, None, 1:2]),
    (dict(begin=[0, 0, 1], end=[0, 0, 0], strides=[1, 1, 1], ellipsis_mask=0b001, new_axis_mask=0b010,
          shrink_axis_mask=0b100), np.s_[..., None, 1]),
    (dict(begin=[2], end=[100], strides=[1]), np.s_[2:100]),
    (dict(begin=[0, -1], end=[0, -100], strides=[1, -1], begin_mask=0b01, end_mask=0b01), np.s_[:, -1:-100:-1]),
])
def test_strided_slice_masks(args, index):
    x = np.arange(4 * 6 * 3).reshape(4, 6, 3)
    got = strided_slice(torch.from_numpy(x), args.pop("begin"), args.pop("end"), args.pop("strides"), **args)
    np.testing.assert_array_equal(got.numpy(), x[index])


def test_gather_topk_split_and_sparse_ops(rng):
    params = rng.standard_normal((3, 4, 2)).astype(np.float32)
    idx = np.array([[[2, 1], [0, 3]]])
    np.testing.assert_array_equal(gather_nd(torch.from_numpy(params), torch.from_numpy(idx)).numpy(),
                                  params[idx[..., 0], idx[..., 1]])
    values, indices = OPS["TopKV2"]({}, torch.tensor([[1.0, 5.0, 3.0, 4.0]]), torch.tensor(2))
    assert values.tolist() == [[5.0, 4.0]] and indices.tolist() == [[1, 3]]
    parts = OPS["SplitV"]({}, torch.arange(10).reshape(1, 10), torch.tensor([3, -1, 2]), torch.tensor(1))
    assert [p.shape[1] for p in parts] == [3, 5, 2]
    dense = OPS["SparseToDense"]({}, torch.tensor([[0, 1], [2, 0]]), torch.tensor([3, 2]), torch.tensor([7.0, 8.0]),
                                 torch.tensor(0.0))
    assert dense.tolist() == [[0, 7], [0, 0], [8, 0]]
    gathered = OPS["GatherV2"]({}, torch.arange(12).reshape(3, 4), torch.tensor([[2, 0]]), torch.tensor(1))
    np.testing.assert_array_equal(gathered.numpy(), np.arange(12).reshape(3, 4)[:, [[2, 0]]])
    floor = OPS["FloorDiv"]({}, torch.tensor([-7, 7], dtype=torch.int32), torch.tensor(2, dtype=torch.int32))
    mod = OPS["FloorMod"]({}, torch.tensor([-7, 7], dtype=torch.int32), torch.tensor(3, dtype=torch.int32))
    assert floor.tolist() == [-4, 3] and mod.tolist() == [2, 1]     # floor semantics, as in TF
    padded = OPS["PadV2"]({}, torch.ones(1, 2), torch.tensor([[1, 0], [0, 2]]), torch.tensor(-1.0))
    assert padded.tolist() == [[-1, -1, -1, -1], [1, 1, -1, -1]]


def write_tiny_model(folder, op="_FusedConv2D"):
    """Input (1,4,4,2) -> 3x3 SAME conv, weights uint8-quantised, bias float16, BiasAdd + Relu6 ->
    resized to 8x8 (half-pixel) -> the first output channel, shrunk -> output (1,8,8)."""
    rng = np.random.default_rng(3)
    q = rng.integers(0, 256, size=(3, 3, 2, 3)).astype(np.uint8)
    scale, minimum = 0.01, -1.2
    bias = np.array([0.5, -0.25, 1.0], np.float16)
    size = np.array([8, 8], np.int32)
    begin, end, strides = (np.array(v, np.int32) for v in ([0, 0, 0, 0], [0, 0, 0, 1], [1, 1, 1, 1]))
    consts = [("w", q, {"dtype": "float32", "quantization": {"dtype": "uint8", "scale": scale, "min": minimum,
                                                             "original_dtype": "float32"}}),
              ("b", bias, {"dtype": "float32", "quantization": {"dtype": "float16", "original_dtype": "float32"}}),
              ("size", size, {"dtype": "int32"}), ("begin", begin, {"dtype": "int32"}),
              ("end", end, {"dtype": "int32"}), ("strides", strides, {"dtype": "int32"})]
    nodes = [{"name": "x", "op": "Placeholder", **attrs()}]
    nodes += [{"name": name, "op": "Const"} for name, _, _ in consts]
    nodes += [{"name": "conv", "op": op, "input": ["x", "w", "b"],
               **attrs(strides=[1, 1, 1, 1], padding="SAME", fused_ops=["BiasAdd", "Relu6"], num_args=1)},
              {"name": "up", "op": "ResizeBilinear", "input": ["up_in:0", "size"],
               **attrs(align_corners=False, half_pixel_centers=True)},
              {"name": "up_in", "op": "Identity", "input": ["conv"]},
              {"name": "first", "op": "StridedSlice", "input": ["up", "begin", "end", "strides"],
               **attrs(begin_mask=0b0111, end_mask=0b0111, shrink_axis_mask=0b1000)},
              {"name": "Identity", "op": "Identity", "input": ["first"]}]
    manifest = [{"paths": ["tiny.bin"], "weights": [{"name": n, "shape": list(v.shape), **meta}
                                                      for n, v, meta in consts]}]
    spec = {"format": "graph-model", "modelTopology": {"node": nodes}, "weightsManifest": manifest,
            "signature": {"outputs": {"out": {"name": "Identity:0"}}}}
    (folder / "tiny.json").write_text(json.dumps(spec))
    (folder / "tiny.bin").write_bytes(b"".join(v.tobytes() for _, v, _ in consts))
    return q.astype(np.float64) * scale + minimum, bias.astype(np.float64)


def test_tiny_graph_end_to_end(tmp_path, rng):
    w, bias = write_tiny_model(tmp_path)
    model = GraphModel(tmp_path / "tiny.json")
    x = rng.standard_normal((1, 4, 4, 2)).astype(np.float32)
    got = model(torch.from_numpy(x))["Identity:0"].numpy()
    conv = np.clip(np_conv(x.astype(np.float64), w, (1, 1), (1, 1), [(1, 1), (1, 1)]) + bias, 0, 6)
    want = np_resize(conv[0], 8, 8, False, True)[:, :, 0][None]
    assert got.shape == (1, 8, 8)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_unknown_op_names_the_op_and_the_file(tmp_path):
    write_tiny_model(tmp_path, op="Conv3D")
    with pytest.raises(TFJSError, match=r"Conv3D.*not supported") as err:
        GraphModel(tmp_path / "tiny.json")
    assert "tiny.json" in str(err.value)


def test_truncated_weights_name_the_file(tmp_path):
    write_tiny_model(tmp_path)
    (tmp_path / "tiny.bin").write_bytes((tmp_path / "tiny.bin").read_bytes()[:40])
    with pytest.raises(TFJSError, match="tiny.json"):
        GraphModel(tmp_path / "tiny.json")


def test_real_movenet_multipose_runs_when_installed():
    path = default_models_dir() / NPM_HUMAN_MODELS / "movenet-multipose.json"
    if not path.is_file():
        pytest.skip(f"{path} is not installed (scripts/fetch_npm_models.sh)")
    out = GraphModel(path)(torch.zeros(1, 128, 160, 3, dtype=torch.int32))
    (value,) = out.values()
    assert value.shape == (1, 6, 56) and torch.isfinite(value).all()
