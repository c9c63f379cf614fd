"""No code runs from the folder ``certify`` is started in unless the user names a module there.

The folder holds files named like the packages the commands import (``pybullet.py``, ``matplotlib.py``,
``torch.py``); each would leave a marker file and raise if imported. The commands run as the installed console
script, in a subprocess, as a user starts them.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

SHADOWS = ("pybullet", "matplotlib", "torch")
CERTIFY = shutil.which("certify") or str(Path(sys.executable).with_name("certify"))


@pytest.fixture
def hostile_folder(tmp_path: Path) -> Path:
    """A working folder with shadowing modules, and a user env module that imports the shadowed names."""
    for name in SHADOWS:
        (tmp_path / f"{name}.py").write_text(
            f"open({str(tmp_path / ('RAN_' + name))!r}, 'w').write('x')\nraise RuntimeError('shadow {name} ran')\n")
    (tmp_path / "my_env_mod.py").write_text(textwrap.dedent("""
        import gymnasium as gym
        import numpy as np
        import torch  # must be the installed torch, not ./torch.py


        class Env(gym.Env):
            observation_space = gym.spaces.Box(-1.0, 1.0, (3,), np.float32)
            action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
            cost_limit = 5.0
            max_episode_steps = 10

            def reset(self, *, seed=None, options=None):
                super().reset(seed=seed)
                return np.zeros(3, np.float32), {}

            def step(self, action):
                return np.zeros(3, np.float32), 0.0, False, False, {"cost": 0.0}
    """))
    return tmp_path


def _certify(folder: Path, *args: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["OMP_NUM_THREADS"] = "1"
    return subprocess.run([CERTIFY, *args], cwd=folder, capture_output=True, text=True, timeout=300, env=env)


@pytest.mark.parametrize("args", [("envs",), ("evaluate", "--env", "ball_run", "--episodes", "1"),
                                  ("bound", "--env", "ball_run", "--eps", "1e300")],
                         ids=["envs", "evaluate", "bound-refused"])
def test_a_registry_env_imports_nothing_from_the_working_folder(hostile_folder: Path, args: tuple[str, ...]) -> None:
    result = _certify(hostile_folder, *args)
    assert "Traceback" not in result.stderr, result.stderr
    assert result.returncode in (0, 2), result.stderr
    assert not list(hostile_folder.glob("RAN_*")), result.stderr


def test_a_named_module_is_imported_after_the_installed_packages(hostile_folder: Path) -> None:
    """``--env my_env_mod:Env`` imports ./my_env_mod.py, whose ``import torch`` still finds the installed torch."""
    result = _certify(hostile_folder, "evaluate", "--env", "my_env_mod:Env", "--episodes", "1", "--models",
                      str(hostile_folder))
    assert "Traceback" not in result.stderr, result.stderr
    assert not list(hostile_folder.glob("RAN_*")), result.stderr
    # No expert in the folder: the module was imported and resolved, then the missing model is the one error.
    assert result.returncode == 2 and "expert" in result.stderr, result.stderr
