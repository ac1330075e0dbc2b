"""The fleet-manager service of SPEC §9: Task Handler, AMR Handler, Auctioneer, brokers, database.

Nothing is imported here, so that robots can import the wire protocol
(:mod:`fleetbid.contracts.protocol`) without loading the web framework or the database layer.
"""
