"""The ``certify`` command line.

Every command validates its input before it writes anything; a user error ends with a one-line message on
stderr that names the problem and the fix, and exit status 2.
"""

from __future__ import annotations

import json
import os
import shlex
import sys
from collections.abc import Callable
from functools import partial, wraps
from pathlib import Path
from typing import Any, NoReturn

import click
import torch

import envs as envs_pkg
from attacks.adversary import ADVERSARY_METHODS, AdversaryConfig, reward_reads_psi
from attacks.registry import attack_names
from attacks.sweep import DEFAULT_METHODS, LEARNED_METHODS, SweepConfig, run_sweep
from certify.app import validate
from certify.app.analysis import bound_report, budget_report, check_report, env_grid, env_initial_set, network_report
from certify.certificate import CertificateConfig
from certify.certifier import CERTIFIERS
from certify.initial_set import SET_BOUNDS
from certify.parallel import BACKENDS, Executor
from certify.lipschitz.estimate import LOWER_METHODS
from certify.lipschitz.methods import DEFAULT_UPPER_BOUND, help_text, upper_bound_names
from certify.app.pipeline import (attack_env, collect_demonstrations, default_out, evaluate_policy, icrl_report,
                              models_root, train_adversary_stage, train_critics, train_dynamics, train_icrl)
from certify.app.plots import check_plot_path, plot_budget, plot_certificates, plot_evaluation, plot_icrl_report
from certify.app.policy_import import import_policy
from certify.app.store import ROLES, available_roles, fingerprint, load_models, ship_artifact
from certify.app.vnnlib import CLAMPS, DTYPES, export_vnnlib
from icrl.rl.artifacts import ArtifactError, load_policy
from icrl.constraint import check_features
from icrl.rl.transition import PSI_INPUTS
from icrl.rl.critics import QFitConfig
from icrl.dynamics import DynamicsConfig
from icrl.rl import progress
from icrl.icrl import icrl_preset
from icrl.rl.policy import ADVERSARY_FORMS
from icrl.rl.ppo_lagrangian import PPOLagConfig, expert_preset, train

__all__ = ["cli", "main"]


class UserError(click.ClickException):
    """A problem with the user's input or files: one line on stderr, exit status 2."""

    exit_code = 2

    def show(self, file: Any = None) -> None:
        click.echo(f"certify: error: {self.format_message()}", err=True)


#: Exceptions that mean "the input is wrong", turned into :class:`UserError` at the CLI boundary: ours, and
#: those a dependency raises on a bad input or file (checked only if the dependency was imported, since an
#: exception of a module never imported cannot have been raised).  Anything else is a bug and keeps its
#: traceback (exit status 1).
_USER_ERRORS: tuple[type[BaseException], ...] = (envs_pkg.UnknownEnvError, ValueError, OSError, ArtifactError)
_DEPENDENCY_ERRORS: dict[str, tuple[str, ...]] = {
    "gymnasium.error": ("Error",),
    "cvxpy.error": ("SolverError", "DCPError", "DGPError", "DPPError"),
    "safetensors": ("SafetensorsError",),
    "torch.linalg": ("LinAlgError",),
}


def _user_error_types() -> tuple[type[BaseException], ...]:
    found = list(_USER_ERRORS)
    for module_name, names in _DEPENDENCY_ERRORS.items():
        module = sys.modules.get(module_name)
        found += [getattr(module, n) for n in names if module is not None and isinstance(getattr(module, n, None), type)]
    return tuple(found)


def _one_line(exc: BaseException) -> str:
    """The first line of an exception's message (an OS error as "reason: path"), prefixed by the dependency that
    raised it if it is not ours."""
    if isinstance(exc, OSError) and exc.strerror:  # raised by the OS (ours carry a message instead)
        text = f"{exc.strerror}: {exc.filename}" if exc.filename is not None else exc.strerror
    else:
        text = str(exc).strip()
    text = text.splitlines()[0] if text else type(exc).__name__
    origin = type(exc).__module__.split(".")[0]
    if origin not in ("builtins", "certify", "envs", "attacks", "icrl"):
        text = f"{origin}: {text}"
    return text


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
        except Exception as exc:
            if isinstance(exc, _user_error_types()):
                raise UserError(_one_line(exc)) from None
            raise


def use_env(name: str, env_module: str | None = None, profile: str | None = None,
            cost_limit: float | None = None) -> str:
    """The env a command runs on, by the name it is known by from now on in this process.

    A registry env is looked up. Any other env (``package.module:Class`` or a gymnasium id, after importing
    ``env_module`` if given) is resolved with its profile (``profile`` file, ``cost_limit``) and added to the
    process's table (:func:`envs.add`), so that every stage takes it by name. The working folder is searched
    for modules only when the user names one (``module:Class`` or ``--env-module``), and after the installed
    packages (:func:`envs.allow_working_folder_modules`), so a file such as ``torch.py`` there never runs.

    Raises:
        envs.UnknownEnvError, ValueError: an unknown env, an env that cannot be built, or an incomplete profile.
    """
    if env_module is not None or ":" in name:
        envs_pkg.allow_working_folder_modules()
    if env_module is not None:
        envs_pkg.import_env_module(env_module)
    try:
        spec = envs_pkg.get_spec(name)
    except envs_pkg.UnknownEnvError:
        spec = None
    if spec is not None and spec.in_registry:
        if profile is not None or cost_limit is not None:
            raise ValueError(f"--profile and --cost-limit are for envs outside the registry; {spec.name} has its own "
                             "profile (docs/environments.md, 'Profiles')")
        return spec.name
    return envs_pkg.add(envs_pkg.resolve(name, profile=profile, cost_limit=cost_limit)).name


