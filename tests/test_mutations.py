"""Hostile files: random mutations of a valid SB3 zip (to ``certify import-policy``) and of a valid artifact card
(to the loader) end in success with the original model, or in one user error line; never a traceback, never a
write.

The mutations: truncation, bit flips of the raw bytes, and, inside a well-formed file, edits of one member or key:
bit flips and truncation of the member, a tensor of ``policy.pth`` scaled by NaN, ∞ or a huge factor, a member or
value inflated past its size limit or nested past the JSON depth limit. Everything runs in-process (click's runner
for the import, :func:`certify.app.store.load_role` for the load) so that each format gets ≥ 500 examples within a
minute.
"""

from __future__ import annotations

import io
import os
import json
import shutil
import uuid
import zipfile
from pathlib import Path
from typing import Any

import pytest
import torch
from click.testing import CliRunner
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from certify.app.cli import _one_line, _user_error_types, cli
from certify.app.store import load_role, models_dir

sb3 = pytest.importorskip("stable_baselines3")

ENV = "examples.pendulum_cost:PendulumWithCost"
CARD_ENV = "ball_run"
EXAMPLES = int(os.environ.get("MUTATION_EXAMPLES", "500"))
_SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                     suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                            HealthCheck.function_scoped_fixture])


def _zip(members: dict[str, bytes]) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return out.getvalue()


def _flip(data: bytes, positions: list[int]) -> bytes:
    buf = bytearray(data)
    for p in positions:
        if buf:
            buf[p % len(buf)] ^= 1 << (p % 8)
    return bytes(buf)


