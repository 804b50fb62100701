"""Building blocks every architecture shares: the plain MLP head and the config-field coercion that
lets a frozen config dataclass come back from JSON with its tuples.

(PointNet++'s normalised point-wise MLP is :func:`clutterbench.models.pointnet2.shared_mlp`: it ends in
a ReLU, because a max-pool or the next level reads it.)
"""

from __future__ import annotations

from collections.abc import Sequence

from torch import nn


def as_tuple(value, depth: int) -> tuple:
    """Coerce (nested) lists, e.g. from a JSON round trip, back into tuples ``depth`` levels deep."""
    if depth == 1:
        return tuple(value)
    return tuple(as_tuple(v, depth - 1) for v in value)


def coerce_fields(config, spec: Sequence[tuple[str, int]]) -> None:
    """Turn the listed list-valued fields ``(name, depth)`` of a frozen dataclass into (nested) tuples."""
    for name, depth in spec:
        object.__setattr__(config, name, as_tuple(getattr(config, name), depth))


def mlp(in_ch: int, hidden: Sequence[int], out_ch: int, dropout: float = 0.0) -> nn.Sequential:
    """``Linear -> ReLU (-> Dropout)`` for each hidden width, then a final ``Linear`` to ``out_ch``.

    The module indices (and so the checkpoint keys) are those of the per-model builders this replaced.
    """
    layers: list[nn.Module] = []
    width = in_ch
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU(inplace=True)]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        width = h
    layers.append(nn.Linear(width, out_ch))
    return nn.Sequential(*layers)
