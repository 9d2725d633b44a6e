"""Transport benchmark (issue 5): weights to 100 UAVs in 4 processes; server metrics ingestion.

    python bench/transport.py [--procs 4] [--uavs 100] [--rounds 20] [--messages 5000] [--tls]

With ``--tls`` both measurements run twice in the same command, open (``tcp/``) and with
mutual TLS and the access policy (``--security tls``, secrets of ``deploy init`` in a temporary
folder), and the TLS figures are given as ratios to the open ones. The bench's children log in
as ``ground`` (its own ack and ready keys are nobody's node keys); the TLS handshake, the
encryption and the router's access check are all in the path.

1. Weights: the bench process embeds the router (as the ground server does) and publishes the
   common agent's full state (WeightsMsg); each of ``--procs`` node processes decodes it and
   loads it into its ensemble of ``uavs/procs`` agents (``replicate``), then acknowledges.
   Time = publication → last acknowledgement (same clock). Baseline in the same run: one
   message per UAV (100 point-to-point publications, each decoded and loaded by one agent).
2. Metrics: ``--procs`` publisher processes send MetricsMsg (25 UAVs each) as fast as they can
   (``CongestionControl.BLOCK``); the ground server's own receive path (Inbox → swarm view →
   metrics.jsonl) ingests them. Reported: messages/s and how many were lost (sequence numbers).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np
import zenoh

from common.config import AgentConfig, RunConfig
from common.learning.agent import EnsembleDDPG
from common.sim.default_scenarios import default_2d
from common.wire.keys import Keys
from common.wire.messages import (
    MetricsMsg,
    WeightsMsg,
    decode,
    encode,
    state_digest,
    tree_to_wire,
)
from common.wire.transport import StopFlag, ZenohOptions, open_session

RUN = Keys.of_run("bench").prefix
BLOCK = zenoh.CongestionControl.BLOCK


SECRETS: list[str] = []  # the secrets folder of a --tls round (parent and children)


def endpoint_options(endpoint: str, mode: str) -> ZenohOptions:
    from common.wire.security import Security, zenoh_settings

    router = mode == "router"
    eps = {"listen" if router else "connect": [endpoint]}
    if not endpoint.startswith("tls/"):
        return ZenohOptions(mode=mode, **eps)
    sec = Security(mode="tls", secrets=SECRETS[0])
    return ZenohOptions(mode=mode, **eps, extra=zenoh_settings(sec, "ground", router, **eps))


# ------------------------------------------------------------------ child roles
def weights_receiver(endpoint: str, ident: int, k: int, per_uav: bool) -> None:
    """Decode every weights message into a K-agent ensemble and acknowledge it."""
    import torch

    from common.learning.agent_state import torch_tree

    torch.set_num_threads(1)
    keys = Keys(RUN)
    stop = StopFlag()
    with open_session(endpoint_options(endpoint, "client")) as s:
        ack = s.declare_publisher(f"{RUN}/bench/ack", congestion_control=BLOCK)

        def on_weights(sample: zenoh.Sample) -> None:
            msg = decode(sample.payload.to_bytes(), WeightsMsg, RUN)
            state = torch_tree(msg.state_arrays())
            if per_uav:  # baseline: this message is for one UAV
                agent = EnsembleDDPG(1, 2, 3, AgentConfig())
                agent.load_state_dict(state)
            else:
                common = EnsembleDDPG(1, 2, 3, AgentConfig())
                common.load_state_dict(state)
                common.replicate(k)
            ack.put(
                msgpack.packb(
                    {
                        "id": ident,
                        "version": msg.version,
                        "t": time.time(),
                        "key": str(sample.key_expr),
                    }
                )
            )

        key = f"{keys.weights}/{ident}/*" if per_uav else keys.weights
        sub = s.declare_subscriber(key, on_weights)
        token = s.liveliness().declare_token(f"{RUN}/bench/ready/{ident}")
        ctl = s.declare_subscriber(f"{RUN}/bench/quit", lambda _s: stop.set("quit"))
        stop.wait(600)
        for h in (sub, token, ctl, ack):
            h.undeclare()


def metrics_sender(endpoint: str, ident: int, count: int, uavs: int) -> None:
    """Publish ``count`` metrics messages as fast as the session takes them."""
    keys = Keys(RUN)
    node = f"bench{ident}"
    ids = list(range(ident * uavs, (ident + 1) * uavs))
    with open_session(endpoint_options(endpoint, "client")) as s:
        pub = s.declare_publisher(keys.metrics(node), congestion_control=BLOCK)
        go = StopFlag()
        sub = s.declare_subscriber(f"{RUN}/bench/go", lambda _s: go.set("go"))
        token = s.liveliness().declare_token(f"{RUN}/bench/ready/{ident}")
        alive = s.liveliness().declare_token(keys.alive_node(node))  # a joined node's metrics
        quit_ = StopFlag()
        q = s.declare_subscriber(f"{RUN}/bench/quit", lambda _s: quit_.set("quit"))
        go.wait(120)
        for i in range(1, count + 1):
            pub.put(
                encode(
                    MetricsMsg(
                        run=RUN,
                        sender=node,
                        node=node,
                        seq=i,
                        uav_ids=ids,
                        episode=i,
                        returns=[1.0] * uavs,
                        completeness=[0.5] * uavs,
                        updates=i,
                        env_steps=i,
                        wall_s=0.0,
                    )
                )
            )
        quit_.wait(120)  # close only when the server has counted: closing may drop queued samples
        for h in (pub, sub, token, alive, q):
            h.undeclare()


# ------------------------------------------------------------------ the bench
def spawn(role: str, endpoint: str, ident: int, *extra: str) -> subprocess.Popen:
    args = [
        sys.executable,
        __file__,
        "--role",
        role,
        "--endpoint",
        endpoint,
        "--id",
        str(ident),
        *(["--secrets", SECRETS[0]] if SECRETS else []),
        *extra,
    ]
    return subprocess.Popen(args)


def wait_ready(session: zenoh.Session, n: int, timeout: float = 120) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        replies = list(session.liveliness().get(f"{RUN}/bench/ready/*", timeout=1.0))
        if len({str(r.ok.key_expr) for r in replies if r.ok}) >= n:
            time.sleep(0.5)  # subscriptions declared with the token reach the router too
            return
        time.sleep(0.1)
    raise RuntimeError("children did not come up")


def bench_weights(endpoint: str, procs: int, uavs: int, rounds: int) -> dict:
    keys = Keys(RUN)
    agent = EnsembleDDPG(1, 2, 3, AgentConfig())
    payload_size = 0
    results = {}
    with open_session(endpoint_options(endpoint, "router")) as s:
        for mode in ("swarm", "per_uav"):
            per_uav = mode == "per_uav"
            k = uavs // procs
            kids = [
                spawn("weights", endpoint, i, "--k", str(k), *(["--per-uav"] if per_uav else []))
                for i in range(procs)
            ]
            acks: list[dict] = []
            sub = s.declare_subscriber(
                f"{RUN}/bench/ack",
                lambda smp, acks=acks: acks.append(msgpack.unpackb(smp.payload.to_bytes())),
            )
            wait_ready(s, procs)
            times = []
            for r in range(0, rounds + 1):  # round 0 warms the receivers up (first decode, torch)
                acks.clear()
                state = agent.state_dict()
                raw = encode(WeightsMsg(run=RUN, version=r + 1, state=tree_to_wire(state),
                                        epoch=state_digest(state)))  # fmt: skip
                payload_size = len(raw)
                t0 = time.time()
                if per_uav:
                    for uid in range(uavs):
                        s.put(f"{keys.weights}/{uid // k}/{uid}", raw, congestion_control=BLOCK)
                else:
                    s.put(keys.weights, raw, congestion_control=BLOCK)
                need = uavs if per_uav else procs
                end = time.monotonic() + 30
                while (
                    len([a for a in acks if a["version"] == r + 1]) < need
                    and time.monotonic() < end
                ):
                    time.sleep(0.0005)
                got = [a for a in acks if a["version"] == r + 1]
                if len(got) < need:
                    raise RuntimeError(f"{mode}: round {r} got {len(got)}/{need} acks")
                if r > 0:
                    times.append(max(a["t"] for a in got) - t0)
            s.put(f"{RUN}/bench/quit", b"1")
            for p in kids:
                p.wait(30)
            sub.undeclare()
            results[mode] = {
                "median_ms": 1e3 * float(np.median(times)),
                "max_ms": 1e3 * float(np.max(times)),
            }
    results["payload_bytes"] = payload_size
    return results


def bench_metrics(endpoint: str, procs: int, count: int, uavs_per: int) -> dict:
    from ground_server.server import GroundServer, ServerOptions

    sc = default_2d()
    with tempfile.TemporaryDirectory() as tmp:
        opts = ServerOptions(
            out=Path(tmp), keys=Keys(RUN), zenoh=endpoint_options(endpoint, "router")
        )
        server = GroundServer(sc, RunConfig(), opts)
        with open_session(opts.zenoh) as s, (Path(tmp) / "metrics.jsonl").open("w") as mf:
            handles = server.attach(s, mf)
            kids = [
                spawn("metrics", endpoint, i, "--count", str(count), "--uavs", str(uavs_per))
                for i in range(procs)
            ]
            wait_ready(s, procs)
            s.put(f"{RUN}/bench/go", b"1")
            t0 = time.perf_counter()
            total = procs * count
            last, t_last = 0, time.monotonic()
            while server.metrics_seen < total and time.monotonic() - t_last < 10:
                item = server.inbox.get(0.2)
                if item is not None:
                    server.handle(item)
                server.pump()
                if server.metrics_seen > last:  # give up only after 10 s without a message
                    last, t_last = server.metrics_seen, time.monotonic()
            wall = time.perf_counter() - t0
            s.put(f"{RUN}/bench/quit", b"1")
            for p in kids:
                p.wait(30)
            for h in handles:
                h.undeclare()
            mf.flush()
            lines = (Path(tmp) / "metrics.jsonl").read_text().splitlines()
    seen: dict[str, set[int]] = {}
    for line in lines:
        m = json.loads(line)
        seen.setdefault(m["node"], set()).add(m["episode"])
    lost = total - sum(len(v) for v in seen.values())
    return {
        "messages": total,
        "received": server.metrics_seen,
        "lost": lost,
        "dropped": server.inbox.counters(),
        "wall_s": wall,
        "messages_per_s": server.metrics_seen / wall,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--procs", type=int, default=4)
    ap.add_argument("--uavs", type=int, default=100)
    ap.add_argument("--rounds", type=int, default=20)
    ap.add_argument("--messages", type=int, default=5000, help="metrics messages per process")
    ap.add_argument("--role", default="bench", help=argparse.SUPPRESS)
    ap.add_argument("--endpoint", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--id", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--k", type=int, default=25, help=argparse.SUPPRESS)
    ap.add_argument("--per-uav", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--count", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--tls", action="store_true", help="Also with TLS, as ratios to open.")
    ap.add_argument("--secrets", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.secrets:
        SECRETS.append(args.secrets)
    if args.role == "weights":
        return weights_receiver(args.endpoint, args.id, args.k, args.per_uav)
    if args.role == "metrics":
        return metrics_sender(args.endpoint, args.id, args.count, args.uavs)
    from rvsdrl.launch import free_port

    w, m = report(f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}", args, "open")
    if not args.tls:
        return
    from common.wire.credentials import init_secrets

    with tempfile.TemporaryDirectory() as tmp:
        init_secrets(Path(tmp) / "secrets")
        SECRETS.append(str(Path(tmp) / "secrets"))
        wt, mt = report(f"tls/127.0.0.1:{free_port()}", f"tls/127.0.0.1:{free_port()}", args, "tls")
    print("tls against open (same run):")
    print(
        f"  weights, one publication per swarm: {wt['swarm']['median_ms'] / w['swarm']['median_ms']:.2f}× the time"
    )
    print(
        f"  metrics ingestion: {mt['messages_per_s'] / m['messages_per_s']:.2f}× the rate, {mt['lost']} lost"
    )


def report(weights_ep: str, metrics_ep: str, args, label: str) -> tuple[dict, dict]:
    """Both measurements on these endpoints, printed; their figures."""
    print(f"[{label}]")
    w = bench_weights(weights_ep, args.procs, args.uavs, args.rounds)
    sw, pu = w["swarm"], w["per_uav"]
    print(
        f"weights ({w['payload_bytes']:,} B, full agent state) to {args.uavs} UAVs in {args.procs} processes:"
    )
    print(f"  (after one warm-up round; {args.rounds} rounds; publication → last loaded ensemble)")
    print(
        f"  one publication per swarm : median {sw['median_ms']:.1f} ms, max {sw['max_ms']:.1f} ms "
        f"(target ≤ 100 ms)"
    )
    print(
        f"  one message per UAV (base): median {pu['median_ms']:.1f} ms, max {pu['max_ms']:.1f} ms "
        f"→ {pu['median_ms'] / sw['median_ms']:.1f}× slower"
    )
    m = bench_metrics(metrics_ep, args.procs, args.messages, args.uavs // args.procs)
    print(
        f"metrics ingestion by the server path (Inbox → view → metrics.jsonl), {args.procs} senders:"
    )
    print(
        f"  {m['received']:,}/{m['messages']:,} received, {m['lost']} lost, dropped {m['dropped']}, "
        f"{m['messages_per_s']:,.0f} messages/s (target ≥ 5,000 with zero loss)"
    )
    return w, m


if __name__ == "__main__":
    main()
