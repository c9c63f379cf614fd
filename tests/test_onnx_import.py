"""`certify import-policy model.onnx`: feed-forward ONNX policies become experts with the graph's actions.

The graphs come from ``torch.onnx.export`` (which writes each ``nn.Linear`` as ``Gemm``) and from
``onnx.helper`` (``MatMul`` + ``Add``, the form of TensorFlow's and JAX's exporters), with and without an
observation normalisation, with tanh, ReLU and sigmoid layers and with a SAC-style squash; every accepted graph
is compared with the torch module it came from, or with onnxruntime on the graph itself.  Bad files are refused
through the CLI with exit status 2, one line, and nothing written.
"""

from __future__ import annotations

import hashlib
import inspect
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st
from torch import nn

from certify.app import onnx_policy
from certify.app.cli import cli
from certify.app.onnx_policy import OnnxPolicyError, policy_from_onnx_bytes, policy_to_onnx, run_onnx, torch_to_onnx
from certify.app.store import load_role

onnx = pytest.importorskip("onnx")
pytest.importorskip("onnxruntime")
from onnx import TensorProto, helper  # noqa: E402

#: gymnasium's Pendulum with a cost: observation (cos θ, sin θ, θ̇), one action in [−2, 2].
ENV = "examples.pendulum_cost:PendulumWithCost"
N, M, LOW, HIGH = 3, 1, -2.0, 2.0
MEAN = torch.tensor([0.1, -0.2, 0.5])
STD = torch.tensor([0.7, 0.6, 4.0])


class TorchPolicy(nn.Module):
    """A policy as another trainer would export it: normalisation, MLP, optional squash, action clip."""

    def __init__(self, activation: str, normalise: bool, squash: bool = False, clip_action: bool = True,
                 hidden: tuple[int, ...] = (32, 24), seed: int = 0) -> None:
        super().__init__()
        torch.manual_seed(seed)
        act = {"tanh": nn.Tanh, "relu": nn.ReLU, "sigmoid": nn.Sigmoid}[activation]
        sizes, layers = [N, *hidden], []
        for a, b in itertools.pairwise(sizes):
            layers += [nn.Linear(a, b), act()]
        layers.append(nn.Linear(sizes[-1], M))
        self.net = nn.Sequential(*layers)
        with torch.no_grad():  # actions of order one, so that the clip and the squash are exercised
            self.net[-1].weight.mul_(12.0)
        self.register_buffer("mean", MEAN.clone())
        self.register_buffer("std", STD.clone())
        self.register_buffer("low", torch.full((M,), LOW))
        self.register_buffer("high", torch.full((M,), HIGH))
        self.normalise, self.squash, self.clip_action = normalise, squash, clip_action

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        z = torch.clamp((obs - self.mean) / self.std, -5.0, 5.0) if self.normalise else obs
        a = self.net(z)
        if self.squash:
            a = self.low + 0.5 * (torch.tanh(a) + 1.0) * (self.high - self.low)
        return torch.clamp(a, self.low, self.high) if self.clip_action else a


