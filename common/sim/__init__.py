"""The simulation: scenarios, the batched SCMDP step and its kernels, rewards, scoring and evaluation of paths."""
