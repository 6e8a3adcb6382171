"""Perception: what the agent detects in a view (boxes from segmentation; a detector interface)."""
