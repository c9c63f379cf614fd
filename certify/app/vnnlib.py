"""The certificate problem of one initial state in the verification community's formats: ONNX + VNN-LIB.

For an initial state s_0, a budget ε and a horizon T, this toolkit certifies an upper bound B of the rise
R(δ) = Σ_t ψ(x_t) − Σ_t ψ(x_t^nom) of the learned closed loop (:mod:`certify.closed_loop`,
:mod:`certify.certificate`).  :func:`export_vnnlib` writes the same question for a complete verifier
(α,β-CROWN, NNV, PyRAT, Marabou, … as in VNN-COMP), into one folder:

* ``loop.onnx``: the unrolled loop :class:`UnrolledLoop` as one network ``X [1, T·n] ↦ Y [1, 1]``, with input
  ``X[t·n + i] = δ_t[i]`` and output ``Y = Σ_{t<T} ψ(x_t)`` along ``s_{t+1} = f̂(s_t, clamp(π_E(s_t + δ_t)))``
  from the fixed s_0 (the toolkit certifies real initial states, not sets, so s_0 is a constant of the network);
* ``property.vnnlib``: VNN-LIB 1.0 (what VNN-COMP's tools read): ``X_i ∈ [−ε, ε]`` for every input and the
  *unsafe* region ``Y_0 ≥ nominal + B``, so "unsat" (no δ reaches it) confirms the certificate and "sat" with a
  counterexample refutes it;
* ``policy.onnx``: the victim π_E alone (observation → clipped action), which ``certify import-policy`` reads
  back to the same actions;
* ``problem.json`` (every number, the models' SHA-256, the checks), ``instances.csv`` (VNN-COMP's benchmark
  table) and ``README.md`` (what the files mean and the verifier command lines they were written for).

B defaults to this toolkit's certificate at ε (``min(propagation, trivial cap)``); a smaller B asks a verifier
to tighten it.  Before anything is written, onnxruntime's forward pass of ``loop.onnx`` is compared with
:meth:`ClosedLoop.rollout` on random admissible perturbation sequences (corners of the box among them), and
``policy.onnx`` is re-imported; a gap over :data:`TOLERANCE` is an error.  The files are written to a temporary
folder next to the destination and moved into place at the end, so a failure leaves nothing half-written.
``docs/vnnlib.md`` is the user's guide.
"""

from __future__ import annotations

import copy
import csv
import io
import json
import math
import os
import shutil
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from certify.app import store
from certify.bridge import initial_states
from certify.certificate import CertificateConfig, certify_loop
from certify.closed_loop import ClosedLoop
from certify.app.onnx_policy import (
    onnx_module,
    onnxruntime_module,
    policy_from_onnx_bytes,
    policy_to_onnx,
    run_onnx,
    torch_to_onnx,
)
from certify.threat import check_eps
from icrl.rl.transition import constraint_input

__all__ = ["VnnlibExportError", "CLAMPS", "DTYPES", "TOLERANCE", "EXPORT_FILES", "UnrolledLoop", "loop_to_onnx",
           "admissible_sequences", "onnx_gaps", "vnnlib_property", "format_number", "export_vnnlib"]

#: How a clamp (the action box, the normalised observation's clip) is written: ``"relu"``,
#: ``x + relu(lo − x) − relu(x − hi)`` (only Relu, Add and Sub: every piecewise-linear verifier reads it; it
#: equals the clamp exactly where x is inside the box), or ``"minmax"``, ``Min``/``Max``/``Clip`` as
#: :class:`ClosedLoop` computes it.
CLAMPS = ("relu", "minmax")
#: The network's float type: float32 (what VNN-COMP's tools expect) or float64 (the toolkit's own precision).
DTYPES = {"float32": torch.float32, "float64": torch.float64}
#: Largest |onnxruntime − rollout| of Σψ allowed, per dtype, times ``max(1, |nominal|)``: float64 agrees to
#: ~1e-14, float32 to ~1e-6 (Ant-Velocity, T = 20; ``bench/vnnlib_export.py``).
TOLERANCE = {"float64": 1e-9, "float32": 1e-4}
#: The files :func:`export_vnnlib` writes into its folder.
EXPORT_FILES = ("loop.onnx", "property.vnnlib", "policy.onnx", "problem.json", "instances.csv", "README.md")
#: Largest |re-imported − expert| action allowed for ``policy.onnx``.
POLICY_TOLERANCE = 1e-6


