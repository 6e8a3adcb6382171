"""Actor service: stateless processes that run train scenes and publish rollouts over Zenoh."""
