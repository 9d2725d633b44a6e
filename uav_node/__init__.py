"""UAV nodes: decentralized training stage of one or many UAVs, reporting over Zenoh."""
