"""``rvsdrl steps RUN``: why the UAVs' step length goes where it goes (issue 27).

At a few states (the first UAVs' starts, or with ``--failing`` where the greedy paths that missed
the goal ended) the trained critics' ``Q(s, (Δs, d))`` against the
step length Δs along the greedy direction ``d`` (the actor's own), each UAV's critic and the
common agent's, beside a reference: the step as the environment pays it, then the exact
shortest path from where it ends, scored by ``path_return`` (2-D disc maps). In the SCMDP a
straight path earns the same return however it is cut, so along the best direction the
reference is flat in Δs wherever the step stays on the best path: the return itself gives the
policy gradient nothing to choose a step length with, and the critic's errors decide. The last
panel draws the swarm's greedy Δs over training (``greedy_mean_step`` of ``train.jsonl``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from common.learning.agent import EnsembleDDPG
from common.run_folder import load_run_config, load_swarm
from common.sim.default_scenarios import load_scenario
from common.sim.env import Dynamics, normalize_states
from common.sim.eval_file import read_eval_file
from common.sim.path_score import path_return
from common.sim.scenario import Scenario
from common.swarm import _load_common
from common.types import Outcome

STEPS = 40  # step lengths drawn per state


@torch.no_grad()
def critic_q(agent: EnsembleDDPG, member: int, scenario: Scenario, state: np.ndarray,
             actions: np.ndarray) -> np.ndarray:  # fmt: skip
    """Q of agent ``member``'s critic at ``state`` for each actor-space action (B, d+1)."""
    obs = np.repeat(normalize_states(scenario, state[None])[None], agent.k, 0)
    obs = np.repeat(obs, len(actions), 1).astype(np.float32)  # (K, B, d): every member sees it
    act = np.repeat(actions[None].astype(np.float32), agent.k, 0)
    x = agent.features(torch.as_tensor(obs))
    q = agent.critics[0](agent.critic_input(x, torch.as_tensor(act))).squeeze(-1)
    return q[member].numpy()


def greedy_direction(agent: EnsembleDDPG, member: int, scenario: Scenario, state) -> np.ndarray:
    obs = np.repeat(normalize_states(scenario, state[None])[None], agent.k, 0).astype(np.float32)
    d = agent.act(obs)[member, 0, 1:]
    n = np.linalg.norm(d)
    return d / n if n > 1e-12 else np.eye(len(d))[0]


def reference_q(scenario: Scenario, dynamics: Dynamics, state, direction, lengths) -> np.ndarray:
    """The step as the environment pays it, then the exact shortest path from its end (NaN
    where there is none: 3-D, or no path)."""
    from rvsdrl.reference import exact_shortest_2d

    res = dynamics.move(np.repeat(state[None], len(lengths), 0),
                        np.repeat(direction[None], len(lengths), 0), lengths)  # fmt: skip
    out = np.full(len(lengths), np.nan)
    for i in range(len(lengths)):
        if res.outcome[i] != Outcome.MOVED:  # the goal, an obstacle or the wall ends it here
            out[i] = res.reward[i]
            continue
        if scenario.dim != 2:
            continue
        ref = exact_shortest_2d(scenario, res.next_state[i])
        if ref is not None:
            tail = path_return(ref.path, scenario, dynamics.config).ret
            out[i] = res.reward[i] + res.discount[i] * tail
    return out


def picked_states(run: Path, scenario: Scenario, k: int, n: int, failing: bool) -> list:
    """``(uav, state, where)``: the first ``n`` UAVs at their starts, or with ``failing`` the
    first ``n`` UAVs whose greedy path in ``eval.json`` missed the goal, where it ended."""
    if not failing:
        return [(j, scenario.start_points[j], "its start") for j in range(min(n, k))]
    missed = [u for u in read_eval_file(run / "eval.json").uavs if u.outcome != "goal"]
    if not missed:
        raise ValueError(f"{run}: every UAV's greedy path reaches the goal (eval.json)")
    return [(u.id, np.asarray(u.path[-1], np.float64), f"its path's end ({u.outcome})")
            for u in missed[:n]]  # fmt: skip


def analyse(run: Path, n_states: int = 4, failing: bool = False) -> dict:
    """The curves of the picture, as numbers."""
    config = load_run_config(run)
    scenario = load_scenario(run / "scenario.json")
    dyn = Dynamics(scenario, config.env)
    uavs = load_swarm(run, config)
    common = _load_common(run / "common", config)
    lengths = np.linspace(config.env.step_min, config.env.step_max, STEPS)
    states = []
    for j, s, where in picked_states(run, scenario, uavs.k, n_states, failing):
        d = greedy_direction(uavs, j, scenario, s)
        actions = dyn.encode(np.repeat(d[None], STEPS, 0), lengths)
        greedy = uavs.act(np.repeat(normalize_states(scenario, s[None])[None], uavs.k, 0)
                          .astype(np.float32))[j, 0, 0]  # fmt: skip
        step = config.env.step_min + 0.5 * (np.clip(greedy, -1, 1) + 1) * (
            config.env.step_max - config.env.step_min)  # fmt: skip
        states.append({
            "uav": j, "state": s.tolist(), "where": where, "direction": d.tolist(),
            "greedy_step": float(step),
            "q_uav": critic_q(uavs, j, scenario, s, actions).tolist(),
            "q_common": None if common is None else critic_q(common, 0, scenario, s, actions).tolist(),
            "reference": reference_q(scenario, dyn, s, d, lengths).tolist(),
        })  # fmt: skip
    log = run / "train.jsonl"
    lines = (
        [json.loads(x) for x in log.read_text().splitlines() if x.strip()] if log.exists() else []
    )
    return {"lengths": lengths.tolist(), "states": states,
            "greedy_step": [(m["episode"], m["greedy_mean_step"]) for m in lines if "greedy_mean_step" in m],
            "step_min": config.env.step_min, "reading": config.reading.value,
            "map": scenario.name or run.name}  # fmt: skip


