"""TorchRL PPO agent for AsvDocking (see issue 4)."""
