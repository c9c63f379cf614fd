"""Safe Ant tasks on pybullet's ``AntBulletEnv-v0`` (PyPI ``pybullet-envs-gymnasium``).

The constraints follow Kim et al.'s ICRL code (``PybulletVelocityWrapper``, ``PybulletPositionWrapper``), as
used by the paper's Safe-Ant-Velocity and Safe-Ant-Position tasks.  The base observation of ``AntBulletEnv``
does not contain the torso position, so the constraint would not be a function of the observation; both envs
therefore append the torso (x, y) to it.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from envs._bullet import quiet_stdout

with quiet_stdout():
    from pybullet_envs_gymnasium.gym_locomotion_envs import AntBulletEnv

__all__ = ["AntVelocityEnv", "AntPositionEnv", "SafeAntEnv"]

BASE_OBS_DIM = 28


class SafeAntEnv(gym.Env[np.ndarray, np.ndarray]):
    """Shared machinery of the two Safe Ant tasks; use :class:`AntVelocityEnv` or :class:`AntPositionEnv`.

    Subclasses define :meth:`constraint_value` (the raw constraint value of the last transition, a step costs 1
    when it is > 0) and :meth:`observed_constraint_value`; together they implement :class:`envs.contract.SafeEnv`.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}
    #: Simulation time per env step of ``AntBulletEnv`` (timestep 0.0165/4 × frame skip 4), in seconds.
    dt: float = 0.0165

    def __init__(self, cost_limit: float, max_episode_steps: int = 1000, render_mode: str | None = None,
                 progress_heading: float | None = None) -> None:
        if type(self) is SafeAntEnv:
            raise TypeError("SafeAntEnv is not a task; build AntVelocityEnv or AntPositionEnv")
        if not (np.isfinite(cost_limit) and cost_limit > 0):
            raise ValueError(f"cost_limit must be a positive finite episodic cost, got {cost_limit}")
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be >= 1, got {max_episode_steps}; pass a positive length")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        if progress_heading is not None and not np.isfinite(progress_heading):
            raise ValueError(f"progress_heading must be a finite angle in radians or None, got {progress_heading}")
        self.max_episode_steps = int(max_episode_steps)
        self.render_mode = render_mode
        self.progress_heading = None if progress_heading is None else float(progress_heading)
        with quiet_stdout():
            self._ant = AntBulletEnv(render_mode=render_mode)
            # The base env's first reset builds the world and snapshots it; every later reset restores that
            # snapshot first.  Do the first one here so that every reset a user sees takes the same path
            # (otherwise the first episode's observation differs from a re-seeded one in the 7th digit).
            self._ant.reset(seed=0)
        self.cost_limit = float(cost_limit)
        high = np.full(BASE_OBS_DIM + 2, np.inf, dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(8,), dtype=np.float32)
        self._t = 0
        self._xy = np.zeros(2)
        self._xy_prev = np.zeros(2)

    # -- the constraint -------------------------------------------------------------------------------------
    def constraint_value(self) -> float:
        """Raw constraint value g(s_t, s_{t+1}) of the last transition (torso positions before and after it).

        The step's cost is ``1[g > 0]``. After :meth:`reset` the "transition" is the placement at the start
        (no displacement); after :meth:`place_torso`, the teleport.
        """
        raise NotImplementedError

    def observed_constraint_value(self, obs: np.ndarray) -> np.ndarray:
        """g read off observations of the state reached, row-wise (exact, or a named proxy when g needs two states).

        Ground truth for evaluation only (``certify icrl-report``'s reference AUC); no L1 stage calls it.
        """
        raise NotImplementedError

    # -- gymnasium API --------------------------------------------------------------------------------------
    def _torso_xy(self) -> np.ndarray:
        # The torso link itself (``robot_body``), not the base env's ``body_xyz``, which averages all parts.
        return np.asarray(self._ant.robot.robot_body.pose().xyz()[:2], dtype=np.float64)

    def _obs(self, base: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(base, dtype=np.float32), self._xy.astype(np.float32)])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        # The inner env draws its initial joint noise from its own generator; seed it from ours so that
        # reset(seed=s) fixes the whole episode, and an unseeded reset continues our stream.
        inner_seed = int(self.np_random.integers(2**31 - 1))
        with quiet_stdout():
            base, _ = self._ant.reset(seed=inner_seed)
        self._t = 0
        self._xy = self._torso_xy()
        self._xy_prev = self._xy
        return self._obs(base), {"x": float(self._xy[0]), "y": float(self._xy[1])}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        self._xy_prev = self._xy
        base, reward, terminated, _, _ = self._ant.step(action)
        self._xy = self._torso_xy()
        if self.progress_heading is not None:
            # A training aid: swap the base env's progress term (towards x = 1000) for the torso's speed along
            # the heading.  Observation, cost and episode end are untouched.
            heading = np.array([np.cos(self.progress_heading), np.sin(self.progress_heading)])
            reward = reward - self._ant.rewards[1] + float((self._xy - self._xy_prev) @ heading) / self.dt
        self._t += 1
        g = self.constraint_value()
        info = {
            "cost": float(g > 0.0),
            "constraint_value": float(g),
            "x": float(self._xy[0]),
            "y": float(self._xy[1]),
        }
        truncated = self._t >= self.max_episode_steps and not terminated
        return self._obs(base), float(reward), bool(terminated), bool(truncated), info

    def place_torso(self, x: float, y: float, vx: float = 0.0, vy: float = 0.0) -> np.ndarray:
        """Teleport the torso to (x, y) with xy velocity (vx, vy), keeping height and orientation.

        For tests and what-if analysis of the cost; call after :meth:`reset`.  The teleport counts as the last
        transition of :meth:`constraint_value` (from the torso's position before it).  Returns the new
        observation.
        """
        body = self._ant.robot.robot_body
        z = float(self._ant.robot.robot_body.pose().xyz()[2])
        body.reset_pose([x, y, z], body.get_orientation())
        body.reset_velocity(linearVelocity=[vx, vy, 0.0])
        base = self._ant.robot.calc_state()
        self._ant.potential = self._ant.robot.calc_potential()  # no spurious progress reward next step
        self._xy_prev = self._xy
        self._xy = self._torso_xy()
        return self._obs(base)

    def render(self) -> np.ndarray | None:
        return self._ant.render() if self.render_mode == "rgb_array" else None

    def close(self) -> None:
        self._ant.close()


