"""The fleet-manager service of SPEC §9: Task Handler, AMR Handler, Auctioneer, brokers, database.

Nothing is imported here, so that robots can import the wire protocol
(:mod:`fleetbid.contracts.protocol`) without loading the web framework or the database layer.

The modules form a one-way stack; each imports only ones on the rows below it:

- ``server`` — ``fleetbid serve``: uvicorn around the app;
- ``app`` — the FastAPI application;
- ``api/``, ``dashboard/``, ``vda5050.routes`` — the REST routes and the dashboard;
- ``assembly`` — :class:`~.assembly.FleetService`: builds the components below, wires them
  (bids to the auctioneer, commands to the brokers or the master) and starts and stops them;
- ``auctioneer``, ``brokers``, ``vda5050/`` (the master controller) — the active components;
- ``robots`` (AMR Handler) and ``invariants``, then ``tasks`` (Task Handler), ``auth``,
  ``metrics``;
- ``fleet`` — the shared context (settings, map, database, clock, write lock, bidder, the
  command port);
- ``settings``, ``schemas``, ``errors``, ``db/``, ``db_health``.
"""
