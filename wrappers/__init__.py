"""Wrappers around batched envs (see ``envs``)."""

from wrappers.comm_counter import CommCounter, beta

__all__ = ["CommCounter", "beta"]
