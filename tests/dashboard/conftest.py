"""Fixtures of the dashboard tests, defined in :mod:`support.dashboard`."""

from support.dashboard import browser, demo, page, phone, runs_dir

__all__ = ["browser", "demo", "page", "phone", "runs_dir"]
