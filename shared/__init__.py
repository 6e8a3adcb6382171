"""ctxnav: object search with learned spatial context (the project's common code)."""

__version__ = "0.1.0"
