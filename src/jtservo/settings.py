"""Typed settings and the one TOML loader: every settings file of jtservo is read here.

A settings class is a frozen dataclass made with :func:`settings`, its fields annotated
with their allowed values::

    @settings
    class CatchPlan(SettingsBase):
        error = PlanningFileError
        drop_m: Annotated[float, Real(0.0, 0.3, "m")] = 0.06
        mouth_in_tool: Annotated[tuple[float, ...], Vector(3, -0.5, 0.5, "m")] = (...)
        pullback: Flag = True

Pydantic (v2) checks the fields whenever one is built, in code, from a file or by
``dataclasses.replace``, and a bad value raises the family's named error
(``InvalidVisionError``, ``PlanningFileError``, ...) with one line that names the file,
the key and the allowed range::

    catch.toml: line.drop_m: 0.5 m (allowed: 0.0 to 0.3 m)

Why pydantic rather than msgspec: a msgspec ``Struct`` checks its constraints only when
it is decoded, so a value built in code (``CatchPlan(drop_m=5)``) would pass unchecked;
pydantic checks every construction. Scalars are strict (no bool for a number, no string
for a float, NaN and infinities refused); a TOML array fills a tuple.

:func:`read_toml` opens and parses a file (a path, or one packaged with jtservo), and
:func:`parse_toml` a text;
:meth:`SettingsBase.load` and :meth:`SettingsBase.from_table` build a settings class from
it, TOML sections mapped onto the flat fields by the class's ``sections``.
"""

from __future__ import annotations

import functools
import math
import tomllib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, ClassVar, TypeVar, dataclass_transform, get_args, get_origin

import annotated_types
from pydantic import BeforeValidator, ConfigDict, Field, Strict, ValidationError
from pydantic.dataclasses import dataclass as pydantic_dataclass

from jtservo.exceptions import InvalidInputError

T = TypeVar("T")


@dataclass(frozen=True)
class Allowed:
    """A field's allowed values in words, for error messages (annotation metadata).

    Attributes:
        text: e.g. ``"0.0 to 0.3 m"``.
        unit: the unit written after a bad value, e.g. ``"m"`` (empty: none).
    """

    text: str
    unit: str = ""


def _span(lo: float, hi: float, unit: str, gt: bool = False) -> str:
    low = f"> {lo}" if gt else f"≥ {lo}"
    if math.isinf(lo) and math.isinf(hi):
        text = "a finite number"
    elif math.isinf(hi):
        text = low
    elif math.isinf(lo):
        text = f"≤ {hi}"
    elif gt:
        text = f"{low}, ≤ {hi}"
    else:
        text = f"{lo} to {hi}"
    return f"{text} {unit}".rstrip()


class Real(annotated_types.GroupedMetadata):
    """A finite float in [lo, hi] (``gt``: lo itself excluded); ints are accepted.

    Use as ``Annotated[float, Real(0.0, 0.3, "m")]``.
    """

    def __init__(
        self, lo: float = -math.inf, hi: float = math.inf, unit: str = "", *, gt: bool = False
    ) -> None:
        self.lo, self.hi, self.unit, self.gt = lo, hi, unit, gt

    def __iter__(self) -> Iterator[object]:
        bounds: dict[str, float] = {}
        if not math.isinf(self.lo):
            bounds["gt" if self.gt else "ge"] = self.lo
        if not math.isinf(self.hi):
            bounds["le"] = self.hi
        yield Strict()
        yield Field(allow_inf_nan=False, **bounds)  # type: ignore[call-overload]
        yield Allowed(_span(self.lo, self.hi, self.unit, self.gt), self.unit)


class Int(annotated_types.GroupedMetadata):
    """An int in [lo, hi] (not a bool, not a float). Use as ``Annotated[int, Int(1, 9)]``."""

    def __init__(self, lo: int, hi: int) -> None:
        self.lo, self.hi = lo, hi

    def __iter__(self) -> Iterator[object]:
        yield Strict()
        yield Field(ge=self.lo, le=self.hi)
        yield Allowed(f"an integer, {self.lo} to {self.hi}")


