"""Pre-norm transformer encoder as torch.nn.TransformerEncoder(norm_first=True, activation="gelu").

Per layer: x = x + Drop(MHA(LN1(x))); x = x + Drop(W2 Drop(GELU(W1 LN2(x)))), exact (erf) GELU, LayerNorm eps
1e-5, dropout on the attention probabilities, the attention output, after the GELU and on the feed-forward
output. No final LayerNorm (the reference passes norm=None).

Shapes: tokens (B, L, D) -> (B, L, D). `key_padding_mask` (B, L) has the reference's meaning: True = this key
is padding and no query attends to it. Parameter names follow torch (`self_attn`, `linear1`, `linear2`,
`norm1`, `norm2`); the attention's packed `in_proj` is split into Flax's `query` / `key` / `value`.
"""

from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp


def _layer_norm(name: str) -> nn.LayerNorm:
    return nn.LayerNorm(epsilon=1e-5, use_fast_variance=False, name=name)


class TransformerEncoderLayer(nn.Module):
    """One pre-norm encoder layer. (B, L, D) -> (B, L, D)."""

    num_heads: int
    ff_dim: int
    dropout_rate: float = 0.1

    @nn.compact
    def __call__(self, x: jax.Array, key_padding_mask: jax.Array, train: bool = False) -> jax.Array:
        d = x.shape[-1]
        attend = ~key_padding_mask[:, None, None, :]
        h = _layer_norm("norm1")(x)
        h = nn.MultiHeadDotProductAttention(
            num_heads=self.num_heads,
            qkv_features=d,
            out_features=d,
            dropout_rate=self.dropout_rate,
            deterministic=not train,
            name="self_attn",
        )(h, h, mask=attend)
        x = x + nn.Dropout(self.dropout_rate, deterministic=not train)(h)
        h = _layer_norm("norm2")(x)
        h = nn.gelu(nn.Dense(self.ff_dim, name="linear1")(h), approximate=False)
        h = nn.Dropout(self.dropout_rate, deterministic=not train)(h)
        h = nn.Dense(d, name="linear2")(h)
        return x + nn.Dropout(self.dropout_rate, deterministic=not train)(h)


class TransformerEncoder(nn.Module):
    """`num_layers` pre-norm layers, no final norm. (B, L, D) -> (B, L, D)."""

    num_layers: int
    num_heads: int
    ff_dim: int
    dropout_rate: float = 0.1

    @nn.compact
    def __call__(self, x: jax.Array, key_padding_mask: jax.Array, train: bool = False) -> jax.Array:
        for i in range(self.num_layers):
            x = TransformerEncoderLayer(
                self.num_heads, self.ff_dim, self.dropout_rate, name=f"layers_{i}"
            )(x, key_padding_mask, train)
        return x


def sinusoid_table(length: int, dim: int) -> jax.Array:
    """The reference's vision positional encoding, (1, length, dim) float32.

    pe[0, p, 2i] = sin(p * w_i), pe[0, p, 2i+1] = cos(p * w_i), w_i = exp(2i * (-ln 10000 / dim)).
    """
    position = jnp.arange(length, dtype=jnp.float32)[:, None]
    div_term = jnp.exp(jnp.arange(0, dim, 2, dtype=jnp.float32) * (-jnp.log(10000.0) / dim))
    angles = position * div_term
    table = jnp.stack([jnp.sin(angles), jnp.cos(angles)], axis=-1).reshape(length, dim)
    return table[None]
