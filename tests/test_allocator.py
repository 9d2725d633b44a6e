"""Every command keeps the memory it frees: a block freed and asked for again pages nothing in."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from common.allocator import DISABLE_ENV

# 24 MiB blocks, each written in full (6,144 pages), freed and asked for again, the way an
# ensemble update's activations and gradients are
CYCLES = """
import json, resource, sys
import numpy as np
from common.allocator import keep_freed_memory
applied = keep_freed_memory()
faults = []
for _ in range(4):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    block = np.ones(3 * 2**20)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
    del block
print(json.dumps({"applied": applied, "faults": faults}))
"""


def _cycles(disable: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if k != DISABLE_ENV}
    if disable:
        env[DISABLE_ENV] = "1"
    res = subprocess.run([sys.executable, "-c", CYCLES], capture_output=True, text=True,
                         timeout=120, env=env)  # fmt: skip
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_memory_freed_is_reused_without_paging_it_in_again() -> None:
    kept, system = _cycles(disable=False), _cycles(disable=True)
    assert kept["applied"] and not system["applied"]
    # (with transparent huge pages a 24 MiB block is a few hundred faults, without 6,144)
    assert kept["faults"][0] >= 100, kept  # the first block is paged in
    assert max(kept["faults"][1:]) < 20, kept  # then the freed block is reused as it is
    assert system["faults"][1] >= 100, system  # glibc's own: the second block paged in anew
