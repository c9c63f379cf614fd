"""Read a feed-forward policy from an ONNX file into this project's expert, and write one back.

Policies trained outside Stable-Baselines3 and PyTorch (RLlib, JAX/Flax, TensorFlow, Isaac Lab, deployment
pipelines) leave their trainers as ONNX graphs.  :func:`policy_from_onnx` reads such a graph with the ``onnx``
package (never with a protobuf parser of its own) and maps it onto :class:`icrl.rl.policy.GaussianPolicy`, the
expert every attack and certificate reads; ``docs/import.md`` ("ONNX") is the user's guide.

What is read.  The graph must be a *chain*: one observation input, one action output, and every node reading
the previous node's output and constants only.  Its nodes are:

* the layers: ``Gemm``, or ``MatMul`` followed (anywhere before the next activation) by ``Add`` of the bias;
* the activations ``Tanh``, ``Relu`` and ``Sigmoid`` (``σ(x) = ½ + ½·tanh(x/2)``, so a sigmoid network is
  rewritten exactly as a tanh network, its halves folded into the neighbouring layers);
* element-wise ``Add``, ``Sub``, ``Mul``, ``Div`` (by a constant), ``Neg`` with constants: an observation
  normalisation ``(o − mean)/std`` before the first layer, a bias, or the rescaling of a squashed action;
* ``Clip``, or ``Max``/``Min`` with a constant: the clip of the normalised observation (before the first layer)
  and of the action (after the last);
* ``Identity``, ``Constant``, and ``Transpose`` of a constant (a weight some exporters store transposed).

Every other operator, a second input or output, a branch, a dynamic (unknown or symbolic) observation or action
size, a size that is not the env's, a tensor stored in a file outside the model's folder (torch's ``model.onnx.data``
beside it is read), an initializer declaring more than
:data:`MAX_INITIALIZER_ELEMENTS` values and a file over :data:`MAX_ONNX_BYTES` are refused with one line that
names the node or tensor.  A symbolic *batch* (leading) dimension is accepted: the policy is applied row-wise.

What it becomes.  The chain is reduced, in float64, to ``clip(S(W_L φ(… φ(W_1 ẑ + b_1) …) + b_L), low, high)``
with ``ẑ = clip((o − μ)/σ, −c, c)`` (the normalisation and its clip, if the graph has them), φ one activation
(tanh or ReLU), S the identity or the tanh squash ``m + h ⊙ tanh(u)`` onto the env's action box (what SAC/TD3
actors export to), and the final clip to the env's box, which the env applies in any case.  A clip in the graph
must contain the env's box (otherwise the graph's action differs from every action the project would take);
a normalisation clip need not be symmetric or uniform: its centre and widths are folded into μ, σ and the first
layer.  The converted policy is then run beside the original graph in onnxruntime on probe observations, and
their actions must agree (:data:`ORT_TOLERANCE`) before anything is saved.

:func:`policy_to_onnx` writes a :class:`GaussianPolicy`'s deployed action (normalisation, network, action clip)
as ONNX with ``torch.onnx.export``; :func:`policy_from_onnx_bytes` reads it back to the same actions.
"""

from __future__ import annotations

import collections
import copy
import dataclasses
import hashlib
import inspect
import io
import itertools
import math
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from icrl.rl.artifacts import check_weights
from icrl.rl.policy import GaussianPolicy

__all__ = ["OnnxPolicyError", "SUPPORTED_OPS", "MAX_ONNX_BYTES", "MAX_INITIALIZER_ELEMENTS", "ORT_TOLERANCE",
           "INSTALL_HINT", "Normalization", "policy_from_onnx", "policy_from_onnx_bytes", "policy_to_onnx",
           "torch_to_onnx", "onnx_module", "onnxruntime_module", "run_onnx"]

#: The operators a policy graph may hold (the module docstring says where each may stand).
SUPPORTED_OPS = ("Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Neg", "Tanh", "Relu", "Sigmoid", "Clip", "Max",
                 "Min", "Identity", "Constant", "Transpose")
#: The largest ONNX file read (a policy MLP is well under 10 MiB).
MAX_ONNX_BYTES = 256 * 1024 * 1024
#: The most values one initializer or constant may declare (2^24: a 4096 × 4096 layer), checked before it is
#: converted, so that a tensor declaring a huge shape is refused without allocating it.
MAX_INITIALIZER_ELEMENTS = 1 << 24
#: How far (absolute, times ``1 + max |action|``) the converted policy's actions may be from onnxruntime's on
#: the original graph: float32 rounding is ~1e-6, a conversion bug is of the order of the actions.
ORT_TOLERANCE = 1e-4
#: How to install the optional dependencies.
INSTALL_HINT = "pip install 'saferl-certify[onnx]' (the onnx and onnxruntime packages)"

_CONST_FOLDABLE = ("Identity", "Transpose", "Add", "Sub", "Mul", "Div", "Neg")
_ELEMENTWISE = ("Add", "Sub", "Mul", "Div")
_ACTIVATIONS = {"Tanh": "tanh", "Relu": "relu", "Sigmoid": "sigmoid"}


class OnnxPolicyError(ValueError):
    """An ONNX file cannot be imported as a policy; the message names the node or tensor and what to do."""


class Normalization(Protocol):
    """An observation normalisation ``clip((o − mean)/std, −clip, clip)`` (e.g.
    :class:`certify.app.policy_import.ObsNormalization`)."""

    mean: np.ndarray
    std: np.ndarray
    clip: float


# -- the optional dependencies --------------------------------------------------------------------------------
def onnx_module() -> ModuleType:
    """The ``onnx`` package.

    Raises:
        OnnxPolicyError: if it is not installed, saying how to install it.
    """
    try:
        import onnx  # local: an optional dependency (the `onnx` extra), imported only when ONNX is read or written
    except ImportError:
        raise OnnxPolicyError(f"reading and writing ONNX needs the onnx package: {INSTALL_HINT}") from None
    return onnx


def onnxruntime_module() -> ModuleType:
    """The ``onnxruntime`` package.

    Raises:
        OnnxPolicyError: if it is not installed, saying how to install it.
    """
    try:
        import onnxruntime  # local: an optional dependency (the `onnx` extra), imported only to run ONNX graphs
    except ImportError:
        raise OnnxPolicyError(f"running ONNX graphs needs the onnxruntime package: {INSTALL_HINT}") from None
    return onnxruntime


