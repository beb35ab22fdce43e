"""`pft bench viewer`: live viewer render rate and lag under a 500 Hz stream (viewer/loadtest.py)."""

from viewer.loadtest import register  # noqa: F401
