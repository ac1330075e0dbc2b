"""Programs that drive a fleetbid system from outside: ``fleetbid demo`` and ``fleetbid loadtest``.

They may import the service, the robot, the simulator and the core; none of those imports them.
"""
