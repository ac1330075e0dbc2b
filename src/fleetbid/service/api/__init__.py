"""The REST API of SPEC §9 (FastAPI; OpenAPI at ``/docs``)."""
