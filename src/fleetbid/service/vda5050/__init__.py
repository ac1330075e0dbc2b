"""VDA 5050 master control over MQTT: standard AGVs and AMRs as robots that cannot bid.

- :mod:`.master`: the master controller that plugs the vehicles into the fleet (see
  ``docs/vda5050.md``), built from :mod:`.vehicles` (what is known of each vehicle),
  :mod:`.messages` (``connection`` and ``state`` in), :mod:`.link` (orders and instant actions
  out) and :mod:`.fleetside` (joining and leaving the fleet, dispatching, reports);
- :mod:`.routes`: its REST endpoints.

The message models, topics and map mapping are contracts: :mod:`fleetbid.contracts.vda5050`.
"""