def matmul_graph(module: TorchPolicy, name: str = "policy") -> bytes:
    """The same policy written with onnx.helper as MatMul + Add layers (no Gemm), normalisation by Sub and Mul."""
    inits, nodes, x = [], [], "obs"

    def const(key: str, value: np.ndarray) -> str:
        inits.append(onnx.numpy_helper.from_array(np.asarray(value, dtype=np.float32), key))
        return key

    def node(op: str, *inputs: str) -> str:
        out = f"{op.lower()}_{len(nodes)}"
        nodes.append(helper.make_node(op, [*inputs], [out], name=f"{op}_{len(nodes)}"))
        return out

    if module.normalise:
        x = node("Sub", x, const("mean", module.mean.numpy()))
        x = node("Mul", x, const("inv_std", (1.0 / module.std).numpy()))
        x = node("Clip", x, const("lo", np.array(-5.0)), const("hi", np.array(5.0)))
    linears = [m for m in module.net if isinstance(m, nn.Linear)]
    acts = [m for m in module.net if not isinstance(m, nn.Linear)]
    for i, lin in enumerate(linears):
        x = node("MatMul", x, const(f"w{i}", lin.weight.detach().numpy().T))
        x = node("Add", x, const(f"b{i}", lin.bias.detach().numpy()))
        if i < len(acts):
            x = node({nn.Tanh: "Tanh", nn.ReLU: "Relu", nn.Sigmoid: "Sigmoid"}[type(acts[i])], x)
    if module.clip_action:
        x = node("Max", x, const("low", module.low.numpy()))
        x = node("Min", x, const("high", module.high.numpy()))
    nodes[-1].output[0] = "action"
    graph = helper.make_graph(nodes, name, [helper.make_tensor_value_info("obs", TensorProto.FLOAT, [1, N])],
                              [helper.make_tensor_value_info("action", TensorProto.FLOAT, [1, M])], inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()


def observations(count: int = 1000, seed: int = 1) -> torch.Tensor:
    """Pendulum-like observations, some far beyond the normalisation's clip."""
    gen = torch.Generator().manual_seed(seed)
    theta = (torch.rand(count, generator=gen) * 2 - 1) * torch.pi
    return torch.stack([theta.cos(), theta.sin(), torch.randn(count, generator=gen) * 12], 1)


def invoke(*args: str) -> Any:
    return CliRunner().invoke(cli, list(args))


def import_file(path: Path, models: Path, *extra: str) -> Any:
    result = invoke("import-policy", str(path), "--env", ENV, "--models", str(models), "--json", *extra)
    assert result.exit_code == 0, (result.stderr, result.exception)
    return result


# -- the round trip: torch.onnx.export and MatMul + Add graphs --------------------------------------------------
@pytest.mark.parametrize("form", ["gemm", "matmul"])
@pytest.mark.parametrize("normalise", [True, False], ids=["normalised", "raw"])
@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_round_trip_actions_equal_the_original_within_1e6(tmp_path: Path, activation: str, normalise: bool,
                                                          form: str) -> None:
    module = TorchPolicy(activation, normalise).eval()
    data = torch_to_onnx(module, torch.zeros(1, N), "obs", "action") if form == "gemm" else matmul_graph(module)
    ops = {n.op_type for n in onnx.load_model_from_string(data).graph.node}
    assert ("Gemm" in ops) == (form == "gemm") and ("MatMul" in ops) == (form == "matmul")
    source = tmp_path / "policy.onnx"
    source.write_bytes(data)
    result = import_file(source, tmp_path / "models")
    out = json.loads(result.stdout)
    card = json.loads((tmp_path / "models" / "expert.json").read_text())
    assert card["source_sha256"] == hashlib.sha256(data).hexdigest() and out["source"]["format"] == "onnx"
    assert out["source"]["obs_normalization_in_graph"] is normalise
    expert = load_role(ENV, "expert", tmp_path / "models")
    assert expert.activation == activation and expert.squash == "none"
    obs = observations()
    with torch.no_grad():
        want, got = module(obs), expert(obs)
    assert float((got - want).abs().max()) <= 1e-6
    assert float(want.abs().max()) > 1.0 and bool(((want == LOW) | (want == HIGH)).any())  # the clip was exercised
    if normalise:  # the normalisation is the expert's own, not folded into the first layer
        assert torch.allclose(expert.obs_norm.mean, MEAN) and torch.allclose(expert.obs_norm.std, STD, rtol=1e-6)
        assert expert.obs_norm.clip == 5.0


@pytest.mark.parametrize("activation,squash,clip_action", [
    ("relu", True, False),   # SAC/TD3: low + (tanh(u) + 1)/2 · (high − low), no clip
    ("tanh", True, True),
    ("sigmoid", False, True),  # σ = ½ + ½ tanh(x/2): read as a tanh network
    ("tanh", False, False),   # no clip in the graph: the imported policy clips to the env's box
])
def test_exporter_variants_import_to_the_same_actions(tmp_path: Path, activation: str, squash: bool,
                                                      clip_action: bool) -> None:
    module = TorchPolicy(activation, True, squash=squash, clip_action=clip_action).eval()
    source = tmp_path / "policy.onnx"
    source.write_bytes(torch_to_onnx(module, torch.zeros(1, N), "obs", "action"))
    import_file(source, tmp_path / "models")
    expert = load_role(ENV, "expert", tmp_path / "models")
    assert expert.squash == ("tanh" if squash else "none")
    assert expert.activation == ("tanh" if activation == "sigmoid" else activation)
    obs = observations()
    with torch.no_grad():
        want = torch.clamp(module(obs), LOW, HIGH)
        gap = float((expert(obs) - want).abs().max())
        if not clip_action:  # the pre-clip mean is the graph's output itself
            gap = max(gap, float((expert.mean_action(obs) - module(obs)).abs().max()))
    assert gap <= (5e-6 if activation == "sigmoid" else 1e-6)  # σ as ½ + ½ tanh(x/2) rounds differently in float32


def test_dynamo_exporter_output_imports(tmp_path: Path) -> None:
    """torch.onnx.export's default exporter since torch 2.9 (torch.export + onnxscript), which writes the weights
    beside the model (policy.onnx.data): read from the model's folder and recorded in the card."""
    pytest.importorskip("onnxscript")
    if "dynamo" not in inspect.signature(torch.onnx.export).parameters:
        pytest.skip("this torch has no dynamo exporter")
    module = TorchPolicy("tanh", True, squash=True).eval()
    source = tmp_path / "policy.onnx"
    torch.onnx.export(module, (torch.zeros(1, N),), str(source), input_names=["obs"], output_names=["action"],
                      dynamo=True, verbose=False)
    data_file = tmp_path / "policy.onnx.data"
    assert data_file.is_file()
    out = json.loads(import_file(source, tmp_path / "models").stdout)
    assert out["source"]["external_data"] == [{"file": str(data_file.resolve()),
                                               "sha256": hashlib.sha256(data_file.read_bytes()).hexdigest()}]
    expert = load_role(ENV, "expert", tmp_path / "models")
    obs = observations()
    with torch.no_grad():
        assert float((expert(obs) - module(obs)).abs().max()) <= 1e-6


def test_obs_norm_file_feeds_a_graph_without_normalisation(tmp_path: Path) -> None:
    module = TorchPolicy("tanh", False).eval()
    source = tmp_path / "policy.onnx"
    source.write_bytes(torch_to_onnx(module, torch.zeros(1, N), "obs", "action"))
    norm = tmp_path / "norm.npz"
    np.savez(norm, mean=MEAN.numpy(), var=(STD ** 2).numpy(), clip=5.0, epsilon=0.0)
    import_file(source, tmp_path / "models", "--obs-norm", str(norm))
    expert = load_role(ENV, "expert", tmp_path / "models")
    obs = observations()
    with torch.no_grad():
        want = module(torch.clamp((obs - MEAN) / STD, -5, 5))
        assert float((expert(obs) - want).abs().max()) <= 1e-6
    # a graph that normalises itself takes no second normalisation
    normalised = tmp_path / "normalised.onnx"
    normalised.write_bytes(torch_to_onnx(TorchPolicy("tanh", True).eval(), torch.zeros(1, N), "obs", "action"))
    result = invoke("import-policy", str(normalised), "--env", ENV, "--models", str(tmp_path / "m2"), "--obs-norm",
                    str(norm))
    assert result.exit_code == 2 and "given twice" in result.stderr


def test_written_policy_reads_back_to_the_same_actions() -> None:
    """policy_to_onnx ∘ policy_from_onnx is the identity on actions (float32 and float64 graphs)."""
    module = TorchPolicy("relu", True, squash=True).eval()
    first, _ = policy_from_onnx_bytes(torch_to_onnx(module, torch.zeros(1, N), "obs", "action"), N, M, [LOW], [HIGH])
    obs = observations()
    for dtype in (torch.float32, torch.float64):
        data = policy_to_onnx(first, dtype)
        assert onnx.load_model_from_string(data).graph.input[0].type.tensor_type.elem_type == \
            (TensorProto.FLOAT if dtype == torch.float32 else TensorProto.DOUBLE)
        again, info = policy_from_onnx_bytes(data, N, M, [LOW], [HIGH])
        assert info["input_shape"] == ["batch", N]  # a symbolic batch dimension is accepted
        with torch.no_grad():
            assert float((again(obs) - first(obs)).abs().max()) <= 1e-6
        with torch.no_grad():  # onnxruntime's float32 kernels (its tanh, its Gemm) round differently from torch's
            assert np.abs(run_onnx(data, obs.numpy()) - first(obs).numpy()).max() <= 1e-5


# -- arbitrary chains of the accepted operators, against onnxruntime ---------------------------------------------
@st.composite
def chains(draw: st.DrawFn) -> tuple[bytes, np.ndarray, np.ndarray]:
    """A random policy graph of the accepted operators, with an env box it is valid for."""
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 31 - 1)))
    n, m = draw(st.integers(1, 5)), draw(st.integers(1, 3))
    hidden = draw(st.lists(st.integers(1, 9), min_size=1, max_size=3))
    activation = draw(st.sampled_from(["Tanh", "Relu", "Sigmoid"]))
    norm = draw(st.sampled_from(["none", "sub_div", "mul_add", "neg_scale"]))
    obs_clip = draw(st.sampled_from(["none", "clip", "box"])) if norm != "none" else "none"
    squash = draw(st.booleans())
    out_clip = draw(st.booleans())
    gemm = draw(st.booleans())
    half = rng.uniform(0.5, 3.0, m)
    centre = rng.uniform(-1, 1, m)
    low, high = centre - half, centre + half
    inits: list[Any] = []
    nodes: list[Any] = []

    def const(value: Any) -> str:
        key = f"c{len(inits)}"
        inits.append(onnx.numpy_helper.from_array(np.asarray(value, dtype=np.float32), key))
        return key

    def node(op: str, *inputs: str, **attrs: Any) -> str:
        out = f"t{len(nodes)}"
        nodes.append(helper.make_node(op, list(inputs), [out], name=f"n{len(nodes)}_{op}", **attrs))
        return out

    x = "obs"
    if norm == "sub_div":
        x = node("Div", node("Sub", x, const(rng.normal(size=n))), const(rng.uniform(0.2, 3, n)))
    elif norm == "mul_add":
        x = node("Add", node("Mul", const(rng.uniform(0.2, 3, n)), x), const(rng.normal(size=n)))
    elif norm == "neg_scale":  # a negative scale: the sign is folded into the first layer
        x = node("Mul", node("Sub", const(rng.normal(size=n)), x), const(rng.uniform(0.2, 3, n)))
    if obs_clip == "clip":
        x = node("Clip", x, const(-1.5), const(1.5))
    elif obs_clip == "box":  # per-coordinate, off-centre: folded into μ, σ and the first layer
        lo = rng.uniform(-2, -0.5, n)
        x = node("Min", node("Max", x, const(lo)), const(lo + rng.uniform(0.5, 3, n)))
    sizes = [n, *hidden, m]
    for i, (a, b) in enumerate(itertools.pairwise(sizes)):
        w = rng.normal(size=(b, a)) / np.sqrt(a) * 1.5
        if gemm:
            x = node("Gemm", x, const(w), const(rng.normal(size=b) * 0.3), transB=1)
        else:
            x = node("Add", node("MatMul", x, const(w.T)), const(rng.normal(size=b) * 0.3))
        if i < len(sizes) - 2:
            x = node(activation, x)
    if squash:
        x = node("Add", node("Mul", node("Tanh", x), const(half)), const(centre))
    if out_clip:
        x = node("Clip", x, const(float(low.min()) - 1.0), const(float(high.max()) + 1.0))  # contains the box
    nodes[-1].output[0] = "action"
    graph = helper.make_graph(nodes, "chain", [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", n])],
                              [helper.make_tensor_value_info("action", TensorProto.FLOAT, ["batch", m])], inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString(), low, high


@settings(max_examples=40)
@given(chains())
def test_any_chain_of_the_accepted_operators_imports_to_onnxruntimes_actions(case: tuple[bytes, Any, Any]) -> None:
    data, low, high = case
    model = onnx.load_model_from_string(data)
    n = model.graph.input[0].type.tensor_type.shape.dim[1].dim_value
    policy, info = policy_from_onnx_bytes(data, n, low.size, low, high)
    obs = torch.randn(400, n, generator=torch.Generator().manual_seed(0)) * 3
    want = np.clip(run_onnx(data, obs.numpy()), low, high)
    with torch.no_grad():
        got = policy(obs).double().numpy()
    assert np.abs(got - want).max() <= 1e-5 * (1 + np.abs(want).max())
    assert info["onnxruntime_max_gap"] <= 1e-4


# -- bad files: exit 2, one line, nothing written ----------------------------------------------------------------
def _graph(nodes: list[Any], inits: list[Any], in_shape: Any = (1, N), out_shape: Any = (1, M),
           outputs: tuple[str, ...] = ("action",)) -> bytes:
    inputs = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, None if in_shape is None else list(in_shape))]
    outs = [helper.make_tensor_value_info(o, TensorProto.FLOAT, list(out_shape)) for o in outputs]
    graph = helper.make_graph(nodes, "bad", inputs, outs, inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]).SerializeToString()


