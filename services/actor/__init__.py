"""Actor service (issue 4): stateless processes that run train scenes and publish rollouts over Zenoh."""
