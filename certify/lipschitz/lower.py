"""Empirical lower bounds on Lipschitz constants.

For a function ``f`` differentiable at ``x``, ``‖J_f(x)‖ ≤ L`` in the matching operator norm
(``‖J v‖ = lim ‖f(x + hv) − f(x)‖/h ≤ L‖v‖``). So the largest Jacobian norm found anywhere is a
true lower bound of the (global) Lipschitz constant, whatever search produced the point. For
ReLU networks autograd returns the Jacobian of one adjacent linear piece at a kink, which is a limit
of Jacobians at nearby points and so also a valid lower bound.

Two searches (docs/theory.md): the maximum over given data points, and gradient ascent on
``‖J_f(x)‖`` from many random starts (batched). ReLU networks have piecewise-constant Jacobians
(zero gradient), so the ascent follows a smooth surrogate (ReLU → Softplus) when one is available,
while every reported value is evaluated on the real function.

Over data, every network is differentiated once per point, in batched calls, and the norms of all
input blocks are taken from column slices of the same Jacobians (:func:`data_lower_bounds`); plain
MLPs (a :class:`NetworkSpec`, a :func:`to_torch` module or a Linear/Tanh/ReLU ``nn.Sequential``) are
differentiated in closed form in float64 (:meth:`NetworkSpec.jacobians`, one matrix product per
layer for the whole batch), anything else by ``vmap(jacrev)``.

Norms: ``"l2"`` is the spectral norm of ``J`` (for scalar outputs ``‖∇f‖₂``); ``"linf"`` the
max absolute row sum (for scalar outputs ``‖∇f‖₁``). A ``block`` keeps only those Jacobian
columns (a partial constant w.r.t. those inputs).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from certify.lipschitz._blas import blas_threads
from certify.lipschitz.network import NetworkSpec, SpecModule, extract_network, resolve_block, to_torch
from certify.lipschitz.norms import operator_norm
from certify.lipschitz.result import LipschitzResult, check_norm

__all__ = [
    "as_function",
    "smooth_surrogate",
    "jacobians",
    "jacobian_norms",
    "data_lower_bound",
    "data_lower_bounds",
    "spec_of",
    "ascent_lower_bound",
    "ascent_lower_bounds",
]

TorchFn = Callable[[torch.Tensor], torch.Tensor]


def as_function(net: nn.Module | NetworkSpec | TorchFn) -> TorchFn:
    """A float64, gradient-free-parameter version of ``net`` for Jacobian evaluation.

    ``nn.Module`` s are deep-copied to float64 in eval mode; a :class:`NetworkSpec` is turned into
    a module; other callables are returned unchanged (they must accept float64 batches).
    """
    if isinstance(net, NetworkSpec):
        return to_torch(net)
    if isinstance(net, nn.Module):
        m = copy.deepcopy(net).double().eval()
        for p in m.parameters():
            p.requires_grad_(False)
        return m
    if callable(net):
        return net
    raise TypeError(f"expected an nn.Module, NetworkSpec or callable, got {type(net).__name__}.")


def smooth_surrogate(module: nn.Module, beta: float = 20.0) -> nn.Module | None:
    """A copy of ``module`` with every ``nn.ReLU`` replaced by ``nn.Softplus(beta)``.

    Returns:
        The surrogate, or ``None`` if the module has no ReLU (its own gradients are then usable).
    """
    if not any(isinstance(m, nn.ReLU) for m in module.modules()):
        return None
    sur = copy.deepcopy(module)

    def _swap(parent: nn.Module) -> None:
        for name, child in parent.named_children():
            if isinstance(child, nn.ReLU):
                setattr(parent, name, nn.Softplus(beta=beta))
            else:
                _swap(child)

    _swap(sur)
    return sur


def _single(fn: TorchFn) -> TorchFn:
    def g(z: torch.Tensor) -> torch.Tensor:
        return fn(z.unsqueeze(0)).reshape(-1)

    return g


def jacobians(fn: TorchFn, x: torch.Tensor, *, block: np.ndarray | None = None) -> torch.Tensor:
    """Per-sample Jacobians ``J_f(x_b)`` of a batched function, shape ``(B, m, n_block)``.

    Args:
        fn: maps ``(B, n)`` to ``(B, m)`` (or ``(B,)`` for scalar outputs).
        x: points ``(B, n)``; differentiable through (for ascent) if it requires grad.
        block: optional input columns to keep.
    """
    jac = torch.func.vmap(torch.func.jacrev(_single(fn)))(x)
    if block is not None:
        jac = jac[:, :, torch.as_tensor(block, dtype=torch.long)]
    return jac


def jacobian_norms(fn: TorchFn, x: torch.Tensor, *, norm: str = "l2", block: np.ndarray | None = None) -> torch.Tensor:
    """Operator norms ``‖J_f(x_b)‖`` (see the module docstring), shape ``(B,)``."""
    check_norm(norm)
    return operator_norm(jacobians(fn, x, block=block), norm)  # type: ignore[return-value]


def _to_points(data: np.ndarray | torch.Tensor | Sequence[Sequence[float]]) -> torch.Tensor:
    x = torch.as_tensor(np.asarray(data, dtype=np.float64) if not isinstance(data, torch.Tensor) else data)
    x = x.detach().to(torch.float64)
    if x.ndim != 2 or x.shape[0] == 0:
        raise ValueError(f"data must be a non-empty (batch, dim) array, got shape {tuple(x.shape)}.")
    if not torch.all(torch.isfinite(x)):
        raise ValueError("data contains NaN or inf.")
    return x


def _block(block: slice | Sequence[int] | np.ndarray | None, n: int) -> np.ndarray | None:
    return None if block is None else resolve_block(block, n)


_PLAIN = (nn.Sequential, nn.Linear, nn.Tanh, nn.ReLU, nn.Sigmoid, nn.Identity)


def _is_plain(module: nn.Module) -> bool:
    """Only stock layers (exact types, so no overridden ``forward``) and no hooks anywhere."""
    return all(
        type(m) in _PLAIN and not (m._forward_hooks or m._forward_pre_hooks) for m in module.modules()
    )


def spec_of(net: nn.Module | NetworkSpec | TorchFn) -> NetworkSpec | None:
    """The :class:`NetworkSpec` computing exactly ``net``, if it has one.

    Returns:
        ``net`` itself for a spec; the current parameters of a :func:`to_torch` module; the
        extraction of an ``nn.Sequential`` made only of stock Linear/Tanh/ReLU(/Sigmoid) layers;
        ``None`` for anything else (subclasses that may override ``forward``, e.g. a residual
        wrapper, modules with hooks, composed callables), which are then differentiated by autograd.
    """
    if isinstance(net, NetworkSpec):
        return net
    if type(net) is SpecModule:
        return net.to_spec() if _is_plain(net.body) else None
    if isinstance(net, nn.Module) and _is_plain(net):
        try:
            return extract_network(net)
        except TypeError:
            return None
    return None


class _ClosedFormJacobian:
    """Batched, differentiable Jacobians of a plain MLP in closed form (torch, float64).

    ``J(x) = σ'(·) (W_l D_l(x) W_{l−1} ⋯ D_1(x) W_0 + C)`` formed with one batched matrix product per layer
    (the conventions of :meth:`NetworkSpec.jacobians`), from the output side when there are fewer outputs
    than block inputs and from the input side otherwise, differentiable in ``x``: the ascent's objective
    without ``vmap(jacrev)``'s one backward pass per output.  With ``beta`` every ReLU's slope is that of
    ``Softplus(beta)`` (the smooth surrogate the ascent follows).
    """

    def __init__(self, spec: NetworkSpec) -> None:
        self.spec = spec
        self.w = [torch.from_numpy(np.ascontiguousarray(w)) for w in spec.weights]
        self.b = [torch.from_numpy(np.ascontiguousarray(b)) for b in spec.biases]
        self.skip = None if spec.skip is None else torch.from_numpy(np.ascontiguousarray(spec.skip))

    def __call__(self, x: torch.Tensor, block: np.ndarray | None = None, beta: float | None = None) -> torch.Tensor:
        h, slopes = x, []
        for w, b, act in zip(self.w[:-1], self.b[:-1], self.spec.activations):
            z = h @ w.T + b
            if act == "tanh":
                h = torch.tanh(z)
                slopes.append(1.0 - h * h)
            elif beta is None:
                h = torch.relu(z)
                slopes.append((z > 0).to(z.dtype))
            else:
                h = torch.nn.functional.softplus(z, beta=beta)
                slopes.append(torch.sigmoid(beta * z))
        w0 = self.w[0] if block is None else self.w[0][:, torch.as_tensor(block, dtype=torch.long)]
        ws = [w0, *self.w[1:]]
        if ws[-1].shape[0] <= w0.shape[1]:  # reverse mode: rows of J
            jac = ws[-1].expand(x.shape[0], *ws[-1].shape)
            for k in range(len(slopes) - 1, -1, -1):
                jac = (jac * slopes[k][:, None, :]) @ ws[k]
        else:  # forward mode: columns of J
            jac = w0.expand(x.shape[0], *w0.shape)
            for k, slope in enumerate(slopes):
                jac = ws[k + 1] @ (slope[:, :, None] * jac)
        if self.skip is not None:
            jac = jac + (self.skip if block is None else self.skip[:, torch.as_tensor(block, dtype=torch.long)])
        if self.spec.output_slope != 1.0:  # the sigmoid output (the only one a NetworkSpec evaluates)
            out = h @ self.w[-1].T + self.b[-1] + (0.0 if self.skip is None else x @ self.skip.T)
            sig = torch.sigmoid(out)
            jac = jac * (sig * (1.0 - sig))[:, :, None]
        return jac


class _Adam:
    """Adam (Kingma & Ba 2015) on one tensor, the same arithmetic as ``torch.optim.Adam``'s defaults on CPU.

    Written out because constructing ``torch.optim.Adam`` imports ``torch._dynamo`` (and sympy) on first
    use, ~2 s of a ``certify lipschitz`` run; the update below is the single-tensor one of
    ``torch.optim.adam`` (β = (0.9, 0.999), ε = 1e-8, no weight decay), so the iterates are the same.
    """

    def __init__(self, param: torch.Tensor, lr: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        self.param, self.lr, self.betas, self.eps = param, float(lr), betas, float(eps)
        self.m = torch.zeros_like(param, memory_format=torch.preserve_format)
        self.v = torch.zeros_like(param, memory_format=torch.preserve_format)
        self.t = 0

    @torch.no_grad()
    def step(self) -> None:
        """One update from ``param.grad`` (nothing if there is no gradient)."""
        g = self.param.grad
        if g is None:
            return
        b1, b2 = self.betas
        self.t += 1
        self.m.lerp_(g, 1 - b1)
        self.v.mul_(b2).addcmul_(g, g, value=1 - b2)
        step_size = self.lr / (1 - b1 ** float(self.t))
        denom = (self.v.sqrt() / (1 - b2 ** float(self.t)) ** 0.5).add_(self.eps)
        self.param.addcdiv_(self.m, denom, value=-step_size)


def _block_jacobian_norms(
    net: nn.Module | NetworkSpec | TorchFn,
    x: torch.Tensor,
    blocks: Sequence[np.ndarray | None],
    norm: str,
    batch_size: int,
) -> tuple[list[torch.Tensor], int]:
    """``‖J_f(x_b)[:, block]‖`` for every point and block, from one Jacobian per point.

    The Jacobians of a chunk of ``batch_size`` points are computed in one batched call -- in closed
    form (:meth:`NetworkSpec.jacobians`, float64) when ``net`` is a plain MLP, else by
    ``vmap(jacrev)`` -- and every block's norms are taken from column slices of the same array.

    Returns:
        Per block, the norms ``(B,)``; and the output dimension ``m``.
    """
    spec = spec_of(net)
    fn = None if spec is not None else as_function(net)
    cols = [None if b is None else torch.as_tensor(b, dtype=torch.long) for b in blocks]
    parts: list[list[torch.Tensor]] = [[] for _ in blocks]
    m_out = 0
    with torch.no_grad(), blas_threads(1):
        for i in range(0, x.shape[0], batch_size):
            xb = x[i : i + batch_size]
            if spec is not None:
                jac = torch.from_numpy(spec.jacobians(xb.numpy()))
            else:
                jac = jacobians(fn, xb)  # type: ignore[arg-type]
            m_out = int(jac.shape[1])
            for k, c in enumerate(cols):
                parts[k].append(operator_norm(jac if c is None else jac[:, :, c], norm))  # type: ignore[arg-type]
    return [torch.cat(p) for p in parts], m_out


def data_lower_bounds(
    net: nn.Module | NetworkSpec | TorchFn,
    data: np.ndarray | torch.Tensor,
    blocks: Mapping[str, slice | Sequence[int] | np.ndarray | None],
    *,
    norm: str = "l2",
    batch_size: int = 512,
) -> dict[str, LipschitzResult]:
    """:func:`data_lower_bound` for several input blocks from the same Jacobians.

    Args:
        net: the function (``nn.Module``, :class:`NetworkSpec` or batched float64 callable).
        data: points ``(B, n)`` at which to evaluate the Jacobian.
        blocks: block name → input columns (``None`` = all inputs).
        norm: ``"l2"`` or ``"linf"``.
        batch_size: Jacobians evaluated per batched call.

    Returns:
        Block name → lower bound (status ``"computed"``). ``solve_time`` is the block's share of the
        total (the Jacobians are shared); ``details["argmax"]`` is the maximising point.

    Raises:
        ValueError: for a bad norm, bad data, bad blocks or a non-positive ``batch_size``.
    """
    check_norm(norm)
    if batch_size < 1:
        raise ValueError(f"batch_size must be ≥ 1, got {batch_size}.")
    if not blocks:
        raise ValueError("give at least one block (None = all inputs).")
    t0 = time.perf_counter()
    x = _to_points(data)
    names = list(blocks)
    idx = [_block(blocks[k], x.shape[1]) for k in names]
    vals, m_out = _block_jacobian_norms(net, x, idx, norm, batch_size)
    share = (time.perf_counter() - t0) / len(names)
    out: dict[str, LipschitzResult] = {}
    for name, ix, v in zip(names, idx, vals):
        j = int(torch.argmax(v))
        out[name] = LipschitzResult(
            value=max(float(v[j]), 0.0),
            norm=norm,  # type: ignore[arg-type]
            method="data",
            status="computed",
            kind="lower",
            solve_time=share,
            block=name,
            input_dim=int(x.shape[1]) if ix is None else int(ix.size),
            output_dim=m_out,
            details={"argmax": x[j].clone().numpy(), "n_points": int(x.shape[0])},
        )
    return out


def data_lower_bound(
    net: nn.Module | NetworkSpec | TorchFn,
    data: np.ndarray | torch.Tensor,
    *,
    norm: str = "l2",
    block: slice | Sequence[int] | np.ndarray | None = None,
    block_name: str = "full",
    batch_size: int = 512,
) -> LipschitzResult:
    """Largest Jacobian norm over the given points (a true lower bound of the Lipschitz constant).

    Args:
        net: the function (``nn.Module``, :class:`NetworkSpec` or batched float64 callable).
        data: points ``(B, n)`` at which to evaluate the Jacobian.
        norm: ``"l2"`` or ``"linf"``.
        block: input columns for a partial constant (``None`` = all).
        block_name: label for the report.
        batch_size: Jacobians evaluated per batched call.

    Returns:
        A lower bound, status ``"computed"``; ``details["argmax"]`` is the maximising point. For
        several blocks of one network use :func:`data_lower_bounds` (one Jacobian per point).
    """
    return data_lower_bounds(net, data, {block_name: block}, norm=norm, batch_size=batch_size)[block_name]


def ascent_lower_bound(
    net: nn.Module | NetworkSpec | TorchFn,
    *,
    dim: int | None = None,
    data: np.ndarray | torch.Tensor | None = None,
    norm: str = "l2",
    block: slice | Sequence[int] | np.ndarray | None = None,
    block_name: str = "full",
    starts: int = 64,
    steps: int = 100,
    lr: float = 0.05,
    scale: float | None = None,
    box: tuple[np.ndarray | float, np.ndarray | float] | None = None,
    surrogate: nn.Module | TorchFn | None = None,
    seed: int = 0,
    time_limit: float | None = None,
) -> LipschitzResult:
    """Gradient ascent on ``‖J_f(x)‖`` from the best data points and random restarts (batched Adam).

    With ``data``, the Jacobian norm is first evaluated at every data point exactly as
    :func:`data_lower_bound` does, so the result is never below the data bound; half of the starts
    (rounded up) are the best data points themselves, the others random restarts (random data points
    plus noise of 0.1 of each coordinate's spread, and draws from the data's per-coordinate
    Gaussian). Without ``data`` the starts are ``N(0, scale²)``. Steps are taken in coordinates
    normalised by each input's spread, so inputs on very different scales move alike. For the ℓ∞
    norm of a vector output each start ascends one row's ``‖∇f_i‖₁`` (the row largest at its start,
    or rows in turn for random starts), since the ℓ∞ constant is the largest row constant; for ℓ2
    it ascends ``uᵀJv`` at the top singular pair (found by power steps; the gradient of ``‖J‖₂``).

    The search is unconstrained (the Lipschitz constant is a supremum over all inputs) unless
    ``box = (lo, hi)`` is given, in which case iterates are clipped to it. Every iterate's Jacobian
    norm is evaluated on the real function and the maximum is returned, so the value is a true lower
    bound however the search behaves. A function whose Jacobian does not depend on the input (an
    affine map) is evaluated once: there is nothing to ascend.  Plain MLPs are differentiated in
    closed form (:class:`_ClosedFormJacobian`), anything else by ``vmap(jacrev)``.

    Args:
        net: the function (``nn.Module``, :class:`NetworkSpec` or batched float64 callable).
        dim: input dimension (needed when ``data`` is ``None``).
        data: optional points to start from (and to set the step scale).
        norm: ``"l2"`` or ``"linf"``.
        block: input columns for a partial constant; the ascent still moves all inputs.
        block_name: label for the report.
        starts: number of parallel starts.
        steps: ascent steps per start.
        lr: Adam step size relative to each input's scale.
        scale: input scale (default: each coordinate's data spread, or 1).
        box: optional ``(lo, hi)`` bounds for the search.
        surrogate: smooth stand-in whose Jacobian norm is ascended (default: Softplus copy for ReLU
            modules, else the function itself).
        seed: RNG seed.
        time_limit: optional wall-clock budget in seconds.

    Returns:
        A lower bound, status ``"computed"``; ``details["argmax"]`` is the best point. For several
        blocks of one network use :func:`ascent_lower_bounds` (one ascent, shared Jacobians).

    Raises:
        ValueError: for a bad norm, ``starts < 1``, ``steps < 0``, bad data, or neither ``dim`` nor
            ``data`` when the input dimension cannot be read off ``net``.
    """
    return ascent_lower_bounds(net, {block_name: block}, dim=dim, data=data, norm=norm, starts=starts, steps=steps,
                               lr=lr, scale=scale, box=box, surrogate=surrogate, seed=seed,
                               time_limit=time_limit)[block_name]


@dataclass
class _AscentFunctions:
    """What the ascent differentiates: the real function (closed form for plain MLPs) and the surrogate it follows."""

    fn: TorchFn
    closed: _ClosedFormJacobian | None
    relu: bool
    surrogate: TorchFn | None

    def real(self, x: torch.Tensor, cols: np.ndarray | None) -> torch.Tensor:
        """The real function's Jacobians at the iterates ``x`` (input columns ``cols``, ``None`` = all)."""
        if self.closed is not None:  # plain MLP: closed form (a ReLU net ascends its Softplus slopes)
            return self.closed(x if not self.relu else x.detach(), cols)
        return jacobians(self.fn, x if self.surrogate is None else x.detach(), block=cols)

    def ascended(self, x: torch.Tensor, cols: np.ndarray | None, real: torch.Tensor) -> torch.Tensor:
        """The Jacobians whose norms are ascended: the smooth surrogate's at ``x``, or ``real`` itself."""
        if self.closed is not None:
            return self.closed(x, cols, beta=20.0) if self.relu else real
        return real if self.surrogate is None else jacobians(self.surrogate, x, block=cols)


def _ascent_functions(net: nn.Module | NetworkSpec | TorchFn,
                      surrogate: nn.Module | TorchFn | None) -> _AscentFunctions:
    """The functions of an ascent on ``net``: a plain MLP's closed form, else ``surrogate`` or a Softplus copy."""
    fn = as_function(net)
    plain = spec_of(net) if surrogate is None else None
    closed = _ClosedFormJacobian(plain) if plain is not None else None
    relu = plain is not None and "relu" in plain.activations
    if closed is not None:
        surrogate = None
    elif surrogate is None and isinstance(net, nn.Module):
        sur_mod = smooth_surrogate(net)
        surrogate = None if sur_mod is None else as_function(sur_mod)
    elif isinstance(surrogate, nn.Module):
        surrogate = as_function(surrogate)
    return _AscentFunctions(fn, closed, relu, surrogate)


def _shares(starts: int, nb: int) -> list[int]:
    """The starts of each of ``nb`` blocks: ``starts`` shared out as evenly as possible, at least one each."""
    share = [starts // nb + (1 if k < starts % nb else 0) for k in range(nb)]
    return [max(1, c) for c in share]


def _input_dim(net: nn.Module | NetworkSpec | TorchFn, dim: int | None) -> int:
    """``dim``, else the input dimension read off a :class:`NetworkSpec` or a Sequential that starts with a Linear."""
    if dim is None:
        if isinstance(net, NetworkSpec):
            dim = net.input_dim
        elif isinstance(net, nn.Sequential) and isinstance(net[0], nn.Linear):
            dim = net[0].in_features
        else:
            raise ValueError("pass `dim` (the input dimension) or `data` for the ascent starts.")
    return int(dim)


@dataclass
class _Search:
    """The ascent's starts ``x0`` in coordinates ``x = center + sc ⊙ z``, its box, and each block's best so far.

    Attributes:
        n_top: per block, how many of its starts are its best data points (the first ones).
        best, arg: per block, the largest Jacobian norm found and its point (``-1`` and ``None`` before any).
        lo, hi: the box the iterates are clipped to (``None``: unconstrained).
    """

    x0: torch.Tensor
    center: torch.Tensor
    sc: torch.Tensor
    n_top: list[int]
    best: list[float]
    arg: list[torch.Tensor | None]
    lo: torch.Tensor | None = None
    hi: torch.Tensor | None = None


def _data_starts(
    net: nn.Module | NetworkSpec | TorchFn,
    pts: torch.Tensor,
    idx: Sequence[np.ndarray | None],
    share: Sequence[int],
    norm: str,
    scale: float | None,
    gen: torch.Generator,
) -> _Search:
    """Starts from data, per block: its best points, random points plus noise, and draws from the data's Gaussian.

    The blocks' data bounds are evaluated as :func:`data_lower_bounds` does and are the initial bests, so the
    ascent never ends below them; the scale is each coordinate's spread (or ``scale``).
    """
    n = pts.shape[1]
    nb = len(idx)
    best, arg, n_top = [-1.0] * nb, [None] * nb, [0] * nb
    data_norms, _ = _block_jacobian_norms(net, pts, idx, norm, 512)
    center = pts.mean(0)
    spread = pts.std(0) if pts.shape[0] > 1 else torch.zeros(n, dtype=torch.float64)
    fallback = float(spread.max()) if float(spread.max()) > 0 else 1.0
    sc = (torch.where(spread > 0, spread, torch.full_like(spread, fallback)) if scale is None
          else torch.full((n,), float(scale), dtype=torch.float64))
    groups = []
    for k, vals in enumerate(data_norms):
        order = torch.argsort(vals, descending=True)
        best[k], arg[k] = float(vals[order[0]]), pts[order[0]].clone()
        n_top[k] = min((share[k] + 1) // 2, pts.shape[0])
        n_near = (share[k] - n_top[k] + 1) // 2
        n_far = share[k] - n_top[k] - n_near
        pick = torch.randint(0, pts.shape[0], (n_near,), generator=gen)
        groups.append(torch.cat([
            pts[order[: n_top[k]]],
            pts[pick] + 0.1 * sc * torch.randn(n_near, n, generator=gen, dtype=torch.float64),
            center + sc * torch.randn(n_far, n, generator=gen, dtype=torch.float64),
        ]))
    return _Search(torch.cat(groups), center, sc, n_top, best, arg)


def _random_starts(n: int, share: Sequence[int], scale: float | None, gen: torch.Generator) -> _Search:
    """Starts without data: ``N(0, scale²)`` draws (``scale`` 1 by default), ``sum(share)`` of them."""
    nb = len(share)
    sc = torch.full((n,), 1.0 if scale is None else float(scale), dtype=torch.float64)
    center = torch.zeros(n, dtype=torch.float64)
    x0 = center + sc * torch.randn(sum(share), n, generator=gen, dtype=torch.float64)
    return _Search(x0, center, sc, [0] * nb, [-1.0] * nb, [None] * nb)


def _clip_to_box(search: _Search, box: tuple[np.ndarray | float, np.ndarray | float] | None, n: int) -> None:
    """Set the search's box ``(lo, hi)`` (each broadcast to ``n`` inputs) and clip the starts to it."""
    if box is None:
        return
    search.lo = torch.as_tensor(np.broadcast_to(np.asarray(box[0], dtype=np.float64), (n,)).copy())
    search.hi = torch.as_tensor(np.broadcast_to(np.asarray(box[1], dtype=np.float64), (n,)).copy())
    search.x0 = torch.clamp(search.x0, search.lo, search.hi)


def _cols(jac: torch.Tensor, cols: torch.Tensor | None) -> torch.Tensor:
    """The columns ``cols`` of the Jacobians ``jac`` (all for ``None``)."""
    return jac if cols is None else jac[:, :, cols]


def _record_best(real: torch.Tensor, x: torch.Tensor, slices: Sequence[torch.Tensor | None], norm: str,
                 search: _Search) -> None:
    """Raise each block's best norm and point in ``search`` to the best of the iterates ``x`` (Jacobians ``real``)."""
    with torch.no_grad():
        for k, sl in enumerate(slices):
            vals = operator_norm(_cols(real.detach(), sl), norm)
            j = int(torch.argmax(vals))
            if float(vals[j]) > search.best[k]:
                search.best[k], search.arg[k] = float(vals[j]), x[j].detach().clone()


def _power_steps(jd: torch.Tensor, v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Four power steps from ``v`` on each matrix of ``jd``: the approximate top singular pairs ``(u, v)``."""
    for _ in range(4):
        u = torch.nn.functional.normalize(torch.bmm(jd, v[:, :, None])[:, :, 0], dim=1)
        v = torch.nn.functional.normalize(torch.bmm(jd.transpose(1, 2), u[:, :, None])[:, :, 0], dim=1)
    return u, v


def _objective(
    jac: torch.Tensor,
    first: np.ndarray,
    slices: Sequence[torch.Tensor | None],
    norm: str,
    m_out: int,
    n_top: Sequence[int],
    rows: list[torch.Tensor | None],
    v_top: list[torch.Tensor | None],
) -> torch.Tensor:
    """The sum over all starts of the norm each ascends: its block's (``first[k]:first[k+1]`` are block ``k``'s).

    For ℓ2 the norm's gradient is that of ``uᵀJv`` at the top singular pair (``v_top`` keeps each start's ``v``
    between steps); for the ℓ∞ norm of a vector output each start ascends the row chosen at the first step
    (``rows``; ``m_out`` is the output dimension).
    """
    objective = torch.zeros((), dtype=torch.float64)
    for k, sl in enumerate(slices):
        jk = _cols(jac[first[k]: first[k + 1]], sl)
        if norm == "l2" and min(jk.shape[1], jk.shape[2]) > 1:
            # ‖J‖₂ = max uᵀJv: its gradient is that of uᵀJv at the top singular pair (Danskin),
            # found by a few power steps warm-started from the last (no SVD to differentiate)
            with torch.no_grad():
                jd = jk.detach()
                v = v_top[k] if v_top[k] is not None else torch.ones(jd.shape[0], jd.shape[2], dtype=jd.dtype)
                u, v = _power_steps(jd, v)
                v_top[k] = v
            objective = objective + torch.einsum("bi,bij,bj->", u, jk, v)
        elif norm == "linf" and m_out > 1:
            if rows[k] is None:  # each start ascends one row: the largest at its start, else in turn
                r = jk.detach().abs().sum(-1).argmax(-1)
                r[n_top[k]:] = torch.arange(len(r) - n_top[k]) % m_out
                rows[k] = r
            objective = objective + jk.abs().sum(-1).gather(1, rows[k][:, None]).sum()
        else:
            objective = objective + operator_norm(jk, norm).sum()  # type: ignore[union-attr]
    return objective


def _ascend(
    funcs: _AscentFunctions,
    search: _Search,
    idx: Sequence[np.ndarray | None],
    share: Sequence[int],
    norm: str,
    steps: int,
    lr: float,
    t0: float,
    time_limit: float | None,
) -> tuple[int, int]:
    """Adam on the starts' Jacobian norms, recording every block's norm at every iterate in ``search``.

    Returns:
        The output dimension and the number of steps taken.
    """
    nb = len(idx)
    first = np.cumsum([0, *share])
    # one Jacobian per iterate for all blocks: of the one block, or of all inputs (then sliced)
    jac_cols = idx[0] if nb == 1 else None
    slices = [None] * nb if nb == 1 else [None if c is None else torch.as_tensor(c, dtype=torch.long) for c in idx]
    center, sc = search.center, search.sc
    # optimise z with x = center + sc ⊙ z: one step size for inputs of any scale
    z = ((search.x0 - center) / sc).clone().requires_grad_(True)
    opt = _Adam(z, lr=lr)
    rows: list[torch.Tensor | None] = [None] * nb
    v_top: list[torch.Tensor | None] = [None] * nb
    m_out, done = 0, 0
    with blas_threads(1):
        for _ in range(steps + 1):
            x = center + sc * z
            real = funcs.real(x, jac_cols)
            m_out = int(real.shape[1])
            _record_best(real, x, slices, norm, search)
            if done == steps or (time_limit is not None and time.perf_counter() - t0 > time_limit):
                break
            jac = funcs.ascended(x, jac_cols, real)
            if not jac.requires_grad:  # the Jacobian is constant (an affine map): nothing to ascend
                break
            objective = _objective(jac, first, slices, norm, m_out, search.n_top, rows, v_top)
            z.grad = None
            (-objective).backward()
            opt.step()
            if search.lo is not None:
                with torch.no_grad():
                    z.copy_((torch.clamp(center + sc * z, search.lo, search.hi) - center) / sc)
            done += 1
    return m_out, done


def _ascent_results(
    names: Sequence[str],
    idx: Sequence[np.ndarray | None],
    search: _Search,
    share: Sequence[int],
    norm: str,
    dims: tuple[int, int],
    done: int,
    elapsed: float,
) -> dict[str, LipschitzResult]:
    """Each block's lower bound: its best norm found (``dims``: input and output dimension of the function)."""
    n, m_out = dims
    return {
        name: LipschitzResult(
            value=max(search.best[k], 0.0),
            norm=norm,  # type: ignore[arg-type]
            method="ascent",
            status="computed",
            kind="lower",
            solve_time=elapsed,
            block=name,
            input_dim=n if idx[k] is None else int(idx[k].size),
            output_dim=m_out,
            details={"argmax": None if search.arg[k] is None else search.arg[k].numpy(),
                     "starts": share[k], "steps": done, "shared_starts": int(sum(share))},
        )
        for k, name in enumerate(names)
    }


def ascent_lower_bounds(
    net: nn.Module | NetworkSpec | TorchFn,
    blocks: Mapping[str, slice | Sequence[int] | np.ndarray | None],
    *,
    dim: int | None = None,
    data: np.ndarray | torch.Tensor | None = None,
    norm: str = "l2",
    starts: int = 64,
    steps: int = 100,
    lr: float = 0.05,
    scale: float | None = None,
    box: tuple[np.ndarray | float, np.ndarray | float] | None = None,
    surrogate: nn.Module | TorchFn | None = None,
    seed: int = 0,
    time_limit: float | None = None,
) -> dict[str, LipschitzResult]:
    """:func:`ascent_lower_bound` for several input blocks in one ascent.

    The ``starts`` are shared out among the blocks (each block's own best data points and restarts, each
    start ascending its block's norm), and at every iterate the norm of *every* block is recorded from
    column slices of the same Jacobians, so a block gains from the others' starts (a residual model's
    full-input and state blocks nearly coincide) at the cost of one ascent.  Arguments as in
    :func:`ascent_lower_bound` (``blocks``: name → input columns, ``None`` = all inputs).

    Returns:
        Block name → lower bound (never below that block's data bound when ``data`` is given).
    """
    check_norm(norm)
    if starts < 1 or steps < 0:
        raise ValueError(f"need starts >= 1 and steps >= 0, got starts={starts}, steps={steps}.")
    if not blocks:
        raise ValueError("give at least one block (None = all inputs).")
    t0 = time.perf_counter()
    funcs = _ascent_functions(net, surrogate)
    gen = torch.Generator().manual_seed(seed)
    names = list(blocks)
    share = _shares(starts, len(names))
    pts = None if data is None else _to_points(data)
    n = _input_dim(net, dim) if pts is None else pts.shape[1]
    idx = [_block(blocks[k], n) for k in names]
    if pts is not None:
        search = _data_starts(net, pts, idx, share, norm, scale, gen)
    else:
        search = _random_starts(n, share, scale, gen)
    _clip_to_box(search, box, n)
    m_out, done = _ascend(funcs, search, idx, share, norm, steps, lr, t0, time_limit)
    elapsed = (time.perf_counter() - t0) / len(names)
    return _ascent_results(names, idx, search, share, norm, (n, m_out), done, elapsed)