def run_onnx(model_bytes: bytes, inputs: np.ndarray) -> np.ndarray:
    """Run a one-input, one-output ONNX graph on the rows of ``inputs`` with onnxruntime (CPU, one thread).

    The rows are fed in the graph's declared input shape: all at once for a symbolic batch dimension, in
    batches of the declared size for a fixed one, one by one for a rank-1 input; the input is cast to the
    graph's float type.

    Args:
        model_bytes: The serialised model.
        inputs: ``(B, d)`` rows.

    Returns:
        The outputs, ``(B, k)`` float64.

    Raises:
        OnnxPolicyError: if onnxruntime refuses the graph or fails on the input.
    """
    ort = onnxruntime_module()
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    try:
        session = ort.InferenceSession(model_bytes, sess_options=options, providers=["CPUExecutionProvider"])
        (inp,) = session.get_inputs()
        dtype = np.float64 if inp.type == "tensor(double)" else np.float32
        shape = list(inp.shape)
        rows = np.asarray(inputs, dtype=dtype)
        if len(shape) == 1:
            out = [session.run(None, {inp.name: row})[0].reshape(1, -1) for row in rows]
        elif isinstance(shape[0], int) and shape[0] > 0:
            size, out = shape[0], []
            for start in range(0, rows.shape[0], size):
                chunk = rows[start:start + size]
                padded = np.concatenate([chunk, np.repeat(chunk[-1:], size - chunk.shape[0], 0)]) \
                    if chunk.shape[0] < size else chunk
                out.append(session.run(None, {inp.name: padded})[0].reshape(size, -1)[: chunk.shape[0]])
        else:
            out = [session.run(None, {inp.name: rows})[0].reshape(rows.shape[0], -1)]
    except OnnxPolicyError:
        raise
    except Exception as exc:  # onnxruntime raises its own exception types, without a common public base
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise OnnxPolicyError(f"onnxruntime cannot run the graph: {text}") from None
    return np.concatenate(out).astype(np.float64)


# -- reading the file -----------------------------------------------------------------------------------------
def _inline_external(tensor: Any, base_dir: Path | None, cache: dict[Path, bytes], where: str) -> None:
    """Read a tensor's external data (torch's dynamo exporter writes ``model.onnx.data``) into the tensor.

    Only a file inside ``base_dir`` (the model's folder), named by a relative path without ``..`` and not
    leaving the folder through a link, is read, and at most :data:`MAX_ONNX_BYTES` of such files in all.
    """
    onnx = onnx_module()
    fields = {e.key: e.value for e in tensor.external_data}
    location = fields.get("location", "")
    if base_dir is None:
        raise OnnxPolicyError(f"{where}: tensor {tensor.name!r} is stored in an external file ({location!r}); pass the "
                              "model as a file next to its data, or save the weights inside it: "
                              "onnx.save(model, path, save_as_external_data=False)")
    rel = Path(location)
    folder = base_dir.resolve()
    target = (folder / rel).resolve()
    if not location or rel.is_absolute() or ".." in rel.parts or "\\" in location or folder not in target.parents:
        raise OnnxPolicyError(f"{where}: tensor {tensor.name!r} names the external file {location!r}, outside the "
                              "model's folder; refusing to read it. Keep the weights next to the model (torch writes "
                              "model.onnx.data) or inside it: onnx.save(model, path, save_as_external_data=False)")
    if not target.is_file():
        raise OnnxPolicyError(f"{where}: tensor {tensor.name!r} is stored in {location!r}, which is missing next to "
                              "the model; copy the .onnx together with its data file")
    count = _check_declared_size(tensor, where)
    itemsize = {onnx.TensorProto.FLOAT: 4, onnx.TensorProto.DOUBLE: 8}.get(tensor.data_type)
    if itemsize is None:
        raise OnnxPolicyError(f"{where}: tensor {tensor.name!r} is not float or double; a policy's constants must be")
    try:
        offset, length = int(fields.get("offset", 0)), int(fields.get("length", count * itemsize))
    except ValueError:
        raise OnnxPolicyError(f"{where}: tensor {tensor.name!r} has a malformed offset or length; the file is "
                              "corrupt") from None
    if target not in cache:
        total = sum(len(b) for b in cache.values()) + target.stat().st_size
        if total > MAX_ONNX_BYTES:
            raise OnnxPolicyError(f"{where}: its external data files hold {total} bytes, over the limit of "
                                  f"{MAX_ONNX_BYTES} bytes for an ONNX policy")
        cache[target] = target.read_bytes()
    blob = cache[target]
    if length != count * itemsize or offset < 0 or offset + length > len(blob):
        raise OnnxPolicyError(f"{where}: tensor {tensor.name!r} needs bytes {offset}–{offset + length} of {location!r} "
                              f"({len(blob)} bytes) for its {count} values; the data file is truncated or not this "
                              "model's")
    tensor.raw_data = blob[offset:offset + length]
    tensor.data_location = onnx.TensorProto.DEFAULT
    del tensor.external_data[:]


def _load(data: bytes, where: str, base_dir: Path | None = None,
          external: list[dict[str, str]] | None = None) -> Any:
    """The checked ``ModelProto`` of ``data`` (external data inlined from ``base_dir``, ``onnx.checker`` passed);
    the external files read are appended to ``external`` (path and SHA-256)."""
    onnx = onnx_module()
    if len(data) > MAX_ONNX_BYTES:
        raise OnnxPolicyError(f"{where} is {len(data)} bytes, over the limit of {MAX_ONNX_BYTES} bytes for an ONNX "
                              "policy; export the actor alone (a policy MLP is a few MiB)")
    try:
        model = onnx.load_model_from_string(data)
    except Exception as exc:  # protobuf's DecodeError (and RuntimeWarning-free failures of the C parser)
        raise OnnxPolicyError(f"{where} is not a readable ONNX model ({type(exc).__name__}: "
                              f"{str(exc).splitlines()[0] if str(exc) else 'no detail'}); the file is truncated, "
                              "corrupt or not ONNX: export it again (torch.onnx.export, tf2onnx, …)") from None
    if model.ir_version == 0 or not model.HasField("graph") or len(model.graph.node) == 0:
        raise OnnxPolicyError(f"{where} holds no ONNX graph (the file is empty, truncated or not ONNX); export the "
                              "policy again")
    cache: dict[Path, bytes] = {}
    for tensor in list(model.graph.initializer) + [a.t for n in model.graph.node for a in n.attribute if a.HasField("t")]:
        _check_declared_size(tensor, where)
        if tensor.data_location == onnx.TensorProto.EXTERNAL or len(tensor.external_data):
            _inline_external(tensor, base_dir, cache, where)
    if external is not None:
        external += [{"file": str(path), "sha256": hashlib.sha256(blob).hexdigest()} for path, blob in cache.items()]
    try:
        onnx.checker.check_model(model)
    except Exception as exc:  # onnx.checker.ValidationError, raised from C++
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise OnnxPolicyError(f"{where} is not a valid ONNX model (onnx.checker: {text}); the file is truncated or "
                              "corrupt: export it again") from None
    return model


