"""The ctxnav services: actor, learner and evaluator processes, and the `ctxnav` command line."""
