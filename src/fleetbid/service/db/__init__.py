"""Database layer: SQLAlchemy 2 typed models, engine and session set-up, migrations."""
