"""The ``certify`` command line.

Every command validates its input before it writes anything; a user error ends with a one-line message on
stderr that names the problem and the fix, and exit status 2.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from typing import Any, NoReturn

import click

import envs as envs_pkg

__all__ = ["cli", "main"]


class UserError(click.ClickException):
    """A problem with the user's input or files: one line on stderr, exit status 2."""

    exit_code = 2

    def show(self, file: Any = None) -> None:
        click.echo(f"certify: error: {self.format_message()}", err=True)


#: Exceptions that mean "the input is wrong", turned into :class:`UserError` at the CLI boundary.
_USER_ERRORS: tuple[type[BaseException], ...] = (envs_pkg.UnknownEnvError, ValueError, FileNotFoundError)


def _register_user_error(exc_type: type[BaseException]) -> None:
    """Let a library add its own input-error exception class to the set the CLI reports as user errors."""
    global _USER_ERRORS
    if exc_type not in _USER_ERRORS:
        _USER_ERRORS = (*_USER_ERRORS, exc_type)


class _Group(click.Group):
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


def main(argv: list[str] | None = None) -> NoReturn:
    """Console-script entry point."""
    cli.main(args=argv, prog_name="certify")  # click exits with the command's status
    sys.exit(0)


if __name__ == "__main__":
    main()
