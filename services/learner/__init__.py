"""Learner service: the central A3C/V-trace learner that broadcasts versioned weights."""