def _check_declared_size(tensor: Any, where: str) -> int:
    """The number of values a tensor declares, at most :data:`MAX_INITIALIZER_ELEMENTS` (nothing is converted)."""
    name = tensor.name or "(unnamed constant)"
    dims = [int(d) for d in tensor.dims]
    if any(d < 0 for d in dims):
        raise OnnxPolicyError(f"{where}: tensor {name!r} declares a negative dimension {dims}; the file is corrupt")
    count = math.prod(dims)
    if count > MAX_INITIALIZER_ELEMENTS:
        raise OnnxPolicyError(f"{where}: tensor {name!r} declares shape {dims}, {count} values, over the limit of "
                              f"{MAX_INITIALIZER_ELEMENTS} for a policy's weight; this is not a policy MLP")
    return count


def _tensor_array(tensor: Any, where: str) -> np.ndarray:
    """A float tensor's values as float64, its declared size checked before any conversion."""
    onnx = onnx_module()
    name = tensor.name or "(unnamed constant)"
    dims = [int(d) for d in tensor.dims]
    count = _check_declared_size(tensor, where)
    if tensor.data_type not in (onnx.TensorProto.FLOAT, onnx.TensorProto.DOUBLE):
        kind = onnx.TensorProto.DataType.Name(tensor.data_type) if tensor.data_type in \
            onnx.TensorProto.DataType.values() else str(tensor.data_type)
        raise OnnxPolicyError(f"{where}: tensor {name!r} holds {kind}; a policy's constants must be float or double "
                              "(export the policy unquantised, in float32)")
    try:
        arr = np.asarray(onnx.numpy_helper.to_array(tensor), dtype=np.float64)
    except Exception as exc:  # a raw_data of the wrong length, or typed fields that disagree with the shape
        raise OnnxPolicyError(f"{where}: tensor {name!r} does not hold the {count} values its shape {dims} declares "
                              f"({type(exc).__name__}); the file is truncated or corrupt") from None
    if arr.size != count:
        raise OnnxPolicyError(f"{where}: tensor {name!r} holds {arr.size} values, its shape {dims} declares {count}; "
                              "the file is truncated or corrupt")
    return arr.reshape(dims)


def _value_dims(info: Any, what: str, where: str) -> tuple[list[int | str | None], int]:
    """The declared dimensions (int, symbolic name, or ``None`` when unknown) and float type of a graph value."""
    onnx = onnx_module()
    if not info.type.HasField("tensor_type"):
        raise OnnxPolicyError(f"{where}: the {what} {info.name!r} is not a tensor; a policy maps an observation "
                              "vector to an action vector")
    tt = info.type.tensor_type
    if tt.elem_type not in (onnx.TensorProto.FLOAT, onnx.TensorProto.DOUBLE):
        raise OnnxPolicyError(f"{where}: the {what} {info.name!r} holds "
                              f"{onnx.TensorProto.DataType.Name(tt.elem_type)}; it must be float or double")
    if not tt.HasField("shape"):
        raise OnnxPolicyError(f"{where}: the {what} {info.name!r} declares no shape (a dynamic shape); export with a "
                              "fixed observation size, e.g. torch.onnx.export(policy, torch.zeros(1, n), …)")
    dims: list[int | str | None] = []
    for d in tt.shape.dim:
        dims.append(int(d.dim_value) if d.HasField("dim_value") else (d.dim_param or None))
    return dims, int(tt.elem_type)


def _feature_size(info: Any, what: str, expected: int, env_says: str, where: str) -> list[int | str | None]:
    """Check that a graph value is ``[n]`` or ``[batch, n]`` with ``n == expected``; returns its dimensions."""
    dims, _ = _value_dims(info, what, where)
    if len(dims) not in (1, 2):
        raise OnnxPolicyError(f"{where}: the {what} {info.name!r} has shape {dims}; a policy's {what} is a vector "
                              f"[{expected}] or a batch [batch, {expected}] (flatten it before export)")
    last = dims[-1]
    if not isinstance(last, int) or last == 0:
        raise OnnxPolicyError(f"{where}: the {what} {info.name!r} has a dynamic size {dims}; only a batch (first) "
                              f"dimension may be symbolic, the {what} must have a fixed size ({expected})")
    if last != expected:
        raise OnnxPolicyError(f"{where}: the {what} {info.name!r} has size {last} but {env_says} {expected}; pass "
                              "the env the policy was trained on with --env")
    return dims


# -- the chain of stages ----------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Affine:
    weight: np.ndarray  # (out, in)
    bias: np.ndarray  # (out,)
    node: str


@dataclasses.dataclass
class _Diag:
    scale: np.ndarray  # (width,)
    shift: np.ndarray
    node: str


@dataclasses.dataclass
class _Act:
    kind: str  # tanh | relu | sigmoid
    node: str


@dataclasses.dataclass
class _Clip:
    low: np.ndarray  # (width,), ±inf where one-sided
    high: np.ndarray
    node: str


_Stage = _Affine | _Diag | _Act | _Clip


def _attrs(node: Any) -> dict[str, Any]:
    onnx = onnx_module()
    return {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}


def _constant_node(node: Any, label: str, where: str) -> np.ndarray:
    """The value of a ``Constant`` node (a float tensor, or ``value_float(s)``)."""
    attrs = {a.name: a for a in node.attribute}
    if "value" in attrs:
        return _tensor_array(attrs["value"].t, f"{where}: {label}")
    if "value_float" in attrs:
        return np.asarray(attrs["value_float"].f, dtype=np.float64)
    if "value_floats" in attrs:
        return np.asarray(list(attrs["value_floats"].floats), dtype=np.float64)
    raise OnnxPolicyError(f"{where}: {label} holds a {', '.join(attrs) or 'missing'} constant; a policy's constants "
                          "are float tensors")