def _numbers(n: int, lo: float, hi: float, unit: str, allowed: str) -> Callable[[Any], Any]:
    """A check of a list of ``n`` finite numbers in [lo, hi], run before pydantic's own."""

    def check(value: Any) -> Any:
        if not isinstance(value, list | tuple) or len(value) != n:
            raise InvalidInputError("", f"{value!r}", allowed)
        for i, x in enumerate(value):
            if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
                raise InvalidInputError(f"[{i}]", f"{x!r}", allowed)
            if not lo <= x <= hi:
                raise InvalidInputError(f"[{i}]", f"{x} {unit}".rstrip(), allowed)
        return tuple(float(x) for x in value)

    return check


class Vector(annotated_types.GroupedMetadata):
    """``n`` finite numbers in [lo, hi] (a TOML array): a tuple of floats.

    Use as ``Annotated[tuple[float, ...], Vector(3, -0.5, 0.5, "m")]``.
    """

    def __init__(self, n: int, lo: float = -math.inf, hi: float = math.inf, unit: str = "") -> None:
        self.n, self.lo, self.hi, self.unit = n, lo, hi, unit

    def __iter__(self) -> Iterator[object]:
        text = f"{self.n} numbers"
        if not (math.isinf(self.lo) and math.isinf(self.hi)):
            text += f", {_span(self.lo, self.hi, self.unit)}"
        yield BeforeValidator(_numbers(self.n, self.lo, self.hi, self.unit, text))
        yield Allowed(text, self.unit)


#: true or false (not 0 or 1).
Flag = Annotated[bool, Strict(), Allowed("true or false")]
#: Any string.
Text = Annotated[str, Strict(), Allowed("a string")]
#: A file path, or None for the packaged file.
OptionalPath = Annotated[str | None, Strict(), Allowed("a file path (a string), or absent")]


def _where(loc: tuple[Any, ...], keys: Mapping[str, str]) -> str:
    """A pydantic error location as a TOML key: ``('Kp_min', 3)`` → ``gains.Kp_min[3]``."""
    out = ""
    for i, part in enumerate(loc):
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            name = keys.get(str(part), str(part)) if i == 0 else str(part)
            out += ("." if out else "") + name
    return out


def _settings_class(tp: Any) -> type | None:
    """The settings (pydantic dataclass) class an annotation names, if any: through
    ``Annotated`` and ``X | None``."""
    while get_origin(tp) is Annotated:
        tp = get_args(tp)[0]
    if isinstance(tp, type) and hasattr(tp, "__pydantic_fields__"):
        return tp
    for arg in get_args(tp):  # X | None
        if isinstance(arg, type) and hasattr(arg, "__pydantic_fields__"):
            return arg
    return None


def _walk(cls: type, loc: tuple[Any, ...]) -> tuple[type, Allowed | None]:
    """The class that owns the last field named in ``loc`` (through nested settings,
    tuples and tables of them), and that field's :class:`Allowed` metadata."""
    owner: type = cls
    allowed: Allowed | None = None
    current: type | None = cls
    i = 0
    while i < len(loc) and current is not None:
        fields = getattr(current, "__pydantic_fields__", {})
        if loc[i] not in fields:
            break
        owner = current
        info = fields[loc[i]]
        allowed = None
        for meta in info.metadata:
            for item in meta if isinstance(meta, annotated_types.GroupedMetadata) else (meta,):
                if isinstance(item, Allowed):
                    allowed = item
        tp = info.annotation
        if allowed is None and _settings_class(tp) is not None:
            allowed = Allowed("a table")  # a nested settings class is a TOML table
        i += 1
        while i < len(loc):  # into a tuple's items or a table's values
            while get_origin(tp) is Annotated:
                tp = get_args(tp)[0]
            origin = get_origin(tp)
            if origin in (tuple, list) and isinstance(loc[i], int):
                tp, i = get_args(tp)[0], i + 1
            elif origin is dict:
                tp, i = get_args(tp)[1], i + 1
            else:
                break
        current = _settings_class(tp)
        if current is not None and i < len(loc):
            owner = current
    return owner, allowed


