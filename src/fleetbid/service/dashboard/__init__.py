"""The operator's dashboard: static ES modules served at ``/``, a live feed (server-sent events,
``GET /api/events``) and the training-runs view (``GET /api/runs``). See docs/dashboard.md."""
