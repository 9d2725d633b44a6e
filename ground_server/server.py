"""The ground server over Zenoh: common stage, then serving map, weights and buffer to the swarm.

Topics are those of ``common.wire.keys.Keys``. Queryables answer late joiners (map, stage, weights,
buffer chunks) from the first second on; the common stage runs in the main thread meanwhile.
Then the server keeps a swarm view from liveliness and metrics, logs every metric to
``metrics.jsonl``, and collects the nodes' evaluations (pushed, and pulled by query for the
missing ones, so that a restarted server recovers them) into ``eval.json`` and ``summary.md``.

What it takes from the wire it checks first (``registry``: joined node, own key, own UAVs,
served epoch); an evaluation must also survive the server's own re-scoring of every path
(``eval_check``). Numbered reports are taken once each and acknowledged once on disk
(``reports``); a graceful stop waits for every live node's last report.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from common.algorithm.algorithm1 import common_iterations, run_common_stage
from common.algorithm.common_stage import common_agent
from common.checkpoint import save_checkpoint
from common.config import RunConfig
from common.learning.agent import EnsembleDDPG
from common.learning.transition_store import TransitionStore
from common.plan_service import PlanService
from common.sim.eval_file import EvalFile, summarize, write_eval_file
from common.sim.scenario import Scenario, save_scenario
from common.swarm import Swarm
from common.types import Guidance
from common.wire.keys import Keys
from common.wire.messages import (
    CHUNK_FIELDS,
    Array,
    BufferChunkMsg,
    BufferInfoMsg,
    ControlMsg,
    Drop,
    EvalMsg,
    FinalWeightsMsg,
    MapMsg,
    Message,
    MetricsMsg,
    StageMsg,
    StatusMsg,
    WeightsMsg,
    encode,
    state_digest,
    tree_to_wire,
)
from common.wire.swarm_view import SwarmView
from common.wire.transport import (
    Inbox,
    Presence,
    Received,
    StopFlag,
    ZenohOptions,
    open_session,
    query,
    serve,
)
from ground_server.evaluations import Evaluations
from ground_server.registry import NodeRegistry
from ground_server.reports import REPORTS_FILE, ReportLog
from ground_server.results import (
    METRICS_LOG,
    assemble_swarm,
    read_metrics,
    summary_table,
    write_swarm_curve,
)

log = logging.getLogger("rvsdrl.server")


BLOCK = zenoh.CongestionControl.BLOCK


class Stopped(Exception):
    """Raised inside the common stage when the server is asked to stop."""


@dataclass
class ServerOptions:
    out: Path
    keys: Keys
    zenoh: ZenohOptions
    chunk_rows: int = 65_536
    fresh: bool = False
    stop_nodes_on_exit: bool = True  # SIGINT: tell the nodes to stop too (SIGKILL cannot)
    status_every_s: float = 1.0
    linger_s: float = 2.0  # after the last evaluation, keep answering for this long
    stop_grace_s: float = 15.0  # after a stop command, wait this long for the nodes' last reports
    settle_s: float = 30.0  # once every evaluation is in, wait this long for the other reports
    serve_plans: bool = False  # answer plan queries (common agent, then the swarm) until stopped


class GroundServer:
    """One run's server: state behind the queryables plus the collection of results."""

    def __init__(self, scenario: Scenario, config: RunConfig, options: ServerOptions) -> None:
        self.scenario, self.config, self.opt = scenario, config, options
        self.run_id = options.keys.prefix
        self.keys = options.keys
        self.n_uavs = len(scenario.starts)
        self.view = SwarmView()
        self.inbox = Inbox(self.run_id)
        self.stage = "starting"
        self.progress = 0.0
        self.weights_version = 0
        self.epoch = ""  # digest of the served common agent
        self.zid = ""  # this server's Zenoh session id, once open
        self.registry = NodeRegistry(self.keys, self.n_uavs, self.inbox, lambda: self.epoch)
        self.reports = ReportLog()
        self._weights: bytes | None = None
        self._store: TransitionStore | None = None
        self._chunks: dict[int, bytes] = {}
        self._lock = threading.Lock()
        self.evals = Evaluations(options.out, scenario, config.env)
        self.metrics_seen = 0
        self.session: zenoh.Session | None = None
        self._stage_pub: zenoh.Publisher | None = None  # declared once the session is open
        self._weights_pub: zenoh.Publisher | None = None
        self.plans: PlanService | None = None

    # ---------------------------------------------------------------- messages
    def _msg(self, cls, **fields) -> bytes:
        return encode(cls(run=self.run_id, sender="server", **fields))

    def stage_msg(self) -> bytes:
        return self._msg(
            StageMsg, stage=self.stage, progress=self.progress,
            weights_version=self.weights_version, epoch=self.epoch, server=self.zid,
            n_uavs=self.n_uavs, evaluated=self.evals.ids(), dropped=self.inbox.counters(),
            acked=self.reports.published,
        )  # fmt: skip

    def _answer_chunk(self, q: zenoh.Query) -> bytes | None:
        try:
            i = self.keys.chunk_index(q.parameters)
        except ValueError:
            self.inbox.drop(
                str(q.key_expr), Drop.BAD_SELECTOR, f"chunk selector {str(q.parameters)[:80]!r}"
            )
            return None
        with self._lock:
            if self._store is None or not 0 <= i * self.opt.chunk_rows < max(self._store.size, 1):
                return None
            if i not in self._chunks:
                lo = i * self.opt.chunk_rows
                hi = min(lo + self.opt.chunk_rows, self._store.size)
                rows = np.arange(lo, hi)
                data = list(self._store.get(rows)) + list(self._guidance.at(rows))
                fields = {f: Array.of(a) for f, a in zip(CHUNK_FIELDS, data, strict=True)}
                self._chunks[i] = self._msg(BufferChunkMsg, version=self.weights_version,
                                            epoch=self.epoch, index=i, start=lo, fields=fields)  # fmt: skip
            return self._chunks[i]

    def _answer_buffer_info(self, _q: zenoh.Query) -> bytes | None:
        if self._store is None:
            return None
        return self._msg(BufferInfoMsg, version=self.weights_version, epoch=self.epoch,
                         size=self._store.size, chunk_rows=self.opt.chunk_rows)  # fmt: skip

    def attach(self, session: zenoh.Session, metrics_file: Any) -> list[Any]:
        """Use ``session`` and the open metrics log; declare what ``declare`` does."""
        self.session, self._metrics_file = session, metrics_file
        self.zid = str(session.zid())
        return self.declare(session)

    def declare(self, session: zenoh.Session) -> list[Any]:
        """Queryables, subscribers and the server's liveliness token."""
        k, ib = self.keys, self.inbox
        map_msg = self._msg(
            MapMsg, scenario=self.scenario.model_dump(mode="json"),
            config=self.config.model_dump(mode="json"),
        )  # fmt: skip

        return [
            session.liveliness().declare_token(k.alive_server(self.zid)),
            serve(session, k.map, lambda q: map_msg),
            serve(session, k.stage, lambda q: self.stage_msg()),
            serve(session, k.weights, lambda q: self._weights),
            serve(session, k.buffer_info, self._answer_buffer_info),
            serve(session, k.buffer_chunk, self._answer_chunk),
            ib.subscribe(session, k.metrics(), MetricsMsg),
            ib.subscribe(session, k.status(), StatusMsg),
            ib.subscribe(session, k.evaluation(), EvalMsg),
            ib.subscribe(session, k.final_weights(), FinalWeightsMsg),
            ib.watch_liveliness(session, k.alive_node()),
        ]

    # ------------------------------------------------------------------ stages
    def publish_stage(self) -> None:
        if self._stage_pub is not None:
            self._stage_pub.put(self.stage_msg())

    def common_stage(self, stop: StopFlag) -> tuple[EnsembleDDPG, TransitionStore, Guidance]:
        """Run (or resume) the common stage; a random common agent if it is disabled."""
        cfg, sc = self.config, self.scenario
        d = sc.dim
        if not cfg.common.enabled:
            return common_agent(sc, cfg), TransitionStore(d, d + 1), Guidance.empty(0, d + 1)
        self.stage = "common"
        last = [0.0]

        def on_iteration(m: dict[str, Any]) -> None:
            self.progress = min(1.0, m["iteration"] / common_iterations(cfg))
            self.pump()
            now = time.monotonic()
            if now - last[0] > self.opt.status_every_s:
                last[0] = now
                self.publish_stage()

        stage = run_common_stage(sc, cfg, self.opt.out / "common", self.opt.fresh,
                                 on_iteration=on_iteration, should_stop=lambda: bool(stop))  # fmt: skip
        if stop:
            log.info("stopped at iteration %d: checkpoint in %s", stage.iteration,
                     self.opt.out / "common")  # fmt: skip
            raise Stopped
        return stage.agent, stage.replay.store, stage.guide.rows()

    def serve(self, agent: EnsembleDDPG, store: TransitionStore, guidance: Guidance) -> None:
        state = tree_to_wire(agent.state_dict())
        with self._lock:
            self._store, self._guidance = store, guidance
            self._chunks.clear()
            self.weights_version += 1
            self.epoch = state_digest(state)
            self._weights = self._msg(
                WeightsMsg, version=self.weights_version, epoch=self.epoch, state=state
            )
            self.stage, self.progress = "serving", 1.0
        self._weights_pub.put(self._weights)
        self.publish_stage()
        log.info("serving weights v%d (epoch %s) and %d transitions", self.weights_version,
                 self.epoch, store.size)  # fmt: skip

    # ---------------------------------------------------------------- results
    def pump(self) -> None:
        """Fold every waiting message into the swarm view, the metrics log and the results."""
        for item in self.inbox.drain():
            self.handle(item)
        self.registry.expire()

    def handle(self, item: Received | Presence) -> None:
        if isinstance(item, Presence):
            node = self.keys.node_of(item.key)
            if node:
                held = self.registry.presence(node, item.alive)
                self.view.set_alive(node, item.alive)
                log.info("node %s %s", node, "joined" if item.alive else "left")
                for it in held:
                    self.handle(it)
            return
        msg = item.msg
        if not self.registry.check(item):
            return
        if isinstance(msg, MetricsMsg) and not self.reports.new_episode(msg.node, msg.episode):
            self._took(msg)
            return  # sent again after an outage, or redone: in the log already
        self.view.apply(msg)
        if isinstance(msg, MetricsMsg):
            self.metrics_seen += 1
            self._metrics_file.write(msg.model_dump_json() + "\n")
        elif isinstance(msg, EvalMsg):
            self._take_eval(item.key, msg)
        elif isinstance(msg, FinalWeightsMsg):
            save_checkpoint(self.opt.out / "final" / msg.node, {"agent": msg.state_arrays()},
                            {"node": msg.node, "uav_ids": msg.uav_ids, "epoch": msg.epoch})  # fmt: skip
            if self.plans is not None and len(self.evals) == self.n_uavs:
                self._serve_swarm_plans()
        self._took(msg)

    def _took(self, msg: Message) -> None:
        """Count a numbered report as held once it is stored (acknowledged at the next persist)."""
        if seq := getattr(msg, "seq", 0):
            self.reports.take(msg.node, seq)

    def _serve_swarm_plans(self) -> None:
        """Plans from the swarm once every UAV's final networks are in (else still the common
        agent's)."""
        if assemble_swarm(self.opt.out, self.n_uavs) is not None:
            self.plans.use(Swarm.load(self.opt.out))
            log.info("serving plans of the swarm on %s", self.keys.plan)

    def _take_eval(self, key: str, msg: EvalMsg) -> None:
        if (refused := self.evals.take(msg.node, msg.evaluation, msg.stop_reason)) is not None:
            self.inbox.drop(key, *refused)

    def pull_missing_evals(self) -> None:
        """Ask every node for its evaluation (covers those published while we were away)."""
        for reply in query(self.session, self.keys.evaluation(), EvalMsg, self.run_id,
                           timeout=1.0, inbox=self.inbox):  # fmt: skip
            self.handle(Received(reply.key, reply.msg))

    def write_results(self) -> EvalFile | None:
        if not len(self.evals):
            return None
        uavs = self.evals.all()
        ev = EvalFile(scenario=self.scenario.name or "scenario", variant=self.config.variant,
                      reading=self.config.reading.value,
                      uavs=uavs, summary=summarize(uavs))  # fmt: skip
        write_eval_file(ev, self.opt.out / "eval.json")
        (self.opt.out / "summary.md").write_text(
            summary_table(ev, self.n_uavs, self.evals.why_stopped(), common_iterations(self.config))
        )
        self.persist_reports()
        write_swarm_curve(self.opt.out)
        assemble_swarm(self.opt.out, self.n_uavs)
        return ev

    # -------------------------------------------------------------------- main
    def run(self, stop: StopFlag) -> EvalFile | None:
        out = self.opt.out
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(self.config.model_dump_json(indent=1))
        save_scenario(self.scenario, out / "scenario.json")
        if self.opt.fresh:  # another common agent: the reports of the old one do not count
            (out / METRICS_LOG).unlink(missing_ok=True)
            (out / REPORTS_FILE).unlink(missing_ok=True)
            self.evals.forget()
        self.reports = ReportLog.load(out, read_metrics(out))
        if self.evals.load():
            log.info("%d UAVs' evaluations kept by an earlier life of this server", len(self.evals))
        log.info(
            "connecting to %s as %s",
            self.opt.zenoh.connect or self.opt.zenoh.listen,
            self.opt.zenoh.mode,
        )
        with open_session(self.opt.zenoh, stop) as session, (out / METRICS_LOG).open("a") as mf:
            handles = self.attach(session, mf)
            self._stage_pub = session.declare_publisher(self.keys.stage, congestion_control=BLOCK)
            self._weights_pub = session.declare_publisher(self.keys.weights,
                                                          congestion_control=BLOCK)  # fmt: skip
            handles += [self._stage_pub, self._weights_pub]
            if self.opt.serve_plans:
                self.plans = PlanService(session, self.keys.plan, self.run_id, "server")
            try:
                agent, store, guidance = self.common_stage(stop)
                if self.plans is not None:  # the common agent plans until the swarm is in
                    self.plans.use(Swarm(self.scenario, self.config, None, agent))
                self.serve(agent, store, guidance)
                self._serve_swarm(stop)
            except Stopped:
                pass
            finally:
                if stop:
                    self._stopping(session, stop)
                self.pump()
                self.persist_reports()
                log.info("dropped messages: %s; episodes received twice (dropped): %d",
                         {k.value: v for k, v in self.inbox.counters().items()} or "none", self.reports.duplicates)  # fmt: skip
                self._stage_pub = None
                if self.plans is not None:
                    self.plans.close()
                for h in handles:
                    h.undeclare()
            return self.write_results()

    def persist_reports(self) -> None:
        """Flush the metrics log, then acknowledge what it and the results hold."""
        self._metrics_file.flush()
        os.fsync(self._metrics_file.fileno())
        self.reports.persist(self.opt.out)

    def missing_reports(self) -> dict[str, int]:
        """Live nodes not done, or whose reports are not all in and acknowledged (node → how
        many of its reports the server lacks)."""
        missing = {}
        for node in sorted(self.registry.joined | set(self.view.nodes)):
            nv = self.view.nodes.get(node)
            gap = (nv.reports if nv else 0) - self.reports.holds_up_to(node)
            live = node in self.registry.joined
            if (
                (live and (nv is None or nv.state != "done"))
                or gap > 0
                or (nv and nv.unacknowledged)
            ):
                missing[node] = max(gap, 0)  # a node that left with reports unsent: wait for it
        return missing

    def _serve_swarm(self, stop: StopFlag) -> None:
        """Take in the swarm's messages until every evaluation is in and every live node's
        reports (then linger), or a stop."""
        last_status = last_pull = 0.0
        done_at = None
        while not stop:
            item = self.inbox.get(timeout=0.2)
            if item is not None:
                self.handle(item)
            self.pump()
            now = time.monotonic()
            if now - last_pull > 2.0 and len(self.evals) < self.n_uavs:
                last_pull = now
                self.pull_missing_evals()
            if now - last_status > self.opt.status_every_s:
                last_status = now
                self.persist_reports()
                self.publish_stage()
            if len(self.evals) == self.n_uavs:
                if done_at is None:
                    self.write_results()
                    self.stage = "done"
                    self.publish_stage()
                    done_at = now
                    if self.plans is not None:
                        self._serve_swarm_plans()
                elif self.plans is None and now - done_at > self.opt.linger_s:
                    missing = self.missing_reports()
                    if not missing:
                        return
                    if now - done_at > self.opt.settle_s:
                        log.warning("ending without the last reports of %s", missing)
                        return

    def _stopping(self, session: zenoh.Session, stop: StopFlag) -> None:
        """Say the server stopped; with ``stop_nodes_on_exit``, tell the nodes and wait (up to
        ``stop_grace_s``) until every live node has sent its last report and left."""
        self.stage = "stopped"
        self.publish_stage()
        if not self.opt.stop_nodes_on_exit:
            return
        control = self._msg(ControlMsg, command="stop", reason=stop.reason or "server stopped")
        waiting = set(self.registry.joined)
        stop_time = time.monotonic() + self.opt.stop_grace_s
        last = 0.0
        while waiting & self.registry.joined and time.monotonic() < stop_time:
            if (item := self.inbox.get(timeout=0.05)) is not None:
                self.handle(item)
            if time.monotonic() - last > 0.5:  # again: a node may miss one; flushing ones wait
                last = time.monotonic()
                session.put(self.keys.control, control, congestion_control=BLOCK)
                self.persist_reports()
        if left := waiting & self.registry.joined:
            log.warning("stopping without the last reports of %s", sorted(left))
        else:
            log.info("every node sent its last report: stopping")
