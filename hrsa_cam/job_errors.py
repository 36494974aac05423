"""Where in a YAML job file an error is, and how to say it in one line.

The job schema (:mod:`hrsa_cam.job`) is validated by pydantic, which names a bad value by its
location in the data (``("operations", 0, "raster", "stepover_mm")``). This module maps such a
location onto the YAML node tree (``yaml.compose``) to find the line, drops pydantic's union and
discriminator labels from the key path, words each pydantic error type as a short message (with
a "did you mean" for an unknown key) and builds the one :class:`~hrsa_cam.exceptions.JobError`
the user sees: ``job.yaml:12: operations.0.stepover_mm: must be > 0, got -1``.

It also reads the YAML (:func:`load_yaml`) more strictly than ``yaml.safe_load``: an alias
(``*name``, also in ``<<: *name``) is refused, so an alias bomb cannot expand a few lines into
gigabytes; a key given twice in a mapping is an error instead of the last one winning; nesting
deeper than :data:`MAX_YAML_DEPTH` is an error instead of a ``RecursionError``.

It knows nothing of the schema itself: the callers pass the root model.
"""

from __future__ import annotations

import difflib
import re
from collections.abc import Sequence
from typing import Any

import pydantic
import yaml
from pydantic import BaseModel
from pydantic_core import ErrorDetails

from .exceptions import JobError

__all__ = [
    "MAX_YAML_DEPTH",
    "field_names",
    "job_error_from_validation",
    "line_at",
    "load_yaml",
    "node_at",
    "short_value",
    "yaml_kind",
]

#: Location parts, as a pydantic error or a key path gives them: keys and list indices.
Loc = Sequence[Any]

#: Deepest nesting of mappings and lists a job file may have (a job needs about 6 levels; the
#: YAML composer recurses and would overflow Python's stack near 500).
MAX_YAML_DEPTH = 64


class _Refused(yaml.YAMLError):
    """A YAML construct the job format does not allow, at a mark."""

    def __init__(self, problem: str, mark: Any) -> None:
        super().__init__(problem)
        self.problem, self.problem_mark = problem, mark


