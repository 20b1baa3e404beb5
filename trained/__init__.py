"""The shipped agents (``ts.zip``, ``ad.zip``) and their cards, as package data.

A package only so that the agents travel in the wheel and are found through
``importlib.resources``; ``policies.hybrid.trained_dir()`` gives their folder. ``herding ship``
writes them (see the README, "Shipping an agent").
"""