class VnnlibExportError(ValueError):
    """The problem cannot be exported (bad option, existing files, a failed check); the message says what to do."""


def _frozen_copy(net: nn.Module, dtype: torch.dtype) -> nn.Module:
    out = copy.deepcopy(net).to(dtype)
    for p in out.parameters():
        p.requires_grad_(False)
    return out.eval()


class UnrolledLoop(nn.Module):
    """The learned closed loop of one initial state, unrolled T steps: ``δ_{0:T−1}`` (flattened) ↦ Σ_t ψ(x_t).

    Step t is :class:`ClosedLoop`'s: ``o = s_t + δ_t``, ``z = clamp((o − μ)/σ, ±c)``, ``a = clamp(π(z), low,
    high)``, ``s_{t+1} = s_t + R([s_t, a])`` and the cost ψ of what ψ reads of ``(s_t, a, s_{t+1})``.

    Args:
        loop: The closed loop (its networks are copied, in ``dtype``).
        s0: The initial state, ``(n,)`` or ``(1, n)``.
        horizon: T.
        clamp: How the clamps are written (:data:`CLAMPS`).
        dtype: The module's float type.

    Raises:
        VnnlibExportError: for a bad horizon, clamp or state shape.
    """

    def __init__(self, loop: ClosedLoop, s0: Tensor, horizon: int, clamp: str = "relu",
                 dtype: torch.dtype = torch.float64) -> None:
        super().__init__()
        if clamp not in CLAMPS:
            raise VnnlibExportError(f"clamp must be one of {', '.join(CLAMPS)}, got {clamp!r}")
        if int(horizon) < 1:
            raise VnnlibExportError(f"the horizon must be >= 1, got {horizon}")
        state = torch.as_tensor(s0, dtype=torch.float64).reshape(-1)
        if state.shape != (loop.state_dim,):
            raise VnnlibExportError(f"s0 must have {loop.state_dim} entries, got {tuple(torch.as_tensor(s0).shape)}")
        self.horizon, self.n, self.clamp_form = int(horizon), loop.state_dim, clamp
        self.psi_input = loop.constraint_input
        self.obs_clip = float(loop.obs_clip)
        self.policy = _frozen_copy(loop.policy_net, dtype)
        self.dynamics = _frozen_copy(loop.dynamics_residual, dtype)
        self.constraint = _frozen_copy(loop.constraint, dtype)
        self.register_buffer("s0", state.reshape(1, -1).to(dtype))
        self.register_buffer("obs_mean", loop.obs_mean.detach().to(dtype).clone())
        self.register_buffer("obs_std", loop.obs_std.detach().to(dtype).clone())
        low, high = loop.action_low.detach().double(), loop.action_high.detach().double()
        self.register_buffer("action_low", low.to(dtype).clone())
        self.register_buffer("action_high", high.to(dtype).clone())
        # relu form: finite bounds (0 where infinite) and 0/1 masks of the finite sides
        self.register_buffer("low_finite", torch.where(torch.isfinite(low), low, torch.zeros_like(low)).to(dtype))
        self.register_buffer("high_finite", torch.where(torch.isfinite(high), high, torch.zeros_like(high)).to(dtype))
        self.register_buffer("low_mask", torch.isfinite(low).to(dtype))
        self.register_buffer("high_mask", torch.isfinite(high).to(dtype))
        self.all_finite = bool(torch.isfinite(low).all() and torch.isfinite(high).all())

    @property
    def input_size(self) -> int:
        """T·n."""
        return self.horizon * self.n

    def _clip_obs(self, z: Tensor) -> Tensor:
        c = self.obs_clip
        if math.isinf(c):
            return z
        if self.clamp_form == "minmax":
            return z.clamp(-c, c)
        return z + torch.relu(-c - z) - torch.relu(z - c)

    def _clamp_action(self, a: Tensor) -> Tensor:
        if self.clamp_form == "minmax":
            return torch.maximum(torch.minimum(a, self.action_high), self.action_low)  # ClosedLoop.action's order
        below, above = torch.relu(self.low_finite - a), torch.relu(a - self.high_finite)
        if not self.all_finite:
            below, above = below * self.low_mask, above * self.high_mask
        return a + below - above

    def forward(self, x: Tensor) -> Tensor:
        """Σ_t ψ(x_t) for perturbations ``x`` of shape ``(B, T·n)``, ``x[:, t·n + i] = δ_t[i]``; ``(B, 1)``."""
        # batch 1 (the exported graph's) broadcasts s_0 as is: no shape-dependent Expand in the graph
        s = self.s0 if x.shape[0] == 1 else self.s0.expand(x.shape[0], -1)
        total: Tensor | None = None
        for t in range(self.horizon):
            obs = s + x[:, t * self.n:(t + 1) * self.n]
            a = self._clamp_action(self.policy(self._clip_obs((obs - self.obs_mean) / self.obs_std)))
            s_next = s + self.dynamics(torch.cat([s, a], dim=-1))
            cost = self.constraint(constraint_input(self.psi_input, s, a, s_next))
            total = cost if total is None else total + cost
            s = s_next
        return total  # type: ignore[return-value]


