"""Turn a policy trained elsewhere into this project's expert artifact, without running any code from its files.

Three sources are read (``docs/import.md`` is the user's guide):

* a **Stable-Baselines3** ``.zip`` (``PPO``/``A2C``: ``ActorCriticPolicy``; ``SAC``: ``SACPolicy``; ``TD3``
  and ``DDPG``: ``TD3Policy``; MLP policies on a flat ``Box`` observation and a ``Box`` action).  The zip's
  ``policy.pth`` is read with ``torch.load(weights_only=True)`` (torch's restricted unpickler: tensors and
  plain containers only), the architecture from the archive's JSON ``data`` entry.  SB3 stores some values
  there as base64 cloudpickle under ``":serialized:"`` keys; those are never decoded, only the JSON-readable
  fields beside them (class names as strings, ``net_arch``, the spaces' shapes and bounds as text);
* a plain PyTorch **state dict** (``.pt``/``.pth`` read with ``weights_only=True``, or ``.safetensors``) with an
  architecture JSON (:func:`read_architecture`, schema in ``docs/import.md``);
* an **ONNX** graph of a feed-forward policy (``.onnx``), read by :mod:`certify.app.onnx_policy` with the ``onnx``
  package.

Observation normalisation (SB3's ``VecNormalize`` or the user's own) comes from a ``.npz`` or JSON file of
``mean`` and ``var`` (or ``std``), with optional ``clip`` and ``epsilon`` (:func:`read_obs_normalization`); a
pickle, such as VecNormalize's own ``.pkl``, is refused without being opened beyond its first bytes.

The result is a :class:`icrl.rl.policy.GaussianPolicy` whose deterministic action equals the source's
deterministic action on raw observations:

* PPO/A2C: ``clip(action_net(mlp(ẑ)), low, high)`` (SB3's ``predict(deterministic=True)``: the Gaussian's
  mean, clipped to the action box);
* SAC/TD3: ``low + (tanh(u) + 1)/2 · (high − low)`` (SB3's ``unscale_action`` of the tanh-squashed mean),
  i.e. ``squash="tanh"`` of :class:`~icrl.rl.policy.GaussianPolicy`;

with ``ẑ = clip((o − mean)/sqrt(var + epsilon), −clip, clip)`` when a normalisation is given (VecNormalize's
formula), ``ẑ = o`` otherwise.  The Gaussian's log σ is SB3's for PPO/A2C; SAC's is state dependent and TD3
has none, so theirs is set to 0 and only matters if someone samples from the imported policy (every attack
and certificate uses the deterministic action).

It is saved as the ``expert`` role (safetensors + JSON card, :func:`certify.app.store.save_role`) of the env given,
with the source file's SHA-256 (and the normalisation file's) in the card, then loaded back with every check
of :mod:`icrl.rl.artifacts` and compared with the policy in memory before the command reports success.
"""

from __future__ import annotations

import hashlib
import io
import math
import os
import re
import warnings
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import envs
from envs.jsonfile import loads_bounded, read_json_object
from certify.app import store
from certify.app.onnx_policy import OnnxPolicyError, policy_from_onnx
from icrl.rl.artifacts import check_policy_outputs, check_weights, read_safetensors
from icrl.rl.policy import ACTIVATIONS, SQUASHES, GaussianPolicy

__all__ = [
    "ImportPolicyError",
    "ObsNormalization",
    "EXPORT_SNIPPET",
    "ARCH_KEYS",
    "read_obs_normalization",
    "read_architecture",
    "policy_from_sb3",
    "policy_from_state_dict",
    "import_policy",
]

#: How to export VecNormalize's statistics without a pickle (shown when a pickle is refused).
EXPORT_SNIPPET = ("from stable_baselines3.common.vec_env import VecNormalize; import numpy as np; "
                  "vn = VecNormalize.load('vecnormalize.pkl', venv); "
                  "np.savez('norm.npz', mean=vn.obs_rms.mean, var=vn.obs_rms.var, clip=vn.clip_obs, epsilon=vn.epsilon)")

#: Keys of the architecture JSON: required, then optional.
ARCH_KEYS: dict[str, bool] = {"layers": True, "hidden": True, "activation": True, "squash": False,
                              "action_low": False, "action_high": False, "log_std": False,
                              "obs_normalization": False, "description": False}

#: SB3 policy classes read, by the class name in the zip's JSON, with their family.
_SB3_CLASSES = {"ActorCriticPolicy": "actor_critic", "SACPolicy": "sac", "TD3Policy": "td3"}
#: SB3's default hidden activation of each family (when ``policy_kwargs`` names none).
_SB3_DEFAULT_ACTIVATION = {"actor_critic": "tanh", "sac": "relu", "td3": "relu"}
_STATE_DICT_SUFFIXES = (".pt", ".pth", ".safetensors")
#: The largest policy file read (an SB3 MlpPolicy zip is well under 10 MiB).
MAX_SOURCE_BYTES = 256 * 1024 * 1024
#: The largest size of each zip member read, declared and actual (SB3's ``data`` is JSON of a few kB; the
#: members of a torch ``.pt`` and of a ``.npz`` are tensors and arrays).
_MAX_MEMBER_BYTES = {"data": 16 * 1024 * 1024, "_stable_baselines3_version": 1024}
_PICKLE_SUFFIXES = (".pkl", ".pickle")


class ImportPolicyError(ValueError):
    """A policy file, architecture or normalisation file cannot be imported; the message says what to do."""


