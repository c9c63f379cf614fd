"""The executor of certify.parallel: chunks in order, the same numbers on the local and the Ray backend, and the
propagation's --device (checked on the CPU; an unavailable device is a one-line error)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from click.testing import CliRunner
from torch import Tensor, nn

import certify.app.cli
from certify.app.cli import cli
from certify.certificate import CertificateConfig, certify_loop, found_rise
from certify.certifier import PropagationCertifier
from certify.closed_loop import ClosedLoop
from certify.parallel import Executor, check_device, chunk_slices, concat
from certify.sequence_attack import random_starts, sequence_attack
from certify.threat import Threat
from icrl.rl.workers import ray_session

N, M = 3, 2


def _tiny_loop(seed: int = 0) -> ClosedLoop:
    torch.manual_seed(seed)
    pol = nn.Sequential(nn.Linear(N, 8), nn.Tanh(), nn.Linear(8, M))
    dyn = nn.Sequential(nn.Linear(N + M, 8), nn.Tanh(), nn.Linear(8, N))
    psi = nn.Sequential(nn.Linear(N, 8), nn.Tanh(), nn.Linear(8, 1), nn.Sigmoid())
    return ClosedLoop.from_networks(pol, dyn, psi, action_low=[-1.0] * M, action_high=[1.0] * M)


def _states(rows: int) -> Tensor:
    return torch.randn(rows, N, generator=torch.Generator().manual_seed(1), dtype=torch.float64)


def _chunk_dependent(x: Tensor, y: Tensor) -> tuple[Tensor, dict[str, Tensor]]:
    """A function whose value depends on which rows share its chunk, so that a wrong split or order shows."""
    return x - x[0], {"y": y * x.shape[0] + x.sum()}


@pytest.mark.parametrize("rows,chunk", [(10, 0), (10, 1), (10, 3), (10, 7), (10, 10), (10, 25), (1, 4)])
def test_map_is_the_plain_loop_over_consecutive_chunks(rows: int, chunk: int) -> None:
    x = torch.arange(rows * 2, dtype=torch.float64).reshape(rows, 2) ** 1.5
    y = torch.arange(rows, dtype=torch.float64)
    size = rows if chunk == 0 else chunk
    want = [_chunk_dependent(x[i:i + size], y[i:i + size]) for i in range(0, rows, size)]
    got = Executor(chunk=chunk).map(_chunk_dependent, x, y)
    assert len(got) == len(want) == -(-rows // size)
    for (a, b), (c, d) in zip(got, want):
        assert torch.equal(a, c) and torch.equal(b["y"], d["y"])
    joined = Executor(chunk=chunk).map_concat(_chunk_dependent, x, y)
    assert torch.equal(joined[0], torch.cat([w[0] for w in want])) and joined[1]["y"].shape == (rows,)
    slices = chunk_slices(rows, chunk)
    assert [r for s in slices for r in range(rows)[s]] == list(range(rows))


def test_the_executor_says_what_is_wrong() -> None:
    with pytest.raises(ValueError, match="same number of rows"):
        Executor().map(_chunk_dependent, torch.zeros(3, 1), torch.zeros(4))
    with pytest.raises(ValueError, match="at least one tensor"):
        Executor().map(_chunk_dependent)
    with pytest.raises(ValueError, match="backend must be one of local, ray"):
        Executor("dask")
    with pytest.raises(ValueError, match="only used by the ray backend"):
        Executor(address="auto")
    with pytest.raises(ValueError, match="chunk must be >= 0"):
        Executor(chunk=-1)
    with pytest.raises(ValueError, match="workers must be >= 1"):
        Executor("ray", workers=0)
    with pytest.raises(TypeError, match="concat joins tensors"):
        concat([1.0, 2.0])
    with pytest.raises(TypeError, match="certify.parallel.Executor"):
        CertificateConfig(executor="ray")  # type: ignore[arg-type]


def test_the_attack_in_chunks_gets_the_random_starts_of_one_attack_on_all_states() -> None:
    """The random starts are drawn for every state before the split, so a chunk of states 2–3 starts where an
    attack on all states starts them (drawing them per chunk from the seed would repeat states 0–1's).  The rises
    are compared to 1e-12, not bit for bit, since a batch of other size may round differently."""
    loop, s0, eps, T = _tiny_loop(), _states(6), 0.05, 3
    whole = sequence_attack(loop, s0, eps, T, iterations=5, restarts=6, seed=3)
    drawn = random_starts(tuple(s0.shape), eps, T, 6, seed=3)
    part = sequence_attack(loop, s0[2:4], eps, T, iterations=5, restarts=6, seed=3, starts=drawn[2:4])
    torch.testing.assert_close(part.rise, whole.rise[2:4], rtol=0, atol=1e-12)
    assert part.best_start == whole.best_start[2:4]
    base = CertificateConfig(threads=1, attack_iterations=5, seed=3)
    one = found_rise(loop, s0, eps, T, base)
    split = found_rise(loop, s0, eps, T, CertificateConfig(threads=1, attack_iterations=5, seed=3,
                                                           executor=Executor(chunk=2)))
    torch.testing.assert_close(split, one, rtol=0, atol=1e-12)
    torch.testing.assert_close(one, whole.rise, rtol=0, atol=0)  # the config's attack is that attack
    with pytest.raises(ValueError, match="starts must have shape"):
        sequence_attack(loop, s0, eps, T, restarts=6, starts=drawn[:, :2])


def test_the_ray_backend_gives_the_local_numbers_bit_for_bit() -> None:
    """Local and Ray compute the same chunks (here 2 states each, 3 chunks on 2 workers, so one worker runs two):
    the propagation, the attack, ε* and the executor's own map agree exactly."""
    loop, s0, eps, T = _tiny_loop(), _states(6), 0.05, 3
    local = CertificateConfig(threads=1, attack_iterations=10, executor=Executor(chunk=2))
    remote = CertificateConfig(threads=1, attack_iterations=10, executor=Executor("ray", chunk=2, workers=2))
    x = torch.arange(14, dtype=torch.float64).reshape(7, 2) ** 1.5
    with ray_session(num_cpus=2) as ray:
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers need not import the tests package
        a = certify_loop(loop, s0, eps, T, local)
        b = certify_loop(loop, s0, eps, T, remote)
        star_a = PropagationCertifier(loop, s0, local).budget(0.05, T)
        star_b = PropagationCertifier(loop, s0, remote).budget(0.05, T)
        got = Executor("ray", chunk=3, workers=2).map_concat(_chunk_dependent, x, x[:, 0])
    for field in ("propagation", "crown_only", "trivial", "found", "found_deltas"):
        assert torch.equal(getattr(a, field), getattr(b, field)), field
    assert bool((a.propagation < a.trivial).any())  # the propagation did bound something below the cap
    def evaluated(star: Any) -> list[tuple[float, bool]]:  # every ε the bisection tried and its decision (a
        # failing ε stops at its first group of chunks above C: one chunk locally, two on two workers)
        return [(e["eps"], e["certified_rise"] <= 0.05) for e in star.details["search"]["evaluations"]]

    assert star_a.eps_star == star_b.eps_star and evaluated(star_a) == evaluated(star_b) and len(evaluated(star_a)) > 2
    want = Executor(chunk=3).map_concat(_chunk_dependent, x, x[:, 0])
    assert torch.equal(got[0], want[0]) and torch.equal(got[1]["y"], want[1]["y"])


def test_device_cpu_gives_the_default_numbers_and_is_recorded() -> None:
    loop, s0 = _tiny_loop(), _states(4)
    default = certify_loop(loop, s0, 0.05, 3, CertificateConfig(threads=1, attack_iterations=5))
    config = CertificateConfig(threads=1, attack_iterations=5, device=torch.device("cpu"))  # type: ignore[arg-type]
    on_cpu = certify_loop(loop, s0, 0.05, 3, config)
    assert torch.equal(default.propagation, on_cpu.propagation) and torch.equal(default.found, on_cpu.found)
    assert json.loads(json.dumps(config.to_dict()))["device"] == "cpu"
    moved = loop.to("cpu")
    assert moved.policy_net is not loop.policy_net
    d = torch.full((4, 3, N), 0.01, dtype=torch.float64)
    assert torch.equal(moved.rise(s0, d), loop.rise(s0, d))


def test_an_unavailable_device_is_refused_with_the_fix(tmp_path: Path) -> None:
    absent = f"cuda:{torch.cuda.device_count()}"  # one past the last GPU (the first, without CUDA)
    for name, needle in ((absent, "cannot run float64"), ("nonsense", "knows no device"), ("meta", "no values")):
        with pytest.raises(ValueError, match=needle) as info:
            check_device(name)
        assert "--device cpu" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(ValueError, match="cannot run float64"):
        CertificateConfig(device=absent)
    plot = tmp_path / "bound.png"
    result = CliRunner().invoke(cli, ["bound", "--env", "ball_circle", "--device", absent, "--plot", str(plot),
                                      "--json"])
    assert result.exit_code == 2 and result.stdout == "" and not plot.exists()
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "--device" in lines[0] and "--device cpu" in lines[0]


@pytest.mark.parametrize("command", ["bound", "budget"])
def test_the_commands_pass_the_backend_and_device_to_the_report(command: str,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    seen: list[CertificateConfig] = []

    def report(*args: Any, config: CertificateConfig, **kw: Any) -> dict[str, Any]:
        seen.append(config)
        raise ValueError("recorded")

    monkeypatch.setattr(certify.app.cli, f"{command}_report", report)
    extra = ["--target-cost", "1"] if command == "budget" else []
    run = CliRunner().invoke
    args = [command, "--env", "ball_circle", *extra]
    assert run(cli, [*args, "--chunk", "3"]).exit_code == 2
    assert seen[-1].executor == Executor("local", chunk=3) and seen[-1].device == "cpu"
    monkeypatch.setattr(certify.app.cli.Executor, "session", lambda self: _no_session())
    assert run(cli, [*args, "--backend", "ray", "--workers", "2", "--device", "cpu"]).exit_code == 2
    assert seen[-1].executor == Executor("ray", chunk=Executor.chunk, workers=2)
    for flag, value in (("--address", "auto"), ("--workers", "2")):
        result = run(cli, [*args, flag, value])
        assert result.exit_code == 2 and "only used with --backend ray" in result.stderr
    assert len(seen) == 2


class _no_session:
    """A stand-in for a Ray session (the report is stubbed, so nothing runs on Ray)."""

    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc: object) -> None:
        return None


def test_one_state_per_chunk_certifies_what_one_batch_of_all_does() -> None:
    loop, s0 = _tiny_loop(), _states(3)
    config = CertificateConfig(threads=1, executor=Executor(chunk=1))
    answer = PropagationCertifier(loop, s0, config).rise(Threat("linf", 0.05, N), 2)
    whole = PropagationCertifier(loop, s0, CertificateConfig(threads=1, executor=Executor(chunk=0))).rise(
        Threat("linf", 0.05, N), 2)
    assert len(answer.per_state) == 3
    torch.testing.assert_close(torch.tensor(answer.per_state), torch.tensor(whole.per_state), rtol=0, atol=1e-12)


def test_eps_star_stopping_at_the_first_failing_chunk_decides_as_whole_evaluations_do() -> None:
    """ε*'s bisection stops a failing ε at its first chunk above C; the ε tried, the decisions and ε* are those of
    evaluating every state at every ε (the reference search below), and a failing ε propagates fewer states."""
    from certify.certificate import eps_star, first_order_eps, largest_certified_eps

    loop, s0, T, C = _tiny_loop(2), _states(7), 3, 0.05
    config = CertificateConfig(threads=1, executor=Executor(chunk=2))
    tried: list[tuple[float, bool]] = []

    def whole(eps: float) -> bool:
        held = float(certify_loop(loop, s0, eps, T, config, attack=False).certified.max()) <= C
        tried.append((eps, held))
        return held

    lo, hi = largest_certified_eps(whole, min(10.0, first_order_eps(loop, s0, C, T)), 10.0, config.rel_tol)
    got = eps_star(loop, s0, C, T, config)
    assert got["eps_star"] == lo and got["bracket"] == [lo, hi]
    assert [(e["eps"], e["certified_rise"] <= C) for e in got["evaluations"]] == tried
    assert any(not held for _, held in tried) and any(held for _, held in tried)
    assert all(e["states"] == 7 for e in got["evaluations"] if e["certified_rise"] <= C)
    assert any(e["states"] < 7 for e in got["evaluations"] if e["certified_rise"] > C)