class _StrictLoader(yaml.SafeLoader):
    """``SafeLoader`` without aliases, duplicate keys or unbounded nesting (module docstring),
    reading ``1e-3`` as a number as YAML 1.2 does (YAML 1.1 wants ``1.0e-3``)."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node | None:
        if self.check_event(yaml.AliasEvent):
            raise _Refused(
                "aliases (*name) are not allowed in a job file; write the value out",
                self.peek_event().start_mark,
            )
        self._depth += 1
        try:
            if self._depth > MAX_YAML_DEPTH:
                raise _Refused(
                    f"nested deeper than {MAX_YAML_DEPTH} levels", self.peek_event().start_mark
                )
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def compose_mapping_node(self, anchor: Any) -> yaml.MappingNode:
        node = super().compose_mapping_node(anchor)
        seen: set[str] = set()
        for key, _ in node.value:
            if not isinstance(key, yaml.ScalarNode):
                raise _Refused("mapping keys must be plain names", key.start_mark)
            if key.value in seen:
                raise _Refused(
                    f"key {short_value(key.value)} appears twice in this mapping", key.start_mark
                )
            seen.add(key.value)
        return node


_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def load_yaml(text: str) -> tuple[Any, yaml.Node | None]:
    """Parse one YAML document strictly (module docstring): ``(data, node tree)``; both None
    for an empty document.

    Raises:
        yaml.YAMLError: malformed YAML or a refused construct, with ``problem`` and
            ``problem_mark`` set.
    """
    loader = _StrictLoader(text)
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    finally:
        loader.dispose()
    return data, node


def node_at(root: yaml.Node | None, loc: Loc) -> tuple[yaml.Node | None, bool]:
    """Follow a pydantic error location through the YAML node tree.

    Returns the deepest node found and whether the whole path resolved. Discriminator tags that
    pydantic inserts into the location (``operations.0.raster.stepover_mm``) are skipped.
    """
    node = root
    for part in loc:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if k.value == str(part):
                    node = v
                    break
            else:
                tags = {v.value for k, v in node.value if k.value == "type"}
                if str(part) in tags:
                    continue
                return node, False
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            if part >= len(node.value):
                return node, False
            node = node.value[part]
        else:
            return node, False
    return node, True


def line_at(root: yaml.Node | None, loc: Loc) -> int | None:
    """The 1-based line of the node at ``loc`` (or of the deepest node on the way), or None."""
    node, _ = node_at(root, loc)
    return node.start_mark.line + 1 if node is not None else None


def _key_node(root: yaml.Node | None, loc: Loc) -> yaml.Node | None:
    """The key node of the last location element (for unknown keys)."""
    parent, ok = node_at(root, loc[:-1])
    if ok and isinstance(parent, yaml.MappingNode):
        for k, _ in parent.value:
            if k.value == str(loc[-1]):
                return k
    return None


def field_names(model: type[BaseModel]) -> set[str]:
    """Every field name of ``model`` and of the models nested in its fields."""
    names: set[str] = set()
    stack: list[type[BaseModel]] = [model]
    seen: set[type] = set()
    while stack:
        current = stack.pop()
        if current in seen:
            continue
        seen.add(current)
        for name, field in current.model_fields.items():
            names.add(name)
            stack.extend(_models_in(field.annotation))
    return names


def _models_in(annotation: Any) -> list[type[BaseModel]]:
    out: list[type[BaseModel]] = []
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    for arg in getattr(annotation, "__args__", ()) or ():
        out.extend(_models_in(arg))
    meta = getattr(annotation, "__metadata__", None)
    if meta is not None:
        out.extend(_models_in(getattr(annotation, "__origin__", None)))
    return out


def short_value(value: Any) -> str:
    """A value as an error message quotes it: short lists literally, long text cut."""
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list | tuple):
        return "a list" if len(value) > 4 else repr(list(value))
    text = repr(value)
    return text if len(text) <= 40 else text[:37] + "..."


def yaml_kind(value: Any) -> str:
    """What a YAML value is, in words ("a list", "a mapping", "int 3")."""
    if isinstance(value, list | tuple):
        return "a list"
    if isinstance(value, dict):
        return "a mapping"
    if value is None:
        return "nothing (null)"
    return f"{type(value).__name__} {short_value(value)}"


_BOUNDS = {
    "greater_than": ">",
    "greater_than_equal": ">=",
    "less_than": "<",
    "less_than_equal": "<=",
}


def _describe(error: ErrorDetails, names: set[str]) -> str:
    """One pydantic error as a short message; ``names`` are the known keys (for hints)."""
    kind, ctx, got = error["type"], error.get("ctx", {}), error.get("input")
    if kind == "extra_forbidden":
        key = str(error["loc"][-1])
        close = difflib.get_close_matches(key, sorted(names), n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        return f"unknown key{hint}"
    if kind == "missing":
        return "required key is missing"
    if kind in _BOUNDS:
        bound = next(iter(ctx.values()))
        return f"must be {_BOUNDS[kind]} {bound:g}, got {short_value(got)}"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return f"expected a mapping, got {yaml_kind(got)}"
    if kind in ("tuple_type", "list_type"):
        return f"expected a list, got {yaml_kind(got)}"
    if kind in ("too_short", "too_long"):
        return f"{error['msg'][0].lower()}{error['msg'][1:]}"
    if kind == "union_tag_invalid":
        tag = short_value(ctx.get("tag"))
        return f"unknown type {tag}, expected one of {ctx.get('expected_tags')}"
    if kind == "union_tag_not_found":
        return "every item needs a 'type' key"
    if kind == "literal_error":
        return f"expected {ctx.get('expected')}, got {short_value(got)}"
    if kind in ("float_parsing", "float_type", "int_parsing", "int_type"):
        if isinstance(got, bool):
            return f"expected a number, got the boolean {str(got).lower()}"
        return f"expected a number, got {short_value(got)}"
    if kind == "bool_type":
        return f"expected true or false, got {short_value(got)}"
    if kind == "finite_number":
        return f"must be finite, got {short_value(got)}"
    if kind == "value_error":
        return str(ctx.get("error", error["msg"]))
    if kind == "string_pattern_mismatch":
        return f"must match {ctx.get('pattern')}, got {short_value(got)}"
    msg = error["msg"]
    return f"{msg[0].lower()}{msg[1:]}, got {short_value(got)}"


def _is_label(part: Any) -> bool:
    """A union branch label pydantic puts in a location ("tuple[...]", "JointRangeSpec")."""
    return isinstance(part, str) and (not part.isidentifier() or part[:1].isupper())


def _clean_loc(root: yaml.Node | None, loc: Loc) -> list[Any]:
    """Drop discriminator tags and union member names from a pydantic location."""
    out: list[Any] = []
    node = root
    for part in loc:
        if isinstance(node, yaml.MappingNode):
            match = [v for k, v in node.value if k.value == str(part)]
            if match:
                out.append(part)
                node = match[0]
                continue
            tags = {v.value for k, v in node.value if k.value == "type"}
            if str(part) in tags or _is_label(part):
                continue
            out.append(part)
            node = None
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            out.append(part)
            node = node.value[part] if part < len(node.value) else None
        else:
            if _is_label(part):
                continue
            out.append(part)
            node = None
    return out


def _short_key(loc: Loc, limit: int = 40) -> str:
    """A dotted key path with every part cut to ``limit`` characters (a key can be 1,024)."""
    return ".".join(p if len(p) <= limit else p[: limit - 3] + "..." for p in map(str, loc))


def job_error_from_validation(
    exc: pydantic.ValidationError, root: yaml.Node, file: str, schema: type[BaseModel]
) -> JobError:
    """The one :class:`JobError` to report for a failed validation of ``schema``.

    Of all the errors, an unknown key comes first (a typo also makes the intended key
    "missing"), then the one met first reading the file; the message counts the other places
    that are wrong.
    """
    names = field_names(schema)
    located = []
    errors = exc.errors()
    locs = [tuple(e["loc"]) for e in errors]
    for error in errors:
        # A container's error caused by a bad item inside it is noise (an item that failed
        # validation also makes the list look too short).
        own = tuple(error["loc"])
        if any(len(o) > len(own) and o[: len(own)] == own for o in locs):
            continue
        loc = _clean_loc(root, error["loc"])
        unknown = error["type"] == "extra_forbidden"
        node = _key_node(root, loc) if unknown else node_at(root, loc)[0]
        line = node.start_mark.line + 1 if node is not None else None
        located.append((not unknown, line or 0, _short_key(loc), _describe(error, names)))
    located.sort(key=lambda t: (t[0], t[1]))
    _, line, key, message = located[0]
    # Unions report one error per branch; count the distinct places that are wrong.
    extra = len({(ln, k) for _, ln, k, _ in located}) - 1
    if extra > 0:
        message += f" (and {extra} more {'error' if extra == 1 else 'errors'})"
    return JobError(message, file=file, key=key or None, line=line or None)
