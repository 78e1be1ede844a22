"""PPO over trials and the training loop."""