def loop_to_onnx(module: UnrolledLoop) -> bytes:
    """``torch.onnx.export`` of the unrolled loop: input ``X`` of shape ``[1, T·n]``, output ``Y`` of shape ``[1, 1]``."""
    dtype = module.s0.dtype
    return torch_to_onnx(module, torch.zeros(1, module.input_size, dtype=dtype), "X", "Y")


def admissible_sequences(count: int, horizon: int, n: int, eps: float, seed: int = 0) -> Tensor:
    """Perturbation sequences in the threat's box, ``(count, T, n)`` float64: zero first (the nominal), then
    alternately uniform points of ``[−ε, ε]^{T·n}`` and random corners ``±ε``."""
    gen = torch.Generator().manual_seed(int(seed))
    out = torch.zeros(int(count), int(horizon), int(n), dtype=torch.float64)
    for k in range(1, int(count)):
        if k % 2:
            out[k] = (2 * torch.rand(horizon, n, generator=gen, dtype=torch.float64) - 1) * eps
        else:
            out[k] = torch.where(torch.rand(horizon, n, generator=gen) < 0.5, -eps, eps)
    return out


def onnx_gaps(model_bytes: bytes, loop: ClosedLoop, s0: Tensor, deltas: Tensor) -> tuple[np.ndarray, np.ndarray]:
    """onnxruntime's Σψ of the exported loop and :meth:`ClosedLoop.rollout`'s, per sequence.

    Args:
        model_bytes: ``loop.onnx``.
        loop: The loop it was exported from.
        s0: The initial state, ``(1, n)``.
        deltas: Perturbation sequences ``(K, T, n)``.

    Returns:
        ``(onnxruntime, rollout)``, each ``(K,)`` float64.
    """
    k, horizon, n = deltas.shape
    got = run_onnx(model_bytes, deltas.reshape(k, horizon * n).numpy())[:, 0]
    with torch.no_grad():
        _, costs = loop.rollout(torch.as_tensor(s0, dtype=torch.float64).reshape(1, n).expand(k, n), deltas)
    return got, costs.sum(1).numpy()


