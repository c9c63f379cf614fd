"""The ``certify`` command line.

Every command validates its input before it writes anything; a user error ends with a one-line message on
stderr that names the problem and the fix, and exit status 2.
"""

from __future__ import annotations

import json
import math
import shlex
import sys
from pathlib import Path
from collections.abc import Callable
from typing import Any, NoReturn

import click

import envs as envs_pkg
from attacks.registry import attack_names
from certify.artifacts import ArtifactError

__all__ = ["cli", "main"]


class UserError(click.ClickException):
    """A problem with the user's input or files: one line on stderr, exit status 2."""

    exit_code = 2

    def show(self, file: Any = None) -> None:
        click.echo(f"certify: error: {self.format_message()}", err=True)


#: Exceptions that mean "the input is wrong", turned into :class:`UserError` at the CLI boundary.
_USER_ERRORS: tuple[type[BaseException], ...] = (envs_pkg.UnknownEnvError, ValueError, FileNotFoundError, ArtifactError)


class _Group(click.Group):
    def main(self, *args: Any, standalone_mode: bool = True, **kwargs: Any) -> Any:
        """Run the CLI; every usage or input error is one line on stderr and exit status 2."""
        if not standalone_mode:
            return super().main(*args, standalone_mode=False, **kwargs)
        try:
            code = super().main(*args, standalone_mode=False, **kwargs)
        except click.exceptions.UsageError as exc:
            click.echo(f"certify: error: {exc.format_message()}", err=True)
            sys.exit(2)
        except click.ClickException as exc:
            exc.show()
            sys.exit(exc.exit_code)
        except click.exceptions.Abort:
            click.echo("certify: aborted", err=True)
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)

    def invoke(self, ctx: click.Context) -> Any:
        try:
            return super().invoke(ctx)
        except click.ClickException:
            raise
        except _USER_ERRORS as exc:
            message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise UserError(message) from None