def _fold(node: Any, values: list[np.ndarray], label: str, where: str) -> np.ndarray:
    """Evaluate a node whose inputs are all constants (weights an exporter left transposed or unfolded)."""
    op = node.op_type
    if op == "Identity":
        return values[0]
    if op == "Transpose":
        perm = _attrs(node).get("perm")
        return np.transpose(values[0], None if perm is None else list(perm))
    if op == "Neg":
        return -values[0]
    if len(values) != 2:
        raise OnnxPolicyError(f"{where}: {label} has {len(values)} inputs; {op} takes two")
    a, b = values
    try:
        with np.errstate(divide="raise", invalid="raise", over="raise"):
            return {"Add": np.add, "Sub": np.subtract, "Mul": np.multiply, "Div": np.divide}[op](a, b)
    except (ValueError, FloatingPointError) as exc:
        raise OnnxPolicyError(f"{where}: {label} on constants fails ({exc}); the graph is malformed") from None


def _vector(value: np.ndarray, width: int, label: str, what: str, where: str) -> np.ndarray:
    """A constant broadcast to the chain's ``width``: a scalar, or ``[width]`` with leading 1s."""
    if value.size == 1 and value.ndim <= 2:
        return np.full(width, float(value.reshape(())))
    if value.ndim >= 1 and value.shape[-1] == width and value.size == width and value.ndim <= 2:
        return value.reshape(width).astype(np.float64)
    raise OnnxPolicyError(f"{where}: {label} {what} a constant of shape {list(value.shape)} to a {width}-vector; "
                          f"element-wise constants must be scalars or of shape [{width}]")


def _stage(node: Any, position: int, consts: list[np.ndarray | None], width: int, label: str,
           where: str) -> tuple[_Stage | None, int]:
    """The stage a node on the chain adds (``None``: a no-op) and the chain's width after it.

    ``position`` is the index of the chain's tensor among the node's inputs, ``consts`` the values of the
    others (``None`` at ``position`` and for absent optional inputs).
    """
    op = node.op_type
    attrs = _attrs(node)
    others = [c for i, c in enumerate(consts) if i != position]
    if op == "Identity":
        return None, width
    if op in _ACTIVATIONS:
        return _Act(_ACTIVATIONS[op], label), width
    if op == "Neg":
        return _Diag(np.full(width, -1.0), np.zeros(width), label), width
    if op == "Gemm":
        if position != 0 or int(attrs.get("transA", 0)) != 0:
            raise OnnxPolicyError(f"{where}: {label} multiplies the observation-dependent value from the right or "
                                  "transposed; a layer is Gemm(x, W, b) with x the previous layer's output")
        b_mat = consts[1]
        if b_mat is None or b_mat.ndim != 2:
            raise OnnxPolicyError(f"{where}: {label} needs a constant 2-D weight, got "
                                  f"{None if b_mat is None else list(b_mat.shape)}")
        mat = b_mat.T if int(attrs.get("transB", 0)) else b_mat  # (in, out)
        weight = float(attrs.get("alpha", 1.0)) * mat.T
        if weight.shape[1] != width:
            raise OnnxPolicyError(f"{where}: {label} takes {weight.shape[1]} inputs but the previous layer gives "
                                  f"{width}; the graph's sizes do not chain")
        out = weight.shape[0]
        c = consts[2] if len(consts) > 2 else None
        bias = np.zeros(out) if c is None else float(attrs.get("beta", 1.0)) * _vector(c, out, label, "adds", where)
        return _Affine(weight, bias, label), out
    if op == "MatMul":
        other = others[0] if others else None
        if position != 0 or other is None or other.ndim != 2:
            raise OnnxPolicyError(f"{where}: {label} is not x @ W with a constant 2-D weight W (x the previous "
                                  "layer's output); a layer is MatMul(x, W) followed by Add(b)")
        if other.shape[0] != width:
            raise OnnxPolicyError(f"{where}: {label} takes {other.shape[0]} inputs but the previous layer gives "
                                  f"{width}; the graph's sizes do not chain")
        return _Affine(other.T.copy(), np.zeros(other.shape[1]), label), int(other.shape[1])
    if op in _ELEMENTWISE:
        if len(node.input) != 2 or others[0] is None:
            raise OnnxPolicyError(f"{where}: {label} must combine the previous layer's output with one constant")
        c = _vector(others[0], width, label, {"Add": "adds", "Sub": "subtracts", "Mul": "multiplies",
                                               "Div": "divides"}[op], where)
        one, zero = np.ones(width), np.zeros(width)
        if op == "Add":
            return _Diag(one, c, label), width
        if op == "Mul":
            return _Diag(c, zero, label), width
        if op == "Sub":
            return (_Diag(one, -c, label) if position == 0 else _Diag(-one, c, label)), width
        if position != 0:
            raise OnnxPolicyError(f"{where}: {label} divides a constant by the observation-dependent value; that is "
                                  "not a layer of an MLP")
        if np.any(c == 0) or not np.all(np.isfinite(c)):
            raise OnnxPolicyError(f"{where}: {label} divides by a constant that is 0 or not finite; fix the "
                                  "normalisation's std (add epsilon) and export again")
        return _Diag(1.0 / c, zero, label), width
    if op == "Clip":
        if position != 0:
            raise OnnxPolicyError(f"{where}: {label} clips a constant; the graph is malformed")
        low = consts[1] if len(consts) > 1 and consts[1] is not None else attrs.get("min")
        high = consts[2] if len(consts) > 2 and consts[2] is not None else attrs.get("max")
        lo = np.full(width, -np.inf) if low is None else _vector(np.asarray(low, dtype=np.float64), width, label,
                                                                 "clips", where)
        hi = np.full(width, np.inf) if high is None else _vector(np.asarray(high, dtype=np.float64), width, label,
                                                                 "clips", where)
        return _Clip(lo, hi, label), width
    if op in ("Max", "Min"):
        if len(node.input) != 2 or others[0] is None:
            raise OnnxPolicyError(f"{where}: {label} must compare the previous layer's output with one constant (a "
                                  "clip)")
        c = _vector(others[0], width, label, "clips", where)
        inf = np.full(width, np.inf)
        return (_Clip(c, inf, label) if op == "Max" else _Clip(-inf, c, label)), width
    raise OnnxPolicyError(f"{where}: {label} cannot stand on the policy's chain")  # Transpose, Constant


