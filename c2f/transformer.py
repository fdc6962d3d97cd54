"""The DETR-style Transformer each branch of c2f-MS-Transformer runs, and its positional encoding.

Each branch turns a backbone feature map into one embedding per scene. The *encoder* lets every
cell attend to every other cell; the *decoder* starts from zeros, one slot per scene, and each
slot looks at the encoded cells through a learned *scene query*, added to it as a positional
encoding (DETR's object queries): slot i asks "what does the image say about scene i?". Layers
are pre-LayerNorm, so the encoder and the decoder each end with one LayerNorm. Positional
encodings go into queries and keys, never values: where a cell is decides who it listens to,
what it passes on is its content. Since the decoder starts from zeros, all slots enter the first
decoder self-attention as one vector: that attention is a learned constant (as in DETR).

Deviations from the authors' code (none changes the outputs for the same weights):

- Batch-first ``(B, N, d)`` tensors, and our own :class:`MultiHeadAttention` on
  ``F.scaled_dot_product_attention`` (fused where a kernel exists) with the parameters and
  names of ``nn.MultiheadAttention``, so their weights load unchanged.
- Attention weights only when asked for, as an extra product beside the fused kernel (outputs
  bit-identical), taken before attention dropout (``nn.MultiheadAttention``: after).
- Dropout (:func:`dropout`) draws its mask from 16 random bits per element on the CPU, about
  four times cheaper than ``torch.bernoulli_`` there; a weight is kept with probability
  ``round(keep·2^16) / 2^16`` (within 2^-17 of ``1 - p``) and scaled by its inverse. Other
  devices use ``F.dropout``. Training on the CPU runs attention as softmax, (mask) and product,
  with or without attention dropout: faster there than the fused kernel at c2f's sizes (the
  ``bench`` preset's 196-token encoder: forward and backward 12.8 against 14.7 ms), equal to it
  up to float rounding.
- No padding masks (theirs are all False for equal-sized images); module names say what they are
  (``cross_attn``, ``self_attn_norm``, ...: ``c2f.official`` maps the keys); the 2-D learned
  positional encoding lives here, not in the backbone wrapper.
"""

import math

import torch
from torch import nn
from torch.nn import functional as F

ATTENTION_MODES = (None, "mean", "per_head")
# dropout's mask: each element kept when a random 16-bit integer is below round(keep * 2^16)
MASK_LEVELS = 1 << 16