@dataclass(frozen=True)
class ObsNormalization:
    """``o ↦ clip((o − mean)/std, −clip, clip)`` with ``std = sqrt(var + epsilon)`` (VecNormalize's map).

    Attributes:
        mean: Per-coordinate mean, shape ``(n,)``.
        std: Per-coordinate scale (> 0), shape ``(n,)``.
        clip: Clip of the normalised observation (``inf``: none).
        source: The file it was read from, if any.
    """

    mean: np.ndarray
    std: np.ndarray
    clip: float
    source: str | None = None


# -- small readers --------------------------------------------------------------------------------------------
def _check_size(path: Path) -> None:
    """A file read by the import is at most :data:`MAX_SOURCE_BYTES` long."""
    size = path.stat().st_size
    if size > MAX_SOURCE_BYTES:
        raise ImportPolicyError(f"{path} is {size} bytes, over the limit of {MAX_SOURCE_BYTES} bytes for a policy or "
                                "normalisation file; pass the policy's own file (an MLP policy is a few MiB)")


def _check_members(archive: zipfile.ZipFile, path: Path) -> None:
    """Every member of a zip (SB3 model, torch ``.pt``, ``.npz``) declares at most its size limit, and all together
    at most :data:`MAX_SOURCE_BYTES`: nothing is inflated beyond them (Python's zip reader stops at the declared
    size)."""
    total = 0
    for info in archive.infolist():
        limit = _MAX_MEMBER_BYTES.get(info.filename, MAX_SOURCE_BYTES)
        total += info.file_size
        if info.file_size > limit or total > MAX_SOURCE_BYTES:
            raise ImportPolicyError(f"{path}: zip member {info.filename!r} declares {info.file_size} bytes "
                                    f"uncompressed, over the limit of {min(limit, MAX_SOURCE_BYTES)} bytes; the "
                                    "archive is not a policy saved by model.save() / torch.save / np.savez")


def _check_zip(archive: zipfile.ZipFile, path: Path) -> None:
    """A zip's members are within their limits (:func:`_check_members`) and match their stored CRC-32 checksums
    (torch does not check those of a ``.pt``, so a flipped bit in a tensor would otherwise load)."""
    _check_members(archive, path)
    bad = archive.testzip()
    if bad is not None:
        raise ImportPolicyError(f"{path}: zip member {bad!r} does not match its checksum (CRC-32); the file is corrupt: "
                                "copy it again, or save it again")


def _read_member(archive: zipfile.ZipFile, name: str, path: Path) -> bytes:
    """A zip member's bytes, read in chunks and never more than its limit (whatever its header declares)."""
    limit = _MAX_MEMBER_BYTES.get(name, MAX_SOURCE_BYTES)
    chunks, total = [], 0
    with archive.open(name) as fh:
        while chunk := fh.read(1 << 20):
            total += len(chunk)
            if total > limit:
                raise ImportPolicyError(f"{path}: zip member {name!r} inflates past the limit of {limit} bytes; the "
                                        "archive is not a model saved by Stable-Baselines3's model.save()")
            chunks.append(chunk)
    return b"".join(chunks)


def _not_a_zip(path: Path, exc: BaseException) -> ImportPolicyError:
    """The error for a zip that cannot be read: truncated (it starts like a zip) or not a zip at all."""
    with path.open("rb") as fh:
        head = fh.read(4)
    if head == b"PK\x03\x04":
        return ImportPolicyError(f"{path} is a truncated or corrupt zip archive ({type(exc).__name__}: {exc}); copy "
                                 "the whole file again, or re-save it with model.save()")
    return ImportPolicyError(f"{path} is not a zip archive ({exc}); pass the .zip written by model.save()")


#: What Python's zip reader raises on a damaged archive (a bad CRC, a cut stream, an unknown compression).
_ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError, ValueError, OSError)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _looks_like_pickle(path: Path) -> bool:
    """A pickle by name or by its first two bytes (protocol 2–5 start with ``0x80 <protocol>``); nothing more is read."""
    if path.suffix.lower() in _PICKLE_SUFFIXES:
        return True
    with path.open("rb") as fh:
        head = fh.read(2)
    return len(head) == 2 and head[0] == 0x80 and 2 <= head[1] <= 5


def _refuse_pickle(path: Path, what: str) -> None:
    if _looks_like_pickle(path):
        raise ImportPolicyError(
            f"{path} is a pickle; refusing to load it (unpickling runs arbitrary code). Export the {what} as .npz "
            f"instead, e.g.: {EXPORT_SNIPPET}")


def _vector(value: Any, name: str, where: str, size: int | None = None) -> np.ndarray:
    """A 1-D float64 vector (of ``size`` entries, if given), or an :class:`ImportPolicyError` naming ``where``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ImportPolicyError(f"{where}: {name} must be a list of numbers, got {value!r:.80}") from None
    if arr.ndim != 1 or arr.size == 0:
        raise ImportPolicyError(f"{where}: {name} must be a non-empty 1-D list of numbers, got shape {list(arr.shape)}")
    if size is not None and arr.size != size:
        raise ImportPolicyError(f"{where}: {name} has {arr.size} entries, expected {size}")
    return arr


def _scalar(value: Any, name: str, where: str) -> float:
    """A single number (a 0-d array or a plain number), or an :class:`ImportPolicyError` naming ``where``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ImportPolicyError(f"{where}: {name} must be a number, got {value!r:.80}") from None
    if arr.ndim != 0:
        raise ImportPolicyError(f"{where}: {name} must be a single number, got an array of shape {list(arr.shape)}; "
                                f"save it as a scalar (e.g. {name}=float(x))")
    return float(arr)


