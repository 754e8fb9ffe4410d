"""Per-view embedding: project layer tokens, summarise them with learned queries.

One ViewEmbedder is shared by every selected layer (paper Sec. 3, eq. 1), so its
size does not grow with the number of layers.
"""

from __future__ import annotations

import torch
from torch import nn


class ViewEmbedder(nn.Module):
    """Tokens of one layer -> one flat embedding per view.

    projector: Linear(in_dim -> proj_dim) + LayerNorm
    summariser: ``num_queries`` learned queries attend over the view's tokens
    (``num_heads`` heads); out = LN(attn + q); out = out + FFN(out) (no final norm).
    Output dimension ``out_dim = num_queries * proj_dim`` (2048 with the defaults).
    """

    def __init__(self, in_dim: int, proj_dim: int = 256, num_queries: int = 8, num_heads: int = 4) -> None:
        super().__init__()
        if proj_dim % num_heads:
            raise ValueError(f"proj_dim={proj_dim} must be divisible by summary_heads={num_heads}")
        self.in_dim, self.proj_dim, self.num_queries = in_dim, proj_dim, num_queries
        self.out_dim = num_queries * proj_dim
        self.projector = nn.Sequential(nn.Linear(in_dim, proj_dim), nn.LayerNorm(proj_dim))
        self.queries = nn.Parameter(torch.randn(num_queries, proj_dim))
        self.attn = nn.MultiheadAttention(proj_dim, num_heads, batch_first=True)
        self.attn_norm = nn.LayerNorm(proj_dim)
        self.ffn = nn.Sequential(nn.Linear(proj_dim, 2 * proj_dim), nn.GELU(), nn.Linear(2 * proj_dim, proj_dim))

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """tokens [B, S, P_tok, in_dim] -> embeddings [B, S, num_queries * proj_dim]."""
        if tokens.shape[-1] != self.in_dim:
            raise ValueError(
                f"ViewEmbedder expects tokens with {self.in_dim} channels, got shape {tuple(tokens.shape)}"
            )
        b, s, p, _ = tokens.shape
        kv = self.projector(tokens.reshape(b * s, p, self.in_dim))
        q = self.queries.unsqueeze(0).expand(b * s, -1, -1)
        attended, _ = self.attn(q, kv, kv, need_weights=False)
        out = self.attn_norm(attended + q)
        out = out + self.ffn(out)
        return out.reshape(b, s, self.out_dim)
