"""Code shared by the ground server and the UAV nodes, in four parts (README: Architecture):

* ``common.sim`` — the simulation: scenarios, the batched SCMDP step, rewards, path scoring;
* ``common.learning`` — the DDPG ensemble, replay, the guidance seam, the resumable run loop;
* ``common.wire`` — key expressions, messages, Zenoh sessions, the swarm view;
* ``common.cli`` — command-line pieces of the commands.

Beside them: ``config`` (one pydantic model of a run), ``types`` (the records passed between
stages), ``checkpoint`` and ``variants`` (the Table I presets).
"""
