"""Every command refuses bad input before doing any work: one line on stderr, exit status 2, nothing else.

One table of cases across every command, run in one process with click's runner.  Each case must fail in
validation (an option's callback, or the up-front checks of paths and model files), so none of them runs a
rollout, a solver or a training step; and each must leave the file system as it found it.  The working
directory is the test's own empty folder, so a command that wrote its default ``runs/<env>`` would be caught.

Hostile inputs are rows too: envs that break the safe-env contract (``tests/hostile_envs.py``: raising in their
constructor, ``reset`` or ``step``, non-finite observations, rewards or costs), a profile's non-integer episode
length, JSON files and option values nested past the depth limit, an oversized or truncated zip, an array where a
normalisation file holds a number, horizons longer than an episode, and models of another env.
"""

from __future__ import annotations

import io
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from certify.app.store import models_dir
from certify.app.cli import cli

ENV = "ball_run"
#: The module of the contract-breaking envs (``--env tests.hostile_envs:Class``).
HOSTILE = "tests.hostile_envs"
#: JSON nested far past ``envs.jsonfile.MAX_JSON_DEPTH`` (a plain ``json.loads`` would end in RecursionError).
DEEP_JSON = "[" * 100_000 + "]" * 100_000


@pytest.fixture(scope="module")
def folders(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Model folders: good copies of the shipped Ball-Run models, and copies with one broken file each."""
    root = tmp_path_factory.mktemp("bad_input")
    shipped = models_dir(ENV)
    out: dict[str, Path] = {"empty": root / "empty", "file": root / "a_file"}
    out["empty"].mkdir()
    out["file"].write_text("not a folder\n")

    def copy(name: str) -> Path:
        dest = root / name
        shutil.copytree(shipped, dest)
        return dest

    out["good"] = copy("good")
    out["trunc_dyn"] = copy("trunc_dyn")  # the dynamics file cut in half
    data = (out["trunc_dyn"] / "dynamics.safetensors").read_bytes()
    (out["trunc_dyn"] / "dynamics.safetensors").write_bytes(data[: len(data) // 2])
    out["trunc_expert"] = copy("trunc_expert")
    data = (out["trunc_expert"] / "expert.safetensors").read_bytes()
    (out["trunc_expert"] / "expert.safetensors").write_bytes(data[: len(data) // 2])
    out["flipped_psi"] = copy("flipped_psi")  # same size, one weight byte changed: the checksum must catch it
    data = bytearray((out["flipped_psi"] / "constraint.safetensors").read_bytes())
    data[-5] ^= 0xFF
    (out["flipped_psi"] / "constraint.safetensors").write_bytes(bytes(data))
    out["other_env"] = root / "other_env"  # Ant-Velocity's models where Ball-Run's are expected
    shutil.copytree(models_dir("ant_velocity"), out["other_env"])
    out["no_learner"] = copy("no_learner")
    for suffix in (".safetensors", ".json"):
        (out["no_learner"] / f"learner{suffix}").unlink()
    out["trunc_expert_file"] = out["trunc_expert"] / "expert.safetensors"
    for role, name in (("dynamics", "foreign_dyn"), ("learner", "foreign_learner")):  # one file of Ball-Circle's
        out[name] = copy(name)
        for suffix in (".safetensors", ".json"):
            shutil.copyfile(models_dir("ball_circle") / f"{role}{suffix}", out[name] / f"{role}{suffix}")
    out["expert_file"] = out["good"] / "expert.safetensors"
    out["half_profile"] = root / "half_profile.json"
    out["half_profile"].write_text('{"max_episode_steps": 20.5}\n')
    out["deep_json"] = root / "deep.json"
    out["deep_json"].write_text(DEEP_JSON)
    out["deep_object"] = root / "deep_object.json"
    out["deep_object"].write_text('{"mean": ' + '{"a": ' * 200 + "0" + "}" * 201)
    out["big_zip"] = root / "big.zip"  # a 'data' member inflating past its 16 MiB limit, from a ~20 KiB file
    out["big_zip"].write_bytes(_zip({"data": b"0" * (17 * 1024 * 1024), "policy.pth": b"x"}))
    whole = _zip({"data": b'{"policy_class": 1}' * 500, "policy.pth": bytes(range(256)) * 40})
    out["cut_zip"] = root / "cut.zip"  # an SB3-like zip cut in half
    out["cut_zip"].write_bytes(whole[: len(whole) // 2])
    out["array_eps"] = root / "array_eps.npz"  # VecNormalize statistics with epsilon saved as an array
    np.savez(out["array_eps"], mean=np.zeros(7), var=np.ones(7), epsilon=np.ones(7))
    out["array_clip"] = root / "array_clip.json"
    out["array_clip"].write_text('{"mean": [0, 0, 0, 0, 0, 0, 0], "var": [1, 1, 1, 1, 1, 1, 1], "clip": [5, 5]}')
    return out


def _zip(members: dict[str, bytes]) -> bytes:
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return buffer.getvalue()


#: (command line with {folder} placeholders, a phrase the one error line must contain)
CASES: list[tuple[str, str]] = [
    # envs
    ("envs extra", "unexpected extra argument"),
    # evaluate
    (f"evaluate --env {ENV} --seed -1", "'--seed'"),
    (f"evaluate --env {ENV} --episodes 0", "'--episodes'"),
    ("evaluate --env nope", "unknown env"),
    (f"evaluate --env {ENV} --models {{empty}}/missing", "does not exist"),
    (f"evaluate --env {ENV} --models {{file}}", "is a file, not a folder"),
    (f"evaluate --env {ENV} --policy learner --models {{no_learner}}", "certify train icrl"),
    (f"evaluate --env {ENV} --models {{other_env}}", "ant_velocity"),
    (f"evaluate --env {ENV} --policy boss", "'--policy'"),
    # collect
    (f"collect --env {ENV} --out {{file}}/sub", "is a file, not a folder"),
    (f"collect --env {ENV} --out {{file}}", "is a file"),
    (f"collect --env {ENV} --seed -3", "'--seed'"),
    (f"collect --env {ENV} --models {{trunc_expert}}", "expert.safetensors"),
    (f"collect --env {ENV} --episodes -1", "'--episodes'"),
    # train expert
    (f"train expert --env {ENV} --steps 0", "'--steps'"),
    (f"train expert --env {ENV} --seed -1", "'--seed'"),
    (f"train expert --env {ENV} --cost-target nan", "'--cost-target'"),
    (f"train expert --env {ENV} --cost-target -1", "'--cost-target'"),
    (f"train expert --env {ENV} --init-policy {{empty}}/none.safetensors", "'--init-policy'"),
    (f"train expert --env {ENV} --init-policy {{trunc_expert_file}}", "expert.safetensors"),
    (f"train expert --env {ENV} --out {{file}}/run", "is a file, not a folder"),
    (f"train expert --env {ENV} --train-env-kwargs [1]", "'--train-env-kwargs'"),
    ("train expert --env " + ENV + """ --train-env-kwargs '{{"bogus": 1}}'""", "bogus"),
    # train critics
    (f"train critics --env {ENV} --updates 0", "'--updates'"),
    (f"train critics --env {ENV} --models {{trunc_expert}}", "expert.safetensors"),
    (f"train critics --env {ENV} --out {{file}}/x", "is a file, not a folder"),
    # train dynamics
    (f"train dynamics --env {ENV} --out {{empty}}", "certify collect"),
    (f"train dynamics --env {ENV} --epochs 0", "'--epochs'"),
    (f"train dynamics --env {ENV} --seed -7", "'--seed'"),
    (f"train dynamics --env {ENV} --bound-penalty -0.1", "'--bound-penalty'"),
    (f"train dynamics --env {ENV} --bound-penalty nan", "'--bound-penalty'"),
    (f"train dynamics --env {ENV} --bound-radius 0", "'--bound-radius'"),
    (f"train dynamics --env {ENV} --bound-radius inf", "'--bound-radius'"),
    # train icrl
    (f"train icrl --env {ENV} --psi-features 0,99", "--psi-features"),
    (f"train icrl --env {ENV} --psi-features x,y", "--psi-features"),
    (f"train icrl --env {ENV} --psi-l2 -1", "'--psi-l2'"),
    (f"train icrl --env {ENV} --psi-grad-penalty inf", "'--psi-grad-penalty'"),
    (f"train icrl --env {ENV} --learner-ppo [1]", "--learner-ppo"),
    ("train icrl --env " + ENV + """ --learner-ppo '{{"bogus": 1}}'""", "unknown config key(s)"),
    (f"train icrl --env {ENV} --explorer-steps -5", "'--explorer-steps'"),
    (f"train icrl --env {ENV} --out {{empty}}", "certify collect"),
    # icrl-report
    (f"icrl-report --env {ENV} --episodes 0", "'--episodes'"),
    (f"icrl-report --env {ENV} --models {{trunc_dyn}}", "dynamics.safetensors"),
    # attack
    (f"attack --env {ENV} --method pgd --eps nan", "'--eps'"),
    (f"attack --env {ENV} --method pgd --eps -0.1", "'--eps'"),
    (f"attack --env {ENV} --method pgd --eps 0.1 --kappa inf", "'--kappa'"),
    (f"attack --env {ENV} --method pgd --eps 0.1 --seed -1", "'--seed'"),
    (f"attack --env {ENV} --method icrl --eps 0.1 --models {{empty}}", "certify train"),
    (f"attack --env {ENV} --method icrl --eps 0.1 --models {{trunc_dyn}}", "dynamics.safetensors"),
    (f"attack --env {ENV} --method nope --eps 0.1", "'--method'"),
    (f"attack --env {ENV} --method pgd --eps 1e308", "'--eps'"),
    (f"attack --env {ENV} --method pgd --eps 2e6", "'--eps'"),
    (f"attack --env {ENV} --method pgd --eps 0.1 --iters 0", "'--iters'"),
    (f"attack --env {ENV} --method icrl --eps 0.1 --lookahead 0", "'--lookahead'"),
    (f"attack --env {ENV} --method icrl --eps 0.1 --horizon 2", "--horizon"),
    (f"attack --env {ENV} --method pgd --eps 0.1 --steps 5", "--steps"),
    # sweep
    (f"sweep --env {ENV} --eps ,", "'--eps'"),
    (f"sweep --env {ENV} --methods ,", "'--methods'"),
    (f"sweep --env {ENV} --methods pgd,foo", "foo"),
    (f"sweep --env {ENV} --out {{file}}/sub", "is a file, not a folder"),
    (f"sweep --env {ENV} --address 1.2.3.4:6379", "--address"),
    (f"sweep --env {ENV} --kappa 0", "'--kappa'"),
    (f"sweep --env {ENV} --seed -1", "'--seed'"),
    (f"sweep --env {ENV} --iters 0", "'--iters'"),
    (f"sweep --env {ENV} --steps 5", "--steps"),
    (f"sweep --env {ENV} --models {{flipped_psi}}", "constraint.safetensors"),
    # lipschitz
    (f"lipschitz --env {ENV} --models {{trunc_dyn}}", "dynamics.safetensors"),
    (f"lipschitz --env {ENV} --states 0", "'--states'"),
    (f"lipschitz --env {ENV} --seed -1", "'--seed'"),
    # bound
    (f"bound --env {ENV} --eps , --json", "'--eps'"),
    (f"bound --env {ENV} --eps ' '", "'--eps'"),
    (f"bound --env {ENV} --eps ''", "'--eps'"),
    (f"bound --env {ENV} --eps 0.1,,0.2", "'--eps'"),
    (f"bound --env {ENV} --eps abc", "'--eps'"),
    (f"bound --env {ENV} --eps 0.1,inf", "'--eps'"),
    (f"bound --env {ENV} --eps 0.1,1e308", "'--eps'"),
    (f"bound --env {ENV} --horizon 0", "'--horizon'"),
    (f"bound --env {ENV} --cap-fraction 0", "'--cap-fraction'"),
    (f"bound --env {ENV} --cap-fraction 1.5", "'--cap-fraction'"),
    (f"bound --env {ENV} --seed -1", "'--seed'"),
    (f"bound --env {ENV} --models {{flipped_psi}}", "constraint.safetensors"),
    (f"bound --env {ENV} --upper-bound magic", "'--upper-bound'"),
    # budget
    (f"budget --env {ENV} --target-cost 0", "'--target-cost'"),
    (f"budget --env {ENV} --target-cost nan", "'--target-cost'"),
    (f"budget --env {ENV} --target-cost 1 --seed -1", "'--seed'"),
    (f"budget --env {ENV} --target-cost 1 --models {{trunc_dyn}}", "dynamics.safetensors"),
    # check
    (f"check --env {ENV} --eta nan", "'--eta'"),
    (f"check --env {ENV} --eta 1", "'--eta'"),
    (f"check --env {ENV} --eps ''", "'--eps'"),
    (f"check --env {ENV} --models {{trunc_dyn}}", "dynamics.safetensors"),
    (f"check --env {ENV} --models {{no_learner}}", "certify train icrl"),
    (f"check --env {ENV} --eps 1e308", "'--eps'"),
    # horizons longer than an episode (Ball-Run's is 250 steps)
    (f"bound --env {ENV} --horizon 10000", "--horizon"),
    (f"bound --env {ENV} --horizon 5,251", "at most 250"),
    (f"budget --env {ENV} --target-cost 1 --horizon 10000", "--horizon"),
    (f"check --env {ENV} --horizon 251", "max_episode_steps"),
    # models of another env (Ball-Circle's, whose observations are as wide): the hint names the role's command
    (f"bound --env {ENV} --models {{foreign_dyn}}", f"certify train dynamics --env {ENV}"),
    (f"budget --env {ENV} --target-cost 1 --models {{foreign_dyn}}", "'ball_circle'"),
    (f"evaluate --env {ENV} --policy learner --models {{foreign_learner}}", f"certify train icrl --env {ENV}"),
    # envs that break the contract, found by the probe reset and step before any work
    (f"evaluate --env {HOSTILE}:RaisesInInit", "RuntimeError in its constructor"),
    (f"train expert --env {HOSTILE}:KeyErrorInInit", "KeyError in its constructor: 'robot_model'"),
    (f"collect --env {HOSTILE}:RaisesInReset", "RuntimeError in reset"),
    (f"attack --env {HOSTILE}:RaisesInStep --method pgd --eps 0.1", "ValueError in step"),
    (f"evaluate --env {HOSTILE}:NanObservationAtReset", "an observation at reset with 1 non-finite"),
    (f"bound --env {HOSTILE}:InfObservationAtStep", "an observation at step with 1 non-finite"),
    (f"train dynamics --env {HOSTILE}:NanReward", "a reward with 1 non-finite"),
    (f"sweep --env {HOSTILE}:InfCost", "info['cost'] = inf"),
    # profiles: values held to their meaning, and JSON bounded
    (f"evaluate --env {HOSTILE}:Fine --profile {{half_profile}}", "max_episode_steps must be an integer"),
    (f"evaluate --env {HOSTILE}:Fine --profile {{deep_json}}", "deep.json nests deeper than the limit of 64"),
    (f"evaluate --env {HOSTILE}:Fine --profile {{deep_object}}", "deep_object.json nests deeper"),
    # JSON option values bounded like JSON files
    (f"train icrl --env {ENV} --learner-ppo {'[' * 100 + ']' * 100}", "'--learner-ppo': the value nests deeper"),
    (f"train expert --env {ENV} --train-env-kwargs {'[' * 100 + ']' * 100}",
     "'--train-env-kwargs': the value nests deeper"),
    # import-policy: bounded reads, truncation told as such, every value where the file says it is
    (f"import-policy {{big_zip}} --env {ENV} --models {{empty}}/m", "over the limit of 16777216 bytes"),
    (f"import-policy {{cut_zip}} --env {ENV} --models {{empty}}/m", "truncated"),
    (f"import-policy {{expert_file}} --env {ENV} --models {{empty}}/m --arch {{deep_json}}", "nests deeper"),
    (f"import-policy {{expert_file}} --env {ENV} --models {{empty}}/m --arch {{deep_object}}", "deep_object.json"),
    (f"import-policy {{cut_zip}} --env {ENV} --models {{empty}}/m --obs-norm {{deep_json}}", "deep.json nests"),
    (f"import-policy {{cut_zip}} --env {ENV} --models {{empty}}/m --obs-norm {{array_eps}}",
     "array_eps.npz: epsilon must be a single number"),
    (f"import-policy {{cut_zip}} --env {ENV} --models {{empty}}/m --obs-norm {{array_clip}}",
     "array_clip.json: clip must be a single number"),
]


def _listing(*roots: Path) -> list[str]:
    return sorted(str(p) for root in roots for p in root.rglob("*"))


@pytest.mark.parametrize(("line", "needle"), CASES, ids=[c[0][:90] for c in CASES])
def test_bad_input_is_one_line_exit_2_and_writes_nothing(line: str, needle: str, folders: dict[str, Path],
                                                         tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import shlex

    args = shlex.split(line.format(**{k: str(v) for k, v in folders.items()}))
    monkeypatch.chdir(tmp_path)
    model_root = folders["good"].parent
    before = _listing(tmp_path, model_root)
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 2, (result.exit_code, result.stderr, result.exception)
    assert result.stdout == "", result.stdout
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("certify: error: "), result.stderr
    assert "Traceback" not in result.stderr
    assert needle in lines[0], lines[0]
    assert _listing(tmp_path, model_root) == before


def test_there_are_enough_cases_and_every_command_has_some() -> None:
    assert len(CASES) >= 40
    commands = {" ".join(c[0].split()[:2]) if c[0].startswith("train") else c[0].split()[0] for c in CASES}
    expected = {"envs", "evaluate", "collect", "train expert", "train critics", "train dynamics", "train icrl",
                "icrl-report", "attack", "sweep", "lipschitz", "bound", "budget", "check", "import-policy"}
    assert expected <= commands, expected - commands


def test_an_internal_error_keeps_its_traceback_and_exit_1(monkeypatch: pytest.MonkeyPatch) -> None:
    """A bug is not dressed up as a user error: it propagates (the runner records it) with exit status 1."""
    import certify.app.cli

    def broken(*_args: object, **_kwargs: object) -> None:
        raise KeyError("a bug")

    monkeypatch.setattr(certify.app.cli, "evaluate_policy", broken)
    result = CliRunner().invoke(cli, ["evaluate", "--env", ENV, "--episodes", "1"])
    assert result.exit_code == 1
    assert isinstance(result.exception, KeyError)


def test_a_dependency_error_at_the_boundary_is_one_line(monkeypatch: pytest.MonkeyPatch) -> None:
    """gymnasium's own error (as a negative seed used to raise) becomes one line with exit status 2."""
    import gymnasium

    import certify.app.cli

    def raises(*_args: object, **_kwargs: object) -> None:
        raise gymnasium.error.Error("Seed must be greater or equal to zero")

    monkeypatch.setattr(certify.app.cli, "evaluate_policy", raises)
    result = CliRunner().invoke(cli, ["evaluate", "--env", ENV, "--episodes", "1"])
    assert result.exit_code == 2 and result.stdout == ""
    assert result.stderr.splitlines() == ["certify: error: gymnasium: Seed must be greater or equal to zero"]
