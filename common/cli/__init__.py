"""Command-line pieces shared by ``rvsdrl``, ``ground-server``, ``uav-node`` and the router."""