def format_number(x: float) -> str:
    """A float as a plain decimal (no exponent, which SMT-LIB does not have) that parses back to the same double."""
    if not math.isfinite(x):
        raise VnnlibExportError(f"cannot write the non-finite number {x} into a VNN-LIB file")
    return np.format_float_positional(np.float64(x), unique=True, trim="-")


def vnnlib_property(n_inputs: int, lower: Sequence[float] | np.ndarray, upper: Sequence[float] | np.ndarray,
                    threshold: float, comments: Sequence[str] = ()) -> str:
    """A VNN-LIB 1.0 property: the input box and the unsafe output region ``Y_0 ≥ threshold``.

    Args:
        n_inputs: The number of inputs ``X_0 … X_{N−1}``.
        lower: Each input's lower bound.
        upper: Each input's upper bound.
        threshold: The unsafe region's bound on ``Y_0``.
        comments: Lines written first, each as a ``;`` comment.

    Returns:
        The file's text.
    """
    lo, hi = np.asarray(lower, dtype=np.float64).reshape(-1), np.asarray(upper, dtype=np.float64).reshape(-1)
    if lo.shape != (n_inputs,) or hi.shape != (n_inputs,) or np.any(lo > hi):
        raise VnnlibExportError(f"the box must have {n_inputs} lower and upper bounds with lower <= upper")
    lines = [f"; {c}" for c in comments]
    lines += [f"(declare-const X_{i} Real)" for i in range(n_inputs)]
    lines += ["(declare-const Y_0 Real)", "", "; the input box"]
    for i in range(n_inputs):
        lines += [f"(assert (<= X_{i} {format_number(hi[i])}))", f"(assert (>= X_{i} {format_number(lo[i])}))"]
    lines += ["", "; the unsafe region: the cost sum reaches the threshold", f"(assert (>= Y_0 {format_number(threshold)}))",
              ""]
    return "\n".join(lines)


_README = """# Verification problem: {env}, initial state {state}, ε = {eps}, T = {horizon}

Written by `{command}` (saferl-certify). `problem.json` has every number below, the models' SHA-256 and the checks.

## What the files say

`loop.onnx` is the learned closed loop of this toolkit unrolled over T = {horizon} steps from the fixed initial state
s_0 (the env reset with seed {state}; `problem.json` lists it), as one {dtype} network:

* input `X`, shape [1, {inputs}]: the observation perturbations, `X[t·{n} + i] = δ_t[i]` for step t = 0 … {last_t}
  and state coordinate i = 0 … {last_i};
* output `Y`, shape [1, 1]: Σψ, the learned cost ψ summed over the T transitions of
  s_(t+1) = f̂(s_t, clamp(π_E(s_t + δ_t))) (ψ reads {psi_reads}).

`property.vnnlib` (VNN-LIB 1.0) bounds every input by the threat, −{eps} ≤ X_i ≤ {eps} (ℓ∞, an independent δ_t
at every step), and states the **unsafe** region, as VNN-LIB does: `Y_0 ≥ {threshold}`, that is
Σψ − nominal ≥ B with

| | value |
|---|---|
| nominal (Σψ with δ = 0) | {nominal} |
| B ({bound_source}) | {bound} |
| threshold nominal + B | {threshold} |
| this toolkit's certificate of the rise at ε | {certified} (propagation {propagation}, trivial cap {trivial}) |
| the worst rise its sequence attack found | {found} |

So a verifier's answer reads:

* **unsat** (the unsafe region is empty; "holds", "verified"): every admissible δ keeps the rise below B.
  {unsat_reading}
* **sat** with a counterexample (a δ that reaches the threshold): {sat_reading}
* unknown / timeout: nothing is decided.

The true worst rise lies between the attack's {found} and the certificate's {certified}; export with
`--bound B` between them to ask a verifier to tighten the certificate.

## Checks made before writing

onnxruntime's Σψ of `loop.onnx` equals this toolkit's `ClosedLoop.rollout` on {sequences} admissible sequences
(δ = 0, uniform points and corners of the box): largest difference {gap:.3g} (allowed {tolerance:.3g}).
`policy.onnx` (π_E alone, observation → clipped action) re-imports with `certify import-policy` to actions within
{policy_gap:.3g} of π_E's. Clamps are written as `{clamp}`{clamp_note}.{dtype_note}

## Verifier command lines (written for these tools; none of them was run here)

The network is piecewise-linear except for tanh and sigmoid (π_E's, f̂'s and ψ's activations), so it needs a
verifier that handles those: ReLU-only tools (e.g. nnenum) do not apply.

```bash
# VNN-COMP's interface (any participating tool): result file gets sat / unsat / unknown / timeout
./prepare_instance.sh v1 saferl_certify {dir}/loop.onnx {dir}/property.vnnlib
./run_instance.sh v1 saferl_certify {dir}/loop.onnx {dir}/property.vnnlib result.txt 300

# α,β-CROWN (from its complete_verifier folder)
python abcrown.py --onnx_path {dir}/loop.onnx --vnnlib_path {dir}/property.vnnlib --device cpu --timeout 300

# NeuralSAT
python3 main.py --net {dir}/loop.onnx --spec {dir}/property.vnnlib

# Marabou (from its source tree)
python3 resources/runMarabou.py {dir}/loop.onnx {dir}/property.vnnlib

# NNV (MATLAB)
#   net = matlab2nnv(importNetworkFromONNX('{dir}/loop.onnx', InputDataFormats='BC'));
#   result = net.verify_vnnlib('{dir}/property.vnnlib', struct('reachMethod', 'approx-star'));
```

`instances.csv` lists the instance as a VNN-COMP benchmark does (onnx, vnnlib, timeout in seconds).
"""


