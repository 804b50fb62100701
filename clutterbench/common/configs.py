"""Config dataclasses as the one source of defaults.

A field made with :func:`option` carries its help text and its check. The command line's flags are
generated from those fields (:func:`add_options`: the default and its help come from the dataclass),
and ``__post_init__`` runs the same checks (:func:`check_options`), so a bad value is refused with the
same sentence whether it comes from a flag, from Python or from a JSON file.

A check is ``check(label, value)`` raising ``ValueError``; ``label`` is the flag's name without its
dashes (``clutters must be a positive integer, got 0``).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Callable, Iterable, Sequence

Check = Callable[[str, object], None]


def option(default, help: str, *, flag: str | None = None, check: Check | None = None,
           choices: Sequence | None = None, default_text: str | None = None):
    """A config field with its command-line help, flag name (default: the field name with '-') and check."""
    return dataclasses.field(default=default, metadata={"help": help, "flag": flag, "check": check, "choices": choices,
                                                        "default_text": default_text})


def flag_name(f: dataclasses.Field) -> str:
    return f.metadata.get("flag") or f.name.replace("_", "-")


# ----------------------------------------------------------------------------- checks

def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def positive_int(label: str, v) -> None:
    if not _is_int(v) or v < 1:
        raise ValueError(f"{label} must be a positive integer, got {v!r}")


def nonnegative_int(label: str, v) -> None:
    if not _is_int(v) or v < 0:
        raise ValueError(f"{label} must be a non-negative integer, got {v!r}")


def optional(check: Check) -> Check:
    """``check``, or None (unset)."""
    def run(label: str, v) -> None:
        if v is not None:
            check(label, v)
    run.__name__ = f"optional_{check.__name__}"
    return run


def positive_number(label: str, v) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
        raise ValueError(f"{label} must be a positive number, got {v!r}")


def nonnegative_number(label: str, v) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
        raise ValueError(f"{label} must be zero or a positive number, got {v!r}")


def open_probability(label: str, v) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v < 1.0:
        raise ValueError(f"{label} {v!r} must be a probability strictly between 0 and 1")


def fraction(label: str, v) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v < 1.0:
        raise ValueError(f"{label} must be in [0, 1), got {v!r}")


# the costs of a missed relation (in false ones) that the trainer calibrates a relation threshold for
# (zoo/tasks.py calibrate_relation_threshold) and that `eval --miss-cost` may name
MISS_COSTS = (1, 2, 3, 4)


def miss_cost_int(label: str, v) -> None:
    if isinstance(v, bool) or v not in MISS_COSTS:
        raise ValueError(f"{label} must be one of {', '.join(map(str, MISS_COSTS))} (the costs a checkpoint is calibrated for), got {v!r}")


def one_of(*choices) -> Check:
    def run(label: str, v) -> None:
        if v not in choices:
            raise ValueError(f"{label} must be one of {', '.join(map(str, choices))}, got {v!r}")
    run.__name__ = "one_of"
    return run


class UnknownKey(ValueError):
    """A part of a KEY=VALUE list that is not ``KEY=VALUE`` with a known key (``keys``: the known ones)."""

    def __init__(self, part: str, keys):
        self.keys = ", ".join(keys)
        super().__init__(f"{part!r} is not KEY=VALUE with KEY one of {self.keys}")


def key_values(text: str, kinds: dict[str, Callable[[str], object]]) -> dict:
    """``a=1,b=2`` -> ``{"a": kinds["a"]("1"), ...}`` for the keys of ``kinds`` (each maps the text
    of a value to the value); raises :class:`UnknownKey`, or ValueError for a value that is not a number."""
    out = {}
    for part in filter(None, text.split(",")):
        key, eq, value = part.partition("=")
        if not eq or key not in kinds:
            raise UnknownKey(part, kinds)
        try:
            out[key] = kinds[key](value)
        except ValueError:
            raise ValueError(f"{key} must be a number, got {value!r}") from None
    return out


def check_options(obj) -> None:
    """Run every field's check on a config instance (call it from ``__post_init__``)."""
    for f in dataclasses.fields(obj):
        check = f.metadata.get("check")
        if check is not None:
            check(flag_name(f), getattr(obj, f.name))
        choices = f.metadata.get("choices")
        if choices is not None and getattr(obj, f.name) not in choices:
            raise ValueError(f"{flag_name(f)} must be one of {', '.join(map(str, choices))}, got {getattr(obj, f.name)!r}")


# ----------------------------------------------------------------------------- the command line

def flag_type(label: str, check: Check | None, kind: type = int):
    """argparse ``type``: parse the text as ``kind``, then run ``check``; a refusal is the check's sentence
    (for text that does not parse, the check's sentence about the text itself)."""

    def conv(text: str):
        try:
            v = kind(text)
        except ValueError:
            if check is not None:
                try:
                    check(label, text)
                except ValueError as e:
                    raise argparse.ArgumentTypeError(str(e)) from None
            what = "an integer" if kind is int else "a number"
            raise argparse.ArgumentTypeError(f"{label} must be {what}, got {text!r}") from None
        if check is not None:
            try:
                check(label, v)
            except ValueError as e:
                raise argparse.ArgumentTypeError(str(e)) from None
        return v

    return conv


def _parser_type(f: dataclasses.Field):
    """The ``flag_type`` of a field: parsed like its default's type, checked by its check."""
    default, check = f.default, f.metadata.get("check")
    kind = type(default) if default is not None else (int if check and "int" in check.__name__ else float)
    return flag_type(flag_name(f), check, kind)


def fields_of(cls, names: Iterable[str] | None = None) -> list[dataclasses.Field]:
    """The option fields of ``cls`` (those made with :func:`option`), in ``names`` order when given."""
    opts = {f.name: f for f in dataclasses.fields(cls) if "help" in f.metadata}
    if names is None:
        return list(opts.values())
    missing = [n for n in names if n not in opts]
    if missing:
        raise KeyError(f"{cls.__name__} has no option field {missing[0]!r}")
    return [opts[n] for n in names]


def add_options(parser: argparse.ArgumentParser, cls, names: Iterable[str] | None = None, **overrides) -> None:
    """Add a flag for each option field of ``cls`` (or the ``names`` ones): ``dest`` is the field name,
    the default and its help text come from the dataclass. ``overrides`` maps a field name to extra
    ``add_argument`` keywords (e.g. a ``help`` that fits one subcommand better)."""
    for f in fields_of(cls, names):
        kw = {"dest": f.name, "default": f.default}
        shown = f.metadata.get("default_text") or f.default
        plain = isinstance(f.default, bool) or shown in ("", None)  # a switch says nothing of a default
        kw["help"] = f.metadata["help"] if plain else f"{f.metadata['help']} (default: {shown})"
        if isinstance(f.default, bool):
            kw["action"] = "store_true"
        else:
            kw["type"] = _parser_type(f)
            if f.metadata.get("choices") is not None:
                kw["choices"] = f.metadata["choices"]
            else:
                kw["metavar"] = flag_name(f).upper().replace("-", "_")
        kw.update(overrides.get(f.name, {}))
        parser.add_argument("--" + flag_name(f), **kw)


def options_from(args: argparse.Namespace, cls, names: Iterable[str] | None = None, **extra):
    """An instance of ``cls`` from the parsed flags of its option fields (those ``args`` has), plus ``extra``."""
    values = {f.name: getattr(args, f.name) for f in fields_of(cls, names) if hasattr(args, f.name)}
    values.update(extra)
    return cls(**values)
