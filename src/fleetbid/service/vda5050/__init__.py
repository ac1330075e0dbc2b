"""VDA 5050 master control over MQTT: standard AGVs and AMRs as robots that cannot bid.

- :mod:`.master`: the master controller that plugs the vehicles into the fleet (see
  ``docs/vda5050.md``);
- :mod:`.routes`: its REST endpoints.

The message models, topics and map mapping are contracts: :mod:`fleetbid.contracts.vda5050`.
"""
