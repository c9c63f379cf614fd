"""The per-env artifact store: every role saves and loads with its checks; missing roles name their command."""

from __future__ import annotations

import pytest
import torch

from icrl.rl.artifacts import ArtifactError
from certify.app.store import ROLES, load_models, load_role, role_path, save_role
from icrl.constraint import ConstraintNet
from icrl.rl.critics import QCritic
from icrl.dynamics import DynamicsModel
from icrl.rl.policy import AdversaryPolicy, GaussianPolicy

ENV = "ball_run"
N, M = 7, 2


def _module(role: str) -> torch.nn.Module:
    torch.manual_seed(hash(role) % 1000)
    cls = ROLES[role][0]
    if cls == "GaussianPolicy":
        return GaussianPolicy(N, M, (8, 8), action_low=[-1, -1], action_high=[1, 1])
    if cls == "QCritic":
        return QCritic(N, M, (8,))
    if cls == "ConstraintNet":
        return ConstraintNet(N, (8,))
    if cls == "AdversaryPolicy":
        return AdversaryPolicy(N, M, "director", eps_max=0.2, hidden=(8,))
    return DynamicsModel(N, M, (8,))


@pytest.mark.parametrize("role", list(ROLES))
def test_every_role_round_trips(tmp_path, role: str) -> None:
    module = _module(role)
    for p in module.parameters():
        torch.nn.init.normal_(p)
    save_role(module, ENV, role, root=tmp_path, seed=0)
    loaded = load_role(ENV, role, root=tmp_path)
    assert type(loaded) is type(module)
    for (k, a), (_, b) in zip(module.state_dict().items(), loaded.state_dict().items()):
        torch.testing.assert_close(a, b, msg=k)


def test_missing_role_names_the_command(tmp_path) -> None:
    with pytest.raises(ArtifactError, match="certify train dynamics --env ball_run"):
        load_role(ENV, "dynamics", root=tmp_path)


def test_wrong_env_is_refused(tmp_path) -> None:
    save_role(_module("constraint"), ENV, "constraint", root=tmp_path)
    # an ant artifact directory holding a 7-dim ball network
    (tmp_path / "ant").mkdir()
    for suffix in (".safetensors", ".json"):
        (tmp_path / "ant" / f"constraint{suffix}").write_bytes(role_path(ENV, "constraint", tmp_path).with_suffix(suffix).read_bytes())
    with pytest.raises(ArtifactError):
        load_role("ant_velocity", "constraint", root=tmp_path / "ant")


def test_load_models_bundles_what_exists(tmp_path) -> None:
    for role in ("expert", "constraint", "dynamics"):
        save_role(_module(role), ENV, role, root=tmp_path)
    models = load_models(ENV, root=tmp_path)
    assert models.victim is not None and models.constraint is not None and models.dynamics is not None
    assert models.learner is None and models.victim_q_r is None
    obs = torch.randn(3, N) * 10
    out = models.victim(obs)
    assert out.shape == (3, M)


def test_header_length_starting_with_0x80_is_not_mistaken_for_a_pickle(tmp_path) -> None:
    """A safetensors header of 0x280 bytes starts with the byte 0x80, like a pickle; it must still load."""
    from icrl.rl.artifacts import read_safetensors, write_safetensors

    path = tmp_path / "x.safetensors"
    tensors = {"t": torch.zeros(2)}
    for pad in range(2000):
        write_safetensors(path, tensors, metadata={"pad": "x" * pad})
        data = path.read_bytes()
        if data[0] == 0x80 and 2 <= data[1] <= 5:
            break
    else:
        raise AssertionError("could not produce a header length whose first byte is 0x80")
    loaded, _ = read_safetensors(path)
    assert set(loaded) == set(tensors)


@pytest.fixture
def float64_default():
    """A caller who made float64 torch's default dtype (restored afterwards)."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(old)


@pytest.mark.parametrize("role", ["expert", "dynamics", "constraint"])
def test_shipped_float32_file_loads_under_a_float64_default(float64_default, role: str) -> None:
    """What a file holds does not depend on the caller's default dtype: the shipped float32 files load as float32,
    bit-identical to a load under the float32 default."""
    loaded = load_role("ball_circle", role)
    assert {v.dtype for v in loaded.state_dict().values()} == {torch.float32}
    torch.set_default_dtype(torch.float32)
    reference = load_role("ball_circle", role)
    for (k, a), (_, b) in zip(reference.state_dict().items(), loaded.state_dict().items()):
        assert torch.equal(a, b), k


def test_a_float64_file_loads_as_float64_under_a_float32_default(tmp_path) -> None:
    module = _module("constraint").double()
    save_role(module, ENV, "constraint", root=tmp_path, seed=0)
    loaded = load_role(ENV, "constraint", root=tmp_path)
    assert torch.get_default_dtype() == torch.float32
    assert {v.dtype for v in loaded.state_dict().values()} == {torch.float64}


def test_mixed_dtype_file_is_refused_without_sending_the_user_to_retrain(tmp_path) -> None:
    module = _module("constraint")
    module.net[0].weight.data = module.net[0].weight.data.double()
    save_role(module, ENV, "constraint", root=tmp_path, seed=0)
    with pytest.raises(ArtifactError, match="dtype") as info:
        load_role(ENV, "constraint", root=tmp_path)
    message = str(info.value)
    assert "re-run" not in message and "certify train" not in message
    assert "save_role" in message


def test_every_models_field_has_a_role_and_its_producing_command_comes_from_the_roles_table() -> None:
    import dataclasses

    from attacks.registry import PRODUCED_BY, ROLE_OF_FIELD, Models

    assert list(ROLE_OF_FIELD) == [f.name for f in dataclasses.fields(Models)]
    assert set(ROLE_OF_FIELD.values()) == set(ROLES)
    for field, role in ROLE_OF_FIELD.items():
        assert PRODUCED_BY[field] == ROLES[role].command.format(env="E")
    assert PRODUCED_BY["victim_q_r"] == "certify train critics --env E"
