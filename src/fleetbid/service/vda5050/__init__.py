"""VDA 5050 master control over MQTT: standard AGVs and AMRs as robots that cannot bid.

- :mod:`.models`: our pydantic v2 models of the messages used (order, instantActions, state,
  connection, visualization), serialised without empty fields.
- :mod:`.topics`: ``{interfaceName}/{majorVersion}/{manufacturer}/{serialNumber}/{topic}``.
- :mod:`.mapping`: map cells and stations ↔ VDA node ids and node positions; the order builder.
- :mod:`.master`: the master controller that plugs the vehicles into the fleet (see
  ``docs/vda5050.md``).
"""
