"""SAM ViT-H: the released key layout, the predictor's pre- and postprocessing, the prompt encoder
and mask decoder against formulas written out independently, and segment() end to end (tiny)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from helpers.checkpoints import manifest, state_dict_from_manifest, write_checkpoint
from tram_engine.models.checkpoint import CheckpointError, check_checkpoint
from tram_engine.people.paper.sam import (
    PIXEL_MEAN,
    PIXEL_STD,
    SamConfig,
    SamModel,
    SamSegmenter,
    build_sam,
    longest_side_shape,
    pil_bilinear_resize,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")
TINY = SamConfig.tiny()


def tiny_model(seed: int = 0, std: float = 0.5) -> SamModel:
    torch.manual_seed(seed)
    model = build_sam(TINY).eval()
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in model.parameters():   # zero-initialised tables and embeddings would hide mistakes
            p.add_(torch.randn(p.shape, generator=generator) * std)
    return model


@pytest.fixture(scope="module")
def official_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sam") / "sam_vit_h_4b8939.pth"
    return write_checkpoint(path, state_dict_from_manifest("sam_vit_h"), entry=None)


# -- checkpoint layout ---------------------------------------------------------------------------

def test_every_released_key_loads_strictly(official_file):
    report = check_checkpoint(official_file, "sam")
    assert report.ok, report.format()
    assert report.matched == len(manifest("sam_vit_h")["keys"]) == 594
    assert not report.ignored


def test_the_loader_takes_the_files_values_and_keeps_pixel_statistics_out_of_it(official_file):
    segmenter = SamSegmenter.from_checkpoint(official_file)
    state = torch.load(official_file, weights_only=True)
    own = segmenter.model.state_dict()
    for name in ("image_encoder.blocks.31.mlp.lin2.weight", "image_encoder.blocks.7.attn.rel_pos_h",
                 "prompt_encoder.pe_layer.positional_encoding_gaussian_matrix", "mask_decoder.mask_tokens.weight"):
        assert torch.equal(own[name], state[name])
    assert not any("pixel" in name for name in own)
    assert segmenter.model.image_encoder.blocks[7].window_size == 0
    assert segmenter.model.image_encoder.blocks[6].window_size == 14


def test_missing_misshaped_and_unexpected_keys_are_named(tmp_path):
    state = state_dict_from_manifest("sam_vit_h")
    del state["mask_decoder.iou_token.weight"]
    state["image_encoder.blocks.7.attn.rel_pos_h"] = torch.zeros(27, 80)   # a windowed table in a global block
    state["pixel_mean"] = torch.zeros(3, 1, 1)                             # never in the released file
    path = write_checkpoint(tmp_path / "bad_sam.pth", state, entry=None)
    with pytest.raises(CheckpointError) as raised:
        SamSegmenter.from_checkpoint(path)
    message = str(raised.value)
    assert "bad_sam.pth" in message
    assert "mask_decoder.iou_token.weight" in message
    assert "image_encoder.blocks.7.attn.rel_pos_h: file [27, 80] vs module [127, 80]" in message
    assert "pixel_mean" in message


def test_a_wrapped_file_is_refused(tmp_path):
    path = write_checkpoint(tmp_path / "wrapped.pth", state_dict_from_manifest("sam_vit_h"), entry="model")
    assert not check_checkpoint(path, "sam").ok


# -- preprocessing -------------------------------------------------------------------------------

@pytest.mark.parametrize("hw, expected", [((1080, 1920), (576, 1024)), ((480, 640), (768, 1024)),
                                          ((333, 500), (682, 1024)), ((1920, 1080), (1024, 576)),
                                          ((1024, 1024), (1024, 1024)), ((7, 5), (1024, 731))])
def test_longest_side_shape_rounds_half_up(hw, expected):
    assert longest_side_shape(*hw, 1024) == expected


def test_pil_bilinear_by_hand():
    # 4 -> 2: each output's triangle spans 2 source pixels, weights (3, 3, 1) / 7 and (1, 3, 3) / 7
    row = torch.tensor([[0, 70, 140, 210]], dtype=torch.uint8)
    assert pil_bilinear_resize(row, (1, 2)).tolist() == [[50, 160]]
    # 2 -> 4 upsampling: plain interpolation at pixel centres, edges clamped
    row = torch.tensor([[0, 100]], dtype=torch.uint8)
    assert pil_bilinear_resize(row, (1, 4)).tolist() == [[0, 25, 75, 100]]
    flat = torch.full((9, 13, 3), 77, dtype=torch.uint8)
    assert torch.all(pil_bilinear_resize(flat, (5, 24)) == 77)


@pytest.mark.parametrize("hw, size", [((37, 53), (20, 29)), ((20, 30), (61, 91)), ((90, 160), (27, 48)),
                                      ((45, 31), (1024 // 16, 44))])
def test_pil_bilinear_matches_pillow(hw, size):
    Image = pytest.importorskip("PIL.Image")
    image = np.random.default_rng(sum(hw)).integers(0, 256, (*hw, 3), dtype=np.uint8)
    image[:3] = 255                                 # saturated rows exercise the clipping
    expected = np.asarray(Image.fromarray(image).resize(size[::-1], Image.BILINEAR))
    np.testing.assert_array_equal(pil_bilinear_resize(torch.from_numpy(image), size).numpy(), expected)


def test_preprocess_normalises_then_pads_with_zeros():
    model = build_sam(TINY)
    image = torch.from_numpy(np.random.default_rng(1).integers(0, 256, (3, 27, 48), dtype=np.uint8))
    out = model.preprocess(image)
    assert out.shape == (1, 3, 48, 48)
    for c in range(3):
        expected = (image[c].double().numpy() - PIXEL_MEAN[c]) / PIXEL_STD[c]
        np.testing.assert_allclose(out[0, c, :27].numpy(), expected, rtol=1e-6, atol=1e-5)
    assert torch.all(out[0, :, 27:] == 0)


# -- prompt encoder ------------------------------------------------------------------------------

def test_box_embedding_is_the_fourier_encoding_of_both_corner_centres():
    model = tiny_model(2)
    pe = model.prompt_encoder
    G = pe.pe_layer.positional_encoding_gaussian_matrix.double().numpy()
    corner_embeddings = [pe.point_embeddings[i].weight.detach().double().numpy()[0] for i in (2, 3)]
    boxes = np.array([[0.0, 0.0, 47.0, 47.0], [3.25, 10.0, 20.5, 33.0]])
    out = pe.embed_boxes(torch.tensor(boxes, dtype=torch.float32)).detach().double().numpy()
    assert out.shape == (2, 2, TINY.prompt_dim)
    for n, box in enumerate(boxes):
        for corner in range(2):
            x, y = box[2 * corner:2 * corner + 2]
            unit = np.array([(x + 0.5) / TINY.img_size, (y + 0.5) / TINY.img_size])
            angles = 2 * math.pi * ((2 * unit - 1) @ G)
            expected = np.concatenate([np.sin(angles), np.cos(angles)]) + corner_embeddings[corner]
            np.testing.assert_allclose(out[n, corner], expected, rtol=1e-5, atol=1e-5)


def test_dense_positional_encoding_and_no_mask_embedding():
    model = tiny_model(3)
    pe = model.prompt_encoder
    G = pe.pe_layer.positional_encoding_gaussian_matrix.double().numpy()
    g = TINY.grid
    dense_pe = pe.dense_pe().detach().double().numpy()
    assert dense_pe.shape == (1, TINY.prompt_dim, g, g)
    for row in range(g):
        for col in range(g):
            unit = np.array([(col + 0.5) / g, (row + 0.5) / g])          # x first, then y
            angles = 2 * math.pi * ((2 * unit - 1) @ G)
            np.testing.assert_allclose(dense_pe[0, :, row, col], np.concatenate([np.sin(angles), np.cos(angles)]),
                                       rtol=1e-5, atol=1e-5)
    dense = pe.dense_embedding(3)
    assert dense.shape == (3, TINY.prompt_dim, g, g)
    torch.testing.assert_close(dense[2, :, 4, 1], pe.no_mask_embed.weight[0])


# -- mask decoder --------------------------------------------------------------------------------

def naive_attention(attn, q, k, v, heads):
    """One sample: project, split the heads by hand, softmax(q k^T / sqrt(d)) v, join, project."""
    def lin(layer, x):
        return x @ layer.weight.T + layer.bias

    Q, K, V = lin(attn.q_proj, q), lin(attn.k_proj, k), lin(attn.v_proj, v)
    d = Q.shape[1] // heads
    out = torch.cat([torch.softmax(Q[:, h * d:(h + 1) * d] @ K[:, h * d:(h + 1) * d].T / math.sqrt(d), dim=1)
                     @ V[:, h * d:(h + 1) * d] for h in range(heads)], dim=1)
    return lin(attn.out_proj, out)


def gelu(x):
    return 0.5 * x * (1 + torch.erf(x / math.sqrt(2)))


def naive_decoder(decoder, image, image_pe, sparse, dense, heads):
    """The mask decoder for one prompt, from the description in the SAM paper's appendix: output
    tokens [IoU, 4 masks] + prompt tokens; per layer self-attention (no PE and no residual in the
    first), token->image, MLP, image->token, each followed by a LayerNorm; a final token->image."""
    def norm(x, layer):
        return torch.nn.functional.layer_norm(x, x.shape[-1:], layer.weight, layer.bias, 1e-5)

    def mlp(x, layers, act):
        for i, layer in enumerate(layers):
            x = x @ layer.weight.T + layer.bias
            if i < len(layers) - 1:
                x = act(x)
        return x

    C, h, w = image.shape
    prompt = torch.cat([decoder.iou_token.weight, decoder.mask_tokens.weight, sparse])
    img = (image + dense).reshape(C, h * w).T
    pos = image_pe.reshape(C, h * w).T
    tokens = prompt
    for i, layer in enumerate(decoder.transformer.layers):
        if i == 0:
            tokens = naive_attention(layer.self_attn, tokens, tokens, tokens, heads)
        else:
            tokens = tokens + naive_attention(layer.self_attn, tokens + prompt, tokens + prompt, tokens, heads)
        tokens = norm(tokens, layer.norm1)
        tokens = norm(tokens + naive_attention(layer.cross_attn_token_to_image, tokens + prompt, img + pos, img,
                                               heads), layer.norm2)
        tokens = norm(tokens + mlp(tokens, [layer.mlp.lin1, layer.mlp.lin2], torch.relu), layer.norm3)
        img = norm(img + naive_attention(layer.cross_attn_image_to_token, img + pos, tokens + prompt, tokens, heads),
                   layer.norm4)
    final = decoder.transformer
    tokens = norm(tokens + naive_attention(final.final_attn_token_to_image, tokens + prompt, img + pos, img, heads),
                  final.norm_final_attn)
    conv1, norm2d, _, conv2, _ = decoder.output_upscaling
    up = torch.nn.functional.conv_transpose2d(img.T.reshape(1, C, h, w), conv1.weight, conv1.bias, stride=2)
    mean = up.mean(1, keepdim=True)
    up = (up - mean) / torch.sqrt(((up - mean) ** 2).mean(1, keepdim=True) + 1e-6)
    up = gelu(up * norm2d.weight[:, None, None] + norm2d.bias[:, None, None])
    up = gelu(torch.nn.functional.conv_transpose2d(up, conv2.weight, conv2.bias, stride=2))[0]
    masks = torch.stack([mlp(tokens[1 + i], list(decoder.output_hypernetworks_mlps[i].layers), torch.relu)
                         @ up.reshape(up.shape[0], -1) for i in range(4)]).reshape(4, *up.shape[1:])
    return masks, mlp(tokens[0], list(decoder.iou_prediction_head.layers), torch.relu)


def test_mask_decoder_against_the_written_out_decoder():
    model = tiny_model(4, std=0.3).double()
    g = TINY.grid
    image = torch.randn(1, TINY.prompt_dim, g, g, generator=torch.Generator().manual_seed(5), dtype=torch.float64)
    boxes = torch.tensor([[2.0, 3.0, 30.0, 40.0], [10.0, 0.0, 47.0, 20.0], [0.0, 0.0, 5.0, 5.0]])
    sparse = model.prompt_encoder.embed_boxes(boxes).double()
    dense = model.prompt_encoder.dense_embedding(3)
    image_pe = model.prompt_encoder.dense_pe().double()
    with torch.no_grad():
        masks, iou = model.mask_decoder(image, image_pe, sparse, dense)
        assert masks.shape == (3, 4, 4 * g, 4 * g) and iou.shape == (3, 4)
        for n in range(3):
            expected_masks, expected_iou = naive_decoder(model.mask_decoder, image[0], image_pe[0], sparse[n],
                                                         dense[n], TINY.decoder_heads)
            torch.testing.assert_close(masks[n], expected_masks, rtol=1e-9, atol=1e-9)
            torch.testing.assert_close(iou[n], expected_iou, rtol=1e-9, atol=1e-9)
        single = model.low_res_masks(image, boxes)
    assert single.shape == (3, 1, 4 * g, 4 * g)
    torch.testing.assert_close(single, masks[:, :1])


def test_the_single_mask_is_the_first_mask_tokens():
    model = tiny_model(6)
    image = torch.randn(1, TINY.prompt_dim, TINY.grid, TINY.grid, generator=torch.Generator().manual_seed(7))
    boxes = torch.tensor([[2.0, 3.0, 30.0, 40.0]])
    with torch.no_grad():
        for i in (1, 2, 3):   # the multimask tokens' hypernetworks do not matter
            model.mask_decoder.output_hypernetworks_mlps[i].layers[-1].weight.zero_()
            model.mask_decoder.output_hypernetworks_mlps[i].layers[-1].bias.zero_()
        assert model.low_res_masks(image, boxes).abs().min() >= 0 and model.low_res_masks(image, boxes).abs().max() > 0
        model.mask_decoder.output_hypernetworks_mlps[0].layers[-1].weight.zero_()
        model.mask_decoder.output_hypernetworks_mlps[0].layers[-1].bias.zero_()
        assert torch.all(model.low_res_masks(image, boxes) == 0)


# -- segment end to end --------------------------------------------------------------------------

def test_segment_is_the_predictor_pipeline_at_the_source_size():
    model = tiny_model(8)
    segmenter = SamSegmenter(model)
    rgb = np.random.default_rng(9).integers(0, 256, (30, 50, 3), dtype=np.uint8)
    boxes = np.array([[1, 2, 20, 25], [10.5, 5, 49, 29], [30, 0, 45, 12]], np.float32)
    masks = segmenter.segment(rgb, boxes)
    assert masks.shape == (3, 30, 50) and masks.dtype == bool

    # the same steps in the predictor's order, written out: resize (29 x 48), normalise, pad,
    # boxes times (48/50, 29/30), logits to 48 x 48, crop, to 30 x 50, > 0
    h, w = 29, 48
    resized = pil_bilinear_resize(torch.from_numpy(rgb), (h, w)).permute(2, 0, 1).float()
    x = (resized - torch.tensor(PIXEL_MEAN)[:, None, None]) / torch.tensor(PIXEL_STD)[:, None, None]
    x = torch.nn.functional.pad(x, (0, 48 - w, 0, 48 - h))[None]
    scaled = torch.from_numpy(boxes) * torch.tensor([w / 50, h / 30, w / 50, h / 30])
    with torch.no_grad():
        low = model.low_res_masks(model.image_encoder(x), scaled)
    up = torch.nn.functional.interpolate(low, (48, 48), mode="bilinear", align_corners=False)[..., :h, :w]
    expected = torch.nn.functional.interpolate(up, (30, 50), mode="bilinear", align_corners=False)[:, 0] > 0
    np.testing.assert_array_equal(masks, expected.numpy())
    assert 0 < masks.mean() < 1


def test_boxes_are_scaled_per_axis_into_the_resized_frame():
    model = tiny_model(11)
    seen = []
    low_res_masks = model.low_res_masks
    model.low_res_masks = lambda embedding, boxes: seen.append(boxes) or low_res_masks(embedding, boxes)
    rgb = np.zeros((7, 50, 3), np.uint8)         # resized to 7 x 48: x scaled by 0.96, y by 1
    boxes = np.array([[10, 1, 40, 6], [0, 0, 50, 7]], np.float32)
    assert SamSegmenter(model).segment(rgb, boxes).shape == (2, 7, 50)
    np.testing.assert_allclose(seen[0].numpy(), boxes * np.array([0.96, 1, 0.96, 1], np.float32), rtol=1e-6)


def test_segment_handles_no_boxes_bad_input_and_bf16():
    segmenter = SamSegmenter(tiny_model(10))
    rgb = np.zeros((20, 16, 3), np.uint8)
    assert segmenter.segment(rgb, np.zeros((0, 4))).shape == (0, 20, 16)
    with pytest.raises(ValueError, match="uint8 RGB"):
        segmenter.segment(rgb.astype(np.float32), np.zeros((1, 4)))
    with pytest.raises(ValueError, match="precision"):
        SamSegmenter(tiny_model(10), precision="int8")
    half = SamSegmenter(tiny_model(10), precision="bf16").segment(rgb, np.array([[2, 2, 12, 15]]))
    assert half.shape == (1, 20, 16) and half.dtype == bool
