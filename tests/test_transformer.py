"""c2f.transformer against PyTorch's own attention and a sequence-first re-statement of DETR."""

import pytest
import torch
from torch import nn
from torch.nn import functional as F

from c2f.transformer import LearnedPositionalEncoding, MultiHeadAttention, Transformer

D_MODEL, HEADS = 32, 4


def small_transformer(encoder_layers=2, decoder_layers=2, dropout=0.0):
    torch.manual_seed(0)
    transformer = Transformer(D_MODEL, HEADS, encoder_layers, decoder_layers, feedforward=48, dropout=dropout)
    # Non-trivial LayerNorm and bias values, so that a swapped norm or a missing bias shows.
    with torch.no_grad():
        for name, parameter in transformer.named_parameters():
            if parameter.dim() == 1:
                parameter.copy_(torch.randn_like(parameter) * 0.3 + (1.0 if name.endswith("norm.weight") else 0.0))
    return transformer.eval()


def inputs(batch=2, cells=12, scenes=3):
    generator = torch.Generator().manual_seed(1)
    src = torch.randn(batch, cells, D_MODEL, generator=generator)
    pos = torch.randn(1, cells, D_MODEL, generator=generator)
    query_pos = torch.randn(scenes, D_MODEL, generator=generator)
    return src, pos, query_pos


def torch_attention(ours):
    """An nn.MultiheadAttention (sequence-first, as the authors use it) holding our weights."""
    reference = nn.MultiheadAttention(ours.d_model, ours.heads)
    reference.load_state_dict(ours.state_dict())
    return reference.eval()


def reference_transformer(transformer, src, pos, query_pos):
    """DETR's pre-LN Transformer written out sequence-first with nn.MultiheadAttention.

    Positions go to queries and keys only; tgt starts at zeros; one final LayerNorm per stack.
    """
    src, pos = src.transpose(0, 1), pos.transpose(0, 1).expand(-1, src.shape[0], -1)
    query_pos = query_pos.unsqueeze(1).expand(-1, src.shape[1], -1)

    def feedforward(block, x):
        return block.linear2(F.gelu(block.linear1(x)))

    for layer in transformer.encoder.layers:
        x = layer.self_attn_norm(src)
        src = src + torch_attention(layer.self_attn)(x + pos, x + pos, x)[0]
        src = src + feedforward(layer.feedforward, layer.feedforward_norm(src))
    memory = transformer.encoder.norm(src)
    tgt = torch.zeros_like(query_pos)
    for layer in transformer.decoder.layers:
        x = layer.self_attn_norm(tgt)
        tgt = tgt + torch_attention(layer.self_attn)(x + query_pos, x + query_pos, x)[0]
        x = layer.cross_attn_norm(tgt)
        tgt = tgt + torch_attention(layer.cross_attn)(x + query_pos, memory + pos, memory)[0]
        tgt = tgt + feedforward(layer.feedforward, layer.feedforward_norm(tgt))
    return transformer.decoder.norm(tgt).transpose(0, 1)


