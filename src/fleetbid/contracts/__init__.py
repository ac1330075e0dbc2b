"""The ground floor: contracts every part of fleetbid may import, importing nothing above.

- :mod:`.errors`: :class:`ConfigError`, the one bad-input error (CLI exit 2, HTTP 422).
- :mod:`.arrays`: the NumPy array aliases shared by the dispatch core, simulator and service.
- :mod:`.protocol`: the robot ⇄ server wire protocol over ZeroMQ.
- :mod:`.world`: the map the service dispatches on (grid, cell size, named stations).
- :mod:`.mqtt`: MQTT broker URLs and client construction.
- :mod:`.vda5050`: VDA 5050 message models, topics and the map ↔ node mapping.

See ``docs/architecture.md`` for the floors and what each may import.
"""
