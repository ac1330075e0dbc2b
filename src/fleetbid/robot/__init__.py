"""The robot agent of SPEC §9: Controller, Receiver, Bid Generator, Driver and motion backends.

NumPy only on the robot: it never imports JAX, the web framework or the database layer.
"""
