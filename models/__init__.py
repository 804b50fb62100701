"""clutterbench.models: network architectures and the model registry.

>>> from clutterbench.models import create_model, list_models
>>> list_models("ldp-*")
['ldp-object', 'ldp-particle']
>>> model = create_model("ldp-particle", num_particles=128)  # doctest: +SKIP
"""

from .registry import (
    UnknownModelError,
    create_model,
    get_config_class,
    get_model_config,
    is_model,
    list_models,
    register_model,
    split_model_name,
)

# Imported for their side effect of registering architectures.
from . import ldp  # noqa: E402,F401  isort: skip
from . import _zoo_models  # noqa: E402,F401  isort: skip  (ldp-object, allpairs, rd-gnn)
from . import _policy_models  # noqa: E402,F401  isort: skip  (direction-cvae, affordance, safepicking)

__all__ = [
    "UnknownModelError",
    "create_model",
    "get_config_class",
    "get_model_config",
    "is_model",
    "list_models",
    "register_model",
    "split_model_name",
]
