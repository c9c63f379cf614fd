"""The ``certify`` CLI: output formats, errors as one line with exit status 2."""

from __future__ import annotations

import json

from click.testing import CliRunner

import envs
from certify.app.cli import cli


def test_envs_table_lists_all_envs() -> None:
    result = CliRunner().invoke(cli, ["envs"])
    assert result.exit_code == 0, result.output
    for spec in envs.REGISTRY.values():
        assert spec.name in result.output
        assert spec.gym_id in result.output


def test_envs_json_is_the_registry() -> None:
    result = CliRunner().invoke(cli, ["envs", "--json"])
    assert result.exit_code == 0
    rows = json.loads(result.output)
    assert [r["name"] for r in rows] == envs.env_names()
    for row in rows:
        spec = envs.get_spec(row["name"])
        assert (row["obs_dim"], row["act_dim"], row["cost_limit"]) == (spec.obs_dim, spec.act_dim, spec.cost_limit)


def test_help_on_every_command() -> None:
    runner = CliRunner()
    assert runner.invoke(cli, ["--help"]).exit_code == 0
    for name in cli.commands:
        result = runner.invoke(cli, [name, "--help"])
        assert result.exit_code == 0, (name, result.output)
        assert "Usage" in result.output