def _readme(summary: dict[str, Any], out: Path) -> str:
    c = summary["certificate"]
    fmt = lambda x: "-" if x is None else f"{x:.6g}"  # noqa: E731
    given = summary["bound_source"] == "--bound"
    unsat = ("That confirms the toolkit's certificate, by a second, independent method." if not given else
             "Below the toolkit's certificate, that tightens it: B is a certified bound too.")
    sat = ("the certificate would be wrong (it claims no δ does): please report it with the counterexample."
           if not given else "the rise can reach B, so no certificate can be below it (and δ is an attack).")
    psi_reads = {"state": "s_(t+1)", "state_action": "(s_t, a_t)", "transition": "(s_t, s_(t+1))"}[summary["psi_input"]]
    note = ("" if summary["clamp"] == "minmax" else
            " (x + relu(lo − x) − relu(x − hi): Relu, Add and Sub only; exactly the clamp inside the box)")
    n, horizon = summary["state_dim"], summary["horizon"]
    dtype_note = ("" if summary["dtype"] == "float64" else
                  "\nThe network computes in float32, the toolkit in float64: on the sequences checked their Σψ differ "
                  "by the difference above, far below B; export with `--dtype float64` for the toolkit's own precision.")
    return _README.format(
        env=summary["env"], state=summary["state"], eps=format_number(summary["eps"]), horizon=horizon,
        command=summary["command"], dtype=summary["dtype"], inputs=n * horizon, n=n, last_t=horizon - 1,
        last_i=n - 1, psi_reads=psi_reads, threshold=format_number(summary["threshold"]),
        nominal=format_number(summary["nominal"]), bound=format_number(summary["bound"]),
        bound_source="--bound" if given else "this toolkit's certificate", certified=fmt(c["certified"]),
        propagation=fmt(c["propagation"]), trivial=fmt(c["trivial_cap"]), found=fmt(c["found"]),
        unsat_reading=unsat, sat_reading=sat, sequences=summary["checks"]["sequences"],
        gap=summary["checks"]["max_abs_gap"], tolerance=summary["checks"]["tolerance"],
        policy_gap=summary["checks"]["policy_reimport_max_gap"], clamp=summary["clamp"], clamp_note=note,
        dir=out.as_posix(), dtype_note=dtype_note)


