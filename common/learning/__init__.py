"""Learning: the DDPG ensemble and its stacked networks, replay, the guidance seam, the resumable run loop."""
