"""The ground server: map, RRG, common training stage, serving over Zenoh."""

import common  # noqa: F401  (first: its process-wide settings, before numpy loads)
