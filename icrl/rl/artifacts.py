"""Trained networks on disk: safetensors weights plus a JSON card, loaded with validation and never unpickled.

Every artifact is two files with the same stem::

    expert.safetensors   the tensors (safetensors format: a JSON header and raw little-endian data; loading
                         it cannot run code, unlike ``torch.load``/pickle)
    expert.json          the card: what it is (kind, env, architecture, tensor names and shapes, SHA-256 of
                         the weights file) and how it was made (command, seed, git revision of the code
                         the process imported and whether its tree was dirty, wall time, environment
                         steps, metrics, config, library versions, creation time)

:func:`load_artifact` checks, in this order, before it builds anything: the weights file exists; it is a
well-formed safetensors file (a pickle/``torch.save`` file or a truncated file is refused, with the file
named and the fix given); the card exists and is a valid card of the expected kind; the weights' SHA-256
equals the card's. :func:`load_policy`/:func:`load_critics` then check that tensor names and shapes match the
architecture in the card, that the card's env is the one asked for and that the network's input size matches
the env's observation size (:func:`check_env`; a caller that knows the file's role passes the command producing
it, so a model of another env is told the right fix). Every failure raises :class:`ArtifactError`.

Where an env's artifacts are shipped, and which role each one plays, is :mod:`certify.app.store`'s business (with
the roles table in :mod:`icrl.roles`); this module only knows files.
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import tempfile
import contextlib
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import safetensors
import safetensors.torch
import torch
from torch import nn

import envs
from envs.jsonfile import loads_bounded, read_capped, read_json_object
from icrl.rl.policy import GaussianPolicy, ValueNet

__all__ = [
    "ArtifactError",
    "FORMAT",
    "FORMAT_VERSION",
    "weights_path",
    "card_path",
    "retrain_hint",
    "git_revision",
    "atomic_write_bytes",
    "atomic_write_json",
    "read_safetensors",
    "write_safetensors",
    "safetensors_metadata",
    "save_artifact",
    "load_artifact",
    "read_card",
    "save_policy",
    "load_policy",
    "save_critics",
    "load_critics",
    "file_dtype",
    "build_in_file_dtype",
    "check_layout",
    "check_weights",
    "check_policy_outputs",
    "check_env",
    "MAX_WEIGHTS_BYTES",
    "MAX_NETWORK_GAIN",
]

FORMAT = "saferl-certify/artifact"
FORMAT_VERSION = 1

_REQUIRED_CARD_KEYS = ("format", "format_version", "kind", "env", "architecture", "tensors", "sha256")
_MAX_HEADER_BYTES = 100 * 1024 * 1024
#: The largest weights file read (the shipped ones are well under 1 MiB).
MAX_WEIGHTS_BYTES = 512 * 1024 * 1024
#: The largest product-of-norms gain of a network's Linear layers (:func:`check_weights`): with it, an input of
#: norm up to 1e8 gives pre-activations below 1e38, inside float32's range (3.4e38). The shipped networks' gains
#: are 50 to 1.5e4.
MAX_NETWORK_GAIN = 1e30
#: Tensors that may hold ±inf: the action box of a policy whose actions are unbounded.
_INF_ALLOWED = ("action_low", "action_high")


class ArtifactError(Exception):
    """A trained artifact is missing, corrupt, unsafe, or does not fit; the message says how to fix it."""


# -- file names ----------------------------------------------------------------------------------------------
def weights_path(path: str | os.PathLike[str], default_stem: str) -> Path:
    """``dir`` → ``dir/<default_stem>.safetensors``; ``x`` → ``x.safetensors``; ``x.safetensors`` unchanged."""
    p = Path(path)
    if p.is_dir():
        return p / f"{default_stem}.safetensors"
    if p.suffix != ".safetensors":
        if p.suffix == ".json":
            return p.with_suffix(".safetensors")
        return p.with_name(p.name + ".safetensors")
    return p


def card_path(weights: str | os.PathLike[str]) -> Path:
    """The card beside a weights file: same stem, ``.json``."""
    return Path(weights).with_suffix(".json")


def retrain_hint(env: str | None) -> str:
    """How to re-create a missing or bad artifact of ``env`` (or of an unknown env), for error messages."""
    if env:
        return f"re-run `certify train expert --env {env}` (or restore the file from the package/run directory)"
    return "re-create it with the command that produced it (see the card's 'command'), e.g. `certify train expert`"


# -- provenance ----------------------------------------------------------------------------------------------
def _git(*args: str) -> str | None:
    """Output of ``git <args>`` in this package's source tree, or ``None`` if git or the repository is absent."""
    try:
        out = subprocess.run(
            ["git", *args],
            cwd=Path(__file__).resolve().parent,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() if out.returncode == 0 else None


def git_revision() -> str:
    """``git rev-parse HEAD`` of the source tree this package is imported from (now), or ``"unknown"``."""
    rev = _git("rev-parse", "HEAD")
    return rev if rev is not None and len(rev) >= 7 else "unknown"


def _git_dirty() -> bool | None:
    status = _git("status", "--porcelain", "--untracked-files=no")
    return None if status is None else bool(status)


# The revision of the code this process imported: a long training run records where its code came from,
# even if HEAD moves while it runs. Cards store it as ``git_revision`` (and HEAD at save time if different).
_SOURCE_REVISION: str = git_revision()
_SOURCE_DIRTY: bool | None = _git_dirty() if _SOURCE_REVISION != "unknown" else None


def _library_versions() -> dict[str, str]:
    versions = {"python": sys.version.split()[0], "torch": torch.__version__, "numpy": np.__version__}
    versions["gymnasium"] = gymnasium.__version__
    versions["safetensors"] = getattr(safetensors, "__version__", "unknown")
    try:
        versions["pybullet"] = importlib.metadata.version("pybullet")
    except importlib.metadata.PackageNotFoundError:
        versions["pybullet"] = "not installed"
    return versions


def _machine() -> dict[str, str]:
    """The machine an artifact was made on: architecture and CPU model.

    Float kernels differ between CPUs, and a rollout or a sign-gradient attack turns a last-bit difference into a
    different trajectory: with the same code and library versions, Ant-Velocity's clean evaluation gave cost 0.36
    on the machine that trained it and 0.58 on an AMD EPYC (results/README.md). The card records the CPU so that
    such a difference can be traced.
    """
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {"arch": platform.machine() or "unknown", "cpu": cpu, "torch_threads": str(torch.get_num_threads())}


# -- atomic writes -------------------------------------------------------------------------------------------
def atomic_write_bytes(path: str | os.PathLike[str], data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically: a temporary file in the same directory, fsync, ``os.replace``.

    A reader (or a killed writer) sees either the old file or the complete new one, never a partial file.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_json(path: str | os.PathLike[str], obj: Any) -> Path:
    """Write ``obj`` as indented JSON to ``path`` atomically (see :func:`atomic_write_bytes`)."""
    text = json.dumps(obj, indent=2, sort_keys=False, allow_nan=True) + "\n"
    return atomic_write_bytes(path, text.encode("utf-8"))


# -- safetensors, read defensively ---------------------------------------------------------------------------
def _sniff_unsafe(head: bytes) -> str | None:
    """Name the format of a file that is clearly not safetensors (pickle, torch.save zip), else ``None``."""
    if len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5:
        return "a Python pickle"
    if head.startswith(b"PK\x03\x04"):
        return "a zip archive (torch.save format, which contains a pickle)"
    if head.startswith(b"\x93NUMPY"):
        return "a numpy .npy file"
    return None


def read_safetensors(path: str | os.PathLike[str], hint: str | None = None) -> tuple[dict[str, torch.Tensor], bytes]:
    """Read a safetensors file after checking that it is one; nothing in the file is ever executed.

    Args:
        path: The ``.safetensors`` file.
        hint: What to do about a bad file (appended to the error message).

    Returns:
        The tensors and the raw file bytes (for hashing).

    Raises:
        ArtifactError: missing file, a pickle/zip/npy file, a truncated or malformed file.
    """
    path = Path(path)
    fix = f"; {hint}" if hint else ""
    if not path.is_file():
        raise ArtifactError(f"artifact {path} does not exist{fix}")
    data = read_capped(path, MAX_WEIGHTS_BYTES)
    if data is None:
        raise ArtifactError(f"{path} is larger than the limit of {MAX_WEIGHTS_BYTES} bytes for a weights file{fix}")
    # A safetensors file is an 8-byte little-endian header length followed by a JSON object; only when that
    # structure is absent do we name the format (the length's first byte may well be 0x80, like a pickle's).
    structured = len(data) >= 9 and data[8:9] == b"{" and int.from_bytes(data[:8], "little") <= len(data) - 8
    unsafe = None if structured else _sniff_unsafe(data[:8])
    if unsafe is not None:
        raise ArtifactError(
            f"{path} is {unsafe}, not a safetensors file; refusing to load it (unpickling can run arbitrary "
            f"code){fix}"
        )
    if len(data) < 8:
        raise ArtifactError(f"{path} is truncated ({len(data)} bytes, no safetensors header){fix}")
    header_len = int.from_bytes(data[:8], "little")
    if header_len > min(len(data) - 8, _MAX_HEADER_BYTES):
        raise ArtifactError(
            f"{path} is truncated or not a safetensors file (header length {header_len} > {len(data) - 8} bytes "
            f"available){fix}"
        )
    header = loads_bounded(data[8 : 8 + header_len], what=f"{path}'s safetensors header", fix=hint or "",
                           error=ArtifactError)
    if not isinstance(header, dict):
        raise ArtifactError(f"{path} has a malformed safetensors header (not a JSON object){fix}")
    body = len(data) - 8 - header_len
    ends = [
        entry["data_offsets"][1]
        for name, entry in header.items()
        if name != "__metadata__" and isinstance(entry, dict) and isinstance(entry.get("data_offsets"), list)
    ]
    if ends and max(ends) > body:
        raise ArtifactError(f"{path} is truncated (tensor data needs {max(ends)} bytes, file has {body}){fix}")
    try:
        tensors = safetensors.torch.load(data)
    except Exception as exc:  # safetensors raises its own error types; all mean "bad file"
        raise ArtifactError(f"{path} is not a valid safetensors file ({exc}){fix}") from None
    return tensors, data


def safetensors_metadata(data: bytes) -> dict[str, str]:
    """The ``__metadata__`` string map of a safetensors file's bytes (already checked by :func:`read_safetensors`)."""
    header_len = int.from_bytes(data[:8], "little")
    meta = json.loads(data[8 : 8 + header_len].decode("utf-8")).get("__metadata__") or {}
    return {str(k): str(v) for k, v in meta.items()}


def write_safetensors(
    path: str | os.PathLike[str], tensors: Mapping[str, torch.Tensor], metadata: Mapping[str, str] | None = None
) -> bytes:
    """Write tensors to a safetensors file atomically; returns the bytes written."""
    clean = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    data = safetensors.torch.save(clean, metadata=dict(metadata) if metadata else None)
    atomic_write_bytes(path, data)
    return data


# -- generic artifacts ---------------------------------------------------------------------------------------
def _jsonable(obj: Any) -> Any:
    """Turn numpy scalars/arrays, tuples and Paths into plain JSON values."""
    if isinstance(obj, Mapping):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    return obj


def save_artifact(
    path: str | os.PathLike[str],
    tensors: Mapping[str, torch.Tensor],
    *,
    kind: str,
    env: str,
    architecture: Mapping[str, Any],
    command: str | None = None,
    seed: int | None = None,
    wall_time_s: float | None = None,
    steps: int | None = None,
    metrics: Mapping[str, Any] | None = None,
    config: Mapping[str, Any] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> Path:
    """Write ``<path>.safetensors`` and its card ``<path>.json`` (each atomically; weights first).

    Args:
        path: The weights file (``.safetensors`` added if missing).
        tensors: Name → tensor.
        kind: What the artifact is (``"gaussian_policy"``, ``"value_critics"``, …).
        env: The env it belongs to.
        architecture: JSON description from which the loader rebuilds the network.
        command: The command that produced it (default: this process's ``sys.argv``).
        seed: The seed that produced it.
        wall_time_s: Wall-clock time spent producing it.
        steps: Environment steps used.
        metrics: Evaluation metrics.
        config: The full configuration used.
        extra: More card fields.

    Returns:
        The weights path.
    """
    weights = weights_path(path, kind)
    data = write_safetensors(weights, tensors)
    card: dict[str, Any] = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "env": env,
        "architecture": _jsonable(dict(architecture)),
        "tensors": {k: list(v.shape) for k, v in tensors.items()},
        "sha256": hashlib.sha256(data).hexdigest(),
        "weights_file": weights.name,
        "command": command if command is not None else " ".join(sys.argv),
        "seed": seed,
        "git_revision": _SOURCE_REVISION,
        "git_dirty": _SOURCE_DIRTY,
        "wall_time_s": wall_time_s,
        "steps": steps,
        "metrics": _jsonable(dict(metrics or {})),
        "config": _jsonable(dict(config or {})),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "library_versions": _library_versions(),
        "machine": _machine(),
    }
    head = git_revision()
    if head != _SOURCE_REVISION:
        card["git_head_at_save"] = head
    if extra:
        card.update(_jsonable(dict(extra)))
    atomic_write_json(card_path(weights), card)
    return weights


def read_card(path: str | os.PathLike[str], hint: str | None = None) -> dict[str, Any]:
    """Read and check the JSON card of an artifact (``path`` is the weights file or the card).

    Raises:
        ArtifactError: missing, unparsable or incomplete card.
    """
    card_file = card_path(weights_path(path, "policy"))
    fix = f"; {hint}" if hint else ""
    if not card_file.is_file():
        raise ArtifactError(f"the card {card_file} of artifact {card_file.with_suffix('.safetensors')} is missing{fix}")
    card = read_json_object(card_file, what=f"the card {card_file}", fix=hint or "", error=ArtifactError)
    missing = [k for k in _REQUIRED_CARD_KEYS if k not in card]
    if missing:
        raise ArtifactError(f"the card {card_file} lacks {', '.join(missing)}{fix}")
    types = {"kind": str, "env": str, "architecture": dict, "tensors": dict, "sha256": str}
    wrong = [k for k, t in types.items() if not isinstance(card[k], t)]
    if wrong:
        raise ArtifactError(f"the card {card_file} has a malformed {wrong[0]!r} (a {type(card[wrong[0]]).__name__}, "
                            f"expected a {types[wrong[0]].__name__}){fix}")
    if card["format"] != FORMAT or card["format_version"] != FORMAT_VERSION:
        raise ArtifactError(
            f"the card {card_file} is format {card['format']!r} v{card['format_version']}, expected {FORMAT!r} "
            f"v{FORMAT_VERSION}{fix}"
        )
    return card


def load_artifact(
    path: str | os.PathLike[str], *, kind: str | None = None, default_stem: str = "policy", hint: str | None = None
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Load and check an artifact's tensors and card (see the module docstring for the checks).

    Args:
        path: The weights file, its card, its stem, or a directory holding ``<default_stem>.safetensors``.
        kind: Required card kind, if any.
        default_stem: File stem used when ``path`` is a directory.
        hint: How to re-create the file, for error messages (default: re-train the env's expert).

    Returns:
        ``(tensors, card)``.

    Raises:
        ArtifactError: on any failed check; the message names the file and the fix.
    """
    weights = weights_path(path, default_stem)
    card_env: str | None = None
    try:  # the card (if readable) tells which env to re-train; only used for the hint
        card_env = read_json_object(card_path(weights), what="card", error=ArtifactError).get("env")
    except ArtifactError:
        card_env = None
    if hint is None:
        hint = retrain_hint(card_env if isinstance(card_env, str) else None)
    tensors, data = read_safetensors(weights, hint=hint)
    card = read_card(weights, hint=hint)
    if kind is not None and card["kind"] != kind:
        raise ArtifactError(f"{weights} is a {card['kind']!r} artifact, expected {kind!r}; pass the right file")
    digest = hashlib.sha256(data).hexdigest()
    if digest != card["sha256"]:
        raise ArtifactError(
            f"{weights} does not match its card {card_path(weights)} (SHA-256 {digest[:12]}… ≠ "
            f"{str(card['sha256'])[:12]}…): the weights were replaced or corrupted; {hint}"
        )
    return tensors, card


def file_dtype(tensors: Mapping[str, torch.Tensor], prefix: str = "") -> torch.dtype:
    """The floating dtype of an artifact's tensors (under ``prefix``): the one they share, else float32.

    A module is built in this dtype (:func:`build_in_file_dtype`), so what a loaded file holds does not
    depend on the caller's ``torch.get_default_dtype()``.
    """
    found = {v.dtype for k, v in tensors.items() if k.startswith(prefix) and v.is_floating_point()}
    return found.pop() if len(found) == 1 else torch.float32


@contextlib.contextmanager
def _default_dtype(dtype: torch.dtype) -> Iterator[None]:
    old = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        yield
    finally:
        torch.set_default_dtype(old)


def build_in_file_dtype(factory: Callable[[], nn.Module], tensors: Mapping[str, torch.Tensor],
                        prefix: str = "") -> nn.Module:
    """``factory()`` with torch's default dtype set to the file's (:func:`file_dtype`) while it runs.

    The module's parameters and buffers then have the dtypes the file was written with, whatever the
    caller's default dtype (e.g. after ``torch.set_default_dtype(torch.float64)``); buffers a module
    creates with an explicit dtype keep it. The module is first built on torch's ``meta`` device (no memory),
    and only built for real if it holds no more numbers than ``tensors``.

    Raises:
        ValueError: if the module described is larger than the file's tensors.
    """
    with _default_dtype(file_dtype(tensors, prefix)):
        with torch.device("meta"):  # first without memory: a card may describe a network far larger than its file
            sizes = [v.numel() for v in factory().state_dict().values()]
        held = sum(v.numel() for k, v in tensors.items() if k.startswith(prefix))
        if sum(sizes) > held:
            raise ValueError(f"it describes a network of {sum(sizes)} numbers, the file holds {held}")
        return factory()


def check_layout(
    module: nn.Module, tensors: Mapping[str, torch.Tensor], weights: Path, hint: str, prefix: str = ""
) -> dict[str, torch.Tensor]:
    """Check that ``tensors`` (names under ``prefix``) have exactly the module's names, shapes and dtypes.

    Wrong names or shapes mean the file does not hold this architecture (``hint`` says how to re-create
    it); a wrong dtype alone means the tensors were written in another precision than the module's,
    which re-training would not fix, so that message says to re-save the file in one dtype instead. The
    values are then checked finite and of a sane size (:func:`check_weights`).
    """
    expected = {prefix + k: v for k, v in module.state_dict().items()}
    got = {k: v for k, v in tensors.items() if k.startswith(prefix)}
    problems: list[str] = []
    missing = sorted(set(expected) - set(got))
    unexpected = sorted(set(got) - set(expected))
    if missing:
        problems.append(f"missing {missing}")
    if unexpected:
        problems.append(f"unexpected {unexpected}")
    dtypes: list[str] = []
    for name in sorted(set(expected) & set(got)):
        if tuple(got[name].shape) != tuple(expected[name].shape):
            problems.append(f"{name} has shape {list(got[name].shape)}, expected {list(expected[name].shape)}")
        elif got[name].dtype != expected[name].dtype:
            dtypes.append(f"{name} has dtype {got[name].dtype}, expected {expected[name].dtype}")
    if problems:
        raise ArtifactError(
            f"{weights}: tensors do not match the architecture in its card ({'; '.join(problems + dtypes)}); {hint}"
        )
    if dtypes:
        raise ArtifactError(
            f"{weights}: tensor dtypes do not match the module's ({'; '.join(dtypes)}); the file mixes precisions: "
            "load it with safetensors, cast every floating tensor to one dtype and save it again with "
            "certify.app.store.save_role (the weights themselves need no re-training)"
        )
    check_weights(got, str(weights), hint)
    return {k[len(prefix) :]: v for k, v in got.items()}


def check_weights(tensors: Mapping[str, torch.Tensor], where: str, fix: str,
                  error: type[Exception] = ArtifactError) -> None:
    """Check that a network's tensors are finite and small enough for its float32 outputs to stay finite.

    The rules (``docs/import.md``, "Checks"): no floating tensor holds NaN, and none holds ±inf except a policy's
    action bounds (:data:`_INF_ALLOWED`, an unbounded action box); and the product over the Linear layers
    (every 2-D ``<name>.weight`` with its ``<name>.bias``) of ``max(1, ‖W‖_F + ‖b‖₂)``, a bound on the gain of
    the network with 1-Lipschitz activations, is at most :data:`MAX_NETWORK_GAIN`.

    Args:
        tensors: Name → tensor (a state dict, or the tensors of a file).
        where: The file, for the message.
        fix: What to do, appended to the message.
        error: The exception type to raise.

    Raises:
        error: naming the first offending tensor.
    """
    for name, value in tensors.items():
        if not value.is_floating_point():
            continue
        bad = torch.isnan(value) if name.endswith(_INF_ALLOWED) else ~torch.isfinite(value)
        if bool(bad.any()):
            raise error(f"{where}: tensor {name} holds {int(bad.sum())} non-finite value(s) (NaN or ±inf) of "
                        f"{value.numel()}; a network must be finite: {fix}")
    gain, largest, largest_factor = 1.0, "", 0.0
    for name, weight in tensors.items():
        if not (name.endswith("weight") and weight.ndim == 2 and weight.is_floating_point()):
            continue
        bias = tensors.get(name[: -len("weight")] + "bias")
        factor = float(torch.linalg.matrix_norm(weight.double()))
        if bias is not None and bias.is_floating_point():
            factor += float(torch.linalg.vector_norm(bias.double()))
        gain *= max(1.0, factor)
        if factor > largest_factor:
            largest, largest_factor = name, factor
    if not gain <= MAX_NETWORK_GAIN:
        raise error(f"{where}: the Linear layers' norms multiply to {gain:.3g} > {MAX_NETWORK_GAIN:g} (largest: "
                    f"tensor {largest}, ‖W‖_F + ‖b‖ = {largest_factor:.3g}), so its float32 outputs can overflow; "
                    f"{fix}")


def check_policy_outputs(policy: GaussianPolicy, where: str, fix: str, error: type[Exception] = ArtifactError) -> None:
    """Check that a policy's mean action is finite on probe observations (its normalisation included).

    The probes are the normaliser's mean plus 0, ±1 and ±3 standard deviations, and raw observations 0, ±1 and
    ±100 in every coordinate: a tiny σ (a huge input gain) shows here where :func:`check_weights` cannot see it.

    Raises:
        error: if a probe's mean action is NaN or ±inf.
    """
    mean, std = policy.obs_norm.mean.detach(), policy.obs_norm.std.detach()
    ones = torch.ones_like(mean)
    probes = torch.stack([mean + k * std for k in (0.0, 1.0, -1.0, 3.0, -3.0)]
                         + [k * ones for k in (0.0, 1.0, -1.0, 100.0, -100.0)])
    with torch.no_grad():
        out = policy.mean_action(probes)
    if not bool(torch.isfinite(out).all()):
        raise error(f"{where}: the policy's action is not finite on probe observations (mean ± k·std, 0, ±1, "
                    f"±100): its weights or normalisation overflow float32; {fix}")


def check_env(card: dict[str, Any], env: str | None, obs_dim: int, weights: Path, hint: str | None = None) -> str:
    """Check the card's env against ``env`` (if given) and the network's input size against the env's.

    Args:
        card: The artifact's card.
        env: The env the artifact will run on (``None``: the card's).
        obs_dim: The network's input size.
        weights: The weights file, named in the messages.
        hint: How to produce the artifact for ``env``, e.g. "re-run `certify train dynamics --env ball_run`"
            (:func:`icrl.roles.produced_by` of its role); default: re-train the env's expert.

    Returns:
        The env's canonical name.

    Raises:
        ArtifactError: the card names another env, or the network's input size is not the env's.
    """
    card_env = envs.canonical_name(str(card["env"]))
    target = card_env if env is None else envs.canonical_name(env)
    if env is not None and target != card_env:
        raise ArtifactError(
            f"{weights} was trained on {card_env!r}, not {target!r}; load the artifact of {target!r} or "
            f"{hint or f're-run `certify train expert --env {target}`'}"
        )
    try:
        env_obs = envs.observation_size(target)
    except Exception as exc:
        raise ArtifactError(f"{weights}: cannot determine the observation size of env {target!r} ({exc})") from None
    if env_obs != obs_dim:
        raise ArtifactError(
            f"{weights} takes {obs_dim}-dim observations but env {target!r} has {env_obs}; the env changed since "
            f"training: {hint or retrain_hint(target)}"
        )
    return target


# -- policies and critics ------------------------------------------------------------------------------------
def save_policy(policy: nn.Module, path: str | os.PathLike[str], *, env: str, **card: Any) -> Path:
    """Save a :class:`icrl.rl.policy.GaussianPolicy` (weights, obs normaliser, action bounds) with its card.

    Args:
        policy: The policy.
        path: Weights file (``.safetensors`` added if missing) or a directory (→ ``policy.safetensors``).
        env: The env it was trained on.
        **card: Card fields of :func:`save_artifact` (command, seed, wall_time_s, steps, metrics, config, extra).
    """
    if not isinstance(policy, GaussianPolicy):
        raise TypeError(f"save_policy expects a GaussianPolicy, got {type(policy).__name__}")
    weights = weights_path(path, "policy")
    return save_artifact(
        weights, policy.state_dict(), kind="gaussian_policy", env=env, architecture=policy.architecture(), **card
    )


def load_policy(path: str | os.PathLike[str], *, env: str | None = None, hint: str | None = None) -> Any:
    """Load a policy saved by :func:`save_policy`, after every check (see the module docstring).

    Args:
        path: Weights file, card, stem, or directory holding ``policy.safetensors``.
        env: The env it will run on (default: the card's); its observation size must match.
        hint: How to re-create the file, for error messages (default: re-train the card's env's expert); a
            role's loader passes the command of its role.

    Returns:
        The :class:`icrl.rl.policy.GaussianPolicy`, in eval mode.

    Raises:
        ArtifactError: on any failed check.
    """
    weights = weights_path(path, "policy")
    tensors, card = load_artifact(weights, kind="gaussian_policy", hint=hint)
    given_hint = hint
    hint = hint or retrain_hint(str(card["env"]))
    try:
        policy = build_in_file_dtype(lambda: GaussianPolicy.from_architecture(card["architecture"]), tensors)
    except (KeyError, TypeError, ValueError) as exc:
        raise ArtifactError(f"{weights}: the card's architecture is invalid ({exc}); {hint}") from None
    state = check_layout(policy, tensors, weights, hint)
    check_env(card, env, policy.obs_dim, weights, given_hint)
    policy.load_state_dict(state)
    check_policy_outputs(policy, str(weights), hint)
    return policy.eval()


def save_critics(
    value_r: nn.Module, value_c: nn.Module, path: str | os.PathLike[str], *, env: str, **card: Any
) -> Path:
    """Save the reward and cost critics V_r, V_c (:class:`icrl.rl.policy.ValueNet`) as one artifact.

    Tensors are named ``value_r.*`` and ``value_c.*``; the card's architecture holds both layouts.
    """
    for net in (value_r, value_c):
        if not isinstance(net, ValueNet):
            raise TypeError(f"save_critics expects ValueNet critics, got {type(net).__name__}")
    tensors = {f"value_r.{k}": v for k, v in value_r.state_dict().items()}
    tensors.update({f"value_c.{k}": v for k, v in value_c.state_dict().items()})
    arch = {"class": "Critics", "value_r": value_r.architecture(), "value_c": value_c.architecture()}
    return save_artifact(
        weights_path(path, "critics"), tensors, kind="value_critics", env=env, architecture=arch, **card
    )


def load_critics(path: str | os.PathLike[str], *, env: str | None = None) -> tuple[Any, Any]:
    """Load ``(V_r, V_c)`` saved by :func:`save_critics`, with the same checks as :func:`load_policy`."""
    weights = weights_path(path, "critics")
    tensors, card = load_artifact(weights, kind="value_critics", default_stem="critics")
    hint = retrain_hint(str(card["env"]))
    stray = sorted(k for k in tensors if not k.startswith(("value_r.", "value_c.")))
    if stray:
        raise ArtifactError(f"{weights}: unexpected tensors {stray} in a critics artifact; {hint}")
    nets = []
    for key in ("value_r", "value_c"):
        try:
            net = build_in_file_dtype(lambda: ValueNet.from_architecture(card["architecture"][key]), tensors,
                                      prefix=f"{key}.")
        except (KeyError, TypeError, ValueError) as exc:
            raise ArtifactError(f"{weights}: the card's architecture is invalid ({exc}); {hint}") from None
        net.load_state_dict(check_layout(net, tensors, weights, hint, prefix=f"{key}."))
        check_env(card, env, net.obs_dim, weights)
        nets.append(net.eval())
    return nets[0], nets[1]
