"""Reading a small JSON file that must hold one object: the one home of its error handling.

Profiles (:func:`envs.profile.read_profile_fields`), model cards (:func:`icrl.artifacts.read_card`), and the
architecture and normalisation files of ``certify import-policy`` (:mod:`certify.policy_import`) are all JSON
objects written or edited by hand. Each caller names its own exception type and the fix to print, so the
message stays the caller's while the three failure modes (unreadable file, invalid JSON, not an object) are
told apart in one place.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

__all__ = ["read_json_object"]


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