def _problem(err: Mapping[str, Any], allowed: Allowed | None) -> str:
    value = err.get("input")
    kind = str(err.get("type", ""))
    if kind in ("missing", "missing_argument"):
        return "missing"
    if kind in ("unexpected_keyword_argument", "extra_forbidden"):
        return "unknown key"
    unit = allowed.unit if allowed is not None else ""
    if isinstance(value, float | int) and not isinstance(value, bool):
        return f"{value} {unit}".rstrip()
    text = repr(value)
    return text if len(text) <= 80 else f"a {type(value).__name__}"


def settings_error(
    error: type[InvalidInputError],
    cls: type,
    exc: ValidationError,
    source: str = "",
    keys: Mapping[str, str] | None = None,
    given: frozenset[str] = frozenset(),
) -> InvalidInputError:
    """The first of a pydantic error's complaints as the family's one-line error, its
    field ``"<source>: <key>"``, or the key alone where the value was given in code (a
    value built in code, or a field in ``given``, the overrides of a file's values; a
    check across fields, with overrides given, is theirs too)."""
    keys = keys or {}
    err = exc.errors()[0]
    loc = tuple(err.get("loc", ()))
    kind = str(err.get("type", ""))

    def named(key: str, field: str, cross: bool = False) -> str:
        in_code = field in given or (cross and bool(given))
        return f"{source}: {key}" if source and not in_code else key

    raised = (err.get("ctx") or {}).get("error")
    if isinstance(raised, InvalidInputError):  # a field's own check, or __post_init__'s
        field = str(loc[0]) if loc else ""
        if not raised.field or raised.field.startswith("["):  # an element of this field
            return error(
                named(_where(loc, keys) + raised.field, field), raised.problem, raised.allowed
            )
        key = keys.get(raised.field, raised.field)  # a cross-field check names its field
        return error(named(key, raised.field, cross=True), raised.problem, raised.allowed)
    owner, allowed = _walk(cls, loc)
    if kind in ("unexpected_keyword_argument", "extra_forbidden"):
        known = getattr(owner, "__pydantic_fields__", {})
        allowed = None
        text = ", ".join(keys.get(f, f) if owner is cls else f for f in known) or "no keys"
    elif allowed is not None:
        text = allowed.text
    else:
        text = str(err.get("msg", "a valid value"))
    field = str(loc[0]) if loc else ""
    return error(named(_where(loc, keys) or "(file)", field), _problem(err, allowed), text)


class SettingsBase:
    """What :func:`settings` adds to a class: loading from TOML, and the named error.

    Class attributes a settings class may set:
        error: the family's error, an :class:`InvalidInputError` subclass built as
            ``error(field, problem, allowed)``.
        sections: field name → TOML section, for files that group keys in tables (the
            class itself is flat); a field in no section is a top-level key. A field
            named ``source`` is filled with the file's name when loaded.
        packaged: (package, resource) of the packaged file :meth:`load` reads by default.
        examples: (package, folder) of the packaged examples :meth:`load` also takes by
            name (``fast_camera`` for ``<folder>/fast_camera.toml``).
    """

    error: ClassVar[type[InvalidInputError]] = InvalidInputError
    sections: ClassVar[Mapping[str, str]] = {}
    packaged: ClassVar[tuple[str, str] | None] = None
    examples: ClassVar[tuple[str, str] | None] = None
    __dataclass_fields__: ClassVar[dict[str, Any]]  # a dataclass, to type checkers

    @classmethod
    def keys(cls) -> dict[str, str]:
        """Field name → its dotted TOML key (``line.drop_m``)."""
        return {f: f"{s}.{f}" for f, s in cls.sections.items()}

    @classmethod
    def from_table(cls: type[T], table: Mapping[str, Any], source: str = "", **overrides: Any) -> T:
        """Builds the settings from a parsed TOML table (sections flattened onto fields),
        with keyword overrides.

        Raises:
            the class's ``error``: an unknown section or key, or a bad value; ``field``
                names ``source`` and the key.
        """
        klass: Any = cls
        flat = _flatten(klass, table, source)
        flat.update(overrides)
        if "source" in getattr(klass, "__pydantic_fields__", {}) and "source" not in flat:
            flat["source"] = source  # a class that keeps where it came from
        try:
            return klass.__unchecked_new__(flat)
        except ValidationError as exc:
            given = frozenset(overrides)
            raise settings_error(klass.error, klass, exc, source, klass.keys(), given) from None

    @classmethod
    def load(cls: type[T], path: str | Path | None = None, **overrides: Any) -> T:
        """Reads a settings file (the packaged one when ``path`` is None), with keyword
        overrides of its fields.

        Raises:
            the class's ``error``: unreadable, not TOML, or a bad entry.
        """
        klass: Any = cls
        source, table = read_toml(path, klass.packaged, klass.error, klass.examples)
        return klass.from_table(table, source, **overrides)


