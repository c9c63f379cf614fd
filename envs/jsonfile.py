"""Hand-written JSON objects: reading one from a file, and checking its keys against a dataclass's fields.

Both are the one home of their error handling.

Profiles (:func:`envs.profile.read_profile_fields`), model cards (:func:`icrl.artifacts.read_card`), and the
architecture and normalisation files of ``certify import-policy`` (:mod:`certify.policy_import`) are all JSON
objects written or edited by hand. Each caller names its own exception type and the fix to print, so the
message stays the caller's while the three failure modes (unreadable file, invalid JSON, not an object) are
told apart in one place. Typed configurations built from such objects (:class:`envs.profile.EnvProfile`,
:class:`icrl.ppo_lagrangian.PPOLagConfig`) refuse unknown keys with :func:`refuse_unknown_fields`.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = ["read_json_object", "refuse_unknown_fields"]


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
        error: if the file cannot be read, is not UTF-8 JSON, or holds something other than an object.
    """
    tail = f"; {fix}" if fix else ""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{what} cannot be read ({exc.strerror or exc}){tail}") from None
    except UnicodeDecodeError as exc:
        raise error(f"{what} is not UTF-8 text ({exc.reason}){tail}") from None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise error(f"{what} is not valid JSON ({exc}){tail}") from None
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
