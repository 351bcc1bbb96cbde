"""Held-out evaluation and what is made from it: the metrics (:mod:`.evaluate`), where the
error comes from (:mod:`.diagnose`), plots and videos, and the commands that record the
repository's tables (:mod:`.experiments`, :mod:`.compare_shields`)."""
