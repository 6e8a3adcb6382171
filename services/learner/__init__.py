"""Learner service (issue 4): the central A3C/V-trace learner that broadcasts versioned weights."""
