"""The UAVs' evaluations the ground server holds: each node's checked (``eval_check``), kept on
disk as it arrives (``OUT/evals/<node>.json``, before it is acknowledged) and read back by a
restarted server, so that a node which has left after its evaluation was acknowledged is not
needed again."""

from __future__ import annotations

import json
import os
import shutil
import threading
from pathlib import Path

from common.config import EnvConfig
from common.sim.eval_file import EvalFile, EvalUAV
from common.sim.scenario import Scenario
from common.wire.messages import Drop
from ground_server.eval_check import check_uav

FOLDER = "evals"
STOP_SUFFIX = ".stop.txt"  # beside <node>.json: why its decentralized stage ended


class Evaluations:
    def __init__(self, out: Path, scenario: Scenario, env: EnvConfig) -> None:
        self.folder, self.scenario, self.env = out / FOLDER, scenario, env
        self.uavs: dict[int, EvalUAV] = {}
        self._lock = threading.Lock()  # the stage queryable reads the ids from Zenoh's thread

    def __len__(self) -> int:
        return len(self.uavs)

    def ids(self) -> list[int]:
        with self._lock:
            return sorted(self.uavs)

    def all(self) -> list[EvalUAV]:
        with self._lock:
            return [self.uavs[i] for i in sorted(self.uavs)]

    def take(self, node: str, evaluation: dict, stop_reason: str = "") -> tuple[Drop, str] | None:
        """Check and keep ``node``'s evaluation (and why its stage ended); None if taken, else
        why not."""
        try:
            ev = EvalFile.model_validate(evaluation)
        except ValueError as err:
            return Drop.INVALID, f"invalid evaluation: {str(err)[:200]}"
        for u in ev.uavs:
            if (why := check_uav(u, self.scenario, self.env)) is not None:
                return Drop.REJECTED_EVAL, f"node {node!r}: {why}"
        self.folder.mkdir(parents=True, exist_ok=True)
        tmp = self.folder / f"{node}.json.tmp"
        with tmp.open("w") as f:
            f.write(json.dumps(ev.model_dump(by_alias=True)))
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.folder / f"{node}.json")
        (self.folder / f"{node}{STOP_SUFFIX}").write_text(stop_reason)
        with self._lock:
            self.uavs.update({u.id: u for u in ev.uavs})
        return None

    def load(self) -> int:
        """The evaluations an earlier life of this server kept; how many UAVs they hold."""
        for path in sorted(self.folder.glob("*.json")) if self.folder.exists() else []:
            try:
                ev = EvalFile.model_validate_json(path.read_text())
            except ValueError:
                continue  # torn by a crash before the replace: that node is asked again
            self.uavs.update({u.id: u for u in ev.uavs})
        return len(self.uavs)

    def why_stopped(self) -> dict[str, str]:
        """Each node's words for why its decentralized stage ended (kept with its evaluation)."""
        paths = sorted(self.folder.glob(f"*{STOP_SUFFIX}")) if self.folder.exists() else []
        return {p.name.removesuffix(STOP_SUFFIX): p.read_text() for p in paths}

    def forget(self) -> None:
        """A fresh run: the kept evaluations are of another common agent."""
        shutil.rmtree(self.folder, ignore_errors=True)
        self.uavs.clear()
