"""Mixed precision: bf16 products agree with fp32 within a stated tolerance; ``auto`` follows the
hardware; checkpoints are fp32 and resume in either precision."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from common.config import AgentConfig, Precision
from common.learning.agent import EnsembleDDPG, compute_dtype
from tests.test_agent import random_batch

needs_bf16 = pytest.mark.skipif(
    not torch.ops.mkldnn._is_mkldnn_bf16_supported(), reason="no native bf16 on this CPU"
)


def pair(hidden: list[int]) -> tuple[EnsembleDDPG, EnsembleDDPG]:
    fp32 = EnsembleDDPG(3, 2, 3, AgentConfig(hidden=hidden), seed=5)
    bf16 = EnsembleDDPG(3, 2, 3, AgentConfig(hidden=hidden, precision=Precision.BF16), seed=5)
    return fp32, bf16


def test_auto_picks_bf16_only_where_it_is_native() -> None:
    cpu = torch.device("cpu")
    assert compute_dtype(Precision.AUTO, cpu, native=False) is None  # fp32: the weights' own
    assert compute_dtype(Precision.AUTO, cpu, native=True) is torch.bfloat16
    assert compute_dtype(Precision.FP32, cpu, native=True) is None
    assert compute_dtype(Precision.BF16, cpu, native=False) is torch.bfloat16


@needs_bf16
def test_bf16_updates_agree_with_fp32_on_fixed_inputs(rng) -> None:
    """One update from the same weights and batch: TD errors within 2 % of their mean size,
    critic losses within 5 %; a critic's output within 1 % and every gradient within 5 %
    (relative norms on random inputs, where the batch sums of the gradients cancel most: bf16
    keeps 8 bits of mantissa, and its products accumulate in fp32)."""
    fp32, bf16 = pair([64, 64])
    assert bf16.precision == "bf16" and fp32.precision == "fp32"
    batch = random_batch(rng, 3, 256)
    s32, s16 = fp32.update(batch), bf16.update(batch)
    scale = np.abs(s32.td_error).mean()
    assert np.abs(s16.td_error - s32.td_error).mean() < 0.02 * scale
    np.testing.assert_allclose(s16.critic_loss, s32.critic_loss, rtol=0.05)
    assert all(p.dtype == torch.float32 for p in bf16.actor.parameters())  # master weights

    net = fp32.critics[0]
    x = torch.randn(3, 256, 5, generator=torch.Generator().manual_seed(1))
    upstream = torch.randn(3, 256, 1, generator=torch.Generator().manual_seed(2))
    results = []
    for compute in (None, torch.bfloat16):
        net.compute = compute
        out = net(x)
        grads = torch.autograd.grad((out * upstream).sum(), list(net.parameters()))
        results.append((out.detach(), grads))
    net.compute = None
    (out32, g32), (out16, g16) = results
    assert out16.dtype == torch.float32
    assert (out16 - out32).norm() < 0.01 * out32.norm()
    for a, b in zip(g32, g16, strict=True):
        assert b.dtype == torch.float32 and (b - a).norm() <= 0.05 * a.norm()


@needs_bf16
def test_a_checkpoint_of_one_precision_resumes_in_the_other(tmp_path: Path) -> None:
    from common.config import RunConfig
    from common.config_files import build_config
    from rvsdrl.train import run_training
    from tests.swarm import TINY
    from tests.test_train import small_map

    cfg = build_config(RunConfig, overrides=[*TINY, "agent.hidden=[16, 16]"])
    stage, _ = run_training(small_map(), cfg, tmp_path, checkpoint_every=2, stop_after=4)
    assert stage.agent.precision == "fp32"
    bf = build_config(RunConfig, overrides=[*TINY, "agent.hidden=[16, 16]", "agent.precision=bf16"])
    resumed, ev = run_training(small_map(), bf, tmp_path, checkpoint_every=2)
    assert resumed.agent.precision == "bf16" and ev is not None
    assert resumed.episodes == cfg.decentralized.episodes
    assert all(p.dtype == torch.float32 for p in resumed.agent.critics.parameters())
    assert '"precision": "bf16"' in (tmp_path / "runtime.json").read_text()
