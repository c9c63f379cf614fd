"""Hand-written JSON objects: reading one from a file, and checking its keys against a dataclass's fields.

Both are the one home of their error handling.

Profiles (:func:`envs.profile.read_profile_fields`), model cards (:func:`icrl.rl.artifacts.read_card`), and the
architecture and normalisation files of ``certify import-policy`` (:mod:`certify.app.policy_import`) are all JSON
objects written or edited by hand. Each caller names its own exception type and the fix to print, so the
message stays the caller's while the three failure modes (unreadable file, invalid JSON, not an object) are
told apart in one place, and every read is bounded: at most :data:`MAX_JSON_BYTES` bytes and
:data:`MAX_JSON_DEPTH` levels of nesting (:func:`loads_bounded`, also used for JSON found inside other files).
Typed configurations built from such objects (:class:`envs.profile.EnvProfile`,
:class:`icrl.rl.ppo_lagrangian.PPOLagConfig`) refuse unknown keys with :func:`refuse_unknown_fields`.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["read_json_object", "read_capped", "loads_bounded", "json_depth", "refuse_unknown_fields", "MAX_JSON_BYTES",
           "MAX_JSON_DEPTH"]

#: The largest hand-written JSON file read (model cards are about 10 kB).
MAX_JSON_BYTES = 16 * 1024 * 1024
#: The deepest nesting of objects and lists accepted (model cards nest 6 levels).
MAX_JSON_DEPTH = 64


def read_capped(path: str | os.PathLike[str], limit: int) -> bytes | None:
    """The bytes of ``path``, or ``None`` if it holds more than ``limit`` bytes; never more than that is read or
    allocated, whatever the file claims or grows to while it is read.

    Raises:
        OSError: if the file cannot be read.
    """
    with Path(path).open("rb") as fh:
        if os.fstat(fh.fileno()).st_size > limit:
            return None
        chunks, total = [], 0
        while chunk := fh.read(min(1 << 20, limit + 1 - total) or 1):
            chunks.append(chunk)
            total += len(chunk)
            if total > limit:
                return None
    return b"".join(chunks)


def json_depth(value: Any) -> int:
    """The nesting depth of a parsed JSON value (a scalar is 0, ``[]`` and ``{}`` are 1), counted without recursion."""
    deepest, stack = 0, [(value, 0)]
    while stack:
        item, depth = stack.pop()
        if isinstance(item, (dict, list)):
            depth += 1
            deepest = max(deepest, depth)
            stack.extend((child, depth) for child in (item.values() if isinstance(item, dict) else item))
    return deepest


def loads_bounded(text: str | bytes, *, what: str, fix: str = "", error: type[Exception] = ValueError) -> Any:
    """``json.loads(text)`` within the bounds: at most :data:`MAX_JSON_BYTES` and :data:`MAX_JSON_DEPTH` levels.

    Args:
        text: The JSON text.
        what: How the message names where it came from.
        fix: What to do, appended after ``"; "``.
        error: The exception type to raise.

    Raises:
        error: text too long, not UTF-8, not JSON, or nested too deep (never a ``RecursionError``).
    """
    tail = f"; {fix}" if fix else ""
    if len(text) > MAX_JSON_BYTES:
        raise error(f"{what} is larger than the limit of {MAX_JSON_BYTES} bytes for a JSON file{tail}")
    try:
        value = json.loads(text.decode("utf-8") if isinstance(text, bytes) else text)
    except UnicodeDecodeError as exc:
        raise error(f"{what} is not UTF-8 text ({exc.reason}){tail}") from None
    except json.JSONDecodeError as exc:
        raise error(f"{what} is not valid JSON ({exc}){tail}") from None
    except RecursionError:
        raise error(f"{what} nests deeper than the limit of {MAX_JSON_DEPTH} levels{tail}") from None
    if json_depth(value) > MAX_JSON_DEPTH:
        raise error(f"{what} nests deeper than the limit of {MAX_JSON_DEPTH} levels{tail}")
    return value


def read_json_object(path: str | os.PathLike[str], *, what: str, fix: str = "",
                     error: type[Exception] = ValueError) -> dict[str, Any]:
    """The JSON object stored in ``path``.

    Args:
        path: The file.
        what: How the message names the file, e.g. ``"profile /x/p.json"``.
        fix: What the user should do, appended to every message after ``"; "`` (empty: nothing appended).
        error: The exception type to raise (the caller's own, e.g. ``ArtifactError``).

    Returns:
        The parsed object, a ``dict``.

    Raises:
        error: if the file cannot be read, is larger than :data:`MAX_JSON_BYTES` or nested deeper than
            :data:`MAX_JSON_DEPTH`, is not UTF-8 JSON, or holds something other than an object.
    """
    tail = f"; {fix}" if fix else ""
    try:
        data = read_capped(path, MAX_JSON_BYTES)
    except OSError as exc:
        raise error(f"{what} cannot be read ({exc.strerror or exc}){tail}") from None
    if data is None:
        raise error(f"{what} is larger than the limit of {MAX_JSON_BYTES} bytes for a JSON file{tail}")
    value = loads_bounded(data, what=what, fix=fix, error=error)
    if not isinstance(value, dict):
        raise error(f"{what} must hold a JSON object, got {type(value).__name__}{tail}")
    return value


def refuse_unknown_fields(cls: type, values: Mapping[str, Any], what: str) -> None:
    """Raise ``ValueError("<what> [...]; the fields are [...]")`` if ``values`` has a key no field of ``cls`` has.

    Args:
        cls: A dataclass.
        values: The keys to check (a parsed JSON object, keyword arguments).
        what: The message's start, e.g. ``"unknown profile field(s)"``.

    Raises:
        ValueError: naming the unknown keys and listing the known ones.
    """
    known = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ValueError(f"{what} {unknown}; the fields are {sorted(known)}")
