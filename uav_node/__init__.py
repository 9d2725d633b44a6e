"""UAV nodes: decentralized training stage of one or many UAVs, reporting over Zenoh."""

import common  # noqa: F401  (first: its process-wide settings, before numpy loads)
