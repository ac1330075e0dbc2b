"""The version of fleetbid, one place for the package, the API and the run folders."""

__version__ = "0.1.0"
