"""The learning curves put each log line at its own episode and run to each run's end."""

from __future__ import annotations

import numpy as np

from rvsdrl.report import by_episode


def test_thinned_logs_keep_their_episodes_and_curves_run_to_the_longest_end() -> None:
    short = [{"episode": e, "swarm_return": 1.0} for e in (1, 5, 10)]  # thinned, 10 episodes
    long = [{"episode": e, "swarm_return": 3.0, **({"greedy_swarm_return": 7.0} if e == 20 else {})}
            for e in (1, 5, 10, 20, 1500)]  # fmt: skip
    ep, mean, std = by_episode([short, long], "swarm_return")
    assert ep.tolist() == [1, 5, 10, 20, 1500]  # the episodes, not the line numbers
    assert mean.tolist() == [2.0, 2.0, 2.0, 3.0, 3.0]  # past 10, the run still logging
    assert np.allclose(std[:3], 1.0) and std[3:].tolist() == [0.0, 0.0]
    at, greedy, _ = by_episode([short, long], "greedy_swarm_return")
    assert at.tolist() == [20] and greedy.tolist() == [7.0]