def draw(data: dict, out: Path, title: str) -> Path:
    import matplotlib.pyplot as plt

    from common.sim.drawing import save_figure

    n = len(data["states"])
    fig, axes = plt.subplots(1, n + 1, figsize=(4.2 * (n + 1), 4.2))
    x = np.array(data["lengths"])
    for ax, st in zip(axes, data["states"], strict=False):
        ax.plot(x, st["q_uav"], label=f"UAV {st['uav']}'s critic")
        if st["q_common"] is not None:
            ax.plot(x, st["q_common"], ":", label="common critic")
        ref = np.array(st["reference"])
        if np.isfinite(ref).any():
            ax.plot(x, ref, "k--", label="reference: the step, then the exact shortest path")
        ax.axvline(st["greedy_step"], color="tab:red", lw=0.8, label="the actor's Δs")
        ax.set(xlabel="step length Δs", ylabel="Q(s, (Δs, d)), d = the actor's direction",
               title=f"UAV {st['uav']} at {st.get('where', 'its start')}"
                     f" {np.round(st['state'], 2).tolist()}")  # fmt: skip
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="x-small")
    ax = axes[-1]
    if data["greedy_step"]:
        ep, step = np.array(data["greedy_step"]).T
        ax.plot(ep, step, "-o", ms=3)
    ax.axhline(data["step_min"], color="gray", ls=":", label="Δs_min")
    ax.set(xlabel="decentralized episode", ylabel="mean step of the greedy episodes",
           title="the swarm's Δs over training", yscale="log")  # fmt: skip
    ax.legend(fontsize="x-small")
    ax.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    return save_figure(fig, out)


def write_step_analysis(run: Path, out: Path, n_states: int = 4, failing: bool = False
                        ) -> list[Path]:  # fmt: skip
    """``OUT/steps.json`` and ``OUT/steps.png`` of ``run``."""
    data = analyse(run, n_states, failing)
    out.mkdir(parents=True, exist_ok=True)
    (out / "steps.json").write_text(json.dumps(data, indent=1))
    title = f"{run.name}: {data['map']}, reading {data['reading']}"
    return [out / "steps.json", draw(data, out / "steps.png", title)]


def step_curves(runs: list[Path], out: Path, labels: dict[Path, str] | None = None) -> Path | None:
    """``OUT/step_curves.png``: the greedy paths' mean step Δs over training (the actors' step
    length), one panel per map, one colour per row, one curve per run (seeds may part ways:
    one hovers, another flies); None where no run logged it (``greedy_mean_step``, logged
    since issue 27)."""
    import matplotlib.pyplot as plt

    from common.sim.drawing import save_figure
    from rvsdrl.report import by_episode, read_jsonl

    panels: dict[str, dict[str, list[list[dict]]]] = {}
    for run in runs:
        log = [m for m in read_jsonl(run / "train.jsonl") if "greedy_mean_step" in m]
        if log:
            name = (labels or {}).get(run) or run.name
            panels.setdefault(load_scenario(run / "scenario.json").name, {}).setdefault(
                name, []
            ).append(log)
    if not panels:
        return None
    fig, axes = plt.subplots(1, len(panels), figsize=(6 * len(panels), 5.5), squeeze=False)
    colours = plt.get_cmap("tab20").colors
    for ax, (scenario, rows) in zip(axes[0], sorted(panels.items()), strict=True):
        for i, (name, logs) in enumerate(sorted(rows.items())):
            for j, log in enumerate(logs):  # each run its own curve: seeds may part ways
                ep, step, _ = by_episode([log], "greedy_mean_step")
                ax.plot(ep, step, ["-", "--", ":"][i // 20 % 3], marker="o", ms=2, lw=1,
                        color=colours[i % 20], label=f"{name} ({len(logs)})" if j == 0 else None)  # fmt: skip
        ax.set(title=scenario, xlabel="decentralized episode", yscale="log",
               ylabel="mean step Δs of the greedy paths")  # fmt: skip
        ax.grid(alpha=0.3)
        ax.legend(fontsize="xx-small")
    fig.tight_layout()
    return save_figure(fig, out / "step_curves.png")
