"""The co-play pages (start, play script and style, end, experimenter), as package data.

A package only so that the pages travel in the wheel and are found through
``importlib.resources``; ``server.assets.web_dir()`` gives their folder.
"""