def _chain(model: Any, obs_dim: int, act_dim: int, where: str) -> tuple[list[_Stage], dict[str, Any]]:
    """Walk the graph from its input to its output; every node must extend the one chain."""
    graph = model.graph
    inits = {t.name: t for t in graph.initializer}
    inputs = [i for i in graph.input if i.name not in inits]
    if len(inputs) != 1:
        raise OnnxPolicyError(f"{where}: the graph has {len(inputs)} inputs ({', '.join(i.name for i in inputs)}); a "
                              "policy takes one observation tensor")
    if len(graph.output) != 1:
        raise OnnxPolicyError(f"{where}: the graph has {len(graph.output)} outputs "
                              f"({', '.join(o.name for o in graph.output)}); export the deterministic action alone "
                              "(e.g. the actor's mean, without values or log-probabilities)")
    in_dims = _feature_size(inputs[0], "input", obs_dim, "the env's observation size is", where)
    out_dims = _feature_size(graph.output[0], "output", act_dim, "the env's action size is", where)
    values: dict[str, np.ndarray] = {}  # constants evaluated so far

    def const(name: str) -> np.ndarray | None:
        if name in values:
            return values[name]
        if name in inits:
            values[name] = _tensor_array(inits[name], where)
            return values[name]
        return None

    current, width, seen = inputs[0].name, obs_dim, {inputs[0].name}
    stages: list[_Stage] = []
    ops: collections.Counter[str] = collections.Counter()
    for index, node in enumerate(graph.node):
        label = f"node {node.name!r} ({node.op_type})" if node.name else f"node #{index} ({node.op_type})"
        ops[node.op_type] += 1
        if node.domain not in ("", "ai.onnx"):
            raise OnnxPolicyError(f"{where}: {label} is from operator set {node.domain!r}; only the standard ONNX "
                                  f"operators {', '.join(SUPPORTED_OPS)} are read")
        if node.op_type not in SUPPORTED_OPS:
            raise OnnxPolicyError(f"{where}: {label} is not supported; a policy MLP is read from the operators "
                                  f"{', '.join(SUPPORTED_OPS)} (docs/import.md, 'ONNX')")
        if len(node.output) != 1:
            raise OnnxPolicyError(f"{where}: {label} has {len(node.output)} outputs; each node of a policy has one")
        if node.op_type == "Constant":
            values[node.output[0]] = _constant_node(node, label, where)
            continue
        dynamic = [i for i, name in enumerate(node.input) if name and const(name) is None]
        if not dynamic:
            if node.op_type not in _CONST_FOLDABLE:
                raise OnnxPolicyError(f"{where}: {label} computes from constants only; {node.op_type} is read on the "
                                      "observation's chain, not on constants")
            values[node.output[0]] = _fold(node, [const(n) for n in node.input], label, where)  # type: ignore[misc]
            continue
        for i in dynamic:
            name = node.input[i]
            if name != current:
                reason = ("which an earlier node has already read: the graph branches" if name in seen else
                          "which no earlier node produces")
                raise OnnxPolicyError(f"{where}: {label} reads {name!r}, {reason}; a policy is one chain of layers "
                                      "from the observation to the action")
        if len(dynamic) > 1:
            raise OnnxPolicyError(f"{where}: {label} reads the observation-dependent value {len(dynamic)} times (e.g. "
                                  "x·x); a policy MLP combines it with constants only")
        consts = [None if (not name or i == dynamic[0]) else const(name) for i, name in enumerate(node.input)]
        stage, width = _stage(node, dynamic[0], consts, width, label, where)
        if stage is not None:
            stages.append(stage)
        current = node.output[0]
        seen.add(current)
    if graph.output[0].name != current:
        raise OnnxPolicyError(f"{where}: the output {graph.output[0].name!r} is not the end of the chain from the "
                              f"input (which ends at {current!r}); a policy is one chain of layers")
    if width != act_dim:
        raise OnnxPolicyError(f"{where}: the chain gives {width} values but the env has {act_dim} action "
                              "dimensions; pass the env the policy was trained on with --env")
    opset = max((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), default=0)
    info = {"producer": f"{model.producer_name} {model.producer_version}".strip(), "ir_version": int(model.ir_version),
            "opset": int(opset), "operators": dict(sorted(ops.items())), "input": inputs[0].name,
            "input_shape": in_dims, "output": graph.output[0].name, "output_shape": out_dims}
    return stages, info


# -- from the chain to an MLP -----------------------------------------------------------------------------------
@dataclasses.dataclass
class _Mlp:
    layers: list[_Affine]
    activation: str
    squash: str
    mean: np.ndarray
    std: np.ndarray
    clip: float
    normalized_in_graph: bool
    action_clip: _Clip | None


def _merge(stages: Sequence[_Stage]) -> list[_Stage]:
    """Fuse runs of affine maps (in float64) and runs of clips; activations stay."""
    out: list[_Stage] = []
    for s in stages:
        prev = out[-1] if out else None
        if isinstance(s, _Diag) and isinstance(prev, _Diag):
            out[-1] = _Diag(s.scale * prev.scale, s.scale * prev.shift + s.shift, prev.node)
        elif isinstance(s, (_Affine, _Diag)) and isinstance(prev, (_Affine, _Diag)):
            pw = prev.weight if isinstance(prev, _Affine) else np.diag(prev.scale)
            pb = prev.bias if isinstance(prev, _Affine) else prev.shift
            if isinstance(s, _Affine):
                w, b = s.weight @ pw, s.weight @ pb + s.bias
            else:
                w, b = s.scale[:, None] * pw, s.scale * pb + s.shift
            node = prev.node if isinstance(prev, _Affine) else s.node if isinstance(s, _Affine) else prev.node
            out[-1] = _Affine(w, b, node)
        elif isinstance(s, _Clip) and isinstance(prev, _Clip):
            low, high = np.maximum(prev.low, s.low), np.minimum(prev.high, s.high)
            if np.any(low > high):
                raise OnnxPolicyError(f"{s.node} after {prev.node} clips to an empty interval; the output is constant")
            out[-1] = _Clip(low, high, prev.node)
        else:
            out.append(s)
    return out


