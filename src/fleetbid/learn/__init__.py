"""DQN training of the bidder (JAX): trainer, networks, TensorBoard logs, policy export."""
