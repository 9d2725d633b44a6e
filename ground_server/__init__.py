"""The ground server: map, RRG, common training stage, serving over Zenoh."""
