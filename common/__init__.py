"""Code shared by the ground server and the UAV nodes, in four parts (README: Architecture):

* ``common.sim`` — the simulation: scenarios, the batched SCMDP step, rewards, path scoring;
* ``common.learning`` — the DDPG ensemble, replay, the guidance seam, the resumable run loop;
* ``common.wire`` — key expressions, messages, Zenoh sessions, the swarm view;
* ``common.cli`` — command-line pieces of the commands.

Beside them: ``config`` (one pydantic model of a run), ``types`` (the records passed between
stages), ``checkpoint`` and ``variants`` (the Table I presets).
"""

import os as _os
import sys as _sys

# NumPy asks for transparent huge pages (madvise) on every array of 4 MB or more. Where the
# kernel compacts memory on such a fault (THP defrag = madvise) and the page cache fills the
# rest, the first touch of a new array crawls: a checkpoint's 0.6 GB copy of priorities took
# 7-9 s instead of 0.4 (bench/checkpoint.py). Off, unless the user set it; numpy reads the
# variable at import (child processes inherit it), and an already imported numpy is told.
if "NUMPY_MADVISE_HUGEPAGE" not in _os.environ:
    _os.environ["NUMPY_MADVISE_HUGEPAGE"] = "0"
    if "numpy" in _sys.modules:
        _sys.modules["numpy"]._core.multiarray._set_madvise_hugepage(False)