def _mlp_nodes(first_in: int = N, out: int = M, act: str = "Tanh") -> tuple[list[Any], list[Any]]:
    rng = np.random.default_rng(0)
    f = lambda a: onnx.numpy_helper.from_array(np.asarray(a, dtype=np.float32), f"w{len(inits)}")  # noqa: E731
    inits: list[Any] = []
    inits.append(f(rng.normal(size=(8, first_in))))
    inits.append(f(np.zeros(8)))
    inits.append(f(rng.normal(size=(out, 8))))
    inits.append(f(np.zeros(out)))
    nodes = [helper.make_node("Gemm", ["obs", "w0", "w1"], ["h"], name="layer1", transB=1),
             helper.make_node(act, ["h"], ["z"], name="act1"),
             helper.make_node("Gemm", ["z", "w2", "w3"], ["action"], name="layer2", transB=1)]
    return nodes, inits


def _bad_files(root: Path) -> dict[str, tuple[Path, str]]:
    """Each bad file with a piece of the one line it must be refused with."""
    good = torch_to_onnx(TorchPolicy("tanh", True).eval(), torch.zeros(1, N), "obs", "action")
    files: dict[str, bytes] = {}
    nodes, inits = _mlp_nodes(act="Elu")
    files["unknown_op"] = _graph(nodes, inits)
    nodes, inits = _mlp_nodes()
    files["dynamic_features"] = _graph(nodes, inits, in_shape=("batch", "features"))
    files["no_shape"] = _graph(nodes, inits, in_shape=None)
    nodes, inits = _mlp_nodes(first_in=N + 1)
    files["wrong_obs_size"] = _graph(nodes, inits, in_shape=(1, N + 1))
    nodes, inits = _mlp_nodes(out=2)
    files["wrong_action_size"] = _graph(nodes, inits, out_shape=(1, 2))
    nodes, inits = _mlp_nodes()
    huge = onnx.numpy_helper.from_array(np.zeros((8, N), dtype=np.float32), "w0")
    huge.dims[:] = [1 << 20, 1 << 20]
    files["huge_initializer"] = _graph(nodes, [huge, *inits[1:]])
    nodes, inits = _mlp_nodes()
    external = inits[0]
    external.ClearField("raw_data")
    external.ClearField("float_data")
    external.data_location = TensorProto.EXTERNAL
    external.external_data.add(key="location", value="/etc/passwd")
    files["external_data"] = _graph(nodes, inits)
    nodes, inits = _mlp_nodes()
    nodes.append(helper.make_node("Add", ["z", "z"], ["extra"], name="branch"))
    files["branch"] = _graph(nodes, inits)
    nodes, inits = _mlp_nodes()
    files["two_outputs"] = _graph(nodes + [helper.make_node("Tanh", ["action"], ["value"], name="v")], inits,
                                  outputs=("action", "value"))
    files["truncated_half"] = good[: len(good) // 2]
    files["truncated_tail"] = good[:-3]
    files["truncated_head"] = good[:40]
    files["empty"] = b""
    files["not_onnx"] = b"\x00\x01 not a protobuf \xff" * 50
    needles = {"unknown_op": "'act1' (Elu) is not supported", "dynamic_features": "dynamic size",
               "no_shape": "shape", "wrong_obs_size": "size 4 but the env's observation size is 3",
               "wrong_action_size": "size 2 but the env's action size is 1", "huge_initializer": "over the limit",
               "external_data": "outside the model's folder", "branch": "'branch' (Add)", "two_outputs": "2 outputs",
               "truncated_half": "ONNX", "truncated_tail": "ONNX", "truncated_head": "ONNX", "empty": "no ONNX graph",
               "not_onnx": "ONNX"}
    out = {}
    for name, data in files.items():
        path = root / f"{name}.onnx"
        path.write_bytes(data)
        out[name] = (path, needles[name])
    return out


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, str]]:
    return _bad_files(tmp_path_factory.mktemp("bad_onnx"))