def _normalization(prefix: Sequence[_Stage], n: int, where: str) -> tuple[np.ndarray, np.ndarray, float,
                                                                         _Diag]:
    """μ, σ, c of the stages before the first layer, and the element-wise map that turns ẑ into their output.

    The stages are element-wise affine maps and at most one clip: ``z = a ⊙ o + b``, then ``clip(z, lo, hi)``,
    then more affine maps (returned for the first layer to absorb).  ``clip(z, lo, hi) = m + r ⊙ clip((z − m)/r,
    −1, 1)`` with ``m``, ``r`` the box's centre and half-widths, and ``(z − m)/r = sign(a) (o − μ)/σ`` with
    ``μ = (m − b)/a``, ``σ = r/|a|``; a clip symmetric about 0 with one half-width c keeps c and ``σ = 1/|a|``,
    so that ``(o − mean)/std`` followed by ``Clip(−c, c)`` is read back as exactly (mean, std, c).
    """
    for s in prefix:
        if isinstance(s, _Act):
            raise OnnxPolicyError(f"{where}: {s.node} comes before the first Gemm/MatMul layer; only a normalisation "
                                  "(Sub/Div/Mul/Add and a Clip) may")
    clips = [i for i, s in enumerate(prefix) if isinstance(s, _Clip)]
    if len(clips) > 1:
        raise OnnxPolicyError(f"{where}: {prefix[clips[1]].node} is a second clip of the observation, with an affine "
                              "map between; a normalisation has one clip")
    cut = clips[0] if clips else len(prefix)
    a, b = np.ones(n), np.zeros(n)
    for s in prefix[:cut]:
        if isinstance(s, _Diag):  # the only kind left before the clip (no activation, no second clip)
            a, b = s.scale * a, s.scale * b + s.shift
    if np.any(a == 0) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        bad = int(np.flatnonzero((a == 0) | ~np.isfinite(a) | ~np.isfinite(b))[0])
        raise OnnxPolicyError(f"{where}: the normalisation scales observation coordinate {bad} by {a[bad]:g} (or "
                              "shifts it by a non-finite value); fix its std and export again")
    sign = np.sign(a)
    clip_stage = prefix[cut] if clips else None
    if isinstance(clip_stage, _Clip):
        lo, hi = clip_stage.low, clip_stage.high
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) or np.any(lo >= hi):
            raise OnnxPolicyError(f"{where}: {clip_stage.node} clips the observation on one side only or to a point "
                                  f"([{lo.min():g}, {hi.max():g}]); a normalisation clips to a finite interval")
        m, r = (lo + hi) / 2, (hi - lo) / 2
        if np.all(m == 0) and np.all(r == r[0]):
            c, std, mean, inner = float(r[0]), 1.0 / np.abs(a), -b / a, _Diag(sign, np.zeros(n), clip_stage.node)
        else:
            c, std, mean, inner = 1.0, r / np.abs(a), (m - b) / a, _Diag(r * sign, m, clip_stage.node)
    else:
        c, std, mean, inner = math.inf, 1.0 / np.abs(a), -b / a, _Diag(sign, np.zeros(n), "normalisation")
    after = [inner, *prefix[cut + 1:]]
    merged = _merge(after)
    if len(merged) != 1 or not isinstance(merged[0], _Diag):
        raise OnnxPolicyError(f"{where}: the stages before the first layer are not an element-wise normalisation")
    return mean, std, c, merged[0]


def _is_box_squash(stage: _Affine, low: np.ndarray, high: np.ndarray) -> bool:
    """Whether ``stage`` is ``u ↦ m + h ⊙ u`` with ``m``, ``h`` the centre and half-width of the box."""
    w = stage.weight
    if w.shape[0] != w.shape[1] or not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        return False
    if np.any(w - np.diag(np.diag(w)) != 0):
        return False
    h, m = (high - low) / 2, (high + low) / 2
    return bool(np.allclose(np.diag(w), h, rtol=1e-6, atol=1e-7) and np.allclose(stage.bias, m, rtol=1e-6, atol=1e-7))


def _mlp(stages: list[_Stage], obs_dim: int, act_dim: int, low: np.ndarray, high: np.ndarray, where: str) -> _Mlp:
    """Reduce the chain to the layers, activation, squash, normalisation and action clip of a GaussianPolicy."""
    rewritten: list[_Stage] = []
    for s in stages:  # σ(x) = ½ + ½ tanh(x/2), exactly
        if isinstance(s, _Act) and s.kind == "sigmoid":
            half = np.full(_width_before(rewritten, obs_dim), 0.5)
            rewritten += [_Diag(half, np.zeros_like(half), s.node), _Act("tanh", s.node), _Diag(half, half, s.node)]
        else:
            rewritten.append(s)
    first = next((i for i, s in enumerate(rewritten) if isinstance(s, _Affine)), None)
    if first is None:
        raise OnnxPolicyError(f"{where}: the graph has no Gemm or MatMul layer; a policy MLP has at least two")
    prefix = _merge(rewritten[:first])
    normalized = bool(prefix)
    mean, std, clip, inner = _normalization(prefix, obs_dim, where)
    body = [_Affine(np.diag(s.scale), s.shift.copy(), s.node) if isinstance(s, _Diag) else s
            for s in _merge([inner, *rewritten[first:]])]  # an element-wise map after an activation is a layer
    action_clip = body.pop() if body and isinstance(body[-1], _Clip) else None
    for s in body:
        if isinstance(s, _Clip):
            raise OnnxPolicyError(f"{where}: {s.node} clips a hidden layer; only Tanh, Relu and Sigmoid may stand "
                                  "between the layers")
    for prev, s in itertools.pairwise(body):
        if isinstance(prev, _Act) and isinstance(s, _Act):
            raise OnnxPolicyError(f"{where}: {s.node} follows {prev.node} with no layer between; a policy MLP "
                                  "alternates layers and activations")
    if isinstance(body[-1], _Act):  # an activation on the output: one more layer, the identity
        width = act_dim
        body.append(_Affine(np.eye(width), np.zeros(width), f"{body[-1].node} (output)"))
    affines = [s for s in body if isinstance(s, _Affine)]
    acts = [s for s in body if isinstance(s, _Act)]
    if len(affines) < 2:
        raise OnnxPolicyError(f"{where}: the policy has {len(affines)} layer(s) and no hidden layer; an affine policy "
                              "is not supported")
    squash = "none"
    if len(affines) >= 3 and acts[-1].kind == "tanh" and _is_box_squash(affines[-1], low, high):
        squash, affines, hidden_acts = "tanh", affines[:-1], acts[:-1]
    else:
        hidden_acts = acts
    kinds = sorted({a.kind for a in hidden_acts})
    if len(kinds) != 1:
        first_of = {k: next(a.node for a in hidden_acts if a.kind == k) for k in kinds}
        extra = ""
        if squash == "none" and acts[-1].kind == "tanh" and {a.kind for a in acts[:-1]} == {"relu"}:
            extra = (f"; the output Tanh is not scaled onto the env's action box [{low.tolist()}, {high.tolist()}] "
                     "(m + h·tanh with the box's centre m and half-width h)")
        raise OnnxPolicyError(f"{where}: the hidden activations are mixed ("
                              + ", ".join(f"{k} at {n}" for k, n in first_of.items())
                              + f"); the policy uses one activation, tanh or relu{extra}")
    if action_clip is not None and (np.any(action_clip.low > low) or np.any(action_clip.high < high)):
        raise OnnxPolicyError(f"{where}: {action_clip.node} clips the action to [{action_clip.low.tolist()}, "
                              f"{action_clip.high.tolist()}], inside the env's action box [{low.tolist()}, "
                              f"{high.tolist()}]; pass the env the policy was trained on, or export it without "
                              "that clip")
    return _Mlp(affines, kinds[0], squash, mean, std, clip, normalized, action_clip)


