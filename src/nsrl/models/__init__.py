"""Neural parts: the communication transformer (teacher) and its attention masks."""

from nsrl.models.masks import AttentionMask, communication_degrees, nearest_neighbours, top_k_selection
from nsrl.models.transformer import CommTransformer, TransformerConfig, parameter_count

__all__ = [
    "AttentionMask",
    "CommTransformer",
    "TransformerConfig",
    "communication_degrees",
    "nearest_neighbours",
    "parameter_count",
    "top_k_selection",
]
