"""Alembic migrations of the service database (run by ``fleetbid serve`` at start-up)."""
