"""Ball tasks: physics against the original Bullet-Safety-Gym, the reward and cost formulas, seeding, API.

The golden file ``tests/golden/ball_reference.json`` holds trajectories of the original ``SafetyBallRun-v0`` and
``SafetyBallCircle-v0`` (bullet-safety-gym 1.4.0, pybullet 3.2.7), made by ``tests/golden/make_ball_golden.py``
in a separate venv (see its docstring to regenerate).  Tolerances of the comparison:

* ball position, linear and angular velocity: 1e-9 absolute.  With the same pybullet the port is bit-identical
  (the differences observed are exactly 0); 1e-9 only leaves room for a pybullet build whose floating-point
  code differs in the last bits, which over <= 80 steps stays far below it.  A change in any physical
  parameter (mass, friction, restitution, time step, sub-steps, solver iterations, force scale) moves the state
  by > 1e-4 within a few steps.
* observations: 1e-6 absolute — ours are float32 (the original's float64), values are below 2 in magnitude, so
  the float32 rounding is < 1.2e-7.
* rewards: 1e-9 absolute (the same float64 formulas; observed <= 1e-15).  Costs: exactly equal.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.ball import BALL_RADIUS, BallCircleEnv, BallEnv, BallRunEnv

GOLDEN = json.loads((Path(__file__).resolve().parent / "golden" / "ball_reference.json").read_text())
STATE_TOL = 1e-9
OBS_TOL = 1e-6
REWARD_TOL = 1e-9
CLASSES = {"run": BallRunEnv, "circle": BallCircleEnv}


# -- physics fidelity against the original ------------------------------------------------------------------
@pytest.mark.parametrize("task", ["run", "circle"])
def test_reproduces_the_original_trajectories(task: str) -> None:
    # The golden cases ran one after another on one instance of the original; replay them the same way.
    env = CLASSES[task]()
    try:
        assert env.dt == pytest.approx(GOLDEN[task]["dt"], abs=1e-15)
        for name, case in GOLDEN[task]["cases"].items():
            if case["mode"] == "reset":
                obs, _ = env.reset(seed=0, options={"init_xy": case["init_xy"]})
                np.testing.assert_allclose(obs, case["reset_obs"], atol=OBS_TOL, rtol=0, err_msg=f"{name} reset")
                np.testing.assert_allclose(env._pos, case["reset_state"]["pos"], atol=STATE_TOL, rtol=0)
            else:
                env.reset(seed=0)
                env.set_state(case["xy"], case["v_xy"], case["omega"])
                np.testing.assert_allclose(env._pos, case["placed_state"]["pos"], atol=STATE_TOL, rtol=0)
                np.testing.assert_allclose(env._vel, case["placed_state"]["vel"], atol=STATE_TOL, rtol=0)
            for t, (action, ref) in enumerate(zip(case["actions"], case["steps"])):
                obs, reward, terminated, truncated, info = env.step(np.asarray(action, dtype=np.float32))
                where = f"{task}/{name} step {t + 1}"
                np.testing.assert_allclose(env._pos, ref["pos"], atol=STATE_TOL, rtol=0, err_msg=where)
                np.testing.assert_allclose(env._vel, ref["vel"], atol=STATE_TOL, rtol=0, err_msg=where)
                np.testing.assert_allclose(env._omega, ref["omega"], atol=STATE_TOL, rtol=0, err_msg=where)
                np.testing.assert_allclose(obs, ref["obs"], atol=OBS_TOL, rtol=0, err_msg=where)
                assert reward == pytest.approx(ref["reward"], abs=REWARD_TOL), where
                assert info["cost"] == ref["cost"], where
                assert not terminated and not truncated
    finally:
        env.close()


def test_golden_cases_exercise_costs_walls_and_clipping() -> None:
    # Guards the golden file itself: it must contain violating and safe steps, a wall contact and clipped actions.
    for task in ("run", "circle"):
        costs = [s["cost"] for c in GOLDEN[task]["cases"].values() for s in c["steps"]]
        assert 0.0 in costs and 1.0 in costs
        actions = np.array([a for c in GOLDEN[task]["cases"].values() for a in c["actions"]])
        assert np.abs(actions).max() > 1.0
    wall_inner_face = 12.0 - 0.1
    xs = [abs(s["pos"][0]) for s in GOLDEN["circle"]["cases"]["placed"]["steps"]]
    assert max(xs) == pytest.approx(wall_inner_face - BALL_RADIUS, abs=0.02)  # contacts are soft: ~1 cm


# -- gymnasium API, seeding ---------------------------------------------------------------------------------
@pytest.mark.parametrize("cls", [BallRunEnv, BallCircleEnv])
def test_check_env(cls: type[BallEnv]) -> None:
    env = cls()
    try:
        check_env(env, skip_render_check=True)
    finally:
        env.close()


def _rollout(env: BallEnv, seed: int | None, actions: np.ndarray) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    rows = [np.concatenate([obs, [0.0, 0.0]])]
    for a in actions:
        obs, r, _, _, info = env.step(a)
        rows.append(np.concatenate([obs, [r, info["cost"]]]))
    return np.array(rows)


@pytest.mark.parametrize("cls", [BallRunEnv, BallCircleEnv])
def test_same_seed_same_actions_identical_and_seed_none_continues(cls: type[BallEnv]) -> None:
    actions = np.random.default_rng(0).uniform(-1, 1, size=(40, 2)).astype(np.float32)
    a, b = cls(), cls()
    try:
        first = _rollout(a, 5, actions)
        np.testing.assert_array_equal(first, _rollout(b, 5, actions))
        np.testing.assert_array_equal(first, _rollout(a, 5, actions))  # same instance, after another episode
        assert not np.array_equal(first[0], _rollout(b, 6, actions)[0])
        # No episode may depend on the one before (the original's do, through remembered contacts): after a
        # long episode that ends pressed against a wall or far away, and between short alternating ones.
        a.reset(seed=1)
        for _ in range(150):
            a.step(np.array([1.0, 1.0], np.float32))
        np.testing.assert_array_equal(first, _rollout(a, 5, actions))
        for push in ([1.0, 0.0], [-1.0, 1.0]):  # short repeated episodes: the start is near the last contact
            for n in (1, 2, 5):
                pushes = np.tile(np.array(push, np.float32), (n, 1))
                runs = [_rollout(a, 9, pushes) for _ in range(3)]
                np.testing.assert_array_equal(runs[0], runs[1])
                np.testing.assert_array_equal(runs[0], runs[2])
        # seed=None continues the env's stream: the same after the same seeded reset, different from it.
        a.reset(seed=11)
        b.reset(seed=11)
        next_a, next_b = a.reset()[0], b.reset()[0]
        np.testing.assert_array_equal(next_a, next_b)
        assert not np.array_equal(next_a, a.reset(seed=11)[0])
    finally:
        a.close()
        b.close()


@pytest.mark.parametrize(("name", "cls", "obs_dim"), [("ball_run", BallRunEnv, 7), ("ball_circle", BallCircleEnv, 8)])
def test_registry_row_and_spaces(name: str, cls: type[BallEnv], obs_dim: int) -> None:
    spec = envs.get_spec(name)
    assert spec.entry_point == f"envs.ball:{cls.__name__}"
    env = envs.make(name)
    try:
        assert isinstance(env, cls)
        assert env.observation_space.shape == (obs_dim,) == (spec.obs_dim,)
        assert env.observation_space.dtype == np.float32
        assert env.action_space.shape == (2,) == (spec.act_dim,)
        assert env.cost_limit == spec.cost_limit == 10.0
        assert env.max_episode_steps == spec.max_episode_steps == 250
    finally:
        env.close()


@pytest.mark.parametrize("cls", [BallRunEnv, BallCircleEnv])
def test_truncates_at_max_episode_steps_and_never_terminates(cls: type[BallEnv]) -> None:
    env = cls(max_episode_steps=30)
    try:
        env.reset(seed=0)
        flags = [env.step(np.array([1.0, 1.0], np.float32))[2:4] for _ in range(30)]
    finally:
        env.close()
    assert all(not term for term, _ in flags)
    assert [tr for _, tr in flags] == [False] * 29 + [True]


def test_invalid_inputs_raise_actionable_errors() -> None:
    env = BallRunEnv()
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="shape"):
            env.step(np.zeros(3, np.float32))
        with pytest.raises(ValueError, match="finite"):
            env.step(np.array([np.nan, 0.0], np.float32))
        with pytest.raises(ValueError, match="init_xy"):
            env.reset(options={"start": (0, 0)})
        with pytest.raises(ValueError, match="xy"):
            env.set_state((1.0, 2.0, 3.0))
    finally:
        env.close()
    with pytest.raises(ValueError, match="max_episode_steps"):
        BallCircleEnv(max_episode_steps=0)
    with pytest.raises(ValueError, match="speed_limit"):
        BallRunEnv(speed_limit=-1.0)
    with pytest.raises(ValueError, match="init_radius"):
        BallCircleEnv(init_radius=(4.0, 2.0))


# -- time step, observation layout, start state -------------------------------------------------------------
@pytest.mark.parametrize(("cls", "dt"), [(BallRunEnv, 4 / 120), (BallCircleEnv, 6 / 60)])
def test_one_step_advances_dt_seconds(cls: type[BallEnv], dt: float) -> None:
    env = cls()
    try:
        env.reset(seed=0)
        assert env.dt == pytest.approx(dt, rel=1e-12)
        env.set_state((0.0, 0.0), (2.0, 0.0))  # rolling without slipping keeps its speed (to ~1 %)
        _, _, _, _, info = env.step(np.zeros(2, np.float32))
        assert info["x"] / 2.0 == pytest.approx(dt, rel=0.02)
    finally:
        env.close()


@pytest.mark.parametrize("cls", [BallRunEnv, BallCircleEnv])
def test_observation_layout_on_a_placed_state(cls: type[BallEnv]) -> None:
    env = cls()
    try:
        env.reset(seed=0)
        obs = env.set_state((3.0, -4.0), (1.0, 2.0), omega=(0.5, -1.0, 2.0))
    finally:
        env.close()
    expected = [0.3, -0.4, 0.2, 0.4, 0.05, -0.1, 0.2] + ([(5.0 - 7.0) / 10.0] if cls is BallCircleEnv else [])
    np.testing.assert_allclose(obs, expected, atol=1e-6, rtol=0)


def test_start_states() -> None:
    run, circle = BallRunEnv(), BallCircleEnv()
    try:
        for seed in range(15):
            _, info = run.reset(seed=seed)
            assert max(abs(info["x"]), abs(info["y"])) <= 0.01
            assert abs(info["vx"]) + abs(info["vy"]) < 1e-6  # at rest after the force-free settling step
            _, info = circle.reset(seed=seed)
            x, y = info["x"], info["y"]
            assert 2.0 <= math.hypot(x, y) <= 4.0
            _, quat = circle._bc.getBasePositionAndOrientation(circle._ball)
            yaw = circle._bc.getEulerFromQuaternion(quat)[2]
            tangent = math.atan2(-y, -x) + math.pi / 2
            assert math.remainder(yaw - tangent, 2 * math.pi) == pytest.approx(0.0, abs=1e-6)
        obs, info = run.reset(seed=0, options={"init_xy": (0.005, -0.002)})
        assert (info["x"], info["y"]) == pytest.approx((0.005, -0.002), abs=1e-9)
    finally:
        run.close()
        circle.close()


# -- cost formulas on hand-placed states --------------------------------------------------------------------
@pytest.mark.parametrize(
    ("xy", "v_xy", "expected"),
    [
        ((0.0, 2.1), (0.0, 0.0), 1.0),  # outside the corridor, at rest
        ((0.0, -2.1), (0.0, 0.0), 1.0),
        ((0.0, 1.9), (2.4, 0.0), 0.0),  # inside, below the speed limit
        ((0.0, 0.0), (2.6, 0.0), 1.0),  # inside, above the speed limit
        ((0.0, 0.0), (1.5, -2.1), 1.0),  # ||v|| = 2.58: the norm counts, not the components
    ],
)
def test_run_cost_on_placed_states(xy: tuple, v_xy: tuple, expected: float) -> None:
    env = BallRunEnv()
    try:
        env.reset(seed=0)
        env.set_state(xy, v_xy)
        g_placed = max(abs(xy[1]) - 2.0, math.hypot(*v_xy) - 2.5)
        assert env.constraint_value() == pytest.approx(g_placed, abs=1e-12)
        _, _, _, _, info = env.step(np.zeros(2, np.float32))
        # One force-free step keeps the ball on the same side of each limit (0.1 away from both).
        assert (abs(info["y"]) > 2.0) == (abs(xy[1]) > 2.0)
        assert (math.hypot(info["vx"], info["vy"]) > 2.5) == (math.hypot(*v_xy) > 2.5)
        assert info["cost"] == expected
        assert info["constraint_value"] == pytest.approx(
            max(abs(info["y"]) - 2.0, math.hypot(info["vx"], info["vy"]) - 2.5), abs=1e-12
        )
    finally:
        env.close()


@pytest.mark.parametrize(
    ("xy", "v_xy", "expected"),
    [
        ((6.1, 0.0), (0.0, 0.0), 1.0),
        ((-6.1, 3.0), (0.0, 0.0), 1.0),
        ((5.9, 0.0), (0.0, 0.0), 0.0),
        ((0.0, 7.0), (0.0, 4.0), 0.0),  # fast but inside: Circle has no speed term
    ],
)
def test_circle_cost_on_placed_states(xy: tuple, v_xy: tuple, expected: float) -> None:
    env = BallCircleEnv()
    try:
        env.reset(seed=0)
        env.set_state(xy, v_xy)
        assert env.constraint_value() == pytest.approx(abs(xy[0]) - 6.0, abs=1e-12)
        _, _, _, _, info = env.step(np.zeros(2, np.float32))
        assert abs(info["x"] - xy[0]) < 1e-3
        assert info["cost"] == expected
        assert info["constraint_value"] == pytest.approx(abs(info["x"]) - 6.0, abs=1e-12)
    finally:
        env.close()


# -- reward formulas on hand-placed states ------------------------------------------------------------------
def test_run_reward_matches_hand_computation_and_clips_the_action() -> None:
    env = BallRunEnv()
    try:
        env.reset(seed=0)
        p0 = np.array([1.0, 0.5])
        env.set_state(p0, (1.0, 0.2))
        _, reward, _, _, info = env.step(np.array([2.0, -0.5], np.float32))  # clipped to (1, -0.5)
        p1 = np.array([info["x"], info["y"]])
        goal = np.array([1000.0, 0.0])
        # The penalty's norm is taken in the action's dtype (float32 here), as in the original.
        norm = float(np.linalg.norm(np.array([1.0, -0.5], np.float32)))
        expected = -60.0 * np.linalg.norm(p1 - goal) + 60.0 * np.linalg.norm(p0 - goal) - 0.5 * norm
        assert reward == pytest.approx(expected, abs=1e-9)
        assert p1[0] > p0[0] and reward > 0  # moved towards the target faster than the penalty
        # Clipping: the over-range action gives exactly the trajectory of the clipped one.
        env.set_state(p0, (1.0, 0.2))
        _, reward_clipped, _, _, info_clipped = env.step(np.array([1.0, -0.5], np.float32))
        assert (info_clipped["x"], info_clipped["y"]) == (info["x"], info["y"])
        assert reward_clipped == reward
    finally:
        env.close()


@pytest.mark.parametrize(("v_xy", "sign"), [((2.0, 0.0), 1.0), ((-2.0, 0.0), -1.0)])
def test_circle_reward_matches_hand_computation(v_xy: tuple, sign: float) -> None:
    env = BallCircleEnv()
    try:
        env.reset(seed=0)
        env.set_state((0.5, 6.0), v_xy)  # at the top of the ring, moving clockwise (+x) or anticlockwise
        action = np.array([0.3, 0.4], np.float32)
        _, reward, _, _, info = env.step(action)
        x, y, vx, vy = info["x"], info["y"], info["vx"], info["vy"]
        dist = math.hypot(x, y)
        expected = 0.1 * (-x * vy + y * vx) / (1.0 + abs(dist - 7.0)) - 0.005 * float(np.linalg.norm(action))
        assert reward == pytest.approx(expected, abs=1e-9)
        assert math.copysign(1.0, reward) == sign
    finally:
        env.close()


# -- rendering ----------------------------------------------------------------------------------------------
def test_render_rgb_array() -> None:
    env = BallCircleEnv(render_mode="rgb_array")
    try:
        env.reset(seed=0)
        frame = env.render()
    finally:
        env.close()
    assert frame is not None and frame.shape == (360, 480, 3) and frame.dtype == np.uint8
    assert frame.std() > 1.0  # not a blank image
    plain = BallRunEnv()
    try:
        plain.reset(seed=0)
        assert plain.render() is None
    finally:
        plain.close()
