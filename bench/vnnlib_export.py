"""The ONNX round trips: export time and onnxruntime-vs-rollout gap of the unrolled loop, import gaps of policies.

Usage: ``python bench/vnnlib_export.py [--env ant_velocity] [--eps 0.05] [--horizon 20] [--state 0] [--sequences 100]``

1. The loop (``certify export-vnnlib``'s network) of the env's shipped models, one initial state: for float64
   and float32 and both clamp forms, the time of ``torch.onnx.export`` of :class:`certify.app.vnnlib.UnrolledLoop`
   and the largest |onnxruntime − ClosedLoop.rollout| of Σψ on ``--sequences`` admissible perturbation
   sequences (δ = 0, uniform points and corners of the ε-box); then the whole command's time
   (:func:`certify.app.vnnlib.export_vnnlib`: models, certificate, attack, export, checks, files).
2. Policies exported by ``torch.onnx.export`` (Gemm) and written as MatMul + Add with ``onnx.helper``, tanh and
   ReLU, with and without a normalisation layer: the largest |imported − original| action on 1,000 random
   observations (the must-reach is 1e-6).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import onnx
import torch
from onnx import TensorProto, helper
from torch import nn

from certify.app import store
from certify.bridge import initial_states
from certify.closed_loop import ClosedLoop
from certify.app.onnx_policy import policy_from_onnx_bytes, torch_to_onnx
from certify.app.vnnlib import CLAMPS, DTYPES, UnrolledLoop, admissible_sequences, export_vnnlib, loop_to_onnx, onnx_gaps


def loop_rows(env: str, eps: float, horizon: int, state: int, sequences: int) -> None:
    loop = ClosedLoop.from_models(store.load_role(env, "expert"), store.load_role(env, "dynamics"),
                                  store.load_role(env, "constraint"))
    s0 = initial_states(env, [state])
    deltas = admissible_sequences(sequences, horizon, loop.state_dim, eps, seed=123)
    print(f"{env}, state {state}, ε = {eps:g}, T = {horizon}, {sequences} admissible sequences "
          f"({horizon * loop.state_dim} inputs)")
    print(f"{'dtype':8} {'clamp':7} {'export s':>9} {'max |ort − rollout|':>20} {'Σψ range':>18} {'ort s':>7}")
    for dtype in DTYPES:
        for clamp in CLAMPS:
            t0 = time.perf_counter()
            model = loop_to_onnx(UnrolledLoop(loop, s0, horizon, clamp=clamp, dtype=DTYPES[dtype]))
            export_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            got, want = onnx_gaps(model, loop, s0, deltas)
            ort_s = time.perf_counter() - t0
            print(f"{dtype:8} {clamp:7} {export_s:9.2f} {np.abs(got - want).max():20.3g} "
                  f"{want.min():8.4f}–{want.max():8.4f} {ort_s:7.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        r = export_vnnlib(env, eps, horizon, state, Path(tmp) / "problem")
        print(f"certify export-vnnlib (float32, relu): {time.perf_counter() - t0:.2f} s in all, of which the ONNX "
              f"export {r['export_time_s']:.2f} s; certificate {r['certificate']['certified']:.4g}, found "
              f"{r['certificate']['found']:.4g}, cap {r['certificate']['trivial_cap']:.4g}")


class _Policy(nn.Module):
    def __init__(self, activation: str, normalise: bool, n: int = 30, m: int = 8) -> None:
        super().__init__()
        torch.manual_seed(0)
        act = nn.Tanh if activation == "tanh" else nn.ReLU
        self.net = nn.Sequential(nn.Linear(n, 64), act(), nn.Linear(64, 64), act(), nn.Linear(64, m))
        self.register_buffer("mean", torch.randn(n))
        self.register_buffer("std", torch.rand(n) + 0.1)
        self.normalise = normalise

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        z = torch.clamp((obs - self.mean) / self.std, -10, 10) if self.normalise else obs
        return torch.clamp(self.net(z), -1.0, 1.0)


def _matmul_graph(p: _Policy) -> bytes:
    inits, nodes = [], []

    def c(v: np.ndarray) -> str:
        inits.append(onnx.numpy_helper.from_array(np.asarray(v, dtype=np.float32), f"c{len(inits)}"))
        return inits[-1].name

    def node(op: str, *ins: str) -> str:
        nodes.append(helper.make_node(op, list(ins), [f"t{len(nodes)}"], name=f"{op}{len(nodes)}"))
        return nodes[-1].output[0]

    x = "obs"
    if p.normalise:
        x = node("Clip", node("Div", node("Sub", x, c(p.mean.numpy())), c(p.std.numpy())), c(-10.0), c(10.0))
    lins = [m for m in p.net if isinstance(m, nn.Linear)]
    for i, lin in enumerate(lins):
        x = node("Add", node("MatMul", x, c(lin.weight.detach().numpy().T)), c(lin.bias.detach().numpy()))
        if i < len(lins) - 1:
            x = node("Tanh" if isinstance(p.net[1], nn.Tanh) else "Relu", x)
    x = node("Clip", x, c(-1.0), c(1.0))
    graph = helper.make_graph(nodes, "p", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, 30])],
                              [helper.make_tensor_value_info(x, TensorProto.FLOAT, [1, 8])], inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()


def policy_rows() -> None:
    obs = torch.randn(1000, 30, generator=torch.Generator().manual_seed(1)) * 3
    print("policy round trips, 30 → 64×64 → 8, 1,000 observations: max |imported − original| action")
    for form in ("gemm", "matmul"):
        for activation in ("tanh", "relu"):
            for normalise in (True, False):
                p = _Policy(activation, normalise).eval()
                data = torch_to_onnx(p, torch.zeros(1, 30), "obs", "action") if form == "gemm" else _matmul_graph(p)
                policy, _ = policy_from_onnx_bytes(data, 30, 8, -np.ones(8), np.ones(8))
                with torch.no_grad():
                    gap = float((policy(obs) - p(obs)).abs().max())
                print(f"  {form:6} {activation:4} {'normalised' if normalise else 'raw':10} {gap:.3g}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--env", default="ant_velocity")
    ap.add_argument("--eps", type=float, default=0.05)
    ap.add_argument("--horizon", type=int, default=20)
    ap.add_argument("--state", type=int, default=0)
    ap.add_argument("--sequences", type=int, default=100)
    args = ap.parse_args()
    torch.set_num_threads(1)
    loop_rows(args.env, args.eps, args.horizon, args.state, args.sequences)
    policy_rows()


if __name__ == "__main__":
    main()
