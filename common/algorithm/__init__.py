"""The algorithm (Algorithm 1 of the paper and the guidance beyond it), apart from the programs
that deploy it: ``algorithm1`` tells lines 1–39 top to bottom; the other modules are its parts
(the RRG, its transitions and values, the stages, the guides)."""
