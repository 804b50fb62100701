"""Imported for its side effect: registers ``direction-cvae``, ``affordance`` and ``safepicking``.

Wire into ``clutterbench.models`` with ``from . import _policy_models  # noqa: F401``.
"""

from . import affordance, direction, safepicking

__all__ = ["affordance", "direction", "safepicking"]