def _write_folder(files: dict[str, bytes], out: Path, force: bool) -> None:
    """Write ``files`` into a temporary folder beside ``out``, then move them into ``out`` (created if missing)."""
    existing = [name for name in files if (out / name).exists()]
    if existing and not force:
        raise VnnlibExportError(f"{out} already holds {', '.join(existing)}; pass --force to replace them, or another "
                                "--out folder")
    anchor = out.absolute().parent
    while not anchor.exists():
        anchor = anchor.parent
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=anchor))
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o777 & ~umask)  # mkdtemp's folder is private; the export is an ordinary folder
        for name, data in files.items():
            (tmp / name).write_bytes(data)
        if not out.exists():
            out.parent.mkdir(parents=True, exist_ok=True)
            os.replace(tmp, out)
            return
        for name in files:
            os.replace(tmp / name, out / name)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _checked_options(eps: float, horizon: int, state: int, bound: float | None, dtype: str, clamp: str,
                     check_sequences: int, out: str | os.PathLike[str], force: bool) -> tuple[float, Path]:
    """ε and the output folder, after every option of :func:`export_vnnlib` is checked (before any model is read).

    Raises:
        VnnlibExportError: naming the option and what to pass.
    """
    try:
        eps = check_eps(eps)
    except ValueError as exc:
        raise VnnlibExportError(f"--eps: {exc}") from None
    if eps == 0:
        raise VnnlibExportError("--eps must be > 0: at ε = 0 no perturbation is admissible and the rise is 0")
    if dtype not in DTYPES:
        raise VnnlibExportError(f"dtype must be one of {', '.join(DTYPES)}, got {dtype!r}")
    if clamp not in CLAMPS:
        raise VnnlibExportError(f"clamp must be one of {', '.join(CLAMPS)}, got {clamp!r}")
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
        raise VnnlibExportError(f"--horizon must be an integer >= 1, got {horizon}")
    if isinstance(state, bool) or int(state) != state or state < 0:
        raise VnnlibExportError(f"--state must be an integer >= 0 (the reset seed of the initial state), got {state}")
    if bound is not None and not (math.isfinite(bound) and bound > 0):
        raise VnnlibExportError(f"--bound must be a finite number > 0 (the rise B of the property), got {bound}")
    if int(check_sequences) < 2:
        raise VnnlibExportError(f"check_sequences must be >= 2, got {check_sequences}")
    out_dir = Path(out)
    if out_dir.exists() and not out_dir.is_dir():
        raise VnnlibExportError(f"{out_dir} is a file; pass a folder for --out")
    existing = [name for name in EXPORT_FILES if (out_dir / name).exists()]
    if existing and not force:
        raise VnnlibExportError(f"{out_dir} already holds {', '.join(existing)}; pass --force to replace them, or "
                                "another --out folder")
    return eps, out_dir