BAD = ["unknown_op", "dynamic_features", "no_shape", "wrong_obs_size", "wrong_action_size", "huge_initializer",
       "external_data", "branch", "two_outputs", "truncated_half", "truncated_tail", "truncated_head", "empty",
       "not_onnx"]


@pytest.mark.parametrize("case", BAD)
def test_bad_onnx_file_exits_2_with_one_line_and_writes_nothing(tmp_path: Path, bad_files: Any, case: str) -> None:
    path, needle = bad_files[case]
    models = tmp_path / "models"
    result = invoke("import-policy", str(path), "--env", ENV, "--models", str(models))
    assert result.exit_code == 2, (result.exit_code, result.stderr, result.exception)
    assert result.stdout == ""
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("certify: error: "), result.stderr
    assert needle in lines[0], lines[0]
    assert not models.exists() or not any(models.iterdir())


def test_a_real_initializer_over_the_limit_is_refused(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The limit applies to the values a file holds, not only to what it declares."""
    source = tmp_path / "policy.onnx"
    source.write_bytes(torch_to_onnx(TorchPolicy("tanh", True, hidden=(32, 24)).eval(), torch.zeros(1, N), "obs",
                                     "action"))
    monkeypatch.setattr(onnx_policy, "MAX_INITIALIZER_ELEMENTS", 32 * 24 - 1)
    result = invoke("import-policy", str(source), "--env", ENV, "--models", str(tmp_path / "models"))
    assert result.exit_code == 2 and len(result.stderr.splitlines()) == 1
    assert "[24, 32], 768 values, over the limit of 767" in result.stderr
    assert not (tmp_path / "models").exists()


def test_arch_is_refused_for_onnx(tmp_path: Path) -> None:
    source = tmp_path / "policy.onnx"
    source.write_bytes(torch_to_onnx(TorchPolicy("tanh", True).eval(), torch.zeros(1, N), "obs", "action"))
    arch = tmp_path / "arch.json"
    arch.write_text("{}")
    result = invoke("import-policy", str(source), "--env", ENV, "--models", str(tmp_path / "m"), "--arch", str(arch))
    assert result.exit_code == 2 and "an ONNX graph carries its architecture" in result.stderr


@pytest.mark.parametrize("change,needle", [
    ("clip_inside_box", "inside the env's action box"),
    ("clip_hidden", "clips a hidden layer"),
    ("mixed_activations", "the hidden activations are mixed"),
    ("affine", "no hidden layer"),
    ("div_by_x", "divides a constant by the observation-dependent value"),
])
def test_graphs_the_policy_cannot_express_are_refused_naming_the_node(change: str, needle: str) -> None:
    nodes, inits = _mlp_nodes()
    extra = [onnx.numpy_helper.from_array(np.array(v, dtype=np.float32), k) for k, v in
             (("one", 1.0), ("mone", -1.0), ("lo", [-1.0]), ("hi", [1.0]))]
    if change == "clip_inside_box":
        nodes[-1].output[0] = "y"
        nodes.append(helper.make_node("Clip", ["y", "mone", "one"], ["action"], name="tight"))
    elif change == "clip_hidden":
        nodes[1].output[0] = "h2"
        nodes.insert(2, helper.make_node("Clip", ["h2", "mone", "one"], ["z"], name="relu6ish"))
        nodes[1].op_type = "Relu"
    elif change == "mixed_activations":
        rng = np.random.default_rng(1)
        inits += [onnx.numpy_helper.from_array(rng.normal(size=(8, 8)).astype(np.float32), "w_mid")]
        nodes[2].input[0] = "z2"
        nodes.insert(2, helper.make_node("Gemm", ["z", "w_mid"], ["h3"], name="mid", transB=1))
        nodes.insert(3, helper.make_node("Relu", ["h3"], ["z2"], name="act2"))
    elif change == "affine":
        nodes = [helper.make_node("Gemm", ["obs", "w2b"], ["action"], name="only", transB=1)]
        inits = [onnx.numpy_helper.from_array(np.ones((M, N), dtype=np.float32), "w2b")]
    elif change == "div_by_x":
        nodes[1] = helper.make_node("Div", ["one", "h"], ["z"], name="inverse")
    data = _graph(nodes, inits + extra)
    with pytest.raises(OnnxPolicyError, match=needle):
        policy_from_onnx_bytes(data, N, M, [LOW], [HIGH])


def test_the_documented_torch_export_imports_to_the_actors_actions(tmp_path: Path,
                                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """docs/import.md's `torch.onnx.export` example and its import command, run as printed."""
    section = (Path(__file__).resolve().parents[1] / "docs" / "import.md").read_text().split("## ONNX", 1)[1]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    command = section.split("```\ncertify ", 1)[1].split("\n```", 1)[0]
    monkeypatch.chdir(tmp_path)
    namespace: dict[str, Any] = {}
    torch.manual_seed(0)
    exec(compile(code, "docs/import.md", "exec"), namespace)  # noqa: S102 -- the project's own docs
    result = CliRunner().invoke(cli, command.split())
    assert result.exit_code == 0, result.stderr
    torch.manual_seed(0)
    actor = namespace["Actor"]().eval()
    expert = load_role(ENV, "expert", tmp_path / "runs" / "pendulum")
    obs = observations()
    with torch.no_grad():
        assert float((expert(obs) - actor(obs)).abs().max()) <= 1e-6
