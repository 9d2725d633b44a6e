"""Which numbered reports of each node the ground server holds (docs/DESIGN.md §12).

Nodes number their reports (metrics, evaluation, final weights: ``seq`` 1, 2, …) and send what
the server has not acknowledged again, after a link cut or a restart of either side. The server
acknowledges per node the number up to which it holds every report. What goes into the metrics
log is decided by what a report is, not by its number: each episode of each node once (a second
copy is a duplicate, counted, not logged as a drop), so that even a node whose outbox was lost
and which numbers from 1 again cannot double an episode; evaluations and final weights are
taken again harmlessly (the same result replaces itself). It acknowledges only what
is on disk: ``persist`` is called after the metrics log is flushed, writes ``reports.json``, and
only then do the acknowledgments in the stage message move; a server restarted after a kill
reads ``reports.json`` and the metrics log back, so that nothing is taken twice.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

REPORTS_FILE = "reports.json"


class ReportLog:
    """Per node: every report number up to ``upto`` and the ``extra`` ones above it."""

    def __init__(self) -> None:
        self.upto: dict[str, int] = {}
        self.extra: dict[str, set[int]] = {}
        self.episodes: dict[str, set[int]] = {}  # the episodes of each node in the metrics log
        self.duplicates = 0
        self.published: dict[str, int] = {}  # the acknowledgments on disk, sent to the nodes

    def new_episode(self, node: str, episode: int) -> bool:
        """Whether the metrics log lacks this episode of ``node`` (then it holds it)."""
        seen = self.episodes.setdefault(node, set())
        if episode in seen:
            self.duplicates += 1
            return False
        seen.add(episode)
        return True

    def take(self, node: str, seq: int) -> bool:
        """Record report ``seq`` of ``node``; False if it was held already (sent again)."""
        upto, extra = self.upto.get(node, 0), self.extra.setdefault(node, set())
        if seq <= upto or seq in extra:
            return False
        extra.add(seq)
        while upto + 1 in extra:
            upto += 1
            extra.discard(upto)
        self.upto[node] = upto
        return True

    def holds_up_to(self, node: str) -> int:
        return self.upto.get(node, 0)

    def persist(self, folder: Path) -> None:
        """Write what is held (atomically); from now on acknowledge it."""
        data = {
            n: {"upto": u, "extra": sorted(self.extra.get(n, ()))} for n, u in self.upto.items()
        }
        tmp = folder / (REPORTS_FILE + ".tmp")
        with tmp.open("w") as f:
            f.write(json.dumps(data))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, folder / REPORTS_FILE)
        self.published = dict(self.upto)

    @classmethod
    def load(cls, folder: Path, metrics: list[dict]) -> ReportLog:
        """What an earlier life of the server held: ``reports.json`` and the metrics log."""
        rl = cls()
        path = folder / REPORTS_FILE
        try:
            kept = json.loads(path.read_text()) if path.exists() else {}
        except ValueError:  # damaged: the metrics log below is enough to go on
            kept = {}
        if isinstance(kept, dict):
            for node, held in kept.items():
                rl.upto[node] = int(held["upto"])
                rl.extra[node] = {int(s) for s in held["extra"]}
        for m in metrics:
            rl.new_episode(m["node"], m["episode"])
            if m.get("seq"):
                rl.take(m["node"], m["seq"])
        rl.duplicates = 0
        rl.published = dict(rl.upto)
        return rl
