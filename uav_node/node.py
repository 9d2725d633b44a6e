"""A UAV node over Zenoh: fetch map, weights and buffer; train its UAVs; report; evaluate.

The node may start before the server (it waits for the router, then queries until the server
answers). What it fetched is cached in ``OUT/fetched`` and its training is checkpointed in
``OUT/decentralized``, so a node restarted after a kill resumes without the server. After
training it publishes its evaluation and final weights, answers queries for them (a server
restarted later pulls them), and exits once the server's stage lists its UAVs as evaluated
(or after ``linger_s``, or on a stop command).

Its reports (metrics, evaluation, final weights) are numbered and kept in ``OUT/outbox`` until
the server acknowledges them (``reporter``): after a link cut, or a restart of either side, the
server gets each exactly once. A stopped node sends what is left before it leaves.

It takes its inputs only from the server it joined (docs/DESIGN.md, "Trust on the wire"): a
session holding the server's liveliness token, seen as the replier of every query, serving the
epoch (digest) of the common agent the node trains from. Published stage and control messages
are only hints: a stop counts once that server's own stage, asked by query, says "stopped".
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from common.algorithm.algorithm1 import copy_common, run_decentralized_stage
from common.algorithm.decentralized import DecentralizedStage, evaluate
from common.checkpoint import checkpoint_bytes, load_checkpoint, save_checkpoint
from common.config import RunConfig
from common.config_files import build_config
from common.learning.agent_state import torch_tree
from common.learning.transition_store import TransitionStore
from common.memory import rss_bytes, write_memory
from common.plan_service import PlanService
from common.sim.eval_file import write_eval_file
from common.sim.scenario import Scenario
from common.swarm import Swarm
from common.types import Guidance
from common.wire.keys import Keys, check_chunk
from common.wire.messages import (
    GUIDANCE_FIELDS,
    TRANSITION_FIELDS,
    BufferChunkMsg,
    BufferInfoMsg,
    ControlMsg,
    Drop,
    EvalMsg,
    FinalWeightsMsg,
    MapMsg,
    MetricsMsg,
    StageMsg,
    StatusMsg,
    WeightsMsg,
    encode,
    state_digest,
    tree_to_wire,
)
from common.wire.transport import (
    ConnectStopped,
    Inbox,
    Presence,
    Received,
    Reply,
    StopFlag,
    ZenohOptions,
    open_session,
    query,
    query_until,
    serve,
    with_backoff,
)
from uav_node.outbox import Outbox
from uav_node.reporter import Reporter
from uav_node.uav_ids import ids_text, parse_ids

log = logging.getLogger("rvsdrl.node")
FETCHED = "fetched"


class NodeStopped(Exception):
    """The node was asked to stop (signal or the server's stop command)."""


@dataclass
class NodeOptions:
    node_id: str
    uav_ids: list[int]
    out: Path
    keys: Keys
    zenoh: ZenohOptions
    overrides: list[str] | None = None  # applied over the server's config (e.g. episodes)
    status_every_s: float = 1.0
    linger_s: float = 600.0
    checkpoint_every: int | None = None  # None: the config's decentralized.checkpoint_every
    serve_plans: bool = False  # once trained, answer plan queries until stopped
    ack_every_s: float = 1.0  # ask the server for its acknowledgments this often
    flush_s: float = 10.0  # on a stop, wait this long for the last reports' acknowledgment


@dataclass
class Fetched:
    scenario: Scenario
    config: RunConfig
    agent_state: dict[str, Any]
    store: TransitionStore | None = None
    guidance: Guidance | None = None


class UavNode:
    def __init__(self, options: NodeOptions) -> None:
        check_chunk(options.node_id, "--node-id")
        self.opt = options
        self.keys = options.keys
        self.run_id = options.keys.prefix
        self.inbox = Inbox(self.run_id)
        self.state = "waiting"
        self.stage: DecentralizedStage | None = None
        self.episodes_total = 0
        self.server_stage: StageMsg | None = None  # the last one confirmed by query
        self.servers: set[str] = set()  # Zenoh ids holding the server's liveliness token
        self.epoch = ""  # digest of the common agent this node trains from
        self._last_confirm = 0.0
        self._eval_msg: bytes | None = None
        self._weights_msg: bytes | None = None
        self.reporter: Reporter | None = None
        self._last_ack = 0.0
        self._gone: set[str] = set()  # servers whose token went away

    # ------------------------------------------------------------------ wire
    def _msg(self, cls, **fields) -> bytes:
        return encode(cls(run=self.run_id, sender=self.opt.node_id, **fields))

    def status_msg(self) -> bytes:
        st, rep = self.stage, self.reporter
        return self._msg(
            StatusMsg, node=self.opt.node_id, uav_ids=self.opt.uav_ids, state=self.state,
            episode=st.episodes if st else 0, episodes=self.episodes_total, epoch=self.epoch,
            dropped=self.inbox.counters(), reports=rep.outbox.high if rep else 0,
            unacknowledged=rep.pending if rep else 0,
        )  # fmt: skip

    def poll(self, stop: StopFlag) -> None:
        """Apply waiting liveliness changes of the server; publish status now and then; ask
        for acknowledgments (and send again what the server lacks) now and then."""
        for item in self.inbox.drain():
            if isinstance(item, Presence) and (zid := self.keys.server_of(item.key)):
                self._server_presence(zid, item.alive)
        now = time.monotonic()
        if now - self._last_status > self.opt.status_every_s:
            self._last_status = now
            self.session.put(self.keys.status(self.opt.node_id), self.status_msg())
        if self.reporter and self.servers and now - self._last_ack > self.opt.ack_every_s:
            self.take_stage(self.server_stages(), stop)

    def _server_presence(self, zid: str, alive: bool) -> None:
        pending = self.reporter.pending if self.reporter else 0
        if alive and zid not in self.servers:
            self.servers.add(zid)
            if self._gone:
                log.info("server %s is there again: sending the %d reports it may lack", zid,
                         pending)  # fmt: skip
                if self.reporter is not None:
                    self.reporter.server_back()
        elif not alive and zid in self.servers:
            self.servers.discard(zid)
            self._gone.add(zid)
            log.warning("server %s went away: training on, keeping %d unacknowledged reports",
                        zid, pending)  # fmt: skip

    def take_stage(self, replies: list[Reply], stop: StopFlag) -> None:
        """The server's confirmed stage (a confirmed "stopped" stops the node, even one that
        missed the stop command) and its acknowledgment of this node's reports."""
        self._last_ack = time.monotonic()
        if replies:
            self.server_stage = replies[0].msg
            if self.server_stage.stage == "stopped":
                stop.set("server: stopped")
            if self.reporter is not None:
                self.reporter.acknowledged(self.server_stage.acked.get(self.opt.node_id, 0))

    def _is_server(self, zid: str) -> bool:
        return zid in self.servers

    def server_stages(self) -> list[Reply]:
        """Stage replies of live servers (liveliness token, session id) of this node's epoch."""
        replies = query(self.session, self.keys.stage, StageMsg, self.run_id, timeout=1.0,
                        inbox=self.inbox, repliers=self._is_server)  # fmt: skip
        return [r for r in replies if r.msg.server == r.replier and r.msg.epoch == self.epoch]

    def on_control(self, stop: StopFlag) -> Callable[[Received], None]:
        """The stop command's callback: confirm it with the server in a thread of its own."""

        def confirm(reason: str) -> None:
            if any(r.msg.stage == "stopped" for r in self.server_stages()):
                stop.set(f"server: {reason or 'stop'}")
            else:
                self.inbox.drop(self.keys.control, Drop.NOT_THE_SERVER,
                                "a stop command that the server does not confirm")  # fmt: skip

        def on_control(item: Received) -> None:
            now = time.monotonic()
            if item.msg.command != "stop" or now - self._last_confirm < 0.5:
                return  # at most two confirmations a second, whatever a client sends
            self._last_confirm = now
            threading.Thread(target=confirm, args=(item.msg.reason,), daemon=True).start()

        return on_control

    # ----------------------------------------------------------------- fetch
    def join(self, stop: StopFlag) -> Reply:
        """The stage reply of the one live server that serves a common agent."""
        warned = False

        def attempt() -> Reply | None:
            nonlocal warned
            self.poll(stop)
            # before a server's token has arrived every reply would be refused (and counted)
            replies = query(self.session, self.keys.stage, StageMsg, self.run_id, timeout=2.0,
                            inbox=self.inbox, repliers=self._is_server) if self.servers else []  # fmt: skip
            serving = {r.replier: r for r in replies
                       if r.msg.server == r.replier and r.msg.weights_version >= 1 and r.msg.epoch}  # fmt: skip
            if len(serving) > 1 and not warned:
                warned = True
                log.warning("%d servers serve run %s (%s): waiting for one", len(serving),
                            self.run_id, ", ".join(sorted(serving)))  # fmt: skip
            return next(iter(serving.values())) if len(serving) == 1 else None

        reply = with_backoff(stop, attempt)
        if reply is None:
            raise NodeStopped
        return reply

    def load_cache(self) -> Fetched | None:
        """What an earlier life of this node fetched for this run, or None."""
        cached = load_checkpoint(self.opt.out / FETCHED)
        if cached is None:
            return None
        state, meta = cached
        if meta.get("run") != self.run_id or not meta.get("epoch"):
            log.warning("%s holds what was fetched for run %r, this is %r: fetching again",
                        self.opt.out / FETCHED, meta.get("run"), self.run_id)  # fmt: skip
            return None
        f = self._fetched(meta["scenario"], meta["config"], state["agent"])
        f.store = TransitionStore.from_state_dict({k: state[k].numpy() for k in TRANSITION_FIELDS})
        f.guidance = Guidance(*(state[k].numpy() for k in GUIDANCE_FIELDS))
        self.epoch = meta["epoch"]
        log.info("using the cached map, weights and buffer of epoch %s in %s", self.epoch,
                 self.opt.out / FETCHED)  # fmt: skip
        return f

    def fetch(self, stop: StopFlag) -> Fetched:
        """Map, weights and common buffer: from the local cache, else from the server joined."""
        cached = self.load_cache()
        if cached is not None:
            return cached
        self.state = "fetching"
        serving = self.join(stop)
        zid, version, epoch = serving.replier, serving.msg.weights_version, serving.msg.epoch
        log.info("joined server %s: weights v%d, epoch %s", zid, version, epoch)

        def get(selector: str, model, accept=lambda m: True):
            got = query_until(self.session, selector, model, self.run_id, stop, inbox=self.inbox,
                              accept=lambda r: getattr(r.msg, "epoch", epoch) == epoch and accept(r.msg),
                              repliers=lambda r: r == zid)  # fmt: skip
            if got is None:
                raise NodeStopped
            return got.msg

        m = get(self.keys.map, MapMsg)
        w = get(self.keys.weights, WeightsMsg, lambda x: x.version == version)
        if state_digest(w.state) != epoch:
            raise RuntimeError(f"the server's weights do not match their epoch {epoch}")
        info = get(self.keys.buffer_info, BufferInfoMsg, lambda x: x.version == version)
        f = self._fetched(m.scenario, m.config, torch_tree(w.state_arrays()))
        d = f.scenario.dim
        f.store = TransitionStore(d, d + 1, max(info.size, 1))
        targets, actions = [np.zeros(0, np.float32)], [np.zeros((0, d + 1), np.float32)]
        for i in range(info.n_chunks):
            chunk = get(self.keys.chunk_selector(i), BufferChunkMsg,
                        lambda x, i=i: x.version == version and x.index == i)  # fmt: skip
            if chunk.start != f.store.size:
                raise RuntimeError(f"buffer chunk {i} starts at {chunk.start}, have {f.store.size}")
            f.store.append(chunk.transitions())
            g = chunk.guidance()
            targets.append(g.target)
            actions.append(g.action)
            self.poll(stop)
        f.guidance = Guidance(np.concatenate(targets), np.concatenate(actions))
        self.epoch = epoch
        cache = {"agent": f.agent_state, **f.store.state_dict(),
                 **dict(zip(GUIDANCE_FIELDS, f.guidance, strict=True))}  # fmt: skip
        save_checkpoint(self.opt.out / FETCHED, cache,
                        {"run": self.run_id, "epoch": epoch, "server": zid, "scenario": m.scenario,
                         "config": m.config, "weights_version": version})  # fmt: skip
        log.info("fetched weights v%d and %d transitions", version, f.store.size)
        return f

    def _fetched(self, scenario: dict, config: dict, agent_state: dict) -> Fetched:
        sc = Scenario.model_validate(scenario)
        cfg = build_config(RunConfig, overrides=self.opt.overrides, base=config)
        parse_ids(",".join(map(str, self.opt.uav_ids)), len(sc.starts))  # ids must exist
        return Fetched(sc, cfg, agent_state)

    # ------------------------------------------------------------------ train
    def build_stage(self, f: Fetched) -> DecentralizedStage:
        return copy_common(f.scenario, f.config, f.agent_state,
                                              self.opt.uav_ids, f.store, f.guidance)  # fmt: skip

    def train(self, stop: StopFlag) -> None:
        self.state = "training"
        key, st = self.keys.metrics(self.opt.node_id), self.stage

        def on_episode(m: dict[str, Any]) -> None:
            self.reporter.send(f"metrics/{m['episode']}", key, lambda seq: self._msg(
                MetricsMsg, node=self.opt.node_id, seq=seq, uav_ids=self.opt.uav_ids,
                episode=m["episode"], returns=m["return"], completeness=m["completeness"],
                updates=m["updates"], env_steps=m["env_steps"], wall_s=m["wall_s"],
                greedy_returns=m.get("greedy_return"),
                greedy_completeness=m.get("greedy_completeness"),
            ))  # fmt: skip
            self.poll(stop)

        def on_start() -> None:
            if st.episodes:
                log.info("resumed from episode %d of %d (%s)", st.episodes, self.episodes_total,
                         self.opt.out / "decentralized")  # fmt: skip

        run_decentralized_stage(st, self.opt.out, on_episode=on_episode, on_start=on_start,
                                checkpoint_every=self.opt.checkpoint_every,
                                should_stop=lambda: bool(stop))  # fmt: skip
        if self.reporter.replayed:
            log.info("%d episodes redone after the checkpoint were reported before: not again",
                     self.reporter.replayed)  # fmt: skip

    def evaluate(self) -> None:
        self.state = "evaluating"
        st = self.stage
        ev = evaluate(st)
        write_eval_file(ev, self.opt.out / "eval.json")
        node, rep = self.opt.node_id, self.reporter
        self._eval_msg = rep.send("eval", self.keys.evaluation(node), lambda seq: self._msg(
            EvalMsg, node=node, seq=seq, epoch=self.epoch, evaluation=ev.model_dump(by_alias=True),
            stop_reason=st.stop_reason(),
        ))  # fmt: skip
        self._weights_msg = rep.send("weights", self.keys.final_weights(node), lambda seq: self._msg(
            FinalWeightsMsg, node=node, seq=seq, epoch=self.epoch, uav_ids=self.opt.uav_ids,
            state=tree_to_wire(st.agent.networks()),
        ))  # fmt: skip
        self.state = "done"

    def serve_plans(self, session: zenoh.Session) -> PlanService:
        """Answer plan queries from this node's trained UAVs (``Keys.node_plan``)."""
        st, node = self.stage, self.opt.node_id
        service = PlanService(session, self.keys.node_plan(node), self.run_id, node)
        service.use(Swarm(st.scenario, st.config, st.agent, None, self.opt.uav_ids))
        log.info("serving plans of UAVs %s on %s", ids_text(self.opt.uav_ids),
                 self.keys.node_plan(node))  # fmt: skip
        return service

    def acknowledged(self) -> bool:
        """The server holds this node's evaluation and every report."""
        st = self.server_stage
        return (st is not None and set(self.opt.uav_ids) <= set(st.evaluated)
                and not self.reporter.pending)  # fmt: skip

    def asked_acks(self) -> int | None:
        """The server's acknowledgment of this node's reports, asked now (None: no answer)."""
        self.poll(StopFlag())  # the server's liveliness too
        got = self.server_stages()
        return got[0].msg.acked.get(self.opt.node_id, 0) if got else None

    # ------------------------------------------------------------------- main
    def run(self, stop: StopFlag) -> int:
        """The node's life; returns the number of episodes trained. Closes its session."""
        log.info(
            "connecting to %s as %s",
            self.opt.zenoh.connect or self.opt.zenoh.listen,
            self.opt.zenoh.mode,
        )
        self._last_status = 0.0
        try:
            with open_session(self.opt.zenoh, stop) as session:
                self.session = session
                self._live(session, stop)
        except ConnectStopped:
            pass  # stopped while waiting for the router: nothing to save
        return self.stage.episodes if self.stage else 0

    def _live(self, session: zenoh.Session, stop: StopFlag) -> None:
        k, node = self.keys, self.opt.node_id
        handles = [
            session.liveliness().declare_token(k.alive_node(node)),
            self.inbox.watch_liveliness(session, k.alive_server()),
            self.inbox.subscribe(session, k.control, ControlMsg, self.on_control(stop)),
            serve(session, k.evaluation(node), lambda q: self._eval_msg),
            serve(session, k.final_weights(node), lambda q: self._weights_msg),
        ]
        shared_rss = 0
        try:
            fetched = self.fetch(stop)
            self.reporter = Reporter(
                session, Outbox(self.opt.out / "outbox", self.run_id, self.epoch)
            )
            self.poll(stop)  # the server's token, also when the fetch came from the cache
            if self.servers:
                self.reporter.continue_numbering(self.asked_acks())
            shared_rss = rss_bytes()  # the common buffer, its guidance, torch: shared by the UAVs
            self.stage = self.build_stage(fetched)
            self.episodes_total = self.stage.config.decentralized.episodes
            self.train(stop)
            if not stop:
                self.evaluate()
                if self.opt.serve_plans:
                    handles.append(self.serve_plans(session))
            deadline = time.monotonic() + self.opt.linger_s
            while not stop and (self.opt.serve_plans or (
                    not self.acknowledged() and time.monotonic() < deadline)):  # fmt: skip
                self.poll(stop)
                self.take_stage(self.server_stages(), stop)  # published stages are hints: ask
                stop.wait(0.2)
        except NodeStopped:
            pass
        finally:
            if self.stage is not None and self.stage.episodes:  # the loop checkpointed it
                write_memory(self.opt.out, len(self.opt.uav_ids), shared_rss,
                             checkpoint_bytes(self.opt.out / "decentralized"),
                             **self.stage.bytes_per_uav())  # fmt: skip
            if self.reporter is not None:
                self.reporter.finish(self.asked_acks, self.opt.flush_s, lambda: bool(self.servers))
            self.state = "stopped" if self.state != "done" else "done"
            session.put(k.status(node), self.status_msg())
            log.info(
                "dropped messages: %s",
                {k.value: v for k, v in self.inbox.counters().items()} or "none",
            )
            if self.reporter is not None:
                self.reporter.close()
            for h in handles:
                h.close() if isinstance(h, PlanService) else h.undeclare()
