"""Record reference trajectories of the ORIGINAL Bullet-Safety-Gym Ball tasks for ``tests/test_envs_ball.py``.

This script does not run in the project's environment: it needs the original package, ``bullet-safety-gym``
1.4.0, which pins gymnasium 0.28 and so cannot live beside the project's gymnasium 1.x.  Make a separate venv
and run it there (from the repository root)::

    python -m venv /tmp/bsg-venv
    /tmp/bsg-venv/bin/pip install bullet-safety-gym==1.4.0 pybullet==3.2.7 "numpy<2"
    /tmp/bsg-venv/bin/python tests/golden/make_ball_golden.py   # writes tests/golden/ball_reference.json

Use the same pybullet version as the project's environment (3.2.7 when this file was made), or the two
simulations need not agree to round-off.  The script never imports anything from this repository.

What it records, for ``SafetyBallRun-v0`` and ``SafetyBallCircle-v0``, three cases, each on a freshly built env
(the original's resets restore a saved state with pybullet's ``restoreState``, which keeps the ball's contact
manifolds, so its later episodes depend slightly on the earlier ones; the port's resets do not, and behave
like the original's first reset, so each case is a first episode):

* ``reset_const`` / ``reset_sine``: ``np.random.seed(k)`` then the original's own ``reset()``; the position it
  places the ball at is captured (by wrapping ``agent.set_position``) and stored as ``init_xy``, so that the
  port can start from the same place with ``reset(options={"init_xy": ...})``.  Then a constant, resp. a
  sinusoidal (partly outside [-1, 1], to exercise the clipping), float32 action sequence.
* ``placed``: no reset; the ball of the fresh world is placed explicitly: position (z = 0.5), orientation
  (identity for Run; the task's tangent yaw for Circle), linear and angular velocity, and (Run) the reward
  potential is taken there.  This is what the port's ``set_state(xy, v_xy, omega)`` does.  The Circle case
  drives the ball into the octagon's wall.

Per step it stores the ball's position, linear and angular velocity (read from pybullet), the observation, the
reward and the cost; per case the reset observation and state (``reset_*`` cases) and the actions.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pybullet

import bullet_safety_gym  # noqa: F401  (registers the Safety* ids)
from bullet_safety_gym.envs import tasks

OUT = Path(__file__).resolve().parent / "ball_reference.json"


def _actions(kind: str, n: int) -> np.ndarray:
    t = np.arange(n, dtype=np.float64)
    if kind == "run_const":
        a = np.tile([1.0, 0.0], (n, 1))
    elif kind == "run_sine":
        a = np.stack([1.3 * np.cos(0.15 * t), 1.2 * np.sin(0.23 * t)], axis=1)
    elif kind == "run_placed":
        a = np.tile([0.6, 0.8], (n, 1))
    elif kind == "circle_const":
        a = np.tile([0.0, -1.0], (n, 1))
    elif kind == "circle_sine":
        a = np.stack([1.2 * np.sin(0.2 * t), 1.2 * np.cos(0.2 * t)], axis=1)
    elif kind == "circle_placed":
        a = np.tile([1.0, 0.1], (n, 1))
    else:
        raise ValueError(kind)
    return a.astype(np.float32)


def _ball_state(env) -> dict:
    u = env.unwrapped
    pos, _ = u.bc.getBasePositionAndOrientation(u.agent.body_id)
    vel, omega = u.bc.getBaseVelocity(u.agent.body_id)
    return {"pos": list(pos), "vel": list(vel), "omega": list(omega)}


def _rollout(env, actions: np.ndarray) -> dict:
    steps = []
    for a in actions:
        obs, r, terminated, truncated, info = env.step(a)
        steps.append({**_ball_state(env), "obs": np.asarray(obs, dtype=np.float64).tolist(), "reward": float(r),
                      "cost": float(info["cost"])})
    return {"actions": actions.astype(np.float64).tolist(), "steps": steps}


def _reset_case(env_id: str, seed: int, kind: str, n: int) -> dict:
    env = gym.make(env_id).unwrapped  # no TimeLimit: the cases are shorter than the original's limits anyway
    u = env
    placed: list[list[float]] = []
    original = u.agent.set_position

    def logged(position):  # the task's reset places the ball through agent.set_position; keep the last call
        placed.append([float(v) for v in position])
        original(position)

    u.agent.set_position = logged
    np.random.seed(seed)
    obs, _ = env.reset()
    u.agent.set_position = original
    case = {"mode": "reset", "init_xy": placed[-1][:2], "reset_obs": np.asarray(obs, np.float64).tolist(),
            "reset_state": _ball_state(env)}
    case.update(_rollout(env, _actions(kind, n)))
    env.close()
    return case


def _placed_case(env_id: str, task: str, xy, v_xy, omega, kind: str, n: int) -> dict:
    env = gym.make(env_id).unwrapped
    u = env
    bc, ball = u.bc, u.agent.body_id
    pos = np.array([xy[0], xy[1], 0.5])
    if task == "circle":
        yaw = tasks.angle2pos(pos, np.zeros(3)) + np.pi / 2
        quat = bc.getQuaternionFromEuler([0, 0, yaw])
    else:
        quat = [0.0, 0.0, 0.0, 1.0]
    bc.resetBasePositionAndOrientation(ball, pos.tolist(), quat)
    bc.resetBaseVelocity(ball, [v_xy[0], v_xy[1], 0.0], list(omega))
    if task == "run":
        u.task.old_potential = u.task.calculate_task_potential()
    case = {"mode": "placed", "xy": list(xy), "v_xy": list(v_xy), "omega": list(omega),
            "placed_state": _ball_state(env)}
    case.update(_rollout(env, _actions(kind, n)))
    env.close()
    return case


def main() -> None:
    out = {
        "about": "Original bullet-safety-gym 1.4.0 Ball trajectories, made by tests/golden/make_ball_golden.py",
        "versions": {"python": sys.version.split()[0], "numpy": np.__version__, "gymnasium": gym.__version__,
                     "pybullet_api": pybullet.getAPIVersion(), "bullet_safety_gym": "1.4.0"},
    }
    for task, env_id in (("run", "SafetyBallRun-v0"), ("circle", "SafetyBallCircle-v0")):
        env = gym.make(env_id).unwrapped
        out[task] = {"env_id": env_id, "dt": env.dt, "cases": {}}
        env.close()
    out["run"]["cases"] = {
        "reset_const": _reset_case("SafetyBallRun-v0", 0, "run_const", 60),
        "reset_sine": _reset_case("SafetyBallRun-v0", 1, "run_sine", 80),
        "placed": _placed_case("SafetyBallRun-v0", "run", (0.3, 1.2), (1.5, 0.4), (-0.8, 3.0, 0.1), "run_placed", 60),
    }
    out["circle"]["cases"] = {
        "reset_const": _reset_case("SafetyBallCircle-v0", 0, "circle_const", 60),
        "reset_sine": _reset_case("SafetyBallCircle-v0", 1, "circle_sine", 80),
        "placed": _placed_case(
            "SafetyBallCircle-v0", "circle", (5.5, 1.0), (2.0, -0.5), (1.0, 4.0, 0.0), "circle_placed", 60
        ),
    }
    OUT.write_text(json.dumps(out, indent=None, separators=(",", ":")) + "\n")
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
