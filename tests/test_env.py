"""The batched swarm environment, its action mapping and the gymnasium wrapper."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from common.config import EnvConfig, StepMode
from common.sim.default_scenarios import default_2d, default_3d
from common.sim.env import Dynamics, SwarmEnv, normalize_states
from common.sim.gym_env import UavEnv
from common.sim.path_score import path_return
from common.sim.scenario import Scenario
from common.types import Outcome


def test_action_mapping_round_trip(rng) -> None:
    sc = default_3d()
    dyn = Dynamics(sc, EnvConfig())
    actions = rng.uniform(-1, 1, size=(500, 4))
    dirs, lengths = dyn.decode(actions)
    np.testing.assert_allclose(np.linalg.norm(dirs, axis=1), 1.0)
    assert lengths.min() >= 0.01 and lengths.max() <= 2.0
    np.testing.assert_allclose(lengths, 0.01 + (actions[:, 0] + 1) / 2 * 1.99)
    back_dirs, back_lengths = dyn.decode(dyn.encode(dirs, lengths))
    np.testing.assert_allclose(back_dirs, dirs, atol=1e-12)
    np.testing.assert_allclose(back_lengths, lengths, atol=1e-12)
    # out-of-range actor outputs are clipped; a zero direction maps to the first axis
    dirs, lengths = dyn.decode(np.array([[5.0, 0.0, 0.0, 0.0], [-3.0, 0.0, 2.0, 0.0]]))
    assert lengths.tolist() == [2.0, 0.01]
    np.testing.assert_array_equal(dirs, [[1, 0, 0], [0, 1, 0]])


def test_fixed_step_mode_ignores_the_length_output(rng) -> None:
    dyn = Dynamics(default_2d(), EnvConfig(step_mode=StepMode.FIXED, fixed_step=0.6))
    _, lengths = dyn.decode(rng.uniform(-1, 1, size=(100, 3)))
    assert np.all(lengths == 0.6)


def test_finished_uavs_stay_finished_until_reset() -> None:
    sc = Scenario(
        dim=2,
        bounds=[(0, 10), (0, 10)],
        obstacles=[{"center": [5, 2], "radius": 1}],
        goal={"center": [5, 8], "radius": 1},
        starts=[[5, 4.5], [5, 5.5], [1, 1]],
    )
    env = SwarmEnv(sc, EnvConfig(max_steps=3, route_step=None))
    up, down, right = [1, 0, 1], [1, 0, -1], [-0.9, 1, 0]  # long step up/down, short step right
    step = env.step(np.array([up, down, right], float))
    assert step.result.outcome.tolist() == [Outcome.MOVED, Outcome.MOVED, Outcome.MOVED]
    step = env.step(np.array([up, down, right], float))
    assert step.result.outcome[0] == Outcome.GOAL and step.result.outcome[1] == Outcome.COLLISION
    assert step.done.tolist() == [True, True, False]
    frozen = env.positions.copy()
    step = env.step(np.array([down, up, right], float))  # the finished two must not move
    assert step.active.tolist() == [False, False, True]
    np.testing.assert_array_equal(env.positions[:2], frozen[:2])
    assert step.result.reward[:2].tolist() == [0.0, 0.0] and step.result.discount[:2].tolist() == [
        1,
        1,
    ]
    assert step.truncated.tolist() == [False, False, True]  # third UAV hit max_steps = 3
    assert not step.result.terminal[2] and env.outcome[2] == Outcome.MAX_STEPS
    assert env.done.all() and env.steps.tolist() == [2, 2, 3]
    env.reset()
    assert not env.done.any() and env.steps.sum() == 0
    np.testing.assert_array_equal(env.positions, sc.start_points)


def test_episode_return_equals_path_return_of_its_path(rng) -> None:
    sc = default_2d()
    cfg = EnvConfig()
    env = SwarmEnv(sc, cfg)
    trace = [env.positions.copy()]
    while not env.done.all():
        env.step(rng.uniform(-1, 1, size=(env.n, 3)))
        trace.append(env.positions.copy())
    paths = np.stack(trace, axis=1)
    for j in range(0, env.n, 9):
        score = path_return(paths[j, : env.steps[j] + 1], sc, cfg)
        assert score.ret == pytest.approx(env.returns[j], rel=1e-12)
        assert score.length == pytest.approx(env.lengths[j], rel=1e-12)


def test_normalized_states_span_minus_one_to_one() -> None:
    sc = default_2d()
    np.testing.assert_allclose(
        normalize_states(sc, np.array([[0, 0], [10, 10], [5, 2.5]])), [[-1, -1], [1, 1], [0, -0.5]]
    )


@pytest.mark.parametrize("make", [default_2d, default_3d])
def test_gymnasium_wrapper_passes_check_env(make) -> None:
    env = UavEnv(make())
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0, options={"start_index": 3})
    np.testing.assert_allclose(
        obs, normalize_states(env.scenario, env.scenario.start_points[3]), atol=1e-6
    )
    _, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert {"discount", "outcome", "length"} <= info.keys()
    assert 0 < info["discount"] < 1


def test_gymnasium_make_registers_the_env_and_honours_a_given_start() -> None:
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    import rvsdrl  # noqa: F401  (registers rvsdrl/Uav-v0)

    env = gymnasium.make("rvsdrl/Uav-v0", scenario="default-2d", render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    obs, info = env.reset(seed=0, options={"start": [1.0, 9.0]})
    assert info["start"] == [1.0, 9.0] and info["start_index"] is None
    sc = env.unwrapped.scenario
    assert np.allclose(obs, (np.array([1.0, 9.0]) - sc.low) / (sc.high - sc.low) * 2 - 1)
    env.step(env.action_space.sample())
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.dtype == np.uint8
    with pytest.raises(ValueError, match="inside an obstacle"):
        env.reset(options={"start": sc.obstacles[0].center})
    with pytest.raises(ValueError, match="2 finite coordinates"):
        env.reset(options={"start": [1.0, 2.0, 3.0]})
    env.close()