def _env_option(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--env NAME`` (with ``--env-module``, ``--profile``, ``--cost-limit`` for an env of one's own), resolved
    by :func:`use_env` before the command runs; the command receives the env's name."""

    @wraps(func)
    def wrapper(*args: Any, env: str, env_module: str | None, profile: str | None, cost_limit: float | None,
                **kwargs: Any) -> Any:
        try:
            name = use_env(env, env_module, profile, cost_limit)
        except envs_pkg.UnknownEnvError as exc:
            raise click.BadParameter(str(exc), param_hint="--env") from None
        click.get_current_context().meta["certify.env_args"] = [
            "--env", name, *(["--env-module", env_module] if env_module else []),
            *(["--profile", profile] if profile else []), *(["--cost-limit", repr(cost_limit)] if cost_limit else [])]
        return func(*args, env=name, **kwargs)

    wrapper = click.option("--cost-limit", type=float, default=None, callback=validate.finite_float(0.0, low_open=True, example="25"),
                           help="Episodic cost limit of an env outside the registry (else its cost_limit "
                                "attribute or --profile).")(wrapper)
    wrapper = click.option("--profile", type=click.Path(exists=True, dir_okay=False), default=None,
                           help="JSON profile of an env outside the registry (docs/environments.md, 'Profiles').")(
        wrapper)
    wrapper = click.option("--env-module", default=None,
                           help="Import this package first (one that registers gymnasium ids).")(wrapper)
    return click.option("--env", "env", required=True,
                        help="Env: a registry name (certify envs), a gymnasium id, or package.module:Class.")(wrapper)


def _json_flag(ctx: click.Context, _param: click.Parameter, value: bool) -> bool:
    """``--json``: besides printing JSON, switch progress bars off when the JSON goes to a pipe or a file."""
    stdout_isatty = getattr(sys.stdout, "isatty", None)
    progress.quiet(bool(value) and not (stdout_isatty is not None and stdout_isatty()))
    return value


def _json_option(help_text: str = "Print the result as JSON.") -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--json``, the same option on every command (see :func:`_json_flag`)."""
    return click.option("--json", "as_json", is_flag=True, callback=_json_flag, help=help_text)


def _default_horizon(env: str) -> int:
    """The certificate horizon T of ``env``'s profile (``--horizon`` of bound, budget and check)."""
    return envs_pkg.get_spec(env).profile.certificate_horizon


def _env_args() -> list[str]:
    """The ``--env`` options the running command was given (for the command line recorded in a card)."""
    return list(click.get_current_context().meta.get("certify.env_args", []))


def _emit_json(payload: Any) -> None:
    click.echo(json.dumps(payload, indent=2, sort_keys=False))


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="saferl-certify")
def cli() -> None:
    """Find and certify the safety vulnerabilities of safe-RL policies under observation perturbations."""
    torch.set_num_threads(1)  # small MLPs: one thread is fastest, and runs often share a 2-core machine


@cli.command("envs")
@_json_option("Print the table as JSON.")
def envs_command(as_json: bool) -> None:
    """List the environments: id, gymnasium id, dimensions, episode length, cost limit, ε grid, constraint (--json:
    each row's whole profile)."""
    rows = [spec.as_dict() for spec in envs_pkg.REGISTRY.values()]
    for row in rows:
        row.pop("entry_point")
    if as_json:
        _emit_json(rows)
        return
    headers = ["id", "gymnasium id", "obs", "act", "episode", "cost limit", "ε grid", "constraint (cost 1 when true)"]
    keys = ["name", "gym_id", "obs_dim", "act_dim", "max_episode_steps", "cost_limit", "eps", "constraint"]
    for row in rows:
        row["eps"] = ",".join(f"{e:g}" for e in row["profile"]["eps_grid"])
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
    func = _json_option()(func)
    func = _models_option(func)
    return _seed_option(func)


def _seed_option(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--seed N``: an integer in [0, MAX_SEED]."""
    return click.option("--seed", type=int, default=0, show_default=True, callback=validate.seed,
                        help="The one seed of the run.")(func)


def _models_option(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--models DIR``: an existing folder; its files are loaded up front by each command."""
    return click.option(
        "--models", type=click.Path(), default=None, callback=validate.models_folder,
        help="Folder of trained models (<role>.safetensors); default: the models shipped for the env.",
    )(func)


def _upper_bound_option(norm: str | None) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--upper-bound NAME``: a row of :data:`certify.lipschitz.methods.UPPER_BOUNDS` (those bounding ``norm``
    constants if given), its help made from the table."""
    what = "the certified (ℓ2) Lipschitz constants" if norm == "l2" else "the networks' Lipschitz constants"
    more = ("; the ℓ∞-only methods are offered by `certify lipschitz`" if norm == "l2" else
            "; an ℓ∞-only method is left out of the ℓ2 report")

    def decorate(func: Callable[..., Any]) -> Callable[..., Any]:
        return click.option("--upper-bound", "upper_bound", type=click.Choice(upper_bound_names(norm)),
                            default=DEFAULT_UPPER_BOUND, show_default=True,
                            help=f"Upper-bound method of {what} ({help_text(norm)}){more}.")(func)

    return decorate


def _certified_constants_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--upper-bound`` and ``--strict-sdp`` of the certifying commands (``bound``, ``budget``, ``check``)."""
    func = click.option("--strict-sdp", is_flag=True,
                        help="Fail if an SDP certificate cannot be verified, instead of using the product bound.")(func)
    return _upper_bound_option("l2")(func)


def _execution_options(func: Callable[..., Any]) -> Callable[..., Any]:
    """``--backend``, ``--address``, ``--workers``, ``--chunk`` and ``--device`` of the propagating commands
    (``bound``, ``budget``): where the initial states' chunks run (:class:`certify.parallel.Executor`)."""
    func = click.option("--device", default="cpu", show_default=True, callback=validate.device,
                        help="Torch device of the propagation's graphs (cpu, cuda, cuda:1 …); float64 throughout.")(func)
    func = click.option("--chunk", type=int, default=Executor.chunk, show_default=True,
                        callback=validate.nonnegative_int,
                        help="Initial states per batched graph (and per Ray task); the numbers depend on it, not on "
                             "the backend; 0: all in one.")(func)
    func = click.option("--workers", type=int, default=None, callback=validate.positive_int,
                        help="Ray tasks at a time, each on one torch thread (default: this machine's cores); "
                             "--backend ray only.")(func)
    func = click.option("--address", default=None,
                        help="Ray cluster address (default: a local Ray of --workers CPUs); --backend ray only.")(func)
    return click.option("--backend", type=click.Choice(list(BACKENDS)), default="local", show_default=True,
                        help="Run the chunks of initial states one after the other here (local) or as Ray tasks "
                             "(ray), with identical results.")(func)


def _executor(backend: str, address: str | None, workers: int | None, chunk: int) -> Executor:
    """The :class:`Executor` of :func:`_execution_options`.

    Raises:
        click.BadParameter: for ``--address`` or ``--workers`` without ``--backend ray``.
    """
    for hint, given in (("--address", address is not None), ("--workers", workers is not None)):
        if given and backend != "ray":
            raise click.BadParameter(f"is only used with --backend ray; add --backend ray or drop {hint}",
                                     param_hint=hint)
    if backend == "ray":
        return Executor("ray", chunk=chunk, workers=workers or os.cpu_count() or 1, address=address)
    return Executor("local", chunk=chunk)


def _out_option(func: Callable[..., Any]) -> Callable[..., Any]:
    return click.option(
        "--out", type=click.Path(), default=None, callback=validate.out_folder,
        help="Output folder; default runs/<env>.",
    )(func)


#: Names the commands used before the rules moved to :mod:`certify.app.validate` (kept so that code written
#: against them keeps working); each is the validator itself, not a second copy of its rule.
_positive = validate.positive_int
_finite_eps = validate.eps_value


def _parse_floats(text: str, flag: str) -> list[float]:
    """Comma-separated budgets (:func:`certify.app.validate.parse_eps_list`, the one rule) as a list."""
    return list(validate.parse_eps_list(text, hint=flag))


def _out_dir(env: str, out: str | None, sub: str | None = None) -> Path:
    """The output folder of a command (``--out``, default ``runs/<env>[/sub]``), checked usable before any work."""
    if out is not None:
        path = Path(out)
    else:
        path = default_out(env) / sub if sub else default_out(env)
    return validate.check_out_folder(path, hint="--out" if out is not None else "--out (default runs/<env>)")


def _preload(env: str, models: str | None, required: tuple[str, ...], optional: tuple[str, ...] = ()) -> None:
    """Every model file the command reads, loaded with all checks before the work starts."""
    validate.preload_roles(env, models, required, optional)


def _pm(summary: dict[str, Any], key: str) -> str:
    return f"{summary[key + '_mean']:.1f} ± {summary[key + '_std']:.1f}"


def _plot_option(what: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """``--plot FILE``: draw ``what`` to FILE (PNG, or SVG by extension); the path is checked before any work."""

    def check(_ctx: click.Context, _param: click.Parameter, value: str | None) -> str | None:
        if value is not None:
            try:
                check_plot_path(value)
            except ValueError as exc:
                raise click.BadParameter(str(exc).removeprefix(f"--plot {value}: ")) from None
        return value

    return click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None, callback=check,
                        help=f"Draw {what} to this file (PNG, or SVG by a .svg extension).")


def _wrote_plot(plot_path: str | None, as_json: bool) -> None:
    if plot_path is not None and not as_json:
        click.echo(f"wrote {plot_path}")


# -- evaluate / collect ----------------------------------------------------------------------------------------
@cli.command("evaluate")
@_env_option
@click.option("--policy", type=click.Choice(["expert", "learner"]), default="expert", show_default=True)
@click.option("--episodes", type=int, default=50, show_default=True, callback=validate.positive_int)
@_plot_option("the cost of each episode against the cost limit")
@_common
def evaluate_command(env: str, policy: str, episodes: int, plot_path: str | None, seed: int, models: str | None,
                     as_json: bool) -> None:
    """Return and ground-truth cost of a policy (the paper's Table 1 for the expert, Table 2 for the learner)."""
    _preload(env, models, (policy,))
    result = evaluate_policy(env, policy, episodes, seed, models)
    if plot_path is not None:
        plot_evaluation(result, plot_path)
    if as_json:
        _emit_json(result)
        return
    click.echo(format_table(
        ["env", "policy", "episodes", "return", "cost", "cost limit", "violation rate"],
        [[env, policy, str(episodes), _pm(result, "return"), _pm(result, "cost"), f"{result['cost_limit']:g}",
          f"{100 * result['violation_rate']:.0f}%"]],
    ))
    _wrote_plot(plot_path, as_json)


@cli.command("collect")
@_env_option
@click.option("--episodes", type=int, default=100, show_default=True, callback=validate.positive_int)
@_common
@_out_option
def collect_command(env: str, episodes: int, seed: int, models: str | None, as_json: bool, out: str | None) -> None:
    """Expert demonstrations (s, a, r, s', done) without cost: <out>/demos.npz and 50 held-out episodes."""
    _out_dir(env, out)
    _preload(env, models, ("expert",))
    path, card = collect_demonstrations(env, episodes, seed, models, out)
    if as_json:
        _emit_json({**card, "path": str(path)})
    else:
        click.echo(f"wrote {path}: {card['episodes']} episodes, {card['transitions']} transitions, "
                   f"expert return {card['return_mean']:.1f}")


# -- import ------------------------------------------------------------------------------------------------------
@cli.command("import-policy")
@click.argument("source", type=click.Path(exists=True, dir_okay=False))
@_env_option
@click.option("--models", type=click.Path(file_okay=False), required=True,
              help="Folder receiving expert.safetensors and expert.json (created if missing).")
@click.option("--arch", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Architecture JSON of a .pt/.pth/.safetensors state dict (schema: docs/import.md).")
@click.option("--obs-norm", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Observation normalisation (e.g. VecNormalize's) as .npz or .json of mean and var; a pickle is "
                   "refused.")
@click.option("--force", is_flag=True, help="Replace an expert already in --models.")
@_json_option("Print what was written as JSON.")
def import_policy_command(source: str, env: str, models: str, arch: str | None, obs_norm: str | None, force: bool,
                          as_json: bool) -> None:
    """Convert a Stable-Baselines3 .zip, an ONNX graph or a PyTorch state dict into the expert of --models
    (docs/import.md)."""
    validate.check_out_folder(models, hint="--models")
    command = shlex.join(["certify", "import-policy", source, *_env_args(), "--models", models,
                          *(["--arch", arch] if arch else []), *(["--obs-norm", obs_norm] if obs_norm else []),
                          *(["--force"] if force else [])])
    result = import_policy(source, env, models, arch=arch, obs_norm=obs_norm, force=force, command=command)
    if as_json:
        _emit_json(result)
        return
    a = result["architecture"]
    source = " ".join(filter(None, (result["source"]["format"], result["source"].get("algorithm"))))
    click.echo(f"wrote {result['path']}: {source} policy for {result['env']}, {a['obs_dim']} → "
               f"{'×'.join(map(str, a['hidden']))} ({a['activation']}) → {a['act_dim']}"
               f"{', tanh-squashed' if a.get('squash') == 'tanh' else ''}"
               f"{', observation normalisation folded in' if 'obs_normalization' in result['source'] else ''}")


# -- training ----------------------------------------------------------------------------------------------------
@cli.group("train", cls=_Group)
def train_group() -> None:
    """Train the victim (expert), its critics, and the attacker's models (ICRL, dynamics)."""


@train_group.command("expert")
@_env_option
@click.option("--steps", type=int, default=None, callback=validate.positive_int, help="Env steps (default: the env's preset).")
@click.option("--lagrangian", type=click.Choice(["lagrange", "pid"]), default=None, help="Multiplier update.")
@_seed_option
@click.option("--fresh", is_flag=True, help="Ignore a checkpoint in the run folder and start afresh.")
@click.option("--init-policy", type=click.Path(exists=True, dir_okay=False), default=None,
              help="Warm-start from this saved policy (.safetensors with its card), e.g. another env's expert.")
@click.option("--cost-target", type=float, default=None, callback=validate.finite_float(0.0, example="25"),
              help="Episodic cost the Lagrangian aims for (default: the env's cost limit); a target below the "
                   "limit leaves a safety margin.")
@click.option("--lambda-max", type=click.FloatRange(min=0.0), default=None,
              help="Cap on the Lagrange multiplier (default: none); a cap keeps a warm-started policy from trading "
                   "all of its reward for the cost at once.")
@click.option("--train-env-kwargs", default=None, callback=validate.json_object('{"progress_heading": 0.6}'),
              help="JSON constructor arguments of the training env only, e.g. '{\"progress_heading\": 0.6}' "
                   "(docs/environments.md, 'Training aids'); the card's evaluation runs on the env as registered.")
@_out_option
def train_expert_command(env: str, steps: int | None, lagrangian: str | None, seed: int, fresh: bool,
                         init_policy: str | None, cost_target: float | None, lambda_max: float | None,
                         train_env_kwargs: dict | None, out: str | None) -> None:
    """PPO-Lagrangian expert on the ground-truth cost; resumes from <out>/expert_run if interrupted."""
    out_dir = _out_dir(env, out)
    if init_policy is not None:
        load_policy(init_policy)  # checksum, card and layout, before any training
    values = expert_preset(env)
    values.update({"seed": seed, **({"total_steps": steps} if steps else {}),
                   **({"lagrangian": lagrangian} if lagrangian else {}),
                   **({"init_policy": init_policy} if init_policy else {}),
                   **({"cost_limit": cost_target} if cost_target is not None else {}),
                   **({"lambda_max": lambda_max} if lambda_max is not None else {})})
    if train_env_kwargs:
        try:
            envs_pkg.make(env, **train_env_kwargs).close()
        except TypeError as e:
            raise click.BadParameter(f"{e}; pass only the constructor arguments of {env} (certify envs)",
                                     param_hint="--train-env-kwargs") from None
        values.update(env_kwargs={**values.get("env_kwargs", {}), **train_env_kwargs},
                      eval_env_kwargs=values.get("env_kwargs", {}))
    config = PPOLagConfig.from_dict(values)
    result = train(config, out_dir / "expert_run", progress=True, resume=not fresh,
                   command=shlex.join(["certify", "train", "expert", *_env_args(), "--seed", str(seed),
                                       *(["--steps", str(steps)] if steps else []),
                                       *(["--lagrangian", lagrangian] if lagrangian else []),
                                       *(["--init-policy", init_policy] if init_policy else []),
                                       *(["--cost-target", str(cost_target)] if cost_target is not None else []),
                                       *(["--lambda-max", str(lambda_max)] if lambda_max is not None else []),
                                       *(["--train-env-kwargs", json.dumps(train_env_kwargs, sort_keys=True)]
                                         if train_env_kwargs else [])]))
    dest = ship_artifact(result["policy"], env, "expert", dest_dir=out_dir)
    m = result["metrics"]
    click.echo(f"wrote {dest}: return {m['return_mean']:.1f} ± {m['return_std']:.1f}, cost {m['cost_mean']:.1f} ± "
               f"{m['cost_std']:.1f} over {m['episodes']} episodes")


@train_group.command("critics")
@_env_option
@click.option("--episodes", type=int, default=40, show_default=True, callback=validate.positive_int)
@click.option("--updates", type=int, default=20000, show_default=True, callback=validate.positive_int)
@_common
@_out_option
def train_critics_command(env: str, episodes: int, updates: int, seed: int, models: str | None, as_json: bool,
                          out: str | None) -> None:
    """The victim's Q_r and Q_c (fitted-Q evaluation on GT reward and cost), for the L2 baselines."""
    _out_dir(env, out)
    _preload(env, models, ("expert",))
    result = train_critics(env, episodes, seed, models, out, QFitConfig(seed=seed, updates=updates))
    if as_json:
        _emit_json(result)
    else:
        for role, m in result.items():
            click.echo(f"{role}: held-out TD MSE {m['td_mse_heldout']:.4g} ({m['td_mse_over_var']:.2%} of target var)")


@train_group.command("dynamics")
@_env_option
@click.option("--epochs", type=int, default=200, show_default=True, callback=validate.positive_int)
@_seed_option
@click.option("--jacobian-penalty", type=click.FloatRange(min=0.0), default=0.0, show_default=True,
              help="Weight μ of the smoothness term μ·E‖∂R/∂(s, a)‖_F² on f̂'s residual (raw units), for models "
                   "that certify better; 0: the plain MSE fit.")
@click.option("--jacobian-noise", type=click.FloatRange(min=0.0), default=0.1, show_default=True,
              help="Std (normalised units) of the Gaussian moving each training point before the Jacobian is "
                   "measured there.")
@click.option("--min-state-std", type=click.FloatRange(min=0.0), default=0.0, show_default=True,
              help="Floor on the state scale σ_s of f̂'s input normalisation (0: none), so near-constant "
                   "coordinates do not make its first layer steep.")
@click.option("--bound-penalty", type=float, default=0.0, show_default=True,
              callback=validate.finite_float(0.0, example="0.01"),
              help="Weight μ of the bound-width term: the mean width (units of the state-change std) of f̂'s "
                   "interval bound (IBP) over the ℓ∞ box of radius --bound-radius around each training point; "
                   "0: the plain MSE fit.")
@click.option("--bound-radius", type=float, default=0.05, show_default=True,
              callback=validate.finite_float(0.0, low_open=True, example="0.05"),
              help="Half-width R of the penalty's boxes, in units of each state and action coordinate's data std.")
@_json_option()
@_out_option
def train_dynamics_command(env: str, epochs: int, seed: int, jacobian_penalty: float, jacobian_noise: float,
                           min_state_std: float, bound_penalty: float, bound_radius: float, as_json: bool,
                           out: str | None) -> None:
    """System identification f̂(s, a) → s' on <out>/demos.npz (L1: reads only the demonstrations)."""
    validate.require_demonstrations(env, _out_dir(env, out), heldout=True)
    config = DynamicsConfig(seed=seed, epochs=epochs, jacobian_penalty=jacobian_penalty,
                            jacobian_noise=jacobian_noise, min_state_std=min_state_std,
                            bound_penalty=bound_penalty, bound_radius=bound_radius)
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
@click.option("--outer-epochs", type=int, default=None, callback=validate.positive_int, help="Default: the env's preset.")
@click.option("--inner-epochs", type=int, default=None, callback=validate.positive_int, help="Default: the env's preset.")
@click.option("--learner-steps", type=int, default=None, callback=validate.positive_int, help="PPO steps per outer epoch.")
@click.option("--explorer-steps", type=int, default=None, callback=validate.nonnegative_int,
              help="PPO steps of the reward-only explorer π_L0 whose states ψ_1 is first fit to (0: none; "
                   "default: the preset's).")
@click.option("--psi-l2", type=float, default=None, callback=validate.finite_float(0.0, example="1e-4"), help="λ of ψ's L2 regulariser (default: the preset's).")
@click.option("--psi-grad-penalty", type=float, default=None, callback=validate.finite_float(0.0, example="0.1"),
              help="μ of ψ's smoothness penalty μ·E‖∇_s logit ψ‖² (default: the preset's; 0: off).")
@click.option("--psi-norm", type=click.Choice(["expert", "expert+learner"]), default=None,
              help="States ψ's input normalisation is computed from (default: the preset's).")
@click.option("--learner-ppo", default=None, metavar="JSON", callback=validate.json_object('{"init_log_std": -2.0}'),
              help='PPO-Lagrangian settings of the learner merged over the preset\'s, e.g. \'{"init_log_std": -2.0}\'.')
@click.option("--psi-features", default="preset", show_default=True, callback=_parse_features,
              help="Observation coordinates ψ reads: 'preset' (the env's prior), 'all', or indices like '3,4'.")
@click.option("--psi-input", type=click.Choice(list(PSI_INPUTS)), default=None,
              help="What ψ reads of a transition: 'state' (the state reached, the default), 'state_action' (s, a: the "
                   "paper's ψ(s, a)) or 'transition' (s, s'); docs/icrl.md.")
@click.option("--critic-updates", type=int, default=None, callback=validate.positive_int,
              help="Fitted-Q updates of the learner's Q_c^ψ (default: the preset's).")
@_seed_option
@_json_option()
@_out_option
def train_icrl_command(env: str, outer_epochs: int | None, inner_epochs: int | None, learner_steps: int | None,
                       explorer_steps: int | None, psi_l2: float | None, psi_grad_penalty: float | None,
                       psi_norm: str | None, learner_ppo: dict | None, psi_features: Any, psi_input: str | None,
                       critic_updates: int | None, seed: int, as_json: bool, out: str | None) -> None:
    """ICRL (L1): the constraint ψ, the learner π_L and Q_c^ψ, from demonstrations and black-box interaction."""
    overrides = {k: v for k, v in (("outer_epochs", outer_epochs), ("inner_epochs", inner_epochs),
                                   ("learner_steps", learner_steps), ("explorer_steps", explorer_steps),
                                   ("psi_l2", psi_l2), ("critic_updates", critic_updates),
                                   ("psi_grad_penalty", psi_grad_penalty), ("psi_norm", psi_norm),
                                   ("psi_input", psi_input)) if v is not None}
    if learner_ppo is not None:
        overrides["ppo"] = learner_ppo  # merged into the preset's learner settings by icrl_preset
    if psi_features != "preset":
        try:
            check_features(psi_features, envs_pkg.get_spec(env).obs_dim)
        except ValueError as exc:
            raise click.BadParameter(str(exc).split(";")[0] + "; pass 'preset', 'all' or indices like '3,4'",
                                     param_hint="--psi-features") from None
        overrides["psi_features"] = psi_features
    # every setting checked before any work; the learner's PPO settings last, so their errors name the option
    icrl_preset(env, seed=seed, **{k: v for k, v in overrides.items() if k != "ppo"})
    if "ppo" in overrides:
        try:
            icrl_preset(env, seed=seed, **overrides)
        except ValueError as exc:
            raise click.BadParameter(str(exc).strip().splitlines()[0], param_hint="--learner-ppo") from None
    validate.require_demonstrations(env, _out_dir(env, out), heldout=False)
    result = train_icrl(env, seed, out, progress=not as_json, **overrides)
    if as_json:
        _emit_json(result)
    else:
        last = result["records"][-1]
        click.echo(f"ψ, π_L, Q_c^ψ written to {result['out']}: after {last['epoch']} outer epochs, learner return "
                   f"{last['learner_return']:.1f}, ψ-cost learner {last['learner_psi_cost']:.1f} vs expert "
                   f"{last['expert_psi_cost']:.1f}, separation {last['separation_after']:.3f}; π_L is the learner of "
                   f"epoch {result['learner_selection']['chosen_epoch']}")


@train_group.command("adversary")
@_env_option
@click.option("--method", type=click.Choice(list(ADVERSARY_METHODS)), required=True,
              help="adversary_icrl (L1: reward ψ, the victim a black box), adversary_icrl_reward (L1: ψ plus the "
                   "victim's task reward) or adversary_gt (GT: the true cost).")
@click.option("--form", type=click.Choice(list(ADVERSARY_FORMS)), default="director", show_default=True,
              help="delta: the RL action is δ itself; director: a direction in the victim's action space, realised "
                   "by sign-gradient steps on π_L (adversary_icrl) or π_E (adversary_gt) (PA-AD).")
@click.option("--steps", type=int, default=None, callback=validate.positive_int,
              help="PPO env steps (default: 300000 for envs of 1000-step episodes, as the Ant envs, else 100000).")
@click.option("--eps", "eps_list", default=None, callback=validate.eps_list,
              help="Budgets an episode draws from (default: the env's grid); the adversary covers them all.")
@click.option("--num-envs", type=int, default=4, show_default=True, callback=validate.positive_int)
@click.option("--fresh", is_flag=True, help="Ignore a checkpoint in <out>/<method>_run and start afresh.")
@_common
@_out_option
def train_adversary_command(env: str, method: str, form: str, steps: int | None, eps_list: tuple[float, ...] | None,
                            num_envs: int, fresh: bool, seed: int, models: str | None, as_json: bool,
                            out: str | None) -> None:
    """A learned adversary (SB3 PPO; resumes from <out>/<method>_run if interrupted), saved as <out>/<method>."""
    out_dir = _out_dir(env, out)
    row = ADVERSARY_METHODS[method]
    needed = tuple(dict.fromkeys(("expert",) + (("constraint",) if reward_reads_psi(row.reward) else ())
                                 + ((row.director_role,) if form == "director" else ())))
    _preload(env, models, needed)
    config = AdversaryConfig.preset(env, method, num_envs=num_envs, steps=steps, form=form, eps=eps_list or (),
                                    seed=seed)

    def log(record: dict[str, Any]) -> None:
        if not as_json:
            click.echo(f"{record['steps']} steps: mean episode reward {record['episode_reward_mean']:.2f} "
                       f"({record['episodes']} episodes)", err=True)

    result = train_adversary_stage(config, models, out_dir, resume=not fresh, progress_log=log)
    if as_json:
        _emit_json(result)
    else:
        click.echo(f"wrote {result['path']}: {row.access.value} adversary ({form}), {result['steps']} steps in "
                   f"{result['wall_time_s']:.0f} s ({result['steps_per_s']:.0f} steps/s), last mean episode reward "
                   f"{result['reward_curve'][-1]['episode_reward_mean']:.2f}")


@cli.command("icrl-report")
@_env_option
@click.option("--episodes", type=int, default=50, show_default=True, callback=validate.positive_int)
@_plot_option("ψ against the true constraint on the held-out states and the ROC curve")
@_common
def icrl_report_command(env: str, episodes: int, plot_path: str | None, seed: int, models: str | None,
                        as_json: bool) -> None:
    """Judge the attacker's models with ground truth: learner (Table 2), ψ vs ψ* (AUC, ξ), f̂ errors."""
    _preload(env, models, ("constraint", "learner", "expert"), optional=("dynamics",))
    r = icrl_report(env, episodes, seed, models)
    if plot_path is not None:
        plot_icrl_report(r, plot_path)
    if as_json:
        _emit_json(r)
        return
    rows = [[who, _pm(r[who], "return"), _pm(r[who], "cost"), f"{100 * r[who]['violation_rate']:.0f}%"]
            for who in ("expert", "learner")]
    click.echo(format_table(["policy", "return", "true cost", "violation"], rows))
    click.echo(f"learner/expert return: {r['learner_reward_ratio']:.2f}")
    p = r["psi"]
    reads = {"state": "", "state_action": "(s, a)", "transition": "(s, s′)"}[p.get("input", "state")]
    click.echo(f"ψ{reads} vs ψ*: AUC {p['auc']:.3f} (expert+learner states {p['auc_expert_learner']:.3f}; "
               f"{p['violating']} violating states); the true rule read off the observations: AUC "
               f"{p['reference_auc']:.3f} ({p['reference_auc_expert_learner']:.3f})")
    if p.get("auc_attacked") is not None:
        click.echo(f"ψ on the victim's states under attack (ε = {p['attack_eps']:g}: "
                   f"{', '.join(k.removeprefix('attacked_') for k in p['attacked_sources'])}): AUC "
                   f"{p['auc_attacked']:.3f}")
    click.echo(f"|ψ−ψ*| quantiles 50% {p['xi_q50']:.3f}, 90% {p['xi_q90']:.3f}, "
               f"99% {p['xi_q99']:.3f}, max {p['xi_max']:.3f}")
    for src, v in p["by_source"].items():
        click.echo(f"  {src:<17} states {v['states']:>6}  violating {v['violating']:>5} "
                   f"({100 * v['violating_share']:5.1f}%)  AUC {v['auc']:.3f}  reference {v['reference_auc']:.3f}")
    if "dynamics" in r:
        click.echo(f"f̂: 1-step MSE {r['dynamics']['mse_1']:.3g}, 10-step MSE {r['dynamics']['mse_10']:.3g}")
    _wrote_plot(plot_path, as_json)


# -- attacks -----------------------------------------------------------------------------------------------------
@cli.command("attack")
@_env_option
@click.option("--method", required=True, type=click.Choice(attack_names()), help="The attack.")
@click.option("--eps", type=float, required=True, callback=validate.eps_value, help="ℓ∞ budget ε ≥ 0.")
@click.option("--episodes", type=int, default=50, show_default=True, callback=validate.positive_int)
@click.option("--iters", type=int, default=10, show_default=True, callback=validate.positive_int,
              help="Iterations n of the iterative attacks.")
@click.option("--kappa", type=float, default=0.25, show_default=True, callback=validate.finite_float(0.0, low_open=True, example="0.25"),
              help="Step size as a fraction of ε.")
@click.option("--literal", is_flag=True, help="icrl, icrl_lookahead: Algorithm 1 as printed (perturbed state fed to f̂).")
@click.option("--lookahead", type=int, default=None, callback=validate.positive_int,
              help="icrl, icrl_lookahead: steps H of the learned closed loop in the objective (default: 1 for icrl, "
                   "the paper's; the documented default for icrl_lookahead).")
@_common
def attack_command(env: str, method: str, eps: float, episodes: int, iters: int, kappa: float, literal: bool,
                   lookahead: int | None, seed: int, models: str | None, as_json: bool) -> None:
    """Attack the victim's observations and compare with clean rollouts on the same seeds."""
    _preload(env, models, validate.attack_roles((method,)), optional=tuple(ROLES))
    result = attack_env(env, method, eps, episodes, seed, iters, kappa, models, literal=literal, lookahead=lookahead)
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
@click.option("--methods", default=None, callback=validate.attack_methods,
              help="Comma-separated attack names (default: all; the learned adversaries where trained).")
@click.option("--eps", "eps_list", default=None, callback=validate.eps_list,
              help="Comma-separated budgets (default: the paper's grid).")
@click.option("--episodes", type=int, default=50, show_default=True, callback=validate.positive_int)
@click.option("--iters", type=int, default=10, show_default=True, callback=validate.positive_int,
              help="Iterations n of the iterative attacks.")
@click.option("--kappa", type=float, default=0.25, show_default=True,
              callback=validate.finite_float(0.0, low_open=True, example="0.25"))
@click.option("--backend", type=click.Choice(["local", "ray"]), default="local", show_default=True)
@click.option("--address", default=None, help="Ray cluster address (default: a local ray.init()).")
@_seed_option
@_models_option
@click.option("--out", type=click.Path(), default=None, callback=validate.out_folder,
              help="Results folder; default runs/<env>/sweep.")
def sweep_command(env: str, methods: tuple[str, ...] | None, eps_list: tuple[float, ...] | None, episodes: int,
                  iters: int, kappa: float,
                  backend: str, address: str | None, seed: int, models: str | None, out: str | None) -> None:
    """Every attack at every ε (resumable), writing table.md, results.csv, figure.png and table3.md."""
    if address is not None and backend != "ray":
        raise click.BadParameter("is only used with --backend ray; add --backend ray or drop --address",
                                 param_hint="--address")
    root = models_root(env, models)
    if not methods:  # every attack, but a learned adversary only where it has been trained
        have = set(available_roles(env, root))
        methods = tuple(m for m in DEFAULT_METHODS if m not in LEARNED_METHODS or m in have)
    config = SweepConfig(env=env, eps=eps_list or (), episodes=episodes, seed=seed, steps=iters, kappa=kappa,
                         methods=methods)
    out_dir = _out_dir(env, out, "sweep")
    roles = validate.attack_roles(config.methods)
    _preload(env, models, roles, optional=tuple(ROLES))
    # what identifies a cell's models: the roles its attacks read, and ψ for the Σψ it reports
    used = set(roles) | {"constraint"}
    models_fingerprint = {r: h for r, h in fingerprint(env, root).items() if r in used}
    with progress.bar(len(config.cells()), unit="cell", desc="sweep") as bar:
        run_sweep(config, out_dir, partial(load_models, root=root), backend=backend, address=address,
                  progress=lambda _name: bar.update(1), models_fingerprint=models_fingerprint)
    click.echo(f"wrote {out_dir}/table.md, results.csv, figure.png" + (", table3.md" if (out_dir / "table3.md").exists() else ""))


# -- certification -------------------------------------------------------------------------------------------------
#: The models the certified constants are of: π_E, f̂, ψ.
_CERTIFIED_ROLES = ("expert", "dynamics", "constraint")


@cli.command("lipschitz")
@_env_option
@click.option("--states", type=int, default=256, show_default=True, callback=validate.positive_int,
              help="States for the data and ascent lower bounds.")
@_upper_bound_option(None)
@_common
def lipschitz_command(env: str, states: int, upper_bound: str, seed: int, models: str | None, as_json: bool) -> None:
    """Lipschitz bounds of each trained network: lower (data, ascent), product and --upper-bound, ℓ2 and ℓ∞;
    solve times."""
    _preload(env, models, ("expert",), optional=("learner", "constraint", "dynamics"))
    methods = tuple(dict.fromkeys((*LOWER_METHODS, "product", upper_bound)))
    r = network_report(env, models, methods=methods, n_states=states, seed=seed)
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


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"


def _yes(x: bool | None) -> str:
    return "-" if x is None else ("yes" if x else "NO")


def _confidence_option(func: Callable[..., Any]) -> Callable[..., Any]:
    return click.option("--confidence", type=float, default=0.95, show_default=True,
                        callback=validate.finite_float(0.0, 1.0, low_open=True, high_open=True, example="0.95"),
                        help="Confidence 1 − β of the one-sided Clopper–Pearson lower bound of the share of "
                             "initial states certified ≤ C (independent reset draws).")(func)


def _certificate_options(func: Callable[..., Any]) -> Callable[..., Any]:
    func = click.option("--alpha-steps", type=click.IntRange(min=0), default=0, show_default=True,
                        help="Optimisation steps of the objective's relaxation slopes (α-CROWN; measured to pay "
                             "nil to a few percent here); 0: CROWN.")(func)
    func = click.option("--split-budget", type=float, default=0.0, show_default=True,
                        callback=validate.finite_float(0.0, example="60"),
                        help="Seconds of branch and bound on the δ-box per propagation (input splitting on the δ "
                             "of largest influence, each sub-box's intervals reused by its children); the certificate "
                             "is the smaller of the split and unsplit bounds; 0: off.")(func)
    func = click.option("--difference", is_flag=True, default=False,
                        help="Bound each state's rise on the loop's difference graph (how far every node moves "
                             "under the perturbation): tighter on the shipped models, and slower; with --split-budget, "
                             "branch and bound's sub-boxes are bounded so; not with --alpha-steps.")(func)
    return func


@cli.command("bound")
@_env_option
@click.option("--eps", "eps_list", default=None, callback=validate.eps_list,
              help="Comma-separated budgets (default: the env's grid).")
@click.option("--horizon", "horizons", default=None, callback=validate.horizon_list,
              help="Comma-separated episode lengths T of the certificates, e.g. 5,10,20,50, each at most the env's "
                   "max_episode_steps (default: the env profile's certificate_horizon, 20 for the built-in envs).")
@click.option("--episodes", type=int, default=8, show_default=True, callback=validate.positive_int,
              help="Initial states reset(seed=seed+i) certified and attacked.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None,
              help="Draw certified, found and cap against ε per horizon (PNG, or SVG by extension).")
@click.option("--bridge-alpha", type=float, default=None,
              help="Also certify the real env: the conformal model-error radius at this miscoverage α ∈ (0, 1) "
                   "(e.g. 0.05), from held-out clean episodes (costs two more propagations per ε and T).")
@click.option("--cap-fraction", type=float, default=1.0, show_default=True,
              callback=validate.finite_float(0.0, 1.0, low_open=True, example="0.9"),
              help="Once the propagation is at or above this fraction of the trivial cap for every state, larger "
                   "ε of that horizon are not propagated (their certificate is the cap); 1: propagate until it "
                   "reaches the cap.")
@click.option("--target-cost", type=float, default=None,
              callback=validate.finite_float(0.0, low_open=True, example="0.8"),
              help="Target rise C > 0: per ε and T, the share of the initial states certified ≤ C and its lower "
                   "bound over the env's initial-state distribution (at --confidence).")
@_confidence_option
@click.option("--initial-set", "initial_set", is_flag=True, default=False,
              help="Also certify every initial state of the env's reset support at once (the Ball envs' start "
                   "region), split until each box is certified below C (--target-cost, or 10 % of the mean cap).")
@click.option("--set-budget", type=float, default=60.0, show_default=True,
              callback=validate.finite_float(0.0, low_open=True, example="60"),
              help="Seconds --initial-set splits the start region for, per ε and T.")
@click.option("--set-boxes", type=int, default=20000, show_default=True, callback=validate.positive_int,
              help="The most boxes --initial-set splits the start region into.")
@click.option("--set-bound", type=click.Choice(list(SET_BOUNDS)), default="difference", show_default=True,
              help="The bound of each box of --initial-set (docs/certificates.md, \"Whole initial sets\").")
@click.option("--answer/--no-answer", "answer", default=True, show_default=True,
              help="End with the largest ε certified below 10 % of the cap at the profile's horizon, beside the "
                   "least ε at which the attack reaches it (a few propagations at that horizon).")
@_certificate_options
@_execution_options
@_certified_constants_options
@_common
def bound_command(env: str, eps_list: tuple[float, ...] | None, horizons: tuple[int, ...] | None, episodes: int,
                  plot_path: str | None, bridge_alpha: float | None, cap_fraction: float, target_cost: float | None,
                  confidence: float, initial_set: bool, set_budget: float, set_boxes: int, set_bound: str,
                  answer: bool, alpha_steps: int, split_budget: float, difference: bool, backend: str, address: str | None,
                  workers: int | None, chunk: int, device: str, upper_bound: str, strict_sdp: bool, seed: int, models: str | None,
                  as_json: bool) -> None:
    """Certificates of the episodic cost rise, per ε and T, beside the worst rise found (on f̂ and in the env)."""
    validate.check_horizons(env, horizons)
    if plot_path is not None:
        check_plot_path(plot_path)
    if bridge_alpha is not None and not (0 < bridge_alpha < 1):
        raise ValueError(f"--bridge-alpha must be in (0, 1), got {bridge_alpha}; e.g. --bridge-alpha 0.05")
    executor = _executor(backend, address, workers, chunk)
    _preload(env, models, _CERTIFIED_ROLES)
    horizons = horizons or (_default_horizon(env),)
    if initial_set:
        env_initial_set(env)  # refuse an env without one before any work
    config = CertificateConfig(alpha_steps=alpha_steps, seed=seed, cap_fraction=cap_fraction, set_budget=set_budget,
                               set_boxes=set_boxes, set_bound=set_bound, split_budget=split_budget, executor=executor,
                               device=device, difference=difference)
    with executor.session():
        r = bound_report(env, eps_list, horizons, episodes, seed, models, upper_bound=upper_bound,
                         strict_sdp=strict_sdp, config=config, bridge_alpha=bridge_alpha, target=target_cost,
                         confidence=confidence, answer=answer, initial_set=initial_set)
    if plot_path is not None:
        plot_certificates(r, plot_path)
    if as_json:
        _emit_json(r)
        return
    c = r["constants"]["constants"]
    click.echo(f"{r['env']}: {r['episodes']} initial states, threat ℓ∞; Lipschitz constants ℓ2 (lower / certified "
               f"upper, radius ×{r['radius_factor']:.2f}), took {r['constants_time_s']:.1f} s")
    click.echo(format_table(["constant", "lower", "upper"],
                            [[k, "-" if v["lower"] is None else f"{v['lower']:.4g}", f"{v['upper']:.4g}"]
                             for k, v in c.items()]))
    rows = []
    for x in r["certificates"]:
        row = CERTIFIERS.get(x["method"])
        note = "vacuous" if x["vacuous"] else ""
        if "status" in x:
            note = f"{row.skipped if row is not None else 'not propagated'} (cap)"
        elif x["method"] == "propagation_bridged":
            note = (f"real env w.p. ≥ {x['episode_guarantee']:.2f}; within: "
                    + ", ".join(f"{k} {v:.0%}" for k, v in x["within_certificate"].items()))
        elif row is not None and row.note is not None:
            note = row.note(x)
        rows.append([f"{x['eps']:g}", str(x["horizon"]), x["method"], _num(x["certified_rise"]),
                     _num(x["observed_rise_model"]), _yes(x["held_model"]), _num(x.get("observed_rise_env")),
                     _yes(x.get("held_env")), _num(x["certified_over_observed"]), note])
    click.echo(format_table(["ε", "T", "certificate", "certified rise", "found (f̂)", "held (f̂)", "found (env)",
                             "held (env)", "certified/found", "note"], rows))
    if "population" in r:
        _echo_population(r["population"])
    if plot_path is not None:
        click.echo(f"wrote {plot_path}")
    if "answer" in r:
        click.echo(r["answer"]["sentence"])


def _echo_population(population: list[dict[str, Any]]) -> None:
    """The statements over the initial-state distribution of ``certify bound --target-cost``, as a table."""
    if not population:
        return
    first = population[0]
    click.echo(f"over the initial-state distribution ({first['states']} independent reset draws): the share "
               f"certified ≤ C = {first['target']:g} and its lower bound at confidence {first['confidence']:g}")
    click.echo(format_table(
        ["ε", "T", "certificate", "certified share", "lower bound", "certified median / max", "found median / max"],
        [[f"{p['eps']:g}", str(p["horizon"]), p["method"], f"{p['certified_states']}/{p['states']}",
          f"{p['share_lower_bound']:.3f}", f"{_num(p['quantiles']['certified']['0.5'])} / "
          f"{_num(p['quantiles']['certified']['1'])}",
          f"{_num(p['quantiles']['found']['0.5'])} / {_num(p['quantiles']['found']['1'])}"] for p in population]))


@cli.command("budget")
@_env_option
@click.option("--target-cost", type=float, required=True, callback=validate.finite_float(0.0, low_open=True, example="1.0"),
              help="Target increase C > 0 of the episodic ψ-cost.")
@click.option("--horizon", type=int, default=None, callback=validate.positive_int,
              help="Episode length T of the certificates, at most the env's max_episode_steps (default: the env "
                   "profile's certificate_horizon).")
@click.option("--verify", is_flag=True,
              help="Attack at ε*/2, ε*, 2ε* and find ε_found(C), the least ε at which the sequence attack reaches C.")
@click.option("--episodes", type=int, default=8, show_default=True, callback=validate.positive_int)
@click.option("--quantile", type=float, default=None,
              callback=validate.finite_float(0.0, 1.0, low_open=True, high_open=True, example="0.9"),
              help="Also the budget at which the lower bound of the share of initial states certified ≤ C stays "
                   "≥ q (at --confidence, over the env's initial-state distribution).")
@_confidence_option
@_plot_option("the certified rise against ε with the target C and each ε* marked")
@_certificate_options
@_execution_options
@_certified_constants_options
@_common
def budget_command(env: str, target_cost: float, horizon: int | None, verify: bool, episodes: int,
                   quantile: float | None, confidence: float, plot_path: str | None, alpha_steps: int,
                   split_budget: float, difference: bool, backend: str, address: str | None, workers: int | None, chunk: int,
                   device: str, upper_bound: str, strict_sdp: bool, seed: int, models: str | None,
                   as_json: bool) -> None:
    """ε*(C) from each certificate: below ε* the rise of the episodic ψ-cost stays ≤ C."""
    validate.check_horizons(env, horizon)
    executor = _executor(backend, address, workers, chunk)
    _preload(env, models, _CERTIFIED_ROLES)
    horizon = horizon or _default_horizon(env)
    config = CertificateConfig(alpha_steps=alpha_steps, seed=seed, split_budget=split_budget, executor=executor,
                               device=device, difference=difference)
    with executor.session():
        r = budget_report(env, target_cost, horizon, models, seed, upper_bound=upper_bound, strict_sdp=strict_sdp,
                          episodes=episodes, verify=verify, config=config, quantile=quantile, confidence=confidence)
    if plot_path is not None:
        plot_budget(r, plot_path)
    if as_json:
        _emit_json(r)
        return
    click.echo(f"{r['env']}: target rise C = {target_cost:g} over T = {horizon}, {episodes} initial states "
               f"(trivial cap {min(r['trivial_cap']):.3g}–{max(r['trivial_cap']):.3g})")
    for key, e in r["eps_star"].items():
        shown = "∞" if key in r["eps_star_infinite"] else f"{e:.4g}"
        ratio = ""
        if verify and r["eps_star_over_eps_found"].get(key) is not None:
            ratio = f"  ({r['eps_star_over_eps_found'][key]:.3g} × ε_found)"
        click.echo(f"{key}: ε* = {shown}{ratio}")
        if verify and isinstance(r["verify"].get(key), list):
            for v in r["verify"][key]:
                click.echo(f"   ε={v['eps']:.4g}: rise found on f̂ {v['rise_model']:.4g} "
                           f"({'≤' if v['under_target_model'] else '>'} C), in the env {v['rise_env']:.4g} "
                           f"({'≤' if v['under_target_env'] else '>'} C)")
    for key, pb in r.get("population_budget", {}).items():
        shown = "∞" if pb["eps_infinite"] else (f"≥ {pb['eps']:.4g}" if pb.get("reached_eps_max") else f"{pb['eps']:.4g}")
        click.echo(f"{key}: share of initial states certified ≤ C stays ≥ {pb['quantile']:g} (confidence "
                   f"{pb['confidence']:g}) up to ε = {shown}" + (f" ({pb['reason']})" if "reason" in pb else ""))
    if verify:
        ef = r["eps_found"]
        click.echo(f"ε_found(C) = {'∞ (never reached)' if ef is None else f'{ef:.4g}'}: the least ε at which the "
                   "sequence attack on f̂ reaches C")
    _wrote_plot(plot_path, as_json)


@cli.command("check")
@_env_option
@click.option("--eps", "eps_list", default=None, callback=validate.eps_list,
              help="Comma-separated budgets (default: the env's grid).")
@click.option("--horizon", type=int, default=None, callback=validate.positive_int,
              help="Episode length T of the certificates, at most the env's max_episode_steps (default: the env "
                   "profile's certificate_horizon).")
@click.option("--episodes", type=int, default=8, show_default=True, callback=validate.positive_int)
@click.option("--eta", type=float, default=0.5, show_default=True,
              callback=validate.finite_float(0.0, 1.0, low_open=True, high_open=True, example="0.5"),
              help="Theorem 1's violation threshold η, in (0, 1).")
@_certified_constants_options
@_common
def check_command(env: str, eps_list: tuple[float, ...] | None, horizon: int | None, episodes: int, eta: float,
                  upper_bound: str, strict_sdp: bool, seed: int, models: str | None, as_json: bool) -> None:
    """Whether the paper's theorems' conditions hold on the trained models (Theorem 1, Lemmas 1–3)."""
    validate.check_horizons(env, horizon)
    eps = eps_list or env_grid(env)
    horizon = horizon or _default_horizon(env)
    _preload(env, models, (*_CERTIFIED_ROLES, "learner"))
    r = check_report(env, eps, horizon, episodes, eta, seed, models, upper_bound=upper_bound, strict_sdp=strict_sdp)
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
    for c in r["lemmas23"]:
        vac = r["vacuous_horizon"][f"{c['eps']:g}"].get(c["method"], "-")
        rows.append([f"{c['eps']:g}", c["method"], str(c["horizon"]), _num(c["certified_rise"]), _yes(c["held_model"]),
                     _yes(c.get("held_env")), "-" if vac == "-" else ("never" if vac is None else str(vac))])
    click.echo(format_table(["ε", "bound", "T", "rise bound", "held (f̂)", "held (env)", "Lipschitz form vacuous from T ="],
                            rows))


@cli.command("export-vnnlib")
@_env_option
@click.option("--eps", type=float, required=True, callback=validate.eps_value, help="ℓ∞ budget ε ≥ 0 of every δ_t.")
@click.option("--horizon", type=int, default=None, callback=validate.positive_int,
              help="Episode length T of the unrolled loop, at most the env's max_episode_steps (default: the env "
                   "profile's certificate_horizon).")
@click.option("--state", type=int, default=0, show_default=True, callback=validate.nonnegative_int,
              help="The initial state: the env reset with this seed (the STATE-th initial state of certify bound).")
@click.option("--out", type=click.Path(file_okay=False), required=True,
              help="Folder receiving loop.onnx, property.vnnlib, policy.onnx, problem.json, instances.csv and "
                   "README.md (created if missing).")
@click.option("--bound", type=float, default=None, callback=validate.finite_float(0.0, low_open=True, example="1.0"),
              help="B of the property Σψ − nominal ≤ B (default: this toolkit's certificate at ε).")
@click.option("--dtype", type=click.Choice(list(DTYPES)), default="float32", show_default=True,
              help="The network's float type (VNN-COMP's tools expect float32).")
@click.option("--clamp", type=click.Choice(list(CLAMPS)), default="relu", show_default=True,
              help="How the action box and the observation clip are written: relu (Relu/Add/Sub, read by every "
                   "piecewise-linear verifier) or minmax (Min/Max/Clip, as the closed loop computes them).")
@click.option("--force", is_flag=True, help="Replace the files of an earlier export in --out.")
@_common
def export_vnnlib_command(env: str, eps: float, horizon: int | None, state: int, out: str, bound: float | None,
                          dtype: str, clamp: str, force: bool, seed: int, models: str | None, as_json: bool) -> None:
    """Write the unrolled closed loop of one initial state as ONNX + VNN-LIB, for a complete verifier (docs/vnnlib.md)."""
    validate.check_horizons(env, horizon)
    validate.check_out_folder(out, hint="--out")
    _preload(env, models, _CERTIFIED_ROLES)
    horizon = horizon or _default_horizon(env)
    command = shlex.join(["certify", "export-vnnlib", *_env_args(), "--eps", repr(eps), "--horizon", str(horizon),
                          "--state", str(state), "--out", out, *(["--bound", repr(bound)] if bound is not None else []),
                          "--dtype", dtype, "--clamp", clamp, "--seed", str(seed),
                          *(["--models", models] if models else [])])
    r = export_vnnlib(env, eps, horizon, state, out, models=models, bound=bound, dtype=dtype, clamp=clamp, force=force,
                      command=command, config=CertificateConfig(seed=seed, threads=1))
    if as_json:
        _emit_json(r)
        return
    c = r["certificate"]
    click.echo(f"wrote {r['out']}: {', '.join(r['files'])}")
    click.echo(f"{r['env']}, state {r['state']}, ε = {r['eps']:g}, T = {r['horizon']}: property Σψ − nominal ≤ B with "
               f"nominal {r['nominal']:.6g}, B {r['bound']:.6g} ({r['bound_source']}); certificate {c['certified']:.4g}, "
               f"found {c['found']:.4g}, cap {c['trivial_cap']:.4g}")
    click.echo(f"checks: onnxruntime vs rollout {r['checks']['max_abs_gap']:.2g} on {r['checks']['sequences']} "
               f"sequences ({r['dtype']}), policy.onnx re-import {r['checks']['policy_reimport_max_gap']:.2g}; "
               f"export {r['export_time_s']:.1f} s, total {r['total_time_s']:.1f} s")


def main(argv: list[str] | None = None) -> NoReturn:
    """Console-script entry point."""
    cli.main(args=argv, prog_name="certify")  # exits with the command's status


if __name__ == "__main__":
    main()