def dropout(x, p: float, training: bool):
    """``F.dropout(x, p, training)``: each element zeroed with probability p, the rest scaled by
    1 / keep, so the expectation is unchanged (see the module docstring for the CPU mask)."""
    if not training or p == 0:
        return x
    if x.device.type != "cpu" or p >= 1:
        return F.dropout(x, p, training)
    kept_levels = round((1 - p) * MASK_LEVELS)
    # four 16-bit draws from each 64-bit one: the generator's cost, not bernoulli_'s, sets the time
    words = torch.empty((x.numel() + 3) // 4, dtype=torch.int64).random_(-(2**63), 2**63 - 1)
    kept = words.view(torch.int16)[: x.numel()].view(x.shape) < kept_levels - MASK_LEVELS // 2
    # 1 / keep or 0, bit for bit torch.where(kept, 1 / keep, 0.0): the bools' bytes converted and
    # scaled, whose CPU loops are vectorised (a 16x4x144x144 mask 0.3 ms, torch.where's 1.4 ms)
    mask = kept.view(torch.uint8).to(x.dtype).mul_(MASK_LEVELS / kept_levels)
    return x * mask


class Dropout(nn.Module):
    """``nn.Dropout`` on :func:`dropout` (no parameters: state dicts are unchanged)."""

    def __init__(self, p: float):
        super().__init__()
        self.p = p

    def forward(self, x):
        return dropout(x, self.p, self.training)

    def extra_repr(self):
        return f"p={self.p}"


def with_pos_embed(tensor, pos):
    """Add a positional encoding when there is one (DETR's helper of the same name)."""
    return tensor if pos is None else tensor + pos


def _check_attention_mode(attention):
    if attention not in ATTENTION_MODES:
        raise ValueError(f"attention must be one of {ATTENTION_MODES}, got {attention!r}")


class LearnedPositionalEncoding(nn.Module):
    """A learned 2-D positional encoding: cell (row i, column j) -> ``[col_embed[j]; row_embed[i]]``.

    Two tables of ``max_size`` × d/2 (50 in the authors' code: enough for a 400-pixel side at
    stride 8). Each half of the d-vector says one coordinate, so d must be even. The authors share
    one encoding between both branches; so does :class:`c2f.model.C2FMSTransformer`.
    """

    def __init__(self, d_model, max_size=50):
        super().__init__()
        if d_model % 2:
            raise ValueError(f"d_model must be even for a 2-D positional encoding, got {d_model}")
        self.max_size = max_size
        self.row_embed = nn.Embedding(max_size, d_model // 2)
        self.col_embed = nn.Embedding(max_size, d_model // 2)
        nn.init.uniform_(self.row_embed.weight)
        nn.init.uniform_(self.col_embed.weight)

    def forward(self, height, width):
        """(height * width, d): one row per cell in row-major order (what ``flatten(2)`` gives)."""
        if height > self.max_size or width > self.max_size:
            raise ValueError(
                f"feature map {height}x{width} is larger than the positional encoding's "
                f"{self.max_size}x{self.max_size} table; use smaller images"
            )
        device = self.row_embed.weight.device
        columns = self.col_embed(torch.arange(width, device=device))  # (W, d/2)
        rows = self.row_embed(torch.arange(height, device=device))  # (H, d/2)
        grid = torch.cat(
            [columns.unsqueeze(0).expand(height, width, -1), rows.unsqueeze(1).expand(height, width, -1)],
            dim=-1,
        )
        return grid.reshape(height * width, -1)


class MultiHeadAttention(nn.Module):
    """Multi-head attention with ``nn.MultiheadAttention``'s parameters, on the fused kernel.

    ``in_proj_weight`` stacks the query, key and value projections (3d × d), as PyTorch does, so
    a state dict of ``nn.MultiheadAttention`` loads as is. Inputs are batch-first.
    """

    def __init__(self, d_model, heads, dropout=0.0):
        super().__init__()
        if d_model % heads:
            raise ValueError(f"d_model {d_model} is not divisible by {heads} heads")
        self.d_model = d_model
        self.heads = heads
        self.dropout = dropout
        self.in_proj_weight = nn.Parameter(torch.empty(3 * d_model, d_model))
        self.in_proj_bias = nn.Parameter(torch.zeros(3 * d_model))
        self.out_proj = nn.Linear(d_model, d_model)
        # nn.MultiheadAttention's initialisation.
        nn.init.xavier_uniform_(self.in_proj_weight)
        nn.init.zeros_(self.out_proj.bias)

    def _split_heads(self, x):
        batch, length, _ = x.shape
        return x.reshape(batch, length, self.heads, self.d_model // self.heads).transpose(1, 2)

    def forward(self, query, key, value, attention=None):
        """(B, Nq, d), (B, Nk, d), (B, Nk, d) -> (B, Nq, d) and the weights (or None).

        ``attention``: None, "mean" (B, Nq, Nk) averaged over heads, or "per_head" (B, H, Nq, Nk).
        """
        d = self.d_model
        if query is key:
            # Self-attention: queries and keys are the same tokens, one matrix product for both.
            q, k = F.linear(query, self.in_proj_weight[: 2 * d], self.in_proj_bias[: 2 * d]).chunk(2, dim=-1)
        else:
            q = F.linear(query, self.in_proj_weight[:d], self.in_proj_bias[:d])
            k = F.linear(key, self.in_proj_weight[d : 2 * d], self.in_proj_bias[d : 2 * d])
        v = F.linear(value, self.in_proj_weight[2 * d :], self.in_proj_bias[2 * d :])
        q, k, v = self._split_heads(q), self._split_heads(k), self._split_heads(v)
        if self.training and (self.dropout > 0 or q.device.type == "cpu"):
            # Materialised: attention dropout needs the weights, and on the CPU the three products
            # beat the fused kernel's forward and backward at these sizes (README, "Speed"). The
            # scale goes on q, the smaller tensor (exact for a head width of 4^n: 16, 64).
            weights = torch.softmax((q / math.sqrt(q.shape[-1])) @ k.transpose(-2, -1), dim=-1)
            attended = dropout(weights, self.dropout, True) @ v
        else:
            attended = F.scaled_dot_product_attention(q, k, v)
        batch, _, length, _ = attended.shape
        output = self.out_proj(attended.transpose(1, 2).reshape(batch, length, self.d_model))
        weights = None
        if attention is not None:
            # Computed beside the fused kernel, from the same q and k: the output is untouched.
            weights = torch.softmax(q @ k.transpose(-2, -1) / math.sqrt(q.shape[-1]), dim=-1)
            if attention == "mean":
                weights = weights.mean(dim=1)
        return output, weights


class FeedForward(nn.Module):
    """Linear -> GELU -> dropout -> Linear, applied to every token on its own."""

    def __init__(self, d_model, hidden, dropout):
        super().__init__()
        self.linear1 = nn.Linear(d_model, hidden)
        self.dropout = Dropout(dropout)
        self.linear2 = nn.Linear(hidden, d_model)

    def forward(self, x):
        return self.linear2(self.dropout(F.gelu(self.linear1(x))))


class EncoderLayer(nn.Module):
    """Pre-LN self-attention over the feature-map cells, then a feed-forward, both residual."""

    def __init__(self, d_model, heads, feedforward, dropout, attention_dropout):
        super().__init__()
        self.self_attn = MultiHeadAttention(d_model, heads, attention_dropout)
        self.self_attn_norm = nn.LayerNorm(d_model)
        self.self_attn_dropout = Dropout(dropout)
        self.feedforward = FeedForward(d_model, feedforward, dropout)
        self.feedforward_norm = nn.LayerNorm(d_model)
        self.feedforward_dropout = Dropout(dropout)

    def forward(self, src, pos, attention=None):
        x = self.self_attn_norm(src)
        query = key = with_pos_embed(x, pos)
        attended, weights = self.self_attn(query, key, x, attention)
        src = src + self.self_attn_dropout(attended)
        src = src + self.feedforward_dropout(self.feedforward(self.feedforward_norm(src)))
        return src, weights


class DecoderLayer(nn.Module):
    """Pre-LN self-attention among the scene slots, cross-attention to the cells, feed-forward."""

    def __init__(self, d_model, heads, feedforward, dropout, attention_dropout):
        super().__init__()
        self.self_attn = MultiHeadAttention(d_model, heads, attention_dropout)
        self.self_attn_norm = nn.LayerNorm(d_model)
        self.self_attn_dropout = Dropout(dropout)
        self.cross_attn = MultiHeadAttention(d_model, heads, attention_dropout)
        self.cross_attn_norm = nn.LayerNorm(d_model)
        self.cross_attn_dropout = Dropout(dropout)
        self.feedforward = FeedForward(d_model, feedforward, dropout)
        self.feedforward_norm = nn.LayerNorm(d_model)
        self.feedforward_dropout = Dropout(dropout)

    def forward(self, tgt, memory, pos, query_pos, attention=None):
        x = self.self_attn_norm(tgt)
        query = key = with_pos_embed(x, query_pos)
        attended, self_weights = self.self_attn(query, key, x, attention)
        tgt = tgt + self.self_attn_dropout(attended)
        x = self.cross_attn_norm(tgt)
        attended, cross_weights = self.cross_attn(
            with_pos_embed(x, query_pos), with_pos_embed(memory, pos), memory, attention
        )
        tgt = tgt + self.cross_attn_dropout(attended)
        tgt = tgt + self.feedforward_dropout(self.feedforward(self.feedforward_norm(tgt)))
        return tgt, self_weights, cross_weights


def _stack_layers(weights, batch, reference):
    """Per-layer weights -> one tensor with the layer axis second; an empty axis for 0 layers."""
    if weights:
        return torch.stack(weights, dim=1)
    return reference.new_zeros((batch, 0))


class Encoder(nn.Module):
    """A stack of encoder layers and the final LayerNorm that pre-LN needs."""

    def __init__(self, layers, d_model, heads, feedforward, dropout, attention_dropout):
        super().__init__()
        self.layers = nn.ModuleList(
            EncoderLayer(d_model, heads, feedforward, dropout, attention_dropout) for _ in range(layers)
        )
        self.norm = nn.LayerNorm(d_model)

    def forward(self, src, pos, attention=None):
        weights = []
        for layer in self.layers:
            src, layer_weights = layer(src, pos, attention)
            weights.append(layer_weights)
        return self.norm(src), weights if attention else None


class Decoder(nn.Module):
    """A stack of decoder layers and the final LayerNorm."""

    def __init__(self, layers, d_model, heads, feedforward, dropout, attention_dropout):
        super().__init__()
        self.layers = nn.ModuleList(
            DecoderLayer(d_model, heads, feedforward, dropout, attention_dropout) for _ in range(layers)
        )
        self.norm = nn.LayerNorm(d_model)

    def forward(self, tgt, memory, pos, query_pos, attention=None):
        self_weights, cross_weights = [], []
        for layer in self.layers:
            tgt, layer_self, layer_cross = layer(tgt, memory, pos, query_pos, attention)
            self_weights.append(layer_self)
            cross_weights.append(layer_cross)
        return self.norm(tgt), (self_weights, cross_weights) if attention else None


class Transformer(nn.Module):
    """Encoder over feature-map cells + decoder with one learned query per scene.

    ``forward(src, pos, query_pos)``: ``src`` (B, N, d) the projected feature-map cells, ``pos``
    (B or 1, N, d) their positional encoding, ``query_pos`` (S, d) or (B, S, d) the scene
    queries. Returns (B, S, d), one embedding per scene, and the attention weights when asked
    (``attention="mean"`` or ``"per_head"``): a dict of tensors with the layer axis second,
    ``encoder_self`` (B, L, N, N), ``decoder_self`` (B, L, S, S), ``decoder_cross`` (B, L, S, N),
    with a head axis after the layer axis for "per_head".

    ``attention_dropout`` (None: ``dropout``, as DETR and the authors) drops attention weights
    in training. On a CPU it is the dearest part of a training step: the fused kernel cannot
    drop, so PyTorch falls back to materialising B·H·N·N weights and drawing as many random
    numbers (``python -m c2f bench train`` measures what it costs).
    """

    def __init__(
        self,
        d_model=256,
        heads=8,
        encoder_layers=6,
        decoder_layers=6,
        feedforward=256,
        dropout=0.1,
        attention_dropout=None,
    ):
        super().__init__()
        self.d_model = d_model
        self.heads = heads
        attention_dropout = dropout if attention_dropout is None else attention_dropout
        self.encoder = Encoder(encoder_layers, d_model, heads, feedforward, dropout, attention_dropout)
        self.decoder = Decoder(decoder_layers, d_model, heads, feedforward, dropout, attention_dropout)
        self._reset_parameters()

    def _reset_parameters(self):
        # DETR (and the authors) initialise every matrix of the Transformer Xavier-uniform.
        for parameter in self.parameters():
            if parameter.dim() > 1:
                nn.init.xavier_uniform_(parameter)

    def forward(self, src, pos, query_pos, attention=None):
        _check_attention_mode(attention)
        batch = src.shape[0]
        if query_pos.dim() == 2:
            query_pos = query_pos.unsqueeze(0).expand(batch, -1, -1)
        memory, encoder_weights = self.encoder(src, pos, attention)
        tgt = torch.zeros_like(query_pos)
        output, decoder_weights = self.decoder(tgt, memory, pos, query_pos, attention)
        if attention is None:
            return output, None
        decoder_self, decoder_cross = decoder_weights
        weights = {
            "encoder_self": _stack_layers(encoder_weights, batch, src),
            "decoder_self": _stack_layers(decoder_self, batch, src),
            "decoder_cross": _stack_layers(decoder_cross, batch, src),
        }
        return output, weights
