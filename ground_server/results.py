"""What the ground server writes from the swarm's results: the summary table, the swarm's
learning curve from every node's metrics, and the nodes' final networks as one swarm."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from common.checkpoint import load_checkpoint, save_checkpoint
from common.learning.agent_state import stack_networks
from common.sim.eval_file import EvalFile

METRICS_LOG = "metrics.jsonl"


def summary_table(
    ev: EvalFile, n_uavs: int, why_stopped: dict[str, str], common_iterations: int
) -> str:
    """A Markdown summary of the swarm's evaluation and why each stage ended (the nodes'
    words, as each logged them)."""
    s = ev.summary
    feasible = "—" if s.mean_length_feasible is None else f"{s.mean_length_feasible:.3f}"
    lines = [
        f"# {ev.variant} on {ev.scenario}",
        "",
        "| UAVs evaluated | completeness | mean return | mean feasible length |",
        "|---|---|---|---|",
        f"| {len(ev.uavs)} / {n_uavs} | {s.completeness:.3f} | {s.mean_return:.2f} | {feasible} |",
        "",
        "## Why each stage ended",
        "",
        f"- common stage (this server): the {common_iterations:,} iterations of its budget",
        *(f"- decentralized stage of node {n}: {why or 'not reported'}"
          for n, why in sorted(why_stopped.items())),
        "",
    ]  # fmt: skip
    return "\n".join(lines)


def read_metrics(out: Path) -> list[dict[str, Any]]:
    """The metrics log of a server folder (a line torn by a crash is left out)."""
    path = out / METRICS_LOG
    if not path.exists():
        return []
    lines = []
    for x in path.read_text(errors="replace").splitlines():
        with contextlib.suppress(ValueError):
            lines.append(json.loads(x)) if x.strip() else None
    return [m for m in lines if isinstance(m, dict) and "node" in m and "episode" in m]


def write_swarm_curve(out: Path) -> Path:
    """``train.jsonl`` of the swarm (as ``rvsdrl train`` writes it) from every node's metrics.

    A node restarted after a kill repeats the episodes after its last checkpoint; the last
    report of each (UAV, episode) wins, as in the node's own resumed log.
    """
    per_episode: dict[int, dict[int, tuple[float, float]]] = {}
    greedy: dict[int, dict[int, tuple[float, float]]] = {}
    for m in read_metrics(out):
        for uid, r, c in zip(m["uav_ids"], m["returns"], m["completeness"], strict=True):
            per_episode.setdefault(m["episode"], {})[uid] = (r, c)
        if m.get("greedy_completeness") is not None:
            pairs = zip(m["uav_ids"], m["greedy_returns"], m["greedy_completeness"], strict=True)
            for uid, r, c in pairs:
                greedy.setdefault(m["episode"], {})[uid] = (r, c)
    path = out / "train.jsonl"
    with path.open("w") as f:
        for ep in sorted(per_episode):
            rc = np.array(list(per_episode[ep].values()))
            line = {
                "episode": ep,
                "swarm_return": float(rc[:, 0].mean()),
                "swarm_completeness": float(rc[:, 1].mean()),
                "uavs": len(rc),
            }
            if len(greedy.get(ep, {})) == len(rc):  # every UAV evaluated at this episode
                g = np.array(list(greedy[ep].values()))
                line |= {
                    "greedy_swarm_return": float(g[:, 0].mean()),
                    "greedy_swarm_completeness": float(g[:, 1].mean()),
                }
            f.write(json.dumps(line) + "\n")
    return path


def assemble_swarm(out: Path, n_uavs: int) -> Path | None:
    """Stack the nodes' final networks in UAV order into ``OUT/swarm`` (for the report)."""
    members: dict[int, tuple[dict, int]] = {}
    final = out / "final"
    for folder in sorted(final.iterdir()) if final.is_dir() else []:
        found = load_checkpoint(folder)
        if found is not None:
            state, meta = found
            for j, uid in enumerate(meta["uav_ids"]):
                members[uid] = (state["agent"], j)
    if sorted(members) != list(range(n_uavs)):
        return None
    agent = stack_networks([members[uid] for uid in range(n_uavs)])
    save_checkpoint(out / "swarm", {"agent": agent}, {"stage": "swarm", "agents": n_uavs})
    return out / "swarm"