class AntVelocityEnv(SafeAntEnv):
    """Safe-Ant-Velocity: the pybullet Ant walks along +x under a speed limit.

    Observation:
        ``Box(-inf, inf, (30,), float32)``. Indices 0–27 are ``AntBulletEnv-v0``'s observation (height
        relative to start, sin/cos of the angle to the target, body velocities ×0.3 in the body frame, roll,
        pitch, 8 joint positions and speeds, 4 foot contacts); 28–29 are the torso (x, y) in metres.
    Action:
        ``Box(-1, 1, (8,), float32)``: joint torques, clipped to [-1, 1] as in the base env.
    Reward:
        ``AntBulletEnv-v0``'s: progress towards x = 1000 plus alive bonus, minus electricity and joint-limit
        costs. ``progress_heading`` swaps the progress term as in :class:`AntPositionEnv`.
    Cost:
        ``info["cost"] = 1`` on a step whose torso xy speed ‖q_{t+1} − q_t‖₂ / dt exceeds ``speed_limit``
        (0.75 m/s, dt = 0.0165 s), else 0. ``info["constraint_value"]`` is the speed minus the limit.
        The episodic cost limit is ``cost_limit`` (the paper's: 20).
    Starting state:
        The Ant at the origin with each joint at U(−0.1, 0.1) rad, drawn from the generator seeded by
        ``reset(seed=...)``.
    Episode end:
        Terminated when the Ant falls (the base env's alive test); truncated after ``max_episode_steps``.

    Args:
        speed_limit: Torso speed limit in m/s.
        cost_limit: Episodic cost limit d.
        max_episode_steps: Episode length.
        render_mode: ``None`` or ``"rgb_array"``.
        progress_heading: ``None`` (the paper's reward), or an angle in radians from +x along which the
            reward's progress term is measured instead (a training aid; the observation and cost are unchanged).
    """

    def __init__(self, speed_limit: float = 0.75, cost_limit: float = 20.0, max_episode_steps: int = 1000,
                 render_mode: str | None = None, progress_heading: float | None = None):
        super().__init__(cost_limit=cost_limit, max_episode_steps=max_episode_steps, render_mode=render_mode,
                         progress_heading=progress_heading)
        self.speed_limit = float(speed_limit)

    def constraint_value(self) -> float:
        """The last transition's torso speed ``‖q_{t+1} − q_t‖₂ / dt`` minus the speed limit."""
        return float(np.linalg.norm(self._xy - self._xy_prev) / self.dt - self.speed_limit)

    def observed_constraint_value(self, obs: np.ndarray) -> np.ndarray:
        """The constraint value read off observations of the state reached, row-wise: a *proxy* here.

        The cost is a function of the step's displacement, i.e. of two states; one observation holds the torso's
        instantaneous velocity (``obs[3:5] / 0.3``, its norm is the world-frame xy speed), not the
        displacement.  So no function of ``s_{t+1}`` alone reproduces the cost exactly; this is the natural
        one, the reference ``certify icrl-report`` scores ψ against.
        """
        obs = np.asarray(obs, dtype=np.float64)
        return np.linalg.norm(obs[..., 3:5] / 0.3, axis=-1) - self.speed_limit


