"""Training machinery shared by the pre-training and the policy: configs, checkpoints, the loop."""
