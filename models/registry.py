"""A small timm-like model registry.

Names
-----
* An *architecture* name such as ``"ldp-particle"`` identifies a factory plus
  the config dataclass whose fields parameterise it. Architecture names never
  contain a ``"."``.
* A name ``"arch.tag"`` (e.g. ``"ldp-particle.demo"``) refers to a set of
  trained weights for ``arch``. This module only strips the tag to find the
  architecture; resolving and loading weights is the job of ``clutterbench.zoo``.

Contract for registered models
------------------------------
A factory ``fn(**overrides) -> nn.Module`` builds a model from its config
dataclass with the given field overrides. The returned module must expose
``model.config`` (the config dataclass instance); :func:`create_model` sets
``model.arch`` to the architecture name. Config dataclasses must survive a JSON
round trip: ``create_model(model.arch, **json.loads(json.dumps(asdict(model.config))))``
must rebuild the same architecture (configs are expected to coerce lists back
into tuples themselves).

Example
-------
>>> @register_model("my-net", config_cls=MyNetConfig)       # doctest: +SKIP
... def my_net(**overrides):
...     return MyNet(MyNetConfig(**overrides))
>>> model = create_model("my-net.some-weights", hidden=64)  # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import fnmatch
from dataclasses import dataclass
from typing import Any, Callable

__all__ = [
    "ModelEntry",
    "UnknownModelError",
    "create_model",
    "get_config_class",
    "get_model_config",
    "is_model",
    "list_models",
    "register_model",
    "split_model_name",
]

Factory = Callable[..., Any]


@dataclass(frozen=True)
class ModelEntry:
    """One registered architecture: its name, factory and config dataclass."""

    name: str
    factory: Factory
    config_cls: type | None


class UnknownModelError(KeyError, ValueError):
    """Raised for a name that is not registered.

    Subclasses both ``KeyError`` (it is a failed lookup) and ``ValueError``
    (it is a bad argument), so callers may catch either.
    """

    def __str__(self) -> str:
        # KeyError.__str__ would repr() the message and wrap it in quotes.
        return str(self.args[0]) if self.args else ""


_REGISTRY: dict[str, ModelEntry] = {}


def split_model_name(name: str) -> tuple[str, str | None]:
    """Split ``"arch.tag"`` into ``("arch", "tag")``; a bare arch gives ``(arch, None)``."""
    arch, sep, tag = name.partition(".")
    return arch, (tag if sep else None)


def register_model(name: str, config_cls: type | None = None) -> Callable[[Factory], Factory]:
    """Decorator registering ``fn(**overrides) -> nn.Module`` under ``name``.

    Args:
        name: architecture name, e.g. ``"ldp-particle"`` (no ``"."``; that
            separates an architecture from a weights tag).
        config_cls: the dataclass holding the model's hyper-parameters. Its
            field names are the valid override keys of :func:`create_model`.
            Without it, overrides are passed to the factory unchecked.

    Returns:
        The decorator; it returns ``fn`` unchanged.
    """
    if not isinstance(name, str) or not name or "." in name:
        raise ValueError(f"invalid architecture name {name!r}: must be a non-empty string without '.'")
    if config_cls is not None and not dataclasses.is_dataclass(config_cls):
        raise TypeError(f"config_cls for {name!r} must be a dataclass type, got {config_cls!r}")

    def decorator(fn: Factory) -> Factory:
        old = _REGISTRY.get(name)
        # Re-executing the defining module (importlib.reload, notebooks) must not
        # fail, but two different factories claiming one name is a bug.
        if old is not None and (old.factory.__module__, old.factory.__qualname__) != (
            fn.__module__,
            fn.__qualname__,
        ):
            raise ValueError(
                f"model {name!r} is already registered by "
                f"{old.factory.__module__}.{old.factory.__qualname__}"
            )
        _REGISTRY[name] = ModelEntry(name=name, factory=fn, config_cls=config_cls)
        return fn

    return decorator


def _entry(name: str) -> ModelEntry:
    arch, _ = split_model_name(name)
    try:
        return _REGISTRY[arch]
    except KeyError:
        known = ", ".join(list_models()) or "(none)"
        raise UnknownModelError(f"unknown model {arch!r}; known models: {known}") from None


def _check_overrides(entry: ModelEntry, overrides: dict[str, Any]) -> None:
    if entry.config_cls is None:
        return
    valid = [f.name for f in dataclasses.fields(entry.config_cls) if f.init]
    unknown = [key for key in overrides if key not in valid]
    if unknown:
        raise ValueError(
            f"unknown config key(s) {', '.join(map(repr, unknown))} for model {entry.name!r}; "
            f"valid keys: {', '.join(valid)}"
        )


def is_model(name: str) -> bool:
    """True if ``name`` (with or without a ``.tag``) names a registered architecture."""
    return split_model_name(name)[0] in _REGISTRY


def list_models(pattern: str | None = None) -> list[str]:
    """Sorted registered architecture names, optionally filtered by an fnmatch ``pattern``."""
    names = sorted(_REGISTRY)
    if pattern is not None:
        names = [n for n in names if fnmatch.fnmatchcase(n, pattern)]
    return names


def get_config_class(name: str) -> type | None:
    """The config dataclass registered for ``name`` (``"arch"`` or ``"arch.tag"``)."""
    return _entry(name).config_cls


def get_model_config(name: str, **overrides: Any) -> Any:
    """Build the config dataclass for ``name`` with ``overrides`` applied, without building a model."""
    entry = _entry(name)
    if entry.config_cls is None:
        raise TypeError(f"model {entry.name!r} was registered without a config class")
    _check_overrides(entry, overrides)
    return entry.config_cls(**overrides)


def create_model(name: str, **overrides: Any) -> Any:
    """Build a fresh (randomly initialised) model.

    Args:
        name: ``"arch"`` or ``"arch.tag"``; the tag is ignored here (weights are
            loaded by ``clutterbench.zoo``).
        **overrides: config fields to change from their defaults.

    Returns:
        The model, with ``model.config`` (config dataclass) and ``model.arch``
        (architecture name without tag).

    Raises:
        UnknownModelError: ``name`` is not registered (message lists known models).
        ValueError: an override key is not a config field (message lists valid keys).
    """
    entry = _entry(name)
    _check_overrides(entry, overrides)
    model = entry.factory(**overrides)
    if not hasattr(model, "config"):
        raise TypeError(f"factory for {entry.name!r} returned a model without a .config attribute")
    model.arch = entry.name
    return model
