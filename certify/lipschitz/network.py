"""Extraction of a feed-forward network into plain float64 arrays.

Every Lipschitz method in :mod:`certify.lipschitz` works on a :class:`NetworkSpec`: the weights,
biases and activations of

    f(x) = W_l φ_l( ... φ_1(W_0 x + b_0) ... ) + b_l + C x,

with ``l`` hidden layers (``l = 0`` is an affine map), φ_k ∈ {tanh, ReLU} applied elementwise (both
slope-restricted in [α, β] = [0, 1], the assumption of LipSDP, Fazlyab et al. 2019, §2.2), and an
optional linear skip ``C`` (e.g. a residual dynamics model f̂(s, a) = s + MLP(s, a) has
``C = [I, 0]``). A trailing ``nn.Sigmoid`` is accepted as an output activation of slope in
[0, 1/4]; since ``|σ(u) − σ(v)| ≤ ¼|u − v|`` for every norm applied coordinatewise-monotonically,
upper bounds fold the factor ¼ into ``W_l``, ``b_l`` and ``C`` (:meth:`NetworkSpec.effective`).
Lower bounds always use the real network, so they include the sigmoid exactly.

Partial constants (Lipschitz constant w.r.t. one input block ``x_B`` with the rest held fixed) are
obtained by :meth:`NetworkSpec.restrict_inputs`: the fixed inputs only move the first layer's bias,
and no upper bound here depends on biases, so keeping the first layer's (and the skip's) columns
``B`` gives a network whose global constant is the partial constant.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import nn

__all__ = [
    "NetworkSpec",
    "SpecModule",
    "extract_network",
    "resolve_block",
    "residual_skip",
    "to_torch",
]

_ACTIVATIONS: dict[type[nn.Module], str] = {nn.Tanh: "tanh", nn.ReLU: "relu"}
_SIGMOID_SLOPE = 0.25


def _as_f64(a: np.ndarray | torch.Tensor | Sequence[float]) -> np.ndarray:
    if isinstance(a, torch.Tensor):
        a = a.detach().cpu().to(torch.float64).numpy()
    out = np.array(a, dtype=np.float64, copy=True)
    if not np.all(np.isfinite(out)):
        raise ValueError("network parameters contain NaN or inf; a Lipschitz constant is undefined.")
    return out


@dataclass(frozen=True, eq=False)
class NetworkSpec:
    """A feed-forward network as float64 arrays (see the module docstring for the form).

    Attributes:
        weights: ``(W_0, ..., W_l)``; ``W_k`` has shape ``(n_{k+1}, n_k)``.
        biases: ``(b_0, ..., b_l)``; unused by every upper bound (Lipschitz constants do not
            depend on biases) but kept for :meth:`forward`.
        activations: names of ``φ_1..φ_l`` (``"tanh"`` or ``"relu"``), one per hidden layer.
        skip: optional linear skip ``C`` of shape ``(n_out, n_in)``; ``None`` means zero.
        output_slope: bound on the slope of a trailing monotone output activation (1 if none,
            1/4 for a sigmoid).
        input_index: which inputs of the original network these columns are (for reports).
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activations: tuple[str, ...]
    skip: np.ndarray | None = None
    output_slope: float = 1.0
    input_index: tuple[int, ...] = field(default=())

    def __post_init__(self) -> None:
        if len(self.weights) == 0:
            raise ValueError("a network needs at least one Linear layer.")
        if len(self.biases) != len(self.weights):
            raise ValueError(f"got {len(self.weights)} weight matrices but {len(self.biases)} biases.")
        if len(self.activations) != len(self.weights) - 1:
            raise ValueError(
                f"{len(self.weights)} Linear layers need {len(self.weights) - 1} activations between "
                f"them, got {len(self.activations)}."
            )
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.ndim != 2 or b.shape != (w.shape[0],):
                raise ValueError(f"layer {k}: weight {w.shape} and bias {b.shape} do not match.")
            if k > 0 and w.shape[1] != self.weights[k - 1].shape[0]:
                raise ValueError(
                    f"layer {k} expects {w.shape[1]} inputs but layer {k - 1} has {self.weights[k - 1].shape[0]} outputs."
                )
        for a in self.activations:
            if a not in ("tanh", "relu"):
                raise ValueError(f"activation {a!r} is not slope-restricted in [0, 1]; use 'tanh' or 'relu'.")
        if self.skip is not None and self.skip.shape != (self.output_dim, self.input_dim):
            raise ValueError(f"skip must have shape {(self.output_dim, self.input_dim)}, got {self.skip.shape}.")
        if not (np.isfinite(self.output_slope) and self.output_slope >= 0):
            raise ValueError(f"output_slope must be a finite non-negative number, got {self.output_slope}.")
        if not self.input_index:
            object.__setattr__(self, "input_index", tuple(range(self.input_dim)))
        elif len(self.input_index) != self.input_dim:
            raise ValueError("input_index must name one original input per column.")

    # -- shape -----------------------------------------------------------------------------------
    @property
    def input_dim(self) -> int:
        """``n_0``."""
        return int(self.weights[0].shape[1])

    @property
    def output_dim(self) -> int:
        """``n_{l+1}``."""
        return int(self.weights[-1].shape[0])

    @property
    def hidden_dims(self) -> tuple[int, ...]:
        """``(n_1, ..., n_l)``."""
        return tuple(int(w.shape[0]) for w in self.weights[:-1])

    @property
    def n_hidden_layers(self) -> int:
        """``l``."""
        return len(self.weights) - 1

    @property
    def n_neurons(self) -> int:
        """``N = n_1 + ... + n_l``."""
        return int(sum(self.hidden_dims))

    # -- transformations -------------------------------------------------------------------------
    def effective(self) -> NetworkSpec:
        """The network whose Lipschitz constants upper-bound this one's, with ``output_slope = 1``.

        The output activation's slope bound is folded into ``W_l``, ``b_l`` and ``C``.
        """
        if self.output_slope == 1.0:
            return self
        a = self.output_slope
        weights = self.weights[:-1] + (a * self.weights[-1],)
        biases = self.biases[:-1] + (a * self.biases[-1],)
        skip = None if self.skip is None else a * self.skip
        return replace(self, weights=weights, biases=biases, skip=skip, output_slope=1.0)

    def restrict_inputs(self, block: slice | range | Sequence[int] | np.ndarray) -> NetworkSpec:
        """Keep the input columns ``block`` (partial Lipschitz constant w.r.t. those inputs).

        Args:
            block: indices into the *current* inputs (see :func:`resolve_block`).

        Returns:
            A network with ``W_0[:, block]`` and ``C[:, block]``; all other layers unchanged.
        """
        idx = resolve_block(block, self.input_dim)
        w0 = self.weights[0][:, idx]
        skip = None if self.skip is None else self.skip[:, idx]
        return replace(
            self,
            weights=(w0,) + self.weights[1:],
            skip=skip,
            input_index=tuple(self.input_index[i] for i in idx),
        )

    def select_outputs(self, rows: slice | range | Sequence[int] | np.ndarray) -> NetworkSpec:
        """Keep the output coordinates ``rows`` (e.g. one scalar output for an ℓ∞ bound)."""
        idx = resolve_block(rows, self.output_dim)
        weights = self.weights[:-1] + (self.weights[-1][idx, :],)
        biases = self.biases[:-1] + (self.biases[-1][idx],)
        skip = None if self.skip is None else self.skip[idx, :]
        return replace(self, weights=weights, biases=biases, skip=skip)

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Evaluate the network on ``x`` of shape ``(batch, n_0)`` in float64."""
        x = np.asarray(x, dtype=np.float64)
        h = x
        for w, b, act in zip(self.weights[:-1], self.biases[:-1], self.activations):
            z = h @ w.T + b
            h = np.tanh(z) if act == "tanh" else np.maximum(z, 0.0)
        out = h @ self.weights[-1].T + self.biases[-1]
        if self.skip is not None:
            out = out + x @ self.skip.T
        if self.output_slope == _SIGMOID_SLOPE:
            out = 1.0 / (1.0 + np.exp(-out))
        elif self.output_slope != 1.0:
            raise ValueError("forward() knows only the sigmoid (slope 1/4) as an output activation.")
        return out

    def jacobians(self, x: np.ndarray) -> np.ndarray:
        """Jacobians of :meth:`forward` at every row of ``x``, in float64, shape ``(batch, m, n_0)``.

        Propagated through the layers by hand with one matrix product per layer for the whole batch,
        in reverse mode (rows of ``J``) when ``m ≤ n_0`` and in forward mode (columns) otherwise.
        The conventions of autograd are kept: ``ReLU'(0) = 0``, ``tanh' = 1 − tanh²``,
        ``σ' = σ(1 − σ)``.

        Args:
            x: points, shape ``(batch, n_0)``.

        Returns:
            ``J[b] = diag(σ'(·)) (W_l D_l W_{l−1} ⋯ D_1 W_0 + C)`` at ``x[b]`` (``D_k`` the activation
            slopes; ``σ'`` only for a sigmoid output).

        Raises:
            ValueError: if ``x`` is not ``(batch, n_0)``, or the output activation is unknown.
        """
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.input_dim:
            raise ValueError(f"expected points of shape (batch, {self.input_dim}), got {x.shape}.")
        if self.output_slope not in (1.0, _SIGMOID_SLOPE):
            raise ValueError("jacobians() knows only the sigmoid (slope 1/4) as an output activation.")
        bsz, n0, m = x.shape[0], self.input_dim, self.output_dim
        h, slopes = x, []
        for w, b, act in zip(self.weights[:-1], self.biases[:-1], self.activations):
            z = h @ w.T + b
            if act == "tanh":
                h = np.tanh(z)
                slopes.append(1.0 - h * h)
            else:
                h = np.maximum(z, 0.0)
                slopes.append((z > 0.0).astype(np.float64))
        w_out = self.weights[-1]
        if m <= n0:
            # Reverse mode: G = W_l D_l ⋯ W_k, kept as (batch, m, n_k); one GEMM per layer.
            g = np.broadcast_to(w_out, (bsz, m, w_out.shape[1]))
            for w, dk in zip(reversed(self.weights[:-1]), reversed(slopes)):
                gd = g * dk[:, None, :]
                g = (gd.reshape(bsz * m, -1) @ w).reshape(bsz, m, w.shape[1])
            jac = np.array(g, dtype=np.float64)
        else:
            # Forward mode on the transpose: F = (D_k W_{k−1} ⋯ W_0)ᵀ, kept as (batch, n_0, n_k).
            f = np.broadcast_to(self.weights[0].T, (bsz, n0, self.weights[0].shape[0]))
            for w, dk in zip(self.weights[1:], slopes):
                fd = f * dk[:, None, :]
                f = (fd.reshape(bsz * n0, -1) @ w.T).reshape(bsz, n0, w.shape[0])
            jac = np.array(np.swapaxes(f, 1, 2), dtype=np.float64)
        if self.skip is not None:
            jac = jac + self.skip
        if self.output_slope == _SIGMOID_SLOPE:
            out = h @ w_out.T + self.biases[-1]
            if self.skip is not None:
                out = out + x @ self.skip.T
            with np.errstate(over="ignore"):
                sig = 1.0 / (1.0 + np.exp(-out))
            jac = jac * (sig * (1.0 - sig))[:, :, None]
        return jac


def resolve_block(block: slice | range | Sequence[int] | np.ndarray, n: int) -> np.ndarray:
    """Turn an index block into a sorted-as-given integer array, with checks.

    Args:
        block: a slice, range, or sequence of distinct integer indices in ``[0, n)``.
        n: the number of coordinates.

    Returns:
        The indices as an ``int64`` array.

    Raises:
        ValueError: if the block is empty, repeats an index, or is out of range.
    """
    if isinstance(block, slice):
        idx = np.arange(n)[block]
    else:
        idx = np.asarray(list(block) if isinstance(block, range) else block, dtype=np.int64).reshape(-1)
    if idx.size == 0:
        raise ValueError(f"index block {block!r} selects nothing out of {n} coordinates.")
    if np.any(idx < 0) or np.any(idx >= n):
        raise ValueError(f"index block {block!r} is out of range for {n} coordinates (use indices 0..{n - 1}).")
    if np.unique(idx).size != idx.size:
        raise ValueError(f"index block {block!r} repeats an index.")
    return idx


def residual_skip(n_out: int, n_in: int) -> np.ndarray:
    """The skip ``C = [I_{n_out}, 0]`` of a residual model ``f(s, a) = s + MLP([s, a])``.

    Args:
        n_out: state dimension (the first ``n_out`` inputs are the state).
        n_in: total input dimension (state + action).
    """
    if n_out > n_in:
        raise ValueError(f"a residual skip needs n_out ≤ n_in, got {n_out} > {n_in}.")
    c = np.zeros((n_out, n_in))
    c[:, :n_out] = np.eye(n_out)
    return c


def _flatten(module: nn.Module) -> list[nn.Module]:
    if isinstance(module, nn.Sequential):
        out: list[nn.Module] = []
        for m in module:
            out.extend(_flatten(m))
        return out
    return [module]


def extract_network(
    module: nn.Module | NetworkSpec,
    *,
    skip: np.ndarray | torch.Tensor | None = None,
) -> NetworkSpec:
    """Extract weights, biases and activations from a Linear/Tanh/ReLU ``nn.Sequential``.

    Accepted: ``nn.Linear`` alternating with ``nn.Tanh`` / ``nn.ReLU`` (nested Sequentials are
    flattened, ``nn.Identity`` is ignored), starting and ending with ``nn.Linear``, optionally
    followed by one ``nn.Sigmoid``.

    Args:
        module: the network (or an existing :class:`NetworkSpec`, returned unchanged if ``skip`` is
            ``None``).
        skip: optional linear skip ``C`` so that the modelled function is ``module(x) + C x``; the
            module itself must not contain the skip (pass its inner Sequential).

    Returns:
        The float64 :class:`NetworkSpec`.

    Raises:
        TypeError: for any other layer type or ordering, naming the offending layer.
    """
    if isinstance(module, NetworkSpec):
        if skip is None:
            return module
        return replace(module, skip=_as_f64(skip))
    if not isinstance(module, nn.Module):
        raise TypeError(f"expected an nn.Sequential of Linear/Tanh/ReLU layers, got {type(module).__name__}.")
    layers = [m for m in _flatten(module) if not isinstance(m, nn.Identity)]
    output_slope = 1.0
    if layers and isinstance(layers[-1], nn.Sigmoid):
        output_slope = _SIGMOID_SLOPE
        layers = layers[:-1]
    weights: list[np.ndarray] = []
    biases: list[np.ndarray] = []
    acts: list[str] = []
    expect_linear = True
    for pos, layer in enumerate(layers):
        if expect_linear:
            if not isinstance(layer, nn.Linear):
                raise TypeError(
                    f"layer {pos} is {type(layer).__name__}, but a Linear layer was expected here. "
                    "Supported: Linear alternating with Tanh/ReLU, optionally ending in one Sigmoid. "
                    "Wrap custom modules (residuals, normalisation) by passing their inner Sequential "
                    "and a `skip` matrix, or fold normalisation into the first Linear layer."
                )
            weights.append(_as_f64(layer.weight))
            bias = layer.bias if layer.bias is not None else torch.zeros(layer.out_features)
            biases.append(_as_f64(bias))
        else:
            kind = _ACTIVATIONS.get(type(layer))
            if kind is None:
                raise TypeError(
                    f"layer {pos} is {type(layer).__name__}; only Tanh and ReLU (slope in [0, 1]) are "
                    "supported between Linear layers, and Sigmoid only as the last layer."
                )
            acts.append(kind)
        expect_linear = not expect_linear
    if not weights:
        raise TypeError("the network contains no Linear layer.")
    if expect_linear:
        raise TypeError("the network must end with a Linear layer (optionally followed by one Sigmoid).")
    skip_arr = None if skip is None else _as_f64(skip)
    return NetworkSpec(tuple(weights), tuple(biases), tuple(acts), skip=skip_arr, output_slope=output_slope)


class SpecModule(nn.Module):
    """float64 torch evaluation of a :class:`NetworkSpec` (including skip and output sigmoid)."""

    def __init__(self, spec: NetworkSpec) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for k, (w, b) in enumerate(zip(spec.weights, spec.biases)):
            lin = nn.Linear(w.shape[1], w.shape[0]).double()
            with torch.no_grad():
                lin.weight.copy_(torch.from_numpy(w))
                lin.bias.copy_(torch.from_numpy(b))
            layers.append(lin)
            if k < len(spec.activations):
                layers.append(nn.Tanh() if spec.activations[k] == "tanh" else nn.ReLU())
        self.body = nn.Sequential(*layers)
        self.register_buffer("skip", None if spec.skip is None else torch.from_numpy(spec.skip.copy()))
        if spec.output_slope not in (1.0, _SIGMOID_SLOPE):
            raise ValueError("only the sigmoid (slope 1/4) is supported as an output activation.")
        self.sigmoid = spec.output_slope == _SIGMOID_SLOPE
        for p in self.parameters():
            p.requires_grad_(False)

    def to_spec(self) -> NetworkSpec:
        """The :class:`NetworkSpec` of the module's *current* parameters."""
        spec = extract_network(self.body, skip=self.skip)
        return replace(spec, output_slope=_SIGMOID_SLOPE) if self.sigmoid else spec

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out = self.body(x)
        if self.skip is not None:
            out = out + x @ self.skip.T
        return torch.sigmoid(out) if self.sigmoid else out


def to_torch(spec: NetworkSpec) -> nn.Module:
    """A float64 ``nn.Module`` computing exactly the function described by ``spec``."""
    return SpecModule(spec).eval()