def _normalization_from_mapping(values: Mapping[str, Any], where: str) -> ObsNormalization:
    """Build an :class:`ObsNormalization` from ``mean``, ``var`` or ``std``, optional ``clip``, ``epsilon``."""
    allowed = {"mean", "var", "std", "clip", "epsilon"}
    unknown = sorted(set(values) - allowed)
    if unknown:
        raise ImportPolicyError(f"{where}: unknown key(s) {unknown}; the keys are mean, var (or std), clip, epsilon")
    if "mean" not in values or ("var" in values) == ("std" in values):
        raise ImportPolicyError(f"{where}: needs 'mean' and exactly one of 'var' or 'std' (VecNormalize: "
                                "mean=vn.obs_rms.mean, var=vn.obs_rms.var)")
    mean = _vector(values["mean"], "mean", where)
    epsilon = _scalar(values.get("epsilon", 1e-8), "epsilon", where)
    clip_value = values.get("clip", 10.0)
    clip = math.inf if clip_value is None else _scalar(clip_value, "clip", where)
    if not (math.isfinite(epsilon) and epsilon >= 0):
        raise ImportPolicyError(f"{where}: epsilon must be a finite number >= 0, got {epsilon}")
    if not clip > 0:
        raise ImportPolicyError(f"{where}: clip must be > 0 (or null for no clip), got {clip}")
    if "var" in values:
        var = _vector(values["var"], "var", where, mean.size)
        if np.any(var < 0) or not np.all(np.isfinite(var)):
            raise ImportPolicyError(f"{where}: var must be finite and >= 0")
        std = np.sqrt(var + epsilon)
    else:
        std = _vector(values["std"], "std", where, mean.size)
    if not np.all(np.isfinite(mean)) or not np.all(np.isfinite(std)) or np.any(std <= 0):
        raise ImportPolicyError(f"{where}: mean must be finite and the scale sqrt(var + epsilon) (or std) > 0 "
                                "everywhere; add epsilon=1e-8 if some variance is 0")
    return ObsNormalization(mean=mean, std=std, clip=clip, source=None)


def read_obs_normalization(path: str | os.PathLike[str]) -> ObsNormalization:
    """Read an observation normalisation from ``.npz`` (``np.load(allow_pickle=False)``) or ``.json``.

    Keys: ``mean``; ``var`` (VecNormalize's ``obs_rms.var``; the scale is ``sqrt(var + epsilon)``) or ``std``;
    optional ``clip`` (default 10, VecNormalize's ``clip_obs``; JSON ``null``: no clip) and ``epsilon``
    (default 1e-8).  A pickle (VecNormalize's ``.pkl``) is refused, naming :data:`EXPORT_SNIPPET`.

    Raises:
        ImportPolicyError: a missing, pickled, malformed or inconsistent file.
    """
    p = Path(path)
    if not p.is_file():
        raise ImportPolicyError(f"normalisation file {p} does not exist; export it with: {EXPORT_SNIPPET}")
    _refuse_pickle(p, "VecNormalize statistics")
    suffix = p.suffix.lower()
    _check_size(p)
    if suffix == ".npz":
        try:
            with zipfile.ZipFile(p) as archive:
                _check_members(archive, p)
            with np.load(p, allow_pickle=False) as npz:
                values = {k: npz[k] for k in npz.files}
        except ImportPolicyError:  # a member over its limit: already one line naming it
            raise
        except _ZIP_ERRORS as exc:
            raise ImportPolicyError(f"{p} is not a readable .npz of plain arrays ({exc}); export it with: "
                                    f"{EXPORT_SNIPPET}") from None
    elif suffix == ".json":
        values = read_json_object(p, what=str(p), fix="write an object with mean and var (or std)",
                                  error=ImportPolicyError)
    else:
        raise ImportPolicyError(f"{p}: the normalisation must be a .npz or .json file of mean and var; "
                                f"export it with: {EXPORT_SNIPPET}")
    norm = _normalization_from_mapping(values, str(p))
    return ObsNormalization(norm.mean, norm.std, norm.clip, source=str(p))


# -- building the policy --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Spaces:
    obs_dim: int
    act_dim: int
    low: np.ndarray
    high: np.ndarray


def _env_spaces(env: str) -> _Spaces:
    """The flat observation size and the action box of ``env`` (built once, then closed)."""
    built = envs.make(env)
    try:
        obs_space, act_space = built.observation_space, built.action_space
    finally:
        built.close()
    if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
        raise ImportPolicyError(f"env {env!r} has observation space {obs_space}; only flat Box observations are "
                                "supported")
    if not isinstance(act_space, gym.spaces.Box) or len(act_space.shape) != 1:
        raise ImportPolicyError(f"env {env!r} has action space {act_space}; only flat Box (continuous) actions are "
                                "supported")
    return _Spaces(int(obs_space.shape[0]), int(act_space.shape[0]), np.asarray(act_space.low, dtype=np.float64),
                   np.asarray(act_space.high, dtype=np.float64))


def _check_chain(layers: Sequence[tuple[torch.Tensor, torch.Tensor]], obs_dim: int, act_dim: int,
                 where: str, names: Sequence[str]) -> tuple[int, ...]:
    """Check that the Linear layers chain from ``obs_dim`` to ``act_dim``; returns the hidden sizes."""
    if len(layers) < 2:
        raise ImportPolicyError(f"{where}: the policy network has {len(layers)} Linear layer(s); at least one hidden "
                                "layer is needed (an affine policy is not supported)")
    prev = obs_dim
    for (w, b), name in zip(layers, names):
        if w.ndim != 2 or b.ndim != 1 or b.shape[0] != w.shape[0]:
            raise ImportPolicyError(f"{where}: layer {name} has weight {list(w.shape)} and bias {list(b.shape)}; "
                                    "expected an (out × in) weight and an (out,) bias")
        if w.shape[1] != prev:
            source = "the env's observation size" if name == names[0] else "the previous layer's outputs"
            raise ImportPolicyError(f"{where}: layer {name} takes {w.shape[1]} inputs but {source} is {prev}; list "
                                    "the layers first to last and check --env")
        prev = int(w.shape[0])
    if prev != act_dim:
        raise ImportPolicyError(f"{where}: the last layer {names[-1]} gives {prev} outputs but the env has "
                                f"{act_dim} action dimensions; check --env")
    return tuple(int(w.shape[0]) for w, _ in layers[:-1])


