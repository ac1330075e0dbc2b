"""The machinery the test folders share: ports, waits and commands, databases, live servers,
robot and vehicle processes, brokers. ``tests/`` is on ``sys.path`` through pytest's
``pythonpath`` setting (``pyproject.toml``), so every test and conftest imports it as
``support``; the folders' ``conftest.py`` files only register the fixtures defined here.

- :mod:`support.common`: ``REQUIRE``, skip-or-fail (``unavailable``), ``free_port``,
  ``wait_until``, ``wait_port``, ``fleetbid_cmd``, ``popen_logged``, ``stop_process``,
  ``stop_processes``;
- :mod:`support.databases`: the MariaDB and PostgreSQL admin URLs, throw-away databases on them
  (``server_database``, ``fresh_database``), a private PostgreSQL, the ``db_url`` and
  ``sqlite_url`` fixtures;
- :mod:`support.servers`: the fast test settings and free ports (``FAST``, ``FREE_PORTS``,
  ``FREE_BROKER_PORTS``), ``Live`` (a server in this process on real sockets), ``ServeProcess``
  (``fleetbid serve`` as a process), the ``live_factory`` fixture;
- :mod:`support.robots`: ``fleetbid robot`` processes (``spawn_robot``, ``RobotProcs``) and a
  small exported policy (``write_policy``);
- :mod:`support.mqtt`: the local Mosquitto, a private one with passwords and ACL, a private
  anonymous one that a test restarts (``private_broker``), publishing;
- :mod:`support.vda5050`: the official schemas, the spy, ``fleetbid vda5050-sim`` processes
  (``vehicle_command``, ``spawn_vehicle``), VDA 5050 headers and states, a live server with
  master control;
- :mod:`support.reliability`, :mod:`support.faults`, :mod:`support.security`: the bad-input,
  fault and security tests' servers and helpers (``any_json``: the fuzzers' JSON values);
- :mod:`support.dashboard`: a real ``fleetbid demo`` (``DemoProcess``, ``Demo``), a runs folder,
  Chromium via Playwright.

Under ``FLEETBID_REQUIRE_SERVICES`` (CI) a missing server or tool fails its test; without it
the test is skipped with the reason.
"""