@pytest.fixture(scope="module")
def sb3_source(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A PPO model (untrained: its weights are SB3's initial ones) saved as a zip, its members, and the expert it
    imports to."""
    root = tmp_path_factory.mktemp("mutations_sb3")
    model = sb3.PPO("MlpPolicy", "Pendulum-v1", n_steps=64, batch_size=64, seed=0, device="cpu",
                    policy_kwargs={"net_arch": [16, 16]})
    model.save(root / "ppo.zip")
    raw = (root / "ppo.zip").read_bytes()
    with zipfile.ZipFile(io.BytesIO(raw)) as archive:
        members = {n: archive.read(n) for n in archive.namelist()}
    result = CliRunner().invoke(cli, ["import-policy", str(root / "ppo.zip"), "--env", ENV, "--models",
                                      str(root / "reference")])
    assert result.exit_code == 0, result.stderr
    reference = {k: v.clone() for k, v in load_role(ENV, "expert", root / "reference").state_dict().items()}
    state = torch.load(io.BytesIO(members["policy.pth"]), weights_only=True)
    return {"root": root, "raw": raw, "members": members, "state": state, "reference": reference}


def _sb3_mutation(data: st.DataObject, source: dict[str, Any]) -> bytes:
    raw, members = source["raw"], source["members"]
    kind = data.draw(st.sampled_from(["truncate", "flip", "member_flip", "member_truncate", "tensor", "oversized",
                                      "nested", "drop"]))
    if kind == "truncate":
        return raw[: data.draw(st.integers(0, len(raw) - 1))]
    if kind == "flip":
        return _flip(raw, data.draw(st.lists(st.integers(0, 8 * len(raw)), min_size=1, max_size=8)))
    name = data.draw(st.sampled_from(sorted(members)))
    edited = dict(members)
    if kind == "member_flip":
        edited[name] = _flip(members[name], data.draw(st.lists(st.integers(0, 8 * len(members[name]) + 7),
                                                              min_size=1, max_size=4)))
    elif kind == "member_truncate":
        edited[name] = members[name][: data.draw(st.integers(0, max(0, len(members[name]) - 1)))]
    elif kind == "tensor":
        state = dict(source["state"])
        key = data.draw(st.sampled_from(sorted(state)))
        # NaN, ±inf, or a magnitude over the gain limit (a finite rescaling within it is another valid model)
        factor = data.draw(st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e38, 1e34, 1.0]))
        state[key] = state[key] * factor
        buf = io.BytesIO()
        torch.save(state, buf)
        edited["policy.pth"] = buf.getvalue()
    elif kind == "oversized":
        edited[data.draw(st.sampled_from(["data", "_stable_baselines3_version"]))] = b" " * (17 * 1024 * 1024)
    elif kind == "nested":
        depth = data.draw(st.sampled_from([65, 1000, 100_000]))
        edited["data"] = b"[" * depth + b"]" * depth
    else:
        del edited[name]
    return _zip(edited)


def _assert_one_line(exit_code: int, stderr: str, what: str) -> None:
    lines = stderr.splitlines()
    assert exit_code == 2, (what, exit_code, stderr)
    assert len(lines) == 1 and lines[0].startswith("certify: error: "), (what, stderr)
    assert "Traceback" not in stderr


def test_mutated_sb3_zips_import_as_the_original_or_fail_in_one_line(sb3_source: dict[str, Any]) -> None:
    root: Path = sb3_source["root"]
    outcomes: dict[str, int] = {"imported": 0, "refused": 0}

    @_SETTINGS
    @given(data=st.data())
    def run(data: st.DataObject) -> None:
        case = root / uuid.uuid4().hex
        case.mkdir()
        source = case / "policy.zip"
        source.write_bytes(_sb3_mutation(data, sb3_source))
        models = case / "models"
        result = CliRunner().invoke(cli, ["import-policy", str(source), "--env", ENV, "--models", str(models)])
        if result.exit_code == 0:
            got = load_role(ENV, "expert", models).state_dict()
            assert set(got) == set(sb3_source["reference"])
            assert all(torch.equal(got[k], v) for k, v in sb3_source["reference"].items())
            outcomes["imported"] += 1
        else:
            assert not isinstance(result.exception, AssertionError)
            _assert_one_line(result.exit_code, result.stderr, "import")
            assert not models.exists(), list(models.rglob("*"))
            outcomes["refused"] += 1
        shutil.rmtree(case)

    run()
    assert sum(outcomes.values()) >= EXAMPLES and outcomes["refused"] > 0, outcomes


@pytest.fixture(scope="module")
def card_source(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The shipped Ball-Run expert: its weights, its card's text, and the policy it loads to."""
    root = tmp_path_factory.mktemp("mutations_card")
    shutil.copy(models_dir(CARD_ENV) / "expert.safetensors", root / "expert.safetensors")
    text = (models_dir(CARD_ENV) / "expert.json").read_bytes()
    reference = {k: v.clone() for k, v in load_role(CARD_ENV, "expert").state_dict().items()}
    return {"root": root, "text": text, "card": json.loads(text), "reference": reference}


_JSON = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                     lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
                     max_leaves=8)


def _card_mutation(data: st.DataObject, source: dict[str, Any]) -> bytes:
    text, card = source["text"], source["card"]
    kind = data.draw(st.sampled_from(["truncate", "flip", "value", "drop", "nested", "oversized", "arch_value"]))
    if kind == "truncate":
        return text[: data.draw(st.integers(0, len(text) - 1))]
    if kind == "flip":
        return _flip(text, data.draw(st.lists(st.integers(0, 8 * len(text)), min_size=1, max_size=8)))
    edited = json.loads(text)
    key = data.draw(st.sampled_from(sorted(card)))
    if kind == "value":
        edited[key] = data.draw(_JSON)
    elif kind == "drop":
        del edited[key]
    elif kind == "arch_value":
        arch_key = data.draw(st.sampled_from(sorted(card["architecture"])))
        edited["architecture"][arch_key] = data.draw(_JSON)
    elif kind == "nested":
        depth = data.draw(st.sampled_from([65, 1000, 100_000]))
        return json.dumps({**edited, key: "@nest@"}).replace('"@nest@"', "[" * depth + "]" * depth).encode()
    else:  # oversized: padded past the JSON size limit by run() (a sparse file, nothing held in memory)
        return b""
    return json.dumps(edited, allow_nan=True).encode()


def test_mutated_cards_load_as_the_original_or_fail_in_one_line(card_source: dict[str, Any]) -> None:
    root: Path = card_source["root"]
    outcomes: dict[str, int] = {"loaded": 0, "refused": 0}
    before = (root / "expert.safetensors").read_bytes()

    @_SETTINGS
    @given(data=st.data())
    def run(data: st.DataObject) -> None:
        payload = _card_mutation(data, card_source)
        with (root / "expert.json").open("wb") as fh:
            fh.write(payload or card_source["text"])
            if not payload:
                fh.truncate(17 * 1024 * 1024)
        try:
            policy = load_role(CARD_ENV, "expert", root)
        except _user_error_types() as exc:  # what the CLI turns into one line and exit status 2
            line = _one_line(exc)
            assert line and "\n" not in line, line
            outcomes["refused"] += 1
        else:
            got = policy.state_dict()
            assert set(got) == set(card_source["reference"])
            assert all(torch.equal(got[k], v) for k, v in card_source["reference"].items())
            outcomes["loaded"] += 1

    run()
    assert (root / "expert.safetensors").read_bytes() == before
    assert sorted(p.name for p in root.iterdir()) == ["expert.json", "expert.safetensors"]
    assert sum(outcomes.values()) >= EXAMPLES and outcomes["refused"] > 0, outcomes