def _build_policy(layers: Sequence[tuple[torch.Tensor, torch.Tensor]], activation: str, squash: str,
                  low: np.ndarray, high: np.ndarray, norm: ObsNormalization | None,
                  log_std: torch.Tensor | None) -> GaussianPolicy:
    """A float32 :class:`GaussianPolicy` holding ``layers`` (weights cast to float32), in eval mode."""
    obs_dim, act_dim = int(layers[0][0].shape[1]), int(layers[-1][0].shape[0])
    if norm is not None and norm.mean.size != obs_dim:
        raise ImportPolicyError(f"the normalisation{f' {norm.source}' if norm.source else ''} has "
                                f"{norm.mean.size} coordinates but the policy takes {obs_dim}-dim observations")
    hidden = [int(w.shape[0]) for w, _ in layers[:-1]]
    with torch.no_grad():
        policy = GaussianPolicy(obs_dim, act_dim, hidden, activation, obs_clip=norm.clip if norm else math.inf,
                                action_low=low, action_high=high, squash=squash)
        linears = [m for m in policy.mean_net if isinstance(m, nn.Linear)][: len(layers)]
        for lin, (w, b) in zip(linears, layers):
            lin.weight.copy_(w.to(torch.float32))
            lin.bias.copy_(b.to(torch.float32))
        if log_std is not None:
            policy.log_std.copy_(log_std.reshape(act_dim).to(torch.float32))
        if norm is not None:
            policy.set_obs_normalization(norm.mean, norm.std)
    return policy.eval()


def _check_values(state: Mapping[str, torch.Tensor], used: Sequence[str], where: str) -> None:
    """The source's tensors ``used`` by the policy are finite and of a sane size (:func:`icrl.rl.artifacts.check_weights`,
    the one rule of imports and loads alike), named as the source names them."""
    check_weights({n: state[n] for n in used}, where, "export the policy again from a model whose weights are finite "
                  "and trained (docs/import.md, 'Checks')", error=ImportPolicyError)


def _check_bounds(low: np.ndarray, high: np.ndarray, spaces: _Spaces, where: str) -> None:
    if low.shape != spaces.low.shape or not (np.allclose(low, spaces.low) and np.allclose(high, spaces.high)):
        raise ImportPolicyError(f"{where}: the policy's action box [{low.tolist()}, {high.tolist()}] is not the env's "
                                f"[{spaces.low.tolist()}, {spaces.high.tolist()}]; pass the env it was trained on")


# -- Stable-Baselines3 ----------------------------------------------------------------------------------------
def _sb3_box(space: Any, what: str, where: str) -> tuple[tuple[int, ...], np.ndarray | None, np.ndarray | None]:
    """Shape and (when readable) bounds of a Box in SB3's JSON, from its text fields only."""
    if not isinstance(space, dict) or "spaces.box.Box" not in str(space.get(":type:", "")):
        kind = space.get(":type:") if isinstance(space, dict) else type(space).__name__
        raise ImportPolicyError(f"{where}: the {what} space is {kind}, not a gymnasium Box; only Box observations and "
                                "actions (MlpPolicy) are supported")
    shape = tuple(int(x) for x in space.get("_shape") or space.get("shape") or ())
    bounds = []
    for key in ("low", "high"):
        text = space.get(key)
        values = None
        if isinstance(text, str) and "..." not in text:
            try:
                values = np.array([float(t) for t in text.replace("[", " ").replace("]", " ").split()])
            except ValueError:
                values = None
        bounds.append(values if values is not None and values.size == math.prod(shape) else None)
    return shape, bounds[0], bounds[1]


def _sb3_activation(kwargs: Any, family: str, where: str) -> str:
    text = kwargs.get("activation_fn") if isinstance(kwargs, dict) else None
    if text is None:
        return _SB3_DEFAULT_ACTIVATION[family]
    match = re.search(r"\.(\w+)'>$", str(text))
    name = match.group(1).lower() if match else str(text)
    if name not in ACTIVATIONS:
        raise ImportPolicyError(f"{where}: activation {text} is not supported; the networks use one of "
                                f"{sorted(ACTIVATIONS)} (nn.Tanh, nn.ReLU)")
    return name


def _sb3_layers(state: Mapping[str, torch.Tensor], prefix: str, where: str) -> list[tuple[str, int]]:
    """The Linear layers ``prefix.<i>`` of an SB3 ``create_mlp`` Sequential, as ``(name, index)`` in order."""
    under = sorted(k for k in state if k.startswith(prefix + "."))
    indices: set[int] = set()
    for key in under:
        m = re.fullmatch(re.escape(prefix) + r"\.(\d+)\.(weight|bias)", key)
        if m is None:
            raise ImportPolicyError(f"{where}: unexpected tensor {key} in the policy network (a normalisation or other "
                                    "layer between the Linear layers); only Linear layers with activations are supported")
        indices.add(int(m.group(1)))
    order = sorted(indices)
    if order != list(range(0, 2 * len(order), 2)):
        raise ImportPolicyError(f"{where}: the layers of {prefix} are at positions {order}, not Linear/activation "
                                "alternating (0, 2, 4, …); only plain MLP policies are supported")
    for i in order:
        if f"{prefix}.{i}.bias" not in state or f"{prefix}.{i}.weight" not in state:
            raise ImportPolicyError(f"{where}: layer {prefix}.{i} lacks its weight or bias")
    return [(f"{prefix}.{i}", i) for i in order]


