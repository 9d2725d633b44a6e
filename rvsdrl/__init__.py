"""The ``rvsdrl`` command: single-process stages, scenario tools, evaluation and reports.

This package may import both ``ground_server`` and ``uav_node``; nothing else does (DESIGN.md §7).
"""