def _flatten(cls: Any, table: Mapping[str, Any], source: str) -> dict[str, Any]:
    """A sectioned table's keys as the class's flat fields; unknown sections raise."""
    if not isinstance(table, Mapping):
        raise cls.error(f"{source}: (file)" if source else "(table)", repr(table), "a table")
    if not cls.sections:
        return dict(table)
    by_section: dict[str, list[str]] = {}
    for f, s in cls.sections.items():
        by_section.setdefault(s, []).append(f)
    fields = set(getattr(cls, "__pydantic_fields__", {}))
    top = fields - set(cls.sections) - {"source"}  # where it came from is not a key
    out: dict[str, Any] = {}
    where = f"{source}: " if source else ""
    for key, value in table.items():
        if key in by_section:
            if not isinstance(value, Mapping):
                raise cls.error(f"{where}{key}", f"{value!r}", "a table")
            for k, v in value.items():
                if k not in by_section[key]:
                    raise cls.error(f"{where}{key}.{k}", "unknown key", ", ".join(by_section[key]))
                out[k] = v
        elif key in top:
            out[key] = value
        else:
            raise cls.error(
                f"{where}{key}", "unknown section", ", ".join(sorted(by_section) + sorted(top))
            )
    return out


_CONFIG = ConfigDict(extra="forbid", arbitrary_types_allowed=True, validate_default=True)


@dataclass_transform(frozen_default=True, field_specifiers=(dataclass_field, Field))
def settings(cls: type[T]) -> type[T]:
    """Makes ``cls`` (a :class:`SettingsBase` subclass with annotated fields) a frozen,
    checked dataclass: building one, from code, a file or ``dataclasses.replace``,
    raises the class's ``error`` naming the field."""
    made: Any = pydantic_dataclass(frozen=True, config=_CONFIG)(cls)
    init = made.__init__

    @functools.wraps(init)
    def __init__(self: Any, *args: Any, **kwargs: Any) -> None:  # noqa: N807
        try:
            init(self, *args, **kwargs)
        except ValidationError as exc:
            raise settings_error(type(self).error, type(self), exc, "", type(self).keys()) from None

    def unchecked_new(klass: Any, values: Mapping[str, Any]) -> Any:
        # The plain pydantic __init__: its ValidationError reaches from_table, which names
        # the file.
        obj = klass.__new__(klass)
        init(obj, **values)
        return obj

    made.__init__ = __init__
    made.__unchecked_new__ = classmethod(unchecked_new)
    return made


#: The largest settings file read (configs, task files, gains, plans: a few KiB each).
MAX_FILE_BYTES = 1 << 20


def example_names(examples: tuple[str, str]) -> list[str]:
    """The names of the packaged examples in (package, folder), sorted."""
    package, folder = examples
    ref = resources.files(package).joinpath(folder)
    return sorted(f.name[:-5] for f in ref.iterdir() if f.name.endswith(".toml"))


def _example(path: str | Path, examples: tuple[str, str] | None) -> tuple[str, str] | None:
    """(package, resource) of the packaged example ``path`` names: a bare name (no
    folder, no suffix) that is not a file here."""
    name = str(path)
    if examples is None or Path(name).exists() or "/" in name or "." in name:
        return None
    package, folder = examples
    if name in example_names(examples):
        return package, f"{folder}/{name}.toml"
    return None


def example_file(path: str | Path, examples: tuple[str, str]) -> Path | None:
    """The installed file of the packaged example ``path`` names, or None (see
    :func:`read_toml`)."""
    found = _example(path, examples)
    if found is None:
        return None
    return Path(str(resources.files(found[0]).joinpath(found[1])))