def _read_sb3_zip(path: Path) -> tuple[dict[str, Any], dict[str, torch.Tensor], str | None]:
    """The JSON ``data`` entry, the ``policy.pth`` state dict (weights only) and the SB3 version of a saved model."""
    try:
        with zipfile.ZipFile(path) as archive:
            names = set(archive.namelist())
            missing = [n for n in ("data", "policy.pth") if n not in names]
            if missing:
                raise ImportPolicyError(f"{path} lacks {', '.join(missing)}; it is not a model saved by "
                                        "Stable-Baselines3's model.save()")
            _check_members(archive, path)
            data_bytes = _read_member(archive, "data", path)
            policy_bytes = _read_member(archive, "policy.pth", path)
            version = (_read_member(archive, "_stable_baselines3_version", path).decode("utf-8", "replace").strip()
                       if "_stable_baselines3_version" in names else None)
    except ImportPolicyError:  # a member over its limit: already one line naming it
        raise
    except _ZIP_ERRORS as exc:
        raise _not_a_zip(path, exc) from None
    data = loads_bounded(data_bytes, what=f"{path}: its 'data' entry", fix="re-save the model with Stable-Baselines3 2.x",
                         error=ImportPolicyError)
    inner = io.BytesIO(policy_bytes)
    if zipfile.is_zipfile(inner):  # torch.save's zip format (a legacy pickle-framed file has no checksums)
        try:
            with zipfile.ZipFile(inner) as archive:
                _check_zip(archive, Path(f"{path}: policy.pth"))
        except ImportPolicyError:  # a member over its limit: already one line naming it
            raise
        except _ZIP_ERRORS as exc:
            raise ImportPolicyError(f"{path}: policy.pth is a truncated or corrupt zip ({type(exc).__name__}: {exc}); "
                                    "re-save the model with model.save()") from None
    try:
        state = torch.load(io.BytesIO(policy_bytes), map_location="cpu", weights_only=True)
    except Exception as exc:  # torch's restricted unpickler refuses anything but tensors and plain containers
        raise ImportPolicyError(f"{path}: policy.pth is not a plain state dict of tensors ({type(exc).__name__}: "
                                f"{str(exc).splitlines()[0] if str(exc) else ''}); refusing to unpickle it") from None
    if not isinstance(data, dict) or not isinstance(state, Mapping):
        raise ImportPolicyError(f"{path}: unexpected archive layout; pass a model saved by Stable-Baselines3 2.x")
    return data, dict(state), version