def test_attention_matches_nn_multihead_attention_with_the_same_state_dict():
    torch.manual_seed(2)
    ours = MultiHeadAttention(D_MODEL, HEADS).eval()
    with torch.no_grad():
        ours.in_proj_bias.normal_()
        ours.out_proj.bias.normal_()
    reference = nn.MultiheadAttention(D_MODEL, HEADS, batch_first=True).eval()
    reference.load_state_dict(ours.state_dict())  # strict: same names, same shapes
    query, key, value = torch.randn(2, 5, D_MODEL), torch.randn(2, 7, D_MODEL), torch.randn(2, 7, D_MODEL)

    output, mean_weights = ours(query, key, value, attention="mean")
    _, per_head = ours(query, key, value, attention="per_head")
    expected, expected_mean = reference(query, key, value)
    _, expected_per_head = reference(query, key, value, average_attn_weights=False)

    torch.testing.assert_close(output, expected, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(mean_weights, expected_mean, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(per_head, expected_per_head, atol=1e-6, rtol=1e-5)
    assert per_head.shape == (2, HEADS, 5, 7)


def test_transformer_matches_sequence_first_detr_pre_ln():
    transformer = small_transformer()
    src, pos, query_pos = inputs()
    with torch.no_grad():
        ours, weights = transformer(src, pos, query_pos)
        expected = reference_transformer(transformer, src, pos, query_pos)
    assert weights is None
    assert ours.shape == (2, 3, D_MODEL)
    torch.testing.assert_close(ours, expected, atol=1e-5, rtol=1e-5)


def test_positions_reach_queries_and_keys_but_not_values():
    # A variant that also adds the positions to the values must give a different answer.
    transformer = small_transformer(encoder_layers=1, decoder_layers=0)
    layer = transformer.encoder.layers[0]
    src, pos, query_pos = inputs()
    with torch.no_grad():
        ours, _ = transformer(src, pos, query_pos)
        x = layer.self_attn_norm(src)
        wrong = src + layer.self_attn(x + pos, x + pos, x + pos)[0]
        wrong = wrong + layer.feedforward(layer.feedforward_norm(wrong))
        right = src + layer.self_attn(x + pos, x + pos, x)[0]
        right = right + layer.feedforward(layer.feedforward_norm(right))
        memory = transformer.encoder(src, pos)[0]
    torch.testing.assert_close(memory, transformer.encoder.norm(right))
    assert (memory - transformer.encoder.norm(wrong)).abs().max() > 1e-2
    assert ours.shape == (2, 3, D_MODEL)


def test_learned_positional_encoding_is_column_then_row():
    encoding = LearnedPositionalEncoding(D_MODEL)
    height, width = 3, 5
    grid = encoding(height, width)
    assert grid.shape == (height * width, D_MODEL)
    for i in range(height):
        for j in range(width):
            expected = torch.cat([encoding.col_embed.weight[j], encoding.row_embed.weight[i]])
            torch.testing.assert_close(grid[i * width + j], expected, rtol=0, atol=0)
    assert encoding.row_embed.weight.shape == (50, D_MODEL // 2)
    with pytest.raises(ValueError, match="larger than"):
        encoding(51, 4)


@pytest.mark.parametrize("mode", ["mean", "per_head"])
def test_attention_weights_shapes_rows_and_no_effect_on_outputs(mode):
    transformer = small_transformer(encoder_layers=2, decoder_layers=3)
    src, pos, query_pos = inputs(batch=2, cells=12, scenes=3)
    with torch.no_grad():
        plain, _ = transformer(src, pos, query_pos)
        with_weights, weights = transformer(src, pos, query_pos, attention=mode)
    assert torch.equal(plain, with_weights)
    head = (HEADS,) if mode == "per_head" else ()
    assert weights["encoder_self"].shape == (2, 2, *head, 12, 12)
    assert weights["decoder_self"].shape == (2, 3, *head, 3, 3)
    assert weights["decoder_cross"].shape == (2, 3, *head, 3, 12)
    for tensor in weights.values():
        assert (tensor >= 0).all()
        torch.testing.assert_close(tensor.sum(-1), torch.ones(tensor.shape[:-1]))


def test_per_head_weights_average_to_the_mean_weights():
    transformer = small_transformer()
    src, pos, query_pos = inputs()
    with torch.no_grad():
        _, mean = transformer(src, pos, query_pos, attention="mean")
        _, per_head = transformer(src, pos, query_pos, attention="per_head")
    for name in mean:
        torch.testing.assert_close(per_head[name].mean(dim=2), mean[name])


@pytest.mark.parametrize("heads", [4, 3])
def test_training_attention_on_the_cpu_equals_the_fused_kernel_up_to_rounding(heads):
    # training without attention dropout runs softmax and products on the CPU, not the fused
    # kernel: the same function up to rounding (3 heads of 16 scale q by exactly 1/4, 4 heads of
    # 12 by a rounded 1/sqrt(12))
    torch.manual_seed(heads)
    attention = MultiHeadAttention(48, heads, dropout=0.0)
    query, key = torch.randn(2, 7, 48), torch.randn(2, 30, 48)
    trained, _ = attention.train()(query, key, key)
    fused, _ = attention.eval()(query, key, key)
    torch.testing.assert_close(trained, fused, rtol=0, atol=1e-5)


def test_dropout_only_in_training_mode():
    transformer = small_transformer(dropout=0.5)
    src, pos, query_pos = inputs()
    with torch.no_grad():
        first, second = transformer(src, pos, query_pos)[0], transformer(src, pos, query_pos)[0]
        assert torch.equal(first, second)
        transformer.train()
        third, fourth = transformer(src, pos, query_pos)[0], transformer(src, pos, query_pos)[0]
    assert not torch.equal(third, fourth)


def test_attention_dropout_is_its_own_setting():
    torch.manual_seed(0)
    src, pos, query_pos = inputs()
    # Only attention dropout on: training outputs still vary from call to call...
    attention_only = Transformer(D_MODEL, HEADS, 2, 2, feedforward=48, dropout=0.0, attention_dropout=0.5).train()
    assert all(m.dropout == 0.5 for m in attention_only.modules() if isinstance(m, MultiHeadAttention))
    with torch.no_grad():
        assert not torch.equal(attention_only(src, pos, query_pos)[0], attention_only(src, pos, query_pos)[0])
    # ...and with it off (and no other dropout) they repeat exactly.
    without = Transformer(D_MODEL, HEADS, 2, 2, feedforward=48, dropout=0.0, attention_dropout=0.0).train()
    with torch.no_grad():
        assert torch.equal(without(src, pos, query_pos)[0], without(src, pos, query_pos)[0])
    # None follows dropout, as DETR does.
    following = Transformer(D_MODEL, HEADS, 1, 1, feedforward=48, dropout=0.3)
    assert {m.dropout for m in following.modules() if isinstance(m, MultiHeadAttention)} == {0.3}


def test_gradients_reach_every_parameter_that_can_matter():
    transformer = small_transformer().train()
    src, pos, query_pos = inputs()
    src.requires_grad_(True)
    output, _ = transformer(src, pos, query_pos)
    output.square().sum().backward()
    # tgt starts at zeros, so every scene slot enters the first decoder self-attention as the same
    # vector (LayerNorm of a constant vector is 0 * weight + bias): the attention weights cannot
    # matter, as all values are equal. Its query/key projections and that norm's scale never get
    # a gradient (as in DETR); the value projection does.
    for name, parameter in transformer.named_parameters():
        gradient = parameter.grad
        assert gradient is not None, name
        if name == "decoder.layers.0.self_attn_norm.weight":
            assert gradient.abs().max() == 0
            continue
        if name.startswith("decoder.layers.0.self_attn.in_proj"):
            # (zero up to rounding: the equal scores are not bit-equal after the projections)
            assert gradient[: 2 * D_MODEL].abs().max() <= 1e-4 * gradient[2 * D_MODEL :].abs().max(), name
            gradient = gradient[2 * D_MODEL :]
        assert gradient.abs().max() > 0, name
    assert src.grad.abs().max() > 0


def test_zero_layers_still_normalise():
    transformer = small_transformer(encoder_layers=0, decoder_layers=1)
    src, pos, query_pos = inputs()
    with torch.no_grad():
        memory, _ = transformer.encoder(src, pos)
        _, weights = transformer(src, pos, query_pos, attention="mean")
    torch.testing.assert_close(memory, transformer.encoder.norm(src))
    assert weights["encoder_self"].shape == (2, 0)


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="divisible"):
        MultiHeadAttention(30, 4)
    with pytest.raises(ValueError, match="attention"):
        small_transformer()(*inputs(), attention="max")


def test_cpu_dropout_keeps_each_element_with_its_stated_probability_and_scales_by_its_inverse():
    from c2f.transformer import MASK_LEVELS, dropout

    torch.manual_seed(0)
    x = torch.rand(400, 1000) + 0.5  # no zeros of its own
    for p in (0.1, 0.3, 0.5):
        kept_levels = round((1 - p) * MASK_LEVELS)
        keep = kept_levels / MASK_LEVELS
        assert abs(keep - (1 - p)) <= 0.5 / MASK_LEVELS
        y = dropout(x, p, True)
        kept = y != 0
        # the survivors are the input times 1 / keep, exactly as F.dropout scales them
        torch.testing.assert_close(y[kept], x[kept] * (MASK_LEVELS / kept_levels), rtol=1e-6, atol=0)
        # the kept share within 5 standard deviations of a binomial's of 400,000 draws
        share = kept.double().mean().item()
        assert abs(share - keep) < 5 * (keep * (1 - keep) / x.numel()) ** 0.5, (p, share)
        # each row and each column drops on its own: no lane of the 64-bit draws is stuck
        for lane in range(4):
            lane_share = kept.reshape(-1, 4)[:, lane].double().mean().item()
            assert abs(lane_share - keep) < 5 * (keep * (1 - keep) / (x.numel() / 4)) ** 0.5, (p, lane, lane_share)


def test_cpu_dropout_repeats_with_the_seed_and_sends_gradients_through_the_kept_elements_only():
    from c2f.transformer import dropout

    x = (torch.rand(64, 33) + 0.5).requires_grad_()  # a size that is not a multiple of four
    torch.manual_seed(3)
    first = dropout(x, 0.25, True)
    torch.manual_seed(3)
    second = dropout(x, 0.25, True)
    assert torch.equal(first, second)
    first.sum().backward()
    torch.testing.assert_close(x.grad, first.detach() / x.detach(), rtol=1e-5, atol=1e-6)
    assert torch.equal(dropout(x, 0.25, False), x) and torch.equal(dropout(x, 0.0, True), x)
    assert torch.equal(dropout(x, 1.0, True), torch.zeros_like(x))


def test_cpu_dropout_mask_is_bit_for_bit_the_where_of_its_draws():
    from c2f.transformer import MASK_LEVELS, dropout

    x = torch.rand(7, 5, 11) + 0.5
    kept_levels = round(0.9 * MASK_LEVELS)
    torch.manual_seed(11)
    words = torch.empty((x.numel() + 3) // 4, dtype=torch.int64).random_(-(2**63), 2**63 - 1)
    kept = words.view(torch.int16)[: x.numel()].view(x.shape) < kept_levels - MASK_LEVELS // 2
    torch.manual_seed(11)
    assert torch.equal(dropout(x, 0.1, True), x * torch.where(kept, MASK_LEVELS / kept_levels, 0.0))