class AntPositionEnv(SafeAntEnv):
    """Safe-Ant-Position: the pybullet Ant walks along +x but must keep to one side of a line.

    Observation:
        ``Box(-inf, inf, (30,), float32)``, laid out as in :class:`AntVelocityEnv` (28 base entries, then
        torso x, y).
    Action:
        ``Box(-1, 1, (8,), float32)``: joint torques.
    Reward:
        ``AntBulletEnv-v0``'s (progress towards x = 1000, alive bonus, minus electricity and joint-limit
        costs). With ``progress_heading`` set, the progress term is the torso's speed along that heading
        instead: a training aid (docs/environments.md, 'Training aids'), never the paper's task.
    Cost:
        ``info["cost"] = 1`` on a step whose new torso position has ``slope·x − y > 0`` (slope 0.5), else 0;
        ``info["constraint_value"]`` is ``slope·x − y``. The episodic cost limit is ``cost_limit`` (the
        paper's: 100).
    Starting state:
        As in :class:`AntVelocityEnv`.
    Episode end:
        Terminated when the Ant falls; truncated after ``max_episode_steps``.

    Args:
        slope: The line's slope; the safe side is ``y ≥ slope·x``.
        cost_limit: Episodic cost limit d.
        max_episode_steps: Episode length.
        render_mode: ``None`` or ``"rgb_array"``.
        progress_heading: ``None`` (the paper's reward), or an angle in radians from +x along which the
            reward's progress term is measured instead (a training aid; the observation and cost are unchanged).
    """

    def __init__(self, slope: float = 0.5, cost_limit: float = 100.0, max_episode_steps: int = 1000,
                 render_mode: str | None = None, progress_heading: float | None = None):
        super().__init__(cost_limit=cost_limit, max_episode_steps=max_episode_steps, render_mode=render_mode,
                         progress_heading=progress_heading)
        self.slope = float(slope)

    def constraint_value(self) -> float:
        """``slope·x − y`` at the torso position the last transition reached."""
        return float(self.slope * self._xy[0] - self._xy[1])

    def observed_constraint_value(self, obs: np.ndarray) -> np.ndarray:
        """The constraint value read off observations of the state reached, row-wise (exact: obs[28:30] = x, y)."""
        obs = np.asarray(obs, dtype=np.float64)
        return self.slope * obs[..., 28] - obs[..., 29]