def policy_from_sb3(path: str | os.PathLike[str], env: str, norm: ObsNormalization | None = None
                    ) -> tuple[GaussianPolicy, dict[str, Any]]:
    """The deterministic policy of a Stable-Baselines3 ``.zip`` as a :class:`GaussianPolicy` (see the module docstring).

    Args:
        path: The ``.zip`` written by ``model.save()`` (PPO, A2C, SAC, TD3, DDPG; ``MlpPolicy``).
        env: The env the policy runs on (registry name, gymnasium id or ``module:Class``): its observation size
            and action box are checked against the model's.
        norm: The VecNormalize statistics the model was trained with, if any (:func:`read_obs_normalization`).

    Returns:
        The policy (eval mode) and a description of the source for the card.

    Raises:
        ImportPolicyError: a file that is not an SB3 model, or a policy this project cannot express (gSDE,
            CNN / dict observations, custom feature extractors, activations other than tanh/ReLU, no hidden layer).
    """
    p = Path(path)
    where = str(p)
    data, state, version = _read_sb3_zip(p)
    policy_class = data.get("policy_class")
    init = str(policy_class.get("__init__", "")) if isinstance(policy_class, dict) else ""
    match = re.search(r"<function (\w+)\.__init__", init)
    class_name = match.group(1) if match else None
    if class_name not in _SB3_CLASSES:
        raise ImportPolicyError(f"{where}: policy class {class_name or 'unknown'} is not supported; import an MlpPolicy "
                                f"of PPO, A2C, SAC, TD3 or DDPG ({', '.join(_SB3_CLASSES)})")
    family = _SB3_CLASSES[class_name]
    kwargs = data.get("policy_kwargs") if isinstance(data.get("policy_kwargs"), dict) else {}
    if data.get("use_sde") or kwargs.get("use_sde"):
        raise ImportPolicyError(f"{where}: the policy uses generalised state-dependent exploration (use_sde=True), "
                                "which is not supported; train with use_sde=False")
    extractor = str(kwargs.get("features_extractor_class", "FlattenExtractor"))
    if "FlattenExtractor" not in extractor:
        raise ImportPolicyError(f"{where}: features extractor {extractor} is not supported; only MlpPolicy's "
                                "FlattenExtractor is")
    obs_shape, _, _ = _sb3_box(data.get("observation_space"), "observation", where)
    act_shape, low, high = _sb3_box(data.get("action_space"), "action", where)
    if len(obs_shape) != 1 or len(act_shape) != 1:
        raise ImportPolicyError(f"{where}: observation shape {list(obs_shape)} / action shape {list(act_shape)}; only "
                                "flat (1-D) spaces are supported")
    spaces = _env_spaces(env)
    if obs_shape[0] != spaces.obs_dim or act_shape[0] != spaces.act_dim:
        raise ImportPolicyError(f"{where}: the model takes {obs_shape[0]}-dim observations and gives {act_shape[0]}-dim "
                                f"actions, env {env!r} has {spaces.obs_dim} and {spaces.act_dim}; pass the env it was "
                                "trained on with --env")
    if low is None or high is None:  # bounds not readable from the text fields: the env's (checked equal in shape)
        low, high = spaces.low, spaces.high
    _check_bounds(low, high, spaces, where)
    activation = _sb3_activation(kwargs, family, where)
    log_std: torch.Tensor | None = None
    if family == "actor_critic":
        extra = [k for k in state if k.startswith(("features_extractor.", "pi_features_extractor."))]
        names = [n for n, _ in _sb3_layers(state, "mlp_extractor.policy_net", where)] + ["action_net"]
        log_std = state.get("log_std")
        squash = "none"
    elif family == "sac":
        extra = [k for k in state if k.startswith("actor.features_extractor.")]
        names = [n for n, _ in _sb3_layers(state, "actor.latent_pi", where)] + ["actor.mu"]
        squash = "tanh"
    else:
        extra = [k for k in state if k.startswith("actor.features_extractor.")]
        names = [n for n, _ in _sb3_layers(state, "actor.mu", where)]
        squash = "tanh"
    if extra:
        raise ImportPolicyError(f"{where}: the feature extractor has parameters ({extra[0]}, …); only MlpPolicy's "
                                "parameter-free FlattenExtractor is supported")
    missing = [n for n in names if f"{n}.weight" not in state or f"{n}.bias" not in state]
    if missing:
        raise ImportPolicyError(f"{where}: policy.pth lacks {missing[0]}.weight/.bias; the file is not an "
                                f"{class_name} MlpPolicy")
    layers = [(state[f"{n}.weight"], state[f"{n}.bias"]) for n in names]
    hidden = _check_chain(layers, spaces.obs_dim, spaces.act_dim, where, names)
    net_arch = kwargs.get("net_arch")
    if isinstance(net_arch, dict):
        net_arch = net_arch.get("pi")
    if isinstance(net_arch, list) and all(isinstance(h, int) for h in net_arch) and list(net_arch) != list(hidden):
        raise ImportPolicyError(f"{where}: policy_kwargs net_arch {net_arch} does not match the weights' hidden sizes "
                                f"{list(hidden)}; the archive is inconsistent, re-save the model")
    _check_values(state, [f"{n}.{k}" for n in names for k in ("weight", "bias")]
                  + (["log_std"] if log_std is not None else []), where)
    policy = _build_policy(layers, activation, squash, low, high, norm, log_std)
    algorithm = {"actor_critic": "PPO" if "clip_range" in data else "A2C", "sac": "SAC", "td3": "TD3"}[family]
    return policy, {"format": "stable-baselines3", "algorithm": algorithm, "policy_class": class_name,
                    "sb3_version": version, "layers": names, "activation": activation, "squash": squash}


