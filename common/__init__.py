"""Code shared by the ground server and the UAV nodes: scenario, SCMDP environment, reward."""
