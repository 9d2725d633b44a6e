"""Every command keeps the memory an update frees: in the steady state an update pages nothing in."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from common.allocator import DISABLE_ENV

STEADY_STATE = """
import json, resource, numpy as np
from common.allocator import keep_freed_memory
applied = keep_freed_memory()
from common.config import AgentConfig
from common.learning.agent import EnsembleDDPG
from tests.test_agent import random_batch
agent = EnsembleDDPG(20, 2, 3, AgentConfig(hidden=[64, 64], precision="fp32"))
batch = random_batch(np.random.default_rng(0), 20, 256)
for _ in range(3):
    agent.update(batch)
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(5):
    agent.update(batch)
faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before) / 5
print(json.dumps({"applied": applied, "faults": faults}))
"""


def _steady_state(disable: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != DISABLE_ENV} | (
        {DISABLE_ENV: "1"} if disable else {}
    )
    res = subprocess.run([sys.executable, "-c", STEADY_STATE], capture_output=True, text=True,
                         timeout=120, env=env)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_an_update_in_the_steady_state_pages_nothing_in() -> None:
    kept, system = _steady_state(disable=False), _steady_state(disable=True)
    assert kept["applied"] and not system["applied"]
    assert kept["faults"] < 50, kept  # glibc's own settings: hundreds a 20-agent update