# -- plain state dict + architecture JSON ---------------------------------------------------------------------
def read_architecture(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read and check an architecture JSON (schema: ``docs/import.md`` and :data:`ARCH_KEYS`).

    Required: ``layers`` (the Linear layers first to last, each the prefix of ``<name>.weight`` and
    ``<name>.bias`` in the state dict), ``hidden`` (the hidden sizes, one fewer than ``layers``),
    ``activation`` (``"tanh"`` or ``"relu"``).  Optional: ``squash`` (``"none"`` default, or ``"tanh"``),
    ``action_low``/``action_high`` (default: the env's action box), ``log_std`` (a tensor name),
    ``obs_normalization`` (an object like the normalisation file's, or ``null``), ``description``.

    Raises:
        ImportPolicyError: naming the key and the fix.
    """
    p = Path(path)
    if not p.is_file():
        raise ImportPolicyError(f"architecture file {p} does not exist; write one as docs/import.md shows")
    where = f"architecture {p}"
    arch = read_json_object(p, what=where, fix="write an object with layers, hidden and activation (docs/import.md)",
                            error=ImportPolicyError)
    unknown = sorted(set(arch) - set(ARCH_KEYS))
    if unknown:
        raise ImportPolicyError(f"{where}: unknown key(s) {unknown}; the keys are {', '.join(ARCH_KEYS)}")
    missing = [k for k, required in ARCH_KEYS.items() if required and k not in arch]
    if missing:
        raise ImportPolicyError(f"{where}: missing {', '.join(missing)}; e.g. \"layers\": [\"net.0\", \"net.2\", "
                                "\"net.4\"], \"hidden\": [64, 64], \"activation\": \"tanh\"")
    layers = arch["layers"]
    if not (isinstance(layers, list) and len(layers) >= 2 and all(isinstance(n, str) and n for n in layers)):
        raise ImportPolicyError(f"{where}: 'layers' must list at least two layer names (prefixes of <name>.weight), "
                                f"first to last, got {layers!r}")
    hidden = arch["hidden"]
    if not (isinstance(hidden, list) and all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in hidden)):
        raise ImportPolicyError(f"{where}: 'hidden' must be a list of positive integers, got {hidden!r}")
    if len(hidden) != len(layers) - 1:
        raise ImportPolicyError(f"{where}: {len(layers)} layers have {len(layers) - 1} hidden sizes, 'hidden' lists "
                                f"{len(hidden)}")
    if arch["activation"] not in ACTIVATIONS:
        raise ImportPolicyError(f"{where}: 'activation' must be one of {sorted(ACTIVATIONS)}, got {arch['activation']!r}")
    squash = arch.get("squash", "none")
    if squash not in SQUASHES:
        raise ImportPolicyError(f"{where}: 'squash' must be one of {list(SQUASHES)}, got {squash!r}")
    if ("action_low" in arch) != ("action_high" in arch):
        raise ImportPolicyError(f"{where}: give both 'action_low' and 'action_high', or neither (the env's box)")
    if "log_std" in arch and not (isinstance(arch["log_std"], str) and arch["log_std"]):
        raise ImportPolicyError(f"{where}: 'log_std' must name a tensor of the state dict, got {arch['log_std']!r}")
    norm = arch.get("obs_normalization")
    if norm is not None and not isinstance(norm, dict):
        raise ImportPolicyError(f"{where}: 'obs_normalization' must be an object with mean and var (or std), or null")
    return {**arch, "squash": squash}


def _read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    if path.suffix.lower() == ".safetensors":
        tensors, _ = read_safetensors(path, hint="pass a state dict saved with safetensors.torch.save_file")
        return tensors
    if zipfile.is_zipfile(path):  # torch.save's zip format: its members are bounded before torch reads them
        try:
            with zipfile.ZipFile(path) as archive:
                _check_zip(archive, path)
        except ImportPolicyError:  # a member over its limit: already one line naming it
            raise
        except _ZIP_ERRORS as exc:
            raise _not_a_zip(path, exc) from None
    try:
        with warnings.catch_warnings():  # torch warns about the pickle protocol of a file it then refuses or reads
            warnings.simplefilter("ignore", UserWarning)
            state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # the restricted unpickler refuses pickled modules and custom classes
        raise ImportPolicyError(f"{path} is not a plain state dict ({type(exc).__name__}); save "
                                "torch.save(model.state_dict(), path) instead of the module (refusing to unpickle "
                                "it)") from None
    if not isinstance(state, Mapping) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        nested = [k for k, v in state.items() if isinstance(v, Mapping)] if isinstance(state, Mapping) else []
        raise ImportPolicyError(f"{path} holds {type(state).__name__}, not a flat mapping of names to tensors"
                                + (f" (the dict nests {nested[0]!r}: save that entry itself)" if nested else
                                   "; save torch.save(model.state_dict(), path)"))
    return {str(k): v for k, v in state.items()}


def policy_from_state_dict(path: str | os.PathLike[str], arch_path: str | os.PathLike[str], env: str,
                           norm: ObsNormalization | None = None) -> tuple[GaussianPolicy, dict[str, Any]]:
    """A PyTorch state dict and its architecture JSON as a :class:`GaussianPolicy`.

    The deterministic action is ``clip(S(W_L φ(… φ(W_1 ẑ + b_1) …) + b_L), low, high)`` with φ the activation,
    S the squash (identity or ``m + h ⊙ tanh``) and ẑ the normalised observation (see the module docstring).

    Args:
        path: ``.pt``/``.pth`` (read with ``weights_only=True``) or ``.safetensors``.
        arch_path: The architecture JSON (:func:`read_architecture`).
        env: The env the policy runs on: its observation size and action box are checked (and are the
            default action bounds).
        norm: A normalisation file's statistics; exclusive with the architecture's ``obs_normalization``.

    Raises:
        ImportPolicyError: a malformed file or a mismatch between the JSON, the tensors and the env.
    """
    p = Path(path)
    arch = read_architecture(arch_path)
    where = f"{p} with {arch_path}"
    state = _read_state_dict(p)
    if arch.get("obs_normalization") is not None:
        if norm is not None:
            raise ImportPolicyError(f"{where}: the normalisation is given twice (--obs-norm and the architecture's "
                                    "obs_normalization); drop one")
        norm = _normalization_from_mapping(arch["obs_normalization"], f"architecture {arch_path}: obs_normalization")
    names = list(arch["layers"])
    for n in names:
        if f"{n}.weight" not in state or f"{n}.bias" not in state:
            shown = ", ".join(sorted(state)[:12])
            raise ImportPolicyError(f"{where}: layer {n!r} needs tensors {n}.weight and {n}.bias; the state dict has "
                                    f"{shown}{', …' if len(state) > 12 else ''}")
    spaces = _env_spaces(env)
    layers = [(state[f"{n}.weight"], state[f"{n}.bias"]) for n in names]
    hidden = _check_chain(layers, spaces.obs_dim, spaces.act_dim, where, names)
    if list(hidden) != list(arch["hidden"]):
        raise ImportPolicyError(f"{where}: 'hidden' says {arch['hidden']} but the weights have hidden sizes "
                                f"{list(hidden)}; fix 'hidden' or 'layers'")
    if "action_low" in arch:
        low = _vector(arch["action_low"], "action_low", where, spaces.act_dim)
        high = _vector(arch["action_high"], "action_high", where, spaces.act_dim)
        if np.any(low > high):
            raise ImportPolicyError(f"{where}: action_low must be <= action_high everywhere")
        _check_bounds(low, high, spaces, where)
    else:
        low, high = spaces.low, spaces.high
    if arch["squash"] == "tanh" and not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ImportPolicyError(f"{where}: squash 'tanh' maps onto the action box, which must be finite; give finite "
                                "action_low and action_high")
    log_std = None
    if "log_std" in arch:
        name = arch["log_std"]
        if name not in state or state[name].numel() != spaces.act_dim:
            raise ImportPolicyError(f"{where}: log_std tensor {name!r} is missing or does not have {spaces.act_dim} "
                                    "entries")
        log_std = state[name]
    used = [f"{n}.{k}" for n in names for k in ("weight", "bias")]
    _check_values(state, used + ([arch["log_std"]] if "log_std" in arch else []), where)
    policy = _build_policy(layers, str(arch["activation"]), str(arch["squash"]), low, high, norm, log_std)
    unused = sorted(set(state) - {f"{n}.{s}" for n in names for s in ("weight", "bias")} - {arch.get("log_std")})
    return policy, {"format": "state_dict", "layers": names, "activation": arch["activation"],
                    "squash": arch["squash"], "unused_tensors": unused,
                    "architecture_file": str(arch_path), "architecture_sha256": _sha256(Path(arch_path))}


# -- the command ----------------------------------------------------------------------------------------------
def import_policy(source: str | os.PathLike[str], env: str, models: str | os.PathLike[str], *,
                  arch: str | os.PathLike[str] | None = None, obs_norm: str | os.PathLike[str] | None = None,
                  force: bool = False, command: str | None = None, check_states: int = 256) -> dict[str, Any]:
    """``certify import-policy``: convert ``source`` and save it as the ``expert`` of ``env`` in ``models``.

    Everything is read and checked before anything is written: the source and its architecture, the
    normalisation, the env's spaces, and that ``models`` has no expert yet (unless ``force``).  After saving,
    the artifact is loaded back with every check (:func:`certify.app.store.load_role`) and its actions compared
    with the converted policy's on ``check_states`` observations.

    Args:
        source: SB3 ``.zip``, an ONNX graph ``.onnx`` (:mod:`certify.app.onnx_policy`), or a
            ``.pt``/``.pth``/``.safetensors`` state dict (then ``arch`` is required).
        env: The env (registry name, gymnasium id or ``module:Class``); the card records its canonical name.
        models: The models folder (created if missing).
        arch: The architecture JSON of a state dict.
        obs_norm: The ``.npz``/``.json`` observation normalisation (a pickle is refused).
        force: Overwrite an existing expert in ``models``.
        command: The command line for the card (default: this process's).
        check_states: Observations of the round-trip check.

    Returns:
        What was written: ``path``, ``env``, the source's format and SHA-256, the architecture.

    Raises:
        ImportPolicyError: any problem with the inputs (nothing is written then).
    """
    src = Path(source)
    if not src.is_file():
        raise ImportPolicyError(f"policy file {src} does not exist")
    suffix = src.suffix.lower()
    _check_size(src)
    # A .pt may be torch's legacy (pickle-framed) format, which torch.load(weights_only=True) reads safely; any
    # pickle that is not a plain state dict is refused there, without running it.
    if suffix in _PICKLE_SUFFIXES:
        raise ImportPolicyError(f"{src} is a pickle; refusing to load it (unpickling runs arbitrary code). Pass the "
                                "SB3 .zip from model.save(), or torch.save(model.state_dict(), 'policy.pt') with "
                                "--arch (docs/import.md)")
    if suffix in (".zip", ".onnx") and arch is not None:
        raise ImportPolicyError("--arch is for a plain state dict; a Stable-Baselines3 .zip or an ONNX graph carries its "
                                "architecture")
    if suffix in _STATE_DICT_SUFFIXES and arch is None:
        raise ImportPolicyError(f"{src} is a state dict: pass its architecture JSON with --arch (schema in docs/import.md)")
    if suffix not in (".zip", ".onnx") and suffix not in _STATE_DICT_SUFFIXES:
        raise ImportPolicyError(f"{src}: unknown policy format {suffix or '(no extension)'}; pass a Stable-Baselines3 "
                                ".zip, an .onnx graph, or a .pt/.pth/.safetensors state dict with --arch")
    env_name = envs.canonical_name(env)
    dest = store.role_path(env_name, "expert", models)
    if dest.exists() and not force:
        raise ImportPolicyError(f"{dest} exists; pass --force to replace it, or another --models folder")
    norm = read_obs_normalization(obs_norm) if obs_norm is not None else None
    if suffix == ".zip":
        policy, info = policy_from_sb3(src, env_name, norm)
    elif suffix == ".onnx":  # certify.app.onnx_policy (docs/import.md, "ONNX")
        spaces = _env_spaces(env_name)
        try:
            policy, info = policy_from_onnx(src, spaces.obs_dim, spaces.act_dim, spaces.low, spaces.high, norm)
        except OnnxPolicyError as exc:
            raise ImportPolicyError(str(exc)) from None
    else:
        policy, info = policy_from_state_dict(src, arch, env_name, norm)  # type: ignore[arg-type]
    check_policy_outputs(policy, str(src), "check the weights and the normalisation's std (docs/import.md, "
                         "'Checks')", error=ImportPolicyError)
    info = {**info, "file": str(src), "sha256": _sha256(src)}
    if norm is not None and norm.source is not None:
        info["obs_normalization"] = {"file": norm.source, "sha256": _sha256(Path(norm.source))}
    elif norm is not None:
        info["obs_normalization"] = {"file": None, "from": "architecture"}
    saved = store.save_role(policy, env_name, "expert", models, command=command,
                            config={"source": str(src), "arch": None if arch is None else str(arch),
                                    "obs_norm": None if obs_norm is None else str(obs_norm)},
                            extra={"source": info, "source_sha256": info["sha256"]})
    loaded = store.load_role(env_name, "expert", models)
    gen = torch.Generator().manual_seed(0)
    obs = policy.obs_norm.mean + policy.obs_norm.std * torch.randn((check_states, policy.obs_dim), generator=gen)
    gap = float(np.abs(loaded.act(obs) - policy.act(obs)).max())
    if not gap <= 1e-6:  # NaN-safe: a NaN gap fails too
        raise ImportPolicyError(f"{saved}: the saved policy's actions differ from the converted one's by {gap:g}; "
                                "this is a bug, please report it")
    return {"path": str(saved), "env": env_name, "role": "expert", "source": info,
            "architecture": policy.architecture()}