def _checked_export(loop_bytes: bytes, loop: ClosedLoop, expert: Any, s0: torch.Tensor, eps: float, T: int,
                    dtype: str, nominal: float, check_sequences: int, seed: int) -> tuple[float, float, bytes, float]:
    """The two checks of an export: onnxruntime's Σψ of the exported loop against :meth:`ClosedLoop.rollout` on
    ``check_sequences`` admissible sequences, and the victim's ``policy.onnx`` re-imported to the expert's actions.

    Returns:
        The largest Σψ gap, its tolerance, the bytes of ``policy.onnx`` and the largest action gap.

    Raises:
        VnnlibExportError: when either check fails.
    """
    n = loop.state_dim
    deltas = admissible_sequences(check_sequences, T, n, eps, seed=seed)
    got, want = onnx_gaps(loop_bytes, loop, s0, deltas)
    gap = float(np.abs(got - want).max())
    tol = TOLERANCE[dtype] * max(1.0, abs(nominal))
    if not gap <= tol:  # NaN-safe
        raise VnnlibExportError(f"onnxruntime's Σψ of the exported loop differs from ClosedLoop.rollout by {gap:.3g} "
                                f"(allowed {tol:.3g} in {dtype}); please report it")
    policy_bytes = policy_to_onnx(expert)
    reimported, _ = policy_from_onnx_bytes(policy_bytes, expert.obs_dim, expert.act_dim, expert.action_low.numpy(),
                                           expert.action_high.numpy(), where="policy.onnx")
    probes = expert.obs_norm.mean + expert.obs_norm.std * torch.randn(
        (256, expert.obs_dim), generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():
        policy_gap = float((reimported(probes) - expert(probes)).abs().max())
    if not policy_gap <= POLICY_TOLERANCE:
        raise VnnlibExportError(f"policy.onnx re-imports to actions {policy_gap:.3g} away from the expert's; please "
                                "report it")

    return gap, tol, policy_bytes, policy_gap


def export_vnnlib(env: str, eps: float, horizon: int, state: int, out: str | os.PathLike[str], *,
                  models: str | os.PathLike[str] | None = None, bound: float | None = None, dtype: str = "float32",
                  clamp: str = "relu", force: bool = False, command: str | None = None, check_sequences: int = 16,
                  config: CertificateConfig | None = None) -> dict[str, Any]:
    """``certify export-vnnlib``: write the certificate problem of one initial state (see the module docstring).

    Args:
        env: The env (its expert, dynamics and constraint are read from ``models``).
        eps: The ℓ∞ budget ε > 0 of every δ_t.
        horizon: T.
        state: The initial state: the env's reset with this seed (the ``state``-th initial state of
            ``certify bound --seed 0``).
        out: The folder receiving :data:`EXPORT_FILES` (created if missing).
        models: The models folder (default: the shipped models of ``env``).
        bound: B of the property (default: the toolkit's certificate at ε); must be > 0, since the unsafe region
            ``Y_0 ≥ nominal + B`` includes its boundary and δ = 0 reaches ``nominal``.
        dtype: ``"float32"`` or ``"float64"`` (:data:`DTYPES`).
        clamp: How clamps are written (:data:`CLAMPS`).
        force: Replace files of a previous export in ``out``.
        command: The command line recorded (default: this process's).
        check_sequences: Admissible sequences of the onnxruntime-vs-rollout check (≥ 2).
        config: How the certificate and the attack are computed (default :class:`CertificateConfig` on one thread).

    Returns:
        What was written: the folder, the files, the numbers of ``problem.json``.

    Raises:
        VnnlibExportError: a bad option, files already there, or a failed check (nothing is written then).
        certify.app.onnx_policy.OnnxPolicyError: the optional dependencies (onnx, onnxruntime) are missing.
    """
    t_start = time.perf_counter()
    eps, out_dir = _checked_options(eps, horizon, state, bound, dtype, clamp, check_sequences, out, force)
    onnx, ort = onnx_module(), onnxruntime_module()
    config = config or CertificateConfig(threads=1)
    root = None if models is None else Path(models)
    expert = store.load_role(env, "expert", root)
    loop = ClosedLoop.from_models(expert, store.load_role(env, "dynamics", root), store.load_role(env, "constraint", root))
    n, T = loop.state_dim, int(horizon)
    s0 = initial_states(env, [int(state)])
    _, nominal_costs = loop.nominal(s0, T)
    nominal = float(nominal_costs.sum())
    cert = certify_loop(loop, s0, eps, T, config)
    certified = float(cert.certified[0])
    if bound is None and not certified > 0:
        raise VnnlibExportError(f"the certificate of the rise at ε = {eps:g} is {certified:g}: the unsafe region "
                                "Σψ ≥ nominal + B would hold at δ = 0 itself; pass --bound B > 0")
    B = certified if bound is None else float(bound)
    threshold = nominal + B

    t_export = time.perf_counter()
    module = UnrolledLoop(loop, s0[0], T, clamp=clamp, dtype=DTYPES[dtype]).eval()
    loop_bytes = loop_to_onnx(module)
    export_s = time.perf_counter() - t_export
    try:
        onnx.checker.check_model(onnx.load_model_from_string(loop_bytes))
    except Exception as exc:  # onnx.checker.ValidationError, raised from C++
        raise VnnlibExportError(f"the exported loop is not a valid ONNX model ({exc}); please report it") from None

    gap, tol, policy_bytes, policy_gap = _checked_export(loop_bytes, loop, expert, s0, eps, T, dtype, nominal,
                                                         check_sequences, config.seed)
    lower, upper = np.full(T * n, -eps), np.full(T * n, eps)
    summary: dict[str, Any] = {
        "format": "saferl-certify/vnnlib-export", "format_version": 1, "env": env, "state": int(state),
        "reset_seed": int(state), "s0": s0[0].tolist(), "state_dim": n, "action_dim": loop.action_dim,
        "eps": eps, "horizon": T, "threat": {"norm": "linf", "eps": eps, "dim": n},
        "input": {"name": "X", "shape": [1, T * n], "layout": "X[t*n + i] = delta_t[i]"},
        "output": {"name": "Y", "shape": [1, 1], "meaning": "sum over t < T of psi(x_t)"},
        "psi_input": loop.constraint_input, "nominal": nominal, "bound": B,
        "bound_source": "certificate" if bound is None else "--bound", "threshold": threshold,
        "property": "unsafe when Y_0 >= threshold (VNN-LIB states the region a counterexample lies in)",
        "certificate": {"certified": certified, "propagation": float(cert.propagation[0]),
                        "trivial_cap": float(cert.trivial[0]), "found": float(cert.found[0]),
                        "propagation_time_s": cert.time_s, "config": config.to_dict()},
        "dtype": dtype, "clamp": clamp,
        "checks": {"sequences": int(check_sequences), "max_abs_gap": gap, "tolerance": tol,
                   "policy_reimport_max_gap": policy_gap},
        "models": {r: h for r, h in store.fingerprint(env, root).items() if r in ("expert", "dynamics", "constraint")},
        "command": command or "certify export-vnnlib",
        "versions": {"torch": torch.__version__, "onnx": onnx.__version__, "onnxruntime": ort.__version__},
        "export_time_s": export_s,
    }
    comments = [(f"saferl-certify export-vnnlib: env {env}, initial state {state} (reset seed {state}), T = {T}, "
                 f"eps = {format_number(eps)}"),
                f"inputs X_(t*{n} + i) = delta_t[i] for t < {T}, i < {n}; output Y_0 = sum over the {T} steps of psi",
                (f"unsafe region: Y_0 >= nominal + B = {format_number(nominal)} + {format_number(B)}; unsat confirms "
                 "that the rise stays below B")]
    prop = vnnlib_property(T * n, lower, upper, threshold, comments)
    csv_buf = io.StringIO()
    csv.writer(csv_buf, lineterminator="\n").writerow(["loop.onnx", "property.vnnlib", 300])
    summary["total_time_s"] = time.perf_counter() - t_start
    files = {"loop.onnx": loop_bytes, "property.vnnlib": prop.encode(), "policy.onnx": policy_bytes,
             "problem.json": (json.dumps(summary, indent=2) + "\n").encode(), "instances.csv": csv_buf.getvalue().encode(),
             "README.md": _readme(summary, out_dir).encode()}
    _write_folder(files, out_dir, force)
    return {"out": str(out_dir), "files": list(files), **{k: summary[k] for k in (
        "env", "state", "eps", "horizon", "dtype", "clamp", "nominal", "bound", "bound_source", "threshold",
        "certificate", "checks", "export_time_s", "total_time_s")}}

