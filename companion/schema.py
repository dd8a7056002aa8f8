"""The schema checks of every YAML file the project reads (design.md, "Configuration files").

A *schema* is a dict ``{key: Field | schema}`` (a nested dict is a nested mapping).
:func:`validate` checks a parsed document against a schema and returns it with the defaults filled
in; anything wrong raises :class:`ConfigError`, whose text names the file, the dotted key and what
is allowed::

    configs/vehicles/z410.yaml: inertia: list of 3 numbers, each in [1e-06, 100], got [0.02, 0.02]

The CLI turns a ConfigError into exit status 2 with that message alone on stderr (a user's mistake
is not a crash: no traceback). A missing file and a YAML syntax error are reported the same way.
``companion/config.py`` holds the schemas of the core's files; ``hil/scenario.py`` and
``companion/service/settings.py`` theirs.

Why no schema library (pydantic, voluptuous, cerberus, jsonschema were weighed): the contract is the
one-line ``<file>: <key>: <allowed>, got <value>`` message in this project's words, which tests and
users read, and :meth:`Field.describe` also writes the key tables of the docs; a library would need
a translation of each of its error kinds back into these words, about as long as the checks below.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import KW_ONLY, dataclass
from pathlib import Path
from typing import Any

import yaml

__all__ = ["ConfigError", "Field", "REQUIRED", "NUMBER_OR_LIST3", "Said", "validate",
           "tagged_schema", "load_yaml", "load_config", "describe_schema"]


class _Required:
    """Marker: the key has no default and must be present."""

    def __repr__(self) -> str:
        return "REQUIRED"


REQUIRED = _Required()

NUMBER_OR_LIST3 = "number-or-list3"
_KIND_NAMES = {float: "number", int: "integer", str: "string", bool: "boolean (true/false)",
               list: "list", dict: "mapping", NUMBER_OR_LIST3: "a number or a list of 3 numbers"}
_PLURALS = {"number": "numbers", "integer": "integers", "string": "strings", "boolean": "booleans"}


class ConfigError(Exception):
    """A configuration file is wrong. ``str(e) == "<file>: <dotted.key>: <allowed>, got <value>"``."""

    def __init__(self, file, key: str, allowed: str, got: Any = None, *, has_value: bool = True):
        self.file = str(file)
        self.key = key
        self.allowed = allowed
        self.got = got
        self.has_value = has_value
        super().__init__(str(self))

    def __str__(self) -> str:
        got = _show(self.got) if self.has_value else "nothing (the key is missing)"
        return f"{self.file}: {_printable(self.key)}: {self.allowed}, got {got}"


class Said(str):
    """A description of what was found (printed as is, not quoted like a string value)."""


def _printable(text: Any) -> str:
    """``text`` as is, or quoted with escapes when it holds a newline or another control
    character (a key read from a file), so that a message stays one line."""
    text = str(text)
    return text if text.isprintable() else repr(text)


def _show(value: Any) -> str:
    if isinstance(value, Said):
        return _printable(value)
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, Mapping):
        return "a mapping" if value else "an empty mapping"
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _fmt_num(x: float) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


@dataclass(frozen=True)
class Field:
    """One value in a schema.

    ``kind``: ``float`` (a finite number; ints are accepted and converted), ``int``, ``str``,
    ``bool``, ``list``, ``dict`` or ``"number-or-list3"``. ``min``/``max``: bounds (per item for
    lists), inclusive unless ``min_open``/``max_open``; ``max=math.inf`` (``min=-math.inf``) also
    admits YAML's ``.inf`` (``-.inf``). ``choices``: the allowed values. ``length``: the list length.
    ``item``: a Field (or a schema dict) every list item / mapping value must satisfy. ``schema``:
    for a ``dict``, the schema of the mapping itself. ``default``: the value when the key is absent
    (``REQUIRED``: it must be present; ``None``: optional, may be null).
    """

    kind: Any
    _: KW_ONLY
    min: float | None = None
    max: float | None = None
    min_open: bool = False
    max_open: bool = False
    choices: tuple | None = None
    length: int | None = None
    item: Any = None
    schema: dict | None = None
    default: Any = REQUIRED
    doc: str = ""

    def __post_init__(self):
        if self.kind not in _KIND_NAMES:
            raise TypeError(f"Field kind must be one of {tuple(_KIND_NAMES)}, got {self.kind!r}")
        if self.choices is not None:
            object.__setattr__(self, "choices", tuple(self.choices))

    @property
    def required(self) -> bool:
        return self.default is REQUIRED

    def _bounds(self) -> str:
        """``in [lo, hi)``, ``> lo``, ``<= hi`` ... and "(.inf allowed)" where a bound is infinite."""
        lo = None if self.min is None or self.min == -math.inf else _fmt_num(self.min)
        hi = None if self.max is None or self.max == math.inf else _fmt_num(self.max)
        if lo is not None and hi is not None:
            text = f"in {'(' if self.min_open else '['}{lo}, {hi}{')' if self.max_open else ']'}"
        elif lo is not None:
            text = f"{'>' if self.min_open else '>='} {lo}"
        else:
            text = "" if hi is None else f"{'<' if self.max_open else '<='} {hi}"
        if self.max == math.inf or self.min == -math.inf:
            text += (" " if text else "") + "(.inf allowed)"
        return text

    def describe(self) -> str:
        """What is allowed, in words (the middle of a ConfigError's message)."""
        b = self._bounds()
        if self.choices is not None:
            text = "one of " + ", ".join(_show(c) for c in self.choices)
        elif self.kind is list:
            n = f"list of {self.length}" if self.length is not None else "list of"
            if isinstance(self.item, Field):
                text = f"{n} {_plural(self.item.describe())}"
            else:
                text = f"{n} mappings" if isinstance(self.item, dict) else f"{n} values"
        elif self.kind == NUMBER_OR_LIST3:
            text = "a number or a list of 3 numbers" + (f", each {b}" if b else "")
        elif self.kind is dict:
            text = "a mapping"
            if isinstance(self.item, Field):
                text += f" whose values are {self.item.describe()}"
        else:
            text = _KIND_NAMES[self.kind] + (f" {b}" if b else "")
        if not self.required and self.default is None:
            text += " (or null)"
        return text


def _plural(desc: str) -> str:
    """``number in [0, 1]`` -> ``numbers, each in [0, 1]`` (a list's items)."""
    word, _, rest = desc.partition(" ")
    if word not in _PLURALS:
        return desc
    each = rest.startswith(("in ", ">", "<"))
    return _PLURALS[word] + (f", each {rest}" if each else f" {rest}" if rest else "")


def _in_choices(v: Any, choices: tuple) -> bool:
    """``v in choices`` without Python's True == 1 and 1 == 1.0 surprises across kinds."""
    return any(v == c if _is_number(v) and _is_number(c) else (type(v) is type(c) and v == c)
               for c in choices)


def _check_number(v: Any, f: Field, file: str, key: str, allowed: str, integer: bool) -> Any:
    if integer:
        ok = isinstance(v, int) and not isinstance(v, bool)
    else:
        try:
            ok = _is_number(v) and not math.isnan(v)
        except OverflowError:                                   # an integer beyond any float
            ok = False
        if ok:
            v = float(v)
            # infinity only where a bound says so: max=math.inf allows .inf, min=-math.inf -.inf
            ok = not math.isinf(v) or (v > 0 and f.max == math.inf) or (v < 0 and f.min == -math.inf)
    if ok and f.min is not None:
        ok = v > f.min if f.min_open else v >= f.min
    if ok and f.max is not None:
        ok = v < f.max if f.max_open else v <= f.max
    if not ok:
        raise ConfigError(file, key, allowed, v)
    return v


def _check_item(x: Any, spec: Any, file: str, key: str) -> Any:
    if isinstance(spec, Field):
        return _check_field(x, spec, file, key)
    return validate(x, spec, file, _prefix=key) if isinstance(spec, dict) else x


def _check_field(v: Any, f: Field, file: str, key: str) -> Any:
    allowed = f.describe()
    k = f.kind
    if v is None:
        if not f.required and f.default is None:
            return None
        raise ConfigError(file, key, allowed, v)
    if f.choices is not None and k is not list:
        if not _in_choices(v, f.choices):
            raise ConfigError(file, key, allowed, v)
        return float(v) if k is float else v
    if k is float or k is int:
        return _check_number(v, f, file, key, allowed, integer=k is int)
    if k is str or k is bool:
        if not isinstance(v, k):
            raise ConfigError(file, key, allowed, v)
        return v
    if k == NUMBER_OR_LIST3:
        if _is_number(v):
            return _check_number(v, f, file, key, allowed, integer=False)
        if not isinstance(v, list) or len(v) != 3:
            raise ConfigError(file, key, allowed, v)
        return [_check_number(x, f, file, f"{key}[{i}]", allowed, integer=False)
                for i, x in enumerate(v)]
    if k is list:
        if not isinstance(v, list) or (f.length is not None and len(v) != f.length):
            raise ConfigError(file, key, allowed, v)
        return [_check_item(x, f.item, file, f"{key}[{i}]") for i, x in enumerate(v)]
    if not isinstance(v, Mapping):                                  # k is dict
        raise ConfigError(file, key, allowed, v)
    if f.schema is not None:
        return validate(v, f.schema, file, _prefix=key)
    return {kk: _check_item(x, f.item, file, f"{key}.{kk}") for kk, x in v.items()}


def _copy_default(d: Any) -> Any:
    return list(d) if isinstance(d, list) else dict(d) if isinstance(d, dict) else d


def _all_defaulted(schema: dict) -> bool:
    return all(_all_defaulted(v) if isinstance(v, dict) else not v.required
               for v in schema.values())


def validate(data: Any, schema: dict, file: str, *, _prefix: str = "") -> dict:
    """Check ``data`` against ``schema``; return a new dict with defaults filled in.

    Raises :class:`ConfigError` for an unknown key, a missing required key, a wrong type or an
    out-of-range value; the error names ``file``, the dotted key and what is allowed.
    """
    file = str(file)
    if not isinstance(data, Mapping):
        got = Said("an empty file") if data is None and not _prefix else data
        raise ConfigError(file, _prefix or "(top level)", "a mapping of the keys " + ", ".join(schema),
                          got)
    for key in data:
        if key not in schema:
            raise ConfigError(file, f"{_prefix}.{key}" if _prefix else str(key),
                              "not a known key; allowed here: " + ", ".join(map(str, schema)), key)
    out: dict = {}
    for key, spec in schema.items():
        dotted = f"{_prefix}.{key}" if _prefix else key
        if isinstance(spec, dict):
            if data.get(key) is None and _all_defaulted(spec):  # absent, or "limits:" and nothing
                out[key] = validate({}, spec, file, _prefix=dotted)
            elif key not in data:
                raise ConfigError(file, dotted, "required mapping of the keys " + ", ".join(spec),
                                  None, has_value=False)
            else:
                out[key] = validate(data[key], spec, file, _prefix=dotted)
        elif not isinstance(spec, Field):
            raise TypeError(f"schema entry {dotted!r} must be a Field or a dict, got {spec!r}")
        elif key in data:
            out[key] = _check_field(data[key], spec, file, dotted)
        elif spec.required:
            raise ConfigError(file, dotted, "required: " + spec.describe(), None, has_value=False)
        else:
            out[key] = _copy_default(spec.default)
    return out


def tagged_schema(data: Any, file: str, tag: str, schemas: Mapping[str, dict],
                  prefix: str = "") -> dict:
    """The schema picked by the value of ``data[tag]`` (a trajectory's ``kind``, a controller's
    ``type``); ``prefix`` is the dotted key of ``data`` in its file ("" for the top level)."""
    choice = Field(str, choices=tuple(schemas))
    key = f"{prefix}.{tag}" if prefix else tag
    if not isinstance(data, Mapping):
        got = Said("an empty file") if data is None and not prefix else data
        raise ConfigError(file, prefix or "(top level)", f"a mapping with a {tag!r}, "
                          + choice.describe(), got)
    if tag not in data:
        raise ConfigError(file, key, "required: " + choice.describe(), None, has_value=False)
    return schemas[_check_field(data[tag], choice, file, key)]


def load_yaml(path) -> Any:
    """Read a YAML file (safe_load). A missing file or bad YAML raises ConfigError."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(p, "(file)", "an existing YAML file", Said("no such file")) from None
    except IsADirectoryError:
        raise ConfigError(p, "(file)", "a YAML file", Said("a directory")) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(p, "(file)", "a readable UTF-8 YAML file", Said(str(e))) from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}, column {mark.column + 1}" if mark is not None else "(yaml)"
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        raise ConfigError(p, where, "valid YAML syntax", Said(problem)) from None


def load_config(path, schema: dict) -> dict:
    """Read the YAML file at ``path`` and :func:`validate` it against ``schema``."""
    return validate(load_yaml(path), schema, str(path))


def describe_schema(schema: dict, _prefix: str = "") -> list[str]:
    """One line per key: ``dotted.key: what is allowed [default] - doc`` (for documentation)."""
    lines: list[str] = []
    for key, spec in schema.items():
        dotted = f"{_prefix}.{key}" if _prefix else key
        if isinstance(spec, dict):
            lines.append(f"{dotted}: mapping")
            lines.extend(describe_schema(spec, dotted))
            continue
        text = f"{dotted}: {spec.describe()}"
        if not spec.required:
            text += f" [default {spec.default!r}]"
        lines.append(text + (f" - {spec.doc}" if spec.doc else ""))
    return lines
