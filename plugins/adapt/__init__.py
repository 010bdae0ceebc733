"""Adapt the shipped MRG network to a user's robot in one command (``+experiment=adapt``).

A package of its own (not plugins/mrg) so that its code enters only its own stages' cache keys:
editing the adaptation does not invalidate cached ``mrg_matching`` results.
"""