def read_toml(
    path: str | Path | None,
    packaged: tuple[str, str] | None,
    error: type[InvalidInputError] = InvalidInputError,
    examples: tuple[str, str] | None = None,
) -> tuple[str, dict[str, Any]]:
    """(the file's name for messages, its parsed table): ``path``, the packaged file
    (``path`` None), or a packaged example that ``path`` names (see ``examples``).

    Args:
        examples: (package, folder) of packaged examples: a ``path`` that is a bare name
            and not a file here reads ``<folder>/<name>.toml`` of ``package``.

    Raises:
        ``error`` with field ``"<file>: (file)"``: missing, unreadable, not UTF-8, or
            not TOML (a missing bare name lists the examples).
    """
    if path is not None and (example := _example(path, examples)) is not None:
        path, packaged = None, example
    if path is None:
        if packaged is None:
            raise error("(file)", "no file given", "a TOML file")
        package, resource = packaged
        name = f"{package.replace('.', '/')}/{resource}"
        try:
            text = resources.files(package).joinpath(resource).read_text(encoding="utf-8")
        except OSError as exc:
            raise error(f"{name}: (file)", f"cannot read ({exc})", "a TOML file") from None
    else:
        name = str(path)
        try:
            with Path(path).open("rb") as f:  # a device or a huge file: read no more
                data = f.read(MAX_FILE_BYTES + 1)
            if len(data) > MAX_FILE_BYTES:
                raise error(
                    f"{name}: (file)",
                    f"more than {MAX_FILE_BYTES // 1024} KiB",
                    "a settings file (they are a few KiB)",
                )
            text = data.decode("utf-8")
        except FileNotFoundError:
            allowed = "a TOML file"
            if examples is not None:
                allowed += f" or a packaged example: {', '.join(example_names(examples))}"
            raise error(f"{name}: (file)", "does not exist", allowed) from None
        except (OSError, UnicodeDecodeError) as exc:
            raise error(
                f"{name}: (file)", f"cannot read ({exc})", "a readable UTF-8 TOML file"
            ) from None
    return name, parse_toml(text, name, error)


def preset_or_file(
    name_or_path: str | Path,
    presets: tuple[str, ...],
    package: str,
    folder: str,
    key: str,
    error: type[InvalidInputError] = InvalidInputError,
) -> tuple[str, str]:
    """(the text, its name for messages) of a packaged preset (``folder/<name>.toml`` in
    ``package``) or of a TOML file.

    Raises:
        ``error`` with field ``key``: neither a preset nor a file, or unreadable.
    """
    name = str(name_or_path)
    if name in presets:
        ref = resources.files(package).joinpath(f"{folder}/{name}.toml")
        return ref.read_text(), f"preset '{name}'"
    path = Path(name)
    if not path.is_file():
        raise error(
            key,
            f"'{name}' is neither a preset nor a file",
            f"one of {', '.join(presets)}, or a TOML file",
        )
    try:
        return path.read_text(encoding="utf-8"), str(path)
    except (OSError, UnicodeDecodeError) as exc:
        raise error(key, f"cannot read {path}: {exc}", "a UTF-8 TOML file") from None


def table_of_preset_or_file(
    name_or_path: str | Path,
    presets: tuple[str, ...],
    package: str,
    folder: str,
    key: str,
    error: type[InvalidInputError] = InvalidInputError,
) -> tuple[dict[str, Any], str]:
    """(the parsed table, its name for messages) of a preset or a TOML file
    (:func:`preset_or_file`).

    Raises:
        ``error`` with field ``key``: neither a preset nor a file, unreadable, or not
            TOML.
    """
    text, source = preset_or_file(name_or_path, presets, package, folder, key, error)
    try:
        return parse_toml(text, source, error), source
    except InvalidInputError as exc:
        raise error(key, f"{source} is {exc.problem}", "valid TOML") from None


def parse_toml(
    text: str, source: str, error: type[InvalidInputError] = InvalidInputError
) -> dict[str, Any]:
    """The table a TOML text holds (the text of a file named ``source``).

    Raises:
        ``error`` with field ``"<source>: (file)"``: not TOML.
    """
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{source}: (file)", f"not TOML ({exc})", "valid TOML") from None
