"""clutterbench.models: network architectures and the model registry.

>>> from clutterbench.models import create_model, list_models
>>> list_models("ldp-*")
['ldp-object', 'ldp-particle']
>>> model = create_model("ldp-particle", num_particles=128)  # doctest: +SKIP
"""

from . import registry
from .registry import *  # noqa: F401,F403  (the public API: create_model, list_models, register_model, ...)

# Every architecture module registers itself with @register_model when imported: the paper's LDP, its
# object-level ablation (w/o PR), the all-pairs ablation (w/o RB), the RD-GNN and SafePicking baselines,
# and the direction and affordance predictors.
from . import affordance, allpairs, direction, direction_corridor, ldp, ldp_object, rd_gnn, safepicking  # noqa: E402,F401  isort: skip

__all__ = [n for n in registry.__all__ if n != "ModelEntry"]