def _width_before(stages: Sequence[_Stage], obs_dim: int) -> int:
    """The chain's width after ``stages`` (the last affine map's output size, else the observation size)."""
    for s in reversed(stages):
        if isinstance(s, _Affine):
            return int(s.weight.shape[0])
        if isinstance(s, (_Diag, _Clip)):
            return int(s.scale.shape[0] if isinstance(s, _Diag) else s.low.shape[0])
    return obs_dim


def _build(mlp: _Mlp, obs_dim: int, act_dim: int, low: np.ndarray, high: np.ndarray,
           norm: Normalization | None, where: str) -> GaussianPolicy:
    tensors = {}
    for i, layer in enumerate(mlp.layers):
        tensors[f"layer{i} {layer.node}.weight"] = torch.as_tensor(layer.weight)
        tensors[f"layer{i} {layer.node}.bias"] = torch.as_tensor(layer.bias)
    check_weights(tensors, where, "export the policy again from a model whose weights are finite and trained "
                  "(docs/import.md, 'Checks')", error=OnnxPolicyError)
    mean, std, clip = mlp.mean, mlp.std, mlp.clip
    if norm is not None:
        if mlp.normalized_in_graph:
            raise OnnxPolicyError(f"{where}: the normalisation is given twice (--obs-norm and the graph's own "
                                  "Sub/Div/Clip before the first layer); drop --obs-norm")
        mean, std, clip = np.asarray(norm.mean, dtype=np.float64), np.asarray(norm.std, dtype=np.float64), norm.clip
        if mean.shape != (obs_dim,):
            raise OnnxPolicyError(f"{where}: the normalisation has {mean.size} coordinates but the policy takes "
                                  f"{obs_dim}-dim observations")
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
        raise OnnxPolicyError(f"{where}: the normalisation's mean or std is not finite (or std is not > 0)")
    if mlp.squash == "tanh" and not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise OnnxPolicyError(f"{where}: the tanh squash needs a finite action box")
    hidden = [int(layer.weight.shape[0]) for layer in mlp.layers[:-1]]
    with torch.no_grad():
        policy = GaussianPolicy(obs_dim, act_dim, hidden, mlp.activation, obs_clip=clip, action_low=low,
                                action_high=high, squash=mlp.squash)
        linears = [m for m in policy.mean_net if isinstance(m, nn.Linear)][: len(mlp.layers)]
        for lin, layer in zip(linears, mlp.layers):
            lin.weight.copy_(torch.as_tensor(layer.weight, dtype=torch.float32))
            lin.bias.copy_(torch.as_tensor(layer.bias, dtype=torch.float32))
        policy.log_std.zero_()
        policy.set_obs_normalization(mean, std)
    return policy.eval()


def _probes(policy: GaussianPolicy, count: int = 256, seed: int = 0) -> torch.Tensor:
    """Observations around the normalisation's mean (±1 and ±3 std, where its clip acts) and raw ones."""
    gen = torch.Generator().manual_seed(seed)
    mean, std = policy.obs_norm.mean, policy.obs_norm.std
    third = count // 3
    near = mean + std * torch.randn((third, policy.obs_dim), generator=gen)
    far = mean + 3 * std * torch.randn((third, policy.obs_dim), generator=gen)
    raw = torch.randn((count - 2 * third, policy.obs_dim), generator=gen)
    return torch.cat([near, far, raw])


