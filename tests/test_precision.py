"""bf16 products (``agent.precision``): they are fp32 sums of bf16 operands where the CPU has
bf16 (fp32 elsewhere), bf16 and fp32 agree within a stated tolerance, ``auto`` falls back to fp32 where bf16
is not native, and a checkpoint of one precision resumes in the other."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from common.checkpoint import load_checkpoint, save_checkpoint
from common.config import AgentConfig, Precision
from common.learning import precision
from common.learning.agent import EnsembleDDPG
from common.learning.stacked_mlp import StackedMLP
from tests.test_agent import random_batch

BF16 = torch.bfloat16


def rounded_reference(net: StackedMLP, x: torch.Tensor) -> torch.Tensor:
    """The forward pass with bf16 products as plain fp32 ops: the hidden layers' operands
    rounded to bf16, their sums, the first layer and the output layer in fp32."""
    w, b = list(net.weights), list(net.biases)

    def r(t: torch.Tensor) -> torch.Tensor:
        return t.to(BF16).float()

    a = torch.relu(x @ w[0] + b[0])
    for wi, bi in zip(w[1:-1], b[1:-1], strict=True):
        a = torch.relu(r(a) @ r(wi) + bi)
    out = a @ w[-1] + b[-1]
    return torch.tanh(out) if net.out_tanh else out


@pytest.mark.parametrize("sizes", [[5, 32, 32, 1], [2, 64, 64, 3], [2, 16, 16, 16, 3]])
def test_bf16_products_are_fp32_sums_of_bf16_operands_where_native(sizes: list[int]) -> None:
    """On a CPU with native bf16 the hidden products round their operands to bf16 and sum in
    fp32 (the reference, to fp32 rounding; plainly not fp32's own result); elsewhere they stay
    fp32 exactly. Acting and training take the same arithmetic; the process-wide oneDNN
    setting is back to what it was afterwards."""
    gen = torch.Generator().manual_seed(len(sizes))
    net = StackedMLP(3, sizes, out_tanh=sizes[-1] > 1, gen=gen)
    x = torch.randn(3, 64, sizes[0], generator=gen, requires_grad=True)
    before = torch.backends.mkldnn.matmul.fp32_precision
    with torch.no_grad():
        fp32 = net(x)
        net.bf16 = True
        acted = net(x)
    trained = net(x)
    trained.sum().backward()
    assert torch.backends.mkldnn.matmul.fp32_precision == before
    torch.testing.assert_close(trained.detach(), acted, rtol=0, atol=0)
    if not precision.bf16_native(torch.device("cpu")):
        torch.testing.assert_close(acted, fp32, rtol=0, atol=0)  # elsewhere: fp32 exactly
        pytest.skip("this CPU has no native bf16: the bf16-rounding half did not run")
    with torch.no_grad():
        ref = rounded_reference(net, x)
    torch.testing.assert_close(acted, ref, rtol=1e-5, atol=1e-5)
    assert (acted - fp32).abs().max() > 10 * (acted - ref).abs().max()


@pytest.mark.parametrize("sizes", [[5, 64, 64, 1], [2, 64, 64, 3]])
def test_bf16_outputs_and_gradients_are_near_fp32(sizes: list[int]) -> None:
    """Stated tolerance: outputs within 1 % and gradients within 12 % (relative norms; a
    gradient is a sum with cancellations over the batch, which magnifies bf16's 0.4 %)."""
    gen = torch.Generator().manual_seed(7)
    net = StackedMLP(4, sizes, out_tanh=sizes[-1] > 1, gen=gen)
    x = torch.randn(4, 256, sizes[0], generator=gen, requires_grad=True)
    upstream = torch.randn(4, 256, sizes[-1], generator=gen)
    wrt = [x, *net.parameters()]
    results = []
    for bf16 in (False, True):
        net.bf16 = bf16
        out = net(x)
        results.append((out, torch.autograd.grad((out * upstream).sum(), wrt)))
    (o32, g32), (o16, g16) = results
    assert o16.dtype == torch.float32 and all(g.dtype == torch.float32 for g in g16)
    assert (o16 - o32).norm() <= 0.01 * o32.norm()
    for a, b in zip(g16, g32, strict=True):
        assert (a - b).norm() <= 0.12 * b.norm() + 1e-6


def test_bf16_keeps_the_observation_resolution() -> None:
    """A bf16 observation moves by 2⁻⁸ of itself: the first layer's product stays fp32 and
    keeps what a cast would round away (positions 1/1000 apart give different outputs)."""
    gen = torch.Generator().manual_seed(0)
    net = StackedMLP(2, [2, 32, 32, 1], out_tanh=False, gen=gen)
    net.bf16 = True
    x = torch.full((2, 1, 2), 3.7)
    x2 = x + 1e-3
    assert torch.equal(x.to(BF16), x2.to(BF16))  # what a plain cast would see: nothing
    with torch.no_grad():
        assert not torch.equal(net(x), net(x2))


@pytest.mark.parametrize(
    "cfg",
    [AgentConfig(hidden=[64, 64]), AgentConfig(hidden=[32, 32], twin_critic=True, bc_weight=0.5)],
    ids=["ddpg", "td3-bc"],
)
def test_a_bf16_update_agrees_with_fp32_within_tolerance(cfg: AgentConfig, rng) -> None:
    """Stated tolerance, from the same agents and batches over 5 updates: TD errors within 1 %
    and the change of the greedy actions and of V(s) within 5 % of fp32's (relative norms;
    single weights are no measure: Adam turns bf16 noise on near-zero gradients into whole
    steps of either sign)."""
    fp = EnsembleDDPG(4, 2, 3, cfg.model_copy(update={"precision": Precision.FP32}), seed=5)
    lp = EnsembleDDPG(4, 2, 3, cfg.model_copy(update={"precision": Precision.BF16}), seed=5)
    assert fp.precision is Precision.FP32 and lp.precision is Precision.BF16
    obs = random_batch(rng, 4, 256).data.obs
    act0, value0 = fp.act(obs), fp.value(obs)
    for _ in range(5):
        batch = random_batch(rng, 4, 128)
        td32, td16 = fp.update(batch).td_error, lp.update(batch).td_error
        assert np.linalg.norm(td16 - td32) <= 0.01 * np.linalg.norm(td32)
    for f, start in ((lambda a: a.act(obs), act0), (lambda a: a.value(obs), value0)):
        d32, d16 = f(fp) - start, f(lp) - start
        assert np.linalg.norm(d16 - d32) <= 0.05 * np.linalg.norm(d32)
    assert all(p.dtype == torch.float32 for p in lp.actor.parameters())  # master weights


def test_auto_picks_fp32_where_bf16_is_not_native_and_measures_elsewhere() -> None:
    cpu, wide, narrow = torch.device("cpu"), [256, 256], [64, 64]

    def never() -> dict[str, float]:
        raise AssertionError("nothing is timed here")

    assert precision.resolve(Precision.AUTO, cpu, wide, never, native=False) == (
        Precision.FP32,
        None,
    )
    # narrow layers (the defaults): fp32 without a probe, on any CPU
    assert precision.resolve(Precision.AUTO, cpu, narrow, never, native=True) == (
        Precision.FP32,
        None,
    )
    for p in (Precision.FP32, Precision.BF16):  # an explicit choice is kept either way
        assert precision.resolve(p, cpu, wide, never, native=False) == (p, None)
    # wide layers on a native device: bf16 only where the probe found it PROBE_MARGIN × faster
    for fp32_ms, bf16_ms, chosen in ((10.0, 9.0, Precision.FP32), (10.0, 5.0, Precision.BF16)):
        t = {"fp32_ms": fp32_ms, "bf16_ms": bf16_ms}
        assert precision.resolve(Precision.AUTO, cpu, wide, lambda t=t: t, native=True) == (
            chosen,
            t,
        )


def test_an_auto_agent_runs_in_what_its_probe_chose_and_says_so(tmp_path) -> None:
    cpu = torch.device("cpu")
    agent = EnsembleDDPG(4, 2, 3, AgentConfig(hidden=[128, 128], batch_size=32))
    info = precision.record(tmp_path, agent)
    assert json.loads((tmp_path / precision.RUNTIME_FILE).read_text()) == info
    if not precision.bf16_native(cpu):
        assert agent.precision is Precision.FP32 and info["probe"] is None
        pytest.skip("this CPU has no native bf16: no probe ran, the probed half did not run")
    probe = agent.precision_probe
    assert probe is not None and probe["fp32_ms"] > 0 and probe["bf16_ms"] > 0
    faster = probe["fp32_ms"] >= precision.PROBE_MARGIN * probe["bf16_ms"]
    assert agent.precision is (Precision.BF16 if faster else Precision.FP32)
    assert info["precision"] == agent.precision.value and info["probe"] == probe
    assert all(n.bf16 is faster for n in (agent.actor, *agent.critics, agent.actor_target))


def test_a_resumed_auto_stage_keeps_the_precision_it_started_in() -> None:
    agent = EnsembleDDPG(2, 2, 3, AgentConfig(hidden=[16, 16]))  # narrow: fp32, no probe
    assert agent.precision is Precision.FP32
    precision.resume(agent, {"precision": "bf16"})  # what the stage's checkpoint says
    assert agent.precision is Precision.BF16 and agent.actor.bf16
    assert agent.critic_targets[0].bf16
    pinned = EnsembleDDPG(2, 2, 3, AgentConfig(hidden=[16, 16], precision="fp32"))
    precision.resume(pinned, {"precision": "bf16"})  # an explicit setting is not overridden
    assert pinned.precision is Precision.FP32
    assert precision.checkpoint_meta(agent) == {"precision": "bf16"}
    rng = np.random.default_rng(0)
    agent.update(random_batch(rng, 2, 32), active=np.array([True, False]))  # a partial update
    assert agent._part is not None  # the partial ensemble takes bf16 without a probe of its own
    assert agent._part.precision is Precision.BF16


@pytest.mark.parametrize(("first", "then"), [("bf16", "fp32"), ("fp32", "bf16")])
def test_a_checkpoint_of_one_precision_resumes_in_the_other(first, then, tmp_path, rng) -> None:
    cfg = AgentConfig(hidden=[32, 32])
    agent = EnsembleDDPG(3, 2, 3, cfg.model_copy(update={"precision": first}), seed=1)
    for _ in range(3):
        agent.update(random_batch(rng, 3, 64))
    save_checkpoint(tmp_path, {"agent": agent.state_dict()}, {"precision": first})
    state = load_checkpoint(tmp_path)[0]["agent"]
    assert all(t.dtype == torch.float32 for t in state["actor"].values())  # stored in fp32
    resumed = EnsembleDDPG.from_state(state, cfg.model_copy(update={"precision": then}))
    assert resumed.precision == then and resumed.updates == 3
    for a, b in zip(agent.actor.parameters(), resumed.actor.parameters(), strict=True):
        assert torch.equal(a, b)
    resumed.update(random_batch(rng, 3, 64))  # and trains on
    assert resumed.updates == 4
