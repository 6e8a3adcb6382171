"""Learning: rollouts, V-trace, the actor-critic loss and the learner core shared by local and distributed training."""
