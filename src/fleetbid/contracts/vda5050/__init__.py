"""VDA 5050 contracts shared by the master control (service) and the simulated vehicles (robot).

- :mod:`.models`: pydantic v2 models of the messages used (order, instantActions, state,
  connection, visualization), serialised without empty fields.
- :mod:`.topics`: ``{interfaceName}/{majorVersion}/{manufacturer}/{serialNumber}/{topic}``.
- :mod:`.mapping`: map cells and stations ↔ VDA node ids and node positions; the order builder.
"""