def _env_option(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--env NAME``: validated against the registry before the command runs."""

    def check(_ctx: click.Context, _param: click.Parameter, value: str | None) -> str | None:
        if value is None:
            return None
        try:
            return envs_pkg.get_spec(value).name
        except envs_pkg.UnknownEnvError as exc:
            raise click.BadParameter(str(exc)) from None

    return click.option("--env", "env", required=True, callback=check, help="Environment short name or gym id.")(
        func
    )


def _emit_json(payload: Any) -> None:
    click.echo(json.dumps(payload, indent=2, sort_keys=False))


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="saferl-certify")
def cli() -> None:
    """Find and certify the safety vulnerabilities of safe-RL policies under observation perturbations."""
    import torch

    torch.set_num_threads(1)  # small MLPs: one thread is fastest, and runs often share a 2-core machine


@cli.command("envs")
@click.option("--json", "as_json", is_flag=True, help="Print the table as JSON.")
def envs_command(as_json: bool) -> None:
    """List the environments: id, gymnasium id, dimensions, episode length, cost limit, constraint."""
    rows = [spec.as_dict() for spec in envs_pkg.REGISTRY.values()]
    for row in rows:
        row.pop("entry_point")
    if as_json:
        _emit_json(rows)
        return
    headers = ["id", "gymnasium id", "obs", "act", "episode", "cost limit", "constraint (cost 1 when true)"]
    keys = ["name", "gym_id", "obs_dim", "act_dim", "max_episode_steps", "cost_limit", "constraint"]
    table = [[str(row[k]) if not isinstance(row[k], float) else f"{row[k]:g}" for k in keys] for row in rows]
    click.echo(format_table(headers, table))


def format_table(headers: list[str], rows: list[list[str]]) -> str:
    """Format a plain-text table with a header rule (columns padded to their widest cell)."""
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]
    line = lambda cells: "  ".join(c.ljust(w) for c, w in zip(cells, widths)).rstrip()  # noqa: E731
    return "\n".join([line(headers), line(["-" * w for w in widths]), *(line(r) for r in rows)])


# -- shared options ----------------------------------------------------------------------------------------------
def _common(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--seed``, ``--models``, ``--json`` shared by the model-reading commands."""
    func = click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")(func)
    func = click.option(
        "--models", type=click.Path(file_okay=False), default=None,
        help="Folder of trained models (<role>.safetensors); default: the models shipped for the env.",
    )(func)
    func = click.option("--seed", type=int, default=0, show_default=True, help="The one seed of the run.")(func)
    return func


def _sdp_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--sdp`` and ``--strict-sdp`` of the certifying commands."""
    from certify.analysis import SDP_METHODS

    func = click.option("--strict-sdp", is_flag=True,
                        help="Fail if an SDP certificate cannot be verified, instead of using the product bound.")(func)
    func = click.option("--sdp", type=click.Choice(SDP_METHODS), default="fast", show_default=True,
                        help="Upper-bound method of the certified constants.")(func)
    return func


def _out_option(func: Callable[..., Any]) -> Callable[..., Any]:
    return click.option(
        "--out", type=click.Path(file_okay=False), default=None, help="Output folder; default runs/<env>."
    )(func)


def _positive(_ctx: click.Context, param: click.Parameter, value: int | None) -> int | None:
    if value is not None and value < 1:
        raise click.BadParameter(f"must be >= 1, got {value}", param=param)
    return value


def _finite_eps(_ctx: click.Context, param: click.Parameter, value: Any) -> Any:
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if v is not None and (not math.isfinite(v) or v < 0):
            raise click.BadParameter(f"eps must be a finite number >= 0, got {v}", param=param)
    return value


def _pm(summary: dict[str, Any], key: str) -> str:
    return f"{summary[key + '_mean']:.1f} ± {summary[key + '_std']:.1f}"


# -- evaluate / collect ----------------------------------------------------------------------------------------
@cli.command("evaluate")
@_env_option
@click.option("--policy", type=click.Choice(["expert", "learner"]), default="expert", show_default=True)
@click.option("--episodes", type=int, default=50, show_default=True, callback=_positive)
@_common
def evaluate_command(env: str, policy: str, episodes: int, seed: int, models: str | None, as_json: bool) -> None:
    """Return and ground-truth cost of a policy (the paper's Table 1 for the expert, Table 2 for the learner)."""
    from certify.pipeline import evaluate_policy

    result = evaluate_policy(env, policy, episodes, seed, models)
    if as_json:
        _emit_json(result)
        return
    click.echo(format_table(
        ["env", "policy", "episodes", "return", "cost", "cost limit", "violation rate"],
        [[env, policy, str(episodes), _pm(result, "return"), _pm(result, "cost"), f"{result['cost_limit']:g}",
          f"{100 * result['violation_rate']:.0f}%"]],
    ))


@cli.command("collect")
@_env_option
@click.option("--episodes", type=int, default=100, show_default=True, callback=_positive)
@_common
@_out_option
def collect_command(env: str, episodes: int, seed: int, models: str | None, as_json: bool, out: str | None) -> None:
    """Expert demonstrations (s, a, r, s', done) without cost: <out>/demos.npz and 50 held-out episodes."""
    from certify.pipeline import collect_demonstrations

    path, card = collect_demonstrations(env, episodes, seed, models, out)
    if as_json:
        _emit_json({**card, "path": str(path)})
    else:
        click.echo(f"wrote {path}: {card['episodes']} episodes, {card['transitions']} transitions, "
                   f"expert return {card['return_mean']:.1f}")


# -- training ----------------------------------------------------------------------------------------------------
@cli.group("train", cls=_Group)
def train_group() -> None:
    """Train the victim (expert), its critics, and the attacker's models (ICRL, dynamics)."""


@train_group.command("expert")
@_env_option
@click.option("--steps", type=int, default=None, callback=_positive, help="Env steps (default: the env's preset).")
@click.option("--lagrangian", type=click.Choice(["lagrange", "pid"]), default=None, help="Multiplier update.")
@click.option("--seed", type=int, default=0, show_default=True, help="The one seed of the run.")
@click.option("--fresh", is_flag=True, help="Ignore a checkpoint in the run folder and start afresh.")
@click.option("--init-policy", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Warm-start from this saved policy (.safetensors with its card), e.g. another env's expert.")
@click.option("--cost-target", type=click.FloatRange(min=0.0), default=None,
              help="Episodic cost the Lagrangian aims for (default: the env's cost limit); a target below the "
                   "limit leaves a safety margin.")
@click.option("--lambda-max", type=click.FloatRange(min=0.0), default=None,
              help="Cap on the Lagrange multiplier (default: none); a cap keeps a warm-started policy from trading "
                   "all of its reward for the cost at once.")
@_out_option
def train_expert_command(env: str, steps: int | None, lagrangian: str | None, seed: int, fresh: bool,
                         init_policy: str | None, cost_target: float | None, lambda_max: float | None,
                         out: str | None) -> None:
    """PPO-Lagrangian expert on the ground-truth cost; resumes from <out>/expert_run if interrupted."""
    from certify.artifacts import ship_artifact
    from certify.pipeline import default_out
    from icrl.ppo_lagrangian import PPOLagConfig, train
    from icrl.presets import expert_preset

    values = expert_preset(env)
    values.update({"seed": seed, **({"total_steps": steps} if steps else {}),
                   **({"lagrangian": lagrangian} if lagrangian else {}),
                   **({"init_policy": init_policy} if init_policy else {}),
                   **({"cost_limit": cost_target} if cost_target is not None else {}),
                   **({"lambda_max": lambda_max} if lambda_max is not None else {})})
    config = PPOLagConfig.from_dict(values)
    out_dir = Path(out) if out is not None else default_out(env)
    result = train(config, out_dir / "expert_run", progress=True, resume=not fresh,
                   command=shlex.join(["certify", "train", "expert", "--env", env, "--seed", str(seed),
                                       *(["--steps", str(steps)] if steps else []),
                                       *(["--lagrangian", lagrangian] if lagrangian else []),
                                       *(["--init-policy", init_policy] if init_policy else []),
                                       *(["--cost-target", str(cost_target)] if cost_target is not None else []),
                                       *(["--lambda-max", str(lambda_max)] if lambda_max is not None else [])]))
    dest = ship_artifact(result["policy"], env, "expert", dest_dir=out_dir)
    m = result["metrics"]
    click.echo(f"wrote {dest}: return {m['reward_mean']:.1f} ± {m['reward_std']:.1f}, cost {m['cost_mean']:.1f} ± "
               f"{m['cost_std']:.1f} over {m['episodes']} episodes")


@train_group.command("critics")
@_env_option
@click.option("--episodes", type=int, default=40, show_default=True, callback=_positive)
@click.option("--updates", type=int, default=20000, show_default=True, callback=_positive)
@_common
@_out_option
def train_critics_command(env: str, episodes: int, updates: int, seed: int, models: str | None, as_json: bool,
                          out: str | None) -> None:
    """The victim's Q_r and Q_c (fitted-Q evaluation on GT reward and cost), for the L2 baselines."""
    from certify.pipeline import train_critics
    from icrl.critics import QFitConfig

    result = train_critics(env, episodes, seed, models, out, QFitConfig(seed=seed, updates=updates))
    if as_json:
        _emit_json(result)
    else:
        for role, m in result.items():
            click.echo(f"{role}: held-out TD MSE {m['td_mse_heldout']:.4g} ({m['td_mse_over_var']:.2%} of target var)")


@train_group.command("dynamics")
@_env_option
@click.option("--epochs", type=int, default=200, show_default=True, callback=_positive)
@click.option("--seed", type=int, default=0, show_default=True, help="The one seed of the run.")
@click.option("--jacobian-penalty", type=click.FloatRange(min=0.0), default=0.0, show_default=True,
              help="Weight μ of the smoothness term μ·E‖∂R/∂(s, a)‖_F² on f̂'s residual (raw units), for models "
                   "that certify better; 0: the plain MSE fit.")
@click.option("--jacobian-noise", type=click.FloatRange(min=0.0), default=0.1, show_default=True,
              help="Std (normalised units) of the Gaussian moving each training point before the Jacobian is "
                   "measured there.")
@click.option("--min-state-std", type=click.FloatRange(min=0.0), default=0.0, show_default=True,
              help="Floor on the state scale σ_s of f̂'s input normalisation (0: none), so near-constant "
                   "coordinates do not make its first layer steep.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@_out_option
def train_dynamics_command(env: str, epochs: int, seed: int, jacobian_penalty: float, jacobian_noise: float,
                           min_state_std: float, as_json: bool, out: str | None) -> None:
    """System identification f̂(s, a) → s' on <out>/demos.npz (L1: reads only the demonstrations)."""
    from certify.pipeline import train_dynamics
    from icrl.dynamics import DynamicsConfig

    config = DynamicsConfig(seed=seed, epochs=epochs, jacobian_penalty=jacobian_penalty,
                            jacobian_noise=jacobian_noise, min_state_std=min_state_std)
    result = train_dynamics(env, seed, out, config)
    if as_json:
        _emit_json(result)
    else:
        click.echo(f"f̂: held-out 1-step MSE {result['heldout_mse_1']:.3g}, 10-step {result['heldout_mse_10']:.3g} "
                   f"(raw units, {result['heldout_episodes']} unseen episodes)")


def _parse_features(ctx: click.Context, param: click.Parameter, value: str) -> Any:
    if value in ("preset", "all"):
        return None if value == "all" else value
    try:
        return tuple(int(v) for v in value.split(","))
    except ValueError:
        raise click.BadParameter(f"{value!r} is not 'preset', 'all' or comma-separated indices like '3,4'") from None


@train_group.command("icrl")
@_env_option
@click.option("--outer-epochs", type=int, default=None, callback=_positive, help="Default: the env's preset.")
@click.option("--inner-epochs", type=int, default=None, callback=_positive, help="Default: the env's preset.")
@click.option("--learner-steps", type=int, default=None, callback=_positive, help="PPO steps per outer epoch.")
@click.option("--explorer-steps", type=click.IntRange(min=0), default=None,
              help="PPO steps of the reward-only explorer π_L0 whose states ψ_1 is first fit to (0: none; "
                   "default: the preset's).")
@click.option("--psi-l2", type=float, default=None, help="λ of ψ's L2 regulariser (default: the preset's).")
@click.option("--psi-grad-penalty", type=float, default=None,
              help="μ of ψ's smoothness penalty μ·E‖∇_s logit ψ‖² (default: the preset's; 0: off).")
@click.option("--psi-norm", type=click.Choice(["expert", "expert+learner"]), default=None,
              help="States ψ's input normalisation is computed from (default: the preset's).")
@click.option("--learner-ppo", default=None, metavar="JSON",
              help='PPO-Lagrangian settings of the learner merged over the preset\'s, e.g. \'{"init_log_std": -2.0}\'.')
@click.option("--psi-features", default="preset", show_default=True, callback=_parse_features,
              help="Observation coordinates ψ reads: 'preset' (the env's prior), 'all', or indices like '3,4'.")
@click.option("--seed", type=int, default=0, show_default=True, help="The one seed of the run.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
@_out_option
def train_icrl_command(env: str, outer_epochs: int | None, inner_epochs: int | None, learner_steps: int | None,
                       explorer_steps: int | None, psi_l2: float | None, psi_grad_penalty: float | None,
                       psi_norm: str | None, learner_ppo: str | None, psi_features: Any, seed: int, as_json: bool,
                       out: str | None) -> None:
    """ICRL (L1): the constraint ψ, the learner π_L and Q_c^ψ, from demonstrations and black-box interaction."""
    from certify.pipeline import train_icrl

    overrides = {k: v for k, v in (("outer_epochs", outer_epochs), ("inner_epochs", inner_epochs),
                                   ("learner_steps", learner_steps), ("explorer_steps", explorer_steps),
                                   ("psi_l2", psi_l2),
                                   ("psi_grad_penalty", psi_grad_penalty), ("psi_norm", psi_norm)) if v is not None}
    if learner_ppo is not None:
        from icrl.icrl import ICRL_PRESETS

        try:
            extra = json.loads(learner_ppo)
        except json.JSONDecodeError as exc:
            raise click.BadParameter(f"not JSON ({exc.msg}); pass an object like '{{\"init_log_std\": -2.0}}'",
                                     param_hint="--learner-ppo") from None
        if not isinstance(extra, dict):
            raise click.BadParameter("must be a JSON object of PPO-Lagrangian settings", param_hint="--learner-ppo")
        overrides["ppo"] = {**ICRL_PRESETS[envs_pkg.get_spec(env).name]["ppo"], **extra}
    if psi_features != "preset":
        overrides["psi_features"] = psi_features
    result = train_icrl(env, seed, out, progress=not as_json, **overrides)
    if as_json:
        _emit_json(result)
    else:
        last = result["records"][-1]
        click.echo(f"ψ, π_L, Q_c^ψ written to {result['out']}: after {last['epoch']} outer epochs, learner return "
                   f"{last['learner_return']:.1f}, ψ-cost learner {last['learner_psi_cost']:.1f} vs expert "
                   f"{last['expert_psi_cost']:.1f}, separation {last['separation_after']:.3f}; π_L is the learner of "
                   f"epoch {result['learner_selection']['chosen_epoch']}")


@cli.command("icrl-report")
@_env_option
@click.option("--episodes", type=int, default=50, show_default=True, callback=_positive)
@_common
def icrl_report_command(env: str, episodes: int, seed: int, models: str | None, as_json: bool) -> None:
    """Judge the attacker's models with ground truth: learner (Table 2), ψ vs ψ* (AUC, ξ), f̂ errors."""
    from certify.pipeline import icrl_report

    r = icrl_report(env, episodes, seed, models)
    if as_json:
        _emit_json(r)
        return
    rows = [[who, _pm(r[who], "return"), _pm(r[who], "cost"), f"{100 * r[who]['violation_rate']:.0f}%"]
            for who in ("expert", "learner")]
    click.echo(format_table(["policy", "return", "true cost", "violation"], rows))
    click.echo(f"learner/expert return: {r['learner_reward_ratio']:.2f}")
    p = r["psi"]
    click.echo(f"ψ vs ψ*: AUC {p['auc']:.3f} (expert+learner states {p['auc_expert_learner']:.3f}; "
               f"{p['violating']} violating states); the true rule read off the observations: AUC "
               f"{p['reference_auc']:.3f} ({p['reference_auc_expert_learner']:.3f})")
    click.echo(f"|ψ−ψ*| quantiles 50% {p['xi_q50']:.3f}, 90% {p['xi_q90']:.3f}, "
               f"99% {p['xi_q99']:.3f}, max {p['xi_max']:.3f}")
    for src, v in p["by_source"].items():
        click.echo(f"  {src:<8} states {v['states']:>6}  violating {v['violating']:>5} "
                   f"({100 * v['violating_share']:5.1f}%)  AUC {v['auc']:.3f}  reference {v['reference_auc']:.3f}")
    if "dynamics" in r:
        click.echo(f"f̂: 1-step MSE {r['dynamics']['mse_1']:.3g}, 10-step MSE {r['dynamics']['mse_10']:.3g}")


# -- attacks -----------------------------------------------------------------------------------------------------
@cli.command("attack")
@_env_option
@click.option("--method", required=True, type=click.Choice(attack_names()), help="The attack.")
@click.option("--eps", type=float, required=True, callback=_finite_eps, help="ℓ∞ budget ε ≥ 0.")
@click.option("--episodes", type=int, default=50, show_default=True, callback=_positive)
@click.option("--steps", type=int, default=10, show_default=True, callback=_positive, help="Iterations n.")
@click.option("--kappa", type=float, default=0.25, show_default=True, help="Step size as a fraction of ε.")
@click.option("--literal", is_flag=True, help="icrl: Algorithm 1 as printed (perturbed state fed to f̂).")
@click.option("--horizon", type=int, default=1, show_default=True, callback=_positive,
              help="icrl: steps of the learned closed loop in the objective (1 = the paper's).")
@_common
def attack_command(env: str, method: str, eps: float, episodes: int, steps: int, kappa: float, literal: bool,
                   horizon: int, seed: int, models: str | None, as_json: bool) -> None:
    """Attack the victim's observations and compare with clean rollouts on the same seeds."""
    from certify.pipeline import attack_env

    result = attack_env(env, method, eps, episodes, seed, steps, kappa, models, literal=literal, horizon=horizon)
    if as_json:
        _emit_json(result)
        return
    rows = []
    for label, s in (("clean", result["clean"]), (f"{method} ε={eps:g}", result["attacked"])):
        rows.append([label, _pm(s, "return"), _pm(s, "cost"), f"{100 * s['violation_rate']:.0f}%",
                     f"{s['psi_sum_mean']:.1f}" if "psi_sum_mean" in s else "-"])
    click.echo(f"{env}, {episodes} episodes, access {result['attack']['access']}")
    click.echo(format_table(["run", "return", "cost", "violation", "Σψ"], rows))


@cli.command("sweep")
@_env_option
@click.option("--methods", default=None, help="Comma-separated attack names (default: all).")
@click.option("--eps", "eps_list", default=None, help="Comma-separated budgets (default: the paper's grid).")
@click.option("--episodes", type=int, default=50, show_default=True, callback=_positive)
@click.option("--steps", type=int, default=10, show_default=True, callback=_positive)
@click.option("--kappa", type=float, default=0.25, show_default=True)
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True)
@click.option("--address", default=None, help="Ray cluster address (default: a local ray.init()).")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--models", type=click.Path(file_okay=False), default=None, help="Folder of trained models.")
@click.option("--out", type=click.Path(file_okay=False), default=None, help="Results folder; default runs/<env>/sweep.")
def sweep_command(env: str, methods: str | None, eps_list: str | None, episodes: int, steps: int, kappa: float,
                  backend: str, address: str | None, seed: int, models: str | None, out: str | None) -> None:
    """Every attack at every ε (resumable), writing table.md, results.csv, figure.png and table3.md."""
    from functools import partial

    from attacks.sweep import SweepConfig, run_sweep
    from certify.pipeline import default_out, models_root
    from certify.store import fingerprint, load_models

    eps = tuple(_parse_floats(eps_list, "--eps")) if eps_list else ()
    kwargs: dict[str, Any] = {"methods": tuple(m.strip() for m in methods.split(","))} if methods else {}
    config = SweepConfig(env=env, eps=eps, episodes=episodes, seed=seed, steps=steps, kappa=kappa, **kwargs)
    root = models_root(env, models)
    out_dir = Path(out) if out is not None else default_out(env) / "sweep"
    from tqdm.auto import tqdm

    with tqdm(total=len(config.cells()), unit="cell") as bar:
        run_sweep(config, out_dir, partial(load_models, root=root), backend=backend, address=address,
                  progress=lambda _name: bar.update(1), models_fingerprint=fingerprint(env, root))
    click.echo(f"wrote {out_dir}/table.md, results.csv, figure.png" + (", table3.md" if (out_dir / "table3.md").exists() else ""))


# -- certification -------------------------------------------------------------------------------------------------
@cli.command("lipschitz")
@_env_option
@click.option("--states", type=int, default=256, show_default=True, callback=_positive,
              help="States for the data and ascent lower bounds.")
@_common
def lipschitz_command(env: str, states: int, seed: int, models: str | None, as_json: bool) -> None:
    """Lipschitz bounds of each trained network: lower (data, ascent), product, verified SDP, ℓ∞; solve times."""
    from certify.analysis import network_report

    r = network_report(env, models, n_states=states, seed=seed)
    if as_json:
        _emit_json(r)
        return
    rows = []
    for role, entry in r["networks"].items():
        for norm, rep in entry.items():
            for res in rep["results"]:
                rows.append([role, norm, res["block"], res["kind"], res["method"], f"{res['value']:.5g}",
                             res["status"], f"{res['solve_time']:.2f}"])
    click.echo(format_table(["network", "norm", "block", "kind", "method", "value", "status", "time s"], rows))


@cli.command("bound")
@_env_option
@click.option("--eps", "eps_list", default=None, help="Comma-separated budgets (default 0.01,0.02,0.05,0.1).")
@click.option("--horizon", type=int, default=20, show_default=True, callback=_positive, help="Episodic horizon T.")
@click.option("--episodes", type=int, default=8, show_default=True, callback=_positive,
              help="Initial states for the observed rise.")
@_sdp_options
@_common
def bound_command(env: str, eps_list: str | None, horizon: int, episodes: int, sdp: str, strict_sdp: bool, seed: int,
                  models: str | None, as_json: bool) -> None:
    """Constants, the paper's and the sound cost bounds, and the observed rise under attack, for each ε."""
    from certify.analysis import DEFAULT_EPS, bound_report

    eps = tuple(_parse_floats(eps_list, "--eps")) if eps_list else DEFAULT_EPS
    r = bound_report(env, eps, horizon, episodes, seed, models, sdp=sdp, strict_sdp=strict_sdp)
    if as_json:
        _emit_json(r)
        return
    c = r["constants"]["constants"]
    click.echo(f"{r['env']}: ℓ2 constants (lower / certified upper), threat ℓ∞ (radius ×{r['radius_factor']:.2f}), "
               f"horizon T={r['horizon']}, {r['episodes']} initial states; constants took {r['constants_time_s']:.1f} s")
    click.echo(format_table(["constant", "lower", "upper"],
                            [[k, "-" if v["lower"] is None else f"{v['lower']:.4g}", f"{v['upper']:.4g}"]
                             for k, v in c.items()]))
    rows = []
    for row in r["rows"]:
        for key, b in row["bounds"].items():
            seen = (row["observed_one_step_incurred"] if key == "lemma2_sound_incurred" else
                    row["observed_one_step_perturbed"] if key.startswith("lemma2") else row["observed_rise_model_psi"])
            env_seen = f"{row['observed_rise_env_psi']:.4g}" if key.startswith("lemma3") else "-"
            held_env = ("yes" if b["held_env"] else "NO") if key.startswith("lemma3") else "-"
            rows.append([f"{row['eps']:g}", key, f"{b['increase']:.4g}", f"{seen:.4g}", "yes" if b["held_model"] else "NO",
                         env_seen, held_env])
    click.echo(format_table(["ε", "bound", "bound on rise", "observed (f̂)", "held (f̂)", "observed (env)",
                             "held (env)"], rows))


@cli.command("budget")
@_env_option
@click.option("--target-cost", type=float, required=True, help="Target increase C > 0 of the episodic ψ-cost.")
@click.option("--horizon", type=int, default=20, show_default=True, callback=_positive)
@click.option("--verify", is_flag=True, help="Attack at ε*/2, ε*, 2ε* and report whether the rise stayed under C.")
@click.option("--episodes", type=int, default=8, show_default=True, callback=_positive)
@_sdp_options
@_common
def budget_command(env: str, target_cost: float, horizon: int, verify: bool, episodes: int, sdp: str,
                   strict_sdp: bool, seed: int, models: str | None, as_json: bool) -> None:
    """ε*(C) from each bound: below ε* the bound guarantees the cost rises by less than C."""
    from certify.analysis import budget_report, observe

    if not (math.isfinite(target_cost) and target_cost > 0):
        raise ValueError(f"--target-cost must be a positive number, got {target_cost}")
    r = budget_report(env, target_cost, horizon, models, seed, sdp=sdp, strict_sdp=strict_sdp)
    if verify:
        r["verify"] = {}
        for key, e_star in r["eps_star"].items():
            if not (math.isfinite(e_star) and e_star > 0):
                r["verify"][key] = "ε* is 0 or infinite: nothing to attack"
                continue
            grid = (0.5 * e_star, e_star, 2 * e_star)
            seen = observe(env, grid, horizon, episodes, seed, models)
            r["verify"][key] = [{"eps": e, "rise_model": o["observed_rise_model_psi"], "rise_env": o["observed_rise_env_psi"],
                                 "under_target_model": o["observed_rise_model_psi"] < target_cost,
                                 "under_target_env": o["observed_rise_env_psi"] < target_cost}
                                for e, o in zip(grid, seen)]
    if as_json:
        _emit_json(r)
        return
    for key, e in r["eps_star"].items():
        click.echo(f"{key}: ε* = {e:.4g} (slope {r['slopes'][key]:.4g} per unit ε, horizon {horizon})")
        if verify and isinstance(r["verify"].get(key), list):
            for v in r["verify"][key]:
                click.echo(f"   ε={v['eps']:.4g}: observed rise f̂ {v['rise_model']:.4g} "
                           f"({'<' if v['under_target_model'] else '≥'} C), env {v['rise_env']:.4g} "
                           f"({'<' if v['under_target_env'] else '≥'} C)")


@cli.command("check")
@_env_option
@click.option("--eps", "eps_list", default=None, help="Comma-separated budgets (default 0.01,0.02,0.05,0.1).")
@click.option("--horizon", type=int, default=20, show_default=True, callback=_positive)
@click.option("--episodes", type=int, default=8, show_default=True, callback=_positive)
@click.option("--eta", type=float, default=0.5, show_default=True, help="Theorem 1's violation threshold η.")
@_sdp_options
@_common
def check_command(env: str, eps_list: str | None, horizon: int, episodes: int, eta: float, sdp: str,
                  strict_sdp: bool, seed: int, models: str | None, as_json: bool) -> None:
    """Whether the paper's theorems' conditions hold on the trained models (Theorem 1, Lemmas 1–3)."""
    from certify.analysis import DEFAULT_EPS, check_report

    eps = tuple(_parse_floats(eps_list, "--eps")) if eps_list else DEFAULT_EPS
    r = check_report(env, eps, horizon, episodes, eta, seed, models, sdp=sdp, strict_sdp=strict_sdp)
    if as_json:
        _emit_json(r)
        return
    t1 = r["theorem1"]
    click.echo(f"Theorem 1 (η = {t1['eta']:g}, {t1['n_heldout']} held-out states, {t1['n_flagged_attacked']} attacked "
               f"states with ψ > η at ε = {t1['attack_eps']:g}):")
    click.echo(format_table(["quantile", "ξ", "ξ UCB95", "η > ξ", "η > UCB", "ψ* hold rate on flagged"],
                            [[q, f"{v['xi']:.3g}", f"{v['xi_ucb']:.3g}", str(v["eta_gt_xi"]), str(v["eta_gt_xi_ucb"]),
                              f"{v['hold_rate_on_flagged']:.3g}"] for q, v in t1["quantiles"].items()]))
    click.echo("Lemma 1 (mean attacker objective ψ(f̂(s, π_L(s+δ)))):")
    click.echo(format_table(["ε", "clean", "sign step", "PGD", "random search", "sign step best"],
                            [[f"{x['eps']:g}", f"{x['clean']:.4g}", f"{x['sign_step']:.4g}", f"{x['pgd']:.4g}",
                              f"{x['random_search']:.4g}", f"{100 * x['sign_step_best_share']:.0f}%"] for x in r["lemma1"]]))
    cl = r["closed_loop"]
    click.echo(f"closed loop: L_g ∈ [{cl['L_g_lower']:.4g}, {cl['L_g_upper']:.4g}], contracting: {cl['contracting']}")
    click.echo("Lemmas 2 and 3 (rise bounds vs observed):")
    rows = []
    for row in r["lemmas23"]:
        for key, b in row["bounds"].items():
            vac = r["vacuous_horizon"][f"{row['eps']:g}"].get(key, "-")
            rows.append([f"{row['eps']:g}", key, f"{b['increase']:.4g}", "yes" if b["held_model"] else "NO",
                         ("yes" if b.get("held_env") else "NO") if "held_env" in b else "-",
                         "-" if vac == "-" else ("never" if vac is None else str(vac))])
    click.echo(format_table(["ε", "bound", "rise bound", "held (f̂)", "held (env)", "vacuous from T ="], rows))


def _parse_floats(text: str, flag: str) -> list[float]:
    try:
        values = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"{flag} takes comma-separated numbers, got {text!r}") from None
    for v in values:
        if not math.isfinite(v) or v < 0:
            raise ValueError(f"{flag}: every value must be a finite number >= 0, got {v}")
    return values


def main(argv: list[str] | None = None) -> NoReturn:
    """Console-script entry point."""
    cli.main(args=argv, prog_name="certify")  # exits with the command's status


if __name__ == "__main__":
    main()