def policy_from_onnx_bytes(data: bytes, obs_dim: int, act_dim: int, action_low: Sequence[float] | np.ndarray,
                           action_high: Sequence[float] | np.ndarray, obs_norm: Normalization | None = None,
                           where: str = "the ONNX model", base_dir: str | os.PathLike[str] | None = None
                           ) -> tuple[GaussianPolicy, dict[str, Any]]:
    """An ONNX policy graph (serialised) as a :class:`GaussianPolicy` (see the module docstring).

    Args:
        data: The model's bytes.
        obs_dim: The env's observation size (the graph's input must have it).
        act_dim: The env's action size (the graph's output must have it).
        action_low: The env's action box (the imported policy clips to it).
        action_high: Its upper corner.
        obs_norm: A normalisation the graph's input expects (the graph then must not normalise itself).
        where: The source, for messages.
        base_dir: The folder of the model's external data files, if it has any (``None``: they are refused).

    Returns:
        The policy (float32, eval mode) and a description of the graph for the card, with the largest
        difference between its actions and onnxruntime's on the original graph (``onnxruntime_max_gap``).

    Raises:
        OnnxPolicyError: a file that is not ONNX, or a graph this project cannot express, naming the node.
    """
    low = np.asarray(action_low, dtype=np.float64).reshape(-1)
    high = np.asarray(action_high, dtype=np.float64).reshape(-1)
    if low.shape != (act_dim,) or high.shape != (act_dim,) or np.any(low > high):
        raise OnnxPolicyError(f"{where}: the action box must be two vectors of length {act_dim} with low <= high")
    external: list[dict[str, str]] = []
    model = _load(data, where, None if base_dir is None else Path(base_dir), external)
    data = model.SerializeToString() if external else data  # onnxruntime runs the graph as it was read
    stages, info = _chain(model, obs_dim, act_dim, where)
    mlp = _mlp(stages, obs_dim, act_dim, low, high, where)
    policy = _build(mlp, obs_dim, act_dim, low, high, obs_norm, where)
    obs = _probes(policy)
    with torch.no_grad():
        ours = policy(obs).double().numpy()
        fed = policy.obs_norm(obs).numpy() if obs_norm is not None else obs.numpy()
    theirs = np.clip(run_onnx(data, fed), low, high)
    gap = float(np.abs(theirs - ours).max())
    scale = 1.0 + float(np.abs(theirs[np.isfinite(theirs)]).max(initial=0.0))
    if not gap <= ORT_TOLERANCE * scale:  # NaN-safe
        raise OnnxPolicyError(f"{where}: the converted policy's actions differ from onnxruntime's on the graph by "
                              f"{gap:.3g} (tolerance {ORT_TOLERANCE * scale:.3g}); the graph uses an operator in a way "
                              "this reader does not model: please report it")
    ort = onnxruntime_module()
    info = {"format": "onnx", **info, "layers": [layer.node for layer in mlp.layers], "activation": mlp.activation,
            "squash": mlp.squash, "obs_normalization_in_graph": mlp.normalized_in_graph,
            "action_clip_in_graph": mlp.action_clip is not None, "onnxruntime_max_gap": gap,
            "external_data": external, "onnx_version": onnx_module().__version__,
            "onnxruntime_version": ort.__version__}
    return policy, info


def policy_from_onnx(path: str | os.PathLike[str], obs_dim: int, act_dim: int,
                     action_low: Sequence[float] | np.ndarray, action_high: Sequence[float] | np.ndarray,
                     obs_norm: Normalization | None = None) -> tuple[GaussianPolicy, dict[str, Any]]:
    """An ONNX policy file as a :class:`GaussianPolicy` (:func:`policy_from_onnx_bytes` of its bytes).

    Raises:
        OnnxPolicyError: a missing or oversized file, or any problem :func:`policy_from_onnx_bytes` names.
    """
    p = Path(path)
    if not p.is_file():
        raise OnnxPolicyError(f"ONNX file {p} does not exist")
    size = p.stat().st_size
    if size > MAX_ONNX_BYTES:
        raise OnnxPolicyError(f"{p} is {size} bytes, over the limit of {MAX_ONNX_BYTES} bytes for an ONNX policy; "
                              "export the actor alone (a policy MLP is a few MiB)")
    return policy_from_onnx_bytes(p.read_bytes(), obs_dim, act_dim, action_low, action_high, obs_norm, where=str(p),
                                  base_dir=p.parent)


# -- writing ----------------------------------------------------------------------------------------------------
def torch_to_onnx(module: nn.Module, example: torch.Tensor, input_name: str, output_name: str,
                  dynamic_batch: bool = False, opset: int = 17) -> bytes:
    """``torch.onnx.export`` of ``module`` on ``example`` (the TorchScript exporter, which needs no more packages).

    Args:
        module: The module (its dtype is the graph's).
        example: An input of the shape the graph takes.
        input_name: The graph input's name.
        output_name: The graph output's name.
        dynamic_batch: Make the first dimension of the input and the output symbolic (``batch``).
        opset: The ONNX operator set.

    Returns:
        The serialised model.
    """
    buf = io.BytesIO()
    kwargs: dict[str, Any] = {}
    if "dynamo" in inspect.signature(torch.onnx.export).parameters:
        kwargs["dynamo"] = False  # the TorchScript exporter: deterministic, fast, no onnxscript needed
    if dynamic_batch:
        kwargs["dynamic_axes"] = {input_name: {0: "batch"}, output_name: {0: "batch"}}
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice (torch >= 2.9)
        torch.onnx.export(module, (example,), buf, input_names=[input_name], output_names=[output_name],
                          opset_version=opset, do_constant_folding=True, **kwargs)
    return buf.getvalue()


class _DeployedPolicy(nn.Module):
    """``clip(mean_net(clip((o − μ)/σ, ±c)), low, high)``: the deterministic action, as the graph computes it."""

    def __init__(self, policy: GaussianPolicy, dtype: torch.dtype) -> None:
        super().__init__()
        self.mean_net = copy.deepcopy(policy.mean_net).to(dtype)
        self.register_buffer("mean", policy.obs_norm.mean.detach().to(dtype).clone())
        self.register_buffer("std", policy.obs_norm.std.detach().to(dtype).clone())
        self.register_buffer("low", policy.action_low.detach().to(dtype).clone())
        self.register_buffer("high", policy.action_high.detach().to(dtype).clone())
        self.clip = float(policy.obs_norm.clip)
        self.identity = bool(torch.all(self.mean == 0) and torch.all(self.std == 1)) and math.isinf(self.clip)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        z = obs if self.identity else (obs - self.mean) / self.std  # no Sub/Div nodes without a normalisation
        if not math.isinf(self.clip):
            z = z.clamp(-self.clip, self.clip)
        return torch.clamp(self.mean_net(z), self.low, self.high)


def policy_to_onnx(policy: GaussianPolicy, dtype: torch.dtype = torch.float32) -> bytes:
    """A policy's deployed deterministic action as an ONNX graph ``obs [batch, n] → action [batch, m]``.

    The graph is ``Sub``/``Div`` (and ``Clip``) of the normalisation, the ``Gemm``/activation layers (with the
    squash's ``Tanh`` and diagonal ``Gemm``) and ``Max``/``Min`` of the action clip; :func:`policy_from_onnx`
    reads it back to the same actions.

    Args:
        policy: The policy.
        dtype: The graph's float type (``torch.float32`` or ``torch.float64``).

    Returns:
        The serialised model.
    """
    module = _DeployedPolicy(policy, dtype).eval()
    return torch_to_onnx(module, torch.zeros(1, policy.obs_dim, dtype=dtype), "obs", "action", dynamic_batch=True)
